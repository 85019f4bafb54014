"""Reconstruction against known truth: rendered box rooms with known poses."""

import json

import numpy as np
import pytest
from PIL import Image

from scanbot import formats
from scanbot.capture.render import Renderer
from scanbot.scene.scene import box_quads, scene_from_quads
from scanbot.geometry import invert, level_pose, rot_z, rotation_angle_deg
from scanbot.recon.clouds import prepare_cloud
from scanbot.recon.config import ReconConfig
from scanbot.recon.reconstruct import reconstruct
from scanbot.recon.register import PairRecord, register_pair

W, H = 512, 256
ROOM = (6.0, 4.0, 2.6)
CFG = ReconConfig(visual_check=False, tsdf_voxel_m=0.03, tsdf_trunc_m=0.09)


def room_scene(divider=False):
    lx, ly, lz = ROOM
    quads = box_quads([lx / 2, ly / 2, lz / 2], [lx, ly, lz], np.eye(3), top=True, bottom=True)
    if divider:  # a closed wall across the room at x = 3
        quads += box_quads([3.0, ly / 2, lz / 2], [0.15, ly, lz], np.eye(3), top=False)
    # a few boxes so that the room is not symmetric
    quads += box_quads([1.2, 1.0, 0.4], [0.6, 0.5, 0.8], rot_z(0.3), top=True)
    quads += box_quads([4.6, 3.0, 0.5], [0.8, 0.4, 1.0], rot_z(-0.2), top=True)
    return scene_from_quads(quads, seed=3, plain=False, px_per_m=60)


def write_capture(folder, scene, true_poses, priors, blank=(), step_m=0.0):
    """Render the scans into a capture folder (range quantised to ``step_m`` when given)."""
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    doc = formats.capture_header(W, H)
    if step_m:
        doc["depth"]["step_m"] = step_m
    r = Renderer(scene)
    for k, (t, p) in enumerate(zip(true_poses, priors)):
        rgb, rng_m, _ = r.render(t, W, H)
        depth = np.where(np.isfinite(rng_m), rng_m, 0)
        if step_m:
            depth = np.rint(depth / step_m) * step_m
        if k in blank:
            depth[:] = 0  # a scan that returned nothing
        e = formats.scan_entry(f"scan_{k:03d}", p, t)
        Image.fromarray(rgb).save(folder / e["rgb"])
        formats.write_depth_png(folder / e["depth"], depth)
        doc["scans"].append(e)
    formats.write_capture(folder, doc)
    return folder


def perturb(pose, rng, metres, degrees):
    d = np.eye(4)
    d[:3, :3] = rot_z(np.radians(degrees) * rng.choice([-1, 1]))
    v = rng.normal(size=2)
    d[:2, 3] = metres * v / np.linalg.norm(v)
    return pose @ d


@pytest.fixture(scope="module")
def room_capture(tmp_path_factory):
    folder = tmp_path_factory.mktemp("room") / "cap"
    true = [level_pose(1.0 + 1.3 * k, 1.8 + 0.3 * (k % 2), 1.5, 0.4 * k) for k in range(4)]
    rng = np.random.default_rng(7)
    priors = [true[0]] + [perturb(t, rng, 0.2, 5.0) for t in true[1:]]
    return write_capture(folder, room_scene(), true, priors), true


def test_registration_recovers_a_known_transform(room_capture):
    folder, true = room_capture
    scans = formats.read_capture(folder)["scans"]
    a, b = prepare_cloud(folder, scans[1], CFG), prepare_cloud(folder, scans[0], CFG)
    truth = invert(true[0]) @ true[1]                      # target_from_source
    known = np.eye(4)
    known[:3, :3], known[:3, 3] = rot_z(np.radians(4.0)), [0.12, -0.08, 0.0]
    rec = register_pair(a, b, truth @ known, PairRecord(1, 0, "a", "b", True, 1.3, None), CFG)
    err = invert(truth) @ np.asarray(rec.target_from_source)
    assert rec.accepted, rec.reason
    assert np.linalg.norm(err[:3, 3]) < 0.01 and rotation_angle_deg(err[:3, :3]) < 0.2
    assert rec.overlap > 0.5 and np.asarray(rec.information).shape == (6, 6)


def test_box_room_poses_after_the_pose_graph(room_capture, tmp_path):
    folder, true = room_capture
    rec = reconstruct(folder, CFG, tmp_path / "rec")
    assert rec.verdict["all_connected"], rec.verdict
    for k, t in enumerate(true):
        e = invert(t) @ rec.poses[k]
        assert np.linalg.norm(e[:3, 3]) < 0.02, (k, e[:3, 3])
        assert rotation_angle_deg(e[:3, :3]) < 0.5
    poses = formats.read_poses(tmp_path / "rec")
    assert poses["format"] == "scanbot.poses/1" and [s["id"] for s in poses["scans"]] == [f"scan_{k:03d}" for k in range(4)]
    reg = json.loads((tmp_path / "rec" / "registration.json").read_text())
    assert {"verdict", "pairs", "timings_s"} <= set(reg) and reg["pairs"][0]["target_from_source"]
    # the fused mesh lies on the true walls, boxes aside (median, one-sided: fusion can only blur outward)
    import open3d as o3d
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "rec" / "mesh.ply"))
    v = np.asarray(mesh.vertices)
    assert len(v) > 1000 and mesh.has_vertex_colors()
    lx, ly, lz = ROOM
    d = np.min(np.abs(np.stack([v[:, 0], v[:, 0] - lx, v[:, 1], v[:, 1] - ly, v[:, 2], v[:, 2] - lz], 1)), axis=1)
    assert np.median(d) < 0.01


