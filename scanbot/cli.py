"""The ``scanbot`` command: parse, load, call, save. Nothing else lives here."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

from scanbot import __version__
from scanbot.errors import ConfigError, Exit, ScanbotError, worst

log = logging.getLogger("scanbot")



# --------------------------------------------------------------------------- helpers

class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit code 2) instead of the usage block."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y in metres (e.g. 1.5,-2), got {text!r}") from None
    return x, y


def _setup_logging(verbose: int) -> None:
    import warnings
    warnings.filterwarnings("ignore", message="The TBB threading layer")  # numba's note on an old TBB: not ours
    level = logging.WARNING if verbose == 0 else logging.INFO if verbose == 1 else logging.DEBUG
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    root = logging.getLogger("scanbot")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
    for name in ("numba", "matplotlib", "PIL"):
        logging.getLogger(name).setLevel(logging.WARNING)


class _Bars:
    """One tqdm bar per long stage, driven by the stages' progress callbacks."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.bars = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        from tqdm import tqdm
        bar = self.bars.get(stage)
        if bar is None:
            bar = self.bars[stage] = tqdm(total=total if total > 0 else None, desc=stage, unit="",
                                          leave=False, file=sys.stderr, dynamic_ncols=True)
        bar.update(done - bar.n)
        if total > 0 and done >= total:
            bar.close()

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def _labelled_bar(bars, name: str, quiet: bool):
    """A progress(label, done, total) that moves the bar ``name`` and shows the label beside it."""
    def progress(label: str, done: int, total: int) -> None:
        if not quiet:
            bars(name, done, total)
            bar = bars.bars.get(name)
            if bar is not None:
                bar.set_postfix_str(label)
    return progress


def _executor(args):
    """The backend of the parallel steps: ``--scheduler`` (dask) or ``--workers`` local processes."""
    from scanbot.executor import make_executor
    return make_executor(getattr(args, "scheduler", None), getattr(args, "workers", None))


def _add_backend(p, workers_help: str) -> None:
    p.add_argument("--workers", type=int, metavar="N", help=workers_help)
    p.add_argument("--scheduler", metavar="ADDR",
                   help="run the parallel steps on a Dask cluster: tcp://HOST:PORT, or 'local' to start one on "
                        "this machine with --workers processes, one per core by default (docs/cluster.md)")


def _prepare_out(out: Path, names: list[str], overwrite: bool, make: bool = True) -> None:
    """Check that ``out`` may take ``names`` (nothing the user has is overwritten without --overwrite)
    and make it (``make``); callers read their inputs first, so that bad input leaves no folder."""
    if out.exists() and not out.is_dir():
        raise ScanbotError(f"output {out} exists and is not a folder")
    clash = [n for n in names if (out / n).exists()]
    if clash and not overwrite:
        raise ScanbotError(f"{out / clash[0]} already exists; choose another -o or pass --overwrite")
    if make:
        out.mkdir(parents=True, exist_ok=True)


def _minutes(seconds: float) -> str:
    m = int(round(seconds / 60))
    return f"{m // 60} h {m % 60:02d} min" if m >= 60 else f"{m} min"


# --------------------------------------------------------------------------- plan

def _add_plan_options(p: argparse.ArgumentParser, method: bool = True, taken: set | None = None,
                      prefix: str = "") -> None:
    """Every PlanConfig field as an option (scanbot/options.py), its docstring as its help."""
    from scanbot.options import add_options
    from scanbot.plan.config import PlanConfig
    add_options(p, PlanConfig, "planner (docs/formats.md: 'Planner choices', 'Map cleaning')",
                prefix=prefix, taken=taken, skip=() if method else ("method",))


def _plan_config(args):
    """The PlanConfig of the options given (the rest at their defaults)."""
    from scanbot.options import given, updated
    from scanbot.plan.config import PlanConfig
    return updated(PlanConfig(), given(args, PlanConfig))


def coverage_shortfall(plan) -> str | None:
    """Why a plan ends below its coverage target, in one line (None when it meets it)."""
    m, c = plan.metrics, plan.config
    if m["coverage"] >= c.coverage - 1e-12:
        return None
    a = plan.grid_resolution_m ** 2
    parts = []
    if m.get("unseen_unseeable_cells") is not None:
        parts.append(f"{m['unseen_unseeable_cells'] * a:.1f} m2 no drivable position can see within "
                     f"{c.scan_range_m:g} m")
        parts.append(f"{m['unseen_below_gain_cells'] * a:.1f} m2 only in pieces below the minimum gain of "
                     f"{c.min_gain_m2:g} m2 per scan" if c.min_gain_m2 > 0 else
                     f"{m['unseen_below_gain_cells'] * a:.1f} m2 that a drivable position sees but the plan does not")
    return (f"coverage {100 * m['coverage']:.2f} % is below the target {100 * c.coverage:g} %"
            + (": of the rest, " + ", ".join(parts) if parts else f": {plan.stats.get('cover_stop', '')}"))


def _print_plan_summary(plan, out: Path, written: list[Path]) -> None:
    m, c, r = plan.metrics, plan.config, plan.region
    a = plan.grid_resolution_m ** 2
    cl = plan.cleaning
    start = r.get("start_xy_m")
    lines = [
        f"scanbot plan ({plan.method}): {plan.map_source}",
        f"  region       {r['target_area_m2']:.1f} m2 of target cells"
        + (f"; left out {r['left_out_area_m2']:.1f} m2 in {r['n_drivable_regions'] - 1} other region(s)"
           if r["left_out_target_cells"] else ""),
        ("  cleaning     off" if cl is None else
         f"  cleaning     {cl.dropped.sum() * a:.1f} m2 of free space ignored ({cl.glimpsed.sum() * a:.1f} m2 "
         f"glimpsed through doors and glass, the rest slivers and gaps), {cl.made_free.sum() * a:.2f} m2 of "
         f"speckle made free ({cl.cleaned_cells} cells)"),
        ("" if start is None else f"  start        ({start[0]:.2f}, {start[1]:.2f}) m: "
         + {"given": "--start", "map origin": "the reachable cell nearest the map origin (0, 0)",
            "largest open area": "the most open spot of the largest region ((0, 0) is in no main drivable region)"}
         .get(r.get("start_source"), r.get("start_source", ""))),
        f"  viewpoints   {m['n_viewpoints']} ({m['n_steiner']} Steiner)"
        + (f"; lower bound {m['lower_bound']}, gap {100 * m['gap']:.0f} %" if m.get("lower_bound") else ""),
        f"  coverage     {100 * m['coverage']:.2f} % (target {100 * c.coverage:g} %)"
        + (f"; {100 * m['coverage_raw']:.2f} % of the map's targets before cleaning"
           if cl is not None and m.get("coverage_raw") is not None else ""),
        f"  hop rule     {m['hop_violations']} violations (max hop {c.max_hop_m:g} m)",
        f"  path         {m['path_length_m']:.1f} m",
        f"  scan time    {_minutes(m['est_scan_time_s'])} ({m['n_viewpoints']} x {c.capture_time_s:g} s"
        f" + {m['path_length_m']:.0f} m at {c.speed_mps:g} m/s)",
        f"  planning     {m['planning_time_s']:.2f} s"
        + (f" (thorough: {plan.stats['moves']} moves of the search)" if plan.stats.get("moves") else ""),
        "  wrote        " + ", ".join(str(p) for p in written),
    ]
    short = coverage_shortfall(plan)
    if short:
        lines.append(f"  MISSED       {short}")
    print("\n".join(line for line in lines if line))


