"""A generic folder of equirectangular RGB + depth pairs.

``rgb/<id>.(png|jpg)`` with ``depth/<id>.png``; the depth unit (metres per value) must be given,
as no file says it. Ids in natural order (``scan_2`` before ``scan_10``). Poses, in this order: ``poses.json`` ({id: 4x4 world_from_cam} or
{id: {"x", "y", "z", "yaw_deg"}}), ``poses.csv`` (id,x,y,z,yaw_deg), a plan (its viewpoints, in the
sorted order of the ids, at ``camera_height_m``), or identity when the folder holds one scan.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from scanbot.capture.importers import RawScan, natural_key, read_image, read_raw_depth, rigid
from scanbot.errors import ScanbotError
from scanbot.geometry import level_pose


def _no_duplicates(path: Path):
    def hook(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise ScanbotError(f"{path}: scan id {key!r} appears twice")
            seen.add(key)
        return dict(pairs)
    return hook


def _number(value, path: Path, scan_id: str, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ScanbotError(f"{path}: scan {scan_id!r}: {name} must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ScanbotError(f"{path}: scan {scan_id!r}: {name} must be finite, got {value!r}")
    return v


def _poses(src: Path, ids: list[str], plan_doc: dict | None, camera_height_m: float) -> dict[str, np.ndarray]:
    pj, pc = src / "poses.json", src / "poses.csv"
    if pj.is_file():
        try:
            doc = json.loads(pj.read_text(), object_pairs_hook=_no_duplicates(pj))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ScanbotError(f"{pj} is not valid JSON: {exc}") from None
        except RecursionError:
            raise ScanbotError(f"{pj} is nested too deeply to be a poses file") from None
        if not isinstance(doc, dict):
            raise ScanbotError(f"{pj}: expected {{scan id: pose}}, got a {type(doc).__name__}")
        out = {}
        for k, v in doc.items():
            if isinstance(v, dict):
                missing = [c for c in ("x", "y") if c not in v]
                if missing:
                    raise ScanbotError(f"{pj}: scan {k!r} has no {' or '.join(missing)}")
                out[k] = level_pose(_number(v["x"], pj, k, "x"), _number(v["y"], pj, k, "y"),
                                    _number(v.get("z", camera_height_m), pj, k, "z"),
                                    np.radians(_number(v.get("yaw_deg", 0.0), pj, k, "yaw_deg")))
            else:
                out[k] = rigid(v, pj, k)
        return out
    if pc.is_file():
        out = {}
        with pc.open() as f:
            reader = csv.DictReader(f)
            need = {"id", "x", "y", "z"}
            if not need <= set(reader.fieldnames or []):
                raise ScanbotError(f"{pc}: need columns id,x,y,z[,yaw_deg], got {','.join(reader.fieldnames or [])}")
            for line, row in enumerate(reader, start=2):
                scan_id = row["id"]
                if scan_id in out:
                    raise ScanbotError(f"{pc}, line {line}: scan id {scan_id!r} appears twice")
                out[scan_id] = level_pose(*(_number(row[c], pc, scan_id, c) for c in ("x", "y", "z")),
                                          np.radians(_number(row.get("yaw_deg") or 0.0, pc, scan_id, "yaw_deg")))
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
    ids = sorted(rgbs, key=natural_key)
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
