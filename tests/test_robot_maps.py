"""Plans on real robot maps (issue 29): grey walls are walls, fans are peeled back to their mouths, the
tripod never stands on an obstacle of the map as given, legs keep clear of freed speckle where they can,
and plans on a lidar-simulated map are judged on the truth. Known truth from maps drawn here."""

import numpy as np
import pytest
import yaml
from PIL import Image
from scipy import ndimage

from scanbot.gridmap import FREE, OCCUPIED, UNKNOWN, GridMap, load_map
from scanbot.plan.clean import clean_map
from scanbot.plan.config import PlanConfig
from scanbot.plan.metrics import judge_on_truth
from scanbot.plan.paths import PathFinder
from scanbot.plan.planner import plan, working_region
from scanbot.synthetic import box_room, office_floor


def write_pgm(tmp_path, img: np.ndarray, res: float, free_thresh=0.196, occupied_thresh=0.65):
    """``img`` (image rows, row 0 at the top) as a ROS map; returns its YAML path."""
    Image.fromarray(img.astype(np.uint8)).save(tmp_path / "map.pgm")
    (tmp_path / "map.yaml").write_text(yaml.safe_dump({
        "image": "map.pgm", "resolution": res, "origin": [0.0, 0.0, 0.0], "negate": 0,
        "occupied_thresh": occupied_thresh, "free_thresh": free_thresh}))
    return tmp_path / "map.yaml"


def corridor_image(wall_grey: int, background: int = 205) -> np.ndarray:
    """A 20 m x 1.6 m corridor at 5 cm whose two long walls are drawn ``wall_grey`` (its ends open onto
    unknown), on a ``background`` canvas 3 m larger on every side."""
    img = np.full((32 + 120, 400 + 120), background, dtype=np.uint8)
    img[60:60 + 32, 60:460] = 254
    img[57:60, 60:460] = wall_grey
    img[92:95, 60:460] = wall_grey
    return img


# --------------------------------------------------------------------------- grey levels

def test_grey_evidence_reads_darker_and_lighter_unknowns(tmp_path):
    # intel_lab's thresholds: background 230 unknown, free above 242, occupied below 204
    img = np.full((20, 20), 230, dtype=np.uint8)
    img[5, :] = 212      # 18 levels darker than the background: a wall's grey
    img[10, :] = 225     # 5 levels: background noise, neither
    img[15, :] = 241     # 11 levels lighter: floor crossed too few times to call free
    g = load_map(write_pgm(tmp_path, img, 0.1, free_thresh=0.05, occupied_thresh=0.2))
    assert g.unknown.all()                                         # map_server's classes are unchanged
    ev = np.flipud(g.grey_evidence)                                # back to image rows
    assert (ev[5] == 1).all() and (ev[10] == 0).all() and (ev[15] == -1).all()
    assert g.wall_evidence.sum() == 20 and g.free_evidence.sum() == 20
    flat = np.full((20, 20), 205, dtype=np.uint8)
    flat[:5] = 254
    assert load_map(write_pgm(tmp_path, flat, 0.1)).grey_evidence is None   # map_saver's trinary output


def test_a_corridor_whose_walls_are_mid_grey_keeps_its_floor(tmp_path):
    grey = load_map(write_pgm(tmp_path, corridor_image(150), 0.05))
    assert grey.occupied.sum() == 0                                # the walls read as unknown, not occupied
    c = clean_map(grey, 0.15, 0.3, 2.0, 0.3)
    floor = grey.free
    assert c.dropped[floor].mean() < 0.05                          # the corridor stays floor
    # the same corridor with its walls in the background's grey is a strip between two frontiers, which
    # the glimpse test takes for a spray fan: the grey is what tells a wall from open unknown
    bare = load_map(write_pgm(tmp_path, corridor_image(205), 0.05))
    assert clean_map(bare, 0.15, 0.3, 2.0, 0.3).glimpsed[floor].mean() > 0.5


