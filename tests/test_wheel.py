"""scanbot installs like a package: the wheel holds the bundled map, and the demo runs from the wheel
alone (not from this checkout). CI (.ci/run) also installs the wheel into a fresh venv with its
dependencies; here the dependencies are this environment's, the scanbot code the wheel's."""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

from scanbot.errors import Exit

ROOT = Path(__file__).resolve().parents[1]


def test_the_wheel_installs_and_runs_the_tiny_demo(tmp_path):
    import shutil
    src = tmp_path / "src"  # a clean copy: a checkout's build/ folder can hold files of older builds
    shutil.copytree(ROOT / "scanbot", src / "scanbot", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(dist), str(src)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    whl, = dist.glob("scanbot-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    assert "scanbot/data/office.yaml" in names and "scanbot/data/office.pgm" in names
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(whl)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    code = ("import sys, scanbot; print(scanbot.__file__, file=sys.stderr); from scanbot.cli import main; "
            "sys.exit(main(['demo', '--preset', 'tiny', '-o', 'demo', '-q']))")
    r = subprocess.run([sys.executable, "-c", code], cwd=work, capture_output=True, text=True,
                       env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(site), "HOME": str(tmp_path)})
    assert str(site) in r.stderr.splitlines()[0], r.stderr[-2000:]  # the wheel's scanbot, not this checkout's
    # a finished run: its exit code says what it met (0, or 3 / 4 when the tiny preset misses a target)
    assert r.returncode in (Exit.OK, Exit.COVERAGE, Exit.REGISTRATION), r.stderr[-2000:]
    rep = json.loads((work / "demo" / "report" / "report.json").read_text())
    # the verdict is true: every scan it calls registered is within 2x its stated 95 % bound of the truth,
    # every scan further off than the tolerance is named, and the exit code is 4 exactly when it is not clean
    v = json.loads((work / "demo" / "recon" / "registration.json").read_text())["verdict"]
    truth = {s["id"]: s["world_from_cam_true"] for s in
             json.loads((work / "demo" / "captures" / "capture.json").read_text())["scans"]}
    poses = {s["id"]: s["world_from_cam"] for s in json.loads((work / "demo" / "recon" / "poses.json").read_text())["scans"]}
    named = {a["scan"] for a in v["not_registered"]}
    for e in v["scans"]:
        err = sum((poses[e["id"]][i][3] - truth[e["id"]][i][3]) ** 2 for i in range(3)) ** 0.5
        if e["registered"]:
            assert err <= max(2 * e["bound_m"], 0.001), (e, err)
        if err > v["tolerance_m"]:
            assert e["id"] in named, (e, err)
    assert (r.returncode == Exit.REGISTRATION) == (not v["clean"]), r.returncode
    assert rep["plan"]["n_viewpoints"] > 10 and (work / "demo" / "report" / "report.html").is_file()
    cfg = json.loads((work / "demo" / "config.json").read_text())
    assert cfg["map"].startswith(str(site)) and cfg["preset"] == "tiny"
