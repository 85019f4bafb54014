"""Pairwise registration: multi-scale point-to-plane ICP from the prior, colour-assisted refinement with a
robust kernel, a gated global fallback (FPFH + RANSAC), and the overlap measures of every pair."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from scanbot.geometry import invert, rotation_angle_deg
from scanbot.recon.clouds import to_tensor_cloud
from scanbot.recon.config import ReconConfig


@dataclass
class PairRecord:
    source_idx: int
    target_idx: int
    source_id: str
    target_id: str
    consecutive: bool
    prior_distance_m: float
    line_of_sight: bool | None
    target_from_source: list = field(default_factory=list)
    fitness: float = 0.0
    inlier_rmse_m: float = 0.0
    overlap: float = 0.0
    information: list = field(default_factory=list)
    accepted: bool = False
    reason: str = ""
    method: str = ""          # "icp" | "global+icp"
    deviation_from_prior_m: float = 0.0
    deviation_from_prior_deg: float = 0.0
    visual_matches: int | None = None
    pruned: bool = False       # accepted, then dropped by the pose graph as inconsistent
    degenerate_directions: int = 0  # motions the geometry could not pin down (kept from the prior)
    time_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _deviation(t: np.ndarray, prior: np.ndarray) -> tuple[float, float]:
    d = invert(prior) @ t
    return float(np.linalg.norm(d[:3, 3])), rotation_angle_deg(d[:3, :3])


def rough_overlap(source: dict, target: dict, target_from_source: np.ndarray, tol_m: float,
                  width: int = 256) -> float:
    """Cheap overlap from the prior: the share of source points that, seen from the target camera, land
    within ``tol_m`` of the range the target panorama has there (a z-buffer of the target cloud)."""
    from scanbot.geometry import ray_to_pixel, transform_points

    h = width // 2

    def pix(p):
        r = np.linalg.norm(p, axis=1)
        i, j = ray_to_pixel(p, width, h)
        return np.clip(i.astype(np.int64), 0, h - 1) * width + np.mod(j.astype(np.int64), width), r

    zbuf = np.full(width * h, np.inf)
    k, r = pix(target["points"].astype(np.float64))
    np.minimum.at(zbuf, k, r)
    k, r = pix(transform_points(target_from_source, source["points"].astype(np.float64)))
    seen = np.isfinite(zbuf[k])
    return float((np.abs(zbuf[k] - r) <= tol_m)[seen].sum() / max(len(r), 1))


def overlap_measures(src, tgt, t: np.ndarray, tau: float) -> tuple[float, float, float]:
    """(overlap, fitness, inlier rmse): fitness = share of the source with a target point within tau,
    overlap = the same share for the smaller of the two clouds (both directions measured)."""
    import open3d as o3d

    reg = o3d.t.pipelines.registration
    tt = o3d.core.Tensor(t)
    fwd = reg.evaluate_registration(src, tgt, tau, tt)
    bwd = reg.evaluate_registration(tgt, src, tau, o3d.core.Tensor(invert(t)))
    n_s, n_t = len(src.point.positions), len(tgt.point.positions)
    overlap = float(fwd.fitness) if n_s <= n_t else float(bwd.fitness)
    return overlap, float(fwd.fitness), float(fwd.inlier_rmse)


def keep_constrained(t: np.ndarray, prior: np.ndarray, source: dict, target: dict, max_dist: float,
                     ratio: float) -> tuple[np.ndarray, int]:
    """Degeneracy-aware ICP (after Zhang et al. 2016): the normals of the matched target points say
    which translations the geometry pins down (their 3 x 3 second moment); along the others (a
    corridor's axis, where walls slide on walls) the step from the prior is undone. Returns the
    corrected target_from_source and the degenerate translation directions, (k, 3) unit rows."""
    from scipy.spatial import cKDTree

    from scanbot.geometry import transform_points
    q = transform_points(t, source["points"].astype(np.float64))
    d, i = cKDTree(target["points"]).query(q, distance_upper_bound=max_dist)
    ok = np.isfinite(d)
    if ok.sum() < 20:
        return t, np.zeros((0, 3))
    n = target["normals"][i[ok]].astype(np.float64)
    ev, vec = np.linalg.eigh(n.T @ n / ok.sum())
    good = ev > ratio * ev.max()
    if good.all():
        return t, np.zeros((0, 3))
    kept = t.copy()
    step = t[:3, 3] - (t[:3, :3] @ np.linalg.inv(prior[:3, :3]) @ prior[:3, 3])   # translation moved by ICP
    kept[:3, 3] -= vec[:, ~good] @ (vec[:, ~good].T @ step)
    return kept, vec[:, ~good].T


def _icp(src, tgt, src_off, tgt_off, init: np.ndarray, config: ReconConfig, source: dict | None = None,
         target: dict | None = None, stats: dict | None = None) -> np.ndarray:
    """Multi-scale point-to-plane ICP on the normal-offset clouds, the degenerate directions reset to
    the prior, then colour ICP on the clouds (texture pins down what geometry cannot)."""
    import open3d as o3d

    reg = o3d.t.pipelines.registration
    criteria = [reg.ICPConvergenceCriteria(relative_fitness=1e-4, relative_rmse=1e-4, max_iteration=n)
                for n in config.icp_iterations]
    res = reg.multi_scale_icp(src_off, tgt_off, o3d.utility.DoubleVector(list(config.icp_voxels_m)), criteria,
                              o3d.utility.DoubleVector(list(config.icp_max_distances_m)),
                              o3d.core.Tensor(init), reg.TransformationEstimationPointToPlane())
    t = res.transformation.numpy()
    if source is not None:
        t, axes = keep_constrained(t, init, source, target, config.icp_max_distances_m[-1], config.degenerate_ratio)
        if stats is not None:
            stats["degenerate_axes"] = axes
    return _colour_icp(src, tgt, t, config)


def _colour_icp(src, tgt, t: np.ndarray, config: ReconConfig) -> np.ndarray:
    import open3d as o3d

    reg = o3d.t.pipelines.registration
    if not config.colored_icp:
        return t
    kernel = reg.robust_kernel.RobustKernel(reg.robust_kernel.RobustKernelMethod.TukeyLoss, config.tukey_k)
    try:
        res = reg.icp(src, tgt, config.colored_icp_max_distance_m, o3d.core.Tensor(t),
                      reg.TransformationEstimationForColoredICP(kernel),
                      reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                 max_iteration=config.colored_icp_iterations))
        return res.transformation.numpy() if float(res.fitness) > 0 else t
    except RuntimeError:
        return t  # too few correspondences for colour ICP: keep the geometric result


def texture_pins(src, tgt, t: np.ndarray, axes: np.ndarray, config: ReconConfig) -> bool:
    """Along degenerate axes only colour can place the pair: it does when colour ICP started
    ``degenerate_probe_m`` to either side comes back to the same place."""
    for axis in axes:
        for sign in (-1.0, 1.0):
            start = t.copy()
            start[:3, 3] += sign * config.degenerate_probe_m * axis
            back = _colour_icp(src, tgt, start, config)
            if abs(float(axis @ (back[:3, 3] - t[:3, 3]))) > config.degenerate_probe_m / 3:
                return False
    return True


def _global(src_legacy, tgt_legacy, prior: np.ndarray, config: ReconConfig, seed: int) -> np.ndarray | None:
    """FPFH + RANSAC on the source pre-rotated by the prior, with a rotation checker, so that a
    symmetric room cannot flip it; the result is a target_from_source to gate against the prior."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    v = config.fpfh_voxel_m
    src = src_legacy.voxel_down_sample(v).transform(prior)
    tgt = tgt_legacy.voxel_down_sample(v)
    if len(src.points) < 20 or len(tgt.points) < 20:
        return None
    for pc in (src, tgt):
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
    feat = [reg.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100))
            for pc in (src, tgt)]
    o3d.utility.random.seed(seed)
    checkers = [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
                reg.CorrespondenceCheckerBasedOnSourceRotation(np.full((3, 1), np.radians(config.gate_rotation_deg)))]
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, feat[0], feat[1], True, 1.5 * v, reg.TransformationEstimationPointToPoint(False), 3, checkers,
        reg.RANSACConvergenceCriteria(config.ransac_iterations, 0.999))
    if res.fitness <= 0:
        return None
    return res.transformation @ prior


