"""Gazebo and Ignition (SDF) worlds as scenes: every visual of every model where Gazebo puts it.

A world's ``<model>``s and ``<include>``s are walked recursively (nested models too). A visual lands at
world_from_model x model_from_link x link_from_visual, where each pose is relative to its
``relative_to`` frame (SDF 1.7+; by default the parent) and a world ``<state>`` block overrides model and
link poses with world poses, as Gazebo applies it on load. ``model://NAME`` is looked up in
``--model-path``, then ``GAZEBO_MODEL_PATH``, ``GZ_SIM_RESOURCE_PATH``, ``IGN_GAZEBO_RESOURCE_PATH``,
``~/.gazebo/models`` and the world file's folder (and its ``models/``), in that order; a ROS
``package://NAME/...`` mesh URI there and then in ``ROS_PACKAGE_PATH``.

Geometry: meshes (COLLADA, OBJ, STL, GLB, ... via ``meshes.py``, with ``<scale>``), boxes (scanbot's
procedural textures, as the map scenes), cylinders, spheres, capsules and ellipsoids (material colour),
planes (floors, drawn over the footprint of the other geometry). A model that cannot be found is
skipped with one warning naming it; the rest is built.
"""

from __future__ import annotations

import logging
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scanbot.scene.meshes import GREY, Textures, scene_from_mesh
from scanbot.scene.scene import Quad, Scene, SceneError, box_quads, merge_scenes, scene_from_quads, tiles
from scanbot.geometry import rpy_matrix

log = logging.getLogger(__name__)

MODEL_PATH_VARS = ("GAZEBO_MODEL_PATH", "GZ_SIM_RESOURCE_PATH", "IGN_GAZEBO_RESOURCE_PATH")
"""Environment variables that list model folders (``:``-separated), in the order they are searched."""

FLOOR_MARGIN_M = 0.2
"""Planes are drawn over the footprint of the world's other geometry plus this margin."""

STOCK_MODELS = {"ground_plane": "plane", "sun": "light"}
"""Models that ship with Gazebo itself; used as Gazebo defines them when no folder on the model path
holds them (a ground plane 100 m x 100 m; the sun has no geometry)."""

MATERIAL_COLOURS = {
    "Gazebo/White": (1.0, 1.0, 1.0), "Gazebo/Grey": (0.7, 0.7, 0.7), "Gazebo/DarkGrey": (0.35, 0.35, 0.35),
    "Gazebo/Black": (0.1, 0.1, 0.1), "Gazebo/Red": (0.8, 0.1, 0.1), "Gazebo/Green": (0.1, 0.7, 0.1),
    "Gazebo/Blue": (0.1, 0.1, 0.8), "Gazebo/Yellow": (0.9, 0.9, 0.1), "Gazebo/Wood": (0.6, 0.4, 0.2),
    "Gazebo/WoodFloor": (0.55, 0.4, 0.25), "Gazebo/Bricks": (0.6, 0.3, 0.2), "Gazebo/Orange": (1.0, 0.5, 0.05),
}
"""Flat colours of common Gazebo script materials (their textures live in Gazebo's media folder)."""


@dataclass
class ModelPath:
    """Folders that hold model folders, searched in order."""

    folders: list[Path]

    @classmethod
    def search(cls, extra: tuple[str | Path, ...] = (), world: Path | None = None) -> "ModelPath":
        folders = [Path(f) for f in extra]
        for var in MODEL_PATH_VARS:
            folders += [Path(f) for f in os.environ.get(var, "").split(os.pathsep) if f]
        folders.append(Path.home() / ".gazebo" / "models")
        if world is not None:
            folders += [world.parent, world.parent / "models"]
        return cls(folders)

    def find(self, name: str) -> Path | None:
        for folder in self.folders:
            candidate = folder / name
            if (candidate / "model.config").is_file() or (candidate / "model.sdf").is_file():
                return candidate
        return None


def model_sdf(folder: Path) -> Path | None:
    """A model folder's SDF file: the highest SDF version its model.config lists, else model.sdf."""
    config = folder / "model.config"
    if config.is_file():
        try:
            entries = ET.parse(config).getroot().findall("sdf")
        except ET.ParseError:
            entries = []
        best = None
        for entry in entries:
            version = tuple(int(v) for v in (entry.get("version") or "0").split(".") if v.isdigit())
            target = folder / (entry.text or "").strip()
            if target.is_file() and (best is None or version > best[0]):
                best = (version, target)
        if best is not None:
            return best[1]
    return folder / "model.sdf" if (folder / "model.sdf").is_file() else None


