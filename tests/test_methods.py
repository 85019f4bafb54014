"""The baselines: invariants that apply to each, and known truths about their shapes."""

import numpy as np
import pytest

from scanbot.gridmap import OCCUPIED
from scanbot.plan.config import METHOD_NAMES, PlanConfig
from scanbot.plan.methods.base import cut_path
from scanbot.plan.methods.bcd import decompose
from scanbot.plan.methods.gkvm import gkvm_select
from scanbot.plan.metrics import evaluate, viewpoint_cells
from scanbot.plan.planner import plan, working_map
from scanbot.plan.region import find_region
from scanbot.synthetic import box_room, office_floor


@pytest.fixture(scope="module")
def office():
    return office_floor(12.0, 8.0, 0.05, seed=2)


@pytest.mark.parametrize("method", METHOD_NAMES)
def test_every_method_keeps_the_shared_invariants(office, method):
    cfg = PlanConfig(method=method)
    p = plan(office, cfg)
    work, _ = working_map(office, cfg)  # every method plans on the cleaned map
    region = find_region(work, cfg.robot_radius_m, None)
    cells = viewpoint_cells(office, p.xy_m)
    assert len(cells) >= 1
    assert region.drivable[cells[:, 1], cells[:, 0]].all()              # viewpoints reachable
    assert p.metrics["leg_collisions"] == 0                              # legs collision-free
    for k, leg in enumerate(p.legs):
        assert np.allclose(leg[0], p.xy_m[k]) and np.allclose(leg[-1], p.xy_m[k + 1])
    # the metrics, recomputed from the saved geometry by the one shared function, agree
    again, _ = evaluate(work, region, cfg, p.xy_m, p.legs)
    for key in ("coverage", "n_viewpoints", "path_length_m", "est_scan_time_s", "hop_violations"):
        assert again[key] == pytest.approx(p.metrics[key]), key
    assert p.method == method


@pytest.mark.parametrize("method", ["bcd", "contour"])
def test_sweeps_cover_a_simple_room(method):
    grid = box_room(6.0, 4.0, resolution_m=0.05)
    p = plan(grid, PlanConfig(method=method))
    assert p.metrics["coverage"] >= 0.99


def test_grid_spacing_puts_scans_that_far_apart():
    grid = box_room(10.0, 7.0, resolution_m=0.05)
    for s in (1.5, 2.0, 2.5):
        p = plan(grid, PlanConfig(method="grid", grid_spacing_m=s))
        xy = p.xy_m
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        # every scan's nearest neighbour is one grid step away (rounded to a 5 cm cell)
        assert np.allclose(d.min(axis=1), s, atol=0.05 + 1e-9)


def test_grid_wider_than_the_hop_breaks_the_hop_rule():
    grid = box_room(10.0, 7.0, resolution_m=0.05)
    p = plan(grid, PlanConfig(method="grid", grid_spacing_m=2.5))
    assert p.metrics["hop_violations"] == p.metrics["n_viewpoints"] - 1


def test_bcd_decomposes_a_ring_into_four_cells():
    occ = np.zeros((20, 30), np.int8)
    occ[8:12, 10:20] = OCCUPIED        # one obstacle in the middle: split, then merge
    cells = decompose(occ == 0)
    assert len(cells) == 4
    xs = sorted((min(c), max(c)) for c in cells)
    assert xs == [(0, 9), (10, 19), (10, 19), (20, 29)]


def test_cut_path_spacing():
    path = np.array([[0, 0], [100, 0], [100, 50]])
    drivable = np.ones((60, 110), bool)
    vps = cut_path(path, 20.0, drivable)
    d = np.hypot(*np.diff(vps, axis=0).T)
    assert np.allclose(d[:5], 20.0) and d.max() <= 20.0 + 1e-9
    assert tuple(vps[0]) == (0, 0) and len(vps) == 8  # 150 cells of path, one scan every 20


def test_gkvm_spreads_observations_and_stops_at_the_threshold():
    xs = np.linspace(0, 20, 201)
    pts = np.stack([xs, np.zeros_like(xs)], axis=1)
    chosen, worst = gkvm_select(pts, pts, length_m=2.0, threshold=0.5, budget=0)
    assert worst <= 0.5
    picked = np.sort(pts[chosen, 0])
    assert picked.min() <= 2.0 and picked.max() >= 18.0
    assert np.diff(picked).min() > 1.0        # variance, not clustering, drives the choice
    few, _ = gkvm_select(pts, pts, length_m=2.0, threshold=0.01, budget=3)
    assert len(few) == 3


def test_nbv_keeps_the_hop_rule_in_a_corridor_world():
    # exploration only ever moves to views it has seen, so in one free corridor each new view lies
    # within the scan range of an earlier one
    grid = box_room(14.0, 1.2, resolution_m=0.05)
    p = plan(grid, PlanConfig(method="nbv"))
    assert p.metrics["coverage"] >= 0.99
    assert p.metrics["hop_violations"] == 0
