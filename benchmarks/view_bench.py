"""How long ``scanbot view`` takes: from the command's start to the address it prints, and to the page
in a real browser (Debian's Chromium, headless) holding the mesh and every scan in its scene tree.

    .venv/bin/python benchmarks/view_bench.py [RUN ...]

Without RUN it makes the demo's run (``scanbot demo``, default preset) in a temporary folder first.
Prints a table: run, triangles (full / sent), seconds to the address, seconds to the scene in the browser.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXE = str(Path(sys.executable).parent / "scanbot")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def measure(run: Path) -> dict:
    from scanbot.view import BROWSER_TRIANGLES, read_run
    view = read_run(run)
    port = _port()
    t0 = time.perf_counter()
    proc = subprocess.Popen([EXE, "view", str(run), "--port", str(port)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:
            if line.startswith("scanbot view: http"):
                break
        to_address = time.perf_counter() - t0
        to_scene = None
        if CHROMIUM:
            from playwright.sync_api import sync_playwright
            with sync_playwright() as p:
                b = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                      args=["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                                            "--disable-background-networking", "--disable-component-update",
                                            "--disable-sync"])
                page = b.new_page()
                page.goto(f"http://127.0.0.1:{port}/")
                want = ["/mesh"] + [f"/scans/{s['id']}" for s in view.scans]
                page.wait_for_function("want => { const t = window.__viserSceneTree; return t && "
                                       "want.every(n => n in t.getState()); }", arg=want, timeout=120000)
                to_scene = time.perf_counter() - t0
                b.close()
    finally:
        proc.terminate()
        proc.wait()
    n = len(view.mesh_faces) if view.mesh_faces is not None else 0
    return {"run": str(run), "scans": len(view.scans), "triangles": n, "sent": min(n, BROWSER_TRIANGLES),
            "to_address_s": to_address, "to_scene_s": to_scene}


def main() -> int:
    runs = [Path(a) for a in sys.argv[1:]]
    tmp = None
    if not runs:
        tmp = Path(tempfile.mkdtemp(prefix="view_bench_"))
        subprocess.run([EXE, "demo", "-o", str(tmp / "demo"), "-q"], check=False)
        runs = [tmp / "demo"]
    rows = [measure(r) for r in runs]
    print(f"\nview_bench: {os.cpu_count()} cores; browser: {CHROMIUM or 'none (scene time not measured)'}\n")
    print("| run | scans | triangles (full) | sent at most | to the address s | to the scene in the browser s |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        scene = "-" if r["to_scene_s"] is None else f"{r['to_scene_s']:.1f}"
        print(f"| {r['run']} | {r['scans']} | {r['triangles']:,} | {r['sent']:,} | {r['to_address_s']:.1f} | {scene} |")
    if tmp:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
