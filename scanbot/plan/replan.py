"""Plan the scans that fix a run's gaps (``scanbot replan RUN/``; docs/formats.md, "Rounds").

Given the gaps of the last reconstruction (scanbot/gaps.py), propose the fewest extra viewpoints that

1. **link** every component of scans that is not connected to scan 0: a chain of new viewpoints from
   the registered part to the component, each hop at most half the hop limit where it can be (the
   pairs that failed were within the limit: the new pairs are closer, so they share more surface),
   else at most the hop limit; a component joins the registered part once linked (its scans were taken
   earlier in the visit order, and the links register them in the round's recon: paper Eq. 5);
2. **see** the target cells the mesh does not reach: a greedy set cover over the drivable lattice of the
   unreconstructed regions (minus what the linked scans will add), every new viewpoint linked by the
   hop rule to a registered scan, a linked one or an earlier new one (relays, by driving distance, where
   none is), at least the plan's minimum gain each, until the plan's coverage target is reached (the
   rest is the plan's slack, as in the first plan); with a proven lower bound on the viewpoints that
   takes (``cover_lower_bound``).

The new viewpoints follow the tour from the robot's last position, in the order that keeps the hop rule
with respect to the scans already registered. The result is a plan of every viewpoint so far (the old
ones first, marked by round), so that a round is a run folder of its own.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra

from scanbot import formats
from scanbot.errors import ScanbotError
from scanbot.plan.hop import HopRule
from scanbot.plan.hop import within as hop_within
from scanbot.plan.visibility import VisibilityKernel

log = logging.getLogger(__name__)

LINK_SPACING_M = 0.2
"""Lattice of the candidates for new viewpoints."""


@dataclass
class RoundPlan:
    plan: object                 # planner.Plan of every viewpoint, old ones first
    n_old: int
    link: list[int]              # indices (into plan.viewpoints) of the new link viewpoints
    cover: list[int]             # ... and of the new cover viewpoints
    expected_cells: int          # unreconstructed target cells the new and the linked scans will see
    gap_cells: int
    unfixable: list[str]         # what no new viewpoint can fix, in words
    seconds: float


def planned_xy(plan_doc: dict) -> np.ndarray:
    return np.array([[v["x"], v["y"]] for v in plan_doc["viewpoints"]], dtype=float).reshape(-1, 2)


def taken_xy(plan_doc: dict, gaps) -> np.ndarray:
    """(N, 2) where the scans were taken, as the reconstruction estimated it (a robot stops short of a
    pose it cannot reach): the scans' positions in poses.json, else the planned ones."""
    planned = planned_xy(plan_doc)
    xy = gaps.scan_xy
    return xy if xy is not None and xy.shape == planned.shape else planned


