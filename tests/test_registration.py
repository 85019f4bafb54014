"""Registration you can trust, against known truth: drifting chains close, coarse depth registers, a
poor prior is found by the global step, the features' vote and the cycle check reject wrong results,
and the verdict is the final graph's."""


import numpy as np
import pytest

from scanbot import formats
from scanbot.capture.capture import scan_poses
from scanbot.scene.scene import box_quads, scene_from_map, scene_from_quads
from scanbot.geometry import invert, level_pose, pose_matrix, rot_z, rotation_angle_deg
from scanbot.gridmap import FREE, OCCUPIED, GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.planner import plan
from scanbot.recon import register as register_mod
from scanbot.recon.clouds import prepare_cloud
from scanbot.recon.config import ReconConfig
from scanbot.recon.incremental import Drift, Registration, register_all
from scanbot.recon.reconstruct import reconstruct, verdict_of
from scanbot.recon.icp import ScanPrep, global_start
from scanbot.recon.register import PairRecord, register_pair
from scanbot.recon.visual import extract_features
from scanbot.synthetic import office_floor
from test_recon import room_scene, write_capture

CFG = ReconConfig(tsdf_voxel_m=0.04, tsdf_trunc_m=0.12, visual_width=512)


def drifted(true: list[np.ndarray], metres: float, degrees: float, direction=(0.8, 0.6)) -> list[np.ndarray]:
    """Priors whose error grows steadily along the tour to ``metres`` and ``degrees`` at its end."""
    n = len(true)
    out = []
    for k, t in enumerate(true):
        f = k / max(n - 1, 1)
        shift = pose_matrix(np.eye(3), [metres * f * direction[0], metres * f * direction[1], 0])
        out.append(shift @ t @ pose_matrix(rot_z(np.radians(degrees * f)), [0, 0, 0]))
    return out


def errors(rec, true):
    return [float(np.linalg.norm((invert(true[k]) @ p)[:3, 3])) for k, p in rec.poses.items()]


def wrong_kept(rec, true, limit=0.05):
    bad = []
    for r in rec.records:
        if r.accepted and not r.pruned:
            e = invert(invert(true[r.target_idx]) @ true[r.source_idx]) @ np.asarray(r.target_from_source)
            if np.linalg.norm(e[:3, 3]) > limit:
                bad.append((r.source_id, r.target_id, float(np.linalg.norm(e[:3, 3]))))
    return bad


def test_a_chain_whose_priors_drift_1_m_closes_within_2_cm(tmp_path):
    grid = office_floor(12.0, 8.0, seed=3)
    doc = formats.plan_to_dict(plan(grid, PlanConfig()))
    true = scan_poses(doc, 1.5)
    priors = drifted(true, 1.0, 3.0)
    assert np.linalg.norm(priors[-1][:3, 3] - true[-1][:3, 3]) == pytest.approx(1.0)
    folder = write_capture(tmp_path / "cap", scene_from_map(grid, seed=1, px_per_m=60), true, priors)
    rec = reconstruct(folder, CFG, tmp_path / "rec", plan_doc=doc)
    assert rec.verdict["all_connected"], rec.verdict
    assert max(errors(rec, true)) < 0.02
    assert not wrong_kept(rec, true)
    assert {r.round for r in rec.records} >= {0, 1}          # the chain first, then loop closures


def test_a_coarse_depth_capture_of_the_box_room_registers(tmp_path):
    true = [level_pose(1.0 + 1.3 * k, 1.8 + 0.3 * (k % 2), 1.5, 0.4 * k) for k in range(4)]
    rng = np.random.default_rng(7)
    priors = [true[0]] + [t @ pose_matrix(rot_z(np.radians(rng.uniform(-4, 4))), [*rng.uniform(-0.15, 0.15, 2), 0])
                          for t in true[1:]]
    folder = write_capture(tmp_path / "cap", room_scene(), true, priors, step_m=0.064)
    rec = reconstruct(folder, CFG, tmp_path / "rec")
    assert rec.verdict["all_connected"], rec.verdict
    assert max(errors(rec, true)) < 0.03
    kept = [r for r in rec.records if r.accepted and not r.pruned]
    assert all(r.noise_scale > 1 for r in kept)              # the tolerances grew with the 6.4 cm steps
    assert not wrong_kept(rec, true)


