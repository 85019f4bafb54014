"""Scenes: textured triangle meshes in the world frame, and the scene built from a map.

A Scene is the ground-truth surface for rendering and, later, for the report's mesh metrics. Colour
comes from textures through per-vertex UVs (v up, OpenGL style) or from vertex colours. Saved as binary
PLY with ``comment TextureFile <name>.png`` per texture and a ``texnumber`` per face. Mesh files are read
in ``meshes.py``, Gazebo worlds in ``sdf.py``.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import sparse

from scanbot.errors import ScanbotError
from scanbot.formats import atomic_path
from scanbot.gridmap import GridMap
from scanbot.scene.config import WALL_HEIGHT_M

log = logging.getLogger(__name__)

ATLAS_MAX_PX = 4096 * 4096
"""Largest texture atlas; the texel size grows for large buildings to stay under it."""


class SceneError(ScanbotError):
    """A scene file or world cannot be read or makes no sense."""


@dataclass
class Scene:
    """A triangle mesh in world metres (z up). vertices (N, 3) float64; faces (M, 3) int64.

    Colour: a face with ``face_texture[f] = k >= 0`` samples ``textures[k]`` (Ht, Wt, 3) uint8 through the
    per-vertex ``uv`` (N, 2) float32 (v up, OpenGL style; outside [0, 1] the texture repeats); any other
    face interpolates ``vertex_colors`` (N, 3) uint8, grey when there are none. ``stats`` holds counts the
    builder reports (models, meshes, ...)."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    textures: list[np.ndarray] = field(default_factory=list)
    face_texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    source: str = ""
    stats: dict = field(default_factory=dict)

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
        if self.vertex_colors is not None:
            out = np.clip((self.vertex_colors[corners].astype(float) * w[:, :, None]).sum(axis=1), 0,
                          255).astype(np.uint8)
        else:
            out = np.full((len(face_ids), 3), 180, dtype=np.uint8)
        if self.uv is None or not self.textures:
            return out
        tex_of = (np.zeros(len(face_ids), dtype=np.int64) if self.face_texture is None
                  else self.face_texture[face_ids])
        for k in np.unique(tex_of[tex_of >= 0]):
            sel = np.flatnonzero(tex_of == k)
            tuv = (self.uv[corners[sel]].astype(np.float64) * w[sel, :, None]).sum(axis=1) % 1.0
            image = self.textures[k]
            th, tw = image.shape[:2]
            col = np.clip((tuv[:, 0] * tw).astype(np.int64), 0, tw - 1)
            row = np.clip(((1.0 - tuv[:, 1]) * th).astype(np.int64), 0, th - 1)
            out[sel] = image[row, col]
        return out

    def transformed(self, world_from_part: np.ndarray, source: str | None = None) -> "Scene":
        """The same surface moved by a 4x4 affine map (rotation, translation, scale); textures shared."""
        verts = self.vertices @ world_from_part[:3, :3].T + world_from_part[:3, 3]
        return Scene(verts, self.faces, self.uv, self.textures, self.face_texture, self.vertex_colors,
                     self.source if source is None else source)


def merge_scenes(parts: list[Scene], source: str = "") -> Scene:
    """One scene of several: faces re-indexed, textures appended once each (parts that share a texture
    array share its slot)."""
    parts = [p for p in parts if len(p.faces)]
    if not parts:
        raise SceneError(f"{source or 'the scene'} holds no triangles")
    slots: dict[int, int] = {}
    textures: list[np.ndarray] = []
    verts, faces, uvs, cols, ftex = [], [], [], [], []
    base = 0
    any_uv = any(p.uv is not None and p.textures for p in parts)
    for p in parts:
        n = len(p.vertices)
        verts.append(p.vertices)
        faces.append(p.faces + base)
        base += n
        cols.append(p.vertex_colors if p.vertex_colors is not None else np.full((n, 3), 180, np.uint8))
        if any_uv:
            uvs.append(p.uv if p.uv is not None else np.zeros((n, 2), np.float32))
        local = np.full(len(p.faces), -1, dtype=np.int32)
        if p.uv is not None and p.textures:
            mapping = np.array([slots.setdefault(id(t), len(slots)) for t in p.textures])
            for t in p.textures:
                if slots[id(t)] == len(textures):
                    textures.append(t)
            pf = np.zeros(len(p.faces), np.int64) if p.face_texture is None else p.face_texture
            local = np.where(pf >= 0, mapping[np.maximum(pf, 0)], -1).astype(np.int32)
        ftex.append(local)
    return Scene(np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs).astype(np.float32) if any_uv
                 else None, textures, np.concatenate(ftex) if textures else None, np.concatenate(cols), source)


