"""The metrics of a plan, one function for every method (coverage, hops, path, scan time)."""

from __future__ import annotations

import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.hop import HopRule
from scanbot.plan.config import PlanConfig
from scanbot.plan.region import Region
from scanbot.plan.visibility import VisibilityKernel, segment_clear


def viewpoint_cells(grid: GridMap, xy_m: np.ndarray) -> np.ndarray:
    """(V, 2) metres -> (V, 2) int cells (ix, iy) that contain them. A viewpoint sees from its cell's centre."""
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    ix, iy = grid.world_to_cell(xy_m[:, 0], xy_m[:, 1])
    return np.stack([ix, iy], axis=1)


def seen_cells(grid: GridMap, targets: np.ndarray, cells: np.ndarray, scan_range_m: float) -> np.ndarray:
    """(H, W) bool, the target cells seen from at least one viewpoint cell (cells outside the map see nothing)."""
    inside = grid.contains(cells[:, 0], cells[:, 1]) if len(cells) else np.zeros(0, bool)
    cells = cells[inside]
    seen = np.zeros(grid.occupancy.size, dtype=bool)
    if len(cells):
        kernel = VisibilityKernel(grid.free, targets, scan_range_m / grid.resolution_m)
        seen[kernel.seen(cells[:, 0], cells[:, 1])] = True
    return seen.reshape(grid.shape)


def hop_violations(grid: GridMap, cells: np.ndarray, max_hop_m: float) -> list[int]:
    """Visit-order indices k >= 1 with no earlier viewpoint within max hop and in line of sight (plan/hop.py)."""
    return HopRule.of_grid(grid, max_hop_m).violations(cells)


def leg_collisions(grid: GridMap, drivable: np.ndarray, legs_m: list[np.ndarray]) -> list[int]:
    """Indices of legs with a segment that leaves the drivable (inflated free) space. With the region's
    stance cells for ``drivable``: the legs that pass within the robot radius of an obstacle of the map as
    given (speckle that cleaning freed, where no path keeps clear of it)."""
    bad = []
    for k, leg in enumerate(legs_m):
        c = viewpoint_cells(grid, leg)
        if len(c) == 0 or not grid.contains(c[:, 0], c[:, 1]).all():
            bad.append(k)
            continue
        if not all(segment_clear(drivable, *c[i], *c[i + 1]) for i in range(len(c) - 1)) or \
                not drivable[c[0, 1], c[0, 0]]:
            bad.append(k)
    return bad


def path_length_m(legs_m: list[np.ndarray]) -> float:
    return float(sum(np.hypot(*np.diff(np.asarray(p, float), axis=0).T).sum() for p in legs_m if len(p) > 1))


def evaluate(grid: GridMap, region: Region, config: PlanConfig, viewpoints_xy_m: np.ndarray,
             legs_m: list[np.ndarray]) -> tuple[dict, np.ndarray]:
    """Metrics of a plan and the (H, W) mask of the region targets it sees.

    viewpoints_xy_m : (V, 2) map-frame metres in visit order. legs_m : V-1 polylines (K, 2) metres,
    leg k from viewpoint k to k+1.
    """
    cells = viewpoint_cells(grid, viewpoints_xy_m)
    seen = seen_cells(grid, region.region_targets, cells, config.scan_range_m)
    seen_all = seen_cells(grid, region.targets, cells, config.scan_range_m) if region.left_out_targets else seen
    n_t = max(region.n_region_targets, 1)
    inside = grid.contains(cells[:, 0], cells[:, 1]) if len(cells) else np.zeros(0, bool)
    on_drive = np.zeros(len(cells), dtype=bool)
    on_drive[inside] = region.drivable[cells[inside, 1], cells[inside, 0]]
    on_stance = np.zeros(len(cells), dtype=bool)
    on_stance[inside] = region.stance[cells[inside, 1], cells[inside, 0]]
    length = path_length_m(legs_m)
    n = len(cells)
    metrics = {
        "coverage": float(seen.sum() / n_t),
        "coverage_of_map": float(seen_all.sum() / max(int(region.targets.sum()), 1)),
        "n_viewpoints": int(n),
        "path_length_m": length,
        "est_scan_time_s": float(n * config.capture_time_s + length / config.speed_mps),
        "hop_violations": len(hop_violations(grid, cells, config.max_hop_m)),
        "leg_collisions": len(leg_collisions(grid, region.drivable, legs_m)),
        "unreachable_viewpoints": int((~on_drive).sum()),
        "viewpoints_near_obstacles": int((on_drive & ~on_stance).sum()),
        # the legs (indices) that pass within the robot radius of an obstacle of the map as given: speckle
        # that cleaning freed where no path keeps clear of it (a speck in a doorway)
        "legs_past_obstacles": (leg_collisions(grid, region.stance, legs_m)
                                if region.stance is not region.drivable else []),
        "target_cells": int(region.n_region_targets),
        "seen_cells": int(seen.sum()),
    }
    return metrics, seen


