"""Pairwise registration: multi-scale point-to-plane ICP from the prior, colour-assisted refinement with a
robust kernel, a gated global fallback (FPFH + RANSAC), and the overlap measures of every pair."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from scanbot.geometry import invert, rotation_angle_deg
from scanbot.recon.clouds import to_tensor_cloud
from scanbot.recon.config import ReconConfig
from scanbot.recon.icp import ScanPrep, global_start, icp


@dataclass
class PairRecord:
    source_idx: int
    target_idx: int
    source_id: str
    target_id: str
    consecutive: bool
    prior_distance_m: float
    """Distance between the two scans in the poses the pair was started from."""
    line_of_sight: bool | None
    round: int = 0
    """0: the tour's chain (from the priors); 1, 2, ...: loop closures from the composed poses."""
    gate_m: float | None = None
    gate_deg: float | None = None
    """How far the result may lie from its start (None: the start is not trusted, no gate)."""
    target_from_source: list = field(default_factory=list)
    fitness: float = 0.0
    inlier_rmse_m: float = 0.0
    overlap: float = 0.0
    information: list = field(default_factory=list)
    accepted: bool = False
    reason: str = ""
    method: str = ""
    """The start: "icp" (the prior), "features+icp" or "fpfh+icp"."""
    deviation_from_prior_m: float = 0.0
    deviation_from_prior_deg: float = 0.0
    free_space: float = 0.0
    """Share of the points that, seen from the other scan, agree with its range rather than lie in
    front of it (in space the other scan saw through): near 1 for a right transform."""
    back_facing: float = 0.0
    """Share of the agreeing points whose surface faces away from the other scan's camera: near 0 for a
    right transform (register.free_space)."""
    visual_matches: int | None = None
    """Verified SIFT matches: lifted by depth, they agree on one rigid motion (None: no features)."""
    visual_explained: int | None = None
    """How many of those the accepted transform explains."""
    pruned: bool = False       # accepted, then rejected by the factor graph (GNC) as an outlier
    residual_m: float | None = None
    residual_deg: float | None = None
    """Disagreement with the final pose graph (accepted pairs)."""
    degenerate_directions: int = 0
    """Translations the pair's information holds only weakly (a corridor's axis): the factor graph takes
    them from the other factors (``pair_information``)."""
    weakest_sigma_m: float | None = None
    """1 sigma of the pair's translation along its weakest direction, from its information alone."""
    noise_scale: float = 1.0
    """How much the pair's tolerances grew with its depth noise (register.pair_gates)."""
    time_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _deviation(t: np.ndarray, prior: np.ndarray) -> tuple[float, float]:
    d = invert(prior) @ t
    return float(np.linalg.norm(d[:3, 3])), rotation_angle_deg(d[:3, :3])


def _adjoint(t: np.ndarray) -> np.ndarray:
    """6 x 6 adjoint of a rigid motion in GTSAM's tangent order (rotation, translation): xi_target = Ad xi_source."""
    import gtsam
    return gtsam.Pose3(np.asarray(t, dtype=float)).AdjointMap()


def point_to_plane_hessian(source: dict, target: dict, target_tree, t: np.ndarray,
                           max_dist_m: float) -> np.ndarray | None:
    """The point-to-plane Hessian per match (6 x 6, target frame, rotation then translation) of the source
    points moved by ``t`` against the target's planes: J = [q x n, n] per match within ``max_dist_m``.
    None when fewer than 6 points match."""
    from scanbot.geometry import transform_points

    q = transform_points(t, source["points"].astype(np.float64))
    d, i = target_tree.query(q, distance_upper_bound=max_dist_m)
    ok = np.isfinite(d)
    if ok.sum() < 6:
        return None
    q, n = q[ok], target["normals"][i[ok]].astype(np.float64)
    jac = np.hstack([np.cross(q, n), n])                 # d residual / d (rotation, translation), target frame
    return jac.T @ jac / len(jac)


