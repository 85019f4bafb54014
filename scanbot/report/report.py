"""``scanbot report``: a self-contained HTML page (images embedded) and report.json for a run folder,
or for a mesh made elsewhere against a true surface."""

from __future__ import annotations

import base64
import io
import json
import logging
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.scene.scene import Scene
from scanbot.scene.load import load_scene
from scanbot.errors import ScanbotError
from scanbot.report.html import to_html
from scanbot.report.links import measure_links
from scanbot.report.metrics import mesh_quality, mesh_statistics, pose_errors
from scanbot.report.model import render_oblique, splat_oblique, splat_top, surface_spread

log = logging.getLogger(__name__)

CEILING_CUT_M = 2.0
"""The view from above starts this high, under the ceiling, so that the rooms show."""


# --------------------------------------------------------------------------- pictures

def _png(img: np.ndarray) -> str:
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode()


def _fig_png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def render_top(mesh: Scene, px_per_m: float = 40.0, cut_m: float = CEILING_CUT_M) -> np.ndarray:
    """Orthographic view from above of a coloured mesh, rays starting ``cut_m`` above the floor."""
    import open3d as o3d
    lo, hi = mesh.bounds()
    w = int(np.clip((hi[0] - lo[0]) * px_per_m, 16, 1600))
    h = int(np.clip((hi[1] - lo[1]) * px_per_m, 16, 1600))
    xs = np.linspace(lo[0], hi[0], w)
    ys = np.linspace(hi[1], lo[1], h)
    gx, gy = np.meshgrid(xs, ys)
    rays = np.zeros((h * w, 6), dtype=np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = gx.ravel(), gy.ravel(), min(cut_m, hi[2] - 1e-3), -1.0
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    ans = rc.cast_rays(o3d.core.Tensor(rays))
    hit = np.isfinite(ans["t_hit"].numpy())
    img = np.full((h * w, 3), 255, dtype=np.uint8)
    img[hit] = mesh.colours_at(ans["primitive_ids"].numpy()[hit].astype(np.int64), ans["primitive_uvs"].numpy()[hit])
    return img.reshape(h, w, 3)


def render_inside(mesh: Scene, world_from_cam: np.ndarray, width: int = 1024) -> np.ndarray:
    from scanbot.capture.render import Renderer
    rgb, _, _ = Renderer(mesh).render(world_from_cam, width, width // 2)
    return rgb


def overlap_graph_png(grid, poses: dict[int, np.ndarray], pairs: list[dict], title: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colormaps

    from scanbot.plan.figure import draw_map, map_rgb
    fig, ax = plt.subplots(figsize=(7, 6))
    if grid is not None:
        draw_map(ax, grid, map_rgb(grid))
    cmap = colormaps["viridis"]
    for p in pairs:
        a, b = poses.get(p["source_idx"]), poses.get(p["target_idx"])
        if a is None or b is None:
            continue
        xs, ys = [a[0, 3], b[0, 3]], [a[1, 3], b[1, 3]]
        if p["accepted"] and not p.get("pruned"):
            ax.plot(xs, ys, "-", color=cmap(min(p["overlap"], 1.0)), lw=1.8)
        else:
            ax.plot(xs, ys, "--", color="red", lw=1.0)
    pts = np.array([[t[0, 3], t[1, 3]] for t in poses.values()]) if poses else np.zeros((0, 2))
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], s=14, c="k", zorder=3)
        pad = 1.5
        ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
        ax.set_ylim(pts[:, 1].min() - pad, pts[:, 1].max() + pad)
    sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(0, 1))
    fig.colorbar(sm, ax=ax, label="overlap of accepted pairs (rejected: red dashes)")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    return _fig_png(fig)


def ceiling_cut(poses: dict[int, np.ndarray]) -> float:
    """The height above which views from above leave the model out (the ceiling): half a metre over the
    median camera, or CEILING_CUT_M without poses (a floor at z = 0)."""
    if not poses:
        return CEILING_CUT_M
    return float(np.median([t[2, 3] for t in poses.values()]) + 0.5)


