"""Real panorama layouts -> the scanbot capture format. One module per layout; each yields scans and
``write_import`` converts them, keeping the good scans when some are bad and listing the rest."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from scanbot import formats
from scanbot.errors import ScanbotError

log = logging.getLogger(__name__)


@dataclass
class RawScan:
    """One panorama as found: ``load() -> (colour (H, W, 3) uint8, range (H, W) float32 metres (0 = none)
    or None for a colour-only scan)``, world_from_cam in scanbot's camera frame; errors name the file."""

    scan_id: str
    rgb_path: Path
    depth_path: Path
    load: object          # () -> (rgb, range_m)
    world_from_cam: np.ndarray | None


def write_import(scans: list[RawScan], out: Path, source: dict) -> tuple[Path, list[str]]:
    """Convert the scans that load; returns capture.json's path and the ``file: reason`` of the rest."""
    out = Path(out)
    (out / formats.RGB_DIR).mkdir(parents=True, exist_ok=True)
    (out / formats.DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    doc, skipped, size = None, [], None
    for s in scans:
        try:
            rgb, depth = s.load()
            if depth is not None and rgb.shape[:2] != depth.shape:
                raise ScanbotError(f"{s.depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but its colour "
                                   f"image {s.rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}")
            if rgb.shape[1] != 2 * rgb.shape[0]:
                raise ScanbotError(f"{s.rgb_path}: an equirectangular panorama is twice as wide as high, "
                                   f"got {rgb.shape[1]}x{rgb.shape[0]}")
            if size is not None and rgb.shape[:2] != size:
                raise ScanbotError(f"{s.rgb_path}: {rgb.shape[1]}x{rgb.shape[0]}, but the first scan is "
                                   f"{size[1]}x{size[0]}")
            if s.world_from_cam is None:
                raise ScanbotError(f"{s.rgb_path}: no pose for this scan")
        except ScanbotError as exc:
            skipped.append(str(exc))
            log.warning("skipping a scan: %s", exc)
            continue
        size = rgb.shape[:2]
        if doc is None:
            doc = formats.capture_header(rgb.shape[1], rgb.shape[0])
        entry = formats.scan_entry(s.scan_id, s.world_from_cam)
        formats.write_rgb(out / entry["rgb"], rgb)
        if depth is None:
            entry["depth"] = None
            log.warning("scan %s has no depth: imported colour-only (recon cannot use it)", s.scan_id)
        else:
            formats.write_depth_png(out / entry["depth"], depth)
        doc["scans"].append(entry)
    if doc is None:
        raise ScanbotError("no scan could be imported: " + (skipped[0] if skipped else "the folder holds none"))
    doc["source"] = {**source, "skipped": skipped}
    return formats.write_capture(out, doc), skipped


def read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise ScanbotError(f"{path} does not exist")
    return formats.read_rgb(path)


def read_raw_depth(path: Path) -> np.ndarray:
    """The raw integer values of a depth image, (H, W)."""
    if not path.is_file():
        raise ScanbotError(f"{path} does not exist")
    try:
        with Image.open(path) as im:
            raw = np.asarray(im)
    except Exception as exc:
        raise ScanbotError(f"depth image {path} cannot be read: {exc}") from None
    if raw.ndim != 2:
        raise ScanbotError(f"depth image {path} must have one channel, got shape {raw.shape}")
    return raw
