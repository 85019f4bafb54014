"""The recon stage: ``reconstruct(capture_dir, ReconConfig, out) -> Reconstruction``.

1. clouds (cached on disk), 2. candidate pairs (consecutive + priors within a radius; line of sight
when the plan's map is known), 3. pairwise registration, 4. visual check (pycolmap), 5. the overlap
verdict (the hop rule, end to end), 6. pose graph, 7. TSDF fusion in tiles, 8. mesh.ply, poses.json,
registration.json, config.json.

Steps 1, 3, 4 and 7 are jobs of an ``Executor`` (one per scan, pair, pair and tile); they read and
write the recon folder's cache, never pass clouds or images through the executor.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from scanbot import formats
from scanbot.errors import ScanbotError
from scanbot.executor import Executor, LocalExecutor
from scanbot.geometry import invert
from scanbot.recon.clouds import CloudStore, cloud_from_images
from scanbot.recon.config import ReconConfig
from scanbot.recon.register import PairRecord, register_pair

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


@dataclass
class Reconstruction:
    out: Path
    poses: dict[int, np.ndarray]       # optimised world_from_cam of the connected scans
    records: list[PairRecord]
    verdict: dict
    timings: dict
    mesh_path: Path | None


def _map_for_plan(plan_doc: dict | None):
    """The plan's occupancy map, to test line of sight between scans (None when it cannot be read)."""
    if not plan_doc or not plan_doc.get("map"):
        return None
    from scanbot.gridmap import load_map
    try:
        return load_map(plan_doc["map"])
    except ScanbotError as exc:
        log.warning("line of sight unknown: %s", exc)
        return None


def line_of_sight(grid, a_xy, b_xy) -> bool | None:
    if grid is None:
        return None
    from scanbot.plan.visibility import segment_clear
    (ax, bx), (ay, by) = grid.world_to_cell([a_xy[0], b_xy[0]], [a_xy[1], b_xy[1]])
    if not (grid.contains(ax, ay) and grid.contains(bx, by)):
        return False
    return bool(segment_clear(grid.free, int(ax), int(ay), int(bx), int(by)))


def candidate_pairs(priors: list[np.ndarray], radius_m: float) -> list[tuple[int, int]]:
    """(source, target) with target < source: consecutive scans, and every pair within the radius."""
    pos = np.array([p[:3, 3] for p in priors])
    pairs = {(k, k - 1) for k in range(1, len(priors))}
    for s in range(len(priors)):
        d = np.linalg.norm(pos[:s] - pos[s], axis=1)
        pairs.update((s, int(t)) for t in np.flatnonzero(d <= radius_m))
    return sorted(pairs)


def _prepare_job(args) -> tuple[str, int]:
    """One scan: its cloud, its cube faces for fusion (and SIFT features for the visual check) into
    the disk cache."""
    from scanbot.recon.fuse import cube_faces

    capture_dir, scan, config, cache_dir = args
    store = CloudStore(Path(cache_dir), 1)
    rgb = formats.read_rgb(Path(capture_dir) / scan["rgb"])
    depth = formats.read_depth_png(Path(capture_dir) / scan["depth"])
    cloud = cloud_from_images(rgb, depth, config)
    store.put(scan["id"], cloud)
    store.put_faces(scan["id"], *cube_faces(rgb, depth))
    if config.visual_check:
        from scanbot.recon.visual import extract_features
        store.put_features(scan["id"], extract_features(Path(capture_dir) / scan["rgb"], config))
    return scan["id"], len(cloud["points"])


def _register_job(args) -> PairRecord:
    """One pair in a worker process: clouds come from the disk cache, not through the pipe."""
    cache_dir, s_id, t_id, prior, record, config, seed, fallback = args
    store = CloudStore(cache_dir, 2)
    return register_pair(store.get(s_id), store.get(t_id), prior, record, config, seed, fallback)


