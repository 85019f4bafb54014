"""A panorama as six 90-degree pinhole cube faces (f = c = F/2, pixel i covering [i, i + 1)): the
convention that TSDF fusion (recon/fuse.py) and the COLMAP and nerfstudio exports (export.py) share.
A face's depth is z-depth: the range times the cosine to the face's axis."""

from __future__ import annotations

import numpy as np

from scanbot.geometry import ray_to_pixel

# (forward, right, down) of each face in the camera frame (x forward, y left, z up)
FACES = [((1, 0, 0), (0, -1, 0), (0, 0, -1)), ((-1, 0, 0), (0, 1, 0), (0, 0, -1)),
         ((0, 1, 0), (1, 0, 0), (0, 0, -1)), ((0, -1, 0), (-1, 0, 0), (0, 0, -1)),
         ((0, 0, 1), (0, -1, 0), (1, 0, 0)), ((0, 0, -1), (0, -1, 0), (-1, 0, 0))]


def cam_from_face(k: int) -> np.ndarray:
    """4x4 rotation: face camera (OpenCV: x right, y down, z forward) -> scanbot camera."""
    fwd, right, down = (np.asarray(v, float) for v in FACES[k])
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2] = right, down, fwd
    return t


_LOOKUP: dict[tuple[int, int, int], list] = {}


def _face_lookup(w: int, h: int, size: int) -> list:
    """Per face: the panorama pixel (column, row maps for cv2.remap, whole pixels: nearest sample) of
    every face pixel, and 1 / |ray| (range -> z-depth)."""
    key = (w, h, size)
    if key not in _LOOKUP:
        u = (np.arange(size) + 0.5 - size / 2) / (size / 2)
        uu, vv = np.meshgrid(u, u)
        faces = []
        for k in range(6):
            d = np.stack([uu, vv, np.ones_like(uu)], axis=-1) @ cam_from_face(k)[:3, :3].T
            i, j = ray_to_pixel(d, w, h)
            rows = np.clip(np.rint(i), 0, h - 1).astype(np.float32)
            cols = np.mod(np.rint(j), w).astype(np.float32)
            faces.append((cols, rows, (1.0 / np.linalg.norm(d, axis=-1)).astype(np.float32)))
        _LOOKUP[key] = faces
    return _LOOKUP[key]


def faces_seeing(points_in_cam: np.ndarray, slack: float = 0.1) -> list[int]:
    """The cube faces whose view holds any of these points (camera frame), with a ``slack`` of the
    direction's length around each face's edges so that points near an edge count for both faces."""
    if len(points_in_cam) == 0:
        return []
    fwd = np.array([f[0] for f in FACES], dtype=float)
    comp = points_in_cam @ fwd.T                                    # (N, 6) along each face's axis
    near = comp >= comp.max(axis=1, keepdims=True) - slack * np.linalg.norm(points_in_cam, axis=1, keepdims=True)
    return [int(k) for k in np.flatnonzero(near.any(axis=0))]


def face_images(rgb: np.ndarray, range_m: np.ndarray, size: int, faces=range(6)):
    """Yield (k, colour (F, F, 3) uint8, z-depth (F, F) float32) for the given faces, nearest-pixel sampling."""
    import cv2

    h, w = range_m.shape
    lookup = _face_lookup(w, h, size)
    rgb, range_m = np.ascontiguousarray(rgb), np.ascontiguousarray(range_m, dtype=np.float32)
    for k in faces:
        cols, rows, inv_norm = lookup[k]
        rng = cv2.remap(range_m, cols, rows, cv2.INTER_NEAREST)
        yield k, cv2.remap(rgb, cols, rows, cv2.INTER_NEAREST), rng * inv_norm


def face_size(width: int) -> int:
    return max(16, width // 4)


def cube_faces(rgb: np.ndarray, range_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All six faces: colour (6, F, F, 3) uint8 and z-depth (6, F, F) float32."""
    faces = list(face_images(rgb, range_m, face_size(range_m.shape[1])))
    return np.stack([f[1] for f in faces]), np.stack([f[2] for f in faces])
