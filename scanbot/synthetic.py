"""Synthetic floor plans with known structure: the bundled default map, tests and benchmarks use them."""

from __future__ import annotations

import math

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

    def door(at, a, b, vertical=False):  # a door in the wall at row (or column) ``at``, between a and b
        dw = c(rng.uniform(0.9, 1.2))
        if b - a > dw + 2 * t:
            d = int(rng.integers(a + t, b - dw - t + 1))
            if vertical:
                occ[d:d + dw, at:at + t] = FREE
            else:
                occ[at:at + t, d:d + dw] = FREE

    # bands from the bottom: rooms, corridor, rooms, (wall), rooms, corridor, rooms, ...
    y = y0 + t
    depth, corr = c(room_depth_m), c(corridor_m)
    while y < y1 - t:
        lower_top = min(y + depth, y1 - t)
        corr_top = min(lower_top + t + corr, y1 - t)
        upper_top = min(corr_top + t + depth, y1 - t)
        rows = [(y, lower_top, lower_top)]            # (room bottom, room top, wall y of its door)
        if corr_top < y1 - t:
            hwall(lower_top, x0, x1)
            hwall(corr_top, x0, x1)
            rows.append((corr_top + t, upper_top, corr_top))
        else:  # no room for a corridor: one band of rooms up to the outer wall, doors into the band below
            rows = [(y, y1 - t, y - t if y > y0 + t else None)]
        for bottom, top, wall_y in rows:
            if top - bottom < c(1.5):
                continue
            x = x0 + t
            while x < x1 - t:
                rw = c(rng.uniform(3.0, 6.0))
                xe = min(x + rw, x1 - t)
                if x1 - t - xe < c(2.0):
                    xe = x1 - t
                if wall_y is not None:
                    door(wall_y, x, xe)
                if xe < x1 - t:
                    vwall(xe, bottom, top)
                    if wall_y is None:  # a single band of rooms: each opens into the next
                        door(xe, bottom, top, vertical=True)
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
            door(upper_top, x0 + t, x1 - t)  # keep the next band reachable
            y = upper_top + t
    return GridMap(occ, r, source=f"office_floor({width_m}x{height_m} m, seed {seed})")


# --------------------------------------------------------------------------- real-robot noise

def resample(grid: GridMap, resolution_m: float) -> GridMap:
    """The same floor at another resolution: each new cell takes the value of the old cell under its centre."""
    h, w = grid.shape
    s = resolution_m / grid.resolution_m
    nh, nw = max(1, int(round(h / s))), max(1, int(round(w / s)))
    iy = np.clip(((np.arange(nh) + 0.5) * s).astype(np.int64), 0, h - 1)
    ix = np.clip(((np.arange(nw) + 0.5) * s).astype(np.int64), 0, w - 1)
    occ = grid.occupancy[np.ix_(iy, ix)]
    return GridMap(np.ascontiguousarray(occ), resolution_m, grid.origin_x_m, grid.origin_y_m,
                   grid.origin_yaw_rad, source=f"{grid.source} at {resolution_m:g} m")


def _ray_cells(x0: float, y0: float, angle: float, length_cells: float) -> tuple[np.ndarray, np.ndarray]:
    n = max(int(length_cells * 2), 1)
    t = np.arange(1, n + 1) * 0.5
    return (np.floor(x0 + 0.5 + t * np.cos(angle)).astype(np.int64),
            np.floor(y0 + 0.5 + t * np.sin(angle)).astype(np.int64))