def verdict_of(records: list[PairRecord], ids: list[str], max_hop_m: float) -> tuple[dict, list[int]]:
    """The overlap check: every pair within the hop limit and in sight must be accepted, and every scan
    must register to an earlier one. Returns the verdict and the scans connected to scan 0."""
    n = len(ids)
    failed_hops = [r for r in records if r.prior_distance_m <= max_hop_m and r.line_of_sight is not False
                   and not r.accepted]
    earlier = {k: [] for k in range(n)}
    for r in records:
        if r.accepted:
            earlier[max(r.source_idx, r.target_idx)].append(min(r.source_idx, r.target_idx))
    alone = []
    for k in range(1, n):
        if not earlier[k]:
            tried = [r for r in records if k in (r.source_idx, r.target_idx) and min(r.source_idx, r.target_idx) < k]
            why = "; ".join(f"{ids[min(r.source_idx, r.target_idx)]}: {r.reason}" for r in tried[:3]) or \
                "no earlier scan was close enough to try"
            alone.append({"scan": ids[k], "why": why})
    # connected component of scan 0 over accepted pairs
    adj = {k: set() for k in range(n)}
    for r in records:
        if r.accepted:
            adj[r.source_idx].add(r.target_idx)
            adj[r.target_idx].add(r.source_idx)
    seen, todo = {0}, [0]
    while todo:
        a = todo.pop()
        for b in adj[a] - seen:
            seen.add(b)
            todo.append(b)
    connected = sorted(seen)
    verdict = {
        "all_connected": len(connected) == n and not alone,
        "hop_rule_holds": not failed_hops,
        "n_scans": n, "n_connected": len(connected),
        "not_connected": [ids[k] for k in range(n) if k not in seen],
        "registered_to_no_earlier_scan": alone,
        "hop_pairs_rejected": [{"source": r.source_id, "target": r.target_id, "distance_m": r.prior_distance_m,
                                "reason": r.reason} for r in failed_hops],
        "max_hop_m": max_hop_m,
    }
    return verdict, connected


