"""Every file name of a run folder, and the read/write of each file (docs/formats.md defines them)."""

from __future__ import annotations

import json
import math
import os
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import yaml

from scanbot.errors import ScanbotError

PLAN_FORMAT = "scanbot.plan/1"

# file names inside a plan output folder
PLAN_JSON = "plan.json"
PLAN_PNG = "plan.png"
WAYPOINTS_YAML = "waypoints.yaml"
PLAN_CONFIG = "config.json"


def _temp_tag() -> str:
    """``host~pid~random`` of a temporary file: whose it is (the sweep leaves a live writer's alone)."""
    import re
    import socket
    host = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"
    return f"{host}~{os.getpid()}~{uuid.uuid4().hex[:8]}"


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, for writers that go by it) that replaces ``path``
    in one step when the block ends without an error. A reader, or a task retried after its worker
    died, never sees half a file. The name says which process writes it (``_temp_tag``)."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{_temp_tag()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


TEMP_GLOB = ".*.tmp*"


def is_temp(path: Path) -> bool:
    return path.name.startswith(".") and ".tmp" in path.name


def _temp_owner(path: Path) -> tuple[str, int] | None:
    """(host, pid) from a temporary file's name; None for a name without them."""
    import re
    m = re.search(r"\.([A-Za-z0-9-]+)~(\d+)~[0-9a-f]{8}\.tmp", path.name)
    if m:
        return m.group(1), int(m.group(2))
    m = re.search(r"\.(\d+)-[0-9a-f]{8}\.tmp", path.name)  # an older scanbot's: pid only, this host
    return (None, int(m.group(1))) if m else None


def sweep_temps(folder: str | Path) -> int:
    """Remove the temporary files that a killed writer left behind (``atomic_path`` names), anywhere
    under ``folder``, but none that a live writer owns: on this host, one whose process still runs;
    from another host, one touched within ``runfolder.STALE_S``. Returns how many were removed."""
    import re
    import socket

    from scanbot.runfolder import owner_alive
    here = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"
    n = 0
    for p in Path(folder).rglob(TEMP_GLOB):
        if not p.is_file():
            continue
        owner = _temp_owner(p)
        try:
            touched = p.stat().st_mtime
        except OSError:
            continue
        if owner is not None:
            host, pid = owner
            if host in (None, here):
                host = socket.gethostname()
            if owner_alive(host, pid, touched) and pid != os.getpid():
                continue
        p.unlink(missing_ok=True)
        n += 1
    return n


def write_text(path: str | Path, text: str) -> Path:
    """Write a text file atomically (``atomic_path``)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_json(path: str | Path, doc) -> Path:
    return write_text(path, json.dumps(doc, indent=1))


def _round(xy: np.ndarray, nd: int = 4) -> list:
    return np.round(np.asarray(xy, dtype=float), nd).tolist()


def plan_to_dict(plan) -> dict:
    """The plan.json document of a ``scanbot.plan.planner.Plan``."""
    return {
        "format": PLAN_FORMAT,
        "method": plan.method,
        "map": plan.map_source,
        "params": plan.config.to_dict(),
        "viewpoints": [{"x": round(v.x_m, 4), "y": round(v.y_m, 4), "kind": v.kind} for v in plan.viewpoints],
        "legs": [{"path": _round(p), "length_m": round(float(np.hypot(*np.diff(p, axis=0).T).sum()), 4)}
                 for p in plan.legs],
        "approach": None if plan.approach is None else {"path": _round(plan.approach)},
        "metrics": plan.metrics,
        "region": plan.region,
        "cleaning": plan.cleaning.summary() if plan.cleaning is not None else None,
        "stats": plan.stats,
    }


def write_plan(plan, out_dir: Path) -> Path:
    return write_json(Path(out_dir) / PLAN_JSON, plan_to_dict(plan))


def read_plan(path: str | Path) -> dict:
    """Read and check a plan.json. Returns the document (viewpoint and leg coordinates in metres)."""
    path = Path(path)
    if path.is_dir():
        path = path / PLAN_JSON
    if not path.is_file():
        raise ScanbotError(f"plan {path} does not exist")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ScanbotError(f"plan {path} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != PLAN_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ScanbotError(f"plan {path}: expected format {PLAN_FORMAT!r}, got {got!r}")
    for key in ("params", "viewpoints", "legs", "metrics"):
        if key not in doc:
            raise ScanbotError(f"plan {path}: missing {key!r}")
    if len(doc["viewpoints"]) and len(doc["legs"]) != len(doc["viewpoints"]) - 1:
        raise ScanbotError(f"plan {path}: {len(doc['viewpoints'])} viewpoints need "
                           f"{len(doc['viewpoints']) - 1} legs, found {len(doc['legs'])}")
    return doc


def write_waypoints(plan, out_dir: Path) -> Path:
    """waypoints.yaml in the layout nav2's RViz panel saves and loads (``waypoints: waypointN:
    pose: [x, y, z], orientation: [x, y, z, w]``), each heading towards the next scan."""
    xy = plan.xy_m
    wps = {}
    for k, (x, y) in enumerate(xy):
        if k + 1 < len(xy):
            yaw = math.atan2(xy[k + 1, 1] - y, xy[k + 1, 0] - x)
        elif k > 0:
            yaw = math.atan2(y - xy[k - 1, 1], x - xy[k - 1, 0])
        else:
            yaw = 0.0
        wps[f"waypoint{k}"] = {"pose": [round(float(x), 4), round(float(y), 4), 0.0],
                               "orientation": [0.0, 0.0, round(math.sin(yaw / 2), 6), round(math.cos(yaw / 2), 6)],
                               "kind": plan.viewpoints[k].kind}
    doc = {"frame_id": "map", "capture_time_s": plan.config.capture_time_s, "waypoints": wps}
    path = Path(out_dir) / WAYPOINTS_YAML
    write_text(path, "# scanbot scan tour, map frame; stop and capture a panorama at every waypoint\n"
                    + yaml.safe_dump(doc, sort_keys=False))
    return path


# --------------------------------------------------------------------------- capture folders

CAPTURE_FORMAT = "scanbot.capture/1"
CAPTURE_JSON = "capture.json"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
DEPTH_UNIT_M = 0.001
DEPTH_INVALID = 0
CAMERA_MODEL = "equirectangular"
PNG_COMPRESS = 1
"""zlib level of the panoramas' PNGs: level 1 writes 3x faster than the default for 10-20 % more bytes."""


