"""The pair gates measured on real pairs: what right and wrong ICP results look like on real Matterport
Pro panoramas (the 38 development viewpoints of benchmarks/real_bench.py; the ten held out are never read).

Every pair of viewpoints within ``--radius`` (4 m, recon's pair radius) is registered by the same ICP as
``scanbot recon`` (``register.Pair``) from starts around Matterport's own alignment: the truth moved by
2 cm / 1 deg (right results), and by 0.3 m, 0.6 m, 15 deg and 0.3 m + 10 deg (starts a poor prior gives,
from which ICP may fall into another basin). A result within 5 cm / 2 deg of the truth is **right**, one
more than 15 cm or 5 deg away is **wrong**, the rest is left out. For each statistic the gates judge
(overlap, free-space agreement, back-facing share, inlier RMSE over the pair's noise-scaled limit, share of the verified
feature matches the result explains) the table prints its quantiles over right and wrong results, and
the share of each that today's threshold passes; the chi-square of the right results against their
information (register.pair_information), whose median sets ``icp_effective_points``.

    .venv/bin/python benchmarks/gate_bench.py [--radius 4] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_bench  # noqa: E402  (the data, its conversion and the held-out list)

STARTS = {"2 cm / 1 deg": (0.02, 1.0), "0.3 m": (0.3, 0.0), "0.6 m": (0.6, 0.0), "15 deg": (0.0, 15.0),
          "0.3 m + 10 deg": (0.3, 10.0)}


def _moved(t: np.ndarray, metres: float, degrees: float, rng: np.random.Generator) -> np.ndarray:
    from scanbot.geometry import pose_matrix, rot_z
    a = rng.uniform(0, 2 * np.pi)
    return t @ pose_matrix(rot_z(np.radians(degrees) * rng.choice([-1.0, 1.0])),
                           [metres * np.cos(a), metres * np.sin(a), 0.0])


def _pair_job(args) -> list[dict]:
    import gtsam

    from scanbot.geometry import invert, rotation_angle_deg
    from scanbot.recon.clouds import CloudStore
    from scanbot.recon.config import ReconConfig
    from scanbot.recon.register import Pair

    import open3d as o3d
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cache, a, b, t_true, step_m, seed = args
    config = ReconConfig()
    store = CloudStore(Path(cache), 2)
    pair = Pair(store.get(a), store.get(b), config, step_m, (store.get_features(a), store.get_features(b)), seed)
    rng = np.random.default_rng(seed)
    out = []
    for name, (m, d) in STARTS.items():
        start = _moved(t_true, m, d, rng)
        t, kept = pair.icp(start)
        e = invert(t_true) @ t
        err_m, err_deg = float(np.linalg.norm(e[:3, 3])), rotation_angle_deg(e[:3, :3])
        meas = pair.measure(t, start)
        info, _ = pair.information(t, kept)
        xi = gtsam.Pose3(t).localCoordinates(gtsam.Pose3(t_true))
        out.append({"start": name, "err_m": err_m, "err_deg": err_deg, "overlap": meas["overlap"],
                    "free_space": meas["free_space"], "back_facing": meas["back_facing"],
                    "rmse_share": meas["rmse"] / pair.gates.max_rmse_m,
                    "explained": meas["explained"] / pair.n_feat if pair.feature_vote else None,
                    "chi2": float(xi @ info @ xi), "passes": not pair.judge(t, meas, None)})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=4.0)
    ap.add_argument("--keep", type=Path)
    args = ap.parse_args()
    folder = real_bench.data_folder()
    if folder is None:
        print("gate_bench: skipped: no Matterport data (see benchmarks/real_bench.py)")
        return 0
    from scanbot.geometry import invert
    from scanbot.recon.config import ReconConfig

    truth = real_bench.development_set(folder)
    work = args.keep or Path(tempfile.mkdtemp(prefix="gate_bench_"))
    cache, step_m = real_bench.prepared_clouds(folder, truth, work)
    config = ReconConfig()
    with ProcessPoolExecutor(2) as ex:
        ids = sorted(truth)
        pairs = [(a, b) for k, a in enumerate(ids) for b in ids[:k]
                 if np.linalg.norm(truth[a][:3, 3] - truth[b][:3, 3]) <= args.radius]
        rows = [r | {"distance_m": float(np.linalg.norm(truth[a][:3, 3] - truth[b][:3, 3]))}
                for (a, b), res in zip(pairs, ex.map(_pair_job, [(str(cache), a, b, invert(truth[b]) @ truth[a], step_m, k)
                                                                 for k, (a, b) in enumerate(pairs)]))
                for r in res]
    right = [r for r in rows if r["err_m"] < 0.05 and r["err_deg"] < 2.0]
    wrong = [r for r in rows if r["err_m"] > 0.15 or r["err_deg"] > 5.0]
    print(f"# gate benchmark: {len(truth)} real viewpoints, {len(pairs)} pairs within {args.radius:g} m, "
          f"{len(rows)} ICP results: {len(right)} right, {len(wrong)} wrong, {len(rows) - len(right) - len(wrong)} "
          f"between; {os.cpu_count()} cores\n")
    print("| statistic | gate today | right: quantiles | right passing | wrong: quantiles | wrong passing |")
    print("|---|---|---|---|---|---|")
    gates = {"overlap": (">=", config.min_overlap), "free_space": (">=", config.min_free_space),
             "back_facing": ("<=", config.max_back_facing), "rmse_share": ("<=", 1.0),
             "explained": (">=", config.visual_min_share)}
    for key, (op, limit) in gates.items():
        r = np.array([x[key] for x in right if x[key] is not None])
        w = np.array([x[key] for x in wrong if x[key] is not None])
        ok = (lambda v: v >= limit) if op == ">=" else (lambda v: v <= limit)
        # the tails a gate cuts: a right result's worst quantiles, a wrong one's best
        pr, pw = ((5, 25, 50), (50, 75, 95)) if op == ">=" else ((50, 95, 99), (5, 25, 50))
        q = lambda v, ps: " / ".join(f"{np.percentile(v, p):.3g}" for p in ps) if len(v) else "-"  # noqa: E731
        share = lambda v: f"{100 * ok(v).mean() if len(v) else 0:.0f} % ({len(v)})"  # noqa: E731
        print(f"| {key} | {op} {limit:g} | {'/'.join(map(str, pr))} %: {q(r, pr)} | {share(r)} "
              f"| {'/'.join(map(str, pw))} %: {q(w, pw)} | {share(w)} |")
    passed_r = sum(x["passes"] for x in right)
    passed_w = sum(x["passes"] for x in wrong)
    print(f"\nall gates: {passed_r} of {len(right)} right results pass, {passed_w} of {len(wrong)} wrong ones")
    chi2 = np.array([x["chi2"] for x in right])
    print(f"chi-square of the right results against their information (icp_effective_points "
          f"{config.icp_effective_points:g}): median {np.median(chi2):.2f} (chi-square of 6 dof: 5.35), 90 % "
          f"{np.percentile(chi2, 90):.2f} (10.6)")
    by_start = {}
    for x in rows:
        by_start.setdefault(x["start"], []).append(x)
    print("\n| start | results | right | wrong | wrong passing every gate |")
    print("|---|---|---|---|---|")
    for name, xs in by_start.items():
        rr = [x for x in xs if x in right]
        ww = [x for x in xs if x in wrong]
        print(f"| {name} | {len(xs)} | {len(rr)} | {len(ww)} | {sum(x['passes'] for x in ww)} |")
    near = [x for x in rows if x["start"] == "2 cm / 1 deg"]
    em, ed = np.median([x["err_m"] for x in near]), np.median([x["err_deg"] for x in near])
    print(f"\nfrom the 2 cm / 1 deg start ({len(near)} pairs): ICP lands a median {100 * em:.1f} cm / {ed:.2f} deg "
          f"from Matterport's alignment (90 %: {100 * np.percentile([x['err_m'] for x in near], 90):.1f} cm / "
          f"{np.percentile([x['err_deg'] for x in near], 90):.2f} deg); per axis (/ 1.54, the median norm of a 3D "
          f"normal): {100 * em / 1.54:.2f} cm = {em / 1.54 / step_m:.2f} x the {100 * step_m:.1f} cm step, "
          f"{ed / 1.54:.2f} deg = {np.radians(ed / 1.54) / step_m:.2f} rad per metre of step "
          f"(recon's step_floor_m_per_m {config.step_floor_m_per_m:g}, step_floor_rad_per_m "
          f"{config.step_floor_rad_per_m:g})")
    if args.keep:
        (work / "gate_results.json").write_text(json.dumps(rows))
    else:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
