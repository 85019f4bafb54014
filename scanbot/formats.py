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
    from another host, one touched within ``owners.STALE_S``. Returns how many were removed."""
    import re
    import socket

    from scanbot.owners import owner_alive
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
    """Read and check a plan.json: its structure, every viewpoint's finite ``x``, ``y``, one leg per
    step of the tour with a path of finite points, and settings (``params``) that PlanConfig takes.
    Returns the document (viewpoint and leg coordinates in metres)."""
    path = Path(path)
    if path.is_dir():
        path = path / PLAN_JSON
    if not path.is_file():
        raise ScanbotError(f"plan {path} does not exist")
    doc = read_document(path, PLAN_FORMAT, {"params": dict, "viewpoints": list, "legs": list, "metrics": dict})

    def finite(v) -> bool:
        return finite_number(v)

    for k, vp in enumerate(doc["viewpoints"]):
        if not isinstance(vp, dict) or not finite(vp.get("x")) or not finite(vp.get("y")):
            raise ScanbotError(f"plan {path}: viewpoint {k} needs finite numbers x and y, got {vp!r}"[:200])
    if len(doc["viewpoints"]) and len(doc["legs"]) != len(doc["viewpoints"]) - 1:
        raise ScanbotError(f"plan {path}: {len(doc['viewpoints'])} viewpoints need "
                           f"{len(doc['viewpoints']) - 1} legs, found {len(doc['legs'])}")
    for k, leg in enumerate(doc["legs"]):
        pts = leg.get("path") if isinstance(leg, dict) else None
        if not isinstance(pts, list) or not all(isinstance(q, list) and len(q) == 2 and all(map(finite, q)) for q in pts):
            raise ScanbotError(f"plan {path}: leg {k} needs a path of [x, y] points")
    from scanbot.plan.config import PlanConfig
    PlanConfig.from_dict(doc["params"], f"plan {path}: params")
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


def finite_number(v) -> bool:
    """A JSON number that is a finite float (not a boolean; an integer too large for a float is not)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return abs(v) < 1e308 if isinstance(v, int) else math.isfinite(v)


def _matrix4(value, what: str) -> None:
    """A finite 4 x 4 rigid transform (rows of numbers, last row 0 0 0 1, rotation orthonormal), or a
    ScanbotError naming ``what``."""
    ok = isinstance(value, list) and len(value) == 4 and all(
        isinstance(r, list) and len(r) == 4 and all(finite_number(v) for v in r) for r in value)
    t = np.asarray(value, dtype=float) if ok else None
    if t is None or not np.isfinite(t).all():
        raise ScanbotError(f"{what} must be a 4x4 matrix of finite numbers")
    with np.errstate(over="ignore", invalid="ignore"):  # huge numbers: not a rotation, said below
        rigid = np.allclose(t[3], [0, 0, 0, 1], atol=1e-6) and np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-3) \
            and np.linalg.det(t[:3, :3]) > 0
    if not rigid:
        raise ScanbotError(f"{what} must be a rigid transform (a rotation and a translation, last row 0 0 0 1)")


def _positive(value, what: str, integer: bool = False) -> None:
    if not finite_number(value) or (integer and not isinstance(value, int)) or value <= 0:
        raise ScanbotError(f"{what} must be a positive {'whole ' if integer else ''}number, got {value!r}")