def write_depth_png(path: Path, range_m: np.ndarray) -> None:
    """(H, W) metres of range along the ray -> 16-bit PNG in millimetres, 0 = no return.
    Ranges that do not fit 16 bits (>= 65.535 m) become 0 rather than a wrong value."""
    from PIL import Image

    mm = np.rint(np.nan_to_num(np.asarray(range_m, dtype=np.float64), nan=0.0, posinf=0.0) / DEPTH_UNIT_M)
    mm[(mm < 0) | (mm > 65535)] = DEPTH_INVALID
    with atomic_path(path) as tmp:
        Image.fromarray(mm.astype(np.uint16)).save(tmp, compress_level=PNG_COMPRESS)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(rgb).save(tmp, compress_level=PNG_COMPRESS)


def read_depth_png(path: Path, unit_m: float = DEPTH_UNIT_M, invalid: int = DEPTH_INVALID) -> np.ndarray:
    """16-bit depth PNG -> (H, W) float32 metres, 0 where ``invalid``."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            raw = np.asarray(im)
    except Exception as exc:
        raise ScanbotError(f"depth image {path} cannot be read: {exc}") from None
    if raw.ndim != 2 or raw.dtype.kind not in "ui":
        raise ScanbotError(f"depth image {path} must be a single-channel 16-bit image, got {raw.dtype} "
                           f"with shape {raw.shape}")
    out = raw.astype(np.float32) * unit_m
    out[raw == invalid] = 0.0
    return out


def read_rgb(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except Exception as exc:
        raise ScanbotError(f"colour image {path} cannot be read: {exc}") from None


def capture_header(width: int, height: int) -> dict:
    return {"format": CAPTURE_FORMAT,
            "camera": {"model": CAMERA_MODEL, "width": int(width), "height": int(height),
                       "frame": "x forward, y left, z up", "pixel_to_ray": "docs/formats.md#panoramas"},
            "depth": {"encoding": "png_uint16", "unit_m": DEPTH_UNIT_M, "invalid": DEPTH_INVALID,
                      "kind": "range along the ray"},
            "scans": []}


def scan_entry(scan_id: str, world_from_cam_prior: np.ndarray, world_from_cam_true: np.ndarray | None = None,
               **extra) -> dict:
    e = {"id": scan_id, "rgb": f"{RGB_DIR}/{scan_id}.png", "depth": f"{DEPTH_DIR}/{scan_id}.png",
         "world_from_cam_prior": np.round(world_from_cam_prior, 9).tolist()}
    if world_from_cam_true is not None:
        e["world_from_cam_true"] = np.round(world_from_cam_true, 9).tolist()
    e.update(extra)
    return e


def write_capture(folder: Path, doc: dict) -> Path:
    return write_json(Path(folder) / CAPTURE_JSON, doc)


def read_capture(folder: str | Path) -> dict:
    """Read and check a capture folder's capture.json: every scan's files exist, poses are 4x4.
    Paths in the returned document stay relative to the folder."""
    folder = Path(folder)
    path = folder / CAPTURE_JSON if folder.is_dir() else folder
    if not path.is_file():
        raise ScanbotError(f"capture folder {folder} has no {CAPTURE_JSON}")
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ScanbotError(f"{path} is not valid JSON: {exc}") from None
    if doc.get("format") != CAPTURE_FORMAT:
        raise ScanbotError(f"{path}: expected format {CAPTURE_FORMAT!r}, got {doc.get('format')!r}")
    cam = doc.get("camera", {})
    if cam.get("model") != CAMERA_MODEL:
        raise ScanbotError(f"{path}: camera model must be {CAMERA_MODEL!r}, got {cam.get('model')!r}")
    for k, scan in enumerate(doc.get("scans", [])):
        for key in ("id", "rgb", "depth", "world_from_cam_prior"):
            if key not in scan:
                raise ScanbotError(f"{path}: scan {k} has no {key!r}")
        for key in ("rgb", "depth"):
            if key == "depth" and scan[key] is None:
                continue  # a colour-only scan (imported without depth): recon leaves it out and says so
            if not (path.parent / scan[key]).is_file():
                raise ScanbotError(f"{path}: scan {scan['id']}: {scan[key]} does not exist")
        for key in ("world_from_cam_prior", "world_from_cam_true"):
            if key in scan and np.asarray(scan[key]).shape != (4, 4):
                raise ScanbotError(f"{path}: scan {scan['id']}: {key} must be 4x4")
    return doc


# --------------------------------------------------------------------------- recon folders

POSES_FORMAT = "scanbot.poses/1"
REGISTRATION_FORMAT = "scanbot.registration/1"
MESH_PLY = "mesh.ply"
POSES_JSON = "poses.json"
REGISTRATION_JSON = "registration.json"
RECON_CONFIG = "config.json"
RECON_CACHE = "cache"
RECON_TILES = "tiles"


def read_document(path: Path, fmt: str, fields: dict[str, type]) -> dict:
    """A JSON document of scanbot's: an object with ``"format": fmt`` and each of ``fields`` of its type,
    or a one-line ScanbotError naming the file and what is wrong."""
    if not path.is_file():
        raise ScanbotError(f"{path} does not exist")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScanbotError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise ScanbotError(f"{path}: expected a JSON object, got a {type(doc).__name__}")
    if doc.get("format") != fmt:
        raise ScanbotError(f"{path}: expected format {fmt!r}, got {doc.get('format')!r}")
    for key, kind in fields.items():
        if not isinstance(doc.get(key), kind):
            raise ScanbotError(f"{path}: field {key!r} must be a {kind.__name__}, got {type(doc.get(key)).__name__}")
    return doc


def read_poses(path: str | Path) -> dict:
    """poses.json: each scan an object with ``id``, ``connected`` and a 4 x 4 ``world_from_cam``."""
    path = Path(path)
    path = path / POSES_JSON if path.is_dir() else path
    doc = read_document(path, POSES_FORMAT, {"scans": list})
    for k, s in enumerate(doc["scans"]):
        t = s.get("world_from_cam") if isinstance(s, dict) else None
        ok = isinstance(t, list) and len(t) == 4 and all(isinstance(r, list) and len(r) == 4 for r in t)
        if not ok or not isinstance(s.get("id"), str) or not np.isfinite(np.asarray(t, dtype=float)).all():
            raise ScanbotError(f"{path}: scan {k} needs an 'id' and a finite 4 x 4 'world_from_cam'")
    return doc


def read_registration(path: str | Path) -> dict:
    """registration.json (its checks: the verdict and the pair list that reports read)."""
    path = Path(path)
    path = path / REGISTRATION_JSON if path.is_dir() else path
    doc = read_document(path, REGISTRATION_FORMAT, {"verdict": dict, "pairs": list, "timings_s": dict})
    for k, p in enumerate(doc["pairs"]):
        if not isinstance(p, dict) or not all(key in p for key in ("source_id", "target_id", "accepted", "reason")):
            raise ScanbotError(f"{path}: pair {k} needs source_id, target_id, accepted and reason")
    return doc


# --------------------------------------------------------------------------- run folders

RUN_PLAN = "plan"
RUN_SCENE = "scene"
RUN_CAPTURES = "captures"
RUN_RECON = "recon"
RUN_REPORT = "report"
RUN_CONFIG = "config.json"

# a batch output folder: one run folder per site, and these
BATCH_FORMAT = "scanbot.batch/1"
BATCH_JSON = "batch.json"
INDEX_HTML = "index.html"
SITE_ERROR_TXT = "error.txt"  # in a site's run folder, after an internal error
SCENE_PLY = "scene.ply"
REPORT_JSON = "report.json"
REPORT_HTML = "report.html"
REPORT_FORMAT = "scanbot.report/1"
STAGE_LOG = "stages.json"
MANIFEST_JSON = "manifest.json"
GAPS_JSON = "gaps.json"  # in report/: what the reconstruction did not deliver (scanbot/gaps.py)
GAPS_PNG = "gaps.png"  # in each stage's folder (runfolder.py)
