"""plan-and-scan end to end on a tiny box room, checked against known truth."""

import json

import pytest

from scanbot import formats
from scanbot.cli import main
from scanbot.gridmap import save_map
from scanbot.pipeline import RUN_PRESETS, plan_and_scan
from scanbot.synthetic import box_room


@pytest.fixture(scope="module")
def perfect_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    grid = box_room(5.0, 3.0, resolution_m=0.05)
    yaml_path = save_map(grid, root / "map" / "box.yaml")
    rep = plan_and_scan(yaml_path, root / "run", RUN_PRESETS["perfect"])
    return root / "run", rep, grid


def test_tiny_run_reports_known_truth(perfect_run):
    run, rep, grid = perfect_run
    for sub in (formats.RUN_PLAN, formats.RUN_SCENE, formats.RUN_CAPTURES, formats.RUN_RECON, formats.RUN_REPORT):
        assert (run / sub).is_dir()
    # the box room's true floor area: 5 m x 3 m inside the walls
    assert rep["plan"]["target_area_m2"] == pytest.approx(15.0, abs=0.01)
    assert rep["plan"]["hop_violations"] == 0 and rep["plan"]["coverage"] >= 0.99
    assert rep["registration"]["verdict"]["all_connected"]
    # perfect poses (no noise, no drift): the poses stay put and the mesh is the room
    assert rep["poses"]["ate_rmse_m"] < 0.005
    assert rep["mesh_quality"]["f_score"] > 0.97
    assert rep["mesh_quality"]["accuracy_median_m"] < 0.01
    assert rep["mesh_statistics"]["triangles"] > 1000
    page = (run / formats.RUN_REPORT / formats.REPORT_HTML).read_text()
    assert "data:image/png;base64," in page and "F-score" in page and "The verdict is clean" in page


def test_rerun_skips_finished_stages(perfect_run):
    run, _, _ = perfect_run
    before = (run / formats.RUN_RECON / formats.MESH_PLY).stat().st_mtime
    plan_and_scan(json.loads((run / formats.RUN_CONFIG).read_text())["map"], run, RUN_PRESETS["perfect"])
    assert (run / formats.RUN_RECON / formats.MESH_PLY).stat().st_mtime == before


def test_report_on_a_mesh_made_elsewhere(perfect_run, tmp_path, capsys):
    run, _, _ = perfect_run
    code = main(["report", "--mesh", str(run / "recon" / "mesh.ply"), "--truth", str(run / "scene" / "scene.ply"),
                 "-o", str(tmp_path / "rep")])
    assert code == 0 and "F-score" in capsys.readouterr().out
    doc = json.loads((tmp_path / "rep" / "report.json").read_text())
    # without the scans, the whole true surface counts, outer wall faces included: recall is lower
    assert 0 < doc["mesh_quality"]["recall"] <= 1 and doc["mesh_quality"]["precision"] > 0.97


def test_a_failed_stage_keeps_the_earlier_ones(tmp_path, capsys):
    """A scene file that exists but does not read fails the scene stage after the plan was made (a
    scene that does not exist at all is refused before the run folder is made: tests/test_exit_codes.py)."""
    grid = box_room(4.0, 3.0, resolution_m=0.05)
    yaml_path = save_map(grid, tmp_path / "box.yaml")
    (tmp_path / "no.ply").write_bytes(b"ply\nthis is not a mesh\n")
    code = main(["plan-and-scan", str(yaml_path), "-o", str(tmp_path / "run"), "--scene", str(tmp_path / "no.ply"),
                 "--preset", "tiny", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "stage scene failed" in err and "again to resume" in err
    assert (tmp_path / "run" / "plan" / "plan.json").is_file()
