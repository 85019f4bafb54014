"""Occupancy maps made the way a robot makes them: a 2D lidar driven through a floor whose truth is known.

``lidar_map(truth, seed)`` drives a simulated robot through every room of a clean floor (a
``GridMap``: the truth), scans with a planar lidar at a fixed height, and builds the robot's map by
occupancy-grid mapping (log-odds, Thrun et al., *Probabilistic Robotics*, ch. 9) from poses that drift
as a SLAM estimate does. The map is saved as map_saver would save it and read back with ``load_map``,
so it reaches the planner the way a real robot's map does. No rule of map cleaning is written here:
the noise comes from the sensor and the world, not from a recipe of defects.

The world the laser sees (``LidarWorld``) differs from the truth as a real building does:

* **glass**: windows in the outer walls and glass partitions inside are obstacles in the truth; the laser
  passes them but where it meets them within ``glass_return_deg`` of the normal (the specular return a
  real scanner gets from glass it faces), so rays through a window run on into the unknown outside:
  spray fans;
* **tables seen as legs**: furniture standing free of the walls (occupied pieces under 4 m2 that touch
  no unknown cell) is a block in the truth; at the lidar's height only its four legs return;
* **chairs**: sets of four legs on open floor that move every ``chair_epoch_m`` of driving (they are
  not in the truth: the plan is judged on the building, and chairs leave speckle and ghosts in the map);
* **grazing rays**: a return is lost with a probability that grows from ``grazing_deg`` to 88 deg of
  incidence (walls seen along their length come out dotted), and range noise grows with range;
* **drift**: the map is built from pose estimates off the true poses by a mean-reverting random walk
  (``drift_m``, ``drift_deg`` standard deviation, correlated over ``drift_length_m`` of driving): the
  residual error of a SLAM solution, which doubles and blurs walls by a few centimetres.

Rays that return nothing within ``max_range_m`` clear the cells up to that range (gmapping's
``maxUrange`` behaviour); lost grazing returns update nothing.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numba as nb
import numpy as np
from scipy import ndimage

from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap, load_map, save_map

EIGHT = np.ones((3, 3), dtype=bool)


@dataclass(frozen=True)
class LidarModel:
    """The sensor, the robot's drive and the mapper. Defaults: a 270 deg, 0.5 deg, 8 m indoor lidar."""

    max_range_m: float = 8.0
    fov_deg: float = 270.0
    ray_step_deg: float = 0.5
    scan_every_m: float = 0.25       # a scan per this much driving
    waypoint_spacing_m: float = 2.0  # the exploration visits a lattice of this spacing (every room)
    drive_radius_m: float = 0.3      # the mapping robot keeps this far from the truth's obstacles
    range_sigma_m: float = 0.015     # range noise, plus range_sigma_rel of the range
    range_sigma_rel: float = 0.01
    grazing_deg: float = 70.0        # returns start to be lost beyond this incidence
    glass_return_deg: float = 10.0   # glass returns the laser within this of its normal, else passes it
    window_share: float = 0.35       # share of the outer walls' length that is glass
    window_m: float = 2.0            # length of one window
    glass_per_100m2: float = 0.5     # interior glass partitions (each about 1.5 m long)
    chairs_per_100m2: float = 4.0
    chair_epoch_m: float = 20.0      # the chairs move after this much driving
    drift_m: float = 0.03
    drift_deg: float = 0.5
    drift_length_m: float = 10.0
    l_free: float = -0.4             # log-odds per update (p = 0.40 free, 0.70 occupied)
    l_occ: float = 0.85
    l_min: float = -2.0
    l_max: float = 3.5
    image: str = "trinary"           # "trinary": map_saver's 0 / 205 / 254; "probability": 255 (1 - p)


@dataclass(frozen=True)
class LidarWorld:
    """What the laser sees, beside the truth. Masks (H, W) bool in the truth's grid order."""

    truth: GridMap
    solid: np.ndarray    # cells that return the laser (walls, glass excluded; table legs)
    glass: np.ndarray    # truth obstacle cells the laser passes
    tables: np.ndarray   # truth obstacle cells of free-standing furniture (only their legs are solid)

    @property
    def camera_truth(self) -> GridMap:
        """The truth as the panoramic camera sees it: over the tables and through the glass (walls block
        sight; desks and glass are obstacles to the tripod only)."""
        occ = self.truth.occupancy.copy()
        occ[self.tables | self.glass] = FREE
        return GridMap(occ, self.truth.resolution_m, self.truth.origin_x_m, self.truth.origin_y_m,
                       self.truth.origin_yaw_rad, source=f"{self.truth.source} (tables and glass clear for sight)")


