"""The local search on a cover (plan/search.py), on visible sets written by hand: each move happens exactly
where it should, and never loses coverage beyond the slack or the hop graph's connectivity."""

import numpy as np
from scipy import sparse

from scanbot.plan.hop import HopRule
from scanbot.plan.search import improve
from scanbot.plan.visibility import add_counts, transpose_sets

N_CELLS = 12


def problem(sets: list[list[int]], xs: list[int]):
    """Candidates on one row of an open 1 x 40 map at 0.1 m (hop 2 m = 20 cells), each seeing ``sets``."""
    rows = np.repeat(np.arange(len(sets)), [len(s) for s in sets])
    cols = np.concatenate([np.asarray(s, dtype=np.int64) for s in sets])
    S = sparse.csr_matrix((np.ones(len(cols), dtype=np.int8), (rows, cols)), shape=(len(sets), N_CELLS))
    S.sort_indices()
    rule = HopRule(np.ones((1, 40), dtype=bool), 0.1, 2.0)
    cix, ciy = np.asarray(xs, dtype=np.int64), np.zeros(len(xs), dtype=np.int64)
    return S, transpose_sets(S), rule, cix, ciy


def search(sets, xs, chosen, need, swaps=True):
    S, seers, rule, cix, ciy = problem(sets, xs)
    seen = np.zeros(N_CELLS, dtype=np.int32)
    gain = np.diff(S.indptr).astype(np.int64)
    for k in chosen:
        c = S.indices[S.indptr[k]:S.indptr[k + 1]]
        add_counts(gain, seers.indptr, seers.indices, c[seen[c] == 0], -1)
        seen[c] += 1
    covered = int((seen > 0).sum())
    out = improve(rule, S, seers, np.asarray(chosen), cix, ciy, np.ones((1, 40)), seen, gain, covered - need,
                  range_cells=20.0, swaps=swaps)
    after = np.zeros(N_CELLS, dtype=np.int32)
    for k in out:
        after[S.indices[S.indptr[k]:S.indptr[k + 1]]] += 1
    assert (after == seen).all()  # the counts it kept up to date are the counts of what it returns
    return sorted(out.tolist()), int((after > 0).sum())


def test_two_viewpoints_give_way_to_one_that_sees_what_both_did():
    # 0 and 1 each see half; 2 sees all of it. No drop fits (no slack) and no relocation sees more than
    # the one it replaces would leave unseen (6 = 6): only the swap of two for one applies.
    sets = [list(range(6)), list(range(6, 12)), list(range(12))]
    out, covered = search(sets, [5, 15, 10], [0, 1], need=12)
    assert out == [2] and covered == 12
    assert search(sets, [5, 15, 10], [0, 1], need=12, swaps=False) == ([0, 1], 12)  # a fast plan's search


def test_a_swap_may_spend_the_slack_and_no_more():
    # 2 sees 11 of the 12: with a slack of one cell it replaces 0 and 1, with none it may not
    sets = [list(range(6)), list(range(6, 12)), list(range(11))]
    assert search(sets, [5, 15, 10], [0, 1], need=11) == ([2], 11)
    assert search(sets, [5, 15, 10], [0, 1], need=12) == ([0, 1], 12)


def test_a_swap_keeps_the_hop_graph_connected():
    # 0 and 1 (8 cells apart) link to 3 only through 1 (19 cells: hop 2 m is 20); 2 sees what 0 and 1 see
    # but lies 39 cells from 3, so putting it in their place would cut 3 off: the cover stays as it is
    sets = [list(range(6)), list(range(6, 11)), list(range(11)), [11]]
    assert search(sets, [12, 20, 0, 39], [0, 1, 3], need=12) == ([0, 1, 3], 12)
    # with 3 within reach of 2 the same swap is made
    assert search(sets, [12, 20, 0, 18], [0, 1, 3], need=12) == ([2, 3], 12)


def test_gain_updates_split_between_threads_equal_one_thread():
    # large updates go to the threaded kernel (visibility.PARALLEL_COUNTS): the same integer counts
    from scanbot.plan import visibility

    rng = np.random.default_rng(3)
    S = sparse.random(300, 5000, density=0.7, format="csr", random_state=4)
    S.data[:] = 1
    seers = transpose_sets(S)
    cells = np.sort(rng.choice(5000, 4000, replace=False)).astype(np.int32)
    assert int(np.diff(seers.indptr)[cells].sum()) >= visibility.PARALLEL_COUNTS  # the split path is taken
    one, split = np.zeros(300, dtype=np.int64), np.zeros(300, dtype=np.int64)
    visibility._add_counts(one, seers.indptr, seers.indices, cells, -1)
    add_counts(split, seers.indptr, seers.indices, cells, -1)
    visibility._add_counts_split(split, seers.indptr, seers.indices, cells, 1, 3)  # undone over three parts
    visibility._add_counts_split(split, seers.indptr, seers.indices, cells, -1, 3)
    assert (one == split).all() and one.min() < 0


def test_the_depth_first_forest_gives_the_parts_that_removing_a_node_leaves():
    # against removing each node and walking from its neighbours, on random sparse graphs (some not connected)
    from scanbot.plan.search import DepthFirst

    rng = np.random.default_rng(5)
    for trial in range(80):
        n = int(rng.integers(1, 25))
        nbrs = {v: set() for v in range(n)}
        for _ in range(int(rng.integers(0, 2 * n + 1))):
            a, b = (int(v) for v in rng.integers(0, n, 2))
            if a != b:
                nbrs[a].add(b)
                nbrs[b].add(a)
        tree = DepthFirst(nbrs)
        for k in range(n):
            walk: dict[int, int] = {}  # node -> part, for the parts that hold a neighbour of k
            for start in nbrs[k]:
                if start in walk:
                    continue
                pid, todo = len(set(walk.values())), [start]
                walk[start] = pid
                while todo:
                    for b in nbrs[todo.pop()]:
                        if b != k and b not in walk:
                            walk[b] = pid
                            todo.append(b)
            parts = tree.parts_without(k)
            n_walk = len(set(walk.values()))
            assert (k in tree.cuts) == (n_walk > 1), trial
            assert parts.n == max(n_walk, 1), trial
            if n_walk > 1:  # the same partition of the nodes left, and no part for the others
                for b in range(n):
                    if b != k:
                        assert (parts.of(b) is None) == (b not in walk), (trial, k, b)
                pairs = [(a, b) for a in walk for b in walk]
                assert all((walk[a] == walk[b]) == (parts.of(a) == parts.of(b)) for a, b in pairs), (trial, k)