def replan(plan_doc: dict, gaps, scan_ids: list[str]) -> RoundPlan:
    """The round plan for ``gaps`` of a run whose plan (every viewpoint so far, in scan order) is
    ``plan_doc``; ``scan_ids[k]`` is the scan taken at viewpoint k."""
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.region import find_region

    t0 = time.perf_counter()
    config = PlanConfig.from_dict(plan_doc["params"])
    grid = gaps.grid
    if gaps.obstacles is not None and gaps.obstacles.any():
        # the map as the reconstruction found it: furniture the map does not show blocks sight and driving,
        # and what it closes in is no floor to drive on
        from scanbot.gridmap import OCCUPIED
        occ = grid.occupancy.copy()
        occ[gaps.obstacles] = OCCUPIED
        if gaps.closed_in is not None:
            occ[gaps.closed_in] = OCCUPIED
        grid = replace(grid, occupancy=occ)
    res = grid.resolution_m
    n_old = len(plan_doc["viewpoints"])
    if len(scan_ids) != n_old:
        raise ScanbotError(f"the plan has {n_old} viewpoints but the capture {len(scan_ids)} scans: replan needs "
                           "the capture of that plan")
    xy_old = taken_xy(plan_doc, gaps)
    ix, iy = grid.world_to_cell(xy_old[:, 0], xy_old[:, 1])
    old_cells = np.stack([ix, iy], axis=1)
    region = find_region(grid, config.robot_radius_m, None, obstacles=gaps.given_obstacles)
    rule = HopRule.of_grid(grid, config.max_hop_m)
    s = max(1, int(round(LINK_SPACING_M / res)))
    lat = np.zeros_like(region.stance)
    lat[::s, ::s] = region.stance[::s, ::s]
    ciy, cix = np.nonzero(lat)
    cand = np.stack([cix, ciy], axis=1).astype(np.int64)
    index = {sid: k for k, sid in enumerate(scan_ids)}
    comps = [[index[i] for i in c if i in index] for c in gaps.components]
    registered = list(comps[0]) if comps else [0]
    anchors = list(registered)   # the registered scans and those of the components linked so far
    new: list[np.ndarray] = []
    link: list[int] = []
    unfixable = []

    # 1. links: the shortest chain of candidates from the registered part to each other component (not
    #    to a scan that saw almost nothing: it stood inside or against something, a link cannot help)
    blind = set(index[i] for i in gaps.blind if i in index)
    for i in sorted(blind):
        if not comps or i not in comps[0]:
            unfixable.append(f"{scan_ids[i]} saw almost nothing (blocked where it stood): not linked; its view "
                             "is covered by the others")
    comps = comps[:1] + [[k for k in c if k not in blind] for c in comps[1:]]
    comps = comps[:1] + [c for c in comps[1:] if c]
    degenerate = _degenerate_components(gaps, comps, scan_ids)
    for comp in comps[1:]:
        if tuple(comp) in degenerate:
            unfixable.append(f"{scan_ids[comp[0]]} ({len(comp)} scan(s)): its pairs within the hop limit failed "
                             "because geometry could not pin a direction down on blank surfaces (a corridor's axis); "
                             "closer scans would see the same: give the walls texture or targets")
            continue
        chain = _link_chain(rule, cand, old_cells, anchors, comp, new, config.max_hop_m)
        if chain is None:
            unfixable.append(f"no chain of drivable positions links {scan_ids[comp[0]]} "
                             f"({len(comp)} scan(s)) to the registered scans")
            continue
        for c in chain:
            link.append(len(new))
            new.append(c)
        anchors += comp

    # 2. cover what the mesh does not reach and the linked scans will not see, with the reach the scans
    #    really had (a scanner may see less far than the plan assumed)
    reach = effective_reach(gaps, old_cells[registered], config.scan_range_m)
    seeing = replace(config, scan_range_m=reach)
    targets = gaps.uncovered.copy()
    kernel = VisibilityKernel(grid.free, gaps.targets, seeing.scan_range_m / res)
    joined = anchors[len(registered):]
    seen_later = np.zeros(targets.size, dtype=bool)
    for cells in ([old_cells[joined]] if joined else []) + ([np.array(new)] if new else []):
        seen_later[kernel.seen(cells[:, 0], cells[:, 1])] = True
    targets &= ~seen_later.reshape(targets.shape)
    stuck = [k for comp in degenerate for k in comp]
    if stuck:  # what only the scans of blank surfaces see: new scans there would be degenerate as well
        blank = np.zeros(targets.size, dtype=bool)
        blank[kernel.seen(old_cells[stuck, 0], old_cells[stuck, 1])] = True
        blank = blank.reshape(targets.shape) & targets
        if blank.any():
            unfixable.append(f"{blank.sum() * res * res:.2f} m2 of floor lies where only scans of blank surfaces "
                             "see; more scans there would not register either")
        targets &= ~blank
    gap_cells = int(gaps.uncovered.sum())
    # enough: what the plan's coverage target still needs once the linked scans are in (the rest of the
    # unreconstructed floor is the plan's slack, as in the first plan)
    need = math.ceil(config.coverage * int(gaps.targets.sum()) - 1e-9)
    expected_before = int(((gaps.reconstructed | seen_later.reshape(targets.shape)) & gaps.targets).sum())
    cover, bound = _cover(rule, grid, region.drivable, seeing, cand, targets,
                          np.vstack([old_cells[anchors]] + ([np.array(new)] if new else [])), need - expected_before)
    first_cover = len(new)
    for c in cover:
        new.append(c)
    seen_new = _seen_by(kernel, targets, cover)
    expected = int(gap_cells - (targets.sum() - seen_new))
    if seen_new < need - expected_before:
        left = (targets.sum() - seen_new) * res * res
        unfixable.append(f"{left:.2f} m2 of the unreconstructed floor no drivable position linked to the "
                         f"registered scans sees in pieces of {config.min_gain_m2:g} m2 or more (the coverage "
                         f"target needs {(need - expected_before - seen_new) * res * res:.2f} m2 more)")
    if not new:  # say what is left that no scan is planned for
        inside = [f for f in gaps.failed_hop_pairs if f["source"] in gaps.components[0] and f["target"] in gaps.components[0]] \
            if gaps.components else []
        if inside:
            unfixable.append(f"{len(inside)} pair(s) within the hop limit failed between scans that are connected "
                             "through others (the model holds them; the hop rule is not kept there)")
        if gaps.wall_holes:
            unfixable.append(f"{len(gaps.wall_holes)} hole(s) in walls ({sum(h['length_m'] for h in gaps.wall_holes):.1f} m) "
                             "that no drivable position linked to the registered scans sees better")
    kinds = [v.get("kind", "cover") for v in plan_doc["viewpoints"]] + \
        ["link" if k < first_cover else "cover" for k in range(len(new))]
    plan = _round_plan(grid, region, config, plan_doc, xy_old[-1], new, kinds, t0,
                       {**(plan_doc.get("stats") or {}),
                        "round": {"first_new": n_old, "link_viewpoints": len(link), "reach_m": reach,
                                  "cover_viewpoints": len(cover), "cover_lower_bound": bound,
                                  "cover_meets_target": bool(seen_new >= need - expected_before), "gap_cells": gap_cells,
                                  "expected_cells": expected, "unfixable": unfixable}})
    # the hop rule of the round: every new viewpoint linked to a registered scan, a scan of a component
    # it links, or an earlier new one
    bad = [n_old + k for k in range(len(new))
           if not rule.linked_to_any(new[k], np.vstack([old_cells[anchors]] + ([np.array(new[:k])] if k else [])))]
    plan.stats["round"]["hop_violations"] = len(bad)
    return RoundPlan(plan, n_old, [n_old + k for k in link], [n_old + first_cover + k for k in range(len(cover))],
                     expected, gap_cells, unfixable, time.perf_counter() - t0)


