"""The executor seam and ``scanbot batch``: local and Dask backends give the same results, a worker
killed mid-run costs nothing, a broken site fails alone, a re-run resumes."""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest
from scipy.spatial import cKDTree

from scanbot import formats
from scanbot.batch import read_sites, run_batch
from scanbot.cli import main
from scanbot.errors import ScanbotError
from scanbot.executor import DaskExecutor, LocalExecutor, make_executor
from scanbot.gridmap import save_map
from scanbot.synthetic import box_room

SITES = ("room", "hall", "small")


def _square(x):
    if x == 3:
        raise ScanbotError("three is not allowed")
    return x * x


@pytest.fixture(scope="module")
def sites_file(tmp_path_factory):
    root = tmp_path_factory.mktemp("sites")
    save_map(box_room(4.0, 3.0, resolution_m=0.05), root / "maps" / "room.yaml")
    save_map(box_room(6.0, 2.5, resolution_m=0.05), root / "maps" / "hall.yaml")
    save_map(box_room(2.5, 2.5, resolution_m=0.05), root / "maps" / "small.yaml")
    text = "preset: tiny\nsites:\n" + "".join(f"  - {{name: {n}, map: maps/{n}.yaml}}\n" for n in SITES)
    (root / "sites.yaml").write_text(text + "  - {name: missing, map: maps/not_there.yaml}\n")
    return root / "sites.yaml"


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def local_batch(sites_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    doc = run_batch(read_sites(sites_file), out, LocalExecutor(1))
    return out, doc


def _same_site(a, b):
    """Plans equal, poses within 0.1 mm (seen: 11 micrometres apart on a loaded machine), meshes the same surface: the same size, 99 % of the
    vertices within 0.1 mm of the other mesh's and 99.9 % within 1 mm, all within two voxels (8 cm). (Open3D's
    threaded reductions make ICP differ in the 6th-7th decimal from run to run, whatever the backend;
    in a corridor that moves a few vertices where surfaces are seen at grazing angles, and a vertex
    whose voxel weight sits at the threshold may come or go: seen 4.04 cm from the nearest vertex of
    the other mesh, a voxel's diagonal reaches 6.9 cm.)"""
    pa, pb = formats.read_plan(a / "plan"), formats.read_plan(b / "plan")
    assert pa["viewpoints"] == pb["viewpoints"] and pa["legs"] == pb["legs"]
    qa, qb = formats.read_poses(a / "recon" / "poses.json"), formats.read_poses(b / "recon" / "poses.json")
    for sa, sb in zip(qa["scans"], qb["scans"], strict=True):
        assert np.abs(np.asarray(sa["world_from_cam"]) - np.asarray(sb["world_from_cam"])).max() < 1e-4
    import open3d as o3d
    ma, mb = (np.asarray(o3d.io.read_triangle_mesh(str(p / "recon" / "mesh.ply")).vertices) for p in (a, b))
    assert len(ma) > 5000 and abs(len(ma) - len(mb)) <= 0.001 * len(ma)
    d = cKDTree(ma).query(mb)[0]
    assert np.quantile(d, 0.99) < 1e-4 and np.quantile(d, 0.999) < 1e-3 and d.max() < 0.08


def _leftovers(folder):
    return [p for p in folder.rglob("*") if ".tmp" in p.name]


def test_executors_keep_order_and_pass_errors(cluster):
    assert list(LocalExecutor(1).map(_square, [1, 2])) == [1, 4]
    with LocalExecutor(2) as ex:
        assert list(ex.map(_square, range(3))) == [0, 1, 4]
    with DaskExecutor(cluster.scheduler_address) as ex:
        assert ex.workers == 2
        assert list(ex.map(_square, [2, 1, 0])) == [4, 1, 0]
        with pytest.raises(ScanbotError, match="three is not allowed"):
            list(ex.map(_square, [1, 3]))


def test_an_unreachable_scheduler_is_a_clear_error_not_a_hang(monkeypatch, sites_file, tmp_path, capsys):
    import scanbot.executor
    monkeypatch.setattr(scanbot.executor, "CONNECT_TIMEOUT_S", 2)
    t0 = time.monotonic()
    with pytest.raises(ScanbotError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        make_executor("tcp://127.0.0.1:9")
    assert time.monotonic() - t0 < 30
    code = main(["batch", str(sites_file), "-o", str(tmp_path / "out"), "--scheduler", "127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "tcp://HOST:PORT" in err
    with pytest.raises(ScanbotError, match="unknown address scheme 'udp'"):
        make_executor("udp://127.0.0.1:9")


def test_sites_file_errors(tmp_path):
    bad = {"dup.yaml": "sites:\n  - {name: a, map: m.yaml}\n  - {name: a, map: n.yaml}\n",
           "key.yaml": "sites:\n  - {name: a, map: m.yaml, colour: red}\n",
           "preset.yaml": "sites:\n  - {name: a, map: m.yaml, preset: huge}\n",
           "name.yaml": "sites:\n  - {name: ../up, map: m.yaml}\n",
           "empty.yaml": "sites: []\n", "two.yaml": "sites:\n  - {name: a, map: m.yaml, scene: s.ply, world: w.world}\n"}
    want = {"dup.yaml": "used twice", "key.yaml": "unknown key", "preset.yaml": "preset 'huge'",
            "name.yaml": "must be letters", "empty.yaml": "non-empty list", "two.yaml": "at most one"}
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ScanbotError, match=want[name]):
            read_sites(tmp_path / name)
    with pytest.raises(ScanbotError, match="does not exist"):
        read_sites(tmp_path / "nope.yaml")
    with pytest.raises(ScanbotError, match="is a folder"):
        read_sites(tmp_path)


def test_local_batch_runs_every_site_and_a_missing_input_fails_alone(local_batch):
    out, doc = local_batch
    status = {r["name"]: r["status"] for r in doc["sites"]}
    assert status == {"room": "ok", "hall": "ok", "small": "ok", "missing": "failed"}
    failed = [r for r in doc["sites"] if r["status"] == "failed"][0]
    assert "not_there.yaml does not exist" in failed["error"]
    for r in doc["sites"][:3]:
        assert r["summary"]["all_connected"] and r["summary"]["coverage"] >= 0.99
    page = (out / formats.INDEX_HTML).read_text()
    assert all(f'href="{n}/report/report.html"' in page for n in SITES) and "failed: " in page
    assert not _leftovers(out)


def test_dask_batch_gives_the_same_plans_poses_and_meshes(local_batch, sites_file, cluster, tmp_path):
    out_local, _ = local_batch
    with DaskExecutor(cluster.scheduler_address) as ex:
        doc = run_batch(read_sites(sites_file), tmp_path / "out", ex)
    assert doc["backend"] == "dask" and doc["n_ok"] == 3 and doc["n_failed"] == 1
    assert len({r["pid"] for r in doc["sites"]}) == 2  # both workers took sites
    for n in SITES:
        _same_site(out_local / n, tmp_path / "out" / n)


def test_a_worker_killed_mid_run_costs_nothing(local_batch, sites_file, cluster, tmp_path):
    out_local, _ = local_batch
    killed = {}

    def killer(client):
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            busy = [w for w, tasks in client.processing().items() if tasks]
            if busy:
                time.sleep(2.0)  # well inside a site's run
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed["pid"] = pid
            time.sleep(0.1)

    with DaskExecutor(cluster.scheduler_address) as ex:
        t = threading.Thread(target=killer, args=(ex.client,), daemon=True)
        t.start()
        doc = run_batch(read_sites(sites_file), tmp_path / "out", ex)
        t.join()
        ex.client.wait_for_workers(2, timeout=60)  # the nanny restarts the worker for the next tests
    assert killed and doc["n_ok"] == 3 and doc["n_failed"] == 1
    assert [r["name"] for r in doc["sites"]] == list(SITES) + ["missing"]  # each site once, in order
    for n in SITES:
        _same_site(out_local / n, tmp_path / "out" / n)
    assert not _leftovers(tmp_path / "out")


def test_a_local_worker_that_dies_fails_its_site_alone(local_batch, sites_file, tmp_path, capsys):
    """The OOM killer's way: SIGKILL to the worker process that runs one site (found by its run
    folder's lock), every time it runs. That site fails with its reason; the batch finishes, exit code 1."""
    import shutil
    out_local, _ = local_batch
    out = tmp_path / "out"
    shutil.copytree(out_local, out)
    shutil.rmtree(out / "hall" / "recon")  # hall has work to do, so its worker lives long enough to be killed
    stop = threading.Event()
    kills = []

    def killer():
        lock = out / "hall" / ".scanbot.lock"
        while not stop.is_set():
            try:
                pid = json.loads(lock.read_text())["pid"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.05)
                continue
            if pid != os.getpid() and pid not in kills:
                os.kill(pid, signal.SIGKILL)
                kills.append(pid)
            time.sleep(0.05)

    t = threading.Thread(target=killer, daemon=True)
    t.start()
    try:
        code = main(["batch", str(sites_file), "-o", str(out), "--workers", "2", "-q"])
    finally:
        stop.set()
        t.join()
    text = capsys.readouterr().out
    doc = json.loads((out / formats.BATCH_JSON).read_text())
    rows = {r["name"]: r for r in doc["sites"]}
    assert len(kills) == 2  # once with the others, once alone
    assert code == 1 and rows["hall"]["status"] == "failed" and "died twice" in rows["hall"]["error"]
    assert "failed  hall: its worker process died twice" in text
    assert all(rows[n]["status"] == "ok" for n in ("room", "small"))
    assert rows["missing"]["status"] == "failed"


def test_a_rerun_resumes_and_keeps_finished_sites(local_batch, sites_file, tmp_path):
    import shutil
    out_local, _ = local_batch
    out = tmp_path / "out"
    shutil.copytree(out_local, out)
    shutil.rmtree(out / "hall" / "recon")       # as if the batch had stopped during hall's recon
    (out / "hall" / "report" / "report.json").unlink()
    kept = (out / "room" / "recon" / "mesh.ply").stat().st_mtime_ns
    plan_kept = (out / "hall" / "plan" / "plan.json").stat().st_mtime_ns
    doc = run_batch(read_sites(sites_file), out)
    rows = {r["name"]: r for r in doc["sites"]}
    assert rows["room"].get("resumed") and not rows["hall"].get("resumed") and rows["hall"]["status"] == "ok"
    assert (out / "room" / "recon" / "mesh.ply").stat().st_mtime_ns == kept
    assert (out / "hall" / "plan" / "plan.json").stat().st_mtime_ns == plan_kept  # only recon was redone
    _same_site(out_local / "hall", out / "hall")


def test_one_site_fans_out_over_dask_like_over_local_processes(local_batch, cluster, tmp_path):
    """plan-and-scan of one site with every step (render, clouds, pairs, tiles) on the cluster."""
    from dataclasses import replace

    from scanbot.pipeline import RUN_PRESETS, plan_and_scan
    out_local, _ = local_batch
    cfg = RUN_PRESETS["tiny"]
    assert cfg.recon.tile_m < 4.0  # so that the 4 m room is fused in several tiles
    doc = json.loads((out_local / "room" / formats.RUN_CONFIG).read_text())
    with DaskExecutor(cluster.scheduler_address) as ex:
        plan_and_scan(doc["map"], tmp_path / "room", replace(cfg), executor=ex)
    assert len(list((tmp_path / "room" / "recon" / "tiles").glob("*.npz"))) > 1
    _same_site(out_local / "room", tmp_path / "room")


def test_cli_batch_says_which_site_failed_and_exits_1(local_batch, sites_file, tmp_path, capsys):
    import shutil
    out_local, _ = local_batch
    shutil.copytree(out_local, tmp_path / "out")
    code = main(["batch", str(sites_file), "-o", str(tmp_path / "out"), "-q"])
    text = capsys.readouterr().out
    assert code == 1 and "3 of 4 sites done, 1 failed" in text and "failed  missing: its map" in text
    doc = json.loads((tmp_path / "out" / formats.BATCH_JSON).read_text())
    assert [r.get("resumed") for r in doc["sites"]] == ["done before"] * 3 + [None]


def test_atomic_writes_leave_the_old_file_or_the_new_one(tmp_path):
    target = tmp_path / "poses.json"
    formats.write_text(target, "old")
    with pytest.raises(RuntimeError):
        with formats.atomic_path(target) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("the writer fails half way")
    assert target.read_text() == "old" and not _leftovers(tmp_path)
    # a writer killed outright leaves its temporary file; the next run sweeps it, and only it
    import subprocess
    import sys
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "rgb").mkdir()
    host = formats._temp_tag().split("~")[0]
    (tmp_path / "rgb" / f".scan_003.{host}~{dead.pid}~deadbeef.tmp.png").write_bytes(b"\x89PNG half")
    (tmp_path / "rgb" / "scan_003.png").write_bytes(b"\x89PNG whole")
    assert formats.sweep_temps(tmp_path) == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["poses.json", "rgb", "scan_003.png"]


def test_a_site_whose_folder_cannot_be_written_fails_alone(sites_file, tmp_path):
    """hall's plan folder cannot be made (a file stands where it goes: root ignores permissions, so a
    read-only folder would not stop it): hall fails with one line, the other sites are made."""
    out = tmp_path / "out"
    (out / "hall").mkdir(parents=True)
    (out / "hall" / "plan").write_text("in the way\n")
    doc = run_batch(read_sites(sites_file), out, LocalExecutor(1))
    rows = {r["name"]: r for r in doc["sites"]}
    assert rows["hall"]["status"] == "failed" and "cannot be written: File exists" in rows["hall"]["error"]
    assert "\n" not in rows["hall"]["error"] and "internal error" not in rows["hall"]["error"]
    assert rows["room"]["status"] == "ok" and rows["small"]["status"] == "ok"
