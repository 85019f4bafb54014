"""scanbot export: meshes with their units and axes, and a nerfstudio dataset whose cameras reproduce
the registered poses and rays (nerfstudio's equirectangular ray written out from its own definition)."""

import json
import math

import numpy as np
import pytest
import trimesh

from scanbot import formats
from scanbot.cli import main
from scanbot.geometry import level_pose, pixel_to_ray

W, H = 64, 32


@pytest.fixture
def run(tmp_path):
    """A run folder by hand: two scans (one connected), poses.json and a coloured mesh."""
    run = tmp_path / "run"
    cap = run / formats.RUN_CAPTURES
    (cap / formats.RGB_DIR).mkdir(parents=True)
    (cap / formats.DEPTH_DIR).mkdir()
    doc = formats.capture_header(W, H)
    poses = {"s0": level_pose(1.0, 2.0, 1.5, math.radians(20)), "s1": level_pose(3.0, 2.0, 1.4, math.radians(-75))}
    roll = math.radians(8.1)  # a tilted scan, its rotation orthonormal to the last bit
    poses["s1"][:3, :3] = poses["s1"][:3, :3] @ np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)],
                                                          [0, math.sin(roll), math.cos(roll)]])
    for sid, pose in poses.items():
        entry = formats.scan_entry(sid, pose)
        formats.write_rgb(cap / entry["rgb"], np.full((H, W, 3), 100, np.uint8))
        formats.write_depth_png(cap / entry["depth"], np.full((H, W), 2.0, np.float32))
        doc["scans"].append(entry)
    formats.write_capture(cap, doc)
    rec = run / formats.RUN_RECON
    rec.mkdir()
    formats.write_json(rec / formats.POSES_JSON, {"format": formats.POSES_FORMAT, "scans": [
        {"id": "s0", "connected": True, "world_from_cam": poses["s0"].tolist()},
        {"id": "s1", "connected": True, "world_from_cam": poses["s1"].tolist()},
        {"id": "s2", "connected": False, "world_from_cam": np.eye(4).tolist()}]})
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    box.apply_translation((1.0, 2.0, 3.0))
    box.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(box.vertices), 1))
    box.export(rec / formats.MESH_PLY)
    return run, poses, np.asarray(box.vertices)


def nerfstudio_ray(transform, x, y, w, h, fx):
    """nerfstudio's EQUIRECTANGULAR ray of pixel (x, y) (pixel centres at + 0.5), in the world: image coords
    to (coord_x, coord_y) = ((x - cx) / fx, -(y - cy) / fy), theta = -pi coord_x, phi = pi (0.5 - coord_y),
    camera direction (-sin theta sin phi, cos phi, -cos theta sin phi), turned by the camera-to-world."""
    cx, cy = w / 2, h / 2
    cxn, cyn = (x - cx) / fx, -(y - cy) / fx
    theta, phi = -math.pi * cxn, math.pi * (0.5 - cyn)
    d = np.array([-math.sin(theta) * math.sin(phi), math.cos(phi), -math.cos(theta) * math.sin(phi)])
    return np.asarray(transform)[:3, :3] @ d


def test_nerfstudio_cameras_reproduce_the_poses_and_the_rays(run, tmp_path):
    run_dir, poses, _ = run
    out = tmp_path / "ns"
    assert main(["export", "nerfstudio", str(run_dir), "-o", str(out)]) == 0
    doc = json.loads((out / "transforms.json").read_text())
    assert doc["camera_model"] == "EQUIRECTANGULAR" and (doc["w"], doc["h"]) == (W, H)
    assert [f["file_path"] for f in doc["frames"]] == ["images/s0.png", "images/s1.png"]  # s2 not connected
    assert (out / "images" / "s1.png").is_file() and (out / doc["ply_file_path"]).is_file()
    gl_from_cam = np.array([[0, -1, 0, 0], [0, 0, 1, 0], [-1, 0, 0, 0], [0, 0, 0, 1.0]])  # x right, y up, z back
    for frame, sid in zip(doc["frames"], ("s0", "s1")):
        t = np.asarray(frame["transform_matrix"])
        assert np.allclose(t @ gl_from_cam, poses[sid], atol=1e-9)  # back to world_from_cam
        for i, j in ((0, 0), (5, 40), (16, 32), (31, 63), (10, 7)):
            ours = poses[sid][:3, :3] @ pixel_to_ray(i, j, W, H)
            theirs = nerfstudio_ray(t, j + 0.5, i + 0.5, doc["w"], doc["h"], doc["fl_x"])
            assert np.allclose(ours, theirs, atol=1e-9)


