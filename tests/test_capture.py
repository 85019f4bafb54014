"""Capture: the pixel<->ray convention, rendering against a box room of known size, the sensor model,
the pose drift, scene builders, and the capture folder format."""

import json
import logging

import numpy as np
import pytest

from conftest import SHARED_MAPS
from scanbot import formats
from scanbot.capture.capture import capture
from scanbot.capture.render import Renderer, apply_sensor, odometry_priors
from scanbot.capture.config import CAPTURE_PRESETS, CaptureConfig
from scanbot.scene.meshes import scene_from_mesh
from scanbot.scene.scene import box_quads, save_scene, scene_from_map, scene_from_quads
from scanbot.scene.load import load_scene
from scanbot.scene.sdf import scene_from_world
from scanbot.geometry import invert, level_pose, pixel_rays, pixel_to_ray, ray_to_pixel
from scanbot.plan.config import PlanConfig
from scanbot.plan.planner import plan
from scanbot.synthetic import box_room

ROOM = (4.0, 3.0, 2.5)  # inner box, metres: x in [0, 4], y in [0, 3], z in [0, 2.5]


def box_scene(plain=False):
    """The inside of a 4 x 3 x 2.5 m box: four walls, floor, ceiling."""
    lx, ly, lz = ROOM
    quads = box_quads([lx / 2, ly / 2, lz / 2], [lx, ly, lz], np.eye(3), top=True, bottom=True)
    return scene_from_quads(quads, seed=1, plain=plain, px_per_m=50)


def distance_to_box(p):
    lx, ly, lz = ROOM
    d = np.stack([np.abs(p[:, 0]), np.abs(p[:, 0] - lx), np.abs(p[:, 1]), np.abs(p[:, 1] - ly),
                  np.abs(p[:, 2]), np.abs(p[:, 2] - lz)], axis=1)
    return d.min(axis=1)


def test_pixel_ray_round_trip_and_conventions():
    w, h = 64, 32
    i, j = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    ii, jj = ray_to_pixel(pixel_to_ray(i, j, w, h), w, h)
    assert np.allclose(ii, i) and np.allclose(np.mod(jj - j + w / 2, w) - w / 2, 0, atol=1e-9)
    # column W/2 (its left edge, the centre of the image) looks along +x; row 0 looks up
    assert np.allclose(pixel_to_ray(h / 2 - 0.5, w / 2 - 0.5, w, h), [1, 0, 0], atol=1e-12)
    assert pixel_to_ray(0, 0, w, h)[2] > 0.99
    # a quarter turn to the right of the centre looks along -y (clockwise seen from above)
    assert np.allclose(pixel_to_ray(h / 2 - 0.5, 3 * w / 4 - 0.5, w, h), [0, -1, 0], atol=1e-12)
    assert np.allclose(np.linalg.norm(pixel_rays(w, h), axis=-1), 1, atol=1e-6)


def test_render_of_a_box_room_unprojects_onto_its_walls():
    scene = box_scene()
    pose = level_pose(1.3, 1.1, 1.5, np.radians(30))
    rgb, rng_m, cos = Renderer(scene).render(pose, 256, 128)
    assert np.isfinite(rng_m).all()           # a closed box: every ray hits
    pts = rng_m.reshape(-1, 1) * pixel_rays(256, 128).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
    assert distance_to_box(pts).max() < 1e-4
    assert rgb.std() > 10                     # textured, not blank
    # with the sensor's noise the points stay within a few sigma of the walls
    cfg = CaptureConfig(width=256, height=128, grazing_limit_deg=90)
    noisy = apply_sensor(rng_m, cos, cfg, np.random.default_rng(0))
    ok = noisy > 0
    pts = (noisy.reshape(-1, 1) * pixel_rays(256, 128).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3])[ok.ravel()]
    sigma_max = cfg.depth_noise_m + cfg.depth_noise_per_m2 * rng_m.max() ** 2
    assert distance_to_box(pts).max() < 5 * sigma_max


