"""Scenes from the worlds people have: COLLADA units and transforms, SDF worlds with mesh models, a map
sliced from a scene and compared with a robot's map. Expected numbers are worked out by hand."""

import logging
from pathlib import Path

import numpy as np
import pytest

from scanbot.scene.meshes import scene_from_mesh
from scanbot.capture.render import Renderer
from scanbot.scene.scene import box_quads, merge_scenes, save_scene, scene_from_quads, tiles
from scanbot.scene.load import load_scene
from scanbot.scene.sdf import scene_from_world
from scanbot.scene.slicer import compare_maps, map_from_scene
from scanbot.scene.config import SliceConfig
from scanbot.cli import main
from scanbot.gridmap import UNKNOWN, GridMap, load_map
from scanbot.synthetic_worlds import FLAT_SHELF_XY, FLAT_TABLES, FLAT_WALLS_M

MESH_WORLD = Path(__file__).parent / "data" / "mesh_world" / "flat.world"

DAE = """<?xml version="1.0" encoding="utf-8"?>
<COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">
  <asset><unit name="{unit_name}" meter="{meter}"/><up_axis>{up}</up_axis></asset>
  <library_geometries>
    <geometry id="tri"><mesh>
      <source id="pos"><float_array id="pa" count="9">0 0 0 10 0 0 0 20 0</float_array>
        <technique_common><accessor source="#pa" count="3" stride="3"><param name="X" type="float"/>
        <param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
      <vertices id="vtx"><input semantic="POSITION" source="#pos"/></vertices>
      <triangles count="1"><input semantic="VERTEX" source="#vtx" offset="0"/><p>0 1 2</p></triangles>
    </mesh></geometry>
    <geometry id="wire"><mesh>
      <source id="wpos"><float_array id="wa" count="6">0 0 0 999 999 999</float_array>
        <technique_common><accessor source="#wa" count="2" stride="3"><param name="X" type="float"/>
        <param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>
      <vertices id="wvtx"><input semantic="POSITION" source="#wpos"/></vertices>
      <lines count="1"><input semantic="VERTEX" source="#wvtx" offset="0"/><p>0 1</p></lines>
    </mesh></geometry>
  </library_geometries>
  <library_nodes><node id="lib"><translate>100 0 0</translate><instance_geometry url="#tri"/></node></library_nodes>
  <library_visual_scenes><visual_scene id="s">
    <node id="a"><matrix>1 0 0 0  0 1 0 5  0 0 1 0  0 0 0 1</matrix><instance_geometry url="#tri"/></node>
    <node id="b"><rotate>0 1 0 90</rotate><instance_node url="#lib"/></node>
    <node id="c"><instance_geometry url="#wire"/></node>
  </visual_scene></library_visual_scenes>
  <scene><instance_visual_scene url="#s"/></scene>
</COLLADA>
"""


def _dae(tmp_path, name, unit_name, meter, up):
    path = tmp_path / name
    path.write_text(DAE.format(unit_name=unit_name, meter=meter, up=up))
    return path


def test_collada_inch_units_y_up_matrix_and_instance_node(tmp_path):
    # node a: matrix moves the triangle 5 up its y: (0,5,0) (10,5,0) (0,25,0) inches; y-up -> z-up (x, -z, y):
    # (0,0,5) (10,0,5) (0,0,25). node b: Ry(90) of the library node's (100,0,0) shift: (x,y,z) -> (z,y,-x)
    # gives (0,0,-100) (0,0,-110) (0,20,-100); to z-up: (0,100,0) (0,110,0) (0,100,20). The lines are skipped.
    scene = scene_from_mesh(_dae(tmp_path, "inch.dae", "inch", 0.0254, "Y_UP"))
    assert len(scene.faces) == 2
    expect = np.array([[0, 0, 5], [10, 0, 5], [0, 0, 25], [0, 100, 0], [0, 110, 0], [0, 100, 20]]) * 0.0254
    got = scene.vertices[scene.faces].reshape(-1, 3)
    assert np.allclose(np.sort(got, axis=0), np.sort(expect, axis=0), atol=1e-5)
    assert np.allclose(scene.bounds(), [[0, 0, 0], [0.254, 2.794, 0.635]], atol=1e-5)


