"""The visual evidence beside the geometric one: SIFT features of every panorama (OpenCV), lifted to
3D by the scan's own depth, and the rigid transform that verified matches between two scans agree on.

Features: OpenCV's SIFT on the panorama resized to ``feature_width`` (grey), at most
``visual_max_features``, strongest first, as RootSIFT (a pair is judged by its ``visual_pair_features``
strongest; ``--priors visual`` matches them all); each keypoint keeps the 3D point of its pixel in the
camera frame (NaN where the panorama has no depth). Matches: mutual nearest neighbours with Lowe's ratio test (0.8).
Verification: the matches whose 3D points fit one rigid motion (RANSAC over triples, Kabsch); the
verified count and that motion are a second opinion on every pair (``register.register_pair``), a
global initialisation when the prior is poor, and, chained along the visit order, the priors of a
capture without poses (``--priors visual``).
"""

from __future__ import annotations

import logging

import numpy as np

from scanbot.geometry import invert, pixel_to_ray

log = logging.getLogger(__name__)

RATIO = 0.8
CONTRAST = 0.01
"""OpenCV's SIFT contrast threshold: a quarter of its default, so that plain indoor walls keep features."""


def feature_width(width: int, config) -> int:
    """The width (even, px) a panorama of ``width`` px is resized to before its features are found."""
    return max(config.visual_width, 2 * int(round(config.visual_scale * width / 2)))


