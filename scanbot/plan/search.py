"""Local search on a greedy cover (plan/cover.py, step 5): moves that keep the coverage target and the hop
graph G_v connected, repeated until none applies.

* drop: a viewpoint whose unique cells fit in the coverage slack goes (least useful first);
* relocate: a viewpoint moves to the candidate that sees the most of what would then be uncovered, when
  that sees more than the viewpoint did; the slack grows, so that a later drop fits;
* swap two for one: two viewpoints within twice the scan range of each other give way to one candidate
  that sees enough of what only they saw (the 2-for-1 exchange of set-cover local search, e.g.
  Jacobs & Brusco 1995; Yagiura et al. 2006), so the cover shrinks by one.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy import sparse

from scanbot.plan.hop import HopRule
from scanbot.plan.visibility import add_counts

log = logging.getLogger(__name__)

RELOCATE_TRIES = 8
"""Local search: a viewpoint is offered the candidates that would see the most in its place, best first,
until one keeps the hop graph connected (4 gave 59 viewpoints on the paper's corner map, 8 gives 58;
the other five maps are the same). A swap of two for one is offered as many."""

@dataclass(frozen=True)
class Parts:
    """The parts of the hop graph that some viewpoints leave: ``n`` of them, and ``of(node)``, the part of a
    viewpoint left (None: it lies in no part that holds a neighbour of those that went)."""
    n: int
    of: Callable[[int], int | None]


ONE_PART = Parts(1, lambda b: 0)
"""``parts_without`` when the viewpoints left are one part (every one of them in it)."""

PASSES = 20
"""At most this many passes of the moves (each pass shrinks the cover or grows its slack)."""


@nb.njit(cache=True)
def _replacements(seers_ptr, seers_idx, lost, gain, tie, is_alive, least, scratch):
    """The candidates not in the cover that would see more than ``least`` (+ 1e-3) target cells anew once
    the cells ``lost`` are unseen too, in ascending order, and what each would see (+ its tie-break).
    ``scratch``: (n_c,) zeros, left zero."""
    for j in lost:
        for p in range(seers_ptr[j], seers_ptr[j + 1]):
            scratch[seers_idx[p]] += 1
    n_c = gain.shape[0]
    cand, value = np.empty(n_c, dtype=np.int64), np.empty(n_c)
    n = 0
    for c in range(n_c):
        v = (gain[c] + scratch[c]) + tie[c]
        scratch[c] = 0
        if v > least + 1e-3 and not is_alive[c]:
            cand[n], value[n] = c, v
            n += 1
    return cand[:n], value[:n]


@nb.njit(cache=True)
def _n_only(S_ptr, S_idx, ks, seen_count):
    """(len(ks),) per candidate of ``ks``: how many of the cells it sees no other viewpoint sees."""
    out = np.zeros(ks.shape[0], dtype=np.int64)
    for i in range(ks.shape[0]):
        for p in range(S_ptr[ks[i]], S_ptr[ks[i] + 1]):
            if seen_count[S_idx[p]] == 1:
                out[i] += 1
    return out


class DepthFirst:
    """A depth-first forest of the graph {node: neighbours} (Hopcroft & Tarjan 1973, without recursion): its
    cut vertices (the nodes whose removal leaves their neighbours in more than one part) and, for one node,
    the parts its removal leaves, from the subtrees of its children."""

    def __init__(self, nbrs: dict[int, set[int]]):
        disc: dict[int, int] = {}
        low: dict[int, int] = {}
        self.last: dict[int, int] = {}  # the last discovery index within a node's subtree
        self.parent: dict[int, int | None] = {}
        self.children: dict[int, list[int]] = {}
        self.comp: dict[int, int] = {}  # the root of each node's tree
        self.cuts: set[int] = set()
        for root in nbrs:
            if root in disc:
                continue
            disc[root] = low[root] = len(disc)
            self.parent[root], self.comp[root], root_children = None, root, 0
            stack = [(root, iter(nbrs[root]))]
            while stack:
                v, rest = stack[-1]
                for w in rest:
                    if w not in disc:
                        disc[w] = low[w] = len(disc)
                        self.parent[w], self.comp[w] = v, root
                        self.children.setdefault(v, []).append(w)
                        stack.append((w, iter(nbrs[w])))
                        break
                    if w != self.parent[v]:
                        low[v] = min(low[v], disc[w])
                else:  # every neighbour of v done
                    stack.pop()
                    self.last[v] = len(disc) - 1
                    u = self.parent[v]
                    if u is not None:
                        low[u] = min(low[u], low[v])
                        if self.parent[u] is None:
                            root_children += 1
                        elif low[v] >= disc[u]:
                            self.cuts.add(u)
            if root_children > 1:
                self.cuts.add(root)
        self.disc, self.low = disc, low

    def parts_without(self, k: int) -> Parts:
        """The parts of k's tree without k: one per child subtree that no back edge joins to k's ancestors
        (every child's, when k is a root), and the rest (k's ancestors and the other children's subtrees)."""
        if k not in self.cuts:
            return ONE_PART
        root = self.parent[k] is None
        sep = [w for w in self.children[k] if root or self.low[w] >= self.disc[k]]
        spans = [(self.disc[w], self.last[w]) for w in sep]
        disc, comp, tree = self.disc, self.comp, self.comp[k]

        def of(b: int) -> int | None:
            if comp.get(b) != tree:
                return None
            d = disc[b]
            for i, (lo, hi) in enumerate(spans):
                if lo <= d <= hi:
                    return i + 1
            return 0

        return Parts(len(sep) + (not root), of)


def improve(rule: HopRule, S: sparse.csr_matrix, seers: sparse.csr_matrix,
            chosen: np.ndarray, cix, ciy, clearance: np.ndarray, seen_count: np.ndarray,
            gain: np.ndarray, slack: int, range_cells: float, changed_near=None, swaps: bool = True,
            quiet: bool = False) -> np.ndarray:
    """The local search (module docstring) on the cover ``chosen`` (candidate indices, in selection
    order) with ``slack`` target cells more than the coverage target needs; ``range_cells`` is the scan
    range in cells. ``seen_count`` (per cell) and ``gain`` (per candidate, unseen cells it sees) are
    updated in place. Returns the viewpoints kept, in their order, with the moved-to ones last.

    ``swaps``: try the swap of two for one (a thorough plan's search; 0.1-0.4 s more per paper map).
    Relocations and swaps are looked for around what changed (don't-look bits, Bentley 1992): at first
    around ``changed_near`` (candidate indices; None: everywhere), then within twice the scan range of
    each move's viewpoints, where seen counts, gains and unique cells changed. Drops are looked for
    everywhere (they depend on the slack, which every move changes)."""
    alive = [int(k) for k in chosen]
    tie = 1e-6 * clearance[ciy, cix]
    n_start = len(alive)
    pos = np.stack([cix, ciy], axis=1).astype(float)
    reach = 2 * range_cells

    def near(ks) -> set[int]:
        """The viewpoints within ``reach`` of one of the candidates ``ks``."""
        a = np.asarray(alive, dtype=np.int64)
        ks = np.asarray(list(ks), dtype=np.int64)
        if not len(a) or not len(ks):
            return set()
        d2 = ((pos[a][:, None, :] - pos[ks][None, :, :]) ** 2).sum(axis=2).min(axis=1)
        return {int(b) for b in a[d2 <= reach ** 2]}

    is_alive = np.zeros(len(cix), dtype=bool)
    is_alive[alive] = True
    scratch = np.zeros(len(cix), dtype=np.int64)
    look = set(alive) if changed_near is None else near(changed_near)  # to try relocating
    look2 = set(look)  # to try swapping with a neighbour

    def cells_of(k: int) -> np.ndarray:
        return S.indices[S.indptr[k]:S.indptr[k + 1]]

    def linked(a: int, others) -> list[int]:
        """The candidates of ``others`` that keep the hop rule with candidate ``a``."""
        o = np.asarray(others, dtype=np.int64)
        return [int(b) for b in o[rule.linked_to((cix[a], ciy[a]), cix[o], ciy[o])]]

    nbrs: dict[int, set[int]] = {a: set() for a in alive}  # G_v
    nodes = np.asarray(alive, dtype=np.int64)
    pi, pj, _ = rule.pairs(np.stack([cix[nodes], ciy[nodes]], axis=1))
    for p, q in zip(nodes[pi].tolist(), nodes[pj].tolist()):
        nbrs[p].add(q)
        nbrs[q].add(p)
    parts: dict[tuple, Parts] = {}  # parts_without, until the next commit
    tree: list[DepthFirst] = []  # the hop graph's depth-first forest, until the next commit

    def parts_without(gone: tuple) -> Parts:
        """The parts of the hop graph without the viewpoints ``gone`` that hold a neighbour of one of them
        (with G_v connected, every part does). They may go when there is at most one part; a candidate may
        take their place iff it links to every part. One viewpoint: from the depth-first forest; two: a walk."""
        if gone in parts:
            return parts[gone]
        if len(gone) == 1:
            if not tree:
                tree.append(DepthFirst(nbrs))
            parts[gone] = tree[0].parts_without(gone[0])
            return parts[gone]
        ends = set().union(*(nbrs[k] for k in gone)) - set(gone)
        part: dict[int, int] = {}
        for k in gone:
            for start in nbrs[k]:
                if start in part or start in gone:
                    continue
                pid = len(set(part.values()))
                part[start] = pid
                todo, found = deque([start]), 1
                while todo and not (pid == 0 and found == len(ends)):
                    a = todo.popleft()  # breadth first: the neighbours of ``gone`` lie near each other
                    for b in nbrs[a]:
                        if b not in gone and b not in part:
                            part[b] = pid
                            found += b in ends
                            todo.append(b)
                if pid == 0 and found == len(ends):  # one part: every viewpoint left is in it (G_v was connected)
                    parts[gone] = ONE_PART
                    return ONE_PART
        parts[gone] = Parts(len(set(part.values())), part.get)
        return parts[gone]

    def commit(gone: tuple, add_node: int | None = None) -> None:
        parts.clear()
        tree.clear()
        look.difference_update(gone)
        look2.difference_update(gone)
        is_alive[list(gone)] = False
        for drop in gone:
            alive.remove(drop)
            for b in nbrs.pop(drop):
                nbrs[b].discard(drop)
        if add_node is not None:
            nbrs[add_node] = set(linked(add_node, alive))
            for b in nbrs[add_node]:
                nbrs[b].add(add_node)
            alive.append(add_node)
            is_alive[add_node] = True
        moved = near(gone + ((add_node,) if add_node is not None else ()))
        look.update(moved)
        look2.update(moved)

    def add(k: int, sign: int) -> None:
        c = cells_of(k)
        if sign > 0:
            fresh = c[seen_count[c] == 0]
            seen_count[c] += 1
            add_counts(gain, seers.indptr, seers.indices, fresh, -1)
        else:
            seen_count[c] -= 1
            lost = c[seen_count[c] == 0]
            add_counts(gain, seers.indptr, seers.indices, lost, 1)

    def lost_without(gone: tuple) -> np.ndarray:
        """The target cells that only the viewpoints ``gone`` see (distinct; sorted)."""
        if len(gone) == 1:
            return only_by(gone[0])
        cells = [cells_of(k) for k in gone]
        for c in cells:
            seen_count[c] -= 1
        lost = np.unique(np.concatenate([c[seen_count[c] == 0] for c in cells]))
        for c in cells:
            seen_count[c] += 1
        return lost

    def replace_by_one(gone: tuple) -> bool:
        """Put one candidate in the place of the viewpoints ``gone`` that keeps G_v connected: the best of
        those that would see more of the cells then unseen than one viewpoint alone does (a
        relocation), or, for two, enough of them to fit in the slack. False when none does."""
        nonlocal slack
        u = lost_without(gone)
        least = len(u) if len(gone) == 1 else len(u) - slack - 1
        # what each would see anew with ``gone`` gone; a candidate that sees none of u may still see enough
        better, value = _replacements(seers.indptr, seers.indices, u, gain, tie, is_alive, least, scratch)
        if not len(better):
            return False
        if len(better) > RELOCATE_TRIES:
            top = np.argpartition(-value, RELOCATE_TRIES)[:RELOCATE_TRIES]
            better, value = better[top], value[top]
        part = parts_without(gone)
        others = [b for b in alive if b not in gone]
        for i in np.argsort(-value):
            c = better[i]
            links = linked(int(c), others) if others else []
            if not others or (links and (part is ONE_PART or len({part.of(b) for b in links} - {None}) == part.n)):
                for k in gone:
                    add(k, -1)
                add(int(c), +1)
                slack += int(value[i]) - len(u)
                commit(gone, int(c))
                return True
        return False

    def only_by(k: int) -> np.ndarray:
        c = cells_of(k)
        return c[seen_count[c] == 1]

    for _ in range(PASSES):
        changed = False
        if changed_near is None:  # a first search: every relocation is tried again in every pass
            look.update(alive)
        n_only = _n_only(S.indptr, S.indices, np.asarray(alive, dtype=np.int64), seen_count)
        dropped = False
        for u, k in sorted(zip(n_only.tolist(), alive)):  # drop
            if dropped:  # an earlier drop may have left more to k alone
                u = int(_n_only(S.indptr, S.indices, np.array([k], dtype=np.int64), seen_count)[0])
            if u > slack or len(alive) == 1:
                continue
            if parts_without((k,)).n <= 1:
                add(k, -1)
                slack -= u
                commit((k,))
                changed = dropped = True
        for k in [k for k in alive if k in look]:  # relocate: the new one must see more than k alone did
            look.discard(k)  # until a move nearby
            if k in nbrs:
                changed |= replace_by_one((k,))
        if not changed and swaps:  # swap two for one: the new one must see what the two alone did, less the slack
            for a in [a for a in alive if a in look2]:
                look2.discard(a)  # until a move nearby
                for b in sorted(near((a,)) - {a} - look2) if a in nbrs else []:  # each pair once
                    if b in nbrs and replace_by_one((a, b)):
                        changed = True
                        break
        if not changed:
            break
    if len(alive) < n_start and not quiet:
        log.info("local search removed %d viewpoints", n_start - len(alive))
    return np.array(alive, dtype=np.int64)