def test_a_pair_across_a_wall_is_rejected(tmp_path):
    scene = room_scene(divider=True)
    true = [level_pose(1.5, 2.0, 1.5), level_pose(4.5, 2.0, 1.5)]
    folder = write_capture(tmp_path / "cap", scene, true, true)
    scans = formats.read_capture(folder)["scans"]
    a, b = prepare_cloud(folder, scans[1], CFG), prepare_cloud(folder, scans[0], CFG)
    rec = register_pair(a, b, invert(true[0]) @ true[1], PairRecord(1, 0, "a", "b", False, 3.0, False), CFG)
    assert not rec.accepted and rec.reason


def test_a_scan_that_registers_to_nothing_is_named(tmp_path):
    true = [level_pose(1.0 + 1.3 * k, 2.0, 1.5) for k in range(3)]
    folder = write_capture(tmp_path / "cap", room_scene(), true, true, blank=(2,))
    rec = reconstruct(folder, CFG, tmp_path / "rec")
    v = rec.verdict
    assert not v["all_connected"] and v["not_connected"] == ["scan_002"]
    assert v["registered_to_no_earlier_scan"][0]["scan"] == "scan_002"
    assert "too few points" in v["registered_to_no_earlier_scan"][0]["why"]
    assert (tmp_path / "rec" / "mesh.ply").is_file()       # the connected part is still fused
    assert sorted(rec.poses) == [0, 1]


def test_visual_check_counts_verified_matches_and_places_scans(room_capture, tmp_path):
    from dataclasses import replace

    from scanbot.recon.visual import extract_features, priors_from_features
    folder, true = room_capture
    cfg = replace(CFG, visual_check=True, visual_width=512)
    scans = formats.read_capture(folder)["scans"]
    # priors from SIFT matches lifted by the depth: the capture's own priors are not used
    feats = [extract_features(formats.read_rgb(folder / s["rgb"]), formats.read_depth_png(folder / s["depth"]), cfg)
             for s in scans]
    placed, unplaced = priors_from_features(feats, [s["id"] for s in scans], cfg.feature_tol_m, cfg.visual_min_matches)
    assert not unplaced
    for k, t in enumerate(true):
        rel_true, rel = invert(true[0]) @ t, placed[k]
        e = invert(rel_true) @ rel
        assert np.linalg.norm(e[:3, 3]) < 0.1 and rotation_angle_deg(e[:3, :3]) < 2.0
    rec = reconstruct(folder, replace(cfg, priors="visual"), tmp_path / "rec")
    assert rec.verdict["all_connected"]
    near = [r for r in rec.records if r.consecutive]
    assert all(r.visual_matches and r.visual_matches > 20 for r in near)


def test_recon_cli(room_capture, tmp_path, capsys):
    from scanbot.cli import main
    folder, _ = room_capture
    assert main(["recon", str(folder), "-o", str(tmp_path / "r"), "--no-visual", "--voxel", "0.04"]) == 0
    out = capsys.readouterr().out
    assert "verdict      clean" in out and "hop rule holds" in out
    assert main(["recon", str(folder), "-o", str(tmp_path / "r"), "--no-visual"]) == 2   # no overwrite
    assert main(["recon", str(tmp_path / "nothing"), "-o", str(tmp_path / "r2")]) == 2


