"""Benchmark of `scanbot recon` on an Explore-Bench world: plan, render with the sensor model, reconstruct.

    .venv/bin/python benchmarks/recon_bench.py [--world loop] [--scans 30] [--workers 2] [--keep DIR]

The plan is made on the world's map, the scene from its Gazebo world (the same frame), the panoramas
rendered at 2048 x 1024 with noise, and priors that drift (about 0.1 m and 3 degrees at the worst scan).
It prints per-stage times, pose errors against the truth (before and after), the verdict and the mesh's
accuracy against the true surface. Targets (2 cores): 30 panoramas in under 60 s, ATE RMSE under 2 cm.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from contextlib import nullcontext
import time
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.capture.capture import capture
from scanbot.capture.render import CaptureConfig
from scanbot.capture.scene import scene_from_world
from scanbot.gridmap import load_map
from scanbot.plan.config import PlanConfig
from scanbot.plan.planner import plan
from scanbot.executor import LocalExecutor
from scanbot.recon.config import ReconConfig
from scanbot.recon.reconstruct import reconstruct
from scanbot.report.metrics import pose_errors

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "explore_bench"


def pose_errors_of(scans, poses_of) -> tuple[float, float, float]:
    """(ATE RMSE m, max translation m, max rotation deg) of ``poses_of(k)`` against the true poses."""
    e = pose_errors([np.asarray(s["world_from_cam_true"]) for s in scans], [poses_of(k) for k in range(len(scans))])
    return e["ate_rmse_m"], e["max_translation_m"], e["max_rotation_deg"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="loop", help="Explore-Bench world (default loop)")
    ap.add_argument("--scans", type=int, default=30, help="first N scans of the plan's tour (default 30)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--width", type=int, default=2048)
    ap.add_argument("--keep", type=Path, help="keep the capture and recon folders here (default: a temporary folder)")
    args = ap.parse_args()
    grid = load_map(SHARED / "maps" / "paper" / f"{args.world}.yaml")
    p = plan(grid, PlanConfig())
    doc = formats.plan_to_dict(p)
    doc["viewpoints"], doc["legs"] = doc["viewpoints"][: args.scans], doc["legs"][: args.scans - 1]
    scene = scene_from_world(SHARED / "worlds" / f"{args.world}.world")
    cap_cfg = CaptureConfig(width=args.width, height=args.width // 2, drift_translation_per_m=0.004,
                            drift_yaw_deg_per_m=0.06, seed=1)
    with (nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as tmp:
        t0 = time.perf_counter()
        capture(doc, scene, cap_cfg, Path(tmp) / "cap")
        t_capture = time.perf_counter() - t0
        scans = formats.read_capture(Path(tmp) / "cap")["scans"]
        before = pose_errors_of(scans, lambda k: np.asarray(scans[k]["world_from_cam_prior"]))
        cfg = ReconConfig()
        t0 = time.perf_counter()
        with LocalExecutor(args.workers) as ex:
            rec = reconstruct(Path(tmp) / "cap", cfg, Path(tmp) / "rec", plan_doc=doc, executor=ex)
        t_recon = time.perf_counter() - t0
        after = pose_errors_of(scans, lambda k: rec.poses.get(k, np.asarray(scans[k]["world_from_cam_prior"])))
        import open3d as o3d
        mesh = o3d.io.read_triangle_mesh(str(rec.mesh_path))
        rc = o3d.t.geometry.RaycastingScene()
        rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.faces.astype(np.uint32)))
        d = rc.compute_distance(o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))).numpy()
    n = len(scans)
    pairs = len(rec.records)
    acc = sum(r.accepted and not r.pruned for r in rec.records)
    print(f"# recon benchmark: {args.world}, {n} panoramas {args.width}x{args.width // 2}, {args.workers} workers, "
          f"{os.cpu_count()} cores")
    print()
    print("| stage | seconds |")
    print("|---|---|")
    print(f"| (capture, not counted) | {t_capture:.1f} |")
    for k, v in rec.timings.items():
        print(f"| {k[:-2]} | {v:.1f} |")
    print(f"| **recon total** | **{t_recon:.1f}** |")
    print()
    print("| poses | ATE RMSE (m) | max (m) | max rotation (deg) |")
    print("|---|---|---|---|")
    print(f"| priors | {before[0]:.3f} | {before[1]:.3f} | {before[2]:.2f} |")
    print(f"| optimised | {after[0]:.4f} | {after[1]:.4f} | {after[2]:.3f} |")
    print()
    print(f"pairs: {pairs} candidates, {acc} accepted; verdict: "
          f"{'all connected' if rec.verdict['all_connected'] else 'NOT all connected'}, hop rule "
          f"{'holds' if rec.verdict['hop_rule_holds'] else 'broken'}")
    print(f"mesh: {len(mesh.vertices):,} vertices; distance to the true surface: median {1000 * np.median(d):.1f} mm, "
          f"90th percentile {1000 * np.percentile(d, 90):.1f} mm")
    print(f"targets: {n} panoramas in {t_recon:.1f} s ({'meets' if t_recon < 60 else 'misses'} < 60 s); "
          f"ATE RMSE {100 * after[0]:.2f} cm ({'meets' if after[0] < 0.02 else 'misses'} < 2 cm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
