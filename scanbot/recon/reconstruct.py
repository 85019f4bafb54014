"""The recon stage: ``reconstruct(capture_dir, ReconConfig, out) -> Reconstruction``.

1. clouds, cube faces and lifted SIFT features (cached on disk), 2. incremental registration
(``incremental``: the tour's chain, composed poses, loop-closure rounds with the cycle check; line of
sight when the plan's map is known), 3. the final pose graph and the overlap verdict from its edges
(the hop rule, end to end), 4. TSDF fusion in tiles, 5. mesh.ply, poses.json, registration.json,
config.json.

Steps 1, 2 and 4 are jobs of an ``Executor`` (one per scan, pair and tile); they read and write the
recon folder's cache, never pass clouds or images through the executor.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from scanbot import formats
from scanbot.errors import ScanbotError
from scanbot.executor import Executor, LocalExecutor
from scanbot.recon.clouds import CloudStore, cloud_from_images
from scanbot.recon.config import ReconConfig
from scanbot.recon.icp import ScanPrep
from scanbot.recon.register import PairRecord, register_pair
from scanbot.recon.verdict import verdict_of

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


def hop_rule_of_plan(plan_doc: dict | None, max_hop_m: float):
    """The plan's hop rule (plan/hop.py) on the map the plan was made on (cleaned as the plan says),
    to test line of sight between scans; None when there is no plan or its map cannot be read."""
    if not plan_doc or not plan_doc.get("map"):
        return None
    from scanbot.gridmap import load_map
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.hop import HopRule
    from scanbot.plan.planner import working_map
    try:
        grid = load_map(plan_doc["map"])
        grid, _ = working_map(grid, PlanConfig.from_dict(plan_doc.get("params") or {}))
    except ScanbotError as exc:
        log.warning("line of sight unknown: %s", exc)
        return None
    return HopRule.of_grid(grid, max_hop_m)


def hop_and_pair_radius(config: ReconConfig, plan_doc: dict | None) -> tuple[float, float]:
    """(hop limit, pair radius) in metres: the config's, else the plan's hop limit (2 m without a plan)
    and twice it."""
    max_hop = config.max_hop_m or (plan_doc["params"]["max_hop_m"] if plan_doc else 2.0)
    return max_hop, config.pair_radius_m or 2 * max_hop


def line_of_sight(rule, a_xy, b_xy) -> bool | None:
    """In sight on the plan's map; None when there is no map (nothing is known)."""
    return None if rule is None else rule.in_sight_xy(a_xy, b_xy)


def _prepare_job(args) -> tuple[str, int, float, list | None]:
    """One scan: its cloud, its cube faces for fusion and its lifted SIFT features into the disk cache.
    Returns its id, point count, surface noise and measured up direction ([x, y, z, sigma deg] or None)."""
    from scanbot.cubefaces import cube_faces

    capture_dir, scan, config, cache_dir, step_m, up0 = args
    store = CloudStore(Path(cache_dir), 1)
    rgb = formats.read_rgb(Path(capture_dir) / scan["rgb"])
    depth = formats.read_depth_png(Path(capture_dir) / scan["depth"])
    cloud = cloud_from_images(rgb, depth, config, step_m, up0)
    store.put(scan["id"], cloud)
    store.put_faces(scan["id"], *cube_faces(rgb, depth))
    if config.visual_check:
        from scanbot.recon.clouds import smooth_steps
        from scanbot.recon.visual import extract_features
        store.put_features(scan["id"], extract_features(rgb, smooth_steps(depth, step_m), config))
    up = cloud["up"]
    return (scan["id"], len(cloud["points"]), float(cloud["noise_m"]),
            [round(float(v), 7) for v in up] if np.isfinite(up).all() else None)


_WORKER_STORE: list[CloudStore] = []
"""Per process, for the last cache folder only: the clouds, features and KD-trees of the scans its last
pairs used (a round's pairs come in runs that share their source scan and its neighbours)."""