def run_plan(map_path: Path, image: Path | None, out: Path, config, overwrite: bool, quiet: bool) -> int:
    from scanbot import formats
    from scanbot.gridmap import load_map
    from scanbot.plan.figure import save_plan_figure
    from scanbot.plan.planner import plan as make_plan

    names = [formats.PLAN_JSON, formats.PLAN_PNG, formats.WAYPOINTS_YAML, formats.PLAN_CONFIG]
    grid = load_map(map_path, image=image)
    _prepare_out(out, names, overwrite)
    bars = _Bars(enabled=not quiet and sys.stderr.isatty())
    try:
        result = make_plan(grid, config, progress=bars)
    finally:
        bars.close()
    written = [formats.write_plan(result, out), save_plan_figure(grid, result, out / formats.PLAN_PNG),
               formats.write_waypoints(result, out)]
    cfg_path = out / formats.PLAN_CONFIG
    cfg_path.write_text(json.dumps({"map": str(map_path), "image": str(image) if image else None,
                                    "plan": config.to_dict()}, indent=1))
    written.append(cfg_path)
    short = coverage_shortfall(result)
    if not quiet:
        _print_plan_summary(result, out, written)
    if short:
        print(f"scanbot plan: {short} (plan written; exit code {int(Exit.COVERAGE)})", file=sys.stderr)
        return int(Exit.COVERAGE)
    return int(Exit.OK)


def cmd_plan(args) -> int:
    return run_plan(Path(args.map), Path(args.image) if args.image else None, Path(args.output),
                    _plan_config(args), args.overwrite, args.quiet)


def cmd_bench(args) -> int:
    """Exit code: FAILED when a run made no plan (or no run folder), else the worst of scanbot's own runs
    (COVERAGE, REGISTRATION); the baselines are measured, not held to the targets."""
    from scanbot.bench import RESULTS_JSON, RESULTS_MD, default_maps, explore_bench, run_bench, run_e2e
    from scanbot.plan.config import METHOD_NAMES

    if args.close_loop:
        from scanbot.bench import run_close_loop
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        bars = _Bars(enabled=not args.quiet)
        try:
            with _executor(args) as ex:
                rows = run_close_loop(out, max_rounds=args.max_rounds, executor=ex,
                                      progress=lambda label, d, t: bars("close-loop", d, t))
        finally:
            bars.close()
        print((out / "closeloop.md").read_text())
        return int(worst(Exit.FAILED if r["status"] != "ok" else r["exit_code"] for r in rows))

    if args.e2e:
        worlds = [Path(w) for w in args.maps] or [explore_bench(args.explore_bench) / "worlds" / "loop.world"]
        for w in worlds:
            if w.suffix != ".world" or not w.is_file():
                raise ScanbotError(f"--e2e takes Explore-Bench .world files, got {w}")
        out = Path(args.output)
        out.mkdir(parents=True, exist_ok=True)
        methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
        bars = _Bars(enabled=not args.quiet)
        try:
            rows = run_e2e(worlds, out, methods or ("scanbot", "gkvm", "grid"),
                           progress=lambda label, d, t: bars("e2e", d, t), explore_bench_dir=args.explore_bench)
        finally:
            bars.close()
        print((out / "e2e.md").read_text())
        return int(worst(Exit.FAILED if r["status"] != "ok" else r["exit_code"] if r["method"] == "scanbot" else 0
                         for r in rows))

    maps = [Path(m) for m in args.maps] or default_maps(args.explore_bench)
    for m in maps:
        if not m.is_file():
            raise ScanbotError(f"map {m} does not exist")
    methods = [m.strip() for m in args.methods.split(",")] if args.methods else list(METHOD_NAMES)
    out = Path(args.output)
    _prepare_out(out, [RESULTS_JSON, RESULTS_MD, "plans"], args.overwrite)
    bars = _Bars(enabled=not args.quiet)
    progress = _labelled_bar(bars, "bench", args.quiet)
    config = _plan_config(args)
    try:
        runs = run_bench(maps, methods, out, config, args.time_limit, progress)
    finally:
        bars.close()
    failed = [r for r in runs if r.status != "ok"]
    missed = [r for r in runs if r.status == "ok" and r.method == "scanbot"
              and r.metrics["coverage"] < config.coverage - 1e-12]
    if not args.quiet:
        print((out / RESULTS_MD).read_text())
        print(f"wrote {out / RESULTS_JSON}, {out / RESULTS_MD} and {len(maps)} figure(s) fig_*.png"
              + (f"; {len(failed)} run(s) without a plan" if failed else ""))
    for r in missed:
        print(f"scanbot bench: {r.map}: scanbot's coverage {100 * r.metrics['coverage']:.2f} % is below the target "
              f"{100 * config.coverage:g} %", file=sys.stderr)
    return int(worst([Exit.FAILED] * bool(failed) + [Exit.COVERAGE] * bool(missed)))


# --------------------------------------------------------------------------- scene and capture

def _ceiling(text: str) -> float | str | None:
    if text == "auto":
        return "auto"
    if text == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ceiling takes auto, none or a height in metres, got {text!r}") from None


def cmd_scene(args) -> int:
    from scanbot.capture.meshes import scene_from_mesh
    from scanbot.capture.scene import save_scene, scene_from_map
    from scanbot.capture.sdf import scene_from_world
    from scanbot.gridmap import load_map

    src, out = Path(args.source), Path(args.output)
    if out.exists() and not args.overwrite:
        raise ScanbotError(f"{out} already exists; choose another -o or pass --overwrite")
    if out.suffix.lower() != ".ply":
        raise ScanbotError(f"the scene file must end in .ply, got {out.name}")
    if out.resolve() == src.resolve():
        raise ScanbotError(f"the scene file {out} is the source itself; choose another -o")
    suffix = src.suffix.lower()
    t0 = time.perf_counter()
    if suffix in (".yaml", ".yml"):
        scene = scene_from_map(load_map(src, image=args.image), args.wall_height, args.plain, args.seed)
    elif suffix in (".world", ".sdf"):
        scene = scene_from_world(src, args.plain, args.seed, model_path=tuple(args.model_path or ()),
                                 ceiling=args.ceiling)
    else:
        scene = scene_from_mesh(src, up=args.up, scale=args.scale)
    built_s = time.perf_counter() - t0
    save_scene(scene, out)
    lo, hi = scene.bounds()
    size = hi - lo
    print(f"scanbot scene: {len(scene.faces):,} triangles, {scene.surface_area_m2():.1f} m2, "
          f"extent {size[0]:.2f} x {size[1]:.2f} x {size[2]:.2f} m (x {lo[0]:.2f}..{hi[0]:.2f}, "
          f"y {lo[1]:.2f}..{hi[1]:.2f}, z {lo[2]:.2f}..{hi[2]:.2f}), built in {built_s:.1f} s -> {out}")
    st = scene.stats
    if "models" in st:
        print(f"  {st['models']} models, {st['mesh_visuals']} mesh visuals of {st['meshes']} mesh files, "
              f"{st['primitives']} primitives, {st['planes']} planes"
              + (f"; skipped {len(st['skipped'])}: " + "; ".join(st["skipped"]) if st["skipped"] else "")
              + (f"; geometry it cannot draw: {', '.join(st['skipped_kinds'])}" if st["skipped_kinds"] else ""))
    if max(size) > 500:
        print(f"  the scene is {max(size):.0f} m across: if that is not its real size, its unit is wrong "
              "(pass --scale METRES_PER_UNIT)")
    return 0


