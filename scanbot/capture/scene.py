"""Scenes: textured triangle meshes in the world frame, built from a map, a Gazebo world or a mesh file.

A Scene is the ground-truth surface for rendering and, later, for the report's mesh metrics.
Colour comes from a texture atlas through per-vertex UVs (v up, OpenGL style) or from vertex colours.
Saved as binary PLY (x y z, s t or red green blue) with ``comment TextureFile <name>.png``.
"""

from __future__ import annotations

import logging
import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

from scanbot.errors import ScanbotError
from scanbot.formats import atomic_path
from scanbot.geometry import rpy_matrix
from scanbot.gridmap import GridMap

log = logging.getLogger(__name__)

ATLAS_MAX_PX = 4096 * 4096
"""Largest texture atlas; the texel size grows for large buildings to stay under it."""


class SceneError(ScanbotError):
    """A scene file or world cannot be read or makes no sense."""


@dataclass
class Scene:
    """A triangle mesh in world metres (z up). vertices (N, 3) float64; faces (M, 3) int64;
    uv (N, 2) float32 in [0, 1] with ``texture`` (Ht, Wt, 3) uint8, or vertex_colors (N, 3) uint8."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    source: str = ""

    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def surface_area_m2(self) -> float:
        v = self.vertices[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum())

    def colours_at(self, face_ids: np.ndarray, bary_uv: np.ndarray) -> np.ndarray:
        """Colours (K, 3) uint8 of surface points given by hit triangles and Open3D's barycentric (u, v),
        where point = (1 - u - v) p0 + u p1 + v p2."""
        w = np.stack([1.0 - bary_uv[:, 0] - bary_uv[:, 1], bary_uv[:, 0], bary_uv[:, 1]], axis=1)
        corners = self.faces[face_ids]
        if self.uv is not None and self.texture is not None:
            tuv = (self.uv[corners] * w[:, :, None]).sum(axis=1)
            th, tw = self.texture.shape[:2]
            col = np.clip((tuv[:, 0] * tw).astype(np.int64), 0, tw - 1)
            row = np.clip(((1.0 - tuv[:, 1]) * th).astype(np.int64), 0, th - 1)
            return self.texture[row, col]
        if self.vertex_colors is not None:
            return np.clip((self.vertex_colors[corners].astype(float) * w[:, :, None]).sum(axis=1), 0,
                           255).astype(np.uint8)
        return np.full((len(face_ids), 3), 180, dtype=np.uint8)


# --------------------------------------------------------------------------- quads and textures

@dataclass
class Quad:
    """A planar rectangle: corner + two edge vectors (metres). Its texture is width x height metres."""

    corner: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    kind: str  # "wall" | "floor" | "ceiling" | "box"


def _value_noise(h: int, w: int, cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise in [0, 1] with features about ``cell_px`` pixels wide."""
    gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
    grid = rng.random((gh, gw))
    out = ndimage.zoom(grid, (h / (gh - 1), w / (gw - 1)), order=1, mode="nearest", grid_mode=False)
    return out[:h, :w] if out.shape[0] >= h and out.shape[1] >= w else np.resize(out, (h, w))


def _hsv_to_rgb(h, s, v):
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


