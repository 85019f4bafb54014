"""The gaps a run really left (docs/formats.md, "Gaps"): what the reconstruction did not deliver of what
the plan promised.

* **Registration gaps**, from the recon's final graph: scans not connected to scan 0, the components of
  scans connected among themselves but not to scan 0, and the pairs within the hop limit that failed.
* **Coverage gaps**, from the fused mesh against the map the plan was made on: a target cell is
  *reconstructed* when the mesh has surface over it (a vertex between the floor and ``CEILING_MARGIN_M``
  under the ceiling: the floor, or the furniture standing there), or when furniture the mesh shows closes
  it in (``closed_in``: a tall cabinet's footprint, whose top no camera below it sees); the
  unreconstructed target cells form regions,
  and a region smaller than the plan's minimum gain is not worth a scan. A *wall hole* is a run of wall
  cells (occupied cells beside target cells) with no mesh surface at wall height beside them, longer
  than ``WALL_HOLE_MIN_M``.

``find_gaps`` works on what the run wrote (plan.json, registration.json, poses.json, mesh.ply), so that
``scanbot replan`` and the report see the same gaps.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy import ndimage

from scanbot import formats
from scanbot.errors import ScanbotError

log = logging.getLogger(__name__)

GAPS_FORMAT = "scanbot.gaps/1"
CEILING_MARGIN_M = 0.2
"""Mesh surface from the floor up to this far under the ceiling reconstructs the cell under it (the
floor, or furniture standing there); the ceiling itself, above every cell, does not."""
OBSTACLE_SPAN_M = 0.5
"""A cell whose mesh surface between 0.3 m and 1.6 m above the floor spans at least this much height
holds an obstacle (furniture the map may not show): sight does not pass it, the robot does not drive there."""
DEGENERATE_OVERLAP = 0.5
"""A failed hop pair whose geometry is degenerate although it shares at least this overlap (of the smaller
cloud) fails for its surfaces, not its distance: closer scans of them cannot help."""
BLIND_SHARE = 0.25
"""A scan whose cloud holds less than this share of the median scan's points saw almost nothing (it
stood inside or against something): linking it again cannot help."""
WALL_BAND_M = (0.3, 1.6)
"""Heights at which a wall the map draws must have surface."""
WALL_HOLE_MIN_M = 0.5
"""A run of wall cells without surface shorter than this is not a hole (doors are free cells, not walls)."""
FURNITURE_RGB = (0.80, 0.68, 0.50)


@dataclass
class Gaps:
    grid: object                     # the working map (GridMap) the plan was made on
    targets: np.ndarray              # (H, W) bool, the plan's region target cells
    reconstructed: np.ndarray        # (H, W) bool, target cells with mesh surface over them, or closed in
    regions: list[dict] = field(default_factory=list)      # unreconstructed target regions worth a scan
    uncovered: np.ndarray | None = None  # (H, W) bool, the cells of those regions
    wall_cells: np.ndarray | None = None
    wall_holes: list[dict] = field(default_factory=list)
    hole_cells: np.ndarray | None = None
    components: list[list[str]] = field(default_factory=list)   # [main, others...] by scan id
    unconnected: list[str] = field(default_factory=list)
    failed_hop_pairs: list[dict] = field(default_factory=list)
    floor_z_m: float = 0.0
    min_area_m2: float = 0.0
    ceiling_z_m: float | None = None
    obstacles: np.ndarray | None = None  # (H, W) bool, target cells the mesh shows an obstacle on
    closed_in: np.ndarray | None = None  # (H, W) bool, target cells those obstacles close in (closed_in)
    blind: list[str] = field(default_factory=list)
    coverage_target: float = 1.0     # the plan's: the share of target cells the model must reconstruct
    scan_xy: np.ndarray | None = None  # (N, 2) where each scan was taken, as recon estimated it (poses.json)
    given_obstacles: np.ndarray | None = None  # (H, W) bool, what a stance keeps clear of (planner.stance_obstacles)
    surface: np.ndarray | None = None  # (H, W) bool, every cell with mesh surface over it, or closed in (not only targets)

    @property
    def clean(self) -> bool:
        """Nothing left to fix: every scan connected, every hop pair held, no hole in a wall, and the
        plan's coverage target reconstructed (regions within its slack may stay, as the plan left them)."""
        return not (self.wall_holes or self.unconnected or self.failed_hop_pairs) and \
            self.coverage >= self.coverage_target - 1e-12

    @property
    def coverage(self) -> float:
        return float((self.reconstructed & self.targets).sum() / max(int(self.targets.sum()), 1))

    def to_json(self) -> dict:
        a = self.grid.resolution_m ** 2
        return {"format": GAPS_FORMAT, "clean": self.clean,
                "registration": {"components": [{"scans": c, "main": k == 0} for k, c in enumerate(self.components)],
                                 "unconnected": self.unconnected, "failed_hop_pairs": self.failed_hop_pairs,
                                 "blind_scans": self.blind},
                "coverage": {"target_cells": int(self.targets.sum()),
                             "reconstructed_cells": int((self.reconstructed & self.targets).sum()),
                             "reconstructed_share": round(self.coverage, 5),
                             "target_share": self.coverage_target,
                             "unreconstructed_area_m2": round(float((self.targets & ~self.reconstructed).sum()) * a, 3),
                             "min_area_m2": self.min_area_m2, "regions": self.regions,
                             "obstacle_cells": int(self.obstacles.sum()) if self.obstacles is not None else 0,
                             "closed_in_cells": int(self.closed_in.sum()) if self.closed_in is not None else 0},
                "walls": {"wall_cells": int(self.wall_cells.sum()) if self.wall_cells is not None else 0,
                          "min_length_m": WALL_HOLE_MIN_M, "holes": self.wall_holes},
                "floor_z_m": round(self.floor_z_m, 4),
                "ceiling_z_m": None if self.ceiling_z_m is None else round(self.ceiling_z_m, 4)}


