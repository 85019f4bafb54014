"""Equirectangular RGB-D rendering by raycasting (Open3D RaycastingScene), and the sensor model.

``Renderer.render`` is the ideal camera: range along each pixel's ray (``geometry.pixel_to_ray``)
and the texture colour of the hit. ``SensorModel`` then spoils it the way a real scanner does:
noise that grows with range, no return past the maximum range, at grazing incidence or outside a depth
band, hole-filled patches and quantised range; ``apply_colour`` adds exposure changes and pixel noise.
``odometry_priors`` drifts the true poses like SLAM odometry (a random walk over the driven path, in all
six degrees of freedom) for the pose priors.
"""

from __future__ import annotations


import numpy as np

from scanbot.scene.scene import Scene
from scanbot.capture.config import CaptureConfig
from scanbot.geometry import invert, pixel_rays


class Renderer:
    """Raycasts one scene; build once, render many panoramas."""

    def __init__(self, scene: Scene):
        import open3d as o3d

        self.scene = scene
        self._o3d = o3d
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)),
                               o3d.core.Tensor(scene.faces.astype(np.uint32)))
        self._rays: dict[tuple[int, int], np.ndarray] = {}

    def render(self, world_from_cam: np.ndarray, width: int, height: int):
        """Ideal panorama from a pose. Returns rgb (H, W, 3) uint8, range_m (H, W) float32 (inf: no hit)
        and cos_incidence (H, W) float32 (|cos| of the angle between ray and surface normal)."""
        key = (width, height)
        if key not in self._rays:
            self._rays[key] = pixel_rays(width, height).reshape(-1, 3)
        d_world = self._rays[key] @ world_from_cam[:3, :3].T.astype(np.float32)
        rays = np.empty((len(d_world), 6), dtype=np.float32)
        rays[:, :3] = world_from_cam[:3, 3]
        rays[:, 3:] = d_world
        ans = self._rc.cast_rays(self._o3d.core.Tensor(rays), nthreads=0)
        t = ans["t_hit"].numpy()
        hit = np.isfinite(t)
        ids = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        rgb = np.zeros((len(t), 3), dtype=np.uint8)
        rgb[hit] = self.scene.colours_at(ids, ans["primitive_uvs"].numpy()[hit])
        normals = ans["primitive_normals"].numpy()
        cos = np.abs((normals * d_world).sum(axis=1))
        cos[~hit] = 0.0
        return (rgb.reshape(height, width, 3), t.reshape(height, width).astype(np.float32),
                cos.reshape(height, width).astype(np.float32))


def apply_sensor(range_m: np.ndarray, cos_incidence: np.ndarray, config: CaptureConfig,
                 rng: np.random.Generator) -> np.ndarray:
    """Measured range (H, W) float32 metres, 0 = no return: noise that grows with range, no return past
    the maximum range, at grazing incidence or outside the depth band; then hole-filled patches and
    quantisation as the config asks."""
    r = range_m.astype(np.float64)
    h, w = r.shape
    valid = np.isfinite(r) & (r <= config.max_range_m)
    valid &= cos_incidence >= np.cos(np.radians(config.grazing_limit_deg)) - 1e-9
    if config.depth_band_deg < 90:
        elevation = 90.0 - 180.0 * (np.arange(h) + 0.5) / h
        valid &= (np.abs(elevation) <= config.depth_band_deg)[:, None]
    sigma = config.depth_noise_m + config.depth_noise_per_m2 * np.where(valid, r, 0) ** 2
    noisy = np.where(valid, r + rng.standard_normal(r.shape) * sigma, 0.0)
    noisy[noisy < 0] = 0.0
    if config.hole_fill_share > 0:
        noisy = _fill_holes(noisy, config.hole_fill_share, rng)
    if config.depth_step_m > 0:
        noisy = np.rint(noisy / config.depth_step_m) * config.depth_step_m
    return noisy.astype(np.float32)


def _fill_holes(depth: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """Replace about ``share`` of the returns by blobs in-painted from their rims (OpenCV Navier-Stokes)."""
    import cv2

    h, w = depth.shape
    mask = np.zeros((h, w), dtype=np.uint8)
    have = depth > 0
    want = share * have.sum()
    ys, xs = np.nonzero(have)
    if not len(ys):
        return depth
    while (mask.astype(bool) & have).sum() < want:
        k = rng.integers(len(ys))
        radius = int(rng.uniform(0.005, 0.02) * w) + 1
        cv2.ellipse(mask, (int(xs[k]), int(ys[k])), (radius, int(radius * rng.uniform(0.5, 1.5)) + 1),
                    float(rng.uniform(0, 180)), 0, 360, 1, -1)
    mask &= have.astype(np.uint8)
    # in-paint from returns only: the pixels without one first take their nearest return's range
    from scipy.ndimage import distance_transform_edt
    near = distance_transform_edt(~have, return_distances=False, return_indices=True)
    source = depth[near[0], near[1]].astype(np.float32)
    filled = cv2.inpaint(source, mask, 5, cv2.INPAINT_NS)  # (Telea returns wrong values on float32 in OpenCV 5.1)
    return np.where(mask.astype(bool), filled, depth)


def apply_colour(rgb: np.ndarray, config: CaptureConfig, rng: np.random.Generator) -> np.ndarray:
    """The colour image as a camera takes it: one exposure gain for the scan, and pixel noise."""
    if config.exposure_sigma == 0 and config.colour_noise == 0:
        return rgb
    gain = float(np.exp(config.exposure_sigma * rng.standard_normal()))
    out = rgb.astype(np.float32) * gain + rng.standard_normal(rgb.shape).astype(np.float32) * (255 * config.colour_noise)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def tripod_heights(n: int, config: CaptureConfig) -> list[float]:
    """The camera height of each of n scans."""
    if not config.tripod_heights_m:
        return [config.camera_height_m] * n
    rng = np.random.default_rng([config.seed, 1])
    return [float(h) for h in rng.choice(config.tripod_heights_m, n)]


def odometry_priors(world_from_cam_true: list[np.ndarray], config: CaptureConfig, rng: np.random.Generator,
                    driven_m: list[float] | None = None) -> list[np.ndarray]:
    """Pose priors that drift like odometry along the tour: a random walk over the driven path. The
    motion from scan k - 1 to scan k (``driven_m[k - 1]`` metres of path; the straight distance when not
    given) is measured with errors in x, y, z, yaw, roll and pitch whose sigma is the config's rate x
    sqrt(metres driven), in the robot's frame, so that a yaw error turns everything after it. The first
    prior is exact (it anchors the map frame)."""
    from scanbot.geometry import rpy_matrix

    if not world_from_cam_true:
        return []
    priors = [world_from_cam_true[0].copy()]
    for k, (prev, cur) in enumerate(zip(world_from_cam_true[:-1], world_from_cam_true[1:])):
        step = invert(prev) @ cur
        dist = float(driven_m[k]) if driven_m is not None else float(np.linalg.norm(step[:3, 3]))
        root = np.sqrt(max(dist, 0.0))
        e = rng.standard_normal(6) * root
        noise = np.eye(4)
        noise[:3, :3] = rpy_matrix(np.radians(config.drift_tilt_deg_per_m) * e[0],
                                   np.radians(config.drift_tilt_deg_per_m) * e[1],
                                   np.radians(config.drift_yaw_deg_per_m) * e[2])
        noise[:3, 3] = [config.drift_translation_per_m * e[3], config.drift_translation_per_m * e[4],
                        config.drift_vertical_per_m * e[5]]
        priors.append(priors[-1] @ step @ noise)
    return priors
