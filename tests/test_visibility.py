"""The one definition of "seen": closed-square supercover, checked against exact geometry."""

import numpy as np
import pytest

from scanbot.plan.visibility import VisibilityKernel, _supercover, disk_table, segment_clear, segments_clear


def touches(seg_a, seg_b, cx, cy) -> bool:
    """Exact test: does the segment touch the closed unit square centred on (cx, cy)? (Liang-Barsky)"""
    (x0, y0), (x1, y1) = seg_a, seg_b
    t0, t1 = 0.0, 1.0
    dx, dy = x1 - x0, y1 - y0
    for p, q in ((-dx, x0 - (cx - 0.5)), (dx, (cx + 0.5) - x0), (-dy, y0 - (cy - 0.5)), (dy, (cy + 0.5) - y0)):
        if p == 0:
            if q < 0:
                return False
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1 + 1e-12:
            return False
    return True


@pytest.mark.parametrize("dx, dy", [(5, 2), (-3, 7), (4, -4), (0, 6), (-6, 0), (1, 1), (7, -3), (-2, -5), (0, 0)])
def test_supercover_is_exactly_the_touched_cells(dx, dy):
    buf = np.empty((64, 2), np.int64)
    n = _supercover(dx, dy, buf)
    got = {tuple(c) for c in buf[:n]}
    want = {(x, y) for x in range(min(0, dx) - 1, max(0, dx) + 2) for y in range(min(0, dy) - 1, max(0, dy) + 2)
            if touches((0, 0), (dx, dy), x, y)}
    assert got == want


def test_random_offsets_match_exact_geometry(rng):
    buf = np.empty((200, 2), np.int64)
    for _ in range(200):
        dx, dy = (int(v) for v in rng.integers(-30, 31, size=2))
        n = _supercover(dx, dy, buf)
        got = {tuple(c) for c in buf[:n]}
        want = {(x, y) for x in range(min(0, dx) - 1, max(0, dx) + 2) for y in range(min(0, dy) - 1, max(0, dy) + 2)
                if touches((0, 0), (dx, dy), x, y)}
        assert got == want, (dx, dy)


def test_diagonal_wall_blocks_sight():
    clear = np.ones((3, 3), bool)
    clear[0, 1] = clear[1, 0] = False     # two wall cells touching at a corner
    assert not segment_clear(clear, 0, 0, 1, 1)
    assert segment_clear(clear, 2, 0, 2, 2)


def test_disk_table_radius_is_centre_to_centre():
    tab = disk_table(2.0)
    d2 = tab.dx ** 2 + tab.dy ** 2
    assert d2.max() == 4 and len(tab.dx) == 13  # the 13 lattice points within radius 2


def test_segments_clear_gives_the_same_answer_with_and_without_threads(rng):
    from scanbot.plan.visibility import PARALLEL_SEGMENTS
    clear = rng.random((50, 50)) > 0.1
    n = PARALLEL_SEGMENTS + 100
    x0, y0, x1, y1 = (rng.integers(0, 50, n) for _ in range(4))
    many = segments_clear(clear, x0, y0, x1, y1)                     # threads
    few = np.concatenate([segments_clear(clear, x0[k:k + 50], y0[k:k + 50], x1[k:k + 50], y1[k:k + 50])
                          for k in range(0, n, 50)])                 # one thread
    assert (many == few).all() and (many == [segment_clear(clear, *v) for v in zip(x0, y0, x1, y1)]).all()


def test_visible_sets_equal_brute_force_on_a_cluttered_map(rng):
    h, w = 60, 70
    clear = rng.random((h, w)) > 0.12
    target = clear & (rng.random((h, w)) > 0.3)
    iy, ix = np.nonzero(clear)
    pick = rng.choice(len(ix), 120, replace=False)
    cx, cy = ix[pick], iy[pick]
    radius = 9.5
    sets = VisibilityKernel(clear, target, radius).sets(cx, cy)
    for n in range(len(cx)):
        ty, tx = np.nonzero(target & (((np.arange(w)[None, :] - cx[n]) ** 2 + (np.arange(h)[:, None] - cy[n]) ** 2)
                                      <= radius ** 2))
        ok = segments_clear(clear, np.full(len(tx), cx[n]), np.full(len(tx), cy[n]), tx.astype(np.int64),
                            ty.astype(np.int64))
        want = set((ty[ok] * w + tx[ok]).tolist())
        assert set(sets[n].indices.tolist()) == want


def test_visible_sets_are_the_same_in_any_chunking(rng):
    # the chunks write into one buffer one after another: 7 candidates at a time gives the sets of one go
    clear = rng.random((50, 60)) > 0.1
    target = clear & (rng.random((50, 60)) > 0.3)
    iy, ix = np.nonzero(clear)
    kernel = VisibilityKernel(clear, target, 8.0)
    one, chunked = kernel.sets(ix, iy), kernel.sets(ix, iy, chunk=7)
    assert one.nnz > 0 and one.shape == chunked.shape
    np.testing.assert_array_equal(one.indptr, chunked.indptr)
    np.testing.assert_array_equal(one.indices, chunked.indices)
