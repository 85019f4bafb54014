"""The ``scanbot`` command: parse, load, call, save. Each command's parser and code live in the module
of its stage (cli/plan.py, scene.py, capture.py, recon.py, run.py); what they share in cli/common.py."""

from __future__ import annotations

import argparse
import sys

from scanbot import __version__
from scanbot.cli import capture, plan, recon, run, scene
from scanbot.cli.common import _Parser, _setup_logging
from scanbot.cli.run import _run_settings  # re-exported: tests replay a run's settings through it
from scanbot.errors import ConfigError, Exit, ScanbotError

__all__ = ["build_parser", "main", "_run_settings"]

ORDER = ("plan", "bench", "scene", "export", "map", "capture", "capture-import", "recon", "plan-and-scan", "replan",
         "merge", "batch", "report", "view", "demo")
"""The commands in the order ``scanbot --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="scanbot", description="From a robot's 2D occupancy map to a finished 3D model: plan panoramic "
                                    "RGB-D scans, capture (render or import) them, reconstruct, report.")
    parser.add_argument("--version", action="version", version=f"scanbot {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    parsers = {**plan.PARSERS, **scene.PARSERS, **capture.PARSERS, **recon.PARSERS, **run.PARSERS}
    for name in ORDER:
        parsers[name](sub)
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
