"""The open TSP of the scan order (paper Sec. IV-C): OR-Tools routing, and a decomposition for large tours.

* Up to ``PART`` stops: one OR-Tools solve from the path-cheapest-arc tour, its local search (OR-Tools'
  default operators) to a local optimum.
* More: OR-Tools' local search costs about n^3 (690 stops 11-30 s, 1,823 stops over 400 s), so the stops are
  cut into parts of at most ``PART`` by farthest-point clustering in the path costs (drivable metres, so a
  part does not reach through a wall), the parts ordered by an open TSP over the shortest costs between
  them, each part's path solved from the stop where the previous part left it to the stop nearest the
  next part, and then windows of ``PART`` consecutive stops of the joined tour, half a window apart,
  solved again with their two ends fixed and kept where shorter (that mends the seams). Each part and
  window is solved from both FIRST_SOLUTIONS and the shorter kept.

Every step is a local optimum of a deterministic search: the same costs give the same tour on any
machine (no wall-clock limit, unless ``time_limit_s`` asks for guided local search).
"""

from __future__ import annotations

import itertools

import numpy as np

from scanbot.errors import PlanError

PART = 200
"""Most stops solved in one piece (about 0.3 s from each first tour on 2 cores; a window is as large)."""

FIRST_SOLUTIONS = ("PATH_CHEAPEST_ARC", "GLOBAL_CHEAPEST_ARC")
"""OR-Tools' first tours of a part or a window, each improved by the local search; the shorter result is
kept (ties: the first). A tour in one piece keeps the first alone: the shorter TSP tour is not always the
shorter plan, since the hop repair adds its detours afterwards (on the paper's corner map the global
start's 6 % shorter tour gave a 171 m plan path against 159 m). Neither wins everywhere: on the paper's six maps the path-cheapest-arc start gave up to 9 % shorter
tours (loop_with_corridor 137.8 m against 151.7 m), the global one up to 6 % shorter (corner 132.9 m
against 141.0 m), and on the 690-stop tour in one piece the global one did
(1,839 m against 1,935 m with its 2-opt, or-opt and relocate alone)."""


def solve_open_tsp(cost_m: np.ndarray, start: int | None, time_limit_s: float = 0.0) -> list[int]:
    """Order of all nodes as an open path: from ``start`` (or from anywhere when None) to anywhere."""
    n = len(cost_m)
    if n <= PART:
        return solve_path(cost_m, start, None, time_limit_s, FIRST_SOLUTIONS[:1])
    parts = _parts(cost_m, start)
    between = np.array([[cost_m[np.ix_(a, b)].min() if i != j else 0.0 for j, b in enumerate(parts)]
                        for i, a in enumerate(parts)])
    first = None if start is None else next(k for k, p in enumerate(parts) if start in p)
    tour: list[int] = []
    entry = start
    order = solve_open_tsp(between, first, time_limit_s)
    for k, pk in enumerate(order):
        part = parts[pk]
        exit_ = None
        if k + 1 < len(order):  # leave towards the next part from its nearest stop (not the entry, if others)
            nxt = parts[order[k + 1]]
            sub = cost_m[np.ix_(part, nxt)].copy()
            if entry is not None and len(part) > 1:
                sub[list(part).index(entry)] = np.inf
            a, b = np.unravel_index(int(np.argmin(sub)), sub.shape)
            exit_, next_entry = int(part[a]), int(nxt[b])
        local = {v: i for i, v in enumerate(part)}
        path = solve_path(cost_m[np.ix_(part, part)], None if entry is None else local[entry],
                          None if exit_ is None else local[exit_], time_limit_s)
        tour += [int(part[i]) for i in path]
        if exit_ is not None:
            entry = next_entry
    return _mend(cost_m, tour, start is not None, time_limit_s)


def _parts(cost_m: np.ndarray, start: int | None) -> list[np.ndarray]:
    """Stops cut into parts of at most PART: farthest-point centres in the path costs (the first one the
    start, or stop 0), each stop with its nearest centre; a part still too large is cut again."""
    n = len(cost_m)
    k = -(-n // PART)
    centres = [0 if start is None else start]
    d = cost_m[centres[0]].copy()
    for _ in range(k - 1):
        centres.append(int(np.argmax(d)))
        d = np.minimum(d, cost_m[centres[-1]])
    label = np.argmin(cost_m[centres], axis=0)
    out = []
    for c in range(len(centres)):
        members = np.flatnonzero(label == c)
        if len(members) > PART:
            inner = _parts(cost_m[np.ix_(members, members)], None)
            out += [members[p] for p in inner]
        elif len(members):
            out.append(members)
    return out


def _mend(cost_m: np.ndarray, tour: list[int], fixed_start: bool, time_limit_s: float) -> list[int]:
    """Windows of PART consecutive stops, half a window apart, solved again with both ends fixed (the
    tour's own first and last stops stay free unless the start is given); a shorter one replaces it."""
    tour = list(tour)
    n = len(tour)
    step = PART // 2
    for s in range(0, max(n - PART, 0) + step, step):
        win = tour[s:s + PART]
        if len(win) < 3:
            break
        head = win[0] if (s > 0 or fixed_start) else None
        tail = win[-1] if s + len(win) < n else None
        sub = cost_m[np.ix_(win, win)]
        path = solve_path(sub, None if head is None else 0, None if tail is None else len(win) - 1, time_limit_s)
        new = [win[i] for i in path]
        if _length(cost_m, new) < _length(cost_m, win) - 1e-9:
            tour[s:s + PART] = new
    return tour


def _length(cost_m: np.ndarray, order: list[int]) -> float:
    return float(cost_m[order[:-1], order[1:]].sum()) if len(order) > 1 else 0.0


def solve_path(cost_m: np.ndarray, start: int | None, end: int | None, time_limit_s: float = 0.0,
               firsts: tuple[str, ...] = FIRST_SOLUTIONS) -> list[int]:
    """Every node once, from ``start`` to ``end`` (None: free): the shorter of OR-Tools' solves from the
    ``firsts``. Three nodes or fewer: every order is tried."""
    n = len(cost_m)
    if n <= 3:
        orders = [list(p) for p in itertools.permutations(range(n))
                  if (start is None or p[0] == start) and (end is None or p[-1] == end)]
        return min(orders, key=lambda o: _length(cost_m, o))
    tours = [_ortools_path(cost_m, start, end, first, time_limit_s) for first in firsts]
    return min(tours, key=lambda o: _length(cost_m, o))


def _ortools_path(cost_m: np.ndarray, start: int | None, end: int | None, first: str, time_limit_s: float) -> list[int]:
    """One OR-Tools solve from the ``first`` tour (a FirstSolutionStrategy name); a free end is a dummy node
    with zero cost to and from every node."""
    n = len(cost_m)
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    free_end = start is None or end is None
    m = n + 1 if free_end else n
    big = np.zeros((m, m), dtype=np.int64)
    big[:n, :n] = np.rint(cost_m * 1000).astype(np.int64)  # millimetres
    dummy = n if free_end else -1
    manager = pywrapcp.RoutingIndexManager(m, 1, [dummy if start is None else start], [dummy if end is None else end])
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(big.tolist()))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, first)
    if time_limit_s > 0:
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
    else:
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    sol = routing.SolveWithParameters(params)
    if sol is None:
        raise PlanError("the TSP solver found no tour")
    order, idx = [], routing.Start(0)
    while not routing.IsEnd(idx):
        order.append(manager.IndexToNode(idx))
        idx = sol.Value(routing.NextVar(idx))
    order.append(manager.IndexToNode(idx))
    return [i for i in order if i != dummy]