def test_sensor_drops_far_and_grazing_returns_and_noise_grows_with_range():
    rng = np.random.default_rng(3)
    r = np.array([[1.0] * 5000 + [8.0] * 5000 + [20.0] * 10])
    cos = np.ones_like(r)
    cos[0, :10] = 0.05                                   # 87 degrees off the normal
    cfg = CaptureConfig(max_range_m=12.0, grazing_limit_deg=82.0)
    out = apply_sensor(r.astype(np.float32), cos.astype(np.float32), cfg, rng)
    assert (out[0, :10] == 0).all() and (out[0, -10:] == 0).all()
    near, far = out[0, 10:5000] - 1.0, out[0, 5000:10000] - 8.0
    assert far.std() > 3 * near.std()
    assert abs(near.std() - (cfg.depth_noise_m + cfg.depth_noise_per_m2)) < 0.3 * near.std()


def test_odometry_drift_grows_and_perfect_has_none():
    true = [level_pose(0.5 * k, 0.0, 1.5) for k in range(40)]
    priors = odometry_priors(true, CaptureConfig(seed=1), np.random.default_rng(1))
    assert np.allclose(priors[0], true[0])
    err = [np.linalg.norm(p[:3, 3] - t[:3, 3]) for p, t in zip(priors, true)]
    assert err[-1] > err[1] and err[-1] > 0.02
    perfect = odometry_priors(true, CAPTURE_PRESETS["perfect"], np.random.default_rng(1))
    assert all(np.allclose(p, t) for p, t in zip(perfect, true))


def test_drift_is_a_random_walk_over_the_driven_path_in_six_degrees_of_freedom():
    """The prior's error grows with the square root of the path driven (legs, not straight steps), and
    has z, roll and pitch as well as x, y and yaw."""
    from scanbot.geometry import rotation_angle_deg
    true = [level_pose(1.0 * k, 0.0, 1.5) for k in range(2)]
    cfg = CaptureConfig(seed=0)
    ends = {}
    for driven in (1.0, 16.0):  # the same straight step, 1 m or 16 m of path driven to make it
        errs = []
        for seed in range(400):
            p = odometry_priors(true, cfg, np.random.default_rng(seed), [driven])[1]
            errs.append(invert(true[1]) @ p)
        ends[driven] = np.array(errs)
    sx = {d: e[:, 0, 3].std() for d, e in ends.items()}
    assert sx[1.0] == pytest.approx(cfg.drift_translation_per_m, rel=0.15)
    assert sx[16.0] / sx[1.0] == pytest.approx(4.0, rel=0.2)          # sqrt(16)
    e = ends[16.0]
    assert e[:, 2, 3].std() == pytest.approx(4 * cfg.drift_vertical_per_m, rel=0.2)
    tilt = np.degrees(np.arcsin(np.clip(e[:, 2, 0], -1, 1)))          # pitch shows in R[2, 0]
    assert tilt.std() == pytest.approx(4 * cfg.drift_tilt_deg_per_m, rel=0.2)
    assert np.median([rotation_angle_deg(m[:3, :3]) for m in e]) > 0.5


def test_real_like_sensor_quantises_fills_holes_and_keeps_a_band():
    cfg = CAPTURE_PRESETS["real-like"]
    h, w = 256, 512
    r = np.full((h, w), 3.0, dtype=np.float32) + np.linspace(0, 1, w, dtype=np.float32)[None]
    out = apply_sensor(r, np.ones_like(r), cfg, np.random.default_rng(0))
    elevation = 90.0 - 180.0 * (np.arange(h) + 0.5) / h
    band = np.abs(elevation) <= cfg.depth_band_deg
    assert (out[~band] == 0).all() and (out[band] > 0).all()
    steps = out[band] / cfg.depth_step_m
    assert np.allclose(steps, np.rint(steps), atol=1e-3)              # 6.4 cm steps
    assert np.abs(out[band] - r[band]).max() < 0.2                     # near the truth all the same
    heights = set(__import__("scanbot.capture.render", fromlist=["x"]).tripod_heights(40, cfg))
    assert heights == set(cfg.tripod_heights_m)
    rgb = np.full((8, 8, 3), 100, dtype=np.uint8)
    from scanbot.capture.render import apply_colour
    gains = {int(apply_colour(rgb, cfg, np.random.default_rng(s)).mean()) for s in range(6)}
    assert len(gains) > 3                                               # the exposure changes per scan


