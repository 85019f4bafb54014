"""The Matterport3D skybox importer against a scan folder written from the layout's own description (the
issue's face formula, MatterSim's depth_to_skybox.py), not from the importer's inverse."""

import json
import math

import numpy as np
import pytest
from PIL import Image

from scanbot import formats
from scanbot.capture.importers import matterport
from scanbot.capture.render import Renderer
from scanbot.scene.scene import scene_from_map
from scanbot.cli import main
from scanbot.geometry import level_pose, ray_to_pixel
from scanbot.synthetic import box_room


def ry(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


FLIP = np.diag([1.0, -1.0, -1.0])
UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])     # MatterSim skybox_transforms[0], y up, -z forward
DOWN = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])   # skybox_transforms[5]


def face_rotation(k):
    """camera_from_face as the layout says: sides Ry(180) Ry((k-1) 90); 0 and 5 MatterSim's, conjugated."""
    if 1 <= k <= 4:
        return ry(180) @ ry((k - 1) * 90)
    return ry(180) @ FLIP @ (UP if k == 0 else DOWN) @ FLIP


def face_dirs(w, k):
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(w) + 0.5)
    n = np.stack([(u - w / 2) / (w / 2), (v - w / 2) / (w / 2), np.ones_like(u)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return n.reshape(-1, 3) @ face_rotation(k).T


def mp_pose(x, y, z, yaw):
    """world_from_camera with camera x right, y down, z forward (the connectivity file's frame)."""
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    r = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    m = np.eye(4)
    m[:3, :3] = np.stack([r, [0, 0, -1.0], f], axis=1)
    m[:3, 3] = [x, y, z]
    return m


def cast(scene, origin, dirs):
    import open3d as o3d
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.faces.astype(np.uint32)))
    rays = np.concatenate([np.tile(origin, (len(dirs), 1)), dirs], axis=1).astype(np.float32)
    ans = rc.cast_rays(o3d.core.Tensor(rays))
    t = ans["t_hit"].numpy()
    hit = np.isfinite(t)
    rgb = np.zeros((len(dirs), 3), np.uint8)
    rgb[hit] = scene.colours_at(ans["primitive_ids"].numpy()[hit].astype(np.int64), ans["primitive_uvs"].numpy()[hit])
    return rgb, np.where(hit, t, 0.0)


def write_scan(root, scene, panos, face_px=256, depth_px=128):
    """A Matterport3D scan folder: <root>/house/matterport_skybox_images + connectivity/house_connectivity.json."""
    sky = root / "house" / "matterport_skybox_images"
    sky.mkdir(parents=True)
    entries = []
    for pano, pose in panos.items():
        strip = []
        for k in range(6):
            d_world = face_dirs(face_px, k) @ pose[:3, :3].T
            rgb, _ = cast(scene, pose[:3, 3], d_world)
            Image.fromarray(rgb.reshape(face_px, face_px, 3)).save(sky / f"{pano}_skybox{k}_sami.jpg", quality=95)
            _, rng = cast(scene, pose[:3, 3], face_dirs(depth_px, k) @ pose[:3, :3].T)
            strip.append(np.round(rng / 0.00025).astype(np.uint16).reshape(depth_px, depth_px))
        if pano != "nodepth":
            Image.fromarray(np.concatenate(strip, axis=1)).save(sky / f"{pano}_skybox_depth_small.png")
        entries.append({"image_id": pano, "pose": pose.ravel().tolist(), "included": True, "height": 1.3})
    (root / "connectivity").mkdir()
    (root / "connectivity" / "house_connectivity.json").write_text(json.dumps(entries))
    return root / "house"


@pytest.fixture(scope="module")
def room():
    return scene_from_map(box_room(5.0, 4.0, resolution_m=0.05))


