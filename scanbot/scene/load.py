"""One reader for every kind of scene (``load_scene``): a scanbot scene PLY (scene.py), a mesh file
(meshes.py) or a Gazebo world (sdf.py). It sits above the three, so that none of them imports another
back."""

from __future__ import annotations

from pathlib import Path

from scanbot.scene.meshes import scene_from_mesh
from scanbot.scene.scene import PLY_COMMENT, Scene, SceneError, _read_scene_ply
from scanbot.scene.sdf import scene_from_world


def load_scene(path: str | Path, model_path: tuple[str | Path, ...] = (), textures: bool = True) -> Scene:
    """Read a scene: a scanbot scene PLY, any mesh file ``scene_from_mesh`` reads, or a Gazebo
    ``.world``/``.sdf`` (models found through ``model_path`` and the environment's model path).
    ``textures=False`` skips a scene PLY's texture images (for geometry-only work)."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene {path} does not exist")
    if path.suffix.lower() in (".yaml", ".yml"):
        raise SceneError(f"{path} is a map, not a scene; build one with: scanbot scene {path} -o SCENE.ply")
    if path.suffix.lower() in (".world", ".sdf"):
        return scene_from_world(path, model_path=model_path)
    if path.suffix.lower() == ".ply":
        with open(path, "rb") as f:
            head = f.read(200)
        if f"comment {PLY_COMMENT}".encode() in head:
            return _read_scene_ply(path, textures)
    return scene_from_mesh(path, up="z" if path.suffix.lower() == ".ply" else None)
