"""A ROS map from any scene, and where a robot's map and the 3D truth disagree.

``map_from_scene`` slices the scene between the floor clearance and the robot's height above the floor:
a cell is **occupied** when surface within that band lies over it, **free** when a ray cast down from
the band's bottom at the cell centre meets a floor (a face within 30 deg of horizontal, no lower than
``floor_tolerance_m`` under the floor height) and no surface of the band lies over it, and **unknown**
otherwise (outside the scene's floor). Free pockets that could not hold the robot anywhere (the target-cell
rule of docs/formats.md, applied to the sliced map) are filled: occupied when obstacles enclose them (the
inside of a thick wall, a gap behind a cupboard), unknown when they touch unknown space.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit
from scipy import ndimage

from scanbot.capture.scene import Scene, SceneError
from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap


@dataclass(frozen=True)
class SliceConfig:
    resolution_m: float = 0.05
    floor_z_m: float = 0.0
    """Height of the floor in the scene (Gazebo's ground is z = 0)."""
    floor_clearance_m: float = 0.05
    """Surfaces lower than this above the floor are driven over (rugs, thresholds, cables)."""
    robot_height_m: float = 1.6
    """Surfaces higher than this above the floor pass over the robot (its mast and panoramic camera
    reach about 1.5 m; tables, shelves and half-open doors lower than this block it)."""
    robot_radius_m: float = 0.3
    """Free pockets with no cell this far from a non-free cell are unknown (the planner's robot radius)."""
    floor_tolerance_m: float = 0.25

    def validate(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise SceneError(f"resolution must be a positive number of metres, got {self.resolution_m}")
        if not (0 <= self.floor_clearance_m < self.robot_height_m):
            raise SceneError(f"need 0 <= floor clearance ({self.floor_clearance_m}) < robot height "
                             f"({self.robot_height_m})")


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
def _rasterise(tris: np.ndarray, z_lo: float, z_hi: float, out: np.ndarray) -> None:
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
def _floor_below(tris: np.ndarray, z_lo: float, min_up: float, top_z: np.ndarray, top_up: np.ndarray) -> None:
    """What a ray cast straight down from height ``z_lo`` at each cell centre meets first: ``top_z``
    (H, W) the height of that surface (-inf: nothing), ``top_up`` whether it faces within the angle
    whose cosine is ``min_up`` of vertical (a floor). ``tris`` as for ``_rasterise``; vertical faces are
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


def grid_around(scene: Scene, resolution_m: float) -> GridMap:
    """An empty (unknown) axis-aligned grid over the scene's footprint plus one cell."""
    lo, hi = scene.bounds()
    ox, oy = math.floor(lo[0] / resolution_m) * resolution_m - resolution_m, \
        math.floor(lo[1] / resolution_m) * resolution_m - resolution_m
    w = int(math.ceil((hi[0] - ox) / resolution_m)) + 1
    h = int(math.ceil((hi[1] - oy) / resolution_m)) + 1
    if w * h > 400_000_000:
        raise SceneError(f"a {w} x {h} grid is too large; choose a coarser resolution")
    return GridMap(np.full((h, w), UNKNOWN, np.int8), resolution_m, ox, oy, 0.0)


def map_from_scene(scene: Scene, config: SliceConfig = SliceConfig(), like: GridMap | None = None) -> GridMap:
    """The scene sliced into a map (see the module's docstring), on the grid of ``like`` when given
    (its resolution, origin, yaw and size), else on an axis-aligned grid over the scene's footprint."""
    from scanbot.plan.region import reachable_cells, target_cells

    config.validate()
    if len(scene.faces) == 0:
        raise SceneError("the scene holds no triangles")
    grid = like if like is not None else grid_around(scene, config.resolution_m)
    res = grid.resolution_m
    h, w = grid.shape
    z_lo = config.floor_z_m + config.floor_clearance_m
    z_hi = config.floor_z_m + config.robot_height_m
    # vertices in the grid's cell units (x, y), metres up (z)
    c, sn = math.cos(grid.origin_yaw_rad), math.sin(grid.origin_yaw_rad)
    dx, dy = scene.vertices[:, 0] - grid.origin_x_m, scene.vertices[:, 1] - grid.origin_y_m
    cells = np.stack([(c * dx + sn * dy) / res, (-sn * dx + c * dy) / res, scene.vertices[:, 2]], axis=1)
    tris = cells[scene.faces]
    occupied = np.zeros((h, w), np.uint8)
    _rasterise(tris, z_lo, z_hi, occupied)
    top_z = np.full((h, w), -np.inf)
    top_up = np.zeros((h, w), np.bool_)
    _floor_below(tris, z_lo, math.cos(math.radians(30)), top_z, top_up)
    floor = top_up & (top_z >= config.floor_z_m - config.floor_tolerance_m)
    occ = np.full((h, w), UNKNOWN, np.int8)
    occ[floor] = FREE
    occ[occupied.astype(bool)] = OCCUPIED
    sliced = GridMap(occ, res, grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad, source=f"slice of {scene.source}")
    pockets = sliced.free & ~target_cells(sliced, reachable_cells(sliced, config.robot_radius_m))
    labels, n = ndimage.label(pockets, structure=np.ones((3, 3), bool))
    if n:
        touches_unknown = np.zeros(n + 1, bool)
        outside = np.pad(occ == UNKNOWN, 1, constant_values=True)  # beyond the grid counts as unknown
        near_unknown = ndimage.binary_dilation(outside, np.ones((3, 3), bool))[1:-1, 1:-1]
        touches_unknown[labels[near_unknown & pockets]] = True
        occ[pockets] = np.where(touches_unknown[labels[pockets]], UNKNOWN, OCCUPIED)
    return GridMap(occ, res, grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad, source=sliced.source)


# --------------------------------------------------------------------------- comparison

DISAGREEMENTS = {
    "missing_obstacles": "free in the map where the scene has an obstacle (furniture the map does not show)",
    "phantom_obstacles": "an obstacle in the map where the scene is free (doors the map closed, people, glass)",
    "unseen_free": "unknown in the map where the scene is free floor",
    "free_off_floor": "free in the map where the scene has no floor",
}


@dataclass
class Blob:
    kind: str
    area_m2: float
    centre_xy_m: tuple[float, float]
    cells: int


@dataclass
class MapComparison:
    tolerance_m: float
    areas_m2: dict[str, float]
    blobs: list[Blob]
    masks: dict[str, np.ndarray]

    def to_json(self) -> dict:
        return {"format": "scanbot.map_compare/1", "tolerance_m": self.tolerance_m,
                "meaning": DISAGREEMENTS, "areas_m2": self.areas_m2,
                "blobs": [asdict(b) for b in self.blobs]}


def compare_maps(given: GridMap, truth: GridMap, tolerance_m: float = 0.1, min_blob_m2: float = 0.05,
                 max_blobs: int = 20) -> MapComparison:
    """Where ``given`` (a robot's map) and ``truth`` (the scene sliced on the same grid) disagree. A free
    cell of the map counts as a missing obstacle only when no obstacle of the map lies within
    ``tolerance_m`` of it (and likewise the other way), so that a wall drawn one cell off is not a
    disagreement. Blobs: 8-connected pieces of at least ``min_blob_m2``, the largest first."""
    if given.shape != truth.shape:
        raise SceneError(f"maps of different shapes: {given.shape} and {truth.shape}")
    r = max(0, int(round(tolerance_m / given.resolution_m)))
    disk = np.hypot(*np.mgrid[-r:r + 1, -r:r + 1]) <= r + 1e-9

    def near(mask: np.ndarray) -> np.ndarray:
        return ndimage.binary_dilation(mask, disk) if r else mask

    masks = {
        "missing_obstacles": given.free & truth.occupied & ~near(given.occupied),
        "phantom_obstacles": given.occupied & truth.free & ~near(truth.occupied),
        "unseen_free": given.unknown & truth.free & ~near(truth.occupied),
        "free_off_floor": given.free & truth.unknown & ~near(truth.free | truth.occupied),
    }
    cell = given.resolution_m ** 2
    areas = {k: round(float(m.sum()) * cell, 3) for k, m in masks.items()}
    blobs = []
    for kind, mask in masks.items():
        labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
        if n == 0:
            continue
        sizes = np.bincount(labels.ravel())[1:]
        centres = ndimage.center_of_mass(mask, labels, np.arange(1, n + 1))
        for k in np.flatnonzero(sizes * cell >= min_blob_m2):
            cy, cx = centres[k]
            x, y = given.cell_to_world(cx, cy)
            blobs.append(Blob(kind, round(float(sizes[k] * cell), 3), (round(float(x), 2), round(float(y), 2)),
                              int(sizes[k])))
    blobs.sort(key=lambda b: -b.area_m2)
    return MapComparison(tolerance_m, areas, blobs[:max_blobs], masks)


def comparison_png(given: GridMap, comparison: MapComparison, path) -> None:
    """The robot's map in grey with the disagreements over it (red: missing obstacles, blue: phantom
    obstacles, yellow: unseen free floor, magenta: free off the floor), north up."""
    from PIL import Image

    img = np.full(given.shape + (3,), 200, np.uint8)
    img[given.free] = 250
    img[given.occupied] = 40
    colours = {"missing_obstacles": (220, 30, 30), "phantom_obstacles": (30, 80, 230),
               "unseen_free": (240, 200, 0), "free_off_floor": (200, 0, 200)}
    for kind, mask in comparison.masks.items():
        img[mask] = colours[kind]
    scale = max(1, int(800 / max(given.shape)))
    Image.fromarray(np.flipud(img).repeat(scale, 0).repeat(scale, 1)).save(path)
