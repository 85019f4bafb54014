"""The run folder says how it was made: manifests, replay, one writer at a time, honest exit codes,
and every option from one config tree."""

import json
import os
import subprocess
import sys
from dataclasses import fields

import numpy as np
import pytest

from scanbot import formats, runfolder
from scanbot.capture.config import CaptureConfig
from scanbot.cli import build_parser, main
from scanbot.errors import Exit, ScanbotError, worst
from scanbot.gridmap import save_map
from scanbot.pipeline import exit_code_of
from scanbot.plan.config import PlanConfig
from scanbot.recon.config import ReconConfig
from scanbot.synthetic import box_room


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    yaml_path = save_map(box_room(4.0, 3.0, resolution_m=0.05), root / "map" / "box.yaml")
    run = root / "run"
    code = main(["plan-and-scan", str(yaml_path), "-o", str(run), "--preset", "perfect", "-q"])
    assert code == 0
    return yaml_path, run


def _stages(capsys) -> dict[str, str]:
    out = capsys.readouterr().out
    rows = {}
    for line in out.splitlines():
        parts = line.split(None, 1)
        if len(parts) == 2 and parts[0] in ("plan", "scene", "capture", "recon", "report") and \
                parts[1].split(":")[0].split(" in ")[0] in ("made", "reused", "not needed"):
            rows[parts[0]] = parts[1]
    return rows


def test_every_stage_has_a_manifest_of_its_inputs_config_and_outputs(first_run):
    _, run = first_run
    m = runfolder.read_manifest(run / formats.RUN_CAPTURES)
    assert m["stage"] == "capture" and m["config"]["width"] == 512 and m["scanbot_version"]
    assert set(m["inputs"]) >= {"plan/plan.json", "scene/scene.ply"}
    assert formats.CAPTURE_JSON in m["outputs"] and any(k.startswith("rgb/") for k in m["outputs"])
    for stage in ("plan", "scene", "recon", "report"):
        assert runfolder.read_manifest(run / stage)["outputs"]
    assert not (run / runfolder.LOCK_NAME).exists()  # released


def test_changed_settings_remake_that_stage_and_the_ones_after_and_say_why(first_run, tmp_path, capsys):
    import shutil
    yaml_path, run0 = first_run
    run = tmp_path / "run"
    shutil.copytree(run0, run)
    capsys.readouterr()
    assert main(["plan-and-scan", str(yaml_path), "-o", str(run), "--preset", "perfect"]) == 0
    assert set(_stages(capsys).values()) == {"reused"}
    plan_mtime = (run / "plan" / "plan.json").stat().st_mtime_ns
    # another capture preset: capture, recon and report are made again, plan and scene are kept
    assert main(["plan-and-scan", str(yaml_path), "-o", str(run), "--preset", "perfect", "--width", "256"]) in (0, 4)
    st = _stages(capsys)
    assert st["plan"] == "reused" and st["scene"] == "reused"
    assert st["capture"].startswith("made") and "width 512 -> 256" in st["capture"]
    assert st["recon"].startswith("made") and st["report"].startswith("made")
    assert (run / "plan" / "plan.json").stat().st_mtime_ns == plan_mtime
    assert runfolder.read_manifest(run / "captures")["config"]["width"] == 256
    # a changed input is noticed by its content, not its name or time
    plan_dir = tmp_path / "plan_copy"
    shutil.copytree(run / "plan", plan_dir)
    img = tmp_path / "box.pgm"
    shutil.copy(yaml_path.with_suffix(".pgm"), img)
    m = runfolder.read_manifest(plan_dir)
    m["inputs"]["map image"]["path"] = str(img.resolve())
    formats.write_json(plan_dir / formats.MANIFEST_JSON, m)
    inputs = {"map": yaml_path, "map image": img}
    assert runfolder.why_stale(plan_dir, runfolder.wanted("plan", m["config"], inputs)) is None
    data = bytearray(img.read_bytes())
    data[-1] ^= 0xFF
    img.write_bytes(bytes(data))
    assert runfolder.why_stale(plan_dir, runfolder.wanted("plan", m["config"], inputs)).startswith(
        "input map image changed")
    assert "config changed: scan_range_m 2.0 -> 3.0" in runfolder.why_stale(
        plan_dir, runfolder.wanted("plan", {**m["config"], "scan_range_m": 3.0}, inputs))
    # an output edited by hand is noticed
    (run / "report" / "report.html").write_text("edited")
    assert main(["plan-and-scan", str(yaml_path), "-o", str(run), "--preset", "perfect", "--width", "256"]) in (0, 4)
    st = _stages(capsys)
    assert "report.html was changed" in st["report"] and st["recon"] == "reused"


