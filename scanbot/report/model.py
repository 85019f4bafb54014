"""The model without a truth: pictures of the fused mesh and of the registered clouds, and how well
the clouds agree with the surface fused from them (docs/formats.md, "Report", section "Model").
All pictures are made by raycasting or by splatting points with a depth buffer: no display, no GPU."""

from __future__ import annotations

import numpy as np

from scanbot.scene.scene import Scene
from scanbot.geometry import transform_points

OBLIQUE_ELEVATION_DEG = 40.0
"""The oblique views look down at this angle, from the south-west of the model's box."""


def _oblique_camera(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eye, centre) of the oblique view of a set of points: far enough that a 50 deg view holds the box
    of their 1st-99th percentiles (a few stray points through a window do not shrink the model)."""
    lo, hi = np.percentile(points, [1, 99], axis=0)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    dist = radius / np.tan(np.radians(25.0)) * 1.05
    el = np.radians(OBLIQUE_ELEVATION_DEG)
    direction = np.array([-np.cos(el) * np.sqrt(0.5), -np.cos(el) * np.sqrt(0.5), np.sin(el)])
    return centre + dist * direction, centre


def render_oblique(mesh: Scene, width: int = 900, height: int = 640, cut_m: float | None = None) -> np.ndarray:
    """A perspective view of the mesh from above at 40 deg, shaded by the surface's facing so that the
    walls read; the part above ``cut_m`` (the ceiling) is left out."""
    import open3d as o3d

    keep = np.ones(len(mesh.faces), bool)
    if cut_m is not None:
        keep = mesh.vertices[mesh.faces][:, :, 2].min(axis=1) < cut_m
    faces = mesh.faces[keep]
    eye, centre = _oblique_camera(mesh.vertices)
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    rays = rc.create_rays_pinhole(50.0, o3d.core.Tensor(centre.astype(np.float32)),
                                  o3d.core.Tensor(eye.astype(np.float32)),
                                  o3d.core.Tensor(np.array([0, 0, 1], np.float32)), width, height)
    ans = rc.cast_rays(rays)
    hit = np.isfinite(ans["t_hit"].numpy()).ravel()
    img = np.full((height * width, 3), 255, np.uint8)
    ids = np.flatnonzero(keep)[ans["primitive_ids"].numpy().ravel()[hit].astype(np.int64)]
    colour = mesh.colours_at(ids, ans["primitive_uvs"].numpy().reshape(-1, 2)[hit]).astype(float)
    normal = ans["primitive_normals"].numpy().reshape(-1, 3)[hit]
    view = rays.numpy().reshape(-1, 6)[hit, 3:]
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    shade = 0.45 + 0.55 * np.abs(np.einsum("ij,ij->i", normal, view))
    img[hit] = np.clip(colour * shade[:, None], 0, 255).astype(np.uint8)
    return img.reshape(height, width, 3)


def splat_top(points: np.ndarray, colours: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              px_per_m: float = 40.0) -> np.ndarray:
    """Registered cloud points seen from above (the highest point of each pixel wins)."""
    w = int(np.clip((hi[0] - lo[0]) * px_per_m, 16, 1600))
    h = int(np.clip((hi[1] - lo[1]) * px_per_m, 16, 1600))
    col = np.clip(((points[:, 0] - lo[0]) / (hi[0] - lo[0] + 1e-9) * (w - 1)).astype(np.int64), 0, w - 1)
    row = np.clip(((hi[1] - points[:, 1]) / (hi[1] - lo[1] + 1e-9) * (h - 1)).astype(np.int64), 0, h - 1)
    return _zbuffer(row, col, -points[:, 2], colours, h, w)


def splat_oblique(points: np.ndarray, colours: np.ndarray, width: int = 900, height: int = 640) -> np.ndarray:
    """Registered cloud points from an oblique camera placed as the mesh's (the nearest point of each
    pixel wins)."""
    eye, centre = _oblique_camera(points)
    fwd = (centre - eye) / np.linalg.norm(centre - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    p = points - eye
    z = p @ fwd
    f = 0.5 * width / np.tan(np.radians(25.0))
    ok = z > 0.1
    u = (p[ok] @ right) / z[ok] * f + width / 2
    v = (p[ok] @ down) / z[ok] * f + height / 2
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return _zbuffer(v[inside].astype(np.int64), u[inside].astype(np.int64), z[ok][inside],
                    colours[ok][inside], height, width)


def _zbuffer(row, col, depth, colours, h, w) -> np.ndarray:
    img = np.full((h * w, 3), 255, np.uint8)
    order = np.argsort(-depth)  # far first: the nearest write wins
    img[(row * w + col)[order]] = colours[order]
    return img.reshape(h, w, 3)


def surface_spread(clouds: dict[str, tuple[np.ndarray, np.ndarray]], mesh: Scene, within_m: float,
                   sample: int = 20000, seed: int = 0) -> dict:
    """How far the registered clouds lie from the surface fused from them: per scan and over all,
    the median and 90th percentile of the unsigned distance of (a seeded sample of) its points to the
    mesh, and the share within ``within_m``. ``clouds``: id -> (camera-frame points, world_from_cam)."""
    import open3d as o3d

    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    rng = np.random.default_rng(seed)
    per_scan, every = {}, []
    for scan_id, (pts, pose) in clouds.items():
        if len(pts) > sample:
            pts = pts[rng.choice(len(pts), sample, replace=False)]
        d = rc.compute_distance(o3d.core.Tensor(transform_points(pose, pts).astype(np.float32))).numpy()
        every.append(d)
        per_scan[scan_id] = _spread(d, within_m)
    allv = np.concatenate(every) if every else np.zeros(0)
    return {"within_m": within_m, "all": _spread(allv, within_m), "per_scan": per_scan}


def _spread(d: np.ndarray, within_m: float) -> dict:
    if not len(d):
        return {"median_m": None, "p90_m": None, "share_within": None}
    return {"median_m": round(float(np.median(d)), 5), "p90_m": round(float(np.quantile(d, 0.9)), 5),
            "share_within": round(float((d <= within_m).mean()), 4)}
