"""What every command shares: the parser class, progress bars, the executor option, output folders, the
stage configs from the options."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from scanbot.errors import ScanbotError
from scanbot.runconfig import RUN_PRESETS

log = logging.getLogger("scanbot")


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


def _ceiling(text: str) -> float | str | None:
    if text == "auto":
        return "auto"
    if text == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ceiling takes auto, none or a height in metres, got {text!r}") from None


def _capture_config(args):
    """The preset's CaptureConfig with the options given on top."""
    from scanbot.capture.config import CAPTURE_PRESETS, CaptureConfig
    from scanbot.options import given, updated
    return updated(CAPTURE_PRESETS[args.preset], given(args, CaptureConfig))


def _recon_config(args):
    """The preset's ReconConfig with the options given on top."""
    from scanbot.options import given, updated
    from scanbot.recon.config import RECON_PRESETS, ReconConfig
    return updated(RECON_PRESETS[args.preset], given(args, ReconConfig))


def _add_model_path(p) -> None:
    p.add_argument("--model-path", action="append", metavar="DIR",
                   help="a folder of Gazebo models for model:// URIs (repeatable; searched before "
                        "GAZEBO_MODEL_PATH, GZ_SIM_RESOURCE_PATH, ~/.gazebo/models and the world's folder)")


def _add_capture_options(p, taken: set | None = None, prefix: str = "") -> None:
    """Every CaptureConfig field as an option (scanbot/options.py); the defaults are the preset's."""
    from scanbot.capture.config import CaptureConfig
    from scanbot.options import add_options
    add_options(p, CaptureConfig, "capture: the simulated camera and odometry (docs/formats.md, 'Sensor model')",
                prefix=prefix, taken=taken, defaults_from=" in the default preset")


def _add_recon_options(p, taken: set | None = None, prefix: str = "") -> None:
    """Every ReconConfig field as an option (scanbot/options.py); the defaults are the preset's."""
    from scanbot.options import add_options
    from scanbot.recon.config import ReconConfig
    add_options(p, ReconConfig, "recon: registration, verdict and fusion (docs/formats.md, 'Recon folder')",
                prefix=prefix, taken=taken, defaults_from=" in the default preset")


RUN_PRESET_NAMES = tuple(RUN_PRESETS)
"""The run presets plan-and-scan and demo take (runconfig.RUN_PRESETS: one list)."""