def _register_job(args) -> PairRecord:
    """One pair in a worker process: clouds and features come from the disk cache, not through the pipe."""
    cache_dir, s_id, t_id, start, record, config, seed, fallback, gate, step_m = args
    if not _WORKER_STORE or _WORKER_STORE[0].dir != Path(cache_dir):
        _WORKER_STORE[:] = [CloudStore(Path(cache_dir), config.cache_clouds)]
    store = _WORKER_STORE[0]
    feats = (store.get_features(s_id), store.get_features(t_id)) if config.visual_check else None
    return register_pair(store.get(s_id), store.get(t_id), start, record, config, seed, fallback, gate=gate,
                         trust_init=gate is not None, features=feats, step_m=step_m,
                         trees=(store.tree(s_id), store.tree(t_id)),
                         preps=tuple(store.derived(i, f"prep {config.icp_voxels_m} {config.normal_offset_m} "
                                                      f"{config.fpfh_voxel_m}", lambda cloud: ScanPrep(cloud, config))
                                     for i in (s_id, t_id)))


def plan_hop_pairs(plan_doc: dict | None, n: int, rule) -> dict[tuple[int, int], float]:
    """The pairs the plan's hop rule speaks of: viewpoints within the hop limit and in sight on the map,
    {(later, earlier): distance}; empty when the capture is not the plan's tour or there is no map."""
    vps = (plan_doc or {}).get("viewpoints") or []
    if len(vps) != n or rule is None:
        return {}
    return rule.pairs_xy(np.array([[v["x"], v["y"]] for v in vps], dtype=float))


@dataclass
class Previous:
    """What an earlier recon of some of the same scans left to reuse: their prepared clouds (cache
    files) and every pair registered among them (docs/formats.md, "Rounds")."""
    folder: Path
    ids: set[str]
    records: list[PairRecord]
    n_points: dict
    noise: dict
    up: dict


def previous_recon(folder: str | Path | None, scans: list[dict], capture_dir: Path, config: ReconConfig) -> Previous | None:
    """The reusable part of the recon in ``folder``: the scans of it whose images are the same files as
    this capture's, made with the same settings; None when nothing can be reused."""
    if folder is None:
        return None
    folder = Path(folder)
    try:
        reg = formats.read_registration(folder)
        old = ReconConfig.from_dict(json.loads((folder / formats.RECON_CONFIG).read_text()),
                                    str(folder / formats.RECON_CONFIG))
    except (OSError, json.JSONDecodeError, ScanbotError) as exc:
        log.info("recon %s cannot be reused: %s", folder, exc)
        return None
    if old != config:
        log.info("recon %s was made with other settings: nothing reused", folder)
        return None
    old_cap = reg.get("capture_images", {})
    same = {s["id"] for s in scans
            if s["id"] in old_cap and old_cap[s["id"]] == [str((capture_dir / s[k]).resolve()) for k in ("rgb", "depth")]
            and (folder / formats.RECON_CACHE / f"{s['id']}.npz").is_file()}
    if not same:
        return None
    fields = set(PairRecord.__dataclass_fields__)
    records = [PairRecord(**{k: v for k, v in p.items() if k in fields}) for p in reg.get("pairs", [])
               if p["source_id"] in same and p["target_id"] in same]
    return Previous(folder, same, records, reg.get("points_per_scan", {}), reg.get("noise_m_per_scan", {}),
                    reg.get("up_per_scan", {}))


def _reuse_cache(prev: Previous, scan_id: str, cache: Path) -> None:
    """Hard-link (or copy) a scan's prepared files from the earlier recon's cache."""
    import os
    import shutil
    src = prev.folder / formats.RECON_CACHE
    for f in src.glob(f"{scan_id}[._]*"):
        if formats.is_temp(f):
            continue
        dst = cache / f.name
        dst.unlink(missing_ok=True)
        try:
            os.link(f, dst)
        except OSError:
            shutil.copy2(f, dst)