def cmd_map(args) -> int:
    from scanbot import formats
    from scanbot.capture.scene import load_scene
    from scanbot.capture.slicer import compare_maps, comparison_png, map_from_scene
    from scanbot.gridmap import load_map, save_map
    from scanbot.plan.config import SliceConfig

    out = Path(args.output)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise ScanbotError(f"the map file must end in .yaml, got {out.name}")
    extra = [out.with_suffix(".pgm")]
    if args.compare:
        extra += [out.with_name(out.stem + "_compare.json"), out.with_name(out.stem + "_compare.png")]
    for f in [out] + extra:
        if f.exists() and not args.overwrite:
            raise ScanbotError(f"{f} already exists; choose another -o or pass --overwrite")
    given = load_map(args.compare) if args.compare else None
    if given is not None and Path(args.compare).resolve() == out.resolve():
        raise ScanbotError("-o names the map given to --compare; choose another -o")
    config = SliceConfig(resolution_m=given.resolution_m if given is not None else args.resolution,
                         floor_z_m=args.floor_z, floor_clearance_m=args.floor_clearance,
                         robot_height_m=args.robot_height, robot_radius_m=args.robot_radius)
    t0 = time.perf_counter()
    scene = load_scene(args.scene, model_path=tuple(args.model_path or ()), textures=False)
    t1 = time.perf_counter()
    grid = map_from_scene(scene, config, like=given)
    t2 = time.perf_counter()
    save_map(grid, out)
    cell = grid.resolution_m ** 2
    h, w = grid.shape
    print(f"scanbot map: {w} x {h} cells at {grid.resolution_m:g} m ({w * grid.resolution_m:.1f} x "
          f"{h * grid.resolution_m:.1f} m), free {grid.free.sum() * cell:.1f} m2, occupied "
          f"{grid.occupied.sum() * cell:.1f} m2, unknown {grid.unknown.sum() * cell:.1f} m2; slice "
          f"{config.floor_z_m + config.floor_clearance_m:g}..{config.floor_z_m + config.robot_height_m:g} m; "
          f"scene read in {t1 - t0:.1f} s, sliced in {t2 - t1:.1f} s -> {out}")
    if given is None:
        return 0
    cmp = compare_maps(given, grid, tolerance_m=args.tolerance)
    formats.write_json(extra[1], cmp.to_json())
    comparison_png(given, cmp, extra[2])
    print(f"compared with {args.compare} (tolerance {args.tolerance:g} m):")
    for kind, meaning in cmp.to_json()["meaning"].items():
        print(f"  {cmp.areas_m2[kind]:8.2f} m2  {meaning}")
    for b in cmp.blobs[:10]:
        print(f"    {b.kind:18s} {b.area_m2:6.2f} m2 at ({b.centre_xy_m[0]:.2f}, {b.centre_xy_m[1]:.2f})")
    print(f"  -> {extra[1]}, {extra[2]}")
    return 0


def cmd_export(args) -> int:
    from scanbot.export import FILE_FORMATS, export

    out = Path(args.output)
    if out.exists() and not args.overwrite and (args.format in FILE_FORMATS or not out.is_dir() or any(out.iterdir())):
        raise ScanbotError(f"{out} already exists; choose another -o or pass --overwrite")
    bars = _Bars(enabled=True)
    try:
        path = export(args.format, Path(args.run), out, progress=lambda d, t: bars("export", d, t),
                      binary=args.binary)
    finally:
        bars.close()
    print(f"scanbot export {args.format}: {Path(args.run)} -> {path}")
    return 0


def _capture_config(args):
    """The preset's CaptureConfig with the options given on top."""
    from scanbot.capture.render import CAPTURE_PRESETS, CaptureConfig
    from scanbot.options import given, updated
    return updated(CAPTURE_PRESETS[args.preset], given(args, CaptureConfig))


def cmd_capture(args) -> int:
    from scanbot import formats
    from scanbot.capture.capture import capture
    from scanbot.capture.scene import load_scene

    cfg = _capture_config(args)
    out = Path(args.output)
    plan_doc = formats.read_plan(args.plan)
    load_scene(args.scene)  # fails early, with its own message, before any worker starts
    _prepare_out(out, [formats.CAPTURE_JSON, formats.RGB_DIR, formats.DEPTH_DIR], args.overwrite)
    bars = _Bars(enabled=not args.quiet)
    try:
        with _executor(args) as ex:
            path = capture(plan_doc, args.scene, cfg, out, {"plan": str(args.plan), "scene": str(args.scene)},
                           progress=lambda d, t: bars("render", d, t), executor=ex)
    finally:
        bars.close()
    if not args.quiet:
        print(f"scanbot capture: {len(plan_doc['viewpoints'])} panoramas {cfg.width}x{cfg.height} -> {path}")
    return 0


def cmd_capture_import(args) -> int:
    from scanbot import formats
    from scanbot.capture.importers import e57, generic, matterport, s2d3ds, structured3d, write_import

    out = Path(args.output)
    _prepare_out(out, [formats.CAPTURE_JSON, formats.RGB_DIR, formats.DEPTH_DIR], args.overwrite, make=False)
    src = Path(args.source)
    if args.layout == "e57":
        scans = e57.scan_file(src, args.width)
    elif not src.is_dir():
        raise ScanbotError(f"{src} is not a folder")
    elif args.layout == "2d3ds":
        scans = s2d3ds.scan_folder(src)
    elif args.layout == "matterport":
        scans = matterport.scan_folder(src, args.connectivity and Path(args.connectivity), args.width)
    elif args.layout == "structured3d":
        scans = structured3d.scan_folder(src, args.yaw_offset)
    else:
        plan_doc = formats.read_plan(args.plan) if args.plan else None
        scans = generic.scan_folder(src, args.depth_unit, args.depth_invalid, plan_doc, args.camera_height)
    out.mkdir(parents=True, exist_ok=True)  # once the source reads
    path, skipped = write_import(scans, out, {"kind": args.layout, "folder": str(src)},
                                 args.order and Path(args.order))
    print(f"scanbot capture import: {len(scans) - len(skipped)} of {len(scans)} scans -> {path}")
    for reason in skipped:
        print(f"  skipped: {reason}")
    return 0


def _recon_config(args):
    """The preset's ReconConfig with the options given on top."""
    from scanbot.options import given, updated
    from scanbot.recon.config import RECON_PRESETS, ReconConfig
    return updated(RECON_PRESETS[args.preset], given(args, ReconConfig))


def verdict_lines(v: dict) -> list[str]:
    """The verdict in a few lines: connected, registered within the tolerance, the hop rule; the scans
    that fail, each with why."""
    clean = v.get("clean", v.get("all_connected") and v.get("hop_rule_holds"))
    lines = [f"  verdict      {'clean' if clean else 'NOT clean'}: {v['n_connected']} of {v['n_scans']} scans connected, "
             f"{v.get('n_registered', '?')} registered within +-{100 * v.get('tolerance_m', 0):g} cm / "
             f"{v.get('tolerance_deg', 0):g} deg (95 %); hop rule {'holds' if v['hop_rule_holds'] else 'broken'} "
             f"({len(v['hop_pairs_rejected'])} pairs within {v['max_hop_m']:g} m rejected)"]
    for a in v.get("not_registered", [])[:10]:
        lines.append(f"  unregistered {a['scan']}: {a['why']}")
    for a in v.get("rejected_by_factor_graph", [])[:10]:
        lines.append(f"  outlier      {a['source']}-{a['target']}: {a['reason']}")
    return lines


def _print_recon_summary(rec) -> None:
    v = rec.verdict
    acc = sum(r.accepted and not r.pruned for r in rec.records)
    lines = [f"scanbot recon: {v['n_scans']} scans, {len(rec.records)} pairs tried, {acc} kept by the factor graph"]
    lines += verdict_lines(v)
    if v["not_connected"]:
        lines.append(f"  left out of the mesh: {', '.join(v['not_connected'][:20])}")
    lines.append("  timings      " + ", ".join(f"{k[:-2]} {t:.1f} s" for k, t in rec.timings.items()))
    lines.append(f"  wrote        {rec.out}/mesh.ply, poses.json, registration.json, config.json")
    print("\n".join(lines))


def cmd_recon(args) -> int:
    from scanbot import formats
    from scanbot.recon.reconstruct import reconstruct

    cfg = _recon_config(args)
    out = Path(args.output)
    formats.read_capture(args.captures)  # a bad capture is refused before the output folder is made
    plan_doc = formats.read_plan(args.plan) if args.plan else None
    _prepare_out(out, [formats.MESH_PLY, formats.POSES_JSON, formats.REGISTRATION_JSON], args.overwrite)
    bars = _Bars(enabled=not args.quiet)
    try:
        with _executor(args) as ex:
            rec = reconstruct(args.captures, cfg, out, plan_doc, progress=bars, executor=ex)
    finally:
        bars.close()
    if not args.quiet:
        _print_recon_summary(rec)
    from scanbot.errors import Exit
    return int(Exit.OK if rec.verdict.get("clean") else Exit.REGISTRATION)


