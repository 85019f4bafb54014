"""A run's settings and inputs: ``RunConfig`` (every stage's config), ``RunInputs`` (the map and at most
one scene, world or capture folder), the run presets, and config.json (``run_config_doc``, read back
with one-line errors by ``read_run_config``; docs/formats.md, "Run folder")."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import ClassVar

from scanbot import __version__, formats
from scanbot.capture.config import CAPTURE_PRESETS, CaptureConfig
from scanbot.errors import ConfigError, ScanbotError
from scanbot.plan.config import PRESETS as PLAN_PRESETS
from scanbot.plan.config import PlanConfig
from scanbot.recon.config import RECON_PRESETS, ReconConfig
from scanbot.scene.config import WALL_HEIGHT_M

RUN_FORMAT = "scanbot.run/1"


@dataclass(frozen=True)
class RunConfig:
    """Every setting of a run: one config per stage (each a dataclass whose fields are options,
    scanbot/options.py) and the height of walls extruded from a map."""

    plan: PlanConfig
    capture: CaptureConfig
    recon: ReconConfig
    wall_height_m: float = WALL_HEIGHT_M
    close_loop: bool = False
    """After the report, rounds that take the scans fixing the gaps (``_close_loop``)."""
    max_rounds: int = 2

    def to_dict(self) -> dict:
        return {"plan": self.plan.to_dict(), "capture": self.capture.to_dict(), "recon": self.recon.to_dict(),
                "wall_height_m": self.wall_height_m, "close_loop": self.close_loop, "max_rounds": self.max_rounds}

    KEYS: ClassVar[frozenset] = frozenset({"format", "scanbot_version", "preset", "map", "inputs", "plan", "capture",
                                           "recon", "wall_height_m", "close_loop", "max_rounds",
                                           "image", "scene", "world", "captures", "model_path"})
    """The keys of a run's config.json (the last five: older files kept the inputs at the top level)."""

    @classmethod
    def from_dict(cls, d: dict, where: str = "run config") -> "RunConfig":
        """From a config.json: unknown keys and wrong types are one-line errors (options.config_from_dict)."""
        import difflib
        if not isinstance(d, dict):
            raise ConfigError(f"{where}: expected a JSON object, got {type(d).__name__}")
        for key in d:
            if key not in cls.KEYS:
                close = difflib.get_close_matches(str(key), sorted(cls.KEYS), n=1)
                raise ConfigError(f"{where}: unknown key {key!r}" + (f"; did you mean {close[0]!r}?" if close else ""))
        wall, loop, rounds = d.get("wall_height_m", WALL_HEIGHT_M), d.get("close_loop", False), d.get("max_rounds", 2)
        if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not 0 < wall < 100:
            raise ConfigError(f"{where}: wall_height_m must be a number of metres, got {wall!r}")
        if not isinstance(loop, bool):
            raise ConfigError(f"{where}: close_loop must be true or false, got {loop!r}")
        if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 0:
            raise ConfigError(f"{where}: max_rounds must be a whole number >= 0, got {rounds!r}")
        return cls(PlanConfig.from_dict(d.get("plan") or {}, f"{where}, plan"),
                   CaptureConfig.from_dict(d.get("capture") or {}, f"{where}, capture"),
                   ReconConfig.from_dict(d.get("recon") or {}, f"{where}, recon"), float(wall), loop, rounds)

    def updated(self, plan: dict | None = None, capture: dict | None = None, recon: dict | None = None) -> "RunConfig":
        """This config with the given field changes per stage (options.updated)."""
        from scanbot.options import updated
        return replace(self, plan=updated(self.plan, plan or {}), capture=updated(self.capture, capture or {}),
                       recon=updated(self.recon, recon or {}))


@dataclass(frozen=True)
class RunInputs:
    """What a run is made from: the map and at most one of a scene, a world and a capture folder."""

    map: str
    image: str | None = None
    scene: str | None = None
    world: str | None = None
    captures: str | None = None
    model_path: tuple[str, ...] = ()

    def resolved(self) -> "RunInputs":
        """Absolute paths, so that config.json replays from any folder."""
        ab = lambda p: str(Path(p).resolve()) if p else None  # noqa: E731
        return RunInputs(ab(self.map), ab(self.image), ab(self.scene), ab(self.world), ab(self.captures),
                         tuple(ab(m) for m in self.model_path))


def read_run_config(path: str | Path) -> tuple[RunInputs, RunConfig, str | None]:
    """A run's config.json -> (inputs, config, preset it started from). One-line errors."""
    path = Path(path)
    if path.is_dir():
        path = path / formats.RUN_CONFIG
    if not path.is_file():
        raise ScanbotError(f"run config {path} does not exist")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ScanbotError(f"run config {path} is not valid JSON: {exc or type(exc).__name__}") from None
    if not isinstance(doc, dict) or not doc.get("map"):
        raise ScanbotError(f"run config {path} has no 'map': it is not a plan-and-scan config.json")
    inp = doc.get("inputs", doc)  # older files kept the inputs at the top level
    try:
        inputs = RunInputs(str(inp["map"]), inp.get("image"), inp.get("scene"), inp.get("world"), inp.get("captures"),
                           tuple(inp.get("model_path") or ()))
        config = RunConfig.from_dict(doc, f"run config {path}")
    except (TypeError, ValueError, KeyError) as exc:
        raise ScanbotError(f"run config {path}: {exc}") from None
    return inputs, config, doc.get("preset")


def run_config_doc(inputs: RunInputs, config: RunConfig, preset: str | None) -> dict:
    return {"format": RUN_FORMAT, "scanbot_version": __version__, "preset": preset,
            "map": inputs.map, "inputs": asdict(inputs), **config.to_dict()}


RUN_PRESETS = {
    "default": RunConfig(PLAN_PRESETS["default"], CAPTURE_PRESETS["default"], RECON_PRESETS["default"]),
    "demo": RunConfig(PLAN_PRESETS["default"], replace(CAPTURE_PRESETS["default"], width=1024, height=512),
                      replace(RECON_PRESETS["default"], visual_width=768)),
    "tiny": RunConfig(PLAN_PRESETS["tiny"], CAPTURE_PRESETS["tiny"], RECON_PRESETS["tiny"]),
    "perfect": RunConfig(PLAN_PRESETS["default"], replace(CAPTURE_PRESETS["perfect"], width=512, height=256),
                         replace(RECON_PRESETS["tiny"], tsdf_voxel_m=0.03, tsdf_trunc_m=0.09)),
    "real-like": RunConfig(PLAN_PRESETS["default"], CAPTURE_PRESETS["real-like"], RECON_PRESETS["default"]),
}

def default_map() -> Path:
    """The bundled default map (a 16 m x 10 m office floor, scanbot/data/office.yaml, made by
    scanbot/data/make_office_map.py), shipped inside the package."""
    from importlib.resources import files
    path = Path(str(files("scanbot") / "data" / "office.yaml"))
    if not path.is_file():
        raise ScanbotError(f"the bundled map {path} is missing from this installation; reinstall scanbot")
    return path
