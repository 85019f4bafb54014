"""Mesh quality against a true surface, with the standard definitions (docs/formats.md, "Report").

* accuracy: distance from each reconstructed vertex to the true surface (mean, median);
* completeness: distance from points sampled uniformly on the true surface to the reconstruction;
* Chamfer distance: the mean of the two means;
* precision / recall at tau: the share of reconstructed vertices within tau of the truth, and of true
  samples within tau of the reconstruction; F-score = 2 P R / (P + R) (Tanks and Temples);
* reconstructed share of the true surface: recall, as an area fraction (the samples are uniform in area).
"""

from __future__ import annotations

import numpy as np


def _scene(vertices, faces):
    import open3d as o3d
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.asarray(vertices, dtype=np.float32)),
                     o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
    return rc


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) points uniform in area on a triangle mesh."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def mesh_quality(rec_vertices: np.ndarray, rec_faces: np.ndarray, true_vertices: np.ndarray,
                 true_faces: np.ndarray, tau_m: float = 0.05, n_samples: int = 200_000, seed: int = 0,
                 true_region=None) -> dict:
    """The metrics of a reconstruction against the truth. ``true_region(points) -> bool mask`` limits
    the true surface to the part the scans could see (e.g. the floor plan's bounding box)."""
    rng = np.random.default_rng(seed)
    samples = sample_surface(np.asarray(true_vertices, float), np.asarray(true_faces), n_samples, rng)
    if true_region is not None:
        samples = samples[true_region(samples)]
    d_acc = _scene(true_vertices, true_faces).compute_distance(
        np.asarray(rec_vertices, dtype=np.float32)).numpy() if len(rec_vertices) else np.zeros(0)
    d_comp = _scene(rec_vertices, rec_faces).compute_distance(samples.astype(np.float32)).numpy() \
        if len(rec_faces) else np.full(len(samples), np.inf)
    precision = float((d_acc < tau_m).mean()) if len(d_acc) else 0.0
    recall = float((d_comp < tau_m).mean()) if len(d_comp) else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    finite = np.isfinite(d_comp)
    return {"tau_m": tau_m,
            "accuracy_mean_m": float(d_acc.mean()) if len(d_acc) else None,
            "accuracy_median_m": float(np.median(d_acc)) if len(d_acc) else None,
            "completeness_mean_m": float(d_comp[finite].mean()) if finite.any() else None,
            "completeness_median_m": float(np.median(d_comp[finite])) if finite.any() else None,
            "chamfer_m": float((d_acc.mean() + d_comp[finite].mean()) / 2) if len(d_acc) and finite.any() else None,
            "precision": precision, "recall": recall, "f_score": float(f),
            "reconstructed_share_of_truth": recall}


def mesh_statistics(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Vertices, triangles, connected components (triangles sharing edges), surface area, and holes
    (closed loops of boundary edges, i.e. edges that belong to one triangle only) with the boundary's
    total length."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, dtype=np.int64)
    out = {"vertices": int(len(vertices)), "triangles": int(len(faces))}
    if len(faces) == 0:
        return {**out, "components": 0, "holes": 0, "boundary_edges": 0, "boundary_length_m": 0.0, "area_m2": 0.0}
    n_tri = len(faces)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    # one integer per edge: np.unique on 1-D keys is ~40x faster than on rows (7.5 s -> 0.2 s, 2.7 M triangles)
    keys, edge_of, count = np.unique(e[:, 0] * len(vertices) + e[:, 1], return_inverse=True, return_counts=True)
    # components: triangles and edges as one graph, each triangle joined to its three edges
    tri = np.tile(np.arange(n_tri), 3)
    g = coo_matrix((np.ones(len(tri)), (tri, n_tri + edge_of.ravel())), shape=(n_tri + len(keys),) * 2)
    out["components"] = int(len(np.unique(connected_components(g, directed=False)[1][:n_tri])))
    boundary = np.stack([keys[count == 1] // len(vertices), keys[count == 1] % len(vertices)], axis=1)
    out["boundary_edges"] = int(len(boundary))
    v = np.asarray(vertices, float)
    out["boundary_length_m"] = float(np.linalg.norm(v[boundary[:, 0]] - v[boundary[:, 1]], axis=1).sum())
    if len(boundary):  # holes = connected components of the boundary-edge graph
        nodes, inv = np.unique(boundary.ravel(), return_inverse=True)
        inv = inv.reshape(-1, 2)
        g = coo_matrix((np.ones(len(inv)), (inv[:, 0], inv[:, 1])), shape=(len(nodes), len(nodes)))
        out["holes"] = int(connected_components(g, directed=False)[0])
    else:
        out["holes"] = 0
    tri = np.asarray(vertices, float)[faces]
    out["area_m2"] = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    return out


def pose_errors(true: list[np.ndarray], est: list[np.ndarray]) -> dict:
    from scanbot.geometry import invert, rotation_angle_deg
    t, r = [], []
    for a, b in zip(true, est):
        e = invert(a) @ b
        t.append(float(np.linalg.norm(e[:3, 3])))
        r.append(rotation_angle_deg(e[:3, :3]))
    t_arr = np.array(t)
    return {"per_scan_translation_m": t, "per_scan_rotation_deg": r,
            "ate_rmse_m": float(np.sqrt(np.mean(t_arr ** 2))) if len(t) else None,
            "max_translation_m": float(t_arr.max()) if len(t) else None,
            "max_rotation_deg": float(max(r)) if r else None}
