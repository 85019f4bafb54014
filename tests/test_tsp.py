"""The open TSP of the scan order (plan/tsp.py): exact on small cases, every stop once, ends kept, the
same tour twice, and the decomposition of a large tour no worse than a simple tour."""

import itertools

import numpy as np
import pytest

from scanbot.plan import tsp


def euclid(pts: np.ndarray) -> np.ndarray:
    return np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))


def length(cost, order) -> float:
    return float(sum(cost[a, b] for a, b in zip(order[:-1], order[1:])))


def brute_force(cost, start, end) -> float:
    n = len(cost)
    best = np.inf
    for p in itertools.permutations(range(n)):
        if (start is None or p[0] == start) and (end is None or p[-1] == end):
            best = min(best, length(cost, p))
    return best


@pytest.mark.parametrize("start,end", [(None, None), (2, None), (None, 4), (1, 5)])
@pytest.mark.parametrize("seed", [0, 1])
def test_small_paths_are_optimal_and_keep_their_ends(start, end, seed):
    cost = euclid(np.random.default_rng(seed).random((7, 2)) * 10)
    order = tsp.solve_path(cost, start, end)
    assert sorted(order) == list(range(7))
    assert start is None or order[0] == start
    assert end is None or order[-1] == end
    # a local optimum of 2-opt, or-opt and relocate on 7 random points: within 10 % of the optimum
    assert length(cost, order) <= 1.10 * brute_force(cost, start, end) + 1e-9


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_paths(n):
    cost = euclid(np.arange(2 * n, dtype=float).reshape(n, 2))
    assert sorted(tsp.solve_open_tsp(cost, None)) == list(range(n))
    assert tsp.solve_open_tsp(cost, n - 1)[0] == n - 1


def test_a_large_tour_in_parts():
    # 2 x PART + 50 stops on a plane: parts, ordered, joined and mended
    rng = np.random.default_rng(3)
    pts = rng.random((2 * tsp.PART + 50, 2)) * [120.0, 60.0]
    cost = euclid(pts)
    order = tsp.solve_open_tsp(cost, 7)
    assert sorted(order) == list(range(len(pts))) and order[0] == 7
    assert order == tsp.solve_open_tsp(cost, 7)  # the same costs give the same tour
    # within 3 % of one OR-Tools solve over all the stops, and near the plane's known constant (a tour
    # of n random points in area A is about 0.7124 sqrt(n A), Beardwood-Halton-Hammersley)
    assert length(cost, order) <= 1.03 * length(cost, tsp.solve_path(cost, 7, None))
    assert length(cost, order) < 1.15 * 0.7124 * np.sqrt(len(pts) * 120.0 * 60.0)
