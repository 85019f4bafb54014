"""A certificate: a proven lower bound on the number of viewpoints a plan needs (plan.json ``lower_bound``).

The plan chooses viewpoints among the candidates (the cover's lattice; at the default spacing on a map
of 0.1 m cells or coarser, every drivable cell) that see at least N target cells and keep the hop rule.
Any point that is feasible for the dual of an LP relaxation of that problem bounds it from below (weak
duality), so a bound is a dual point built by a heuristic, checked to be feasible, and its value
rounded up: exact arithmetic on a feasible point, never a solver's tolerance.

**The set-cover relaxation** (``how = "set cover"``): x_i >= 0 per candidate, z_j in [0, 1] per cell,

    min sum_i x_i   s.t.   z_j <= sum_{i sees j} x_i   (y_j),   sum_j z_j >= N   (t).

**The hop rule** (``how = "set cover + hop rule"``) adds one row per region Q of a hierarchy of square
tiles (leaves of side 2 x range, then 2 x 2 of them, and so on up to the whole map). Order a hop-feasible
plan breadth first in its hop graph (connected, by the hop rule). Every viewpoint v after the root has a
linked parent u earlier in that order, so it adds at most |S_v minus S_u| cells to what was seen before,
and at most g_vQ = max over the candidates u linked to v of |(S_v minus S_u) in Q| within Q. Hence

    sum_{j in Q} z_j <= c_Q + sum_i g_iQ x_i   (mu_Q),   c_Q = max_i (|S_i in Q| - g_iQ)   (the root),

valid for every integer plan. A corridor is where it bites: each scan sees 4 m of it, but the hop rule
lets it add only 2 m that the scan before did not see. The dual point: mu from a small LP over the
regions alone (the cover rows summed per leaf tile; HiGHS through SciPy), scaled by alpha; then y by
dual ascent on what mu leaves of each candidate's budget. Value and feasibility:

    sum_j min(t, y_j + m_j) - (|T| - N) t - sum_Q c_Q mu_Q,   m_j = sum_{Q holds j} mu_Q,
    sum_{j in S_i} y_j + sum_Q g_iQ mu_Q <= 1 for every candidate i

(T: the target cells some candidate sees). Several (alpha, t) are tried (``ALPHAS``, ``CAPS``); the best
is kept. alpha = 0 is the set-cover bound alone, so the hop rule's bound is never below it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import sparse

from scanbot.plan.visibility import segment_clear, transpose_sets

log = logging.getLogger(__name__)

CAPS = (4.0, 8.0)
"""Caps t on y, in units of 1 / max_i |S_i| (on the paper maps the best cap of the set-cover bound lies
between 6 and 12; with the hop rows 4 or 8, measured on the six maps)."""

ALPHAS = (0.0, 0.7, 0.85, 1.0)
"""Scales of the region LP's mu (0: the set-cover bound alone). On the paper's six maps the best were
0.7-1.0."""


@dataclass(frozen=True)
class Bound:
    """A proven lower bound and how it was proven."""
    value: int          # at least this many viewpoints
    dual: float         # the dual point's value (value = ceil(dual))
    how: str            # "set cover" | "set cover + hop rule" | "none"
    time_s: float = 0.0  # set by the caller that times it (cover.CoverProblem.bound)


# --------------------------------------------------------------------------- dual ascent

@nb.njit(cache=True, parallel=True)
def _ascents(order, cell_ptr, cell_cand, load0, cell_mu, alphas, taus):
    """One dual ascent per (alpha, tau) pair: cells in ``order`` (fewest seers first), each y_j raised to
    the smallest slack among the candidates that see it, capped so that y_j + alpha m_j <= tau. The
    candidates start with the load alpha * load0 (the hop rows' share). Returns y (pairs x cells)."""
    n_p = alphas.shape[0]
    y = np.zeros((n_p, order.shape[0]))
    for q in nb.prange(n_p):
        load = alphas[q] * load0
        for k in range(order.shape[0]):
            j = order[k]
            a, b = cell_ptr[j], cell_ptr[j + 1]
            m = taus[q] - alphas[q] * cell_mu[k]
            if a == b or m <= 0.0:
                continue
            for p in range(a, b):
                sl = 1.0 - load[cell_cand[p]]
                if sl < m:
                    m = sl
            if m <= 0.0:
                continue
            y[q, k] = m
            for p in range(a, b):
                load[cell_cand[p]] += m
    return y


@nb.njit(cache=True)
def _loads(order, cell_ptr, cell_cand, y, n_cand):
    """(n_cand,) sum_{j in S_i} y_j."""
    load = np.zeros(n_cand)
    for k in range(order.shape[0]):
        if y[k] != 0.0:
            for p in range(cell_ptr[order[k]], cell_ptr[order[k] + 1]):
                load[cell_cand[p]] += y[k]
    return load


def lower_bound(S: sparse.csr_matrix, target_flat: np.ndarray, n_needed: int,
                seers: sparse.csr_matrix | None = None, hop: "HopRows | None" = None) -> Bound:
    """At least ``Bound.value`` candidates are needed to see ``n_needed`` of the target cells (with ``hop``:
    and keep the hop rule).

    S : (n_cand, n_cells) bool CSR, the candidates' visible sets. target_flat : (n_cells,) bool, the
    target cells that count. seers : S transposed to CSR, when the caller has it. hop : the hop rule's
    rows (``hop_rows``), or None for the set-cover bound alone.
    """
    if n_needed <= 0:
        return Bound(0, 0.0, "none")
    if seers is None:
        seers = transpose_sets(S)  # (n_cells, n_cand)
    cells = np.flatnonzero(target_flat)
    cnt = np.diff(seers.indptr)[cells]
    seen_by_some = cells[cnt > 0]  # no set of candidates sees the others: leaving them out keeps it valid
    n_t = len(seen_by_some)
    if n_t < n_needed:
        return Bound(0, 0.0, "none")  # not reachable with these candidates: no useful bound
    slack_cells = n_t - n_needed
    order_idx = np.argsort(cnt[cnt > 0], kind="stable")
    order = seen_by_some[order_idx].astype(np.int64)
    max_set = max(int(np.diff(S.indptr).max()), 1)
    n_c = S.shape[0]
    load0, cell_mu, c_term = np.zeros(n_c), np.zeros(len(order)), 0.0
    alphas = (0.0,)
    if hop is not None:
        mu = hop.region_duals(seen_by_some, n_needed)
        if mu is not None:
            load0 = hop.load(mu)
            cell_mu = hop.cell_mu(mu, order)
            c_term = float(hop.c @ mu)
            alphas = ALPHAS
    pa = np.array([a for a in alphas for _ in CAPS], dtype=float)
    pt = np.array([f / max_set + a * float(np.median(cell_mu)) for a in alphas for f in CAPS], dtype=float)
    ptr, idx = seers.indptr, seers.indices
    y = _ascents(order, ptr, idx, load0, cell_mu, pa, pt)
    best, best_how = 0.0, "set cover"
    for q in range(len(pa)):
        # feasibility checked again, from scratch: every candidate's load <= 1 (scaled down if not)
        load = _loads(order, ptr, idx, y[q], n_c) + pa[q] * load0
        scale = max(1.0, float(load.max(initial=0.0)))
        value = (float(np.minimum(pt[q], y[q] + pa[q] * cell_mu).sum()) - slack_cells * pt[q]
                 - pa[q] * c_term) / scale
        log.debug("bound: alpha %g, cap %.4g: %.3f", pa[q], pt[q], value)
        if value > best:
            best, best_how = value, ("set cover + hop rule" if pa[q] > 0 else "set cover")
    return Bound(max(1, int(math.ceil(best - 1e-9))), best, best_how)


# --------------------------------------------------------------------------- the hop rule's rows

@dataclass(frozen=True)
class HopRows:
    """The hop rule's rows of the LP: regions Q (a hierarchy of square tiles), per candidate and region
    the cells it sees there (``own``) and the most it adds there after a linked parent (``g``)."""
    cells_per_tile: int
    levels: int
    width: int                 # of the map, in cells
    rows: np.ndarray           # (nnz,) region of each entry
    cand: np.ndarray           # (nnz,) candidate of each entry
    g: np.ndarray              # (nnz,) float
    own: np.ndarray            # (nnz,) float, |S_i in Q|
    c: np.ndarray              # (n_regions,) the root's share c_Q
    leaf_of_region: np.ndarray  # (n_regions,) -1 unless the region is a leaf tile: then its leaf index
    region_key: np.ndarray     # (n_regions,) int64 key of each region (level, tile row, tile column)
    n_cand: int

    def _key(self, level, ty, tx):
        big = np.int64(1 << 20)
        return (np.asarray(level, np.int64) * big + (np.asarray(ty, np.int64) >> level) + 1) * big \
            + (np.asarray(tx, np.int64) >> level) + 1

    def regions_of_cells(self, cells: np.ndarray) -> list[np.ndarray]:
        """Per level, the region index of each flat cell (-1 where no candidate sees into it)."""
        ty, tx = (cells // self.width) // self.cells_per_tile, (cells % self.width) // self.cells_per_tile
        out = []
        for k in range(self.levels + 1):
            key = self._key(k, ty, tx)
            pos = np.searchsorted(self.region_key, key)
            pos = np.minimum(pos, len(self.region_key) - 1)
            out.append(np.where(self.region_key[pos] == key, pos, -1))
        return out

    def load(self, mu: np.ndarray) -> np.ndarray:
        """(n_cand,) sum_Q g_iQ mu_Q."""
        return np.bincount(self.cand, weights=self.g * mu[self.rows], minlength=self.n_cand)

    def cell_mu(self, mu: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """(len(cells),) m_j = sum of mu over the regions that hold cell j."""
        m = np.zeros(len(cells))
        for r in self.regions_of_cells(cells):
            m += np.where(r >= 0, mu[np.maximum(r, 0)], 0.0)
        return m

    def region_duals(self, cells: np.ndarray, n_needed: int) -> np.ndarray | None:
        """mu from the LP over the regions alone: x_i >= 0, Z_R in [0, |T_R|] per leaf tile R,
        min sum x  s.t.  Z_R <= sum_i |S_i in R| x_i,  sum_{R in Q} Z_R <= c_Q + sum_i g_iQ x_i,
        sum Z_R >= N. None when the solver fails (then the set-cover bound stands alone)."""
        from scipy.optimize import linprog

        n, n_q = self.n_cand, len(self.c)
        big = np.int64(1 << 20)
        leaf_regions = np.flatnonzero(self.leaf_of_region >= 0)
        n_l = len(leaf_regions)
        lkey = self.region_key[leaf_regions]
        lty, ltx = (lkey // big) % big - 1, lkey % big - 1
        t_size = np.bincount(self.leaf_of_region[self.regions_of_cells(cells)[0]], minlength=n_l).astype(float)
        is_leaf = self.leaf_of_region[self.rows] >= 0
        # rows: leaf cover rows (n_l), region rows (n_q), coverage (1); columns: x (n), Z (n_l)
        r_cover = self.leaf_of_region[self.rows[is_leaf]]
        anc = [np.searchsorted(self.region_key, self._key(k, lty, ltx)) for k in range(self.levels + 1)]
        zr = np.concatenate([np.arange(n_l)] + [n_l + a for a in anc])
        zc = np.tile(n + np.arange(n_l), self.levels + 2)
        rows = np.concatenate([r_cover, n_l + self.rows, zr, np.full(n_l, n_l + n_q)])
        cols = np.concatenate([self.cand[is_leaf], self.cand, zc, n + np.arange(n_l)])
        vals = np.concatenate([-self.own[is_leaf], -self.g, np.ones(len(zr)), -np.ones(n_l)])
        a = sparse.coo_matrix((vals, (rows, cols)), shape=(n_l + n_q + 1, n + n_l)).tocsr()
        b = np.r_[np.zeros(n_l), self.c, -float(n_needed)]
        cost = np.r_[np.ones(n), np.zeros(n_l)]
        bounds = np.stack([np.zeros(n + n_l), np.r_[np.full(n, np.inf), t_size]], axis=1)
        res = linprog(cost, A_ub=a, b_ub=b, bounds=bounds, method="highs")
        if res.status != 0:
            log.info("bound: the region LP found nothing (%s); the set-cover bound stands alone", res.message)
            return None
        return np.maximum(-res.ineqlin.marginals[n_l:n_l + n_q], 0.0)


def hop_rows(S: sparse.csr_matrix, cix: np.ndarray, ciy: np.ndarray, shape: tuple[int, int],
             range_cells: float, hop_cells: float, free: np.ndarray) -> HopRows:
    """The hop rule's rows for candidates at cells (cix, ciy) with visible sets S (flat cell columns).
    ``free``: the cells sight passes through (the hop rule's line of sight)."""
    h, w = shape
    rad = int(math.floor(range_cells + 1e-9))
    n_words = (2 * rad + 1 + 63) // 64
    tile = 2 * rad + 1  # a window of 2 rad + 1 cells spans at most 2 x 2 tiles
    levels = max(1, int(math.ceil(math.log2(max((w + tile - 1) // tile, (h + tile - 1) // tile, 2)))))
    cand_id = np.full((h, w), -1, dtype=np.int64)
    cand_id[ciy, cix] = np.arange(len(cix))
    bits = _bit_rows(S.indptr, S.indices, cix, ciy, w, rad, n_words)
    m = int(math.floor(hop_cells + 1e-9))
    yy, xx = np.mgrid[-m:m + 1, -m:m + 1]
    near = (xx ** 2 + yy ** 2 <= (hop_cells + 1e-6) ** 2) & ((xx != 0) | (yy != 0))
    # a linked cell within the range is in the visible set (same segment test, drivable cells are targets)
    by_bits = hop_cells <= range_cells + 1e-9
    g, own = _new_cells(bits, cix, ciy, cand_id, xx[near].astype(np.int64), yy[near].astype(np.int64), rad,
                        tile, levels, np.ascontiguousarray(free), by_bits)
    # entries: one per candidate, level and distinct region of its 2 x 2 window
    n = len(cix)
    ty0, tx0 = (ciy - rad) // tile, (cix - rad) // tile
    big = np.int64(1 << 20)
    keys, cands, gs, owns = [], [], [], []
    for k in range(levels + 1):
        for a in range(2):
            for b in range(2):
                first = np.ones(n, dtype=bool)  # the first slot of the window in this level's region
                for a2, b2 in ((0, 0), (0, 1), (1, 0)):
                    if (a2, b2) < (a, b):
                        first &= ~(((ty0 + a2) >> k == (ty0 + a) >> k) & ((tx0 + b2) >> k == (tx0 + b) >> k))
                keep = first & (own[:, k, a, b] > 0)
                keys.append((k * big + ((ty0[keep] + a) >> k) + 1) * big + ((tx0[keep] + b) >> k) + 1)
                cands.append(np.flatnonzero(keep))
                gs.append(g[keep, k, a, b])
                owns.append(own[keep, k, a, b])
    keys = np.concatenate(keys)
    region_key, rows = np.unique(keys, return_inverse=True)
    g_all, own_all = np.concatenate(gs).astype(float), np.concatenate(owns).astype(float)
    c = np.zeros(len(region_key))
    np.maximum.at(c, rows, own_all - g_all)
    level = region_key // big // big
    leaf_of_region = np.full(len(region_key), -1, dtype=np.int64)
    leaf_of_region[level == 0] = np.arange(int((level == 0).sum()))
    return HopRows(tile, levels, w, rows.astype(np.int64), np.concatenate(cands), g_all, own_all, c,
                   leaf_of_region, region_key, n)


@nb.njit(cache=True)
def _bit_rows(indptr, indices, cix, ciy, w, rad, n_words):
    """(n, 2 rad + 1, n_words) uint64: candidate i's visible set as bit rows of its window."""
    n = cix.shape[0]
    out = np.zeros((n, 2 * rad + 1, n_words), dtype=np.uint64)
    for i in range(n):
        for p in range(indptr[i], indptr[i + 1]):
            y, x = indices[p] // w, indices[p] % w
            r, b = y - ciy[i] + rad, x - cix[i] + rad
            out[i, r, b >> 6] |= np.uint64(1) << np.uint64(b & 63)
    return out


@nb.njit(cache=True, inline="always")
def _popcount(v):
    v = v - ((v >> np.uint64(1)) & np.uint64(0x5555555555555555))
    v = (v & np.uint64(0x3333333333333333)) + ((v >> np.uint64(2)) & np.uint64(0x3333333333333333))
    v = (v + (v >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((v * np.uint64(0x0101010101010101)) >> np.uint64(56))


@nb.njit(cache=True, inline="always")
def _shifted(row, k, dx, n_words):
    """Word k of bit row ``row`` moved dx bits up (bit b of the result is bit b - dx of the row)."""
    src = k * 64 - dx
    q = src // 64
    s = src - q * 64
    lo = row[q] if 0 <= q < n_words else np.uint64(0)
    if s == 0:
        return lo
    hi = row[q + 1] if 0 <= q + 1 < n_words else np.uint64(0)
    return (lo >> np.uint64(s)) | (hi << np.uint64(64 - s))


@nb.njit(cache=True, parallel=True)
def _new_cells(bits, cix, ciy, cand_id, hdx, hdy, rad, tile, levels, free, by_bits):
    """g[i, k, a, b]: the most cells candidate i sees that a linked candidate does not, in the level-k
    region that holds tile (ty0 + a, tx0 + b) of i's window; own[i, k, a, b]: the cells i sees there."""
    n, n_rows, n_words = bits.shape
    h, w = cand_id.shape
    g = np.zeros((n, levels + 1, 2, 2), dtype=np.int32)
    own = np.zeros((n, levels + 1, 2, 2), dtype=np.int32)
    for i in nb.prange(n):
        ix, iy = cix[i], ciy[i]
        x0, y0 = ix - rad, iy - rad
        ty0, tx0 = y0 // tile, x0 // tile
        ybound, xbound = (ty0 + 1) * tile - y0, (tx0 + 1) * tile - x0  # window rows / columns of tile 1
        lmask = np.zeros(n_words, dtype=np.uint64)
        for k in range(n_words):
            nb_ = min(max(xbound - 64 * k, 0), 64)
            lmask[k] = np.uint64(0xFFFFFFFFFFFFFFFF) if nb_ == 64 else (np.uint64(1) << np.uint64(nb_)) - np.uint64(1)
        leaf = np.zeros((2, 2), dtype=np.int64)
        tmp = np.zeros((levels + 1, 2, 2), dtype=np.int32)
        for r in range(n_rows):
            a = 1 if r >= ybound else 0
            for k in range(n_words):
                v = bits[i, r, k]
                leaf[a, 0] += _popcount(v & lmask[k])
                leaf[a, 1] += _popcount(v & ~lmask[k])
        _fold(leaf, own[i], ty0, tx0, levels)
        for o in range(hdx.shape[0]):
            dx, dy = hdx[o], hdy[o]
            ux, uy = ix + dx, iy + dy
            if ux < 0 or uy < 0 or ux >= w or uy >= h:
                continue
            u = cand_id[uy, ux]
            if u < 0:
                continue
            if by_bits:
                bx = rad + dx
                if (bits[i, rad + dy, bx >> 6] >> np.uint64(bx & 63)) & np.uint64(1) == 0:
                    continue
            elif not segment_clear(free, ix, iy, ux, uy):
                continue
            leaf[:, :] = 0
            for r in range(n_rows):
                ru = r - dy
                a = 1 if r >= ybound else 0
                for k in range(n_words):
                    v = bits[i, r, k]
                    if v == 0:
                        continue
                    if 0 <= ru < n_rows:
                        v = v & ~_shifted(bits[u, ru], k, dx, n_words)
                    leaf[a, 0] += _popcount(v & lmask[k])
                    leaf[a, 1] += _popcount(v & ~lmask[k])
            _fold(leaf, tmp, ty0, tx0, levels)
            for k in range(levels + 1):
                for a in range(2):
                    for b in range(2):
                        if tmp[k, a, b] > g[i, k, a, b]:
                            g[i, k, a, b] = tmp[k, a, b]
    return g, own


@nb.njit(cache=True)
def _fold(leaf, out, ty0, tx0, levels):
    """out[k, a, b]: the sum of the leaf counts over the tiles of the window in the level-k region of
    tile (ty0 + a, tx0 + b)."""
    for k in range(levels + 1):
        for a in range(2):
            for b in range(2):
                ry, rx = (ty0 + a) >> k, (tx0 + b) >> k
                s = 0
                for a2 in range(2):
                    for b2 in range(2):
                        if (ty0 + a2) >> k == ry and (tx0 + b2) >> k == rx:
                            s += leaf[a2, b2]
                out[k, a, b] = s
