"""Which part of the map a plan covers: clearance, reachable cells, target cells, the planning region.

Definitions (fixed in DEVELOPERS.md, restated in docs/formats.md):

* reachable: a free cell whose clearance (distance between its centre and the centre of the nearest
  non-free cell; cells outside the image count as non-free) is at least the robot radius.
* target: a free cell in an 8-connected free component that holds at least one reachable cell.
* region: the robot can only drive inside one 4-connected component of reachable cells (A* does not
  cut corners, so diagonal-only links are no links). The region is the component of the start
  (``--start``, or else ``default_start``: where a SLAM robot started, or the largest region). Its targets are the target cells of the free components
  that the region touches; every other target is "left out" and reported.
* stance: the drivable cells where the tripod may stand, clear by the robot radius of every obstacle
  cell of the map *as given* (``obstacles``): map cleaning may free a table leg for sight, never for a
  stance. Legs prefer these cells too and leave them only where no other path exists (plan/paths.py).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from scanbot.errors import PlanError
from scanbot.gridmap import GridMap

log = logging.getLogger(__name__)

EIGHT = np.ones((3, 3), dtype=bool)
FOUR = ndimage.generate_binary_structure(2, 1)


def clearance_m(grid: GridMap) -> np.ndarray:
    """(H, W) float, metres from each free cell's centre to the nearest non-free cell centre (0 off free)."""
    padded = np.pad(grid.free, 1, constant_values=False)
    return ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * grid.resolution_m


def reachable_cells(grid: GridMap, robot_radius_m: float, clearance: np.ndarray | None = None) -> np.ndarray:
    clearance = clearance_m(grid) if clearance is None else clearance
    # a tiny tolerance so that a radius of exactly k cells admits the cells k cells from a wall
    return grid.free & (clearance >= robot_radius_m - 1e-9)


def target_cells(grid: GridMap, reachable: np.ndarray) -> np.ndarray:
    """Free cells of 8-connected free components that hold at least one reachable cell."""
    labels, _ = ndimage.label(grid.free, structure=EIGHT)
    keep = np.unique(labels[reachable])
    keep = keep[keep > 0]
    return np.isin(labels, keep)


@dataclass(frozen=True)
class Region:
    """The part of a map one plan covers. All masks are (H, W) bool in grid order."""

    clearance_m: np.ndarray
    reachable: np.ndarray       # every reachable cell of the map
    targets: np.ndarray         # every target cell of the map (the fixed definition)
    drivable: np.ndarray        # reachable cells of the planning region (the robot's inflated free space)
    stance: np.ndarray          # drivable cells clear of the input map's obstacles by the robot radius
    region_targets: np.ndarray  # target cells the plan must see
    start_cell: tuple[int, int] | None
    n_regions: int
    left_out_targets: int
    start_source: str = "given"  # "given" (--start), "map origin" (nearest (0, 0)), "largest open area"

    @property
    def n_region_targets(self) -> int:
        return int(self.region_targets.sum())