def _degenerate_components(gaps, comps: list[list[int]], scan_ids: list[str]) -> set[tuple[int, ...]]:
    """The stray components whose every failed hop pair failed as degenerate (gaps.failed_hop_pairs)."""
    member = {scan_ids[k]: j for j, comp in enumerate(comps) for k in comp}
    tried: dict[int, list[bool]] = {}
    for f in gaps.failed_hop_pairs:
        for a, b in ((f["source"], f["target"]), (f["target"], f["source"])):
            if a in member and member[a] > 0 and member.get(b) != member[a]:
                tried.setdefault(member[a], []).append(bool(f.get("degenerate")))
    return {tuple(comps[j]) for j, flags in tried.items() if flags and all(flags)}


def _round_plan(grid, region, config, plan_doc: dict, last: np.ndarray, new: list, kinds: list[str], t0: float,
                stats: dict):
    """The Plan of every viewpoint: the old legs as they were driven, then A* legs on the drivable cells
    (as the reconstruction found them) from the robot's last scan (taken at ``last``) through the new ones."""
    from scipy.spatial import cKDTree

    from scanbot.plan.metrics import evaluate
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.planner import Plan, Viewpoint, region_summary

    to_m = lambda c: np.stack(grid.cell_to_world(c[:, 0], c[:, 1]), axis=1)  # noqa: E731
    xy_old = planned_xy(plan_doc)
    legs = [np.asarray(leg["path"], dtype=float).reshape(-1, 2) for leg in plan_doc["legs"]]
    finder = PathFinder.for_region(region)
    dy, dx = np.nonzero(region.drivable)
    tree = cKDTree(np.stack([dx, dy], axis=1).astype(float))
    here = np.array(grid.world_to_cell(*last), dtype=np.int64)
    prev_xy = last
    start = tuple(int(v) for v in (np.stack([dx, dy], axis=1)[tree.query(here.astype(float))[1]]))
    for c in new:
        path = finder.path(start, (int(c[0]), int(c[1])))
        pts = to_m(np.asarray(path)) if path is not None else to_m(np.array([start, c]))
        legs.append(np.vstack([prev_xy[None], pts]) if not np.allclose(pts[0], prev_xy) else pts)
        start, prev_xy = (int(c[0]), int(c[1])), pts[-1]
    xy = np.vstack([xy_old] + ([to_m(np.array(new))] if new else []))
    metrics, seen = evaluate(grid, region, config, xy, legs)
    metrics.update(planning_time_s=time.perf_counter() - t0, n_steiner=sum(k == "steiner" for k in kinds),
                   cleaned_cells=0, lower_bound=None, gap=None)
    return Plan(method=plan_doc.get("method", "scanbot"), config=config,
                viewpoints=[Viewpoint(float(x), float(y), k) for (x, y), k in zip(xy, kinds)], legs=legs,
                metrics=metrics, region=region_summary(grid, region), stats=stats,
                map_source=plan_doc.get("map", grid.source), seen=seen)


