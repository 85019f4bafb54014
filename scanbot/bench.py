"""``scanbot bench``: every method on every map, side by side with the paper's Tables I-II and Fig. 6.

Each (map, method) run happens in a child process with a time limit, so that a method that hangs or
fails gets "–" and its reason in the table and never brings the bench down. Children write their
plan.json under ``OUT/plans/<map>/<method>/``; the parent only reads files.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from scanbot import formats
from scanbot.errors import ScanbotError
from scanbot.gridmap import GridMap, load_map
from scanbot.plan.config import METHOD_NAMES, PlanConfig

log = logging.getLogger(__name__)

BENCH_FORMAT = "scanbot.bench/1"
RESULTS_JSON = "results.json"
RESULTS_MD = "results.md"
PLANS_DIR = "plans"

# The paper's figures (Scanning Bot, IROS 2025). Table I: coverage % / viewpoints; Table II: planning
# time s (16-core Ryzen 9). None where the paper has "-" (no plan). grid and the paper's 3DMR (our
# nbv stand-in, whose Table II figure is exploration time) are marked in PAPER_NOTES.
PAPER_TABLE1 = {
    "bcd": {"corner": (99.8, 259), "corridor": (100, 304), "loop": (100, 219), "loop_with_corridor": (100, 404),
            "room": (100, 594), "room_with_corner": (100, 342)},
    "contour": {"corner": (100, 296), "corridor": (100, 256), "loop": (100, 191), "loop_with_corridor": (100, 277),
                "room": (100, 480), "room_with_corner": (99.9, 386)},
    "gkvm": {"corner": None, "corridor": (85.7, 48), "loop": None, "loop_with_corridor": (87.4, 60),
             "room": (72.3, 72), "room_with_corner": (72.2, 52)},
    "nbv": {"corner": (99.3, 86), "corridor": (99.3, 75), "loop": (99.9, 61), "loop_with_corridor": (99.3, 93),
            "room": (99.4, 182), "room_with_corner": (99.4, 117)},
    "scanbot": {"corner": (99.0, 58), "corridor": (99.4, 70), "loop": (99.6, 36), "loop_with_corridor": (99.9, 70),
                "room": (99.6, 127), "room_with_corner": (98.9, 89)},
}
PAPER_TABLE2 = {
    "bcd": {"corner": 0.01, "corridor": 0.01, "loop": 0.01, "loop_with_corridor": 0.01, "room": 0.02,
            "room_with_corner": 0.01},
    "contour": {"corner": 0.01, "corridor": 0.01, "loop": 0.01, "loop_with_corridor": 0.01, "room": 0.11,
                "room_with_corner": 0.07},
    "gkvm": {"corner": None, "corridor": 17.56, "loop": None, "loop_with_corridor": 15.27, "room": 12.50,
             "room_with_corner": 10.39},
    "scanbot": {"corner": 7.82, "corridor": 7.57, "loop": 5.62, "loop_with_corridor": 8.60, "room": 65.68,
                "room_with_corner": 10.37},
}
PAPER_NAMES = {"bcd": "BCD", "contour": "CLCPP", "gkvm": "GKVM", "nbv": "3DMR", "scanbot": "Our method"}


@dataclass
class Run:
    map: str
    method: str
    status: str            # "ok" | "failed" | "timeout"
    reason: str = ""
    metrics: dict | None = None
    plan_path: str = ""
    wall_s: float = 0.0


EXPLORE_BENCH_ENV = "SCANBOT_EXPLORE_BENCH"
"""Environment variable naming the Explore-Bench folder (with maps/paper/ and worlds/), as --explore-bench does."""


def explore_bench(folder: str | Path | None = None) -> Path:
    """The Explore-Bench folder: ``folder`` (--explore-bench), else $SCANBOT_EXPLORE_BENCH; a one-line
    error when neither is given or it lacks maps/paper/."""
    import os
    given = folder or os.environ.get(EXPLORE_BENCH_ENV)
    if not given:
        raise ScanbotError("the paper's maps and worlds are not bundled (their licence is unstated): pass "
                           f"--explore-bench DIR, the Explore-Bench folder with maps/paper/ and worlds/, or set "
                           f"{EXPLORE_BENCH_ENV}")
    root = Path(given)
    if not (root / "maps" / "paper").is_dir():
        raise ScanbotError(f"Explore-Bench folder {root} has no maps/paper/ (from --explore-bench or {EXPLORE_BENCH_ENV})")
    return root


def default_maps(folder: str | Path | None = None) -> list[Path]:
    """The paper's six maps in the Explore-Bench folder's maps/paper/ (``explore_bench``)."""
    return sorted((explore_bench(folder) / "maps" / "paper").glob("*.yaml"))


def map_names(paths: list[Path]) -> list[str]:
    names = [p.stem for p in paths]
    if len(set(names)) < len(names):
        names = [f"{p.parent.name}_{p.stem}" for p in paths]
    return names


def _child(map_path: str, config: dict, out_dir: str, queue) -> None:
    try:
        from scanbot.plan.planner import plan
        from scanbot.synthetic import box_room
        cfg = PlanConfig.from_dict(config)
        plan(box_room(3.0, 2.0, 0.1), replace(cfg, start_xy_m=None))  # load the compiled kernels first
        grid = load_map(map_path)
        result = plan(grid, cfg)
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        formats.write_plan(result, Path(out_dir))
        queue.put(("ok", ""))
    except ScanbotError as exc:
        queue.put(("failed", str(exc)))
    except Exception as exc:  # a bug in a method must not bring the bench down
        last = traceback.format_exc().strip().splitlines()[-1]
        queue.put(("failed", f"{type(exc).__name__}: {exc}" if str(exc) else last))


def run_one(map_path: Path, name: str, method: str, config: PlanConfig, out: Path, time_limit_s: float) -> Run:
    plan_dir = out / PLANS_DIR / name / method
    ctx = mp.get_context("spawn")  # numba's OpenMP threads make fork unsafe
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(str(map_path), replace(config, method=method).to_dict(),
                                            str(plan_dir), queue), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    proc.join(time_limit_s)
    wall = time.perf_counter() - t0
    if proc.is_alive():
        proc.kill()
        proc.join()
        return Run(name, method, "timeout", f"no plan within the {time_limit_s:g} s limit", wall_s=wall)
    status, reason = ("failed", f"exited with code {proc.exitcode}") if queue.empty() else queue.get()
    if status != "ok":
        return Run(name, method, status, reason, wall_s=wall)
    doc = formats.read_plan(plan_dir)
    return Run(name, method, "ok", "", doc["metrics"], str((plan_dir / formats.PLAN_JSON).relative_to(out)), wall)


def run_bench(maps: list[Path], methods: list[str], out: Path, config: PlanConfig = PlanConfig(),
              time_limit_s: float = 120.0, progress=None) -> list[Run]:
    """Run every method on every map; write results.json, results.md and one figure per map."""
    for m in methods:
        if m not in METHOD_NAMES:
            raise ScanbotError(f"unknown method {m!r}; choose from {', '.join(METHOD_NAMES)}")
    for p in maps:
        if not Path(p).is_file():
            raise ScanbotError(f"map {p} does not exist")
    if time_limit_s <= 0:
        raise ScanbotError(f"time limit must be positive, got {time_limit_s}")
    out.mkdir(parents=True, exist_ok=True)
    names = map_names(list(maps))
    runs: list[Run] = []
    total = len(maps) * len(methods)
    for mp_path, name in zip(maps, names):
        for method in methods:
            if progress is not None:
                progress(f"{name} / {method}", len(runs), total)
            runs.append(run_one(Path(mp_path), name, method, config, out, time_limit_s))
            log.info("%s / %s: %s %s", name, method, runs[-1].status, runs[-1].reason)
        draw_map_figure(Path(mp_path), name, [r for r in runs if r.map == name], out, config)
    if progress is not None:
        progress("done", total, total)
    doc = {"format": BENCH_FORMAT, "maps": {n: str(p) for n, p in zip(names, maps)}, "methods": methods,
           "params": config.to_dict(), "time_limit_s": time_limit_s,
           "runs": [r.__dict__ for r in runs],
           "paper": {"table1": PAPER_TABLE1, "table2": PAPER_TABLE2}}
    (out / RESULTS_JSON).write_text(json.dumps(doc, indent=1))
    (out / RESULTS_MD).write_text(results_markdown(runs, names, methods))
    return runs


# --------------------------------------------------------------------------- tables

def _cell(run: Run | None, fmt) -> str:
    if run is None:
        return ""
    if run.status != "ok":
        return f"– ({run.reason})"
    return fmt(run.metrics)


def _paper1(method: str, name: str) -> str:
    if method not in PAPER_TABLE1 or name not in PAPER_TABLE1[method]:
        return ""
    v = PAPER_TABLE1[method][name]
    return " [paper –]" if v is None else f" [paper {v[0]:g} / {v[1]}]"


def _paper2(method: str, name: str) -> str:
    if method not in PAPER_TABLE2 or name not in PAPER_TABLE2[method]:
        return ""
    v = PAPER_TABLE2[method][name]
    return " [paper –]" if v is None else f" [paper {v:g}]"


def results_markdown(runs: list[Run], names: list[str], methods: list[str]) -> str:
    by = {(r.map, r.method): r for r in runs}

    def table(title: str, fmt, paper=None) -> list[str]:
        lines = [f"### {title}", "", "| method | " + " | ".join(names) + " |",
                 "|---|" + "---|" * len(names)]
        for m in methods:
            cells = [_cell(by.get((n, m)), fmt) + ((paper(m, n) if paper else "") if by.get((n, m)) else "")
                     for n in names]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        return lines + [""]

    out = ["# scanbot bench", "",
           "Our figures, with the paper's in brackets where it reports them (its maps were rebuilt by its own "
           "exploration run, so they are a reference, not the same input). `nbv` stands in for the paper's "
           "3DMR, `contour` for CLCPP; `grid` is the hand-laid grid the paper does not run.", ""]
    out += table("Table I: coverage % / viewpoints",
                 lambda m: f"{100 * m['coverage']:.1f} / {m['n_viewpoints']}", _paper1)
    out += table("Certificate: lower bound on the viewpoints (plan.json `lower_bound`) / gap = viewpoints / bound - 1",
                 lambda m: (f"{m['lower_bound']} / {100 * m['gap']:.0f} %" if m.get("lower_bound") else "–"))
    out += table("Table II: planning time (s)", lambda m: f"{m['planning_time_s']:.2f}", _paper2)
    out += table("Path length (m) / estimated scan time (min)",
                 lambda m: f"{m['path_length_m']:.0f} / {m['est_scan_time_s'] / 60:.0f}")
    out += table("Hop-rule violations (viewpoints with no earlier scan within max hop and in sight)",
                 lambda m: f"{m['hop_violations']}")
    return "\n".join(out)


# --------------------------------------------------------------------------- figures

def draw_map_figure(map_path: Path, name: str, runs: list[Run], out: Path, config: PlanConfig) -> Path | None:
    """One panel per method (viewpoints, seen cells, path), as the paper's Fig. 6."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scanbot.plan.figure import draw_on
    from scanbot.plan.metrics import seen_cells, viewpoint_cells
    from scanbot.plan.planner import working_region

    try:
        grid: GridMap = load_map(map_path)
        work, cleaning, region = working_region(grid, config, quiet=True)
    except ScanbotError:
        return None
    n = len(runs)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.4 * rows), dpi=130, squeeze=False)
    for ax, run in zip(axes.ravel(), runs):
        if run.status != "ok":
            ax.text(0.5, 0.5, f"{run.method}\n– ({run.reason})", ha="center", va="center", wrap=True, fontsize=8)
            ax.set_axis_off()
            continue
        doc = formats.read_plan(out / run.plan_path)
        xy = np.array([[v["x"], v["y"]] for v in doc["viewpoints"]]).reshape(-1, 2)
        legs = [np.asarray(leg["path"]) for leg in doc["legs"]]
        seen = seen_cells(work, region.region_targets, viewpoint_cells(work, xy), config.scan_range_m)
        m = run.metrics
        title = f"{run.method}: {m['n_viewpoints']} VPs, cov {100 * m['coverage']:.1f} %"
        draw_on(ax, grid, xy, [v["kind"] for v in doc["viewpoints"]], legs, seen, title, numbers=False,
                cleaning=cleaning)
    for ax in axes.ravel()[n:]:
        ax.set_axis_off()
    fig.suptitle(f"{name}: scan range {config.scan_range_m:g} m, max hop {config.max_hop_m:g} m", fontsize=10)
    fig.tight_layout()
    path = out / f"fig_{name}.png"
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- end to end