@dataclass(frozen=True)
class LidarRun:
    world: LidarWorld       # world.truth: the truth on the robot map's canvas (judge plans on it)
    grid: GridMap           # the robot's map, as load_map reads it
    poses: np.ndarray       # (K, 3) true poses of the scans: x, y (map frame, m), yaw (rad)
    drive_m: float          # length driven


def lidar_world(truth: GridMap, model: LidarModel = LidarModel(), seed: int = 0) -> LidarWorld:
    """The laser's world for ``truth`` (module docstring): glass in the outer and inner walls, tables as legs."""
    rng = np.random.default_rng(seed)
    res = truth.resolution_m
    occ = truth.occupied
    c = lambda m: max(1, int(round(m / res)))  # noqa: E731
    labels, n = ndimage.label(occ, structure=EIGHT)
    near_unknown = ndimage.binary_dilation(truth.unknown, structure=EIGHT)
    tables = np.zeros_like(occ)
    solid = occ.copy()
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        piece = labels[box] == k
        if piece.sum() * res * res < 4.0 and not (near_unknown[box] & piece).any():
            tables[box] |= piece
            solid[box] &= ~piece
            ys, xs = np.nonzero(piece)
            leg = c(0.05)
            for yy in (ys.min(), ys.max() - leg + 1):
                for xx in (xs.min(), xs.max() - leg + 1):
                    solid[box][yy:yy + leg, xx:xx + leg] = True
    walls = occ & ~tables
    outer = walls & near_unknown
    inner = walls & ~ndimage.binary_dilation(outer, structure=EIGHT, iterations=c(0.3))
    glass = np.zeros_like(occ)

    def pane(cells_of: np.ndarray, n_panes: int, length_m: float) -> None:
        iy, ix = np.nonzero(cells_of)
        if len(iy) == 0:
            return
        for k in rng.choice(len(iy), size=min(n_panes, len(iy)), replace=False):
            oy, ox = np.ogrid[:occ.shape[0], :occ.shape[1]]
            r = length_m / 2 / res
            glass[(oy - iy[k]) ** 2 + (ox - ix[k]) ** 2 <= r * r] = True

    outer_len_m = outer.sum() * res / max(1, c(0.15))  # cells of a wall about 0.15 m thick
    pane(outer, int(round(model.window_share * outer_len_m / model.window_m)), model.window_m)
    area = truth.free.sum() * res * res
    pane(inner, int(rng.poisson(model.glass_per_100m2 * area / 100.0)), 1.5)
    glass &= walls
    # a glass pane is the wall's cells in a disk: rays pass it; the wall around it still returns
    solid &= ~glass
    return LidarWorld(truth=truth, solid=solid, glass=glass, tables=tables)


def exploration(truth: GridMap, model: LidarModel) -> np.ndarray:
    """(K, 3) true poses of the scans: a drive through a lattice of waypoints over the truth's drivable
    cells (every room), in an open-TSP order from the region's default start (region.default_start), a
    scan every ``scan_every_m``. Deterministic."""
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.region import find_region
    from scanbot.plan.tour import path_costs
    from scanbot.plan.tsp import solve_open_tsp

    res = truth.resolution_m
    region = find_region(truth, model.drive_radius_m, None, quiet=True)
    s = max(1, int(round(model.waypoint_spacing_m / res)))
    lat = np.zeros_like(region.drivable)
    lat[s // 2::s, s // 2::s] = region.drivable[s // 2::s, s // 2::s]
    iy, ix = np.nonzero(lat)
    cells = np.stack([ix, iy], axis=1).astype(np.int64)
    start = np.array([region.start_cell], dtype=np.int64)
    cells = np.vstack([start, cells])
    finder = PathFinder(region.drivable)
    cost = path_costs(finder, cells, res, model.waypoint_spacing_m, {})
    order = solve_open_tsp(cost, 0, 0.0)
    pts = [cells[order[0]].astype(float)]
    for a, b in zip(order[:-1], order[1:]):
        p = finder.path(tuple(cells[a]), tuple(cells[b]))
        if p is not None:
            pts.extend(p[1:].astype(float))
    pts = np.array(pts)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    keep = np.concatenate([[True], seg > 0])
    pts, seg = pts[keep], np.hypot(*np.diff(pts[keep], axis=0).T)
    s_along = np.concatenate([[0.0], np.cumsum(seg)]) * res
    at = np.arange(0.0, s_along[-1] + 1e-9, model.scan_every_m)
    x = np.interp(at, s_along, pts[:, 0])
    y = np.interp(at, s_along, pts[:, 1])
    yaw = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x))) if len(at) > 1 else np.zeros(len(at))
    wx, wy = truth.cell_to_world(x, y)
    return np.stack([wx, wy, yaw + truth.origin_yaw_rad], axis=1)