def effective_reach(gaps, scan_cells: np.ndarray, planned_m: float, share: float = 0.8) -> float:
    """How far the registered scans really reconstructed the floor: the largest distance d (in 0.1 m
    steps, at most the planned range) such that, of the target cells a scan sees at d (the nearest
    registered scan d away, in sight), at least ``share`` are reconstructed. The planned range when the
    data cannot tell (too few cells)."""
    grid = gaps.grid
    res = grid.resolution_m
    cells = np.asarray(scan_cells, dtype=np.int64).reshape(-1, 2)
    if not len(cells):
        return planned_m
    iy, ix = np.nonzero(gaps.targets)
    from scipy.spatial import cKDTree
    d, k = cKDTree(cells.astype(float)).query(np.stack([ix, iy], axis=1).astype(float))
    d = d * res
    near = d <= planned_m + 1e-9
    ok = np.zeros(len(ix), dtype=bool)
    rule = HopRule(grid.free, res, planned_m)
    idx = np.flatnonzero(near)
    ok[idx] = rule.linked(np.stack([ix[idx], iy[idx]], axis=1), cells[k[idx]])
    rec = gaps.reconstructed[iy, ix]
    reach = 0.0
    for r in np.arange(0.1, planned_m + 1e-9, 0.1):
        ring = ok & (d > r - 0.1) & (d <= r + 1e-9)
        if ring.sum() < 50:
            continue
        if rec[ring].mean() >= share:
            reach = float(r)
        else:
            break
    return planned_m if reach == 0.0 else min(planned_m, reach)


def _seen_by(kernel, targets: np.ndarray, cells: list) -> int:
    if not len(cells):
        return 0
    c = np.array(cells)
    seen = np.zeros(targets.size, dtype=bool)
    seen[kernel.seen(c[:, 0], c[:, 1])] = True
    return int((seen.reshape(targets.shape) & targets).sum())


