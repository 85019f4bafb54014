"""``scanbot export FORMAT RUN/ -o OUT``: a run's result in the files the next tools open.

* ``ply`` / ``glb`` / ``obj``: the fused mesh (RUN/recon/mesh.ply) with its vertex colours, in metres.
  PLY and OBJ keep scanbot's world frame (z up); GLB is y up, as glTF 2.0 requires (section 3.4: +Y up,
  metres), so its vertices are turned by ``GLTF_FROM_WORLD``.
* ``e57``: every registered scan as a structured ``data3D`` scan (row and column = its panorama's pixel,
  cartesian points in the scan's own frame, x forward, y left, z up, metres, with their colours) posed by
  its optimised world_from_cam (quaternion w, x, y, z and translation), and its panorama as an
  ``images2D`` spherical JPEG image with the scan's pose (written through pye57's libE57Format nodes).
* ``colmap``: a COLMAP model written by pycolmap, in COLMAP's text format (``cameras.txt``, ``images.txt``,
  ``points3D.txt``, ``rigs.txt``, ``frames.txt``) or with ``binary`` its binary one (``*.bin``), and
  ``images/``: each panorama as its six cube faces (PINHOLE, 90 deg, f = c = F / 2, the faces of
  ``recon/fuse.py``). The six faces are one COLMAP rig (reference sensor face 0, the others at fixed
  rotations face_k_from_face_0) and each panorama one frame of it (rig_from_world = face0_from_cam x
  cam_from_world); every image also carries its own cam_from_world = face_from_cam x cam_from_world, so
  readers older than COLMAP's rigs see the same poses. points3D are mesh vertices seen unoccluded by some
  face, with their tracks (the faces' depth decides what is seen).
* ``nerfstudio``: ``transforms.json`` with equirectangular cameras (nerfstudio's ``EQUIRECTANGULAR``
  model), the registered panoramas under ``images/``, and ``sparse_pc.ply`` (the mesh's vertices) as the
  starting points of Gaussian splats. ``transform_matrix`` is camera-to-world in nerfstudio's OpenGL
  camera frame (x right, y up, z back): ``world_from_cam @ CAM_FROM_GL``. With fl_x = fl_y = w / 2,
  nerfstudio's ray for pixel (x, y) is the ray scanbot's pixel <-> ray mapping gives that pixel.

Only the scans the registration connected are exported (with their optimised poses).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.errors import ScanbotError

GL_FROM_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
"""OpenGL camera axes (x right, y up, z back) from scanbot's (x forward, y left, z up)."""
CAM_FROM_GL = np.eye(4)
CAM_FROM_GL[:3, :3] = GL_FROM_CAM.T

GLTF_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
"""glTF's y-up axes from scanbot's z-up world: (x, y, z) -> (x, z, -y)."""

MESH_FORMATS = ("ply", "glb", "obj")
FILE_FORMATS = MESH_FORMATS + ("e57",)
FORMATS = FILE_FORMATS + ("colmap", "nerfstudio")

COLMAP_POINTS = 200_000
"""At most this many mesh vertices become COLMAP points3D (evenly subsampled)."""


def _mesh(run: Path):
    import trimesh

    path = run / formats.RUN_RECON / formats.MESH_PLY
    if not path.is_file():
        raise ScanbotError(f"{run} has no {formats.RUN_RECON}/{formats.MESH_PLY}: run scanbot recon (or "
                           "plan-and-scan) first")
    mesh = trimesh.load(path, process=False, force="mesh")
    if len(mesh.faces) == 0:
        raise ScanbotError(f"{path} holds no triangles")
    return mesh


def export_mesh(run: Path, kind: str, out: Path) -> Path:
    """The run's mesh as PLY, GLB or OBJ (see the module's docstring for units and axes)."""
    mesh = _mesh(run)
    if kind == "glb":
        mesh.vertices = mesh.vertices @ GLTF_FROM_WORLD.T
    out.parent.mkdir(parents=True, exist_ok=True)
    with formats.atomic_path(out) as tmp:
        data = mesh.export(file_type=kind)
        if kind == "obj":
            data = "# scanbot mesh: metres, z up (scanbot's world frame = the map frame)\n" + data
        Path(tmp).write_bytes(data.encode() if isinstance(data, str) else data)
    return out