# --------------------------------------------------------------------------- quads and textures

@dataclass
class Quad:
    """A planar rectangle: corner + two edge vectors (metres). Its texture is width x height metres."""

    corner: np.ndarray
    edge_u: np.ndarray
    edge_v: np.ndarray
    kind: str  # "wall" | "floor" | "ceiling" | "box"


def _linear(n: int, g: int) -> sparse.csr_matrix:
    """(n, g) weights of linear interpolation from g knots to n samples, knots stretched over
    round(g n / (g - 1)) samples and the first n kept (scipy.ndimage.zoom's order-1 grid, 3-5x faster)."""
    x = np.arange(n) * (g - 1) / (int(round(g * n / (g - 1))) - 1)
    i0 = np.minimum(np.floor(x).astype(np.int64), g - 1)
    f = x - i0
    cols = np.stack([i0, np.minimum(i0 + 1, g - 1)], axis=1).ravel()
    return sparse.csr_matrix((np.stack([1 - f, f], axis=1).ravel(), (np.repeat(np.arange(n), 2), cols)),
                             shape=(n, g))


def _noise(h: int, w: int, cell_px: float, knots: np.ndarray) -> np.ndarray:
    """Smooth noise in [0, 1] with features about ``cell_px`` pixels wide: random ``knots``
    (from ``_knots``), linearly interpolated."""
    gh, gw = knots.shape
    return np.asarray((_linear(w, gw) @ (_linear(h, gh) @ knots).T).T)


def _knots(h: int, w: int, cell_px: float, rng: np.random.Generator) -> np.ndarray:
    return rng.random((max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)))


def _hsv_to_rgb(h, s, v):
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]


NOISE_SCALES = ((0.02, 0.10), (0.08, 0.15), (0.3, 0.20), (1.0, 0.20))
"""(feature size in metres, amplitude) of the texture's shading noise."""


def texture_painter(h: int, w: int, px_per_m: float, rng: np.random.Generator, kind: str,
                    plain: bool) -> Callable[[], np.ndarray]:
    """A (h, w, 3) uint8 texture, in two steps: every random number it needs is drawn from ``rng`` now,
    and the function returned paints it (no randomness left, so textures paint in parallel threads and
    come out the same). A base colour of its own, patterns at several scales (2 cm to 1 m).
    ``plain``: one flat colour, the blank wall that defeats registration."""
    if plain:
        grey = {"floor": 150, "ceiling": 235}.get(kind, 215)
        return lambda: np.full((h, w, 3), grey, dtype=np.uint8)
    base = np.array(_hsv_to_rgb(rng.random(), rng.uniform(0.25, 0.7), rng.uniform(0.55, 0.9)))
    accent = np.array(_hsv_to_rgb(rng.random(), rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8)))
    shading = [(amp, max(scale_m * px_per_m, 1.0)) for scale_m, amp in NOISE_SCALES]
    shading = [(amp, cell, _knots(h, w, cell, rng)) for amp, cell in shading]
    pattern = int(rng.integers(0, 4))
    period = rng.uniform(0.15, 0.8)
    angle = rng.uniform(0, np.pi) if pattern == 0 else None
    blobs = _knots(h, w, period * px_per_m, rng) if pattern == 2 else None

    def paint() -> np.ndarray:
        shade = np.zeros((h, w))
        for amp, cell, knots in shading:
            shade += amp * (_noise(h, w, cell, knots) - 0.5)
        yy, xx = np.arange(h)[:, None] / px_per_m, np.arange(w)[None, :] / px_per_m  # broadcast
        if pattern == 0:      # stripes at a random angle
            mask = (np.sin((xx * np.cos(angle) + yy * np.sin(angle)) * 2 * np.pi / period) > 0.3)
        elif pattern == 1:    # tiles / checker
            mask = ((np.floor(xx / period) + np.floor(yy / period)) % 2) == 0
        elif pattern == 2:    # blobs
            mask = _noise(h, w, period * px_per_m, blobs) > 0.6
        else:                 # grid lines
            mask = ((xx % period) < 0.03) | ((yy % period) < 0.03)
        mixed = (1 - 0.55) * base + 0.55 * accent  # the accent colour where the pattern is, else the base
        img = np.where(np.broadcast_to(mask, (h, w))[..., None], mixed, base)
        img *= 1.0 + shade[..., None]
        img *= 255
        return np.clip(img, 0, 255, out=img).astype(np.uint8)

    return paint


