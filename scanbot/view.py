"""``scanbot view RUN/``: the run in a browser (viser, a maintained web 3D viewer that nerfstudio uses).

What it shows, each in a folder of the scene tree that the GUI's checkboxes hide or show:

* ``/mesh``: the fused mesh, coloured, decimated to ``BROWSER_TRIANGLES`` for the browser (the GUI's
  "full mesh" button sends the whole one), with the ceiling (``report.ceiling_cut``) hidden on demand;
* ``/scans/<id>``: every scan at its pose (a frame), coloured by its registration status (green:
  registered, orange: connected but not registered within the tolerance, red: not connected);
  ``/bounds/<id>``: a sphere of its 95 % bound where the recon gives one; a click on a scan opens its
  panorama in the GUI;
* ``/pairs/kept``, ``/pairs/rejected``: the pairs as lines (green, red);
* ``/tour``: the plan's legs on the floor;
* ``/gaps``: the report's gaps (unreconstructed floor regions, wall holes: their boxes on the floor; stray
  scans are the red frames);
* ``/round``: with ``--round K``, that close-loop round's new viewpoints.

The run folder is the contract: the viewer only reads it (docs/formats.md, "Viewer").
"""

from __future__ import annotations

import logging
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.errors import ScanbotError

log = logging.getLogger(__name__)

BROWSER_TRIANGLES = 400_000
"""The mesh is decimated to this many triangles for the browser (a phone or laptop draws it smoothly)."""

STATUS_COLOURS = {"registered": (40, 170, 60), "connected": (240, 150, 20), "not connected": (210, 30, 40)}


@dataclass
class RunView:
    """What the viewer shows of a run, read from its folder (no server needed: tests read it too)."""

    run: Path
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    mesh_colours: np.ndarray | None = None
    scans: list[dict] = field(default_factory=list)  # id, world_from_cam, status, bound_m, panorama
    pairs_kept: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    pairs_rejected: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    tour: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    gap_boxes: list[dict] = field(default_factory=list)  # kind, bbox_xy_m, label
    round_viewpoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ceiling_cut_m: float = 2.0


def _recon_dir(run: Path) -> Path:
    if (run / formats.REGISTRATION_JSON).is_file():
        return run  # a bare recon folder
    return run / formats.RUN_RECON


def read_run(run: str | Path, round_k: int | None = None) -> RunView:
    """The viewer's content of a run folder (or a bare recon folder); one-line errors."""
    import open3d as o3d

    from scanbot.report.report import ceiling_cut

    run = Path(run)
    if not run.is_dir():
        raise ScanbotError(f"{run} is not a folder (give a run folder or a recon folder)")
    rec = _recon_dir(run)
    if not (rec / formats.POSES_JSON).is_file():
        raise ScanbotError(f"{run} has no {formats.RUN_RECON}/{formats.POSES_JSON}: nothing reconstructed to view yet")
    view = RunView(run)
    poses = formats.read_poses(rec / formats.POSES_JSON)
    reg = formats.read_registration(rec) if (rec / formats.REGISTRATION_JSON).is_file() else None
    held = {e["id"]: e for e in (reg or {}).get("verdict", {}).get("scans", [])}
    images = (reg or {}).get("capture_images") or {}
    cap_dir = formats.capture_dir_of(reg) if reg else None
    cap = formats.read_capture(cap_dir, check_images=False) if cap_dir else None
    rel = {s["id"]: cap_dir / s["rgb"] for s in cap["scans"]} if cap else {}
    by_id = {}
    for s in poses["scans"]:
        v = held.get(s["id"], {})
        status = "not connected" if not s["connected"] else ("registered" if v.get("registered") else "connected")
        pano = Path(images[s["id"]][0]) if s["id"] in images else rel.get(s["id"])
        entry = {"id": s["id"], "world_from_cam": np.asarray(s["world_from_cam"], float), "status": status,
                 "bound_m": v.get("bound_m"), "panorama": pano if pano is not None and pano.is_file() else None}
        view.scans.append(entry)
        by_id[s["id"]] = entry
    view.ceiling_cut_m = ceiling_cut({k: e["world_from_cam"] for k, e in enumerate(view.scans)
                                      if e["status"] != "not connected"})
    if reg is not None:
        kept, rejected = [], []
        for p in reg["pairs"]:
            a, b = by_id.get(p["source_id"]), by_id.get(p["target_id"])
            if a is None or b is None:
                continue
            seg = [a["world_from_cam"][:3, 3], b["world_from_cam"][:3, 3]]
            (kept if p["accepted"] and not p.get("pruned") else rejected).append(seg)
        view.pairs_kept = np.asarray(kept, float).reshape(-1, 2, 3)
        view.pairs_rejected = np.asarray(rejected, float).reshape(-1, 2, 3)
    plan_path = run / formats.RUN_PLAN / formats.PLAN_JSON
    if plan_path.is_file():
        plan = formats.read_plan(plan_path)
        segs = [[[*p, 0.02], [*q, 0.02]] for leg in plan["legs"] for p, q in zip(leg["path"], leg["path"][1:])]
        view.tour = np.asarray(segs, float).reshape(-1, 2, 3)
    gaps_path = run / formats.RUN_REPORT / formats.GAPS_JSON
    if gaps_path.is_file():
        import json
        g = json.loads(gaps_path.read_text())
        for r in g.get("coverage", {}).get("regions", []):
            view.gap_boxes.append({"kind": "floor", "bbox_xy_m": r["bbox_xy_m"], "label": f"{r['area_m2']:.1f} m2 unreconstructed"})
        for h in g.get("walls", {}).get("holes", []):
            view.gap_boxes.append({"kind": "wall", "bbox_xy_m": h["bbox_xy_m"], "label": f"wall hole {h['length_m']:.1f} m"})
    if round_k is not None:
        from scanbot.pipeline import ROUNDS_DIR
        rp = run / ROUNDS_DIR / f"round_{round_k}" / formats.RUN_PLAN / formats.PLAN_JSON
        if not rp.is_file():
            have = sorted(p.name for p in (run / ROUNDS_DIR).glob("round_*")) if (run / ROUNDS_DIR).is_dir() else []
            raise ScanbotError(f"{run} has no round {round_k}" + (f" (it has {', '.join(have)})" if have else
                                                                  " (run scanbot replan first)"))
        vps = formats.read_plan(rp)["viewpoints"]
        view.round_viewpoints = np.array([[v["x"], v["y"], 0.05] for v in vps], float).reshape(-1, 3)
    mesh_path = rec / formats.MESH_PLY
    if mesh_path.is_file():
        m = o3d.io.read_triangle_mesh(str(mesh_path))
        if len(m.triangles):
            view.mesh_vertices = np.asarray(m.vertices)
            view.mesh_faces = np.asarray(m.triangles)
            view.mesh_colours = (np.asarray(m.vertex_colors) * 255).astype(np.uint8) if m.has_vertex_colors() else None
    return view


