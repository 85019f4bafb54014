"""Mesh files as scenes: COLLADA read as COLLADA means it (pycollada), other formats through trimesh.

Every reader returns a ``Scene`` in metres with z up: the file's own unit and up axis where it states
them (COLLADA ``<unit meter>`` and ``<up_axis>``; glTF is metres and y up by its spec), ``scale`` and
``up`` to override. Textures are looked up the way Gazebo looks them up (``texture_dirs``).
"""

from __future__ import annotations

import logging
import urllib.parse
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from scanbot.scene.scene import Scene, SceneError, merge_scenes

log = logging.getLogger(__name__)

UP_TO_Z = {
    "Z": np.eye(3),
    "Y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),   # (x, y, z) y-up -> (x, -z, y)
    "X": np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]]),  # COLLADA X_UP: right -y, up +x, in +z
}
"""Rotations from a file's up axis to z up (COLLADA 1.4 spec, <up_axis>)."""

MAX_TEXTURE_PX = 2048
"""Textures larger than this on a side are shrunk on load (a 2 k texture over a 5 m wall is 2.5 mm/px)."""

GREY = np.array([180, 180, 180], dtype=np.uint8)


class Textures:
    """Texture images loaded once per file, shrunk to ``MAX_TEXTURE_PX``; shared by every mesh that names
    them, so a model placed a hundred times holds one copy."""

    def __init__(self):
        self._images: dict[Path, np.ndarray] = {}

    def load(self, path: Path) -> np.ndarray | None:
        path = path.resolve()
        if path not in self._images:
            try:
                with Image.open(path) as im:
                    im = im.convert("RGB")
                    if max(im.size) > MAX_TEXTURE_PX:
                        im.thumbnail((MAX_TEXTURE_PX, MAX_TEXTURE_PX))
                    self._images[path] = np.asarray(im)
            except OSError as exc:
                log.warning("texture %s cannot be read (%s); using the material colour", path, exc)
                self._images[path] = None
        return self._images[path]


def model_root(mesh_path: Path) -> Path | None:
    """The Gazebo model folder a mesh belongs to: the nearest folder above it holding a model.config."""
    for folder in list(mesh_path.resolve().parents)[:4]:
        if (folder / "model.config").is_file():
            return folder
    return None


def texture_dirs(mesh_path: Path, extra: tuple[Path, ...] = ()) -> list[Path]:
    """Where Gazebo looks for a mesh's texture, in order: beside the mesh, the model's
    ``materials/textures/``, then ``extra`` (e.g. the folder of the URI that named the mesh)."""
    dirs = [mesh_path.parent]
    root = model_root(mesh_path)
    if root is not None:
        dirs.append(root / "materials" / "textures")
    return dirs + [Path(d) for d in extra]


def find_texture(name: str, mesh_path: Path, extra: tuple[Path, ...] = ()) -> Path | None:
    """A texture a mesh names (``init_from``, ``map_Kd``): as written relative to the mesh, else its file
    name in each of ``texture_dirs``."""
    name = urllib.parse.unquote(name.removeprefix("file://"))
    written = Path(name) if Path(name).is_absolute() else mesh_path.parent / name
    if written.is_file():
        return written
    for folder in texture_dirs(mesh_path, extra):
        candidate = folder / Path(name.replace("\\", "/")).name
        if candidate.is_file():
            return candidate
    return None


# --------------------------------------------------------------------------- COLLADA

