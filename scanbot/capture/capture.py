"""The capture stage: render an equirectangular RGB-D panorama at every planned scan, in tour order,
where a robot really stands (``robot_poses``: not inside furniture the map does not show).

``capture(plan_doc, scene, CaptureConfig, out) -> Path`` writes a capture folder (docs/formats.md):
``capture.json`` with the true pose of every scan (for evaluation only) and a drifting prior, and the
images in ``rgb/`` and ``depth/``.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Callable

import numpy as np

from scanbot import formats
from scanbot.capture.render import Renderer, apply_colour, apply_sensor, odometry_priors, tripod_heights
from scanbot.capture.config import CaptureConfig
from scanbot.scene.scene import Scene
from scanbot.errors import ScanbotError
from scanbot.executor import Executor, LocalExecutor
from scanbot.geometry import level_pose

log = logging.getLogger(__name__)


def scan_poses(plan_doc: dict, camera_height_m: float | list[float]) -> list[np.ndarray]:
    """world_from_cam of every viewpoint: a level camera at camera height (one for all, or one per
    scan), facing the way the robot drove in (the first one facing the next scan)."""
    vps = plan_doc["viewpoints"]
    legs = plan_doc["legs"]
    heights = camera_height_m if isinstance(camera_height_m, list) else [camera_height_m] * len(vps)
    poses = []
    for k, v in enumerate(vps):
        if k > 0 and len(legs[k - 1]["path"]) >= 2:
            a, b = np.asarray(legs[k - 1]["path"][-2]), np.asarray(legs[k - 1]["path"][-1])
        elif k + 1 < len(vps):
            a, b = np.array([v["x"], v["y"]]), np.array([vps[k + 1]["x"], vps[k + 1]["y"]])
        else:
            a, b = np.zeros(2), np.array([1.0, 0.0])
        yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if np.any(b != a) else 0.0
        poses.append(level_pose(v["x"], v["y"], heights[k], yaw))
    return poses


def robot_poses(plan_doc: dict, scene: Scene | str | Path, poses: list[np.ndarray],
                start_xy_m: tuple[float, float] | None = None) -> tuple[list[np.ndarray], list[float]]:
    """Where a robot really takes the scans of ``poses`` (the planned ones) in ``scene``: a planned pose
    that obstacles the map does not show (``slicer.compare_maps``' missing obstacles, the scene sliced
    on the plan's map) leave out of the robot's reach moves to the nearest cell the robot can drive to
    from its start (the first scan, or ``start_xy_m``): inside a cabinet it stops beside it, behind a
    cabinet that closes a doorway it stops in front. Returns the poses (height and heading kept) and how
    far each one moved (m). A plan without a map file, or a scene that agrees with the map, moves none."""
    from scipy import ndimage

    from scanbot.scene.load import load_scene
    from scanbot.scene.slicer import compare_maps, map_from_scene
    from scanbot.gridmap import OCCUPIED, GridMap, load_map
    from scanbot.plan.config import PlanConfig
    from scanbot.scene.config import SliceConfig
    from scanbot.plan.planner import working_map
    from scanbot.plan.region import FOUR, reachable_cells

    moved = [0.0] * len(poses)
    if not poses or not plan_doc.get("map"):
        return poses, moved
    if not Path(plan_doc["map"]).is_file():
        log.warning("the plan's map %s is not found: scans are taken where planned, even where the scene "
                    "has an obstacle", plan_doc["map"])
        return poses, moved
    config = PlanConfig.from_dict(plan_doc["params"])
    grid, _ = working_map(load_map(plan_doc["map"]), config)
    sc = scene if isinstance(scene, Scene) else load_scene(scene, textures=False)
    truth = map_from_scene(sc, SliceConfig(resolution_m=grid.resolution_m, robot_radius_m=config.robot_radius_m),
                           like=grid)
    missing = compare_maps(grid, truth).masks["missing_obstacles"]
    if not missing.any():
        return poses, moved
    occ = grid.occupancy.copy()
    occ[missing] = OCCUPIED
    real = GridMap(occ, grid.resolution_m, grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad)
    reach = reachable_cells(real, config.robot_radius_m)
    if not reach.any():
        return poses, moved
    labels, _ = ndimage.label(reach, structure=FOUR)
    _, (ny, nx) = ndimage.distance_transform_edt(~reach, return_indices=True)
    h, w = grid.shape

    def cell_of(x: float, y: float) -> tuple[int, int, bool]:
        """(ix, iy) of a point clamped into the map, and whether it lies inside."""
        ix, iy = (int(v) for v in grid.world_to_cell(x, y))
        return min(max(ix, 0), w - 1), min(max(iy, 0), h - 1), grid.contains(ix, iy)

    ix, iy, _ = cell_of(*(start_xy_m if start_xy_m is not None else poses[0][:2, 3]))
    region = labels == labels[ny[iy, ix], nx[iy, ix]]
    _, (ry, rx) = ndimage.distance_transform_edt(~region, return_indices=True)
    out = []
    for k, pose in enumerate(poses):
        x, y = pose[0, 3], pose[1, 3]
        ix, iy, inside = cell_of(x, y)
        if inside and region[iy, ix]:
            out.append(pose)
            continue
        cx, cy = grid.cell_to_world(rx[iy, ix], ry[iy, ix])
        p = pose.copy()
        p[0, 3], p[1, 3] = float(cx), float(cy)
        moved[k] = float(np.hypot(cx - x, cy - y))
        out.append(p)
    return out, moved


def _say_moved(ids: list[str], moved: list[float]) -> None:
    far = [(i, m) for i, m in zip(ids, moved) if m > 0]
    if far:
        log.warning("%d scan(s) could not be taken where planned (an obstacle the map does not show): %s",
                    len(far), ", ".join(f"{i} {m:.2f} m away" for i, m in far))


def driven_lengths(plan_doc: dict) -> list[float]:
    """Metres of path driven from each viewpoint to the next (the plan's legs)."""
    out = []
    for leg in plan_doc["legs"][: len(plan_doc["viewpoints"]) - 1]:
        p = np.asarray(leg["path"], dtype=float)
        out.append(float(leg.get("length_m", np.hypot(*np.diff(p, axis=0).T).sum() if len(p) > 1 else 0.0)))
    return out


_RENDERERS: dict = {}


def _renderer(scene: Scene | str) -> Renderer:
    """The renderer of a scene, built once per process: a job names its scene by file, so that workers
    read it from the run folder instead of receiving it through the scheduler."""
    if isinstance(scene, Scene):
        key = ("memory", id(scene))
    else:
        path = Path(scene)
        key = (str(path.resolve()), path.stat().st_mtime_ns)
    if key not in _RENDERERS:
        from scanbot.scene.load import load_scene
        _RENDERERS.clear()  # one scene per process at a time
        sc = scene if isinstance(scene, Scene) else load_scene(scene)
        _RENDERERS[key] = (sc, Renderer(sc))  # the scene is kept so that its id is not reused
    return _RENDERERS[key][1]


def _render_job(args) -> int:
    """One panorama: render at the true pose, apply the sensor and the camera (their own seed), write both PNGs."""
    scene, k, world_from_cam, config, rgb_path, depth_path = args
    rgb, rng_m, cos = _renderer(scene).render(world_from_cam, config.width, config.height)
    rng = np.random.default_rng([config.seed, k])
    depth = apply_sensor(rng_m, cos, config, rng)
    rgb = apply_colour(rgb, config, rng)
    formats.write_rgb(Path(rgb_path), rgb)
    formats.write_depth_png(Path(depth_path), depth)
    return k


def capture(plan_doc: dict, scene: Scene | str | Path, config: CaptureConfig, out: Path, source: dict | None = None,
            progress: Callable[[int, int], None] | None = None, executor: Executor | None = None) -> Path:
    """Render every scan of a plan into ``out``. Returns the path of capture.json (written last).

    ``scene`` is a Scene or the path of a scene file; with an executor of several workers give the path
    (each worker reads it once). The sensor noise of scan k is seeded by (seed, k), so the panoramas do
    not depend on which worker renders them."""
    if not plan_doc.get("viewpoints"):
        raise ScanbotError("the plan has no viewpoints to capture")
    out = Path(out).resolve()  # jobs may run in another folder
    (out / formats.RGB_DIR).mkdir(parents=True, exist_ok=True)
    (out / formats.DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    true, moved = robot_poses(plan_doc, scene, scan_poses(plan_doc, tripod_heights(len(plan_doc["viewpoints"]), config)))
    legs_ok = len(plan_doc.get("legs", [])) >= len(true) - 1
    priors = odometry_priors(true, config, np.random.default_rng(config.seed),
                             driven_lengths(plan_doc) if legs_ok else None)
    doc = formats.capture_header(config.width, config.height)
    doc["depth"]["step_m"] = max(config.depth_step_m, formats.DEPTH_UNIT_M)
    doc["prior_drift"] = config.prior_drift()
    doc["source"] = {"kind": "rendered", "config": config.to_dict(), **(source or {})}
    entries = [formats.scan_entry(f"scan_{k:03d}", p_pose, t_pose, kind=plan_doc["viewpoints"][k].get("kind", "cover"),
                                  **({"moved_m": round(moved[k], 3)} if moved[k] else {}))
               for k, (t_pose, p_pose) in enumerate(zip(true, priors))]
    _say_moved([e["id"] for e in entries], moved)
    scene_ref = scene if isinstance(scene, Scene) else str(Path(scene).resolve())
    if isinstance(scene, Scene) and executor is not None and executor.workers > 1:
        raise ScanbotError("capture with several workers needs the scene as a file path")
    jobs = [(scene_ref, k, true[k], config, str(out / e["rgb"]), str(out / e["depth"])) for k, e in enumerate(entries)]
    ex = executor or LocalExecutor(1)
    for n, _ in enumerate(ex.map(_render_job, jobs)):
        if progress is not None:
            progress(n + 1, len(jobs))
    doc["scans"] = entries
    return formats.write_capture(out, doc)


def capture_round(plan_doc: dict, first: int, scene: str | Path, config: CaptureConfig, out: Path,
                  previous: Path, round_no: int, progress: Callable[[int, int], None] | None = None,
                  executor: Executor | None = None) -> Path:
    """A close-loop round's capture (docs/formats.md, "Rounds"): render viewpoints ``first:`` of a plan of
    every viewpoint so far; the earlier scans are the ``previous`` capture folder's, listed in this
    capture.json by their path from ``out``. The robot drives on from its last scan, so the new priors
    continue its odometry: the last scan's prior error, then the random walk over the new legs."""
    prev = formats.read_capture(previous)
    old = prev["scans"]
    if len(old) != first:
        raise ScanbotError(f"the round plan's first new viewpoint is {first}, but {previous} holds {len(old)} scans")
    vps = plan_doc["viewpoints"]
    if len(vps) <= first:
        raise ScanbotError("the round plan adds no viewpoint")
    out = Path(out).resolve()
    (out / formats.RGB_DIR).mkdir(parents=True, exist_ok=True)
    (out / formats.DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    heights = tripod_heights(len(vps), config)
    true_all = scan_poses(plan_doc, heights)
    last_true = np.asarray(old[-1].get("world_from_cam_true", old[-1]["world_from_cam_prior"]), dtype=float)
    true_new, moved = robot_poses(plan_doc, scene, true_all[first:], start_xy_m=tuple(last_true[:2, 3]))
    true_all = true_all[:first] + true_new
    last_prior = np.asarray(old[-1]["world_from_cam_prior"], dtype=float)
    walk = odometry_priors([last_true] + true_all[first:], config, np.random.default_rng([config.seed, 7919, round_no]),
                           driven_lengths(plan_doc)[first - 1:])
    error = last_prior @ np.linalg.inv(last_true)  # the drift the robot has when it starts the round
    entries = _earlier_scans(old, previous, out)
    jobs = []
    for k in range(first, len(vps)):
        e = formats.scan_entry(f"scan_{k:03d}", error @ walk[k - first + 1], true_all[k], kind=vps[k].get("kind", "cover"))
        e["round"] = round_no
        if moved[k - first]:
            e["moved_m"] = round(moved[k - first], 3)
        entries.append(e)
        jobs.append((str(Path(scene).resolve()), k, true_all[k], config, str(out / e["rgb"]), str(out / e["depth"])))
    _say_moved([e["id"] for e in entries[first:]], moved)
    ex = executor or LocalExecutor(1)
    for n, _ in enumerate(ex.map(_render_job, jobs)):
        if progress is not None:
            progress(n + 1, len(jobs))
    doc = {k: v for k, v in prev.items() if k != "scans"}
    doc["source"] = {**prev.get("source", {}), "round": round_no, "previous": str(Path(previous).resolve())}
    doc["scans"] = entries
    return formats.write_capture(out, doc)


def _earlier_scans(old: list[dict], previous: Path, out: Path) -> list[dict]:
    """The earlier scans' entries for a round's capture.json in ``out``: their files by their path from
    there (nothing is copied)."""
    import os

    entries = []
    for s in old:
        e = dict(s)
        for key in ("rgb", "depth"):
            if e.get(key):
                e[key] = os.path.relpath((Path(previous).resolve() / s[key]), out)
        entries.append(e)
    return entries


def merge_capture(plan_doc: dict, first: int, taken: Path, out: Path, previous: Path, round_no: int) -> Path:
    """A round's capture from scans taken on site (``scanbot merge``; docs/formats.md, "Rounds"): the
    ``taken`` capture folder holds the new scans of a round plan (viewpoints ``first:``), in its order;
    they become scan_<k> of this capture.json, their files linked (or copied) into ``out``, and the
    earlier scans are the ``previous`` capture folder's, by their path from ``out``. The camera and depth
    encoding must be the earlier scans'."""
    import os
    import shutil

    prev = formats.read_capture(previous)
    new = formats.read_capture(taken)
    old = prev["scans"]
    if len(old) != first:
        raise ScanbotError(f"the round plan's first new viewpoint is {first}, but {previous} holds {len(old)} scans")
    vps = plan_doc["viewpoints"]
    if len(new["scans"]) != len(vps) - first:
        raise ScanbotError(f"the round plans {len(vps) - first} new scan(s), but {taken} holds {len(new['scans'])}: "
                           "take one scan per waypoint of its waypoints.yaml, in that order")
    for key in ("camera", "depth"):
        if new.get(key) != prev.get(key):
            raise ScanbotError(f"{taken}: its {key} ({new.get(key)}) is not the earlier scans' ({prev.get(key)}); "
                               "import it with the same settings")
    out = Path(out).resolve()
    for d in (formats.RGB_DIR, formats.DEPTH_DIR):
        (out / d).mkdir(parents=True, exist_ok=True)
    entries = _earlier_scans(old, previous, out)
    far = []
    for k, s in zip(range(first, len(vps)), new["scans"]):
        extra = {key: v for key, v in s.items() if key not in ("id", "rgb", "depth", "world_from_cam_prior")}
        e = formats.scan_entry(f"scan_{k:03d}", np.asarray(s["world_from_cam_prior"], dtype=float), **extra)
        e.update(round=round_no, kind=vps[k].get("kind", "cover"), taken_as=s["id"])
        for key in ("rgb", "depth"):
            if s.get(key) is None:
                e[key] = None
                continue
            src, dst = Path(taken).resolve() / s[key], out / e[key]
            try:
                os.link(src, dst)
            except OSError:  # another file system
                shutil.copy2(src, dst)
        d = float(np.hypot(e["world_from_cam_prior"][0][3] - vps[k]["x"], e["world_from_cam_prior"][1][3] - vps[k]["y"]))
        if d > plan_doc["params"]["max_hop_m"]:
            far.append(f"scan_{k:03d} ({s['id']}) {d:.2f} m")
        entries.append(e)
    if far:
        log.warning("%d merged scan(s) stand further than the hop limit from their waypoint, by their priors: %s "
                    "(taken in another order?)", len(far), ", ".join(far))
    doc = {key: v for key, v in prev.items() if key != "scans"}
    doc["source"] = {**prev.get("source", {}), "round": round_no, "previous": str(Path(previous).resolve()),
                     "taken": str(Path(taken).resolve())}
    doc["scans"] = entries
    return formats.write_capture(out, doc)
