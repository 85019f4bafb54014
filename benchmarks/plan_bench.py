"""Benchmark of `scanbot plan` on the paper's six Explore-Bench maps and on a large generated floor.

    .venv/bin/python benchmarks/plan_bench.py [--maps DIR] [--no-large] [--markdown]

Each map runs in a fresh child process that first warms up (numba loads its compiled kernels) on a
tiny room, so "plan s" is the planner's own time and "peak MB" the child's peak resident memory.
Targets per paper map: coverage >= 99 %, no hop violations, viewpoints <= the paper's, plan < 2 s.
Large floor (50 m x 30 m at 0.05 m, 600,000 cells): plan < 60 s and < 4 GB.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_MAPS = HERE.parent.parent / "shared" / "data" / "explore_bench" / "maps"

# The paper's own figures (Scanning Bot, IROS 2025, Tables I-II; maps/paper/README.md):
# coverage %, viewpoints, planning time s on a 16-core Ryzen 9.
PAPER = {
    "corner": (99.0, 58, 7.82),
    "corridor": (99.4, 70, 7.57),
    "loop": (99.6, 36, 5.62),
    "loop_with_corridor": (99.9, 70, 8.60),
    "room": (99.6, 127, 65.68),
    "room_with_corner": (98.9, 89, 10.37),
}


def child(spec: dict) -> dict:
    """Plan one map (in this process) and return its figures."""
    from scanbot.gridmap import load_map
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.planner import plan
    from scanbot.synthetic import box_room, office_floor

    plan(box_room(3.0, 2.0, 0.1), PlanConfig())  # warm-up: load the compiled kernels
    if spec["kind"] == "yaml":
        grid = load_map(spec["yaml"], image=spec.get("image"))
    else:
        grid = office_floor(spec["width"], spec["height"], spec["res"], seed=spec.get("seed", 0))
    p = plan(grid, PlanConfig())
    m = p.metrics
    return {"cells": int(grid.occupancy.size), "coverage": m["coverage"], "n": m["n_viewpoints"],
            "steiner": m["n_steiner"], "hops": m["hop_violations"], "length": m["path_length_m"],
            "time": m["planning_time_s"], "stride": p.stats["lattice_stride"],
            "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_child(spec: dict) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True)
    if r.returncode != 0:
        return {"error": (r.stderr.strip().splitlines() or ["failed"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=Path, default=DEFAULT_MAPS, help="Explore-Bench maps folder (paper/, blueprints/)")
    ap.add_argument("--no-large", action="store_true", help="skip the 600,000-cell floor")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return 0

    specs = []
    paper_dir = args.maps / "paper"
    for y in sorted(paper_dir.glob("*.yaml")) if paper_dir.is_dir() else []:
        img = args.maps / "blueprints" / f"{y.stem}.pgm"  # three paper YAMLs name a missing image
        specs.append((y.stem, {"kind": "yaml", "yaml": str(y), "image": str(img) if img.is_file() else None}))
    if not specs:
        print(f"(no paper maps under {args.maps}; pass --maps)", file=sys.stderr)
    if not args.no_large:
        specs.append(("office 50x30 m @ 0.05", {"kind": "office", "width": 50.0, "height": 30.0, "res": 0.05}))

    print(f"# scanbot plan benchmark on {platform.node() or 'this machine'}: {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, defaults (range 2 m, hop 2 m, radius 0.3 m, coverage 0.99)")
    print()
    head = ("| map | cells | coverage % | viewpoints (Steiner) | paper viewpoints | vs paper | hop viol. "
            "| path m | plan s | paper s | peak MB |")
    print(head)
    print("|" + "|".join("---" for _ in range(head.count("|") - 1)) + "|")
    ok = True
    for name, spec in specs:
        r = run_child(spec)
        if "error" in r:
            print(f"| {name} | – | – | – | – | – | – | – | – | – | {r['error']} |")
            ok = False
            continue
        paper = PAPER.get(name)
        pv = f"{paper[1]}" if paper else "–"
        vs = f"{100 * (r['n'] - paper[1]) / paper[1]:+.0f} %" if paper else "–"
        ps = f"{paper[2]:.2f}" if paper else "–"
        print(f"| {name} | {r['cells']:,} | {100 * r['coverage']:.2f} | {r['n']} ({r['steiner']}) | {pv} | {vs} "
              f"| {r['hops']} | {r['length']:.1f} | {r['time']:.2f} | {ps} | {r['peak_mb']:.0f} |")
        limit = 2.0 if paper else 60.0
        ok &= r["coverage"] >= 0.99 and r["hops"] == 0 and r["time"] < limit and r["peak_mb"] < 4096
        ok &= (paper is None) or r["n"] <= paper[1]
    print()
    print("all targets met" if ok else "some targets missed (see the table)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