def test_face_convention_points_seen_in_face_3_and_face_2(room):
    # a direction the layout puts at pixel (u, v) of face 3 (straight ahead) and of face 2 (to the left of
    # face 3, since 1 -> 2 -> 3 -> 4 turns right) comes back to that face and pixel through the panorama
    w = 256
    face, fu, fv = matterport.face_sampling(2048, 1024, w)
    for k, (u, v) in ((3, (40.5, 200.5)), (2, (128.0, 20.0)), (3, (230.0, 128.0)), (0, (60.0, 30.0))):
        n = np.array([(u - w / 2) / (w / 2), (v - w / 2) / (w / 2), 1.0])
        d_cv = face_rotation(k) @ (n / np.linalg.norm(n))
        d_cam = matterport.CV_FROM_CAM.T @ d_cv
        rows, cols = ray_to_pixel(d_cam[None], 2048, 1024)
        i, j = int(np.rint(rows[0])), int(np.rint(cols[0])) % 2048
        assert face[i, j] == k
        assert abs(fu[i, j] + 0.5 - u) < 0.6 and abs(fv[i, j] + 0.5 - v) < 0.6
    # face 3 looks along the camera's z (forward); face 2 is to the left: its centre is -x (left) in
    # Matterport's camera frame, x right
    assert np.allclose(face_rotation(3) @ [0, 0, 1], [0, 0, 1])
    assert np.allclose(face_rotation(2) @ [0, 0, 1], [-1, 0, 0], atol=1e-12)
    assert np.allclose(face_rotation(0) @ [0, 0, 1], [0, -1, 0], atol=1e-12)  # up is -y


def test_matterport_import_gives_the_geometry_of_the_house(tmp_path, room):
    poses = {"a1": mp_pose(1.5, 1.5, 1.3, math.radians(30)), "b2": mp_pose(3.5, 2.5, 1.1, math.radians(-100)),
             "nodepth": mp_pose(2.5, 2.0, 1.2, 0.0)}
    scan_dir = write_scan(tmp_path / "data", room, poses)
    out = tmp_path / "cap"
    assert main(["capture", "import", "matterport", str(scan_dir), "-o", str(out), "--width", "512"]) == 0
    doc = formats.read_capture(out)
    by_id = {s["id"]: s for s in doc["scans"]}
    assert set(by_id) == {"a1", "b2", "nodepth"} and by_id["nodepth"]["depth"] is None
    for pano in ("a1", "b2"):
        pose = np.asarray(by_id[pano]["world_from_cam_prior"])
        x, y, z = poses[pano][:3, 3]
        yaw = {"a1": math.radians(30), "b2": math.radians(-100)}[pano]
        assert np.allclose(pose, level_pose(x, y, z, yaw), atol=1e-9)  # scanbot's frame: x forward, z up
        got = formats.read_depth_png(out / by_id[pano]["depth"])
        _, truth, _ = Renderer(room).render(pose, 512, 256)
        ok = (got > 0) & np.isfinite(truth)
        assert ok.mean() > 0.95
        err = np.abs(got[ok] - truth[ok])
        # nearest depth sample of 128-px faces vs the panorama's own ray: mm on walls, more only at edges
        assert np.median(err) < 0.005 and np.mean(err < 0.05) > 0.97
        # colour: the straight-ahead pixel shows what the scene shows there
        rgb = formats.read_rgb(out / by_id[pano]["rgb"])
        want, _, _ = Renderer(room).render(pose, 512, 256)
        assert np.abs(rgb.astype(int) - want).mean() < 25


