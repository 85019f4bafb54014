"""Panorama -> coloured point cloud in the camera frame (unprojected with ``geometry.pixel_to_ray``),
downsampled, with normals; cached on disk so that memory stays bounded as scans grow."""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.geometry import pixel_to_ray
from scanbot.recon.config import ReconConfig


@lru_cache(maxsize=4)
def _rays(width: int, height: int, step: int) -> np.ndarray:
    """The rays of every ``step``-th pixel (row and column), computed once per panorama size."""
    i, j = np.meshgrid(np.arange(0, height, step), np.arange(0, width, step), indexing="ij")
    return pixel_to_ray(i, j, width, height).astype(np.float32)


def unproject(depth_m: np.ndarray, rgb: np.ndarray | None = None, max_range_m: float = np.inf, step: int = 1):
    """points_in_cam (N, 3) float32 and colours (N, 3) float32 in [0, 1] of the valid returns, taking
    every ``step``-th pixel in both directions (their own rays, so the geometry stays exact)."""
    h, w = depth_m.shape
    rays = _rays(w, h, step)
    depth_m = depth_m[::step, ::step]
    rgb = rgb[::step, ::step] if rgb is not None else None
    ok = (depth_m > 0) & (depth_m <= max_range_m)
    pts = rays[ok] * depth_m[ok][:, None]
    cols = (rgb[ok].astype(np.float32) / 255.0) if rgb is not None else np.zeros_like(pts)
    return pts.astype(np.float32), cols


def prepare_cloud(folder: Path, scan: dict, config: ReconConfig) -> dict:
    """Points, colours and normals (camera frame) of one scan, downsampled to ``cloud_voxel_m``."""
    return cloud_from_images(formats.read_rgb(folder / scan["rgb"]), formats.read_depth_png(folder / scan["depth"]),
                             config)


RANGE_PANO_WIDTH = 512
"""Width of the small range panorama kept with every cloud for the free-space test (register.free_space)."""


