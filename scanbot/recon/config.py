"""Reconstruction settings: one dataclass, units in the names, saved beside the results."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import ClassVar

from scanbot.errors import ConfigError


@dataclass(frozen=True)
class ReconConfig:
    FLAGS: ClassVar[dict] = {"tsdf_voxel_m": "voxel", "tsdf_trunc_m": "trunc", "tile_m": "tile",
                             "min_overlap": "min-overlap", "pair_radius_m": "pair-radius", "max_hop_m": "max-hop",
                             "visual_check": "visual", "max_range_m": "cloud-max-range",
                             "prior_sigma_m": "prior-sigma", "tolerance_m": "tolerance"}
    """Command-line spelling of the fields (scanbot/options.py); the rest are the field names with dashes."""
    CHOICES: ClassVar[dict] = {"priors": ("capture", "visual")}

    cloud_voxel_m: float = 0.04
    """Clouds are voxel-downsampled to this before registration (the finest ICP scale)."""
    normal_radius_m: float = 0.12
    max_range_m: float = 8.0
    """Depth beyond this is dropped from the clouds (noise grows with range)."""
    icp_voxels_m: tuple[float, ...] = (0.12, 0.04)
    icp_max_distances_m: tuple[float, ...] = (0.25, 0.08)
    icp_iterations: tuple[int, ...] = (20, 12)
    icp_max_points: int = 20000
    """ICP moves a random sample of at most this many source points (the target keeps all of them), and
    overlap and RMSE are measured on such samples of both clouds (against all the other's points); the
    free-space test and the information matrix use every point."""
    normal_offset_m: float = 0.3
    """ICP runs on the clouds shifted this far along their normals (which face the camera): a surface
    seen from the same side by both scans moves with itself, while the two faces of a thin wall,
    seen from opposite sides, move 2 x this further apart and can no longer be matched."""
    degenerate_ratio: float = 0.1
    """A translation whose point-to-plane information is below this share of the strongest is one the
    surfaces do not measure (a corridor's axis): the pair's information leaves it out (Zhang et al. 2016)."""
    icp_effective_points: float = 50.0
    """The pair information counts this many independent point-to-plane matches over the pair's noise
    variance (register.pair_information; measured on real pairs: docs/formats.md, "Registration
    thresholds")."""
    colored_icp: bool = True
    """Refine with colour-assisted ICP (robust Tukey kernel) at the finest scale."""
    colored_icp_max_distance_m: float = 0.04
    colored_icp_iterations: int = 10
    tukey_k: float = 0.05
    overlap_tau_m: float = 0.05
    """A point overlaps when the other cloud has a point within tau after alignment."""
    min_rough_overlap: float = 0.2
    rough_overlap_tol_m: float = 0.25
    """A loop-closure candidate is only registered when, from its start, at least this share of its
    points lands within the tolerance of the other panorama's range (the free-space test, loosely)."""
    min_overlap: float = 0.2
    """A pair is accepted with an overlap ratio (share of the smaller cloud) of at least this (pairs
    through doorways see little of each other; the free-space test, not the overlap, is what tells a
    wrong transform: on the benchmarks' 171 pairs, overlap 0.2-0.3 held 5 right results and 1 near
    miss, and every gross error failed the free-space test)."""
    min_free_space: float = 0.74
    """... and when at least this share of the points that meet the other scan's range agree with it
    rather than lie in front of it (register.free_space): the 5 % quantile of right results on real
    Matterport Pro pairs (benchmarks/gate_bench.py): right 0.74 / 0.82 / 0.85 (5 / 25 / 50 %: glass,
    mirrors and 6.4 cm range steps), wrong 0.42 / 0.53 / 0.69 (50 / 75 / 95 %); renders' right pairs lie
    above 0.9."""
    max_back_facing: float = 0.15
    """... and when at most this share of the agreeing points faces away from the other scan's camera
    (register.free_space: one surface seen from its two sides, as a wall's two faces matched through it):
    half again the largest share of the 178 right results on real Matterport Pro pairs
    (benchmarks/gate_bench.py: 0.009 / 0.043 / 0.103 at 50 / 95 / 99 %, max 0.103: normals of thin things
    and of 6.4 cm range steps); renders' right pairs reach 0.011 with clean depth and 0.045 with the
    real-like preset's range steps, a wall matched through its two faces gives 0.3-0.96."""
    max_rmse_m: float = 0.03
    """Inlier RMSE limit for clean depth; overlap_tau_m, max_rmse_m, the finest ICP distance, the colour
    ICP distance, feature_tol_m all grow with the pair's depth noise
    (register.pair_gates)."""
    gate_translation_m: float = 0.5
    gate_rotation_deg: float = 10.0
    """The least gate: a result further than this from its start is rejected. The gate of a pair grows
    by 3 sigma of the start's uncertainty (prior drift over the legs no registered pair spans)."""
    step_floor_m_per_m: float = 0.72
    """Every pair's translation is known no better than this times the range's quantisation step, per axis,
    in the bounds (incremental.Registration.pair_floor): on real Matterport Pro pairs (6.4 cm steps) that
    pass the gates, ICP lands a median 7.1 cm from Matterport's alignment even when started 2 cm from it
    (benchmarks/gate_bench.py): sigma 4.6 cm per axis (the median over 1.54, the median norm of a 3D
    normal), 0.72 steps."""
    step_floor_rad_per_m: float = 0.26
    """The same for rotation (radians per metre of step): a median 1.49 deg there, 0.97 deg per axis."""
    prior_sigma_m: float = 0.3
    """Sigma (per axis, metres) of the priors' motion from one scan to the next when capture.json states no
    drift model (imported scans: poses from a floor plan, a tape or another tool)."""
    prior_sigma_deg: float = 8.0
    """The same for rotation (degrees)."""
    registered_sigma_m: float = 0.01
    registered_sigma_deg: float = 0.2
    """The uncertainty a registered pair leaves in the composed poses, for the gates of later pairs."""
    gnc_inlier_probability: float = 0.999
    """A pair factor is an inlier of the factor graph while its chi-square is under this quantile of the
    chi-square distribution of 6 degrees of freedom (GNC with a truncated least squares loss)."""
    tolerance_m: float = 0.03
    """A scan is registered when the 95 % bound of its position (relative to scan 0 and to each hop
    neighbour, along the worst direction) is within this (metres) ..."""
    tolerance_deg: float = 1.0
    """... and the 95 % bound of its rotation within this (degrees)."""
    loop_rounds: int = 3
    """Loop-closure rounds after the chain: each picks and starts its pairs from the composed poses."""
    pair_radius_m: float | None = None
    """Candidate pairs: consecutive scans plus all pairs whose priors lie this close. None: 2 x max hop."""
    max_hop_m: float | None = None
    """Hop limit for the overlap verdict. None: the plan's, or 2.0 m."""
    global_fallback: bool = True
    """Retry poor consecutive pairs and pairs within the hop limit with FPFH + RANSAC (the pairs the
    overlap verdict needs; long loop-closure candidates are simply rejected)."""
    fpfh_voxel_m: float = 0.1
    ransac_iterations: int = 100000
    visual_check: bool = True
    """SIFT features of every scan, lifted by its depth: verified matches judge every pair (a result they
    contradict is rejected), start pairs whose start is poor, pin corridors, and place --priors visual."""
    visual_min_matches: int = 15
    """Verified matches needed before the features have a vote."""
    visual_min_share: float = 0.5
    """A result must explain at least this share of the verified matches (when they have a vote)."""
    feature_tol_m: float = 0.1
    """Lifted matches agree with a motion within this (it grows with depth noise)."""
    visual_max_features: int = 5000
    """SIFT features found per panorama (strongest first). ``--priors visual`` matches all of them: with
    2,000 the office demo's pairs through a doorway had 3-11 verified matches and could not be placed,
    with 5,000 they have 44-57, each fit within 2 cm of the truth."""
    visual_pair_features: int = 2000
    """The strongest this many judge a pair and pin its degenerate directions: the weaker ones add matches
    but not accuracy (with all 5,000, the short-reach close-loop scene's degenerate pairs were pinned by
    features three times as often and its ATE went from 3.9 to 8.3 cm)."""
    visual_width: int = 768
    """The least width (px) a panorama is resized to for the visual check."""
    visual_scale: float = 0.75
    """Panoramas are resized to this share of their width, and to at least ``visual_width`` px, for the
    visual check (visual.feature_width): 768 px on the 1024 px renders the features were measured on;
    1536 px on a 2048 px real Matterport panorama, where 768 px gave 535-1,193 features and the chain of
    verified matches broke at its third scan (docs/formats.md, "How it works", step 1)."""
    priors: str = "capture"
    """"capture": the priors in capture.json; "visual": ignore them and place the scans from verified
    SIFT matches lifted by depth (for real captures without poses)."""
    tsdf_voxel_m: float = 0.025
    tsdf_trunc_m: float = 0.08
    tsdf_depth_max_m: float = 6.0
    tsdf_weight_threshold: float = 0.5
    """Keep voxels whose weight is above this (Open3D's default 3 drops surfaces seen by few scans)."""
    tile_m: float = 8.0
    """Fusion works on square tiles of the floor about this wide (whole voxel blocks), one job each."""
    cache_clouds: int = 12
    """How many prepared clouds stay in memory at once in each process (the rest wait on disk)."""

    def __post_init__(self) -> None:
        for name in ("cloud_voxel_m", "normal_radius_m", "max_range_m", "overlap_tau_m", "max_rmse_m",
                     "gate_translation_m", "gate_rotation_deg", "fpfh_voxel_m",
                     "icp_effective_points", "prior_sigma_m", "prior_sigma_deg", "tolerance_m", "tolerance_deg", "tsdf_voxel_m", "tsdf_trunc_m",
                     "tsdf_depth_max_m", "colored_icp_max_distance_m", "tukey_k", "tile_m", "visual_width", "visual_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a positive number, got {v!r}")
        if not (len(self.icp_voxels_m) == len(self.icp_max_distances_m) == len(self.icp_iterations) >= 1):
            raise ConfigError("icp_voxels_m, icp_max_distances_m and icp_iterations need the same length")
        if list(self.icp_voxels_m) != sorted(self.icp_voxels_m, reverse=True):
            raise ConfigError("icp_voxels_m must decrease")
        if not 0.5 < self.gnc_inlier_probability < 1:
            raise ConfigError(f"gnc_inlier_probability must be in (0.5, 1), got {self.gnc_inlier_probability!r}")
        if not 0 <= self.min_overlap <= 1:
            raise ConfigError(f"min_overlap must be in [0, 1], got {self.min_overlap!r}")
        if self.priors not in ("capture", "visual"):
            raise ConfigError(f"priors must be 'capture' or 'visual', got {self.priors!r}")
        if self.tsdf_trunc_m < self.tsdf_voxel_m:
            raise ConfigError("tsdf_trunc_m must be at least one voxel")
        for name in ("pair_radius_m", "max_hop_m"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ConfigError(f"{name} must be positive, got {v!r}")

    def updated(self, changes: dict) -> "ReconConfig":
        """This config with ``changes``; a finer TSDF voxel without a truncation keeps 3 voxels of it."""
        changes = dict(changes)
        if "tsdf_voxel_m" in changes and "tsdf_trunc_m" not in changes:
            changes["tsdf_trunc_m"] = max(self.tsdf_trunc_m, 3 * changes["tsdf_voxel_m"])
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict, where: str = "recon settings") -> "ReconConfig":
        """From a file's dict: unknown keys and wrong types are errors (options.config_from_dict)."""
        from scanbot.options import config_from_dict
        return config_from_dict(cls, d, where)


RECON_PRESETS = {
    "default": ReconConfig(),
    # 256-px panoramas sample a wall 7 cm apart at 3 m: their point-to-point RMSE is sampling, not misfit
    "tiny": ReconConfig(visual_check=False, tsdf_voxel_m=0.04, tsdf_trunc_m=0.12, tile_m=2.56, max_rmse_m=0.045),
}
