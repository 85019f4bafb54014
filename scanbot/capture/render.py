"""Equirectangular RGB-D rendering by raycasting (Open3D RaycastingScene), and the sensor model.

``Renderer.render`` is the ideal camera: range along each pixel's ray (``geometry.pixel_to_ray``)
and the texture colour of the hit. ``SensorModel`` then spoils it the way a real scanner does:
noise that grows with range, no return past the maximum range or at grazing incidence.
``odometry_priors`` drifts the true poses like SLAM odometry for the pose priors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from scanbot.capture.scene import Scene
from scanbot.errors import ConfigError
from scanbot.geometry import invert, pixel_rays, rot_z


@dataclass(frozen=True)
class CaptureConfig:
    width: int = 2048
    """Panorama width in pixels (height = width / 2 unless set)."""
    height: int = 1024
    camera_height_m: float = 1.5
    """Camera centre above the floor."""
    seed: int = 0
    """Seeds the sensor noise and the pose drift."""
    depth_noise_m: float = 0.002
    """Depth noise sigma at zero range."""
    depth_noise_per_m2: float = 0.0008
    """Extra sigma per squared metre of range: sigma(r) = depth_noise_m + depth_noise_per_m2 * r^2."""
    max_range_m: float = 12.0
    """No return beyond this range (0 in the depth image)."""
    grazing_limit_deg: float = 82.0
    """No return when the ray meets the surface more than this far from its normal."""
    drift_translation_per_m: float = 0.02
    """Pose prior: sigma of the translation random walk per metre driven (x and y)."""
    drift_yaw_deg_per_m: float = 0.3
    """Pose prior: sigma of the yaw random walk per metre driven."""

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 4:
            raise ConfigError(f"panorama size must be at least 8 x 4, got {self.width} x {self.height}")
        for name in ("camera_height_m", "max_range_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("depth_noise_m", "depth_noise_per_m2", "drift_translation_per_m", "drift_yaw_deg_per_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0 < self.grazing_limit_deg <= 90:
            raise ConfigError(f"grazing_limit_deg must be in (0, 90], got {self.grazing_limit_deg!r}")

    def to_dict(self) -> dict:
        return asdict(self)


CAPTURE_PRESETS = {
    "default": CaptureConfig(),
    "tiny": CaptureConfig(width=256, height=128),
    "perfect": CaptureConfig(depth_noise_m=0.0, depth_noise_per_m2=0.0, drift_translation_per_m=0.0,
                             drift_yaw_deg_per_m=0.0, grazing_limit_deg=90.0, max_range_m=1000.0),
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
    """Measured range (H, W) float32 metres, 0 = no return."""
    r = range_m.astype(np.float64)
    valid = np.isfinite(r) & (r <= config.max_range_m)
    valid &= cos_incidence >= np.cos(np.radians(config.grazing_limit_deg)) - 1e-9
    sigma = config.depth_noise_m + config.depth_noise_per_m2 * np.where(valid, r, 0) ** 2
    noisy = r + rng.standard_normal(r.shape) * sigma
    return np.where(valid & (noisy > 0), noisy, 0.0).astype(np.float32)


def odometry_priors(world_from_cam_true: list[np.ndarray], config: CaptureConfig,
                    rng: np.random.Generator) -> list[np.ndarray]:
    """Pose priors that drift like odometry along the tour: each relative motion is measured with
    translation noise (x, y) and yaw noise whose sigma grows with the distance driven. The first prior
    is exact (it anchors the map frame)."""
    if not world_from_cam_true:
        return []
    priors = [world_from_cam_true[0].copy()]
    for prev, cur in zip(world_from_cam_true[:-1], world_from_cam_true[1:]):
        step = invert(prev) @ cur
        dist = float(np.linalg.norm(step[:2, 3]))
        noise = np.eye(4)
        noise[:3, :3] = rot_z(np.radians(config.drift_yaw_deg_per_m) * dist * rng.standard_normal())
        noise[:2, 3] = config.drift_translation_per_m * dist * rng.standard_normal(2)
        priors.append(priors[-1] @ step @ noise)
    return priors