def _components(ids: list[str], pairs: list[dict]) -> list[list[str]]:
    """Scans joined by kept pairs: the component of scan 0 first, then the others by size."""
    parent = list(range(len(ids)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a
    index = {s: k for k, s in enumerate(ids)}
    for p in pairs:
        if p["accepted"] and not p.get("pruned") and p["source_id"] in index and p["target_id"] in index:
            parent[find(index[p["source_id"]])] = find(index[p["target_id"]])
    groups: dict[int, list[str]] = {}
    for k, s in enumerate(ids):
        groups.setdefault(find(k), []).append(s)
    main = groups.pop(find(0)) if ids else []
    return [main] + sorted(groups.values(), key=lambda g: (-len(g), g))


def _regions(grid, mask: np.ndarray, min_cells: int) -> list[tuple[dict, np.ndarray]]:
    lab, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    out = []
    for k in range(1, n + 1):
        cells = lab == k
        m = int(cells.sum())
        if m < min_cells:
            continue
        iy, ix = np.nonzero(cells)
        x, y = grid.cell_to_world(ix, iy)
        out.append(({"cells": m, "area_m2": round(m * grid.resolution_m ** 2, 3),
                     "centre_xy_m": [round(float(x.mean()), 3), round(float(y.mean()), 3)],
                     "bbox_xy_m": [round(float(x.min()), 3), round(float(y.min()), 3),
                                   round(float(x.max()), 3), round(float(y.max()), 3)]}, cells))
    return out


def find_gaps(plan_doc: dict, registration: dict, poses_doc: dict, mesh_vertices: np.ndarray) -> Gaps:
    """The gaps of a run (module docstring). ``mesh_vertices`` (N, 3) in the map frame."""
    from scanbot.gridmap import load_map
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.planner import stance_obstacles, working_region

    if not plan_doc.get("map"):
        raise ScanbotError("the plan names no map: gaps are measured against the map the plan was made on")
    config = PlanConfig.from_dict(plan_doc["params"])
    given = load_map(plan_doc["map"])
    grid, cleaning, region = working_region(given, config)
    targets = region.region_targets
    h, w = grid.shape
    res = grid.resolution_m
    v = np.asarray(mesh_vertices, dtype=float).reshape(-1, 3)
    ids = [s["id"] for s in poses_doc["scans"]]
    cam_z = [s["world_from_cam"][2][3] for s in poses_doc["scans"] if s.get("connected")]
    camera = float(np.median(cam_z)) if cam_z else 1.5
    floor_z = _floor_height(v, camera)
    ceiling = _ceiling_height(v, camera)
    ix, iy = grid.world_to_cell(v[:, 0], v[:, 1]) if len(v) else (np.zeros(0, int), np.zeros(0, int))
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    z = v[:, 2] - floor_z
    top = np.inf if ceiling is None else ceiling - floor_z - CEILING_MARGIN_M
    low = inside & (z > -0.1) & (z < top)
    surface = np.zeros((h, w), dtype=bool)
    surface[iy[low], ix[low]] = True
    # obstacles: surface spanning OBSTACLE_SPAN_M of height in the furniture band, on target cells
    band_o = inside & (z > 0.3) & (z < 1.6)
    zmin = np.full(h * w, np.inf)
    zmax = np.full(h * w, -np.inf)
    flat = iy[band_o] * w + ix[band_o]
    np.minimum.at(zmin, flat, z[band_o])
    np.maximum.at(zmax, flat, z[band_o])
    obstacles = ((zmax - zmin) >= OBSTACLE_SPAN_M).reshape(h, w) & targets
    inside_furniture = closed_in(grid, targets, obstacles, config.robot_radius_m)
    # one cell of slack: a mesh vertex every 2.5 cm leaves single 5 cm cells empty at random
    reconstructed = ndimage.binary_closing(surface, structure=np.ones((3, 3), bool)) | surface | inside_furniture
    min_cells = max(1, int(np.ceil(config.min_gain_m2 / res ** 2)))
    found = _regions(grid, targets & ~reconstructed, min_cells)
    uncovered = np.zeros((h, w), dtype=bool)
    for _, cells in found:
        uncovered |= cells
    # walls: occupied cells beside target cells need surface at wall height next to them
    walls = grid.occupied & ndimage.binary_dilation(targets, structure=np.ones((3, 3), bool))
    band = inside & (z > WALL_BAND_M[0]) & (z < WALL_BAND_M[1])
    wall_surface = np.zeros((h, w), dtype=bool)
    wall_surface[iy[band], ix[band]] = True
    wall_surface = ndimage.binary_dilation(wall_surface, structure=np.ones((3, 3), bool), iterations=2)
    holes = _regions(grid, walls & ~wall_surface, max(1, int(np.ceil(WALL_HOLE_MIN_M / res))))
    hole_cells = np.zeros((h, w), dtype=bool)
    for _, cells in holes:
        hole_cells |= cells
    verdict = registration.get("verdict", {})
    comps = _components(ids, registration.get("pairs", []))
    pts = {k: n for k, n in (registration.get("points_per_scan") or {}).items() if n is not None}
    med = float(np.median(list(pts.values()))) if pts else 0.0
    blind = [i for i in ids if i in pts and pts[i] < BLIND_SHARE * med]
    # a failed pair that geometry could not pin down (and features or texture did not) although the two
    # scans share most of their surface: closer scans of the same blank surfaces would be degenerate too
    # (a pair that shares little may just need a closer partner)
    degenerate = {(p["source_id"], p["target_id"]) for p in registration.get("pairs", [])
                  if not p["accepted"] and p.get("degenerate_directions", 0) > 0
                  and p.get("overlap", 0.0) >= DEGENERATE_OVERLAP}
    failed = [{**f, "degenerate": (f["source"], f["target"]) in degenerate}
              for f in verdict.get("hop_pairs_rejected", [])]
    return Gaps(grid=grid, given_obstacles=stance_obstacles(given, cleaning), surface=reconstructed, targets=targets, reconstructed=reconstructed & targets,
                regions=[r for r, _ in found], uncovered=uncovered, wall_cells=walls,
                wall_holes=[{"cells": r["cells"], "length_m": round(r["cells"] * res, 3), "centre_xy_m": r["centre_xy_m"],
                             "bbox_xy_m": r["bbox_xy_m"]} for r, _ in holes], hole_cells=hole_cells,
                components=comps, unconnected=list(verdict.get("not_connected", [])),
                failed_hop_pairs=failed, floor_z_m=floor_z,
                min_area_m2=config.min_gain_m2, ceiling_z_m=ceiling, obstacles=obstacles,
                closed_in=inside_furniture, blind=blind,
                coverage_target=config.coverage,
                scan_xy=np.array([np.asarray(s["world_from_cam"], dtype=float)[:2, 3] for s in poses_doc["scans"]],
                                 dtype=float).reshape(-1, 2))


def closed_in(grid, targets: np.ndarray, obstacles: np.ndarray, robot_radius_m: float) -> np.ndarray:
    """(H, W) bool: the target cells that ``obstacles`` (furniture the mesh shows, which the map may not)
    close in; the obstacle cells themselves are left out (they have surface).

    The rule is the target-cell definition itself (docs/formats.md, "Cells") on the map as the
    reconstruction found it: a cell whose free component holds no reachable cell once the obstacles are
    drawn in is no target there, because no robot position reaches it and none sees into it. A tall
    cabinet's footprint is such a cell: the mesh has no surface over it (its top is above every camera),
    and the cabinet standing there is what a scan of it would show. A room whose door furniture blocks
    stays a target: its floor holds reachable cells. The obstacles are drawn in grown by one cell, so
    that a side or a corner missing a vertex still seals; a cell counts when it touches no cell that is
    still a target (it is inside the furniture, not beside it)."""
    from scanbot.gridmap import OCCUPIED
    from scanbot.plan.region import reachable_cells, target_cells
    if not obstacles.any():
        return np.zeros_like(targets)
    sealed = ndimage.binary_dilation(obstacles, structure=np.ones((3, 3), bool))
    occ = grid.occupancy.copy()
    occ[sealed] = OCCUPIED
    found = replace(grid, occupancy=occ)
    still = target_cells(found, reachable_cells(found, robot_radius_m))
    beside = ndimage.binary_dilation(still, structure=np.ones((3, 3), bool))
    return targets & ~obstacles & ~beside


def _floor_height(v: np.ndarray, camera_z: float) -> float:
    """The floor: the most common height of the mesh below the cameras (0 when there is none)."""
    below = v[v[:, 2] < camera_z - 0.5, 2] if len(v) else np.zeros(0)
    if len(below) < 100:
        return 0.0
    hist, edges = np.histogram(below, bins=np.arange(below.min(), below.max() + 0.02, 0.02))
    k = int(np.argmax(hist))
    return float(0.5 * (edges[k] + edges[k + 1]))


def _ceiling_height(v: np.ndarray, camera_z: float) -> float | None:
    """The ceiling: the most common height of the mesh 0.3 m or more above the cameras (None: open)."""
    above = v[v[:, 2] > camera_z + 0.3, 2] if len(v) else np.zeros(0)
    if len(above) < 1000:
        return None
    hist, edges = np.histogram(above, bins=np.arange(above.min(), above.max() + 0.02, 0.02))
    k = int(np.argmax(hist))
    return float(0.5 * (edges[k] + edges[k + 1]))


def gaps_of_run(run: Path) -> Gaps:
    """The gaps of a run folder's last reconstruction (plan, registration, poses, mesh)."""
    import open3d as o3d

    rec, plan_dir = run / formats.RUN_RECON, run / formats.RUN_PLAN
    for p in (plan_dir / formats.PLAN_JSON, rec / formats.REGISTRATION_JSON, rec / formats.POSES_JSON):
        if not p.is_file():
            raise ScanbotError(f"{run} has no {p.relative_to(run)}: run plan-and-scan first")
    mesh = rec / formats.MESH_PLY
    verts = np.asarray(o3d.io.read_triangle_mesh(str(mesh)).vertices) if mesh.is_file() else np.zeros((0, 3))
    return find_gaps(formats.read_plan(plan_dir), formats.read_registration(rec),
                     formats.read_poses(rec / formats.POSES_JSON), verts)


def _furniture(gaps: Gaps) -> np.ndarray:
    """What the picture draws as furniture: the obstacles more than two cells from a wall of the map (a
    wall's own surface stands in the cells beside it), and what they close in."""
    out = np.zeros(gaps.targets.shape, dtype=bool)
    if gaps.obstacles is not None:
        near_wall = ndimage.binary_dilation(gaps.grid.occupied, structure=np.ones((3, 3), bool), iterations=2)
        out |= gaps.obstacles & ~near_wall
    if gaps.closed_in is not None:
        out |= gaps.closed_in
    return out


def gaps_png(gaps: Gaps, poses_doc: dict | None, path: Path, title: str = "gaps") -> Path:
    """The gaps over the map: reconstructed target cells green, furniture the map does not show (and what
    it closes in) tan, unreconstructed regions red, wall holes magenta, scans black (connected) or hollow
    red (not), failed hop pairs dashed red."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scanbot.plan.figure import draw_map, map_rgb
    img = map_rgb(gaps.grid)
    img[gaps.reconstructed] = (0.72, 0.90, 0.72)
    furniture = _furniture(gaps)
    img[furniture] = FURNITURE_RGB
    img[gaps.targets & ~gaps.reconstructed] = (1.0, 0.85, 0.85)
    if gaps.uncovered is not None:
        img[gaps.uncovered] = (0.9, 0.2, 0.2)
    if gaps.hole_cells is not None:
        img[gaps.hole_cells] = (0.85, 0.1, 0.85)
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    draw_map(ax, gaps.grid, img)
    if poses_doc is not None:
        xy = {s["id"]: np.asarray(s["world_from_cam"])[:2, 3] for s in poses_doc["scans"]}
        for p in gaps.failed_hop_pairs:
            if p["source"] in xy and p["target"] in xy:
                a, b = xy[p["source"]], xy[p["target"]]
                ax.plot([a[0], b[0]], [a[1], b[1]], "--", color="red", lw=1.2)
        ok = np.array([xy[s] for s in xy if s not in gaps.unconnected]).reshape(-1, 2)
        bad = np.array([xy[s] for s in gaps.unconnected if s in xy]).reshape(-1, 2)
        ax.scatter(ok[:, 0], ok[:, 1], s=12, c="k", zorder=3, label="scan (connected)")
        if len(bad):
            ax.scatter(bad[:, 0], bad[:, 1], s=40, facecolors="none", edgecolors="red", lw=1.5, zorder=4,
                       label="scan not connected")
    ax.plot([], [], "s", color=(0.9, 0.2, 0.2), label="target cells the mesh does not reach")
    if furniture.any():
        ax.plot([], [], "s", color=FURNITURE_RGB, label="furniture the map does not show, and what it closes in")
    if gaps.wall_holes:
        ax.plot([], [], "s", color=(0.85, 0.1, 0.85), label="hole in a wall")
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
