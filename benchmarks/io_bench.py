"""Benchmark of real-capture I/O: importing a Matterport3D house, exporting a run to E57 and nerfstudio.

    .venv/bin/python benchmarks/io_bench.py [--run RUN] [--panos 48] [--keep DIR]

matterport  a generated Matterport3D scan folder of --panos panoramas in the dataset's sizes (six 1024 x 1024
            JPEG faces of procedural texture, the 6 x 512 x 512 uint16 depth strip, a connectivity file)
            imported as a user does: `scanbot capture import matterport SCAN -o CAP` at the default
            2048 x 1024 (a fresh process: JPEG decoding, resampling, PNG writes). Target: < 1 s per panorama.
            The faces' content is synthetic; the work per panorama does not depend on it.
e57         `scanbot export e57 RUN -o RUN.e57` of a finished run (default: scanbot-demo, the demo's run
            folder; run `scanbot demo` first). Target for the demo run: < 30 s.
nerfstudio  `scanbot export nerfstudio RUN -o DIR` of the same run; colmap: `scanbot export colmap` (text and
            --binary).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

SCANBOT = [sys.executable, "-m", "scanbot.cli"]


def _run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stderr[-2000:]}")
    return time.perf_counter() - t0


def write_house(root: Path, n: int, seed: int = 0) -> Path:
    from scanbot.scene.scene import procedural_texture

    sky = root / "house" / "matterport_skybox_images"
    sky.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    faces = [procedural_texture(1024, 1024, 300.0, rng, "wall", False) for _ in range(6)]
    entries = []
    for k in range(n):
        pano = f"{k:032x}"
        for f in range(6):
            Image.fromarray(np.roll(faces[f], 37 * k, axis=1)).save(sky / f"{pano}_skybox{f}_sami.jpg", quality=90)
        depth = (2.0 + rng.random((512, 6 * 512)) * 3.0) / 0.00025
        Image.fromarray(depth.astype(np.uint16)).save(sky / f"{pano}_skybox_depth_small.png")
        yaw = 2 * math.pi * k / n
        pose = np.eye(4)
        pose[:3, :3] = np.stack([[math.sin(yaw), -math.cos(yaw), 0], [0, 0, -1.0], [math.cos(yaw), math.sin(yaw), 0]],
                                axis=1)
        pose[:3, 3] = [k % 8 * 1.5, k // 8 * 1.5, 1.5]
        entries.append({"image_id": pano, "pose": pose.ravel().tolist(), "included": True, "height": 1.5})
    (root / "connectivity").mkdir()
    (root / "connectivity" / "house_connectivity.json").write_text(json.dumps(entries))
    return root / "house"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default="scanbot-demo", help="a finished run folder to export (default scanbot-demo)")
    ap.add_argument("--panos", type=int, default=48, help="panoramas of the generated house (default 48)")
    ap.add_argument("--keep", metavar="DIR", help="keep the generated house and outputs in DIR")
    args = ap.parse_args()
    tmp = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="io_bench_"))
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        house = write_house(tmp / "mp", args.panos)
        s = _run(SCANBOT + ["capture", "import", "matterport", str(house), "-o", str(tmp / "cap")])
        rows.append(["matterport import", f"{args.panos} panoramas, 2048 x 1024", f"{s:.1f}",
                     f"{s / args.panos:.2f} s per panorama", "< 1 s per panorama", "met" if s / args.panos < 1 else "MISSED"])
        run = Path(args.run)
        if (run / "recon" / "poses.json").is_file():
            n = sum(1 for sc in json.loads((run / "recon" / "poses.json").read_text())["scans"] if sc["connected"])
            s = _run(SCANBOT + ["export", "e57", str(run), "-o", str(tmp / "run.e57")])
            size = (tmp / "run.e57").stat().st_size / 1e6
            rows.append(["e57 export", f"{run} ({n} scans), {size:.0f} MB", f"{s:.1f}", "", "< 30 s",
                         "met" if s < 30 else "MISSED"])
            s = _run(SCANBOT + ["export", "nerfstudio", str(run), "-o", str(tmp / "ns")])
            rows.append(["nerfstudio export", f"{run} ({n} scans)", f"{s:.1f}", "", "", ""])
            s = _run(SCANBOT + ["export", "colmap", str(run), "-o", str(tmp / "colmap")])
            n_pts = sum(1 for ln in (tmp / "colmap" / "points3D.txt").read_text().splitlines() if not ln.startswith("#"))
            rows.append(["colmap export (text)", f"{run} ({6 * n} cube faces, {n_pts:,} points3D)", f"{s:.1f}", "", "", ""])
            s = _run(SCANBOT + ["export", "colmap", str(run), "-o", str(tmp / "colmap_bin"), "--binary"])
            rows.append(["colmap export (--binary)", f"{run} ({6 * n} cube faces)", f"{s:.1f}", "", "", ""])
        else:
            print(f"no finished run at {run}: run `scanbot demo` first for the export rows", file=sys.stderr)
    finally:
        if not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print("| step | input | seconds | per item | target | |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