def test_matterport_bad_inputs_are_one_line_errors(tmp_path, capsys):
    sky = tmp_path / "house" / "matterport_skybox_images"
    sky.mkdir(parents=True)
    assert main(["capture", "import", "matterport", str(tmp_path / "house"), "-o", str(tmp_path / "o")]) == 2
    assert "no poses for" in capsys.readouterr().err
    (tmp_path / "connectivity").mkdir()
    conn = tmp_path / "connectivity" / "house_connectivity.json"
    for text, msg in (("{not json", "not a connectivity JSON"), ('[{"image_id": "a"}]', "needs image_id and pose"),
                      ('[{"image_id": "a", "pose": [1, 2, 3]}]', "16 numbers"),
                      ('[{"image_id": "a", "pose": [0,0,0,0, 0,0,0,0, 0,0,0,0, 0,0,0,1]}]', "not a rigid"),
                      ('[{"image_id": "a", "pose": %s}, {"image_id": "a", "pose": %s}]'
                       % (np.eye(4).ravel().tolist(), np.eye(4).ravel().tolist()), "twice")):
        conn.write_text(text)
        assert main(["capture", "import", "matterport", str(tmp_path / "house"), "-o", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert msg in err and len(err.strip().splitlines()) == 1


def test_hA3Ds_depth_band_is_the_four_side_faces():
    """HA3D's band is faces 1-4 of the range skybox side by side (its first and last face cut off), in
    8-bit 6.4 cm units without the low byte. A return at the centre of its third block (face 3, through
    which the camera looks) lands straight ahead in scanbot's panorama at (5 + 0.5) x 6.4 cm; one at the
    centre of its fourth block (face 4, a right turn on) lands to the right (-y); nothing lands above
    or below the side faces."""
    from scanbot.capture.importers.matterport import band_faces, skybox_to_equirect
    from scanbot.geometry import pixel_rays
    side = 16
    colour = [np.zeros((32, 32, 3), np.uint8)] * 6
    for block, direction in ((2, [1.0, 0.0, 0.0]), (3, [0.0, -1.0, 0.0])):
        raw = np.zeros((side, 4 * side), np.uint8)
        raw[side // 2 - 1:side // 2 + 1, block * side + side // 2 - 1:block * side + side // 2 + 1] = 5
        _, range_m = skybox_to_equirect(colour, band_faces(raw), 256)
        hit = range_m > 0
        assert hit.any() and np.allclose(range_m[hit], 5.5 * 0.064)
        mean_ray = pixel_rays(256, 128)[hit].mean(axis=0)
        assert np.allclose(mean_ray / np.linalg.norm(mean_ray), direction, atol=0.02)
    _, full = skybox_to_equirect(colour, band_faces(np.full((side, 4 * side), 7, np.uint8)), 256)
    assert (full[:10] == 0).all() and (full[-10:] == 0).all()     # the top and bottom faces: no range
    assert (full[54:74] > 0).all()                                 # the horizon: every column has range


def test_the_range_step_is_measured_from_the_values():
    from scanbot.capture.importers import range_step_m
    rng = np.random.default_rng(0)
    coarse = np.rint(rng.uniform(0.5, 6.0, (64, 128)) / 0.064) * 0.064
    assert range_step_m(coarse) == pytest.approx(0.064, abs=1e-6)
    fine = np.rint(rng.uniform(0.5, 6.0, (64, 128)) / 0.001) * 0.001
    assert range_step_m(fine) == pytest.approx(0.001, abs=1e-6)


def test_each_scan_takes_its_own_depth_band(tmp_path):
    """Two panoramas without skybox depth, each with its own HA3D depth band (5 and 9 x 6.4 cm): each
    imported scan has its own band's range, (value + 0.5) x 6.4 cm, over the side faces' rows."""
    from scanbot.capture.importers.matterport import scan_folder
    from scanbot.geometry import pixel_rays
    sky = tmp_path / "house" / "matterport_skybox_images"
    band = tmp_path / "house" / "matterport_panorama_depth"
    sky.mkdir(parents=True)
    band.mkdir()
    entries = []
    for k, (pano, value) in enumerate((("aaaa", 5), ("bbbb", 9))):
        for f in range(6):
            Image.fromarray(np.full((16, 16, 3), 40 * f, np.uint8)).save(sky / f"{pano}_skybox{f}_sami.jpg")
        Image.fromarray(np.full((16, 64, 3), value, np.uint8)).save(band / f"{pano}.png")
        pose = np.eye(4)
        pose[0, 3] = k
        entries.append({"image_id": pano, "pose": pose.ravel().tolist(), "included": True, "height": 1.5})
    conn = tmp_path / "conn.json"
    conn.write_text(json.dumps(entries))
    scans = scan_folder(tmp_path / "house", conn, width=128)
    for s, value in zip(scans, (5, 9)):
        _, rng = s.load()
        rays = pixel_rays(128, 64)   # the side faces: rays nearer the horizontal plane than the vertical
        side_share = (np.abs(rays[..., 2]) < np.maximum(np.abs(rays[..., 0]), np.abs(rays[..., 1]))).mean()
        assert np.allclose(rng[rng > 0], (value + 0.5) * 0.064)
        assert (rng > 0).mean() == pytest.approx(side_share, abs=0.01)