def reconstruct(capture_dir: str | Path, config: ReconConfig, out: str | Path, plan_doc: dict | None = None,
                progress: Progress | None = None, executor: Executor | None = None,
                previous: str | Path | None = None) -> Reconstruction:
    """Reconstruct a capture folder into ``out``. Cloud preparation, pairwise registration and fusion
    tiles run through ``executor`` (default: this process); poses.json is written last.

    ``previous``: an earlier recon folder of some of the same scans (a close-loop round's): their clouds
    and the pairs among them are reused; only the new scans are prepared and only pairs with a new scan
    are registered; the pose graph and fusion are made again over all."""
    from scanbot.recon.incremental import Drift, driven_lengths, register_all

    capture_dir, out = Path(capture_dir).resolve(), Path(out).resolve()  # jobs may run in another folder
    cap = formats.read_capture(capture_dir)
    colour_only = [s["id"] for s in cap["scans"] if s["depth"] is None]
    scans = [s for s in cap["scans"] if s["depth"] is not None]
    if not cap["scans"]:
        raise ScanbotError(f"capture folder {capture_dir} holds no scans")
    if not scans:
        raise ScanbotError(f"capture folder {capture_dir}: every scan is colour-only (imported without depth); "
                           "recon needs depth")
    for scan_id in colour_only:
        log.warning("scan %s has no depth (a colour-only import): recon cannot use it", scan_id)
    if plan_doc is None and (capture_dir / formats.PLAN_JSON).is_file():
        plan_doc = formats.read_plan(capture_dir / formats.PLAN_JSON)
    if plan_doc is None and cap.get("source", {}).get("plan") and Path(cap["source"]["plan"]).exists():
        plan_doc = formats.read_plan(cap["source"]["plan"])
    max_hop, radius = hop_and_pair_radius(config, plan_doc)
    if config.priors == "visual" and not config.visual_check:
        raise ScanbotError("--priors visual needs the visual check (drop --no-visual)")
    out.mkdir(parents=True, exist_ok=True)
    tick = progress or (lambda *a: None)
    timings = {}
    ids = [s["id"] for s in scans]
    priors = [np.asarray(s["world_from_cam_prior"], dtype=float) for s in scans]
    depth_info = cap.get("depth", {})
    step_m = float(depth_info.get("step_m", depth_info.get("unit_m", formats.DEPTH_UNIT_M)))

    ex = executor or LocalExecutor(1)

    t0 = time.perf_counter()
    store = CloudStore(out / formats.RECON_CACHE, config.cache_clouds)
    prev = previous_recon(previous, scans, capture_dir, config) if config.priors == "capture" else None
    reused = sorted(prev.ids) if prev is not None else []
    n_points, noise, up = {}, {}, {}
    for scan_id in reused:
        _reuse_cache(prev, scan_id, store.dir)
        n_points[scan_id], noise[scan_id] = prev.n_points.get(scan_id), prev.noise.get(scan_id)
        up[scan_id] = prev.up.get(scan_id)
    # the search for each scan's up direction starts from its prior's (the camera's z without priors)
    up0 = {s["id"]: (np.asarray(s["world_from_cam_prior"], float)[:3, :3].T @ [0.0, 0.0, 1.0]
                     if config.priors == "capture" else np.array([0.0, 0.0, 1.0])) for s in scans}
    prep = [(str(capture_dir), s, config, str(store.dir), step_m, up0[s["id"]]) for s in scans
            if s["id"] not in set(reused)]
    for k, (scan_id, n, sigma, u) in enumerate(ex.map(_prepare_job, prep)):
        n_points[scan_id], noise[scan_id], up[scan_id] = n, round(sigma, 5), u
        tick("clouds", k + 1, len(prep))
    gravity = {k: (np.asarray(up[i][:3]), float(up[i][3])) for k, i in enumerate(ids) if up.get(i)}
    timings["clouds_s"] = time.perf_counter() - t0

    trust, unplaced = True, []
    if config.priors == "visual":
        t0 = time.perf_counter()
        from scanbot.recon.visual import priors_from_features
        priors, unplaced = priors_from_features([store.get_features(i) for i in ids], ids, config.feature_tol_m,
                                                config.visual_min_matches)
        driven = [float(np.linalg.norm(priors[k][:3, 3] - priors[k - 1][:3, 3])) for k in range(1, len(ids))]
        trust = False  # the chain is found again from the features, not gated by them
        timings["visual_priors_s"] = time.perf_counter() - t0
    else:
        driven = driven_lengths(priors, plan_doc)

    t0 = time.perf_counter()
    # line of sight needs the map frame: priors from features are in scan 0's frame
    rule = hop_rule_of_plan(plan_doc, max_hop) if config.priors == "capture" else None
    done = [0]

    def run_pairs(jobs):
        args = [(str(store.dir), rec.source_id, rec.target_id, start, rec, config,
                 rec.source_idx * 7919 + rec.target_idx, fallback, gate, step_m)
                for rec, start, gate, fallback in jobs]
        out_records = []
        for rec in ex.map(_register_job, args):
            out_records.append(rec)
            done[0] += 1
            tick("registration", done[0], done[0] + len(args) - len(out_records))
        return out_records

    known = []
    if prev is not None:  # the pairs among reused scans, at this capture's indices, for the graph to judge again
        index = {i: k for k, i in enumerate(ids)}
        for r in prev.records:
            known.append(replace(r, source_idx=index[r.source_id], target_idx=index[r.target_id], pruned=False,
                                 residual_m=None, residual_deg=None))
    reg = register_all(ids, priors, driven, Drift.of_capture(cap, config), config, run_pairs,
                       lambda a, b: line_of_sight(rule, a, b), max_hop, radius, trust_priors=trust, known=known,
                       gravity=gravity, step_m=step_m)
    _WORKER_STORE.clear()  # pairs registered in this process (one worker) leave their clouds here
    timings["registration_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    solution, connected = reg.final()
    poses = {k: solution.poses[k] for k in connected}
    records = sorted(reg.records.values(), key=lambda r: (r.source_idx, r.target_idx))
    verdict = verdict_of(records, ids, max_hop, connected, solution, plan_hop_pairs(plan_doc, len(ids), rule),
                         rounds=any(s.get("round") for s in scans), tolerance=(config.tolerance_m, config.tolerance_deg))
    if colour_only:  # scans recon could not use are scans the model lacks
        verdict.update(colour_only=colour_only, all_connected=False, clean=False)
    timings["pose_graph_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    mesh_path = fuse_scans(scans, poses, store, config, out, ex, lambda d, n: tick("fusion", d, n))
    timings["fusion_s"] = time.perf_counter() - t0

    images = {sc["id"]: [str((capture_dir / sc[k]).resolve()) for k in ("rgb", "depth")] for sc in scans}
    write_outputs(out, scans, poses, records, verdict, timings, config, {"points_per_scan": n_points,
                                                                         "noise_m_per_scan": noise,
                                                                         "up_per_scan": up,
                                                                         "pose_graph": reg.graph_stats,
                                                                         "unplaced_by_features": unplaced,
                                                                         "reused_scans": reused,
                                                                         "reused_pairs": len(known),
                                                                         "capture_images": images,
                                                                         "capture_dir": str(capture_dir),
                                                                         "depth_step_m": step_m}, reg.poses)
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


def write_outputs(out: Path, scans, poses, records, verdict, timings, config, per_scan: dict, composed) -> None:
    """poses.json: the final pose of every connected scan; a scan left out keeps its composed pose (the
    registered part plus the priors' motion), marked ``connected: false``."""
    pose_doc = {"format": formats.POSES_FORMAT, "scans": []}
    for k, s in enumerate(scans):
        entry = {"id": s["id"], "connected": k in poses,
                 "world_from_cam": np.round(poses.get(k, composed[k]), 9).tolist()}
        pose_doc["scans"].append(entry)
    reg_doc = {"format": formats.REGISTRATION_FORMAT, "verdict": verdict, "timings_s": timings,
               **per_scan, "pairs": [r.to_dict() for r in records]}
    formats.write_json(out / formats.REGISTRATION_JSON, reg_doc)
    formats.write_json(out / formats.RECON_CONFIG, config.to_dict())
    formats.write_json(out / formats.POSES_JSON, pose_doc)  # last: the recon is done when this exists
