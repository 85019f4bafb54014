"""``scanbot recon``, ``scanbot report`` and ``scanbot view``."""

from __future__ import annotations

from pathlib import Path

from scanbot.cli.common import _Bars, _executor, _add_backend, _prepare_out, _recon_config, _add_recon_options
from scanbot.errors import Exit, ScanbotError
from scanbot.recon.config import RECON_PRESETS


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
    return int(Exit.OK if rec.verdict.get("clean") else Exit.REGISTRATION)


def cmd_report(args) -> int:
    from scanbot import formats
    from scanbot.report.html import headline
    from scanbot.report.report import make_report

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


def _parser_recon(sub) -> None:
    rc = sub.add_parser("recon", help="register the scans, check that they overlap, fuse a TSDF mesh",
                        description="Register the scans (ICP from the priors' or the features' starts, gates measured "
                                    "on real pairs), solve a factor graph of the odometry, the pairs (weighted by "
                                    "their information), gravity and GNC outliers (GTSAM), give the verdict from "
                                    "its marginals (every scan within --tolerance, every hop pair held; exit code 4 "
                                    "when not) and fuse the connected scans into a coloured TSDF mesh. "
                                    "docs/formats.md, 'Recon folder', has every rule.")
    rc.add_argument("captures", metavar="CAPTURES", help="capture folder (capture.json)")
    rc.add_argument("-o", "--output", required=True, metavar="OUT", help="recon folder")
    rc.add_argument("--plan", metavar="PLAN.json", help="the plan (adds line of sight between scans)")
    rc.add_argument("--preset", choices=tuple(RECON_PRESETS), default="default",
                    help="default: for 1024-2048 px panoramas; tiny: for 256 px ones (no visual check, coarse TSDF)")
    _add_recon_options(rc)
    _add_backend(rc, "processes for clouds, pairs and fusion tiles (default 1)")
    rc.add_argument("--overwrite", action="store_true", help="replace recon files already in OUT")
    rc.add_argument("-q", "--quiet", action="store_true", help="no progress bars and no summary")
    rc.set_defaults(func=cmd_recon)


def _parser_report(sub) -> None:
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


def _parser_view(sub) -> None:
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


PARSERS = {"recon": _parser_recon, "report": _parser_report, "view": _parser_view}
"""Each command's parser, by name (the order of ``scanbot --help`` is cli/__init__.py's)."""
