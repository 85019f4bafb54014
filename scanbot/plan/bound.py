"""A certificate: a proven lower bound on the number of viewpoints a plan needs (plan.json ``lower_bound``).

The problem: choose the fewest candidates (the cover's lattice) whose visible sets together hold at least
N target cells. Its LP relaxation, and the LP's dual:

    primal  min sum_i x_i   s.t.  sum_{i sees j} x_i >= z_j,  sum_j z_j >= N,  0 <= z_j <= 1,  x >= 0
    dual    max sum_j min(t, y_j) - (|T| - N) t   s.t.  sum_{j in S_i} y_j <= 1 for every candidate i,  y, t >= 0

By weak duality every dual-feasible (y, t) bounds the LP from below, and the LP bounds every integer
solution, so ceil(dual value) viewpoints are needed. The hop rule only adds constraints, so the bound
holds for hop-feasible plans too. ``y`` comes from dual ascent: cells in order of how few candidates see
them (the cells that force viewpoints first), each raised to the smallest slack 1 - sum_{j in S_i} y_j
among the candidates that see it, capped at t (CAPS). Feasibility holds by
construction and is checked again before the value is returned, so the bound is exact arithmetic on a
feasible point, not a solver's tolerance.
"""

from __future__ import annotations

import logging
import math

import numba as nb
import numpy as np
from scipy import sparse


log = logging.getLogger(__name__)

CAPS = (8.0,)
"""Caps t on y, in units of 1 / max_i |S_i| (on the paper maps the best cap lies between 6 and 12)."""


@nb.njit(cache=True)
def _ascent(order, cell_ptr, cell_cand, n_cand, cap):
    """Dual ascent: y (per cell in ``order``), capped at ``cap``; returns y and the candidates' loads."""
    load = np.zeros(n_cand)
    y = np.zeros(order.shape[0])
    for k in range(order.shape[0]):
        j = order[k]
        a, b = cell_ptr[j], cell_ptr[j + 1]
        if a == b:
            continue
        m = cap
        for p in range(a, b):
            sl = 1.0 - load[cell_cand[p]]
            if sl < m:
                m = sl
        if m <= 0.0:
            continue
        y[k] = m
        for p in range(a, b):
            load[cell_cand[p]] += m
    return y, load


def lower_bound(S: sparse.csr_matrix, target_flat: np.ndarray, n_needed: int,
                seers: sparse.csr_matrix | None = None) -> tuple[int, float]:
    """(bound, dual value): at least ``bound`` candidates are needed to see ``n_needed`` of the target cells.

    S : (n_cand, n_cells) bool CSR, the candidates' visible sets. target_flat : (n_cells,) bool, the
    target cells that count. T is those of them that some candidate sees (no set of candidates sees
    the others, so leaving them out keeps the bound valid and makes it tighter).
    seers : S transposed to CSR, when the caller has it.
    """
    if n_needed <= 0:
        return 0, 0.0
    n_cand = S.shape[0]
    if seers is None:
        from scanbot.plan.visibility import transpose_sets
        seers = transpose_sets(S)  # (n_cells, n_cand)
    cells = np.flatnonzero(target_flat)
    cnt = np.diff(seers.indptr)[cells]
    seen_by_some = cells[cnt > 0]
    # cells that no candidate sees can never count: T is the cells some candidate sees
    n_t = len(seen_by_some)
    if n_t < n_needed:
        return 0, 0.0  # not reachable with these candidates: no useful bound
    slack_cells = n_t - n_needed
    order = seen_by_some[np.argsort(cnt[cnt > 0], kind="stable")].astype(np.int64)
    ptr, idx = seers.indptr, seers.indices
    max_set = max(int(np.diff(S.indptr).max()), 1)
    best = 0.0
    for f in CAPS:
        cap = min(f / max_set, 1.0)
        y, load = _ascent(order, ptr, idx, n_cand, cap)
        if load.max(initial=0.0) > 1.0 + 1e-9:  # cannot happen by construction; never report an unproven bound
            y = y / load.max()
        value = float(np.minimum(y, cap).sum()) - slack_cells * cap
        best = max(best, value)
        log.debug("bound: cap %g / max |S_i| gives %.3f", f, value)
    return max(1, int(math.ceil(best - 1e-9))), best
