"""``scanbot capture`` (render) and ``scanbot capture import`` (real panoramas)."""

from __future__ import annotations

from pathlib import Path

from scanbot.capture.config import CAPTURE_PRESETS
from scanbot.cli.common import _Bars, _executor, _add_backend, _prepare_out, _capture_config, _add_capture_options
from scanbot.errors import ScanbotError


def cmd_capture(args) -> int:
    from scanbot import formats
    from scanbot.capture.capture import capture
    from scanbot.scene.load import load_scene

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


def _parser_capture(sub) -> None:
    ca = sub.add_parser("capture", help="render RGB-D panoramas at every planned scan (or: capture import)",
                        description="Render an equirectangular RGB and depth panorama at every viewpoint of a "
                                    "plan, in tour order, with a seeded sensor model and drifting pose priors. "
                                    "To convert real panoramas instead: scanbot capture import --help.")
    ca.add_argument("plan", metavar="PLAN.json", help="plan.json (or its folder)")
    ca.add_argument("--scene", required=True, metavar="SCENE", help="scene .ply from scanbot scene, a mesh or a .world")
    ca.add_argument("-o", "--output", required=True, metavar="OUT", help="capture folder")
    ca.add_argument("--preset", choices=tuple(CAPTURE_PRESETS), default="default",
                    help="default: 2048x1024 with noise, exposure changes and drift; tiny: 256x128; perfect: no "
                         "noise, no drift; real-like: like a Matterport Pro capture (range in 6.4 cm steps, "
                         "hole-filled patches, depth within 45 deg of the horizon, tripods at 0.7 and 1.55 m)")
    _add_capture_options(ca)
    ca.add_argument("--overwrite", action="store_true", help="replace capture files already in OUT")
    _add_backend(ca, "processes that render (default 1)")
    ca.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    ca.set_defaults(func=cmd_capture)


def _parser_capture_import(sub) -> None:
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


PARSERS = {"capture": _parser_capture, "capture-import": _parser_capture_import}
"""Each command's parser, by name (the order of ``scanbot --help`` is cli/__init__.py's)."""
