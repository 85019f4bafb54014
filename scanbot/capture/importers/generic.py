"""A generic folder of equirectangular RGB + depth pairs.

``rgb/<id>.(png|jpg)`` with ``depth/<id>.png``; the depth unit (metres per value) must be given,
as no file says it. Poses, in this order: ``poses.json`` ({id: 4x4 world_from_cam} or
{id: {"x", "y", "z", "yaw_deg"}}), ``poses.csv`` (id,x,y,z,yaw_deg), a plan (its viewpoints, in the
sorted order of the ids, at ``camera_height_m``), or identity when the folder holds one scan.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from scanbot.capture.importers import RawScan, read_image, read_raw_depth
from scanbot.errors import ScanbotError
from scanbot.geometry import level_pose


def _poses(src: Path, ids: list[str], plan_doc: dict | None, camera_height_m: float) -> dict[str, np.ndarray]:
    pj, pc = src / "poses.json", src / "poses.csv"
    if pj.is_file():
        try:
            doc = json.loads(pj.read_text())
        except json.JSONDecodeError as exc:
            raise ScanbotError(f"{pj} is not valid JSON: {exc}") from None
        out = {}
        for k, v in doc.items():
            if isinstance(v, dict):
                out[k] = level_pose(float(v["x"]), float(v["y"]), float(v.get("z", camera_height_m)),
                                    np.radians(float(v.get("yaw_deg", 0.0))))
            else:
                m = np.asarray(v, dtype=float)
                if m.shape != (4, 4):
                    raise ScanbotError(f"{pj}: pose of {k!r} must be 4x4 or x/y/z/yaw_deg")
                out[k] = m
        return out
    if pc.is_file():
        out = {}
        with pc.open() as f:
            for row in csv.DictReader(f):
                try:
                    out[row["id"]] = level_pose(float(row["x"]), float(row["y"]), float(row["z"]),
                                                np.radians(float(row.get("yaw_deg") or 0.0)))
                except (KeyError, ValueError) as exc:
                    raise ScanbotError(f"{pc}: need columns id,x,y,z,yaw_deg ({exc})") from None
        return out
    if plan_doc is not None:
        vps = plan_doc["viewpoints"]
        if len(vps) != len(ids):
            raise ScanbotError(f"the plan has {len(vps)} viewpoints but {src} holds {len(ids)} scans")
        return {i: level_pose(v["x"], v["y"], camera_height_m) for i, v in zip(ids, vps)}
    if len(ids) == 1:
        return {ids[0]: np.eye(4)}
    raise ScanbotError(f"{src}: {len(ids)} scans and no poses.json, poses.csv or --plan to place them")


def scan_folder(src: Path, depth_unit_m: float | None, invalid: int = 0, plan_doc: dict | None = None,
                camera_height_m: float = 1.5) -> list[RawScan]:
    src = Path(src)
    if depth_unit_m is None or not depth_unit_m > 0:
        raise ScanbotError("a generic folder needs its depth unit: pass --depth-unit (metres per value, "
                           "e.g. 0.001 for millimetres)")
    rgbs = {p.stem: p for p in sorted((src / "rgb").glob("*")) if p.suffix.lower() in (".png", ".jpg", ".jpeg")}
    if not rgbs:
        raise ScanbotError(f"{src} has no rgb/ folder of .png or .jpg panoramas")
    ids = sorted(rgbs)
    poses = _poses(src, ids, plan_doc, camera_height_m)
    scans = []
    for i in ids:
        depth_p = src / "depth" / f"{i}.png"

        def load(rgb_p=rgbs[i], depth_p=depth_p):
            rgb = read_image(rgb_p)
            raw = read_raw_depth(depth_p)
            depth = raw.astype(np.float32) * depth_unit_m
            depth[raw == invalid] = 0.0
            return rgb, depth

        scans.append(RawScan(i, rgbs[i], depth_p, load, poses.get(i)))
    return scans
