"""The registration verdict: a statement about uncertainty, from the final factor graph.

* A scan is **registered** when kept pair factors join it to scan 0 and the 95 % bounds of its marginal,
  relative to scan 0 and relative to each earlier hop neighbour it keeps a pair with (Eq. 5's
  neighbours), are within the tolerance
  (``ReconConfig.tolerance_m`` / ``tolerance_deg``). A scan placed along some direction by the odometry
  alone is "registered to +-X cm along (axis)" and fails when X is over the tolerance.
* The **hop rule holds** when every pair within the hop limit and in sight (in the final poses, and every
  hop pair of the plan, tried or not) has a registered factor that the optimiser kept.
* The verdict is **clean** when every scan is connected and registered and the hop rule holds;
  ``scanbot recon`` and ``plan-and-scan`` exit 4 when it is not.
"""

from __future__ import annotations

import numpy as np

from scanbot.plan import hop
from scanbot.recon.posegraph import Solution, bound_of_covariance


def pair_bound(r, solution: Solution, tolerance: tuple[float, float]) -> dict:
    """The 95 % bounds of the motion between a kept pair's two scans. The pair's own covariance, as the
    marginals count it, bounds it from above (every other factor only adds information); where that bound is over the
    tolerance, the joint marginal of the two scans gives the exact one."""
    src = solution.poses[r.source_idx]
    try:
        own = bound_of_covariance(solution.pair_covariance(r), src)
    except np.linalg.LinAlgError:
        own = {"position_m": np.inf, "rotation_deg": np.inf, "axis": [0.0, 0.0, 0.0]}
    if own["position_m"] <= tolerance[0] and own["rotation_deg"] <= tolerance[1]:
        return own
    return solution.bound(r.source_idx, relative_to=r.target_idx)


def _axis_text(axis) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in axis) + ")"


def verdict_of(records: list, ids: list[str], max_hop_m: float, connected: list[int], solution: Solution,
               plan_pairs: dict[tuple[int, int], float] | None = None, rounds: bool = False,
               tolerance: tuple[float, float] = (0.03, 1.0)) -> dict:
    """The verdict on the final graph (module docstring). With ``rounds`` (a close-loop round's capture:
    scans taken later to link the earlier ones) a scan may hang on a later scan: connected to scan 0 is
    what counts."""
    n = len(ids)
    poses = {k: solution.poses[k] for k in connected if k in solution.poses}
    kept = [r for r in records if r.accepted and not r.pruned]

    def distance(r) -> float:  # in the map plane, as the hop rule measures
        if r.source_idx in poses and r.target_idx in poses:
            return float(np.linalg.norm(poses[r.source_idx][:2, 3] - poses[r.target_idx][:2, 3]))
        return r.prior_distance_m

    by_key = {(r.source_idx, r.target_idx): r for r in records}
    failed = {(r.source_idx, r.target_idx): (distance(r), r.reason) for r in records
              if hop.within(distance(r), max_hop_m) and r.line_of_sight is not False and not (r.accepted and not r.pruned)}
    for key, d in (plan_pairs or {}).items():
        r = by_key.get(key)
        if r is None:
            failed[key] = (d, "not tried: out of sight or range in the composed poses")
        elif not (r.accepted and not r.pruned):
            failed.setdefault(key, (d, r.reason))
    earlier = {k: [] for k in range(n)}
    for r in kept:
        earlier[max(r.source_idx, r.target_idx)].append(min(r.source_idx, r.target_idx))
    alone = []
    for k in range(1, n):
        if not earlier[k]:
            tried = [r for r in records if k in (r.source_idx, r.target_idx) and min(r.source_idx, r.target_idx) < k]
            why = "; ".join(f"{ids[min(r.source_idx, r.target_idx)]}: {r.reason}" for r in tried[:3]) or \
                "no earlier scan was close enough to try"
            alone.append({"scan": ids[k], "why": why})

    tol_m, tol_deg = tolerance
    seen = set(connected)
    neighbour = {k: [] for k in range(n)}  # (earlier scan, bound) of each kept pair within the hop limit
    for r in kept:
        if r.source_idx in poses and r.target_idx in poses and hop.within(distance(r), max_hop_m):
            later, earlier_scan = max(r.source_idx, r.target_idx), min(r.source_idx, r.target_idx)
            neighbour[later].append((earlier_scan, pair_bound(r, solution, tolerance)))
    scans, not_registered = [], []
    for k in range(n):
        entry = {"id": ids[k], "connected": k in seen}
        why = []
        if k in solution.covariance:
            b = solution.bound(k)
            entry.update(bound_m=round(b["position_m"], 5), bound_axis=b["axis"], bound_deg=round(b["rotation_deg"], 4))
            if b["position_m"] > tol_m or b["rotation_deg"] > tol_deg:
                why.append(f"registered to +-{100 * b['position_m']:.1f} cm along {_axis_text(b['axis'])} and "
                           f"+-{b['rotation_deg']:.2f} deg relative to {ids[0]}")
        else:
            why.append("no marginal: no factor holds it to the others")
        if neighbour[k]:
            j, nb = max(neighbour[k], key=lambda jb: max(jb[1]["position_m"] / tol_m, jb[1]["rotation_deg"] / tol_deg))
            entry.update(worst_neighbour=ids[j], neighbour_bound_m=round(nb["position_m"], 5),
                         neighbour_bound_deg=round(nb["rotation_deg"], 4))
            if nb["position_m"] > tol_m or nb["rotation_deg"] > tol_deg:
                why.append(f"+-{100 * nb['position_m']:.1f} cm along {_axis_text(nb['axis'])} and "
                           f"+-{nb['rotation_deg']:.2f} deg relative to its hop neighbour {ids[j]}")
        if k not in seen:
            why.insert(0, "no kept pair joins it to " + ids[0])
        entry["registered"] = not why
        if why:
            entry["why"] = "; ".join(why)
            not_registered.append({"scan": ids[k], "why": entry["why"]})
        scans.append(entry)
    all_connected = len(connected) == n and (rounds or not alone)
    all_registered = not not_registered
    return {
        "clean": all_connected and all_registered and not failed,
        "all_connected": all_connected,
        "all_registered": all_registered,
        "hop_rule_holds": not failed,
        "n_scans": n, "n_connected": len(connected), "n_registered": n - len(not_registered),
        "tolerance_m": tol_m, "tolerance_deg": tol_deg,
        "not_connected": [ids[k] for k in range(n) if k not in seen],
        "not_registered": not_registered,
        "registered_to_no_earlier_scan": alone,
        "hop_pairs_rejected": [{"source": ids[s], "target": ids[t], "distance_m": round(d, 4), "reason": why}
                               for (s, t), (d, why) in sorted(failed.items())],
        "rejected_by_factor_graph": [{"source": r.source_id, "target": r.target_id, "residual_m": r.residual_m,
                                      "residual_deg": r.residual_deg, "reason": r.reason} for r in records if r.pruned],
        "n_pairs_kept": len(kept),
        "scans": scans,
        "max_hop_m": max_hop_m,
        "from": "the final factor graph and its marginals",
    }
