"""The capture stage's settings: the simulated camera and sensor, and the odometry priors' drift
(``CaptureConfig``, docs/formats.md "Sensor model"), and the capture presets."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import ClassVar

from scanbot.errors import ConfigError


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