def procedural_texture(h: int, w: int, px_per_m: float, rng: np.random.Generator, kind: str,
                       plain: bool) -> np.ndarray:
    """A (h, w, 3) uint8 texture (see ``texture_painter``), painted at once."""
    return texture_painter(h, w, px_per_m, rng, kind, plain)()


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
    painters = [texture_painter(h, w, ppm, rng, q.kind, plain) for q, (h, w) in zip(quads, sizes)]

    def paint(k: int) -> None:
        (h, w), (r0, c0) = sizes[k], pos[k]
        atlas[r0:r0 + h, c0:c0 + w] = painters[k]()

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # numpy paints outside the GIL
        list(pool.map(paint, range(len(quads))))
    verts, uvs, faces = [], [], []
    for k, (q, (h, w), (r0, c0)) in enumerate(zip(quads, sizes, pos)):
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
                 uv=np.array(uvs, dtype=np.float32), textures=[atlas],
                 face_texture=np.zeros(len(faces), dtype=np.int32), source=source)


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


def tiles(xmin: float, xmax: float, ymin: float, ymax: float, z: float, kind: str) -> list[Quad]:
    """A horizontal rectangle cut into tiles of about ``FLOOR_TILE_M``; a "ceiling" faces down, any other
    kind up."""
    nx = max(1, int(math.ceil((xmax - xmin) / FLOOR_TILE_M)))
    ny = max(1, int(math.ceil((ymax - ymin) / FLOOR_TILE_M)))
    xs, ys = np.linspace(xmin, xmax, nx + 1), np.linspace(ymin, ymax, ny + 1)
    quads = []
    for i in range(nx):
        for j in range(ny):
            dx, dy = np.array([xs[i + 1] - xs[i], 0, 0.0]), np.array([0, ys[j + 1] - ys[j], 0.0])
            eu, ev = (dy, dx) if kind == "ceiling" else (dx, dy)
            quads.append(Quad(np.array([xs[i], ys[j], z]), eu, ev, kind))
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


