"""Plans on real robot maps: map cleaning, the minimum gain, the obstacle term in metres, the lower
bound, the default start. Known truth from small maps drawn by hand and from the noise model."""

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import alcove_grid, grid_from_rows
from scanbot.errors import ConfigError
from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap, save_map
from scanbot.plan.bound import lower_bound
from scanbot.plan.clean import clean_map, sliver_cells
from scanbot.plan.config import PlanConfig
from scanbot.plan.cover import greedy_cover
from scanbot.plan.planner import plan
from scanbot.plan.region import find_region
from scanbot.plan.visibility import VisibilityKernel, transpose_sets
from scanbot.synthetic import box_room, office_floor, robot_noise


def room_with(res=0.05, w=4.0, h=3.0) -> GridMap:
    return box_room(w, h, resolution_m=res)


def free_component_of(grid: GridMap, ix: int, iy: int) -> np.ndarray:
    from scipy import ndimage
    lab, _ = ndimage.label(grid.free, structure=np.ones((3, 3), bool))
    return lab == lab[iy, ix]


# --------------------------------------------------------------------------- cleaning

def test_sliver_disk_is_odd_and_at_least_three():
    assert sliver_cells(0.3, 0.05) == 5   # 6 cells -> 5, so a strip of 0.3 m stays
    assert sliver_cells(0.3, 0.1) == 3
    assert sliver_cells(0.3, 0.03) == 9
    assert sliver_cells(0.05, 0.1) == 3


def test_isolated_speck_becomes_free_and_a_small_obstacle_stays():
    g = room_with()
    occ = g.occupancy.copy()
    occ[30, 30] = OCCUPIED                      # one pixel in open floor
    occ[40:42, 60] = UNKNOWN                    # a grey speck of two
    occ[20:24, 50:54] = OCCUPIED                # 0.2 m x 0.2 m: a small obstacle (speck side 0.15 m)
    noisy = GridMap(occ, g.resolution_m)
    c = clean_map(noisy, speck_m=0.15, sliver_m=0.3, range_m=2.0, robot_radius_m=0.3)
    assert c.grid.free[30, 30] and c.grid.free[40:42, 60].all()
    assert c.grid.occupied[20:24, 50:54].all()
    assert c.made_free.sum() == 3
    assert noisy.occupancy[30, 30] == OCCUPIED  # the input is not changed


def test_grey_pixel_in_a_wall_stays_non_free():
    g = room_with()
    occ = g.occupancy.copy()
    wall_row = 6  # margin 6 cells, then the wall (2 cells) at rows 6, 7
    occ[wall_row + 1, 40] = UNKNOWN
    c = clean_map(GridMap(occ, g.resolution_m), 0.15, 0.3, 2.0, 0.3)
    assert not c.grid.free[wall_row + 1, 40]


def test_one_cell_gap_in_a_wall_is_closed():
    # two rooms side by side, the wall between them with a one-cell hole: after cleaning they are apart
    rows = ["?" + "#" * 21 + "?"] + ["?#" + "." * 9 + "#" + "." * 9 + "#?" for _ in range(10)]
    rows.append(rows[0])
    rows[5] = rows[5][:11] + "." + rows[5][12:]
    g = grid_from_rows(rows, res=0.1)
    assert free_component_of(g, 3, 5)[5, 18]
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    assert not c.grid.free[5, 11]
    assert not free_component_of(c.grid, 3, 5)[5, 18]