def _connected(run: Path) -> tuple[dict, list[tuple[dict, np.ndarray]]]:
    rec = run / formats.RUN_RECON
    cap_dir = _capture_dir(run)
    cap = formats.read_capture(cap_dir)
    poses = {s["id"]: np.asarray(s["world_from_cam"], float) for s in formats.read_poses(rec)["scans"]
             if s["connected"]}
    scans = [(s, poses[s["id"]]) for s in cap["scans"] if s["id"] in poses]
    if not scans:
        raise ScanbotError(f"{rec}: no scan is connected; nothing to export")
    return cap, scans


def _capture_dir(run: Path) -> Path:
    config = run / formats.RUN_CONFIG
    if config.is_file():
        doc = json.loads(config.read_text())
        given = (doc.get("inputs") or doc).get("captures")  # older config.json files: at the top level
        if given:
            return Path(given)
    return run / formats.RUN_CAPTURES


def export_nerfstudio(run: Path, out: Path) -> Path:
    """transforms.json + images/ + sparse_pc.ply (see the module's docstring)."""
    cap, scans = _connected(run)
    w, h = int(cap["camera"]["width"]), int(cap["camera"]["height"])
    images = out / "images"
    images.mkdir(parents=True, exist_ok=True)
    frames = []
    for scan, world_from_cam in scans:
        src = _capture_dir(run) / scan["rgb"]
        dst = images / f"{scan['id']}{src.suffix}"
        shutil.copyfile(src, dst)
        frames.append({"file_path": f"images/{dst.name}",
                       "transform_matrix": (world_from_cam @ CAM_FROM_GL).tolist()})
    doc = {"camera_model": "EQUIRECTANGULAR", "w": w, "h": h, "fl_x": w / 2, "fl_y": w / 2,
           "cx": w / 2, "cy": h / 2, "frames": frames,
           "scanbot": {"frame": "world = the map frame, z up, metres", "cameras": "OpenGL (x right, y up, z back)",
                       "source": str(run)}}
    mesh_path = run / formats.RUN_RECON / formats.MESH_PLY
    if mesh_path.is_file():
        import trimesh
        mesh = trimesh.load(mesh_path, process=False, force="mesh")
        colours = getattr(mesh.visual, "vertex_colors", None)
        trimesh.PointCloud(mesh.vertices, colors=colours).export(out / "sparse_pc.ply")
        doc["ply_file_path"] = "sparse_pc.ply"
    formats.write_json(out / "transforms.json", doc)
    return out / "transforms.json"


def export_e57(run: Path, out: Path, progress=None) -> Path:
    """Every connected scan as a structured, coloured, posed data3D scan (see the module's docstring)."""
    import pye57
    from scipy.spatial.transform import Rotation

    from scanbot.geometry import pixel_rays

    cap, scans = _connected(run)
    w, h = int(cap["camera"]["width"]), int(cap["camera"]["height"])
    rays = pixel_rays(w, h).reshape(-1, 3)
    rows, cols = np.divmod(np.arange(w * h), w)
    out.parent.mkdir(parents=True, exist_ok=True)
    with formats.atomic_path(out) as tmp:
        e57 = pye57.E57(str(tmp), mode="w")
        try:
            for n, (scan, world_from_cam) in enumerate(scans):
                folder = _capture_dir(run)
                rgb = formats.read_rgb(folder / scan["rgb"]).reshape(-1, 3)
                rng = formats.read_depth_png(folder / scan["depth"]).reshape(-1).astype(np.float64)
                ok = rng > 0
                pts = rays[ok] * rng[ok, None]
                qx, qy, qz, qw = Rotation.from_matrix(world_from_cam[:3, :3]).as_quat()
                data = {"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2],
                        "colorRed": rgb[ok, 0], "colorGreen": rgb[ok, 1], "colorBlue": rgb[ok, 2],
                        "rowIndex": rows[ok].astype(np.uint16), "columnIndex": cols[ok].astype(np.uint16)}
                e57.write_scan_raw(data, name=scan["id"], rotation=np.array([qw, qx, qy, qz]),
                                   translation=world_from_cam[:3, 3].astype(np.float64))
                _spherical_image(e57, scan["id"], e57.data3d[len(e57.data3d) - 1]["guid"].value(),
                                 formats.read_rgb(folder / scan["rgb"]), np.array([qw, qx, qy, qz]),
                                 world_from_cam[:3, 3])
                if progress:
                    progress(n + 1, len(scans))
        finally:
            e57.close()
    return out


