"""bcd: Boustrophedon cellular decomposition (Choset & Pignon 1998) with lawnmower sweeps.

A vertical line sweeps the drivable region column by column. The free intervals of a column are
slices; a cell grows while each slice overlaps exactly one slice of the next column and that one
overlaps only it. A split or a merge (a critical point) closes the cells and opens new ones. Each
cell is swept by vertical lanes ``lane_spacing_m`` apart, up and down in turn; cells are visited
nearest-first and linked by A* legs; the path is cut into viewpoints every ``max_hop_m``.
"""

from __future__ import annotations

import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.methods.base import Tour, cut_path, join_paths
from scanbot.plan.paths import PathFinder
from scanbot.plan.region import Region


def column_slices(drivable: np.ndarray, x: int) -> list[tuple[int, int]]:
    """Runs of drivable cells in column x as (y_first, y_last)."""
    col = np.concatenate([[False], drivable[:, x], [False]])
    d = np.diff(col.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def decompose(drivable: np.ndarray) -> list[dict[int, tuple[int, int]]]:
    """The boustrophedon cells: each a {column: (y_first, y_last)} of consecutive columns."""
    h, w = drivable.shape
    cells: list[dict[int, tuple[int, int]]] = []
    open_: list[tuple[tuple[int, int], int]] = []  # (slice in the previous column, cell index)
    for x in range(w):
        slices = column_slices(drivable, x)
        nxt = []
        for sl in slices:
            prev = [(p, c) for p, c in open_ if p[0] <= sl[1] and sl[0] <= p[1]]
            if len(prev) == 1:
                p, c = prev[0]
                # one-to-one only: the previous slice must not overlap another slice of this column
                if sum(1 for s2 in slices if p[0] <= s2[1] and s2[0] <= p[1]) == 1:
                    cells[c][x] = sl
                    nxt.append((sl, c))
                    continue
            cells.append({x: sl})
            nxt.append((sl, len(cells) - 1))
        open_ = nxt
    return cells


def sweep(cell: dict[int, tuple[int, int]], lane_cells: int, start_up: bool) -> list[np.ndarray]:
    """Lawnmower lanes over one cell: vertical lanes every ``lane_cells`` columns, alternating."""
    xs = sorted(cell)
    x0, x1 = xs[0], xs[-1]
    n = max(int(np.ceil((x1 - x0 + 1) / lane_cells)), 1)
    # lanes centred in the cell: the outer lanes half a spacing in from its sides
    lanes = np.unique(np.clip(np.rint(x0 + (np.arange(n) + 0.5) * (x1 - x0 + 1) / n - 0.5), x0, x1).astype(int))
    out, up = [], start_up
    for x in lanes:
        y0, y1 = cell[int(x)]
        ys = (y0, y1) if up else (y1, y0)
        out.append(np.array([[x, ys[0]], [x, ys[1]]], dtype=np.int64))
        up = not up
    return out


def plan_bcd(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    lane = max(int(round((config.lane_spacing_m or config.scan_range_m) / grid.resolution_m)), 1)
    cells = decompose(region.drivable)
    finder = PathFinder.for_region(region)
    # visit cells nearest-first from the start (or from the first cell's corner)
    here = np.array(region.start_cell) if region.start_cell is not None else None
    todo = list(range(len(cells)))
    pieces = []
    while todo:
        if here is None:
            i = todo[0]
        else:
            corners = [np.array([min(cells[i]), cells[i][min(cells[i])][0]]) for i in todo]
            i = todo[int(np.argmin([np.hypot(*(c - here)) for c in corners]))]
        todo.remove(i)
        lanes = sweep(cells[i], lane, start_up=True)
        pieces.append(join_paths(finder, lanes))
        here = pieces[-1][-1]
    path = join_paths(finder, pieces)
    vps = cut_path(path, config.max_hop_m / grid.resolution_m, region.stance)
    return Tour(vps, ["cover"] * len(vps), {"bcd_cells": len(cells), "lane_spacing_cells": lane,
                                              "coverage_path_m": float(np.hypot(*np.diff(path, axis=0).T).sum()
                                                                       * grid.resolution_m)})