def test_collada_z_up_centimetres_and_scale_override(tmp_path):
    path = _dae(tmp_path, "cm.dae", "centimeter", 0.01, "Z_UP")
    # z up: no turn. a: (0,5,0) (10,5,0) (0,25,0); b: (0,0,-100) (0,0,-110) (0,20,-100); x 0.01
    assert np.allclose(scene_from_mesh(path).bounds(), [[0, 0, -1.1], [0.1, 0.25, 0]], atol=1e-6)
    # --scale replaces the file's unit
    assert np.allclose(scene_from_mesh(path, scale=1.0).bounds(), [[0, 0, -110], [10, 25, 0]], atol=1e-4)


def test_collada_without_triangles_is_an_error_that_names_it(tmp_path):
    path = tmp_path / "lines.dae"
    text = DAE.format(unit_name="meter", meter=1, up="Z_UP")
    text = text.replace('<node id="a">', '<node id="a0">').replace('<instance_geometry url="#tri"/>', "")
    path.write_text(text)
    with pytest.raises(Exception, match="no triangles"):
        scene_from_mesh(path)


def _unit_cube_dae(path: Path) -> None:
    """A cube -50..50 cm, Z up, written by hand (12 triangles)."""
    v = np.array([[x, y, z] for x in (-50, 50) for y in (-50, 50) for z in (-50, 50)], float)
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
         (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        '<?xml version="1.0"?><COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
        '<asset><unit name="centimeter" meter="0.01"/><up_axis>Z_UP</up_axis></asset><library_geometries>'
        '<geometry id="g"><mesh><source id="p"><float_array id="pa" count="24">'
        + " ".join(f"{c:g}" for c in v.ravel()) +
        '</float_array><technique_common><accessor source="#pa" count="8" stride="3"><param name="X" type="float"/>'
        '<param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>'
        '<vertices id="v"><input semantic="POSITION" source="#p"/></vertices><triangles count="12">'
        '<input semantic="VERTEX" source="#v" offset="0"/><p>' + " ".join(str(i) for t in f for i in t) +
        '</p></triangles></mesh></geometry></library_geometries><library_visual_scenes><visual_scene id="s">'
        '<node><instance_geometry url="#g"/></node></visual_scene></library_visual_scenes>'
        '<scene><instance_visual_scene url="#s"/></scene></COLLADA>\n')


def _model(folder: Path, name: str, versions: dict[str, str]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.config").write_text(
        f"<model><name>{name}</name>" + "".join(f'<sdf version="{v}">{f}</sdf>' for v, f in versions.items())
        + "</model>")


