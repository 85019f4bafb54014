"""The visual check beside the geometric one: verified SIFT matches between two panoramas (pycolmap,
with its equirectangular camera), and, for captures without poses, priors from those matches.

Features: pycolmap's SIFT on the panorama resized to ``visual_width`` (grey), at most
``visual_max_features``. Matches: mutual nearest neighbours with Lowe's ratio test (0.8). Verification:
``pycolmap.estimate_calibrated_two_view_geometry`` with two EQUIRECTANGULAR cameras; the count is its
inlier matches. Priors: the verified matches of two scans, lifted to 3D by their depth images, give a
metric rigid transform (Kabsch in RANSAC), chained along the visit order.
"""

from __future__ import annotations

import logging
import os
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from scanbot import formats
from scanbot.geometry import pixel_to_ray

log = logging.getLogger(__name__)

RATIO = 0.8
os.environ.setdefault("GLOG_minloglevel", "2")  # pycolmap logs every extractor it makes; keep its warnings


def extract_features(rgb_path: Path, config) -> dict:
    """Keypoints (N, 2) float32 in the resized panorama's pixels (x, y) and descriptors (N, 128) float32."""
    import pycolmap

    w = config.visual_width
    with Image.open(rgb_path) as im:
        grey = np.asarray(im.convert("L").resize((w, w // 2), Image.BILINEAR))
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = config.visual_max_features
    with warnings.catch_warnings():  # pycolmap 4.2 deprecates Sift for FeatureExtractor, which returns no arrays
        warnings.simplefilter("ignore", DeprecationWarning)
        sift = pycolmap.Sift(opts, device=pycolmap.Device.cpu)
    kp, desc = sift.extract(np.ascontiguousarray(grey))
    return {"kp": kp[:, :2].astype(np.float32), "desc": desc.astype(np.float32)}


def match(fa: dict, fb: dict) -> np.ndarray:
    """(M, 2) uint32 indices of mutual nearest neighbours that pass the ratio test."""
    if len(fa["desc"]) < 2 or len(fb["desc"]) < 2:
        return np.zeros((0, 2), dtype=np.uint32)
    da = fa["desc"] / (np.linalg.norm(fa["desc"], axis=1, keepdims=True) + 1e-9)
    db = fb["desc"] / (np.linalg.norm(fb["desc"], axis=1, keepdims=True) + 1e-9)
    sim = da @ db.T
    ab, ba = sim.argmax(axis=1), sim.argmax(axis=0)
    top2 = np.sort(sim, axis=1)[:, -2:]
    d1 = np.sqrt(np.maximum(2 - 2 * top2[:, 1], 0))
    d2 = np.sqrt(np.maximum(2 - 2 * top2[:, 0], 0))
    ok = (ba[ab] == np.arange(len(ab))) & (d1 < RATIO * d2)
    return np.stack([np.flatnonzero(ok), ab[ok]], axis=1).astype(np.uint32)


def verified_matches(fa: dict, fb: dict, width: int) -> np.ndarray:
    """The matches that fit one two-view geometry of two equirectangular cameras."""
    import pycolmap

    m = match(fa, fb)
    if len(m) < 8:
        return np.zeros((0, 2), dtype=np.uint32)
    cam = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.EQUIRECTANGULAR, 0.0, width, width // 2)
    tvg = pycolmap.estimate_calibrated_two_view_geometry(cam, fa["kp"].astype(np.float64), cam,
                                                         fb["kp"].astype(np.float64), m,
                                                         pycolmap.TwoViewGeometryOptions())
    inl = np.asarray(tvg.inlier_matches, dtype=np.uint32).reshape(-1, 2)
    return inl


def visual_pair_job(args) -> int:
    """One pair, a job: the verified SIFT matches of two scans whose features are in the disk cache."""
    from scanbot.recon.clouds import CloudStore

    cache_dir, source_id, target_id, width = args
    store = CloudStore(Path(cache_dir), 1)
    return int(len(verified_matches(store.get_features(source_id), store.get_features(target_id), width)))


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b_from_a (4x4) minimising |R a + t - b|."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, cb - r @ ca
    return t


def relative_pose_from_matches(fa: dict, fb: dict, depth_a: np.ndarray, depth_b: np.ndarray, width: int,
                               rng: np.random.Generator, inlier_m: float = 0.1) -> tuple[np.ndarray | None, int]:
    """target_from_source (b_from_a) from verified matches lifted to 3D by the depth images."""
    m = verified_matches(fa, fb, width)
    if len(m) < 6:
        return None, 0

    def lift(kp, depth):
        h, w = depth.shape
        s = w / width
        i = np.clip((kp[:, 1] * s).astype(np.int64), 0, h - 1)
        j = np.clip((kp[:, 0] * s).astype(np.int64), 0, w - 1)
        return pixel_to_ray(i, j, w, h) * depth[i, j][:, None], depth[i, j] > 0

    pa, va = lift(fa["kp"][m[:, 0]], depth_a)
    pb, vb = lift(fb["kp"][m[:, 1]], depth_b)
    ok = va & vb
    pa, pb = pa[ok], pb[ok]
    if len(pa) < 6:
        return None, 0
    best, best_n = None, 0
    for _ in range(200):
        pick = rng.choice(len(pa), 3, replace=False)
        t = _kabsch(pa[pick], pb[pick])
        n = int((np.linalg.norm(pa @ t[:3, :3].T + t[:3, 3] - pb, axis=1) < inlier_m).sum())
        if n > best_n:
            best, best_n = t, n
    inl = np.linalg.norm(pa @ best[:3, :3].T + best[:3, 3] - pb, axis=1) < inlier_m
    return _kabsch(pa[inl], pb[inl]), int(inl.sum())


def priors_from_features(capture_dir: Path, scans: list[dict], config, seed: int = 0) -> list[np.ndarray]:
    """world_from_cam priors for a capture without poses: scan 0 is the origin; every later scan is
    placed from the earlier scan it shares the most depth-consistent matches with."""
    from scanbot.errors import ScanbotError

    rng = np.random.default_rng(seed)
    feats = [extract_features(Path(capture_dir) / s["rgb"], config) for s in scans]
    depths = [formats.read_depth_png(Path(capture_dir) / s["depth"]) for s in scans]
    poses = [np.eye(4)]
    for k in range(1, len(scans)):
        best = (None, 0, -1)
        for j in range(k):
            t, n = relative_pose_from_matches(feats[k], feats[j], depths[k], depths[j], config.visual_width, rng)
            if t is not None and n > best[1]:
                best = (t, n, j)
        if best[0] is None:
            raise ScanbotError(f"scan {scans[k]['id']} shares no verified features with an earlier scan; "
                               "it cannot be placed without a pose")
        poses.append(poses[best[2]] @ best[0])
        log.info("prior of %s from %s (%d matches)", scans[k]["id"], scans[best[2]]["id"], best[1])
    return poses
