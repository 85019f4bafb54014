"""Pose graph over the accepted pairs, optimised with Open3D (Levenberg-Marquardt, line process).

Nodes hold world_from_cam (initialised from the priors); an edge (s, t) holds target_from_source.
Consecutive pairs are odometry edges (certain); the others are loop closures (uncertain), which the
line process may prune. Node 0 is the reference: the first prior anchors the map frame.
"""

from __future__ import annotations

import numpy as np

from scanbot.recon.config import ReconConfig


def residual(r, poses: dict[int, np.ndarray]) -> tuple[float, float]:
    """How far an edge disagrees with the poses: metres and degrees of inv(T_edge) @ inv(P_t) @ P_s."""
    from scanbot.geometry import invert, rotation_angle_deg
    e = invert(np.asarray(r.target_from_source)) @ invert(poses[r.target_idx]) @ poses[r.source_idx]
    return float(np.linalg.norm(e[:3, 3])), rotation_angle_deg(e[:3, :3])


def optimise(priors: list[np.ndarray], records: list, nodes: list[int], config: ReconConfig) -> dict[int, np.ndarray]:
    """Optimised world_from_cam for the scans in ``nodes`` (one connected set holding scan nodes[0]).
    Loop closures whose residual stays above the limits are dropped (``record.pruned``) and the graph
    is optimised again, up to three times."""
    def too_far(r) -> bool:
        d = residual(r, poses)
        return d[0] > config.residual_limit_m or d[1] > config.residual_limit_deg

    poses = _optimise_once(priors, records, nodes, config)
    for _ in range(3):
        bad = [r for r in records if r.accepted and not r.consecutive and not r.pruned
               and r.source_idx in poses and r.target_idx in poses and too_far(r)]
        if not bad:
            break
        worst = max(bad, key=lambda r: residual(r, poses)[0])
        worst.pruned = True
        worst.reason = "dropped by the pose graph: disagrees with the other pairs by %.1f cm / %.2f deg" % (
            100 * residual(worst, poses)[0], residual(worst, poses)[1])
        poses = _optimise_once(priors, records, nodes, config)  # the poses never keep a dropped edge
    return poses


def _optimise_once(priors, records, nodes, config):
    import open3d as o3d

    reg = o3d.pipelines.registration
    index = {n: k for k, n in enumerate(nodes)}
    graph = reg.PoseGraph()
    for n in nodes:
        graph.nodes.append(reg.PoseGraphNode(priors[n]))
    for r in records:
        if not r.accepted or r.pruned or r.source_idx not in index or r.target_idx not in index:
            continue
        info = np.asarray(r.information) if r.information else np.eye(6)
        graph.edges.append(reg.PoseGraphEdge(index[r.source_idx], index[r.target_idx],
                                             np.asarray(r.target_from_source), info, uncertain=not r.consecutive))
    if len(nodes) > 1 and len(graph.edges):
        option = reg.GlobalOptimizationOption(max_correspondence_distance=config.icp_max_distances_m[-1],
                                              edge_prune_threshold=config.edge_prune_threshold,
                                              preference_loop_closure=config.preference_loop_closure,
                                              reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
    return {n: np.asarray(graph.nodes[index[n]].pose) for n in nodes}