def read_collada(path: Path, scale: float | None = None, up: str | None = None,
                 textures: Textures | None = None, extra_dirs: tuple[Path, ...] = ()) -> Scene:
    """Every triangle of every geometry instance of the COLLADA file's visual scene, through its node
    transforms (<matrix>, <translate>, <rotate>, <scale>, <instance_node>), scaled by ``<unit meter>``
    (or ``scale``) and turned from ``<up_axis>`` (or ``up``) to z up. Lines and empty geometries are
    skipped; a file without any triangle is an error."""
    import collada
    from collada.lineset import BoundLineSet
    from collada.polylist import BoundPolylist
    from collada.triangleset import BoundTriangleSet

    textures = textures or Textures()
    try:
        dae = collada.Collada(str(path), ignore=[collada.common.DaeUnsupportedError,
                                                 collada.common.DaeBrokenRefError])
    except Exception as exc:  # pycollada raises DaeError subclasses, XML and value errors for bad files
        raise SceneError(f"mesh {path} is not a COLLADA file it can read: {exc}") from None
    unit = float(scale) if scale is not None else float(dae.assetInfo.unitmeter or 1.0)
    axis = (up or dae.assetInfo.upaxis or "Z_UP").strip().upper()[:1]
    if axis not in UP_TO_Z:
        raise SceneError(f"mesh {path}: unknown up axis {axis!r}")
    if dae.scene is None:
        raise SceneError(f"mesh {path} has no <scene> to instance")
    parts, missing = [], set()
    for bound in dae.scene.objects("geometry"):
        for prim in bound.primitives():
            if isinstance(prim, BoundLineSet):
                continue
            if isinstance(prim, BoundPolylist):
                prim = prim.triangleset()
            if not isinstance(prim, BoundTriangleSet) or prim.vertex is None or len(prim.vertex_index) == 0:
                continue
            image, colour = _collada_material(prim.material, path, textures, extra_dirs, missing)
            textured = image is not None and bool(prim.texcoordset)
            # a corner is a (position, texture coordinate) pair: share the corners that are the same
            vi = np.asarray(prim.vertex_index, dtype=np.int64).ravel()
            key = vi * len(prim.texcoordset[0]) + np.asarray(prim.texcoord_indexset[0]).ravel() if textured else vi
            _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
            verts = prim.vertex[vi[first]].astype(np.float64)
            uv = prim.texcoordset[0][np.asarray(prim.texcoord_indexset[0]).ravel()[first]].astype(np.float32) \
                if textured else None
            faces = inverse.reshape(-1, 3).astype(np.int64)
            n = len(verts)
            parts.append(Scene(verts, faces, uv, [image] if uv is not None else [],
                               np.zeros(len(faces), np.int32) if uv is not None else None,
                               np.tile(colour, (n, 1))))
    if not parts:
        raise SceneError(f"mesh {path} holds no triangles")
    merged = merge_scenes(parts, source=f"mesh:{path}")
    merged.vertices = merged.vertices @ (unit * UP_TO_Z[axis]).T
    return merged


def _collada_material(material, path: Path, textures: Textures, extra_dirs, missing: set):
    """(texture image or None, flat RGB colour) of a bound material."""
    from collada.material import Map

    diffuse = getattr(getattr(material, "effect", None), "diffuse", None)
    if isinstance(diffuse, Map):
        image = getattr(getattr(getattr(diffuse, "sampler", None), "surface", None), "image", None)
        name = getattr(image, "path", None)
        if name:
            found = find_texture(name, path, extra_dirs)
            if found is not None:
                loaded = textures.load(found)
                if loaded is not None:
                    return loaded, GREY
            if name not in missing:
                missing.add(name)
                log.warning("mesh %s: its texture %s is not beside it, in its model's materials/textures "
                            "or the URI's folder; flat colour instead", path, name)
        return None, GREY
    if isinstance(diffuse, tuple | list | np.ndarray) and len(diffuse) >= 3:
        return None, np.clip(np.asarray(diffuse[:3], float) * 255, 0, 255).astype(np.uint8)
    return None, GREY


# --------------------------------------------------------------------------- other formats

def _resolver(path: Path, extra_dirs: tuple[Path, ...]):
    """A trimesh resolver that finds what a mesh names (an OBJ's MTL, its textures) the way Gazebo does."""
    import trimesh

    class GazeboResolver(trimesh.resolvers.FilePathResolver):
        def get(self, name: str) -> bytes:
            found = find_texture(name, path, extra_dirs)
            if found is None:
                raise FileNotFoundError(name)
            return found.read_bytes()

    return GazeboResolver(path)


