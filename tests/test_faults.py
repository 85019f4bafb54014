"""Faults: ``plan-and-scan`` killed with SIGKILL at many moments and run again resumes to the outputs of a
run that was never killed, with no temporary file left; a full disk ends a stage with one line and
keeps the stages before it.

The kill moments are spread over a clean run's duration, so they fall inside every stage (planning,
rendering, cloud preparation, registration, fusion tiles, the report) and between writes. The suite
kills at ``SCANBOT_KILL_POINTS`` moments (default 4); ``SCANBOT_KILL_POINTS=30 pytest tests/test_faults.py``
is the long run (docs/formats.md, "Run folder")."""

import errno
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from scanbot import formats
from scanbot.cli import main
from scanbot.gridmap import save_map
from scanbot.synthetic import box_room

KILL_POINTS = int(os.environ.get("SCANBOT_KILL_POINTS", "4"))
STAGES = (formats.RUN_PLAN, formats.RUN_SCENE, formats.RUN_CAPTURES, formats.RUN_RECON, formats.RUN_REPORT)


def _command(map_yaml, run):
    return [sys.executable, "-m", "scanbot.cli", "plan-and-scan", str(map_yaml), "-o", str(run), "--preset", "tiny",
            "--workers", "2", "-q"]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    map_yaml = save_map(box_room(4.0, 3.0, resolution_m=0.05), root / "box.yaml")
    t0 = time.monotonic()
    r = subprocess.run(_command(map_yaml, root / "clean"), capture_output=True, text=True, env=_env())
    assert r.returncode in (0, 4), r.stderr
    return root, map_yaml, time.monotonic() - t0


def _same_outputs(a, b):
    """Plans equal; poses within 0.1 mm; the meshes the same surface (Open3D's threaded reductions move
    ICP in the 6th-7th decimal from run to run: tests/test_batch.py)."""
    pa, pb = formats.read_plan(a / "plan"), formats.read_plan(b / "plan")
    assert pa["viewpoints"] == pb["viewpoints"] and pa["legs"] == pb["legs"]
    qa, qb = formats.read_poses(a / "recon"), formats.read_poses(b / "recon")
    for sa, sb in zip(qa["scans"], qb["scans"], strict=True):
        assert sa["id"] == sb["id"] and sa["connected"] == sb["connected"]
        assert np.abs(np.asarray(sa["world_from_cam"]) - np.asarray(sb["world_from_cam"])).max() < 1e-4
    import open3d as o3d
    ma, mb = (np.asarray(o3d.io.read_triangle_mesh(str(p / "recon" / "mesh.ply")).vertices) for p in (a, b))
    assert len(ma) > 1000 and abs(len(ma) - len(mb)) <= 0.002 * len(ma)
    d = cKDTree(ma).query(mb)[0]
    assert np.quantile(d, 0.99) < 1e-4 and d.max() < 0.08
    ra, rb = (json.loads((p / "report" / "report.json").read_text()) for p in (a, b))
    assert ra["registration"]["verdict"]["n_connected"] == rb["registration"]["verdict"]["n_connected"]


def test_a_run_killed_at_any_moment_resumes_to_the_same_outputs(clean, tmp_path):
    root, map_yaml, seconds = clean
    moments = [seconds * (k + 0.5) / KILL_POINTS for k in range(KILL_POINTS)]
    hit = []
    for k, at in enumerate(moments):
        run = tmp_path / f"killed_{k}"
        p = subprocess.Popen(_command(map_yaml, run), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=_env(), start_new_session=True)
        time.sleep(at)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)  # the command and its worker processes, as the OOM killer would
        p.wait()
        done = [s for s in STAGES if (run / s / formats.MANIFEST_JSON).is_file()]
        hit.append(f"{at:.1f} s: after {done[-1] if done else 'nothing'}")
        kept = {s: (run / s / formats.MANIFEST_JSON).read_bytes() for s in done}
        r = subprocess.run(_command(map_yaml, run), capture_output=True, text=True, env=_env())
        assert r.returncode in (0, 4), r.stderr
        for s, manifest in kept.items():  # nothing already made is lost: each finished stage is reused as it was
            assert (run / s / formats.MANIFEST_JSON).read_bytes() == manifest, s
        assert not [q for q in run.rglob("*") if ".tmp" in q.name], "a temporary file was left"
        _same_outputs(root / "clean", run)
    print("kill points:", "; ".join(hit))


def test_a_full_disk_ends_the_stage_with_one_line_and_keeps_the_earlier_ones(clean, tmp_path, monkeypatch, capsys):
    import shutil

    from scanbot.recon import reconstruct

    root, map_yaml, _ = clean
    run = tmp_path / "run"
    shutil.copytree(root / "clean", run)
    shutil.rmtree(run / "recon")  # the recon stage has to be made again, onto a disk that is full
    kept = {s: (run / s / formats.MANIFEST_JSON).read_bytes() for s in (formats.RUN_PLAN, formats.RUN_CAPTURES)}

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(run / "recon" / "mesh.ply"))

    monkeypatch.setattr(reconstruct, "fuse_scans", full)
    code = main(["plan-and-scan", str(map_yaml), "-o", str(run), "--preset", "tiny", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "stage recon failed: No space left on device" in err[0]
    for s, manifest in kept.items():
        assert (run / s / formats.MANIFEST_JSON).read_bytes() == manifest
    assert not (run / "recon" / formats.MANIFEST_JSON).exists()