def _print_run_summary(run: Path, rep: dict, command: str = "plan-and-scan") -> None:
    from scanbot import formats
    p, r, mq = rep.get("plan", {}), rep.get("registration", {}), rep.get("mesh_quality")
    whole = rep.get("mesh_quality_whole_truth")
    v = r.get("verdict", {})
    lines = [f"scanbot {command}: {run}"]
    for st in rep.get("stages", []):
        lines.append(f"  {st['stage']:<12} {st['status']}" + (f" in {st['seconds']:.1f} s" if st.get("seconds") else "")
                     + (f": {st['why']}" if st["status"] != "reused" else ""))
    lines += [f"  viewpoints   {p.get('n_viewpoints')} ({p.get('n_steiner')} Steiner), coverage "
              f"{100 * p.get('coverage', 0):.2f} % (target {100 * (p.get('coverage_target') or 0):g} %), "
              f"estimated scan time {p.get('est_scan_time_s', 0) / 60:.0f} min",
              f"  registration {v.get('n_connected')} of {v.get('n_scans')} scans connected, {v.get('n_registered')} "
              f"registered within +-{100 * v.get('tolerance_m', 0):g} cm / {v.get('tolerance_deg', 0):g} deg, hop rule "
              f"{'holds' if v.get('hop_rule_holds') else 'broken'} ({r.get('n_accepted')} of {r.get('n_pairs')} pairs kept"
              f"{'' if v.get('hop_rule_holds') else ', ' + str(len(v.get('hop_pairs_rejected', []))) + ' within the hop limit rejected'})"]
    for a in v.get("not_registered", [])[:5]:
        lines.append(f"  unregistered {a['scan']}: {a['why']}")
    lk = rep.get("links") or {}
    if lk.get("links") is not None:
        lines.append(f"  links        {lk['n_links_pass']} of {lk['n_links']} links within {100 * lk['limit_m']:.1f} cm "
                     f"(median cloud-to-cloud error) and {lk['n_scans_pass']} of {lk['n_scans']} scans pass (report)")
    if rep.get("poses"):
        lines.append(f"  poses        ATE RMSE {100 * rep['poses']['ate_rmse_m']:.2f} cm against the truth")
    if mq:
        lines.append(f"  mesh         F-score {mq['f_score']:.3f} at {100 * mq['tau_m']:g} cm on the surface the scans saw"
                     + (f"; {100 * whole['reconstructed_share_of_truth']:.0f} % of the whole true surface reconstructed"
                        if whole else "")
                     + f"; {rep['mesh_statistics']['triangles']:,} triangles")
    for r in rep.get("rounds", []):
        b, a = r["before"], r.get("after") or {}
        lines.append(f"  round {r['round']:<6} {b['connected']} of {b['scans']} connected, "
                     f"{100 * b['target_cells_reconstructed']:.1f} % of target cells reconstructed -> "
                     + (f"+{r['scans_added']} scans ({r['link_viewpoints']} link, {r['cover_viewpoints']} cover) -> "
                        f"{a.get('connected')} of {a.get('scans')} connected, "
                        f"{100 * (a.get('target_cells_reconstructed') or 0):.1f} %" if r.get("scans_added")
                        else r.get("stopped", "")))
    g = rep.get("gaps")
    if g is not None:
        lines.append(f"  gaps         {'none to fix' if g['clean'] else 'left'}: {len(g['unconnected'])} scan(s) not connected, "
                     f"{100 * g['target_cells_reconstructed']:.1f} % of target cells reconstructed, "
                     f"{g['unreconstructed_regions']} region(s) and {g['wall_holes']} wall hole(s) left")
    final = Path(rep.get("final", run))
    lines.append(f"  report       {final / formats.RUN_REPORT / formats.REPORT_HTML}")
    print("\n".join(lines))


def _run_pipeline(inputs, run: Path, cfg, preset: str | None, args, overwrite: bool) -> int:
    from scanbot.pipeline import plan_and_scan

    bars = _Bars(enabled=not args.quiet)
    progress = _labelled_bar(bars, "plan-and-scan", args.quiet)
    try:
        with _executor(args) as ex:
            rep = plan_and_scan(Path(inputs.map), run, cfg, scene=inputs.scene, world=inputs.world,
                                model_path=inputs.model_path, captures=inputs.captures, image=inputs.image,
                                overwrite=overwrite, progress=progress, executor=ex, preset=preset)
    finally:
        bars.close()
    if not args.quiet:
        _print_run_summary(run, rep)
    return _run_exit(run, rep)


def _run_exit(run: Path, rep: dict) -> int:
    """A run's exit code (pipeline.exit_code_of), said on stderr when it is not 0."""
    from scanbot.pipeline import exit_code_of
    code = exit_code_of(rep)
    if code != Exit.OK:
        what = ("the registration verdict is not clean" if code == Exit.REGISTRATION else
                "the plan's coverage is below its target")
        print(f"scanbot: {what} (run written to {run}; exit code {int(code)})", file=sys.stderr)
    return int(code)


def cmd_merge(args) -> int:
    """Merge the scans taken on site for the round replan planned."""
    from scanbot.pipeline import merge_round

    run = Path(args.run)
    if not run.is_dir():
        raise ScanbotError(f"run folder {run} does not exist")
    bars = _Bars(enabled=not args.quiet)
    progress = _labelled_bar(bars, "merge", args.quiet)
    try:
        with _executor(args) as ex:
            rep = merge_round(run, Path(args.captures), overwrite=args.overwrite, progress=progress, executor=ex)
    finally:
        bars.close()
    if not args.quiet:
        _print_run_summary(run, rep, "merge")
    return _run_exit(run, rep)


def _run_settings(args, preset_default: str = "default"):
    """(inputs, config, preset) of plan-and-scan and demo. ``--config FILE`` replays a run's config.json
    (its inputs and settings); otherwise a preset. Inputs and options given on the command line go on top."""
    from dataclasses import replace

    from scanbot.capture.render import CaptureConfig
    from scanbot.options import given
    from scanbot.pipeline import RUN_PRESETS, RunInputs, read_run_config
    from scanbot.plan.config import PlanConfig
    from scanbot.recon.config import ReconConfig

    if getattr(args, "config", None):
        if args.preset:
            raise ScanbotError("give --config or --preset, not both (--config replays the run's own settings)")
        base, cfg, preset = read_run_config(args.config)
    else:
        preset = args.preset or preset_default
        base, cfg = RunInputs(""), RUN_PRESETS[preset]
    sources = {k: getattr(args, k, None) for k in ("scene", "world", "captures")}
    if sum(bool(v) for v in sources.values()) > 1:
        raise ScanbotError("give at most one of --scene, --world and --captures")
    if not any(sources.values()):  # the replayed run's source, if any
        sources = {k: getattr(base, k) for k in sources}
    map_path = getattr(args, "map", None) or base.map
    if not map_path:
        raise ScanbotError("give the map (MAP.yaml), or --config RUN/config.json to replay a run")
    inputs = RunInputs(str(map_path), getattr(args, "image", None) or base.image,
                       **{k: v and str(v) for k, v in sources.items()},
                       model_path=tuple(getattr(args, "model_path", None) or base.model_path))
    cfg = cfg.updated(plan=given(args, PlanConfig, "plan."), capture=given(args, CaptureConfig, "capture."),
                      recon=given(args, ReconConfig, "recon."))
    if getattr(args, "wall_height", None) is not None:
        cfg = replace(cfg, wall_height_m=args.wall_height)
    if getattr(args, "close_loop", False):
        cfg = replace(cfg, close_loop=True)
    if getattr(args, "max_rounds", None) is not None:
        cfg = replace(cfg, max_rounds=args.max_rounds)
    return inputs, cfg, preset