def read_trimesh(path: Path, scale: float | None = None, up: str | None = None,
                 extra_dirs: tuple[Path, ...] = ()) -> Scene:
    """A PLY, OBJ, STL, GLB/GLTF, ... through trimesh: each of its meshes with its texture (through its
    UVs, found as ``find_texture`` finds it) or its vertex colours. Units: metres unless ``scale``; up: y
    for glTF (its spec), else z."""
    import trimesh

    caught: list[str] = []
    handler = _ListHandler(caught)
    tlog = logging.getLogger("trimesh")
    tlog.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as wlist:
            warnings.simplefilter("always")
            try:
                loaded = trimesh.load(path, process=False, resolver=_resolver(path, extra_dirs))
            except Exception as exc:  # trimesh raises many types for bad files
                raise SceneError(f"mesh {path} cannot be read: {exc}") from None
        caught += [str(w.message) for w in wlist]
    finally:
        tlog.removeHandler(handler)
    for msg in caught:
        log.warning("mesh %s: %s", path, msg)
    meshes = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    shared: dict[int, np.ndarray] = {}
    parts = []
    for mesh in meshes:
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        verts = np.asarray(mesh.vertices, dtype=np.float64)
        faces = np.asarray(mesh.faces, dtype=np.int64)
        if verts.ndim != 2 or verts.shape[1] != 3 or not np.isfinite(verts).all():
            raise SceneError(f"mesh {path}: its vertices are not finite 3D points")
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(verts):
            raise SceneError(f"mesh {path}: its faces are not triangles of its vertices")
        vis = mesh.visual
        part = Scene(verts, faces)
        if getattr(vis, "kind", None) == "texture" and getattr(vis, "uv", None) is not None:
            mat = getattr(vis, "material", None)
            image = getattr(mat, "image", None)
            if image is None:
                image = getattr(mat, "baseColorTexture", None)
            if image is not None:
                key = id(image)
                if key not in shared:
                    im = image.convert("RGB")
                    if max(im.size) > MAX_TEXTURE_PX:
                        im.thumbnail((MAX_TEXTURE_PX, MAX_TEXTURE_PX))
                    shared[key] = np.asarray(im)
                part.uv = np.asarray(vis.uv, dtype=np.float32)
                part.textures = [shared[key]]
                part.face_texture = np.zeros(len(faces), np.int32)
            else:
                log.warning("mesh %s: its texture image is missing; using its material colour", path)
                part.vertex_colors = np.tile(_material_colour(mat), (len(verts), 1))
        elif getattr(vis, "kind", None) in ("vertex", "face"):
            part.vertex_colors = np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8)
        else:
            log.warning("mesh %s has no colours or texture; it renders grey", path)
        parts.append(part)
    if not parts:
        raise SceneError(f"mesh {path} holds no triangles")
    merged = merge_scenes(parts, source=f"mesh:{path}")
    if up is None:
        up = "y" if path.suffix.lower() in (".glb", ".gltf") else "z"
    merged.vertices = merged.vertices @ ((1.0 if scale is None else float(scale)) * UP_TO_Z[up.upper()]).T
    return merged


def _material_colour(mat) -> np.ndarray:
    for attr in ("main_color", "baseColorFactor", "diffuse"):
        val = getattr(mat, attr, None)
        if val is not None:
            return np.asarray(val)[:3].astype(np.uint8)
    return GREY


class _ListHandler(logging.Handler):
    def __init__(self, sink: list[str]):
        super().__init__(logging.WARNING)
        self.sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        self.sink.append(record.getMessage())


def scene_from_mesh(path: str | Path, up: str | None = None, scale: float | None = None,
                    textures: Textures | None = None, extra_dirs: tuple[Path, ...] = ()) -> Scene:
    """A mesh file as a scene: COLLADA (.dae) by ``read_collada``, anything else by ``read_trimesh``.
    ``up``: "x", "y" or "z" to override the file's up axis; ``scale``: metres per file unit, to override
    the file's unit. A missing texture is a warning, not an error."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"mesh {path} does not exist")
    if up is not None and up.upper() not in UP_TO_Z:
        raise SceneError(f"up axis must be x, y or z, got {up!r}")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise SceneError(f"scale must be a positive number of metres per unit, got {scale!r}")
    if path.suffix.lower() == ".dae":
        scene = read_collada(path, scale, up, textures, extra_dirs)
    else:
        scene = read_trimesh(path, scale, up, extra_dirs)
    scene.stats = {"meshes": 1, "triangles": len(scene.faces)}
    return scene
