"""Close the loop: the gaps a run left, the scans that fix them, and the round that takes them."""

import json
import shutil

import numpy as np
import pytest

from scanbot import formats
from scanbot.capture.capture import capture
from scanbot.scene.scene import save_scene, scene_from_map
from scanbot.cli import main
from scanbot.gaps import gaps_of_run
from scanbot.gridmap import FREE, OCCUPIED, GridMap, save_map
from scanbot.pipeline import RUN_PRESETS, _close_loop, plan_and_scan
from scanbot.plan.hop import HopRule
from scanbot.plan.planner import plan
from scanbot.plan.replan import replan
from scanbot.recon.reconstruct import reconstruct
from scanbot.report.report import make_report
from scanbot.synthetic import box_room

CFG = RUN_PRESETS["perfect"]


def _l_corridor(res=0.05) -> GridMap:
    """An L of corridors 1.4 m wide, 7 m along x then 6 m up y: the scan at the corner is the only one
    that sees into both arms."""
    occ = np.full((int(8 / res), int(9 / res)), OCCUPIED, dtype=np.int8)
    c = lambda m: int(round(m / res))  # noqa: E731
    occ[c(0.5):c(1.9), c(0.5):c(7.9)] = FREE   # the x arm, y 0.5..1.9
    occ[c(0.5):c(7.5), c(6.5):c(7.9)] = FREE   # the y arm, x 6.5..7.9
    return GridMap(occ, res)


def _two_rooms(res=0.05) -> GridMap:
    """Room A (3 m x 3 m) and room B above it, joined by a corridor that leaves A to the right, runs up
    and enters B from the right: nothing in A sees into B."""
    occ = np.full((int(8.2 / res), int(5.2 / res)), OCCUPIED, dtype=np.int8)
    c = lambda m: int(round(m / res))  # noqa: E731
    occ[c(0.5):c(3.5), c(0.5):c(3.5)] = FREE   # room A, y 0.5..3.5
    occ[c(4.6):c(7.6), c(0.5):c(3.5)] = FREE   # room B, y 4.6..7.6
    occ[c(0.6):c(7.4), c(3.6):c(4.8)] = FREE   # the corridor, x 3.6..4.8
    occ[c(0.6):c(1.6), c(3.5):c(3.6)] = FREE   # A's door to it (low)
    occ[c(6.4):c(7.4), c(3.5):c(3.6)] = FREE   # B's door to it (high)
    return GridMap(occ, res)


def _run_without(tmp, grid: GridMap, drop) -> tuple:
    """A run folder whose plan is the planner's minus the viewpoints ``drop(xy) -> bool`` (as if they
    were never taken): plan/, scene/, captures/, recon/, report/."""
    yaml_path = save_map(grid, tmp / "map" / "map.yaml")
    from scanbot.gridmap import load_map
    grid = load_map(yaml_path)
    p = plan(grid, CFG.plan)
    keep = [k for k, (x, y) in enumerate(p.xy_m) if not drop(x, y)]
    assert 0 < len(keep) < len(p.viewpoints)
    p.viewpoints = [p.viewpoints[k] for k in keep]
    from scanbot.plan.paths import PathFinder
    from scanbot.plan.planner import working_map
    from scanbot.plan.region import find_region
    region = find_region(working_map(grid, CFG.plan)[0], CFG.plan.robot_radius_m, None)
    finder = PathFinder(region.drivable)
    cells = np.stack(grid.world_to_cell(p.xy_m[:, 0], p.xy_m[:, 1]), axis=1)
    p.legs = [np.stack(grid.cell_to_world(*np.asarray(finder.path(tuple(a), tuple(b))).T), axis=1)
              for a, b in zip(cells[:-1], cells[1:])]
    run = tmp / "run"
    for d in ("plan", "scene", "captures", "recon", "report"):
        (run / d).mkdir(parents=True)
    formats.write_plan(p, run / "plan")
    save_scene(scene_from_map(grid, CFG.wall_height_m), run / "scene" / formats.SCENE_PLY)
    capture(formats.read_plan(run / "plan"), run / "scene" / formats.SCENE_PLY, CFG.capture, run / "captures")
    reconstruct(run / "captures", CFG.recon, run / "recon", formats.read_plan(run / "plan"))
    make_report(run / "report", run / "recon" / formats.MESH_PLY, run / "scene" / formats.SCENE_PLY, run)
    return run, grid, p


