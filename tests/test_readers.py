"""Every reader checks what it reads: a bad file is one line naming the file and what was expected
(a ScanbotError, exit code 2), never another exception.

The first tests are the cases a user met; the ``fuzz`` tests give each reader generated and mutated
inputs (a valid file with values replaced by random JSON of any type, NaN and infinities, huge and
negative numbers, keys deleted or doubled, the text truncated, deep nesting, random bytes in images)
and accept a valid result or the documented error only. The short profile ("ci", 60 inputs a reader)
runs with the suite; ``pytest -m fuzz --hypothesis-profile long`` runs 3,000 a reader. The counts per
reader are printed at the end of the session (conftest.py)."""

import copy
import json

import numpy as np
import pytest
from PIL import Image

from scanbot import formats
from scanbot.cli import main
from scanbot.errors import ScanbotError

hyp = pytest.importorskip("hypothesis", reason="hypothesis is a test dependency: run ./setup.sh")
from hypothesis import given, strategies as st  # noqa: E402

from conftest import FUZZ_COUNTS  # noqa: E402

W, H = 8, 4


def _capture_folder(root):
    (root / "rgb").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    scans = []
    for k in range(2):
        Image.fromarray(np.full((H, W, 3), 100, np.uint8)).save(root / "rgb" / f"s{k}.png")
        Image.fromarray(np.full((H, W), 1500, np.uint16)).save(root / "depth" / f"s{k}.png")
        scans.append({"id": f"s{k}", "rgb": f"rgb/s{k}.png", "depth": f"depth/s{k}.png",
                      "world_from_cam_prior": np.eye(4).tolist(), "world_from_cam_true": np.eye(4).tolist()})
    doc = {"format": formats.CAPTURE_FORMAT, "camera": {"model": formats.CAMERA_MODEL, "width": W, "height": H},
           "depth": {"encoding": "png_uint16", "unit_m": 0.001, "invalid": 0, "step_m": 0.001},
           "prior_drift": {"translation_m_per_m": 0.02, "model": "random walk"}, "scans": scans}
    (root / formats.CAPTURE_JSON).write_text(json.dumps(doc))
    return doc


@pytest.fixture(scope="module")
def cap(tmp_path_factory):
    root = tmp_path_factory.mktemp("cap")
    return root, _capture_folder(root)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scanbot: error: "), err
    return err[0]


@pytest.mark.parametrize("change, says", [
    (lambda d: [d], "expected a JSON object, got a list"),
    (lambda d: d["scans"][1].update(id="s0"), "scan id 's0' is used twice"),
    (lambda d: d["scans"][0].update(world_from_cam_prior=[[1, 0, 0], [0, 1, 0, 0]]), "4x4 matrix of finite numbers"),
    (lambda d: d["scans"][0].update(world_from_cam_prior=[[float("nan")] * 4] * 4), "4x4 matrix of finite numbers"),
    (lambda d: d["scans"][0].update(world_from_cam_prior=(2 * np.eye(4)).tolist()), "must be a rigid transform"),
    (lambda d: d["camera"].update(width=-8), "camera.width must be a positive whole number"),
    (lambda d: d["depth"].update(unit_m=0), "depth.unit_m must be a positive number"),
    (lambda d: d["scans"][0].update(id="../x"), "id must be a non-empty name"),
])
def test_a_bad_capture_json_is_one_line_and_exit_2_before_anything_is_written(cap, tmp_path, capsys, change, says):
    root, base = cap
    bad = tmp_path / "cap"
    _capture_folder(bad)
    doc = copy.deepcopy(base)
    doc = change(doc) or doc
    (bad / formats.CAPTURE_JSON).write_text(json.dumps(doc))
    assert main(["recon", str(bad), "-o", str(tmp_path / "rec"), "-q"]) == 2
    assert says in _error_line(capsys)
    assert not (tmp_path / "rec").exists()  # nothing made: the scans' data cannot collide or be lost


