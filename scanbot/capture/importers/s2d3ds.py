"""Stanford 2D-3D-S ``pano/`` folders: ``rgb/``, ``depth/`` and ``pose/``.

* File names ``camera_<id>_<area>_frame_equirectangular_domain_<kind>.<ext>``; the README spells them
  with double underscores, real files with single ones: both are accepted (runs of "_" count as one).
* Depth: 16-bit PNG, 1/512 m per unit, 65535 = missing, distance from the camera centre (= range).
* Pose JSON: ``camera_rt_matrix`` [R | t], world -> camera in the OpenCV frame (x right, y down,
  z forward), and ``camera_location``. The panorama's centre column looks along the optical axis
  (+z), up is -y. scanbot's camera (x forward, y left, z up) is therefore
  ``world_from_cam = inv([R | t]) @ CV_FROM_CAM``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from scanbot.capture.importers import RawScan, read_image, read_raw_depth, rigid
from scanbot.errors import ScanbotError

DEPTH_UNIT_M = 1.0 / 512.0
DEPTH_MISSING = 65535
CV_FROM_CAM = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0, 0, 0, 1.0]])
_KEY = re.compile(r"_+domain_+(rgb|depth|pose)$")


def _key(path: Path) -> tuple[str, str] | None:
    stem = re.sub(r"_+", "_", path.stem)
    m = _KEY.search(stem)
    return (stem[: m.start()], m.group(1)) if m else None


def pose_from_json(path: Path) -> np.ndarray:
    try:
        doc = json.loads(path.read_text())
        rt = np.asarray(doc["camera_rt_matrix"], dtype=float)
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError, OverflowError, RecursionError) as exc:
        raise ScanbotError(f"{path}: not a 2D-3D-S pose (need camera_rt_matrix): "
                           f"{(str(exc).splitlines() or [type(exc).__name__])[0]}") from None
    if rt.shape not in ((3, 4), (4, 4)):
        raise ScanbotError(f"{path}: camera_rt_matrix must be 3x4, got {rt.shape}")
    cam_from_world = np.eye(4)
    cam_from_world[:3, :] = rt[:3, :]
    world_from_cv = np.linalg.inv(rigid(cam_from_world, path, path.stem))
    if "camera_location" in doc:
        try:
            loc = np.asarray(doc["camera_location"], dtype=float).reshape(3)
        except (TypeError, ValueError, OverflowError):
            raise ScanbotError(f"{path}: camera_location must be three numbers") from None
        if not np.allclose(world_from_cv[:3, 3], loc, atol=1e-3):
            raise ScanbotError(f"{path}: camera_location disagrees with camera_rt_matrix")
    return world_from_cv @ CV_FROM_CAM


def scan_folder(src: Path) -> list[RawScan]:
    src = Path(src)
    found: dict[str, dict[str, Path]] = {}
    for sub in ("rgb", "depth", "pose"):
        for p in sorted((src / sub).glob("*")) if (src / sub).is_dir() else []:
            k = _key(p)
            if k is not None:
                found.setdefault(k[0], {})[k[1]] = p
    if not found:
        raise ScanbotError(f"{src} is not a 2D-3D-S pano folder (no rgb/, depth/, pose/ files named "
                           "..._domain_rgb/depth/pose)")
    scans = []
    for key in sorted(found):
        files = found[key]
        rgb_p = files.get("rgb", src / "rgb" / f"{key}_domain_rgb.png")
        depth_p = files.get("depth", src / "depth" / f"{key}_domain_depth.png")

        def load(rgb_p=rgb_p, depth_p=depth_p):
            rgb = read_image(rgb_p)
            raw = read_raw_depth(depth_p)
            depth = raw.astype(np.float32) * DEPTH_UNIT_M
            depth[raw == DEPTH_MISSING] = 0.0
            return rgb, depth

        pose = None
        if "pose" in files:
            try:
                pose = pose_from_json(files["pose"])
            except ScanbotError as exc:  # this scan's failure, with its reason: the others are imported
                def load(reason=str(exc)):
                    raise ScanbotError(reason)
        scans.append(RawScan(key, rgb_p, depth_p, load, pose))
    return scans
