"""The report's link error measured on real pairs: what a right and a wrong link look like on real
Matterport Pro panoramas (the 38 development viewpoints of benchmarks/real_bench.py; the ten held out
are never read). It sets the default of ``scanbot report --max-link-error``.

Every pair of viewpoints within ``--radius`` (4 m) is registered by recon's ICP (``register.Pair``)
from Matterport's alignment moved by 2 cm / 1 deg. A result within 15 cm / 5 deg of the truth (``RIGHT``)
with an overlap that recon keeps (``min_overlap``) is a **right link**. Its link error (the median and the 90th
percentile of the point-to-plane residuals in the overlap, ``report/links.py``) is measured at the result, and again
with the source moved from it by 3, 5 and 10 cm (a random horizontal direction) and turned by 1 and 2
deg: links that are off by that much. Errors are printed in cm and in sigmas of the pair's depth noise
(``register.pair_gates``' sigma), with the share that the limit of ``--sigmas`` passes.

    .venv/bin/python benchmarks/link_bench.py [--radius 4] [--sigmas 2.5] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_bench  # noqa: E402  (the data, its conversion and the held-out list)

RIGHT = (0.15, 5.0)
"""An ICP result this close to Matterport's alignment is the pair's right basin (the alignment itself is
a few cm and degrees off the clouds' best fit: recon's final poses are 4.8 cm from it, ATE)."""
RADII = (1.0, 2.0)
"""Correspondence radii, in multiples of the pair's overlap tolerance (the report uses 1: a wider one
only adds residuals of other surfaces, and separates no better; 3 was tried too, docs/formats.md)."""
OFFSETS = {"right": (0.0, 0.0), "3 cm": (0.03, 0.0), "5 cm": (0.05, 0.0), "10 cm": (0.10, 0.0),
           "1 deg": (0.0, 1.0), "2 deg": (0.0, 2.0)}


def _pair_job(args) -> dict | None:
    from scanbot.geometry import invert, pose_matrix, rot_z, rotation_angle_deg
    from scanbot.recon.clouds import CloudStore
    from scanbot.recon.config import ReconConfig
    from scanbot.recon.register import Pair
    from scanbot.report.links import link_error

    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cache, a, b, t_true, step_m, seed = args
    config = ReconConfig()
    store = CloudStore(Path(cache), 2)
    src, tgt = store.get(a), store.get(b)
    pair = Pair(src, tgt, config, step_m, None, seed)
    rng = np.random.default_rng(seed)
    ang = rng.uniform(0, 2 * np.pi)
    start = t_true @ pose_matrix(rot_z(np.radians(1.0)), [0.02 * np.cos(ang), 0.02 * np.sin(ang), 0.0])
    t, _ = pair.icp(start)
    e = invert(t_true) @ t
    if np.linalg.norm(e[:3, 3]) >= RIGHT[0] or rotation_angle_deg(e[:3, :3]) >= RIGHT[1]:
        return None
    out = {"sigma_m": pair.gates.sigma_m, "tau_m": pair.gates.tau_m}
    for name, (m, d) in OFFSETS.items():
        ang = rng.uniform(0, 2 * np.pi)
        moved = t @ pose_matrix(rot_z(np.radians(d) * rng.choice([-1.0, 1.0])), [m * np.cos(ang), m * np.sin(ang), 0.0])
        for k in RADII:
            le = link_error(src, tgt, moved, np.eye(4), k * pair.gates.tau_m)
            out[name, k] = (le.p90_m, le.median_m, le.overlap)
    return out if out["right", 1.0][2] >= config.min_overlap else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=4.0)
    ap.add_argument("--sigmas", type=float, default=None, help="the limit to judge (default: the report's)")
    ap.add_argument("--keep", type=Path)
    args = ap.parse_args()
    folder = real_bench.data_folder()
    if folder is None:
        print("link_bench: skipped: no Matterport data (see benchmarks/real_bench.py)")
        return 0
    from scanbot.geometry import invert
    from scanbot.report.links import DEFAULT_LINK_SIGMAS

    sigmas = args.sigmas or DEFAULT_LINK_SIGMAS
    truth = real_bench.development_set(folder)
    work = args.keep or Path(tempfile.mkdtemp(prefix="link_bench_"))
    cache, step_m = real_bench.prepared_clouds(folder, truth, work)
    ids = sorted(truth)
    pairs = [(a, b) for k, a in enumerate(ids) for b in ids[:k]
             if np.linalg.norm(truth[a][:3, 3] - truth[b][:3, 3]) <= args.radius]
    with ProcessPoolExecutor(2) as ex:
        rows = [r for r in ex.map(_pair_job, [(str(cache), a, b, invert(truth[b]) @ truth[a], step_m, k)
                                              for k, (a, b) in enumerate(pairs)]) if r is not None]
    sig = np.array([r["sigma_m"] for r in rows])
    print(f"# link benchmark: {len(truth)} real viewpoints, {len(pairs)} pairs within {args.radius:g} m, "
          f"{len(rows)} right links; pair sigma {100 * np.median(sig):.2f} cm median "
          f"({100 * sig.min():.2f}-{100 * sig.max():.2f}); limit {sigmas:g} sigma; {os.cpu_count()} cores\n")
    print("| link | radius (x tau) | median error cm: 5 / 50 / 95 % | median in sigmas: 5 / 50 / 95 / 99 % "
          "| p90 error cm: 50 % | p90 in sigmas: 50 / 99 % | overlap median | passing the limit (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in OFFSETS:
        for r in RADII:
            p90 = np.array([x[name, r][0] for x in rows])
            med = np.array([x[name, r][1] for x in rows])
            ov = np.array([x[name, r][2] for x in rows])
            k = med / sig
            print(f"| {name} | {r:g} | {' / '.join(f'{100 * np.percentile(med, q):.2f}' for q in (5, 50, 95))} | "
                  f"{' / '.join(f'{np.percentile(k, q):.2f}' for q in (5, 50, 95, 99))} | {100 * np.median(p90):.2f} | "
                  f"{np.median(p90 / sig):.2f} / {np.percentile(p90 / sig, 99):.2f} | {np.median(ov):.2f} | "
                  f"{100 * np.mean(k <= sigmas):.0f} % |")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
