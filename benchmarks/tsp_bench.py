"""Benchmark of the scan order's open TSP on the tours of large floors: time and tour length by solver.

    .venv/bin/python benchmarks/tsp_bench.py [--sizes 70x50,100x80] [--solvers ortools,...]

The problems are the planner's own: a generated office floor at 0.05 m (`synthetic.office_floor`, seed 0),
its default cover (`plan.cover.greedy_cover`) and the path costs the planner gives the TSP
(`plan.tour.path_costs`). Solvers:

- `ortools`: what the planner runs (`plan.tsp.solve_open_tsp`: OR-Tools routing, global-cheapest-arc start,
  the TSP's own local search operators to a local optimum; over 200 stops in parts, seams mended).
- `ortools-all`: the same with every OR-Tools operator and the path-cheapest-arc start (the planner before).
- `elkai` (LKH-3; non-commercial licence, so not a dependency: measured only where installed, one run),
  `fast_tsp` (MIT; run until its convergence rule, one thread, so the tour is the machine's
  independent), `pyvrp` (MIT; 1,000 iterations of its genetic search): measured where installed
  (`pip install elkai fast-tsp pyvrp`), skipped otherwise.

Every solver gets the same costs (millimetres; centimetres for fast_tsp, which takes 16-bit integers) with
a dummy end node for the open path, and every tour is measured on the same metre costs.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import sys
import time

import numpy as np


def problem(width: float, height: float) -> np.ndarray:
    """(n, n) metres: the TSP costs of the default plan's cover on an office floor at 0.05 m."""
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.cover import greedy_cover
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.planner import working_map
    from scanbot.plan.region import find_region
    from scanbot.plan.tour import path_costs
    from scanbot.synthetic import office_floor

    cfg = PlanConfig()
    grid, _ = working_map(office_floor(width, height, 0.05, seed=0), cfg)
    region = find_region(grid, cfg.robot_radius_m, None, quiet=True)
    cover = greedy_cover(grid, region, cfg)
    return path_costs(PathFinder(region.drivable), cover.cells, grid.resolution_m, cfg.max_hop_m, {})


def length(cost: np.ndarray, order) -> float:
    return float(sum(cost[a, b] for a, b in zip(order[:-1], order[1:])))


def with_dummy(cost: np.ndarray, scale: float, dummy_cost: int = 0) -> np.ndarray:
    n = len(cost)
    big = np.full((n + 1, n + 1), dummy_cost, dtype=np.int64)
    big[:n, :n] = np.rint(cost * scale)
    big[n, n] = 0
    return big


def open_path(tour: list[int], dummy: int) -> list[int]:
    k = tour.index(dummy)
    return tour[k + 1:] + tour[:k]


def solve_ortools_all(cost: np.ndarray) -> list[int]:
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    n = len(cost)
    big = with_dummy(cost, 1000)
    manager = pywrapcp.RoutingIndexManager(n + 1, 1, n)
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(big.tolist()))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    sol = routing.SolveWithParameters(params)
    order, idx = [], routing.Start(0)
    while not routing.IsEnd(idx):
        order.append(manager.IndexToNode(idx))
        idx = sol.Value(routing.NextVar(idx))
    return [i for i in order if i != n]


def solve_elkai(cost: np.ndarray) -> list[int]:
    import elkai
    tour = elkai.DistanceMatrix(with_dummy(cost, 1000).tolist()).solve_tsp(runs=1)[:-1]
    return open_path(tour, len(cost))


def solve_fast_tsp(cost: np.ndarray) -> list[int]:
    import fast_tsp
    cm = np.rint(cost * 100)
    # the dummy end: one equal cost to every stop (fast_tsp wants a metric matrix, so not zero)
    tour = fast_tsp.find_tour(with_dummy(cost, 100, int(cm.max() // 2 + 1)).tolist(), duration_seconds=float("inf"),
                              max_threads=1, stop_when_converged=True)
    return open_path(list(tour), len(cost))


def solve_pyvrp(cost: np.ndarray) -> list[int]:
    import pyvrp
    from pyvrp.stop import MaxIterations
    n = len(cost)
    m = np.zeros((n + 1, n + 1), dtype=np.int64)
    m[1:, 1:] = np.rint(cost * 1000)
    data = pyvrp.ProblemData(locations=[pyvrp.Location(x=0, y=0) for _ in range(n + 1)],
                             clients=[pyvrp.Client(location=i) for i in range(1, n + 1)],
                             depots=[pyvrp.Depot(location=0)], vehicle_types=[pyvrp.VehicleType()],
                             distance_matrices=[m], duration_matrices=[np.zeros_like(m)])
    res = pyvrp.solve(data, stop=MaxIterations(1000), seed=0, display=False)
    return [a.idx for a in res.best.routes()[0].schedule() if a.is_client()]  # a client's idx: its place in clients


def solve_ours(cost: np.ndarray) -> list[int]:
    from scanbot.plan.tsp import solve_open_tsp
    return solve_open_tsp(cost, None)


SLOW = {"fast_tsp": 1000, "pyvrp": 1000}
"""Solvers run only up to this many stops unless --all (fast_tsp's convergence rule took 67 s on 689 stops)."""

SOLVERS = {
    "ortools": (None, solve_ours),
    "ortools-all": (None, solve_ortools_all),
    "elkai": ("elkai", solve_elkai),
    "fast_tsp": ("fast_tsp", solve_fast_tsp),
    "pyvrp": ("pyvrp", solve_pyvrp),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="70x50,100x80", help="floors W x H in metres (default 70x50,100x80)")
    ap.add_argument("--solvers", default=",".join(SOLVERS), help=f"default {','.join(SOLVERS)}")
    ap.add_argument("--all", action="store_true", help="run the slow solvers on every size too (SLOW)")
    args = ap.parse_args()
    print(f"# open TSP of the scan order, on {platform.node()}: 2 cores, Python {platform.python_version()}")
    print()
    print("| floor | stops | solver | s | tour m | vs ortools |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes.split(","):
        w, h = (float(v) for v in size.lower().split("x"))
        cost = problem(w, h)
        base = None
        for name in args.solvers.split(","):
            module, solve = SOLVERS[name]
            if module is not None and importlib.util.find_spec(module) is None:
                print(f"| {size} m | {len(cost)} | {name} | not installed | | |")
                continue
            if not args.all and len(cost) > SLOW.get(name, len(cost)):
                print(f"| {size} m | {len(cost)} | {name} | skipped (over {SLOW[name]} stops; --all) | | |")
                continue
            t0 = time.perf_counter()
            order = solve(cost)
            dt = time.perf_counter() - t0
            assert sorted(order) == list(range(len(cost))), f"{name} did not visit every stop once"
            tour = length(cost, order)
            base = tour if name == "ortools" else base
            rel = f"{100 * (tour / base - 1):+.1f} %" if base else "–"
            print(f"| {size} m | {len(cost)} | {name} | {dt:.1f} | {tour:.1f} | {rel} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