def parse_pose(el: ET.Element | None) -> np.ndarray:
    """An SDF ``<pose>`` -> 4x4: ``x y z roll pitch yaw`` (radians, or degrees with degrees="true"), or
    ``x y z qx qy qz qw`` with rotation_format="quat_xyzw"."""
    t = np.eye(4)
    if el is None or not (el.text or "").strip():
        return t
    try:
        vals = [float(v) for v in el.text.split()]
    except ValueError:
        raise SceneError(f"pose {el.text.strip()!r} is not a list of numbers") from None
    _sane(vals, el.text)
    if el.get("rotation_format") == "quat_xyzw":
        if len(vals) != 7:
            raise SceneError(f"pose {el.text.strip()!r}: quat_xyzw needs 7 numbers")
        x, y, z, w = vals[3:]
        norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        t[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    else:
        vals = (vals + [0.0] * 6)[:6]
        rpy = np.radians(vals[3:]) if el.get("degrees") == "true" else vals[3:]
        t[:3, :3] = rpy_matrix(*rpy)
    t[:3, 3] = vals[:3]
    return t


MAX_COORDINATE_M = 1e6
"""A world's numbers (poses, sizes) beyond this are not a building's: refused, as NaN and infinities are."""


def _sane(vals: list[float], text: str | None) -> None:
    if not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE_M for v in vals):
        raise SceneError(f"{(text or '').strip()!r}: numbers must be finite and within {MAX_COORDINATE_M:g}")


def _length(g: ET.Element, tag: str, default: float) -> float:
    """A primitive's radius or length: a positive finite number of metres."""
    v = _numbers(g.findtext(tag), 1, [default])[0]
    if v <= 0:
        raise SceneError(f"<{tag}> must be a positive number of metres, got {g.findtext(tag)!r}")
    return v


def _numbers(text: str | None, n: int, default: list[float]) -> list[float]:
    try:
        vals = [float(v) for v in (text or "").split()] if text and text.strip() else default
    except ValueError:
        raise SceneError(f"expected {n} numbers, got {text!r}") from None
    if len(vals) != n:
        raise SceneError(f"expected {n} numbers, got {text!r}")
    _sane(vals, text)
    return vals


def _relative_to(el: ET.Element) -> str:
    pose = el.find("pose")
    rel = "" if pose is None else (pose.get("relative_to") or pose.get("frame") or "")
    if not rel and el.tag == "frame":
        rel = el.get("attached_to") or ""
    return rel


class _Frames:
    """The named frames of one model (or of the world): world_from_<name>, each pose resolved against its
    ``relative_to`` frame, the scope's own frame by default."""

    def __init__(self, scope: ET.Element, world_from_scope: np.ndarray, overrides: dict[str, np.ndarray]):
        self.world_from_scope = world_from_scope
        self.overrides = overrides
        self.entries = {}
        for el in scope:
            if el.tag in ("link", "model", "frame") and el.get("name"):
                self.entries[el.get("name")] = el
            elif el.tag == "include" and el.findtext("name"):
                self.entries[el.findtext("name").strip()] = el
        self.memo: dict[str, np.ndarray] = {}

    def world_from(self, name: str, seen: tuple[str, ...] = ()) -> np.ndarray:
        if name in ("", "__model__", "world"):
            return self.world_from_scope
        if name in self.memo:
            return self.memo[name]
        if name in self.overrides:
            self.memo[name] = self.overrides[name]
            return self.memo[name]
        el = self.entries.get(name)
        if el is None:
            raise SceneError(f"pose relative_to {name!r} names no frame, link or model here")
        if name in seen:
            raise SceneError(f"poses relative_to each other in a loop: {' -> '.join(seen + (name,))}")
        self.memo[name] = self.world_from(_relative_to(el), seen + (name,)) @ parse_pose(el.find("pose"))
        return self.memo[name]


@dataclass
class _Build:
    model_path: ModelPath
    textures: Textures = field(default_factory=Textures)
    meshes: dict[Path, Scene | None] = field(default_factory=dict)
    parts: list[Scene] = field(default_factory=list)
    quads: list[Quad] = field(default_factory=list)
    planes: list[tuple[np.ndarray, np.ndarray, tuple[float, float]]] = field(default_factory=list)
    models: int = 0
    mesh_visuals: int = 0
    primitives: int = 0
    skipped: list[str] = field(default_factory=list)
    skipped_kinds: set[str] = field(default_factory=set)

    def skip(self, what: str) -> None:
        self.skipped.append(what)
        log.warning("%s; skipped", what)


