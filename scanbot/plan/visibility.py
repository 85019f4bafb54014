"""Line of sight on the grid, and visible sets: the planner's hot kernel (compiled with numba).

One definition of "seen" for the whole package (docs/formats.md, "Seen"):
a cell B is seen from a viewpoint cell A when the distance between their centres is at most the range
and the straight segment between the two centres touches only cells that are in the ``clear`` mask
(free cells for sight). Cells are closed squares, so a segment that passes exactly through a corner
touches all four cells there: sight never slips through a diagonal gap between two walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import ndimage, sparse


# --------------------------------------------------------------------------- supercover of a segment

@nb.njit(cache=True)
def _supercover(dx: int, dy: int, out: np.ndarray) -> int:
    """Cells touched by the segment from the centre of cell (0, 0) to the centre of cell (dx, dy).

    Writes (ox, oy) rows into ``out`` (shape (>= |dx|+|dy|+2 * max + 2, 2)), starting at the
    start cell and moving outward. Returns the number of cells.
    """
    a, b = abs(dx), abs(dy)
    swap = b > a
    if swap:
        a, b = b, a
    sx = 1 if dx >= 0 else -1
    sy = 1 if dy >= 0 else -1
    n = 0
    if a == 0:
        out[0, 0] = 0
        out[0, 1] = 0
        return 1
    two_a = 2 * a
    for i in range(a + 1):
        # y range of the segment over the closed column [i - 0.5, i + 0.5], clipped to [0, a].
        if i == 0:
            jmin = 0
        else:
            num = b * (2 * i - 1) - a          # 2a * (y_left - 0.5)
            jmin = -((-num) // two_a)          # ceil
        if i == a:
            jmax = b
        else:
            num = b * (2 * i + 1) + a          # 2a * (y_right + 0.5)
            jmax = num // two_a                # floor
        for j in range(jmin, jmax + 1):
            u, v = (j, i) if swap else (i, j)
            out[n, 0] = sx * u
            out[n, 1] = sy * v
            n += 1
    return n


@nb.njit(cache=True)
def segment_clear(clear: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> bool:
    """True when the segment between the centres of cells (x0, y0) and (x1, y1) touches only
    cells where ``clear[iy, ix]`` is True. Both cells must lie inside the grid."""
    dx, dy = x1 - x0, y1 - y0
    a, b = abs(dx), abs(dy)
    if b > a:
        a, b = b, a
    buf = np.empty((2 * a + b + 4, 2), dtype=np.int64)
    n = _supercover(dx, dy, buf)
    for k in range(n):
        if not clear[y0 + buf[k, 1], x0 + buf[k, 0]]:
            return False
    return True


def segments_clear(clear: np.ndarray, x0: np.ndarray, y0: np.ndarray, x1: np.ndarray,
                   y1: np.ndarray) -> np.ndarray:
    """Vectorised ``segment_clear`` over arrays of cell pairs. Returns (N,) bool. Threads only for
    many pairs: starting them costs more than a few dozen short segments (the local search asks for
    a handful at a time, hundreds of times)."""
    kernel = _segments_clear_threads if len(x0) >= PARALLEL_SEGMENTS else _segments_clear
    return kernel(clear, x0, y0, x1, y1)


PARALLEL_SEGMENTS = 512
"""From this many segments on, ``segments_clear`` uses numba's threads."""


@nb.njit(cache=True)
def _segments_clear(clear, x0, y0, x1, y1):
    out = np.empty(x0.shape[0], dtype=np.bool_)
    for k in range(x0.shape[0]):
        out[k] = segment_clear(clear, x0[k], y0[k], x1[k], y1[k])
    return out


@nb.njit(cache=True, parallel=True)
def _segments_clear_threads(clear, x0, y0, x1, y1):
    out = np.empty(x0.shape[0], dtype=np.bool_)
    for k in nb.prange(x0.shape[0]):
        out[k] = segment_clear(clear, x0[k], y0[k], x1[k], y1[k])
    return out


# --------------------------------------------------------------------------- offset tables

@dataclass(frozen=True)
class DiskTable:
    """Every cell offset within ``radius_cells`` of a centre cell, with the supercover of its segment.

    dx, dy : (K,) int64 offsets, sorted by distance. seg_ptr : (K+1,) int64; the cells touched by the
    segment to offset k are seg_dx[seg_ptr[k]:seg_ptr[k+1]], seg_dy[...] (start cell excluded).
    """

    radius_cells: float
    dx: np.ndarray
    dy: np.ndarray
    seg_ptr: np.ndarray
    seg_dx: np.ndarray
    seg_dy: np.ndarray


