"""Domain errors. The CLI prints their message on one line and exits with code 2."""


class ScanbotError(Exception):
    """Base class for every error a user can cause: bad input, bad parameters."""


class MapError(ScanbotError):
    """The occupancy map (YAML or image) cannot be read or makes no sense."""


class ConfigError(ScanbotError):
    """A parameter is out of its valid range."""


class PlanError(ScanbotError):
    """The planner cannot produce a plan for this map and these parameters."""