def cmd_plan_and_scan(args) -> int:
    inputs, cfg, preset = _run_settings(args)
    return _run_pipeline(inputs, Path(args.output), cfg, preset, args, args.overwrite)


def cmd_replan(args) -> int:
    """The gaps of a run's last reconstruction and the round plan that fixes them."""
    import time as _time

    from scanbot import formats
    from scanbot.gaps import gaps_of_run
    from scanbot.pipeline import ROUNDS_DIR, capture_folder, latest_round
    from scanbot.plan.replan import replan, taken_xy, write_round

    run = Path(args.run)
    if not run.is_dir():
        raise ScanbotError(f"run folder {run} does not exist")
    cur, k = latest_round(run)
    t0 = _time.perf_counter()
    gaps = gaps_of_run(cur)
    g = gaps.to_json()
    area = sum(r["area_m2"] for r in g["coverage"]["regions"])
    print(f"scanbot replan: {cur}: {len(gaps.unconnected)} scan(s) not connected ({len(gaps.components) - 1} "
          f"component(s) apart), {len(gaps.failed_hop_pairs)} hop pair(s) failed, {area:.2f} m2 of target floor "
          f"unreconstructed in {len(gaps.regions)} region(s) worth a scan, {len(gaps.wall_holes)} wall hole(s)")
    if gaps.clean:
        print("  no gaps: nothing to add")
        return int(Exit.OK)
    plan_doc = formats.read_plan(cur / formats.RUN_PLAN)
    ids = [s["id"] for s in formats.read_capture(capture_folder(cur))["scans"]]
    rp = replan(plan_doc, gaps, ids)
    seconds = _time.perf_counter() - t0
    if not rp.link and not rp.cover:
        print("  no new viewpoint can fix them: " + "; ".join(rp.unfixable))
        return int(Exit.COVERAGE if gaps.regions else Exit.REGISTRATION)
    out = run / ROUNDS_DIR / str(k + 1) / formats.RUN_PLAN
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ScanbotError(f"{out} already exists; pass --overwrite to plan that round again")
    main = [ids.index(i) for i in gaps.components[0]] if gaps.components else []
    written = write_round(rp, gaps, taken_xy(plan_doc, gaps)[main], out)
    print(f"  proposes {len(rp.link) + len(rp.cover)} new viewpoint(s): {len(rp.link)} linking the components, "
          f"{len(rp.cover)} seeing the gaps; from the robot's last scan, hop rule kept with the registered scans "
          f"({rp.plan.stats['round']['hop_violations']} violations); in {seconds:.2f} s (gaps and plan)")
    for why in rp.unfixable:
        print(f"  left: {why}")
    print("  wrote        " + ", ".join(str(p) for p in written))
    return int(Exit.OK)


def cmd_batch(args) -> int:
    from scanbot import formats
    from scanbot.batch import read_sites, run_batch

    sites = read_sites(args.sites)
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise ScanbotError(f"output {out} exists and is not a folder")
    bars = _Bars(enabled=not args.quiet)
    try:
        with _executor(args) as ex:
            doc = run_batch(sites, out, ex, progress=lambda d, t: bars("sites", d, t))
    finally:
        bars.close()
    print(f"scanbot batch: {doc['n_ok']} of {doc['n_sites']} sites done, {doc['n_failed']} failed "
          f"({doc['wall_s']:.0f} s, backend {doc['backend']}) -> {out / formats.INDEX_HTML}")
    for r in doc["sites"]:
        if r["status"] == "failed":
            print(f"  failed  {r['name']}: {r['error']}")
        elif r.get("exit_code"):
            print(f"  {r['name']}: {r['outcome']}")
    code = worst([Exit.FAILED if r["status"] == "failed" else r.get("exit_code", 0) for r in doc["sites"]])
    if code != Exit.OK:
        print(f"scanbot batch: exit code {int(code)} ({code.name.lower()}; docs/formats.md, 'Exit codes')", file=sys.stderr)
    return int(code)


def cmd_report(args) -> int:
    from scanbot import formats
    from scanbot.errors import Exit
    from scanbot.report.report import headline, make_report

    recon = None
    if args.max_link_error is not None and not args.max_link_error > 0:
        raise ScanbotError(f"--max-link-error must be a positive number of metres, got {args.max_link_error:g}")
    if args.mesh:
        if not args.output:
            raise ScanbotError("--mesh needs -o OUT for the report")
        mesh, run, out = Path(args.mesh), None, Path(args.output)
        if not mesh.is_file():
            raise ScanbotError(f"mesh {mesh} does not exist")
    else:
        if not args.run:
            raise ScanbotError("give a run folder or a recon folder, or --mesh M.ply --truth S.ply -o OUT")
        run = Path(args.run)
        if not run.is_dir():
            raise ScanbotError(f"folder {run} does not exist")
        if (run / formats.REGISTRATION_JSON).is_file():  # a bare recon folder (scanbot recon CAP -o REC)
            recon, run = run, None
            mesh = recon / formats.MESH_PLY
            out = Path(args.output) if args.output else recon / formats.RUN_REPORT
        elif (run / formats.RUN_RECON).is_dir() or (run / formats.RUN_PLAN).is_dir():
            mesh = run / formats.RUN_RECON / formats.MESH_PLY
            out = Path(args.output) if args.output else run / formats.RUN_REPORT
        else:
            raise ScanbotError(f"{run} is neither a run folder (plan/, recon/) nor a recon folder "
                               f"({formats.REGISTRATION_JSON})")
    truth = Path(args.truth) if args.truth else (run / formats.RUN_SCENE / formats.SCENE_PLY if run else None)
    if args.truth and not truth.is_file():
        raise ScanbotError(f"true surface {truth} does not exist")
    doc = make_report(out, mesh, truth, run, args.tau, recon=recon, max_link_error_m=args.max_link_error)
    mq = doc.get("mesh_quality")
    print(f"scanbot report: {out / formats.REPORT_HTML}" + (f" (F-score {mq['f_score']:.3f} at {args.tau:g} m)" if mq else ""))
    links = doc.get("links") or {}
    if links.get("links") is None:
        if links.get("not_measured"):
            print(f"  links not measured: {links['not_measured']}")
        return Exit.OK
    print("  " + headline(links))
    failing = links["n_links_pass"] < links["n_links"] or links["n_scans_pass"] < links["n_scans"]
    return Exit.REGISTRATION if failing else Exit.OK


def cmd_view(args) -> int:
    from scanbot.view import run_viewer
    if not 0 < args.port < 65536:
        raise ScanbotError(f"--port must be between 1 and 65535, got {args.port}")
    run_viewer(args.run, args.port, args.host, args.round)
    return 0


def cmd_demo(args) -> int:
    from scanbot.pipeline import default_map
    out = Path(args.output)
    print(f"scanbot demo: plan, render, reconstruct and report the bundled office map into {out}/", file=sys.stderr)
    args.map = str(default_map())
    inputs, cfg, preset = _run_settings(args, preset_default="demo")
    # the demo folder is the demo's own: re-running it reuses the stages made before with these settings
    return _run_pipeline(inputs, out, cfg, preset, args, overwrite=False)


# --------------------------------------------------------------------------- main

def _add_model_path(p) -> None:
    p.add_argument("--model-path", action="append", metavar="DIR",
                   help="a folder of Gazebo models for model:// URIs (repeatable; searched before "
                        "GAZEBO_MODEL_PATH, GZ_SIM_RESOURCE_PATH, ~/.gazebo/models and the world's folder)")


