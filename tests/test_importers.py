"""Real capture layouts, made by hand from a rendered box room, come back with the same geometry."""

import json

import numpy as np
import pytest
from PIL import Image

from scanbot import formats
from scanbot.capture.importers import generic, s2d3ds, structured3d, write_import
from scanbot.capture.render import Renderer
from scanbot.cli import main
from scanbot.errors import ScanbotError
from scanbot.geometry import level_pose, pixel_rays
from test_capture import box_scene, distance_to_box

W, H = 128, 64
POSES = [level_pose(1.2, 1.0, 1.5, np.radians(20)), level_pose(2.8, 2.0, 1.4, np.radians(-110))]


@pytest.fixture(scope="module")
def renders():
    r = Renderer(box_scene())
    return [r.render(p, W, H)[:2] for p in POSES]


def check_geometry(folder, true_poses):
    cap = formats.read_capture(folder)
    assert len(cap["scans"]) == len(true_poses)
    for scan, true in zip(cap["scans"], true_poses):
        pose = np.array(scan["world_from_cam_prior"])
        assert np.allclose(pose, true, atol=1e-6)
        depth = formats.read_depth_png(folder / scan["depth"])
        ok = depth.ravel() > 0
        assert ok.mean() > 0.99
        pts = depth.reshape(-1, 1)[ok] * pixel_rays(W, H).reshape(-1, 3)[ok] @ pose[:3, :3].T + pose[:3, 3]
        assert distance_to_box(pts).max() < 0.003   # 1/512 m and 1 mm quantisation


def rt_as_2d3ds_writes_it(world_from_cam):
    """camera_rt_matrix as the 2D-3D-S README defines it (not the importer's inverse): world -> camera in
    the OpenCV frame, rows = the camera's x right, y down, z forward (the panorama's centre) in world
    coordinates, t = -R c."""
    forward, left, up = world_from_cam[:3, 0], world_from_cam[:3, 1], world_from_cam[:3, 2]
    r = np.stack([-left, -up, forward])
    return np.hstack([r, (-r @ world_from_cam[:3, 3])[:, None]])


def test_2d3ds_single_and_double_underscores(tmp_path, renders):
    src = tmp_path / "pano"
    for sub in ("rgb", "depth", "pose"):
        (src / sub).mkdir(parents=True)
    names = ["camera_abc_office_1_frame_equirectangular_domain_{}",
             "camera_def__office_1__frame_equirectangular__domain_{}"]
    for name, (rgb, rng_m), pose in zip(names, renders, POSES):
        Image.fromarray(rgb).save(src / "rgb" / (name.format("rgb") + ".png"))
        raw = np.rint(rng_m * 512).astype(np.uint16)
        raw[0, 0] = 65535  # a missing return
        Image.fromarray(raw).save(src / "depth" / (name.format("depth") + ".png"))
        (src / "pose" / (name.format("pose") + ".json")).write_text(json.dumps(
            {"camera_rt_matrix": rt_as_2d3ds_writes_it(pose).tolist(), "camera_location": pose[:3, 3].tolist()}))
    path, skipped = write_import(s2d3ds.scan_folder(src), tmp_path / "cap", {"kind": "2d3ds"})
    assert skipped == []
    check_geometry(tmp_path / "cap", POSES)
    first = formats.read_depth_png(tmp_path / "cap" / formats.read_capture(tmp_path / "cap")["scans"][0]["depth"])
    assert first[0, 0] == 0.0   # 65535 became "no return"


def test_structured3d(tmp_path, renders):
    poses = [level_pose(*p[:3, 3]) for p in POSES]  # Structured3D panoramas are axis-aligned
    r = Renderer(box_scene())
    for k, pose in enumerate(poses):
        rgb, rng_m, _ = r.render(pose, W, H)
        pano = tmp_path / "scene_00001" / "2D_rendering" / f"{100 + k}" / "panorama"
        (pano / "full").mkdir(parents=True)
        Image.fromarray(rgb).save(pano / "full" / "rgb_rawlight.png")
        Image.fromarray(np.rint(rng_m * 1000).astype(np.uint16)).save(pano / "full" / "depth.png")
        (pano / "camera_xyz.txt").write_text(" ".join(f"{v * 1000:.3f}" for v in pose[:3, 3]))
    write_import(structured3d.scan_folder(tmp_path / "scene_00001"), tmp_path / "cap", {"kind": "structured3d"})
    check_geometry(tmp_path / "cap", poses)