def test_a_speck_beside_a_door_jamb_is_speckle_and_the_door_stays_open():
    # two rooms, a 0.8 m door between them; a speck 0.1 m from the jamb, closer than the cluster reach
    g = box_room(6.0, 3.0, resolution_m=0.05)
    occ = g.occupancy.copy()
    h, w = occ.shape
    x_wall = w // 2
    occ[:, x_wall:x_wall + 2][occ[:, x_wall:x_wall + 2] == FREE] = OCCUPIED
    door = slice(h // 2 - 8, h // 2 + 8)             # 16 cells = 0.8 m
    occ[door, x_wall:x_wall + 2] = FREE
    occ[h // 2 - 6, x_wall + 3] = OCCUPIED          # two cells (0.1 m) from the jamb, in the doorway
    noisy = GridMap(occ, 0.05)
    c = clean_map(noisy, 0.15, 0.3, 2.0, 0.3)
    assert c.grid.free[h // 2 - 6, x_wall + 3]
    region = find_region(c.grid, 0.3, None)
    assert region.drivable[h // 2, x_wall - 10] and region.drivable[h // 2, x_wall + 12]


def _two_rooms_with_a_door(res=0.1):
    """Two 3 m x 3 m rooms side by side at ``res``, a 0.9 m door in the wall between them:
    (occupancy, door rows, the wall's first column)."""
    g = box_room(6.2, 3.0, resolution_m=res)
    occ = g.occupancy.copy()
    h, w = occ.shape
    x_wall = w // 2
    occ[:, x_wall][occ[:, x_wall] == FREE] = OCCUPIED
    door = slice(h // 2 - 4, h // 2 + 5)             # 9 cells = 0.9 m
    occ[door, x_wall] = FREE
    return occ, door, x_wall


def test_specks_that_shut_a_doorway_are_freed_and_the_same_specks_in_open_floor_stay():
    occ, door, x = _two_rooms_with_a_door()
    y = (door.start + door.stop) // 2
    specks = [(y - 1, x - 2), (y - 2, x - 3), (y, x + 1), (y + 1, x + 2), (y + 3, x)]  # three pieces, 5 cells
    for c in specks:
        occ[c] = OCCUPIED
    g = GridMap(occ, 0.1)
    # as drawn, the cluster (5 cells, more than the 2 x 2 speck square holds) shuts the door to the robot
    raw = find_region(g, 0.3, (0.5, 1.5), quiet=True)
    assert raw.n_regions == 2
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    assert all(c.made_free[s] for s in specks)
    region = find_region(c.grid, 0.3, (0.5, 1.5))
    assert region.n_regions == 1 and region.drivable[y, x + 10]
    # the same cluster in the middle of a room joins nothing: it stays an obstacle
    occ2, _, _ = _two_rooms_with_a_door()
    for (sy, sx) in specks:
        occ2[sy, sx - 12] = OCCUPIED
    c2 = clean_map(GridMap(occ2, 0.1), 0.15, 0.3, 2.0, 0.3)
    assert not any(c2.made_free[sy, sx - 12] for sy, sx in specks)


def test_an_obstacle_wider_than_the_robot_in_a_doorway_stays():
    occ, door, x = _two_rooms_with_a_door()
    occ[door.start + 1:door.stop - 1, x + 1] = OCCUPIED   # 0.7 m across, one piece: no speckle
    c = clean_map(GridMap(occ, 0.1), 0.15, 0.3, 2.0, 0.3)
    assert not c.made_free[door.start + 1:door.stop - 1, x + 1].any()
    assert find_region(c.grid, 0.3, (0.5, 1.5), quiet=True).n_regions == 2


def test_space_behind_a_staircase_wall_is_no_target_of_the_floor():
    # a room whose right side is a diagonal wall of single cells (8-connected only); beyond it, space
    # the laser sprayed and closed with walls, which touches the floor only at the staircase's corners
    occ = np.full((40, 60), OCCUPIED, dtype=np.int8)
    occ[3:37, 3:56] = FREE
    for k in range(35):
        occ[2 + k, 20 + k] = OCCUPIED                       # the staircase: one cell per row and column
    g = GridMap(occ, 0.1)
    raw = find_region(g, 0.3, (0.8, 0.8), quiet=True)
    assert raw.region_targets[5, 50]                        # on the raw map, beyond the wall is a target
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    region = find_region(c.grid, 0.3, (0.8, 0.8))
    assert not region.region_targets[5, 50] and region.region_targets[30, 8]
    steps = np.zeros_like(g.free)
    for k in range(35):
        steps[2 + k, 19 + k:22 + k] = True                 # the staircase's cells and their two sides
    assert (c.dropped & ~steps).sum() <= 8                  # elsewhere only the corners' single cells


def test_spray_ray_through_a_gap_is_dropped_and_is_no_target():
    g = box_room(4.0, 3.0, resolution_m=0.05, margin_m=3.0)
    occ = g.occupancy.copy()
    h, w = occ.shape
    y = h // 2
    x_wall = w - 60 - 1  # the right wall's outer column (margin 60 cells)
    occ[y, x_wall - 1:] = FREE  # a one-cell ray through the wall into the unknown margin
    noisy = GridMap(occ, 0.05)
    raw_region = find_region(noisy, 0.3, None)
    assert raw_region.region_targets[y, w - 5]  # the ray is a target on the raw map
    c = clean_map(noisy, 0.15, 0.3, 2.0, 0.3)
    region = find_region(c.grid, 0.3, None)
    assert not region.region_targets[y, x_wall + 1:].any()
    assert c.dropped[y, x_wall + 1:].all()


def _room_with_a_fan(res=0.05):
    """A 4 m x 3 m room in 3 m of unknown, a 0.9 m door in its right wall, and beyond it a solid wedge
    of free cells (a spray fan the laser drew through the door), 3 m long, widening to 2 m."""
    g = box_room(4.0, 3.0, resolution_m=res, margin_m=3.0)
    occ = g.occupancy.copy()
    h, w = occ.shape
    c = lambda m: int(round(m / res))                              # noqa: E731
    x_wall = w - c(3.0) - c(0.1)                                   # the right wall's first column
    y = h // 2
    occ[y - c(0.45):y + c(0.45), x_wall:x_wall + c(0.1)] = FREE    # the door
    for k in range(c(3.0)):
        half = c(0.45) + int(k * 0.55 / 3.0)                       # the wedge widens
        occ[y - half:y + half, x_wall + c(0.1) + k] = FREE
    return GridMap(occ, res), x_wall


def test_a_spray_fan_beyond_a_door_is_a_glimpse_and_no_target():
    g, x_wall = _room_with_a_fan()
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    region = find_region(c.grid, 0.3, None)
    beyond = np.zeros_like(g.free)
    beyond[:, x_wall + 30:] = True                                 # 1.5 m and more beyond the wall
    assert (g.free & beyond).sum() > 1000                          # the fan is there on the raw map
    assert not (region.region_targets & beyond).any()
    assert c.glimpsed[beyond & g.free].mean() > 0.9
    inside = np.zeros_like(g.free)
    inside[:, :x_wall] = True
    assert not (c.dropped & inside).sum() > 4                      # the room keeps its floor (corners aside)


def test_the_glimpse_share_keeps_more_of_the_fan_as_it_grows_and_one_keeps_all():
    g, x_wall = _room_with_a_fan()
    glimpsed = {share: clean_map(g, 0.15, 0.3, 2.0, 0.3, share).glimpsed for share in (0.5, 0.75, 1.0)}
    assert glimpsed[0.5].sum() > glimpsed[0.75].sum() > 0           # fewer directions open near the door
    assert not (glimpsed[0.75] & ~glimpsed[0.5]).any()            # a larger share drops no cell 0.5 keeps
    assert not glimpsed[1.0].any()                                 # the step is off
    beyond = np.zeros_like(g.free)
    beyond[:, x_wall + 2:] = True
    region = find_region(clean_map(g, 0.15, 0.3, 2.0, 0.3, 1.0).grid, 0.3, None)
    assert (region.region_targets & beyond).sum() > 100            # the fan's core is floor again
    with pytest.raises(ConfigError, match="clean_glimpse_share"):
        PlanConfig(clean_glimpse_share=0.4)


def test_a_room_behind_a_door_whose_walls_the_laser_drew_is_no_glimpse():
    # the same wedge, but closed by walls: a room seen through a door stays floor
    g, x_wall = _room_with_a_fan()
    occ = g.occupancy.copy()
    free = occ == FREE
    beyond = np.zeros_like(free)
    beyond[:, x_wall + 2:] = True
    from scipy import ndimage
    rim = ndimage.binary_dilation(free & beyond, iterations=2) & ~free & beyond
    occ[rim] = OCCUPIED
    c = clean_map(GridMap(occ, 0.05), 0.15, 0.3, 2.0, 0.3)
    assert not c.glimpsed.any()


def test_a_room_whose_walls_are_drawn_grey_with_black_in_them_keeps_its_floor(rng):
    # as a probability map under map_server's thresholds draws walls: two in three wall cells unknown
    g = room_with()
    occ = g.occupancy.copy()
    wall = occ == OCCUPIED
    occ[wall & (rng.random(occ.shape) < 0.67)] = UNKNOWN
    c = clean_map(GridMap(occ, 0.05), 0.15, 0.3, 2.0, 0.3)
    assert not c.glimpsed.any()


def test_floor_beside_one_straight_frontier_is_no_glimpse():
    # a room whose right wall the map never drew: the floor ends in unknown along a straight edge
    g = box_room(4.0, 3.0, resolution_m=0.05, margin_m=1.0)
    occ = g.occupancy.copy()
    h, w = occ.shape
    x_wall = w - 20 - 2                                            # the right wall (2 cells) inside the margin
    occ[:, x_wall:x_wall + 2][occ[:, x_wall:x_wall + 2] == OCCUPIED] = UNKNOWN
    occ[22:h - 22, x_wall:x_wall + 2] = UNKNOWN
    c = clean_map(GridMap(occ, 0.05), 0.15, 0.3, 2.0, 0.3)
    assert not c.glimpsed.any()


def test_cleaning_keeps_a_clean_room_but_its_corner_cells():
    g = room_with()
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    assert c.made_free.sum() == 0
    assert c.dropped.sum() == 4  # the four corner cells, nothing else


def test_shelf_drawn_as_speckle_stays_one_obstacle_without_free_pixels():
    g = box_room(6.0, 4.0, resolution_m=0.05)
    occ = g.occupancy.copy()
    rng = np.random.default_rng(3)
    shelf = (slice(30, 40), slice(40, 90))  # 0.5 m x 2.5 m
    block = np.where(rng.random((10, 50)) < 0.6, OCCUPIED, FREE).astype(np.int8)
    block[0, :] = block[-1, :] = OCCUPIED
    occ[shelf] = block
    c = clean_map(GridMap(occ, 0.05), 0.15, 0.3, 2.0, 0.3)
    assert c.grid.free[shelf].sum() < 0.1 * (occ[shelf] == FREE).sum()  # free pixels at its ends at most
    assert not c.grid.free[31:39, 43:87].any()


def test_a_corridor_narrower_than_the_sliver_is_dropped_a_wider_one_kept():
    for width_m, kept in ((0.2, False), (0.4, True)):
        g = box_room(3.0, width_m, resolution_m=0.05)
        c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
        assert c.grid.free.any() == kept


# --------------------------------------------------------------------------- plans on noisy maps

@pytest.fixture(scope="module")
def noisy_pair():
    clean = office_floor(14.0, 9.0, 0.05, seed=5)
    return clean, robot_noise(clean, seed=6)


def test_noisy_map_plans_like_the_clean_one(noisy_pair):
    clean, noisy = noisy_pair
    pc = plan(clean, PlanConfig())
    pn = plan(noisy, PlanConfig())
    per_m2 = lambda p: p.metrics["n_viewpoints"] / p.region["target_area_m2"]  # noqa: E731
    # the noise model adds speckle, fans and ragged walls; cleaning keeps the scan density close
    assert per_m2(pn) <= 1.3 * per_m2(pc)
    assert pn.metrics["cleaned_cells"] > 0
    assert pn.metrics["hop_violations"] == 0
    # what is left unseen is accounted for: no drivable position sees it, or only below the min gain
    unseen = pn.metrics["target_cells"] - pn.metrics["seen_cells"]
    assert pn.metrics["unseen_unseeable_cells"] + pn.metrics["unseen_below_gain_cells"] == unseen
    assert 0 < pn.metrics["coverage_raw"] <= 1
    # without cleaning, the same map needs far more scans (what the issue saw on real maps)
    raw = plan(noisy, PlanConfig(clean=False, min_gain_m2=0))
    assert raw.metrics["n_viewpoints"] > 1.3 * pn.metrics["n_viewpoints"]


def test_min_gain_skips_a_tiny_alcove_and_says_so():
    # a 2 m x 2 m room with a 0.3 m x 0.3 m alcove behind a 0.3 m opening in one wall
    g = box_room(2.0, 2.0, resolution_m=0.05)
    occ = g.occupancy.copy()
    top = occ.shape[0] - 6 - 2  # first wall row at the top (margin 6 cells, wall 2)
    occ[top:top + 2, 20:26] = FREE            # opening through the wall, 0.3 m
    occ[top + 2:top + 8, 14:32] = OCCUPIED
    occ[top + 2:top + 7, 15:31] = FREE        # alcove 0.8 m x 0.25 m behind it, seen only from close by
    g = GridMap(occ, 0.05)
    p0 = plan(g, PlanConfig(coverage=1.0, min_gain_m2=0))
    p1 = plan(g, PlanConfig(coverage=1.0, min_gain_m2=0.25))
    assert p1.metrics["n_viewpoints"] < p0.metrics["n_viewpoints"]
    assert p1.metrics["coverage"] < p0.metrics["coverage"] < 1.0 + 1e-12
    assert p1.metrics["unseen_below_gain_cells"] > 0
    # every scan of p1 but the first newly sees >= 0.25 m2 in the greedy order, or is a relay
    assert p1.stats["relays"] == 0


def test_obstacle_term_in_metres_gives_the_same_plan_at_5_and_10_cm():
    counts = []
    for res in (0.05, 0.1):
        g = office_floor(12.0, 8.0, res, seed=2, furniture=False)
        p = plan(g, PlanConfig())
        assert p.metrics["coverage"] >= 0.99
        counts.append(p.metrics["n_viewpoints"])
    assert abs(counts[0] - counts[1]) <= 0.15 * max(counts)


# --------------------------------------------------------------------------- the lower bound

def exhaustive_minimum(S, targets_flat, need) -> int:
    """The fewest candidates whose visible sets hold >= need target cells (no hop rule), by brute force."""
    rows = [set(S.indices[S.indptr[i]:S.indptr[i + 1]]) & set(np.flatnonzero(targets_flat)) for i in range(S.shape[0])]
    for k in range(1, len(rows) + 1):
        for combo in itertools.combinations(range(len(rows)), k):
            if len(set().union(*(rows[i] for i in combo))) >= need:
                return k
    return len(rows) + 1


@pytest.mark.parametrize("rows", [
    ["#########", "#.......#", "#.#####.#", "#.#???#.#", "#.#####.#", "#.......#", "#########"],
    ["############", "#....#.....#", "#....#.....#", "#..........#", "#....#.....#", "############"],
    ["##########", "#........#", "#.######.#", "#.#....#.#", "#.#.##.#.#", "#...#....#", "##########"],
])
def test_bound_never_exceeds_the_exhaustive_optimum(rows):
    g = grid_from_rows(rows, res=0.5)
    cfg = PlanConfig(scan_range_m=1.6, max_hop_m=1.6, robot_radius_m=0.4, candidate_spacing_m=0.5,
                     coverage=0.9, clean=False, min_gain_m2=0)
    region = find_region(g, cfg.robot_radius_m, None)
    cover = greedy_cover(g, region, cfg)
    iy, ix = np.nonzero(region.drivable)
    S = VisibilityKernel(g.free, region.region_targets, cfg.scan_range_m / g.resolution_m).sets(ix, iy)
    assert S.shape[0] <= 40  # small enough for brute force
    need = int(np.ceil(cfg.coverage * region.n_region_targets - 1e-9))
    opt = exhaustive_minimum(S, region.region_targets.ravel(), need)
    bound = lower_bound(S, region.region_targets.ravel(), need).value
    assert 1 <= bound <= opt
    assert cover.bound.value <= opt
    assert len(cover.cells) >= opt


def test_bound_of_a_corridor_by_hand():
    # 12 m x 1 m corridor, range 2 m: one scan sees at most 4 m of it, so >= 3 scans for full coverage
    g = box_room(12.0, 1.0, resolution_m=0.1)
    p = plan(g, PlanConfig(coverage=1.0, min_gain_m2=0))
    assert 3 <= p.metrics["lower_bound"] <= p.metrics["n_viewpoints"]
    assert p.metrics["gap"] == pytest.approx(p.metrics["n_viewpoints"] / p.metrics["lower_bound"] - 1)


def test_transpose_matches_scipy():
    from scipy import sparse
    S = sparse.random(40, 300, density=0.1, random_state=1, format="csr").astype(bool)
    T = transpose_sets(S)
    assert T.shape == (300, 40) and (T != S.T.tocsr()).nnz == 0


# --------------------------------------------------------------------------- the default start

def test_start_is_nearest_the_map_origin_when_it_is_in_the_floor():
    g = box_room(6.0, 4.0, resolution_m=0.05)
    g = GridMap(g.occupancy, g.resolution_m, origin_x_m=-1.0, origin_y_m=-1.0)  # (0, 0) lies 0.6 m inside
    region = find_region(g, 0.3, None)
    assert region.start_source == "map origin"
    x, y = g.cell_to_world(*region.start_cell)
    assert np.hypot(x, y) <= 0.05
    p = plan(g, PlanConfig())
    assert p.approach is not None and np.allclose(p.approach[0], (x, y))


def test_start_falls_back_to_the_largest_open_area():
    g = box_room(6.0, 4.0, resolution_m=0.05)  # origin at the corner: (0, 0) is unknown margin
    region = find_region(g, 0.3, None)
    assert region.start_source == "largest open area"
    assert region.clearance_m[region.start_cell[1], region.start_cell[0]] == pytest.approx(region.clearance_m.max())


# --------------------------------------------------------------------------- the command

def test_plan_exit_code_says_the_target_was_missed(tmp_path):
    save_map(alcove_grid(), tmp_path / "alcove.yaml")
    save_map(box_room(3.0, 2.0, 0.05), tmp_path / "room.yaml")
    run = lambda *a: subprocess.run([sys.executable, "-m", "scanbot.cli", "plan", *a],  # noqa: E731
                                    capture_output=True, text=True)
    r = run(str(tmp_path / "alcove.yaml"), "-o", str(tmp_path / "a"), "--coverage", "1.0")
    assert r.returncode == 3, r.stderr
    assert "below the minimum gain" in r.stdout and "Traceback" not in r.stderr
    doc = json.loads((tmp_path / "a" / "plan.json").read_text())
    assert doc["metrics"]["coverage"] < 1.0 and doc["cleaning"]["cleaned_cells"] >= 0
    r = run(str(tmp_path / "room.yaml"), "-o", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "b" / "plan.json").read_text())
    assert doc["metrics"]["lower_bound"] >= 1 and "cleaned_cells" in doc["metrics"]


def test_plan_picture_shows_what_cleaning_ignored(tmp_path):
    from PIL import Image

    from scanbot.plan.figure import DROPPED_RGB, map_rgb

    g = box_room(4.0, 3.0, resolution_m=0.05, margin_m=3.0)
    occ = g.occupancy.copy()
    y = occ.shape[0] // 2
    occ[y, occ.shape[1] - 61:] = FREE  # a one-cell ray through the right wall
    noisy = GridMap(occ, 0.05)
    p = plan(noisy, PlanConfig())
    img = map_rgb(noisy, p.seen, p.cleaning)
    assert np.allclose(img[y, -5], DROPPED_RGB)  # the ray is drawn as ignored, not as unseen floor
    from scanbot.plan.figure import save_plan_figure
    path = save_plan_figure(noisy, p, tmp_path / "plan.png")
    assert Image.open(path).size[0] > 500


def test_a_map_that_cleaning_empties_says_so():
    from scanbot.errors import PlanError
    with pytest.raises(PlanError, match="--no-clean"):
        plan(box_room(3.0, 0.2, 0.05), PlanConfig())


@pytest.mark.parametrize("seed,share", [(0, 0.5), (1, 0.5), (0, 0.75)])
def test_glimpses_skip_only_cells_that_cannot_be_glimpses(seed, share):
    # the kernel traces only free cells within range of an open cell or the image's edge; tracing every
    # free cell must give the same answer on a noisy floor (spray fans, grey walls, speckle)
    from scanbot.plan.clean import GLIMPSE_RAYS, _glimpses, glimpses
    from scipy import ndimage
    g = robot_noise(office_floor(12.0, 8.0, resolution_m=0.05, seed=seed), seed=seed)
    free, occ, unk = g.free, g.occupied, g.unknown
    fast, first = glimpses(free, occ, unk, 40.0, share)
    np.testing.assert_array_equal(fast, first)                     # one round
    wall = occ | (unk & ndimage.binary_dilation(occ, structure=np.ones((3, 3), dtype=bool)))
    ang = np.arange(GLIMPSE_RAYS) * (2 * np.pi / GLIMPSE_RAYS)
    every = _glimpses(free, free, wall, np.cos(ang), np.sin(ang), 40.0, share)
    assert every.any()                                             # the floor has fans to find
    np.testing.assert_array_equal(fast, every)
