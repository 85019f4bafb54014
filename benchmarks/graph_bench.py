"""The factor graph at scale: a synthetic survey of N scans (a lawnmower walk through a 40-column grid,
1.5 m apart), odometry between consecutive scans (sigma 5 cm / 1 deg per leg, errors drawn from it),
a pair factor between every two scans within 2.2 m (errors drawn from sigma 3 mm / 0.05 deg, stated as
such), and 5 % of the pairs planted wrong (0.1-0.5 m and 3-17 deg off). Timed: ``posegraph.solve``
(GNC-TLS and the marginals) and the verdict's bounds of every scan.

Targets (issue 28): 1,000 scans, every outlier rejected, solve + marginals < 10 s (aim < 2 s).

    .venv/bin/python benchmarks/graph_bench.py [--scans 250 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from scanbot.geometry import invert, level_pose, pose_matrix
from scanbot.recon.posegraph import Odometry, solve
from scanbot.recon.register import PairRecord


def survey(n: int, rng: np.random.Generator, outlier_share: float = 0.05):
    """(truth, odometry, pairs, planted wrong pair indices, initial poses from the odometry)."""
    true = []
    for k in range(n):
        row, col = divmod(k, 40)
        true.append(level_pose(1.5 * (col if row % 2 == 0 else 39 - col), 1.5 * row, 1.5, 0.1 * k))

    def noise(sigma_m, sigma_deg):
        return pose_matrix(Rotation.from_rotvec(np.radians(sigma_deg) * rng.normal(size=3)).as_matrix(),
                           sigma_m * rng.normal(size=3))

    odometry = [Odometry(k, k - 1, invert(true[k - 1]) @ true[k] @ noise(0.05, 1.0), 0.05, 1.0) for k in range(1, n)]
    pairs = []
    pos = np.array([t[:3, 3] for t in true])
    for a, b in sorted(cKDTree(pos).query_pairs(2.2)):
        s, t = max(a, b), min(a, b)
        r = PairRecord(s, t, f"scan_{s:04d}", f"scan_{t:04d}", s - t == 1, 1.5, True)
        r.target_from_source = (invert(true[t]) @ true[s] @ noise(0.003, 0.05)).tolist()
        r.information = np.diag([1 / np.radians(0.05) ** 2] * 3 + [1 / 0.003 ** 2] * 3).tolist()
        r.accepted = True
        pairs.append(r)
    wrong = set(rng.choice(len(pairs), int(outlier_share * len(pairs)), replace=False).tolist())
    for i in wrong:
        d = rng.normal(size=3)
        off = pose_matrix(Rotation.from_rotvec(np.radians(rng.uniform(3, 17)) * rng.choice([-1, 1]) * np.array([0, 0, 1.0])).as_matrix(),
                          rng.uniform(0.1, 0.5) * d / np.linalg.norm(d))
        pairs[i].target_from_source = (np.asarray(pairs[i].target_from_source) @ off).tolist()
    init = {0: true[0]}
    for k in range(1, n):
        init[k] = init[k - 1] @ odometry[k - 1].target_from_source
    return true, odometry, pairs, wrong, init


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, nargs="+", default=[250, 1000])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"# factor graph benchmark: {os.cpu_count()} cores, seed {args.seed}\n")
    print("| scans | pair factors | planted outliers | rejected | outliers kept | right pairs rejected "
          "| max error (cm) | max 95 % bound (cm) | solve + marginals (s) | bounds (s) | must | aim |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    ok = True
    for n in args.scans:
        true, odometry, pairs, wrong, init = survey(n, np.random.default_rng(args.seed))
        t0 = time.perf_counter()
        sol = solve(init, list(range(n)), pairs, odometry)
        t_solve = time.perf_counter() - t0
        t0 = time.perf_counter()
        bounds = [sol.bound(k)["position_m"] for k in range(n)]
        t_bounds = time.perf_counter() - t0
        rejected = {i for i, r in enumerate(pairs) if r.pruned}
        err = max(float(np.linalg.norm(sol.poses[k][:3, 3] - true[k][:3, 3])) for k in range(n))
        must = not (wrong - rejected) and t_solve < 10
        aim = must and t_solve < 2
        ok &= must if n >= 1000 else True
        print(f"| {n} | {len(pairs)} | {len(wrong)} | {len(rejected)} | {len(wrong - rejected)} | "
              f"{len(rejected - wrong)} | {100 * err:.2f} | {100 * max(bounds):.2f} | {t_solve:.2f} | {t_bounds:.2f} | "
              f"{'meets' if must else 'MISSES'} | {'meets' if aim else 'misses'} |", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