E2E_METHODS = ("scanbot", "gkvm", "grid")
E2E_GRID_SPACING_M = 3.0
"""The grid of the end-to-end bench is sparser than the hop limit: what the hop rule buys shows there."""


def run_e2e(worlds: list[Path], out: Path, methods=E2E_METHODS, preset: str = "demo", progress=None,
            explore_bench_dir: str | Path | None = None) -> list[dict]:
    """plan-and-scan per method on each Explore-Bench world (its map in the Explore-Bench folder's
    maps/paper/), then a table of registration verdicts and mesh quality: e2e.md and e2e.json in ``out``."""
    from scanbot.pipeline import exit_code_of, plan_and_scan
    from scanbot.runconfig import RUN_PRESETS

    rows = []
    import os
    given = explore_bench_dir or os.environ.get(EXPLORE_BENCH_ENV)
    total = len(worlds) * len(methods)
    for world in worlds:
        # the world's map: in the Explore-Bench folder given, else in the one the world lies in (worlds/..)
        root = explore_bench(given) if given else Path(world).resolve().parent.parent
        map_path = root / "maps" / "paper" / f"{Path(world).stem}.yaml"
        if not map_path.is_file():
            raise ScanbotError(f"no map for world {world}: expected {map_path}")
        for method in methods:
            if progress is not None:
                progress(f"{Path(world).stem} / {method}", len(rows), total)
            base = RUN_PRESETS[preset]
            cfg = replace(base, plan=replace(base.plan, method=method, grid_spacing_m=E2E_GRID_SPACING_M))
            run = out / Path(world).stem / method
            try:
                rep = plan_and_scan(map_path, run, cfg, world=Path(world))
                v = rep["registration"]["verdict"]
                rows.append({"world": Path(world).stem, "method": method, "status": "ok",
                             "viewpoints": rep["plan"]["n_viewpoints"], "coverage": rep["plan"]["coverage"],
                             "hop_violations": rep["plan"]["hop_violations"],
                             "connected": f"{v['n_connected']}/{v['n_scans']}", "all_connected": v["all_connected"],
                             "hop_pairs_rejected": len(v["hop_pairs_rejected"]),
                             "unregistered": [a["scan"] for a in v["registered_to_no_earlier_scan"]],
                             "ate_rmse_m": rep.get("poses", {}).get("ate_rmse_m"),
                             "f_score": rep["mesh_quality"]["f_score"], "recall": rep["mesh_quality"]["recall"],
                             "recall_whole_truth": rep.get("mesh_quality_whole_truth", {}).get("recall"),
                             "completeness_median_m": rep["mesh_quality"]["completeness_median_m"],
                             "report": str(run / "report" / "report.html"), "exit_code": int(exit_code_of(rep))})
            except ScanbotError as exc:
                rows.append({"world": Path(world).stem, "method": method, "status": "failed", "reason": str(exc)})
    if progress is not None:
        progress("done", total, total)
    (out / "e2e.json").write_text(json.dumps(rows, indent=1))
    lines = ["| world | method | viewpoints | coverage % | hop violations | scans connected | hop pairs rejected "
             "| ATE RMSE (cm) | F-score (5 cm) | recall (seen truth) | share of whole truth | completeness median (mm) |",
             "|" + "---|" * 12]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['world']} | {r['method']} | – ({r['reason']}) |" + " |" * 9)
            continue
        ate = f"{100 * r['ate_rmse_m']:.2f}" if r["ate_rmse_m"] is not None else "–"
        lines.append(f"| {r['world']} | {r['method']} | {r['viewpoints']} | {100 * r['coverage']:.1f} | "
                     f"{r['hop_violations']} | {r['connected']} | {r['hop_pairs_rejected']} | {ate} | "
                     f"{r['f_score']:.3f} | {r['recall']:.3f} | {r['recall_whole_truth']:.3f} | "
                     f"{1000 * r['completeness_median_m']:.1f} |")
    (out / "e2e.md").write_text("\n".join(lines) + "\n")
    return rows


