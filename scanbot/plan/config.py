"""The planner's configuration: one dataclass, units in the names, checked where it enters."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import ClassVar

from scanbot.errors import ConfigError


METHOD_NAMES = ("scanbot", "bcd", "contour", "grid", "gkvm", "nbv")
"""``scanbot`` is the paper's planner; the others are its baselines (Tables I-II)."""


@dataclass(frozen=True)
class PlanConfig:
    FLAGS: ClassVar[dict] = {
        "scan_range_m": "scan-range", "max_hop_m": "max-hop", "robot_radius_m": "robot-radius", "start_xy_m": "start",
        "capture_time_s": "capture-time", "speed_mps": "speed", "candidate_spacing_m": "candidate-spacing",
        "roadmap_max_edge_m": "roadmap-max-edge", "tsp_time_limit_s": "tsp-time", "clean_speck_m": "clean-speck",
        "clean_sliver_m": "clean-sliver", "clean_glimpse_share": "clean-glimpse",
        "obstacle_length_m": "obstacle-length", "min_gain_m2": "min-gain",
        "grid_spacing_m": "grid-spacing", "lane_spacing_m": "lane-spacing", "gkvm_length_scale_m": "gkvm-length-scale",
        "gkvm_variance_threshold": "gkvm-threshold", "gkvm_max_viewpoints": "gkvm-budget",
        "nbv_lambda_per_m": "nbv-lambda", "thorough_time_s": "thorough-time"}
    """Command-line spelling of the fields (scanbot/options.py); the rest are the field names with dashes."""
    CHOICES: ClassVar[dict] = {"method": METHOD_NAMES, "effort": ("fast", "thorough"), "certificate": ("hop", "cover")}
    METAVARS: ClassVar[dict] = {"start_xy_m": "X,Y"}
    DERIVED: ClassVar[frozenset] = frozenset({"eta_resolved", "clean_sliver_resolved_m", "certificate_resolved"})
    """Keys ``to_dict`` adds for the reader (resolved values); ``from_dict`` skips them."""

    method: str = "scanbot"
    """One of METHOD_NAMES."""
    scan_range_m: float = 2.0
    """A target cell is seen when its centre lies within this distance of the viewpoint (paper: r)."""
    max_hop_m: float = 2.0
    """Every scan needs an earlier scan within this distance and in line of sight (paper Eq. 5)."""
    robot_radius_m: float = 0.3
    """A cell is reachable when its clearance to the nearest non-free cell is at least this."""
    coverage: float = 0.99
    """Stop adding viewpoints once this fraction of the region's target cells is seen (0 < c <= 1)."""
    start_xy_m: tuple[float, float] | None = None
    """Robot start in the map frame. Picks the region to plan and the start of the tour."""
    eta: float | None = None
    """Penalty of one new (Steiner) viewpoint in psi (Eq. 7), 0 <= eta < 1. None: derived from
    capture_time_s and speed_mps so that one scan weighs as much as the metres driven meanwhile."""
    capture_time_s: float = 50.0
    """Time to capture one panorama (paper: about 50 s)."""
    speed_mps: float = 0.5
    """Mean driving speed, for the scan-time estimate and the derived eta."""
    candidate_spacing_m: float = 0.1
    """Viewpoint candidates are the reachable cells on a lattice of about this spacing."""
    roadmap_max_edge_m: float = 6.0
    """Longest Delaunay edge kept in the roadmap G_r (the 'relaxed' range); longer ones are cut."""
    tsp_time_limit_s: float = 0.0
    """0: OR-Tools local search to a local optimum. >0: guided local search for this long."""
    effort: str = "fast"
    """fast: one greedy cover and its local search, then fast_moves moves of an iterated local search (each
    cutting a branch of the hop graph and covering the hole again; about 1 s on a 25 m x 25 m floor at
    0.1 m). thorough: thorough_moves moves, whose local searches also swap two viewpoints for one, and the
    tours of the best covers compared (seconds to a minute)."""
    fast_moves: int = 20
    """fast: the moves of the search (0.013-0.028 s each on the paper's maps, 2 cores). 0: the greedy cover and
    its local search alone (under a second on a paper map). On the paper's six maps 0 / 10 / 15 / 20 / 25 / 30 / 40
    moves gave 358 / 354 / 349 / 347 / 348 / 349 / 346 viewpoints in all (docs/formats.md, "Effort")."""
    thorough_moves: int = 250
    """thorough: the number of moves of the search (each about as costly as the local search)."""
    thorough_time_s: float = 60.0
    """thorough: no move begins after this many seconds of search."""
    certificate: str | None = None
    """The proven lower bound on the viewpoints (plan.json ``lower_bound``, plan/bound.py): "hop", the
    set-cover LP with the hop rule's rows (3-8 s on a 25 m x 25 m floor at 0.1 m, 2 cores); "cover", the
    set-cover LP alone (a tenth of a second; looser where the hop rule binds: corridors, open rooms).
    None (auto): hop for a thorough plan, cover for a fast one."""
    prune: bool = True
    """After the greedy cover, drop viewpoints whose scans are redundant (keeps the hop chain)."""
    clean: bool = True
    """Clean the map before planning (plan/clean.py, docs/formats.md "Map cleaning"): speckle in open
    floor becomes free, free slivers, spray fans and gaps in walls narrower than clean_sliver_m go."""
    clean_speck_m: float = 0.15
    """Cleaning: a cluster of non-free cells that fits in a square of this side, in open floor, is speckle."""
    clean_sliver_m: float | None = None
    """Cleaning: free parts narrower than this go. None: the robot radius (at least 3 cells)."""
    clean_glimpse_share: float = 0.5
    """Cleaning: a free cell from which more than this share of directions run into unknown space within
    the scan range is a glimpse through a door or glass (a spray fan), not floor, and goes. 0.5 keeps floor
    beside one straight frontier; 1 keeps every glimpse (the step is off)."""
    obstacle_length_m: float = 1.0
    """Length scale of the obstacle term of phi (Eq. 6), exp(-d_obs / obstacle_length_m), d_obs the
    clearance in metres. 1 m: the paper's exp(-d_obs) in metres."""
    min_gain_m2: float = 0.25
    """The set cover adds no viewpoint that newly sees less than this much target area (m2), unless the
    hop rule needs it as a relay. 0: any gain counts (the paper's rule)."""
    grid_spacing_m: float = 2.0
    """grid: spacing of the square grid of scans (Matterport advises 1.5-2.5 m)."""
    lane_spacing_m: float | None = None
    """bcd, contour: spacing of the lanes or offset tracks. None: the scan range."""
    gkvm_length_scale_m: float | None = None
    """gkvm: RBF kernel length scale. None: the scan range (the kernel reaches as far as the sensor)."""
    gkvm_variance_threshold: float = 0.5
    """gkvm: stop once no target sample has a posterior variance above this (prior variance 1)."""
    gkvm_max_viewpoints: int = 0
    """gkvm: budget of pseudo-observations (0: no budget)."""
    nbv_lambda_per_m: float = 0.25
    """nbv: distance weight lambda in gain * exp(-lambda * distance)."""

    def __post_init__(self) -> None:
        if self.method not in METHOD_NAMES:
            raise ConfigError(f"method must be one of {', '.join(METHOD_NAMES)}, got {self.method!r}")
        positive = ("scan_range_m", "max_hop_m", "capture_time_s", "speed_mps", "candidate_spacing_m", "obstacle_length_m",
                    "roadmap_max_edge_m", "grid_spacing_m", "gkvm_variance_threshold")
        for name in positive:
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ConfigError(f"{name} must be a positive number, got {val!r}")
        if not (math.isfinite(self.robot_radius_m) and self.robot_radius_m >= 0):
            raise ConfigError(f"robot_radius_m must be >= 0, got {self.robot_radius_m!r}")
        if not (0 < self.coverage <= 1):
            raise ConfigError(f"coverage must be in (0, 1], got {self.coverage!r}")
        for name in ("clean_speck_m", "min_gain_m2"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ConfigError(f"{name} must be a number >= 0, got {val!r}")
        if self.clean_sliver_m is not None and not (math.isfinite(self.clean_sliver_m) and self.clean_sliver_m >= 0):
            raise ConfigError(f"clean_sliver_m must be a number >= 0, got {self.clean_sliver_m!r}")
        if not (0.5 <= self.clean_glimpse_share <= 1):
            raise ConfigError(f"clean_glimpse_share must be in [0.5, 1] (below one half, floor beside a straight "
                              f"frontier would go), got {self.clean_glimpse_share!r}")
        if self.eta is not None and not (0 <= self.eta < 1):
            raise ConfigError(f"eta must be in [0, 1), got {self.eta!r}")
        if not (math.isfinite(self.tsp_time_limit_s) and self.tsp_time_limit_s >= 0):
            raise ConfigError(f"tsp_time_limit_s must be >= 0, got {self.tsp_time_limit_s!r}")
        for name in ("lane_spacing_m", "gkvm_length_scale_m"):
            val = getattr(self, name)
            if val is not None and not (math.isfinite(val) and val > 0):
                raise ConfigError(f"{name} must be a positive number, got {val!r}")
        if not (math.isfinite(self.nbv_lambda_per_m) and self.nbv_lambda_per_m >= 0):
            raise ConfigError(f"nbv_lambda_per_m must be >= 0, got {self.nbv_lambda_per_m!r}")
        if self.certificate not in (None, "hop", "cover"):
            raise ConfigError(f"certificate must be hop or cover, got {self.certificate!r}")
        if self.effort not in ("fast", "thorough"):
            raise ConfigError(f"effort must be fast or thorough, got {self.effort!r}")
        for name in ("fast_moves", "thorough_moves"):
            val = getattr(self, name)
            if not (isinstance(val, int) and not isinstance(val, bool) and val >= 0):
                raise ConfigError(f"{name} must be an integer >= 0, got {val!r}")
        if not (math.isfinite(self.thorough_time_s) and self.thorough_time_s >= 0):
            raise ConfigError(f"thorough_time_s must be >= 0, got {self.thorough_time_s!r}")
        if self.gkvm_max_viewpoints < 0:
            raise ConfigError(f"gkvm_max_viewpoints must be >= 0, got {self.gkvm_max_viewpoints!r}")
        if self.start_xy_m is not None:
            if len(self.start_xy_m) != 2 or not all(math.isfinite(v) for v in self.start_xy_m):
                raise ConfigError(f"start must be two finite numbers x,y, got {self.start_xy_m!r}")

    @property
    def eta_resolved(self) -> float:
        """eta as used in psi = (1 - eta) * length_m + eta * n_new."""
        if self.eta is not None:
            return self.eta
        metres_per_scan = self.capture_time_s * self.speed_mps
        return metres_per_scan / (1.0 + metres_per_scan)

    @property
    def clean_sliver_resolved_m(self) -> float:
        return self.robot_radius_m if self.clean_sliver_m is None else self.clean_sliver_m

    @property
    def certificate_resolved(self) -> str:
        if self.certificate is not None:
            return self.certificate
        return "hop" if self.effort == "thorough" else "cover"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["start_xy_m"] = list(self.start_xy_m) if self.start_xy_m is not None else None
        d["eta_resolved"] = self.eta_resolved
        d["clean_sliver_resolved_m"] = self.clean_sliver_resolved_m
        d["certificate_resolved"] = self.certificate_resolved
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "plan settings") -> "PlanConfig":
        """From a file's dict: unknown keys and wrong types are errors (options.config_from_dict)."""
        from scanbot.options import config_from_dict
        return config_from_dict(cls, d, where)


PRESETS: dict[str, PlanConfig] = {
    "default": PlanConfig(),
    "tiny": PlanConfig(candidate_spacing_m=0.2),
}
