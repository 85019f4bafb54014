"""Equirectangular RGB-D rendering by raycasting (Open3D RaycastingScene), and the sensor model.

``Renderer.render`` is the ideal camera: range along each pixel's ray (``geometry.pixel_to_ray``)
and the texture colour of the hit. ``SensorModel`` then spoils it the way a real scanner does:
noise that grows with range, no return past the maximum range, at grazing incidence or outside a depth
band, hole-filled patches and quantised range; ``apply_colour`` adds exposure changes and pixel noise.
``odometry_priors`` drifts the true poses like SLAM odometry (a random walk over the driven path, in all
six degrees of freedom) for the pose priors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import ClassVar

import numpy as np

from scanbot.capture.scene import Scene
from scanbot.errors import ConfigError
from scanbot.geometry import invert, pixel_rays


@dataclass(frozen=True)
class CaptureConfig:
    FLAGS: ClassVar[dict] = {
        "camera_height_m": "camera-height", "tripod_heights_m": "tripod-heights", "max_range_m": "max-range",
        "depth_band_deg": "depth-band", "depth_step_m": "depth-step", "hole_fill_share": "hole-fill",
        "exposure_sigma": "exposure", "drift_translation_per_m": "drift-translation",
        "drift_vertical_per_m": "drift-vertical", "drift_yaw_deg_per_m": "drift-yaw",
        "drift_tilt_deg_per_m": "drift-tilt"}
    """Command-line spelling of the fields (scanbot/options.py); the rest are the field names with dashes."""

    width: int = 2048
    """Panorama width in pixels (height = width / 2 unless set)."""
    height: int = 1024
    camera_height_m: float = 1.5
    """Camera centre above the floor."""
    tripod_heights_m: tuple[float, ...] = ()
    """Mixed tripod heights: when given, every scan stands at one of these (drawn with the seed) instead of
    ``camera_height_m``."""
    seed: int = 0
    """Seeds the sensor noise, the exposure, the tripod heights and the pose drift."""
    depth_noise_m: float = 0.002
    """Depth noise sigma at zero range."""
    depth_noise_per_m2: float = 0.0008
    """Extra sigma per squared metre of range: sigma(r) = depth_noise_m + depth_noise_per_m2 * r^2."""
    max_range_m: float = 12.0
    """No return beyond this range (0 in the depth image)."""
    grazing_limit_deg: float = 82.0
    """No return when the ray meets the surface more than this far from its normal."""
    depth_band_deg: float = 90.0
    """Depth only within this elevation of the horizon (a Matterport-like scanner: about 45; none on the
    floor below or the ceiling above the camera)."""
    depth_step_m: float = 0.0
    """Range quantised to multiples of this (0: only the 1 mm of the depth PNG)."""
    hole_fill_share: float = 0.0
    """Share of the returns replaced by hole-filled patches: blobs in-painted from their rims, as capture
    software fills holes (wrong where a patch spans an edge)."""
    colour_noise: float = 0.01
    """Sigma of the pixel noise of the colour images (0..1 of full scale)."""
    exposure_sigma: float = 0.1
    """Each scan's colours are scaled by exp(N(0, sigma)): auto exposure that changes between scans."""
    drift_translation_per_m: float = 0.02
    """Pose prior, a random walk over the driven path: every metre driven adds an x, y error of this
    sigma (metres) in the robot frame; after L metres the sigma is this x sqrt(L)."""
    drift_vertical_per_m: float = 0.002
    """The same for z (metres per metre driven)."""
    drift_yaw_deg_per_m: float = 0.3
    """The same for yaw (degrees per metre driven)."""
    drift_tilt_deg_per_m: float = 0.03
    """The same for roll and pitch (degrees per metre driven)."""

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 4:
            raise ConfigError(f"panorama size must be at least 8 x 4, got {self.width} x {self.height}")
        for name in ("camera_height_m", "max_range_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)!r}")
        if any(not h > 0 for h in self.tripod_heights_m):
            raise ConfigError(f"tripod_heights_m must be positive, got {self.tripod_heights_m!r}")
        for name in ("depth_noise_m", "depth_noise_per_m2", "drift_translation_per_m", "drift_yaw_deg_per_m",
                     "drift_vertical_per_m", "drift_tilt_deg_per_m", "depth_step_m", "colour_noise",
                     "exposure_sigma"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.grazing_limit_deg <= 90:
            raise ConfigError(f"grazing_limit_deg must be in (0, 90], got {self.grazing_limit_deg!r}")
        if not 0 < self.depth_band_deg <= 90:
            raise ConfigError(f"depth_band_deg must be in (0, 90], got {self.depth_band_deg!r}")
        if not 0 <= self.hole_fill_share < 0.5:
            raise ConfigError(f"hole_fill_share must be in [0, 0.5), got {self.hole_fill_share!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "capture settings") -> "CaptureConfig":
        """From a file's dict: unknown keys and wrong types are errors (options.config_from_dict)."""
        from scanbot.options import config_from_dict
        return config_from_dict(cls, d, where)

    def updated(self, changes: dict) -> "CaptureConfig":
        """This config with ``changes``; a new width without a height keeps the 2:1 panorama."""
        changes = dict(changes)
        if "width" in changes and "height" not in changes:
            changes["height"] = changes["width"] // 2
        return replace(self, **changes)

    def prior_drift(self) -> dict:
        """The drift model of the priors, as capture.json states it for the reconstruction."""
        return {"translation_m_per_m": self.drift_translation_per_m, "vertical_m_per_m": self.drift_vertical_per_m,
                "yaw_deg_per_m": self.drift_yaw_deg_per_m, "tilt_deg_per_m": self.drift_tilt_deg_per_m,
                "model": "random walk over the driven path: sigma = rate x sqrt(metres driven)"}


CAPTURE_PRESETS = {
    "default": CaptureConfig(),
    "tiny": CaptureConfig(width=256, height=128),
    "perfect": CaptureConfig(depth_noise_m=0.0, depth_noise_per_m2=0.0, drift_translation_per_m=0.0,
                             drift_yaw_deg_per_m=0.0, drift_vertical_per_m=0.0, drift_tilt_deg_per_m=0.0,
                             grazing_limit_deg=90.0, max_range_m=1000.0, colour_noise=0.0, exposure_sigma=0.0),
    # what a Matterport Pro-class capture looks like (issue 11): range in 6.4 cm steps with hole-filled
    # patches, depth only within 45 degrees of the horizon, two tripod heights in one tour, exposure that
    # changes between scans
    "real-like": CaptureConfig(depth_band_deg=45.0, depth_step_m=0.064, hole_fill_share=0.03,
                               tripod_heights_m=(0.7, 1.55), colour_noise=0.02, exposure_sigma=0.25,
                               depth_noise_m=0.005, depth_noise_per_m2=0.002),
}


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