# --------------------------------------------------------------------------- close the loop

CLOSE_LOOP_SCENES = ("plain-corridor", "cabinets", "short-reach")
"""The scenes of ``scanbot bench --close-loop``, each made so that the first plan must fail:

* ``plain-corridor``: a straight corridor 23 m x 1.6 m without doors, extruded with flat colours: blank
  walls leave its axis to nothing but the odometry (the pairs' information says nothing along it, so
  the factor graph's bounds along it are the odometry's, and closer scans would be as blind);
* ``cabinets``: the bundled office map, but the scene holds eight cabinets 1.9 m tall the map does not
  show (map and 3D disagree: views blocked, scans planned where a cabinet stands or behind two that close
  a corridor and a doorway: the robot stops short of them, capture.robot_poses);
* ``short-reach``: the bundled office map, but the scanner's range reaches 2.2 m (the floor only
  1.6 m out from a 1.5 m camera) while the plan counts on 2 m of floor."""


def _corridor_map(res: float = 0.05):
    """A straight corridor 23 m long and 1.6 m wide, no door, no turn: along it, only its far ends
    give geometry a hold."""
    from scanbot.gridmap import FREE, OCCUPIED, GridMap
    occ = np.full((int(3 / res), int(24 / res)), OCCUPIED, dtype=np.int8)
    c = lambda m: int(round(m / res))  # noqa: E731
    occ[c(0.7):c(2.3), c(0.5):c(23.5)] = FREE
    return GridMap(occ, res)