def registered_clouds(recon: Path, poses_doc: dict, max_points: int = 400_000) -> dict[str, dict]:
    """Each connected scan's prepared cloud (recon/cache/) in its final pose: id -> {points (camera
    frame), pose, world (a seeded sample for pictures), colours (uint8)}; {} without the cache."""
    cache = recon / formats.RECON_CACHE
    ids = [(k, s) for k, s in enumerate(poses_doc["scans"]) if s["connected"]]
    if not ids or not all((cache / f"{s['id']}.npz").is_file() for _, s in ids):
        return {}
    rng = np.random.default_rng(0)
    per_scan = max(1000, max_points // len(ids))
    out = {}
    for _, s in ids:
        with np.load(cache / f"{s['id']}.npz") as z:
            pts, cols = z["points"].astype(np.float64), z["colors"]
        pose = np.asarray(s["world_from_cam"], float)
        pick = rng.choice(len(pts), per_scan, replace=False) if len(pts) > per_scan else np.arange(len(pts))
        out[s["id"]] = {"points": pts, "pose": pose, "world": pts[pick] @ pose[:3, :3].T + pose[:3, 3],
                        "colours": np.clip(cols[pick] * 255, 0, 255).astype(np.uint8)}
    return out


def links_png(clouds: dict[str, dict], links: dict, poses_doc: dict) -> str:
    """The links over a top view of the registered clouds: kept links coloured by their median error,
    those over the limit thick red, dropped pairs between connected scans dotted grey."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colormaps

    pos = {s["id"]: np.asarray(s["world_from_cam"], float)[:3, 3] for s in poses_doc["scans"]}
    label = {s["id"]: str(k) for k, s in enumerate(poses_doc["scans"])}
    fig, ax = plt.subplots(figsize=(8, 7))
    pts = np.concatenate([c["world"] for c in clouds.values()])
    cut = ceiling_cut({k: np.asarray(s["world_from_cam"], float) for k, s in enumerate(poses_doc["scans"])
                       if s["connected"]})
    pts = pts[pts[:, 2] < cut]
    ax.scatter(pts[:, 0], pts[:, 1], s=0.2, c="0.75", lw=0, rasterized=True)
    limit = links["limit_m"]
    cmap, norm = colormaps["viridis"], matplotlib.colors.Normalize(0, 1.5 * limit)
    connected = {s["id"] for s in poses_doc["scans"] if s["connected"]}
    for d in links["dropped"]:
        if d["source"] in connected and d["target"] in connected:
            a, b = pos[d["source"]], pos[d["target"]]
            ax.plot([a[0], b[0]], [a[1], b[1]], ":", color="0.55", lw=0.7)
    for k in links["links"]:
        a, b = pos[k["source"]], pos[k["target"]]
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color=cmap(norm(k["median_m"])) if k["passes"] else "#b00020",
                lw=1.8 if k["passes"] else 3.0)
    for s in poses_doc["scans"]:
        p = pos[s["id"]]
        ax.scatter([p[0]], [p[1]], s=22, c="k" if s["id"] in connected else "#b00020", zorder=3)
        ax.annotate(label[s["id"]], (p[0], p[1]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    sm = matplotlib.cm.ScalarMappable(cmap=cmap, norm=norm)
    fig.colorbar(sm, ax=ax, label=f"link error, median (m); red: over the limit {limit:.3f} m")
    ax.set_aspect("equal")
    ax.set_title("links over the registered clouds (scans by visit index; dotted: pairs dropped)", fontsize=9)
    return _fig_png(fig)


def _panorama(reg: dict | None, cap_dir: Path | None, cap: dict | None, scan_id: str) -> np.ndarray | None:
    """The colour panorama taken at a scan, 1024 x 512, or None when its file is gone."""
    from PIL import Image
    path = None
    if reg is not None and (reg.get("capture_images") or {}).get(scan_id):
        path = Path(reg["capture_images"][scan_id][0])
    if (path is None or not path.is_file()) and cap is not None and cap_dir is not None:
        rel = next((s["rgb"] for s in cap["scans"] if s["id"] == scan_id), None)
        path = cap_dir / rel if rel else None
    if path is None or not path.is_file():
        return None
    try:
        return np.asarray(Image.open(path).convert("RGB").resize((1024, 512)))
    except OSError:
        return None


# --------------------------------------------------------------------------- the report

def _mesh_scene(path: Path) -> Scene:
    import open3d as o3d
    m = o3d.io.read_triangle_mesh(str(path))
    if len(m.triangles) == 0:
        return Scene(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), source=str(path))
    cols = (np.asarray(m.vertex_colors) * 255).astype(np.uint8) if m.has_vertex_colors() else None
    return Scene(np.asarray(m.vertices), np.asarray(m.triangles, dtype=np.int64), vertex_colors=cols, source=str(path))


def visible_from(truth: Scene, centres: np.ndarray, max_range_m: float):
    """A mask function: which points of the true surface a camera at one of ``centres`` sees directly."""
    import open3d as o3d
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(truth.vertices.astype(np.float32)), o3d.core.Tensor(truth.faces.astype(np.uint32)))

    def mask(points: np.ndarray) -> np.ndarray:
        seen = np.zeros(len(points), dtype=bool)
        for c in centres:
            d = points - c
            dist = np.linalg.norm(d, axis=1)
            near = (dist < max_range_m) & ~seen
            if not near.any():
                continue
            rays = np.hstack([np.repeat(c[None], near.sum(), 0), d[near] / dist[near, None]]).astype(np.float32)
            t = rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            idx = np.flatnonzero(near)
            seen[idx[t >= dist[near] - 0.01]] = True
        return seen
    return mask


def make_report(out: Path, mesh_path: Path | None, truth_path: Path | None = None, run: Path | None = None,
                tau_m: float = 0.05, rounds: list[dict] | None = None, recon: Path | None = None,
                max_link_error_m: float | None = None) -> dict:
    """Write report.json and report.html into ``out`` (and, for a run, gaps.json and gaps.png: the
    gaps the reconstruction left, scanbot/gaps.py); return the report document. ``run``: a run folder;
    ``recon``: a bare recon folder instead (its capture folder and plan are found from its
    registration.json, when they still exist). ``rounds``: the close-loop rounds so far (their table).
    ``max_link_error_m``: the link limit (None: from the capture's depth noise, report/links.py)."""
    doc: dict = {"format": formats.REPORT_FORMAT, "tau_m": tau_m}
    images: dict[str, str] = {}
    plan_doc = cap = reg = poses_doc = grid = cap_dir = plan_dir = None
    rec_dir = recon if recon is not None else (run / formats.RUN_RECON if run is not None else None)
    if rec_dir is not None:
        rj = rec_dir / formats.REGISTRATION_JSON
        reg = formats.read_registration(rj) if rj.is_file() else None
        pp = rec_dir / formats.POSES_JSON
        poses_doc = formats.read_poses(pp) if pp.is_file() else None
    if run is not None:
        pj = run / formats.RUN_PLAN / formats.PLAN_JSON
        plan_doc, plan_dir = (formats.read_plan(pj), pj.parent) if pj.is_file() else (None, None)
        cap_dir = run / formats.RUN_CAPTURES
        stages = run / formats.STAGE_LOG
        doc["stages_s"] = json.loads(stages.read_text()) if stages.is_file() else {}
    elif reg is not None:
        cap_dir = formats.capture_dir_of(reg)
    if cap_dir is not None and (cap_dir / formats.CAPTURE_JSON).is_file():
        cap = formats.read_capture(cap_dir)
        if plan_doc is None:
            for cand in (cap_dir / formats.PLAN_JSON, Path(str(cap.get("source", {}).get("plan") or "-"))):
                if cand.is_file():
                    plan_doc, plan_dir = formats.read_plan(cand), cand.parent
                    break
    out.mkdir(parents=True, exist_ok=True)  # once the inputs read well
    if recon is not None:
        doc["inputs"] = {"recon": str(recon), "captures": None if cap is None else str(cap_dir),
                         "plan": plan_doc is not None}
    if plan_doc is not None:
        m, c = plan_doc["metrics"], plan_doc["params"]
        doc["plan"] = {**m, "target_area_m2": plan_doc.get("region", {}).get("target_area_m2"),
                       "capture_time_s": c["capture_time_s"], "speed_mps": c["speed_mps"],
                       "coverage_target": c.get("coverage")}
        png = plan_dir / formats.PLAN_PNG
        if png.is_file():
            images["plan"] = base64.b64encode(png.read_bytes()).decode()
        if plan_doc.get("map"):
            try:
                from scanbot.gridmap import load_map
                grid = load_map(plan_doc["map"])
            except ScanbotError:
                grid = None
    est_poses: dict[int, np.ndarray] = {}
    if poses_doc is not None:
        est_poses = {k: np.asarray(s["world_from_cam"]) for k, s in enumerate(poses_doc["scans"]) if s["connected"]}
    if reg is not None:
        doc["registration"] = {"verdict": reg["verdict"], "timings_s": reg["timings_s"],
                               "n_pairs": len(reg["pairs"]),
                               "n_accepted": sum(p["accepted"] and not p.get("pruned") for p in reg["pairs"]),
                               "pairs": [{"source": p["source_id"], "target": p["target_id"],
                                          "distance_m": p["prior_distance_m"], "overlap": p["overlap"],
                                          "rmse_m": p["inlier_rmse_m"], "visual_matches": p.get("visual_matches"),
                                          "accepted": p["accepted"] and not p.get("pruned"), "reason": p["reason"]}
                                         for p in reg["pairs"]]}
        images["overlap"] = overlap_graph_png(grid, est_poses, reg["pairs"], "registration: overlap graph")
    clouds = registered_clouds(rec_dir, poses_doc) if reg is not None and poses_doc is not None else {}
    if clouds:
        doc["links"] = measure_links(rec_dir, reg, poses_doc, max_link_error_m)
        images["links"] = links_png(clouds, doc["links"], poses_doc)
        pts = np.concatenate([c["world"] for c in clouds.values()])
        cols = np.concatenate([c["colours"] for c in clouds.values()])
        below = pts[:, 2] < ceiling_cut(est_poses)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        images["clouds_top"] = _png(splat_top(pts[below], cols[below], lo, hi))
        images["clouds_oblique"] = _png(splat_oblique(pts[below], cols[below]))
    elif reg is not None:
        doc["links"] = {"not_measured": f"the recon folder's {formats.RECON_CACHE}/ (its prepared clouds) is gone"}
    if cap is not None and poses_doc is not None and all("world_from_cam_true" in s for s in cap["scans"]):
        ks = sorted(est_poses)
        doc["poses"] = {"ids": [cap["scans"][k]["id"] for k in ks],
                        **pose_errors([np.asarray(cap["scans"][k]["world_from_cam_true"]) for k in ks],
                                      [est_poses[k] for k in ks])}
    if mesh_path is not None and mesh_path.is_file():
        mesh = _mesh_scene(mesh_path)
        doc["mesh_statistics"] = mesh_statistics(mesh.vertices, mesh.faces)
        cut = ceiling_cut(est_poses)
        if len(mesh.faces):
            images["top"] = _png(render_top(mesh, cut_m=cut))
            images["oblique"] = _png(render_oblique(mesh, cut_m=cut))
            doc["views"] = []
            for n, k in enumerate(sorted(est_poses)[:: max(1, len(est_poses) // 3)][:3]):
                scan_id = poses_doc["scans"][k]["id"]
                images[f"inside_{n}"] = _png(render_inside(mesh, est_poses[k]))
                pano = _panorama(reg, cap_dir, cap, scan_id)
                if pano is not None:
                    images[f"photo_{n}"] = _png(pano)
                doc["views"].append({"scan": scan_id, "panorama": pano is not None})
            if clouds:
                doc["surface_spread"] = surface_spread({i: (c["points"], c["pose"]) for i, c in clouds.items()},
                                                       mesh, doc["links"]["limit_m"])
        if truth_path is not None and truth_path.is_file():
            truth = load_scene(truth_path)
            q = mesh_quality(mesh.vertices, mesh.faces, truth.vertices, truth.faces, tau_m)
            doc["mesh_quality_whole_truth"] = q
            if cap is not None:
                centres = np.array([np.asarray(s.get("world_from_cam_true", s["world_from_cam_prior"]))[:3, 3]
                                    for s in cap["scans"]])
                doc["mesh_quality"] = mesh_quality(mesh.vertices, mesh.faces, truth.vertices, truth.faces, tau_m,
                                                   true_region=visible_from(truth, centres, 6.0))
                doc["mesh_quality"]["truth_restricted_to"] = "surface visible from a scan within 6 m"
            else:
                doc["mesh_quality"] = q
    if plan_doc is not None and reg is not None and poses_doc is not None and plan_doc.get("map"):
        from scanbot.gaps import gaps_png, find_gaps
        try:
            verts = mesh.vertices if mesh_path is not None and mesh_path.is_file() else np.zeros((0, 3))
            gaps = find_gaps(plan_doc, reg, poses_doc, verts)
        except ScanbotError as exc:
            log.warning("gaps not measured: %s", exc)
        else:
            gdoc = gaps.to_json()
            formats.write_json(out / formats.GAPS_JSON, gdoc)
            gaps_png(gaps, poses_doc, out / formats.GAPS_PNG, "gaps: what the reconstruction did not deliver")
            images["gaps"] = base64.b64encode((out / formats.GAPS_PNG).read_bytes()).decode()
            doc["gaps"] = {"clean": gdoc["clean"], "unconnected": gdoc["registration"]["unconnected"],
                           "components": [len(c["scans"]) for c in gdoc["registration"]["components"]],
                           "failed_hop_pairs": len(gdoc["registration"]["failed_hop_pairs"]),
                           "target_cells_reconstructed": gdoc["coverage"]["reconstructed_share"],
                           "unreconstructed_regions": len(gdoc["coverage"]["regions"]),
                           "unreconstructed_area_m2": round(sum(r["area_m2"] for r in gdoc["coverage"]["regions"]), 3),
                           "wall_holes": len(gdoc["walls"]["holes"])}
            if clouds:  # the map's floor under the registered clouds themselves (all their points)
                pts = np.concatenate([c["points"] @ c["pose"][:3, :3].T + c["pose"][:3, 3] for c in clouds.values()])
                doc["gaps"]["target_cells_covered_by_clouds"] = find_gaps(plan_doc, reg, poses_doc, pts).to_json()[
                    "coverage"]["reconstructed_share"]
    if rounds:
        doc["rounds"] = rounds
    formats.write_text(out / formats.REPORT_HTML, to_html(doc, images))
    formats.write_json(out / formats.REPORT_JSON, doc)  # last: a run's report is done when this exists
    return doc