def procedural_texture(h: int, w: int, px_per_m: float, rng: np.random.Generator, kind: str,
                       plain: bool) -> np.ndarray:
    """A (h, w, 3) uint8 texture: a base colour of its own, patterns at several scales (2 cm to 1 m).
    ``plain``: one flat colour, the blank wall that defeats registration."""
    if plain:
        grey = {"floor": 150, "ceiling": 235}.get(kind, 215)
        return np.full((h, w, 3), grey, dtype=np.uint8)
    base = np.array(_hsv_to_rgb(rng.random(), rng.uniform(0.25, 0.7), rng.uniform(0.55, 0.9)))
    accent = np.array(_hsv_to_rgb(rng.random(), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8)))
    shade = np.zeros((h, w))
    for scale_m, amp in ((0.02, 0.10), (0.08, 0.15), (0.3, 0.20), (1.0, 0.20)):
        shade += amp * (_value_noise(h, w, max(scale_m * px_per_m, 1.0), rng) - 0.5)
    yy, xx = np.mgrid[0:h, 0:w] / px_per_m
    pattern = int(rng.integers(0, 4))
    period = rng.uniform(0.15, 0.8)
    if pattern == 0:      # stripes at a random angle
        a = rng.uniform(0, np.pi)
        mask = (np.sin((xx * np.cos(a) + yy * np.sin(a)) * 2 * np.pi / period) > 0.3)
    elif pattern == 1:    # tiles / checker
        mask = ((np.floor(xx / period) + np.floor(yy / period)) % 2) == 0
    elif pattern == 2:    # blobs
        mask = _value_noise(h, w, period * px_per_m, rng) > 0.6
    else:                 # grid lines
        mask = ((xx % period) < 0.03) | ((yy % period) < 0.03)
    mix = np.where(mask, 0.55, 0.0)[..., None]
    img = (1 - mix) * base + mix * accent
    img = img * (1.0 + shade[..., None])
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def _pack(sizes: list[tuple[int, int]]) -> tuple[list[tuple[int, int]], int, int]:
    """Shelf packing of (h, w) rectangles. Returns top-left (row, col) per rectangle and the atlas size."""
    total = sum(h * w for h, w in sizes)
    width = max(max((w for _, w in sizes), default=1), int(math.sqrt(total) * 1.1) + 1)
    order = sorted(range(len(sizes)), key=lambda k: -sizes[k][0])
    pos = [(0, 0)] * len(sizes)
    x = y = shelf = 0
    for k in order:
        h, w = sizes[k]
        if x + w > width:
            y += shelf
            x = shelf = 0
        pos[k] = (y, x)
        x += w
        shelf = max(shelf, h)
    return pos, y + shelf, width


def scene_from_quads(quads: list[Quad], seed: int, plain: bool, px_per_m: float = 100.0,
                     source: str = "") -> Scene:
    """Mesh the quads (two triangles each) and give each its own procedural texture in one atlas."""
    rng = np.random.default_rng(seed)
    dims = [(float(np.linalg.norm(q.edge_v)), float(np.linalg.norm(q.edge_u))) for q in quads]
    area = sum(a * b for a, b in dims)
    ppm = min(px_per_m, math.sqrt(ATLAS_MAX_PX / max(area, 1e-9)) / 1.25)
    sizes = [(max(2, int(math.ceil(hv * ppm))), max(2, int(math.ceil(wu * ppm)))) for hv, wu in dims]
    pos, ah, aw = _pack(sizes)
    atlas = np.zeros((ah, aw, 3), dtype=np.uint8)
    verts, uvs, faces = [], [], []
    for k, (q, (h, w), (r0, c0)) in enumerate(zip(quads, sizes, pos)):
        atlas[r0:r0 + h, c0:c0 + w] = procedural_texture(h, w, ppm, rng, q.kind, plain)
        p = [q.corner, q.corner + q.edge_u, q.corner + q.edge_u + q.edge_v, q.corner + q.edge_v]
        # texel centres of the tile's border map to the quad's edges; v up in the atlas
        u0, u1 = (c0 + 0.5) / aw, (c0 + w - 0.5) / aw
        v0, v1 = 1 - (r0 + h - 0.5) / ah, 1 - (r0 + 0.5) / ah
        verts += p
        uvs += [(u0, v0), (u1, v0), (u1, v1), (u0, v1)]
        b = 4 * k
        faces += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    log.info("scene: %d quads, atlas %d x %d at %.0f px/m", len(quads), aw, ah, ppm)
    return Scene(np.array(verts, dtype=np.float64), np.array(faces, dtype=np.int64),
                 uv=np.array(uvs, dtype=np.float32), texture=atlas, source=source)


