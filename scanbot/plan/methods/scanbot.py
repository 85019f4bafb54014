"""The paper's planner (Sec. IV): greedy visibility set cover, open TSP, hop-rule repair."""

from __future__ import annotations

import time

import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.cover import greedy_cover
from scanbot.plan.methods.base import Tour, tsp_order
from scanbot.plan.region import Region
from scanbot.plan.tour import build_roadmap, repair_order


def plan_scanbot(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    t0 = time.perf_counter()
    cover = greedy_cover(grid, region, config, progress=progress)
    t_cover = time.perf_counter() - t0
    best = None
    for cells in [cover.cells, *cover.alternatives]:  # a thorough plan keeps the one with the fewest scans
        tour = order_and_repair(grid, region, config, cells)
        if best is None or len(tour[1]) < len(best[1]):
            best = tour
    roadmap, seq, rstats = best
    t_tour = time.perf_counter() - t0 - t_cover  # TSP and hop repair, of every cover compared
    kinds = ["cover" if i < roadmap.n_viewpoints else "steiner" for i in seq]
    stats = {"candidates": cover.n_candidates, "lattice_stride": cover.lattice_stride,
             "cover_stop": cover.stop_reason, "relays": cover.n_relays, "moves": cover.moves,
             "tours_compared": 1 + len(cover.alternatives), "cover_time_s": t_cover,
             "tour_time_s": t_tour, "lower_bound": cover.bound.value, "lower_bound_dual": cover.bound.dual,
             "lower_bound_how": cover.bound.how, "bound_time_s": cover.bound.time_s, **rstats}
    return Tour(roadmap.cells[seq], kinds, stats, seeable=cover.seeable)


def order_and_repair(grid: GridMap, region: Region, config: PlanConfig, cells: np.ndarray):
    """The open TSP over the cover's cells, then the hop repair: (roadmap, visit sequence of roadmap nodes,
    repair stats)."""
    ordered = tsp_order(grid, region, config, cells)
    index = {tuple(c): i for i, c in enumerate(cells)}
    order = [index[tuple(c)] for c in ordered]
    roadmap = build_roadmap(grid, region, config, cells)
    seq, rstats = repair_order(grid, config, roadmap, order)
    return roadmap, seq, rstats