def find_region(grid: GridMap, robot_radius_m: float, start_xy_m: tuple[float, float] | None,
                quiet: bool = False, obstacles: np.ndarray | None = None) -> Region:
    """Pick the region to plan. Raises PlanError for an empty free space or a bad start.
    ``quiet``: no warnings (for a second look at a map already planned). ``obstacles``: (H, W) bool,
    the obstacle cells of the map as given, when ``grid`` is its cleaned version (default: ``grid``'s)."""
    if not grid.free.any():
        raise PlanError(f"map {grid.source or '(in memory)'} has no free cells: nothing to scan")
    clr = clearance_m(grid)
    reach = reachable_cells(grid, robot_radius_m, clr)
    if not reach.any():
        raise PlanError(f"no free cell has {robot_radius_m} m of clearance (largest is "
                        f"{clr.max():.2f} m): lower --robot-radius or check the map")
    targets = target_cells(grid, reach)
    labels, n_regions = ndimage.label(reach, structure=FOUR)
    free_lab, _ = ndimage.label(grid.free, structure=EIGHT)

    start_cell = None
    if start_xy_m is not None:
        ix, iy = (int(v) for v in grid.world_to_cell(*start_xy_m))
        x, y = start_xy_m
        if not grid.contains(ix, iy):
            raise PlanError(f"start ({x:g}, {y:g}) lies outside the map")
        if grid.occupied[iy, ix]:
            raise PlanError(f"start ({x:g}, {y:g}) lies inside an obstacle")
        if grid.unknown[iy, ix]:
            raise PlanError(f"start ({x:g}, {y:g}) lies in unknown space")
        if not reach[iy, ix]:
            # snap to the nearest reachable cell of the same free component, as a robot would back off
            same = reach & (free_lab == free_lab[iy, ix])
            if not same.any():
                raise PlanError(f"start ({x:g}, {y:g}) is in a free area too narrow for a robot of "
                                f"radius {robot_radius_m} m")
            cy, cx = np.nonzero(same)
            k = int(np.argmin((cx - ix) ** 2 + (cy - iy) ** 2))
            d = float(np.hypot(cx[k] - ix, cy[k] - iy)) * grid.resolution_m
            (log.debug if quiet else log.warning)(
                "start (%g, %g) is %.2f m from a wall, closer than the robot radius; starting from the "
                "nearest reachable cell, %.2f m away", x, y, clr[iy, ix], d)
            ix, iy = int(cx[k]), int(cy[k])
        start_cell = (ix, iy)
        region_label = labels[iy, ix]
    else:
        start_cell, region_label, source = default_start(grid, reach, labels, free_lab, clr)
    drivable = labels == region_label
    stance = drivable
    if obstacles is not None and (obstacles & grid.free).any():
        stance = drivable & (ndimage.distance_transform_edt(~obstacles) * grid.resolution_m >= robot_radius_m - 1e-9)
        if not stance.any():
            raise PlanError(f"no drivable cell is {robot_radius_m} m clear of the obstacles of the map as given "
                            "(map cleaning freed them for sight only): check the map or try --no-clean")

    touched = np.unique(free_lab[drivable])
    region_targets = np.isin(free_lab, touched[touched > 0]) & targets
    left_out = int((targets & ~region_targets).sum())
    if n_regions > 1 and not quiet:  # a warning only when targets are really left out
        (log.warning if left_out else log.info)(
            "map has %d separate drivable regions for a robot of radius %g m; planning the one of the start "
            "(%s: %.1f m2 of targets), leaving out %.1f m2 of targets elsewhere", n_regions, robot_radius_m,
            "--start" if start_xy_m is not None else source, region_targets.sum() * grid.resolution_m ** 2,
            left_out * grid.resolution_m ** 2)
    return Region(clearance_m=clr, reachable=reach, targets=targets, drivable=drivable, stance=stance,
                  region_targets=region_targets, start_cell=start_cell, n_regions=int(n_regions),
                  left_out_targets=left_out, start_source="given" if start_xy_m is not None else source)


def default_start(grid: GridMap, reach: np.ndarray, labels: np.ndarray, free_lab: np.ndarray,
                  clearance: np.ndarray) -> tuple[tuple[int, int], int, str]:
    """Where a robot starts when no --start is given: ((ix, iy), region label, why).

    A robot that built the map with SLAM started at the map frame's (0, 0). If that point lies in a
    free cell, the start is the nearest reachable cell of the same free component, provided its drivable
    region holds at least half the drivable area of the largest region (so never a patch in a spray
    fan). Otherwise the start is the cell of largest clearance in the largest drivable region.
    labels: the drivable regions (4-connected reachable cells); free_lab: the 8-connected free components.
    """
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    largest = int(np.argmax(sizes))
    ix, iy = (int(v) for v in grid.world_to_cell(0.0, 0.0))
    if grid.contains(ix, iy) and grid.free[iy, ix]:
        same = reach & (free_lab == free_lab[iy, ix])
        if same.any():
            cy, cx = np.nonzero(same)
            k = int(np.argmin((cx - ix) ** 2 + (cy - iy) ** 2))
            lab = int(labels[cy[k], cx[k]])
            if sizes[lab] >= 0.5 * sizes[largest]:
                return (int(cx[k]), int(cy[k])), lab, "map origin"
    masked = np.where(labels == largest, clearance, -1.0)
    cy, cx = np.unravel_index(int(np.argmax(masked)), masked.shape)
    return (int(cx), int(cy)), largest, "largest open area"
