"""ASTM E2807 (E57) files, read with pye57 (the maintained binding of libE57Format).

Every ``data3D`` scan becomes one equirectangular RGB-D panorama: its points, in the scan's own frame (the
file's units are metres, as the standard says), are gridded by angle onto the panorama with scanbot's
pixel <-> ray mapping (the scan's x forward, y left, z up; azimuth from +x towards +y, elevation up), the
nearest point winning a pixel; colour from the scan's ``images2D`` spherical image where one is associated
with it (its JPEG or PNG, resized to the panorama; taken to use scanbot's column <-> azimuth mapping),
else from its pinhole images (below), else from the points' ``colorRed/Green/Blue``, else their
intensity, else grey. A structured scan written on that grid comes back pixel for pixel. world_from_cam
is the scan's ``pose`` (rotation quaternion w, x, y, z and translation), identity when it has none.

Pinhole ``images2D`` (``pinholeRepresentation``: ``imageWidth``, ``imageHeight``, ``focalLength``,
``pixelWidth``, ``pixelHeight`` in metres, ``principalPointX/Y`` in pixels) associated with a scan colour
its panorama by projection: the image's ``pose`` is world_from_image (the file-level frame from the
image's; identity when absent), the image frame has x right, y up and the camera looking along -z (the
frame CloudCompare gives its camera sensor, which it poses with this pose as it stands, and the one real
Matterport E57 exports follow), and a point (x, y, z) in it lands at column
u = f / pixelWidth * x / -z + principalPointX, row v = f / pixelHeight * -y / -z + principalPointY, pixel
(col, row) covering [col, col + 1) x [row, row + 1). Each panorama pixel takes the colour (bilinear) of the
image it lands in nearest that image's axis: its measured point where it has a range (so a camera offset
from the scanner is no parallax), its ray's direction where it has none.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scanbot.capture.importers import RawScan
from scanbot.errors import ScanbotError
from scanbot.geometry import ray_to_pixel

log = logging.getLogger(__name__)


def colour_limits(node) -> tuple[np.ndarray, np.ndarray] | None:
    """(minimum, maximum) per channel from a scan's ``colorLimits`` (E57 lets colours be 8- or 16-bit
    integers or floats within those limits), or None when the file does not give them."""
    try:
        if not node.isDefined("colorLimits"):
            return None
        lim = node["colorLimits"]
        lo = np.array([float(lim[f"color{c}Minimum"].value()) for c in ("Red", "Green", "Blue")])
        hi = np.array([float(lim[f"color{c}Maximum"].value()) for c in ("Red", "Green", "Blue")])
    except Exception:  # a malformed limits node: the data's own range decides (to_8bit)
        return None
    return (lo, hi) if np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all() else None


def to_8bit(colours: np.ndarray, limits: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """Colours in the file's own range mapped to 0-255: by its ``colorLimits`` when given, else 0-255 for
    values that fit 8 bits, 0-65535 for values that fit 16 bits, and the data's own range otherwise."""
    c = np.asarray(colours, dtype=np.float64)
    if limits is None:
        finite = c[np.isfinite(c)]
        top = float(finite.max()) if finite.size else 255.0
        bottom = float(finite.min()) if finite.size else 0.0
        if bottom >= 0 and top <= 255:
            limits = (np.zeros(3), np.full(3, 255.0))
        elif bottom >= 0 and top <= 65535:
            limits = (np.zeros(3), np.full(3, 65535.0))
        else:
            limits = (np.full(3, bottom), np.full(3, max(top, bottom + 1e-12)))
    lo, hi = limits
    return np.clip(np.nan_to_num((c - lo) / (hi - lo) * 255.0), 0, 255).round().astype(np.uint8)


