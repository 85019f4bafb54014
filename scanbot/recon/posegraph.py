"""The factor graph over the scans' poses (GTSAM), its robust solution and its marginals.

Variables: world_from_cam of every scan (``gtsam.Pose3``; a tangent vector is (rotation, translation) in
the scan's own frame, GTSAM's convention, used for every 6 x 6 matrix below).

Factors (``solve``):
* a prior on the first scan, the graph's gauge: its yaw and position are fixed; with gravity its tilt is
  left to the gravity factors (sigma ``GAUGE_TILT_SIGMA_RAD``);
* an odometry factor between consecutive scans (``Odometry``): the priors' relative motion with the
  covariance of their own uncertainty; always an inlier (it is the prior, not a measurement to vote on);
* one ``BetweenFactorPose3`` per registered pair, with the information ICP measured
  (``register.pair_information``): a corridor pair says nothing along the corridor and the odometry
  places it there, with its own sigma;
* a gravity factor (``AttitudeFactorPose3``) per scan whose cloud measured its up direction;
* outliers among the pair and gravity factors: graduated non-convexity with a truncated least squares
  loss (Yang et al. 2020, ``gtsam.GncLMOptimizer``), each factor's threshold the chi-square quantile
  ``gnc_inlier_probability`` of its dimension, then a local search on the same cost
  (``_tls_local_search``). A pair GNC rejects is marked ``pruned`` with its chi-square;
* honest weights: the pairs' and the gravity factors' variance components, each estimated robustly
  from the residuals (``_robust_variance_factor``), scale their noise until they agree.

The marginals (``gtsam.Marginals`` on the inlier graph at the solution) give every scan's covariance
relative to the first scan, and, from joint marginals, relative to any other scan: ``Solution.bound``
turns either into the 95 % bounds of position (the worst direction, named) and rotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Z95 = 1.959964
"""The two-sided 95 % quantile of a normal: a bound along one direction."""

GAUGE_SIGMA = 1e-6
GAUGE_TILT_SIGMA_RAD = 1.0
"""The first scan's prior (the gauge): fixed in yaw and position; with gravity factors its tilt is
estimated with every other scan's (a sigma of a radian is no information)."""

GNC_INNER_ITERATIONS = 3
GNC_MU_STEP = 2.0

FLOOR_VARIANCE = 1e-8
"""Added to every pair information's diagonal (sigma 10 km): an axis ICP did not measure at all stays
solvable without pulling."""


def _scaled_information(r, scale: float) -> np.ndarray:
    """A pair record's information as its factor holds it: with the floor, over the variance scale."""
    return (np.asarray(r.information, dtype=float) + FLOOR_VARIANCE * np.eye(6)) / scale


def _pair_factor(r, information: np.ndarray):
    import gtsam
    return gtsam.BetweenFactorPose3(key(r.target_idx), key(r.source_idx),
                                    gtsam.Pose3(np.asarray(r.target_from_source, dtype=float)),
                                    gtsam.noiseModel.Gaussian.Information(0.5 * (information + information.T)))


def key(n: int) -> int:
    import gtsam
    return gtsam.symbol("x", n)


@dataclass(frozen=True)
class Odometry:
    """The priors' motion from scan ``source_idx`` to its predecessor ``target_idx`` (target_from_source)
    and its sigma, translation (m) and rotation (deg), per axis."""
    source_idx: int
    target_idx: int
    target_from_source: np.ndarray
    sigma_m: float
    sigma_deg: float