def _drift(n: int, step_m: float, model: LidarModel, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) pose errors (dx m, dy m, dyaw rad): mean-reverting random walks along the drive."""
    a = math.exp(-step_m / model.drift_length_m)
    sig = np.array([model.drift_m, model.drift_m, math.radians(model.drift_deg)])
    e = np.zeros((n, 3))  # e[0] = 0: the map frame is where the robot started
    w = rng.standard_normal((n, 3)) * sig * math.sqrt(1 - a * a)
    for k in range(1, n):
        e[k] = a * e[k - 1] + w[k]
    return e


@nb.njit(cache=True)
def _scan(solid, glass, normal_x, normal_y, L, touched, tx, ty, tyaw, ex, ey, eyaw, angles, max_cells,
          sigma0, sigma_rel, grazing_cos_hi, grazing_cos_lo, glass_cos, noise, lost, l_free, l_occ, l_min, l_max):
    """One scan in cell units: cast every ray from the true pose (tx, ty, tyaw) in ``solid``, then update
    the log-odds ``L`` along the same ray from the estimated pose (ex, ey, eyaw)."""
    h, w = solid.shape
    for k in range(angles.shape[0]):
        a = tyaw + angles[k]
        ca, sa = math.cos(a), math.sin(a)
        hit = -1.0
        t = 0.0
        while t < max_cells:
            t += 0.25
            cx = int(math.floor(tx + t * ca))
            cy = int(math.floor(ty + t * sa))
            if cx < 0 or cy < 0 or cx >= w or cy >= h:
                break
            if glass[cy, cx]:
                px = int(math.floor(tx + (t - 0.5) * ca))
                py = int(math.floor(ty + (t - 0.5) * sa))
                if abs(ca * normal_x[py, px] + sa * normal_y[py, px]) >= glass_cos:
                    hit = t  # the specular return of glass faced square on
                    break
                continue
            if solid[cy, cx]:
                hit = t
                # incidence: the ray against the wall's normal, taken at the cell before the hit
                px = int(math.floor(tx + (t - 0.5) * ca))
                py = int(math.floor(ty + (t - 0.5) * sa))
                cos_inc = abs(ca * normal_x[py, px] + sa * normal_y[py, px])
                if cos_inc < grazing_cos_lo:
                    hit = -2.0
                elif cos_inc < grazing_cos_hi:
                    p_lost = (grazing_cos_hi - cos_inc) / (grazing_cos_hi - grazing_cos_lo)
                    if lost[k] < p_lost:
                        hit = -2.0
                break
        if hit == -2.0:
            continue  # a grazing return lost: no update
        if hit > 0:
            r = hit + noise[k] * (sigma0 + sigma_rel * hit)
        else:
            r = max_cells
        b = eyaw + angles[k]
        cb, sb = math.cos(b), math.sin(b)
        last_x, last_y = -1, -1
        s = 0.0
        while s < r - 0.5:
            cx = int(math.floor(ex + s * cb))
            cy = int(math.floor(ey + s * sb))
            s += 0.5
            if cx < 0 or cy < 0 or cx >= w or cy >= h:
                break
            if cx == last_x and cy == last_y:
                continue
            last_x, last_y = cx, cy
            L[cy, cx] = max(L[cy, cx] + l_free, l_min)
            touched[cy, cx] = True
        if hit > 0:
            cx = int(math.floor(ex + r * cb))
            cy = int(math.floor(ey + r * sb))
            if 0 <= cx < w and 0 <= cy < h:
                L[cy, cx] = min(L[cy, cx] + l_occ - (l_free if cx == last_x and cy == last_y else 0.0), l_max)
                touched[cy, cx] = True


def _chairs(free_open: np.ndarray, n: int, res: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: ``n`` chairs of four legs (0.45 m apart) on open floor."""
    out = np.zeros_like(free_open)
    iy, ix = np.nonzero(free_open)
    if len(iy) == 0 or n == 0:
        return out
    d = int(round(0.45 / res))
    h, w = out.shape
    for k in rng.choice(len(iy), size=min(n, len(iy)), replace=False):
        for oy in (0, d):
            for ox in (0, d):
                y, x = iy[k] + oy, ix[k] + ox
                if y < h and x < w:
                    out[y, x] = True
    return out


def pad_map(grid: GridMap, cells: int) -> GridMap:
    """``grid`` on a canvas ``cells`` larger on every side (unknown there), in the same map frame."""
    occ = np.pad(grid.occupancy, cells, constant_values=UNKNOWN)
    c, s = math.cos(grid.origin_yaw_rad), math.sin(grid.origin_yaw_rad)
    d = cells * grid.resolution_m
    return GridMap(occ, grid.resolution_m, grid.origin_x_m - c * d + s * d, grid.origin_y_m - s * d - c * d,
                   grid.origin_yaw_rad, source=grid.source)


