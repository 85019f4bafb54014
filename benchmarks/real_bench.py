"""Registration on real Matterport Pro panoramas, judged against Matterport's own alignment.

Data: house 17DRP5sb8fy of Matterport3D, as the public repository lpercc/HA3D_simulator holds it (48
viewpoints: ``matterport_skybox_images/<id>_skybox<k>_sami.jpg``, the six 1024 x 1024 colour faces;
``matterport_panorama_depth/<id>.png``, 2048 x 512, the side faces 1-4 of MatterSim's range skybox side by
side in 6.4 cm steps (its 0.25 mm uint16 without the low byte: HA3D's ``concat_skybox.concat``); poses in
``connectivity/17DRP5sb8fy_connectivity.json``). Matterport3D's terms allow research use only: the files
stay out of this repository. Put them (the scan folder and the connectivity file) in ``.data/ha3d/`` of
the checkout (git-ignored) or point ``SCANBOT_HA3D`` at such a folder; without them this script says so
in one line and exits 0.

Ten viewpoints are held out for an independent check (``HELD_OUT``) and are never used here; the other
38 are the development set. For the generic cases the faces are resampled to 2048 x 1024
equirectangular panoramas as ``capture import matterport`` resamples them (range only where the four
side faces have it) and imported with ``scanbot capture import generic``; the scans are visited in a
nearest-neighbour walk from the first viewpoint (a surveyor's order).

Cases (defaults of ``scanbot recon``, 2 workers):
* ``generic``: the generic layout, every prior moved by a random 0.15 m in the plane and turned by 5 deg
  (seeded);
* ``matterport``: ``scanbot capture import matterport`` of the scan folder (colour from the skyboxes,
  range from HA3D's depth band), the same priors;
* ``visual``: the generic layout with no priors at all (``--priors visual``).

Per case: scans, how many any registration could join to scan 0 (``joinable``: the pairs that overlap
at Matterport's own alignment), registered (the verdict), each scan's 95 % bound and how many scans lie beyond it
(relative to scan 0, against Matterport's alignment as is and after a rigid and a similarity fit: ``over_bound``), ATE against Matterport's alignment
(after a rigid fit and after a similarity fit), pairs kept / rejected with reasons, seconds; then
``scanbot report`` of the recon folder at its defaults: its seconds and the links and scans that pass;
and the kept pairs' median error against Matterport's alignment, as it is and after one frame offset
and scale common to every scan (``pair_errors``: a diagnosis of the data, used nowhere else).

    .venv/bin/python benchmarks/real_bench.py [--case generic|matterport|visual|all] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
HOUSE = "17DRP5sb8fy"
HELD_OUT = ("0f37bd07", "e34dcf54", "50c24145", "6800f98e", "10c252c9", "8ccf449f", "cb66d426", "1e869688",
            "8a0f2f1a", "51857544")
"""First 8 hex digits of the viewpoints reserved for an independent check: never read here."""


def data_folder() -> Path | None:
    """The folder holding ``17DRP5sb8fy/`` and ``17DRP5sb8fy_connectivity.json``, or None."""
    for cand in [os.environ.get("SCANBOT_HA3D"), ROOT / ".data" / "ha3d"]:
        if cand and (Path(cand) / HOUSE / "matterport_panorama_depth").is_dir():
            return Path(cand)
    return None


def development_set(folder: Path) -> dict[str, np.ndarray]:
    """Viewpoint id -> world_from_cam (scanbot's camera frame) of the 38 development viewpoints."""
    from scanbot.capture.importers.matterport import read_connectivity
    conn = folder / f"{HOUSE}_connectivity.json"
    if not conn.is_file():
        conn = folder / "connectivity" / f"{HOUSE}_connectivity.json"
    poses = read_connectivity(conn)
    have = {p.stem for p in (folder / HOUSE / "matterport_panorama_depth").glob("*.png")}
    return {k: v for k, v in poses.items() if k in have and not k.startswith(HELD_OUT)}


def walk(poses: dict[str, np.ndarray]) -> list[str]:
    """A nearest-neighbour walk through the viewpoints from the first one (sorted ids)."""
    ids = sorted(poses)
    order, left = [ids[0]], set(ids[1:])
    while left:
        here = poses[order[-1]][:3, 3]
        nxt = min(left, key=lambda i: (float(np.linalg.norm(poses[i][:3, 3] - here)), i))
        order.append(nxt)
        left.remove(nxt)
    return order


def offset_priors(truth: dict[str, np.ndarray], metres: float, degrees: float, seed: int) -> dict[str, np.ndarray]:
    """Each pose moved by ``metres`` in a random direction of the plane and turned by +-``degrees`` about z."""
    from scanbot.geometry import rot_z
    rng = np.random.default_rng(seed)
    out = {}
    for i in sorted(truth):
        a = rng.uniform(0, 2 * np.pi)
        p = truth[i].copy()
        p[:3, 3] += metres * np.array([np.cos(a), np.sin(a), 0.0])
        p[:3, :3] = rot_z(np.radians(degrees) * rng.choice([-1.0, 1.0])) @ p[:3, :3]
        out[i] = p
    return out


def write_generic(folder: Path, out: Path, priors: dict[str, np.ndarray] | None) -> None:
    """The panoramas of ``priors`` (or of the development set) as a generic folder: rgb/ and depth/ (mm)
    2048 x 1024 equirectangular, resampled from the skyboxes and HA3D's depth band as
    ``capture import matterport`` resamples them; poses.json (the priors) and order.txt (the walk)."""
    from PIL import Image

    from scanbot.capture.importers.matterport import band_faces, read_raw_depth_any, skybox_to_equirect

    (out / "rgb").mkdir(parents=True, exist_ok=True)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    src = folder / HOUSE
    for i in priors:
        faces = [np.asarray(Image.open(src / "matterport_skybox_images" / f"{i}_skybox{k}_sami.jpg").convert("RGB"))
                 for k in range(6)]
        depth_faces = band_faces(read_raw_depth_any(src / "matterport_panorama_depth" / f"{i}.png"))
        colour, range_m = skybox_to_equirect(faces, depth_faces, 2048)
        Image.fromarray(colour).save(out / "rgb" / f"{i}.jpg", quality=95)
        Image.fromarray(np.rint(range_m * 1000).astype(np.uint16)).save(out / "depth" / f"{i}.png")
    (out / "poses.json").write_text(json.dumps({i: np.round(p, 9).tolist() for i, p in priors.items()}))
    (out / "order.txt").write_text("\n".join(walk(priors)) + "\n")


def prepared_clouds(folder: Path, truth: dict[str, np.ndarray], work: Path) -> tuple[Path, float]:
    """(cache folder, range step): the development set imported as a generic capture at its true poses
    into ``work`` and every scan's cloud prepared as ``scanbot recon`` prepares it (recon/cache/ layout),
    done once per ``work`` folder."""
    from concurrent.futures import ProcessPoolExecutor

    from scanbot import formats
    from scanbot.recon.config import ReconConfig
    from scanbot.recon.reconstruct import _prepare_job

    gen, cap, cache = work / "generic", work / "capture", work / "cache"
    if not (cap / formats.CAPTURE_JSON).is_file():
        write_generic(folder, gen, truth)
        subprocess.run([str(Path(sys.executable).parent / "scanbot"), "capture", "import", "generic", str(gen), "-o",
                        str(cap), "--depth-unit", "0.001"], check=True, stdout=subprocess.DEVNULL)
    doc = formats.read_capture(cap)
    step_m = float(doc["depth"].get("step_m", formats.DEPTH_UNIT_M))
    jobs = [(str(cap), s, ReconConfig(), str(cache), step_m, np.array([0.0, 0.0, 1.0])) for s in doc["scans"]
            if not (cache / f"{s['id']}.npz").is_file()]
    with ProcessPoolExecutor(2) as ex:
        list(ex.map(_prepare_job, jobs))
    return cache, step_m


def fit(est: dict[str, np.ndarray], truth: dict[str, np.ndarray], scale: bool) -> dict[str, np.ndarray]:
    """The estimated positions moved onto Matterport's by the best rigid (or similarity) fit (Umeyama)."""
    ids = sorted(est)
    a = np.array([est[i][:3, 3] for i in ids])
    b = np.array([truth[i][:3, 3] for i in ids])
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    c = float(np.trace(np.diag(s) @ d) / ((a - ma) ** 2).sum()) if scale else 1.0
    return dict(zip(ids, c * (a - ma) @ r.T + mb))


def ate(est: dict[str, np.ndarray], truth: dict[str, np.ndarray], scale: bool) -> tuple[float, float]:
    """(RMSE, max) of the positions after the best rigid (or similarity) fit."""
    moved = fit(est, truth, scale)
    e = np.array([np.linalg.norm(p - truth[i][:3, 3]) for i, p in moved.items()])
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


def over_bound(est: dict[str, np.ndarray], truth: dict[str, np.ndarray], verdict: dict) -> dict[str, dict]:
    """Each connected scan's position relative to scan 0 against Matterport's, over its stated 95 % bound:
    ``as is`` (both relative to scan 0, in its frame), and after a rigid and a similarity fit of all the
    positions (the data and Matterport's poses differ by about 1.2 deg and 1.7 % in scale, which no
    estimate from the data can see: ``pair_errors``)."""
    from scanbot.geometry import invert

    first = verdict["scans"][0]["id"]
    out: dict[str, dict] = {"as is": {}, "rigid fit": {}, "similarity fit": {}}
    if first not in est:
        return out
    moved = {"rigid fit": fit(est, truth, False), "similarity fit": fit(est, truth, True)}
    for e in verdict["scans"][1:]:
        i = e["id"]
        if i not in est or not e.get("bound_m"):
            continue
        rel = (invert(est[first]) @ est[i])[:3, 3] - (invert(truth[first]) @ truth[i])[:3, 3]
        out["as is"][i] = float(np.linalg.norm(rel)) / e["bound_m"]
        for k, m in moved.items():
            rel = (m[i] - m[first]) - (truth[i][:3, 3] - truth[first][:3, 3])
            out[k][i] = float(np.linalg.norm(rel)) / e["bound_m"]
    return out


def joinable(cache: Path, truth: dict[str, np.ndarray], step_m: float, first: str) -> int:
    """How many scans the largest geometry could join to scan ``first``: the part of the graph whose
    edges are the pairs within recon's pair radius (its default: 2 x the 2 m hop) that overlap by at least recon's
    ``min_overlap`` at Matterport's own alignment (with the pair's own tolerance). A ceiling for
    "connected" that no registration can pass."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from scanbot.geometry import invert
    from scanbot.recon.clouds import CloudStore
    from scanbot.recon.config import ReconConfig
    from scanbot.recon.reconstruct import hop_and_pair_radius
    from scanbot.recon.register import Trees, overlap_measures, pair_gates

    config, store = ReconConfig(), CloudStore(cache, len(truth))
    _, radius = hop_and_pair_radius(config, None)  # as recon's: these captures have no plan
    ids = sorted(truth)
    edges = []
    for i, a in enumerate(ids):
        for j in range(i):
            b = ids[j]
            t = invert(truth[b]) @ truth[a]
            if np.linalg.norm(t[:3, 3]) > radius:
                continue
            ca, cb = store.get(a), store.get(b)
            ov, _, _ = overlap_measures(ca, cb, Trees(ca, cb), t, pair_gates(ca, cb, config, step_m).tau_m)
            if ov >= config.min_overlap:
                edges.append((i, j))
    e = np.array(edges, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(ids), len(ids)))
    _, label = connected_components(graph, directed=False)
    return int((label == label[ids.index(first)]).sum())


def run_case(name: str, folder: Path, truth: dict[str, np.ndarray], work: Path, extra: list[str]) -> dict:
    """generic: the generic layout, priors 0.15 m / 5 deg off; matterport: ``capture import matterport``
    (skybox colour, HA3D's depth band), the same priors; visual: the generic layout, ``--priors visual``."""
    priors = offset_priors(truth, 0.15, 5.0, seed=1) if name != "visual" else truth
    gen, cap, rec = work / f"{name}-generic", work / f"{name}-capture", work / f"{name}-recon"
    for p in (gen, cap, rec):
        shutil.rmtree(p, ignore_errors=True)
    exe = [str(Path(sys.executable).parent / "scanbot")]
    if name == "matterport":
        gen.mkdir(parents=True)
        (gen / "order.txt").write_text("\n".join(walk(truth)) + "\n")
        conn = folder / f"{HOUSE}_connectivity.json"
        subprocess.run(exe + ["capture", "import", "matterport", str(folder / HOUSE), "-o", str(cap),
                              "--connectivity", str(conn), "--order", str(gen / "order.txt")], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        doc = json.loads((cap / "capture.json").read_text())
        for scan in doc["scans"]:  # the same priors as the generic case
            scan["world_from_cam_prior"] = np.round(priors[scan["id"]], 9).tolist()
        (cap / "capture.json").write_text(json.dumps(doc))
    else:
        write_generic(folder, gen, priors)
        subprocess.run(exe + ["capture", "import", "generic", str(gen), "-o", str(cap), "--depth-unit", "0.001",
                              "--order", str(gen / "order.txt")], check=True, stdout=subprocess.DEVNULL)
    t0 = time.perf_counter()
    done = subprocess.run(exe + ["recon", str(cap), "-o", str(rec), "--workers", "2", "-q"] + extra)
    total = time.perf_counter() - t0
    t0 = time.perf_counter()  # the report a surveyor reads, at its defaults
    subprocess.run(exe + ["report", str(rec), "-o", str(work / f"{name}-report")], stdout=subprocess.DEVNULL)
    report_s = time.perf_counter() - t0
    links = json.loads((work / f"{name}-report" / "report.json").read_text()).get("links", {})
    reg = json.loads((rec / "registration.json").read_text())
    poses = {s["id"]: np.asarray(s["world_from_cam"]) for s in json.loads((rec / "poses.json").read_text())["scans"]
             if s["connected"]}
    v = reg["verdict"]
    pairs = reg["pairs"]
    reasons = Counter(_reason_kind(p["reason"]) for p in pairs if not p["accepted"] or p["pruned"])
    first = v["scans"][0]["id"]
    err = over_bound(poses, truth, v)
    step_m = float(reg.get("depth_step_m") or 0.001)
    return {"case": name, "scans": v["n_scans"], "connected": v["n_connected"], "registered": v["n_registered"],
            "joinable": joinable(rec / "cache", truth, step_m, first),
            "clean": v["clean"], "exit": done.returncode,
            "ate_rigid": ate(poses, truth, False) if len(poses) >= 3 else (float("nan"),) * 2,
            "ate_sim": ate(poses, truth, True) if len(poses) >= 3 else (float("nan"),) * 2,
            "kept": sum(p["accepted"] and not p["pruned"] for p in pairs), "pairs": len(pairs), "reasons": reasons,
            "registration_s": reg["timings_s"]["registration_s"], "total_s": total,
            "bounds": [(e["id"][:8], e.get("bound_m"), e.get("bound_deg"), e["registered"]) for e in v["scans"]],
            "error_over_bound": err, "report_s": report_s, "links": links, "pair_errors": pair_errors(pairs, truth)}


def pair_errors(pairs: list[dict], truth: dict[str, np.ndarray]) -> dict:
    """The kept pairs' median error against Matterport's alignment (cm, deg), as they are and after one
    rotation, translation and scale common to every scan's frame fitted to them (robust least squares):
    what of their error one convention between the panoramas and their poses would explain. A diagnosis
    of the data only: nothing in scanbot uses the fit."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from scanbot.geometry import invert
    kept = [(np.asarray(p["target_from_source"]), invert(truth[p["target_id"]]) @ truth[p["source_id"]])
            for p in pairs if p["accepted"] and not p["pruned"]]
    if len(kept) < 7:
        return {}

    def residuals(x: np.ndarray) -> np.ndarray:
        d = np.eye(4)
        d[:3, :3], d[:3, 3] = Rotation.from_rotvec(x[:3]).as_matrix(), x[3:6]
        out = []
        for t, t_true in kept:
            m = invert(d) @ t_true @ d
            m[:3, 3] /= x[6]
            e = invert(m) @ t
            out.append(np.r_[e[:3, 3], 0.5 * Rotation.from_matrix(e[:3, :3]).as_rotvec()])
        return np.concatenate(out)

    def medians(x: np.ndarray) -> tuple[float, float]:
        r = residuals(x).reshape(-1, 6)
        return (100 * float(np.median(np.linalg.norm(r[:, :3], axis=1))),
                float(np.degrees(2 * np.median(np.linalg.norm(r[:, 3:], axis=1)))))

    x0 = np.r_[np.zeros(6), 1.0]
    fit = least_squares(residuals, x0, loss="soft_l1", f_scale=0.03).x
    return {"n": len(kept), "raw": medians(x0), "fitted": medians(fit),
            "offset_deg": float(np.degrees(np.linalg.norm(fit[:3]))), "scale": float(fit[6])}


def _reason_kind(reason: str) -> str:
    for key in ("overlap", "free-space", "back-face", "RMSE", "features contradict", "from its start", "factor graph",
                "too few", "little overlap"):
        if key in reason:
            return key
    return reason[:40]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=("generic", "matterport", "visual", "all"), default="all")
    ap.add_argument("--keep", type=Path, help="write the folders here and keep them")
    args = ap.parse_args()
    folder = data_folder()
    if folder is None:
        print("real_bench: skipped: no Matterport data (put HA3D's 17DRP5sb8fy in .data/ha3d/ or set SCANBOT_HA3D)")
        return 0
    truth = development_set(folder)
    work = args.keep or Path(tempfile.mkdtemp(prefix="real_bench_"))
    cases = ["generic", "matterport", "visual"] if args.case == "all" else [args.case]
    rows = [run_case(c, folder, truth, work, ["--priors", "visual"] if c == "visual" else []) for c in cases]
    print(f"\nreal_bench: {len(truth)} real Matterport Pro viewpoints of {HOUSE} (ten held out), "
          f"recon defaults, {os.cpu_count()} cores\n")
    print("| case | scans | joinable at Matterport's alignment | connected | registered (verdict) | ATE rigid cm (max) "
          "| ATE similarity cm (max) | pairs kept / tried | rejected by | registration s | total s | exit |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['case']} | {r['scans']} | {r['joinable']} | {r['connected']} | {r['registered']} | "
              f"{100 * r['ate_rigid'][0]:.2f} ({100 * r['ate_rigid'][1]:.2f}) | {100 * r['ate_sim'][0]:.2f} "
              f"({100 * r['ate_sim'][1]:.2f}) | {r['kept']} / {r['pairs']} | "
              f"{', '.join(f'{k} {n}' for k, n in r['reasons'].most_common())} | {r['registration_s']:.1f} | "
              f"{r['total_s']:.1f} | {r['exit']} |")
    print("\n| case | report s | links passing | scans passing | link limit cm | link error (median) cm: median (max) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        lk = r["links"]
        med = [k["median_m"] for k in lk.get("links", [])] or [float("nan")]
        print(f"| {r['case']} | {r['report_s']:.1f} | {lk.get('n_links_pass')} / {lk.get('n_links')} | "
              f"{lk.get('n_scans_pass')} / {lk.get('n_scans')} | {100 * lk.get('limit_m', float('nan')):.1f} | "
              f"{100 * np.median(med):.2f} ({100 * max(med):.2f}) |")
    print("\n| case | connected scans past scan 0 | beyond their 95 % bound (relative to scan 0, against Matterport): "
          "as is / after a rigid fit / after a similarity fit | largest error / bound: the same three |")
    print("|---|---|---|---|")
    for r in rows:
        kinds = [list(r["error_over_bound"][k].values()) or [float("nan")] for k in r["error_over_bound"]]
        print(f"| {r['case']} | {len(kinds[0])} | {' / '.join(str(sum(x > 1 for x in q)) for q in kinds)} | "
              f"{' / '.join(f'{max(q):.2f}' for q in kinds)} |")
    print("\n| case | kept pairs | median error cm / deg | after one common frame offset and scale: cm / deg "
          "| that offset deg | range scale over Matterport's |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        pe = r["pair_errors"]
        if pe:
            print(f"| {r['case']} | {pe['n']} | {pe['raw'][0]:.2f} / {pe['raw'][1]:.2f} | {pe['fitted'][0]:.2f} / "
                  f"{pe['fitted'][1]:.2f} | {pe['offset_deg']:.2f} | {1 / pe['scale']:.4f} |")
    for r in rows:
        print(f"\n{r['case']}: each scan's 95 % bound (cm / deg; * = registered)")
        print("  " + "  ".join(f"{i} {100 * (m or 0):.1f}/{(d or 0):.2f}{'*' if ok else ''}" for i, m, d, ok in r["bounds"]))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
