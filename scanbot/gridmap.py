"""Occupancy grid maps: read and write ROS map_server YAML + PGM/PNG, convert cells to metres.

Conventions (also in docs/formats.md):

* ``GridMap.occupancy[iy, ix]`` holds ROS ``OccupancyGrid`` values: 0 free, 1..100 occupied
  (a probability in percent), -1 unknown. Row ``iy`` grows with map-frame y, so row 0 is the
  *bottom* row of the image (the image is flipped on load, as map_server does).
* The centre of cell ``(ix, iy)`` is at ``origin + R(yaw) @ ((ix + 0.5) * res, (iy + 0.5) * res)``
  in the map frame (= world frame, z up).
* A cell is free only when its value is 0. Unknown is never free.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from scanbot.errors import MapError

log = logging.getLogger(__name__)

FREE = 0
OCCUPIED = 100
UNKNOWN = -1

MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True)
class GridMap:
    """A 2D occupancy grid in the map frame.

    occupancy : (H, W) int8, ROS values (0 free, 1..100 occupied, -1 unknown), row iy = y upward.
    """

    occupancy: np.ndarray
    resolution_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    origin_yaw_rad: float = 0.0
    source: str = ""
    """The YAML it was read from ('' when made in memory)."""
    image_source: str = ""
    """The image it was read from."""
    grey_evidence: np.ndarray | None = None
    """(H, W) int8 or None, grid order: what the image's grey says of its unknown cells (trinary mode).
    +1 where the grey is darker than the unknown background (the most common unknown grey) by more than
    GREY_NOISE levels: a wall as a probability map or an anti-aliased drawing draws it; -1 where it is
    lighter by as much: floor the laser crossed too few times to call free; 0 elsewhere. None when no
    unknown cell differs so (map_saver's trinary output)."""

    @property
    def wall_evidence(self) -> np.ndarray | None:
        return None if self.grey_evidence is None else self.grey_evidence > 0

    @property
    def free_evidence(self) -> np.ndarray | None:
        return None if self.grey_evidence is None else self.grey_evidence < 0

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupancy.shape  # (H, W)

    @property
    def free(self) -> np.ndarray:
        """(H, W) bool, True where the cell is free (value 0)."""
        return self.occupancy == FREE

    @property
    def occupied(self) -> np.ndarray:
        return self.occupancy > 0

    @property
    def unknown(self) -> np.ndarray:
        return self.occupancy < 0

    def cell_to_world(self, ix, iy) -> tuple[np.ndarray, np.ndarray]:
        """Cell indices (any shape, may be fractional) -> map-frame (x, y) of the cell centre, metres."""
        u = (np.asarray(ix, dtype=float) + 0.5) * self.resolution_m
        v = (np.asarray(iy, dtype=float) + 0.5) * self.resolution_m
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        return self.origin_x_m + c * u - s * v, self.origin_y_m + s * u + c * v

    def world_to_grid(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame metres -> fractional grid coordinates (u, v) in cells: cell (ix, iy) spans
        [ix, ix + 1) x [iy, iy + 1)."""
        dx = np.asarray(x, dtype=float) - self.origin_x_m
        dy = np.asarray(y, dtype=float) - self.origin_y_m
        c, s = math.cos(self.origin_yaw_rad), math.sin(self.origin_yaw_rad)
        return (c * dx + s * dy) / self.resolution_m, (-s * dx + c * dy) / self.resolution_m

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame metres -> integer cell indices (ix, iy) of the containing cell (may lie outside)."""
        u, v = self.world_to_grid(x, y)
        return np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)

    def contains(self, ix, iy) -> np.ndarray:
        h, w = self.shape
        ix, iy = np.asarray(ix), np.asarray(iy)
        return (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)


# --------------------------------------------------------------------------- reading

def _grey_and_alpha(img: Image.Image, path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Image -> (grey without alpha, alpha or None, grey with alpha averaged in as map_server does or None).

    All (H, W) float64 on a 0..255 scale, image row order (row 0 = top).
    """
    if img.mode == "P":
        img = img.convert("RGBA" if "transparency" in img.info else "RGB")
    if img.mode == "1":
        img = img.convert("L")
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img).astype(np.float64)
        top = 65535.0 if arr.max(initial=0) > 255 or img.mode.startswith("I;16") else 255.0
        return arr * (255.0 / top), None, None
    if img.mode not in ("L", "LA", "RGB", "RGBA"):
        raise MapError(f"map image {path}: unsupported pixel format {img.mode!r} "
                       "(expected grey, grey+alpha, RGB or RGBA, 8 or 16 bit)")
    arr = np.asarray(img).astype(np.float64)
    if arr.ndim == 2:
        return arr, None, None
    n = arr.shape[2]
    has_alpha = img.mode in ("LA", "RGBA")
    colour = arr[..., : n - 1] if has_alpha else arr
    grey = colour.mean(axis=2)
    if not has_alpha:
        return grey, None, None
    return grey, arr[..., n - 1], arr.mean(axis=2)


def occupancy_from_grey(grey: np.ndarray, alpha: np.ndarray | None, *, negate: bool,
                        occupied_thresh: float, free_thresh: float, mode: str) -> np.ndarray:
    """map_server's per-pixel rule. grey, alpha: (H, W) 0..255. Returns int8 ROS values, image row order."""
    value = 255.0 - grey if negate else grey
    if mode == "raw":
        raw = np.rint(value).astype(np.int64)
        return np.where(raw <= 100, raw, UNKNOWN).astype(np.int8)
    p_occ = (255.0 - value) / 255.0
    out = np.full(grey.shape, UNKNOWN, dtype=np.int8)
    out[p_occ > occupied_thresh] = OCCUPIED
    out[p_occ < free_thresh] = FREE
    if mode == "scale":
        mid = (p_occ <= occupied_thresh) & (p_occ >= free_thresh)
        ratio = (p_occ - free_thresh) / max(occupied_thresh - free_thresh, 1e-12)
        out[mid] = np.clip(np.rint(1 + 98 * ratio[mid]), 1, 99).astype(np.int8)
        if alpha is not None:
            out[alpha < 255] = UNKNOWN  # nav2: a pixel that is not opaque is unknown in scale mode
    return out


GREY_NOISE = 10
"""Grey levels (of 255) around an image's unknown background that are noise, not evidence. Measured on the
real maps of ../shared/data/real_maps: the GIMP-merged ones (jsk_eng2_1f, utexas_gdc_3ne, ipa_office_4f)
hold 5-8 times more pixels 1-5 levels below their background (205) than 6-10 below, and then a flat
tail of anti-aliased wall edges down to black."""


def grey_evidence(grey: np.ndarray, occ: np.ndarray, negate: bool) -> np.ndarray | None:
    """(H, W) int8, image order (GridMap.grey_evidence): +1 for the unknown pixels more than
    ``GREY_NOISE`` levels darker than the unknown background (the most common grey among the unknown
    pixels), -1 for those more than that lighter; None when there are none."""
    unknown = occ == UNKNOWN
    if not unknown.any():
        return None
    value = np.rint(255.0 - grey if negate else grey)[unknown]
    levels, counts = np.unique(value, return_counts=True)
    if len(levels) < 2:
        return None
    background = levels[np.argmax(counts)]
    out = np.zeros(grey.shape, dtype=np.int8)
    out[unknown] = np.where(value < background - GREY_NOISE, 1, np.where(value > background + GREY_NOISE, -1, 0))
    return out if out.any() else None


def _number(meta: dict, key: str, path: Path, default=None) -> float:
    if key not in meta:
        if default is None:
            raise MapError(f"map {path}: missing required key {key!r}")
        log.info("map %s: no %r, using map_server's default %s", path, key, default)
        return float(default)
    try:
        val = float(meta[key])
    except (TypeError, ValueError, OverflowError):
        raise MapError(f"map {path}: {key!r} must be a number, got {str(meta[key])[:40]!r}") from None
    return val


def load_map(yaml_path: str | Path, image: str | Path | None = None) -> GridMap:
    """Read a ROS map_server map (YAML + PGM/PNG) with map_server's semantics.

    ``image`` overrides the YAML's ``image:`` (which is otherwise resolved relative to the YAML).
    Raises MapError with a one-line message for every problem found.
    """
    path = Path(yaml_path)
    if not path.is_file():
        raise MapError(f"map YAML {path} does not exist")
    try:
        meta = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MapError(f"map YAML {path} is not valid YAML: {first}") from None
    if not isinstance(meta, dict):
        raise MapError(f"map YAML {path} must be a mapping with keys image, resolution, origin")

    if image is not None:
        img_path = Path(image)
    else:
        if "image" not in meta or not isinstance(meta["image"], str):
            raise MapError(f"map {path}: missing required key 'image'")
        img_path = Path(meta["image"])
        if not img_path.is_absolute():
            img_path = path.parent / img_path
    if not img_path.is_file():
        raise MapError(f"map {path}: image {img_path} does not exist (pass the right one with --image)")

    res = _number(meta, "resolution", path)
    if not math.isfinite(res) or res <= 0:
        raise MapError(f"map {path}: resolution must be a positive number of metres per cell, got {res}")
    origin = meta.get("origin")
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f"map {path}: origin must be [x, y, yaw], got {origin!r}")
    try:
        ox, oy, yaw = (float(v) for v in origin)
    except (TypeError, ValueError, OverflowError):
        raise MapError(f"map {path}: origin must be three numbers [x, y, yaw], got {origin!r}") from None
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise MapError(f"map {path}: origin x and y must be finite, got {origin!r}")
    if math.isnan(yaw):
        log.warning("map %s: origin yaw is NaN; using 0 (as map_server does)", path)
        yaw = 0.0
    if not math.isfinite(yaw):
        raise MapError(f"map {path}: origin yaw must be finite, got {yaw}")

    negate_raw = meta.get("negate", 0)
    if negate_raw not in (0, 1, True, False):
        raise MapError(f"map {path}: negate must be 0 or 1, got {negate_raw!r}")
    negate = bool(negate_raw)
    occ_t = _number(meta, "occupied_thresh", path, 0.65)
    free_t = _number(meta, "free_thresh", path, 0.196)
    if not (0.0 <= free_t <= occ_t <= 1.0):
        raise MapError(f"map {path}: need 0 <= free_thresh <= occupied_thresh <= 1, "
                       f"got free_thresh={free_t}, occupied_thresh={occ_t}")
    mode = str(meta.get("mode", "trinary")).lower()
    if mode not in MODES:
        raise MapError(f"map {path}: mode must be one of {', '.join(MODES)}, got {meta['mode']!r}")

    try:
        with Image.open(img_path) as img:
            img.load()
            grey, alpha, grey_with_alpha = _grey_and_alpha(img, img_path)
    except MapError:
        raise
    except Exception as exc:  # Pillow raises many types for unreadable files
        raise MapError(f"map image {img_path} cannot be read: {exc}") from None
    if grey.size == 0:
        raise MapError(f"map image {img_path} is empty")

    kw = dict(negate=negate, occupied_thresh=occ_t, free_thresh=free_t, mode=mode)
    occ = occupancy_from_grey(grey, alpha, **kw)
    evidence = grey_evidence(grey, occ, negate) if mode == "trinary" else None
    if grey_with_alpha is not None and mode == "trinary":
        # map_server averages the alpha channel into the grey in trinary mode. That turns the
        # unknown grey 205 into free (217.5), which scanbot never allows, so alpha is left out.
        ros = occupancy_from_grey(grey_with_alpha, None, **kw)
        n_diff = int(((ros == FREE) != (occ == FREE)).sum())
        if n_diff:
            log.warning("map %s: image has an alpha channel; map_server would average it in and "
                        "call %d cells free that scanbot keeps non-free", path, n_diff)
    return GridMap(occupancy=np.ascontiguousarray(np.flipud(occ)), resolution_m=res,
                   origin_x_m=ox, origin_y_m=oy, origin_yaw_rad=yaw, source=str(path),
                   image_source=str(img_path),
                   grey_evidence=None if evidence is None else np.ascontiguousarray(np.flipud(evidence)))


# --------------------------------------------------------------------------- writing

def save_map(grid: GridMap, yaml_path: str | Path) -> Path:
    """Write ``grid`` as a trinary ROS map: YAML + PGM beside it (0 occupied, 205 unknown, 254 free)."""
    path = Path(yaml_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pgm = path.with_suffix(".pgm")
    img = np.full(grid.shape, 205, dtype=np.uint8)
    img[grid.free] = 254
    img[grid.occupied] = 0
    Image.fromarray(np.flipud(img)).save(pgm)
    meta = {"image": pgm.name, "resolution": grid.resolution_m,
            "origin": [grid.origin_x_m, grid.origin_y_m, grid.origin_yaw_rad],
            "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
    path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return path