def box_quads(centre, size, rotation, kind: str = "box", top: bool = True, bottom: bool = False) -> list[Quad]:
    """The faces of an oriented box as outward-facing quads."""
    c = np.asarray(centre, float)
    half = np.asarray(size, float) / 2
    ax = [rotation[:, k] * half[k] for k in range(3)]
    quads = []
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        for sgn in (1, -1):
            if k == 2 and ((sgn > 0 and not top) or (sgn < 0 and not bottom)):
                continue
            centre_f = c + sgn * ax[k]
            eu, ev = (2 * ax[a], 2 * ax[b]) if sgn > 0 else (2 * ax[b], 2 * ax[a])
            quads.append(Quad(centre_f - eu / 2 - ev / 2, eu, ev, kind if k != 2 else kind))
    return quads


FLOOR_TILE_M = 4.0
"""Floors and ceilings are cut into tiles about this size, each with a texture of its own."""


def _floor_and_ceiling(xmin, xmax, ymin, ymax, height) -> list[Quad]:
    nx = max(1, int(math.ceil((xmax - xmin) / FLOOR_TILE_M)))
    ny = max(1, int(math.ceil((ymax - ymin) / FLOOR_TILE_M)))
    xs, ys = np.linspace(xmin, xmax, nx + 1), np.linspace(ymin, ymax, ny + 1)
    quads = []
    for i in range(nx):
        for j in range(ny):
            dx, dy = np.array([xs[i + 1] - xs[i], 0, 0.0]), np.array([0, ys[j + 1] - ys[j], 0.0])
            quads.append(Quad(np.array([xs[i], ys[j], 0.0]), dx, dy, "floor"))          # normal +z
            quads.append(Quad(np.array([xs[i], ys[j], height]), dy, dx, "ceiling"))     # normal -z
    return quads


# --------------------------------------------------------------------------- builders