def lidar_map(truth: GridMap, seed: int = 0, model: LidarModel = LidarModel()) -> LidarRun:
    """Drive the simulated lidar through ``truth`` and return the robot's map (module docstring). The
    map's canvas is the truth's grown by the lidar's range on every side, as a SLAM map's canvas holds
    what the laser reached beyond the building; ``run.world.truth`` is the truth on that canvas."""
    rng = np.random.default_rng(seed)
    truth = pad_map(truth, int(math.ceil(model.max_range_m / truth.resolution_m)) + 2)
    world = lidar_world(truth, model, seed)
    res = truth.resolution_m
    poses = exploration(truth, model)
    n = len(poses)
    err = _drift(n, model.scan_every_m, model, rng)
    # the wall normals: the gradient of the distance to the laser's solid cells (unit, pointing off the wall)
    dist = ndimage.distance_transform_edt(~(world.solid | world.glass))
    gy, gx = np.gradient(ndimage.gaussian_filter(dist, 1.0))
    norm = np.hypot(gx, gy) + 1e-12
    nx_, ny_ = gx / norm, gy / norm
    half = math.radians(model.fov_deg) / 2
    angles = np.arange(-half, half + 1e-9, math.radians(model.ray_step_deg))
    L = np.zeros(truth.shape)
    touched = np.zeros(truth.shape, dtype=np.bool_)
    open_floor = truth.free & (ndimage.distance_transform_edt(truth.free) * res >= 0.5)
    area = truth.free.sum() * res * res
    n_chairs = int(round(model.chairs_per_100m2 * area / 100.0))
    chairs = _chairs(open_floor, n_chairs, res, rng)
    epoch = max(1, int(round(model.chair_epoch_m / model.scan_every_m)))

    hi = math.cos(math.radians(model.grazing_deg))
    lo = math.cos(math.radians(88.0))
    for k in range(n):
        if k and k % epoch == 0:
            chairs = _chairs(open_floor, n_chairs, res, rng)
        solid = world.solid | chairs
        tx, ty = (float(v) for v in truth.world_to_grid(poses[k, 0], poses[k, 1]))
        ex, ey = (float(v) for v in truth.world_to_grid(poses[k, 0] + err[k, 0], poses[k, 1] + err[k, 1]))
        yaw_cells = poses[k, 2] - truth.origin_yaw_rad
        _scan(solid, world.glass, nx_, ny_, L, touched, tx, ty, yaw_cells, ex, ey, yaw_cells + err[k, 2], angles,
              model.max_range_m / res, model.range_sigma_m / res, model.range_sigma_rel, hi, lo,
              math.cos(math.radians(model.glass_return_deg)),
              rng.standard_normal(len(angles)), rng.random(len(angles)),
              model.l_free, model.l_occ, model.l_min, model.l_max)
    grid = _save_and_load(truth, L, touched, model)
    drive = float(np.hypot(*np.diff(poses[:, :2], axis=0).T).sum()) if n > 1 else 0.0
    return LidarRun(world=world, grid=grid, poses=poses, drive_m=drive)


def _save_and_load(truth: GridMap, L: np.ndarray, touched: np.ndarray, model: LidarModel) -> GridMap:
    """The log-odds map written as map_saver would (``model.image``) and read back with load_map."""
    import yaml
    from PIL import Image

    p = 1.0 / (1.0 + np.exp(-L))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "map.yaml"
        if model.image == "trinary":  # map_saver's thresholds, as save_map writes them
            occ = np.full(L.shape, UNKNOWN, dtype=np.int8)
            occ[touched & (p < 0.196)] = FREE
            occ[touched & (p > 0.65)] = OCCUPIED
            save_map(replace(truth, occupancy=occ), path)
        elif model.image == "probability":
            Image.fromarray(np.flipud(np.rint(255 * (1 - np.where(touched, p, 0.5))).astype(np.uint8))).save(
                path.with_suffix(".pgm"))
            path.write_text(yaml.safe_dump({"image": "map.pgm", "resolution": truth.resolution_m,
                                            "origin": [truth.origin_x_m, truth.origin_y_m, truth.origin_yaw_rad],
                                            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196},
                                           sort_keys=False))
        else:
            raise ValueError(f"image must be 'trinary' or 'probability', got {model.image!r}")
        grid = load_map(path)
    return replace(grid, source=f"{truth.source} through a simulated lidar", image_source="")