def test_a_solid_fan_beyond_a_door_is_peeled_back_to_the_door():
    # a room 6 m x 4 m whose right wall has a 1 m door; beyond it a solid wedge of free space 10 m deep that
    # widens to 11 m and ends in unknown: what a lidar parked at the door clears
    res = 0.05
    room = box_room(6.0, 4.0, resolution_m=res, margin_m=11.0)
    occ = room.occupancy.copy()
    h, w = occ.shape
    m, t = 220, 2                                                   # margin and wall cells
    x_wall = w - m - t
    yc = h // 2
    occ[yc - 10:yc + 10, x_wall:x_wall + t] = FREE                  # the door
    yy, xx = np.mgrid[:h, :w]
    dx = xx - (x_wall + t)
    wedge = (dx > 0) & (dx < 200) & (np.abs(yy - yc) <= 10 + dx * 0.5)
    occ[wedge & (occ == UNKNOWN)] = FREE
    g = GridMap(occ, res)
    c = clean_map(g, 0.15, 0.3, 2.0, 0.3)
    fan = g.free & (xx > x_wall + t + 10)                          # the fan half a metre past the door
    assert fan.sum() > 5000
    assert c.dropped[fan].mean() > 0.95                            # the fan goes, its interior too
    core = fan & (ndimage.distance_transform_edt(g.free) > 41)     # over 2 m from all but free space:
    assert core.sum() > 100 and not c.glimpsed[core & ~c.fans].any()   # no round-one glimpse, a fan peeled
    inside = g.free & (xx < x_wall)
    assert c.dropped[inside].sum() <= 4 + 20                       # the room keeps its floor (corners, door)


