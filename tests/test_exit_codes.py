"""Every command's exit codes as docs/formats.md ("Exit codes") says: 2 with one line on stderr for bad
input, before anything is written; 0 when made; 3 and 4 where the command can miss a target. (Code 1,
a site or a method failing alone: tests/test_batch.py and tests/test_bench.py.)"""

import json

import pytest
from conftest import alcove_grid

from scanbot.cli import main
from scanbot.gridmap import save_map
from scanbot.pipeline import RUN_PRESETS, plan_and_scan
from scanbot.synthetic import box_room


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """A perfect run of a 4 m x 3 m room (renders without noise: its verdict is clean)."""
    root = tmp_path_factory.mktemp("exit")
    yaml_path = save_map(box_room(4.0, 3.0, resolution_m=0.05), root / "map" / "box.yaml")
    plan_and_scan(yaml_path, root / "run", RUN_PRESETS["perfect"])
    return root, yaml_path


def _one_line(capsys) -> str:
    """The one error line (the demo's banner line before it aside)."""
    text = capsys.readouterr().err
    err = [line for line in text.strip().splitlines() if not line.startswith("scanbot demo: plan, render")]
    assert len(err) == 1 and err[0].startswith("scanbot: error: ") and "Traceback" not in text, err
    return err[0]


BAD = {
    "plan": ["plan", "{missing}/m.yaml", "-o", "{out}"],
    "bench": ["bench", "{missing}/m.yaml", "-o", "{out}"],
    "scene": ["scene", "{missing}/m.yaml", "-o", "{out}/s.ply"],
    "map": ["map", "{missing}/s.ply", "-o", "{out}/m.yaml"],
    "capture": ["capture", "{missing}/plan.json", "--scene", "{missing}/s.ply", "-o", "{out}"],
    "capture import": ["capture", "import", "generic", "{missing}", "-o", "{out}", "--depth-unit", "0.001"],
    "recon": ["recon", "{missing}", "-o", "{out}"],
    "plan-and-scan": ["plan-and-scan", "{missing}/m.yaml", "-o", "{out}"],
    "replan": ["replan", "{missing}"],
    "merge": ["merge", "{missing}", "{missing}/caps"],
    "batch": ["batch", "{missing}/sites.yaml", "-o", "{out}"],
    "report": ["report", "{missing}", "-o", "{out}"],
    "export": ["export", "ply", "{missing}", "-o", "{out}/m.ply"],
    "demo": ["demo", "-o", "{file}"],
}


@pytest.mark.parametrize("command", sorted(BAD))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(command, tmp_path, capsys):
    (tmp_path / "a_file").write_text("not a run folder\n")
    argv = [a.format(missing=tmp_path / "no", out=tmp_path / "out", file=tmp_path / "a_file") for a in BAD[command]]
    assert main(argv) == 2
    _one_line(capsys)
    assert not (tmp_path / "out").exists() and not (tmp_path / "no").exists()


def test_made_is_0_and_a_missed_target_is_3_or_4(box, tmp_path, capsys):
    root, yaml_path = box
    run = root / "run"
    # plan: 0; 3 when the coverage target cannot be met (a nook behind a 10 cm slit is seen from nowhere)
    assert main(["plan", str(yaml_path), "-o", str(tmp_path / "plan")]) == 0
    nook = save_map(alcove_grid(), tmp_path / "nook.yaml")
    assert main(["plan", str(nook), "-o", str(tmp_path / "nook"), "--coverage", "1.0", "-q"]) == 3
    # scene, map, capture, recon, report, export, replan: 0 on the perfect run
    assert main(["scene", str(yaml_path), "-o", str(tmp_path / "s.ply")]) == 0
    assert main(["map", str(run / "scene" / "scene.ply"), "-o", str(tmp_path / "sliced.yaml")]) == 0
    assert main(["capture", str(run / "plan" / "plan.json"), "--scene", str(run / "scene" / "scene.ply"),
                 "-o", str(tmp_path / "cap"), "--preset", "perfect", "-q"]) == 0
    assert main(["recon", str(run / "captures"), "-o", str(tmp_path / "rec"), "-q"]) == 0
    assert main(["report", str(tmp_path / "rec"), "-o", str(tmp_path / "rep")]) == 0
    assert main(["export", "ply", str(run), "-o", str(tmp_path / "m.ply")]) == 0
    assert main(["replan", str(run)]) == 0
    capsys.readouterr()
    # recon: 4 when its verdict is not clean (a tolerance no scan can meet); report: 4 when a link fails
    assert main(["recon", str(run / "captures"), "-o", str(tmp_path / "rec4"), "-q", "--tolerance", "1e-9"]) == 4
    assert json.loads((tmp_path / "rec4" / "registration.json").read_text())["verdict"]["clean"] is False
    assert main(["report", str(tmp_path / "rec"), "-o", str(tmp_path / "rep4"), "--max-link-error", "1e-9"]) == 4
    # plan-and-scan: 0 for a clean run (the one made above, reused)
    assert main(["plan-and-scan", str(yaml_path), "-o", str(run), "--preset", "perfect", "-q"]) == 0