def _model(el: ET.Element, world_from_model: np.ndarray, here: Path, b: _Build, name: str,
           link_overrides: dict[str, np.ndarray], depth: int) -> None:
    """One model: its links' visuals, its nested models and includes."""
    b.models += 1
    frames = _Frames(el, world_from_model, link_overrides)
    for link in el.findall("link"):
        w_link = frames.world_from(link.get("name", ""))
        for vis in link.findall("visual"):
            rel = _relative_to(vis)
            w_vis = (w_link if not rel else frames.world_from(rel)) @ parse_pose(vis.find("pose"))
            _visual(vis, w_vis, here, b, f"{name}/{link.get('name', '')}/{vis.get('name', '')}")
    for nested in el.findall("model"):
        _model(nested, frames.world_from(nested.get("name", "")), here, b, f"{name}/{nested.get('name', '')}",
               {}, depth + 1)
    for inc in el.findall("include"):
        _include(inc, frames, here, b, name, depth + 1)


def _include(inc: ET.Element, frames: _Frames, here: Path, b: _Build, parent: str, depth: int) -> None:
    uri = (inc.findtext("uri") or "").strip()
    label = f"{parent}/{inc.findtext('name') or uri}" if parent else (inc.findtext("name") or uri)
    if depth > 16:
        raise SceneError(f"includes nested more than 16 deep at {label}: a model that includes itself?")
    folder = sdf_file = None
    if uri.startswith("model://"):
        model_name = uri[len("model://"):].strip("/").split("/")[0]
        folder = b.model_path.find(model_name)
        if folder is None and model_name in STOCK_MODELS:
            if STOCK_MODELS[model_name] == "plane":
                b.planes.append((_include_pose(inc, frames, None), np.array([0.0, 0, 1]), (100.0, 100.0)))
                b.models += 1
            return
    elif uri.startswith(("http://", "https://")):
        b.skip(f"model {label}: {uri} is a web (Fuel) URI; download it and put it on the model path")
        return
    elif uri:
        target = Path(uri.removeprefix("file://"))
        target = target if target.is_absolute() else here / target
        if target.is_dir():
            folder = target
        elif target.is_file():
            sdf_file = target
    if folder is not None:
        sdf_file = model_sdf(folder)
    if sdf_file is None:
        where = ", ".join(str(f) for f in b.model_path.folders[:6])
        b.skip(f"model {label}: {uri or '(no <uri>)'} not found (looked in {where})")
        return
    try:
        root = ET.parse(sdf_file).getroot()
    except ET.ParseError as exc:
        b.skip(f"model {label}: {sdf_file} is not valid XML ({exc})")
        return
    model = root if root.tag == "model" else root.find("model")
    if model is None:
        if root.find("light") is None and root.find("actor") is None:
            b.skip(f"model {label}: {sdf_file} has no <model>")
        return
    name = (inc.findtext("name") or model.get("name") or "").strip()
    world_from_model = _include_pose(inc, frames, model, name)
    kept = (len(b.parts), len(b.quads), len(b.planes), b.models, b.mesh_visuals, b.primitives)
    try:
        _model(model, world_from_model, sdf_file.parent, b, f"{parent}/{name}" if parent else name, {}, depth)
    except SceneError as exc:  # a broken model file is that model's failure: undo what it added, skip it
        del b.parts[kept[0]:], b.quads[kept[1]:], b.planes[kept[2]:]
        b.models, b.mesh_visuals, b.primitives = kept[3:]
        b.skip(f"model {label}: {sdf_file}: {exc}")


def _include_pose(inc: ET.Element, frames: _Frames, model: ET.Element | None, name: str = "") -> np.ndarray:
    """world_from_model of an included model: the world <state> pose, else the include's <pose> (relative to
    its relative_to frame), else the model file's own <pose>."""
    if name and name in frames.overrides:
        return frames.overrides[name]
    if inc.find("pose") is not None or model is None:
        return frames.world_from(_relative_to(inc)) @ parse_pose(inc.find("pose"))
    return frames.world_from_scope @ parse_pose(model.find("pose"))


