"""The plan stage: ``plan(grid, PlanConfig) -> Plan`` (paper Sec. IV), and the Plan record."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from scanbot.errors import PlanError
from scanbot.gridmap import GridMap
from scanbot.plan.clean import Cleaning, clean_map
from scanbot.plan.config import PlanConfig
from scanbot.plan.metrics import evaluate, seen_cells, viewpoint_cells
from scanbot.plan.paths import PathFinder
from scanbot.plan.region import Region, find_region

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): called as long steps advance."""


@dataclass
class Viewpoint:
    x_m: float
    y_m: float
    kind: str  # "cover" | "steiner"


@dataclass
class Plan:
    """A scan plan in the map frame. ``legs[k]`` joins viewpoints k and k+1; (K, 2) metres."""

    method: str
    config: PlanConfig
    viewpoints: list[Viewpoint]
    legs: list[np.ndarray]
    approach: np.ndarray | None = None
    metrics: dict = field(default_factory=dict)
    region: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    map_source: str = ""
    seen: np.ndarray | None = None  # (H, W) bool, region targets seen; not saved in plan.json
    cleaning: Cleaning | None = None  # what map cleaning did (its summary is saved in plan.json)

    @property
    def grid_resolution_m(self) -> float:
        return float(self.region.get("resolution_m", 0.0))

    @property
    def xy_m(self) -> np.ndarray:
        return np.array([[v.x_m, v.y_m] for v in self.viewpoints], dtype=float).reshape(-1, 2)


def region_summary(grid: GridMap, region: Region) -> dict:
    a = grid.resolution_m ** 2
    return {"resolution_m": grid.resolution_m,
            "n_drivable_regions": region.n_regions,
            "target_cells": region.n_region_targets,
            "target_area_m2": region.n_region_targets * a,
            "left_out_target_cells": region.left_out_targets,
            "left_out_area_m2": region.left_out_targets * a,
            "start_xy_m": (None if region.start_cell is None else
                           [round(float(v), 4) for v in grid.cell_to_world(*region.start_cell)]),
            "start_source": region.start_source}


def working_map(grid: GridMap, config: PlanConfig) -> tuple[GridMap, Cleaning | None]:
    """The map a plan is made on: ``grid`` cleaned (config.clean, the default) or as it is."""
    if not config.clean:
        return grid, None
    cleaning = clean_map(grid, config.clean_speck_m, config.clean_sliver_resolved_m, config.scan_range_m,
                         config.robot_radius_m, config.clean_glimpse_share)
    if cleaning.cleaned_cells:
        log.info("map cleaning: %d specks made free, %d free cells dropped", int(cleaning.made_free.sum()),
                 int(cleaning.dropped.sum()))
    return cleaning.grid, cleaning


def stance_obstacles(grid: GridMap, cleaning: Cleaning | None) -> np.ndarray | None:
    """(H, W) bool, what a tripod keeps the robot radius from on a cleaned map: every obstacle cell of
    ``grid`` as given (cleaning frees speckle for sight, never for a stance); None when not cleaned."""
    return None if cleaning is None else grid.occupied


def working_region(grid: GridMap, config: PlanConfig, quiet: bool = False) -> tuple[GridMap, Cleaning | None, Region]:
    """The working map (``working_map``) and its planning region, whose stance cells keep clear of every
    obstacle of ``grid`` as given (cleaning frees speckle for sight, never for the tripod)."""
    work, cleaning = working_map(grid, config)
    try:
        region = find_region(work, config.robot_radius_m, config.start_xy_m, quiet=quiet,
                             obstacles=stance_obstacles(grid, cleaning))
    except PlanError as exc:
        if cleaning is None or not cleaning.dropped.any():
            raise
        raise PlanError(f"{exc} after map cleaning ignored {int(cleaning.dropped.sum())} free cells narrower than "
                        f"{cleaning.sliver_cells * grid.resolution_m:g} m; try --no-clean or a smaller --clean-sliver") from None
    return work, cleaning, region