@pytest.fixture(scope="module")
def room_pair(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pair") / "cap"
    true = [level_pose(1.5, 1.6, 1.5, 0.2), level_pose(3.2, 2.3, 1.5, 1.1)]
    write_capture(folder, room_scene(), true, true)
    scans = formats.read_capture(folder)["scans"]
    clouds = [prepare_cloud(folder, s, CFG) for s in scans]
    feats = [extract_features(formats.read_rgb(folder / s["rgb"]), formats.read_depth_png(folder / s["depth"]), CFG)
             for s in scans]
    return true, clouds, feats


def test_the_global_step_finds_a_pair_from_a_start_far_off_with_features_kept_per_scan(room_pair):
    true, clouds, _ = room_pair
    truth = invert(true[0]) @ true[1]
    prior = truth @ pose_matrix(rot_z(np.radians(8.0)), [0.6, -0.4, 0.0])
    preps = (ScanPrep(clouds[1], CFG), ScanPrep(clouds[0], CFG))
    start = global_start(*preps, prior, CFG, seed=0)
    assert start is not None
    e = invert(truth) @ start
    assert np.linalg.norm(e[:3, 3]) < 0.15 and rotation_angle_deg(e[:3, :3]) < 3.0
    feats, points = preps[0].fpfh[1], np.asarray(preps[0].fpfh[0].points).copy()
    again = global_start(*preps, prior, CFG, seed=0)     # the second pair of a scan reuses its features
    assert preps[0].fpfh[1] is feats and np.allclose(again, start)
    assert np.array_equal(np.asarray(preps[0].fpfh[0].points), points)  # the scan's own stays in its frame


def test_a_pair_rotated_180_degrees_in_its_prior_is_found_by_the_global_step(room_pair):
    true, clouds, feats = room_pair
    truth = invert(true[0]) @ true[1]
    start = truth @ pose_matrix(rot_z(np.pi), [0.4, -0.3, 0.0])
    rec = register_pair(clouds[1], clouds[0], start, PairRecord(1, 0, "b", "a", True, 1.8, True), CFG,
                        trust_init=False, features=(feats[1], feats[0]))
    e = invert(truth) @ np.asarray(rec.target_from_source)
    assert rec.accepted, rec.reason
    assert rec.method.startswith("features+icp")
    assert np.linalg.norm(e[:3, 3]) < 0.02 and rotation_angle_deg(e[:3, :3]) < 0.5


def test_verified_features_reject_a_planted_wrong_icp_result(tmp_path, monkeypatch):
    # a bare box room: turned 180 degrees about its centre it is the same shape, so geometry accepts
    # the wrong answer; the texture's verified matches do not
    lx, ly, lz = 6.0, 4.0, 2.6
    scene = scene_from_quads(box_quads([lx / 2, ly / 2, lz / 2], [lx, ly, lz], np.eye(3), top=True, bottom=True),
                             seed=5, plain=False, px_per_m=60)
    true = [level_pose(2.0, 1.7, 1.3), level_pose(3.6, 2.2, 1.3, 0.5)]
    folder = write_capture(tmp_path / "cap", scene, true, true)
    scans = formats.read_capture(folder)["scans"]
    clouds = [prepare_cloud(folder, s, CFG) for s in scans]
    feats = [extract_features(formats.read_rgb(folder / s["rgb"]), formats.read_depth_png(folder / s["depth"]), CFG)
             for s in scans]
    flip = pose_matrix(rot_z(np.pi), [lx, ly, 0.0])            # the room's symmetry
    planted = invert(true[0]) @ flip @ true[1]
    monkeypatch.setattr(register_mod, "icp", lambda *a, **k: planted.copy())
    geometry_only = register_pair(clouds[1], clouds[0], planted, PairRecord(1, 0, "b", "a", True, 1.7, True), CFG,
                                  fallback=False, trust_init=False)
    assert geometry_only.accepted                              # the trap is real
    rec = register_pair(clouds[1], clouds[0], planted, PairRecord(1, 0, "b", "a", True, 1.7, True), CFG,
                        fallback=False, trust_init=False, features=(feats[1], feats[0]))
    assert not rec.accepted and "verified features contradict" in rec.reason, rec.reason


def test_a_wall_matched_through_from_its_two_sides_fails_the_back_face_test(tmp_path):
    # scans on the two sides of a 15 cm wall: moved by its thickness, the far face lies on the near one
    # and agrees with the other scan's range there; its normals face away from that scan
    true = [level_pose(1.6, 2.0, 1.5), level_pose(4.4, 2.1, 1.5, 0.3), level_pose(1.0, 1.2, 1.5, 0.8)]
    folder = write_capture(tmp_path / "cap", room_scene(divider=True), true, true)
    clouds = [prepare_cloud(folder, s, CFG) for s in formats.read_capture(folder)["scans"]]
    through = invert(true[0]) @ pose_matrix(np.eye(3), [-0.15, 0.0, 0.0]) @ true[1]
    share, _, back = register_mod.free_space_both(clouds[1], clouds[0], through, 0.03)
    assert share > CFG.min_free_space                         # the free-space test alone passes it
    assert back > CFG.max_back_facing
    _, _, right = register_mod.free_space_both(clouds[2], clouds[0], invert(true[0]) @ true[2], 0.03)
    assert right < 0.05


def test_a_translation_icp_kept_from_its_start_carries_no_information():
    # the Hessian at the result measures every axis, but ICP took x from the start (it was weak where
    # ICP ended): the factor must not claim to know x
    rng = np.random.default_rng(0)
    j = rng.normal(size=(200, 6))
    hessian = j.T @ j / 200
    full, n_full = register_mod.pair_information(hessian, np.eye(4), 0.01, 50.0, 0.1)
    kept, n_kept = register_mod.pair_information(hessian, np.eye(4), 0.01, 50.0, 0.1,
                                                 unmeasured=np.array([[1.0], [0.0], [0.0]]))
    x = np.array([0, 0, 0, 1.0, 0, 0])
    assert n_full == 0 and n_kept == 1
    assert x @ full @ x > 1e5 and abs(x @ kept @ x) < 1e-6 * (x @ full @ x)
    y = np.array([0, 0, 0, 0, 1.0, 0])
    assert y @ kept @ y > 0.1 * (y @ full @ y)                 # the other axes keep what they measure
    # an axis within 20 deg of one already left out is that one
    tilted = np.array([[np.cos(0.1)], [np.sin(0.1)], [0.0]])
    _, n = register_mod.pair_information(hessian, np.eye(4), 0.01, 50.0, 0.1,
                                         unmeasured=np.hstack([[[1.0], [0.0], [0.0]], tilted]))
    assert n == 1


def test_the_verdict_calls_no_scan_registered_that_is_off_by_more_than_twice_its_bound(tmp_path):
    # this tour puts scan 6 behind a wall from scans 1 and 3, with no map to tell line of sight: without
    # the back-face test both pairs matched the wall's two faces, GNC kept them against the right ones,
    # and scans 6-8 were 15 cm off with 0.6 cm bounds
    grid = office_floor(12.0, 8.0, seed=3)
    cfg = PlanConfig(effort="thorough", thorough_moves=0, fast_moves=0, certificate="cover")
    doc = formats.plan_to_dict(plan(grid, cfg))
    true = scan_poses(doc, 1.5)
    folder = write_capture(tmp_path / "cap", scene_from_map(grid, seed=1, px_per_m=60), true, drifted(true, 1.0, 3.0))
    rec = reconstruct(folder, CFG, tmp_path / "rec", plan_doc=doc)
    for k, s in enumerate(rec.verdict["scans"]):
        err = float(np.linalg.norm((invert(true[k]) @ rec.poses[k])[:3, 3]))
        if s["registered"]:
            assert err <= 2 * s["bound_m"] + 1e-3, (s, err)      # 1 mm: the renders' own noise
    assert not wrong_kept(rec, true)


def _record(s, t, rel, accepted=True, consecutive=None, sigma_m=0.003, sigma_deg=0.05):
    """A registered pair whose information states sigma (the pairs here are exact or planted wrong)."""
    r = PairRecord(s, t, f"scan_{s:03d}", f"scan_{t:03d}", consecutive if consecutive is not None else s - t == 1,
                   1.5, True)
    r.target_from_source = rel.tolist()
    r.accepted = True if accepted else False
    r.information = np.diag([1 / np.radians(sigma_deg) ** 2] * 3 + [1 / sigma_m ** 2] * 3).tolist()
    return r


def test_the_factor_graph_rejects_the_pair_that_disagrees_and_the_verdict_says_so():
    true = [level_pose(1.5 * k, 0.3 * k, 1.5, 0.1 * k) for k in range(4)]
    rel = lambda s, t: invert(true[t]) @ true[s]               # noqa: E731
    off = pose_matrix(np.eye(3), [0.3, 0.0, 0.0])
    reg = Registration([f"scan_{k:03d}" for k in range(4)], true, [1.5] * 3, Drift(0.02, 0.3), CFG)
    for r in (_record(1, 0, rel(1, 0)), _record(2, 1, rel(2, 1)), _record(3, 2, rel(3, 2)),
              _record(3, 0, rel(3, 0)), _record(2, 0, rel(2, 0) @ off)):
        reg.records[(r.source_idx, r.target_idx)] = r
    reg.compose()
    solution, connected = reg.final()
    bad = reg.records[(2, 0)]
    assert bad.pruned and "factor graph (GNC" in bad.reason and bad.residual_m > 0.1
    assert all(not r.pruned for k, r in reg.records.items() if k != (2, 0))
    assert connected == [0, 1, 2, 3]
    assert max(np.linalg.norm((invert(true[k]) @ solution.poses[k])[:3, 3]) for k in range(4)) < 1e-3
    v = verdict_of(list(reg.records.values()), reg.ids, 2.0, connected, solution)
    assert v["rejected_by_factor_graph"][0]["source"] == "scan_002"
    assert v["rejected_by_factor_graph"][0]["residual_m"] > 0.1
    assert v["clean"] and v["n_registered"] == 4


def test_marginals_that_gtsam_calls_indeterminate_come_from_the_dense_hessian(monkeypatch):
    """GTSAM's sparse Cholesky gave up on the demo's floor (information 1.8e3 to 4.8e12, positive definite),
    also with the weak priors of the fallback, and recon ended in a traceback. The dense fallback gives the
    covariances and joint marginals GTSAM gives where it works."""
    import gtsam

    from scanbot.recon import posegraph
    true = [level_pose(1.5 * k, 0.3 * k, 1.5, 0.1 * k) for k in range(4)]
    rel = lambda s, t: invert(true[t]) @ true[s]               # noqa: E731

    def solved():
        reg = Registration([f"scan_{k:03d}" for k in range(4)], true, [1.5] * 3, Drift(0.02, 0.3), CFG)
        for r in (_record(1, 0, rel(1, 0)), _record(2, 1, rel(2, 1), sigma_m=0.01), _record(3, 1, rel(3, 1))):
            reg.records[(r.source_idx, r.target_idx)] = r
        reg.compose()
        return reg.final()[0]

    ref = solved()
    assert not isinstance(ref.marginals, posegraph.DenseMarginals)
    real = gtsam.Marginals

    def refuse(graph, values):
        raise RuntimeError("Indeterminate linear system detected")
    monkeypatch.setattr(gtsam, "Marginals", refuse)
    dense = solved()
    monkeypatch.setattr(gtsam, "Marginals", real)
    assert isinstance(dense.marginals, posegraph.DenseMarginals)
    for k in range(4):
        assert np.allclose(dense.covariance[k], ref.covariance[k], rtol=1e-5, atol=1e-14)
    assert np.allclose(dense.relative_covariance(1, 3), ref.relative_covariance(1, 3), rtol=1e-5, atol=1e-14)
    assert dense.bound(3, relative_to=2)["position_m"] == pytest.approx(ref.bound(3, relative_to=2)["position_m"])


def test_a_wrong_pair_on_a_bridge_is_caught_by_the_odometry():
    """Scans 0-2 and 3-5 are two ladders of pairs; only one pair, 30 cm wrong, joins them (a bridge: no
    cycle of pairs checks it). The odometry between scans 2 and 3 (sigma 2 cm per axis) disagrees with
    it, so GNC rejects it, and the two halves are then held together by the odometry alone: scans 3-5
    are connected to nothing, and are not called registered."""
    true = [level_pose(1.5 * k, 0.2 * (k % 2), 1.5, 0.1 * k) for k in range(6)]
    rel = lambda s, t: invert(true[t]) @ true[s]               # noqa: E731
    reg = Registration([f"scan_{k:03d}" for k in range(6)], true, [1.0] * 5, Drift(0.02, 0.3), CFG)
    pairs = [_record(s, t, rel(s, t)) for s, t in ((1, 0), (2, 1), (2, 0), (4, 3), (5, 4), (5, 3))]
    bridge = _record(3, 2, rel(3, 2) @ pose_matrix(np.eye(3), [0.0, 0.3, 0.0]))
    for r in pairs + [bridge]:
        reg.records[(r.source_idx, r.target_idx)] = r
    reg.compose()
    solution, connected = reg.final()
    assert bridge.pruned and not any(r.pruned for r in pairs), bridge.reason
    assert connected == [0, 1, 2]
    v = verdict_of(list(reg.records.values()), reg.ids, 2.0, connected, solution)
    assert {a["scan"] for a in v["not_registered"]} == {"scan_003", "scan_004", "scan_005"}
    assert not v["clean"]


def test_a_corridor_pair_kept_from_a_start_off_along_the_corridor_is_measured_again():
    """Scans 0-3 along a corridor (x). Scan 3's pair with scan 2 fails, so round 0 leaves it where its prior
    says, 28 cm too far along x (odometry sigma 0.2 m per sqrt(m)). Round 1 registers it with scan 0 as a
    corridor pair does: x stays at the start's (the walls do not measure it), and the matches made 28 cm
    off put y 1.1 cm off too; scan 1's pair places it right. The composed poses then differ from the
    corridor pair by 28 cm along x, more than its correspondence distance, so round 2 measures it again
    from them, and it is right."""
    true = [level_pose(1.5 * k, 0.0, 1.5) for k in range(4)]
    priors = [t.copy() for t in true]
    priors[3] = pose_matrix(np.eye(3), [0.28, 0.0, 0.0]) @ true[3]
    axis = np.array([1.0, 0.0, 0.0])

    def measure(job):
        rec, start, _gate, _fallback = job
        s, t = rec.source_idx, rec.target_idx
        rel = invert(true[t]) @ true[s]
        rec.accepted, rec.noise_scale = (s, t) != (3, 2), 1.0
        if not rec.accepted:
            rec.reason = "overlap 0.10 < 0.2"
            return rec
        info = np.diag([1 / np.radians(0.05) ** 2] * 3 + [1 / 0.003 ** 2] * 3)
        if (s, t) == (3, 0):                                   # the corridor: x from the start
            slide = float(axis @ (start[:3, 3] - rel[:3, 3]))
            rel = rel.copy()
            rel[:3, 3] += slide * axis + [0.0, 0.04 * abs(slide), 0.0]
            info[3:, 3:] = np.diag([0.0, 1 / 0.006 ** 2, 1 / 0.006 ** 2])  # a GNC inlier: 1.1 cm is 1.9 sigma
            rec.degenerate_directions = 1
        rec.target_from_source, rec.information = rel.tolist(), info.tolist()
        return rec

    reg = register_all([f"scan_{k:03d}" for k in range(4)], priors, [1.5] * 3, Drift(0.2, 0.3), CFG,
                       lambda jobs: [measure(j) for j in jobs], lambda a, b: True, 2.0, 5.0)
    corridor = reg.records[(3, 0)]
    error = invert(invert(true[0]) @ true[3]) @ np.asarray(corridor.target_from_source)
    assert corridor.round == 2 and np.linalg.norm(error[:3, 3]) < 0.005, (corridor.round, error[:3, 3])
    solution, _ = reg.final()
    assert np.linalg.norm((invert(true[3]) @ solution.poses[3])[:3, 3]) < 0.002


def test_five_planted_outliers_in_a_loop_are_rejected():
    rng = np.random.default_rng(3)
    n = 24
    true = [level_pose(4.0 * np.cos(2 * np.pi * k / n), 4.0 * np.sin(2 * np.pi * k / n), 1.5, 2 * np.pi * k / n)
            for k in range(n)]
    rel = lambda s, t: invert(true[t]) @ true[s]               # noqa: E731
    reg = Registration([f"scan_{k:03d}" for k in range(n)], true, [1.05] * (n - 1), Drift(0.02, 0.3), CFG)
    keys = [(s, s - d) for s in range(1, n) for d in (1, 2) if s - d >= 0] + [(n - 1, 0), (n - 2, 0), (n - 1, 1)]
    wrong = {keys[i] for i in rng.choice(len(keys), 5, replace=False)}
    for key in keys:
        t = rel(*key)
        if key in wrong:
            t = t @ pose_matrix(rot_z(rng.uniform(-0.2, 0.2)), [*rng.uniform(-0.3, 0.3, 2), 0.0])
        reg.records[key] = _record(*key, t)
    reg.compose()
    solution, connected = reg.final()
    assert {k for k, r in reg.records.items() if r.pruned} == wrong
    assert max(np.linalg.norm((invert(true[k]) @ solution.poses[k])[:3, 3]) for k in range(n)) < 0.01


def test_a_rejected_loop_closure_that_was_a_scans_only_link_makes_the_verdict_say_so():
    true = [level_pose(1.5 * k, 0.0, 1.5) for k in range(3)]
    rel = lambda s, t: invert(true[t]) @ true[s]               # noqa: E731
    reg = Registration(["scan_000", "scan_001", "scan_002"], true, [1.5] * 2, Drift(0.02, 0.3), CFG)
    failed = _record(2, 1, rel(2, 1), accepted=False)
    failed.reason = "overlap 0.10 < 0.3"
    loop = _record(2, 0, rel(2, 0) @ pose_matrix(np.eye(3), [0.0, 0.5, 0.0]))
    for r in (_record(1, 0, rel(1, 0)), failed, loop):
        reg.records[(r.source_idx, r.target_idx)] = r
    solution, connected = reg.final()
    assert loop.pruned and connected == [0, 1]
    v = verdict_of(list(reg.records.values()), reg.ids, 2.0, connected, solution)
    assert not v["all_connected"] and v["not_connected"] == ["scan_002"]
    assert "factor graph" in v["registered_to_no_earlier_scan"][0]["why"]
    assert not v["hop_rule_holds"]                             # the failed chain pair is a hop pair
    assert [a["scan"] for a in v["not_registered"]] == ["scan_002"]


def corridor_of_identical_rooms(n_rooms: int = 6, room_m: float = 2.4, res: float = 0.05) -> GridMap:
    """A corridor along x with identical rooms on one side, doors at a regular spacing."""
    c = lambda m: int(round(m / res))                          # noqa: E731
    t = c(0.15)
    w = n_rooms * (c(room_m) + t) + t
    h = c(1.6) + c(room_m) + 3 * t
    occ = np.full((h, w), OCCUPIED, dtype=np.int8)
    occ[t:t + c(1.6), t:w - t] = FREE                           # the corridor
    y0 = 2 * t + c(1.6)
    for k in range(n_rooms):
        x0 = t + k * (c(room_m) + t)
        occ[y0:y0 + c(room_m), x0:x0 + c(room_m)] = FREE
        occ[t + c(1.6):y0, x0 + c(0.6):x0 + c(1.5)] = FREE     # the door, at the same place in every room
    return GridMap(occ, res)


def test_a_corridor_of_identical_rooms_with_priors_drifted_0_7_m_accepts_no_wrong_pair(tmp_path):
    grid = corridor_of_identical_rooms()
    doc = formats.plan_to_dict(plan(grid, PlanConfig()))
    true = scan_poses(doc, 1.5)
    priors = drifted(true, 0.7, 2.0, direction=(1.0, 0.0))    # along the corridor: towards the next room
    folder = write_capture(tmp_path / "cap", scene_from_map(grid, seed=2, px_per_m=60), true, priors)
    rec = reconstruct(folder, CFG, tmp_path / "rec", plan_doc=doc)
    assert not wrong_kept(rec, true)
    assert rec.verdict["n_connected"] >= 0.9 * len(true)
    assert max(errors(rec, true)) < 0.05
