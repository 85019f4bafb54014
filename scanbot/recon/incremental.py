"""Incremental registration: the tour's chain first, then loop closures chosen and started from the
composed poses, round by round; every pair is checked against the graph's cycles, and the verdict comes
from the edges the final graph keeps.

1. Chain: each scan against its tour predecessor, started from the priors' relative motion (one leg of
   drift), gated by that leg's uncertainty.
2. Compose: the factor graph over the registered pairs and the odometry (``posegraph``: GNC rejects the
   pairs that disagree with the rest) gives every scan a composed pose.
3. Loop closures: every pair of scans within the pair radius and in line of sight in the composed poses
   that is not registered yet, started from the composed poses and gated by their uncertainty: the drift
   of the legs that no registered pair spans between the two scans (shortest path over the graph), plus
   the least gate. Then compose again; a pair tried before is retried when its start moved by more than
   half its gate, and a kept pair that took a translation from its start (a corridor's axis) is measured
   again when the composed poses moved it by more than its correspondence distance (``_slid``). Pairs run
   in parallel within a round; rounds repeat while the graph changes.
4. Final graph: the same factor graph, solved with its marginals; the verdict is computed from its kept
   pair factors and every scan's bounds.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from scanbot.geometry import invert
from scanbot.plan import hop
from scanbot.recon.config import ReconConfig
from scanbot.recon.posegraph import Odometry, Solution, solve
from scanbot.recon.register import PairRecord

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Drift:
    """Sigma of the priors' motion over a leg of d metres: sqrt(leg^2 + per_m^2 d) (a random walk per
    sqrt(metre driven) for a robot's odometry, a constant per leg for imported poses)."""
    m_per_m: float
    deg_per_m: float
    leg_m: float = 0.0
    leg_deg: float = 0.0

    @classmethod
    def of_capture(cls, cap: dict, config: ReconConfig) -> "Drift":
        """capture.json's drift model, else the config's prior sigma per leg (imported scans)."""
        d = cap.get("prior_drift")
        if d:
            return cls(float(d.get("translation_m_per_m", 0.0)), float(d.get("yaw_deg_per_m", 0.0)))
        return cls(0.0, 0.0, config.prior_sigma_m, config.prior_sigma_deg)


def driven_lengths(priors: list[np.ndarray], plan_doc: dict | None) -> list[float]:
    """Metres driven from scan k - 1 to scan k (entry k - 1): the plan's legs when they match the scans,
    else the priors' straight distance."""
    n = len(priors)
    legs = (plan_doc or {}).get("legs") or []
    if plan_doc and len(plan_doc.get("viewpoints", [])) == n and len(legs) >= n - 1:
        return [float(leg.get("length_m", 0.0)) for leg in legs[: n - 1]]
    return [float(np.linalg.norm(priors[k][:3, 3] - priors[k - 1][:3, 3])) for k in range(1, n)]