def test_a_scan_missing_at_a_corner_is_replaced_and_the_next_round_connects(tmp_path):
    run, grid, p = _run_without(tmp_path, _l_corridor(), lambda x, y: x > 5.6 and y < 2.8)
    gaps = gaps_of_run(run)
    assert len(gaps.components) == 2 and gaps.unconnected and not gaps.clean
    doc = json.loads((run / "report" / formats.GAPS_JSON).read_text())
    assert doc["registration"]["unconnected"] == gaps.unconnected and not doc["clean"]
    ids = [s["id"] for s in formats.read_capture(run / "captures")["scans"]]
    rp = replan(formats.read_plan(run / "plan"), gaps, ids)
    assert rp.link and rp.n_old == len(ids)
    rule = HopRule.of_grid(gaps.grid, CFG.plan.max_hop_m)
    xy = rp.plan.xy_m
    cells = np.stack(gaps.grid.world_to_cell(xy[:, 0], xy[:, 1]), axis=1)
    index = {s: k for k, s in enumerate(ids)}
    for part in gaps.components:  # the new scans reach both sides within the hop limit
        assert any(rule.linked(cells[rp.link], cells[[index[s]]].repeat(len(rp.link), 0)).any() for s in part)
    assert rp.plan.stats["round"]["hop_violations"] == 0
    # the round starts where the last scan was taken, as the reconstruction estimated it (here within a few
    # cm of the plan: nothing stood in the robot's way)
    assert np.allclose(rp.plan.legs[rp.n_old - 1][0], gaps.scan_xy[-1])
    assert np.abs(gaps.scan_xy - np.array([[v.x_m, v.y_m] for v in p.viewpoints])).max() < 0.1
    # the round: capture the new scan from the robot's last position, reconstruct reusing the old ones
    final, rounds, outcomes = _close_loop(run, CFG, 1, False, lambda *a: None, None, None)
    assert final == run / "rounds" / "1" and rounds[0]["scans_added"] == len(rp.link) + len(rp.cover)
    reg = json.loads((final / "recon" / formats.REGISTRATION_JSON).read_text())
    assert reg["verdict"]["all_connected"], reg["verdict"]
    assert len(reg["reused_scans"]) == len(ids) and reg["reused_pairs"] > 0  # only pairs with a new scan were registered
    assert rounds[0]["after"]["connected"] == len(ids) + rounds[0]["scans_added"]
    assert (run / "rounds.json").is_file() and (final / "report" / "report.html").read_text().count("Close-the-loop") == 1


def test_a_room_no_scan_saw_gets_a_viewpoint_that_sees_it(tmp_path):
    run, grid, p = _run_without(tmp_path, _two_rooms(), lambda x, y: x > 3.4 or y > 3.5)  # only room A's scans
    gaps = gaps_of_run(run)
    room_b = gaps.targets.copy()
    room_b[: int(round(4.6 / grid.resolution_m)), :] = False
    room_b[:, int(round(3.5 / grid.resolution_m)):] = False
    assert room_b.sum() > 3000 and (gaps.uncovered & room_b).sum() > 0.95 * room_b.sum()
    ids = [s["id"] for s in formats.read_capture(run / "captures")["scans"]]
    rp = replan(formats.read_plan(run / "plan"), gaps, ids)
    assert rp.cover and not rp.link
    from scanbot.plan.metrics import seen_cells
    new = rp.plan.xy_m[rp.n_old:]
    cells = np.stack(gaps.grid.world_to_cell(new[:, 0], new[:, 1]), axis=1)
    seen = seen_cells(gaps.grid, room_b, cells, CFG.plan.scan_range_m)
    assert seen.sum() > 0.95 * room_b.sum()
    assert rp.plan.stats["round"]["hop_violations"] == 0  # each new one in sight and reach of an earlier scan
    assert 1 <= rp.plan.stats["round"]["cover_lower_bound"] <= len(rp.cover)  # a bound, never above a cover