def test_sparsely_crossed_floor_along_a_wide_front_is_no_fan():
    # a room 8 m x 6 m whose upper half the laser crossed in rays only (free rays with unknown between
    # them, ending at the wall): peeled, it lies along the whole width of the floor below, so it stays
    res = 0.05
    g = box_room(8.0, 6.0, resolution_m=res)
    occ = g.occupancy.copy()
    h, w = occ.shape
    upper = (occ == FREE) & (np.arange(h)[:, None] > h // 2)
    gaps = upper & (np.arange(w)[None, :] % 4 != 0)                 # one column in four free
    occ[gaps] = UNKNOWN
    c = clean_map(GridMap(occ, res), 0.15, 0.3, 2.0, 0.3)
    assert not c.fans.any()


# --------------------------------------------------------------------------- stance and legs

def room_with_speck(res=0.05):
    """A 6 m x 3 m room with a table leg (a 2 x 2-cell speck) in its middle."""
    g = box_room(6.0, 3.0, resolution_m=res)
    occ = g.occupancy.copy()
    h, w = occ.shape
    occ[h // 2 - 1:h // 2 + 1, w // 2 - 1:w // 2 + 1] = OCCUPIED
    return GridMap(occ, res), (w // 2, h // 2)


def test_a_speck_ignored_for_sight_keeps_the_stance_clear_and_legs_go_round():
    g, (sx, sy) = room_with_speck()
    cfg = PlanConfig()
    work, cleaning, region = working_region(g, cfg, quiet=True)
    assert work.free[sy, sx] and cleaning.made_free[sy, sx]        # cleaning freed it: sight passes
    d_speck = ndimage.distance_transform_edt(~g.occupied) * g.resolution_m
    assert not (region.stance & (d_speck < 0.3 - 1e-9)).any()      # no stance within the radius
    assert (region.drivable & (d_speck < 0.3 - 1e-9)).any()        # though the robot could drive there
    # a leg from left to right of the speck, along the row through it, goes round it
    a, b = (sx - 30, sy), (sx + 30, sy)
    assert region.stance[a[1], a[0]] and region.stance[b[1], b[0]]
    leg = PathFinder.for_region(region).path(a, b)
    straight = PathFinder(region.drivable).path(a, b)
    def closest(path):
        pts = np.vstack([np.linspace(p, q, 50) for p, q in zip(path[:-1], path[1:])])
        return d_speck[np.rint(pts[:, 1]).astype(int), np.rint(pts[:, 0]).astype(int)].min()
    assert closest(straight) < 0.3                                 # the shortest path passes the speck
    assert closest(leg) >= 0.3 - 1e-9                              # the leg keeps the radius
    p = plan(g, cfg)
    ix, iy = g.world_to_cell(p.xy_m[:, 0], p.xy_m[:, 1])
    assert (d_speck[iy, ix] >= 0.3 - 1e-9).all()
    assert p.metrics["viewpoints_near_obstacles"] == 0 and p.metrics["legs_past_obstacles"] == []


def test_a_leg_that_must_pass_a_speck_in_a_doorway_is_counted_and_drawn(tmp_path):
    # two rooms joined by one 0.9 m door with a speck in it: cleaning frees it (the door would be shut),
    # the legs through the door pass it, plan.json lists them and plan.png draws them
    res = 0.05
    g = box_room(8.0, 3.0, resolution_m=res)
    occ = g.occupancy.copy()
    h, w = occ.shape
    xw = w // 2
    occ[:, xw:xw + 3][occ[:, xw:xw + 3] == FREE] = OCCUPIED        # the wall between the rooms
    occ[h // 2 - 9:h // 2 + 9, xw:xw + 3] = FREE                     # the door
    occ[h // 2:h // 2 + 2, xw + 1:xw + 3] = OCCUPIED                 # the speck in it
    g = GridMap(occ, res)
    p = plan(g, PlanConfig())
    assert p.region["n_drivable_regions"] == 1                      # one region: the door is open
    assert len(p.metrics["legs_past_obstacles"]) >= 1
    d_speck = ndimage.distance_transform_edt(~g.occupied) * res
    ix, iy = g.world_to_cell(p.xy_m[:, 0], p.xy_m[:, 1])
    assert (d_speck[iy, ix] >= 0.3 - 1e-9).all()                  # still no viewpoint beside it
    from scanbot.formats import write_plan
    from scanbot.plan.figure import save_plan_figure
    write_plan(p, tmp_path)
    import json
    doc = json.loads((tmp_path / "plan.json").read_text())
    assert doc["metrics"]["legs_past_obstacles"] == p.metrics["legs_past_obstacles"]
    save_plan_figure(g, p, tmp_path / "plan.png")
    img = np.asarray(Image.open(tmp_path / "plan.png").convert("RGB")).astype(int)
    magenta = (abs(img[..., 0] - 217) < 20) & (img[..., 1] < 30) & (abs(img[..., 2] - 191) < 20)
    assert magenta.sum() > 20


# --------------------------------------------------------------------------- lidar-simulated maps

@pytest.fixture(scope="module")
def lidar_run():
    from scanbot.lidar import lidar_map
    return lidar_map(office_floor(16.0, 10.0, resolution_m=0.1, seed=3), seed=3)


def test_the_lidar_map_is_a_robot_map_of_the_truth(lidar_run):
    run, truth = lidar_run, lidar_run.world.truth
    g = run.grid
    assert g.shape == truth.shape and g.resolution_m == truth.resolution_m
    assert run.world.glass.any() and run.world.tables.any()
    # the laser cleared space outside the building through its windows, which the truth has no floor in
    assert (g.free & truth.unknown).sum() * 0.01 > 5.0
    # and most of the true floor is free on the robot's map
    assert (g.free & truth.free).sum() / truth.free.sum() > 0.8
    # tables show as legs: most of a desk's cells are free on the robot's map
    assert (g.free & run.world.tables).sum() / run.world.tables.sum() > 0.5


def test_true_coverage_is_measured_on_the_true_map(lidar_run):
    run = lidar_run
    truth = run.world.truth
    cfg = PlanConfig()
    # a plan on the truth, judged on the truth, has the coverage the planner measured
    p_true = plan(truth, cfg)
    j = judge_on_truth(truth, cfg, p_true.xy_m, p_true.legs)
    assert j["true_coverage"] == pytest.approx(p_true.metrics["coverage"])
    assert j["true_hop_violations"] == 0 and j["true_viewpoint_collisions"] == 0
    # a plan on the robot's map is judged on the truth's targets, not the map's
    p = plan(run.grid, cfg)
    jr = judge_on_truth(truth, cfg, p.xy_m, p.legs, sight=run.world.camera_truth)
    assert jr["true_target_m2"] == pytest.approx(j["true_target_m2"])
    assert 0.9 < jr["true_coverage"] <= 1.0
    # a viewpoint outside the building (in a window's fan) is a collision in the truth
    outside = np.argwhere(run.grid.free & truth.unknown)[0]
    x, y = truth.cell_to_world(outside[1], outside[0])
    bad = judge_on_truth(truth, cfg, np.vstack([p.xy_m, [[x, y]]]), p.legs)
    assert bad["true_viewpoint_collisions"] == judge_on_truth(truth, cfg, p.xy_m, p.legs)["true_viewpoint_collisions"] + 1


def test_seeable_targets_leave_out_floor_no_reachable_position_sees():
    # the close-loop bench's true targets: a nook behind a 10 cm slit is a target cell of the map, but no
    # position the robot reaches sees it, so it is no target of a plan judged on the truth
    from conftest import alcove_grid
    from scanbot.plan.metrics import seeable_targets
    from scanbot.plan.region import find_region
    g = alcove_grid()
    targets = find_region(g, 0.3, None, quiet=True).region_targets
    seeable = seeable_targets(g, PlanConfig())
    assert not (seeable & ~targets).any()
    nook = targets & ~seeable
    assert 0 < nook.sum() * 0.05 ** 2 < 0.2                         # the nook alone (5 x 16 cells)
    room = box_room(4.0, 3.0, resolution_m=0.05)
    assert (seeable_targets(room, PlanConfig()) == find_region(room, 0.3, None, quiet=True).region_targets).all()