def read_capture(folder: str | Path, check_images: bool = True) -> dict:
    """Read and check a capture folder's capture.json: its structure and types, unique scan ids, every
    scan's files exist (and, with ``check_images``, have the declared panorama size: their headers are
    read), poses are finite 4x4 rigid transforms, units are positive. Paths in the returned document
    stay relative to the folder."""
    from PIL import Image, UnidentifiedImageError

    folder = Path(folder)
    path = folder / CAPTURE_JSON if folder.is_dir() else folder
    if not path.is_file():
        raise ScanbotError(f"capture folder {folder} has no {CAPTURE_JSON}")
    doc = read_document(path, CAPTURE_FORMAT, {"camera": dict, "scans": list})
    cam = doc["camera"]
    if cam.get("model") != CAMERA_MODEL:
        raise ScanbotError(f"{path}: camera model must be {CAMERA_MODEL!r}, got {cam.get('model')!r}")
    for key in ("width", "height"):
        _positive(cam.get(key), f"{path}: camera.{key}", integer=True)
    depth = doc.get("depth", {})
    if not isinstance(depth, dict):
        raise ScanbotError(f"{path}: 'depth' must be an object, got {type(depth).__name__}")
    for key in ("unit_m", "step_m"):
        if key in depth:
            _positive(depth[key], f"{path}: depth.{key}")
    drift = doc.get("prior_drift")
    if drift is not None:
        if not isinstance(drift, dict):
            raise ScanbotError(f"{path}: 'prior_drift' must be an object")
        for key, v in drift.items():
            if key != "model" and (not finite_number(v) or v < 0):
                raise ScanbotError(f"{path}: prior_drift.{key} must be a number >= 0, got {v!r}")
    seen: set[str] = set()
    size = (cam["width"], cam["height"])
    for k, scan in enumerate(doc["scans"]):
        if not isinstance(scan, dict):
            raise ScanbotError(f"{path}: scan {k} must be an object, got {type(scan).__name__}")
        for key in ("id", "rgb", "depth", "world_from_cam_prior"):
            if key not in scan:
                raise ScanbotError(f"{path}: scan {k} has no {key!r}")
        sid = scan["id"]
        if not isinstance(sid, str) or not sid or "/" in sid or "\\" in sid or sid in (".", ".."):
            raise ScanbotError(f"{path}: scan {k}: id must be a non-empty name without '/', got {sid!r}")
        if sid in seen:
            raise ScanbotError(f"{path}: scan id {sid!r} is used twice (scan {k}): each scan needs its own id")
        seen.add(sid)
        for key in ("rgb", "depth"):
            if key == "depth" and scan[key] is None:
                continue  # a colour-only scan (imported without depth): recon leaves it out and says so
            if not isinstance(scan[key], str):
                raise ScanbotError(f"{path}: scan {sid}: {key} must be a file name, got {scan[key]!r}")
            f = path.parent / scan[key]
            if not f.is_file():
                raise ScanbotError(f"{path}: scan {sid}: {scan[key]} does not exist")
            if check_images:
                try:
                    with Image.open(f) as im:
                        got = im.size
                except (OSError, UnidentifiedImageError, ValueError) as exc:
                    raise ScanbotError(f"{path}: scan {sid}: {scan[key]} is not a readable image ({exc})") from None
                if got != size:
                    raise ScanbotError(f"{path}: scan {sid}: {scan[key]} is {got[0]} x {got[1]}, the camera says "
                                       f"{size[0]} x {size[1]}")
        for key in ("world_from_cam_prior", "world_from_cam_true"):
            if key in scan:
                _matrix4(scan[key], f"{path}: scan {sid}: {key}")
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
    except RecursionError:
        raise ScanbotError(f"{path} is nested too deeply to be a scanbot file") from None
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
        if not isinstance(s, dict) or not isinstance(s.get("id"), str) or not isinstance(s.get("connected"), bool):
            raise ScanbotError(f"{path}: scan {k} needs an 'id' (a string) and 'connected' (true or false)")
        _matrix4(s.get("world_from_cam"), f"{path}: scan {s['id']}: world_from_cam")
    return doc


def capture_dir_of(registration: dict) -> Path | None:
    """The capture folder a recon folder was made from (registration.json's ``capture_dir``; for an
    older folder, the folder holding its panoramas' ``rgb/``), or None when it is gone."""
    first = next(iter((registration.get("capture_images") or {}).values()), None)
    for c in (registration.get("capture_dir"), str(Path(first[0]).parent.parent) if first else None):
        if c and (Path(c) / CAPTURE_JSON).is_file():
            return Path(c)
    return None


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