@nb.njit(cache=True)
def _build_segments(dx: np.ndarray, dy: np.ndarray):
    ptr = np.zeros(dx.shape[0] + 1, dtype=np.int64)
    total = 0
    for k in range(dx.shape[0]):
        a, b = abs(dx[k]), abs(dy[k])
        total += 2 * max(a, b) + min(a, b) + 4
    sdx = np.empty(total, dtype=np.int64)
    sdy = np.empty(total, dtype=np.int64)
    amax = 0
    for k in range(dx.shape[0]):
        amax = max(amax, abs(dx[k]), abs(dy[k]))
    buf = np.empty((3 * amax + 8, 2), dtype=np.int64)
    m = 0
    for k in range(dx.shape[0]):
        n = _supercover(dx[k], dy[k], buf)
        for i in range(1, n):  # the start cell is the viewpoint itself
            sdx[m] = buf[i, 0]
            sdy[m] = buf[i, 1]
            m += 1
        ptr[k + 1] = m
    return ptr, sdx[:m], sdy[:m]


_TABLES: dict[float, DiskTable] = {}


def disk_table(radius_cells: float) -> DiskTable:
    """The offset table for a radius in cells (cached: building it is the slow part of small runs)."""
    key = round(float(radius_cells), 9)
    if key not in _TABLES:
        r = int(math.floor(radius_cells + 1e-9))
        if r > 4000:
            raise ValueError(f"visibility radius of {r} cells is too large")
        oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
        d2 = ox * ox + oy * oy
        keep = d2 <= radius_cells * radius_cells + 1e-9
        order = np.argsort(d2[keep], kind="stable")
        dx = ox[keep][order].astype(np.int64)
        dy = oy[keep][order].astype(np.int64)
        ptr, sdx, sdy = _build_segments(dx, dy)
        _TABLES[key] = DiskTable(float(radius_cells), dx, dy, ptr, sdx, sdy)
    return _TABLES[key]


# --------------------------------------------------------------------------- visible sets

@dataclass(frozen=True)
class ShadowTable:
    """The disk table turned inside out: for each cell of the window around the centre, the disk
    offsets whose segment touches it (so a blocked cell there hides exactly those offsets).

    win_dx, win_dy : (M,) window cells that touch at least one segment. ptr : (M+1,);
    the offsets hidden by window cell m are ``hidden[ptr[m]:ptr[m+1]]`` (indices into the disk table).
    """

    disk: DiskTable
    win_dx: np.ndarray
    win_dy: np.ndarray
    ptr: np.ndarray
    hidden: np.ndarray


_SHADOWS: dict[float, ShadowTable] = {}


