"""What a pair costs on real panoramas, with each scan's registration inputs kept (``icp.ScanPrep`` in the
worker's store, as ``scanbot recon`` runs) and built again for every pair (``preps=None``).

The pairs: every two of the 38 development viewpoints of benchmarks/real_bench.py (the ten held out are
never read) within ``--radius`` (4 m, recon's pair radius) of each other at Matterport's alignment, in
sorted order, the first ``--pairs`` (60) of them; each started from the truth moved by 0.15 m and turned
by 5 deg (the generic case's priors), once with the global fallback (FPFH + RANSAC when ICP from the
start fails its gates) and once without. Recon's defaults otherwise; one process, so that the two ways
run alone and alternately (kept, per pair, kept, per pair): this VM's speed drifts by tens of percent
within the hour. Prints seconds per way and run, the pairs kept, and how far the results of the two ways
lie apart.

    .venv/bin/python benchmarks/pair_bench.py [--pairs 60] [--radius 4] [--keep DIR]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_bench  # noqa: E402  (the data, its conversion and the held-out list)


def run(store, pairs, config, step_m: float, fallback: bool, kept: bool) -> tuple[float, list]:
    """Seconds and the records of registering ``pairs`` [(source, target, start)] one after another."""
    from scanbot.recon.icp import ScanPrep
    from scanbot.recon.register import PairRecord, register_pair

    t0, out = time.perf_counter(), []
    for a, b, start in pairs:
        preps = (tuple(store.derived(i, "prep", lambda cloud: ScanPrep(cloud, config)) for i in (a, b))
                 if kept else None)
        out.append(register_pair(store.get(a), store.get(b), start, PairRecord(1, 0, a, b, True, 1.0, True), config,
                                 seed=0, fallback=fallback, features=(store.get_features(a), store.get_features(b)),
                                 step_m=step_m, trees=(store.tree(a), store.tree(b)), preps=preps))
    return time.perf_counter() - t0, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=60)
    ap.add_argument("--radius", type=float, default=4.0)
    ap.add_argument("--keep", type=Path)
    args = ap.parse_args()
    folder = real_bench.data_folder()
    if folder is None:
        print("pair_bench: skipped: no Matterport data (see benchmarks/real_bench.py)")
        return 0
    import open3d as o3d

    from scanbot.geometry import invert
    from scanbot.recon.clouds import CloudStore
    from scanbot.recon.config import ReconConfig

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    truth = real_bench.development_set(folder)
    work = args.keep or Path(tempfile.mkdtemp(prefix="pair_bench_"))
    try:
        cache, step_m = real_bench.prepared_clouds(folder, truth, work)
        config, ids = ReconConfig(), sorted(truth)
        moved = real_bench.offset_priors(truth, 0.15, 5.0, seed=0)
        pairs = [(a, b, invert(moved[b]) @ moved[a]) for k, a in enumerate(ids) for b in ids[:k]
                 if np.linalg.norm(truth[a][:3, 3] - truth[b][:3, 3]) <= args.radius][: args.pairs]
        print(f"\npair_bench: {len(pairs)} real pairs within {args.radius:g} m, recon defaults, one process\n")
        print("| fallback | way | run 1 s | run 2 s | kept | results apart: median mm (max) |")
        print("|---|---|---|---|---|---|")
        for fallback in (False, True):
            secs: dict[bool, list[float]] = {True: [], False: []}
            recs: dict[bool, list] = {}
            for _ in range(2):
                for kept in (True, False):
                    store = CloudStore(cache, len(ids))  # a fresh worker store: nothing built yet
                    s, recs[kept] = run(store, pairs, config, step_m, fallback, kept)
                    secs[kept].append(s)
            apart = [1000 * np.linalg.norm(np.asarray(x.target_from_source)[:3, 3]
                                           - np.asarray(y.target_from_source)[:3, 3])
                     for x, y in zip(recs[True], recs[False])]
            for kept in (True, False):
                print(f"| {'on' if fallback else 'off'} | {'kept per scan' if kept else 'built per pair'} | "
                      f"{secs[kept][0]:.1f} | {secs[kept][1]:.1f} | {sum(r.accepted for r in recs[kept])} / "
                      f"{len(pairs)} | {np.median(apart):.3f} ({max(apart):.1f}) |")
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
