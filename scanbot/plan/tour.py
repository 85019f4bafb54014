"""Scan order (paper Sec. IV-C): an open TSP over path costs, then hop-rule repair by detours.

Shaped like networkx's TSP: shortest-path costs between stops, the order solved on that complete
graph (OR-Tools), each leg expanded back into its A* path later.

* Path costs: exact A* lengths between each viewpoint and its near neighbours (the k nearest and
  every one within 2 x max hop) that the robot reaches without a detour of more than DETOUR times the
  straight line; other pairs (two sides of a wall) get the shortest chain of such legs. Since chained
  legs are real drivable paths, every cost is an upper bound on the true A* cost, and it is exact for
  the short pairs a good tour uses.
* The order: ``plan/tsp.py`` (OR-Tools; large tours in parts).
* Repair: walk the TSP order; a viewpoint with no earlier scan within max hop and in line of sight
  gets a detour from the last scan: tau_v, the shortest path in the visibility graph G_v, or tau_r,
  the shortest path in the roadmap G_r (G_v plus Delaunay edges that stay in drivable space, up to
  ``roadmap_max_edge_m``, cut into hops by Steiner viewpoints). The cheaper by
  psi = (1 - eta) * length_m + eta * n_new_steiner (Eq. 7) wins; every node on it that is not yet
  scanned is scanned on the way, so each keeps the hop rule with the node before it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay, QhullError, cKDTree

from scanbot.errors import PlanError
from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.hop import HopRule, within
from scanbot.plan.paths import PathFinder, polyline_length_cells
from scanbot.plan.region import Region
from scanbot.plan.visibility import segments_clear

log = logging.getLogger(__name__)

K_NEAREST = 8
DETOUR = 3.0
"""A near pair whose drive is longer than this many times the straight line between them (plus a
metre) goes round a wall: its A* search is cut short there, and the chain of near legs round the same
wall gives its cost. Those searches flood whole rooms, and took nine tenths of path_costs on a 3,000 m2
floor at 5 cm."""


def path_costs(finder: PathFinder, cells: np.ndarray, res: float, max_hop_m: float,
               legs: dict) -> np.ndarray:
    """(N, N) metres between the cells: exact A* for near pairs, chained legs for the rest.

    ``legs`` caches {(i, j): polyline cells} for the pairs searched (i < j)."""
    n = len(cells)
    if n == 1:
        return np.zeros((1, 1))
    tree = cKDTree(cells)
    pairs = set()
    k = min(K_NEAREST + 1, n)
    _, nn = tree.query(cells, k=k)
    for i in range(n):
        for j in np.atleast_1d(nn[i])[1:]:
            pairs.add((min(i, int(j)), max(i, int(j))))
    for i, j in tree.query_pairs(2 * max_hop_m / res):
        pairs.add((min(i, j), max(i, j)))
    slack = 1.0 / res
    for i, j in sorted(pairs):
        if (i, j) not in legs:
            bound = DETOUR * math.hypot(*(cells[i] - cells[j])) + slack
            legs[(i, j)] = finder.path(tuple(cells[i]), tuple(cells[j]), max_cells=bound)
    g = _leg_graph(legs, n, res)
    cost = dijkstra(g, directed=False)
    if not np.isfinite(cost).all():
        # k-nearest links can miss a far but connected part: link each part to its nearest other part
        _link_components(finder, cells, res, legs, g)
        cost = dijkstra(_leg_graph(legs, n, res), directed=False)
        if not np.isfinite(cost).all():
            raise PlanError("some viewpoints cannot be reached from the others in the drivable space")
    return cost


def _leg_graph(legs: dict, n: int, res: float) -> sparse.csr_matrix:
    """The found legs as an (n, n) graph of their lengths in metres."""
    rows, cols, vals = [], [], []
    for (i, j), p in legs.items():
        if p is not None:
            rows.append(i)
            cols.append(j)
            vals.append(max(polyline_length_cells(p) * res, 1e-6))
    return sparse.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()


def _link_components(finder, cells, res, legs, g) -> None:
    from scipy.sparse.csgraph import connected_components
    n_comp, lab = connected_components(g, directed=False)
    for c in range(1, n_comp):
        a = np.flatnonzero(lab == 0)
        b = np.flatnonzero(lab == c)
        d = np.hypot(*(cells[a][:, None, :] - cells[b][None, :, :]).transpose(2, 0, 1))
        for flat in np.argsort(d, axis=None)[:16]:
            i, j = a[flat // len(b)], b[flat % len(b)]
            key = (min(i, j), max(i, j))
            p = finder.path(tuple(cells[key[0]]), tuple(cells[key[1]]))
            legs[key] = p
            if p is not None:
                break


@dataclass
class Roadmap:
    """G_r expanded: nodes 0..V-1 are viewpoints, V.. are Steiner candidates on cut Delaunay edges.

    ``gv`` and ``gr`` are (N, N) sparse length graphs (metres); gv has viewpoint-viewpoint edges only.
    """

    cells: np.ndarray  # (N, 2) int
    n_viewpoints: int
    gv: sparse.csr_matrix
    gr: sparse.csr_matrix


def _steiner_chain(grid: GridMap, stance: np.ndarray, config: PlanConfig, rule: HopRule, a, b):
    """Cells strictly between a and b, evenly spaced and snapped, so that every hop is <= max hop and
    in sight. None if no such chain of <= 16 nodes stands on stance cells (region.Region.stance)."""
    res = grid.resolution_m
    length = math.hypot(b[0] - a[0], b[1] - a[1]) * res
    m = max(math.ceil(length / config.max_hop_m - 1e-9) - 1, 0)
    for extra in range(3):
        k = m + extra
        if k > 16:
            return None
        t = np.arange(1, k + 1) / (k + 1)
        mid = np.rint(np.asarray(a)[None, :] + t[:, None] * (np.asarray(b) - np.asarray(a))[None, :]).astype(np.int64)
        chain = np.vstack([np.asarray(a)[None], mid, np.asarray(b)[None]]).astype(np.int64)
        if stance[mid[:, 1], mid[:, 0]].all() and rule.linked(chain[:-1], chain[1:]).all():
            return mid
    return None


def build_roadmap(grid: GridMap, region: Region, config: PlanConfig, cells: np.ndarray) -> Roadmap:
    """G_r over the viewpoint ``cells``: G_v, plus the Delaunay edges that stay on the region's drivable
    cells, each cut by Steiner scans on its stance cells."""
    drivable = region.drivable
    v = len(cells)
    rule = HopRule.of_grid(grid, config.max_hop_m)
    gv = rule.adjacency(cells).tocoo()
    rows, cols, vals = list(gv.row), list(gv.col), list(gv.data)
    node_cells = [tuple(c) for c in cells]
    res = grid.resolution_m
    edges = set()
    if v >= 3:
        try:
            tri = Delaunay(cells.astype(float))
            for simplex in tri.simplices:
                for p in range(3):
                    i, j = int(simplex[p]), int(simplex[(p + 1) % 3])
                    edges.add((min(i, j), max(i, j)))
        except QhullError:
            pass  # all viewpoints on one line: G_r = G_v
    edges = sorted(edges)
    if edges:
        e = np.array(edges)
        d = np.hypot(*(cells[e[:, 0]] - cells[e[:, 1]]).T) * res
        keep = ~within(d, config.max_hop_m) & (d <= config.roadmap_max_edge_m + 1e-9)
        e = e[keep]
        if len(e):
            ok = segments_clear(drivable, cells[e[:, 0], 0], cells[e[:, 0], 1], cells[e[:, 1], 0], cells[e[:, 1], 1])
            e = e[ok]
        for i, j in e:
            mid = _steiner_chain(grid, region.stance, config, rule, cells[i], cells[j])
            if mid is None:
                continue
            ids = [int(i)]
            for c in mid:
                node_cells.append((int(c[0]), int(c[1])))
                ids.append(len(node_cells) - 1)
            ids.append(int(j))
            for p, q in zip(ids[:-1], ids[1:]):
                dd = math.hypot(node_cells[p][0] - node_cells[q][0], node_cells[p][1] - node_cells[q][1]) * res
                rows += [p, q]
                cols += [q, p]
                vals += [dd, dd]
    n = len(node_cells)
    gr = sparse.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsr()
    gv_full = sparse.coo_matrix((gv.data, (gv.row, gv.col)), shape=(n, n)).tocsr()
    return Roadmap(np.array(node_cells, dtype=np.int64), v, gv_full, gr)


def _shortest(graph: sparse.csr_matrix, src: int, dst: int) -> list[int] | None:
    dist, pred = dijkstra(graph, directed=False, indices=src, return_predecessors=True)
    if not np.isfinite(dist[dst]):
        return None
    path = [dst]
    while path[-1] != src:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def repair_order(grid: GridMap, config: PlanConfig, roadmap: Roadmap, order: list[int]) -> tuple[list[int], dict]:
    """Hop-rule repair of a TSP order over viewpoints. Returns the scan sequence as roadmap node ids
    (viewpoints < n_viewpoints <= Steiner nodes) and counts of what was done."""
    res = grid.resolution_m
    eta = config.eta_resolved
    cells = roadmap.cells
    scanned: list[int] = []
    done = np.zeros(len(cells), dtype=bool)
    stats = {"detours_v": 0, "detours_r": 0, "unrepaired": 0}

    rule = HopRule.of_grid(grid, config.max_hop_m)

    def hop_ok(node: int) -> bool:
        return not scanned or rule.linked_to_any(cells[node], cells[scanned])

    def psi(path: list[int]) -> float:
        length = float(np.hypot(*np.diff(cells[path], axis=0).T).sum()) * res
        n_new = sum(1 for p in path if p >= roadmap.n_viewpoints and not done[p])
        return (1 - eta) * length + eta * n_new

    for node in order:
        if done[node]:
            continue
        if hop_ok(node):
            scanned.append(node)
            done[node] = True
            continue
        src = scanned[-1]
        tau_v = _shortest(roadmap.gv, src, node)
        tau_r = _shortest(roadmap.gr, src, node)
        options = [(psi(t), name, t) for name, t in (("v", tau_v), ("r", tau_r)) if t is not None]
        if not options:
            log.warning("no detour keeps the hop rule for the viewpoint at cell %s", tuple(cells[node]))
            stats["unrepaired"] += 1
            scanned.append(node)
            done[node] = True
            continue
        _, name, path = min(options, key=lambda o: (o[0], o[1] != "v"))  # ties go to G_v
        stats["detours_" + name] += 1
        for p in path[1:]:
            if not done[p]:
                scanned.append(p)
                done[p] = True
    return scanned, stats