def test_gaps_are_clean_once_the_coverage_target_is_reconstructed():
    """A piece of floor within the plan's coverage slack is left, as the first plan leaves it; below the
    target, or with a scan not connected, the gaps are not clean."""
    from scanbot.gaps import Gaps
    grid = box_room(4.0, 3.0, resolution_m=0.05)
    targets = grid.free.copy()
    rec = targets.copy()
    iy, ix = np.nonzero(targets)
    rec[iy[:20], ix[:20]] = False                                  # 20 cells of floor, in one piece
    share = rec.sum() / targets.sum()
    region = [{"cells": 20, "area_m2": 0.05}]
    assert Gaps(grid, targets, rec, regions=region, coverage_target=share - 1e-6).clean
    assert not Gaps(grid, targets, rec, regions=region, coverage_target=min(1.0, share + 1e-3)).clean
    assert not Gaps(grid, targets, rec, coverage_target=share - 1e-6, unconnected=["scan_003"]).clean


def test_a_clean_run_has_no_gaps_and_no_round(tmp_path, capsys):
    yaml_path = save_map(box_room(4.0, 3.0, resolution_m=0.05), tmp_path / "box.yaml")
    rep = plan_and_scan(yaml_path, tmp_path / "run", CFG, close_loop=True)
    assert rep["rounds"] == [] and rep["gaps"]["clean"], rep["gaps"]
    assert not (tmp_path / "run" / "rounds").exists()
    assert main(["replan", str(tmp_path / "run")]) == 0
    assert "no gaps: nothing to add" in capsys.readouterr().out


def _box_points(x0, y0, x1, y1, z1, step=0.025, top=False):
    """Vertices on the four sides of an axis-aligned box from the floor to ``z1`` (and its top)."""
    xs, ys, zs = np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step), np.arange(0.0, z1 + 1e-9, step)
    sides = [np.stack(np.meshgrid(xs, [y], zs), -1).reshape(-1, 3) for y in (y0, y1)] + \
        [np.stack(np.meshgrid([x], ys, zs), -1).reshape(-1, 3) for x in (x0, x1)]
    if top:
        sides.append(np.stack(np.meshgrid(xs, ys, [z1]), -1).reshape(-1, 3))
    return np.vstack(sides)


