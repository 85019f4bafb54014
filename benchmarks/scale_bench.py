"""Batch scaling benchmark: the same batch of sites on the local backend and on Dask, and an estimate
for 100 sites on 10 workers from the measured per-site times.

    .venv/bin/python benchmarks/scale_bench.py [--sites 6] [--workers 2] [--preset demo] [--keep DIR]

Sites are generated office floors of different sizes (scanbot.synthetic), so the benchmark needs
nothing beside the package. Both backends get ``--workers`` single-threaded worker processes and run
whole sites as tasks (inside a site the stages run in the worker's process). Printed: wall time,
per-site task time, peak memory per worker (ru_maxrss inside the tasks), the Dask scheduler's overhead
and the estimate; all as a markdown table.
"""

from __future__ import annotations

import argparse
import heapq
import os
import platform
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from scanbot.batch import read_sites, run_batch
from scanbot.executor import DaskExecutor, LocalExecutor
from scanbot.gridmap import save_map
from scanbot.synthetic import office_floor

SIZES = [(8.0, 6.0), (10.0, 8.0), (12.0, 8.0), (9.0, 9.0), (14.0, 6.0), (12.0, 10.0), (16.0, 8.0), (10.0, 10.0)]


def make_sites(root: Path, n: int, preset: str) -> Path:
    lines = [f"preset: {preset}", "sites:"]
    for k in range(n):
        w, h = SIZES[k % len(SIZES)]
        save_map(office_floor(w, h, resolution_m=0.05), root / "maps" / f"site{k:02d}.yaml")
        lines.append(f"  - {{name: site{k:02d}, map: maps/site{k:02d}.yaml}}")
    (root / "sites.yaml").write_text("\n".join(lines) + "\n")
    return root / "sites.yaml"


def lpt_makespan(task_s: list[float], workers: int) -> float:
    """Longest-processing-time-first schedule of independent tasks on identical workers."""
    loads = [0.0] * workers
    for t in sorted(task_s, reverse=True):
        heapq.heapreplace(loads, loads[0] + t)
    return max(loads)


def run(backend: str, sites_yaml: Path, out: Path, workers: int) -> dict:
    t0 = time.perf_counter()
    ex = LocalExecutor(workers) if backend == "local" else DaskExecutor("local", workers)
    t_start = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        doc = run_batch(read_sites(sites_yaml), out, ex)
        wall = time.perf_counter() - t1
    finally:
        ex.close()
    ok = [r for r in doc["sites"] if r["status"] == "ok"]
    peak = {}
    for r in doc["sites"]:
        peak[r["pid"]] = max(peak.get(r["pid"], 0.0), r["worker_peak_mb"])
    return {"backend": backend, "start_s": t_start, "wall_s": wall, "task_s": [r["seconds"] for r in ok],
            "n_ok": len(ok), "n": len(doc["sites"]), "peak_mb": peak}