def extract_features(rgb: np.ndarray, depth_m: np.ndarray, config) -> dict:
    """Keypoints (N, 2) float32 in the resized panorama's pixels (x, y), RootSIFT descriptors (N, 128)
    float32 and their points (N, 3) float32 in the camera frame (NaN without depth)."""
    import cv2

    w = feature_width(rgb.shape[1], config)
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    grey = cv2.resize(grey, (w, w // 2), interpolation=cv2.INTER_AREA)
    sift = cv2.SIFT_create(nfeatures=config.visual_max_features, contrastThreshold=CONTRAST)
    kps, desc = sift.detectAndCompute(grey, None)
    if desc is None or not kps:
        return {"kp": np.zeros((0, 2), np.float32), "desc": np.zeros((0, 128), np.float32),
                "xyz": np.zeros((0, 3), np.float32)}
    order = np.argsort([-k.response for k in kps], kind="stable")  # strongest first (``strongest``)
    kp = np.array([kps[i].pt for i in order], dtype=np.float32)
    desc = desc[order]
    desc = np.sqrt(desc / (desc.sum(axis=1, keepdims=True) + 1e-9))   # RootSIFT (Arandjelovic 2012)
    h, wd = depth_m.shape
    s = wd / w
    i = np.clip((kp[:, 1] * s).astype(np.int64), 0, h - 1)
    j = np.clip((kp[:, 0] * s).astype(np.int64), 0, wd - 1)
    r = depth_m[i, j].astype(np.float64)
    xyz = pixel_to_ray(i, j, wd, h) * np.where(r > 0, r, np.nan)[:, None]
    return {"kp": kp, "desc": desc.astype(np.float32), "xyz": xyz.astype(np.float32)}


def strongest(features: dict, n: int) -> dict:
    """The ``n`` strongest features of a scan (``extract_features`` keeps them strongest first)."""
    return {k: v[:n] for k, v in features.items()}


def match(fa: dict, fb: dict) -> np.ndarray:
    """(M, 2) uint32 indices of mutual nearest neighbours that pass the ratio test."""
    if len(fa["desc"]) < 2 or len(fb["desc"]) < 2:
        return np.zeros((0, 2), dtype=np.uint32)
    da = fa["desc"] / (np.linalg.norm(fa["desc"], axis=1, keepdims=True) + 1e-9)
    db = fb["desc"] / (np.linalg.norm(fb["desc"], axis=1, keepdims=True) + 1e-9)
    sim = da @ db.T
    ab = sim.argmax(axis=1)
    rows = np.arange(len(ab))
    first = sim[rows, ab]
    mutual = first >= sim.max(axis=0)[ab]  # also b's best (a column's max: argmax over axis 0 is slow)
    sim[rows, ab] = -np.inf  # the second best without sorting every row
    second = sim.max(axis=1)
    d1 = np.sqrt(np.maximum(2 - 2 * first, 0))
    d2 = np.sqrt(np.maximum(2 - 2 * second, 0))
    ok = mutual & (d1 < RATIO * d2)
    return np.stack([np.flatnonzero(ok), ab[ok]], axis=1).astype(np.uint32)


def kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b_from_a (4x4) minimising |R a + t - b|; a and b (..., N, 3) give (..., 4, 4)."""
    ca, cb = a.mean(axis=-2, keepdims=True), b.mean(axis=-2, keepdims=True)
    h = np.swapaxes(a - ca, -1, -2) @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    fix = np.broadcast_to(np.eye(3), h.shape).copy()
    fix[..., 2, 2] = d
    r = np.swapaxes(vt, -1, -2) @ fix @ np.swapaxes(u, -1, -2)
    t = np.zeros(h.shape[:-2] + (4, 4))
    t[..., :3, :3] = r
    t[..., :3, 3] = cb[..., 0, :] - (r @ ca[..., 0, :, None])[..., 0]
    t[..., 3, 3] = 1.0
    return t


def lifted_matches(fa: dict, fb: dict) -> tuple[np.ndarray, np.ndarray]:
    """The 3D points (M, 3) of both scans for the matches that have depth on both sides."""
    m = match(fa, fb)
    pa, pb = fa["xyz"][m[:, 0]].astype(np.float64), fb["xyz"][m[:, 1]].astype(np.float64)
    ok = np.isfinite(pa).all(axis=1) & np.isfinite(pb).all(axis=1)
    return pa[ok], pb[ok]


def feature_fit(pa: np.ndarray, pb: np.ndarray, tol_m: float, rng: np.random.Generator,
                iterations: int = 500) -> tuple[np.ndarray | None, np.ndarray]:
    """The rigid b_from_a that most lifted matches agree on (within ``tol_m``), and its inlier mask."""
    n = len(pa)
    if n < 6:
        return None, np.zeros(n, dtype=bool)
    pick = np.stack([rng.choice(n, 3, replace=False) for _ in range(iterations)])
    a3, b3 = pa[pick], pb[pick]
    # a triple whose sides differ between the scans cannot be one rigid motion: skip it cheaply
    sides = lambda p: np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2)
    good = (np.abs(sides(a3) - sides(b3)) < 2 * tol_m).all(axis=1) & (sides(a3) > 3 * tol_m).all(axis=1)
    if not good.any():
        return None, np.zeros(n, dtype=bool)
    ts = kabsch(a3[good], b3[good])
    moved = np.einsum("kij,nj->kni", ts[:, :3, :3], pa) + ts[:, None, :3, 3]
    count = (np.linalg.norm(moved - pb[None], axis=2) < tol_m).sum(axis=1)
    best = ts[int(count.argmax())]
    inl = np.linalg.norm(pa @ best[:3, :3].T + best[:3, 3] - pb, axis=1) < tol_m
    if inl.sum() < 3:
        return None, inl
    t = kabsch(pa[inl], pb[inl])
    inl = np.linalg.norm(pa @ t[:3, :3].T + t[:3, 3] - pb, axis=1) < tol_m
    return t, inl


def agreement(t: np.ndarray, pa: np.ndarray, pb: np.ndarray, tol_m: float) -> np.ndarray:
    """Which lifted matches a transform b_from_a explains (within ``tol_m``)."""
    if not len(pa):
        return np.zeros(0, dtype=bool)
    return np.linalg.norm(pa @ t[:3, :3].T + t[:3, 3] - pb, axis=1) < tol_m


def priors_from_features(features: list[dict], ids: list[str], tol_m: float, min_matches: int,
                         seed: int = 0, window: int = 8) -> tuple[list[np.ndarray], list[str]]:
    """world_from_cam priors for a capture without poses: scan 0 is the origin, and every other scan is
    placed along the maximum spanning tree of verified matches between scans at most ``window`` apart in
    the visit order (so a scan that shares little with the scan before it is placed from one after it).
    A scan that shares fewer than ``min_matches`` with every reachable scan keeps the pose of the scan
    before it and is returned by id among the unplaced: registration then finds it or names it."""
    import heapq

    rng = np.random.default_rng(seed)
    n = len(features)
    fits: dict[tuple[int, int], tuple[np.ndarray, int]] = {}
    for a in range(n):
        for b in range(a + 1, min(n, a + window + 1)):
            t, inl = feature_fit(*lifted_matches(features[b], features[a]), tol_m, rng)  # a_from_b
            if t is not None and inl.sum() >= min_matches:
                fits[(a, b)] = (t, int(inl.sum()))
    poses: dict[int, np.ndarray] = {0: np.eye(4)}

    def grow() -> None:
        """Prim's maximum spanning tree from the placed scans over the fits found so far."""
        heap = [(-m, a, b) for (a, b), (_, m) in fits.items() if (a in poses) != (b in poses)]
        heapq.heapify(heap)
        while heap:
            m, a, b = heapq.heappop(heap)
            new = b if a in poses else a
            if new in poses:
                continue
            t = fits[(a, b)][0]
            poses[new] = poses[a] @ t if new == b else poses[b] @ invert(t)
            log.info("prior of %s from %s (%d matches)", ids[new], ids[a if new == b else b], -m)
            for (c, d), (_, mm) in fits.items():
                if (c == new) != (d == new) and ((d if c == new else c) not in poses):
                    heapq.heappush(heap, (-mm, c, d))

    grow()
    # scans the window could not reach: match them against every placed scan, however far in the tour
    rest = [k for k in range(n) if k not in poses]
    for k in rest:
        for j in sorted(poses):
            a, b = min(j, k), max(j, k)
            if (a, b) not in fits:
                t, inl = feature_fit(*lifted_matches(features[b], features[a]), tol_m, rng)
                if t is not None and inl.sum() >= min_matches:
                    fits[(a, b)] = (t, int(inl.sum()))
    grow()
    unplaced = [ids[k] for k in range(n) if k not in poses]
    out = []
    for k in range(n):
        out.append(poses[k] if k in poses else (out[-1] if out else np.eye(4)))
    if unplaced:
        log.warning("no pose and too few verified features (< %d) to place %s", min_matches, ", ".join(unplaced))
    return out, unplaced
