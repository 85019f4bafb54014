"""The command line: outputs, and one-line errors with exit code 2 for bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest
import yaml
from PIL import Image

from scanbot.cli import main
from scanbot.gridmap import save_map
from scanbot.synthetic import box_room, office_floor


@pytest.fixture
def room_yaml(tmp_path):
    return save_map(office_floor(8.0, 6.0, 0.05, seed=1), tmp_path / "maps" / "room.yaml")


def run(args, capsys):
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_writes_every_output(room_yaml, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = run(["plan", room_yaml, "-o", out], capsys)
    assert code == 0, err
    doc = json.loads((out / "plan.json").read_text())
    assert doc["format"] == "scanbot.plan/1"
    assert {"scan_range_m", "max_hop_m", "robot_radius_m"} <= set(doc["params"])
    assert {"coverage", "n_viewpoints", "path_length_m", "planning_time_s", "est_scan_time_s",
            "hop_violations"} <= set(doc["metrics"])
    assert len(doc["legs"]) == len(doc["viewpoints"]) - 1
    assert all(v["kind"] in ("cover", "steiner") for v in doc["viewpoints"])
    assert doc["metrics"]["hop_violations"] == 0 and doc["metrics"]["coverage"] >= 0.99
    wps = yaml.safe_load((out / "waypoints.yaml").read_text())
    assert len(wps["waypoints"]) == len(doc["viewpoints"])
    first = wps["waypoints"]["waypoint0"]
    assert first["pose"][:2] == [doc["viewpoints"][0]["x"], doc["viewpoints"][0]["y"]]
    assert np.isclose(np.linalg.norm(first["orientation"]), 1.0)
    with Image.open(out / "plan.png") as im:
        assert im.size[0] > 400
    assert "viewpoints" in stdout and "coverage" in stdout


def test_existing_outputs_are_not_overwritten(room_yaml, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "plan.json").write_text("mine")
    code, _, err = run(["plan", room_yaml, "-o", out], capsys)
    assert code == 2 and "--overwrite" in err
    assert (out / "plan.json").read_text() == "mine"
    code, _, err = run(["plan", room_yaml, "-o", out, "--overwrite", "-q"], capsys)
    assert code == 0


@pytest.mark.parametrize("extra, needle", [
    (["--scan-range", "-1"], "scan_range_m"),
    (["--max-hop", "0"], "max_hop_m"),
    (["--coverage", "2"], "coverage"),
    (["--start=-5,-5"], "outside the map"),
    (["--start", "0.05,0.05"], "unknown space"),
    (["--start", "1,2,3"], "two finite numbers x,y"),
])
def test_bad_parameters_one_line(room_yaml, tmp_path, capsys, extra, needle):
    code, _, err = run(["plan", room_yaml, "-o", tmp_path / "o", *extra], capsys)
    assert code == 2
    assert needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_start_inside_obstacle(tmp_path, capsys):
    path = save_map(box_room(4.0, 3.0, 0.05), tmp_path / "box.yaml")
    code, _, err = run(["plan", path, "-o", tmp_path / "o", "--start", "0.35,1.0"], capsys)
    assert code == 2 and "inside an obstacle" in err


def test_missing_image_offers_the_flag_and_the_flag_works(room_yaml, tmp_path, capsys):
    doc = yaml.safe_load(room_yaml.read_text())
    bad = tmp_path / "bad.yaml"
    doc["image"] = "elsewhere/room.pgm"
    bad.write_text(yaml.safe_dump(doc))
    code, _, err = run(["plan", bad, "-o", tmp_path / "o"], capsys)
    assert code == 2 and "--image" in err and "elsewhere" in err
    code, _, err = run(["plan", bad, "-o", tmp_path / "o", "--image", room_yaml.with_suffix(".pgm"), "-q"], capsys)
    assert code == 0, err


def test_rgb_png_and_probability_maps_plan(tmp_path, capsys):
    g = box_room(4.0, 3.0, 0.05)
    grey = np.where(g.free, 254, np.where(g.occupied, 0, 205)).astype(np.uint8)[::-1]
    Image.fromarray(np.repeat(grey[..., None], 3, axis=2), "RGB").save(tmp_path / "rgb.png")
    meta = {"image": "rgb.png", "resolution": 0.05, "origin": [0, 0, 0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196}
    (tmp_path / "rgb.yaml").write_text(yaml.safe_dump(meta))
    code, _, err = run(["plan", tmp_path / "rgb.yaml", "-o", tmp_path / "o1", "-q"], capsys)
    assert code == 0, err
    # a probability map: free cells 10 % occupied, walls 90 %, in scale mode
    prob = np.where(g.free, 230, np.where(g.occupied, 25, 128)).astype(np.uint8)[::-1]
    Image.fromarray(prob).save(tmp_path / "p.png")
    (tmp_path / "p.yaml").write_text(yaml.safe_dump({**meta, "image": "p.png", "mode": "scale"}))
    code, _, err = run(["plan", tmp_path / "p.yaml", "-o", tmp_path / "o2", "-q"], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "o2" / "plan.json").read_text())["metrics"]["coverage"] >= 0.99


def test_empty_free_space(tmp_path, capsys):
    Image.fromarray(np.zeros((20, 20), np.uint8)).save(tmp_path / "black.png")
    (tmp_path / "b.yaml").write_text(yaml.safe_dump({"image": "black.png", "resolution": 0.1,
                                                     "origin": [0, 0, 0], "negate": 0,
                                                     "occupied_thresh": 0.65, "free_thresh": 0.196}))
    code, _, err = run(["plan", tmp_path / "b.yaml", "-o", tmp_path / "o"], capsys)
    assert code == 2 and "no free cells" in err


def test_console_script_plans_the_bundled_map(tmp_path):
    # the whole demo (plan, render, recon, report) is the README's first command and the pipeline tests'
    # job; here the module entry point plans the bundled map and every command has its help
    exe = [sys.executable, "-m", "scanbot.cli"]
    for cmd in ("plan", "bench", "scene", "capture", "recon", "plan-and-scan", "report", "demo"):
        r = subprocess.run(exe + [cmd, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage" in r.stdout, cmd
    r = subprocess.run(exe + ["capture", "import", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "2d3ds" in r.stdout
    from scanbot.pipeline import default_map
    r = subprocess.run(exe + ["plan", str(default_map()), "-o", str(tmp_path / "p"), "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert doc["metrics"]["hop_violations"] == 0 and doc["metrics"]["coverage"] >= 0.99
