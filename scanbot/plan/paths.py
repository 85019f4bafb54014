"""Robot paths on the inflated grid: A* between cells, shortened to polylines by line of sight.

The drivable mask is the planning region's reachable cells (free, clearance >= robot radius).
A* is 8-connected and never cuts a corner: a diagonal step needs both side cells drivable, so every
step's segment touches only drivable cells (closed squares, as in ``visibility.segment_clear``).

Cells to ``avoid`` (drivable cells near an obstacle of the input map that cleaning freed, see
region.Region.stance) cost ``AVOID_COST`` times their length more: a path leaves the cells it
should keep to only where no other path exists, and then for as short a stretch as it can.
"""

from __future__ import annotations

import heapq
import math

import numba as nb
import numpy as np

from scanbot.plan.visibility import segment_clear

SQRT2 = math.sqrt(2.0)
AVOID_COST = 1e6
"""Extra cost per cell of length in an avoided cell: more than any path on a map is long, so a path
through avoided cells is taken only when there is none without them."""


@nb.njit(cache=True)
def _astar(drivable, avoid, sx, sy, gx, gy, g_buf, parent, stamp, run, max_cells):
    """A* from (sx, sy) to (gx, gy). Returns the path's cost in cells (its length, plus AVOID_COST per
    cell of length in ``avoid`` cells; inf if none, or if every path costs more than ``max_cells``: the
    search stops once no open node can lead to a cheaper one); fills ``parent``.

    g_buf, parent, stamp : (H*W,) scratch arrays reused between calls; ``run`` marks fresh entries.
    """
    h, w = drivable.shape
    start = sy * w + sx
    goal = gy * w + gx
    g_buf[start] = 0.0
    parent[start] = -1
    stamp[start] = run
    heap = [(0.0, start)]
    closed_run = -run  # a closed node carries -run in stamp
    dxs = (1, -1, 0, 0, 1, 1, -1, -1)
    dys = (0, 0, 1, -1, 1, -1, 1, -1)
    while len(heap) > 0:
        f, cur = heapq.heappop(heap)
        if f > max_cells:
            return np.inf  # the heuristic never overestimates: no path within the bound is left
        if stamp[cur] == closed_run:
            continue
        if cur == goal:
            return g_buf[cur]
        gcur = g_buf[cur]
        stamp[cur] = closed_run
        cx = cur % w
        cy = cur // w
        for k in range(8):
            nx = cx + dxs[k]
            ny = cy + dys[k]
            if nx < 0 or ny < 0 or nx >= w or ny >= h or not drivable[ny, nx]:
                continue
            if k >= 4:
                if not drivable[cy, nx] or not drivable[ny, cx]:
                    continue
                step = 1.4142135623730951
            else:
                step = 1.0
            nb_ = ny * w + nx
            if stamp[nb_] == closed_run:
                continue
            if avoid[ny, nx] or (k >= 4 and (avoid[cy, nx] or avoid[ny, cx])):  # a step touching one
                step *= 1.0 + AVOID_COST
            ng = gcur + step
            if stamp[nb_] != run or ng < g_buf[nb_]:
                stamp[nb_] = run
                g_buf[nb_] = ng
                parent[nb_] = cur
                ddx = abs(nx - gx)
                ddy = abs(ny - gy)
                hh = max(ddx, ddy) + 0.41421356237309515 * min(ddx, ddy)
                heapq.heappush(heap, (ng + hh, nb_))
    return np.inf


@nb.njit(cache=True)
def _string_pull(drivable, xs, ys):
    """Indices of the cells kept when the cell path is shortened by line of sight: from each kept cell,
    the path goes straight to the last cell of the run that it sees without a break (linear in the
    path length, where looking back from the far end was quadratic)."""
    n = xs.shape[0]
    keep = [0]
    i = 0
    while i < n - 1:
        j = i + 1
        while j + 1 < n and segment_clear(drivable, xs[i], ys[i], xs[j + 1], ys[j + 1]):
            j += 1
        keep.append(j)
        i = j
    return keep