def test_furniture_the_map_does_not_show_closes_in_its_footprint_but_not_a_room(tmp_path):
    """A tall cabinet seen on all four sides: the floor under it has no surface (its top is above the
    camera), yet no robot position reaches or sees it, so it is the cabinet's, not a gap. A cabinet seen
    on three sides leaves its open side a gap, and a closed ring of furniture around floor where a robot
    fits closes in a target, as a room behind a blocked door is one."""
    from scanbot.gaps import find_gaps
    from scanbot.plan.config import PlanConfig
    grid = box_room(6.0, 4.0, resolution_m=0.05)      # floor x 0.4..6.4, y 0.4..4.4
    yaml_path = save_map(grid, tmp_path / "room.yaml")
    cab = (1.0, 1.0, 2.2, 1.5)                         # seen all round
    u = (3.0, 1.0, 4.2, 1.5)                           # its side y = 1.5 never seen
    ring = (3.5, 2.3, 5.7, 4.1)                        # 2.2 m x 1.8 m of floor inside
    step = 0.025
    fx, fy = np.meshgrid(np.arange(0.4, 6.4, step), np.arange(0.4, 4.4, step))
    floor = np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], 1)
    under = lambda b, p: (p[:, 0] > b[0]) & (p[:, 0] < b[2]) & (p[:, 1] > b[1]) & (p[:, 1] < b[3])  # noqa: E731
    floor = floor[~under(cab, floor) & ~under(u, floor) & ~under(ring, floor)]
    walls = _box_points(0.4, 0.4, 6.4, 4.4, 2.6)
    ceiling = np.stack([fx.ravel(), fy.ravel(), np.full(fx.size, 2.6)], 1)
    u_pts = _box_points(*u, 1.9)
    u_pts = u_pts[~(np.abs(u_pts[:, 1] - u[3]) < 1e-6)]
    verts = np.vstack([floor, walls, ceiling, _box_points(*cab, 1.9), u_pts, _box_points(*ring, 1.9)])
    plan_doc = {"map": str(yaml_path), "params": PlanConfig().to_dict()}
    poses = {"scans": [{"id": "scan_000", "connected": True,
                        "world_from_cam": [[1, 0, 0, 3.0], [0, 1, 0, 3.0], [0, 0, 1, 1.5], [0, 0, 0, 1]]}]}
    gaps = find_gaps(plan_doc, {"verdict": {}, "pairs": []}, poses, verts)

    def cells(b, inset=0.0):
        ix0, iy0 = grid.world_to_cell(b[0] + inset, b[1] + inset)
        ix1, iy1 = grid.world_to_cell(b[2] - inset, b[3] - inset)
        m = np.zeros(grid.shape, dtype=bool)
        m[iy0:iy1 + 1, ix0:ix1 + 1] = True
        return m & gaps.targets

    # every cell of its footprint is the cabinet's (a corner cell the sides' vertices miss has floor beside it)
    assert cells(cab).sum() > 200 and gaps.reconstructed[cells(cab)].all() and gaps.closed_in[cells(cab, 0.05)].all()
    inner = lambda b: cells(b, 0.1)  # noqa: E731  (off the sides' cells and the open side's rim)
    assert not gaps.reconstructed[inner(u)].any() and not gaps.closed_in[inner(u)].any()
    assert not gaps.reconstructed[inner(ring)].any()
    assert {r["centre_xy_m"][0] > 3.0 for r in gaps.regions} == {True} and len(gaps.regions) == 2
    doc = gaps.to_json()
    assert doc["coverage"]["closed_in_cells"] == int(gaps.closed_in.sum()) > cells(cab, 0.05).sum() / 2
    assert not (gaps.closed_in & gaps.obstacles).any()


def test_a_round_keeps_the_hop_rule_with_the_scans_it_registers(tmp_path):
    """Scans beyond the corner did not register and the floor is missing there: the round links them
    and covers the floor, and each new viewpoint has, within the hop limit and in sight, a registered
    scan, a scan of the component it links (taken earlier in the visit order, registered by the links:
    paper Eq. 5) or an earlier new viewpoint; plan.json counts no violation."""
    from scanbot.gaps import Gaps
    from scanbot.gridmap import load_map
    from scanbot.plan.planner import working_map
    from scanbot.plan.region import find_region
    grid = load_map(save_map(_l_corridor(), tmp_path / "l.yaml"))
    p = plan(grid, CFG.plan)
    (tmp_path / "plan").mkdir()
    formats.write_plan(p, tmp_path / "plan")
    doc = formats.read_plan(tmp_path / "plan")
    work, _ = working_map(grid, CFG.plan)
    targets = find_region(work, CFG.plan.robot_radius_m, None).region_targets
    xy = p.xy_m
    ids = [f"scan_{k:03d}" for k in range(len(xy))]
    stray = [ids[k] for k in range(len(xy)) if xy[k, 1] > 3.0]       # up the y arm
    assert 2 <= len(stray) < len(ids) - 1
    iy, ix = np.nonzero(targets)
    wx, wy = work.cell_to_world(ix, iy)
    lost = np.zeros_like(targets)
    lost[iy[wy > 2.5], ix[wy > 2.5]] = True                           # what the stray scans saw
    gaps = Gaps(work, targets, targets & ~lost, regions=[{"cells": int(lost.sum())}], uncovered=lost,
                components=[[i for i in ids if i not in stray], stray], unconnected=stray,
                coverage_target=CFG.plan.coverage, scan_xy=xy, obstacles=np.zeros_like(targets))
    rp = replan(doc, gaps, ids)
    assert rp.link and rp.plan.stats["round"]["hop_violations"] == 0
    rule = HopRule.of_grid(work, CFG.plan.max_hop_m)
    cells = np.stack(work.world_to_cell(rp.plan.xy_m[:, 0], rp.plan.xy_m[:, 1]), axis=1)
    for k in range(rp.n_old, len(cells)):
        assert rule.linked_to_any(cells[k], cells[:k])