def test_a_blank_corridor_pair_measures_nothing_along_its_axis_and_the_bound_says_so(tmp_path):
    """A plain corridor whose ends lie beyond the clouds' range: the walls slide on the walls along its
    axis. The pair's factor holds across the corridor, in height and in rotation, and next to nothing
    along x; in the factor graph the odometry places scan 1 along x, and its bound says so: about 1.96 x
    the odometry's 5 cm along (1, 0, 0), so it is not registered within 3 cm."""
    from scanbot.recon.incremental import Drift, Registration
    from scanbot.recon.verdict import verdict_of
    quads = box_quads([20.0, 0.75, 1.3], [40.0, 1.5, 2.6], np.eye(3), top=True, bottom=True)
    scene = scene_from_quads(quads, seed=0, plain=True, px_per_m=5)
    true = [level_pose(19.0, 0.75, 1.5), level_pose(20.5, 0.75, 1.5)]
    prior = [true[0], true[1] @ np.array([[1, 0, 0, 0.05], [0, 1, 0, -0.04], [0, 0, 1, 0.03], [0, 0, 0, 1.0]])]
    folder = write_capture(tmp_path / "cap", scene, true, prior)
    scans = formats.read_capture(folder)["scans"]
    a, b = prepare_cloud(folder, scans[1], CFG), prepare_cloud(folder, scans[0], CFG)
    rec = register_pair(a, b, invert(prior[0]) @ prior[1], PairRecord(1, 0, "a", "b", True, 1.5, True), CFG)
    assert rec.accepted, rec.reason
    assert rec.degenerate_directions == 1
    info = np.asarray(rec.information)
    cov = np.linalg.inv(info + 1e-8 * np.eye(6))[3:, 3:]
    ev, vec = np.linalg.eigh(cov)
    assert abs(vec[0, -1]) > 0.99                                # the weakest direction: the corridor's x
    assert np.sqrt(ev[-1]) > 0.5 and np.sqrt(ev[1]) < 0.01       # metres along it, millimetres across
    err = np.asarray(rec.target_from_source)[:3, 3] - (invert(true[0]) @ true[1])[:3, 3]
    assert abs(err[1]) < 0.01 and abs(err[2]) < 0.01             # across it and in height: measured
    reg = Registration(["a", "b"], prior, [1.5], Drift(0.0, 0.0, 0.05, 0.5), CFG)
    rec.source_idx, rec.target_idx = 1, 0
    reg.records[(1, 0)] = rec
    reg.compose()
    solution, connected = reg.final()
    bound = solution.bound(1)
    assert abs(bound["axis"][0]) > 0.99 and 0.08 < bound["position_m"] < 0.11   # 1.96 x 5 cm along x
    v = verdict_of([rec], ["a", "b"], 2.0, connected, solution, tolerance=(0.03, 1.0))
    assert not v["clean"] and v["not_registered"][0]["scan"] == "b"
    assert "along (1.00, 0.00, 0.00)" in v["not_registered"][0]["why"] or \
        "along (-1.00, 0.00, 0.00)" in v["not_registered"][0]["why"]
    # the command says so too: the verdict is not clean, exit code 4 (the import's default prior sigma)
    from scanbot.cli import main
    assert main(["recon", str(folder), "-o", str(tmp_path / "rec"), "--no-visual", "-q"]) == 4
    doc = json.loads((tmp_path / "rec" / "registration.json").read_text())
    assert not doc["verdict"]["clean"] and doc["verdict"]["not_registered"][0]["scan"] == "scan_001"


def test_tiled_fusion_stitches_into_the_same_mesh_as_one_volume(room_capture, tmp_path):
    """Tiles share their boundary voxels, so a floor cut into 1.5 m tiles stitches vertex for vertex
    into the mesh of one volume holding the whole room."""
    import open3d as o3d
    from dataclasses import replace

    from scanbot.recon.fuse import Fuser, estimate_block_count, stitch
    from scanbot.report.metrics import mesh_statistics

    folder, true = room_capture
    cfg = replace(CFG, tile_m=1.5)
    tiled = reconstruct(folder, cfg, tmp_path / "tiled")
    tiles = sorted((tmp_path / "tiled" / "tiles").glob("*.npz"))
    assert len(tiles) >= 12  # a 6 m x 4 m room
    scans = formats.read_capture(folder)["scans"]
    poses = tiled.poses
    one = Fuser(estimate_block_count([np.array([[0, 0, 0], [6, 4, 2.6]])], cfg) * 200, cfg)
    for k in sorted(poses):
        one.integrate(formats.read_rgb(folder / scans[k]["rgb"]), formats.read_depth_png(folder / scans[k]["depth"]),
                      poses[k])
    v, f, c = one.mesh_arrays()
    np.savez(tmp_path / "one.npz", vertices=v, triangles=f, colors=c)
    a = stitch([tmp_path / "one.npz"])
    b = o3d.io.read_triangle_mesh(str(tiled.mesh_path))
    va, vb = np.asarray(a.vertices), np.asarray(b.vertices)
    assert len(va) > 10000 and len(vb) == len(va) and len(b.triangles) == len(a.triangles)
    assert np.abs(va - vb).max() < 1e-6  # both sorted by stitch's vertex merge

    def boundary_edges(m):  # no seams: the tiled mesh has no more open edges than the one volume's
        return mesh_statistics(np.asarray(m.vertices), np.asarray(m.triangles))["boundary_edges"]
    assert boundary_edges(b) == boundary_edges(a)


def test_a_tile_that_no_surface_reaches_is_empty_not_an_error(room_capture):
    from scanbot.recon.fuse import Fuser, Tile

    folder, true = room_capture
    scan = formats.read_capture(folder)["scans"][0]
    far = Tile(9, 9, 900, 910, 900, 910)  # ~290 m away
    fuser = Fuser(1000, CFG, far)
    fuser.integrate(formats.read_rgb(folder / scan["rgb"]), formats.read_depth_png(folder / scan["depth"]), true[0])
    v, f, c = fuser.mesh_arrays()
    assert fuser.n_faces == 0 and len(v) == len(f) == len(c) == 0
