"""Benchmark of `scanbot capture` rendering: one 2048x1024 RGB-D panorama per call.

    .venv/bin/python benchmarks/render_bench.py [--maps DIR] [--worlds DIR] [--picture OUT_PREFIX]

For each Explore-Bench world, the scene is built twice (the map extruded, and the Gazebo world's
boxes); the table gives the scene size, the raycasting time per panorama (mean of 3 after a warm-up)
and the time with the sensor model and the two PNG writes. Target: render < 1 s on this machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from scanbot import formats
from scanbot.capture.render import Renderer, apply_sensor
from scanbot.capture.config import CaptureConfig
from scanbot.scene.scene import scene_from_map
from scanbot.scene.sdf import scene_from_world
from scanbot.geometry import level_pose
from scanbot.gridmap import load_map
from scanbot.plan.region import find_region

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "explore_bench"


def depth_picture(depth: np.ndarray) -> np.ndarray:
    """Range to a false-colour image (near yellow, far blue, no return black)."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib import colormaps
    valid = depth > 0
    norm = np.clip(depth / max(np.percentile(depth[valid], 99), 1e-6), 0, 1) if valid.any() else depth
    img = (colormaps["viridis_r"](norm)[..., :3] * 255).astype(np.uint8)
    img[~valid] = 0
    return img


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maps", type=Path, default=SHARED / "maps" / "paper")
    ap.add_argument("--worlds", type=Path, default=SHARED / "worlds")
    ap.add_argument("--picture", type=Path, help="save one RGB and one depth panorama as PREFIX_rgb.png / _depth.png")
    args = ap.parse_args()
    cfg = CaptureConfig()
    rng = np.random.default_rng(0)
    print(f"# render benchmark, {cfg.width}x{cfg.height}, {os.cpu_count()} cores, Python {platform.python_version()}")
    print()
    print("| world | scene | triangles | build s | render s | + sensor + PNGs s |")
    print("|---|---|---|---|---|---|")
    times = []
    for yaml_path in sorted(args.maps.glob("*.yaml")):
        name = yaml_path.stem
        grid = load_map(yaml_path)
        region = find_region(grid, 0.3, None)
        iy, ix = np.unravel_index(np.argmax(np.where(region.drivable, region.clearance_m, -1)), grid.shape)
        x, y = (float(v) for v in grid.cell_to_world(ix, iy))
        pose = level_pose(x, y, cfg.camera_height_m, 0.4)
        builders = [("map extruded", lambda: scene_from_map(grid))]
        world = args.worlds / f"{name}.world"
        if world.is_file():
            builders.append(("Gazebo world", lambda world=world: scene_from_world(world)))
        for label, build in builders:
            t0 = time.perf_counter()
            scene = build()
            renderer = Renderer(scene)
            t_build = time.perf_counter() - t0
            renderer.render(pose, cfg.width, cfg.height)  # warm-up
            t0 = time.perf_counter()
            for _ in range(3):
                rgb, rng_m, cos = renderer.render(pose, cfg.width, cfg.height)
            t_render = (time.perf_counter() - t0) / 3
            t0 = time.perf_counter()
            depth = apply_sensor(rng_m, cos, cfg, rng)
            with tempfile.TemporaryDirectory() as tmp:
                Image.fromarray(rgb).save(Path(tmp) / "rgb.png", compress_level=formats.PNG_COMPRESS)
                formats.write_depth_png(Path(tmp) / "depth.png", depth)
            t_full = t_render + time.perf_counter() - t0
            times.append(t_render)
            print(f"| {name} | {label} | {len(scene.faces):,} | {t_build:.2f} | {t_render:.3f} | {t_full:.3f} |")
            if args.picture and name == "room" and label == "Gazebo world":
                args.picture.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(rgb).save(f"{args.picture}_rgb.png")
                Image.fromarray(depth_picture(depth)).save(f"{args.picture}_depth.png")
    print()
    if times:
        print(f"render per panorama: mean {np.mean(times):.3f} s, worst {max(times):.3f} s "
              f"({'meets' if max(times) < 1.0 else 'misses'} the 1 s target)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