def robot_noise(grid: GridMap, seed: int = 0, speckle_per_m2: float = 1.0, ragged: float = 0.25,
                fans_per_100m2: float = 8.0, glass: float = 0.25, ray_step_deg: float = 1.0,
                ray_hit: float = 0.7, speckled_furniture: float = 0.35, pad_m: float = 3.0) -> GridMap:
    """The floor as a real robot's SLAM map shows it: a documented noise model for tests and benchmarks.

    * **Speckled furniture**: obstacles that stand free of the walls (occupied components under 4 m2
      that touch no unknown cell: desks, shelves) are drawn as speckle, each of their cells free with
      probability ``speckled_furniture`` (the laser sees legs and edges, not a solid block).
    * **Ragged walls**: each free cell beside a wall becomes occupied with probability ``ragged`` (a
      bump), each wall cell beside free space with a wall cell behind it becomes free with the same
      probability (a nook); repeated once per 5 cm of resolution, so the amplitude is ~5 cm in metres.
    * **Speckle**: ``speckle_per_m2`` specks per m² of free floor, each one or two cells, three in four
      occupied and one in four unknown (a grey pixel).
    * **Spray fans**: ``fans_per_100m2`` fans per 100 m² of floor, each at a wall cell between the floor
      and unknown space (an outer wall), seen from 0.5-3 m inside, from a cell of the largest region a
      robot of radius 0.3 m can drive in. Half are doors left open
      (a 0.8-1.0 m gap, wider than a robot), half glass (no gap; rays cross each wall cell with
      probability ``glass``, punching a one-cell hole). Rays every ``ray_step_deg`` (a 360-beam lidar)
      over +-25 degrees mark each unknown cell they cross free with probability ``ray_hit`` (a cell seen
      once is not always below the free threshold), for 2-8 m beyond the wall.
    * The map is first padded with ``pad_m`` of unknown, the space outside the building the rays reach.

    Deterministic for a seed. The input is not changed.
    """
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    r = grid.resolution_m
    pad = int(round(pad_m / r))
    occ = np.pad(grid.occupancy, pad, constant_values=UNKNOWN)
    h, w = occ.shape
    ox, oy = grid.cell_to_world(-pad - 0.5, -pad - 0.5)
    four = ndimage.generate_binary_structure(2, 1)

    lab, n_lab = ndimage.label(occ > 0, structure=np.ones((3, 3), bool))
    if n_lab:
        area = np.bincount(lab.ravel()) * r * r
        near_unknown = np.unique(lab[ndimage.binary_dilation(occ == UNKNOWN, structure=np.ones((3, 3), bool))])
        furniture = area < 4.0
        furniture[0] = False
        furniture[near_unknown] = False
        holes = furniture[lab] & (rng.random(occ.shape) < speckled_furniture)
        occ[holes] = FREE
    ragged = ragged * min(1.0, 0.05 / r)  # ~5 cm of raggedness in metres, also on coarse maps
    for _ in range(max(1, int(round(0.05 / r)))):
        free = occ == FREE
        wall = occ > 0
        beside_wall = free & ndimage.binary_dilation(wall, structure=four)
        bumps = beside_wall & (rng.random(occ.shape) < ragged)
        beside_free = wall & ndimage.binary_dilation(free, structure=four)
        # a nook only where the wall is thicker than one cell in the direction of the free neighbour
        thick = np.zeros_like(wall)
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            f = np.roll(free, (dy, dx), axis=(0, 1))
            b = np.roll(wall, (-dy, -dx), axis=(0, 1))
            thick |= f & b
        nooks = beside_free & thick & (rng.random(occ.shape) < ragged)
        occ[bumps] = 100
        occ[nooks] = FREE

    free_idx = np.flatnonzero(occ == FREE)
    n_free_m2 = len(free_idx) * r * r
    n_specks = rng.poisson(speckle_per_m2 * n_free_m2)
    if n_specks and len(free_idx):
        at = rng.choice(free_idx, size=n_specks)
        sy, sx = np.divmod(at, w)
        val = np.where(rng.random(n_specks) < 0.75, 100, UNKNOWN).astype(np.int8)
        occ[sy, sx] = val
        two = rng.random(n_specks) < 0.5
        dx = rng.integers(0, 2, n_specks)
        occ[np.clip(sy + (1 - dx), 0, h - 1)[two], np.clip(sx + dx, 0, w - 1)[two]] = val[two]

    free = occ == FREE
    outer = ndimage.binary_dilation(occ == UNKNOWN, structure=np.ones((3, 3), bool),
                                    iterations=max(2, int(math.ceil(0.2 / r - 1e-9))))  # outer walls
    wall_edge = np.flatnonzero((occ > 0) & outer & ndimage.binary_dilation(free, structure=np.ones((3, 3), bool)))
    n_fans = rng.poisson(fans_per_100m2 * n_free_m2 / 100.0)
    stand = ndimage.distance_transform_edt(free) * r >= 0.3
    slab, n_slab = ndimage.label(stand)
    if n_slab:
        stand = slab == int(np.argmax(np.bincount(slab.ravel())[1:])) + 1
    fy, fx = np.nonzero(stand)  # the robot stood only where it could drive (its largest region)
    for _ in range(n_fans if len(wall_edge) and len(fx) else 0):
        wy, wx = np.divmod(int(rng.choice(wall_edge)), w)
        d = np.hypot(fx - wx, fy - wy) * r
        near = np.flatnonzero((d >= 0.5) & (d <= 3.0))
        if not len(near):
            continue
        k = int(rng.choice(near))
        px, py = float(fx[k]), float(fy[k])
        ang = math.atan2(wy - py, wx - px)
        dist = math.hypot(wx - px, wy - py)
        door = rng.random() < 0.5
        if door:
            half_gap = rng.uniform(0.4, 0.5) / r
            yy, xx = np.ogrid[:h, :w]
            hole = ((xx - wx) ** 2 + (yy - wy) ** 2 <= half_gap ** 2) & (occ > 0) & outer
            occ[hole] = FREE
        reach = dist + rng.uniform(2.0, 8.0) / r
        for a in np.arange(ang - math.radians(25), ang + math.radians(25), math.radians(ray_step_deg)):
            xs, ys = _ray_cells(px, py, a, reach)
            inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
            for x, y in zip(xs[inside], ys[inside]):
                v = occ[y, x]
                if v > 0:
                    if not door and rng.random() < glass:
                        occ[y, x] = FREE
                        continue
                    break
                if v == UNKNOWN and rng.random() < ray_hit:
                    occ[y, x] = FREE
    return GridMap(occ, r, float(ox), float(oy), grid.origin_yaw_rad,
                   source=f"{grid.source} + robot noise (seed {seed})")