def test_generic_keeps_good_scans_and_names_the_bad(tmp_path, renders):
    src = tmp_path / "g"
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir()
    for name, (rgb, rng_m) in zip(("a", "b"), renders):
        Image.fromarray(rgb).save(src / "rgb" / f"{name}.png")
        depth = np.rint(rng_m * 1000).astype(np.uint16)
        if name == "b":
            depth = depth[:, : W // 2]  # a depth image of another size than its colour image
        Image.fromarray(depth).save(src / "depth" / f"{name}.png")
    Image.fromarray(renders[0][0]).save(src / "rgb" / "c.png")  # no depth at all
    poses = {"a": POSES[0].tolist(), "b": POSES[1].tolist(), "c": POSES[1].tolist()}
    (src / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(ScanbotError, match="--depth-unit"):
        generic.scan_folder(src, None)
    path, skipped = write_import(generic.scan_folder(src, 0.001), tmp_path / "cap", {"kind": "generic"})
    assert len(skipped) == 2
    assert any("b.png" in s and "64x64" in s for s in skipped) and any("c.png" in s for s in skipped)
    check_geometry(tmp_path / "cap", POSES[:1])


def test_import_cli(tmp_path, renders, capsys):
    src = tmp_path / "g"
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir()
    Image.fromarray(renders[0][0]).save(src / "rgb" / "only.png")
    Image.fromarray(np.rint(renders[0][1] * 1000).astype(np.uint16)).save(src / "depth" / "only.png")
    assert main(["capture", "import", "generic", str(src), "-o", str(tmp_path / "c"), "--depth-unit", "0.001"]) == 0
    cap = formats.read_capture(tmp_path / "c")
    assert np.allclose(cap["scans"][0]["world_from_cam_prior"], np.eye(4))  # one scan, no poses: identity
    assert main(["capture", "import", "2d3ds", str(src), "-o", str(tmp_path / "d")]) == 2
    assert "not a 2D-3D-S" in capsys.readouterr().err


def _generic_folder(root, renders, ids):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for name in ids:
        Image.fromarray(renders[0][0]).save(root / "rgb" / f"{name}.png")
        Image.fromarray(np.rint(renders[0][1] * 1000).astype(np.uint16)).save(root / "depth" / f"{name}.png")
    return root


@pytest.mark.parametrize("text, message", [
    ('{"a": {"y": 1}, "b": {"x": 0, "y": 0}}', "scan 'a' has no x"),
    ('{"a": [[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "b": {"x": 0, "y": 0}}', "ragged"),
    ('{"a": [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "b": {"x": 0, "y": 0}}', "not a rotation"),
    ('{"a": {"x": 0, "y": 0}, "a": {"x": 1, "y": 0}}', "'a' appears twice"),
    ('{"a": {"x": "one", "y": 0}, "b": {"x": 0, "y": 0}}', "x must be a number"),
    ("a,0,0\n", "not valid JSON"),
])
def test_generic_poses_file_errors_name_the_file_and_entry(tmp_path, renders, capsys, text, message):
    src = _generic_folder(tmp_path / "g", renders, ["a", "b"])
    (src / "poses.json").write_text(text)
    assert main(["capture", "import", "generic", str(src), "-o", str(tmp_path / "c"), "--depth-unit", "0.001"]) == 2
    err = capsys.readouterr().err
    assert message in err and "poses.json" in err and len(err.strip().splitlines()) == 1


def test_ids_in_natural_order_or_the_order_files(tmp_path, renders):
    src = _generic_folder(tmp_path / "g", renders, ["scan_10", "scan_2", "scan_1"])
    (src / "poses.csv").write_text("id,x,y,z,yaw_deg\nscan_1,0,0,1,0\nscan_2,1,0,1,0\nscan_10,2,0,1,0\n")
    assert main(["capture", "import", "generic", str(src), "-o", str(tmp_path / "c"), "--depth-unit", "0.001"]) == 0
    assert [s["id"] for s in formats.read_capture(tmp_path / "c")["scans"]] == ["scan_1", "scan_2", "scan_10"]
    (tmp_path / "order.txt").write_text("# the tour\nscan_10\nscan_1\n\nscan_2\n")
    assert main(["capture", "import", "generic", str(src), "-o", str(tmp_path / "d"), "--depth-unit", "0.001",
                 "--order", str(tmp_path / "order.txt")]) == 0
    assert [s["id"] for s in formats.read_capture(tmp_path / "d")["scans"]] == ["scan_10", "scan_1", "scan_2"]
    (tmp_path / "bad.txt").write_text("scan_1\nscan_99\n")
    assert main(["capture", "import", "generic", str(src), "-o", str(tmp_path / "e"), "--depth-unit", "0.001",
                 "--order", str(tmp_path / "bad.txt")]) == 2


def test_a_2d3ds_pose_with_a_singular_rotation_skips_that_scan_with_its_reason(tmp_path, renders):
    src = tmp_path / "pano"
    for sub in ("rgb", "depth", "pose"):
        (src / sub).mkdir(parents=True)
    for k, name in enumerate(("camera_a_office_frame_equirectangular", "camera_b_office_frame_equirectangular")):
        rgb, rng_m = renders[0]
        Image.fromarray(rgb).save(src / "rgb" / f"{name}_domain_rgb.png")
        Image.fromarray(np.rint(rng_m * 512).astype(np.uint16)).save(src / "depth" / f"{name}_domain_depth.png")
        rt = rt_as_2d3ds_writes_it(POSES[0]) if k == 0 else np.zeros((3, 4))
        (src / "pose" / f"{name}_domain_pose.json").write_text(json.dumps({"camera_rt_matrix": rt.tolist()}))
    path, skipped = write_import(s2d3ds.scan_folder(src), tmp_path / "cap", {"kind": "2d3ds"})
    assert len(skipped) == 1 and "not a rotation" in skipped[0] and "camera_b" in skipped[0]


def test_e57_colours_follow_the_files_colour_limits():
    """E57 colours are integers or floats within the scan's colorLimits: 16-bit 40000 is 156 in 8 bits (not
    40000 mod 256 = 64), floats in [0, 1] reach 255; without limits, the values' own width decides."""
    from scanbot.capture.importers.e57 import to_8bit
    c16 = np.array([[40000, 0, 65535]], float)
    assert to_8bit(c16, (np.zeros(3), np.full(3, 65535.0))).tolist() == [[156, 0, 255]]
    assert to_8bit(c16, None).tolist() == [[156, 0, 255]]
    assert to_8bit(np.array([[1.0, 0.5, 0.0]]), (np.zeros(3), np.ones(3))).tolist() == [[255, 128, 0]]
    assert to_8bit(np.array([[200, 10, 0]]), None).tolist() == [[200, 10, 0]]


def test_a_library_error_inside_one_scan_skips_that_scan_with_its_reason(tmp_path):
    """An exception of another library (here OpenCV's) while one scan loads skips that scan, says why,
    and the import goes on."""
    import cv2

    from scanbot.capture.importers import RawScan

    def good():
        return np.zeros((4, 8, 3), np.uint8), np.full((4, 8), 1.5, np.float32)

    def broken():
        raise cv2.error("OpenCV(4.x) resize.cpp:4152: error: (-215:Assertion failed) !ssize.empty()")

    scans = [RawScan("a", tmp_path / "a.png", tmp_path / "a_d.png", good, np.eye(4)),
             RawScan("b", tmp_path / "b.png", tmp_path / "b_d.png", broken, np.eye(4))]
    path, skipped = write_import(scans, tmp_path / "cap", {"kind": "test"})
    doc = formats.read_capture(tmp_path / "cap")
    assert [s["id"] for s in doc["scans"]] == ["a"]
    assert len(skipped) == 1 and "scan b" in skipped[0] and "error" in skipped[0]
