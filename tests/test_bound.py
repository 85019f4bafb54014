"""The certificate (plan/bound.py): a proven lower bound on the viewpoints, with and without the hop rule.
Known truth: the exact optimum by exhaustive search on tiny maps, and a corridor worked out by hand."""

import numpy as np
import pytest

from conftest import grid_from_rows
from scanbot.plan.bound import hop_rows, lower_bound
from scanbot.plan.config import PlanConfig
from scanbot.plan.hop import HopRule
from scanbot.plan.planner import plan
from scanbot.plan.region import find_region
from scanbot.plan.visibility import VisibilityKernel
from scanbot.synthetic import box_room

TINY = [
    ["#########", "#.......#", "#.#####.#", "#.#???#.#", "#.#####.#", "#.......#", "#########"],
    ["############", "#....#.....#", "#....#.....#", "#..........#", "#....#.....#", "############"],
    ["##########", "#........#", "#.######.#", "#.#....#.#", "#.#.##.#.#", "#...#....#", "##########"],
    ["###############", "#.............#", "###############"],
]


def hop_feasible_minimum(S, targets_flat, need, cells, rule) -> int:
    """The fewest candidates that see >= need target cells and whose hop graph is connected (so that some
    visit order keeps the hop rule), by brute force over the connected sets, smallest first."""
    rows = [set(S.indices[S.indptr[i]:S.indptr[i + 1]]) & set(np.flatnonzero(targets_flat)) for i in range(S.shape[0])]
    n = len(rows)
    adj = [set() for _ in range(n)]
    i, j, _ = rule.pairs(cells)
    for a, b in zip(i, j):
        adj[a].add(int(b))
        adj[b].add(int(a))
    level = {frozenset([k]) for k in range(n)}
    for k in range(1, n + 1):
        if any(len(set().union(*(rows[v] for v in s))) >= need for s in level):
            return k
        level = {s | {b} for s in level for a in s for b in adj[a] if b not in s}
    return n + 1


@pytest.mark.parametrize("rows", TINY)
def test_hop_bound_never_exceeds_the_hop_feasible_optimum(rows):
    g = grid_from_rows(rows, res=0.5)
    cfg = PlanConfig(scan_range_m=1.6, max_hop_m=1.6, robot_radius_m=0.4, candidate_spacing_m=0.5,
                     coverage=0.9, clean=False, min_gain_m2=0, certificate="hop")
    region = find_region(g, cfg.robot_radius_m, None)
    iy, ix = np.nonzero(region.drivable)
    S = VisibilityKernel(g.free, region.region_targets, cfg.scan_range_m / g.resolution_m).sets(ix, iy)
    assert S.shape[0] <= 40  # small enough for brute force
    need = int(np.ceil(cfg.coverage * region.n_region_targets - 1e-9))
    rule = HopRule.of_grid(g, cfg.max_hop_m)
    opt = hop_feasible_minimum(S, region.region_targets.ravel(), need, np.stack([ix, iy], 1), rule)
    rows_ = hop_rows(S, ix.astype(np.int64), iy.astype(np.int64), g.shape, cfg.scan_range_m / g.resolution_m,
                     cfg.max_hop_m / g.resolution_m, g.free)
    with_hop = lower_bound(S, region.region_targets.ravel(), need, hop=rows_)
    cover_only = lower_bound(S, region.region_targets.ravel(), need)
    assert 1 <= cover_only.value <= with_hop.value <= opt
    assert with_hop.dual >= cover_only.dual - 1e-9  # alpha = 0 is among the points tried
    p = plan(g, cfg)
    assert p.metrics["lower_bound"] == with_hop.value <= p.metrics["n_viewpoints"]


def test_hop_bound_of_a_corridor_by_hand():
    # 12 m x 1 m corridor, range 2 m, hop 2 m: a scan sees at most 4 m of it, and a scan linked to an
    # earlier one adds at most the 2 m that the earlier one does not see: >= 1 + (12 - 4) / 2 = 5 scans for
    # all of it. The set cover alone proves only 12 / 4 = 3.
    g = box_room(12.0, 1.0, resolution_m=0.1)
    hop = plan(g, PlanConfig(coverage=1.0, min_gain_m2=0, certificate="hop"))
    cover = plan(g, PlanConfig(coverage=1.0, min_gain_m2=0))  # a fast plan's default
    assert 3 <= cover.metrics["lower_bound"] < hop.metrics["lower_bound"]
    assert 5 <= hop.metrics["lower_bound"] <= hop.metrics["n_viewpoints"]
    assert hop.metrics["lower_bound_how"] == "set cover + hop rule"
    assert cover.metrics["lower_bound_how"] == "set cover"


def test_hop_bound_without_sight_through_the_visible_sets():
    # a hop limit beyond the range: links are traced with the hop rule's own segment test, not read off
    # the visible sets; the bound stays below the plan
    g = grid_from_rows(TINY[1], res=0.5)
    cfg = PlanConfig(scan_range_m=1.1, max_hop_m=1.6, robot_radius_m=0.4, candidate_spacing_m=0.5,
                     coverage=0.9, clean=False, min_gain_m2=0)
    region = find_region(g, cfg.robot_radius_m, None)
    iy, ix = np.nonzero(region.drivable)
    S = VisibilityKernel(g.free, region.region_targets, cfg.scan_range_m / g.resolution_m).sets(ix, iy)
    need = int(np.ceil(cfg.coverage * region.n_region_targets - 1e-9))
    opt = hop_feasible_minimum(S, region.region_targets.ravel(), need, np.stack([ix, iy], 1),
                               HopRule.of_grid(g, cfg.max_hop_m))
    rows_ = hop_rows(S, ix.astype(np.int64), iy.astype(np.int64), g.shape, 2.2, 3.2, g.free)
    assert lower_bound(S, region.region_targets.ravel(), need, hop=rows_).value <= opt