def export_colmap(run: Path, out: Path, progress=None, binary: bool = False) -> Path:
    """A COLMAP model of the cube faces, written by pycolmap (see the module's docstring)."""
    import pycolmap
    from PIL import Image

    from scanbot.cubefaces import cam_from_face, face_images, face_size

    cap, scans = _connected(run)
    size = face_size(int(cap["camera"]["width"]))
    f = c = size / 2.0
    images_dir = out / "images"
    images_dir.mkdir(parents=True, exist_ok=True)
    points, colours = _mesh_points(run)
    model = pycolmap.Reconstruction()
    rig = pycolmap.Rig(rig_id=1)
    face0_from_cam = np.linalg.inv(cam_from_face(0))
    for k in range(6):  # one camera per face: a COLMAP rig's sensors are cameras of their own
        camera = pycolmap.Camera.create_from_model_name(k + 1, "PINHOLE", f, size, size)
        camera.params = [f, f, c, c]
        model.add_camera(camera)
        sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=k + 1)
        if k == 0:
            rig.add_ref_sensor(sensor)
        else:  # face_k_from_face_0, a fixed rotation
            rig.add_sensor(sensor, _rigid3d(np.linalg.inv(cam_from_face(k)) @ cam_from_face(0)))
    model.add_rig(rig)
    tracks: dict[int, list[tuple[int, int]]] = {}    # point index -> [(image id, point2D index)]
    image_id = 0
    for n, (scan, world_from_cam) in enumerate(scans):
        folder = _capture_dir(run)
        rgb = formats.read_rgb(folder / scan["rgb"])
        rng = formats.read_depth_png(folder / scan["depth"])
        frame = pycolmap.Frame(frame_id=n + 1, rig_id=1)
        frame.rig_from_world = _rigid3d(face0_from_cam @ np.linalg.inv(world_from_cam))
        faces = []
        for k, colour, z_depth in face_images(rgb, rng, size):
            image_id += 1
            name = f"{scan['id']}_face{k}.png"
            Image.fromarray(colour).save(images_dir / name)
            face_from_world = np.linalg.inv(world_from_cam @ cam_from_face(k))
            seen = _seen_in_face(points, face_from_world, z_depth, f, c)
            keypoints = np.array([(u, v) for _, u, v in seen], float).reshape(-1, 2)
            faces.append(pycolmap.Image(name=name, keypoints=keypoints, camera_id=k + 1, image_id=image_id))
            frame.add_data_id(pycolmap.data_t(sensor_id=pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA,
                                                                          id=k + 1), id=image_id))
            for idx, (pid, _, _) in enumerate(seen):
                tracks.setdefault(pid, []).append((image_id, idx))
        model.add_frame(frame)
        for image in faces:
            image.frame_id = n + 1
            model.add_image(image)
        if progress:
            progress(n + 1, len(scans))
    for pid in sorted(tracks):
        track = pycolmap.Track()
        for iid, idx in tracks[pid]:
            track.add_element(iid, idx)
        model.add_point3D(points[pid], track, colours[pid])
    out.mkdir(parents=True, exist_ok=True)
    if binary:
        model.write(str(out))
        return out / "images.bin"
    model.write_text(str(out))
    return out / "images.txt"


def _rigid3d(target_from_source: np.ndarray):
    """A 4x4 rigid transform as pycolmap's Rigid3d (the same direction: target_from_source)."""
    import pycolmap

    return pycolmap.Rigid3d(pycolmap.Rotation3d(target_from_source[:3, :3]),
                            np.ascontiguousarray(target_from_source[:3, 3], dtype=float))