def shadow_table(radius_cells: float) -> ShadowTable:
    key = round(float(radius_cells), 9)
    if key not in _SHADOWS:
        tab = disk_table(radius_cells)
        r = int(math.floor(radius_cells + 1e-9)) + 1
        side = 2 * r + 1
        owner = np.repeat(np.arange(len(tab.dx)), np.diff(tab.seg_ptr))
        win = (tab.seg_dy + r) * side + (tab.seg_dx + r)
        order = np.argsort(win, kind="stable")
        win_sorted, hidden = win[order], owner[order]
        cells, first = np.unique(win_sorted, return_index=True)
        ptr = np.append(first, len(win_sorted)).astype(np.int64)
        _SHADOWS[key] = ShadowTable(tab, (cells % side - r).astype(np.int64),
                                    (cells // side - r).astype(np.int64), ptr, hidden.astype(np.int64))
    return _SHADOWS[key]


@nb.njit(cache=True, parallel=True)
def _visible_chunk(front_p, target_p, cand_flat_p, off_delta, win_delta, ptr, hidden, out):
    for c in nb.prange(cand_flat_p.shape[0]):
        base = cand_flat_p[c]
        for o in range(off_delta.shape[0]):
            out[c, o] = target_p[base + off_delta[o]]
        for m in range(win_delta.shape[0]):
            if front_p[base + win_delta[m]]:
                for k in range(ptr[m], ptr[m + 1]):
                    out[c, hidden[k]] = False


@nb.njit(cache=True, parallel=True)
def _compact(out, cand_ix, cand_iy, dx, dy, w, indptr, indices):
    n, k_off = out.shape
    for c in nb.prange(n):
        m = indptr[c]
        for o in range(k_off):
            if out[c, o]:
                indices[m] = (cand_iy[c] + dy[o]) * w + cand_ix[c] + dx[o]
                m += 1


class VisibilityKernel:
    """Visible sets on one grid for one range, prepared once and queried many times.

    clear : (H, W) bool, cells sight passes through (free cells). target : (H, W) bool, the cells
    that count. radius_cells : range in cells (centre to centre).

    How: the segment from a clear cell to a target crosses a non-clear cell only if it touches a
    non-clear cell with a clear 8-neighbour (the touched cells form an 8-connected chain), so only
    those "front" cells cast shadows; each one hides the offsets listed for it in the shadow table.
    """

    def __init__(self, clear: np.ndarray, target: np.ndarray, radius_cells: float):
        h, w = clear.shape
        self.shape = (h, w)
        self.table = shadow_table(radius_cells)
        self.pad = pad = int(math.floor(radius_cells + 1e-9)) + 2
        clear_p = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.bool_)
        clear_p[pad:pad + h, pad:pad + w] = clear
        self._front = (~clear_p & ndimage.binary_dilation(clear_p, structure=np.ones((3, 3), bool))).ravel()
        target_p = np.zeros_like(clear_p)
        target_p[pad:pad + h, pad:pad + w] = target & clear
        self._target = target_p.ravel()
        self._wp = wp = w + 2 * pad
        self._off_delta = self.table.disk.dy * wp + self.table.disk.dx
        self._win_delta = self.table.win_dy * wp + self.table.win_dx

    def sets(self, cand_ix, cand_iy, chunk: int = 4096, progress=None) -> sparse.csr_matrix:
        """(N, H*W) boolean CSR: row n lists the flat indices ``iy * W + ix`` of the targets seen from
        candidate cell n. ``progress(k)`` is called after each chunk of k candidates."""
        h, w = self.shape
        tab = self.table.disk
        cand_ix = np.asarray(cand_ix, dtype=np.int64).ravel()
        cand_iy = np.asarray(cand_iy, dtype=np.int64).ravel()
        cand_flat_p = (cand_iy + self.pad) * self._wp + (cand_ix + self.pad)
        n_cand = len(cand_ix)
        counts = np.zeros(n_cand, dtype=np.int64)
        # one buffer sized for every offset of every candidate: only the pages written are ever touched,
        # and no chunk's indices are copied again (140 MB on the paper's room map)
        indices = np.empty(n_cand * len(self._off_delta), dtype=np.int32)
        n = 0
        buf = np.empty((min(chunk, max(n_cand, 1)), len(self._off_delta)), dtype=np.bool_)
        for start in range(0, n_cand, chunk):
            sl = slice(start, start + chunk)
            out = buf[: len(cand_flat_p[sl])]
            _visible_chunk(self._front, self._target, cand_flat_p[sl], self._off_delta, self._win_delta,
                           self.table.ptr, self.table.hidden, out)
            cnt = out.sum(axis=1)
            counts[sl] = cnt
            ip = np.zeros(len(cnt) + 1, dtype=np.int64)
            np.cumsum(cnt, out=ip[1:])
            _compact(out, cand_ix[sl], cand_iy[sl], tab.dx, tab.dy, w, ip, indices[n:n + ip[-1]])
            n += int(ip[-1])
            if progress is not None:
                progress(len(cnt))
        indptr = np.zeros(n_cand + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        return sparse.csr_matrix((_all_true(n), indices[:n], indptr), shape=(n_cand, h * w))

    def seen(self, cand_ix, cand_iy) -> np.ndarray:
        """Flat indices of the targets seen from a single cell (or the union over several)."""
        cand_ix = np.atleast_1d(np.asarray(cand_ix, dtype=np.int64))
        cand_iy = np.atleast_1d(np.asarray(cand_iy, dtype=np.int64))
        if len(cand_ix) != 1:  # the union, sorted: a mark per cell (no sort of every set's cells)
            mark = np.zeros(self.shape[0] * self.shape[1], dtype=bool)
            mark[self.sets(cand_ix, cand_iy).indices] = True
            return np.flatnonzero(mark)
        out = np.empty((1, len(self._off_delta)), dtype=np.bool_)
        flat_p = (cand_iy + self.pad) * self._wp + (cand_ix + self.pad)
        _visible_chunk(self._front, self._target, flat_p, self._off_delta, self._win_delta,
                       self.table.ptr, self.table.hidden, out)
        o = np.flatnonzero(out[0])  # offsets are distinct, so the cells are too (sorted below)
        tab = self.table.disk
        return np.sort((cand_iy[0] + tab.dy[o]) * self.shape[1] + cand_ix[0] + tab.dx[o])


PARALLEL_COUNTS = 400_000
"""``add_counts`` splits its cells between the threads (each with its own counts, summed at the end) from
this many (cell, seer) entries on: below it, one thread is faster than zeroing and summing the copies."""


def add_counts(counts: np.ndarray, seers_ptr: np.ndarray, seers_idx: np.ndarray, cells: np.ndarray,
               sign: int) -> None:
    """counts[c] += sign for every candidate c that sees one of ``cells`` (the rows of seers); integer
    counts, so the result is the same however the work is split."""
    n_threads = nb.get_num_threads()
    if n_threads > 1 and len(cells) > 64 and int((seers_ptr[cells + 1] - seers_ptr[cells]).sum()) >= PARALLEL_COUNTS:
        _add_counts_split(counts, seers_ptr, seers_idx, cells, sign, n_threads)
    else:
        _add_counts(counts, seers_ptr, seers_idx, cells, sign)


@nb.njit(cache=True)
def _add_counts(counts, seers_ptr, seers_idx, cells, sign):
    for j in cells:
        for p in range(seers_ptr[j], seers_ptr[j + 1]):
            counts[seers_idx[p]] += sign


@nb.njit(cache=True, parallel=True)
def _add_counts_split(counts, seers_ptr, seers_idx, cells, sign, n_parts):
    n_c = counts.shape[0]
    part = np.zeros((n_parts, n_c), dtype=counts.dtype)
    bounds = np.linspace(0, cells.shape[0], n_parts + 1).astype(np.int64)
    for q in nb.prange(n_parts):
        for i in range(bounds[q], bounds[q + 1]):
            j = cells[i]
            for p in range(seers_ptr[j], seers_ptr[j + 1]):
                part[q, seers_idx[p]] += 1
    for c in nb.prange(n_c):
        total = 0
        for q in range(n_parts):
            total += part[q, c]
        counts[c] += sign * total


@nb.njit(cache=True, parallel=True)
def _transpose(indptr, indices, n_cols, n_parts):
    """CSR (rows -> cols) to CSR (cols -> rows), rows split into n_parts parallel blocks."""
    n_rows = indptr.shape[0] - 1
    bounds = np.linspace(0, n_rows, n_parts + 1).astype(np.int64)
    part_counts = np.zeros((n_parts, n_cols), dtype=np.int64)
    for p in nb.prange(n_parts):
        for k in range(indptr[bounds[p]], indptr[bounds[p + 1]]):
            part_counts[p, indices[k]] += 1
    ptr = np.zeros(n_cols + 1, dtype=np.int64)
    start = np.empty((n_parts, n_cols), dtype=np.int64)
    total = 0
    for c in range(n_cols):
        ptr[c] = total
        for p in range(n_parts):
            start[p, c] = total
            total += part_counts[p, c]
    ptr[n_cols] = total
    out = np.empty(indices.shape[0], dtype=np.int32)
    for p in nb.prange(n_parts):
        pos = start[p]
        for r in range(bounds[p], bounds[p + 1]):
            for k in range(indptr[r], indptr[r + 1]):
                c = indices[k]
                out[pos[c]] = r
                pos[c] += 1
    return ptr, out


def transpose_sets(S: sparse.csr_matrix) -> sparse.csr_matrix:
    """S transposed, as CSR (who sees each cell): scipy's S.T.tocsr() without its copies, compiled."""
    indptr, indices = _transpose(S.indptr, S.indices, S.shape[1], max(1, nb.get_num_threads()))
    return sparse.csr_matrix((_all_true(len(indices)), indices, indptr), shape=(S.shape[1], S.shape[0]))


def _all_true(n: int) -> np.ndarray:
    """The data of a boolean CSR whose entries are all True: one True seen n times (read-only, no memory)."""
    return np.broadcast_to(np.True_, (n,))
