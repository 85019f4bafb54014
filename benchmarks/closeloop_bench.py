"""Benchmark of closing the loop (issue: when the reconstruction finds a gap, plan the scans that fix it).

    .venv/bin/python benchmarks/closeloop_bench.py [--part scenes|replan|incremental|all] [--out DIR] [--workers 2]

scenes       `scanbot bench --close-loop --workers N` (demo preset, at most 3 rounds) on the three scenes of
             scanbot.bench.CLOSE_LOOP_SCENES, where the first plan must fail: round 0 against the final
             round (scans, connected, hop pairs rejected, target cells reconstructed, share of the whole true
             surface, ATE, extra scans and scan time), judged on the true map (the scene sliced onto the
             plan's grid; its targets are the floor some position the robot reaches sees). Targets: all
             connected, >= 99 % of the true map's targets reconstructed, <= 20 % more scans or <= 15 % over
             the proven fewest final scans.
replan       `gaps` + `replan` on the bundled (demo) map: on the round 0 of the `cabinets` scene (scenes part,
             or --from DIR), in this process, three times. Target: < 2 s.
incremental  a demo run (`scanbot demo`, made in OUT/demo if absent) and 3 added scans (the midpoints of
             three of its hop pairs): the round's capture and recon reusing the run's clouds and pairs,
             against a full recon of the same 29 scans. Target: the round costs time in proportion to the
             3 scans plus the pose graph and fusion, not a full recon.

Everything runs at the defaults of the commands named; the table says what differs. The machine's CPU
count is printed with the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANBOT = [sys.executable, "-m", "scanbot.cli"]


def part_scenes(out: Path, workers: int) -> None:
    t0 = time.perf_counter()
    subprocess.run(SCANBOT + ["bench", "--close-loop", "-o", str(out / "scenes"), "--workers", str(workers), "-q"],
                   check=False)
    print(f"(scenes: {time.perf_counter() - t0:.0f} s of wall time, {workers} workers)\n")


def part_replan(run: Path) -> None:
    from scanbot import formats
    from scanbot.gaps import gaps_of_run
    from scanbot.plan.replan import replan

    if not (run / "recon" / "poses.json").is_file():
        print(f"replan: no run at {run} (run the scenes part first)")
        return
    rows = []
    for _ in range(3):
        t0 = time.perf_counter()
        gaps = gaps_of_run(run)
        t1 = time.perf_counter()
        ids = [s["id"] for s in formats.read_capture(run / "captures")["scans"]]
        rp = replan(formats.read_plan(run / "plan"), gaps, ids)
        t2 = time.perf_counter()
        rows.append((t1 - t0, t2 - t1, len(rp.link), len(rp.cover)))
    print("| replan on the demo map (office with cabinets, round 0) | gaps (mesh read + gaps) s | replan s | total s | new viewpoints |")
    print("|---|---|---|---|---|")
    for g, r, nl, nc in rows:
        print(f"| run | {g:.2f} | {r:.2f} | {g + r:.2f} | {nl} link + {nc} cover |")
    print()


def part_incremental(out: Path, workers: int) -> None:
    import numpy as np

    from scanbot import formats
    from scanbot.capture.capture import capture_round
    from scanbot.executor import make_executor
    from scanbot.gridmap import load_map
    from scanbot.runconfig import RUN_PRESETS
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.planner import working_map
    from scanbot.plan.region import find_region
    from scanbot.recon.reconstruct import reconstruct

    demo = out / "demo"
    if not (demo / "report" / "report.json").is_file():
        subprocess.run(SCANBOT + ["demo", "-o", str(demo), "-q", "--workers", str(workers)], check=False)
    base = formats.read_plan(demo / "plan")
    cfg = RUN_PRESETS["demo"]
    grid, _ = working_map(load_map(base["map"]), PlanConfig.from_dict(base["params"]))
    region = find_region(grid, cfg.plan.robot_radius_m, None)
    finder = PathFinder(region.drivable)
    xy = np.array([[v["x"], v["y"]] for v in base["viewpoints"]])
    new = [0.5 * (xy[k] + xy[k + 1]) for k in (5, 12, 20)]
    doc = json.loads(json.dumps(base))
    last = xy[-1]
    for p in new:
        a = tuple(int(v) for v in grid.world_to_cell(*last))
        b = tuple(int(v) for v in grid.world_to_cell(*p))
        path = finder.path(a, b)
        pts = np.stack(grid.cell_to_world(*np.asarray(path).T), axis=1) if path is not None else np.array([last, p])
        doc["viewpoints"].append({"x": float(p[0]), "y": float(p[1]), "kind": "link"})
        doc["legs"].append({"path": pts.tolist(), "length_m": float(np.hypot(*np.diff(pts, axis=0).T).sum())})
        last = p
    doc["stats"] = {**doc.get("stats", {}), "round": {"first_new": len(xy)}}
    rnd = out / "incremental"
    shutil.rmtree(rnd, ignore_errors=True)
    (rnd / "plan").mkdir(parents=True)
    formats.write_json(rnd / "plan" / "plan.json", doc)
    plan_doc = formats.read_plan(rnd / "plan")
    with make_executor(None, workers) as ex:
        t0 = time.perf_counter()
        capture_round(plan_doc, len(xy), demo / "scene" / "scene.ply", cfg.capture, rnd / "captures", demo / "captures",
                      1, executor=ex)
        t_cap = time.perf_counter() - t0
        t0 = time.perf_counter()
        inc = reconstruct(rnd / "captures", cfg.recon, rnd / "recon", plan_doc, executor=ex, previous=demo / "recon")
        t_inc = time.perf_counter() - t0
        t0 = time.perf_counter()
        full = reconstruct(rnd / "captures", cfg.recon, rnd / "recon_full", plan_doc, executor=ex)
        t_full = time.perf_counter() - t0
    reg_i = json.loads((rnd / "recon" / "registration.json").read_text())
    reg_f = json.loads((rnd / "recon_full" / "registration.json").read_text())
    n_new_pairs = len(reg_i["pairs"]) - reg_i["reused_pairs"]
    print(f"| demo + 3 scans ({len(xy)} + 3 scans) | capture s | clouds s | registration s (pairs registered) | "
          "pose graph s | fusion s | recon total s | all connected |")
    print("|---|---|---|---|---|---|---|---|")
    for name, rec, t, reg, pairs in (("round: incremental recon", inc, t_inc, reg_i, n_new_pairs),
                                     ("full recon of the same scans", full, t_full, reg_f, len(reg_f["pairs"]))):
        tm = rec.timings
        print(f"| {name} | {t_cap if rec is inc else 0:.1f} | {tm['clouds_s']:.1f} | {tm['registration_s']:.1f} ({pairs}) | "
              f"{tm['pose_graph_s']:.1f} | {tm['fusion_s']:.1f} | {t:.1f} | {rec.verdict['all_connected']} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("scenes", "replan", "incremental", "all"), default="all")
    ap.add_argument("--out", type=Path, default=Path("closeloop-bench"), help="working folder (kept)")
    ap.add_argument("--from", dest="source", type=Path, help="a finished scenes part (its OUT/scenes) to time replan on")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}\n")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.part in ("scenes", "all"):
        part_scenes(args.out, args.workers)
        print((args.out / "scenes" / "closeloop.md").read_text())
    if args.part in ("replan", "all"):
        part_replan((args.source or args.out / "scenes") / "cabinets")
    if args.part in ("incremental", "all"):
        part_incremental(args.out, args.workers)


if __name__ == "__main__":
    main()
