"""Viewpoint selection: greedy visibility set cover on the contour of what is covered (paper Sec. IV-B).

1. Candidates are the drivable cells on a lattice; each gets its visible set S_i.
2. Start at the candidate that sees the most.
3. The next viewpoint is taken from the contour of the hop region H (the candidates within max hop and
   in line of sight of a chosen viewpoint): the candidates of H with a lattice neighbour outside H.
   Every such candidate keeps the hop rule with some chosen viewpoint, so the viewpoints form a
   connected visibility graph G_v. Candidates are scored with phi (Eq. 6), where |S_i| is read as the
   marginal gain |S_i minus covered| (the gain of the set-cover step), normalised by max_i |S_i|:
       phi(x) = gain(x) / max_i |S_i| - exp(-d_obs(x)),  d_obs in metres, as in the paper
4. Repeat until the coverage target is met or no candidate of H newly sees at least ``min_gain_m2``
   (when a candidate outside H still does, relays are added: the candidate of H nearest to it along
   the drivable space, until it is in H; the hop rule needs them, whatever they see).
5. Local search (plan/search.py): drop and relocate viewpoints (a thorough plan also swaps two for one)
   while the coverage target holds and G_v stays connected.
6. The search goes on from there (iterated local search, seeded; ``PlanConfig.effort`` sets how long): a
   move removes a branch of the hop graph's breadth-first tree, covers the hole again by steps 3-5
   with randomly scaled gains, and is kept when the cover is no larger.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace

import numba as nb
import numpy as np
from scipy import ndimage

from scanbot.gridmap import GridMap
from scanbot.plan.bound import Bound, hop_rows, lower_bound
from scanbot.plan.config import PlanConfig
from scanbot.plan.hop import HopRule
from scanbot.plan.region import EIGHT, Region
from scanbot.plan.search import improve
from scanbot.plan.visibility import VisibilityKernel, add_counts, transpose_sets

log = logging.getLogger(__name__)

SEARCH_NOISE = 0.3
"""The search covers again with each gain the greedy compares scaled by a random factor in
[1, 1.3): its steps stay among the nearly best ones (it may pick what a plain run ranks up to 30 % lower)."""

BRANCH_VIEWPOINTS = (3, 12)
"""A move of the search removes a branch of this many viewpoints (at least, at most) from a
breadth-first tree of the hop graph G_v; the rest stays connected, and the greedy covers the hole again
from its edge. (A budget, not a threshold on data: 3-10 was tried for 40 moves and 3-12 for 150 on the
paper's maps, and 3-12 kept; the two were not compared at equal budgets.)"""

ALTERNATIVE_SLACK = 1
ALTERNATIVES_MAX = 10
"""A thorough plan also orders and repairs the first ALTERNATIVES_MAX distinct covers (fewest viewpoints
first, then the one that sees more) of at most ALTERNATIVE_SLACK viewpoints more than the smallest, and
the plain run's: the hop repair may add fewer Steiner scans to one of them. Each costs a tour (0.1-0.2 s
on the paper's maps)."""

HOP_PAIR_BUDGET = 1.0e8
"""The hop rule's certificate compares every candidate with each candidate within the hop limit (plan/bound.py,
about 0.15-0.2 s per million pairs on 2 cores at 0.1 m); over this many pairs the set-cover bound stands alone
(the paper's maps: 2-3 x 10^7)."""

VISIBLE_SET_BUDGET = 80_000_000
"""Upper bound on the stored visible-set entries (about 5 bytes each, twice): the lattice is thinned
until the candidates fit, which keeps a 600,000-cell map well under 4 GB."""


@dataclass(frozen=True)
class CoverResult:
    cells: np.ndarray            # (V, 2) int (ix, iy) of the chosen viewpoints, in selection order
    seen_count: np.ndarray       # (H*W,) int, how many chosen viewpoints see each cell
    n_candidates: int
    lattice_stride: int
    stop_reason: str
    n_relays: int = 0
    seeable: np.ndarray | None = None  # (H, W) bool, the region targets some candidate sees
    bound: Bound = Bound(0, 0.0, "none")  # proven: no plan of fewer candidates sees as much (plan/bound.py)
    moves: int = 0                     # moves of the search (PlanConfig.effort)
    alternatives: list = field(default_factory=list)  # other covers to order and repair ((V, 2) cells)


def candidate_lattice(region: Region, grid: GridMap, config: PlanConfig, n_offsets: int):
    """Stance cells (drivable, clear of the input map's obstacles) on a lattice of stride s; s grows
    until the visible sets fit the budget."""
    s = max(1, int(round(config.candidate_spacing_m / grid.resolution_m)))
    n_drive = int(region.stance.sum())
    per = min(n_offsets, max(region.n_region_targets, 1))
    while n_drive / (s * s) * per > VISIBLE_SET_BUDGET:
        s += 1
    lat = np.zeros_like(region.stance)
    lat[::s, ::s] = region.stance[::s, ::s]
    if not lat.any():  # a region thinner than the lattice: take all its cells
        s, lat = 1, region.stance.copy()
    iy, ix = np.nonzero(lat)
    return s, ix.astype(np.int64), iy.astype(np.int64)


def greedy_cover(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> CoverResult:
    """Select viewpoints. ``progress(stage, done, total)`` follows the visible sets and the search."""
    problem = CoverProblem(grid, region, config, progress)
    thorough = config.effort == "thorough"
    size = lambda r: (len(r.chosen), -r.n_cov)  # noqa: E731  fewest viewpoints first, then the one that sees more
    near = lambda r, best: len(r.chosen) <= len(best.chosen) + ALTERNATIVE_SLACK  # noqa: E731
    # the tour decides between covers (methods/scanbot.py): the hop repair may add fewer Steiner scans to
    # one of at most ALTERNATIVE_SLACK viewpoints more than the best. A fast plan compares its plain run then
    fast = iterated_search(problem, config.fast_moves, swaps=False, progress=None if thorough else progress)
    best = min(fast, key=size)  # the plain run first among equals
    fast_tours = [best] + ([fast[0]] if near(fast[0], best) else [])
    runs = fast
    if thorough:  # its own search, with swaps of two viewpoints for one in every local search, from its plain run
        runs = iterated_search(problem, config.thorough_moves, swaps=True, progress=progress,
                               time_cap_s=config.thorough_time_s)
        order = sorted(runs, key=size)  # stable: the plain run first among equals
        best = order[0] if size(order[0]) <= size(best) else best
    to_cells = lambda r: np.stack([problem.cix[r.chosen], problem.ciy[r.chosen]], axis=1)  # noqa: E731
    seen = {tuple(sorted(best.chosen.tolist()))}

    def distinct(covers, limit: int | None = None) -> list[np.ndarray]:
        out = []
        for r in covers:
            key = tuple(sorted(r.chosen.tolist()))
            if key not in seen and (limit is None or len(out) < limit):
                seen.add(key)
                out.append(to_cells(r))
        return out

    if thorough:  # up to ALTERNATIVES_MAX near covers, its plain run, and what a fast plan compares
        alternatives = distinct([r for r in order if near(r, best)], ALTERNATIVES_MAX)
        alternatives += distinct([runs[0]] + fast_tours)
    else:
        alternatives = distinct(fast_tours)
    log.info("search: %d moves, best %d viewpoints, %d other covers to compare", len(runs) - 1, len(best.chosen),
             len(alternatives))
    h, w = grid.shape
    seeable = (np.diff(problem.seers.indptr) > 0).reshape(h, w)
    return CoverResult(cells=to_cells(best), seen_count=problem.seen_count(best.chosen), n_candidates=problem.n_c,
                       lattice_stride=problem.s, stop_reason=best.stop, n_relays=best.relays, seeable=seeable,
                       bound=problem.bound(min(problem.need, best.n_cov)), moves=len(runs) - 1,
                       alternatives=alternatives)


def iterated_search(problem: "CoverProblem", moves: int, swaps: bool, progress=None,
                    time_cap_s: float = math.inf) -> list["Selection"]:
    """The plain greedy cover and local search, then ``moves`` moves of the iterated local search (module
    docstring, step 6; no move begins after ``time_cap_s`` of search). Returns every cover made, the
    plain one first, without their counts."""
    plain = problem.select(swaps=swaps)
    runs = [plain.light()]  # the search's current cover alone keeps its counts
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    current = plain
    enough = min(problem.need, plain.n_cov)  # a re-cover may stop short (minimum gain): then it is no plan
    for k in range(1, moves + 1):
        seed = problem.without_branch(current.chosen, rng)
        run = (problem.select(np.random.default_rng(k), seed=seed, base=current, swaps=swaps)
               if seed is not None else None)
        if run is not None and run.n_cov >= enough:
            runs.append(run.light())
            if (len(run.chosen), -run.n_cov) <= (len(current.chosen), -current.n_cov):
                current = run  # no worse: move (sideways moves let the search cross plateaus)
        if progress is not None:
            progress("search", k, moves)
        if time.perf_counter() - t0 > time_cap_s:
            break
    return runs


@dataclass
class Selection:
    """One solution of a CoverProblem: the greedy cover after its local search."""
    chosen: np.ndarray     # candidate indices, in selection order
    n_cov: int             # target cells seen
    stop: str
    relays: int
    seen_count: np.ndarray | None = None  # (H*W,) int32 per cell, how many of ``chosen`` see it (a move's start)
    gain: np.ndarray | None = None        # (n_c,) per candidate, the target cells it sees that none of them does

    def light(self) -> "Selection":
        """The same without its counts (kept only for the search's current cover)."""
        return replace(self, seen_count=None, gain=None)


class CoverProblem:
    """The set cover of one map, prepared once (candidates, visible sets, who sees each cell, the hop
    kernel) and solved by ``select``: once, or in a thorough plan again and again, each time from the
    current cover without one branch of its hop graph."""

    def __init__(self, grid: GridMap, region: Region, config: PlanConfig, progress=None):
        self.grid, self.region, self.config = grid, region, config
        h, w = grid.shape
        res = grid.resolution_m
        sight = VisibilityKernel(grid.free, region.region_targets, config.scan_range_m / res)
        self.s, self.cix, self.ciy = s, cix, ciy = candidate_lattice(region, grid, config, len(sight.table.disk.dx))
        self.n_c = n_c = len(cix)
        log.info("visible sets for %d candidates (lattice stride %d)", n_c, s)
        done = [0]

        def tick(k: int) -> None:
            done[0] += k
            if progress is not None:
                progress("visible sets", done[0], n_c)

        self.S = sight.sets(cix, ciy, progress=tick)                      # (n_c, H*W)
        self.gain0 = np.diff(self.S.indptr).astype(np.int64)
        self.max_s = max(int(self.gain0.max()), 1)
        self.seers = transpose_sets(self.S)                              # (H*W, n_c): who sees a cell
        self.penalty = np.exp(-region.clearance_m[ciy, cix] / config.obstacle_length_m)  # the obstacle term of phi
        self.min_gain = max(1, int(math.ceil(config.min_gain_m2 / (res * res) - 1e-9)))
        self.need = math.ceil(config.coverage * region.n_region_targets - 1e-9)
        # the hop region H on the lattice: candidates within max hop and in sight of a chosen viewpoint
        cand_mask = np.zeros((h, w), dtype=bool)
        cand_mask[ciy, cix] = True
        self.rule = HopRule.of_grid(grid, config.max_hop_m)
        parts, _ = ndimage.label(region.stance, structure=np.ones((3, 3), dtype=bool))
        self.stance_part = parts[ciy, cix]  # per candidate: its 8-connected component of stance cells
        self.hop = self.rule.region_kernel(cand_mask)
        self._hop_of: dict[int, np.ndarray] = {}  # hop_candidates, per candidate once (a search asks again)
        self.cand_id = np.full(h * w, -1, dtype=np.int64)
        self.cand_id[ciy * w + cix] = np.arange(n_c)
        self.lat_shape = lat_shape = ((h + s - 1) // s, (w + s - 1) // s)
        self.lat_drive = np.zeros(lat_shape, dtype=bool)
        self.lat_drive[ciy // s, cix // s] = True
        self.lat_cand = np.full(lat_shape, -1, dtype=np.int64)  # lattice cell -> candidate
        self.lat_cand[ciy // s, cix // s] = np.arange(n_c)

    def hop_candidates(self, k: int) -> np.ndarray:
        """The candidates linked to candidate k (its share of the hop region H)."""
        hc = self._hop_of.get(k)
        if hc is None:
            hc = self.cand_id[self.hop.seen([self.cix[k]], [self.ciy[k]])]
            hc = self._hop_of[k] = hc[hc >= 0]
        return hc

    def bound(self, n_needed: int) -> Bound:
        """The certificate (plan/bound.py, ``PlanConfig.certificate``): no plan of fewer candidates sees
        ``n_needed`` target cells (with "hop": and keeps the hop rule)."""
        t0 = time.perf_counter()
        hop = None
        if self.config.certificate_resolved == "hop":
            res = self.grid.resolution_m
            pairs = self.n_c * math.pi * (self.config.max_hop_m / (res * self.s)) ** 2
            if pairs <= HOP_PAIR_BUDGET:
                hop = hop_rows(self.S, self.cix, self.ciy, self.grid.shape, self.config.scan_range_m / res,
                               self.config.max_hop_m / res, self.grid.free)
            else:
                log.info("lower bound: %.2g candidate pairs within the hop limit, over the hop rows' budget of "
                         "%.2g: the set-cover bound alone", pairs, HOP_PAIR_BUDGET)
        b = lower_bound(self.S, self.region.region_targets.ravel(), n_needed, self.seers, hop)
        b = replace(b, time_s=time.perf_counter() - t0)
        log.info("lower bound %d (%s), %.2f s", b.value, b.how, b.time_s)
        return b

    def without_branch(self, chosen: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """The viewpoints of ``chosen`` (candidate indices) without one branch of BRANCH_VIEWPOINTS of a
        breadth-first tree of their hop graph from a random root, in breadth-first order: each one links
        to an earlier one. None when no branch has a size in that range."""
        from scipy.sparse.csgraph import breadth_first_order

        cells = np.stack([self.cix[chosen], self.ciy[chosen]], axis=1)
        order, pred = breadth_first_order(self.rule.adjacency(cells), int(rng.integers(len(chosen))),
                                          directed=False)
        size = np.ones(len(chosen), dtype=np.int64)
        for v in order[::-1]:
            if pred[v] >= 0:
                size[pred[v]] += size[v]
        lo, hi = BRANCH_VIEWPOINTS
        fits = np.flatnonzero((size >= lo) & (size <= hi))
        if not len(fits):
            return None
        cut = np.zeros(len(chosen), dtype=bool)
        cut[int(rng.choice(fits))] = True
        for v in order:  # breadth-first: a parent is decided before its children
            if pred[v] >= 0 and cut[pred[v]]:
                cut[v] = True
        return chosen[[v for v in order if not cut[v]]]

    def select(self, rng: np.random.Generator | None = None, seed: np.ndarray | None = None,
               base: Selection | None = None, swaps: bool = False) -> Selection:
        """The greedy cover and its local search. With ``rng``, every step compares gains scaled by
        random factors in [1, 1 + SEARCH_NOISE), so the run takes other, nearly as good steps. With
        ``seed`` (candidate indices, each linked to an earlier one), the cover starts from those
        viewpoints and covers the rest from the edge of their hop region. ``base``: a Selection with
        its counts that holds every viewpoint of ``seed``; the seed's counts are then those of ``base``
        less the viewpoints it lacks (the same numbers as adding the seed's viewpoints one by one, at the
        cost of the cells those few saw). ``swaps``: the local search also swaps two viewpoints for one."""
        config, region, S, seers = self.config, self.region, self.S, self.seers
        cix, ciy, s, n_c, lat_shape = self.cix, self.ciy, self.s, self.n_c, self.lat_shape
        lat_drive, lat_cand = self.lat_drive, self.lat_cand
        max_s, penalty, min_gain, need = self.max_s, self.penalty, self.min_gain, self.need

        def noisy(g: np.ndarray) -> np.ndarray:
            return g if rng is None else g * (1.0 + SEARCH_NOISE * rng.random(len(g)))

        in_hop = np.zeros(lat_shape, dtype=bool)
        contour = np.zeros(lat_shape, dtype=bool)  # cells of H with a lattice neighbour outside H
        in_h = np.zeros(n_c, dtype=bool)       # per candidate: in H
        on_contour = np.zeros(n_c, dtype=bool)  # per candidate: on the contour of H
        chosen: list[int] = []
        if base is not None and seed is not None and len(seed):
            gain, seen_count = base.gain.copy(), base.seen_count.copy()
            gone = np.setdiff1d(base.chosen, seed)
            lost = [S.indices[S.indptr[v]:S.indptr[v + 1]] for v in gone]
            for cells in lost:
                seen_count[cells] -= 1
            if lost:
                lost = np.unique(np.concatenate(lost))
                add_counts(gain, seers.indptr, seers.indices, lost[seen_count[lost] == 0], 1)
            covered = seen_count > 0
            n_cov = int(covered.sum())
            chosen = [int(v) for v in seed]
            in_h = np.bincount(np.concatenate([self.hop_candidates(v) for v in chosen]), minlength=n_c) > 0
            in_hop[ciy[in_h] // s, cix[in_h] // s] = True
            contour = in_hop & ~ndimage.binary_erosion(in_hop, structure=EIGHT, border_value=0) & lat_drive
            on_contour = contour[ciy // s, cix // s]
            todo = []
        else:
            gain = self.gain0.copy()
            covered = np.zeros(S.shape[1], dtype=bool)
            seen_count = np.zeros(S.shape[1], dtype=np.int32)
            n_cov = 0
            todo = [int(v) for v in seed] if seed is not None and len(seed) else [int(np.argmax(noisy(gain)))]
        stop = "coverage target met"
        relays = 0
        given_up = np.zeros(n_c, dtype=bool)  # goals that relays cannot bring into H
        goal, goal_dist, last_d = -1, None, np.inf
        k = todo.pop(0) if todo else -1
        while True:
            if k >= 0:
                chosen.append(k)
                cells = S.indices[S.indptr[k]:S.indptr[k + 1]]
                seen_count[cells] += 1
                new = cells[~covered[cells]]
                covered[new] = True
                n_cov += len(new)
                if len(new):
                    add_counts(gain, seers.indptr, seers.indices, new, -1)
                hc = self.hop_candidates(k)
                ly, lx = ciy[hc] // s, cix[hc] // s
                in_hop[ly, lx] = True
                in_h[hc] = True
                if len(hc):  # the contour changes only around the new hop cells: redo it in their window
                    y0, y1 = max(int(ly.min()) - 1, 0), min(int(ly.max()) + 2, lat_shape[0])
                    x0, x1 = max(int(lx.min()) - 1, 0), min(int(lx.max()) + 2, lat_shape[1])
                    py0, px0 = max(y0 - 1, 0), max(x0 - 1, 0)
                    slab = in_hop[py0:min(y1 + 1, lat_shape[0]), px0:min(x1 + 1, lat_shape[1])]
                    inner = ndimage.binary_erosion(slab, structure=EIGHT, border_value=0)
                    inner = inner[y0 - py0:y1 - py0, x0 - px0:x1 - px0]
                    contour[y0:y1, x0:x1] = in_hop[y0:y1, x0:x1] & ~inner & lat_drive[y0:y1, x0:x1]
                    ids = lat_cand[y0:y1, x0:x1]
                    on_contour[ids[ids >= 0]] = contour[y0:y1, x0:x1][ids >= 0]
                if todo:
                    k = todo.pop(0)
                    continue
            if n_cov >= need:
                break
            worth = gain >= min_gain
            ok = on_contour & worth
            if not ok.any():  # nothing worth a scan on the contour: anywhere in H
                ok = in_h & worth
            if ok.any():
                k = int(np.argmax(np.where(ok, noisy(gain) / max_s - penalty, -np.inf)))
                goal = -1
                continue
            # a relay: the candidate of H nearest (driving) to the best candidate outside H worth a scan, at
            # least half a hop nearer than the last relay (else the goal is left: no creeping round a corner
            # that stance cells do not pass)
            k = -1
            progress = 0.5 * config.max_hop_m / self.grid.resolution_m
            while k < 0:
                far = worth & ~given_up
                if not far.any():
                    break
                if goal < 0 or given_up[goal]:
                    goal = int(np.argmax(np.where(far, gain / max_s - penalty, -np.inf)))
                    goal_dist, last_d = drive_distance(region.drivable, int(cix[goal]), int(ciy[goal])), np.inf
                d = np.where(in_h, goal_dist[ciy, cix], np.inf)
                d[chosen] = np.inf
                best = int(np.argmin(d))
                if np.isfinite(d[best]) and d[best] < last_d - progress:
                    k, last_d = best, d[best]
                else:  # no progress towards this goal: leave it, and the rest of its stance component
                    given_up[goal] = True  # that H has not reached (the same gap keeps them out)
                    given_up |= (self.stance_part == self.stance_part[goal]) & ~in_h
                    goal = -1
            if k < 0:
                stop = (f"no drivable position newly sees {config.min_gain_m2:g} m2 or more"
                        if config.min_gain_m2 > 0 else "no drivable position sees anything new")
                break
            relays += 1
        if rng is None:
            log.info("greedy cover: %d viewpoints (%d relays), coverage %.4f (%s)", len(chosen), relays,
                     n_cov / max(region.n_region_targets, 1), stop)
        chosen_arr = np.array(chosen, dtype=np.int64)
        if config.prune:
            # a seeded cover was searched before but around the hole: look there
            fresh = chosen_arr[len(seed):] if seed is not None and len(seed) else None
            chosen_arr = improve(self.rule, S, seers, chosen_arr, cix, ciy, region.clearance_m, seen_count,
                                 gain, n_cov - need, config.scan_range_m / self.grid.resolution_m,
                                 changed_near=fresh, swaps=swaps, quiet=rng is not None)
        n_cov = int((seen_count > 0).sum())  # the columns of S are target cells only
        return Selection(chosen_arr, n_cov, stop, relays, seen_count, gain)

    def seen_count(self, chosen: np.ndarray) -> np.ndarray:
        """(H*W,) int32: how many of the candidates ``chosen`` see each cell."""
        rows = [self.S.indices[self.S.indptr[k]:self.S.indptr[k + 1]] for k in chosen]
        cells = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        return np.bincount(cells, minlength=self.S.shape[1]).astype(np.int32)


def drive_distance(drivable: np.ndarray, ix: int, iy: int) -> np.ndarray:
    """(H, W) float, 4-connected steps from cell (ix, iy) through drivable cells (inf where not reached)."""
    return _bfs(drivable, ix, iy)


@nb.njit(cache=True)
def _bfs(drivable, ix, iy):
    h, w = drivable.shape
    dist = np.full((h, w), np.inf)
    qx = np.empty(h * w, dtype=np.int64)
    qy = np.empty(h * w, dtype=np.int64)
    dist[iy, ix] = 0.0
    qx[0], qy[0] = ix, iy
    head, tail = 0, 1
    while head < tail:
        x, y = qx[head], qy[head]
        head += 1
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nx, ny = x + dx, y + dy
            if 0 <= nx < w and 0 <= ny < h and drivable[ny, nx] and dist[ny, nx] == np.inf:
                dist[ny, nx] = dist[y, x] + 1.0
                qx[tail], qy[tail] = nx, ny
                tail += 1
    return dist