def weak_translations(hessian: np.ndarray, ratio: float) -> np.ndarray:
    """Translations (3, k unit columns, the Hessian's frame) whose information is below ``ratio`` of the
    strongest: the ones the surfaces do not measure (a corridor's axis; Zhang et al. 2016). What the
    Hessian holds there is the noise of the estimated normals, not the surfaces."""
    ev, vec = np.linalg.eigh(0.5 * (hessian[3:, 3:] + hessian[3:, 3:].T))
    return vec[:, ev < ratio * ev.max()]


def pair_information(hessian: np.ndarray | None, t: np.ndarray, sigma_m: float, effective_points: float,
                     ratio: float, unmeasured: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The information (6 x 6, GTSAM order, the pair factor's residual in the source frame) of a point-to-plane
    alignment: the Hessian per match times ``effective_points`` over the pair's noise variance, its weak
    translations taken out. Its shape is what the surfaces measure (a corridor's walls nothing along its
    axis); its scale counts ``effective_points`` independent matches (the matches of one pair share their
    errors: calibration, depth quantisation, the surfaces' shape), not every point (docs/formats.md,
    "Registration thresholds"). ``unmeasured`` (3, k unit columns): translations the result took from its
    start rather than from the surfaces (``Pair.icp``); they are left out too, whatever the Hessian at
    ``t`` says (one within 20 deg of a weak translation is that one). Returns the information and the
    number of weak translations."""
    if hessian is None:
        return np.zeros((6, 6)), 3
    weak = weak_translations(hessian, ratio)
    for axis in (unmeasured.T if unmeasured is not None else ()):  # add those more than 20 deg off the weak ones
        rest = axis - weak @ (weak.T @ axis)
        if np.linalg.norm(rest) > np.sin(np.radians(20.0)):
            weak = np.column_stack([weak, rest / np.linalg.norm(rest)])
    keep = np.eye(6)
    keep[3:, 3:] -= weak @ weak.T
    ad = _adjoint(t)
    info_target = keep @ hessian @ keep * effective_points / max(sigma_m, 0.005) ** 2
    return ad.T @ info_target @ ad, int(weak.shape[1])


def feature_information(points_source: np.ndarray, t: np.ndarray, sigma_m: float) -> np.ndarray:
    """The information (as ``pair_information``) of lifted feature matches, point to point, each match
    an independent measurement of sigma per axis."""
    from scanbot.geometry import transform_points

    q = transform_points(t, np.asarray(points_source, dtype=np.float64))
    # J = [-[q]x, I] per match: sum J^T J = [[sum |q|^2 I - q q^T, [q]x], [-[q]x, n I]] with [q]x of sum q
    s = q.sum(axis=0)
    sx = np.array([[0.0, -s[2], s[1]], [s[2], 0.0, -s[0]], [-s[1], s[0], 0.0]])
    info_target = np.block([[(q * q).sum() * np.eye(3) - q.T @ q, sx], [-sx, len(q) * np.eye(3)]])
    ad = _adjoint(t)
    return ad.T @ info_target @ ad / sigma_m ** 2


@dataclass(frozen=True)
class PairGates:
    """The tolerances of one pair, from the depth quality of its two scans (docs/formats.md,
    "Registration thresholds"): the config's values hold for clean depth and grow with the noise."""
    sigma_m: float
    scale: float
    tau_m: float
    max_rmse_m: float
    icp_max_distances_m: tuple[float, ...]
    colored_max_m: float
    feature_tol_m: float


def pair_gates(source: dict, target: dict, config: ReconConfig, step_m: float = 0.001) -> PairGates:
    """sigma = sqrt(noise_a^2 + noise_b^2 + step^2 / 6) (each cloud's measured surface noise, the capture's
    range step as uniform quantisation on both); every distance tolerance is scaled by
    max(1, 3 sigma / overlap_tau_m)."""
    na, nb = float(source.get("noise_m", 0.0)), float(target.get("noise_m", 0.0))
    sigma = float(np.sqrt(na ** 2 + nb ** 2 + step_m ** 2 / 6.0))
    k = max(1.0, 3.0 * sigma / config.overlap_tau_m)
    return PairGates(sigma, k, k * config.overlap_tau_m, k * config.max_rmse_m,
                     tuple(max(d, k * config.icp_max_distances_m[-1]) for d in config.icp_max_distances_m),
                     k * config.colored_icp_max_distance_m, k * config.feature_tol_m)


def free_space(source: dict, target: dict, target_from_source: np.ndarray, tol_m: float) -> tuple[int, int, int, int]:
    """Source points seen from the target camera, against the target's range panorama: (agree, in front,
    back-facing, points). A point agrees when its range is within the tolerance of the target's range at
    its pixel, and is in front when it is nearer: then the target saw through where the source says a
    surface is, which a right transform hardly ever gives. The tolerance grows by one pixel's arc with
    range. An agreeing point is back-facing when its normal (towards the source camera) points away from
    the target camera: the two scans see one surface from its two sides, as when a transform puts the
    far face of a wall on the near one (the normal-compatibility test of ICP correspondences, e.g.
    KinectFusion, Newcombe et al. 2011)."""
    from scanbot.geometry import ray_to_pixel, transform_points

    pano = target["range_pano"]
    h, w = pano.shape
    p = transform_points(target_from_source, source["points"].astype(np.float64))
    r = np.linalg.norm(p, axis=1)
    i, j = ray_to_pixel(p, w, h)
    rt = pano[np.clip(np.rint(i).astype(np.int64), 0, h - 1), np.mod(np.rint(j).astype(np.int64), w)]
    have = rt > 0
    tol = tol_m + r * (2 * np.pi / w)
    agree = have & (np.abs(r - rt) <= tol)
    front = have & (r < rt - tol)
    n = source["normals"][agree].astype(np.float64) @ target_from_source[:3, :3].T
    back = int((np.einsum("ij,ij->i", p[agree], n) > 0).sum())
    return int(agree.sum()), int(front.sum()), back, len(r)


def free_space_both(source: dict, target: dict, t: np.ndarray, tol_m: float) -> tuple[float, float, float]:
    """(agreement share, rough overlap, back-facing share) over both directions: agree / (agree + in
    front), the agreeing share of the smaller cloud, and back-facing / agree."""
    a1, f1, b1, n1 = free_space(source, target, t, tol_m)
    a2, f2, b2, n2 = free_space(target, source, invert(t), tol_m)
    share = (a1 + a2) / max(a1 + a2 + f1 + f2, 1)
    rough = (a1 / max(n1, 1)) if n1 <= n2 else (a2 / max(n2, 1))
    return float(share), float(rough), (b1 + b2) / max(a1 + a2, 1)


class Trees:
    """The KD-trees of a pair's two clouds, built once and shared by every measure of the pair (or given:
    a worker keeps the trees of the scans it registers, ``CloudStore.tree``)."""

    def __init__(self, source: dict, target: dict, given: tuple | None = None):
        from scipy.spatial import cKDTree
        self.source, self.target = given or (cKDTree(source["points"]), cKDTree(target["points"]))


def overlap_measures(source: dict, target: dict, trees: Trees, t: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(overlap, fitness, inlier rmse): fitness = share of the source with a target point within tau,
    overlap = the same share for the smaller of the two clouds (both directions measured). ``source``
    and ``target`` may be random samples of the clouds whose full trees ``trees`` holds."""
    from scanbot.geometry import transform_points

    d_fwd, _ = trees.target.query(transform_points(t, source["points"].astype(np.float64)), distance_upper_bound=tau)
    d_bwd, _ = trees.source.query(transform_points(invert(t), target["points"].astype(np.float64)),
                                  distance_upper_bound=tau)
    hit_f, hit_b = np.isfinite(d_fwd), np.isfinite(d_bwd)
    fitness = float(hit_f.mean()) if len(d_fwd) else 0.0
    smaller_is_source = trees.source.n <= trees.target.n
    overlap = fitness if smaller_is_source else (float(hit_b.mean()) if len(d_bwd) else 0.0)
    rmse = float(np.sqrt(np.mean(d_fwd[hit_f] ** 2))) if hit_f.any() else 0.0
    return overlap, fitness, rmse


def along_start(t: np.ndarray, start: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """``t`` (target_from_source) with its translation along ``axes`` (unit rows, target frame) put back
    where ``start`` had it, for the rotation of ``t``."""
    out = t.copy()
    step = t[:3, 3] - (t[:3, :3] @ np.linalg.inv(start[:3, :3]) @ start[:3, 3])   # translation moved since start
    out[:3, 3] -= axes.T @ (axes @ step)
    return out


def _thinned(cloud: dict, n: int, rng: np.random.Generator) -> dict:
    """A random sample of at most n of the cloud's points (all its per-point arrays)."""
    m = len(cloud["points"])
    if m <= n:
        return cloud
    pick = np.sort(rng.choice(m, n, replace=False))
    return {k: (v[pick] if isinstance(v, np.ndarray) and v.ndim and len(v) == m else v) for k, v in cloud.items()}


class Pair:
    """Two prepared clouds (camera frames) made ready to register: samples, trees, tensor clouds, the
    pair's gates and its verified feature matches. ``icp(start)`` refines a start, ``measure(t, start)``
    gives the statistics the gates judge (``judge``); benchmarks/gate_bench.py measures the same on real
    pairs."""

    def __init__(self, source: dict, target: dict, config: ReconConfig, step_m: float = 0.001,
                 features: tuple[dict, dict] | None = None, seed: int = 0, trees: tuple | None = None,
                 preps: tuple[ScanPrep, ScanPrep] | None = None):
        from scanbot.recon import visual

        self.source, self.target, self.config, self.step_m = source, target, config, step_m
        self.gates = pair_gates(source, target, config, step_m)
        self.rng = np.random.default_rng(seed)
        self.trees = Trees(source, target, trees)
        self.thin = _thinned(source, config.icp_max_points, self.rng)   # ICP moves a sample of the source
        self.thin_t = _thinned(target, config.icp_max_points, self.rng)  # overlap and RMSE are measured on samples
        self.src_icp = to_tensor_cloud(self.thin)
        self.src_off = to_tensor_cloud(self.thin, config.normal_offset_m)
        self.preps = preps or (ScanPrep(source, config), ScanPrep(target, config))
        self._hessian: tuple[bytes, np.ndarray | None] | None = None
        self.pa = self.pb = np.zeros((0, 3))
        self.t_feat, self.n_feat, self.has_features = None, 0, features is not None
        if features is not None:
            self.pa, self.pb = visual.lifted_matches(*(visual.strongest(f, config.visual_pair_features)
                                                       for f in features))
            self.t_feat, inl = visual.feature_fit(self.pa, self.pb, self.gates.feature_tol_m, self.rng)
            self.n_feat = int(inl.sum()) if self.t_feat is not None else 0
        self.feature_vote = self.t_feat is not None and self.n_feat >= config.visual_min_matches

    def hessian(self, t: np.ndarray) -> np.ndarray | None:
        """The point-to-plane Hessian at ``t`` (the last one is kept: ``information`` asks for the result's
        again)."""
        key = np.asarray(t, dtype=float).tobytes()
        if self._hessian is None or self._hessian[0] != key:
            self._hessian = (key, point_to_plane_hessian(self.thin, self.target, self.trees.target, t,
                                                         self.gates.icp_max_distances_m[-1]))
        return self._hessian[1]

    def icp(self, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ICP from ``start``; along the translations the surfaces do not measure the result keeps the
        start's (degeneracy-aware ICP's solution remapping, Zhang et al. 2016): sliding there would carry
        the pair into another basin, and its information says nothing there either. Returns the result
        and those translations (3, k unit columns, target frame): ``information`` leaves them out."""
        t = icp(self.src_icp, self.src_off, self.preps[1], start, self.config, self.gates.icp_max_distances_m,
                self.gates.colored_max_m)
        h = self.hessian(t)
        if h is None:
            return t, np.zeros((3, 0))
        weak = weak_translations(h, self.config.degenerate_ratio)
        return (along_start(t, start, weak.T) if weak.shape[1] else t), weak

    def explained(self, t: np.ndarray) -> np.ndarray:
        from scanbot.recon import visual
        return visual.agreement(t, self.pa, self.pb, self.gates.feature_tol_m)

    def measure(self, t: np.ndarray, start: np.ndarray) -> dict:
        """overlap, fitness, rmse (m), free_space (agreement share), back_facing (share), dm / dd (from
        ``start``), explained."""
        ov, fit, rmse = overlap_measures(self.thin, self.thin_t, self.trees, t, self.gates.tau_m)
        fs, _, back = free_space_both(self.source, self.target, t, self.gates.tau_m)
        dm, dd = _deviation(t, start)
        return dict(overlap=ov, fitness=fit, rmse=rmse, dm=dm, dd=dd, free_space=fs, back_facing=back,
                    explained=int(self.explained(t).sum()))

    def judge(self, t: np.ndarray, m: dict, gate: tuple[float, float] | None) -> str:
        """Why the result ``t`` (measured ``m``) fails the gates, or "" when it passes."""
        config, gates = self.config, self.gates
        if gate is not None and (m["dm"] > gate[0] or m["dd"] > gate[1]):
            return f"{m['dm']:.2f} m / {m['dd']:.1f} deg from its start (gate {gate[0]:.2f} m / {gate[1]:.1f} deg)"
        if m["overlap"] < config.min_overlap:
            return f"overlap {m['overlap']:.2f} < {config.min_overlap:g}"
        if m["rmse"] > gates.max_rmse_m:
            return f"inlier RMSE {100 * m['rmse']:.1f} cm > {100 * gates.max_rmse_m:.1f} cm"
        if m["free_space"] < config.min_free_space:
            return (f"free-space test: {100 * (1 - m['free_space']):.0f} % of the matched points lie in space the "
                    f"other scan saw through (limit {100 * (1 - config.min_free_space):.0f} %)")
        if m["back_facing"] > config.max_back_facing:
            return (f"back-face test: {100 * m['back_facing']:.0f} % of the agreeing points face away from the other "
                    f"scan, a surface seen from its two sides (limit {100 * config.max_back_facing:.0f} %)")
        if self.feature_vote and m["explained"] < config.visual_min_share * self.n_feat:
            e = invert(self.t_feat) @ t
            return (f"verified features contradict it: it explains {m['explained']} of the {self.n_feat} "
                    f"matches that agree on one motion, {np.linalg.norm(e[:3, 3]):.2f} m / "
                    f"{rotation_angle_deg(e[:3, :3]):.1f} deg away")
        return ""

    def information(self, t: np.ndarray, unmeasured: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """The pair factor's information at ``t`` (the point-to-plane Hessian's, plus the verified matches'
        that ``t`` explains) and how many translations the surfaces left unmeasured (with ``unmeasured``,
        the ones ``icp`` kept from the start)."""
        gates = self.gates
        info, weak = pair_information(self.hessian(t), t, gates.sigma_m, self.config.icp_effective_points,
                                      self.config.degenerate_ratio, unmeasured)
        if self.feature_vote:
            info = info + feature_information(self.pa[self.explained(t)], t, gates.feature_tol_m)
        return info, weak


def register_pair(source: dict, target: dict, init: np.ndarray, record: PairRecord, config: ReconConfig,
                  seed: int = 0, fallback: bool = True, gate: tuple[float, float] | None = None,
                  trust_init: bool = True, features: tuple[dict, dict] | None = None,
                  step_m: float = 0.001, trees: tuple | None = None,
                  preps: tuple[ScanPrep, ScanPrep] | None = None) -> PairRecord:
    """Fill ``record`` with the registration of two prepared clouds (camera frames), started from
    ``init`` (target_from_source). The result must lie within ``gate`` (metres, degrees; default the
    config's floor) of the start unless ``trust_init`` is False; it is judged by overlap, RMSE, the
    free-space test and, with ``features`` (the two scans' lifted SIFT features), by the verified
    matches. Its starts, in order: the verified features' motion where they vote (they measure what
    blank or repeating geometry cannot, e.g. along a corridor), ``init``; then, when neither passes and
    ``fallback``, FPFH + RANSAC. The first result that passes the gates is the pair's. ``trees``: the
    two clouds' KD-trees (source, target) and ``preps`` their ``ScanPrep``, when already built."""
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    t0 = time.perf_counter()
    record.target_from_source = init.tolist()
    if len(source["points"]) < 50 or len(target["points"]) < 50:
        record.reason = "too few points to register"
        record.time_s = time.perf_counter() - t0
        return record
    gates = pair_gates(source, target, config, step_m)
    record.noise_scale = gates.scale
    if trust_init:
        gate = gate or (config.gate_translation_m, config.gate_rotation_deg)
        record.gate_m, record.gate_deg = float(gate[0]), float(gate[1])
    _, rough, _ = free_space_both(source, target, init, gates.tau_m + config.rough_overlap_tol_m)
    if rough < config.min_rough_overlap and not fallback:
        record.reason = f"little overlap seen from the start ({rough:.2f} < {config.min_rough_overlap:g}); not tried"
        record.overlap = rough
        record.time_s = time.perf_counter() - t0
        return record
    pair = Pair(source, target, config, step_m, features, seed, trees, preps)
    if features is not None:
        record.visual_matches = pair.n_feat
    starts = ([("features+icp", pair.t_feat)] if pair.feature_vote else []) + [("icp", init)]
    if fallback and config.global_fallback and trust_init:
        starts.append(("fpfh+icp", None))
    tried, ok, t, m, method, kept_axes = [], False, init, None, "icp", None
    for name, start in starts:
        if start is None:
            start = global_start(*pair.preps, init, config, seed)
            if start is None:
                continue
        t2, axes2 = pair.icp(start)
        m2 = pair.measure(t2, init)
        why2 = pair.judge(t2, m2, gate)
        if m is None or not why2:
            t, m, method, kept_axes = t2, m2, name, axes2
        if not why2:
            ok = True
            break
        tried.append((name, why2))
        if not fallback and name == "icp":
            break
    why = "" if ok else tried[0][1] + (f" (retried {'; '.join(f'{n}: {w}' for n, w in tried[1:])})"
                                      if len(tried) > 1 else "")
    record.target_from_source = t.tolist()
    record.overlap, record.fitness, record.inlier_rmse_m = m["overlap"], m["fitness"], m["rmse"]
    record.deviation_from_prior_m, record.deviation_from_prior_deg = m["dm"], m["dd"]
    record.free_space = m["free_space"]
    record.back_facing = m["back_facing"]
    record.visual_explained = m["explained"] if features is not None else None
    record.accepted, record.reason, record.method = ok, why, method
    if ok:
        info, record.degenerate_directions = pair.information(t, kept_axes)
        record.information = info.tolist()
        record.weakest_sigma_m = float(np.sqrt(np.linalg.eigvalsh(np.linalg.inv(info + 1e-8 * np.eye(6))[3:, 3:])[-1]))
    record.time_s = time.perf_counter() - t0
    return record