def test_sdf_include_of_a_dae_visual_lands_where_gazebo_puts_it(tmp_path, caplog):
    models = tmp_path / "my_models"
    _unit_cube_dae(models / "cube" / "meshes" / "cube.dae")
    _model(models / "cube", "cube", {"1.5": "old.sdf", "1.7": "model.sdf"})
    (models / "cube" / "old.sdf").write_text("<sdf version='1.5'><model name='cube'/></sdf>")
    (models / "cube" / "model.sdf").write_text("""<sdf version='1.7'><model name='cube'>
      <pose>50 50 50 0 0 0</pose>
      <link name='base'><pose>1 0 0 0 0 0</pose>
        <visual name='v'><pose>0 0 0.5 0 0 1.5707963267948966</pose>
          <geometry><mesh><uri>model://cube/meshes/cube.dae</uri><scale>2 1 1</scale></mesh></geometry></visual>
      </link>
      <frame name='f'><pose relative_to='base'>0 0 1 0 0 0</pose></frame>
      <link name='top'><pose relative_to='f'>0 0 0 0 0 0</pose>
        <visual name='b'><geometry><box><size>1 1 0.2</size></box></geometry></visual>
        <visual name='ros'><pose>0 0 -10 0 0 0</pose>
          <geometry><mesh><uri>package://cube/meshes/cube.dae</uri><scale>0.1 0.1 0.1</scale></mesh></geometry>
        </visual></link>
    </model></sdf>""")
    world = tmp_path / "w.world"
    world.write_text("""<sdf version='1.7'><world name='w'>
      <include><uri>model://cube</uri><pose>10 0 0 0 0 1.5707963267948966</pose></include>
      <include><name>ghost</name><uri>model://no_such_model</uri></include>
      <include><uri>https://fuel.gazebosim.org/1.0/OpenRobotics/models/Chair</uri></include>
    </world></sdf>""")
    with caplog.at_level(logging.WARNING):
        scene = scene_from_world(world, model_path=(models,), ceiling=None)
    # the cube: +-0.5 m, scaled (2, 1, 1) -> x +-1; visual yaw 90 -> x +-0.5, y +-1; z + 0.5 -> 0..1;
    # link x + 1 -> x 0.5..1.5; the include's pose (it overrides the model's own): yaw 90 -> x -1..1,
    # y 0.5..1.5; then + (10, 0, 0)
    box, mesh, ros = scene.vertices[:20], scene.vertices[20:28], scene.vertices[28:]
    assert np.allclose([mesh.min(axis=0), mesh.max(axis=0)], [[9, 0.5, 0], [11, 1.5, 1]], atol=1e-6)
    # the ROS package:// mesh (found in the same folders): 0.1 m cube 10 m under link 'top' at (10, 1, 1)
    assert np.allclose([ros.min(axis=0), ros.max(axis=0)], [[9.95, 0.95, -9.05], [10.05, 1.05, -8.95]], atol=1e-6)
    # the box: link 'top' at frame f = base + (0, 0, 1): model (1, 0, 1) -> world (10, 1, 1)
    assert np.allclose([box.min(axis=0), box.max(axis=0)], [[9.5, 0.5, 0.9], [10.5, 1.5, 1.1]], atol=1e-6)
    # the missing model and the web URI are named and skipped; the rest was built
    assert len(scene.stats["skipped"]) == 2 and scene.stats["models"] == 1 and scene.stats["mesh_visuals"] == 2
    assert "ghost" in caplog.text and "model://no_such_model" in caplog.text and "fuel" in caplog.text.lower()


def test_state_block_link_poses_and_nested_models(tmp_path):
    world = tmp_path / "w.world"
    world.write_text("""<sdf version='1.6'><world name='w'>
      <model name='m'><pose>1 0 0 0 0 0</pose>
        <link name='a'><visual name='v'><geometry><box><size>0.2 0.2 0.2</size></box></geometry></visual></link>
        <model name='inner'><pose>0 3 0 0 0 0</pose>
          <link name='b'><pose>0 0 1 0 0 0</pose>
            <visual name='v'><geometry><sphere><radius>0.1</radius></sphere></geometry></visual></link></model>
      </model>
      <state world_name='w'><model name='m'><pose>5 0 0 0 0 0</pose>
        <link name='a'><pose>7 7 0.1 0 0 0</pose></link></model></state>
    </world></sdf>""")
    scene = scene_from_world(world, ceiling=None)
    box, ball = scene.vertices[:20], scene.vertices[20:]
    # link a: the state's world pose (7, 7, 0.1); the nested model: the state's model pose (5, 0, 0) +
    # (0, 3, 0) + link (0, 0, 1) = (5, 3, 1)
    assert np.allclose(box.mean(axis=0)[:2], [7, 7], atol=1e-6) and box[:, 2].max() == pytest.approx(0.2)
    assert np.allclose((ball.min(axis=0) + ball.max(axis=0)) / 2, [5, 3, 1], atol=1e-6)