class PathFinder:
    """A* queries on one drivable mask (and the cells of it to avoid), with scratch memory allocated once."""

    def __init__(self, drivable: np.ndarray, avoid: np.ndarray | None = None):
        self.drivable = np.ascontiguousarray(drivable, dtype=np.bool_)
        self.avoid = (np.zeros_like(self.drivable) if avoid is None
                      else np.ascontiguousarray(avoid & self.drivable, dtype=np.bool_))
        self._keep_to = ~self.avoid & self.drivable if avoid is not None and self.avoid.any() else None
        n = self.drivable.size
        self._g = np.zeros(n, dtype=np.float64)
        self._parent = np.zeros(n, dtype=np.int64)
        self._stamp = np.zeros(n, dtype=np.int64)
        self._run = 0

    @classmethod
    def for_region(cls, region) -> "PathFinder":
        """Paths over a planning region's drivable cells (region.Region) that keep to its stance cells
        wherever they can."""
        return cls(region.drivable, region.drivable & ~region.stance)

    def path(self, a: tuple[int, int], b: tuple[int, int], max_cells: float = math.inf) -> np.ndarray | None:
        """Cheapest drivable path from cell a to cell b as a polyline of cells, (K, 2) int (ix, iy),
        shortened by line of sight (over cells not avoided, or the path's own); None when b cannot be
        reached (or only by a cell path costing more than ``max_cells``)."""
        (ax, ay), (bx, by) = (int(a[0]), int(a[1])), (int(b[0]), int(b[1]))
        if not (self.drivable[ay, ax] and self.drivable[by, bx]):
            return None
        if (ax, ay) == (bx, by):
            return np.array([[ax, ay], [bx, by]], dtype=np.int64)
        self._run += 1
        length = _astar(self.drivable, self.avoid, ax, ay, bx, by, self._g, self._parent, self._stamp, self._run,
                        float(max_cells))
        if not np.isfinite(length):
            return None
        w = self.drivable.shape[1]
        node = by * w + bx
        chain = []
        while node != -1:
            chain.append(node)
            node = self._parent[node]
        chain = np.array(chain[::-1], dtype=np.int64)
        xs, ys = chain % w, chain // w
        if self._keep_to is None:
            keep = np.array(_string_pull(self.drivable, xs, ys), dtype=np.int64)
        else:  # the path's own avoided cells join the cells a shortcut may cross, for this path only
            own = ~self._keep_to[ys, xs]
            self._keep_to[ys[own], xs[own]] = True
            keep = np.array(_string_pull(self._keep_to, xs, ys), dtype=np.int64)
            self._keep_to[ys[own], xs[own]] = False
        return np.stack([xs[keep], ys[keep]], axis=1)


def polyline_length_cells(cells: np.ndarray) -> float:
    if cells is None or len(cells) < 2:
        return 0.0
    return float(np.hypot(*np.diff(cells, axis=0).T).sum())


def grid_graph(drivable: np.ndarray, resolution_m: float):
    """The drivable cells as a sparse graph for scipy's shortest paths: node = flat index iy * W + ix,
    8-connected without corner cutting (as A*), weights in metres. Returns a CSR matrix."""
    from scipy import sparse

    h, w = drivable.shape
    pad = np.pad(drivable, 1, constant_values=False)
    iy, ix = np.nonzero(drivable)
    rows, cols, vals = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (-1, 1)):  # each undirected edge once
        ok = pad[iy + 1 + dy, ix + 1 + dx]
        if dx and dy:  # no corner cutting
            ok &= pad[iy + 1, ix + 1 + dx] & pad[iy + 1 + dy, ix + 1]
        src = iy[ok] * w + ix[ok]
        dst = (iy[ok] + dy) * w + ix[ok] + dx
        rows.append(src)
        cols.append(dst)
        vals.append(np.full(len(src), (SQRT2 if dx and dy else 1.0) * resolution_m))
    r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
    g = sparse.coo_matrix((np.r_[v, v], (np.r_[r, c], np.r_[c, r])), shape=(h * w, h * w))
    return g.tocsr()
