"""Synthetic floor plans with known structure: the bundled default map, tests and benchmarks use them."""

from __future__ import annotations

import numpy as np

from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap


def box_room(width_m: float, height_m: float, resolution_m: float = 0.05, wall_m: float = 0.1,
             margin_m: float = 0.3) -> GridMap:
    """One rectangular room: free inside, walls around, unknown outside. Origin at the map corner."""
    r = resolution_m
    wall = max(1, round(wall_m / r))
    margin = round(margin_m / r)
    w = round(width_m / r) + 2 * (wall + margin)
    h = round(height_m / r) + 2 * (wall + margin)
    occ = np.full((h, w), UNKNOWN, dtype=np.int8)
    occ[margin:h - margin, margin:w - margin] = OCCUPIED
    occ[margin + wall:h - margin - wall, margin + wall:w - margin - wall] = FREE
    return GridMap(occ, r, source="box_room")


def office_floor(width_m: float = 16.0, height_m: float = 10.0, resolution_m: float = 0.05,
                 seed: int = 0, wall_m: float = 0.15, corridor_m: float = 2.0,
                 room_depth_m: float = 4.0, furniture: bool = True) -> GridMap:
    """An office floor: bands of rooms on both sides of corridors, doors, desks, unknown outside.

    The building fills the map but for a 0.5 m unknown margin. Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    r = resolution_m
    c = lambda m: int(round(m / r))  # noqa: E731  metres -> cells
    margin = c(0.5)
    W, H = c(width_m), c(height_m)
    occ = np.full((H, W), UNKNOWN, dtype=np.int8)
    x0, x1, y0, y1 = margin, W - margin, margin, H - margin
    occ[y0:y1, x0:x1] = OCCUPIED
    t = max(1, c(wall_m))
    inner = occ[y0 + t:y1 - t, x0 + t:x1 - t]
    inner[...] = FREE

    def hwall(y, xa, xb):
        occ[y:y + t, xa:xb] = OCCUPIED

    def vwall(x, ya, yb):
        occ[ya:yb, x:x + t] = OCCUPIED

    def door_h(y, xa, xb):  # a door in a horizontal wall between xa and xb
        dw = c(rng.uniform(0.9, 1.2))
        if xb - xa > dw + 2 * t:
            d = int(rng.integers(xa + t, xb - dw - t + 1))
            occ[y:y + t, d:d + dw] = FREE

    # bands from the bottom: rooms, corridor, rooms, (wall), rooms, corridor, rooms, ...
    y = y0 + t
    depth, corr = c(room_depth_m), c(corridor_m)
    while y < y1 - t:
        lower_top = min(y + depth, y1 - t)
        corr_top = min(lower_top + t + corr, y1 - t)
        upper_top = min(corr_top + t + depth, y1 - t)
        rows = [(y, lower_top, lower_top)]            # (room bottom, room top, wall y towards corridor)
        if corr_top < y1 - t:
            hwall(lower_top, x0, x1)
            hwall(corr_top, x0, x1)
            rows.append((corr_top + t, upper_top, corr_top))
        for bottom, top, wall_y in rows:
            if top - bottom < c(1.5):
                continue
            x = x0 + t
            while x < x1 - t:
                rw = c(rng.uniform(3.0, 6.0))
                xe = min(x + rw, x1 - t)
                if x1 - t - xe < c(2.0):
                    xe = x1 - t
                door_h(wall_y, x, xe)
                if xe < x1 - t:
                    vwall(xe, bottom, top)
                if furniture and (xe - x) > c(2.5) and (top - bottom) > c(2.5):
                    for _ in range(int(rng.integers(0, 3))):
                        fw, fh = c(rng.uniform(0.6, 1.6)), c(rng.uniform(0.5, 0.9))
                        fx = int(rng.integers(x + c(0.8), max(x + c(0.8) + 1, xe - fw - c(0.8))))
                        fy = int(rng.integers(bottom + c(0.8), max(bottom + c(0.8) + 1, top - fh - c(0.8))))
                        occ[fy:fy + fh, fx:fx + fw] = OCCUPIED
                x = xe + t
        y = upper_top + t
        if y < y1 - t:
            hwall(upper_top, x0, x1)
            door_h(upper_top, x0 + t, x1 - t)  # keep the next band reachable
            y = upper_top + t
    return GridMap(occ, r, source=f"office_floor({width_m}x{height_m} m, seed {seed})")