def run_single(backend: str, map_yaml: Path, out: Path, workers: int, preset: str) -> dict:
    """One site fanned out: its scans, pairs and fusion tiles are the tasks."""
    import json

    from scanbot import formats
    from scanbot.pipeline import plan_and_scan
    from scanbot.runconfig import RUN_PRESETS

    ex = LocalExecutor(workers) if backend == "local" else DaskExecutor("local", workers)
    try:
        t0 = time.perf_counter()
        rep = plan_and_scan(map_yaml, out, RUN_PRESETS[preset], executor=ex)
        wall = time.perf_counter() - t0
    finally:
        ex.close()
    stages = json.loads((out / formats.STAGE_LOG).read_text())
    return {"backend": backend, "wall_s": wall, "stages": stages, "scans": rep["registration"]["verdict"]["n_scans"],
            "pairs": rep["registration"]["n_pairs"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=6, help="number of generated sites (default 6)")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of both backends (default 2)")
    ap.add_argument("--preset", default="demo", help="plan-and-scan preset of every site (default demo: 1024x512)")
    ap.add_argument("--keep", type=Path, help="keep the batch folders here (default: a temporary folder)")
    args = ap.parse_args()
    with (nullcontext(str(args.keep)) if args.keep else tempfile.TemporaryDirectory()) as tmp:
        root = Path(tmp)
        sites_yaml = make_sites(root, args.sites, args.preset)
        # warm-up: one site in this process, so that numba's on-disk cache is filled for both backends
        run_batch(read_sites(sites_yaml)[:1], root / "warmup", LocalExecutor(1))
        results = [run(b, sites_yaml, root / b, args.workers) for b in ("local", "dask")]
        big = read_sites(sites_yaml)[-1]  # the last generated site, fanned out instead of run as one task
        single = [run_single(b, Path(big.map), root / f"single_{b}", args.workers, args.preset)
                  for b in ("local", "dask")]

    local, dask = results
    print(f"# scale benchmark: {args.sites} generated sites, preset {args.preset}, {args.workers} workers, "
          f"{os.cpu_count()} cores, {platform.node()}")
    print()
    print("| backend | start s | batch wall s | sites ok | per-site task s (mean / max) | sum of tasks s | "
          "peak MB per worker | overhead vs local |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        peaks = " / ".join(f"{v:.0f}" for v in sorted(r["peak_mb"].values()))
        over = (r["wall_s"] - local["wall_s"]) / local["wall_s"]
        print(f"| {r['backend']} | {r['start_s']:.1f} | {r['wall_s']:.1f} | {r['n_ok']} / {r['n']} | "
              f"{np.mean(r['task_s']):.1f} / {max(r['task_s']):.1f} | {sum(r['task_s']):.1f} | {peaks} | "
              f"{'–' if r is local else f'{100 * over:+.1f} %'} |")
    over = (dask["wall_s"] - local["wall_s"]) / local["wall_s"]
    over_start = (dask["wall_s"] + dask["start_s"] - local["wall_s"] - local["start_s"]) / (local["wall_s"] + local["start_s"])
    print()
    print(f"Dask overhead on the batch: {100 * over:+.1f} % of the local run "
          f"({100 * over_start:+.1f} % with the cluster's start-up); target < 15 %: "
          f"{'met' if over < 0.15 else 'MISSED'}.")
    print()
    print(f"One site fanned out ({big.name}: {single[0]['scans']} scans, {single[0]['pairs']} pairs; "
          f"its scans, pairs and tiles are the tasks, {args.workers} workers):")
    print()
    print("| backend | wall s | capture s | recon s | other stages s | overhead vs local |")
    print("|---|---|---|---|---|---|")
    for r in single:
        st = r["stages"]
        other = sum(v for k, v in st.items() if k not in ("capture", "recon"))
        over = (r["wall_s"] - single[0]["wall_s"]) / single[0]["wall_s"]
        print(f"| {r['backend']} | {r['wall_s']:.1f} | {st.get('capture', 0):.1f} | {st.get('recon', 0):.1f} | "
              f"{other:.1f} | {'–' if r is single[0] else f'{100 * over:+.1f} %'} |")
    # per-task cost: the wall time beyond a longest-first schedule of the measured task times
    # (dispatch, result collection, and the tail of an in-order schedule)
    ideal = lpt_makespan(dask["task_s"], args.workers)
    per_task = max(0.0, dask["wall_s"] - ideal) / max(1, dask["n"])
    draws = [dask["task_s"][k % len(dask["task_s"])] for k in range(100)]
    est = lpt_makespan(draws, 10) + per_task * 100 / 10 + dask["start_s"]
    print()
    print("| estimate | sites | workers | mean site s | schedule (LPT) s | + overhead s | wall estimate |")
    print("|---|---|---|---|---|---|---|")
    print(f"| 100 sites on 10 workers | 100 | 10 | {np.mean(draws):.1f} | {lpt_makespan(draws, 10):.0f} | "
          f"{per_task * 10 + dask['start_s']:.0f} | {est:.0f} s ({est / 60:.1f} min) |")
    print()
    print(f"(the 100 sites repeat the measured ones; the measured wall time beyond a longest-first schedule "
          f"of the task times was {per_task:.2f} s per task on Dask, counted again for every task)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
