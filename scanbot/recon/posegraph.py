"""Pose graph over the registered pairs, optimised with Open3D (Levenberg-Marquardt), and the cycle check.

Nodes hold world_from_cam; an edge (s, t) holds target_from_source. Registered pairs are edges with the
information matrix of their ICP (none along a pair's open axes, which a second edge with the odometry's
sigma along them alone places: ``odometry_edge``); where the tour's chain has no registered pair, a
"prior edge" carries the prior's relative motion with the information of its drift, so that every scan
keeps a composed pose (and unconnected parts stay where the priors put them relative to the rest). Node
``nodes[0]`` keeps its yaw and position (and, without gravity, its tilt too). Open3D's line process is
not used (every edge is certain): instead, after optimising, the registered pair that the cycle check
blames (``_prune``: the residuals with each pair's own pull on the graph taken out) is dropped
(``record.pruned``, with the residual in its reason) and the graph is optimised again, until every pair
agrees: a pair whose cycles contradict the rest is rejected by name.

Gravity: a scan whose cloud measured its up direction (``clouds.up_direction``) gets an edge to a
world node that holds only its tilt: the measurement is its own pose turned level (the least turn
that takes its measured up to the world's z), the information 1 / sigma^2 on the two tilt components
and 0 on yaw and translation. Without it the tilt of a long tour is a random walk of the pairs' small
rotation errors, and every metre of lever arm turns it into height error. The first scan's tilt is
estimated with the others' (see ``_optimise_once``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from scanbot.geometry import invert, rotation_angle_deg
from scanbot.recon.config import ReconConfig
from scanbot.recon.register import axes_of, source_axes

PriorEdge = tuple[int, int, np.ndarray, np.ndarray]
"""(source, target, target_from_source, 6 x 6 information) of a prior edge."""


def residual(r, poses: dict[int, np.ndarray]) -> tuple[float, float]:
    """How far an edge disagrees with the poses: metres and degrees of inv(T_edge) @ inv(P_t) @ P_s (its
    translation in the source frame; a pair's open axes, which it did not measure, left out)."""
    e = invert(np.asarray(r.target_from_source)) @ invert(poses[r.target_idx]) @ poses[r.source_idx]
    d = e[:3, 3]
    for a in source_axes(r.target_from_source, axes_of(r)):
        d = d - a * float(a @ d)
    return float(np.linalg.norm(d)), rotation_angle_deg(e[:3, :3])


def odometry_edge(r, floor_m: float) -> PriorEdge | None:
    """The edge that places a pair along its open axes: the pair's motion (which has the odometry's
    along them) with the information 1 / sigma^2 of its start along them alone."""
    axes = axes_of(r)
    if not len(axes):
        return None
    info = np.zeros((6, 6))
    s = max(float(r.start_sigma_m or 0.0), floor_m)
    for a in source_axes(r.target_from_source, axes):
        info[3:, 3:] += np.outer(a, a) / s ** 2
    return r.source_idx, r.target_idx, np.asarray(r.target_from_source, dtype=float), info


def prior_information(sigma_m: float, sigma_deg: float) -> np.ndarray:
    """Information of a relative motion known to sigma (Open3D orders rotation, then translation)."""
    s_r = max(np.radians(sigma_deg), 1e-6)
    s_t = max(sigma_m, 1e-6)
    return np.diag([1 / s_r ** 2] * 3 + [1 / s_t ** 2] * 3)


Gravity = dict[int, tuple[np.ndarray, float]]
"""node -> (its measured up direction in its camera frame, sigma in degrees)."""

GAUGE_INFORMATION = 1e12
"""Information of the tie that keeps the first scan's yaw and position where they are (the graph's
gauge, not a measurement)."""


def level(pose: np.ndarray, up_cam: np.ndarray) -> np.ndarray:
    """``pose`` (world_from_cam) turned by the least rotation about a horizontal world axis that takes
    the camera's ``up_cam`` to the world's z."""
    from scipy.spatial.transform import Rotation

    u = pose[:3, :3] @ (np.asarray(up_cam, dtype=float) / np.linalg.norm(up_cam))
    axis = np.cross(u, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    out = np.array(pose, dtype=float)
    if s > 1e-12:
        out[:3, :3] = Rotation.from_rotvec(axis / s * np.arctan2(s, u[2])).as_matrix() @ out[:3, :3]
    return out


def optimise(init: dict[int, np.ndarray], nodes: list[int], records: list, prior_edges: list[PriorEdge],
             config: ReconConfig, limit_of: Callable, gravity: Gravity | None = None,
             stats: dict | None = None) -> dict[int, np.ndarray]:
    """Optimised world_from_cam of ``nodes`` from their ``init`` poses, over the accepted, unpruned records
    between them, the prior edges and the gravity edges. ``limit_of(record)`` gives a record's residual
    limit (m, deg); records beyond it are pruned, the worst first, and the graph optimised again.

    ICP's information counts every correspondence as an independent measurement, so it states pairs
    far more certain than they are (on the benchmarks by a factor of hundreds), and beside them the
    prior and gravity edges weigh nothing. After a first optimisation the pairs' information is scaled
    by the variance factors their own cycles show (``variance_factors``, rotation and translation
    apart) and the graph is optimised again; ``stats`` gets the scales as ``information_scale``."""
    gravity = {n: g for n, g in (gravity or {}).items() if n in set(nodes)}
    poses = _prune(init, nodes, records, prior_edges, config, limit_of, {}, np.ones(2))
    k = variance_factors(records, poses)
    if stats is not None:
        stats["information_scale"] = {"rotation": round(float(1.0 / k[0]), 8),
                                      "translation": round(float(1.0 / k[1]), 8)}
        stats["gravity_edges"] = sum(1 for n in nodes[1:] if n in gravity)
    if gravity or (k > 1.0).any():
        poses = _prune(poses, nodes, records, prior_edges, config, limit_of, gravity, k)
    return poses


def variance_factors(records: list, poses: dict[int, np.ndarray]) -> np.ndarray:
    """The a-posteriori variance factors (rotation, translation) of the kept pairs: the sum of their
    chi^2 in each block (the residual in the source's frame, rotation vector then translation, as
    Open3D's pose graph has it, against the block of their information) over that block's share of the
    redundancy, 3 (E - V + C); at least 1, and 1 when the graph has fewer than three independent cycles
    (nothing to measure them by)."""
    from scipy.spatial.transform import Rotation

    live = [r for r in records if r.accepted and not r.pruned and r.information is not None
            and r.source_idx in poses and r.target_idx in poses]
    nodes = {r.source_idx for r in live} | {r.target_idx for r in live}
    parent = {n: n for n in nodes}

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for r in live:
        parent[find(r.source_idx)] = find(r.target_idx)
    cycles = len(live) - len(nodes) + len({find(n) for n in nodes})
    if cycles < 3:
        return np.ones(2)
    chi2 = np.zeros(2)
    for r in live:
        e = invert(np.asarray(r.target_from_source)) @ invert(poses[r.target_idx]) @ poses[r.source_idx]
        rot, trans, info = Rotation.from_matrix(e[:3, :3]).as_rotvec(), e[:3, 3], np.asarray(r.information)
        chi2 += [rot @ info[:3, :3] @ rot, trans @ info[3:, 3:] @ trans]
    return np.maximum(chi2 / (3.0 * cycles), 1.0)


def leverages(live: list, nodes: list[int]) -> list[float]:
    """Each pair's leverage h in [0, 1]: the share of its own residual that the graph gives back to it
    (1 for a bridge, which no cycle of pairs checks). The graph of the pairs alone (a prior edge is no
    evidence against a pair), its translations linearised, each pair weighted by the mean of its
    translation information: h = w R, R the effective resistance between its two scans in the graph of
    those weights (the diagonal of the hat matrix of the weighted least squares)."""
    index = {n: k for k, n in enumerate(nodes)}
    w = np.array([float(np.trace(np.asarray(r.information)[3:, 3:])) if r.information else 1.0 for r in live])
    w = w / max(float(w.max(initial=0.0)), 1e-300)  # a common scale does not change h
    i = np.array([index[r.source_idx] for r in live], dtype=int)
    j = np.array([index[r.target_idx] for r in live], dtype=int)
    lap = np.zeros((len(nodes), len(nodes)))
    np.add.at(lap, (i, i), w)
    np.add.at(lap, (j, j), w)
    np.add.at(lap, (i, j), -w)
    np.add.at(lap, (j, i), -w)
    pinv = np.linalg.pinv(lap, hermitian=True)
    return np.clip(w * (pinv[i, i] + pinv[j, j] - 2 * pinv[i, j]), 0.0, 1.0).tolist()


def _prune(init, nodes, records, prior_edges, config, limit_of, gravity: Gravity, scale):
    """Optimise, drop the pair that the cycle check blames, and again, until every pair agrees.

    A pair's residual in the optimised graph understates how far its cycles disagree with it by the
    share of the graph it pulls to itself (its leverage h, ``leverages``; ICP's information makes every
    pair very certain, so a wrong pair can pull its cycles most of the way and the right pairs beside it
    then show the residual). So the test is on the residual with that pull taken out, residual / (1 - h)
    (the deleted residual of least squares), against the pair's limit (``limit_of``); the pair furthest
    over its limit is blamed. Of pairs in series with it (every cycle through one runs through the
    others, so cycles cannot tell them apart) the one with the least overlap goes. A bridge (h = 1)
    cannot be checked."""
    while True:
        poses = _optimise_once(init, nodes, records, prior_edges, config, gravity, scale)
        live = [r for r in records if r.accepted and not r.pruned and r.source_idx in poses and r.target_idx in poses]
        hs = leverages(live, nodes)
        best, best_q, best_dev = None, 0.0, None
        for r, h in zip(live, hs):
            if h > 1.0 - 1e-6:
                continue
            (dm, dd), (lm, ld) = residual(r, poses), limit_of(r)
            deleted = (dm / (1.0 - h), dd / (1.0 - h))
            q = max(deleted[0] / lm, deleted[1] / ld)
            if q > best_q:
                best, best_q, best_dev = r, q, deleted
        if best_q <= 1.0:
            for r in live:
                r.residual_m, r.residual_deg = residual(r, poses)
            return poses
        others = [o for o in live if o is not best]
        series = [o for o in others if not _is_bridge(o, live) and _is_bridge(o, others)]
        culprit = min([best] + series, key=lambda o: o.overlap)
        lm, ld = limit_of(best)
        how = (f"{100 * best_dev[0]:.1f} cm / {best_dev[1]:.2f} deg, its own pull on the graph taken out "
               f"(limit {100 * lm:.1f} cm / {ld:.2f} deg)")
        culprit.pruned = True
        culprit.residual_m, culprit.residual_deg = residual(culprit, poses)
        if culprit is best:
            culprit.reason = f"dropped by the pose graph: its cycles disagree with it by {how}"
        else:
            culprit.reason = (f"dropped by the pose graph: the cycles of {best.source_id}-{best.target_id} disagree "
                              f"with it by {how}; this pair is in series with it (cycles cannot tell them apart) "
                              f"and has less overlap ({culprit.overlap:.2f} against {best.overlap:.2f})")


def _is_bridge(r, live) -> bool:
    """Whether the pairs' graph without ``r`` no longer joins its two scans."""
    adj: dict[int, list[int]] = {}
    for o in live:
        if o is not r:
            adj.setdefault(o.source_idx, []).append(o.target_idx)
            adj.setdefault(o.target_idx, []).append(o.source_idx)
    seen, todo = {r.source_idx}, [r.source_idx]
    while todo:
        for m in adj.get(todo.pop(), ()):
            if m not in seen:
                seen.add(m)
                todo.append(m)
    return r.target_idx not in seen


def _optimise_once(init, nodes, records, prior_edges, config, gravity: Gravity, scale=(1.0, 1.0)):
    """One Levenberg-Marquardt run; the pairs' information divided by ``scale`` (rotation, translation).
    Without gravity the reference node is ``nodes[0]``, fixed. With it, the reference is a world node
    (identity) that every scan with a measured up holds its tilt to, and ``nodes[0]`` is tied to it in
    yaw and position only (the graph's gauge): its tilt is found with everyone else's, not taken from
    its own prior or from its one measurement."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    world = 1 if gravity else 0  # graph index of the first scan
    index = {n: k + world for k, n in enumerate(nodes)}
    graph = reg.PoseGraph()
    if world:
        graph.nodes.append(reg.PoseGraphNode(np.eye(4)))
    for n in nodes:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(init[n], dtype=float)))
    d = np.repeat(1.0 / np.sqrt(np.asarray(scale, dtype=float)), 3)  # the information's scale per row
    for r in records:
        if not r.accepted or r.pruned or r.source_idx not in index or r.target_idx not in index:
            continue
        info = (np.asarray(r.information) if r.information else np.eye(6)) * d[:, None] * d[None, :]
        graph.edges.append(reg.PoseGraphEdge(index[r.source_idx], index[r.target_idx],
                                             np.asarray(r.target_from_source), info, uncertain=False))
    along = [odometry_edge(r, config.registered_sigma_m) for r in records
             if r.accepted and not r.pruned and r.source_idx in index and r.target_idx in index]
    for s, t, rel, info in list(prior_edges) + [e for e in along if e is not None]:
        if s in index and t in index:
            graph.edges.append(reg.PoseGraphEdge(index[s], index[t], rel, info, uncertain=False))
    if world:
        for n in nodes:  # the residual is in the scan's frame: rotation about its x and y is its tilt
            if n in gravity:
                up, sigma_deg = gravity[n]
                info = np.zeros((6, 6))
                info[0, 0] = info[1, 1] = 1.0 / np.radians(sigma_deg) ** 2
                graph.edges.append(reg.PoseGraphEdge(index[n], 0, level(np.asarray(init[n], dtype=float), up),
                                                     info, uncertain=False))
        gauge = np.diag([0.0, 0.0, GAUGE_INFORMATION, GAUGE_INFORMATION, GAUGE_INFORMATION, GAUGE_INFORMATION])
        graph.edges.append(reg.PoseGraphEdge(index[nodes[0]], 0, np.asarray(init[nodes[0]], dtype=float), gauge,
                                             uncertain=False))
    if len(nodes) > 1 and len(graph.edges):
        option = reg.GlobalOptimizationOption(max_correspondence_distance=config.icp_max_distances_m[-1],
                                              edge_prune_threshold=config.edge_prune_threshold,
                                              preference_loop_closure=config.preference_loop_closure,
                                              reference_node=0)  # the world node, or nodes[0]
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            # Open3D's default stops at a relative increment of 1e-6 of the whole state, whose norm the
            # translations of a large floor dominate: tilt corrections of 1e-4 rad then never start
            criteria = reg.GlobalOptimizationConvergenceCriteria()
            criteria.min_relative_increment = criteria.min_relative_residual_increment = 1e-12
            criteria.min_right_term = criteria.min_residual = 1e-12
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(), criteria, option)
    return {n: np.asarray(graph.nodes[index[n]].pose) for n in nodes}

