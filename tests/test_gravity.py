"""Gravity from the scene's structure, against known truth: a tilted scan measures its own tilt from its
floors and walls, structure that leaves up open is said to, and the pose graph holds a long chain's tilt
to those measurements (attitude factors in the factor graph)."""

import numpy as np
from scipy.spatial.transform import Rotation

from scanbot.capture.render import Renderer
from scanbot.geometry import invert, level_pose, pose_matrix
from scanbot.recon.clouds import PLUMB_DEG, cloud_from_images, up_direction
from scanbot.recon.config import ReconConfig
from scanbot.recon.incremental import Drift, Registration
from scanbot.recon.register import PairRecord
from test_recon import H, W, room_scene


def _tilt_deg(pose: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(pose[2, 2], -1.0, 1.0))))


def test_a_tilted_scan_measures_its_tilt_from_its_floors_and_walls():
    tilt = Rotation.from_euler("xy", [1.5, -0.8], degrees=True).as_matrix()
    true = level_pose(2.0, 1.6, 1.4, 0.7)
    true[:3, :3] = true[:3, :3] @ tilt  # the camera leans 1.7 deg; its prior says it is level
    rgb, rng_m, _ = Renderer(room_scene()).render(true, W, H)
    depth = np.where(np.isfinite(rng_m), rng_m, 0).astype(np.float32)
    cloud = cloud_from_images(rgb, depth, ReconConfig(visual_check=False), up0=np.array([0.0, 0.0, 1.0]))
    up, sigma = cloud["up"][:3], float(cloud["up"][3])
    up_true = true[:3, :3].T @ [0.0, 0.0, 1.0]
    assert np.degrees(np.arccos(np.clip(up @ up_true, -1, 1))) < 0.05
    assert PLUMB_DEG <= sigma < 0.5


def test_two_parallel_walls_and_nothing_else_leave_up_open():
    rng = np.random.default_rng(0)
    normals = np.repeat([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], 2000, axis=0) + 0.01 * rng.normal(size=(4000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    assert up_direction(normals, np.array([0.0, 0.0, 1.0])) is None
    # a floor beside them pins it down
    floor = np.array([[0.0, 0.0, 1.0]]) + 0.01 * rng.normal(size=(2000, 3))
    both = np.vstack([normals, floor / np.linalg.norm(floor, axis=1, keepdims=True)])
    up, _ = up_direction(both, np.array([0.02, 0.0, 1.0]))
    assert np.degrees(np.arccos(up[2])) < 0.1


def _chain(n: int, gravity: bool):
    """A level tour of n scans in a line, each pair to the two scans before it; every pair's measured
    motion tilts by a random 0.02 deg (sigma, seeded) and states ICP's usual over-certain information
    and states it (sigma 0.02 deg, 1 mm); every scan measures up exactly, with PLUMB_DEG's sigma."""
    true = [level_pose(1.5 * k, 0.2 * np.sin(k), 1.5, 0.3 * np.sin(0.5 * k)) for k in range(n)]
    ids = [f"scan_{k:03d}" for k in range(n)]
    reg = Registration(ids, true, [1.5] * (n - 1), Drift(0.02, 0.3), ReconConfig(),
                       {k: (np.array([0.0, 0.0, 1.0]), PLUMB_DEG) for k in range(n)} if gravity else None)
    rng = np.random.default_rng(4)
    for s in range(1, n):
        for t in (s - 1, s - 2):
            if t < 0:
                continue
            tilt = Rotation.from_euler("xy", rng.normal(0.0, 0.02, 2), degrees=True).as_matrix()
            r = PairRecord(s, t, ids[s], ids[t], s - t == 1, 1.5 * (s - t), True)
            r.target_from_source = (invert(true[t]) @ true[s] @ pose_matrix(tilt, [0, 0, 0])).tolist()
            r.accepted = True
            r.information = np.diag([1 / np.radians(0.02) ** 2] * 3 + [1e6] * 3).tolist()
            reg.records[(s, t)] = r
    reg.compose()
    solution, _ = reg.final()
    return reg, solution.poses, true


def test_gravity_holds_a_long_chains_tilt():
    rms = lambda poses: float(np.sqrt(np.mean([_tilt_deg(p) ** 2 for p in poses.values()])))  # noqa: E731
    _, poses, _ = _chain(60, gravity=False)
    without = rms(poses)
    reg, poses, _ = _chain(60, gravity=True)
    with_gravity = rms(poses)
    assert with_gravity < 0.6 * without, (without, with_gravity)
    assert reg.graph_stats["gravity_factors"] == 60 and reg.graph_stats["rejected_by_gnc"] == 0
