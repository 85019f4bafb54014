"""The hop rule (plan/hop.py), once, against brute force: exact segment-square geometry in rationals."""

from fractions import Fraction

import numpy as np
import pytest

from scanbot.gridmap import GridMap
from scanbot.plan.hop import HopRule, within


def _touches(x0, y0, x1, y1, cx, cy) -> bool:
    """The closed segment (x0, y0)-(x1, y1) meets the closed square of side 1 centred on (cx, cy)
    (Liang-Barsky clipping in exact rationals)."""
    t0, t1 = Fraction(0), Fraction(1)
    dx, dy = Fraction(x1 - x0), Fraction(y1 - y0)
    h = Fraction(1, 2)
    for p, q in ((-dx, x0 - (cx - h)), (dx, (cx + h) - x0), (-dy, y0 - (cy - h)), (dy, (cy + h) - y0)):
        if p == 0:
            if q < 0:
                return False
            continue
        t = Fraction(q) / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def _brute_linked(free, res, max_hop, a, b) -> bool:
    h, w = free.shape
    for c in (a, b):
        if not (0 <= c[0] < w and 0 <= c[1] < h):
            return False
    if float(np.hypot(a[0] - b[0], a[1] - b[1])) * res > max_hop + 1e-9:
        return False
    lo_x, hi_x = min(a[0], b[0]), max(a[0], b[0])
    lo_y, hi_y = min(a[1], b[1]), max(a[1], b[1])
    for cy in range(lo_y, hi_y + 1):
        for cx in range(lo_x, hi_x + 1):
            if not free[cy, cx] and _touches(a[0], a[1], b[0], b[1], cx, cy):
                return False
    return True


@pytest.fixture(scope="module")
def world():
    rng = np.random.default_rng(7)
    free = rng.random((30, 34)) > 0.18
    free[10, 3:25] = False  # a wall with a diagonal gap: sight must not slip through a corner
    free[11, 25] = False
    free[10, 25] = True
    free[11, 24] = True
    cells = np.stack([rng.integers(-1, 35, 70), rng.integers(-1, 31, 70)], axis=1)  # some outside the map
    cells = np.vstack([cells, [[24, 10], [26, 12], [25, 10], [24, 11]]])
    _, first = np.unique(cells, axis=0, return_index=True)
    return free, cells[np.sort(first)]  # distinct cells, as viewpoints are (a zero length is no edge in G_v)


def test_pairs_adjacency_and_violations_match_brute_force(world):
    free, cells = world
    res, hop = 0.25, 2.0
    rule = HopRule(free, res, hop)
    n = len(cells)
    brute = {(i, j) for i in range(n) for j in range(i + 1, n) if _brute_linked(free, res, hop, cells[i], cells[j])}
    i, j, d = rule.pairs(cells)
    assert set(zip(i.tolist(), j.tolist())) == brute
    assert len(brute) > 30  # the test means something
    assert np.allclose(d, [np.hypot(*(cells[a] - cells[b])) * res for a, b in zip(i, j)])
    adj = rule.adjacency(cells)
    assert {(a, b) for a, b in zip(*adj.nonzero()) if a < b} == brute
    viol = [k for k in range(1, n) if not any((t, k) in brute for t in range(k))]
    assert rule.violations(cells) == viol
    for k in range(1, n):
        assert rule.linked_to_any(cells[k], cells[:k]) == (k not in viol)
    assert rule.linked(cells[:-1], cells[1:]).tolist() == [
        _brute_linked(free, res, hop, a, b) for a, b in zip(cells[:-1], cells[1:])]
    for k in range(n):  # the compiled one-to-many query of the local search is the same rule
        others = np.delete(cells, k, axis=0)
        assert rule.linked_to(cells[k], others[:, 0], others[:, 1]).tolist() == [
            (min(k, t), max(k, t)) in brute for t in range(n) if t != k]


def test_the_diagonal_gap_and_the_limit_itself():
    # (1, 2) -> (2, 1) passes exactly through the corner that walls (1, 1) and (2, 2) share
    free = np.ones((4, 4), dtype=bool)
    free[1, 1] = False
    free[2, 2] = False
    rule = HopRule(free, 1.0, 3.0)
    assert not rule.linked([[1, 2]], [[2, 1]])[0]
    assert rule.linked([[0, 0]], [[3, 0]])[0]
    # exactly the limit is within it, a hair more is not
    assert within(2.0, 2.0) and not within(2.0 + 1e-6, 2.0)
    line = HopRule(np.ones((1, 30), bool), 0.1, 2.0)
    assert line.linked([[0, 0]], [[20, 0]])[0] and not line.linked([[0, 0]], [[21, 0]])[0]


def test_metres_queries_use_the_map_frame():
    free = np.ones((40, 40), dtype=bool)
    free[:, 20] = False  # a wall at x = 2.0..2.1 m
    grid = GridMap(np.where(free, 0, 100).astype(np.int8), 0.1)
    rule = HopRule.of_grid(grid, 2.0)
    xy = np.array([[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [0.5, 2.6], [3.5, 0.5]])
    assert rule.pairs_xy(xy) == {(1, 0): pytest.approx(1.0), (4, 2): pytest.approx(1.0)}
    # (3, 0) is 2.1 m apart: beyond the limit; (2, 1) is 1 m apart but through the wall
    assert not rule.in_sight_xy(xy[1], xy[2]) and rule.in_sight_xy(xy[0], xy[1])
    assert not rule.in_sight_xy(xy[0], [9.0, 0.5])  # outside the map