def _cabinets(grid, n: int = 8, seed: int = 5):
    """Scene of ``n`` cabinets 1.2 m x 0.5 m x 1.9 m on open floor of the map, at least 2.5 m apart."""
    from scanbot.scene.scene import Scene, merge_scenes
    from scanbot.plan.region import find_region
    from scanbot.synthetic_worlds import box_mesh
    region = find_region(grid, 0.3, None)
    iy, ix = np.nonzero(region.drivable & (region.clearance_m >= 0.9))
    rng = np.random.default_rng(seed)
    chosen = []
    for k in rng.permutation(len(ix)):
        x, y = grid.cell_to_world(ix[k], iy[k])
        if all(np.hypot(x - a, y - b) >= 2.5 for a, b in chosen):
            chosen.append((float(x), float(y)))
        if len(chosen) == n:
            break
    parts = []
    for j, (x, y) in enumerate(chosen):
        w, d = (1.2, 0.5) if j % 2 == 0 else (0.5, 1.2)
        v, f, _ = box_mesh((x - w / 2, y - d / 2, 0.0), (x + w / 2, y + d / 2, 1.9), per_side=4)
        shade = rng.integers(60, 200, size=(len(v), 3)).astype(np.uint8)  # speckled paint: some texture
        parts.append(Scene(v, f, vertex_colors=shade, source="cabinet"))
    return merge_scenes(parts, "cabinets")