@dataclass
class Solution:
    """Optimised world_from_cam of the graph's scans and their marginals."""
    poses: dict[int, np.ndarray]
    covariance: dict[int, np.ndarray]
    """node -> 6 x 6 marginal covariance relative to the first scan (rotation rad, translation m; the
    scan's own frame)."""
    marginals: object = None
    stats: dict = field(default_factory=dict)
    pair_scale: float = 1.0
    """What every pair's information was divided by (the robust variance factor)."""
    pair_floor: np.ndarray | None = None
    """The covariance added to every pair's in the marginals (6 x 6), or None."""

    def pair_covariance(self, r) -> np.ndarray:
        """A kept pair's own covariance as the marginals count it (its information / scale, plus the floor)."""
        cov = np.linalg.inv(_scaled_information(r, self.pair_scale))
        return cov + (self.pair_floor if self.pair_floor is not None else 0.0)

    def relative_covariance(self, i: int, j: int) -> np.ndarray:
        """6 x 6 covariance of the motion j_from_i (in i's frame) from the joint marginal of i and j."""
        import gtsam
        if i == j:
            return np.zeros((6, 6))
        joint = self.marginals.jointMarginalCovariance([key(i), key(j)]).fullMatrix()
        rel = np.linalg.inv(self.poses[i]) @ self.poses[j]
        # x_i^-1 x_j perturbed: xi_rel = -Ad(rel^-1) xi_i + xi_j (all right perturbations)
        a = np.hstack([-gtsam.Pose3(np.linalg.inv(rel)).AdjointMap(), np.eye(6)])
        return a @ joint @ a.T

    def bound(self, i: int, relative_to: int | None = None) -> dict:
        """The 95 % bounds of scan i (relative to the first scan, or to ``relative_to``): position along
        its worst direction (metres, the direction in the world frame) and rotation (degrees)."""
        if relative_to is None:
            return bound_of_covariance(self.covariance[i], self.poses[i])
        return bound_of_covariance(self.relative_covariance(relative_to, i), self.poses[relative_to])


class DenseMarginals:
    """GTSAM's Marginals (the calls Solution makes) from the dense inverse of the graph's Hessian at the
    solution, by LAPACK's Cholesky. For a graph whose factors span so many orders of magnitude (a pair's
    information reaches 1e12 beside the weak priors of the fallback) that GTSAM's elimination calls the
    system indeterminate although it is positive definite (seen on the demo's floor: eigenvalues
    1.8e3 to 4.8e12). Dense: (6 n)^2 memory, a fallback only."""

    def __init__(self, graph, values):
        import gtsam
        from scipy.linalg import cho_factor, cho_solve

        keys = sorted(graph.keys())
        ordering = gtsam.Ordering()
        for k in keys:
            ordering.push_back(k)
        info, _ = graph.linearize(values).hessian(ordering)
        self._at = {k: 6 * i for i, k in enumerate(keys)}
        self._cov = cho_solve(cho_factor(0.5 * (info + info.T)), np.eye(len(info)))

    def marginalCovariance(self, k: int) -> np.ndarray:  # noqa: N802  (GTSAM's names)
        a = self._at[k]
        return self._cov[a:a + 6, a:a + 6].copy()

    def jointMarginalCovariance(self, ks: list[int]):  # noqa: N802
        idx = np.concatenate([np.arange(self._at[k], self._at[k] + 6) for k in ks])
        full = self._cov[np.ix_(idx, idx)]
        return type("JointMarginal", (), {"fullMatrix": lambda _self: full.copy()})()


def bound_of_covariance(cov: np.ndarray, world_from_frame: np.ndarray) -> dict:
    """95 % bounds of a 6 x 6 covariance (GTSAM order, in the frame of ``world_from_frame``): position along
    its worst direction (metres; the direction as a unit vector in the world frame) and rotation (deg)."""
    ct = world_from_frame[:3, :3] @ cov[3:, 3:] @ world_from_frame[:3, :3].T
    ev, vec = np.linalg.eigh(0.5 * (ct + ct.T))
    axis = vec[:, -1] * (1.0 if vec[np.argmax(np.abs(vec[:, -1])), -1] >= 0 else -1.0)
    er = np.linalg.eigvalsh(0.5 * (cov[:3, :3] + cov[:3, :3].T))
    return {"position_m": float(Z95 * np.sqrt(max(ev[-1], 0.0))), "axis": [round(float(v), 4) for v in axis],
            "rotation_deg": float(np.degrees(Z95 * np.sqrt(max(er[-1], 0.0))))}


ODOMETRY_FLOOR_M = 1e-3
ODOMETRY_FLOOR_DEG = 1e-2
"""The least sigma of an odometry factor (priors without drift, as a perfect render's, would otherwise make
the system too stiff to solve beside the pairs)."""

UNCONSTRAINED_SIGMA = (np.pi, 1e3)
"""Where the marginals find a scan that no factor holds (rad, m): it gets this weak prior, and its bounds
say it is not known."""


def odometry_noise(o: Odometry):
    import gtsam
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([np.radians(max(o.sigma_deg, ODOMETRY_FLOOR_DEG))] * 3
                                                     + [max(o.sigma_m, ODOMETRY_FLOOR_M)] * 3))