def test_config_replays_the_run_to_the_same_plan_and_poses(first_run, tmp_path):
    _, run0 = first_run
    run = tmp_path / "replay"
    assert main(["plan-and-scan", "--config", str(run0 / "config.json"), "-o", str(run), "-q"]) == 0
    a, b = formats.read_plan(run0 / "plan"), formats.read_plan(run / "plan")
    assert a["viewpoints"] == b["viewpoints"] and a["legs"] == b["legs"] and a["params"] == b["params"]
    pa, pb = formats.read_poses(run0 / "recon" / "poses.json"), formats.read_poses(run / "recon" / "poses.json")
    for sa, sb in zip(pa["scans"], pb["scans"], strict=True):
        assert np.abs(np.asarray(sa["world_from_cam"]) - np.asarray(sb["world_from_cam"])).max() < 1e-4
    c0, c1 = (json.loads((r / "config.json").read_text()) for r in (run0, run))
    assert c0 == c1


def test_a_second_writer_is_refused_and_a_dead_ones_lock_is_taken_over(first_run, tmp_path, capsys):
    yaml_path, run0 = first_run
    with runfolder.locked(run0):
        code = main(["plan-and-scan", str(yaml_path), "-o", str(run0), "--preset", "perfect", "-q"])
        err = capsys.readouterr().err
        assert code == 2 and "is in use by another scanbot" in err and f"pid {os.getpid()}" in err
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (run0 / runfolder.LOCK_NAME).write_text(json.dumps({"host": runfolder._host(), "pid": dead.pid,
                                                        "started": "earlier"}))
    assert main(["plan-and-scan", str(yaml_path), "-o", str(run0), "--preset", "perfect", "-q"]) == 0
    assert not (run0 / runfolder.LOCK_NAME).exists()
    # another host's lock whose heartbeat stopped long ago: its holder is gone
    lock = run0 / runfolder.LOCK_NAME
    lock.write_text(json.dumps({"host": "another-host", "pid": 1, "started": "earlier"}))
    os.utime(lock, (0, 0))
    with runfolder.locked(run0):
        assert json.loads(lock.read_text())["host"] == runfolder._host()


