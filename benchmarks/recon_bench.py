"""Benchmark of `scanbot recon` against known truth: plan, render with the sensor model, reconstruct.

    .venv/bin/python benchmarks/recon_bench.py [--case loop room office real-like visual] [--workers 2]
                                               [--seeds 0 1] [--keep DIR]

Every case plans with scanbot's defaults, renders the plan with a capture preset at its **default drift**
(a random walk over the driven path in x, y, z, yaw, roll and pitch: 0.02 m, 0.3 deg, 0.002 m and
0.03 deg per sqrt(metre)), and reconstructs with `scanbot recon`'s defaults. Cases (issue 11's targets):

| case | input | capture preset | must | aim |
|---|---|---|---|---|
| loop | Explore-Bench loop world, first 30 scans of the plan | default (2048 x 1024) | all connected, ATE < 2 cm, 0 hop pairs rejected, recon < 60 s | ATE < 5 mm, < 30 s |
| room | Explore-Bench room world, the whole plan | demo (1024 x 512, as `scanbot bench --e2e`) | all connected, 0 hop pairs rejected, ATE < 2 cm | < 1 cm |
| office | generated office floors 24 x 16 m and 30 x 20 m, one per seed | demo | all connected, no kept pair > 5 cm off, ATE < 2 cm | < 1 cm |
| real-like | the bundled office map | real-like (2048 x 1024) | all connected, ATE < 3 cm | < 1.5 cm |
| visual | the bundled office map, `--priors visual` (no poses used) | demo | all connected, ATE < 5 cm | < 2 cm |

The room and office cases use the demo preset, as the end-to-end bench and the demo do, to keep 70-130
scans within minutes on 2 cores. Printed: one row per run (scans, pairs tried and kept, kept pairs more
than 5 cm from the true relative pose, hop pairs rejected, ATE of the priors and of the result, the
recon's wall time) and whether each target is met. A kept pair is "off" by how far its motion is from
the true relative pose, in any direction (a corridor pair too: its information says how little it
knows along the corridor, but the bench counts what it holds); "registered" is the verdict's (every
scan's 95 % bound within the tolerance).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.capture.capture import capture
from scanbot.capture.config import CAPTURE_PRESETS
from scanbot.scene.scene import save_scene, scene_from_map
from scanbot.scene.sdf import scene_from_world
from scanbot.errors import ScanbotError
from scanbot.executor import LocalExecutor
from scanbot.geometry import invert
from scanbot.gridmap import load_map, save_map
from scanbot.plan.config import PlanConfig
from scanbot.plan.planner import plan
from scanbot.recon.config import RECON_PRESETS
from scanbot.recon.reconstruct import reconstruct
from scanbot.recon.posegraph import residual
from scanbot.report.metrics import pose_errors
from scanbot.synthetic import office_floor

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "explore_bench"
DEMO = dict(width=1024, height=512)
TARGETS = {  # case: (must ATE, aim ATE, must seconds or None, must also: "hop" no hop pair rejected,
    #                                                              "wrong" no kept pair > 5 cm off), as issue 11 has them
    "loop": (0.02, 0.005, 60.0, {"hop"}), "room": (0.02, 0.01, None, {"hop"}), "office": (0.02, 0.01, None, {"wrong"}),
    "real-like": (0.03, 0.015, None, set()), "visual": (0.05, 0.02, None, set()),
}


def runs_of(case: str, seeds: list[int]):
    """(name, map path or grid, world or None, capture config, recon config, first n scans or None)."""
    rc = RECON_PRESETS["default"]
    if case == "loop":
        yield ("loop world", SHARED / "maps" / "paper" / "loop.yaml", SHARED / "worlds" / "loop.world",
               replace(CAPTURE_PRESETS["default"], seed=1), rc, 30)
    elif case == "room":
        yield ("room world", SHARED / "maps" / "paper" / "room.yaml", SHARED / "worlds" / "room.world",
               replace(CAPTURE_PRESETS["default"], seed=1, **DEMO), rc, None)
    elif case == "office":
        for w, h in ((24.0, 16.0), (30.0, 20.0)):
            for seed in seeds:
                yield (f"office {w:g} x {h:g} m, seed {seed}", office_floor(w, h, seed=seed), None,
                       replace(CAPTURE_PRESETS["default"], seed=seed, **DEMO), rc, None)
    elif case == "real-like":
        yield ("office.yaml, real-like", ROOT / "scanbot" / "data" / "office.yaml", None,
               replace(CAPTURE_PRESETS["real-like"], seed=1), rc, None)
    elif case == "visual":
        yield ("office.yaml, --priors visual", ROOT / "scanbot" / "data" / "office.yaml", None,
               replace(CAPTURE_PRESETS["default"], seed=1, **DEMO), replace(rc, priors="visual"), None)


def run_one(name, map_src, world, cap_cfg, rec_cfg, first, workers: int, tmp: Path) -> dict:
    tmp.mkdir(parents=True, exist_ok=True)
    if isinstance(map_src, Path):
        map_path = map_src
    else:
        map_path = save_map(map_src, tmp / "map.yaml")
    grid = load_map(map_path)
    doc = formats.plan_to_dict(plan(grid, PlanConfig()))
    if first:
        doc["viewpoints"], doc["legs"] = doc["viewpoints"][:first], doc["legs"][: first - 1]
    scene = scene_from_world(world) if world else scene_from_map(grid)
    scene_path = save_scene(scene, tmp / "scene.ply")
    with LocalExecutor(workers) as ex:
        capture(doc, scene_path, cap_cfg, tmp / "cap", executor=ex)
        scans = formats.read_capture(tmp / "cap")["scans"]
        t0 = time.perf_counter()
        rec = reconstruct(tmp / "cap", rec_cfg, tmp / "rec", plan_doc=doc, executor=ex)
        seconds = time.perf_counter() - t0
    true = [np.asarray(s["world_from_cam_true"]) for s in scans]
    before = pose_errors(true, [np.asarray(s["world_from_cam_prior"]) for s in scans])
    # the result in the frame of scan 0's truth (with --priors visual scan 0 is the origin)
    anchor = true[0] @ invert(rec.poses[0]) if 0 in rec.poses else np.eye(4)
    after = pose_errors([true[k] for k in sorted(rec.poses)], [anchor @ rec.poses[k] for k in sorted(rec.poses)])
    kept = [r for r in rec.records if r.accepted and not r.pruned]
    wrong = []
    for r in kept:
        off_m = residual(r, {r.source_idx: true[r.source_idx], r.target_idx: true[r.target_idx]})[0]
        if off_m > 0.05:
            wrong.append(f"{r.source_id}-{r.target_id} {off_m:.2f} m")
    v = rec.verdict
    return {"name": name, "scans": len(scans), "width": cap_cfg.width, "pairs": len(rec.records), "kept": len(kept),
            "wrong": wrong, "hop_rejected": len(v["hop_pairs_rejected"]), "connected": v["n_connected"],
            "all_connected": v["all_connected"], "prior_ate": before["ate_rmse_m"], "ate": after["ate_rmse_m"],
            "max_err": after["max_translation_m"], "seconds": seconds, "timings": rec.timings,
            "dropped": len(v.get("rejected_by_factor_graph", [])), "registered": v["n_registered"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", nargs="+", default=list(TARGETS), choices=list(TARGETS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1], help="office floor seeds (default 0 1)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", type=Path, help="keep the run folders here (default: a temporary folder)")
    args = ap.parse_args()
    print(f"# recon benchmark: {os.cpu_count()} cores, {args.workers} workers; plan, capture and recon at their "
          "defaults (capture preset per case, default drift)")
    print()
    print("| case | run | scans | px | pairs tried | kept | kept > 5 cm off | hop pairs rejected | rejected by GNC "
          "| connected | registered | ATE priors (m) | ATE (cm) | max (cm) | recon (s) | must | aim |")
    print("|" + "---|" * 17)
    ok_all = True
    with (nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as tmp:
        for case in args.case:
            must_ate, aim_ate, must_s, also = TARGETS[case]
            for k, (name, m, world, cc, rc, first) in enumerate(runs_of(case, args.seeds)):
                try:
                    r = run_one(name, m, world, cc, rc, first, args.workers, Path(tmp) / f"{case}_{k}")
                except ScanbotError as exc:
                    ok_all = False
                    print(f"| {case} | {name} | failed: {exc} |" + " |" * 13, flush=True)
                    continue
                must = (r["all_connected"] and r["ate"] is not None and r["ate"] < must_ate
                        and ("hop" not in also or r["hop_rejected"] == 0) and ("wrong" not in also or not r["wrong"])
                        and (must_s is None or r["seconds"] < must_s))
                aim = must and r["ate"] < aim_ate and (must_s is None or r["seconds"] < must_s / 2)
                ok_all &= must
                print(f"| {case} | {name} | {r['scans']} | {r['width']} | {r['pairs']} | {r['kept']} | {len(r['wrong'])} | "
                      f"{r['hop_rejected']} | {r['dropped']} | {r['connected']}/{r['scans']} | {r['registered']} | {r['prior_ate']:.3f} | "
                      f"{100 * r['ate']:.2f} | {100 * r['max_err']:.2f} | {r['seconds']:.1f} | "
                      f"{'meets' if must else 'MISSES'} | {'meets' if aim else 'misses'} |", flush=True)
                if r["wrong"]:
                    print(f"|  | kept pairs off: {', '.join(r['wrong'][:6])} |" + " |" * 14)
                print(f"|  | stage seconds: " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in r["timings"].items())
                      + " |" + " |" * 14, flush=True)
    return 0 if ok_all else 1


if __name__ == "__main__":
    raise SystemExit(main())