def test_relays_of_a_round_drive_round_walls():
    """Floor out of reach of every linked candidate, behind a wall from the registered scan: the relays
    follow the corridor round the wall (by driving distance) instead of creeping along the wall towards
    the floor as the crow flies, and the cover sees it."""
    from scanbot.plan.config import PlanConfig
    from scanbot.plan.region import find_region
    from scanbot.plan.replan import _cover
    res = 0.05
    c = lambda m: int(round(m / res))  # noqa: E731
    occ = np.full((c(8.5), c(8.5)), OCCUPIED, dtype=np.int8)
    occ[c(0.5):c(8.0), c(0.5):c(1.9)] = FREE      # the left arm, x 0.5..1.9
    occ[c(6.6):c(8.0), c(0.5):c(8.0)] = FREE      # the top, y 6.6..8.0
    occ[c(0.5):c(8.0), c(6.6):c(8.0)] = FREE      # the right arm, x 6.6..8.0
    grid = GridMap(occ, res)
    config = PlanConfig()
    region = find_region(grid, config.robot_radius_m, None)
    s = c(0.2)
    lat = np.zeros_like(region.drivable)
    lat[::s, ::s] = region.drivable[::s, ::s]
    cy, cx = np.nonzero(lat)
    cand = np.stack([cx, cy], axis=1).astype(np.int64)
    targets = np.zeros_like(region.region_targets)
    targets[c(0.5):c(2.0), c(6.6):c(8.0)] = True   # the bottom of the right arm, 4.7 m from the scan
    targets &= grid.free
    anchor = np.array([[c(1.2), c(1.0)]])          # the registered scan, bottom of the left arm
    rule = HopRule.of_grid(grid, config.max_hop_m)
    chosen, bound = _cover(rule, grid, region.drivable, config, cand, targets, anchor, int(0.9 * targets.sum()))
    from scanbot.plan.metrics import seen_cells
    seen = seen_cells(grid, targets, np.array(chosen), config.scan_range_m)
    assert seen.sum() >= 0.9 * targets.sum()
    # about 17 m of driving at 2 m a hop: ten or so viewpoints, none left creeping along the middle wall
    assert len(chosen) <= 12 and 1 <= bound <= len(chosen)
    xy = np.stack(grid.cell_to_world(np.array(chosen)[:, 0], np.array(chosen)[:, 1]), axis=1)
    assert ((xy[:, 1] < 6.0) & (xy[:, 0] < 2.0)).sum() <= 3