def test_an_image_of_another_size_than_the_camera_is_refused(cap, tmp_path, capsys):
    bad = tmp_path / "cap"
    _capture_folder(bad)
    Image.fromarray(np.zeros((H, 2 * W, 3), np.uint8)).save(bad / "rgb" / "s1.png")
    assert main(["recon", str(bad), "-o", str(tmp_path / "rec"), "-q"]) == 2
    assert "rgb/s1.png is 16 x 4, the camera says 8 x 4" in _error_line(capsys)


def test_poses_json_that_is_not_json_is_one_line(tmp_path):
    (tmp_path / "poses.json").write_text("{not json")
    with pytest.raises(ScanbotError, match="is not valid JSON"):
        formats.read_poses(tmp_path)


def test_a_misspelt_setting_in_a_config_names_the_closest_one(tmp_path, capsys):
    from scanbot.pipeline import RunConfig, run_config_doc, RunInputs, RUN_PRESETS
    doc = run_config_doc(RunInputs(str(tmp_path / "m.yaml")), RUN_PRESETS["tiny"], "tiny")
    doc["plan"]["scan_rnage_m"] = 3.0
    (tmp_path / "config.json").write_text(json.dumps(doc))
    assert main(["plan-and-scan", "--config", str(tmp_path / "config.json"), "-o", str(tmp_path / "run")]) == 2
    line = _error_line(capsys)
    assert "unknown setting 'scan_rnage_m'; did you mean 'scan_range_m'?" in line
    assert RunConfig.from_dict(run_config_doc(RunInputs("m.yaml"), RUN_PRESETS["tiny"], "tiny")) == RUN_PRESETS["tiny"]


# --------------------------------------------------------------------------- fuzzing

