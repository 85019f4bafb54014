"""contour: contour-line coverage (CLCPP, Bormann et al. 2018): offset tracks that follow the walls.

Track k runs along the iso-line of clearance ``max(robot_radius, lane / 2) + k * lane`` inside the
drivable region (marching squares, from contourpy, which matplotlib already brings). Tracks are
walked outermost first, each from the end nearest to the robot, linked by A* legs; the path is cut
into viewpoints every ``max_hop_m``.
"""

from __future__ import annotations

import contourpy
import numpy as np

from scanbot.gridmap import GridMap
from scanbot.plan.config import PlanConfig
from scanbot.plan.methods.base import Tour, cut_path, join_paths
from scanbot.plan.paths import PathFinder
from scanbot.plan.region import Region


def offset_tracks(region: Region, first_m: float, lane_m: float) -> list[list[np.ndarray]]:
    """Per level (outer to inner), the tracks as polylines of drivable cells (K, 2) int."""
    z = np.where(region.drivable, region.clearance_m, -1.0)
    gen = contourpy.contour_generator(z=z, name="serial")
    levels = []
    level = first_m
    while level <= z.max():
        tracks = []
        for line in gen.lines(level):
            pts = np.rint(line).astype(np.int64)
            ok = region.drivable[pts[:, 1], pts[:, 0]]
            # split where the rounded line leaves the drivable cells
            breaks = np.flatnonzero(np.diff(ok.astype(np.int8)) != 0) + 1
            for run in np.split(np.arange(len(pts)), breaks):
                if len(run) >= 2 and ok[run[0]]:
                    p = pts[run]
                    keep = np.concatenate([[True], (np.diff(p, axis=0) != 0).any(axis=1)])
                    tracks.append(p[keep])
        if tracks:
            levels.append(tracks)
        level += lane_m
    return levels


def plan_contour(grid: GridMap, region: Region, config: PlanConfig, progress=None) -> Tour:
    lane = config.lane_spacing_m or config.scan_range_m
    levels = offset_tracks(region, max(config.robot_radius_m, lane / 2), lane)
    finder = PathFinder.for_region(region)
    here = np.array(region.start_cell) if region.start_cell is not None else None
    pieces = []
    for tracks in levels:
        todo = list(tracks)
        while todo:
            if here is None:
                i, flip = 0, False
            else:
                d0 = [np.hypot(*(t[0] - here)) for t in todo]
                d1 = [np.hypot(*(t[-1] - here)) for t in todo]
                i = int(np.argmin(np.minimum(d0, d1)))
                flip = d1[i] < d0[i]
            t = todo.pop(i)
            pieces.append(t[::-1] if flip else t)
            here = pieces[-1][-1]
    path = join_paths(finder, pieces)
    if len(path) == 0:  # no track fits: one scan at the most open cell
        k = np.argmax(np.where(region.stance, region.clearance_m, -1))
        path = np.array([[k % grid.shape[1], k // grid.shape[1]]], dtype=np.int64)
    vps = cut_path(path, config.max_hop_m / grid.resolution_m, region.stance)
    return Tour(vps, ["cover"] * len(vps),
                {"tracks": sum(len(t) for t in levels), "levels": len(levels),
                 "coverage_path_m": float(np.hypot(*np.diff(path, axis=0).T).sum() * grid.resolution_m)})
