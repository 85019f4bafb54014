"""grid: what a person does by hand today. A square grid of scans, kept where reachable, TSP order."""

from __future__ import annotations

import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.methods.base import Tour, tsp_order
from scanbot.plan.region import Region


def grid_cells(region: Region, spacing_cells: float) -> np.ndarray:
    """Grid points every ``spacing_cells`` over the drivable region's bounding box, centred on it,
    kept where the tripod may stand (region.Region.stance). (V, 2) int."""
    iy, ix = np.nonzero(region.drivable)
    out = []
    for lo, hi in ((ix.min(), ix.max()), (iy.min(), iy.max())):
        n = int(np.floor((hi - lo) / spacing_cells))
        first = lo + (hi - lo - n * spacing_cells) / 2  # centre the grid on the region
        out.append(np.rint(first + spacing_cells * np.arange(n + 1)).astype(np.int64))
    gx, gy = np.meshgrid(*out)
    cells = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return cells[region.stance[cells[:, 1], cells[:, 0]]]


def plan_grid(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    cells = grid_cells(region, config.grid_spacing_m / grid.resolution_m)
    if len(cells) == 0:  # a region smaller than one grid step: one scan at its most open cell
        k = np.argmax(np.where(region.stance, region.clearance_m, -1))
        cells = np.array([[k % grid.shape[1], k // grid.shape[1]]], dtype=np.int64)
    return Tour(tsp_order(grid, region, config, cells), ["cover"] * len(cells),
                {"grid_spacing_m": config.grid_spacing_m})