def solve(init: dict[int, np.ndarray], nodes: list[int], pairs: list, odometry: list[Odometry],
          gravity: dict | None = None, inlier_probability: float = 0.999, marginals: bool = True,
          pair_floor: np.ndarray | None = None) -> Solution:
    """Optimise ``nodes`` from ``init`` over the accepted pair records between them (``information``: 6 x 6,
    GTSAM order, source frame), the odometry factors and the gravity factors (node -> (up in its camera
    frame, sigma deg)); GNC-TLS rejects the pair factors its chi-square test rejects (``record.pruned``,
    the reason says by how much; every accepted pair is judged again, whatever an earlier solve said).
    Returns the poses and, with ``marginals``, their covariances; ``pair_floor`` (6 x 6) is a covariance
    added to every pair's for the marginals alone (the error a coarse range adds that no residual shows:
    it widens the bounds, it does not weigh the estimate)."""
    import gtsam

    inside = set(nodes)
    gravity = {n: g for n, g in (gravity or {}).items() if n in inside}
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for n in nodes:
        values.insert(key(n), gtsam.Pose3(np.asarray(init[n], dtype=float)))
    tilt = GAUGE_TILT_SIGMA_RAD if gravity else GAUGE_SIGMA
    graph.add(gtsam.PriorFactorPose3(key(nodes[0]), gtsam.Pose3(np.asarray(init[nodes[0]], dtype=float)),
                                     gtsam.noiseModel.Diagonal.Sigmas(np.array([tilt, tilt] + [GAUGE_SIGMA] * 4))))
    for o in odometry:
        if o.source_idx in inside and o.target_idx in inside:
            graph.add(gtsam.BetweenFactorPose3(key(o.target_idx), key(o.source_idx),
                                               gtsam.Pose3(np.asarray(o.target_from_source, dtype=float)),
                                               odometry_noise(o)))
    first_gravity = graph.size()
    up = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    ups = sorted(gravity.items())
    # every accepted pair is judged again at every solve: a pair GNC rejected in a sparse early graph may
    # agree with the larger one
    live = [r for r in pairs if r.accepted and r.source_idx in inside and r.target_idx in inside]
    for r in live:
        r.pruned, r.reason = False, ""
    base = graph.clone()

    def with_pairs(scale: float, scale_up: float):
        """The graph with the gravity factors (sigma x sqrt(scale_up)) and the pair factors (information /
        scale) added."""
        g = base.clone()
        for n, (up_cam, sigma_deg) in ups:
            g.add(gtsam.AttitudeFactorPose3(key(n), up, gtsam.noiseModel.Isotropic.Sigma(
                2, np.radians(sigma_deg) * np.sqrt(scale_up)), gtsam.Unit3(np.asarray(up_cam, dtype=float))))
        for r in live:
            g.add(_pair_factor(r, _scaled_information(r, scale)))
        return g

    first_pair = first_gravity + len(ups)
    threshold = 0.5 * _chi2_quantile(inlier_probability, 6)
    thresholds = np.array([np.inf] * first_gravity + [0.5 * _chi2_quantile(inlier_probability, 2)] * len(ups)
                          + [threshold] * len(live))
    scale, scale_up, weights, result = 1.0, 1.0, np.ones(first_pair + len(live)), values
    for _ in range(VARIANCE_ROUNDS):
        graph = with_pairs(scale, scale_up)
        if not (live and len(nodes) > 1):
            result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize() if len(nodes) > 1 else values
            weights = np.ones(graph.size())
            break
        # GNC judges the gravity factors with the pairs: a cloud's up is a measurement like any other
        result, inlier = _tls_local_search(graph, first_gravity, values, thresholds, inlier_probability)
        weights = inlier.astype(float)
        # two variance components, each robustly (never more certain than stated): the pairs', the gravity's
        new_scale = max(1.0, scale * _robust_variance_factor(graph, range(first_pair, graph.size()), result, 6))
        new_up = max(1.0, scale_up * _robust_variance_factor(graph, range(first_gravity, first_pair), result, 2))
        if new_scale / scale <= VARIANCE_TOLERANCE and new_up / scale_up <= VARIANCE_TOLERANCE:
            break
        scale, scale_up = new_scale, new_up
    solution = Solution({}, {}, pair_scale=scale, pair_floor=pair_floor)
    inliers = gtsam.NonlinearFactorGraph()
    for k in range(graph.size()):
        f = graph.at(k)
        if k >= first_pair:
            r = live[k - first_pair]
            chi2 = 2.0 * f.error(result)
            if weights[k] < 0.5:
                r.pruned = True
                r.residual_m, r.residual_deg = residual(r, {n: result.atPose3(key(n)).matrix() for n in
                                                            (r.source_idx, r.target_idx)})
                r.reason = (f"rejected by the factor graph (GNC, truncated least squares): chi-square {chi2:.1f} "
                            f"against the other factors, over the {100 * inlier_probability:g} % quantile "
                            f"{2.0 * threshold:.1f} of 6 degrees of freedom")
                continue
        elif k >= first_gravity and weights[k] < 0.5:
            continue  # a cloud's up direction the rest disagrees with
        inliers.add(f)
    solution.poses = {n: result.atPose3(key(n)).matrix() for n in nodes}
    for r in live:
        if not r.pruned:
            r.residual_m, r.residual_deg = residual(r, solution.poses)
    solution.stats = {"factors": graph.size(), "pair_factors": len(live),
                      "rejected_by_gnc": int((weights[first_pair:] < 0.5).sum()),
                      "gravity_rejected": int((weights[first_gravity:first_pair] < 0.5).sum()),
                      "odometry_factors": sum(1 for o in odometry if o.source_idx in inside and o.target_idx in inside),
                      "gravity_factors": len(gravity), "chi2_limit": round(2.0 * threshold, 3),
                      "pair_variance_factor": round(scale, 4), "gravity_variance_factor": round(scale_up, 4)}
    if marginals:
        if pair_floor is not None and np.abs(pair_floor).max() > 1e-12:
            inliers = gtsam.NonlinearFactorGraph()
            for k in range(graph.size()):
                if k >= first_pair and weights[k] >= 0.5:
                    r = live[k - first_pair]
                    inliers.add(_pair_factor(r, np.linalg.inv(solution.pair_covariance(r))))
                elif k < first_pair and (k < first_gravity or weights[k] >= 0.5):
                    inliers.add(graph.at(k))
        try:
            m = gtsam.Marginals(inliers, result)
        except RuntimeError:  # an indeterminate system: a scan that nothing holds
            weak = gtsam.noiseModel.Diagonal.Sigmas(np.array([UNCONSTRAINED_SIGMA[0]] * 3 + [UNCONSTRAINED_SIGMA[1]] * 3))
            for n in nodes:
                inliers.add(gtsam.PriorFactorPose3(key(n), result.atPose3(key(n)), weak))
            try:
                m = gtsam.Marginals(inliers, result)
            except RuntimeError:  # stiff: GTSAM's sparse Cholesky gives up on a positive definite system
                m = DenseMarginals(inliers, result)
        solution.marginals = m
        solution.covariance = {n: np.asarray(m.marginalCovariance(key(n))) for n in nodes}
    return solution


