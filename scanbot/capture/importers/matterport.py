"""Matterport3D skyboxes (the layout MatterSim and vision-and-language work use).

* ``<scan>/matterport_skybox_images/<pano>_skybox<k>_sami.jpg``, k = 0..5: cube faces, W x W (1024), 90 deg;
  0 up, 5 down, 1 -> 2 -> 3 -> 4 turning right seen from above.
* optional ``<pano>_skybox_depth_small.png``: the six faces (512 x 512) side by side in the order 0..5,
  uint16 in 0.25 mm, **range along the ray**, 0 = none (MatterSim's ``scripts/depth_to_skybox.py``);
  without it, ``<scan>/matterport_panorama_depth/<pano>.png`` as HA3D distributes the scans: that same
  image with its first and last face cut off (HA3D's ``concat_skybox.concat``), so faces 1, 2, 3, 4 side
  by side (4 W x W), read as 8 bits (OpenCV's ``imread`` of the uint16 image drops the low byte), so
  6.4 cm per value (``band_faces``).
* poses: ``connectivity/<scan>_connectivity.json``, a list of ``{"image_id", "pose", "height", ...}``;
  ``pose`` is the row-major 4 x 4 world_from_camera (world z up, metres; camera x right, y down, z forward
  through the centre of skybox 3).
* face pixel (u, v) of a W x W face k has the direction ``FACE_ROTATIONS[k] @ n`` in that camera frame,
  n = normalize(((u + 0.5 - W/2) / (W/2), (v + 0.5 - W/2) / (W/2), 1)); for the side faces
  FACE_ROTATIONS[k] = Ry(180 deg) Ry((k - 1) 90 deg), and every face is Ry(180 deg) times MatterSim's
  ``skybox_transforms[k]`` (relative to face 1, in a y-up, -z-forward frame) conjugated by diag(1, -1, -1).

The faces are resampled to one equirectangular panorama with scanbot's pixel <-> ray mapping: colour
bilinear within a face, range by the nearest depth sample (never interpolated across an edge).
"""

from __future__ import annotations

import functools
import json
import math
import re
from pathlib import Path

import cv2
import numpy as np

from scanbot.capture.importers import RawScan, read_image, read_raw_depth
from scanbot.errors import ScanbotError
from scanbot.geometry import pixel_rays

DEPTH_UNIT_M = 0.00025
"""Metres per value of ``_skybox_depth_small.png``."""
PANORAMA_DEPTH_UNIT_M = DEPTH_UNIT_M * 256
"""Metres per value of ``matterport_panorama_depth/<pano>.png``: the 0.25 mm uint16 without its low byte."""

CV_FROM_CAM = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
"""Matterport's camera frame (x right, y down, z forward) from scanbot's (x forward, y left, z up)."""


def _ry(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_FLIP = np.diag([1.0, -1.0, -1.0])
_MATTERSIM = [  # MatterSim's skybox_transforms: face k relative to face 1, y up, -z forward
    np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    np.eye(3),
    np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
    np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]]),
    np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
    np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
]
FACE_ROTATIONS = np.stack([_ry(180.0) @ _FLIP @ t @ _FLIP for t in _MATTERSIM])
"""camera_from_face (3 x 3) of faces 0..5, in Matterport's camera frame."""

_PANO = re.compile(r"^(?P<pano>.+)_skybox0_sami\.jpg$")