def wall_rectangles(occupied: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Occupied cells merged into rectangles (ix0, iy0, ix1, iy1), inclusive: runs of a row, grown up
    over the rows that have the very same run."""
    h, w = occupied.shape
    rects = []
    open_runs: dict[tuple[int, int], int] = {}  # (x0, x1) -> first row
    for y in range(h + 1):
        runs = set()
        if y < h:
            row = np.concatenate([[False], occupied[y], [False]]).astype(np.int8)
            d = np.diff(row)
            runs = set(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))
        for run in list(open_runs):
            if run not in runs:
                rects.append((run[0], open_runs.pop(run), run[1], y - 1))
        for run in runs:
            open_runs.setdefault(run, y)
    return rects


def scene_from_map(grid: GridMap, wall_height_m: float = 2.6, plain: bool = False, seed: int = 0,
                   px_per_m: float = 100.0) -> Scene:
    """Extrude the occupied cells into walls of ``wall_height_m``; add a floor and a ceiling over the
    known part of the map."""
    if not (wall_height_m > 0):
        raise SceneError(f"wall height must be positive, got {wall_height_m}")
    occ = grid.occupied
    if not occ.any():
        raise SceneError(f"map {grid.source or '(in memory)'} has no occupied cells to extrude")
    r = grid.resolution_m
    c, s = math.cos(grid.origin_yaw_rad), math.sin(grid.origin_yaw_rad)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    origin = np.array([grid.origin_x_m, grid.origin_y_m, 0.0])
    quads = []
    for x0, y0, x1, y1 in wall_rectangles(occ):
        centre_local = np.array([(x0 + x1 + 1) / 2 * r, (y0 + y1 + 1) / 2 * r, wall_height_m / 2])
        size = np.array([(x1 - x0 + 1) * r, (y1 - y0 + 1) * r, wall_height_m])
        faces = box_quads(origin + rot @ centre_local, size, rot, "wall", top=False)
        # keep a side only if it faces a cell that is not occupied (others are inside the wall mass)
        sides = [occ[y0:y1 + 1, x1 + 1].all() if x1 + 1 < occ.shape[1] else False,
                 occ[y0:y1 + 1, x0 - 1].all() if x0 > 0 else False,
                 occ[y1 + 1, x0:x1 + 1].all() if y1 + 1 < occ.shape[0] else False,
                 occ[y0 - 1, x0:x1 + 1].all() if y0 > 0 else False]
        quads += [f for f, hidden in zip(faces, sides) if not hidden]
    known = ~grid.unknown
    iy, ix = np.nonzero(known)
    corners = np.array([[ix.min(), iy.min()], [ix.max() + 1, iy.min()], [ix.min(), iy.max() + 1],
                        [ix.max() + 1, iy.max() + 1]]) * r
    if grid.origin_yaw_rad != 0:
        log.warning("map yaw %.3f rad: the floor and ceiling are axis-aligned boxes around the known area",
                    grid.origin_yaw_rad)
    world = (rot[:2, :2] @ corners.T).T + origin[:2]
    quads += _floor_and_ceiling(world[:, 0].min(), world[:, 0].max(), world[:, 1].min(), world[:, 1].max(),
                                wall_height_m)
    return scene_from_quads(quads, seed, plain, px_per_m, source=f"map:{grid.source}")


def _pose(text: str | None) -> np.ndarray:
    """SDF ``x y z roll pitch yaw`` -> 4x4."""
    vals = [float(v) for v in (text or "").split()] if text else []
    vals = (vals + [0.0] * 6)[:6]
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(vals[3], vals[4], vals[5])
    t[:3, 3] = vals[:3]
    return t


def scene_from_world(path: str | Path, plain: bool = False, seed: int = 0, px_per_m: float = 100.0) -> Scene:
    """A Gazebo SDF world of boxes: world_from_collision = model (its <state> pose when the world has
    one, as Gazebo applies it on load) x link x collision. Non-box geometry is skipped with a warning.
    A floor and a ceiling (at the tallest box top) cover the boxes' footprint."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"world {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"world {path} is not valid XML: {exc}") from None
    world = root.find("world")
    if world is None:
        raise SceneError(f"world {path}: no <world> element")
    state_pose = {}
    for st in world.findall("state/model"):
        if st.find("pose") is not None:
            state_pose[st.get("name")] = st.find("pose").text
    quads, skipped = [], set()
    for model in world.findall("model"):
        name = model.get("name", "")
        w_model = _pose(state_pose.get(name, model.findtext("pose")))
        for link in model.findall("link"):
            w_link = w_model @ _pose(link.findtext("pose"))
            for col in link.findall("collision"):
                geom = col.find("geometry")
                if geom is None:
                    continue
                box = geom.find("box")
                if box is None:
                    kinds = [g.tag for g in geom]
                    if kinds != ["plane"]:
                        skipped.update(kinds)
                    continue
                size = [float(v) for v in box.findtext("size", "1 1 1").split()]
                w_col = w_link @ _pose(col.findtext("pose"))
                quads += box_quads(w_col[:3, 3], size, w_col[:3, :3], "wall", top=True, bottom=False)
    if skipped:
        warnings_msg = ", ".join(sorted(skipped))
        log.warning("world %s: skipped geometry that is not a box: %s", path, warnings_msg)
    if not quads:
        raise SceneError(f"world {path} has no box geometry")
    pts = np.concatenate([[q.corner, q.corner + q.edge_u, q.corner + q.edge_v, q.corner + q.edge_u + q.edge_v]
                          for q in quads])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    quads += _floor_and_ceiling(lo[0] - 0.2, hi[0] + 0.2, lo[1] - 0.2, hi[1] + 0.2, float(hi[2]))
    return scene_from_quads(quads, seed, plain, px_per_m, source=f"world:{path}")


def _dae_up_axis(path: Path) -> str:
    try:
        for _, el in ET.iterparse(path):
            if el.tag.endswith("up_axis"):
                return (el.text or "Z_UP").strip().upper()[0]
    except ET.ParseError:
        pass
    return "Z"


def scene_from_mesh(path: str | Path, up: str | None = None) -> Scene:
    """A mesh file (PLY, OBJ, GLB/GLTF, DAE, ...) read with trimesh. Its texture (through UVs) or vertex
    colours are kept; a missing texture or referenced file is a warning, not an error. ``up``: the
    file's up axis ("y" or "z"); default z, y for GLB/GLTF (their spec), the <up_axis> for DAE."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise SceneError(f"mesh {path} does not exist")
    caught: list[str] = []
    handler = _ListHandler(caught)
    tlog = logging.getLogger("trimesh")
    tlog.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as wlist:
            warnings.simplefilter("always")
            try:
                loaded = trimesh.load(path, force="mesh", process=False)
            except Exception as exc:  # trimesh raises many types for bad files
                raise SceneError(f"mesh {path} cannot be read: {exc}") from None
        caught += [str(w.message) for w in wlist]
    finally:
        tlog.removeHandler(handler)
    for msg in caught:
        log.warning("mesh %s: %s", path, msg)
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise SceneError(f"mesh {path} holds no triangles")
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    if up is None:
        suffix = path.suffix.lower()
        up = "y" if suffix in (".glb", ".gltf") else (_dae_up_axis(path).lower() if suffix == ".dae" else "z")
    if up == "y":  # y-up to z-up: (x, y, z) -> (x, -z, y)
        verts = np.stack([verts[:, 0], -verts[:, 2], verts[:, 1]], axis=1)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    vis = loaded.visual
    uv = texture = colors = None
    if getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None:
        image = getattr(getattr(vis, "material", None), "image", None)
        if image is None:
            image = getattr(getattr(vis, "material", None), "baseColorTexture", None)
        if image is not None:
            uv = np.asarray(vis.uv, dtype=np.float32) % 1.0
            texture = np.asarray(image.convert("RGB"))
        else:
            log.warning("mesh %s: its texture image is missing; using its material colour", path)
            colors = np.tile(_material_colour(vis), (len(verts), 1))
    elif getattr(vis, "kind", None) in ("vertex", "face"):
        colors = np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8)
    else:
        log.warning("mesh %s has no colours or texture; it renders grey", path)
    return Scene(verts, faces, uv=uv, texture=texture, vertex_colors=colors, source=f"mesh:{path}")


def _material_colour(vis) -> np.ndarray:
    mat = getattr(vis, "material", None)
    for attr in ("main_color", "baseColorFactor", "diffuse"):
        val = getattr(mat, attr, None)
        if val is not None:
            return np.asarray(val)[:3].astype(np.uint8)
    return np.array([180, 180, 180], dtype=np.uint8)


class _ListHandler(logging.Handler):
    def __init__(self, sink: list[str]):
        super().__init__(logging.WARNING)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        self.sink.append(record.getMessage())


# --------------------------------------------------------------------------- files

def save_scene(scene: Scene, path: str | Path) -> Path:
    """Binary little-endian PLY; a textured scene also writes ``<stem>_texture.png`` beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n, m = len(scene.vertices), len(scene.faces)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", f"comment scanbot scene: {scene.source}"]
    if scene.texture is not None:
        tex_name = f"{path.stem}_texture.png"
        with atomic_path(path.with_name(tex_name)) as tmp:
            Image.fromarray(scene.texture).save(tmp)
        header.append(f"comment TextureFile {tex_name}")
        fields += [("s", "<f4"), ("t", "<f4")]
    elif scene.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    header.append(f"element vertex {n}")
    ply_type = {"<f4": "float", "u1": "uchar"}
    header += [f"property {ply_type[t]} {name}" for name, t in fields]
    header += [f"element face {m}", "property list uchar int vertex_indices", "end_header"]
    vert = np.zeros(n, dtype=fields)
    vert["x"], vert["y"], vert["z"] = scene.vertices.T.astype(np.float32)
    if scene.texture is not None:
        vert["s"], vert["t"] = scene.uv.T
    elif scene.vertex_colors is not None:
        vert["red"], vert["green"], vert["blue"] = scene.vertex_colors.T
    face = np.zeros(m, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"] = 3
    face["i"] = scene.faces
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode())
        f.write(vert.tobytes())
        f.write(face.tobytes())
    return path


def load_scene(path: str | Path) -> Scene:
    """Read a scene: a scanbot scene PLY, any mesh trimesh reads, or a Gazebo ``.world``/``.sdf``."""
    path = Path(path)
    if path.suffix.lower() in (".world", ".sdf"):
        return scene_from_world(path)
    return scene_from_mesh(path, up="z" if path.suffix.lower() == ".ply" else None)