def test_mesh_world_finds_textures_the_gazebo_way_and_keeps_them(tmp_path):
    scene = scene_from_world(MESH_WORLD)
    st = scene.stats
    assert st["skipped"] == [] and st["models"] == 5 and st["mesh_visuals"] == 4 and st["meshes"] == 3
    # 3 textures: the quads' atlas (ground plane, ceiling), the walls' (in sb_flat/materials/textures,
    # not beside the DAE) and the table's (beside its OBJ)
    assert len(scene.textures) == 3
    lo, hi = scene.bounds()
    # the walls' DAE is in centimetres and y up: the flat is 8 m x 6 m x 2.5 m (+ the floor margin)
    assert np.allclose(lo, [-0.2, -0.2, 0], atol=1e-6) and np.allclose(hi, [8.2, 6.2, 2.5], atol=1e-6)
    path = save_scene(scene, tmp_path / "flat.ply")
    back = load_scene(path)
    assert len(back.textures) == 3 and np.array_equal(back.face_texture, scene.face_texture)
    pose = np.eye(4)
    pose[:3, 3] = [2.0, 2.0, 1.2]
    a, b = Renderer(scene).render(pose, 128, 64), Renderer(back).render(pose, 128, 64)
    assert np.allclose(a[1], b[1], atol=1e-4) and np.abs(a[0].astype(int) - b[0]).mean() < 2
    # the walls are textured, not flat: many colours on the wall band of the panorama
    assert len(np.unique(a[0][24:40].reshape(-1, 3), axis=0)) > 50


def test_merge_keeps_each_parts_texture():
    red, blue = np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2, 3), np.uint8)
    red[..., 0], blue[..., 2] = 255, 255
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    uv = np.array([[0.1, 0.1], [0.6, 0.1], [0.1, 0.6]], np.float32)
    from scanbot.scene.scene import Scene
    a = Scene(tri, np.array([[0, 1, 2]]), uv, [red], np.zeros(1, np.int32))
    b = Scene(tri + 5, np.array([[0, 1, 2]]), uv + 3.0, [blue], np.zeros(1, np.int32))  # uv repeats
    c = Scene(tri + 9, np.array([[0, 1, 2]]), vertex_colors=np.full((3, 3), 40, np.uint8))
    m = merge_scenes([a, b, c, a])
    assert len(m.textures) == 2 and list(m.face_texture) == [0, 1, -1, 0]
    cols = m.colours_at(np.arange(4), np.full((4, 2), 0.2))
    assert cols[0, 0] == 255 and cols[1, 2] == 255 and (cols[2] == 40).all() and cols[3, 0] == 255


def _room_scene():
    """A 4 m x 3 m room whose wall faces lie inside cells of a 5 cm grid at the origin: walls 0.01..0.11 m
    and 3.89..3.99 m in x (0.01..0.11, 2.89..2.99 in y), 2.5 m tall; a table 0.52 m square at (2, 1.5),
    0.75 m tall; a rug 3 cm high; a shelf hung from 1.8 m (above the robot); floor 0.2 m beyond the walls."""
    walls = [((0.06, 1.5), (0.1, 2.98)), ((3.94, 1.5), (0.1, 2.98)), ((2.0, 0.06), (3.98, 0.1)),
             ((2.0, 2.94), (3.98, 0.1))]
    quads = []
    for (x, y), (sx, sy) in walls:
        quads += box_quads((x, y, 1.25), (sx, sy, 2.5), np.eye(3), "wall")
    quads += box_quads((2.0, 1.5, 0.375), (0.52, 0.52, 0.75), np.eye(3), "box", bottom=True)
    quads += box_quads((1.0, 1.0, 0.015), (0.6, 0.6, 0.03), np.eye(3), "box")
    quads += box_quads((3.0, 2.0, 2.0), (0.6, 0.4, 0.4), np.eye(3), "box", bottom=True)
    quads += tiles(-0.2, 4.2, -0.2, 3.2, 0.0, "floor")
    return scene_from_quads(quads, 0, False)