class Registration:
    """The registered pairs and composed poses of one capture, grown round by round."""

    def __init__(self, ids: list[str], priors: list[np.ndarray], driven_m: list[float], drift: Drift,
                 config: ReconConfig, gravity: dict | None = None):
        self.ids, self.priors, self.config, self.drift = ids, priors, config, drift
        self.gravity = gravity or {}  # scan index -> (up in its camera frame, sigma deg): posegraph
        self.graph_stats: dict = {}  # the last optimisation's information scale and gravity edges
        self.n = len(ids)
        self.leg_var_m = [drift.leg_m ** 2 + drift.m_per_m ** 2 * max(d, 0.0) for d in driven_m]
        self.leg_var_deg = [drift.leg_deg ** 2 + drift.deg_per_m ** 2 * max(d, 0.0) for d in driven_m]
        self.odometry_factors = True  # False for --priors visual: the priors are not a measurement
        self.step_m = 0.001  # the range's quantisation step (capture.json): the pairs' covariance floor
        self.solution: Solution | None = None
        self.records: dict[tuple[int, int], PairRecord] = {}
        self.starts: dict[tuple[int, int], np.ndarray] = {}
        self.poses = self._chained()

    # ---------------------------------------------------------------- uncertainty

    def kept(self) -> list[PairRecord]:
        return [r for r in self.records.values() if r.accepted and not r.pruned]

    def _chained(self) -> dict[int, np.ndarray]:
        """Poses composed along the tour: a registered chain pair where there is one, else the prior step."""
        poses = {0: self.priors[0]}
        for k in range(1, self.n):
            r = self.records.get((k, k - 1))
            step = (np.asarray(r.target_from_source) if r is not None and r.accepted and not r.pruned
                    else invert(self.priors[k - 1]) @ self.priors[k])
            poses[k] = poses[k - 1] @ step
        return poses

    def uncertainty(self) -> tuple[np.ndarray, np.ndarray]:
        """(n, n) variances (m^2, deg^2) of the relative pose of two scans: the shortest path over the
        registered pairs (each ``registered_sigma``) and the chain's legs (each its drift)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        c = self.config
        edges = {(k, k - 1): (self.leg_var_m[k - 1] + 1e-12, self.leg_var_deg[k - 1] + 1e-12) for k in range(1, self.n)}
        for r in self.kept():  # a registered pair replaces its leg
            edges[(r.source_idx, r.target_idx)] = (c.registered_sigma_m ** 2, c.registered_sigma_deg ** 2)
        keys = list(edges)
        rows, cols = [k[0] for k in keys], [k[1] for k in keys]
        out = []
        for i in (0, 1):
            g = coo_matrix(([edges[k][i] for k in keys], (rows, cols)), shape=(self.n, self.n)).tocsr()
            out.append(dijkstra(g, directed=False))
        return out[0], out[1]

    def start_sigma(self, s: int, t: int, var_m: np.ndarray, var_deg: np.ndarray, poses: dict) -> tuple[float, float]:
        """Sigma (m, deg) of the start of pair (s, t); a rotation error turns the lever arm between the two
        scans."""
        d = float(np.linalg.norm(poses[s][:3, 3] - poses[t][:3, 3]))
        sigma_deg = float(np.sqrt(var_deg[s, t]))
        return float(np.sqrt(var_m[s, t] + (d * np.radians(sigma_deg)) ** 2)), sigma_deg

    def gate(self, s: int, t: int, var_m: np.ndarray, var_deg: np.ndarray, poses: dict) -> tuple[float, float]:
        """The least gate plus 3 sigma of the start's uncertainty."""
        sigma_m, sigma_deg = self.start_sigma(s, t, var_m, var_deg, poses)
        return self.config.gate_translation_m + 3 * sigma_m, self.config.gate_rotation_deg + 3 * sigma_deg

    # ---------------------------------------------------------------- the graph

    def odometry(self) -> list[Odometry]:
        """The odometry factors: the priors' motion between consecutive scans, each with its leg's sigma."""
        if not self.odometry_factors:
            return []
        return [Odometry(k, k - 1, invert(self.priors[k - 1]) @ self.priors[k], float(np.sqrt(self.leg_var_m[k - 1])),
                         float(np.sqrt(self.leg_var_deg[k - 1]))) for k in range(1, self.n)]

    def pair_floor(self) -> np.ndarray:
        """The covariance a coarse range adds to every pair (6 x 6, rotation then translation): sigma
        ``step_floor_rad_per_m`` x step per rotation axis and ``step_floor_m_per_m`` x step per translation
        axis (a Matterport Pro's 6.4 cm range and its hole filling distort the clouds at that scale, which no
        residual of a pair shows: docs/formats.md, "Registration thresholds"); ~0 for a millimetre range.
        It widens the bounds; the estimate weighs the pairs by their own information."""
        c = self.config
        return np.diag([(c.step_floor_rad_per_m * self.step_m) ** 2] * 3 + [(c.step_floor_m_per_m * self.step_m) ** 2] * 3)

    def _solve(self, marginals: bool) -> tuple[Solution, list[int]]:
        """The factor graph over every scan it holds together: all of them with odometry factors, else
        those the kept pairs join to scan 0 (the rest keep their composed poses)."""
        while True:
            nodes = list(range(self.n)) if self.odometry_factors else self.connected()
            n_kept = len(self.kept())
            init = self.poses if self.solution is not None else self._chained()
            sol = solve(init, nodes, list(self.records.values()), self.odometry(), self.gravity,
                        self.config.gnc_inlier_probability, marginals=marginals, pair_floor=self.pair_floor())
            if self.odometry_factors or len(self.kept()) == n_kept:
                break  # without odometry, a rejected pair may leave scans out: solve again over the rest
        self.solution = sol
        self.graph_stats = sol.stats
        self.poses = {**self.poses, **sol.poses} if self.poses else dict(sol.poses)
        return sol, nodes

    def compose(self) -> dict[int, np.ndarray]:
        """Optimise every scan over the kept pairs and the odometry; GNC rejects the pairs that disagree.
        Sets and returns the composed poses."""
        self._solve(marginals=False)
        return self.poses

    def connected(self) -> list[int]:
        """The scans connected to scan 0 through kept pairs."""
        return reached(self.n, self.kept())

    def final(self) -> tuple[Solution, list[int]]:
        """The final graph with its marginals, and the scans connected to scan 0 through kept pairs."""
        sol, _ = self._solve(marginals=True)
        return sol, self.connected()


def reached(n: int, pairs: list[PairRecord]) -> list[int]:
    """The scans (of ``n``) that ``pairs`` join to scan 0, sorted."""
    adj: dict[int, set[int]] = {k: set() for k in range(n)}
    for r in pairs:
        adj[r.source_idx].add(r.target_idx)
        adj[r.target_idx].add(r.source_idx)
    seen, todo = {0}, [0]
    while todo:
        for b in adj[todo.pop()] - seen:
            seen.add(b)
            todo.append(b)
    return sorted(seen)


