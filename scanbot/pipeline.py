"""``plan-and-scan``: plan -> scene -> capture -> recon -> report over one run folder.

Each stage reads the files of the one before and writes its own (names in ``formats``); a stage whose
outputs exist is skipped unless ``overwrite``. A failing stage leaves the earlier ones intact, and
the error says how to resume.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

from scanbot import formats
from scanbot.capture.render import CAPTURE_PRESETS, CaptureConfig
from scanbot.errors import ScanbotError
from scanbot.executor import Executor
from scanbot.plan.config import PRESETS as PLAN_PRESETS
from scanbot.plan.config import PlanConfig
from scanbot.recon.config import RECON_PRESETS, ReconConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunConfig:
    plan: PlanConfig
    capture: CaptureConfig
    recon: ReconConfig
    wall_height_m: float = 2.6

    def to_dict(self) -> dict:
        return {"plan": self.plan.to_dict(), "capture": self.capture.to_dict(), "recon": self.recon.to_dict(),
                "wall_height_m": self.wall_height_m}


RUN_PRESETS = {
    "default": RunConfig(PLAN_PRESETS["default"], CAPTURE_PRESETS["default"], RECON_PRESETS["default"]),
    "demo": RunConfig(PLAN_PRESETS["default"], replace(CAPTURE_PRESETS["default"], width=1024, height=512),
                      replace(RECON_PRESETS["default"], visual_width=768)),
    "tiny": RunConfig(PLAN_PRESETS["tiny"], CAPTURE_PRESETS["tiny"], RECON_PRESETS["tiny"]),
    "perfect": RunConfig(PLAN_PRESETS["default"], replace(CAPTURE_PRESETS["perfect"], width=512, height=256),
                         replace(RECON_PRESETS["tiny"], tsdf_voxel_m=0.03, tsdf_trunc_m=0.09)),
    "real-like": RunConfig(PLAN_PRESETS["default"], CAPTURE_PRESETS["real-like"], RECON_PRESETS["default"]),
}

STAGES = ("plan", "scene", "capture", "recon", "report")


def plan_and_scan(map_path: Path, run: Path, config: RunConfig, scene: Path | None = None,
                  world: Path | None = None, captures: Path | None = None, overwrite: bool = False,
                  image: Path | None = None, model_path: tuple[str | Path, ...] = (),
                  progress: Callable[[str, int, int], None] | None = None, executor: Executor | None = None) -> dict:
    """Run every stage that is not done yet. Returns the final summary (also in report.json).
    Rendering, cloud preparation, registration and fusion tiles run through ``executor``
    (default: this process)."""
    from scanbot.capture.capture import capture as capture_stage
    from scanbot.capture.scene import load_scene, save_scene, scene_from_map
    from scanbot.capture.sdf import scene_from_world
    from scanbot.gridmap import load_map
    from scanbot.plan.figure import save_plan_figure
    from scanbot.plan.planner import plan
    from scanbot.recon.reconstruct import reconstruct
    from scanbot.report.report import make_report

    run.mkdir(parents=True, exist_ok=True)
    formats.sweep_temps(run)  # half-written files of a run that was killed
    tick = progress or (lambda *a: None)
    log_path = run / formats.STAGE_LOG
    stage_s = json.loads(log_path.read_text()) if log_path.is_file() and not overwrite else {}
    formats.write_json(run / formats.RUN_CONFIG, {"map": str(map_path), "scene": str(scene) if scene else None,
                                                  "world": str(world) if world else None,
                                                  "model_path": [str(m) for m in model_path],
                                                  "captures": str(captures) if captures else None,
                                                  **config.to_dict()})
    d_plan, d_scene, d_cap = run / formats.RUN_PLAN, run / formats.RUN_SCENE, run / formats.RUN_CAPTURES
    d_rec, d_rep = run / formats.RUN_RECON, run / formats.RUN_REPORT
    scene_ply = d_scene / formats.SCENE_PLY
    cap_dir = Path(captures) if captures else d_cap
    done = {"plan": (d_plan / formats.PLAN_JSON).is_file(),
            "scene": captures is not None or scene_ply.is_file(),
            "capture": captures is not None or (d_cap / formats.CAPTURE_JSON).is_file(),
            "recon": (d_rec / formats.POSES_JSON).is_file() and (d_rec / formats.MESH_PLY).is_file(),
            "report": (d_rep / formats.REPORT_JSON).is_file()}

    def run_stage(name: str, fn) -> None:
        if done[name] and not overwrite:
            log.info("stage %s: done already, skipped", name)
            tick(f"{name} (done)", STAGES.index(name) + 1, len(STAGES))
            return
        tick(name, STAGES.index(name), len(STAGES))
        t0 = time.perf_counter()
        try:
            fn()
        except ScanbotError as exc:
            raise ScanbotError(f"stage {name} failed: {exc}. The earlier stages are kept in {run}; fix the "
                               "cause and run the same command again to resume") from None
        stage_s[name] = time.perf_counter() - t0
        formats.sweep_temps(run)  # the stage's jobs are all done: what a killed worker left is stale
        formats.write_json(log_path, stage_s)
        tick(name, STAGES.index(name) + 1, len(STAGES))

    grid_holder = {}

    def grid():
        if "g" not in grid_holder:
            grid_holder["g"] = load_map(map_path, image=image)
        return grid_holder["g"]

    def do_plan():
        d_plan.mkdir(parents=True, exist_ok=True)
        p = plan(grid(), config.plan)
        save_plan_figure(grid(), p, d_plan / formats.PLAN_PNG)
        formats.write_waypoints(p, d_plan)
        formats.write_plan(p, d_plan)  # last: the plan stage is done when plan.json exists

    def do_scene():
        if scene is not None:
            sc = load_scene(scene, model_path=model_path)
        elif world is not None:
            sc = scene_from_world(world, model_path=model_path)
        else:
            sc = scene_from_map(grid(), config.wall_height_m)
        save_scene(sc, scene_ply)

    def do_capture():
        plan_doc = formats.read_plan(d_plan)
        capture_stage(plan_doc, scene_ply, config.capture, d_cap,
                      {"plan": str(d_plan / formats.PLAN_JSON), "scene": str(scene_ply)},
                      progress=lambda k, n: tick(f"capture {k}/{n}", 2, len(STAGES)), executor=executor)

    def do_recon():
        reconstruct(cap_dir, config.recon, d_rec, formats.read_plan(d_plan),
                    progress=lambda stage, k, n: tick(f"recon: {stage} {k}/{n}", 3, len(STAGES)), executor=executor)

    def do_report():
        make_report(d_rep, d_rec / formats.MESH_PLY, scene_ply if scene_ply.is_file() else None, run)

    for name, fn in zip(STAGES, (do_plan, do_scene, do_capture, do_recon, do_report)):
        run_stage(name, fn)
    return json.loads((d_rep / formats.REPORT_JSON).read_text())
