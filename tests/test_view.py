"""``scanbot view``: what it reads of a run against the run's files, the browser mesh against the full
one, and the page in a real browser (Debian's Chromium driven by Playwright; setup.sh installs it):
the scene tree the page itself holds has the mesh and every scan, the console has no errors, and the
run's report.html shows every image."""

import shutil
import socket

import numpy as np
import pytest

from scanbot import formats
from scanbot.cli import main
from scanbot.view import decimated, read_run, serve

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BROWSER_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync"]


@pytest.fixture
def run(tiny_run):
    return tiny_run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_view_holds_what_the_run_folder_says(run):
    view = read_run(run)
    poses = formats.read_poses(run / "recon")
    reg = formats.read_registration(run / "recon")
    assert [s["id"] for s in view.scans] == [s["id"] for s in poses["scans"]]
    held = {e["id"]: e for e in reg["verdict"]["scans"]}
    for s in view.scans:
        want = "not connected" if s["id"] in reg["verdict"]["not_connected"] else (
            "registered" if held[s["id"]]["registered"] else "connected")
        assert s["status"] == want and s["panorama"] is not None and s["panorama"].is_file()
    kept = sum(p["accepted"] and not p.get("pruned") for p in reg["pairs"])
    assert len(view.pairs_kept) == kept and len(view.pairs_kept) + len(view.pairs_rejected) == len(reg["pairs"])
    plan = formats.read_plan(run / "plan")
    assert len(view.tour) == sum(len(leg["path"]) - 1 for leg in plan["legs"])
    assert view.mesh_faces is not None and len(view.mesh_faces) > 1000


def test_the_browser_mesh_is_the_same_surface_with_fewer_triangles():
    """A 4 m x 3 m wall of 1 cm triangles (240,000) decimated to 20,000: at most that many, the same area
    within 2 %, every vertex on the wall, colours averaged (a left-right ramp stays a ramp)."""
    x, z = np.meshgrid(np.linspace(0, 4, 401), np.linspace(0, 3, 301))
    v = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    idx = np.arange(x.size).reshape(x.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    col = np.repeat((v[:, :1] / 4 * 255).astype(np.uint8), 3, axis=1)
    v2, f2, c2 = decimated(v, f, col, 20000)
    area = lambda vv, ff: 0.5 * np.linalg.norm(np.cross(vv[ff[:, 1]] - vv[ff[:, 0]], vv[ff[:, 2]] - vv[ff[:, 0]]),  # noqa: E731
                                               axis=1).sum()
    assert len(f2) <= 20000 and area(v2, f2) == pytest.approx(12.0, rel=0.02)
    assert np.abs(v2[:, 1]).max() < 1e-9
    assert np.abs(c2[:, 0].astype(float) - v2[:, 0] / 4 * 255).max() < 8


def test_a_taken_port_is_one_line_and_exit_2(run, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", str(run), "--port", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port} is taken" in err[0]
    assert main(["view", str(run / "nothing")]) == 2
    assert main(["view", str(run), "--round", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "has no round 1 (run scanbot replan first)" in err[-1]


@pytest.mark.skipif(CHROMIUM is None, reason="no Chromium here: ./setup.sh installs Debian's (the browser test)")
def test_the_view_and_the_report_in_a_real_browser(run):
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is a test dependency: ./setup.sh")
    view = read_run(run)
    port = _free_port()
    server = serve(view, "127.0.0.1", port)
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=BROWSER_ARGS)
            page = browser.new_page()
            errors = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(f"http://127.0.0.1:{port}/")
            want = ["/mesh", "/pairs/kept", "/tour"] + [f"/scans/{s['id']}" for s in view.scans]
            # the page's own scene tree (viser's client state), once every node has arrived
            page.wait_for_function("want => { const t = window.__viserSceneTree; if (!t) return false; "
                                   "const s = t.getState(); return want.every(n => n in s); }", arg=want, timeout=30000)
            nodes = page.evaluate("Object.keys(window.__viserSceneTree.getState())")
            assert set(want) <= set(nodes)
            assert not errors, errors
            # the report page: every image decodes, nothing fails to load
            report = run / formats.RUN_REPORT / formats.REPORT_HTML
            page.goto(report.resolve().as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate("Array.from(document.images).map(i => [i.alt, i.complete && i.naturalWidth > 0])")
            assert len(images) >= 8 and all(ok for _, ok in images), images
            assert page.locator("#headline").count() == 1 and not errors, errors
            browser.close()
    finally:
        server.stop()