def test_capture_folder_from_a_plan(tmp_path):
    grid = box_room(4.0, 3.0, 0.05)
    p = plan(grid, PlanConfig())
    doc = formats.plan_to_dict(p)
    scene = scene_from_map(grid, wall_height_m=2.5, seed=2, px_per_m=40)
    cfg = CaptureConfig(width=128, height=64, seed=5)
    path = capture(doc, scene, cfg, tmp_path / "cap")
    cap = formats.read_capture(tmp_path / "cap")
    assert cap["format"] == "scanbot.capture/1" and cap["camera"]["width"] == 128
    assert len(cap["scans"]) == len(doc["viewpoints"])
    s0 = cap["scans"][0]
    true = np.array(s0["world_from_cam_true"])
    assert np.allclose(true[:2, 3], [doc["viewpoints"][0]["x"], doc["viewpoints"][0]["y"]])
    assert true[2, 3] == pytest.approx(1.5)
    depth = formats.read_depth_png(tmp_path / "cap" / s0["depth"])
    assert depth.shape == (64, 128) and depth.max() < 5.1 and (depth > 0).mean() > 0.9
    json.loads(path.read_text())


def test_scene_from_map_walls_sit_on_the_occupied_cells():
    grid = box_room(4.0, 3.0, 0.05, wall_m=0.1, margin_m=0.3)
    scene = scene_from_map(grid, wall_height_m=2.6, px_per_m=20)
    lo, hi = scene.bounds()
    # the outer face of the wall ring is at the margin; the inner face 0.1 m further in
    assert np.allclose(lo, [0.3, 0.3, 0.0], atol=1e-9) and hi[2] == pytest.approx(2.6)
    rgb, rng_m, _ = Renderer(scene).render(level_pose(0.4 + 2.0, 0.4 + 1.5, 1.5), 64, 32)
    # looking along +x from the centre: the inner wall face is 2.0 m away
    assert rng_m[15:17, 31:33].mean() == pytest.approx(2.0, abs=0.01)


def test_plain_scenes_are_blank():
    rgb, _, _ = Renderer(box_scene(plain=True)).render(level_pose(2, 1.5, 1.5), 64, 32)
    walls = rgb[12:20]
    assert walls.reshape(-1, 3).std(axis=0).max() < 25


def test_scene_ply_round_trip(tmp_path):
    scene = box_scene()
    path = save_scene(scene, tmp_path / "s.ply")
    back = load_scene(path)
    assert len(back.textures) == 1 and back.textures[0].shape == scene.textures[0].shape
    assert np.allclose(back.vertices, scene.vertices, atol=1e-5)
    pose = level_pose(1.0, 1.0, 1.2)
    a = Renderer(scene).render(pose, 64, 32)
    b = Renderer(back).render(pose, 64, 32)
    assert np.allclose(a[1], b[1], atol=1e-4) and (np.abs(a[0].astype(int) - b[0]).mean() < 2)


def test_world_poses_compose_model_link_visual_and_state(tmp_path):
    world = tmp_path / "w.world"
    world.write_text("""<sdf version='1.6'><world name='default'>
      <model name='ground_plane'><link name='link'><collision name='c'><geometry><plane><normal>0 0 1</normal>
        </plane></geometry></collision></link></model>
      <model name='walls'><pose>5 0 0 0 0 0</pose>
        <link name='l'><pose>0 1 0 0 0 1.5707963</pose>
          <visual name='c'><pose>1 0 0.5 0 0 0</pose><geometry><box><size>2 0.2 1</size></box></geometry></visual>
          <visual name='s'><geometry><polyline><height>1</height></polyline></geometry></visual>
        </link></model>
      <state world_name='default'><model name='walls'><pose>1 0 0 0 0 0</pose></model></state>
    </world></sdf>""")
    scene = scene_from_world(world)
    # state pose (1, 0) x link (0, 1, yaw 90) x visual (1, 0, 0.5): centre (1, 2, 0.5), long side along y
    box = scene.vertices[:20]  # the box's five quads come first (top and four sides), then floor and ceiling
    assert np.allclose(box[:, :2].min(axis=0), [1 - 0.1, 2 - 1.0], atol=1e-6)
    assert np.allclose(box[:, :2].max(axis=0), [1 + 0.1, 2 + 1.0], atol=1e-6)


@pytest.mark.skipif(not (SHARED_MAPS.parent / "worlds" / "room.world").is_file(), reason="needs ../shared")
def test_explore_bench_world_footprint_matches_its_map():
    scene = scene_from_world(SHARED_MAPS.parent / "worlds" / "room.world")
    lo, hi = scene.bounds()
    # walls reach +-10.075 m (SOURCE.md's frame check), the floor 0.2 m beyond them
    assert np.allclose(lo[:2], -10.275, atol=0.01) and np.allclose(hi[:2], 10.275, atol=0.01)
    assert hi[2] == pytest.approx(2.5)


