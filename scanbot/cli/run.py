"""The commands of whole runs: ``plan-and-scan``, ``demo``, ``replan``, ``merge``, ``batch``, ``export``."""

from __future__ import annotations

import sys
from pathlib import Path

from scanbot.cli.common import (
    _Bars, _labelled_bar, _executor, _add_backend, _add_plan_options, _add_model_path, _add_capture_options,
    _add_recon_options, RUN_PRESET_NAMES)
from scanbot.errors import Exit, ScanbotError, worst
from scanbot.runconfig import RunConfig
from scanbot.scene.config import WALL_HEIGHT_M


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


def _run_settings(args, preset_default: str = "default"):
    """(inputs, config, preset) of plan-and-scan and demo. ``--config FILE`` replays a run's config.json
    (its inputs and settings); otherwise a preset. Inputs and options given on the command line go on top."""
    from dataclasses import replace

    from scanbot.capture.config import CaptureConfig
    from scanbot.options import given
    from scanbot.runconfig import RUN_PRESETS, RunInputs, read_run_config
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
    from scanbot.plan.replan import plan_round, write_round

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
    rp, registered_xy = plan_round(cur / formats.RUN_PLAN, capture_folder(cur), gaps)
    seconds = _time.perf_counter() - t0
    if not rp.link and not rp.cover:
        print("  no new viewpoint can fix them: " + "; ".join(rp.unfixable))
        return int(Exit.COVERAGE if gaps.regions else Exit.REGISTRATION)
    out = run / ROUNDS_DIR / str(k + 1) / formats.RUN_PLAN
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ScanbotError(f"{out} already exists; pass --overwrite to plan that round again")
    written = write_round(rp, gaps, registered_xy, out)
    print(f"  proposes {len(rp.link) + len(rp.cover)} new viewpoint(s): {len(rp.link)} linking the components, "
          f"{len(rp.cover)} seeing the gaps; from the robot's last scan, hop rule kept with the registered scans "
          f"({rp.plan.stats['round']['hop_violations']} violations); in {seconds:.2f} s (gaps and plan)")
    for why in rp.unfixable:
        print(f"  left: {why}")
    print("  wrote        " + ", ".join(str(p) for p in written))
    return int(Exit.OK)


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


def cmd_demo(args) -> int:
    from scanbot.runconfig import default_map
    out = Path(args.output)
    print(f"scanbot demo: plan, render, reconstruct and report the bundled office map into {out}/", file=sys.stderr)
    args.map = str(default_map())
    inputs, cfg, preset = _run_settings(args, preset_default="demo")
    # the demo folder is the demo's own: re-running it reuses the stages made before with these settings
    return _run_pipeline(inputs, out, cfg, preset, args, overwrite=False)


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


def _parser_plan_and_scan(sub) -> None:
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
    ps.add_argument("--wall-height", type=float, metavar="M", help=f"walls extruded from the map (default {WALL_HEIGHT_M:g})")
    _add_backend(ps, "processes for rendering, clouds, pairs and fusion tiles (default 1)")
    ps.add_argument("--overwrite", action="store_true", help="make every stage again")
    ps.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    ps.add_argument("--close-loop", action="store_true",
                    help="after the report, find the gaps (scans not connected, floor and walls the mesh does not "
                         "reach), plan the scans that fix them, take them and reconstruct again, round by round "
                         "(RUN/rounds/<k>/; docs/formats.md, 'Rounds')")
    ps.add_argument("--max-rounds", type=int, default=None, metavar="N",
                    help=f"most close-loop rounds (default {RunConfig.max_rounds})")
    # the flags plan-and-scan has of its own: a stage's field of the same name gets the stage in front
    taken = {s.lstrip("-") for a in ps._actions for s in a.option_strings} | {"verbose", "version"}
    _add_plan_options(ps, taken=taken, prefix="plan.")
    _add_capture_options(ps, taken=taken, prefix="capture.")
    _add_recon_options(ps, taken=taken, prefix="recon.")
    ps.set_defaults(func=cmd_plan_and_scan)


def _parser_replan(sub) -> None:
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


def _parser_merge(sub) -> None:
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


def _parser_batch(sub) -> None:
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


def _parser_demo(sub) -> None:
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


def _parser_export(sub) -> None:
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


PARSERS = {"plan-and-scan": _parser_plan_and_scan, "replan": _parser_replan, "merge": _parser_merge, "batch": _parser_batch, "demo": _parser_demo, "export": _parser_export}
"""Each command's parser, by name (the order of ``scanbot --help`` is cli/__init__.py's)."""
