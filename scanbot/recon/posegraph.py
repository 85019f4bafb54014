"""Pose graph over the registered pairs, optimised with Open3D (Levenberg-Marquardt), and the cycle check.

Nodes hold world_from_cam; an edge (s, t) holds target_from_source. Registered pairs are edges with the
information matrix of their ICP; where the tour's chain has no registered pair, a "prior edge" carries the
prior's relative motion with the information of its drift, so that every scan keeps a composed pose (and
unconnected parts stay where the priors put them relative to the rest). Node ``nodes[0]`` is the
reference. Open3D's line process is not used (every edge is certain): instead, after optimising, the
registered pair that disagrees most with the graph (its residual over its own limit) is dropped
(``record.pruned``, with the residual in its reason) and the graph is optimised again, until every pair
agrees: a pair whose cycles contradict the rest is rejected by name.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from scanbot.geometry import invert, rotation_angle_deg
from scanbot.recon.config import ReconConfig

PriorEdge = tuple[int, int, np.ndarray, np.ndarray]
"""(source, target, target_from_source, 6 x 6 information) of a prior edge."""


def residual(r, poses: dict[int, np.ndarray]) -> tuple[float, float]:
    """How far an edge disagrees with the poses: metres and degrees of inv(T_edge) @ inv(P_t) @ P_s."""
    e = invert(np.asarray(r.target_from_source)) @ invert(poses[r.target_idx]) @ poses[r.source_idx]
    return float(np.linalg.norm(e[:3, 3])), rotation_angle_deg(e[:3, :3])


def prior_information(sigma_m: float, sigma_deg: float) -> np.ndarray:
    """Information of a relative motion known to sigma (Open3D orders rotation, then translation)."""
    s_r = max(np.radians(sigma_deg), 1e-6)
    s_t = max(sigma_m, 1e-6)
    return np.diag([1 / s_r ** 2] * 3 + [1 / s_t ** 2] * 3)


def optimise(init: dict[int, np.ndarray], nodes: list[int], records: list, prior_edges: list[PriorEdge],
             config: ReconConfig, limit_of: Callable) -> dict[int, np.ndarray]:
    """Optimised world_from_cam of ``nodes`` from their ``init`` poses, over the accepted, unpruned records
    between them and the prior edges. ``limit_of(record)`` gives a record's residual limit (m, deg);
    records beyond it are pruned, the worst first, and the graph optimised again."""
    while True:
        poses = _optimise_once(init, nodes, records, prior_edges, config)
        live = [r for r in records if r.accepted and not r.pruned and r.source_idx in poses and r.target_idx in poses]
        worst, worst_ratio = None, 1.0
        for r in live:
            (dm, dd), (lm, ld) = residual(r, poses), limit_of(r)
            ratio = max(dm / lm, dd / ld)
            if ratio > worst_ratio:
                worst, worst_ratio = r, ratio
        if worst is None:
            for r in live:
                r.residual_m, r.residual_deg = residual(r, poses)
            return poses
        dm, dd = residual(worst, poses)
        worst.pruned = True
        worst.residual_m, worst.residual_deg = dm, dd
        worst.reason = ("dropped by the pose graph: its cycles disagree with the other pairs by "
                        f"{100 * dm:.1f} cm / {dd:.2f} deg (limit {100 * limit_of(worst)[0]:.1f} cm / "
                        f"{limit_of(worst)[1]:.2f} deg)")


def _optimise_once(init, nodes, records, prior_edges, config):
    import open3d as o3d

    reg = o3d.pipelines.registration
    index = {n: k for k, n in enumerate(nodes)}
    graph = reg.PoseGraph()
    for n in nodes:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(init[n], dtype=float)))
    for r in records:
        if not r.accepted or r.pruned or r.source_idx not in index or r.target_idx not in index:
            continue
        info = np.asarray(r.information) if r.information else np.eye(6)
        graph.edges.append(reg.PoseGraphEdge(index[r.source_idx], index[r.target_idx],
                                             np.asarray(r.target_from_source), info, uncertain=False))
    for s, t, rel, info in prior_edges:
        if s in index and t in index:
            graph.edges.append(reg.PoseGraphEdge(index[s], index[t], rel, info, uncertain=False))
    if len(nodes) > 1 and len(graph.edges):
        option = reg.GlobalOptimizationOption(max_correspondence_distance=config.icp_max_distances_m[-1],
                                              edge_prune_threshold=config.edge_prune_threshold,
                                              preference_loop_closure=config.preference_loop_closure,
                                              reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
    return {n: np.asarray(graph.nodes[index[n]].pose) for n in nodes}