def raw_coverage(raw: GridMap, config: PlanConfig, xy_m: np.ndarray) -> float | None:
    """Coverage of the target cells of the map as given (before cleaning), with sight on that map."""
    try:
        region = find_region(raw, config.robot_radius_m, config.start_xy_m, quiet=True)
    except PlanError:
        return None
    seen = seen_cells(raw, region.region_targets, viewpoint_cells(raw, xy_m), config.scan_range_m)
    return float(seen.sum() / max(region.n_region_targets, 1))


def finish_plan(grid: GridMap, region: Region, config: PlanConfig, method: str, cells: np.ndarray,
                kinds: list[str], t0: float, stats: dict | None = None, raw: GridMap | None = None,
                cleaning: Cleaning | None = None, seeable: np.ndarray | None = None) -> Plan:
    """Shared tail of every method: A* legs between consecutive viewpoint cells, metrics, the record."""
    finder = PathFinder.for_region(region)
    legs = []
    for a, b in zip(cells[:-1], cells[1:]):
        p = finder.path(tuple(a), tuple(b))
        if p is None:
            raise PlanError(f"no drivable path between viewpoints at cells {tuple(a)} and {tuple(b)}")
        legs.append(p)
    approach = None
    if region.start_cell is not None and len(cells):
        approach = finder.path(region.start_cell, tuple(cells[0]))
    to_m = lambda c: np.stack(grid.cell_to_world(c[:, 0], c[:, 1]), axis=1)  # noqa: E731
    legs_m = [to_m(p) for p in legs]
    xy = to_m(cells) if len(cells) else np.zeros((0, 2))
    planning_time = time.perf_counter() - t0
    metrics, seen = evaluate(grid, region, config, xy, legs_m)
    metrics["planning_time_s"] = planning_time
    metrics["n_steiner"] = sum(k == "steiner" for k in kinds)
    metrics["cleaned_cells"] = cleaning.cleaned_cells if cleaning is not None else 0
    bound = (stats or {}).get("lower_bound")
    metrics["lower_bound"] = bound or None
    metrics["gap"] = (len(cells) / bound - 1.0) if bound else None
    metrics["lower_bound_how"] = (stats or {}).get("lower_bound_how") if bound else None
    if seeable is not None:  # why the rest is unseen: nothing drivable sees it, or only below the min gain
        unseen = region.region_targets & ~seen
        metrics["unseen_unseeable_cells"] = int((unseen & ~seeable).sum())
        metrics["unseen_below_gain_cells"] = int((unseen & seeable).sum())
    changed = cleaning is not None and raw is not None and not np.array_equal(raw.occupancy, grid.occupancy)
    metrics["coverage_raw"] = raw_coverage(raw, config, xy) if changed else metrics["coverage"]
    vps = [Viewpoint(float(x), float(y), k) for (x, y), k in zip(xy, kinds)]
    return Plan(method=method, config=config, viewpoints=vps, legs=legs_m,
                approach=to_m(approach) if approach is not None else None, metrics=metrics,
                region=region_summary(grid, region), stats=stats or {}, map_source=grid.source, seen=seen,
                cleaning=cleaning)


def plan(grid: GridMap, config: PlanConfig = PlanConfig(), progress: Progress | None = None) -> Plan:
    """Plan scans with ``config.method`` (default: the paper's planner) and measure the result with
    the shared metrics. Every method returns viewpoints in visit order; the legs between them are
    A* paths on the inflated grid for all methods alike."""
    from scanbot.plan.methods import METHODS

    t0 = time.perf_counter()
    work, cleaning, region = working_region(grid, config)
    tour = METHODS[config.method](work, region, config, progress)
    result = finish_plan(work, region, config, config.method, tour.cells, tour.kinds, t0, tour.stats,
                         raw=grid, cleaning=cleaning, seeable=tour.seeable)
    log.info("plan (%s): %d viewpoints (%d Steiner), coverage %.4f, %.1f s", config.method,
             len(tour.cells), result.metrics["n_steiner"], result.metrics["coverage"],
             result.metrics["planning_time_s"])
    return result