def _close_loop_scene(name: str, folder: Path):
    """(map yaml, scene or None, capture changes) of a close-loop bench scene."""
    from scanbot.scene.scene import merge_scenes, save_scene, scene_from_map
    from scanbot.gridmap import load_map, save_map
    from scanbot.runconfig import default_map
    folder.mkdir(parents=True, exist_ok=True)
    if name == "plain-corridor":
        yaml_path = save_map(_corridor_map(), folder / "corridor.yaml")
        scene = save_scene(scene_from_map(load_map(yaml_path), plain=True), folder / "plain_corridor.ply")
        return yaml_path, scene, {}
    if name == "cabinets":
        grid = load_map(default_map())
        scene = merge_scenes([scene_from_map(grid), _cabinets(grid)], "office with cabinets")
        return default_map(), save_scene(scene, folder / "office_cabinets.ply"), {}
    if name == "short-reach":
        return default_map(), None, {"max_range_m": 2.2}
    raise ScanbotError(f"unknown close-loop scene {name!r} (known: {', '.join(CLOSE_LOOP_SCENES)})")


def _true_targets(map_path: Path, scene, config) -> np.ndarray:
    """(H, W) bool on the plan's map grid: metrics.seeable_targets of the true map, the scene sliced by
    ``scanbot map`` onto the map's grid (the map itself when the scene is the map extruded)."""
    from scanbot.plan.metrics import seeable_targets
    from scanbot.scene.load import load_scene
    from scanbot.scene.slicer import map_from_scene

    grid = load_map(map_path)
    return seeable_targets(grid if scene is None else map_from_scene(load_scene(scene), like=grid), config)