def test_meshes_keep_units_and_state_their_axes(run, tmp_path):
    run_dir, _, verts = run
    for kind in ("ply", "glb", "obj"):
        assert main(["export", kind, str(run_dir), "-o", str(tmp_path / f"m.{kind}")]) == 0
    ply = trimesh.load(tmp_path / "m.ply", process=False, force="mesh")
    assert np.allclose(np.sort(ply.vertices, axis=0), np.sort(verts, axis=0), atol=1e-6)
    glb = trimesh.load(tmp_path / "m.glb", process=False, force="mesh")
    # glTF is y up: (x, y, z) -> (x, z, -y); the box's centre (1, 2, 3) lands at (1, 3, -2)
    assert np.allclose(glb.vertices.mean(axis=0), [1.0, 3.0, -2.0], atol=1e-6)
    assert (np.asarray(glb.visual.vertex_colors)[:, 0] == 200).all()
    obj_text = (tmp_path / "m.obj").read_text()
    assert obj_text.startswith("# scanbot mesh: metres, z up")
    obj = trimesh.load(tmp_path / "m.obj", process=False, force="mesh")
    assert np.allclose(obj.vertices.mean(axis=0), [1.0, 2.0, 3.0], atol=1e-6)
    assert main(["export", "glb", str(run_dir), "-o", str(tmp_path / "m.glb")]) == 2  # never overwrites
    assert main(["export", "glb", str(run_dir), "-o", str(tmp_path / "m.ply2")]) == 2


def test_e57_export_reads_back_with_the_same_poses_and_points(run, tmp_path):
    import pye57

    run_dir, poses, _ = run
    out = tmp_path / "scans.e57"
    assert main(["export", "e57", str(run_dir), "-o", str(out)]) == 0
    e57 = pye57.E57(str(out))
    assert e57.scan_count == 2
    header = pye57.ScanHeader(e57.data3d[1])
    assert np.allclose(header.rotation_matrix, poses["s1"][:3, :3], atol=1e-9)
    assert np.allclose(header.translation, poses["s1"][:3, 3], atol=1e-9)
    raw = e57.read_scan_raw(1)
    assert np.allclose(np.linalg.norm(np.stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]]), axis=0), 2.0)
    # and scanbot's own importer gives back the capture: poses, and range within the depth unit
    assert main(["capture", "import", "e57", str(out), "-o", str(tmp_path / "cap"), "--width", str(W)]) == 0
    cap = formats.read_capture(tmp_path / "cap")
    for scan in cap["scans"]:
        assert np.allclose(scan["world_from_cam_prior"], poses[scan["id"]], atol=1e-9)
        back = formats.read_depth_png(tmp_path / "cap" / scan["depth"])
        assert np.abs(back - 2.0).max() <= formats.DEPTH_UNIT_M


