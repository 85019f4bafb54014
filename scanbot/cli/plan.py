"""``scanbot plan`` and ``scanbot bench``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from scanbot.cli.common import (
    _Bars, _labelled_bar, _executor, _add_backend, _prepare_out, _minutes, _add_plan_options, _plan_config)
from scanbot.errors import Exit, ScanbotError, worst


LARGE_CLEANING_SHARE = 0.10
"""The summary says so when cleaning takes more than this share of a map's free floor for glimpses. On the
nine real maps of ../shared/data/real_maps it takes 1.6-8.5 %, and 13 % on jsk_eng2_1f (a hall's fan)."""


def _print_plan_summary(plan, out: Path, written: list[Path]) -> None:
    from scanbot.plan.metrics import coverage_shortfall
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
         f"  cleaning     {cl.dropped.sum() * a:.1f} m2 of free space ignored ({100 * cl.dropped_share:.1f} % of the "
         f"map's free floor: {cl.glimpsed.sum() * a:.1f} m2 glimpsed through doors and glass, of them "
         f"{cl.fans.sum() * a:.1f} m2 fans peeled back to their mouths, the rest slivers and gaps), "
         f"{cl.made_free.sum() * a:.2f} m2 of speckle made free"),
        ("" if cl is None or cl.glimpsed_share <= LARGE_CLEANING_SHARE else
         f"  NOTE         cleaning took {100 * cl.glimpsed_share:.0f} % of the map's free floor for glimpses through "
         "doors and glass (orange in plan.png): check that they are not floor (--clean-glimpse 1 keeps them)"),
        ("" if start is None else f"  start        ({start[0]:.2f}, {start[1]:.2f}) m: "
         + {"given": "--start", "map origin": "the reachable cell nearest the map origin (0, 0)",
            "largest open area": "the most open spot of the largest region ((0, 0) is in no main drivable region)"}
         .get(r.get("start_source"), r.get("start_source", ""))),
        f"  viewpoints   {m['n_viewpoints']} ({m['n_steiner']} Steiner)"
        + (f"; lower bound {m['lower_bound']} ({m.get('lower_bound_how') or 'proven'}), gap {100 * m['gap']:.0f} %"
           if m.get("lower_bound") else ""),
        f"  coverage     {100 * m['coverage']:.2f} % (target {100 * c.coverage:g} %)"
        + (f"; {100 * m['coverage_raw']:.2f} % of the map's targets before cleaning"
           if cl is not None and m.get("coverage_raw") is not None else ""),
        f"  hop rule     {m['hop_violations']} violations (max hop {c.max_hop_m:g} m)",
        ("" if cl is None or not cl.made_free.any() else
         f"  obstacles    {m.get('viewpoints_near_obstacles', 0)} viewpoints within {c.robot_radius_m:g} m of an "
         f"obstacle of the map as given; {len(m.get('legs_past_obstacles', []))} legs pass one where no path "
         "keeps clear (speckle that cleaning freed for sight, magenta in plan.png)"),
        f"  path         {m['path_length_m']:.1f} m",
        f"  scan time    {_minutes(m['est_scan_time_s'])} ({m['n_viewpoints']} x {c.capture_time_s:g} s"
        f" + {m['path_length_m']:.0f} m at {c.speed_mps:g} m/s)",
        f"  planning     {m['planning_time_s']:.2f} s"
        + (f" ({c.effort}: {plan.stats['moves']} moves of the search)" if plan.stats.get("moves") else ""),
        "  wrote        " + ", ".join(str(p) for p in written),
    ]
    short = coverage_shortfall(plan)
    if short:
        lines.append(f"  MISSED       {short}")
    print("\n".join(line for line in lines if line))


def run_plan(map_path: Path, image: Path | None, out: Path, config, overwrite: bool, quiet: bool) -> int:
    from scanbot.plan.metrics import coverage_shortfall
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


def _bench_close_loop(args) -> int:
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


def _bench_e2e(args) -> int:
    from scanbot.bench import explore_bench, run_e2e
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


def cmd_bench(args) -> int:
    """Exit code: FAILED when a run made no plan (or no run folder), else the worst of scanbot's own runs
    (COVERAGE, REGISTRATION); the baselines are measured, not held to the targets."""
    from scanbot.bench import RESULTS_JSON, RESULTS_MD, default_maps, run_bench
    from scanbot.plan.config import METHOD_NAMES

    if args.close_loop:
        return _bench_close_loop(args)
    if args.e2e:
        return _bench_e2e(args)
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


def _parser_plan(sub) -> None:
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


def _parser_bench(sub) -> None:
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
    from scanbot.runconfig import RunConfig
    b.add_argument("--max-rounds", type=int, default=None, metavar="N",
                   help=f"--close-loop: most rounds (default {RunConfig.max_rounds}, as plan-and-scan's)")
    _add_backend(b, "--e2e, --close-loop: processes for rendering, clouds, pairs and fusion tiles (default 1)")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no tables")
    _add_plan_options(b, method=False)
    b.set_defaults(func=cmd_bench)


PARSERS = {"plan": _parser_plan, "bench": _parser_bench}
"""Each command's parser, by name (the order of ``scanbot --help`` is cli/__init__.py's)."""
