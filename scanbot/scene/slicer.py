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
from scipy import ndimage

from scanbot.scene.scene import Scene, SceneError
from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap
from scanbot.scene.config import SliceConfig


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
    from scanbot.scene.raster import floor_below, rasterise_band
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
    rasterise_band(tris, z_lo, z_hi, occupied)
    top_z = np.full((h, w), -np.inf)
    top_up = np.zeros((h, w), np.bool_)
    floor_below(tris, z_lo, math.cos(math.radians(30)), top_z, top_up)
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