def range_panorama(depth: np.ndarray, width: int = RANGE_PANO_WIDTH) -> np.ndarray:
    """(width / 2, width) float32: the range at the centre sample of every block of the full panorama
    (nearest sample, never averaged across an edge); 0 = no return."""
    h, w = depth.shape
    s = max(1, w // width)
    return np.ascontiguousarray(depth[s // 2::s, s // 2::s][: h // s, : w // s], dtype=np.float32)


def surface_noise_m(points: np.ndarray, radius_m: float, samples: int = 5000) -> float:
    """Depth noise measured from the cloud itself: the median thickness (sqrt of the smallest eigenvalue
    of the covariance) of the neighbourhoods within ``radius_m`` of a sample of its points. Quantised or
    noisy range makes flat walls thick; the median ignores edges and corners."""
    from scipy.spatial import cKDTree

    if len(points) < 50:
        return 0.0
    pick = np.random.default_rng(0).choice(len(points), min(len(points), samples), replace=False)
    d, idx = cKDTree(points).query(points[pick], k=24, distance_upper_bound=radius_m)
    full = np.isfinite(d).all(axis=1)
    if full.sum() < 20:
        return 0.0
    q = points[idx[full]].astype(np.float64)
    q -= q.mean(axis=1, keepdims=True)
    lam = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", q, q) / q.shape[1])[:, 0]
    return float(np.sqrt(max(np.median(lam), 0.0)))


GRAVITY_CLASS_DEG = 10.0
"""Normals within this of the up direction are floors and ceilings, within this of horizontal walls."""
PLUMB_DEG = 0.15
"""How level floors and how plumb walls are built (about 2.5 mm per metre): the least uncertainty of the
up direction a scan measures from them, however many points it has."""
NORMAL_SUPPORT = 10
"""Points whose normals share one neighbourhood (a 12 cm radius at 4 cm voxels): errors of that many
normals are not independent."""


def up_direction(normals: np.ndarray, up0: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The up direction (unit, camera frame) the scene's own structure shows, and its sigma in degrees:
    floors and ceilings face along it and walls across it. Starting from ``up0`` (the prior's), the
    normals within GRAVITY_CLASS_DEG of either class are split into the two, and the direction that
    is most along the floors' normals and most across the walls' (the smallest eigenvector of
    sum_walls n n^T - sum_floors n n^T) is taken, three times. Sigma: the normals' robust angular spread
    over the square root of their independent count, with PLUMB_DEG beside it. None when there are too
    few such surfaces or they leave the direction open (two parallel walls and no floor)."""
    n = np.asarray(normals, dtype=np.float64)
    g = np.asarray(up0, dtype=np.float64) / np.linalg.norm(up0)
    lo, hi = np.sin(np.radians(GRAVITY_CLASS_DEG)), np.cos(np.radians(GRAVITY_CLASS_DEG))
    for _ in range(3):
        c = np.abs(n @ g)
        flat, wall = n[c > hi], n[c < lo]
        if len(flat) + len(wall) < 500:
            return None
        w, v = np.linalg.eigh(wall.T @ wall - flat.T @ flat)
        g = v[:, 0] * (1.0 if v[:, 0] @ g >= 0 else -1.0)
    if w[1] - w[0] < 0.05 * (len(flat) + len(wall)):
        return None  # a second direction fits almost as well: the structure does not pin up down
    res = np.degrees(np.concatenate([np.abs(np.arcsin(np.clip(wall @ g, -1, 1))),
                                     np.arccos(np.clip(np.abs(flat @ g), 0, 1))]))
    spread = 1.4826 * float(np.median(res))
    sigma = spread / np.sqrt(max(len(res) / NORMAL_SUPPORT, 1.0))
    return g, float(np.hypot(sigma, PLUMB_DEG))


COARSE_STEP_M = 0.01
"""Range quantised coarser than this is smoothed before it is unprojected (``smooth_steps``)."""


def smooth_steps(depth: np.ndarray, step_m: float) -> np.ndarray:
    """Coarse range steps (a real scanner's 6.4 cm) turn flat walls into staircases whose normals are
    wrong and whose terraces ICP locks onto. An edge-aware (bilateral) filter, 9 px wide with a range
    sigma of twice the step, averages the staircase back to the surface within each surface and leaves
    edges deeper than that alone; pixels without a return stay without one."""
    if step_m < COARSE_STEP_M:
        return depth
    import cv2

    out = cv2.bilateralFilter(np.ascontiguousarray(depth, dtype=np.float32), 9, 2.0 * step_m, 3.0)
    out[depth <= 0] = 0.0
    return out


def cloud_from_images(rgb: np.ndarray, depth: np.ndarray, config: ReconConfig, step_m: float = 0.001,
                      up0: np.ndarray | None = None) -> dict:
    """The registration cloud of one panorama; ``step_m`` is the capture's range step (capture.json),
    ``up0`` the prior's up direction in the camera frame (default the camera's z), where the search for
    the measured one (``up_direction``) starts."""
    import open3d as o3d

    depth = smooth_steps(depth, step_m)

    # a pixel of a 2048-wide panorama spans 3 mm at 1 m: every second one is still far denser than the
    # voxels of registration, and four times cheaper to unproject and downsample
    step = max(1, depth.shape[1] // 1024)
    pts, cols = unproject(depth, rgb, config.max_range_m, step)
    grey = cols.mean() if len(cols) else 0.0
    if grey > 0.02:  # one exposure for every scan: auto exposure changes between scans scale the colours
        cols = np.clip(cols * (0.5 / grey), 0.0, 1.0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(cols.astype(np.float64))
    pc = pc.voxel_down_sample(config.cloud_voxel_m)
    pano = range_panorama(depth)
    if len(pc.points) < 10:  # (almost) no returns: an empty cloud, which registration rejects by name
        empty = np.zeros((0, 3), dtype=np.float32)
        return {"points": empty, "colors": empty, "normals": empty, "color_gradients": empty, "range_pano": pano,
                "noise_m": np.float32(0.0), "up": np.full(4, np.nan, np.float32)}
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius_m, max_nn=30))
    pc.orient_normals_towards_camera_location(np.zeros(3))
    cloud = {"points": np.asarray(pc.points, dtype=np.float32), "colors": np.asarray(pc.colors, dtype=np.float32),
             "normals": np.asarray(pc.normals, dtype=np.float32), "range_pano": pano,
             "noise_m": np.float32(surface_noise_m(np.asarray(pc.points), 2 * config.normal_radius_m))}
    up = up_direction(cloud["normals"], np.array([0.0, 0.0, 1.0]) if up0 is None else up0)
    cloud["up"] = np.full(4, np.nan, np.float32) if up is None else np.append(up[0], up[1]).astype(np.float32)
    # colour ICP needs the colour gradients of its target: compute them once per scan, not once per pair
    tpc = to_tensor_cloud(cloud)
    tpc.estimate_color_gradients(max_nn=30, radius=config.normal_radius_m)
    cloud["color_gradients"] = tpc.point.color_gradients.numpy().astype(np.float32)
    return cloud


class CloudStore:
    """Prepared clouds on disk (``cache/<id>.npz``), with a small in-memory LRU."""

    def __init__(self, cache_dir: Path, capacity: int):
        self.dir = Path(cache_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.capacity = max(1, capacity)
        self._lru: OrderedDict[str, dict] = OrderedDict()

    def path(self, scan_id: str) -> Path:
        return self.dir / f"{scan_id}.npz"

    def put(self, scan_id: str, cloud: dict) -> None:
        from scanbot.formats import atomic_path
        with atomic_path(self.path(scan_id)) as tmp:
            np.savez(tmp, **cloud)

    def put_features(self, scan_id: str, feats: dict) -> None:
        from scanbot.formats import atomic_path
        with atomic_path(self.dir / f"{scan_id}_sift.npz") as tmp:
            np.savez(tmp, **feats)

    def put_faces(self, scan_id: str, colour: np.ndarray, z_depth: np.ndarray) -> None:
        """The six cube faces for fusion (``cubefaces.face_images``), uncompressed so that a tile job maps
        them from disk instead of decoding two PNGs for every tile a scan reaches."""
        from scanbot.formats import atomic_path
        for name, arr in (("faces_rgb", colour), ("faces_z", z_depth)):
            with atomic_path(self.dir / f"{scan_id}_{name}.npy") as tmp:
                np.save(tmp, arr)

    def get_faces(self, scan_id: str) -> tuple[np.ndarray, np.ndarray]:
        """(colour (6, F, F, 3) uint8, z-depth (6, F, F) float32), memory-mapped."""
        return (np.load(self.dir / f"{scan_id}_faces_rgb.npy", mmap_mode="r"),
                np.load(self.dir / f"{scan_id}_faces_z.npy", mmap_mode="r"))

    def get_features(self, scan_id: str) -> dict:
        path = self.dir / f"{scan_id}_sift.npz"
        return self._cached(scan_id, "sift", path, lambda: _read_npz(path))

    def get(self, scan_id: str) -> dict:
        return self._cached(scan_id, "cloud", self.path(scan_id), lambda: _read_npz(self.path(scan_id)))

    def tree(self, scan_id: str):
        """The KD-tree of the scan's points (scipy cKDTree), built once while it stays in memory."""
        from scipy.spatial import cKDTree
        return self.derived(scan_id, "tree", lambda cloud: cKDTree(cloud["points"]))

    def derived(self, scan_id: str, kind: str, build):
        """``build(cloud)`` of the scan's cloud, built once while the scan stays in memory (and again when
        its file changed)."""
        return self._cached(scan_id, kind, self.path(scan_id), lambda: build(self.get(scan_id)))

    def _cached(self, scan_id: str, kind: str, path: Path, load):
        """The LRU holds ``capacity`` scans; a scan's cloud, features and tree leave it together. An item
        is read again when its file changed since (a later recon into the same folder)."""
        entry = self._lru.get(scan_id)
        if entry is None:
            entry = self._lru[scan_id] = {}
            while len(self._lru) > self.capacity:
                self._lru.popitem(last=False)
        self._lru.move_to_end(scan_id)
        st = path.stat()
        stamp = (st.st_mtime_ns, st.st_size)
        if kind not in entry or entry[kind][0] != stamp:
            entry[kind] = (stamp, load())
        return entry[kind][1]


def _read_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def to_tensor_cloud(cloud: dict, normal_offset_m: float = 0.0):
    """Open3D tensor cloud; ``normal_offset_m`` shifts every point along its normal."""
    import open3d as o3d

    pts = cloud["points"] if not normal_offset_m else cloud["points"] + normal_offset_m * cloud["normals"]
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(pts, dtype=np.float32)))
    pc.point.colors = o3d.core.Tensor(cloud["colors"])
    pc.point.normals = o3d.core.Tensor(cloud["normals"])
    if "color_gradients" in cloud:
        pc.point.color_gradients = o3d.core.Tensor(cloud["color_gradients"])
    return pc