def test_scans_taken_on_site_are_merged_into_a_run_of_real_captures(tmp_path, capsys):
    """A run of real scans (--captures, outside the run folder) with a scan missing at the corner:
    replan plans the round; the robot's scans of it (a capture folder of only those, named as the robot
    named them) are merged by ``scanbot merge``: the round's capture lists the earlier scans by their
    path and the new ones in the plan's order, the recon reuses the earlier clouds and connects them all.
    A folder with the wrong number of scans is refused in one line."""
    from scanbot.capture.capture import capture_round
    from scanbot.pipeline import RunInputs, run_config_doc
    run, grid, p = _run_without(tmp_path, _l_corridor(), lambda x, y: x > 5.6 and y < 2.8)
    site0 = tmp_path / "site" / "day1"
    site0.parent.mkdir()
    shutil.move(str(run / "captures"), site0)
    formats.write_json(run / formats.RUN_CONFIG, run_config_doc(
        RunInputs(str(tmp_path / "map" / "map.yaml"), captures=str(site0)), CFG, "perfect"))
    shutil.rmtree(run / "recon")   # as plan-and-scan --captures makes it: from the folder given
    reconstruct(site0, CFG.recon, run / "recon", formats.read_plan(run / "plan"))
    make_report(run / "report", run / "recon" / formats.MESH_PLY, run / "scene" / formats.SCENE_PLY, run)
    assert main(["replan", str(run)]) == 0
    round_plan = formats.read_plan(run / "rounds" / "1" / "plan")
    first = round_plan["stats"]["round"]["first_new"]
    n_new = len(round_plan["viewpoints"]) - first
    # the robot on site: its scans of the round's waypoints, in a folder of their own
    rendered = tmp_path / "rendered"
    capture_round(round_plan, first, run / "scene" / formats.SCENE_PLY, CFG.capture, rendered, site0, 1)
    doc = formats.read_capture(rendered)
    site1 = tmp_path / "site" / "day2"
    for d in ("rgb", "depth"):
        (site1 / d).mkdir(parents=True)
    scans = []
    for j, s in enumerate(doc["scans"][first:]):
        e = {**s, "id": f"pano_{j}", "rgb": f"rgb/pano_{j}.png", "depth": f"depth/pano_{j}.png"}
        for key in ("rgb", "depth"):
            shutil.copy(rendered / s[key], site1 / e[key])
        e.pop("round")
        scans.append(e)
    short = tmp_path / "site" / "short"
    shutil.copytree(site1, short)
    formats.write_capture(site1, {**doc, "scans": scans})
    formats.write_capture(short, {**doc, "scans": scans[:-1]})
    capsys.readouterr()
    assert main(["merge", str(run), str(short), "-q"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"plans {n_new} new scan(s)" in err[0] and "Traceback" not in err[0]
    code = main(["merge", str(run), str(site1), "-q"])
    rep = json.loads((run / "rounds" / "1" / "report" / formats.REPORT_JSON).read_text())
    # the exit code of plan-and-scan: here 3, as the round plan's own coverage (the corner scan is
    # missing from it) stays below the target, while the mesh reconstructs every target cell
    assert code == (3 if rep["plan"]["coverage"] < rep["plan"]["coverage_target"] else 0)
    assert rep["gaps"]["clean"] and rep["gaps"]["target_cells_reconstructed"] >= 0.99
    merged = formats.read_capture(run / "rounds" / "1" / "captures")
    assert len(merged["scans"]) == first + n_new
    assert [s["taken_as"] for s in merged["scans"][first:]] == [f"pano_{j}" for j in range(n_new)]
    assert all(s["round"] == 1 for s in merged["scans"][first:]) and "round" not in merged["scans"][0]
    reg = json.loads((run / "rounds" / "1" / "recon" / formats.REGISTRATION_JSON).read_text())
    assert reg["verdict"]["all_connected"] and len(reg["reused_scans"]) == first
    rounds = json.loads((run / "rounds.json").read_text())
    assert rounds["rounds"][0]["scans_added"] == n_new and rounds["rounds"][0]["after"]["connected"] == first + n_new
    assert (run / "rounds" / "1" / "report" / formats.REPORT_HTML).is_file()
    assert main(["replan", str(run)]) == 0 and "no gaps" in capsys.readouterr().out  # the next round: nothing left
    assert main(["merge", str(run), str(site1), "-q"]) == 2           # no round 2 was planned
    assert "no plan for round 2" in capsys.readouterr().err
    assert main(["merge", str(run), str(site1), "-q", "--overwrite"]) == code  # round 1 merged again
    assert len(formats.read_capture(run / "rounds" / "1" / "captures")["scans"]) == first + n_new
