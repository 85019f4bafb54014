"""Every file name of a run folder, and the read/write of each file (docs/formats.md defines them)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import yaml

from scanbot.errors import ScanbotError

PLAN_FORMAT = "scanbot.plan/1"

# file names inside a plan output folder
PLAN_JSON = "plan.json"
PLAN_PNG = "plan.png"
WAYPOINTS_YAML = "waypoints.yaml"
PLAN_CONFIG = "config.json"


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
        "stats": plan.stats,
    }


def write_plan(plan, out_dir: Path) -> Path:
    path = Path(out_dir) / PLAN_JSON
    path.write_text(json.dumps(plan_to_dict(plan), indent=1))
    return path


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
    path.write_text("# scanbot scan tour, map frame; stop and capture a panorama at every waypoint\n"
                    + yaml.safe_dump(doc, sort_keys=False))
    return path