@functools.lru_cache(maxsize=4)
def face_sampling(width: int, height: int, face_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every pixel of a width x height panorama: the face it looks into (H, W) int, and the face
    pixel coordinates (u, v) (H, W) float32 of its ray (cv2.remap's: pixel centres at integers). Computed
    once per size: every panorama of a house shares it."""
    d_cv = pixel_rays(width, height).reshape(-1, 3) @ CV_FROM_CAM.T       # rays in the camera frame
    depth_along = np.stack([d_cv @ r[:, 2] for r in FACE_ROTATIONS])      # along each face's axis
    face = np.argmax(depth_along, axis=0)
    n = np.einsum("nj,nji->ni", d_cv, FACE_ROTATIONS[face])              # face_from_camera = R^T
    half = face_px / 2.0
    u = n[:, 0] / n[:, 2] * half + half - 0.5
    v = n[:, 1] / n[:, 2] * half + half - 0.5
    shape = (height, width)
    return face.reshape(shape), u.reshape(shape).astype(np.float32), v.reshape(shape).astype(np.float32)


def skybox_to_equirect(faces: list[np.ndarray], depth_faces: list[np.ndarray] | None,
                       width: int) -> tuple[np.ndarray, np.ndarray]:
    """Six colour faces (W x W x 3) and optional six range faces (metres, 0 = none) -> an equirectangular
    (width x width/2) colour image and range image (0 where there is no depth)."""
    height = width // 2
    face_px = faces[0].shape[0]
    face, u, v = face_sampling(width, height, face_px)
    strip = np.concatenate(faces, axis=0)  # faces stacked downwards: face k's rows k W .. k W + W - 1
    rows = np.clip(v, 0, face_px - 1) + face.astype(np.float32) * face_px
    rgb = cv2.remap(strip, np.clip(u, 0, face_px - 1), rows, cv2.INTER_LINEAR)
    range_m = np.zeros((height, width), np.float32)
    if depth_faces is not None:
        dpx = depth_faces[0].shape[0]
        scale = dpx / face_px
        du = np.clip(np.floor((u + 0.5) * scale), 0, dpx - 1).astype(np.int64)
        dv = np.clip(np.floor((v + 0.5) * scale), 0, dpx - 1).astype(np.int64)
        range_m = np.stack(depth_faces)[face, dv, du].astype(np.float32)
    return rgb, range_m


def read_raw_depth_any(path: Path) -> np.ndarray:
    """A depth band image's values: its first channel when it is stored as RGB."""
    from PIL import Image
    try:
        with Image.open(path) as im:
            raw = np.asarray(im)
    except Exception as exc:
        raise ScanbotError(f"depth image {path} cannot be read: {exc}") from None
    return raw[..., 0] if raw.ndim == 3 else raw


def band_faces(raw: np.ndarray) -> list[np.ndarray]:
    """HA3D's depth band (faces 1 -> 4 of ``_skybox_depth_small.png`` side by side, ``PANORAMA_DEPTH_UNIT_M``
    per value, 0 = none) as the six range faces in metres, the top and bottom ones empty. The band is
    truncated to 8 bits, so a value v stands for [v, v + 1) units: its centre is taken."""
    if raw.ndim != 2 or raw.shape[1] != 4 * raw.shape[0]:
        raise ScanbotError(f"a panorama depth band must be 4 square faces side by side, got shape {raw.shape}")
    side = raw.shape[0]
    metres = np.where(raw > 0, (raw.astype(np.float32) + 0.5) * PANORAMA_DEPTH_UNIT_M, 0.0).astype(np.float32)
    empty = np.zeros((side, side), np.float32)
    return [empty] + [metres[:, k * side:(k + 1) * side] for k in range(4)] + [empty]


def read_connectivity(path: Path) -> dict[str, np.ndarray]:
    """image_id -> world_from_cam in scanbot's camera frame. One-line errors name the file and entry."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScanbotError(f"{path} is not a connectivity JSON file: {exc}") from None
    except RecursionError:
        raise ScanbotError(f"{path} is nested too deeply to be a connectivity JSON file") from None
    if not isinstance(doc, list):
        raise ScanbotError(f"{path}: expected a list of panoramas, got {type(doc).__name__}")
    poses = {}
    for k, entry in enumerate(doc):
        where = f"{path}, entry {k + 1}"
        if not isinstance(entry, dict) or "image_id" not in entry or "pose" not in entry:
            raise ScanbotError(f"{where}: needs image_id and pose")
        pid = str(entry["image_id"])
        if pid in poses:
            raise ScanbotError(f"{where}: image_id {pid!r} appears twice")
        try:
            m = np.asarray(entry["pose"], dtype=float).reshape(4, 4)
        except (TypeError, ValueError, OverflowError):
            raise ScanbotError(f"{where} ({pid}): pose must be 16 numbers (a row-major 4 x 4)") from None
        r = m[:3, :3]
        with np.errstate(over="ignore", invalid="ignore"):  # huge entries: not a rotation, said below
            rigid = (np.all(np.isfinite(m)) and np.allclose(r.T @ r, np.eye(3), atol=1e-3)
                     and np.linalg.det(r) > 0 and np.allclose(m[3], [0, 0, 0, 1]))
        if not rigid:
            raise ScanbotError(f"{where} ({pid}): pose is not a rigid transform")
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3] = r @ CV_FROM_CAM
        world_from_cam[:3, 3] = m[:3, 3]
        poses[pid] = world_from_cam
    return poses


def find_connectivity(scan_dir: Path) -> Path | None:
    """``connectivity/<scan>_connectivity.json`` beside the scan folder or in a folder above it."""
    name = scan_dir.resolve().name
    for folder in [scan_dir.resolve()] + list(scan_dir.resolve().parents):
        candidate = folder / "connectivity" / f"{name}_connectivity.json"
        if candidate.is_file():
            return candidate
    return None


def scan_folder(scan_dir: Path, connectivity: Path | None = None, width: int = 2048) -> list[RawScan]:
    scan_dir = Path(scan_dir)
    sky = scan_dir / "matterport_skybox_images"
    if not sky.is_dir():
        raise ScanbotError(f"{scan_dir} is not a Matterport3D scan folder (no matterport_skybox_images/)")
    if width < 16 or width % 2:
        raise ScanbotError(f"--width must be an even number of pixels >= 16, got {width}")
    conn = Path(connectivity) if connectivity else find_connectivity(scan_dir)
    if conn is None:
        raise ScanbotError(f"no poses for {scan_dir}: connectivity/{scan_dir.resolve().name}_connectivity.json "
                           "is not beside it or above it; pass --connectivity FILE")
    poses = read_connectivity(conn)
    panos = sorted(m.group("pano") for p in sky.iterdir() if (m := _PANO.match(p.name)))
    if not panos:
        raise ScanbotError(f"{sky} holds no <pano>_skybox0_sami.jpg faces")
    scans = []
    for pano in panos:
        face_paths = [sky / f"{pano}_skybox{k}_sami.jpg" for k in range(6)]
        depth_path = sky / f"{pano}_skybox_depth_small.png"
        band_path = scan_dir / "matterport_panorama_depth" / f"{pano}.png"

        def load(face_paths=face_paths, depth_path=depth_path, band_path=band_path):
            faces = []
            for p in face_paths:
                img = read_image(p)
                if img.shape[0] != img.shape[1] or (faces and img.shape != faces[0].shape):
                    raise ScanbotError(f"{p}: faces must be square and of one size, got {img.shape[1]}x{img.shape[0]}")
                faces.append(img)
            depth_faces = None
            if depth_path.is_file():
                raw = read_raw_depth(depth_path)
                if raw.shape[1] != 6 * raw.shape[0]:
                    raise ScanbotError(f"{depth_path}: expected six square faces side by side, got "
                                       f"{raw.shape[1]}x{raw.shape[0]}")
                side = raw.shape[0]
                depth_faces = [raw[:, k * side:(k + 1) * side].astype(np.float32) * DEPTH_UNIT_M for k in range(6)]
            if depth_faces is None and band_path.is_file():
                depth_faces = band_faces(read_raw_depth_any(band_path))
            rgb, range_m = skybox_to_equirect(faces, depth_faces, width)
            return rgb, (range_m if depth_faces is not None else None)

        scans.append(RawScan(pano, face_paths[3], depth_path if depth_path.is_file() or not band_path.is_file()
                             else band_path, load, poses.get(pano)))
    return scans
