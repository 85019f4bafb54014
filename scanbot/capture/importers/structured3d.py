"""Structured3D panoramas: ``<scene>/2D_rendering/<room>/panorama/{camera_xyz.txt, full/rgb_rawlight.png,
full/depth.png}``.

* Depth: uint16 millimetres, 0 = missing, range from the camera centre.
* Pose: the camera position only (``camera_xyz.txt``, millimetres, z up); the panorama is axis-aligned.
  Its documentation and its code disagree on which way the centre column faces, so scanbot takes the
  centre column along +x (its own convention) and offers ``yaw_offset_deg`` to turn all scans; check
  one pair on your data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scanbot.capture.importers import RawScan, read_image, read_raw_depth
from scanbot.errors import ScanbotError
from scanbot.geometry import level_pose


def scan_folder(src: Path, yaw_offset_deg: float = 0.0) -> list[RawScan]:
    src = Path(src)
    panos = sorted(src.glob("**/panorama"))
    if not panos:
        raise ScanbotError(f"{src} holds no Structured3D panorama/ folders")
    scans = []
    for pano in panos:
        room = pano.parent.name
        scene = pano.parent.parent.parent.name if pano.parent.parent.name == "2D_rendering" else ""
        scan_id = f"{scene}_{room}" if scene else room
        rgb_p, depth_p = pano / "full" / "rgb_rawlight.png", pano / "full" / "depth.png"
        pose = None
        xyz_p = pano / "camera_xyz.txt"
        try:
            xyz = np.asarray([float(v) for v in xyz_p.read_text().split()[:3]]) / 1000.0
            if len(xyz) == 3 and np.isfinite(xyz).all() and np.abs(xyz).max() < 1e6:  # else: no pose, said at import
                pose = level_pose(*xyz, np.radians(yaw_offset_deg))
        except (OSError, ValueError):
            pose = None

        def load(rgb_p=rgb_p, depth_p=depth_p):
            rgb = read_image(rgb_p)
            raw = read_raw_depth(depth_p)
            return rgb, np.where(raw == 0, 0.0, raw.astype(np.float32) / 1000.0).astype(np.float32)

        scans.append(RawScan(scan_id, rgb_p, depth_p, load, pose))
    return scans