def _colour(vis: ET.Element) -> np.ndarray:
    mat = vis.find("material")
    if mat is None:
        return GREY
    for tag in ("diffuse", "ambient"):
        text = mat.findtext(tag)
        if text and text.strip():
            rgb = [float(v) for v in text.split()[:3]]
            return np.clip(np.array(rgb) * 255, 0, 255).astype(np.uint8)
    script = (mat.findtext("script/name") or "").strip()
    if script in MATERIAL_COLOURS:
        return (np.array(MATERIAL_COLOURS[script]) * 255).astype(np.uint8)
    return GREY


def _resolve_uri(uri: str, here: Path, model_path: ModelPath) -> Path | None:
    """A mesh URI as a file: ``model://NAME/...`` in the model path; ``package://NAME/...`` (ROS) in the
    model path and then ``ROS_PACKAGE_PATH``; ``file://`` or a path relative to the naming file."""
    if uri.startswith("model://"):
        rest = uri[len("model://"):].lstrip("/")
        name, _, sub = rest.partition("/")
        folder = model_path.find(name)
        return folder / sub if folder is not None and (folder / sub).is_file() else None
    if uri.startswith("package://"):
        rest = uri[len("package://"):].lstrip("/")
        roots = model_path.folders + [Path(f) for f in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if f]
        return next((r / rest for r in roots if (r / rest).is_file()), None)
    if uri.startswith(("http://", "https://")):
        return None
    target = Path(uri.removeprefix("file://"))
    target = target if target.is_absolute() else here / target
    return target if target.is_file() else None


def _visual(vis: ET.Element, world_from_visual: np.ndarray, here: Path, b: _Build, label: str) -> None:
    geom = vis.find("geometry")
    if geom is None or len(geom) == 0:
        return
    g = geom[0]
    kind = g.tag
    rot, pos = world_from_visual[:3, :3], world_from_visual[:3, 3]
    if kind == "mesh":
        uri = (g.findtext("uri") or "").strip()
        path = _resolve_uri(uri, here, b.model_path)
        if path is None:
            b.skip(f"visual {label}: mesh {uri or '(no <uri>)'} not found")
            return
        if path not in b.meshes:
            try:
                b.meshes[path] = scene_from_mesh(path, textures=b.textures, extra_dirs=(here,))
            except SceneError as exc:
                b.meshes[path] = None
                log.warning("visual %s: %s; skipped", label, exc)
        if b.meshes[path] is None:
            return
        scale = np.diag(_numbers(g.findtext("scale"), 3, [1.0, 1.0, 1.0]) + [1.0])
        b.parts.append(b.meshes[path].transformed(world_from_visual @ scale))
        b.mesh_visuals += 1
        return
    if kind == "box":
        b.quads += box_quads(pos, _numbers(g.findtext("size"), 3, [1.0, 1.0, 1.0]), rot, "wall", top=True)
    elif kind == "plane":
        normal = _numbers(g.findtext("normal"), 3, [0.0, 0.0, 1.0])
        if np.linalg.norm(normal) < 1e-9:
            raise SceneError(f"plane normal {g.findtext('normal')!r} has no direction")
        size = _numbers(g.findtext("size"), 2, [100.0, 100.0])
        b.planes.append((world_from_visual, np.asarray(normal, float), (size[0], size[1])))
    elif kind in ("cylinder", "sphere", "capsule", "ellipsoid"):
        import trimesh
        if kind == "cylinder":
            mesh = trimesh.creation.cylinder(radius=_length(g, "radius", 0.5), height=_length(g, "length", 1.0),
                                             sections=32)
        elif kind == "capsule":
            mesh = trimesh.creation.capsule(radius=_length(g, "radius", 0.5), height=_length(g, "length", 1.0),
                                            count=[16, 16])
        else:
            mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
            radii = ([_length(g, "radius", 0.5)] * 3 if kind == "sphere"
                     else _numbers(g.findtext("radii"), 3, [0.5, 0.5, 0.5]))
            mesh.vertices *= np.asarray(radii)
        verts = np.asarray(mesh.vertices) @ rot.T + pos
        b.parts.append(Scene(verts, np.asarray(mesh.faces, dtype=np.int64),
                             vertex_colors=np.tile(_colour(vis), (len(verts), 1))))
    else:
        b.skipped_kinds.add(kind)
        return
    b.primitives += 1