def _mesh_points(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """Up to COLMAP_POINTS of the mesh's vertices (evenly subsampled) and their colours (uint8)."""
    mesh = _mesh(run)
    step = max(1, len(mesh.vertices) // COLMAP_POINTS)
    verts = np.asarray(mesh.vertices, float)[::step]
    cols = np.asarray(getattr(mesh.visual, "vertex_colors", np.full((len(mesh.vertices), 4), 180)))[::step, :3]
    return verts, cols.astype(np.uint8)


def _seen_in_face(points: np.ndarray, face_from_world: np.ndarray, z_depth: np.ndarray, f: float,
                  c: float, tol_m: float = 0.05) -> list[tuple[int, float, float]]:
    """(point id, x, y) of the points inside a face whose depth agrees with the face's z-depth there."""
    p = points @ face_from_world[:3, :3].T + face_from_world[:3, 3]
    size = z_depth.shape[0]
    front = p[:, 2] > 1e-6
    x = np.where(front, f * p[:, 0] / np.where(front, p[:, 2], 1) + c, -1)
    y = np.where(front, f * p[:, 1] / np.where(front, p[:, 2], 1) + c, -1)
    inside = front & (x >= 0) & (x < size) & (y >= 0) & (y < size)
    ids = np.flatnonzero(inside)
    zd = z_depth[y[ids].astype(int), x[ids].astype(int)]
    ok = (zd > 0) & (np.abs(zd - p[ids, 2]) <= tol_m)
    return [(int(i), float(x[i]), float(y[i])) for i in ids[ok]]


def _spherical_image(e57, name: str, data3d_guid: str, rgb: np.ndarray, quat_wxyz: np.ndarray,
                     translation: np.ndarray) -> None:
    """The panorama as the scan's images2D entry: a JPEG in a sphericalRepresentation (E57 section 8.4:
    imageWidth, imageHeight, pixelWidth = 2 pi / W, pixelHeight = pi / H), posed like its scan."""
    import io
    import uuid

    from PIL import Image
    from pye57 import libe57

    imf = e57.image_file
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=95)
    data = np.frombuffer(buf.getvalue(), np.uint8)
    h, w = rgb.shape[:2]
    node = libe57.StructureNode(imf)
    node.set("guid", libe57.StringNode(imf, "{%s}" % uuid.uuid4()))
    node.set("name", libe57.StringNode(imf, name))
    node.set("associatedData3DGuid", libe57.StringNode(imf, data3d_guid))
    pose = libe57.StructureNode(imf)
    rot, trans = libe57.StructureNode(imf), libe57.StructureNode(imf)
    for key, val in zip("wxyz", quat_wxyz):
        rot.set(key, libe57.FloatNode(imf, float(val)))
    for key, val in zip("xyz", translation):
        trans.set(key, libe57.FloatNode(imf, float(val)))
    pose.set("rotation", rot)
    pose.set("translation", trans)
    node.set("pose", pose)
    sph = libe57.StructureNode(imf)
    blob = libe57.BlobNode(imf, len(data))
    sph.set("jpegImage", blob)
    sph.set("imageWidth", libe57.IntegerNode(imf, w))
    sph.set("imageHeight", libe57.IntegerNode(imf, h))
    sph.set("pixelWidth", libe57.FloatNode(imf, 2 * np.pi / w))
    sph.set("pixelHeight", libe57.FloatNode(imf, np.pi / h))
    node.set("sphericalRepresentation", sph)
    e57.root["images2D"].append(node)
    blob.write(data, 0, len(data))


def export(kind: str, run: Path, out: Path, progress=None, binary: bool = False) -> Path:
    run, out = Path(run), Path(out)
    if not run.is_dir():
        raise ScanbotError(f"run folder {run} does not exist")
    if kind in MESH_FORMATS:
        if out.suffix.lower() != f".{kind}":
            raise ScanbotError(f"the {kind} file must end in .{kind}, got {out.name}")
        return export_mesh(run, kind, out)
    if kind == "e57":
        if out.suffix.lower() != ".e57":
            raise ScanbotError(f"the E57 file must end in .e57, got {out.name}")
        return export_e57(run, out, progress)
    if kind == "colmap":
        return export_colmap(run, out, progress, binary=binary)
    if kind == "nerfstudio":
        return export_nerfstudio(run, out)
    raise ScanbotError(f"unknown export format {kind!r} (known: {', '.join(FORMATS)})")
