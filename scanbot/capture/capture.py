"""The capture stage: render an equirectangular RGB-D panorama at every planned scan, in tour order.

``capture(plan_doc, scene, CaptureConfig, out) -> Path`` writes a capture folder (docs/formats.md):
``capture.json`` with the true pose of every scan (for evaluation only) and a drifting prior, and the
images in ``rgb/`` and ``depth/``.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from scanbot import formats
from scanbot.capture.render import CaptureConfig, Renderer, apply_sensor, odometry_priors
from scanbot.capture.scene import Scene
from scanbot.errors import ScanbotError
from scanbot.geometry import level_pose

log = logging.getLogger(__name__)


def scan_poses(plan_doc: dict, camera_height_m: float) -> list[np.ndarray]:
    """world_from_cam of every viewpoint: a level camera at camera height, facing the way the robot
    drove in (the first one facing the next scan)."""
    vps = plan_doc["viewpoints"]
    legs = plan_doc["legs"]
    poses = []
    for k, v in enumerate(vps):
        if k > 0 and len(legs[k - 1]["path"]) >= 2:
            a, b = np.asarray(legs[k - 1]["path"][-2]), np.asarray(legs[k - 1]["path"][-1])
        elif k + 1 < len(vps):
            a, b = np.array([v["x"], v["y"]]), np.array([vps[k + 1]["x"], vps[k + 1]["y"]])
        else:
            a, b = np.zeros(2), np.array([1.0, 0.0])
        yaw = math.atan2(b[1] - a[1], b[0] - a[0]) if np.any(b != a) else 0.0
        poses.append(level_pose(v["x"], v["y"], camera_height_m, yaw))
    return poses


def capture(plan_doc: dict, scene: Scene, config: CaptureConfig, out: Path, source: dict | None = None,
            progress: Callable[[int, int], None] | None = None) -> Path:
    """Render every scan of a plan into ``out``. Returns the path of capture.json."""
    if not plan_doc.get("viewpoints"):
        raise ScanbotError("the plan has no viewpoints to capture")
    out = Path(out)
    (out / formats.RGB_DIR).mkdir(parents=True, exist_ok=True)
    (out / formats.DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(config.seed)
    true = scan_poses(plan_doc, config.camera_height_m)
    priors = odometry_priors(true, config, rng)
    renderer = Renderer(scene)
    doc = formats.capture_header(config.width, config.height)
    doc["source"] = {"kind": "rendered", "config": config.to_dict(), **(source or {})}
    n = len(true)
    for k, (t_pose, p_pose) in enumerate(zip(true, priors)):
        scan_id = f"scan_{k:03d}"
        rgb, rng_m, cos = renderer.render(t_pose, config.width, config.height)
        depth = apply_sensor(rng_m, cos, config, rng)
        entry = formats.scan_entry(scan_id, p_pose, t_pose, kind=plan_doc["viewpoints"][k].get("kind", "cover"))
        Image.fromarray(rgb).save(out / entry["rgb"], compress_level=formats.PNG_COMPRESS)
        formats.write_depth_png(out / entry["depth"], depth)
        doc["scans"].append(entry)
        if progress is not None:
            progress(k + 1, n)
    return formats.write_capture(out, doc)