def blank(cloud: dict, config: ReconConfig) -> bool:
    """True when a cloud's colours hardly vary (blank walls): colour ICP then has nothing to hold on to."""
    return float(np.asarray(cloud["colors"]).std(axis=0).max()) < config.blank_colour_std


def _legacy(cloud: dict):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud["points"].astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(cloud["colors"].astype(np.float64))
    return pc


def register_pair(source: dict, target: dict, prior: np.ndarray, record: PairRecord,
                  config: ReconConfig, seed: int = 0, fallback: bool = True) -> PairRecord:
    """Fill ``record`` with the registration of two prepared clouds (camera frames), given the prior
    ``target_from_source``."""
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    t0 = time.perf_counter()
    src, tgt = to_tensor_cloud(source), to_tensor_cloud(target)
    src_off, tgt_off = (to_tensor_cloud(c, config.normal_offset_m) for c in (source, target))
    reg = o3d.t.pipelines.registration

    def judge(t: np.ndarray) -> tuple[bool, str, tuple]:
        ov, fit, rmse = overlap_measures(src, tgt, t, config.overlap_tau_m)
        dm, dd = _deviation(t, prior)
        if dm > config.gate_translation_m or dd > config.gate_rotation_deg:
            return False, f"{dm:.2f} m / {dd:.1f} deg from the prior (gate {config.gate_translation_m:g} m / " \
                          f"{config.gate_rotation_deg:g} deg)", (ov, fit, rmse, dm, dd)
        if ov < config.min_overlap:
            return False, f"overlap {ov:.2f} < {config.min_overlap:g}", (ov, fit, rmse, dm, dd)
        if rmse > config.max_rmse_m:
            return False, f"inlier RMSE {100 * rmse:.1f} cm > {100 * config.max_rmse_m:.1f} cm", (ov, fit, rmse, dm, dd)
        return True, "", (ov, fit, rmse, dm, dd)

    if len(source["points"]) < 50 or len(target["points"]) < 50:
        record.reason = "too few points to register"
        record.target_from_source = prior.tolist()
        record.time_s = time.perf_counter() - t0
        return record
    rough = rough_overlap(source, target, prior, config.rough_overlap_tol_m)
    if rough < config.min_rough_overlap and not fallback:
        record.reason = f"little overlap seen from the prior ({rough:.2f} < {config.min_rough_overlap:g}); not tried"
        record.overlap = rough
        record.target_from_source = prior.tolist()
        record.time_s = time.perf_counter() - t0
        return record
    stats: dict = {}
    t = _icp(src, tgt, src_off, tgt_off, prior, config, source, target, stats)
    ok, why, m = judge(t)
    method = "icp"
    if not ok and config.global_fallback and fallback:
        g = _global(_legacy(source), _legacy(target), prior, config, seed)
        if g is not None:
            t2 = _icp(src, tgt, src_off, tgt_off, g, config, source, target, stats)
            ok2, why2, m2 = judge(t2)
            if ok2 or m2[0] > m[0]:
                t, ok, why, m, method = t2, ok2, why2, m2, "global+icp"
            if not ok:
                why = f"{why} (global fallback: {why2})" if method == "icp" else why2
    record.target_from_source = t.tolist()
    record.overlap, record.fitness, record.inlier_rmse_m, dm, dd = m
    record.deviation_from_prior_m, record.deviation_from_prior_deg = dm, dd
    axes = stats.get("degenerate_axes", np.zeros((0, 3)))
    record.degenerate_directions = int(len(axes))
    if ok and len(axes):
        if blank(target, config):
            ok, why = False, (f"geometry cannot pin down {len(axes)} direction(s) and the surfaces are blank "
                              "(no texture for colour ICP)")
        elif not texture_pins(src, tgt, t, axes, config):
            ok, why = False, (f"geometry cannot pin down {len(axes)} direction(s) and colour ICP does not "
                              f"come back from {100 * config.degenerate_probe_m:g} cm off along it")
    record.accepted, record.reason, record.method = ok, why, method
    if ok:
        info = reg.get_information_matrix(src, tgt, config.icp_max_distances_m[-1], o3d.core.Tensor(t))
        record.information = info.numpy().tolist()
    record.time_s = time.perf_counter() - t0
    return record