def test_e57_export_reads_in_an_independent_e57_reader(run, tmp_path):
    """The exported file read by a second implementation of ASTM E2807 (the ``e57`` package, a Rust
    reader, not libE57Format, which pye57 and CloudCompare share): every point lands in the world where
    the scan's pose puts it, with its colour."""
    import e57

    from scipy.spatial import cKDTree

    from scanbot.geometry import pixel_rays

    run_dir, poses, _ = run
    cap = run_dir / formats.RUN_CAPTURES
    doc = formats.read_capture(cap)
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rng = (1.0 + 2.0 * rows / H + 0.5 * (cols < W // 3)).astype(np.float32)  # no symmetry hides a turn
    expected = []
    for scan in doc["scans"]:
        formats.write_depth_png(cap / scan["depth"], rng)
        back = formats.read_depth_png(cap / scan["depth"])
        local = pixel_rays(W, H).reshape(-1, 3) * back.reshape(-1, 1)
        expected.append(local @ poses[scan["id"]][:3, :3].T + poses[scan["id"]][:3, 3])
    out = tmp_path / "scans.e57"
    assert main(["export", "e57", str(run_dir), "-o", str(out)]) == 0
    read = e57.read_points(str(out))
    pts, colours = np.asarray(read.points), np.asarray(read.color)
    assert pts.shape == (2 * W * H, 3) and colours.shape == pts.shape
    for k, want in enumerate(expected):  # each scan's points where its pose puts them (float32 storage)
        d, _ = cKDTree(pts[k * W * H:(k + 1) * W * H]).query(want)
        assert d.max() < 1e-5
    assert np.allclose(colours * (255 if colours.max() <= 1 else 1), 100, atol=1)
    assert 'pinholeRepresentation' not in e57.raw_xml(str(out)) and 'sphericalRepresentation' in e57.raw_xml(str(out))


def test_an_unstructured_e57_written_elsewhere_is_gridded_by_angle(tmp_path):
    import pye57

    # a scanner's unstructured scan: points on a 3 m sphere around it, in its own frame, one red point ahead
    rng = np.random.default_rng(0)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    pts = np.vstack([d * 3.0, [[1.0, 0.0, 0.0]]])
    red = np.zeros((len(pts), 3), np.uint8)
    red[-1] = (255, 0, 0)
    path = tmp_path / "site.e57"
    f = pye57.E57(str(path), mode="w")
    f.write_scan_raw({"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2],
                      "colorRed": red[:, 0], "colorGreen": red[:, 1], "colorBlue": red[:, 2]}, name="station_1",
                     rotation=np.array([math.cos(0.25), 0, 0, math.sin(0.25)]), translation=np.array([5.0, 1.0, 1.2]))
    f.close()
    assert main(["capture", "import", "e57", str(path), "-o", str(tmp_path / "cap"), "--width", "128"]) == 0
    cap = formats.read_capture(tmp_path / "cap")
    scan = cap["scans"][0]
    assert scan["id"] == "station_1"
    # quaternion (cos 0.25, 0, 0, sin 0.25): a turn of 0.5 rad about z
    assert np.allclose(scan["world_from_cam_prior"], level_pose(5.0, 1.0, 1.2, 0.5), atol=1e-9)
    depth = formats.read_depth_png(tmp_path / "cap" / scan["depth"])
    assert np.median(depth[depth > 0]) == pytest.approx(3.0, abs=0.001)
    rgb = formats.read_rgb(tmp_path / "cap" / scan["rgb"])
    # the point 1 m straight ahead is the nearest in its pixel: the centre pixel of the panorama
    assert depth[31, 63] == pytest.approx(1.0, abs=0.001) or depth[32, 64] == pytest.approx(1.0, abs=0.001)
    assert (rgb[31:33, 63:65, 0] == 255).any()


def _read_colmap_text(folder):
    """COLMAP's text model as its documentation defines it (independently of the exporter)."""
    cams = {}
    for line in (folder / "cameras.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            cid, model, w, h, *params = line.split()
            cams[int(cid)] = (model, int(w), int(h), [float(p) for p in params])
    lines = [ln for ln in (folder / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    images = {}
    for head, pts in zip(lines[0::2], lines[1::2]):
        iid, qw, qx, qy, qz, tx, ty, tz, cid, name = head.split()
        vals = pts.split()
        images[int(iid)] = {"q": np.array([qw, qx, qy, qz], float), "t": np.array([tx, ty, tz], float),
                            "camera": int(cid), "name": name,
                            "points2d": [(float(vals[i]), float(vals[i + 1]), int(vals[i + 2])) for i in range(0, len(vals), 3)]}
    points = {}
    for line in (folder / "points3D.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            v = line.split()
            points[int(v[0])] = (np.array(v[1:4], float), [(int(v[i]), int(v[i + 1])) for i in range(8, len(v), 2)])
    return cams, images, points


def _quat_to_matrix(q):
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _write_pinhole_image(e57, scan_guid, rgb, world_from_image, f_px, cx, cy, pixel_m=4e-6):
    """An images2D pinhole entry as ASTM E2807 lays it out (written with libE57Format's nodes directly):
    a PNG, imageWidth / imageHeight, focalLength and pixelWidth / pixelHeight in metres, the principal point
    in pixels, and the pose (the file-level frame from the image's)."""
    import io
    import uuid

    from PIL import Image
    from pye57 import libe57
    from scipy.spatial.transform import Rotation

    imf = e57.image_file
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    data = np.frombuffer(buf.getvalue(), np.uint8)
    node = libe57.StructureNode(imf)
    node.set("guid", libe57.StringNode(imf, "{%s}" % uuid.uuid4()))
    node.set("associatedData3DGuid", libe57.StringNode(imf, scan_guid))
    pose, rot, trans = libe57.StructureNode(imf), libe57.StructureNode(imf), libe57.StructureNode(imf)
    qx, qy, qz, qw = Rotation.from_matrix(world_from_image[:3, :3]).as_quat()
    for key, val in zip("wxyz", (qw, qx, qy, qz)):
        rot.set(key, libe57.FloatNode(imf, float(val)))
    for key, val in zip("xyz", world_from_image[:3, 3]):
        trans.set(key, libe57.FloatNode(imf, float(val)))
    pose.set("rotation", rot)
    pose.set("translation", trans)
    node.set("pose", pose)
    rep = libe57.StructureNode(imf)
    blob = libe57.BlobNode(imf, len(data))
    rep.set("pngImage", blob)
    rep.set("imageWidth", libe57.IntegerNode(imf, rgb.shape[1]))
    rep.set("imageHeight", libe57.IntegerNode(imf, rgb.shape[0]))
    rep.set("focalLength", libe57.FloatNode(imf, f_px * pixel_m))
    rep.set("pixelWidth", libe57.FloatNode(imf, pixel_m))
    rep.set("pixelHeight", libe57.FloatNode(imf, pixel_m))
    rep.set("principalPointX", libe57.FloatNode(imf, float(cx)))
    rep.set("principalPointY", libe57.FloatNode(imf, float(cy)))
    node.set("pinholeRepresentation", rep)
    e57.root["images2D"].append(node)
    blob.write(data, 0, len(data))


def test_pinhole_images_colour_the_scan_where_the_standard_puts_them(tmp_path):
    """A scanner whose colour comes from six pinhole images taken 12 cm beside it, turned 20 degrees against
    the scan, each image in E57's image frame (x right, y up, looking along -z): every point of the panorama
    must get the colour the images saw at that point (the colour encodes where in the world it is)."""
    import pye57
    from scipy.spatial.transform import Rotation

    centre, radius = np.array([2.0, 1.0, 1.3]), 3.0

    def colour_at(world):  # a colour that says where a point of the 3 m sphere is
        return np.clip(127.5 + 42 * (world - centre), 0, 255).astype(np.uint8)

    rng = np.random.default_rng(1)
    d = rng.normal(size=(200000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    world_from_scan = level_pose(*centre, math.radians(35))
    scan_pts = d * radius  # the sphere in the scan's frame (a sphere about its centre, any rotation)
    path = tmp_path / "site.e57"
    f = pye57.E57(str(path), mode="w")
    qx, qy, qz, qw = Rotation.from_matrix(world_from_scan[:3, :3]).as_quat()
    f.write_scan_raw({"cartesianX": scan_pts[:, 0], "cartesianY": scan_pts[:, 1], "cartesianZ": scan_pts[:, 2]},
                     name="station", rotation=np.array([qw, qx, qy, qz]), translation=centre)
    guid = f.data3d[0]["guid"].value()
    size, f_px = 96, 96 / 2 / math.tan(math.radians(50))  # 100 degrees: the six overlap
    camera = centre + np.array([0.12, -0.05, 0.02])
    rig = Rotation.from_euler("z", 55, degrees=True).as_matrix()
    looks = [Rotation.from_euler("y", a, degrees=True).as_matrix() for a in (0, 90, 180, 270)] + \
        [Rotation.from_euler("x", a, degrees=True).as_matrix() for a in (90, -90)]
    col, row = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    for look in looks:
        world_from_image = np.eye(4)
        world_from_image[:3, :3], world_from_image[:3, 3] = rig @ look, camera
        # the image frame looks along -z with y up: pixel (col, row) is the direction
        # ((col - cx) / f, -(row - cy) / f, -1)
        ray = np.stack([(col - size / 2) / f_px, -(row - size / 2) / f_px, -np.ones_like(col)], -1).reshape(-1, 3)
        ray = ray @ world_from_image[:3, :3].T
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        oc = camera - centre  # where the ray from the camera meets the sphere
        b = ray @ oc
        t = -b + np.sqrt(b * b - (oc @ oc - radius ** 2))
        image = colour_at(camera + ray * t[:, None]).reshape(size, size, 3)
        _write_pinhole_image(f, guid, image, world_from_image, f_px, size / 2, size / 2)
    f.close()
    assert main(["capture", "import", "e57", str(path), "-o", str(tmp_path / "cap"), "--width", "256"]) == 0
    cap = formats.read_capture(tmp_path / "cap")
    scan = cap["scans"][0]
    rgb = formats.read_rgb(tmp_path / "cap" / scan["rgb"]).reshape(-1, 3).astype(float)
    rng_m = formats.read_depth_png(tmp_path / "cap" / scan["depth"]).reshape(-1)
    from scanbot.geometry import pixel_rays
    ok = rng_m > 0
    assert ok.mean() > 0.9  # random points: a few pixels near the poles get none
    world = (pixel_rays(256, 128).reshape(-1, 3)[ok] * rng_m[ok, None]) @ world_from_scan[:3, :3].T + centre
    err = np.abs(rgb[ok] - colour_at(world)).max(axis=1)
    assert np.median(err) <= 1 and np.percentile(err, 99) <= 3  # 8-bit rounding and bilinear sampling


def test_colmap_model_of_cube_faces_round_trips_and_reprojects(run, tmp_path):
    run_dir, poses, _ = run
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)  # what scan s0's 2 m range sees
    sphere.apply_translation(poses["s0"][:3, 3])
    sphere.visual.vertex_colors = np.tile([10, 200, 30, 255], (len(sphere.vertices), 1))
    sphere.export(run_dir / formats.RUN_RECON / formats.MESH_PLY)
    out = tmp_path / "colmap"
    assert main(["export", "colmap", str(run_dir), "-o", str(out)]) == 0
    cams, images, points = _read_colmap_text(out)
    assert len(cams) == 6  # one per face: the rig's sensors
    (model, w, h, (fx, fy, cx, cy)), = set((m, w, h, tuple(p)) for m, w, h, p in cams.values())
    assert model == "PINHOLE" and w == h == W // 4 and fx == fy == cx == cy == w / 2  # 90 degrees
    assert len(images) == 12 and all((out / "images" / im["name"]).is_file() for im in images.values())
    axes = set()
    for im in images.values():
        r = _quat_to_matrix(im["q"])
        sid = im["name"].split("_face")[0]
        world_from_face = np.eye(4)
        world_from_face[:3, :3], world_from_face[:3, 3] = r.T, -r.T @ im["t"]
        # the face camera sits at the scan, looking along one of the scan's six axes, level faces upright
        assert np.allclose(world_from_face[:3, 3], poses[sid][:3, 3], atol=1e-9)
        fwd_in_cam = poses[sid][:3, :3].T @ world_from_face[:3, 2]
        assert np.allclose(np.abs(fwd_in_cam).max(), 1.0, atol=1e-9)
        axes.add((sid, tuple(np.rint(fwd_in_cam).astype(int))))
    assert len(axes) == 12
    assert len(points) > 100
    for pid, (xyz, track) in points.items():
        for iid, idx in track:
            im = images[iid]
            p = _quat_to_matrix(im["q"]) @ xyz + im["t"]
            x, y, point_id = im["points2d"][idx]
            assert point_id == pid and p[2] > 0
            assert np.allclose([fx * p[0] / p[2] + cx, fy * p[1] / p[2] + cy], [x, y], atol=1e-6)


def test_colmap_binary_model_reads_back_in_pycolmap_with_the_text_models_poses(run, tmp_path):
    import pycolmap

    run_dir, poses, _ = run
    text, binary = tmp_path / "text", tmp_path / "binary"
    assert main(["export", "colmap", str(run_dir), "-o", str(text)]) == 0
    assert main(["export", "colmap", str(run_dir), "-o", str(binary), "--binary"]) == 0
    assert {p.name for p in binary.glob("*.bin")} >= {"cameras.bin", "images.bin", "points3D.bin", "rigs.bin",
                                                        "frames.bin"}
    _, images, points = _read_colmap_text(text)
    model = pycolmap.Reconstruction(str(binary))
    assert model.num_images() == len(images) == 12 and model.num_frames() == 2 and model.num_rigs() == 1
    assert model.num_points3D() == len(points)
    for iid, im in images.items():
        back = model.image(iid)
        assert back.name == im["name"]
        r = _quat_to_matrix(im["q"])
        face_from_world = back.cam_from_world().matrix()
        assert np.allclose(face_from_world[:, :3], r, atol=1e-9) and np.allclose(face_from_world[:, 3], im["t"], atol=1e-9)
        # the face's pose also follows from its frame: sensor_from_rig x rig_from_world
        sid = im["name"].split("_face")[0]
        world_from_face = np.eye(4)
        world_from_face[:3, :] = pycolmap.Rigid3d(pycolmap.Rotation3d(r), im["t"]).inverse().matrix()
        assert np.allclose(world_from_face[:3, 3], poses[sid][:3, 3], atol=1e-9)


def test_e57_export_embeds_each_panorama_as_a_spherical_image(run, tmp_path):
    import pye57

    from scanbot.capture.importers.e57 import spherical_images

    run_dir, _, _ = run
    cap = run_dir / formats.RUN_CAPTURES
    doc = formats.read_capture(cap)
    pano = np.zeros((H, W, 3), np.uint8)
    pano[:, : W // 2] = (250, 20, 20)  # left half red, right half blue
    pano[:, W // 2:] = (20, 20, 250)
    formats.write_rgb(cap / doc["scans"][0]["rgb"], pano)
    out = tmp_path / "s.e57"
    assert main(["export", "e57", str(run_dir), "-o", str(out)]) == 0
    e57 = pye57.E57(str(out))
    images = spherical_images(e57)
    guid0 = e57.data3d[0]["guid"].value()
    assert len(images) == 2 and images[guid0].shape == (H, W, 3)
    assert images[guid0][:, :4, 0].mean() > 200 and images[guid0][:, -4:, 2].mean() > 200
    sph = e57.root["images2D"][0]["sphericalRepresentation"]
    assert sph["imageWidth"].value() == W and sph["pixelWidth"].value() == pytest.approx(2 * math.pi / W)


def test_a_file_that_is_not_e57_is_a_one_line_error(tmp_path, capfd):
    bad = tmp_path / "bad.e57"
    bad.write_bytes(b"not an e57 file at all")
    assert main(["capture", "import", "e57", str(bad), "-o", str(tmp_path / "cap")]) == 2
    err = capfd.readouterr().err
    assert "is not an E57 file" in err and len(err.strip().splitlines()) == 1