def decimated(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray | None, triangles: int):
    """The mesh with about ``triangles`` or fewer: vertex clustering on a grid whose cell is sized from the
    surface area (area / cell^2 is about half the triangles), each cell's vertices merged into their mean
    (colours too), triangles that collapse dropped. Numpy, about 1 s for 3 M triangles (Open3D's quadric
    decimation takes minutes there and its clustering 3 s)."""
    if len(faces) <= triangles:
        return vertices, faces, colours
    sample = faces[np.random.default_rng(0).choice(len(faces), min(len(faces), 100_000), replace=False)]
    tri = vertices[sample]  # the surface area from a sample of the triangles: enough to size the grid
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum() \
        * len(faces) / len(sample)
    cell = float(np.sqrt(2.0 * area / triangles))
    for _ in range(4):  # a coarser grid until it fits (surfaces seen twice, fine texture)
        key = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
        flat = (key[:, 0] * (key[:, 1].max() + 1) + key[:, 1]) * (key[:, 2].max() + 1) + key[:, 2]
        cells, of = np.unique(flat, return_inverse=True)
        f = of.reshape(-1)[faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        if len(f) > triangles:  # the same triangle from two surfaces merged: once (one integer key per triangle)
            fs = np.sort(f, axis=1)
            n = np.int64(len(cells))
            _, first = np.unique((fs[:, 0] * n + fs[:, 1]) * n + fs[:, 2], return_index=True)
            f = f[np.sort(first)]
        if len(f) <= triangles:
            break
        cell *= 1.3
    of = of.reshape(-1)
    counts = np.bincount(of, minlength=len(cells)).astype(float)
    v = np.stack([np.bincount(of, vertices[:, k], len(cells)) for k in range(3)], axis=1) / counts[:, None]
    cols = None
    if colours is not None:
        cols = (np.stack([np.bincount(of, colours[:, k].astype(float), len(cells)) for k in range(3)], axis=1)
                / counts[:, None]).astype(np.uint8)
    return v, f, cols


def below(vertices: np.ndarray, faces: np.ndarray, cut_m: float) -> np.ndarray:
    """The faces of a mesh with a corner below ``cut_m`` (the ceiling left out)."""
    return faces[vertices[faces][:, :, 2].min(axis=1) < cut_m]


def port_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _wxyz(rotation: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation
    x, y, z, w = Rotation.from_matrix(rotation).as_quat()
    return (float(w), float(x), float(y), float(z))


def _mesh_trimesh(vertices, faces, colours):
    import trimesh
    return trimesh.Trimesh(vertices, faces, vertex_colors=colours if colours is not None else None, process=False)


def serve(view: RunView, host: str = "127.0.0.1", port: int = 8080):
    """Start the viewer's server on ``host:port`` with the run's scene; returns the viser server."""
    import viser

    if not port_free(host, port):
        raise ScanbotError(f"port {port} is taken on {host}: choose another with --port")
    server = viser.ViserServer(host=host, port=port, label="scanbot", verbose=False)
    scene = server.scene
    scene.set_up_direction("+z")
    handles: dict[str, list] = {}
    if view.mesh_faces is not None:
        v, f, c = decimated(view.mesh_vertices, view.mesh_faces, view.mesh_colours, BROWSER_TRIANGLES)
        state = {"v": v, "f": f, "c": c}

        def show_mesh(ceiling: bool) -> None:
            faces = state["f"] if ceiling else below(state["v"], state["f"], view.ceiling_cut_m)
            handles["mesh"] = [scene.add_mesh_trimesh("/mesh", _mesh_trimesh(state["v"], faces, state["c"]))]
        show_mesh(False)
    for s in view.scans:
        t = s["world_from_cam"]
        frame = scene.add_frame(f"/scans/{s['id']}", wxyz=_wxyz(t[:3, :3]), position=tuple(t[:3, 3]),
                                axes_length=0.25, axes_radius=0.012, origin_radius=0.06,
                                origin_color=STATUS_COLOURS[s["status"]])
        handles.setdefault("scans", []).append(frame)
        if s["bound_m"] is not None and s["bound_m"] > 0:
            handles.setdefault("bounds", []).append(scene.add_icosphere(
                f"/bounds/{s['id']}", radius=float(min(s["bound_m"], 5.0)), color=STATUS_COLOURS[s["status"]],
                opacity=0.18, subdivisions=2, position=tuple(t[:3, 3])))
    for group, name, segs, colour in (("pairs", "/pairs/kept", view.pairs_kept, (40, 170, 60)),
                                      ("pairs", "/pairs/rejected", view.pairs_rejected, (210, 30, 40)),
                                      ("tour", "/tour", view.tour, (30, 90, 220))):
        if len(segs):
            handles.setdefault(group, []).append(scene.add_line_segments(name, segs.astype(np.float32), colour,
                                                                         thickness=0.02))
    for k, g in enumerate(view.gap_boxes):
        x0, y0, x1, y1 = g["bbox_xy_m"]
        handles.setdefault("gaps", []).append(scene.add_box(
            f"/gaps/{g['kind']}_{k}", dimensions=(max(x1 - x0, 0.05), max(y1 - y0, 0.05), 0.04),
            position=((x0 + x1) / 2, (y0 + y1) / 2, 0.02),
            color=(230, 60, 200) if g["kind"] == "floor" else (255, 200, 0), opacity=0.45))
        handles["gaps"].append(scene.add_label(f"/gaps/{g['kind']}_{k}/label", g["label"], position=(0, 0, 0.2)))
    if len(view.round_viewpoints):
        handles["round"] = [scene.add_point_cloud(
            "/round", view.round_viewpoints.astype(np.float32),
            np.tile(np.array([[0, 200, 255]], np.uint8), (len(view.round_viewpoints), 1)), point_size=0.15)]

    gui = server.gui
    gui.add_markdown(f"**scanbot** · {view.run}\n\n{len(view.scans)} scans · green registered, orange connected, "
                     "red not connected · spheres: 95 % bounds")
    for group in ("mesh", "scans", "bounds", "pairs", "tour", "gaps", "round"):
        if not handles.get(group):
            continue
        box = gui.add_checkbox(f"show {group}", True)

        @box.on_update
        def _(event, group=group, box=box) -> None:
            for h in handles[group]:
                h.visible = box.value
    if view.mesh_faces is not None:
        ceiling = gui.add_checkbox("show the ceiling", False)

        @ceiling.on_update
        def _(event) -> None:
            show_mesh(ceiling.value)
        full = gui.add_button(f"full mesh ({len(view.mesh_faces):,} triangles)", disabled=len(view.mesh_faces) <= len(state["f"]))

        @full.on_click
        def _(event) -> None:
            state.update(v=view.mesh_vertices, f=view.mesh_faces, c=view.mesh_colours)
            show_mesh(ceiling.value)
    panorama = {"handle": None}
    for s, frame in zip(view.scans, handles.get("scans", [])):
        @frame.on_click
        def _(event, s=s) -> None:
            if panorama["handle"] is not None:
                panorama["handle"].remove()
            if s["panorama"] is None:
                panorama["handle"] = gui.add_markdown(f"{s['id']}: its panorama file is gone")
                return
            from PIL import Image
            img = np.asarray(Image.open(s["panorama"]).convert("RGB").resize((1024, 512)))
            panorama["handle"] = gui.add_image(img, label=f"{s['id']} ({s['status']})")
    return server


def run_viewer(run: str | Path, port: int = 8080, host: str = "127.0.0.1", round_k: int | None = None,
               seconds: float | None = None) -> None:
    """``scanbot view``: read the run, serve it, print the address, and wait (``seconds``: then stop)."""
    t0 = time.perf_counter()
    view = read_run(run, round_k)
    server = serve(view, host, port)
    print(f"scanbot view: http://{host}:{port}/ (ready in {time.perf_counter() - t0:.1f} s; Ctrl-C stops)", flush=True)
    try:
        if seconds is not None:
            time.sleep(seconds)
        else:
            while True:
                time.sleep(3600)
    finally:
        server.stop()
