"""Real panorama layouts -> the scanbot capture format. One module per layout; each yields scans and
``write_import`` converts them, keeping the good scans when some are bad and listing the rest."""

from __future__ import annotations

import logging
import os
import re
from concurrent.futures import ThreadPoolExecutor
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


def natural_key(text: str) -> list:
    """Sort key that orders the numbers in names by value: scan_2 before scan_10."""
    return [(0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", text) if t]


def ordered(scans: list[RawScan], order_file: Path | None) -> list[RawScan]:
    """The scans in the order a file lists their ids (one per line; blank lines and # comments skipped),
    else in natural order of their ids. The order is the tour's: recon registers along it."""
    if order_file is None:
        return sorted(scans, key=lambda s: natural_key(s.scan_id))
    if not Path(order_file).is_file():
        raise ScanbotError(f"order file {order_file} does not exist")
    ids = [ln.split("#")[0].strip() for ln in Path(order_file).read_text().splitlines()]
    ids = [i for i in ids if i]
    by_id = {s.scan_id: s for s in scans}
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise ScanbotError(f"order file {order_file}: {', '.join(dupes)} listed twice")
    unknown = [i for i in ids if i not in by_id]
    if unknown:
        raise ScanbotError(f"order file {order_file}: no scan {unknown[0]!r} in the source")
    left = [s for s in scans if s.scan_id not in set(ids)]
    if left:
        log.warning("order file %s does not list %d scan(s) (%s...); they are not imported", order_file,
                    len(left), left[0].scan_id)
    return [by_id[i] for i in ids]


def _load(scan: RawScan):
    """A scan's (rgb, range) or the error that names why it cannot be imported: a library's error inside
    one scan (OpenCV, Pillow, a decoder) skips that scan with its reason, not the whole import."""
    try:
        return scan.load()
    except ScanbotError as exc:
        return exc
    except Exception as exc:  # noqa: BLE001 (any library's error is this scan's, and is reported as such)
        return ScanbotError(f"scan {scan.scan_id} ({scan.rgb_path}) cannot be read: {type(exc).__name__}: "
                            f"{str(exc).strip().splitlines()[0] if str(exc).strip() else ''}")


def range_step_m(range_m: np.ndarray) -> float:
    """The quantisation step of a range image: the median gap between its distinct positive values (a
    Matterport Pro's 6.4 cm, a 16-bit millimetre image's 1 mm; 0 for fewer than three distinct values)."""
    v = np.unique(range_m[range_m > 0])
    return float(np.median(np.diff(v))) if len(v) >= 3 else 0.0


def write_import(scans: list[RawScan], out: Path, source: dict, order_file: Path | None = None) -> tuple[Path, list[str]]:
    """Convert the scans that load, in ``ordered`` order; returns capture.json's path and the
    ``file: reason`` of the rest. capture.json's ``depth.step_m`` is the range's measured quantisation
    step (``range_step_m``, the median over the scans). Scans are read and their images written in threads (decoding, resampling
    and PNG encoding run outside the GIL), a few at a time; the checks and capture.json stay in order."""
    out = Path(out)
    scans = ordered(scans, order_file)
    (out / formats.RGB_DIR).mkdir(parents=True, exist_ok=True)
    (out / formats.DEPTH_DIR).mkdir(parents=True, exist_ok=True)
    doc, skipped, size, steps = None, [], None, []
    workers = os.cpu_count() or 1
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for start in range(0, len(scans), 2 * workers):  # a bounded number of panoramas in memory
            chunk = scans[start:start + 2 * workers]
            writes = []
            for s, got in zip(chunk, pool.map(_load, chunk)):
                try:
                    if isinstance(got, ScanbotError):
                        raise got
                    rgb, depth = got
                    if depth is not None and rgb.shape[:2] != depth.shape:
                        raise ScanbotError(f"{s.depth_path}: depth is {depth.shape[1]}x{depth.shape[0]} but its "
                                           f"colour image {s.rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}")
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
                writes.append(pool.submit(formats.write_rgb, out / entry["rgb"], rgb))
                if depth is None:
                    entry["depth"] = None
                    log.warning("scan %s has no depth: imported colour-only (recon cannot use it)", s.scan_id)
                else:
                    steps.append(range_step_m(depth))
                    writes.append(pool.submit(formats.write_depth_png, out / entry["depth"], depth))
                doc["scans"].append(entry)
            for w in writes:
                w.result()
    if doc is None:
        raise ScanbotError("no scan could be imported: " + (skipped[0] if skipped else "the folder holds none"))
    doc["source"] = {**source, "skipped": skipped}
    if steps:  # the range's own quantisation (recon's tolerances and smoothing grow with it)
        doc["depth"]["step_m"] = round(max(float(np.median(steps)), formats.DEPTH_UNIT_M), 6)
    return formats.write_capture(out, doc), skipped


def rigid(m, path: Path, scan_id: str) -> np.ndarray:
    """A 4 x 4 world_from_cam from a nested list, or a one-line error naming the file and the scan."""
    try:
        m = np.asarray(m, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ScanbotError(f"{path}: scan {scan_id!r}: the pose is not a 4 x 4 matrix of numbers (ragged rows?)") from None
    if m.shape != (4, 4):
        raise ScanbotError(f"{path}: scan {scan_id!r}: the pose must be 4 x 4 or x/y/z/yaw_deg, got shape {m.shape}")
    r = m[:3, :3]
    if not (np.all(np.isfinite(m)) and np.allclose(m[3], [0, 0, 0, 1])):
        raise ScanbotError(f"{path}: scan {scan_id!r}: the pose's last row must be 0 0 0 1")
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: not a rotation, said below
        rotation = np.allclose(r.T @ r, np.eye(3), atol=1e-4) and np.linalg.det(r) > 0
    if not rotation:
        raise ScanbotError(f"{path}: scan {scan_id!r}: the pose's rotation is not a rotation "
                           f"(det {np.linalg.det(r):.3g}); singular or scaled matrices are not poses")
    return m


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
