"""What every planning method returns, and the pieces several methods share."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.paths import PathFinder
from scanbot.plan.region import Region
from scanbot.plan.tour import path_costs
from scanbot.plan.tsp import solve_open_tsp


@dataclass
class Tour:
    """Viewpoint cells in visit order. cells : (V, 2) int (ix, iy); kinds : "cover" | "steiner"."""

    cells: np.ndarray
    kinds: list[str]
    stats: dict = field(default_factory=dict)
    seeable: np.ndarray | None = None  # (H, W) bool, region targets any candidate sees (None: not known)


def tsp_order(grid: GridMap, region: Region, config: PlanConfig, cells: np.ndarray,
              euclidean: bool = False) -> np.ndarray:
    """Visit order of the cells by the open TSP (from --start when given). Path costs are A* lengths
    (``tour.path_costs``), or straight-line distances when ``euclidean``. Returns the reordered cells."""
    if len(cells) <= 1:
        return cells
    nodes = cells if region.start_cell is None else np.vstack([cells, np.array([region.start_cell])])
    if euclidean:
        cost = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1)) * grid.resolution_m
    else:
        cost = path_costs(PathFinder.for_region(region), nodes, grid.resolution_m, config.max_hop_m, {})
    start = None if region.start_cell is None else len(cells)
    order = [i for i in solve_open_tsp(cost, start, config.tsp_time_limit_s) if i < len(cells)]
    return cells[order]


def cut_path(path_cells: np.ndarray, spacing_cells: float, drivable: np.ndarray) -> np.ndarray:
    """Viewpoints every ``spacing_cells`` along a polyline of cells (the first point included), as
    the paper cuts the coverage paths of BCD and CLCPP into 2 m segments. Each sample snaps to the
    nearer end of the segment it lies on when it rounds off ``drivable`` (the cells a scan may stand
    on), and to the nearest such cell when that end is off it too. Returns (V, 2) int, consecutive
    duplicates dropped."""
    p = np.asarray(path_cells, dtype=float)
    if len(p) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.arange(0.0, s[-1] + 1e-9, spacing_cells)
    k = np.clip(np.searchsorted(s, at, side="right") - 1, 0, max(len(p) - 2, 0))
    if len(p) == 1:
        pts = np.repeat(p, len(at), axis=0)
    else:
        t = np.where(seg[k] > 0, (at - s[k]) / np.where(seg[k] > 0, seg[k], 1), 0)[:, None]
        pts = p[k] + t * (p[k + 1] - p[k])
    out = []
    nearest = None
    for (x, y), kk in zip(pts, k):
        c = (int(round(x)), int(round(y)))
        if not drivable[c[1], c[0]]:  # rounding left the drivable segment: take its nearer end
            a, b = p[kk], p[min(kk + 1, len(p) - 1)]
            c = tuple(int(v) for v in (a if np.hypot(*(a - (x, y))) <= np.hypot(*(b - (x, y))) else b))
        if not drivable[c[1], c[0]]:  # the path passes cells a scan may not stand on
            if nearest is None:
                nearest = ndimage.distance_transform_edt(~drivable, return_distances=False, return_indices=True)
            c = (int(nearest[1][c[1], c[0]]), int(nearest[0][c[1], c[0]]))
        if not out or out[-1] != c:
            out.append(c)
    return np.array(out, dtype=np.int64).reshape(-1, 2)


def join_paths(finder: PathFinder, pieces: list[np.ndarray]) -> np.ndarray:
    """One polyline of cells through the pieces in order, linked by A* legs between their ends."""
    out: list[np.ndarray] = []
    for piece in pieces:
        if len(piece) == 0:
            continue
        if out:
            link = finder.path(tuple(out[-1][-1]), tuple(piece[0]))
            if link is None:
                continue  # unreachable piece: the caller's region check keeps this rare
            out.append(link[1:])
        out.append(piece)
    return np.vstack(out) if out else np.zeros((0, 2), dtype=np.int64)