def run_close_loop(out: Path, scenes=CLOSE_LOOP_SCENES, preset: str = "demo", max_rounds: int | None = None, executor=None,
                   progress=None) -> list[dict]:
    """plan-and-scan --close-loop on each scene (CLOSE_LOOP_SCENES); closeloop.md and closeloop.json
    in ``out``: round 0 against the final round."""
    from scanbot.gaps import gaps_of_run
    from scanbot.pipeline import exit_code_of, plan_and_scan
    from scanbot.runconfig import RUN_PRESETS

    rows = []
    for k, name in enumerate(scenes):
        if progress is not None:
            progress(name, k, len(scenes))
        map_path, scene, capture = _close_loop_scene(name, out / "scenes" / name)
        cfg = RUN_PRESETS[preset].updated(capture=capture)
        t0 = time.perf_counter()
        try:
            rep = plan_and_scan(Path(map_path), out / name, cfg, scene=scene, close_loop=True,
                                max_rounds=max_rounds, executor=executor, preset=preset)
        except ScanbotError as exc:
            rows.append({"scene": name, "status": "failed", "reason": str(exc)})
            continue
        rounds = rep["rounds"]
        v = rep["registration"]["verdict"]
        true_targets = _true_targets(Path(map_path), scene, cfg.plan)
        final_gaps = gaps_of_run(Path(rep["final"]))
        res2 = final_gaps.grid.resolution_m ** 2
        final = {"scans": v["n_scans"], "connected": v["n_connected"], "all_connected": v["all_connected"],
                 "hop_pairs_rejected": len(v["hop_pairs_rejected"]),
                 "target_cells_reconstructed": rep.get("gaps", {}).get("target_cells_reconstructed"),
                 "share_of_whole_truth": (rep.get("mesh_quality_whole_truth") or {}).get("reconstructed_share_of_truth"),
                 "ate_rmse_m": (rep.get("poses") or {}).get("ate_rmse_m"),
                 "true_target_m2": float(true_targets.sum() * res2),
                 "plan_target_m2": float(final_gaps.targets.sum() * res2),
                 "true_targets_reconstructed": float((final_gaps.surface & true_targets).sum()
                                                     / max(int(true_targets.sum()), 1))}
        first = rounds[0]["before"] if rounds else final
        extra = final["scans"] - first["scans"]
        # the first round's proven lower bound on the cover scans it had to add (replan: cover_lower_bound)
        # (None: no drivable position sees enough to reach the target, so no count of scans does)
        bound = first["scans"] if not rounds else None if rounds[0].get("cover_meets_target") is False else \
            first["scans"] + (rounds[0].get("cover_lower_bound") or 0)
        rows.append({"scene": name, "status": "ok", "round0": first, "final": final, "rounds": len(
            [r for r in rounds if r.get("scans_added")]), "extra_scans": extra,
            "extra_share": extra / max(first["scans"], 1), "fewest_final_scans": bound,
            "extra_scan_time_s": sum(r.get("extra_scan_time_s", 0.0) for r in rounds),
            "stopped": [r["stopped"] for r in rounds if r.get("stopped")],
            "exit_code": int(exit_code_of(rep)), "wall_s": time.perf_counter() - t0,
            "report": str(Path(rep["final"]) / "report" / "report.html")})
    if progress is not None:
        progress("done", len(scenes), len(scenes))
    (out / "closeloop.json").write_text(json.dumps(rows, indent=1))
    pct = lambda v: "–" if v is None else f"{100 * v:.1f}"  # noqa: E731
    cm = lambda v: "–" if v is None else f"{100 * v:.2f}"  # noqa: E731

    def fewest(n, n0):
        return "none reaches the coverage target" if n is None else f"{n} (+{100 * (n / max(n0, 1) - 1):.0f} %)"

    lines = ["| scene | rounds | scans 0 → final | connected 0 → final | hop pairs rejected 0 → final "
             "| target cells reconstructed % 0 → final | true map: target m2 (plan's) / reconstructed % "
             "| whole true surface % 0 → final | ATE cm 0 → final "
             "| extra scans | fewest final scans (bound) | extra scan time | targets met |", "|" + "---|" * 13]
    for r in rows:
        if r["status"] != "ok":
            lines.append(f"| {r['scene']} | – ({r['reason']}) |" + " |" * 11)
            continue
        a, b = r["round0"], r["final"]
        bound = r["fewest_final_scans"]
        met = (b["all_connected"] and b["true_targets_reconstructed"] >= 0.99
               and (r["extra_share"] <= 0.2 or (bound is not None and b["scans"] <= 1.15 * bound)))
        lines.append(f"| {r['scene']} | {r['rounds']} | {a['scans']} → {b['scans']} | {a['connected']} → {b['connected']} "
                     f"| {a['hop_pairs_rejected']} → {b['hop_pairs_rejected']} "
                     f"| {pct(a['target_cells_reconstructed'])} → {pct(b['target_cells_reconstructed'])} "
                     f"| {b['true_target_m2']:.1f} ({b['plan_target_m2']:.1f}) / {pct(b['true_targets_reconstructed'])} "
                     f"| {pct(a['share_of_whole_truth'])} → {pct(b['share_of_whole_truth'])} "
                     f"| {cm(a['ate_rmse_m'])} → {cm(b['ate_rmse_m'])} | {r['extra_scans']} ({100 * r['extra_share']:.0f} %) "
                     f"| {fewest(r['fewest_final_scans'], a['scans'])} "
                     f"| {r['extra_scan_time_s'] / 60:.1f} min | {'yes' if met else 'no'} |")
    lines.append("")
    lines.append("Targets: the final round all connected, >= 99 % of the true map's target cells reconstructed in the "
                 "mesh (the scene sliced by `scanbot map` onto the plan's grid, with the plan's robot radius: floor no "
                 "position the robot reaches sees is no target), and at most 20 % more scans than round 0 or at most "
                 "15 % over the fewest final scans. Fewest final scans: round 0's scans plus the first round's "
                 "proven lower bound on the cover scans that reach the plan's coverage target from them (links not "
                 "counted), so no round that keeps round 0's scans ends with fewer; \"none\" when no drivable position "
                 "sees enough of what is missing.")
    (out / "closeloop.md").write_text("\n".join(lines) + "\n")
    return rows
