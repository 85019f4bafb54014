"""Registration without a truth: what a surveyor signs a registration off with (docs/formats.md,
"Report", section "Links and scans").

Everything here is measured on a recon folder alone (its cached clouds, poses.json and
registration.json), so a second reader can recompute it:

* a **link** is a pair the factor graph kept. Its error is the spread of the point-to-plane residuals
  between the two clouds placed by the **final** poses, in their overlap: every point of either cloud
  with a point of the other within the pair's overlap tolerance (``register.pair_gates``: 5 cm, grown
  with the pair's depth noise), its residual ``|n . (p - q)|`` along the other point's normal. Median
  and 90th percentile, over both directions.
* the link's **overlap**: the share of the smaller cloud with such a correspondence;
* its **strength**: 1 sigma of its translation along its weakest direction, from its information
  matrix alone (rotation marginalised), the direction in the world frame; ``inf`` where the pair
  measures nothing (a corridor's axis).
* a link **passes** when its median error is at most the link limit (``--max-link-error``; by default
  ``DEFAULT_LINK_SIGMAS`` x the capture's depth noise);
* a **scan** passes when it is connected, the verdict registered it (its marginal's 95 % bound) and
  none of its links is over the link limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scanbot.geometry import invert, transform_points

DEFAULT_LINK_SIGMAS = 2.0
"""The default link limit on a link's median error, in sigmas of a typical pair's depth noise
(``register.pair_gates``' sigma). Right links measured 0.81-1.37 sigma on 78 real Matterport pairs
(99th percentile 1.37; benchmarks/link_bench.py) and 0.89-1.93 on the tiny preset's renders
(docs/formats.md, "Link limit")."""


@dataclass
class LinkError:
    median_m: float
    p90_m: float
    overlap: float
    n_residuals: int

    def to_dict(self) -> dict:
        return {"median_m": round(self.median_m, 5), "p90_m": round(self.p90_m, 5),
                "overlap": round(self.overlap, 4), "n_residuals": self.n_residuals}


def _residuals(a: dict, b: dict, b_from_a: np.ndarray, tau_m: float, tree_b) -> np.ndarray:
    """``|n_b . (p_a - q_b)|`` for every point of ``a`` (placed in ``b``'s frame) with a point of ``b``
    within ``tau_m``."""
    p = transform_points(b_from_a, np.asarray(a["points"], np.float64))
    d, j = tree_b.query(p, distance_upper_bound=tau_m)
    hit = np.isfinite(d)
    q, n = np.asarray(b["points"], np.float64)[j[hit]], np.asarray(b["normals"], np.float64)[j[hit]]
    return np.abs(np.einsum("ij,ij->i", p[hit] - q, n))


def link_error(source: dict, target: dict, world_from_source: np.ndarray, world_from_target: np.ndarray,
               tau_m: float, trees=None) -> LinkError:
    """The cloud-to-cloud error of two prepared clouds (camera frames: ``points``, ``normals``) at the
    given poses: point-to-plane residuals within ``tau_m``, both directions. ``trees``: the clouds'
    KD-trees (camera frames), when built already."""
    from scipy.spatial import cKDTree

    t = invert(world_from_target) @ world_from_source  # target_from_source
    tree_s, tree_t = trees or (cKDTree(source["points"]), cKDTree(target["points"]))
    fwd = _residuals(source, target, t, tau_m, tree_t)
    bwd = _residuals(target, source, invert(t), tau_m, tree_s)
    smaller = (len(fwd), len(source["points"])) if len(source["points"]) <= len(target["points"]) \
        else (len(bwd), len(target["points"]))
    r = np.concatenate([fwd, bwd])
    if not len(r):
        return LinkError(float("inf"), float("inf"), 0.0, 0)
    return LinkError(float(np.median(r)), float(np.quantile(r, 0.9)), smaller[0] / max(smaller[1], 1), len(r))


def strength(information: np.ndarray, world_from_source: np.ndarray) -> tuple[float, list[float]]:
    """(1 sigma of the translation along its weakest direction, that direction in the world frame) of
    a pair factor's information (6 x 6, GTSAM's order: rotation, then translation, in the source
    frame). The rotation is marginalised (the Schur complement); a direction the pair does not
    measure has sigma ``inf``."""
    info = np.asarray(information, float)
    rr, rt, tt = info[:3, :3], info[:3, 3:], info[3:, 3:]
    schur = tt - rt.T @ np.linalg.pinv(rr, rcond=1e-12, hermitian=True) @ rt
    w, v = np.linalg.eigh(0.5 * (schur + schur.T))
    weakest = v[:, 0]
    sigma = float(1.0 / np.sqrt(w[0])) if w[0] > 1e-9 * max(w[-1], 1e-300) else float("inf")
    axis = np.asarray(world_from_source, float)[:3, :3] @ weakest
    axis = axis if axis[np.argmax(np.abs(axis))] > 0 else -axis  # one sign for one line
    return sigma, [round(float(c), 3) for c in axis]


def link_limit(noise_m: list[float], step_m: float, sigmas: float = DEFAULT_LINK_SIGMAS) -> float:
    """The default link limit: ``sigmas`` x the depth noise of a typical pair of the capture,
    sqrt(2 noise^2 + step^2 / 6) with the median cloud noise (``register.pair_gates``' sigma)."""
    n = float(np.median(noise_m)) if len(noise_m) else 0.0
    return float(sigmas * np.sqrt(2 * n ** 2 + step_m ** 2 / 6.0))


def depth_step_of(reg: dict) -> float:
    """The capture's range step (registration.json's ``depth_step_m``, else the capture's, else 1 mm)."""
    import json

    from scanbot import formats
    if reg.get("depth_step_m"):
        return float(reg["depth_step_m"])
    cap = formats.capture_dir_of(reg)
    depth = json.loads((cap / formats.CAPTURE_JSON).read_text()).get("depth", {}) if cap else {}
    return float(depth.get("step_m", depth.get("unit_m", formats.DEPTH_UNIT_M)))


def kept(pair: dict) -> bool:
    return bool(pair["accepted"]) and not pair.get("pruned")


def measure_links(recon, reg: dict, poses_doc: dict, limit_m: float | None = None) -> dict:
    """The ``links`` section of report.json for a recon folder: every kept pair's error, overlap and
    strength, every dropped pair and why, every scan's hold (its marginal's bounds from the verdict)
    and worst link, and the pass counts against the link limit (``limit_m``; None: the capture's
    default, ``link_limit``)."""
    import json
    from pathlib import Path

    from scipy.spatial import cKDTree

    from scanbot import formats
    from scanbot.recon.config import ReconConfig
    from scanbot.recon.register import pair_gates

    recon = Path(recon)
    cfg_path = recon / formats.RECON_CONFIG
    config = ReconConfig()
    if cfg_path.is_file():  # the settings the pairs were judged with (an older folder's unknown keys aside)
        from dataclasses import fields
        known = {f.name for f in fields(ReconConfig)}
        config = ReconConfig.from_dict({k: v for k, v in json.loads(cfg_path.read_text()).items() if k in known},
                                       str(cfg_path))
    step_m = depth_step_of(reg)
    noise = [v for v in (reg.get("noise_m_per_scan") or {}).values() if v is not None]
    limit = float(limit_m) if limit_m is not None else link_limit(noise, step_m)
    # every scan's pose: a scan left unconnected has its composed one, and the links among such scans
    # (a cluster the graph could not join to scan 0) are measured at those
    poses = {s["id"]: np.asarray(s["world_from_cam"], float) for s in poses_doc["scans"]}
    clouds: dict[str, dict] = {}

    def cloud(scan_id: str) -> dict:
        if scan_id not in clouds:
            path = recon / formats.RECON_CACHE / f"{scan_id}.npz"
            with np.load(path) as z:
                c = {k: z[k] for k in ("points", "normals")}
                c["noise_m"] = float(z["noise_m"]) if "noise_m" in z.files else 0.0
            c["tree"] = cKDTree(c["points"])
            clouds[scan_id] = c
        return clouds[scan_id]

    links, dropped = [], []
    for p in reg["pairs"]:
        s, t = p["source_id"], p["target_id"]
        if not kept(p):
            dropped.append({"source": s, "target": t, "distance_m": p["prior_distance_m"], "reason": p["reason"]})
            continue
        a, b = cloud(s), cloud(t)
        tau = pair_gates(a, b, config, step_m).tau_m
        e = link_error(a, b, poses[s], poses[t], tau, (a["tree"], b["tree"]))
        sigma, axis = strength(np.asarray(p["information"], float), poses[s]) if p.get("information") \
            else (float("inf"), [0.0, 0.0, 0.0])
        links.append({"source": s, "target": t, "tau_m": round(tau, 5), **e.to_dict(),
                      "distance_m": round(float(np.linalg.norm(poses[s][:3, 3] - poses[t][:3, 3])), 4),
                      "weakest_sigma_m": None if not np.isfinite(sigma) else round(sigma, 6),
                      "weakest_axis": axis, "passes": bool(e.median_m <= limit)})
    held = {e["id"]: e for e in reg["verdict"].get("scans", [])}
    scans = []
    for s in poses_doc["scans"]:
        mine = [k for k in links if s["id"] in (k["source"], k["target"])]
        worst = max(mine, key=lambda k: k["median_m"], default=None)
        v = held.get(s["id"], {})
        registered = bool(v.get("registered", False))
        row = {"id": s["id"], "connected": bool(s["connected"]), "registered": registered,
               "bound_m": v.get("bound_m"), "bound_axis": v.get("bound_axis"), "bound_deg": v.get("bound_deg"),
               "n_links": len(mine),
               "worst_link": None if worst is None else f"{worst['source']} - {worst['target']}",
               "worst_link_median_m": None if worst is None else worst["median_m"]}
        fails = ([] if s["connected"] else ["not connected"]) \
            + ([] if registered or not s["connected"] else ["not registered within the tolerance"]) \
            + [f"link {k['source']} - {k['target']} over the limit" for k in mine if not k["passes"]]
        scans.append({**row, "passes": not fails, "why": "; ".join(fails)})
    return {"limit_m": round(limit, 5), "limit_from": "--max-link-error" if limit_m is not None else
            f"{DEFAULT_LINK_SIGMAS:g} x the depth noise of a typical pair (median cloud noise, range step)",
            "n_links": len(links), "n_links_pass": sum(k["passes"] for k in links),
            "n_scans": len(scans), "n_scans_pass": sum(s["passes"] for s in scans),
            "links": links, "dropped": dropped, "scans": scans}