LEAF = st.one_of(st.none(), st.booleans(), st.integers(min_value=-2 ** 70, max_value=2 ** 70),
                 st.integers(min_value=-10 ** 400, max_value=10 ** 400),
                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
ANY = st.recursive(LEAF, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
                   max_leaves=10)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated(draw, base):
    """The JSON text of ``base`` with 1-3 mutations, sometimes truncated or nested deeply."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(_paths(doc))))
        if not path:
            doc = draw(ANY)
            continue
        parent = doc
        try:
            for key in path[:-1]:
                parent = parent[key]
        except (KeyError, IndexError, TypeError):
            continue
        op = draw(st.sampled_from(("replace", "replace", "delete", "double")))
        if op == "replace":
            parent[path[-1]] = draw(ANY)
        elif op == "delete":
            del parent[path[-1]]
        elif isinstance(parent, list):
            parent.append(copy.deepcopy(parent[path[-1]]))
        else:
            parent[path[-1]] = [parent[path[-1]], copy.deepcopy(parent[path[-1]])]
    text = json.dumps(doc, allow_nan=True)
    tail = draw(st.sampled_from(("", "", "", "", "truncate", "deep")))
    if tail == "truncate":
        text = text[:draw(st.integers(0, max(0, len(text) - 1)))]
    elif tail == "deep":
        text = "[" * 50000 + "]" * 50000
    return text


def _judge(name: str, read) -> None:
    """A valid result or the documented one-line error; anything else fails the test."""
    counts = FUZZ_COUNTS.setdefault(name, [0, 0, 0])
    counts[0] += 1
    try:
        read()
    except ScanbotError as exc:
        assert "\n" not in str(exc).strip(), str(exc)
        counts[2] += 1
    else:
        counts[1] += 1


@pytest.fixture(scope="module")
def fuzz_root(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_capture_json(cap, fuzz_root, data):
    root, base = cap
    folder = fuzz_root / "cap"
    if not folder.is_dir():
        _capture_folder(folder)
    (folder / formats.CAPTURE_JSON).write_text(data.draw(mutated(base)))
    image = folder / "rgb" / "s0.png"
    kind = data.draw(st.sampled_from(("keep", "keep", "random", "truncated", "other size")))
    good = (root / "rgb" / "s0.png").read_bytes()
    if kind == "random":
        image.write_bytes(data.draw(st.binary(max_size=200)))
    elif kind == "truncated":
        image.write_bytes(good[:data.draw(st.integers(0, len(good) - 1))])
    elif kind == "other size":
        Image.fromarray(np.zeros((data.draw(st.integers(1, 9)), data.draw(st.integers(1, 9)), 3), np.uint8)).save(image)
    else:
        image.write_bytes(good)
    _judge("capture.json", lambda: formats.read_capture(folder))


@pytest.mark.fuzz
@given(text=mutated({"format": formats.POSES_FORMAT, "scans": [
    {"id": "a", "connected": True, "world_from_cam": np.eye(4).tolist()},
    {"id": "b", "connected": False, "world_from_cam": np.eye(4).tolist()}]}))
def test_fuzz_poses_json(fuzz_root, text):
    (fuzz_root / "poses.json").write_text(text)
    _judge("poses.json", lambda: formats.read_poses(fuzz_root / "poses.json"))


@pytest.mark.fuzz
@given(text=mutated({"format": formats.REGISTRATION_FORMAT, "verdict": {"clean": True, "scans": []},
                     "timings_s": {"registration_s": 1.0},
                     "pairs": [{"source_id": "b", "target_id": "a", "accepted": True, "reason": "ok"}]}))
def test_fuzz_registration_json(fuzz_root, text):
    (fuzz_root / "registration.json").write_text(text)
    _judge("registration.json", lambda: formats.read_registration(fuzz_root / "registration.json"))


def _plan_base():
    from scanbot.plan.config import PlanConfig
    return {"format": formats.PLAN_FORMAT, "method": "scanbot", "params": PlanConfig().to_dict(),
            "viewpoints": [{"x": 1.0, "y": 1.0, "kind": "cover"}, {"x": 2.0, "y": 1.0, "kind": "cover"}],
            "legs": [{"path": [[1.0, 1.0], [2.0, 1.0]], "length_m": 1.0}], "metrics": {"coverage": 1.0}}


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_plan_json(fuzz_root, data):
    (fuzz_root / "plan.json").write_text(data.draw(mutated(_plan_base())))
    _judge("plan.json", lambda: formats.read_plan(fuzz_root / "plan.json"))


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_run_config_json(fuzz_root, data):
    from scanbot.pipeline import RUN_PRESETS, RunInputs, read_run_config, run_config_doc
    base = json.loads(json.dumps(run_config_doc(RunInputs(str(fuzz_root / "m.yaml")), RUN_PRESETS["tiny"], "tiny")))
    (fuzz_root / "config.json").write_text(data.draw(mutated(base)))
    _judge("config.json", lambda: read_run_config(fuzz_root / "config.json"))


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_map_yaml_and_image(fuzz_root, data):
    import yaml
    from scanbot.gridmap import load_map
    folder = fuzz_root / "map"
    folder.mkdir(exist_ok=True)
    good = np.full((6, 9), 254, np.uint8)
    good[0] = 0
    Image.fromarray(good).save(folder / "m.pgm")
    base = {"image": "m.pgm", "resolution": 0.05, "origin": [0.0, 0.0, 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196}
    try:
        text = yaml.safe_dump(json.loads(data.draw(mutated(base)), parse_constant=float))
    except (ValueError, RecursionError):  # truncated or too deep for JSON: random text as the YAML
        text = data.draw(st.text(max_size=200))
    (folder / "m.yaml").write_text(text)
    kind = data.draw(st.sampled_from(("keep", "keep", "random", "truncated")))
    raw = (folder / "m.pgm").read_bytes()
    if kind == "random":
        (folder / "m.pgm").write_bytes(data.draw(st.binary(max_size=300)))
    elif kind == "truncated":
        (folder / "m.pgm").write_bytes(raw[:data.draw(st.integers(0, len(raw) - 1))])
    _judge("map yaml + image", lambda: load_map(folder / "m.yaml"))


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_sites_yaml(fuzz_root, data):
    import yaml
    from scanbot.batch import read_sites
    base = {"preset": "tiny", "sites": [{"name": "a", "map": "a.yaml", "plan": {"scan_range_m": 2.0}},
                                         {"name": "b", "map": "b.yaml", "recon": {"max_hop_m": 2.0}}]}
    try:
        doc = json.loads(data.draw(mutated(base)), parse_constant=float)
        text = yaml.safe_dump(doc)
    except (ValueError, RecursionError):  # truncated or too deep for JSON: take the text as YAML itself
        text = data.draw(st.text(max_size=300))
    (fuzz_root / "sites.yaml").write_text(text)
    _judge("sites.yaml", lambda: read_sites(fuzz_root / "sites.yaml"))


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_generic_import_poses(fuzz_root, data):
    """The generic layout's poses.json (id -> 4 x 4 world_from_cam), as ``scanbot capture import generic``
    reads it."""
    from scanbot.capture.importers.generic import scan_folder
    src = fuzz_root / "generic"
    if not (src / "rgb").is_dir():
        _capture_folder(src)
    base = {"s0": np.eye(4).tolist(), "s1": np.eye(4).tolist()}
    (src / "poses.json").write_text(data.draw(mutated(base)))
    _judge("generic poses.json", lambda: scan_folder(src, 0.001))


TOKENS = ("nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", "abc", "", "1 2", "1e999", "0x10", "  ", "<", "&amp;")


@st.composite
def mutated_text(draw, base: str):
    """``base`` with 1-4 edits: a number replaced by an odd token, random text put in or cut out,
    the end cut off."""
    import re
    text = base
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("token", "token", "insert", "cut", "truncate")))
        if op == "token":
            spans = [m.span() for m in re.finditer(r"-?\d+(\.\d+)?", text)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                text = text[:a] + draw(st.sampled_from(TOKENS)) + text[b:]
        elif op == "insert":
            at = draw(st.integers(0, len(text)))
            text = text[:at] + draw(st.text(max_size=12)) + text[at:]
        elif op == "cut" and text:
            a = draw(st.integers(0, len(text) - 1))
            text = text[:a] + text[a + draw(st.integers(1, 20)):]
        elif op == "truncate":
            text = text[:draw(st.integers(0, len(text)))]
    return text


WORLD = """<sdf version='1.7'><world name='w'>
  <model name='m'><static>true</static><pose>1 2 0 0 0 0.5</pose>
    <link name='a'><pose>0 0 0.5 0 0 0</pose>
      <visual name='b'><geometry><box><size>1 2 1</size></box></geometry></visual>
      <visual name='c'><pose>2 0 0 0 0 0</pose><geometry><cylinder><radius>0.3</radius><length>1</length>
      </cylinder></geometry></visual>
      <visual name='d'><pose>-2 0 0 0 0 0</pose><geometry><sphere><radius>0.2</radius></sphere></geometry></visual>
    </link></model>
  <model name='ground'><static>true</static><link name='l'><visual name='v'><geometry><plane><normal>0 0 1</normal>
    <size>10 10</size></plane></geometry></visual></link></model>
</world></sdf>"""


@pytest.mark.fuzz
@given(text=mutated_text(WORLD))
def test_fuzz_gazebo_world(fuzz_root, text):
    from scanbot.scene.sdf import scene_from_world
    (fuzz_root / "w.world").write_text(text)
    _judge("Gazebo world (SDF)", lambda: scene_from_world(fuzz_root / "w.world", ceiling=None))


OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\nvt 0 0\nf 1 2 3\nf 1 3 4\nf 1/1/1 2/1/1 4/1/1\n"


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_mesh_files(fuzz_root, data):
    """OBJ text mutated, or the bytes of a PLY, GLB or COLLADA file replaced or cut, read as a scene."""
    from scanbot.scene.load import load_scene
    suffix = data.draw(st.sampled_from((".obj", ".ply", ".glb", ".dae", ".stl")))
    path = fuzz_root / f"m{suffix}"
    if suffix == ".obj":
        path.write_text(data.draw(mutated_text(OBJ)))
    else:
        path.write_bytes(data.draw(st.binary(max_size=400)))
    _judge("mesh file (obj/ply/glb/dae/stl)", lambda: load_scene(path))


@pytest.mark.fuzz
@given(text=mutated([{"image_id": "a", "pose": np.eye(4).ravel().tolist(), "included": True, "unobstructed": [True]},
                     {"image_id": "b", "pose": np.eye(4).ravel().tolist(), "included": True, "unobstructed": [True]}]))
def test_fuzz_matterport_connectivity(fuzz_root, text):
    from scanbot.capture.importers.matterport import read_connectivity
    (fuzz_root / "c.json").write_text(text)
    _judge("Matterport connectivity", lambda: read_connectivity(fuzz_root / "c.json"))


@pytest.fixture(scope="module")
def e57_bytes(tmp_path_factory):
    import pye57
    path = tmp_path_factory.mktemp("e57") / "s.e57"
    pts = np.random.default_rng(0).normal(size=(200, 3))
    f = pye57.E57(str(path), mode="w")
    f.write_scan_raw({"cartesianX": pts[:, 0], "cartesianY": pts[:, 1], "cartesianZ": pts[:, 2]}, name="s")
    f.close()
    return path.read_bytes()


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_e57(fuzz_root, e57_bytes, data):
    """An E57 file cut short, with bytes overwritten at random, or random bytes."""
    from scanbot.capture.importers.e57 import scan_file
    raw = bytearray(e57_bytes)
    kind = data.draw(st.sampled_from(("cut", "flip", "random")))
    if kind == "cut":
        raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
    elif kind == "flip":
        for _ in range(data.draw(st.integers(1, 8))):
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    else:
        raw = bytearray(data.draw(st.binary(max_size=500)))
    path = fuzz_root / "f.e57"
    path.write_bytes(bytes(raw))

    def read():
        for s in scan_file(path, 64):
            s.load()
    _judge("E57", read)


@pytest.mark.fuzz
@given(text=mutated({"camera_rt_matrix": [[1.0, 0.0, 0.0, -1.0], [0.0, 1.0, 0.0, -2.0], [0.0, 0.0, 1.0, -1.5]],
                     "camera_location": [1.0, 2.0, 1.5]}))
def test_fuzz_2d3ds_pose(fuzz_root, text):
    from scanbot.capture.importers.s2d3ds import pose_from_json
    path = fuzz_root / "camera_x_area_1_frame_equirectangular_domain_pose.json"
    path.write_text(text)

    def read():
        t = pose_from_json(path)
        assert t.shape == (4, 4) and np.isfinite(t).all()
    _judge("2D-3D-S pose", read)


@pytest.mark.fuzz
@given(text=mutated_text("1250.5 -3200.0 1500.0\n"))
def test_fuzz_structured3d_camera(fuzz_root, text):
    """Structured3D's camera_xyz.txt (millimetres): a pose that is finite, or none (the import then skips
    the scan with its reason)."""
    from scanbot.capture.importers.structured3d import scan_folder
    pano = fuzz_root / "s3d" / "scene_00000" / "2D_rendering" / "485142" / "panorama"
    (pano / "full").mkdir(parents=True, exist_ok=True)
    (pano / "camera_xyz.txt").write_text(text)

    def read():
        for s in scan_folder(fuzz_root / "s3d"):
            assert s.world_from_cam is None or np.isfinite(s.world_from_cam).all()
    _judge("Structured3D camera", read)