def test_map_sliced_from_a_box_room_has_its_walls_on_the_right_cells():
    grid = GridMap(np.full((80, 100), UNKNOWN, np.int8), 0.05, -0.5, -0.5)
    sliced = map_from_scene(_room_scene(), SliceConfig(), like=grid)
    occ = sliced.occupied
    ix = lambda x: int(np.floor((x + 0.5) / 0.05))  # noqa: E731  cell of a coordinate
    # wall 0.01..0.11 m in x: cells of x 0.01 and 0.11 and between are occupied, x 0.12 is free
    row = occ[ix(1.0)]
    assert row[ix(0.01):ix(0.11) + 1].all() and not row[ix(0.01) - 1] and not row[ix(0.11) + 1]
    assert row[ix(3.89):ix(3.99) + 1].all() and not row[ix(3.99) + 1]
    col = occ[:, ix(1.0)]
    assert col[ix(0.01):ix(0.11) + 1].all() and col[ix(2.89):ix(2.99) + 1].all()
    # the table (x 1.74..2.26, y 1.24..1.76 m) blocks; the rug and the shelf above the robot do not
    assert occ[ix(1.24):ix(1.76) + 1, ix(1.74):ix(2.26) + 1].all() and not occ[ix(1.5), ix(1.5)]
    assert not occ[ix(1.24) - 1, ix(2.0)] and not occ[ix(1.76) + 1, ix(2.0)]
    assert sliced.free[ix(1.0), ix(1.0)] and sliced.free[ix(2.0), ix(3.0)]
    # inside: free everywhere but the table; outside, the floor's 0.2 m strip cannot hold the robot and
    # touches the unknown beyond the floor: unknown
    inside = np.zeros_like(occ)
    inside[ix(0.12):ix(2.88) + 1, ix(0.12):ix(3.88) + 1] = True
    assert (sliced.free | occ)[inside].all()
    assert sliced.unknown[0, 0] and not sliced.free[:, ix(-0.05)].any()


def test_compare_names_the_furniture_a_map_misses_and_the_door_it_closed():
    grid = GridMap(np.full((80, 100), UNKNOWN, np.int8), 0.05, -0.5, -0.5)
    truth = map_from_scene(_room_scene(), SliceConfig(), like=grid)
    robot = truth.occupancy.copy()
    rows, cols = np.mgrid[0:80, 0:100]
    table = truth.occupied & (cols >= 44) & (cols <= 55) & (rows >= 34) & (rows <= 45)  # x, y 1.74..2.26 m
    assert table.sum() == 144
    robot[table] = 0                                # the robot's map does not show the table
    robot[25:35, 70:72] = 100                       # and has a wall across open floor at x ~3.05
    cmp = compare_maps(GridMap(robot, 0.05, -0.5, -0.5), truth, tolerance_m=0.1)
    kinds = {b.kind: b for b in cmp.blobs}
    assert kinds["missing_obstacles"].area_m2 > 0.05
    x, y = kinds["missing_obstacles"].centre_xy_m
    assert 1.9 < x < 2.3 and 1.3 < y < 1.7
    assert kinds["phantom_obstacles"].area_m2 == pytest.approx(20 * 0.0025, abs=1e-6)
    assert kinds["phantom_obstacles"].centre_xy_m == pytest.approx((3.05, 1.0), abs=0.03)


def test_scanbot_map_and_scene_commands_on_the_mesh_world(tmp_path, capsys):
    out = tmp_path / "flat.yaml"
    assert main(["map", str(MESH_WORLD), "-o", str(out)]) == 0
    grid = load_map(out)
    for x0, y0, x1, y1 in FLAT_WALLS_M:  # every wall's middle is occupied
        ix, iy = grid.world_to_cell((x0 + x1) / 2, (y0 + y1) / 2)
        assert grid.occupied[iy, ix]
    for (x, y, _), _, _ in FLAT_TABLES:  # tables and the shelf block the robot
        ix, iy = grid.world_to_cell(x, y)
        assert grid.occupied[iy, ix]
    ix, iy = grid.world_to_cell(*FLAT_SHELF_XY)
    assert grid.occupied[iy + 3, ix]
    ix, iy = grid.world_to_cell(4.07, 2.7)  # the door in the partition is open
    assert grid.free[iy, ix]
    assert main(["map", str(MESH_WORLD), "-o", str(out)]) == 2  # never overwrites
    assert "already exists" in capsys.readouterr().err
    assert main(["scene", str(MESH_WORLD), "-o", str(tmp_path / "s.ply")]) == 0
    text = capsys.readouterr().out
    assert "extent 8.40 x 6.40 x 2.50 m" in text and "5 models, 4 mesh visuals of 3 mesh files" in text
    assert main(["map", str(tmp_path / "s.ply"), "-o", str(tmp_path / "t.yaml"), "--compare", str(out)]) == 0
    assert (tmp_path / "t_compare.json").is_file() and (tmp_path / "t_compare.png").is_file()