def _link_chain(rule: HopRule, cand, old_cells, anchors, comp, new, max_hop_m) -> list[np.ndarray] | None:
    """The fewest candidates that chain the registered scans (and new viewpoints) to ``comp``: hops
    of at most half the hop limit if such a chain exists, else of the hop limit."""
    src = np.vstack([old_cells[anchors]] + ([np.array(new)] if new else []))
    dst = old_cells[comp]
    nodes = np.vstack([src, dst, cand])
    n_src, n_dst = len(src), len(dst)
    for limit in (0.5 * max_hop_m, max_hop_m):
        r = HopRule(rule.free, rule.resolution_m, limit)
        i, j, d = r.pairs(nodes)
        # hops only through candidates: no edge between two given scans
        keep = ~((i < n_src + n_dst) & (j < n_src + n_dst))
        i, j = i[keep], j[keep]
        n = len(nodes)
        g = sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
        dist, pred, _ = dijkstra(g, directed=False, indices=np.arange(n_src), return_predecessors=True,
                              min_only=True)
        reach = dist[n_src:n_src + n_dst]
        if not np.isfinite(reach).any():
            continue
        k = n_src + int(np.argmin(reach))
        chain = []
        p = int(pred[k])
        while p >= n_src + n_dst:
            chain.append(nodes[p])
            p = int(pred[p])
        return chain[::-1]
    return None


def _cover(rule: HopRule, grid, drivable: np.ndarray, config, cand: np.ndarray, targets: np.ndarray,
           anchors: np.ndarray, enough: int) -> tuple[list[np.ndarray], int]:
    """Greedy: the candidate linked to an anchor that newly sees the most targets (at least the minimum
    gain), again and again, until ``enough`` of them are seen; when only candidates out of reach see
    enough, the linked candidate nearest to the best of them by driving (over ``drivable``, as a relay
    chain must go round walls) is added as a relay, while the relays get nearer to it. Returns the
    viewpoints and a proven lower bound on how many candidates it takes to see as many targets as they
    see (plan/bound.py: 0 when there is nothing to see)."""
    from scanbot.plan.bound import lower_bound
    from scanbot.plan.cover import drive_distance
    from scanbot.plan.visibility import add_counts, transpose_sets

    res = grid.resolution_m
    if not targets.any() or not len(cand) or enough <= 0:
        return [], 0
    S = VisibilityKernel(grid.free, targets, config.scan_range_m / res).sets(cand[:, 0], cand[:, 1])
    seers = transpose_sets(S)
    gain = np.diff(S.indptr).astype(np.int64)
    covered = np.zeros(targets.size, dtype=bool)
    min_gain = max(1, int(math.ceil(config.min_gain_m2 / (res * res) - 1e-9)))
    linked = np.zeros(len(cand), dtype=bool)
    used = np.zeros(len(cand), dtype=bool)
    given_up = np.zeros(len(cand), dtype=bool)

    def link_to(cells: np.ndarray) -> None:
        for c in np.asarray(cells, dtype=np.int64).reshape(-1, 2):
            near = np.flatnonzero(~linked & hop_within(rule.distance_m(cand, c[None]), rule.max_hop_m))
            if len(near):
                linked[near[rule.linked(cand[near], np.repeat(c[None], len(near), axis=0))]] = True

    link_to(anchors)
    chosen: list[np.ndarray] = []
    goal, goal_d, to_goal = -1, np.inf, None
    n_seen = 0
    while n_seen < enough:
        worth = (gain >= min_gain) & ~used
        ok = linked & worth
        if ok.any():
            k = int(np.argmax(np.where(ok, gain, -1)))
            goal = -1
        else:
            far = worth & ~given_up
            if not far.any():
                break
            if goal < 0 or given_up[goal]:
                goal, goal_d = int(np.argmax(np.where(far, gain, -1))), np.inf
                to_goal = drive_distance(drivable, int(cand[goal, 0]), int(cand[goal, 1]))[cand[:, 1], cand[:, 0]]
            d = np.where(linked & ~used, to_goal, np.inf)
            k = int(np.argmin(d))
            if not d[k] < goal_d:  # no nearer: the hop rule cannot reach it
                given_up[goal] = True
                goal = -1
                continue
            goal_d = d[k]
        used[k] = True
        chosen.append(cand[k])
        cells = S.indices[S.indptr[k]:S.indptr[k + 1]]
        fresh = cells[~covered[cells]]
        covered[fresh] = True
        n_seen += len(fresh)
        if len(fresh):
            add_counts(gain, seers.indptr, seers.indices, fresh, -1)
        link_to(cand[k])
    return chosen, lower_bound(S, targets.ravel(), min(n_seen, enough), seers).value


