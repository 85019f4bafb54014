"""gkvm: global Kriging variance minimisation (the paper's IPP baseline, Xiao & Wachs, RA-L 2022).

A Gaussian process with an RBF kernel over the floor, prior variance 1. Repeatedly add the drivable
cell of highest posterior variance as a pseudo-observation (no line of sight: walls do not exist for
the kernel), until no target sample keeps a variance above ``gkvm_variance_threshold`` or the budget
``gkvm_max_viewpoints`` is spent. The posterior is kept as a pivoted Cholesky factor, so one step costs
O(points x observations). Then a Euclidean TSP order (A* legs come after, as for every method).
"""

from __future__ import annotations

import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.methods.base import Tour, tsp_order
from scanbot.plan.region import Region

NOISE_VAR = 1e-4
TEST_SPACING_M = 0.2
MIN_CANDIDATE_SPACING_M = 0.2  # the kernel is smooth at this scale; finer lattices only cost time


def gkvm_select(cand_xy: np.ndarray, test_xy: np.ndarray, length_m: float, threshold: float,
                budget: int) -> tuple[list[int], float]:
    """Indices into cand_xy of the pseudo-observations, and the largest test variance left."""
    pts = np.vstack([cand_xy, test_xy])
    n_c = len(cand_xy)
    var = np.ones(len(pts))
    cols: list[np.ndarray] = []
    chosen: list[int] = []
    inv2l2 = 1.0 / (2 * length_m ** 2)
    while True:
        worst = float(var[n_c:].max()) if len(pts) > n_c else 0.0
        if worst <= threshold or (budget and len(chosen) >= budget) or len(chosen) >= n_c:
            return chosen, worst
        i = int(np.argmax(var[:n_c]))
        k = np.exp(-((pts - pts[i]) ** 2).sum(axis=1) * inv2l2)
        if cols:
            a_mat = np.stack(cols, axis=1)
            k -= a_mat @ a_mat[i]
        a = k / np.sqrt(max(k[i], 0.0) + NOISE_VAR)
        var -= a * a
        cols.append(a)
        chosen.append(i)


def plan_gkvm(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    res = grid.resolution_m
    s_c = max(1, int(round(max(config.candidate_spacing_m, MIN_CANDIDATE_SPACING_M) / res)))
    s_t = max(1, int(round(TEST_SPACING_M / res)))
    lat = np.zeros_like(region.stance)
    lat[::s_c, ::s_c] = region.stance[::s_c, ::s_c]
    cy, cx = np.nonzero(lat if lat.any() else region.stance)
    ty, tx = np.nonzero(region.region_targets[::s_t, ::s_t])
    tx, ty = tx * s_t, ty * s_t
    cells = np.stack([cx, cy], axis=1).astype(np.int64)
    length = config.gkvm_length_scale_m or config.scan_range_m
    chosen, worst = gkvm_select(cells * res, np.stack([tx, ty], axis=1) * res, length,
                                config.gkvm_variance_threshold, config.gkvm_max_viewpoints)
    picked = cells[chosen]
    return Tour(tsp_order(grid, region, config, picked, euclidean=True), ["cover"] * len(picked),
                {"length_scale_m": length, "max_test_variance": worst, "candidates": len(cells)})