def test_mesh_files_keep_colours_and_missing_textures_warn(tmp_path, caplog):
    import trimesh
    box = trimesh.creation.box(extents=(2, 2, 2))
    box.visual.vertex_colors = np.tile([200, 30, 30, 255], (len(box.vertices), 1))
    box.export(tmp_path / "red.ply")
    sc = scene_from_mesh(tmp_path / "red.ply")
    assert sc.vertex_colors is not None and (sc.vertex_colors[:, 0] == 200).all()
    (tmp_path / "t.obj").write_text("mtllib t.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                                    "usemtl m\nf 1/1 2/2 3/3\n")
    (tmp_path / "t.mtl").write_text("newmtl m\nKd 0.2 0.6 0.2\nmap_Kd missing.png\n")
    with caplog.at_level(logging.WARNING):
        sc = scene_from_mesh(tmp_path / "t.obj")
    assert len(sc.faces) == 1
    assert "missing" in caplog.text or "texture" in caplog.text


def test_a_robot_stops_beside_a_cabinet_the_map_does_not_show_and_before_one_that_shuts_a_door(tmp_path):
    from scanbot.capture.capture import robot_poses
    from scanbot.scene.scene import Scene, merge_scenes
    from scanbot.gridmap import FREE, OCCUPIED, GridMap, save_map
    from scanbot.plan.region import reachable_cells
    from scanbot.synthetic_worlds import box_mesh

    # two rooms 3 m x 3 m joined by a 1 m door at x 3.0..3.1, y 1.0..2.0 (map frame, 5 cm cells)
    res = 0.05
    occ = np.full((int(3.2 / res), int(6.3 / res)), OCCUPIED, dtype=np.int8)
    c = lambda m: int(round(m / res))  # noqa: E731
    occ[c(0.1):c(3.1), c(0.1):c(3.0)] = FREE
    occ[c(0.1):c(3.1), c(3.1):c(6.2)] = FREE
    occ[c(1.0):c(2.0), c(3.0):c(3.1)] = FREE
    grid = GridMap(occ, res)
    yaml_path = save_map(grid, tmp_path / "map.yaml")
    doc = {"map": str(yaml_path), "params": PlanConfig().to_dict(), "viewpoints": [], "legs": []}
    planned = [level_pose(1.0, 1.5, 1.5), level_pose(2.0, 2.5, 1.5, 0.7), level_pose(5.0, 1.5, 1.5)]
    walls = scene_from_map(grid, 2.5)
    # the same scene: nothing moves
    poses, moved = robot_poses(doc, walls, planned)
    assert moved == [0.0, 0.0, 0.0]
    # a cabinet 0.6 m x 0.6 m around the second pose; another one shutting the door
    v1, f1, _ = box_mesh((1.7, 2.2, 0.0), (2.3, 2.8, 1.9))
    v2, f2, _ = box_mesh((2.7, 0.9, 0.0), (3.4, 2.1, 1.9))
    scene = merge_scenes([walls, Scene(v1, f1, source="cabinet"), Scene(v2, f2, source="cabinet")], "with cabinets")
    poses, moved = robot_poses(doc, scene, planned)
    assert moved[0] == 0.0 and np.allclose(poses[0], planned[0])
    # beside the cabinet: out of its footprint by the robot radius (cell centre to cell centre, so up to
    # a cell less from the box's face), heading and height kept
    x, y = poses[1][:2, 3]
    assert 0.25 <= moved[1] <= 0.7
    r = 0.3 - res
    assert not (1.7 - r < x < 2.3 + r and 2.2 - r < y < 2.8 + r)
    assert np.allclose(poses[1][:3, :3], planned[1][:3, :3]) and poses[1][2, 3] == 1.5
    # the far room is shut: the robot stops on its own side of the door, as near to the goal as it gets
    assert poses[2][0, 3] < 3.0 and moved[2] > 2.0
    ok = reachable_cells(grid, 0.3)
    for p in poses:
        ix, iy = grid.world_to_cell(p[0, 3], p[1, 3])
        assert ok[iy, ix]