def register_all(ids: list[str], priors: list[np.ndarray], driven_m: list[float], drift: Drift,
                 config: ReconConfig, run_pairs: Callable[[list[tuple]], list[PairRecord]],
                 line_of_sight: Callable, max_hop_m: float, radius_m: float, trust_priors: bool = True,
                 known: list[PairRecord] = (), gravity: dict | None = None, step_m: float = 0.001) -> Registration:
    """Chain, compose, loop-closure rounds. ``run_pairs(jobs)`` registers a list of
    (record, start, gate, fallback) in parallel and returns the filled records in order. ``known``:
    pairs registered before (an earlier round's, between the same clouds): kept as they are, never
    registered again. ``gravity``: scan index -> (measured up in its camera frame, sigma deg)."""
    reg = Registration(ids, priors, driven_m, drift, config, gravity)
    reg.odometry_factors = trust_priors
    reg.step_m = step_m
    n = len(ids)
    for r in known:
        reg.records[(r.source_idx, r.target_idx)] = r
    if known:
        reg.poses = reg._chained()
        reg.compose()
    var_m, var_deg = reg.uncertainty()
    jobs = []
    for k in range(1, n):
        if (k, k - 1) in reg.records:
            continue
        start = invert(priors[k - 1]) @ priors[k]
        rec = PairRecord(k, k - 1, ids[k], ids[k - 1], consecutive=True,
                         prior_distance_m=float(np.linalg.norm(start[:3, 3])),
                         line_of_sight=line_of_sight(priors[k][:2, 3], priors[k - 1][:2, 3]), round=0)
        gate = reg.gate(k, k - 1, var_m, var_deg, reg.poses) if trust_priors else None
        jobs.append((rec, start, gate, True))
    _run(reg, jobs, run_pairs)
    reg.compose()
    for rnd in range(1, config.loop_rounds + 1):
        var_m, var_deg = reg.uncertainty()
        pos = np.array([reg.poses[k][:3, 3] for k in range(n)])
        jobs, remeasured = [], {}
        for key, old in list(reg.records.items()):
            s, t = key
            start = invert(reg.poses[t]) @ reg.poses[s]
            if old.accepted and not old.pruned and key in reg.starts and _slid(old, start, config):
                remeasured[key] = (old, reg.starts[key])
                jobs.append((_again(old, start, rnd), start, reg.gate(s, t, var_m, var_deg, reg.poses), False))
        for s in range(n):
            near = np.flatnonzero(np.linalg.norm(pos[:s] - pos[s], axis=1) <= radius_m)
            for t in near:
                t = int(t)
                key = (s, t)
                old = reg.records.get(key)
                if old is not None and (old.accepted and not old.pruned):
                    continue
                start = invert(reg.poses[t]) @ reg.poses[s]
                gate = reg.gate(s, t, var_m, var_deg, reg.poses)
                if old is not None:
                    if key not in reg.starts:
                        continue  # registered in an earlier round, between the same clouds
                    moved = invert(reg.starts[key]) @ start
                    if old.pruned or np.linalg.norm(moved[:3, 3]) < 0.5 * gate[0]:
                        continue  # nothing new to start it from
                los = line_of_sight(reg.poses[s][:2, 3], reg.poses[t][:2, 3])
                if los is False:
                    continue
                d = float(np.linalg.norm(pos[s] - pos[t]))
                rec = PairRecord(s, t, ids[s], ids[t], consecutive=(s - t == 1), prior_distance_m=d,
                                 line_of_sight=los, round=rnd)
                jobs.append((rec, start, gate, bool(hop.within(np.linalg.norm(pos[s, :2] - pos[t, :2]), max_hop_m))))
        if not jobs:
            break
        before = len(reg.kept())
        _run(reg, jobs, run_pairs)
        n_again = 0
        for key, (old, old_start) in remeasured.items():  # one that fails from the new start keeps what it had
            if reg.records[key].accepted:
                n_again += 1
            else:
                reg.records[key], reg.starts[key] = old, old_start
        reg.compose()
        log.info("round %d: %d pairs tried (%d measured again), %d kept in all", rnd, len(jobs), n_again,
                 len(reg.kept()))
        if len(reg.kept()) == before and not n_again:
            break
    return reg


def _slid(old: PairRecord, start: np.ndarray, config: ReconConfig) -> bool:
    """Whether the composed poses moved a kept pair with unmeasured translations (a corridor's axis, where
    its result is its start: ``Pair.icp``) by more than its correspondence distance from that result: its
    matches were then made at another place along the axis, and what it measured across may be off too."""
    if not old.degenerate_directions:
        return False
    moved = invert(np.asarray(old.target_from_source)) @ start
    return bool(np.linalg.norm(moved[:3, 3]) > old.noise_scale * config.overlap_tau_m)


def _again(old: PairRecord, start: np.ndarray, rnd: int) -> PairRecord:
    """A fresh record for ``old``'s pair, to be measured again from ``start``."""
    return PairRecord(old.source_idx, old.target_idx, old.source_id, old.target_id, consecutive=old.consecutive,
                      prior_distance_m=float(np.linalg.norm(start[:3, 3])), line_of_sight=old.line_of_sight,
                      round=rnd)


def _run(reg: Registration, jobs: list[tuple], run_pairs) -> None:
    for (rec, start, gate, fallback), done in zip(jobs, run_pairs(jobs)):
        key = (done.source_idx, done.target_idx)
        reg.records[key] = done
        reg.starts[key] = start
