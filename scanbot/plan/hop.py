"""The hop rule (paper Eq. 5), defined once: every scan after the first has an earlier scan within
``max_hop_m`` and in line of sight.

Two scans are *linked* when the distance between them (in the map plane) is at most the hop limit and
the straight segment between their cells crosses only free cells (``visibility.segment_clear``, the
same test as "seen"). The planner (cover, tour, metrics) asks it about cells, the reconstruction's
verdict about map-frame positions; all of them call this module, so the rule cannot drift apart.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from scanbot.plan.visibility import PARALLEL_SEGMENTS, VisibilityKernel, segment_clear

TOLERANCE_M = 1e-9
"""A distance equal to the hop limit (up to rounding) is within it."""


def within(distance_m, max_hop_m: float):
    """Distance(s) within the hop limit: ``distance <= max_hop_m`` up to rounding."""
    return np.asarray(distance_m) <= max_hop_m + TOLERANCE_M


class HopRule:
    """The hop rule on one map: ``free`` (H, W) bool, the cells sight passes through; ``resolution_m``
    the cell size; ``world_to_cell`` (optional) the map's metres -> cell function, for the queries in
    metres. Cells are (ix, iy) int arrays; a cell outside the map is linked to nothing."""

    def __init__(self, free: np.ndarray, resolution_m: float, max_hop_m: float, world_to_cell=None):
        self.free = np.ascontiguousarray(free, dtype=bool)
        self.resolution_m = float(resolution_m)
        self.max_hop_m = float(max_hop_m)
        self.radius_cells = self.max_hop_m / self.resolution_m
        self._world_to_cell = world_to_cell

    @classmethod
    def of_grid(cls, grid, max_hop_m: float) -> "HopRule":
        return cls(grid.free, grid.resolution_m, max_hop_m, grid.world_to_cell)

    # ------------------------------------------------------------------ cells

    def _inside(self, cells: np.ndarray) -> np.ndarray:
        h, w = self.free.shape
        return (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)

    def distance_m(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Centre-to-centre distances (m) of cell arrays a, b of shape (N, 2)."""
        return np.hypot(*(np.asarray(a) - np.asarray(b)).reshape(-1, 2).T) * self.resolution_m

    def linked(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(N,) bool: cells a[n] and b[n] are within the hop limit and in line of sight."""
        a = np.asarray(a, dtype=np.int64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.int64).reshape(-1, 2)
        return self._linked(a[:, 0], a[:, 1], b[:, 0], b[:, 1])

    def linked_to(self, cell, others_ix: np.ndarray, others_iy: np.ndarray) -> np.ndarray:
        """(M,) bool: cell (ix, iy) is linked to each of the cells (others_ix, others_iy) (the local search
        asks this thousands of times, of every viewpoint of the cover: the cells farther than the hop
        limit, plus a cell, are answered by their distance alone, and only the rest are traced)."""
        bx = np.asarray(others_ix, dtype=np.int64).ravel()
        by = np.asarray(others_iy, dtype=np.int64).ravel()
        cx, cy = int(cell[0]), int(cell[1])
        if len(bx) < PARALLEL_SEGMENTS:  # a compiled loop: the distance first, then the trace
            return _linked_one(self.free, cx, cy, bx, by, self.resolution_m, self.max_hop_m + TOLERANCE_M)
        near = np.flatnonzero((bx - cx) ** 2 + (by - cy) ** 2 <= (self.radius_cells + 1.0) ** 2)
        out = np.zeros(len(bx), dtype=bool)
        if len(near):
            out[near] = self._linked(np.full(len(near), cx, np.int64), np.full(len(near), cy, np.int64),
                                     bx[near], by[near])
        return out

    def _linked(self, ax, ay, bx, by) -> np.ndarray:
        kernel = _linked_threads if len(ax) >= PARALLEL_SEGMENTS else _linked_pairs
        return kernel(self.free, ax, ay, bx, by, self.resolution_m, self.max_hop_m + TOLERANCE_M)

    def linked_to_any(self, cell, others: np.ndarray) -> bool:
        """Cell ``cell`` is linked to at least one of ``others`` (M, 2) (the nearest are tried first)."""
        others = np.asarray(others, dtype=np.int64).reshape(-1, 2)
        c = np.asarray(cell, dtype=np.int64).reshape(2)
        if not len(others) or not self._inside(c[None])[0]:
            return False
        d = self.distance_m(others, c[None])
        for j in np.argsort(d, kind="stable"):
            if not within(d[j], self.max_hop_m):
                break
            if self._inside(others[j:j + 1])[0] and segment_clear(self.free, *others[j], *c):
                return True
        return False

    def pairs(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every linked pair (i < j) of ``cells`` (N, 2): arrays i, j and their distances (m)."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        if len(cells) < 2:
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros(0)
        ij = cKDTree(cells.astype(float)).query_pairs(self.radius_cells + 1e-6, output_type="ndarray")
        if not len(ij):
            e = np.zeros(0, dtype=np.int64)
            return e, e, np.zeros(0)
        ij = ij[np.lexsort((ij[:, 1], ij[:, 0]))]
        i, j = ij[:, 0].astype(np.int64), ij[:, 1].astype(np.int64)
        ok = self.linked(cells[i], cells[j])
        i, j = i[ok], j[ok]
        return i, j, self.distance_m(cells[i], cells[j])

    def adjacency(self, cells: np.ndarray) -> sparse.csr_matrix:
        """G_v: the symmetric (N, N) matrix of lengths (m) between linked cells."""
        n = len(cells)
        i, j, d = self.pairs(cells)
        return sparse.coo_matrix((np.r_[d, d], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()

    def violations(self, cells: np.ndarray) -> list[int]:
        """Visit-order indices k >= 1 whose cell is linked to no earlier one."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        n = len(cells)
        has_earlier = np.zeros(n, dtype=bool)
        i, j, _ = self.pairs(cells)
        has_earlier[j] = True  # i < j: j has the earlier i
        return [k for k in range(1, n) if not has_earlier[k]]

    def region_kernel(self, targets: np.ndarray) -> VisibilityKernel:
        """The cells of ``targets`` linked to a given cell, as a visibility kernel of hop radius (the
        hop region H of the set cover)."""
        return VisibilityKernel(self.free, targets, self.radius_cells)

    # ------------------------------------------------------------------ metres

    def in_sight_xy(self, a_xy, b_xy) -> bool:
        """The segment between two map-frame points (m) crosses only free cells (False when either
        point is outside the map)."""
        (ax, bx), (ay, by) = self._world_to_cell([a_xy[0], b_xy[0]], [a_xy[1], b_xy[1]])
        cells = np.array([[ax, ay], [bx, by]], dtype=np.int64)
        if not self._inside(cells).all():
            return False
        return bool(segment_clear(self.free, int(ax), int(ay), int(bx), int(by)))

    def pairs_xy(self, xy: np.ndarray) -> dict[tuple[int, int], float]:
        """The linked pairs of map-frame positions (N, 2) in metres, by their true distance:
        {(later, earlier): distance_m}."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        out = {}
        if len(xy) < 2:
            return out
        for t, s in sorted(cKDTree(xy).query_pairs(self.max_hop_m + TOLERANCE_M)):
            d = float(np.linalg.norm(xy[s] - xy[t]))
            if within(d, self.max_hop_m) and self.in_sight_xy(xy[s], xy[t]):
                out[(int(s), int(t))] = d
        return out


@nb.njit(cache=True)
def _linked_pair(free, ax, ay, bx, by, resolution_m, limit_m) -> bool:
    """Both cells inside the map, their centres at most limit_m apart, the segment through free cells."""
    h, w = free.shape
    if not (0 <= ax < w and 0 <= ay < h and 0 <= bx < w and 0 <= by < h):
        return False
    return math.hypot(bx - ax, by - ay) * resolution_m <= limit_m and segment_clear(free, ax, ay, bx, by)


@nb.njit(cache=True)
def _linked_pairs(free, ax, ay, bx, by, resolution_m, limit_m):
    out = np.empty(ax.shape[0], dtype=np.bool_)
    for k in range(ax.shape[0]):
        out[k] = _linked_pair(free, ax[k], ay[k], bx[k], by[k], resolution_m, limit_m)
    return out


@nb.njit(cache=True)
def _linked_one(free, ax, ay, bx, by, resolution_m, limit_m):
    out = np.zeros(bx.shape[0], dtype=np.bool_)
    for k in range(bx.shape[0]):
        if math.hypot(bx[k] - ax, by[k] - ay) * resolution_m <= limit_m:
            out[k] = _linked_pair(free, ax, ay, bx[k], by[k], resolution_m, limit_m)
    return out


@nb.njit(cache=True, parallel=True)
def _linked_threads(free, ax, ay, bx, by, resolution_m, limit_m):
    out = np.empty(ax.shape[0], dtype=np.bool_)
    for k in nb.prange(ax.shape[0]):
        out[k] = _linked_pair(free, ax[k], ay[k], bx[k], by[k], resolution_m, limit_m)
    return out
