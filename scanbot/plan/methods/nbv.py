"""nbv: a next-best-view explorer standing in for 3DMR (Freda et al. 2023).

Simulated online exploration: the robot knows only what its scans have seen. From its position it
picks, among the candidate cells it has seen and can drive to, the view with the best
gain x exp(-lambda x distance), where gain is the number of not yet seen target cells the view
would see (the sensor is the scan range with line of sight: the same visible sets as scanbot) and
distance is the A* path length. It stops when the gain runs out: no reachable view would add 1 %
of a full scan. The visit order is the order of exploration.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.cover import candidate_lattice
from scanbot.plan.methods.base import Tour
from scanbot.plan.paths import grid_graph
from scanbot.plan.region import Region
from scanbot.plan.visibility import VisibilityKernel

MIN_GAIN_FRACTION = 0.01


def plan_nbv(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    h, w = grid.shape
    res = grid.resolution_m
    sight = VisibilityKernel(grid.free, region.region_targets, config.scan_range_m / res)
    _, cix, ciy = candidate_lattice(region, grid, config, len(sight.table.disk.dx))
    S = sight.sets(cix, ciy)
    seers = S.T.tocsr()
    gain = np.diff(S.indptr).astype(np.int64)
    floor = max(1, int(MIN_GAIN_FRACTION * gain.max()))
    graph = grid_graph(region.drivable, res)
    cand_flat = ciy * w + cix
    seen = np.zeros(h * w, dtype=bool)
    if region.start_cell is not None:
        sx, sy = region.start_cell
        k = int(np.argmin((cix - sx) ** 2 + (ciy - sy) ** 2))
    else:
        k = int(np.argmax(gain))
    order = []
    while True:
        order.append(k)
        cells = S.indices[S.indptr[k]:S.indptr[k + 1]]
        new = cells[~seen[cells]]
        seen[new] = True
        if len(new):
            gain -= np.bincount(seers[new].indices, minlength=len(cix))
        known = seen[cand_flat]                      # views the robot knows to be free
        ok = known & (gain >= floor)
        if not ok.any():
            break
        dist = dijkstra(graph, indices=int(cand_flat[k]))[cand_flat]
        score = np.where(ok & np.isfinite(dist), gain * np.exp(-config.nbv_lambda_per_m * dist), -1.0)
        if score.max() <= 0:
            break
        k = int(np.argmax(score))
    picked = np.stack([cix[order], ciy[order]], axis=1)
    return Tour(picked, ["cover"] * len(picked), {"min_gain_cells": floor, "candidates": len(cix)})