def probability_image(grid: GridMap, seed: int = 0) -> np.ndarray:
    """A raw occupancy-probability picture of the map, as some SLAM packages save it: (H, W) uint8 grey,
    image row order (row 0 = top), grey = 255 * (1 - p_occ).

    Free cells p ~ U(0, 0.12), one in fifty U(0.2, 0.35) (grey specks, unknown under the thresholds);
    occupied cells p ~ U(0.45, 0.75) (walls mostly mid-grey: unknown under map_server's default
    thresholds 0.196 / 0.65); unknown p = 0.5.
    """
    rng = np.random.default_rng(seed)
    occ = grid.occupancy
    p = np.full(occ.shape, 0.5)
    free = occ == FREE
    wall = occ > 0
    n_free = int(free.sum())
    p[free] = np.where(rng.random(n_free) < 0.02, rng.uniform(0.2, 0.35, n_free), rng.uniform(0.0, 0.12, n_free))
    p[wall] = rng.uniform(0.45, 0.75, int(wall.sum()))
    return np.flipud(np.rint(255 * (1 - p)).astype(np.uint8))


def save_probability_map(grid: GridMap, yaml_path, seed: int = 0):
    """Write the probability picture of ``grid`` as a ROS map (PGM + YAML, trinary, default thresholds)."""
    from pathlib import Path

    import yaml
    from PIL import Image

    path = Path(yaml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(probability_image(grid, seed)).save(path.with_suffix(".pgm"))
    path.write_text(yaml.safe_dump({"image": path.with_suffix(".pgm").name, "resolution": grid.resolution_m,
                                    "origin": [grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad],
                                    "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196,
                                    "mode": "trinary"}, sort_keys=False))
    return path
