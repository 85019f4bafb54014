"""The paper's planner (Sec. IV): greedy visibility set cover, open TSP, hop-rule repair."""

from __future__ import annotations

import time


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
    cells = cover.cells
    ordered = tsp_order(grid, region, config, cells)
    index = {tuple(c): i for i, c in enumerate(cells)}
    order = [index[tuple(c)] for c in ordered]
    t_tsp = time.perf_counter() - t0 - t_cover
    roadmap = build_roadmap(grid, region.drivable, config, cells)
    seq, rstats = repair_order(grid, config, roadmap, order)
    kinds = ["cover" if i < roadmap.n_viewpoints else "steiner" for i in seq]
    stats = {"candidates": cover.n_candidates, "lattice_stride": cover.lattice_stride,
             "cover_stop": cover.stop_reason, "relays": cover.n_relays, "restarts": cover.restarts,
             "cover_time_s": t_cover,
             "tsp_time_s": t_tsp, "lower_bound": cover.lower_bound, "lower_bound_dual": cover.lower_bound_dual,
             "bound_time_s": cover.bound_time_s, **rstats}
    return Tour(roadmap.cells[seq], kinds, stats, seeable=cover.seeable)
