"""The Open3D engines a pair runs (register.Pair): point-to-plane ICP coarse to fine, colour ICP, FPFH +
RANSAC, and what they derive from each scan once (``ScanPrep``)."""

from __future__ import annotations

import functools

import numpy as np

from scanbot.recon.clouds import to_tensor_cloud
from scanbot.recon.config import ReconConfig


class ScanPrep:
    """What registration derives from one scan's cloud, built once per scan and only when first asked
    for (a worker keeps it while the scan stays in memory, ``CloudStore.derived``): as a target, its
    tensor cloud (colour ICP) and its normal-offset cloud at each scale of ``icp_voxels_m``; as either
    side of a global registration, its FPFH features (built per pair instead, they are a third of an FPFH
    + RANSAC on a real capture; benchmarks/pair_bench.py measures both ways)."""

    def __init__(self, cloud: dict, config: ReconConfig):
        self._cloud, self._config = cloud, config

    @functools.cached_property
    def tensor(self):
        return to_tensor_cloud(self._cloud)

    @functools.cached_property
    def levels(self) -> list:
        off = to_tensor_cloud(self._cloud, self._config.normal_offset_m)
        return [off.voxel_down_sample(v) for v in self._config.icp_voxels_m]

    @functools.cached_property
    def fpfh(self) -> tuple | None:
        """(legacy cloud at ``fpfh_voxel_m`` with normals turned towards the camera, its FPFH features), or
        None under 20 points. In the scan's own frame: FPFH is invariant to a rigid motion once the
        normals' signs are fixed, so a pair moves the points and keeps the features."""
        import open3d as o3d

        v = self._config.fpfh_voxel_m
        pc = _legacy(self._cloud).voxel_down_sample(v)
        if len(pc.points) < 20:
            return None
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        feat = o3d.pipelines.registration.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100))
        return pc, feat


def icp(src, src_off, target: ScanPrep, init: np.ndarray, config: ReconConfig, max_distances_m,
        colour_max_m: float) -> np.ndarray:
    """Point-to-plane ICP on the normal-offset clouds, coarse to fine (each scale one Open3D ICP on the
    clouds downsampled to its voxel, started where the coarser one ended), then colour ICP on the clouds
    (it sharpens the directions geometry holds only weakly)."""
    import open3d as o3d

    reg = o3d.t.pipelines.registration
    t = init
    for v, tgt_level, dist, n in zip(config.icp_voxels_m, target.levels, max_distances_m,
                                     config.icp_iterations):
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-4, relative_rmse=1e-4, max_iteration=n)
        try:
            res = reg.icp(src_off.voxel_down_sample(v), tgt_level, dist, o3d.core.Tensor(t),
                          reg.TransformationEstimationPointToPlane(), criteria)
        except RuntimeError:  # "Singular 6x6 linear system": too few correspondences from this start
            return init
        t = res.transformation.numpy()
    return _colour_icp(src, target.tensor, t, config, colour_max_m)


def _colour_icp(src, tgt, t: np.ndarray, config: ReconConfig, max_distance_m: float) -> np.ndarray:
    import open3d as o3d

    reg = o3d.t.pipelines.registration
    if not config.colored_icp:
        return t
    kernel = reg.robust_kernel.RobustKernel(reg.robust_kernel.RobustKernelMethod.TukeyLoss, config.tukey_k)
    try:
        res = reg.icp(src, tgt, max_distance_m, o3d.core.Tensor(t),
                      reg.TransformationEstimationForColoredICP(kernel),
                      reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                 max_iteration=config.colored_icp_iterations))
        return res.transformation.numpy() if float(res.fitness) > 0 else t
    except RuntimeError:
        return t  # too few correspondences for colour ICP: keep the geometric result


def global_start(source: ScanPrep, target: ScanPrep, prior: np.ndarray, config: ReconConfig,
                 seed: int) -> np.ndarray | None:
    """FPFH + RANSAC on the source pre-rotated by the prior, with a rotation checker, so that a
    symmetric room cannot flip it; the result is a target_from_source to gate against the prior."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    if source.fpfh is None or target.fpfh is None:
        return None
    (src, src_feat), (tgt, tgt_feat) = source.fpfh, target.fpfh
    src = o3d.geometry.PointCloud(src).transform(prior)  # a copy: the scan's own stays in its frame
    v = config.fpfh_voxel_m
    o3d.utility.random.seed(seed)
    checkers = [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
                reg.CorrespondenceCheckerBasedOnSourceRotation(np.full((3, 1), np.radians(config.gate_rotation_deg)))]
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, src_feat, tgt_feat, True, 1.5 * v, reg.TransformationEstimationPointToPoint(False), 3, checkers,
        reg.RANSACConvergenceCriteria(config.ransac_iterations, 0.999))
    if res.fitness <= 0:
        return None
    return res.transformation @ prior


def _legacy(cloud: dict):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud["points"].astype(np.float64)))
    pc.colors = o3d.utility.Vector3dVector(cloud["colors"].astype(np.float64))
    return pc