def test_a_broken_model_file_is_that_models_failure(tmp_path, caplog):
    models = tmp_path / "models"
    _model(models / "bad", "bad", {"1.6": "model.sdf"})
    (models / "bad" / "model.sdf").write_text("<sdf version='1.6'><model name='bad'><link name='l'>"
                                              "<pose>1 2 oops</pose><visual name='v'><geometry><box><size>1 1 1"
                                              "</size></box></geometry></visual></link></model></sdf>")
    world = tmp_path / "w.world"
    world.write_text("""<sdf version='1.6'><world name='w'>
      <include><name>broken</name><uri>model://bad</uri></include>
      <model name='ok'><link name='l'><visual name='v'><geometry><box><size>1 1 1</size></box></geometry>
      </visual></link></model></world></sdf>""")
    with caplog.at_level(logging.WARNING):
        scene = scene_from_world(world, model_path=(models,), ceiling=None)
    assert scene.stats["models"] == 1 and len(scene.faces) == 10  # the good box's five quads
    assert "broken" in caplog.text and "oops" in caplog.text


def test_plan_and_scan_renders_the_mesh_world_end_to_end(tmp_path):
    from scanbot.pipeline import RUN_PRESETS, plan_and_scan

    assert main(["map", str(MESH_WORLD), "-o", str(tmp_path / "flat.yaml")]) == 0
    rep = plan_and_scan(tmp_path / "flat.yaml", tmp_path / "run", RUN_PRESETS["perfect"], world=MESH_WORLD)
    # the floor by hand: rooms 3.85 x 5.7 and 3.7 x 5.7 m, the door 0.15 x 1 m, less the tables (1 x 0.6,
    # 1.2 x 0.72) and the shelf (1.2 x 0.35): 41.30 m2; a cell a wall face passes through is occupied, so
    # the map loses half a cell on average along the 46 m of faces: about 40.15 m2
    assert rep["plan"]["target_area_m2"] == pytest.approx(41.30 - 0.025 * 46, abs=0.6)
    assert rep["plan"]["coverage"] >= 0.98 and rep["plan"]["hop_violations"] == 0
    assert rep["registration"]["verdict"]["all_connected"]
    assert rep["poses"]["ate_rmse_m"] < 0.01
    assert rep["mesh_quality"]["f_score"] > 0.95


def test_an_obj_texture_in_the_models_materials_folder_is_found(tmp_path):
    model = tmp_path / "crate"
    (model / "meshes").mkdir(parents=True)
    (model / "materials" / "textures").mkdir(parents=True)
    (model / "model.config").write_text("<model><name>crate</name><sdf version='1.6'>model.sdf</sdf></model>")
    (model / "meshes" / "crate.obj").write_text("mtllib crate.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\n"
                                               "vt 0 1\nusemtl m\nf 1/1 2/2 3/3\n")
    (model / "meshes" / "crate.mtl").write_text("newmtl m\nKd 1 1 1\nmap_Kd ../textures/crate.png\n")
    from PIL import Image
    Image.fromarray(np.full((4, 4, 3), (10, 200, 30), np.uint8)).save(model / "materials" / "textures" / "crate.png")
    scene = scene_from_mesh(model / "meshes" / "crate.obj")
    assert len(scene.textures) == 1 and tuple(scene.textures[0][0, 0]) == (10, 200, 30)