def _state_overrides(world: ET.Element) -> tuple[dict[str, np.ndarray], dict[str, dict[str, np.ndarray]]]:
    """World poses of models and of their links from the world's <state> block."""
    models, links = {}, {}
    for st in world.findall("state/model"):
        name = st.get("name", "")
        if st.find("pose") is not None:
            models[name] = parse_pose(st.find("pose"))
        links[name] = {ln.get("name", ""): parse_pose(ln.find("pose"))
                       for ln in st.findall("link") if ln.find("pose") is not None}
    return models, links


def scene_from_world(path: str | Path, plain: bool = False, seed: int = 0, px_per_m: float = 100.0,
                     model_path: tuple[str | Path, ...] = (), ceiling: float | str | None = "auto") -> Scene:
    """The scene Gazebo would show for an SDF world (see the module's docstring). ``ceiling``: "auto" (a
    ceiling at the top of the world's geometry, over its footprint), None (no ceiling) or a height in
    metres. ``stats`` counts models, mesh visuals, primitives, triangles and what was skipped."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"world {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"world {path} is not valid XML: {exc}") from None
    world = root.find("world") if root.tag != "world" else root
    if world is None:
        raise SceneError(f"world {path}: no <world> element")
    b = _Build(ModelPath.search(tuple(model_path), path))
    state_models, state_links = _state_overrides(world)
    frames = _Frames(world, np.eye(4), state_models)
    try:
        for model in world.findall("model"):
            name = model.get("name", "")
            _model(model, frames.world_from(name), path.parent, b, name, state_links.get(name, {}), 0)
        for inc in world.findall("include"):
            _include(inc, frames, path.parent, b, "", 0)
    except SceneError as exc:
        raise SceneError(f"world {path}: {exc}") from None
    if b.skipped_kinds:
        log.warning("world %s: skipped geometry of kinds it cannot draw: %s", path, ", ".join(sorted(b.skipped_kinds)))
    corners = [np.concatenate([[q.corner, q.corner + q.edge_u + q.edge_v] for q in b.quads])] if b.quads else []
    extents = [p.vertices for p in b.parts if len(p.vertices)] + corners
    if not extents:
        raise SceneError(f"world {path} has no geometry besides planes"
                         + (f" ({len(b.skipped)} model(s) or mesh(es) skipped)" if b.skipped else ""))
    lo = np.min([e.min(axis=0) for e in extents], axis=0)
    hi = np.max([e.max(axis=0) for e in extents], axis=0)
    box = (lo[0] - FLOOR_MARGIN_M, hi[0] + FLOOR_MARGIN_M, lo[1] - FLOOR_MARGIN_M, hi[1] + FLOOR_MARGIN_M)
    flat = []
    for pose, normal, (sx, sy) in b.planes:
        flat += _plane_quads(pose, normal, sx, sy, box)
    top = float(hi[2]) if ceiling == "auto" else (None if ceiling is None else float(ceiling))
    if top is not None and top > 0:
        flat += tiles(*box, top, "ceiling")
    parts = [scene_from_quads(b.quads + flat, seed, plain, px_per_m)] if (b.quads or flat) else []
    scene = merge_scenes(parts + b.parts, source=f"world:{path}")
    scene.stats = {"models": b.models, "mesh_visuals": b.mesh_visuals, "meshes": sum(m is not None for m in b.meshes.values()),
                   "primitives": b.primitives, "planes": len(b.planes), "triangles": len(scene.faces),
                   "skipped": b.skipped, "skipped_kinds": sorted(b.skipped_kinds)}
    return scene


def _plane_quads(pose: np.ndarray, normal: np.ndarray, sx: float, sy: float, box) -> list[Quad]:
    """A plane visual: horizontal ones as floor tiles over its size cut to the footprint ``box``; tilted
    ones as one quad of their stated size."""
    n = pose[:3, :3] @ (normal / (np.linalg.norm(normal) or 1.0))
    centre = pose[:3, 3]
    if abs(n[2]) > 0.999:
        half = 0.5 * np.hypot(sx, sy) if abs(pose[0, 1]) > 1e-6 else None
        hx, hy = (half, half) if half else (sx / 2, sy / 2)
        x0, x1 = max(box[0], centre[0] - hx), min(box[1], centre[0] + hx)
        y0, y1 = max(box[2], centre[1] - hy), min(box[3], centre[1] + hy)
        if x1 <= x0 or y1 <= y0:
            return []
        return tiles(x0, x1, y0, y1, float(centre[2]), "floor" if n[2] > 0 else "ceiling")
    u = np.cross(n, [0.0, 0, 1])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return [Quad(centre - u * sx / 2 - v * sy / 2, u * sx, v * sy, "wall")]