def _add_capture_options(p, taken: set | None = None, prefix: str = "") -> None:
    """Every CaptureConfig field as an option (scanbot/options.py); the defaults are the preset's."""
    from scanbot.capture.render import CaptureConfig
    from scanbot.options import add_options
    add_options(p, CaptureConfig, "capture: the simulated camera and odometry (docs/formats.md, 'Sensor model')",
                prefix=prefix, taken=taken, defaults_from=" in the default preset")


def _add_recon_options(p, taken: set | None = None, prefix: str = "") -> None:
    """Every ReconConfig field as an option (scanbot/options.py); the defaults are the preset's."""
    from scanbot.options import add_options
    from scanbot.recon.config import ReconConfig
    add_options(p, ReconConfig, "recon: registration, verdict and fusion (docs/formats.md, 'Recon folder')",
                prefix=prefix, taken=taken, defaults_from=" in the default preset")


RUN_PRESET_NAMES = ("default", "demo", "tiny", "perfect", "real-like")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="scanbot", description="From a robot's 2D occupancy map to a finished 3D model: plan panoramic "
                                    "RGB-D scans, capture (render or import) them, reconstruct, report.")
    parser.add_argument("--version", action="version", version=f"scanbot {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("plan", help="choose scan positions and a visiting order for a ROS map",
                       description="Choose as few scan positions as see the whole floor of a ROS map_server map, "
                                   "in a collision-free order where every scan has an earlier one within the hop "
                                   "limit and in sight (Scanning Bot, IROS 2025, Sec. IV). Writes plan.json, "
                                   "plan.png, waypoints.yaml and config.json into OUT.")
    p.add_argument("map", metavar="MAP.yaml", help="ROS map_server YAML (image path relative to it)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    p.add_argument("--image", metavar="IMG", help="map image to use instead of the YAML's image:")
    p.add_argument("--overwrite", action="store_true", help="replace plan files already in OUT")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    _add_plan_options(p)
    p.set_defaults(func=cmd_plan)

    b = sub.add_parser("bench", help="run every method on every map, side by side with the paper's tables",
                       description="Plan every map with every method (each in its own process, with a time "
                                   "limit) and write results.json, results.md (Tables I-II, path, scan time, "
                                   "hop violations) and one figure per map with a panel per method.")
    b.add_argument("maps", nargs="*", metavar="MAP.yaml",
                   help="maps (default: the paper's six in the Explore-Bench folder's maps/paper/)")
    b.add_argument("--explore-bench", metavar="DIR",
                   help="the Explore-Bench folder (maps/paper/, worlds/) for the default maps and worlds "
                        "(default: $SCANBOT_EXPLORE_BENCH)")
    b.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    b.add_argument("--methods", metavar="LIST", help="comma-separated methods (default: all)")
    b.add_argument("--time-limit", type=float, default=120.0, metavar="S",
                   help="seconds per method and map before it counts as failed (default 120)")
    b.add_argument("--overwrite", action="store_true", help="replace results already in OUT")
    b.add_argument("--e2e", action="store_true",
                   help="plan-and-scan scanbot, gkvm and a 3 m grid on Explore-Bench worlds (default: loop) and "
                        "compare registration verdicts and mesh quality")
    b.add_argument("--close-loop", action="store_true",
                   help="plan-and-scan --close-loop (demo preset) on scenes where the first plan must fail (blank "
                        "walls, furniture the map does not show, a scanner that reaches less far than planned) "
                        "and compare round 0 with the final round")
    b.add_argument("--max-rounds", type=int, default=3, metavar="N", help="--close-loop: most rounds (default 3)")
    _add_backend(b, "--e2e, --close-loop: processes for rendering, clouds, pairs and fusion tiles (default 1)")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no tables")
    _add_plan_options(b, method=False)
    b.set_defaults(func=cmd_bench)

    sc = sub.add_parser("scene", help="build a textured scene mesh from a map, a Gazebo world or a mesh",
                        description="Build the 3D scene that capture renders and report compares with: from a ROS "
                                    "map (walls extruded from occupied cells, floor and ceiling), a Gazebo / "
                                    "Ignition SDF world (its models and includes, every visual: meshes, boxes, "
                                    "cylinders, spheres, planes, where Gazebo puts them), or a mesh file "
                                    "(DAE with its units and up axis, OBJ, GLB, PLY, STL; textures or colours "
                                    "kept). Prints the extent, so a wrong unit shows.")
    sc.add_argument("source", metavar="MAP.yaml|W.world|MESH", help="what to build the scene from")
    sc.add_argument("-o", "--output", required=True, metavar="SCENE.ply", help="scene file to write")
    sc.add_argument("--wall-height", type=float, default=2.6, metavar="M", help="map walls' height (default 2.6)")
    sc.add_argument("--plain", action="store_true", help="flat colours: blank walls, as registration hates them")
    sc.add_argument("--seed", type=int, default=0, help="seed of the procedural textures")
    sc.add_argument("--image", metavar="IMG", help="map image to use instead of the YAML's image:")
    sc.add_argument("--up", choices=("x", "y", "z"), default=None,
                    help="a mesh file's up axis (default: the file's <up_axis> for DAE, y for GLB/GLTF, else z)")
    sc.add_argument("--scale", type=float, default=None, metavar="M",
                    help="metres per unit of a mesh file (default: the DAE's <unit meter>, else 1)")
    _add_model_path(sc)
    sc.add_argument("--ceiling", type=_ceiling, default="auto", metavar="auto|none|M",
                    help="a world's ceiling: at the top of its geometry (auto, default), none, or at M metres")
    sc.add_argument("--overwrite", action="store_true", help="replace the scene file")
    sc.set_defaults(func=cmd_scene)

    ex = sub.add_parser("export", help="write a run's result for other tools (mesh, E57, COLMAP, nerfstudio)",
                        description="Write a run's result in the formats other tools open: the fused mesh as PLY "
                                    "or OBJ (metres, z up) or GLB (metres, y up as glTF requires), the registered "
                                    "scans as structured, posed E57 scans (CloudCompare and scanner software), a "
                                    "COLMAP model of their cube faces as a rig (text, or binary with --binary), or a nerfstudio "
                                    "dataset (transforms.json with equirectangular cameras, the registered "
                                    "panoramas, a starting point cloud) to train a NeRF or Gaussian splats. "
                                    "docs/formats.md, 'Exports', has the conventions.")
    ex.add_argument("format", choices=("ply", "glb", "obj", "e57", "colmap", "nerfstudio"), help="what to write")
    ex.add_argument("run", metavar="RUN", help="a run folder (plan-and-scan's; recon/ and captures/ inside)")
    ex.add_argument("-o", "--output", required=True, metavar="OUT",
                    help="the file (ply, glb, obj, e57) or the folder (colmap, nerfstudio)")
    ex.add_argument("--binary", action="store_true",
                    help="colmap: COLMAP's binary model (*.bin) instead of its text one (*.txt)")
    ex.add_argument("--overwrite", action="store_true", help="replace OUT")
    ex.set_defaults(func=cmd_export)

    mp = sub.add_parser("map", help="slice a scene into a ROS map (and compare a robot's map with it)",
                        description="Slice a scene (scene PLY, mesh file or Gazebo world) between the floor "
                                    "clearance and the robot's height into a ROS map_server map: occupied where "
                                    "surface lies in that band, free over floor, unknown elsewhere. With --compare "
                                    "MAP.yaml the scene is sliced on that map's grid and the places where they "
                                    "disagree are reported (furniture the map does not show, doors it closed).")
    mp.add_argument("scene", metavar="SCENE", help="scene PLY, mesh file or Gazebo .world/.sdf")
    mp.add_argument("-o", "--output", required=True, metavar="MAP.yaml",
                    help="map to write (YAML + PGM beside it; with --compare also MAP_compare.json and .png)")
    from scanbot.plan.config import SliceConfig
    sl = SliceConfig()
    mp.add_argument("--resolution", type=float, default=sl.resolution_m, metavar="M",
                    help=f"cell size (default {sl.resolution_m:g} m)")
    mp.add_argument("--floor-z", type=float, default=sl.floor_z_m, metavar="M",
                    help=f"height of the floor (default {sl.floor_z_m:g})")
    mp.add_argument("--floor-clearance", type=float, default=sl.floor_clearance_m, metavar="M",
                    help=f"surfaces lower than this above the floor are driven over (default {sl.floor_clearance_m:g} m)")
    mp.add_argument("--robot-height", type=float, default=sl.robot_height_m, metavar="M",
                    help=f"surfaces higher than this above the floor pass over the robot (default {sl.robot_height_m:g} m)")
    mp.add_argument("--robot-radius", type=float, default=sl.robot_radius_m, metavar="M",
                    help="free pockets no cell of which is this far from an obstacle are filled (default: the "
                         f"planner's robot radius, {sl.robot_radius_m:g} m)")
    mp.add_argument("--compare", metavar="MAP.yaml", help="a robot's map to compare with the scene")
    mp.add_argument("--tolerance", type=float, default=0.1, metavar="M",
                    help="disagreements within this distance of agreement are ignored (default 0.1 m)")
    _add_model_path(mp)
    mp.add_argument("--overwrite", action="store_true", help="replace the map files")
    mp.set_defaults(func=cmd_map)

    ca = sub.add_parser("capture", help="render RGB-D panoramas at every planned scan (or: capture import)",
                        description="Render an equirectangular RGB and depth panorama at every viewpoint of a "
                                    "plan, in tour order, with a seeded sensor model and drifting pose priors. "
                                    "To convert real panoramas instead: scanbot capture import --help.")
    ca.add_argument("plan", metavar="PLAN.json", help="plan.json (or its folder)")
    ca.add_argument("--scene", required=True, metavar="SCENE", help="scene .ply from scanbot scene, a mesh or a .world")
    ca.add_argument("-o", "--output", required=True, metavar="OUT", help="capture folder")
    ca.add_argument("--preset", choices=("default", "tiny", "perfect", "real-like"), default="default",
                    help="default: 2048x1024 with noise, exposure changes and drift; tiny: 256x128; perfect: no "
                         "noise, no drift; real-like: like a Matterport Pro capture (range in 6.4 cm steps, "
                         "hole-filled patches, depth within 45 deg of the horizon, tripods at 0.7 and 1.55 m)")
    _add_capture_options(ca)
    ca.add_argument("--overwrite", action="store_true", help="replace capture files already in OUT")
    _add_backend(ca, "processes that render (default 1)")
    ca.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    ca.set_defaults(func=cmd_capture)

    ci = sub.add_parser("capture-import",
                        description="Convert a folder of real panoramas into a scanbot capture folder.")
    ci.prog = "scanbot capture import"
    ci.add_argument("layout", choices=("matterport", "e57", "2d3ds", "structured3d", "generic"),
                    help="matterport: a Matterport3D scan's skyboxes; e57: an E57 file's scans; "
                         "2d3ds: Stanford 2D-3D-S pano/; "
                         "structured3d: Structured3D scenes; generic: rgb/ + depth/")
    ci.add_argument("source", metavar="SOURCE", help="the folder (or, for e57, the file) to import")
    ci.add_argument("-o", "--output", required=True, metavar="OUT", help="capture folder to write")
    ci.add_argument("--depth-unit", type=float, metavar="M", help="generic: metres per depth value (e.g. 0.001)")
    ci.add_argument("--depth-invalid", type=int, default=0, metavar="V", help="generic: value of no return (0)")
    ci.add_argument("--plan", metavar="PLAN.json", help="generic: place the scans at the plan's viewpoints")
    ci.add_argument("--camera-height", type=float, default=1.5, metavar="M", help="generic with --plan (1.5)")
    ci.add_argument("--connectivity", metavar="FILE",
                    help="matterport: the scan's connectivity JSON (default: connectivity/<scan>_connectivity.json "
                         "beside the scan folder or above it)")
    ci.add_argument("--width", type=int, default=2048, metavar="PX",
                    help="matterport, e57: width of the equirectangular panoramas made (default 2048)")
    ci.add_argument("--yaw-offset", type=float, default=0.0, metavar="DEG",
                    help="structured3d: turn every panorama by this (default 0)")
    ci.add_argument("--order", metavar="FILE",
                    help="scan ids in tour order, one per line (default: natural order of the ids, scan_2 before "
                         "scan_10); recon registers along this order")
    ci.add_argument("--overwrite", action="store_true", help="replace capture files already in OUT")
    ci.set_defaults(func=cmd_capture_import)
    # "scanbot capture import" is listed under capture; argparse has no public way to hide a subcommand
    sub._choices_actions = [a for a in sub._choices_actions if a.dest != "capture-import"]

    rc = sub.add_parser("recon", help="register the scans, check that they overlap, fuse a TSDF mesh",
                        description="Register the scans incrementally (the tour's chain from the priors, then loop "
                                    "closures from the composed poses; ICP with colour, gates from the depth noise "
                                    "and the priors' drift, a free-space test, verified SIFT features as a second "
                                    "opinion and a global start, a cycle check), give the verdict of the final pose "
                                    "graph (every pair within the hop limit must hold) and fuse the connected scans "
                                    "into a coloured TSDF mesh. docs/formats.md, 'Recon folder', has every rule.")
    rc.add_argument("captures", metavar="CAPTURES", help="capture folder (capture.json)")
    rc.add_argument("-o", "--output", required=True, metavar="OUT", help="recon folder")
    rc.add_argument("--plan", metavar="PLAN.json", help="the plan (adds line of sight between scans)")
    rc.add_argument("--preset", choices=("default", "tiny"), default="default",
                    help="default: for 1024-2048 px panoramas; tiny: for 256 px ones (no visual check, coarse TSDF)")
    _add_recon_options(rc)
    _add_backend(rc, "processes for clouds, pairs and fusion tiles (default 1)")
    rc.add_argument("--overwrite", action="store_true", help="replace recon files already in OUT")
    rc.add_argument("-q", "--quiet", action="store_true", help="no progress bars and no summary")
    rc.set_defaults(func=cmd_recon)

    ps = sub.add_parser("plan-and-scan", help="plan, render (or read real scans), reconstruct and report",
                        description="Run plan -> scene -> capture -> recon -> report into one run folder. "
                                    "Without --scene/--world the map is extruded into a scene; with --captures "
                                    "real scans are reconstructed instead of rendered. Every option of plan, "
                                    "capture and recon is an option here (an option both plan and recon have is "
                                    "--recon-... for recon). A re-run reuses each stage whose manifest matches "
                                    "its inputs and settings and makes the others again (and says why); "
                                    "--config RUN/config.json replays a run. Exit codes: docs/formats.md.")
    ps.add_argument("map", nargs="?", metavar="MAP.yaml", help="ROS map_server YAML (optional with --config)")
    ps.add_argument("-o", "--output", required=True, metavar="RUN", help="run folder")
    ps.add_argument("--config", metavar="CONFIG.json",
                    help="replay a run: its config.json (inputs and every setting); options given as well override it")
    ps.add_argument("--image", metavar="IMG", help="map image to use instead of the YAML's image:")
    ps.add_argument("--scene", metavar="SCENE", help="scene mesh to render (PLY/OBJ/GLB/DAE)")
    ps.add_argument("--world", metavar="W.world", help="Gazebo world to render")
    _add_model_path(ps)
    ps.add_argument("--captures", metavar="DIR", help="a capture folder of real scans (no rendering)")
    ps.add_argument("--preset", choices=RUN_PRESET_NAMES, default=None,
                    help="default: 2048x1024 panoramas; demo: 1024x512; tiny: 256x128; perfect: no noise or drift; "
                         "real-like: 2048x1024 like a Matterport Pro capture (scanbot capture --help)")
    ps.add_argument("--wall-height", type=float, metavar="M", help="walls extruded from the map (default 2.6)")
    _add_backend(ps, "processes for rendering, clouds, pairs and fusion tiles (default 1)")
    ps.add_argument("--overwrite", action="store_true", help="make every stage again")
    ps.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    ps.add_argument("--close-loop", action="store_true",
                    help="after the report, find the gaps (scans not connected, floor and walls the mesh does not "
                         "reach), plan the scans that fix them, take them and reconstruct again, round by round "
                         "(RUN/rounds/<k>/; docs/formats.md, 'Rounds')")
    ps.add_argument("--max-rounds", type=int, default=None, metavar="N", help="most close-loop rounds (default 2)")
    taken = {"output", "config", "image", "scene", "world", "model-path", "captures", "preset", "wall-height",
             "workers", "scheduler", "overwrite", "quiet", "verbose", "help", "version", "close-loop", "max-rounds"}
    _add_plan_options(ps, taken=taken, prefix="plan.")
    _add_capture_options(ps, taken=taken, prefix="capture.")
    _add_recon_options(ps, taken=taken, prefix="recon.")
    ps.set_defaults(func=cmd_plan_and_scan)

    rpl = sub.add_parser("replan", help="find a run's gaps and plan the scans that fix them",
                         description="Find the gaps of a run's last reconstruction (scans not connected to scan 0, "
                                     "hop pairs that failed, target floor the mesh does not reach, holes in walls) "
                                     "and propose the fewest extra viewpoints that link the components and see the "
                                     "gaps, in a tour from the robot's last scan that keeps the hop rule with the "
                                     "registered scans: RUN/rounds/<k>/plan/ (plan.json of every viewpoint, "
                                     "waypoints.yaml of the new ones, plan.png). plan-and-scan --close-loop also "
                                     "takes and merges them in its scene; scanbot merge takes in the scans a robot "
                                     "took of them on site.")
    rpl.add_argument("run", metavar="RUN", help="a run folder of plan-and-scan")
    rpl.add_argument("--overwrite", action="store_true", help="plan the next round again if it exists")
    rpl.set_defaults(func=cmd_replan)

    mg = sub.add_parser("merge", help="merge the scans taken on site for the round replan planned",
                        description="After scanbot replan RUN/ and a robot that took the round's waypoints.yaml "
                                    "on site: merge its scans (CAPTURES, a capture folder of the new scans only, "
                                    "one per waypoint, in that order; docs/formats.md, 'Capture folder' and "
                                    "'Rounds') into RUN/rounds/<k>/, reconstruct again reusing every registered "
                                    "scan's cloud and pairs (only pairs with a new scan are registered), and "
                                    "report. Then replan RUN/ again, until nothing is left to fix. Exit code 3 or "
                                    "4 as plan-and-scan.")
    mg.add_argument("run", metavar="RUN", help="a run folder of plan-and-scan with a round plan from replan")
    mg.add_argument("captures", metavar="CAPTURES", help="capture folder of the round's new scans")
    mg.add_argument("--overwrite", action="store_true", help="merge and reconstruct the round again")
    mg.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    _add_backend(mg, "processes for clouds, pairs and fusion tiles (default 1)")
    mg.set_defaults(func=cmd_merge)

    bt = sub.add_parser("batch", help="plan-and-scan many sites from a SITES.yaml, with an index page",
                        description="Run plan-and-scan for every site of SITES.yaml (docs/formats.md, 'Sites file') into "
                                    "OUT/<name>/ and write OUT/index.html and OUT/batch.json. Sites run in "
                                    "parallel on --workers local processes or a Dask cluster (--scheduler). A "
                                    "failing site is reported and the rest go on; a re-run resumes. Exit code 1 "
                                    "when a site failed.")
    bt.add_argument("sites", metavar="SITES.yaml", help="the sites: name, map and optionally scene/world/captures, preset")
    bt.add_argument("-o", "--output", required=True, metavar="OUT", help="batch folder (one run folder per site)")
    _add_backend(bt, "sites at once, each in its own process (default 1)")
    bt.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    bt.set_defaults(func=cmd_batch)

    rp = sub.add_parser("report", help="write report.html and report.json for a run, a recon folder or a mesh",
                        description="Report on a recon folder (scanbot recon CAP -o REC: links, scans, the model, "
                                    "no truth needed) or a run folder (plan, registration, poses and mesh quality "
                                    "against the true surface when it has one, gaps, timings), or on a mesh made "
                                    "elsewhere. Exit code 4 when a link or a scan fails the link limit.")
    rp.add_argument("run", nargs="?", metavar="FOLDER", help="run folder of plan-and-scan, or a recon folder")
    rp.add_argument("--truth", metavar="SCENE", help="true surface (default: RUN/scene/scene.ply)")
    rp.add_argument("--mesh", metavar="M.ply", help="a mesh made elsewhere (with --truth and -o)")
    rp.add_argument("-o", "--output", metavar="OUT", help="report folder (default RUN/report)")
    rp.add_argument("--tau", type=float, default=0.05, metavar="M", help="precision/recall distance (0.05)")
    rp.add_argument("--max-link-error", type=float, default=None, metavar="M",
                    help="a link fails when the median of its cloud-to-cloud error is above this "
                         "(default: from the capture's depth noise, docs/formats.md 'Link limit'); exit code 4 when "
                         "a link or a scan fails")
    rp.set_defaults(func=cmd_report)

    vw = sub.add_parser("view", help="look at a run in a browser: the mesh, the scans, the pairs, the tour, the gaps",
                        description="Serve a local 3D view of a run folder (or a recon folder) and print its "
                                    "address: the fused mesh (decimated for the browser; the full mesh a click "
                                    "away), every scan coloured by its registration status with its 95 % bound, "
                                    "the kept and rejected pairs, the plan's tour, the report's gaps; a click on "
                                    "a scan shows its panorama. Ctrl-C stops it.")
    vw.add_argument("run", metavar="RUN", help="run folder of plan-and-scan, or a recon folder")
    vw.add_argument("--port", type=int, default=8080, help="port to serve on (8080)")
    vw.add_argument("--host", default="127.0.0.1", help="address to serve on (127.0.0.1: this machine only; "
                                                       "0.0.0.0 for others on the network)")
    vw.add_argument("--round", type=int, default=None, metavar="K", help="also show close-loop round K's new viewpoints")
    vw.set_defaults(func=cmd_view)

    d = sub.add_parser("demo", help="plan, render, reconstruct and report the bundled office map",
                       description="Run plan-and-scan (preset demo: 1024x512 panoramas) on the map bundled with "
                                   "scanbot (a 16 m x 10 m office floor); a few minutes on two cores.")
    d.add_argument("-o", "--output", default="scanbot-demo", metavar="OUT",
                   help="run folder (default scanbot-demo; a re-run reuses what is done)")
    d.add_argument("--preset", choices=RUN_PRESET_NAMES, default=None,
                   help="demo (default): 1024x512 panoramas; tiny: 256x128, under a minute")
    _add_backend(d, "processes for rendering, clouds, pairs and fusion tiles (default 2)")
    d.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    d.set_defaults(func=cmd_demo, workers=2)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["capture", "import"]:  # "scanbot capture import" is its own command
        argv = ["capture-import"] + argv[2:]
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    _setup_logging(args.verbose)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"scanbot: error: invalid parameter: {exc}", file=sys.stderr)
        return int(Exit.ERROR)
    except ScanbotError as exc:
        print(f"scanbot: error: {exc}", file=sys.stderr)
        return int(Exit.ERROR)
    except OSError as exc:  # a full disk, a folder without write permission
        from scanbot.pipeline import os_error_text
        print(f"scanbot: error: {os_error_text(exc)}", file=sys.stderr)
        return int(Exit.ERROR)
    except KeyboardInterrupt:
        print("scanbot: interrupted", file=sys.stderr)
        return int(Exit.INTERRUPTED)


if __name__ == "__main__":
    sys.exit(main())