def grid_points(points: np.ndarray, colours: np.ndarray | None, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) in the camera frame -> (rgb (H, W, 3) uint8, range (H, W) float32, 0 = none)."""
    height = width // 2
    rng = np.linalg.norm(points, axis=1)
    ok = np.isfinite(rng) & (rng > 0)
    points, rng = points[ok], rng[ok]
    colours = np.full((len(points), 3), 128, np.uint8) if colours is None else colours[ok]
    i, j = ray_to_pixel(points, width, height)
    row = np.clip(np.rint(i).astype(np.int64), 0, height - 1)
    col = np.rint(j).astype(np.int64) % width
    flat = row * width + col
    order = np.lexsort((rng, flat))            # by pixel, nearest first
    first = np.ones(len(order), bool)
    first[1:] = flat[order][1:] != flat[order][:-1]
    keep = order[first]
    range_m = np.zeros(height * width, np.float32)
    rgb = np.zeros((height * width, 3), np.uint8)
    range_m[flat[keep]] = rng[keep]
    rgb[flat[keep]] = colours[keep]
    return rgb.reshape(height, width, 3), range_m.reshape(height, width)


def _images2d(e57, representation: str):
    """(index, node, representation node, data3D guid) of the images2D entries with that representation
    that are associated with a scan."""
    root = e57.root
    if not root.isDefined("images2D"):
        return
    images = root["images2D"]
    for k in range(images.childCount()):
        node = images[k]
        if node.isDefined(representation) and node.isDefined("associatedData3DGuid"):
            yield k, node, node[representation], str(node["associatedData3DGuid"].value())


def spherical_images(e57) -> dict[str, np.ndarray]:
    """data3D guid -> the colour image of its images2D spherical representation (JPEG or PNG), if any."""
    out = {}
    for _, _, rep, guid in _images2d(e57, "sphericalRepresentation"):
        rgb = _image_blob(rep)
        if rgb is not None:
            out[guid] = rgb
    return out


@dataclass(frozen=True)
class PinholeImage:
    """One images2D pinhole image: its colours, intrinsics in pixels and image_from_world (4x4)."""
    rgb: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    image_from_world: np.ndarray


def _value(node, key: str, default=None):
    return node[key].value() if node.isDefined(key) else default


def _image_blob(rep) -> np.ndarray | None:
    import io

    from PIL import Image

    key = "jpegImage" if rep.isDefined("jpegImage") else ("pngImage" if rep.isDefined("pngImage") else None)
    if key is None:
        return None
    blob = rep[key]
    data = np.zeros(blob.byteCount(), np.uint8)
    blob.read(data, 0, len(data))
    return np.asarray(Image.open(io.BytesIO(data.tobytes())).convert("RGB"))


def _world_from_node_pose(node) -> np.ndarray:
    """An E57 ``pose`` (rotation quaternion w, x, y, z; translation) as a 4x4; identity without one."""
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    if not node.isDefined("pose"):
        return out
    pose = node["pose"]
    if pose.isDefined("rotation"):
        rot = pose["rotation"]
        w, x, y, z = (float(_value(rot, k, 0.0)) for k in "wxyz")
        out[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    if pose.isDefined("translation"):
        out[:3, 3] = [float(_value(pose["translation"], k, 0.0)) for k in "xyz"]
    return out


def pinhole_images(e57) -> dict[str, list[PinholeImage]]:
    """data3D guid -> its images2D pinhole images (see the module's docstring for the frame)."""
    out: dict[str, list[PinholeImage]] = {}
    for k, node, rep, guid in _images2d(e57, "pinholeRepresentation"):
        rgb = _image_blob(rep)
        if rgb is None:
            continue
        focal, pw, ph = (float(_value(rep, key, 0.0)) for key in ("focalLength", "pixelWidth", "pixelHeight"))
        if focal <= 0 or pw <= 0 or ph <= 0:
            log.warning("images2D %d: a pinhole image without a positive focalLength, pixelWidth and pixelHeight; "
                        "not used", k)
            continue
        h, w = rgb.shape[:2]
        out.setdefault(guid, []).append(PinholeImage(
            rgb, focal / pw, focal / ph, float(_value(rep, "principalPointX", w / 2)),
            float(_value(rep, "principalPointY", h / 2)), np.linalg.inv(_world_from_node_pose(node))))
    return out


CV_FROM_E57_IMAGE = np.diag([1.0, -1.0, -1.0])
"""OpenCV camera axes (x right, y down, z forward) from an E57 pinhole image's (x right, y up, looking -z)."""


def colour_from_pinholes(range_m: np.ndarray, world_from_cam: np.ndarray,
                         images: list[PinholeImage]) -> np.ndarray | None:
    """The panorama's colours from its pinhole images (see the module's docstring); a pixel no image sees is
    black; None when no image sees any pixel."""
    import cv2

    from scanbot.geometry import pixel_rays

    h, w = range_m.shape
    rays = pixel_rays(w, h).reshape(-1, 3).astype(np.float64)
    rng = range_m.reshape(-1).astype(np.float64)
    has = rng > 0
    point = np.where(has[:, None], rays * np.where(has, rng, 1.0)[:, None], rays)  # camera frame
    best = np.full(h * w, -np.inf)
    rgb = np.zeros((h * w, 3), np.uint8)
    for im in images:
        img_from_cam = im.image_from_world @ world_from_cam
        q = point @ img_from_cam[:3, :3].T + np.where(has[:, None], img_from_cam[:3, 3], 0.0)
        cv = q @ CV_FROM_E57_IMAGE.T
        front = cv[:, 2] > 1e-9
        z = np.where(front, cv[:, 2], 1.0)
        u = im.fx * cv[:, 0] / z + im.cx
        v = im.fy * cv[:, 1] / z + im.cy
        ih, iw = im.rgb.shape[:2]
        inside = front & (u >= 0) & (u < iw) & (v >= 0) & (v < ih)
        axis = np.where(inside, cv[:, 2] / np.linalg.norm(cv, axis=1), -np.inf)  # cos of the angle off the axis
        take = axis > best
        if not take.any():
            continue
        colour = cv2.remap(im.rgb, (u[take] - 0.5).astype(np.float32).reshape(-1, 1),
                           (v[take] - 0.5).astype(np.float32).reshape(-1, 1), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        rgb[take] = colour.reshape(-1, 3)
        best[take] = axis[take]
    if not np.isfinite(best).any():
        return None
    return rgb.reshape(h, w, 3)


@contextlib.contextmanager
def _native_stderr_silenced():
    """Route file descriptor 2 to /dev/null for the block (C++ libraries write there directly)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def scan_file(path: Path, width: int = 2048) -> list[RawScan]:
    import pye57

    path = Path(path)
    if not path.is_file():
        raise ScanbotError(f"{path} does not exist")
    if width < 16 or width % 2:
        raise ScanbotError(f"--width must be an even number of pixels >= 16, got {width}")
    try:
        with _native_stderr_silenced():  # libE57Format prints its own debug trace on a bad file
            e57 = pye57.E57(str(path))
            count = e57.scan_count
    except Exception as exc:  # libE57Format raises its own exception types
        raise ScanbotError(f"{path} is not an E57 file it can read: {(str(exc).splitlines() or [type(exc).__name__])[0]}") from None
    if count == 0:
        raise ScanbotError(f"{path} holds no data3D scans")
    try:
        images, pinholes = spherical_images(e57), pinhole_images(e57)
    except Exception as exc:  # a broken image is not a broken scan: colour from the points instead
        log.warning("%s: its images2D cannot be read (%s); colour from the points", path, exc)
        images, pinholes = {}, {}
    scans = []
    lock = threading.Lock()
    for k in range(count):
        header = pye57.ScanHeader(e57.data3d[k])
        node = header.node
        name = str(node["name"].value()) if node.isDefined("name") else ""
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or f"scan_{k:03d}"  # it names files
        if any(s.scan_id == name for s in scans):
            name = f"{name}_{k:03d}"
        try:
            world_from_cam = np.eye(4)
            world_from_cam[:3, :3] = header.rotation_matrix
            world_from_cam[:3, 3] = header.translation
        except Exception as exc:
            raise ScanbotError(f"{path}: scan {k} ({name}): its pose cannot be read: {(str(exc).splitlines() or [type(exc).__name__])[0]}") from None

        guid = str(node["guid"].value()) if node.isDefined("guid") else ""

        def load(k=k, name=name, image=images.get(guid), pinhole=pinholes.get(guid), world_from_cam=world_from_cam):
            try:
                with lock:  # libE57Format's file handle is not shared safely between threads
                    data = e57.read_scan_raw(k, ignore_unsupported_fields=True)
            except Exception as exc:
                raise ScanbotError(f"{path}: scan {k} ({name}) cannot be read: {(str(exc).splitlines() or [type(exc).__name__])[0]}") from None
            if "cartesianX" in data:
                pts = np.stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]], axis=1)
                bad = data.get("cartesianInvalidState")
            elif "sphericalRange" in data:
                r, az, el = data["sphericalRange"], data["sphericalAzimuth"], data["sphericalElevation"]
                pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)], axis=1)
                bad = data.get("sphericalInvalidState")
            else:
                raise ScanbotError(f"{path}: scan {k} ({name}) has neither cartesian nor spherical points")
            if bad is not None:
                pts = np.where((np.asarray(bad) != 0)[:, None], np.nan, pts)
            if all(c in data for c in ("colorRed", "colorGreen", "colorBlue")):
                colours = to_8bit(np.stack([data["colorRed"], data["colorGreen"], data["colorBlue"]], axis=1),
                                  colour_limits(node))
            elif "intensity" in data:
                inten = np.asarray(data["intensity"], float)
                span = max(float(np.nanmax(inten) - np.nanmin(inten)), 1e-12)
                grey = np.clip((inten - np.nanmin(inten)) / span * 255, 0, 255).astype(np.uint8)
                colours = np.repeat(grey[:, None], 3, axis=1)
            else:
                colours = None
            rgb, range_m = grid_points(pts.astype(np.float64), colours, width)
            if image is not None:  # the scan's spherical image, on scanbot's grid
                import cv2
                rgb = cv2.resize(image, (width, width // 2), interpolation=cv2.INTER_AREA
                                 if image.shape[1] > width else cv2.INTER_LINEAR)
            elif pinhole:
                seen = colour_from_pinholes(range_m, world_from_cam, pinhole)
                if seen is None:
                    log.warning("%s: scan %d (%s): no pixel of its panorama lies in its pinhole images; colour "
                                "from the points", path, k, name)
                else:
                    rgb = seen
            return rgb, range_m

        scans.append(RawScan(name, path, path, load, world_from_cam))
    return scans