def test_the_sweep_leaves_a_live_writers_temporary_files(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        host = formats._temp_tag().split("~")[0]
        (tmp_path / f".a.{host}~{dead.pid}~deadbeef.tmp.png").write_bytes(b"half")
        (tmp_path / f".b.{host}~{live.pid}~deadbeef.tmp.png").write_bytes(b"being written")
        (tmp_path / ".c.otherhost~12~deadbeef.tmp.png").write_bytes(b"another host, just now")
        old = tmp_path / ".d.otherhost~13~deadbeef.tmp.png"
        old.write_bytes(b"another host, long ago")
        os.utime(old, (0, 0))
        assert formats.sweep_temps(tmp_path) == 2
        assert sorted(p.name.split(".")[1] for p in tmp_path.iterdir()) == ["b", "c"]
    finally:
        live.kill()


def test_a_folder_that_is_not_a_run_is_not_touched(tmp_path, capsys):
    yaml_path = save_map(box_room(3.0, 3.0, resolution_m=0.05), tmp_path / "box.yaml")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("mine")
    assert main(["plan-and-scan", str(yaml_path), "-o", str(mine), "--preset", "tiny", "-q"]) == 2
    assert "is not a scanbot run folder" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


def test_every_config_field_is_an_option_of_plan_and_scan_and_of_its_stage():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices
    dests = {a.dest for a in sub["plan-and-scan"]._actions}
    for prefix, cls in (("plan.", PlanConfig), ("capture.", CaptureConfig), ("recon.", ReconConfig)):
        assert {prefix + f.name for f in fields(cls)} <= dests
    for cmd, cls in (("plan", PlanConfig), ("capture", CaptureConfig), ("recon", ReconConfig)):
        assert {f.name for f in fields(cls)} <= {a.dest for a in sub[cmd]._actions}
    ns = parser.parse_args(["plan-and-scan", "m.yaml", "-o", "r", "--max-hop", "1.5", "--recon-max-hop", "1.8",
                            "--tripod-heights", "0.7,1.55", "--no-visual", "--voxel", "0.02"])
    assert getattr(ns, "plan.max_hop_m") == 1.5 and getattr(ns, "recon.max_hop_m") == 1.8
    assert getattr(ns, "capture.tripod_heights_m") == (0.7, 1.55) and getattr(ns, "recon.visual_check") is False
    from scanbot.cli import _run_settings
    _, cfg, _ = _run_settings(ns)
    assert cfg.recon.tsdf_trunc_m >= 0.06 - 1e-12  # a voxel without a truncation keeps 3 voxels of it (updated)
    helptext = sub["plan-and-scan"].format_help()
    assert "Every scan needs an earlier scan within this distance" in helptext  # the field's docstring


def test_a_site_takes_every_setting_by_field_name(tmp_path):
    from scanbot.batch import read_sites
    save_map(box_room(3.0, 3.0, resolution_m=0.05), tmp_path / "box.yaml")
    (tmp_path / "sites.yaml").write_text(
        "preset: tiny\nsites:\n  - {name: a, map: box.yaml, plan: {scan_range_m: 3, clean: false},"
        " capture: {tripod_heights_m: [0.7, 1.5], width: 320}, recon: {visual_check: false}}\n")
    site, = read_sites(tmp_path / "sites.yaml")
    cfg = site.config()
    assert cfg.plan.scan_range_m == 3.0 and cfg.plan.clean is False and cfg.capture.height == 160
    assert cfg.capture.tripod_heights_m == (0.7, 1.5) and cfg.recon.visual_check is False
    (tmp_path / "bad.yaml").write_text("sites:\n  - {name: a, map: box.yaml, plan: {scan_rnage_m: 3}}\n")
    with pytest.raises(ScanbotError, match="unknown setting.*scan_rnage_m"):
        read_sites(tmp_path / "bad.yaml")
    (tmp_path / "bad2.yaml").write_text("sites:\n  - {name: a, map: box.yaml, recon: {min_overlap: 3}}\n")
    with pytest.raises(ScanbotError, match="site 1 \\(a\\).*min_overlap"):
        read_sites(tmp_path / "bad2.yaml")


def test_exit_codes_mean_one_thing():
    clean = {"plan": {"coverage": 0.995, "coverage_target": 0.99},
             "registration": {"verdict": {"clean": True, "all_connected": True, "hop_rule_holds": True}}}
    assert exit_code_of(clean) == Exit.OK
    low = {**clean, "plan": {"coverage": 0.95, "coverage_target": 0.99}}
    assert exit_code_of(low) == Exit.COVERAGE
    broken = {**low, "registration": {"verdict": {"clean": False, "all_connected": True, "hop_rule_holds": False}}}
    assert exit_code_of(broken) == Exit.REGISTRATION
    vague = {**clean, "registration": {"verdict": {"clean": False, "all_connected": True, "hop_rule_holds": True,
                                                   "all_registered": False}}}
    assert exit_code_of(vague) == Exit.REGISTRATION             # a scan known only to +-X cm is not registered
    assert worst([Exit.OK, Exit.COVERAGE, Exit.REGISTRATION]) == Exit.REGISTRATION
    assert worst([Exit.COVERAGE, Exit.FAILED]) == Exit.FAILED and worst([]) == Exit.OK


def test_the_bench_finds_the_paper_maps_only_where_it_is_told(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("SCANBOT_EXPLORE_BENCH", raising=False)
    assert main(["bench", "-o", str(tmp_path / "b"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "--explore-bench" in err and "SCANBOT_EXPLORE_BENCH" in err and len(err.strip().splitlines()) == 1


def test_a_site_replays_a_runs_config(first_run, tmp_path):
    from scanbot.batch import read_sites
    from scanbot.pipeline import read_run_config
    _, run0 = first_run
    (tmp_path / "sites.yaml").write_text(f"sites:\n  - {{name: again, config: {run0 / 'config.json'}}}\n")
    site, = read_sites(tmp_path / "sites.yaml")
    inputs, cfg, preset = read_run_config(run0 / "config.json")
    assert site.config() == cfg and site.map == inputs.map and site.preset == preset