def reconstruct(capture_dir: str | Path, config: ReconConfig, out: str | Path, plan_doc: dict | None = None,
                progress: Progress | None = None, executor: Executor | None = None) -> Reconstruction:
    """Reconstruct a capture folder into ``out``. Cloud preparation, pairwise registration, the visual
    check and fusion tiles run through ``executor`` (default: this process); poses.json is written last."""
    capture_dir, out = Path(capture_dir).resolve(), Path(out).resolve()  # jobs may run in another folder
    cap = formats.read_capture(capture_dir)
    scans = cap["scans"]
    if not scans:
        raise ScanbotError(f"capture folder {capture_dir} holds no scans")
    if plan_doc is None and (capture_dir / formats.PLAN_JSON).is_file():
        plan_doc = formats.read_plan(capture_dir / formats.PLAN_JSON)
    if plan_doc is None and cap.get("source", {}).get("plan") and Path(cap["source"]["plan"]).exists():
        plan_doc = formats.read_plan(cap["source"]["plan"])
    max_hop = config.max_hop_m or (plan_doc["params"]["max_hop_m"] if plan_doc else 2.0)
    radius = config.pair_radius_m or 2 * max_hop
    out.mkdir(parents=True, exist_ok=True)
    tick = progress or (lambda *a: None)
    timings = {}
    ids = [s["id"] for s in scans]
    priors = [np.asarray(s["world_from_cam_prior"], dtype=float) for s in scans]

    if config.priors == "visual":
        t0 = time.perf_counter()
        from scanbot.recon.visual import priors_from_features
        priors = priors_from_features(capture_dir, scans, config)
        timings["visual_priors_s"] = time.perf_counter() - t0

    ex = executor or LocalExecutor(1)

    t0 = time.perf_counter()
    store = CloudStore(out / formats.RECON_CACHE, config.cache_clouds)
    prep = [(str(capture_dir), s, config, str(store.dir)) for s in scans]
    n_points = {}
    for k, (scan_id, n) in enumerate(ex.map(_prepare_job, prep)):
        n_points[scan_id] = n
        tick("clouds", k + 1, len(scans))
    timings["clouds_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    grid = _map_for_plan(plan_doc)
    jobs = []
    for s, t in candidate_pairs(priors, radius):
        prior = invert(priors[t]) @ priors[s]
        rec = PairRecord(s, t, ids[s], ids[t], consecutive=(s - t == 1),
                         prior_distance_m=float(np.linalg.norm(priors[s][:3, 3] - priors[t][:3, 3])),
                         line_of_sight=line_of_sight(grid, priors[s][:2, 3], priors[t][:2, 3]))
        fallback = rec.consecutive or rec.prior_distance_m <= max_hop
        jobs.append((str(store.dir), ids[s], ids[t], prior, rec, config, s * 7919 + t, fallback))
    records: list[PairRecord] = []
    for k, rec in enumerate(ex.map(_register_job, jobs)):
        records.append(rec)
        tick("registration", k + 1, len(jobs))
    timings["registration_s"] = time.perf_counter() - t0

    if config.visual_check:
        t0 = time.perf_counter()
        from scanbot.recon.visual import visual_pair_job
        jobs = [(str(store.dir), r.source_id, r.target_id, config.visual_width) for r in records]
        for n, (r, matches) in enumerate(zip(records, ex.map(visual_pair_job, jobs))):
            r.visual_matches = matches
            tick("visual check", n + 1, len(records))
        timings["visual_check_s"] = time.perf_counter() - t0

    verdict, connected = verdict_of(records, ids, max_hop)

    t0 = time.perf_counter()
    from scanbot.recon.posegraph import optimise
    poses = optimise(priors, records, connected, config)
    timings["pose_graph_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    mesh_path = fuse_scans(scans, poses, store, config, out, ex, lambda d, n: tick("fusion", d, n))
    timings["fusion_s"] = time.perf_counter() - t0

    write_outputs(out, scans, poses, records, verdict, timings, config, n_points)
    return Reconstruction(out, poses, records, verdict, timings, mesh_path)


def fuse_scans(scans: list[dict], poses: dict[int, np.ndarray], store: CloudStore,
               config: ReconConfig, out: Path, executor: Executor, tick) -> Path | None:
    """Fuse the connected scans tile by tile (recon/tiles/, one job per tile) and stitch mesh.ply."""
    from scanbot.recon.fuse import fuse_tile, plan_tiles, stitch

    if not poses:
        return None
    order = sorted(poses)
    boxes = []
    for k in order:  # each scan's registered cloud, one at a time: its xy box picks the tiles it reaches
        pts = store.get(scans[k]["id"])["points"]
        w = pts @ poses[k][:3, :3].T + poses[k][:3, 3] if len(pts) else pts
        boxes.append((w[:, 0].min(), w[:, 0].max(), w[:, 1].min(), w[:, 1].max()) if len(w) else None)
    tiles = plan_tiles(boxes, config)
    tile_dir = out / formats.RECON_TILES
    tile_dir.mkdir(parents=True, exist_ok=True)
    for old in tile_dir.glob("*.npz"):  # tiles of an earlier fusion (other poses, other tiles)
        old.unlink()
    jobs = [([scans[order[i]] for i in members], [poses[order[i]] for i in members],
             str(store.dir), tile, config, str(tile_dir / f"{tile.name}.npz")) for tile, members in tiles.items()]
    paths = []
    for n, path in enumerate(executor.map(fuse_tile, jobs)):
        if path is not None:
            paths.append(path)
        tick(n + 1, len(jobs))
    import open3d as o3d
    mesh = stitch(paths)
    mesh_path = out / formats.MESH_PLY
    with formats.atomic_path(mesh_path) as tmp:
        o3d.io.write_triangle_mesh(str(tmp), mesh)
    return mesh_path


def write_outputs(out: Path, scans, poses, records, verdict, timings, config, n_points) -> None:
    pose_doc = {"format": formats.POSES_FORMAT, "scans": []}
    for k, s in enumerate(scans):
        entry = {"id": s["id"], "connected": k in poses,
                 "world_from_cam": np.round(poses.get(k, np.asarray(s["world_from_cam_prior"])), 9).tolist()}
        pose_doc["scans"].append(entry)
    reg_doc = {"format": formats.REGISTRATION_FORMAT, "verdict": verdict, "timings_s": timings,
               "points_per_scan": n_points, "pairs": [r.to_dict() for r in records]}
    formats.write_json(out / formats.REGISTRATION_JSON, reg_doc)
    formats.write_json(out / formats.RECON_CONFIG, config.to_dict())
    formats.write_json(out / formats.POSES_JSON, pose_doc)  # last: the recon is done when this exists