def seeable_targets(truth: GridMap, config: PlanConfig) -> np.ndarray:
    """(H, W) bool: the region targets of ``truth`` (the plan's robot radius and start) that some position
    the robot can reach (drivable cells on a 0.1 m lattice) sees within the scan range: floor that no such
    position sees is no target of a plan judged on the truth."""
    from scanbot.plan.region import find_region

    region = find_region(truth, config.robot_radius_m, config.start_xy_m, quiet=True)
    s = max(1, int(round(0.1 / truth.resolution_m)))
    lattice = np.zeros_like(region.drivable)
    lattice[::s, ::s] = region.drivable[::s, ::s]
    iy, ix = np.nonzero(lattice)
    return seen_cells(truth, region.region_targets, np.stack([ix, iy], axis=1), config.scan_range_m)


def judge_on_truth(truth: GridMap, config: PlanConfig, viewpoints_xy_m: np.ndarray,
                   legs_m: list[np.ndarray], sight: GridMap | None = None) -> dict:
    """A plan made on a robot's map, judged on the true floor (``truth``, the same map frame): the
    coverage of the truth's region targets, the hop pairs the truth blocks (both with sight on
    ``sight``, default the truth: e.g. the truth without its desks, which a camera sees over), the
    viewpoints within the robot radius of a true obstacle (or off the true floor) and the legs that
    leave the truth's drivable cells."""
    from scanbot.plan.region import find_region

    sight = truth if sight is None else sight
    region = find_region(truth, config.robot_radius_m, config.start_xy_m, quiet=True)
    cells = viewpoint_cells(truth, viewpoints_xy_m)
    inside = truth.contains(cells[:, 0], cells[:, 1]) if len(cells) else np.zeros(0, bool)
    seen = seen_cells(sight, region.region_targets, cells, config.scan_range_m)
    on = np.zeros(len(cells), dtype=bool)
    on[inside] = region.reachable[cells[inside, 1], cells[inside, 0]]
    return {"true_target_m2": region.n_region_targets * truth.resolution_m ** 2,
            "true_coverage": float(seen.sum() / max(region.n_region_targets, 1)),
            "true_hop_violations": len(hop_violations(sight, cells, config.max_hop_m)),
            "true_viewpoint_collisions": int((~on).sum()),
            "true_leg_collisions": len(leg_collisions(truth, region.reachable, legs_m))}


def coverage_shortfall(plan) -> str | None:
    """Why a plan ends below its coverage target, in one line (None when it meets it)."""
    m, c = plan.metrics, plan.config
    if m["coverage"] >= c.coverage - 1e-12:
        return None
    a = plan.grid_resolution_m ** 2
    parts = []
    if m.get("unseen_unseeable_cells") is not None:
        parts.append(f"{m['unseen_unseeable_cells'] * a:.1f} m2 no drivable position can see within "
                     f"{c.scan_range_m:g} m")
        parts.append(f"{m['unseen_below_gain_cells'] * a:.1f} m2 only in pieces below the minimum gain of "
                     f"{c.min_gain_m2:g} m2 per scan" if c.min_gain_m2 > 0 else
                     f"{m['unseen_below_gain_cells'] * a:.1f} m2 that a drivable position sees but the plan does not")
    return (f"coverage {100 * m['coverage']:.2f} % is below the target {100 * c.coverage:g} %"
            + (": of the rest, " + ", ".join(parts) if parts else f": {plan.stats.get('cover_stop', '')}"))
