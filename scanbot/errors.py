"""Domain errors, and the exit codes of every command. The CLI prints an error's message on one line
and exits with code 2 (``Exit.ERROR``)."""

from enum import IntEnum


class Exit(IntEnum):
    """What a command's exit code means (the same for plan, plan-and-scan, demo, batch and bench;
    docs/formats.md, "Exit codes"). A command that makes several runs exits with the worst of them,
    in the order FAILED, REGISTRATION, COVERAGE."""

    OK = 0
    """Everything asked for was met: the coverage target, and a registration verdict with every scan
    connected and the hop rule holding."""
    FAILED = 1
    """Part of the work failed (a site of a batch, a method of a bench); the rest was written."""
    ERROR = 2
    """Bad input or a bad option, or a stage failed on it: a one-line reason on stderr."""
    COVERAGE = 3
    """Made, but the plan's coverage is below its target (the summary says why)."""
    REGISTRATION = 4
    """Made, but the registration verdict is not clean (a scan not connected, or the hop rule broken)."""
    INTERRUPTED = 130


def worst(codes) -> "Exit":
    """The exit code of several outcomes."""
    order = [Exit.OK, Exit.COVERAGE, Exit.REGISTRATION, Exit.FAILED, Exit.ERROR]
    return max((Exit(c) for c in codes), key=order.index, default=Exit.OK)


class ScanbotError(Exception):
    """Base class for every error a user can cause: bad input, bad parameters."""


class MapError(ScanbotError):
    """The occupancy map (YAML or image) cannot be read or makes no sense."""


class ConfigError(ScanbotError):
    """A parameter is out of its valid range."""


class PlanError(ScanbotError):
    """The planner cannot produce a plan for this map and these parameters."""