def save_round_figure(gaps, rp: RoundPlan, registered_xy: np.ndarray, path: Path) -> Path:
    """The round over the gaps: registered scans black, the new viewpoints numbered (link blue, cover
    red), the path from the robot's last position."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scanbot.plan.figure import draw_map, map_rgb
    img = map_rgb(gaps.grid)
    img[gaps.reconstructed] = (0.72, 0.90, 0.72)
    img[gaps.uncovered] = (0.9, 0.3, 0.3)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    draw_map(ax, gaps.grid, img)
    p = rp.plan
    for leg in p.legs[rp.n_old - 1:]:
        ax.plot(leg[:, 0], leg[:, 1], "-", color="#1f5fbf", lw=1.0)
    reg = np.asarray(registered_xy).reshape(-1, 2)
    ax.scatter(reg[:, 0], reg[:, 1], s=12, c="k", zorder=3, label="registered scan")
    xy = p.xy_m
    for kind, colour, label in (("link", "#1f77b4", "new: links a component"), ("cover", "#d62728", "new: sees a gap")):
        ks = [k for k in range(rp.n_old, len(xy)) if p.viewpoints[k].kind == kind]
        if ks:
            ax.scatter(xy[ks, 0], xy[ks, 1], s=30, c=colour, zorder=4, label=label)
    for k in range(rp.n_old, len(xy)):
        ax.annotate(str(k), xy[k], xytext=(2, 2), textcoords="offset points", fontsize=6, color="#7a0000")
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8)
    ax.set_title(f"round plan: {len(xy) - rp.n_old} new viewpoints ({len(rp.link)} link, {len(rp.cover)} cover)",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_round(rp: RoundPlan, gaps, registered_xy: np.ndarray, out: Path) -> list[Path]:
    """plan.json (every viewpoint), waypoints.yaml (the new ones, from the robot's last position) and plan.png."""
    from scanbot.plan.planner import Plan
    out.mkdir(parents=True, exist_ok=True)
    p = rp.plan
    news = Plan(method=p.method, config=p.config, viewpoints=p.viewpoints[rp.n_old - 1:], legs=p.legs[rp.n_old - 1:])
    return [formats.write_plan(p, out), formats.write_waypoints(news, out),
            save_round_figure(gaps, rp, registered_xy, out / formats.PLAN_PNG)]


def plan_round(plan_dir: Path, capture_dir: Path, gaps) -> tuple[RoundPlan, np.ndarray]:
    """The round plan of a run's last reconstruction (``scanbot replan`` and ``plan-and-scan
    --close-loop`` both): ``replan`` on its plan and its scans, and the registered scans' positions
    that ``write_round`` draws. Returns (round plan, registered scans' xy)."""
    plan_doc = formats.read_plan(plan_dir)
    ids = [s["id"] for s in formats.read_capture(capture_dir, check_images=False)["scans"]]
    rp = replan(plan_doc, gaps, ids)
    main = [ids.index(i) for i in gaps.components[0]] if gaps.components else []
    return rp, taken_xy(plan_doc, gaps)[main]