def scene_from_map(grid: GridMap, wall_height_m: float = WALL_HEIGHT_M, plain: bool = False, seed: int = 0,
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
    box = (world[:, 0].min(), world[:, 0].max(), world[:, 1].min(), world[:, 1].max())
    quads += [q for pair in zip(tiles(*box, 0.0, "floor"), tiles(*box, wall_height_m, "ceiling")) for q in pair]
    return scene_from_quads(quads, seed, plain, px_per_m, source=f"map:{grid.source}")


# --------------------------------------------------------------------------- files

PLY_COMMENT = "scanbot scene"


def save_scene(scene: Scene, path: str | Path) -> Path:
    """Binary little-endian PLY: x y z, s t when textured, red green blue when coloured, and per face its
    vertex_indices and, when textured, ``texnumber`` (the MeshLab convention: the k-th
    ``comment TextureFile`` image; -1 = vertex colours). Textures: ``<stem>_texture_<k>.png`` beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n, m = len(scene.vertices), len(scene.faces)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    header = ["ply", "format binary_little_endian 1.0", f"comment {PLY_COMMENT}: {scene.source}"]
    textured = scene.uv is not None and bool(scene.textures)

    def write_png(k: int) -> None:
        with atomic_path(path.with_name(f"{path.stem}_texture_{k}.png")) as tmp:
            Image.fromarray(scene.textures[k]).save(tmp, compress_level=1)

    # the PNGs encode in threads (Pillow's encoder runs outside the GIL) while the PLY is written; the PLY
    # is renamed into place last
    pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    pngs = [pool.submit(write_png, k) for k in range(len(scene.textures))] if textured else []
    if textured:
        header += [f"comment TextureFile {path.stem}_texture_{k}.png" for k in range(len(scene.textures))]
        fields += [("s", "<f4"), ("t", "<f4")]
    if scene.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    header.append(f"element vertex {n}")
    ply_type = {"<f4": "float", "u1": "uchar", "<i4": "int"}
    header += [f"property {ply_type[t]} {name}" for name, t in fields]
    face_fields = [("n", "u1"), ("i", "<i4", (3,))] + ([("texnumber", "<i4")] if textured else [])
    header += [f"element face {m}", "property list uchar int vertex_indices"]
    header += ["property int texnumber"] if textured else []
    header.append("end_header")
    vert = np.zeros(n, dtype=fields)
    vert["x"], vert["y"], vert["z"] = scene.vertices.T.astype(np.float32)
    if textured:
        vert["s"], vert["t"] = scene.uv.T
    if scene.vertex_colors is not None:
        vert["red"], vert["green"], vert["blue"] = scene.vertex_colors.T
    face = np.zeros(m, dtype=face_fields)
    face["n"] = 3
    face["i"] = scene.faces
    if textured:
        face["texnumber"] = (np.zeros(m, np.int32) if scene.face_texture is None else scene.face_texture)
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(("\n".join(header) + "\n").encode())
                f.write(vert.tobytes())
                f.write(face.tobytes())
            for png in pngs:  # the PLY appears only once its textures are all written: a scene is done
                png.result()  # when its PLY exists (raises what a texture write raised)
    finally:
        pool.shutdown()
    return path


def _read_scene_ply(path: Path, textures: bool = True) -> Scene:
    """Read back what save_scene wrote (its header names every property; nothing else is accepted).
    ``textures=False``: geometry and vertex colours only (the texture images are not read)."""
    raw = path.read_bytes()
    end = raw.find(b"end_header\n")
    if end < 0:
        raise SceneError(f"scene {path}: no end_header")
    lines = raw[:end].decode("ascii", "replace").splitlines()
    texture_list, vfields, ffields, element, counts, source = [], [], [], None, {}, ""
    np_type = {"float": "<f4", "uchar": "u1", "int": "<i4"}
    for line in lines:
        words = line.split()
        if line.startswith(f"comment {PLY_COMMENT}:"):
            source = line.split(":", 1)[1].strip()
        elif words[:2] == ["comment", "TextureFile"] and textures:
            tex_path = path.with_name(" ".join(words[2:]))
            if not tex_path.is_file():
                raise SceneError(f"scene {path}: its texture {tex_path.name} is missing")
            texture_list.append(np.asarray(Image.open(tex_path).convert("RGB")))
        elif words[:1] == ["element"]:
            element, counts[words[1]] = words[1], int(words[2])
        elif words[:2] == ["property", "list"]:
            ffields += [("n", "u1"), ("i", "<i4", (3,))]
        elif words[:1] == ["property"]:
            (vfields if element == "vertex" else ffields).append((words[2], np_type[words[1]]))
    vdt, fdt = np.dtype(vfields), np.dtype(ffields)
    body = end + len(b"end_header\n")
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if len(raw) < body + nv * vdt.itemsize + nf * fdt.itemsize:
        raise SceneError(f"scene {path} is cut short")
    vert = np.frombuffer(raw, vdt, nv, body)
    face = np.frombuffer(raw, fdt, nf, body + nv * vdt.itemsize)
    names = vdt.names
    uv = np.stack([vert["s"], vert["t"]], axis=1).astype(np.float32) if "s" in names and texture_list else None
    cols = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1) if "red" in names else None
    ftex = (face["texnumber"].astype(np.int32) if "texnumber" in fdt.names else np.zeros(nf, np.int32)) \
        if texture_list else None
    return Scene(np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64),
                 face["i"].astype(np.int64), uv, texture_list, ftex, cols, source)
