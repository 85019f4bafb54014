"""The planner against known truth, and the invariants every plan must hold."""

import numpy as np
import pytest

from conftest import grid_from_rows, paper_maps
from scanbot.errors import ConfigError, PlanError
from scanbot.gridmap import OCCUPIED, GridMap, load_map
from scanbot.plan.config import PlanConfig
from scanbot.plan.metrics import viewpoint_cells
from scanbot.plan.planner import plan, working_map
from scanbot.plan.region import find_region
from scanbot.plan.tour import build_roadmap, repair_order
from scanbot.synthetic import box_room, office_floor


def dense_line_of_sight(grid: GridMap, a, b, step=0.01) -> bool:
    """Independent check: sample the segment densely; every sample must lie in a free cell."""
    n = max(int(np.hypot(b[0] - a[0], b[1] - a[1]) / step), 1)
    t = np.linspace(0, 1, n + 1)
    ix, iy = grid.world_to_cell(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
    return bool(grid.free[iy, ix].all())


def check_invariants(grid: GridMap, p, config: PlanConfig):
    xy = p.xy_m
    m = p.metrics
    grid, _ = working_map(grid, config)  # the plan is made on the cleaned map
    region = find_region(grid, config.robot_radius_m, config.start_xy_m)
    # coverage at or above the target (or the planner says why not)
    assert m["coverage"] >= config.coverage - 1e-12, p.stats
    # the hop rule, checked independently of the planner's own function
    for k in range(1, len(xy)):
        d = np.hypot(*(xy[:k] - xy[k]).T)
        assert any(d[j] <= config.max_hop_m + 1e-9 and dense_line_of_sight(grid, xy[j], xy[k])
                   for j in range(k)), f"viewpoint {k} breaks the hop rule"
    assert m["hop_violations"] == 0
    # every viewpoint is reachable, and visited once
    cells = viewpoint_cells(grid, xy)
    assert region.drivable[cells[:, 1], cells[:, 0]].all()
    assert len({tuple(c) for c in cells}) == len(cells)
    # legs join consecutive viewpoints and stay in the inflated free space (dense samples)
    assert len(p.legs) == len(xy) - 1
    for k, leg in enumerate(p.legs):
        assert np.allclose(leg[0], xy[k]) and np.allclose(leg[-1], xy[k + 1])
        for a, b in zip(leg[:-1], leg[1:]):
            n = max(int(np.hypot(*(b - a)) / 0.01), 1)
            t = np.linspace(0, 1, n + 1)[:, None]
            ix, iy = grid.world_to_cell(*(a + t * (b - a)).T)
            assert region.drivable[iy, ix].all(), f"leg {k} leaves the drivable space"
    assert m["leg_collisions"] == 0
    assert m["n_viewpoints"] == len(xy)
    length = sum(np.hypot(*np.diff(leg, axis=0).T).sum() for leg in p.legs)
    assert m["path_length_m"] == pytest.approx(length)
    assert m["est_scan_time_s"] == pytest.approx(len(xy) * config.capture_time_s + length / config.speed_mps)


def test_small_room_needs_one_scan():
    # 2.4 m x 2.4 m: every cell centre is within 1.7 m of the centre, all in plain sight
    grid = box_room(2.4, 2.4, resolution_m=0.1)
    p = plan(grid, PlanConfig(coverage=1.0, min_gain_m2=0))
    assert p.metrics["n_viewpoints"] == 1
    assert p.metrics["coverage"] == 1.0


def test_long_corridor_scans_at_most_two_metres_apart():
    grid = box_room(12.0, 1.0, resolution_m=0.05)
    cfg = PlanConfig(coverage=1.0, min_gain_m2=0)
    p = plan(grid, cfg)
    check_invariants(grid, p, cfg)
    xs = np.sort(p.xy_m[:, 0])
    assert np.diff(xs).max() <= 2.0 + 1e-9
    # full coverage: the end cells are seen, so a scan lies within 2 m of each end
    fx = grid.cell_to_world(np.nonzero(grid.free.any(axis=0))[0], 0)[0]
    assert xs[0] <= fx.min() + 2.0 and xs[-1] >= fx.max() - 2.0
    # a lower bound by hand: the first and last scan lie >= 12 - 2*2 - slack apart, hops <= 2 m
    assert len(xs) >= int(np.ceil((12.0 - 4.0 - 0.2) / 2.0)) + 1


def test_full_coverage_target_works():
    grid = office_floor(8.0, 6.0, 0.05, seed=3)
    cfg = PlanConfig(coverage=1.0, min_gain_m2=0)
    p = plan(grid, cfg)
    # 1.0 is met unless some target cell cannot be seen from any reachable cell at all
    if p.metrics["coverage"] < 1.0:
        assert p.stats["cover_stop"].startswith("no viewpoint")
    else:
        check_invariants(grid, p, cfg)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_invariants_on_office_floors(seed):
    grid = office_floor(14.0, 9.0, 0.05, seed=seed)
    cfg = PlanConfig()
    check_invariants(grid, plan(grid, cfg), cfg)


@pytest.mark.parametrize("size", [(8.0, 6.0), (24.0, 16.0), (30.0, 20.0)])
def test_every_room_of_a_generated_office_floor_is_drivable(size):
    # known truth of the generator: one drivable region, and every free cell within a robot radius of it
    # (a band of rooms too shallow for a corridor opens into the band below, not through the outer wall)
    from scipy import ndimage

    from scanbot.plan.region import find_region
    grid = office_floor(*size, 0.05, seed=11)
    region = find_region(grid, 0.3, None, quiet=True)
    assert region.n_regions == 1
    near = ndimage.binary_dilation(region.drivable, iterations=int(round(0.3 / 0.05)) + 1)
    assert (grid.free & ~near).sum() < 0.005 * grid.free.sum()  # room corners only


def test_invariants_with_start_and_shorter_hop():
    grid = office_floor(12.0, 8.0, 0.05, seed=5)
    cfg = PlanConfig(max_hop_m=1.5, start_xy_m=(2.0, 2.0))
    p = plan(grid, cfg)
    check_invariants(grid, p, cfg)
    assert p.approach is not None and np.allclose(p.approach[-1], p.xy_m[0])


@pytest.mark.parametrize("name, yaml_path, image", paper_maps(), ids=[m[0] for m in paper_maps()])
def test_invariants_on_paper_maps(name, yaml_path, image):
    grid = load_map(yaml_path, image=image)
    cfg = PlanConfig()
    check_invariants(grid, plan(grid, cfg), cfg)


def test_disconnected_regions_plan_the_start_region():
    rows = ["##############",
            "#.....##.....#",
            "#.....##.....#",
            "#.....##.....#",
            "#.....##.....#",
            "##############"]
    grid = grid_from_rows(rows, res=0.2)
    cfg = PlanConfig(robot_radius_m=0.2, start_xy_m=(2.3, 0.5))
    p = plan(grid, cfg)
    assert p.region["n_drivable_regions"] == 2
    assert p.region["left_out_target_cells"] == 20           # the other room's 5 x 4 cells
    assert (p.xy_m[:, 0] > 1.6).all()                          # every scan in the right room
    assert p.metrics["coverage_of_map"] < p.metrics["coverage"]


def test_start_inside_obstacle_and_empty_map_are_errors():
    grid = box_room(3.0, 3.0, resolution_m=0.1)
    with pytest.raises(PlanError, match="inside an obstacle"):
        plan(grid, PlanConfig(start_xy_m=(0.35, 0.35)))  # the wall ring
    with pytest.raises(PlanError, match="outside the map"):
        plan(grid, PlanConfig(start_xy_m=(-5.0, 0.0)))
    blocked = GridMap(np.full((10, 10), OCCUPIED, np.int8), 0.1)
    with pytest.raises(PlanError, match="no free cells"):
        plan(blocked, PlanConfig())
    with pytest.raises(PlanError, match="clearance"):
        plan(box_room(0.4, 0.4, resolution_m=0.1), PlanConfig())


@pytest.mark.parametrize("kw", [dict(scan_range_m=0), dict(max_hop_m=-1), dict(robot_radius_m=-0.1),
                                dict(coverage=0), dict(coverage=1.5), dict(eta=1.0), dict(speed_mps=0),
                                dict(capture_time_s=float("nan"))])
def test_non_positive_parameters_are_rejected(kw):
    with pytest.raises(ConfigError):
        PlanConfig(**kw)


def test_repair_pulls_a_visible_viewpoint_forward():
    # four viewpoints 2 m apart on a line; the order 0, 2, 1, 3 breaks the hop rule at 2
    grid = box_room(8.0, 1.0, resolution_m=0.1)
    cfg = PlanConfig()
    region = find_region(grid, cfg.robot_radius_m, None)
    y = grid.shape[0] // 2
    cells = np.array([[10, y], [30, y], [50, y], [70, y]])
    roadmap = build_roadmap(grid, region, cfg, cells)
    seq, stats = repair_order(grid, cfg, roadmap, [0, 2, 1, 3])
    assert seq == [0, 1, 2, 3] and stats["detours_v"] == 1


def test_repair_inserts_steiner_viewpoints_on_the_roadmap():
    # three viewpoints 4-5 m apart in an open room: no G_v edge at all, so only G_r can connect them
    grid = box_room(8.0, 8.0, resolution_m=0.1)
    cfg = PlanConfig(eta=0.5)
    region = find_region(grid, cfg.robot_radius_m, None)
    cells = np.array([[15, 15], [55, 15], [35, 55]])
    roadmap = build_roadmap(grid, region, cfg, cells)
    seq, stats = repair_order(grid, cfg, roadmap, [0, 1, 2])
    assert stats["detours_r"] == 2 and stats["unrepaired"] == 0
    steiner = [s for s in seq if s >= roadmap.n_viewpoints]
    assert len(steiner) >= 2
    pts = roadmap.cells[seq] * grid.resolution_m
    for k in range(1, len(pts)):  # every scan, Steiner ones included, keeps the hop rule
        assert np.hypot(*(pts[:k] - pts[k]).T).min() <= cfg.max_hop_m + 1e-9


def test_plan_is_deterministic():
    grid = office_floor(10.0, 7.0, 0.05, seed=4)
    a, b = plan(grid, PlanConfig()), plan(grid, PlanConfig())
    assert np.array_equal(a.xy_m, b.xy_m)


def test_thorough_effort_keeps_the_rules_never_adds_scans_and_repeats():
    grid = office_floor(14.0, 9.0, 0.1, seed=3)
    fast = plan(grid, PlanConfig())
    cfg = PlanConfig(effort="thorough", thorough_moves=12)
    a, b = plan(grid, cfg), plan(grid, cfg)
    check_invariants(grid, a, cfg)
    assert a.stats["moves"] == 12 and fast.stats["moves"] == PlanConfig().fast_moves
    plain = plan(grid, PlanConfig(fast_moves=0))
    assert plain.stats["moves"] == 0 and plain.stats["tours_compared"] == 1
    # the plain run is among the covers a fast plan compares, the fast plan's best among a thorough one's
    assert len(a.viewpoints) <= len(fast.viewpoints) <= len(plain.viewpoints)
    assert a.stats["tours_compared"] >= 2
    assert np.array_equal(a.xy_m, b.xy_m)  # the search is seeded: the same map gives the same plan
    # the bound does not depend on the search, only on the map, the candidates and the certificate (auto:
    # the hop rule's for a thorough plan, never below the set cover's)
    hop = plan(grid, PlanConfig(certificate="hop"))
    assert fast.metrics["lower_bound"] <= a.metrics["lower_bound"] == hop.metrics["lower_bound"] <= len(a.viewpoints)
    assert a.config.to_dict()["certificate_resolved"] == "hop" and fast.config.to_dict()["certificate_resolved"] == "cover"
    assert a.metrics["lower_bound_how"] in ("set cover + hop rule", "set cover")
    with pytest.raises(ConfigError):
        PlanConfig(effort="exhaustive")


def test_a_search_move_cuts_one_branch_and_leaves_a_connected_chain():
    from scipy.sparse.csgraph import connected_components

    from scanbot.plan.cover import BRANCH_VIEWPOINTS, CoverProblem
    from scanbot.plan.hop import HopRule
    grid = office_floor(14.0, 9.0, 0.1, seed=3)
    cfg = PlanConfig()
    work, _ = working_map(grid, cfg)
    region = find_region(work, cfg.robot_radius_m, None, quiet=True)
    problem = CoverProblem(work, region, cfg)
    first = problem.select()
    chosen = first.chosen
    # a Selection's counts are those of its viewpoints (after the local search moved them)
    assert np.array_equal(first.seen_count, problem.seen_count(chosen))
    unseen = (first.seen_count == 0).astype(np.int64)
    assert np.array_equal(first.gain, problem.S.astype(np.int64) @ unseen)
    rule = HopRule.of_grid(work, cfg.max_hop_m)
    rng = np.random.default_rng(5)
    for _ in range(10):
        seed = problem.without_branch(chosen, rng)
        assert seed is not None
        lo, hi = BRANCH_VIEWPOINTS
        assert lo <= len(chosen) - len(seed) <= hi and set(seed) < set(chosen.tolist())
        cx, cy = problem.cix[seed], problem.ciy[seed]
        for k in range(1, len(seed)):  # breadth-first: each kept viewpoint links to an earlier one
            assert rule.linked_to((cx[k], cy[k]), cx[:k], cy[:k]).any()
        # covering again from the rest keeps the target and the hop rule
        run = problem.select(np.random.default_rng(1), seed=seed)
        assert run.n_cov >= problem.need
        # started from the counts of the cover it came from, less the branch: the same cover and counts
        quick = problem.select(np.random.default_rng(1), seed=seed, base=first)
        assert np.array_equal(quick.chosen, run.chosen) and quick.n_cov == run.n_cov
        assert np.array_equal(quick.seen_count, run.seen_count) and np.array_equal(quick.gain, run.gain)
        cells = np.stack([problem.cix[run.chosen], problem.ciy[run.chosen]], axis=1)
        assert connected_components(rule.adjacency(cells), directed=False)[0] == 1


def test_a_pair_on_two_sides_of_a_wall_costs_its_chain_and_the_bounded_search_gives_up():
    # a wall down the middle with a gap at the far end: a and b stand 1 m apart on its two sides, the
    # drive between them is 11 m; c and d stand beside the gap and link the two sides
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.tour import DETOUR, path_costs
    drivable = np.ones((60, 100), dtype=bool)
    drivable[:, 49:51] = False
    drivable[57:, 49:51] = True                                   # the gap, at the top
    a, b = (45, 2), (55, 2)
    finder = PathFinder(drivable)
    full = finder.path(a, b)
    assert full is not None
    drive = float(np.hypot(*np.diff(full, axis=0).T).sum())
    assert drive > DETOUR * 10 + 10                               # a long way round
    assert finder.path(a, b, max_cells=DETOUR * 10 + 10) is None   # the bounded search gives up
    # the bound is on the cell path, at most 8.3 % longer than the straightened one
    assert finder.path(a, b, max_cells=1.09 * drive + 2) is not None  # and finds it with room for it
    cells = np.array([a, b, (45, 58), (55, 58)])
    cost = path_costs(PathFinder(drivable), cells, 0.1, 2.0, {})
    chain = cost[0, 2] + cost[2, 3] + cost[3, 1]
    assert np.isfinite(cost).all()
    assert drive * 0.1 - 1e-6 <= cost[0, 1] <= chain + 1e-6         # an upper bound: the chain through the gap
