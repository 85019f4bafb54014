"""Compiled kernels that rasterise a scene's triangles onto a grid seen from above (for ``slicer.py``).

Triangles come as (M, 3, 3) arrays: x, y in cell units of the grid (cell (ix, iy) spans [ix, ix + 1) x
[iy, iy + 1)), z in metres.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _clip(poly: np.ndarray, n: int, z: float, keep_above: bool, out: np.ndarray) -> int:
    """Sutherland-Hodgman against the plane at height z: the part above (or below) it."""
    m = 0
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina = a[2] >= z if keep_above else a[2] <= z
        inb = b[2] >= z if keep_above else b[2] <= z
        if ina:
            out[m] = a
            m += 1
        if ina != inb:
            t = (z - a[2]) / (b[2] - a[2])
            out[m] = a + t * (b - a)
            m += 1
    return m


@njit(cache=True)
def rasterise_band(tris: np.ndarray, z_lo: float, z_hi: float, out: np.ndarray) -> None:
    """Mark every cell of ``out`` (H, W) that part of a triangle within [z_lo, z_hi] lies over. ``tris``
    (M, 3, 3): x, y in cell units of the grid (cell (ix, iy) spans [ix, ix + 1) x [iy, iy + 1)), z in
    metres. The clipped polygon is fanned into triangles, each sampled on a lattice whose steps, seen
    from above, are at most a third of a cell (a wall is sampled along its foot, not over its height)."""
    h, w = out.shape
    step = 1.0 / 3.0
    buf_a = np.empty((8, 3))
    buf_b = np.empty((8, 3))
    for k in range(tris.shape[0]):
        t = tris[k]
        zmin, zmax = min(t[0, 2], t[1, 2], t[2, 2]), max(t[0, 2], t[1, 2], t[2, 2])
        if zmin > z_hi or zmax < z_lo:
            continue
        ix, iy = int(math.floor(t[0, 0])), int(math.floor(t[0, 1]))
        if (ix == int(math.floor(t[1, 0])) == int(math.floor(t[2, 0]))
                and iy == int(math.floor(t[1, 1])) == int(math.floor(t[2, 1]))):  # within one cell
            if 0 <= ix < w and 0 <= iy < h:
                out[iy, ix] = 1
            continue
        buf_a[:3] = t
        n = 3
        if zmin < z_lo:
            n = _clip(buf_a, n, z_lo, True, buf_b)
            buf_a[:n] = buf_b[:n]
        if zmax > z_hi:
            n = _clip(buf_a, n, z_hi, False, buf_b)
            buf_a[:n] = buf_b[:n]
        for f in range(1, n - 1):
            p0, e1, e2 = buf_a[0], buf_a[f] - buf_a[0], buf_a[f + 1] - buf_a[0]
            n1 = max(1, int(math.ceil(math.sqrt(e1[0] ** 2 + e1[1] ** 2) / step)))
            n2 = max(1, int(math.ceil(math.sqrt(e2[0] ** 2 + e2[1] ** 2) / step)))
            for i in range(n1 + 1):
                a = i / n1
                for j in range(n2 + 1):
                    b = j / n2
                    if a + b > 1.0 + 1e-9:
                        break
                    ix = int(math.floor(p0[0] + a * e1[0] + b * e2[0]))
                    iy = int(math.floor(p0[1] + a * e1[1] + b * e2[1]))
                    if 0 <= ix < w and 0 <= iy < h:
                        out[iy, ix] = 1


@njit(cache=True)
def floor_below(tris: np.ndarray, z_lo: float, min_up: float, top_z: np.ndarray, top_up: np.ndarray) -> None:
    """What a ray cast straight down from height ``z_lo`` at each cell centre meets first: ``top_z``
    (H, W) the height of that surface (-inf: nothing), ``top_up`` whether it faces within the angle
    whose cosine is ``min_up`` of vertical (a floor). ``tris`` as for ``rasterise_band``; vertical faces are
    never met by a vertical ray and are skipped."""
    h, w = top_z.shape
    for k in range(tris.shape[0]):
        t = tris[k]
        if min(t[0, 2], t[1, 2], t[2, 2]) > z_lo:
            continue
        ax, ay, bx, by = t[1, 0] - t[0, 0], t[1, 1] - t[0, 1], t[2, 0] - t[0, 0], t[2, 1] - t[0, 1]
        det = ax * by - ay * bx  # twice the area seen from above, in cells
        if abs(det) < 1e-12:
            continue
        e1, e2 = t[1] - t[0], t[2] - t[0]
        nx, ny = e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2]
        nz = e1[0] * e2[1] - e1[1] * e2[0]
        up = abs(nz) / math.sqrt(nx * nx + ny * ny + nz * nz) >= min_up
        x0 = max(0, int(math.floor(min(t[0, 0], t[1, 0], t[2, 0]) - 0.5)))
        x1 = min(w - 1, int(math.ceil(max(t[0, 0], t[1, 0], t[2, 0]) - 0.5)))
        y0 = max(0, int(math.floor(min(t[0, 1], t[1, 1], t[2, 1]) - 0.5)))
        y1 = min(h - 1, int(math.ceil(max(t[0, 1], t[1, 1], t[2, 1]) - 0.5)))
        for iy in range(y0, y1 + 1):
            for ix in range(x0, x1 + 1):
                px, py = ix + 0.5 - t[0, 0], iy + 0.5 - t[0, 1]
                u = (px * by - py * bx) / det
                v = (ax * py - ay * px) / det
                if u < -1e-9 or v < -1e-9 or u + v > 1 + 1e-9:
                    continue
                z = t[0, 2] + u * e1[2] + v * e2[2]
                if z <= z_lo and z > top_z[iy, ix]:
                    top_z[iy, ix] = z
                    top_up[iy, ix] = up