VARIANCE_ROUNDS = 4
VARIANCE_MIN_FACTORS = 10
VARIANCE_TOLERANCE = 1.5
"""After each solve the pairs' information is divided by their robust variance factor
(``_robust_variance_factor``) and the graph solved again, while that changes it by more than this factor
(at most ``VARIANCE_ROUNDS`` solves). Never under 1: the pairs are never more certain than their own
information says."""


def _robust_variance_factor(graph, factors, result, dof: int) -> float:
    """How much less certain a group of factors is than its noise models say: the median of their
    chi-square at the solution (all of them, rejected ones too: a robust scale, unmoved by outliers while
    they are under half) over the median of chi-square with ``dof`` degrees of freedom (1 for fewer than
    ``VARIANCE_MIN_FACTORS`` factors: a median of a few says nothing)."""
    chi2 = [2.0 * graph.at(k).error(result) for k in factors]
    if len(chi2) < VARIANCE_MIN_FACTORS:
        return 1.0
    return float(np.median(chi2)) / _chi2_quantile(0.5, dof)


LOCAL_SEARCH_CANDIDATES = 2
LOCAL_SEARCH_PASSES = 3


def _trimmed(graph, first_pair: int, result, forced: set[int], threshold: np.ndarray, rounds: int = 10):
    """Truncated least squares refined from ``result``: the factors from ``first_pair`` on under their
    threshold (``threshold[k]``, half the chi-square limit of factor k's dimension), and the
    ``forced`` ones) are inliers, LM over them, again until the inlier set stays. Returns the result,
    the inlier mask over all factors and the TLS cost (known factors' error plus each pair's error,
    truncated at the threshold)."""
    import gtsam

    n = graph.size()
    inlier = None
    for _ in range(rounds):
        err = np.array([graph.at(k).error(result) for k in range(n)])
        now = np.ones(n, bool)
        now[first_pair:] = err[first_pair:] < threshold[first_pair:]
        for k in forced:
            now[k] = True
        if inlier is not None and (now == inlier).all():
            break
        inlier = now
        sub = gtsam.NonlinearFactorGraph()
        for k in np.flatnonzero(inlier):
            sub.add(graph.at(int(k)))
        result = gtsam.LevenbergMarquardtOptimizer(sub, result).optimize()
    err = np.array([graph.at(k).error(result) for k in range(n)])
    inlier = np.ones(n, bool)
    inlier[first_pair:] = err[first_pair:] < threshold[first_pair:]
    return result, inlier, float(err[:first_pair].sum() + np.minimum(err[first_pair:], threshold[first_pair:]).sum())


def _gnc(graph, values, known: list[int], inlier_probability: float):
    """GNC with a truncated least squares loss (module docstring); returns the result and the weights."""
    import gtsam

    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(known)
    # warm-started, each step of GNC's schedule needs a few LM iterations, not a converged solve, and
    # the control parameter may grow by 2 a step instead of 1.4: on the 1,000-scan benchmark graph the
    # same outliers go, in a third of the time (benchmarks/graph_bench.py)
    base = params.baseOptimizerParams
    base.setMaxIterations(GNC_INNER_ITERATIONS)
    params.baseOptimizerParams = base
    params.setLambdaStep(GNC_MU_STEP)
    opt = gtsam.GncLMOptimizer(graph, values, params)
    opt.setInlierCostThresholdsAtProbability(inlier_probability)
    result = opt.optimize()
    return result, np.asarray(opt.getWeights()) >= 0.5


def _tls_local_search(graph, first_pair: int, values, threshold: np.ndarray, inlier_probability: float):
    """GNC, then a local search on the same truncated least squares cost. GNC finds a good optimum, not
    always the best: pairs that are wrong in the same way (ICP matched the two faces of one wall in two
    pairs of one scan) can outvote fewer, weaker right pairs in its convex first steps. So each of the
    ``LOCAL_SEARCH_CANDIDATES`` rejected pairs nearest to the threshold is made a known inlier and GNC run
    again; a result of lower cost is kept (up to ``LOCAL_SEARCH_PASSES`` times). Returns the result and
    the inlier mask over all factors."""
    known = list(range(first_pair))  # the gauge and the odometry
    result, _ = _gnc(graph, values, known, inlier_probability)
    best = _trimmed(graph, first_pair, result, set(), threshold)
    for _ in range(LOCAL_SEARCH_PASSES):
        err = np.array([graph.at(k).error(best[0]) for k in range(first_pair, graph.size())])
        rejected = [first_pair + int(k) for k in np.argsort(err, kind="stable") if not best[1][first_pair + int(k)]]
        moved = False
        for k in rejected[:LOCAL_SEARCH_CANDIDATES]:
            trial, _ = _gnc(graph, best[0], known + [k], inlier_probability)
            trial = _trimmed(graph, first_pair, trial, set(), threshold)
            if trial[2] < best[2] - 1e-6:
                best, moved = trial, True
                break
        if not moved:
            break
    return best[0], best[1]


def residual(r, poses: dict[int, np.ndarray]) -> tuple[float, float]:
    """How far a pair disagrees with the poses: metres and degrees of inv(T_pair) @ inv(P_t) @ P_s."""
    from scanbot.geometry import invert, rotation_angle_deg
    e = invert(np.asarray(r.target_from_source)) @ invert(poses[r.target_idx]) @ poses[r.source_idx]
    return float(np.linalg.norm(e[:3, 3])), rotation_angle_deg(e[:3, :3])


def _chi2_quantile(p: float, dof: int) -> float:
    from scipy.stats import chi2
    return float(chi2.ppf(p, dof))
