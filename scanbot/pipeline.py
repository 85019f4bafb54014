"""``plan-and-scan``: plan -> scene -> capture -> recon -> report over one run folder.

Each stage reads the files of the one before and writes its own (names in ``formats``) and a manifest
(runfolder.py): its config, its inputs' digests, the version and its outputs' digests. A stage is
reused only when its manifest matches what it would be made from now; otherwise it and every stage
after it are made again, and the outcome says which and why. ``RUN/config.json`` holds the inputs and
the resolved config (``read_run_config`` replays it). One writer at a time (the run folder's lock).
A failing stage leaves the earlier ones intact, and the error says how to resume.
"""

from __future__ import annotations

import json
import logging
import time
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

from scanbot import formats, runfolder
from scanbot.errors import Exit, ScanbotError
from scanbot.executor import Executor
from scanbot.runconfig import (RUN_PRESETS, RunConfig, RunInputs, default_map, read_run_config,
                               run_config_doc)

__all__ = ["plan_and_scan", "merge_round", "exit_code_of", "capture_folder", "latest_round", "os_error_text",
           # the run's settings live in runconfig.py; importing them from here, as before, still works
           "RUN_PRESETS", "RunConfig", "RunInputs", "default_map", "read_run_config", "run_config_doc"]

log = logging.getLogger(__name__)


STAGES = ("plan", "scene", "capture", "recon", "report")
ROUNDS_DIR = "rounds"
ROUNDS_JSON = "rounds.json"
ROUNDS_FORMAT = "scanbot.rounds/1"
REPORT_TAU_M = 0.05
OURS = {formats.RUN_PLAN, formats.RUN_SCENE, formats.RUN_CAPTURES, formats.RUN_RECON, formats.RUN_REPORT,
        formats.RUN_CONFIG, formats.STAGE_LOG, formats.SITE_ERROR_TXT, runfolder.LOCK_NAME, ROUNDS_DIR, ROUNDS_JSON}
"""What a run folder holds; a folder with anything else and no config.json is not one."""


@dataclass
class StageOutcome:
    stage: str
    status: str  # "made", "reused" or "not needed"
    why: str
    seconds: float | None = None


def _capture_files(folder: Path) -> dict[str, Path]:
    """A capture folder's capture.json and every image it lists."""
    doc = formats.read_capture(folder)
    files = {formats.CAPTURE_JSON: folder / formats.CAPTURE_JSON}
    for s in doc["scans"]:
        for key in ("rgb", "depth"):
            if s.get(key):
                files[s[key]] = folder / s[key]
    return files


def _scene_files(path: Path) -> dict[str, Path]:
    """A scene file and the texture images saved beside it (save_scene's names)."""
    files = {path.name: path}
    for tex in sorted(path.parent.glob(f"{path.stem}_texture*.png")):
        files[tex.name] = tex
    return files


def _check_run_folder(run: Path) -> None:
    if run.exists() and not run.is_dir():
        raise ScanbotError(f"run folder {run} exists and is not a folder")
    if run.is_dir() and not (run / formats.RUN_CONFIG).is_file():
        other = sorted(p.name for p in run.iterdir() if p.name not in OURS)
        if other:
            raise ScanbotError(f"{run} is not a scanbot run folder (it holds {other[0]!r} and no {formats.RUN_CONFIG}); "
                               "choose another -o")


def plan_and_scan(map_path: Path, run: Path, config: RunConfig, scene: Path | None = None,
                  world: Path | None = None, captures: Path | None = None, overwrite: bool = False,
                  image: Path | None = None, model_path: tuple[str | Path, ...] = (),
                  progress: Callable[[str, int, int], None] | None = None, executor: Executor | None = None,
                  preset: str | None = None, close_loop: bool | None = None, max_rounds: int | None = None) -> dict:
    """Make every stage that is not done for these inputs and this config. Returns the final report
    document (report.json) with ``stages``: per stage, whether it was made or reused, and why. With
    ``close_loop``, rounds follow (``_close_loop``) until the gaps are closed or ``max_rounds``; the
    report is then the last round's, ``rounds`` says what each did and ``final`` names its folder.
    Rendering, cloud preparation, registration and fusion tiles run through ``executor`` (default: this
    process)."""
    inputs = RunInputs(str(map_path), image and str(image), scene and str(scene), world and str(world),
                       captures and str(captures), tuple(str(m) for m in model_path)).resolved()
    config = replace(config, **{k: v for k, v in (("close_loop", close_loop), ("max_rounds", max_rounds))
                                if v is not None})
    if config.max_rounds < 1:
        raise ScanbotError(f"max_rounds must be at least 1, got {config.max_rounds}")
    if config.close_loop and inputs.captures:
        raise ScanbotError("--close-loop renders the new scans in the run's scene; with --captures (real scans) run "
                           "scanbot replan RUN/ and capture the round's waypoints.yaml on site")
    for what, given in (("map", inputs.map), ("map image", inputs.image), ("scene", inputs.scene),
                        ("world", inputs.world), ("capture folder", inputs.captures)):
        if given and not Path(given).exists():  # refused before the run folder is made
            raise ScanbotError(f"{what} {given} does not exist")
    if inputs.captures:
        formats.read_capture(inputs.captures)
    run = Path(run)
    _check_run_folder(run)
    with runfolder.locked(run):
        formats.sweep_temps(run)  # half-written files of a run that was killed
        formats.write_json(run / formats.RUN_CONFIG, run_config_doc(inputs, config, preset))
        tick = progress or (lambda *a: None)
        outcomes, made = _run_stages(inputs, run, config, overwrite, tick, executor)
        final, rounds = run, []
        if config.close_loop:
            final, rounds, more = _close_loop(run, config, config.max_rounds, overwrite, tick, executor, made)
            outcomes += more
        else:
            shutil.rmtree(run / ROUNDS_DIR, ignore_errors=True)  # rounds of an earlier --close-loop
            (run / ROUNDS_JSON).unlink(missing_ok=True)
        rep = json.loads((final / formats.RUN_REPORT / formats.REPORT_JSON).read_text())
    rep["stages"] = [asdict(o) for o in outcomes]
    rep["rounds"] = rounds
    rep["final"] = str(final)
    return rep


def _run_stages(inputs: RunInputs, run: Path, config: RunConfig, overwrite: bool, tick,
                executor) -> tuple[list[StageOutcome], str | None]:
    from scanbot.capture.capture import capture as capture_stage
    from scanbot.scene.scene import save_scene, scene_from_map
    from scanbot.scene.load import load_scene
    from scanbot.scene.sdf import scene_from_world
    from scanbot.gridmap import load_map
    from scanbot.plan.figure import save_plan_figure
    from scanbot.plan.planner import plan
    from scanbot.recon.reconstruct import reconstruct
    from scanbot.report.report import make_report

    map_path, image = Path(inputs.map), inputs.image and Path(inputs.image)
    model_path = inputs.model_path
    d_plan, d_scene, d_cap = run / formats.RUN_PLAN, run / formats.RUN_SCENE, run / formats.RUN_CAPTURES
    d_rec, d_rep = run / formats.RUN_RECON, run / formats.RUN_REPORT
    scene_ply = d_scene / formats.SCENE_PLY
    cap_dir = Path(inputs.captures) if inputs.captures else d_cap
    grid_holder = {}

    def grid():
        if "g" not in grid_holder:
            grid_holder["g"] = load_map(map_path, image=image)
        return grid_holder["g"]

    def map_files():
        g = grid()
        return {"map": Path(g.source), "map image": Path(g.image_source)}

    def plan_json():
        return {f"{formats.RUN_PLAN}/{formats.PLAN_JSON}": d_plan / formats.PLAN_JSON}

    # per stage: (folder, needed, config, inputs (a function: upstream outputs exist only once made), make)
    def scene_spec():
        if inputs.scene:
            return {"source": "scene", "model_path": list(model_path)}, lambda: _scene_files(Path(inputs.scene))
        if inputs.world:
            return {"source": "world", "model_path": list(model_path)}, lambda: {"world": Path(inputs.world)}
        return {"source": "map", "wall_height_m": config.wall_height_m}, map_files

    def do_plan():
        p = plan(grid(), config.plan)
        save_plan_figure(grid(), p, d_plan / formats.PLAN_PNG)
        formats.write_waypoints(p, d_plan)
        formats.write_plan(p, d_plan)

    def do_scene():
        if inputs.scene:
            sc = load_scene(inputs.scene, model_path=model_path)
        elif inputs.world:
            sc = scene_from_world(Path(inputs.world), model_path=model_path)
        else:
            sc = scene_from_map(grid(), config.wall_height_m)
        save_scene(sc, scene_ply)

    def do_capture():
        capture_stage(formats.read_plan(d_plan), scene_ply, config.capture, d_cap,
                      {"plan": str(d_plan / formats.PLAN_JSON), "scene": str(scene_ply)},
                      progress=lambda k, n: tick(f"capture {k}/{n}", 2, len(STAGES)), executor=executor)

    def do_recon():
        reconstruct(cap_dir, config.recon, d_rec, formats.read_plan(d_plan),
                    progress=lambda stage, k, n: tick(f"recon: {stage} {k}/{n}", 3, len(STAGES)), executor=executor)

    def do_report():
        make_report(d_rep, d_rec / formats.MESH_PLY, scene_ply if scene_ply.is_file() else None, run)

    scene_cfg, scene_inputs = scene_spec()
    rendered = inputs.captures is None
    stages = [
        ("plan", d_plan, True, config.plan.to_dict(), map_files, do_plan),
        ("scene", d_scene, rendered, scene_cfg, scene_inputs, do_scene),
        ("capture", d_cap, rendered, config.capture.to_dict(),
         lambda: {**plan_json(), **runfolder.outputs_of(d_scene)}, do_capture),
        ("recon", d_rec, True, config.recon.to_dict(),
         lambda: {**plan_json(), **{f"captures/{k}": v for k, v in _capture_files(cap_dir).items()}}, do_recon),
        ("report", d_rep, True, {"tau_m": REPORT_TAU_M},
         lambda: {**plan_json(), **runfolder.outputs_of(d_rec),
                  **(runfolder.outputs_of(d_scene) if scene_ply.is_file() else {})}, do_report),
    ]
    given = {Path(p) for p in (inputs.scene, inputs.world, inputs.captures, inputs.map, inputs.image) if p}
    outcomes, made_before = _run_stage_list(stages, run, overwrite, tick, given)
    _write_stage_log(run, stages)
    return outcomes, made_before


def _run_stage_list(stages: list[tuple], run: Path, overwrite: bool, tick, given: set[Path],
                    made_before: str | None = None, label: str = "") -> tuple[list[StageOutcome], str | None]:
    """Reuse or make each stage of ``stages`` [(name, folder, needed, config, inputs(), make())] in turn
    (the module docstring); ``made_before``: a stage made before these, so that they are all made."""
    outcomes: list[StageOutcome] = []
    for k, (name, folder, needed, cfg, stage_inputs, make) in enumerate(stages):
        name = f"{label}{name}"
        if not needed:
            outcomes.append(StageOutcome(name, "not needed", "the scans come from --captures"))
            tick(f"{name} (not needed)", k + 1, len(stages))
            continue
        try:
            want = runfolder.wanted(name, cfg, stage_inputs(), runfolder.read_manifest(folder))
        except ScanbotError as exc:
            raise _failed(name, exc, run) from None
        why = "--overwrite" if overwrite else runfolder.why_stale(folder, want)
        if why is None and made_before:
            why = f"the {made_before} stage before it was made again"
        if why is None:
            outcomes.append(StageOutcome(name, "reused", "made before from the same inputs and config"))
            log.info("stage %s: reused", name)
            tick(f"{name} (reused)", k + 1, len(stages))
            continue
        inside = [p for p in given if folder.resolve() in p.resolve().parents]
        if inside:
            raise ScanbotError(f"{inside[0]} lies inside {folder}, which the {name} stage makes anew; move it out")
        log.info("stage %s: made, because %s", name, why)
        tick(name, k, len(stages))
        shutil.rmtree(folder, ignore_errors=True)  # its old outputs (the run folder is ours: _check_run_folder)
        folder.mkdir(parents=True)
        t0 = time.perf_counter()
        try:
            make()
        except ScanbotError as exc:
            raise _failed(name, exc, run) from None
        except OSError as exc:  # a full disk, a folder made read-only: this stage fails, the earlier ones stay
            raise _failed(name, ScanbotError(os_error_text(exc)), run) from None
        seconds = time.perf_counter() - t0
        formats.sweep_temps(run)  # the stage's jobs are all done: what a killed worker left is stale
        runfolder.write_manifest(folder, want, seconds)
        made_before = made_before or name
        outcomes.append(StageOutcome(name, "made", why, round(seconds, 2)))
        tick(name, k + 1, len(stages))
    return outcomes, made_before


def os_error_text(exc: OSError) -> str:
    """An operating system's error in one line: what, and on which file."""
    what = exc.strerror or str(exc) or type(exc).__name__
    return f"{what}: {exc.filename}" if exc.filename else what


def _failed(stage: str, exc: Exception, run: Path) -> ScanbotError:
    return ScanbotError(f"stage {stage} failed: {exc}. The earlier stages are kept in {run}; fix the cause and "
                        "run the same command again to resume")


def exit_code_of(rep: dict) -> Exit:
    """A run's exit code from its report (errors.Exit): REGISTRATION when the verdict is not clean,
    COVERAGE when the plan is below its target, else OK."""
    p = rep.get("plan") or {}
    v = (rep.get("registration") or {}).get("verdict") or {}
    if not v.get("clean"):
        return Exit.REGISTRATION
    if p.get("coverage_target") is not None and p.get("coverage", 0.0) < p["coverage_target"] - 1e-12:
        return Exit.COVERAGE
    return Exit.OK


def _close_loop(run: Path, config: RunConfig, max_rounds: int, overwrite: bool, tick, executor,
                made_before: str | None) -> tuple[Path, list[dict], list[StageOutcome]]:
    """Rounds after the run (docs/formats.md, "Rounds"): the gaps of the last reconstruction, a round
    plan that fixes them (plan/replan.py), the new scans captured from the robot's last position, the
    reconstruction made again reusing every registered scan's cloud and pairs, and its report: each in
    ``RUN/rounds/<k>/`` (plan/, captures/, recon/, report/: a run folder of its own, with manifests),
    until the gaps are closed, no new viewpoint can fix them, or ``max_rounds``. Returns the last
    round's folder, the rounds' records (also RUN/rounds.json) and the stage outcomes."""
    from scanbot.capture.capture import capture_round
    from scanbot.gaps import gaps_of_run
    from scanbot.plan.replan import plan_round, write_round

    scene_ply = run / formats.RUN_SCENE / formats.SCENE_PLY
    if not scene_ply.is_file():
        raise ScanbotError("--close-loop takes the new scans in the scene it renders; with --captures (real scans) "
                           "use scanbot replan RUN/ and capture the round's waypoints.yaml on site")
    cur = run
    records: list[dict] = []
    outcomes: list[StageOutcome] = []
    for k in range(1, max_rounds + 2):
        gaps = gaps_of_run(cur)
        state = _round_state(gaps, json.loads((cur / formats.RUN_REPORT / formats.REPORT_JSON).read_text()))
        if records:
            records[-1]["after"] = state
        if gaps.clean or k > max_rounds:
            break
        rdir = run / ROUNDS_DIR / str(k)
        d_plan, d_cap = rdir / formats.RUN_PLAN, rdir / formats.RUN_CAPTURES
        prev_plan, prev_cap, prev_rec = cur / formats.RUN_PLAN, capture_folder(cur), cur / formats.RUN_RECON

        def do_plan(gaps=gaps, prev_plan=prev_plan, prev_cap=prev_cap, d_plan=d_plan):
            rp, registered_xy = plan_round(prev_plan, prev_cap, gaps)
            write_round(rp, gaps, registered_xy, d_plan)

        def do_capture(k=k, d_plan=d_plan, d_cap=d_cap, prev_cap=prev_cap):
            plan_doc = formats.read_plan(d_plan)
            capture_round(plan_doc, plan_doc["stats"]["round"]["first_new"], scene_ply, config.capture, d_cap,
                          prev_cap, k, progress=lambda a, n: tick(f"round {k} capture {a}/{n}", 1, 4),
                          executor=executor)

        plan_json = {"plan/plan.json": d_plan / formats.PLAN_JSON}
        stages = [
            ("plan", d_plan, True, {"round": k},
             lambda prev_plan=prev_plan, prev_rec=prev_rec, prev_cap=prev_cap: {
                 "previous plan.json": prev_plan / formats.PLAN_JSON,
                 "previous capture.json": prev_cap / formats.CAPTURE_JSON,
                 **{f"previous {n}": p for n, p in runfolder.outputs_of(prev_rec).items()}}, do_plan),
            ("capture", d_cap, True, {**config.capture.to_dict(), "round": k},
             lambda prev_cap=prev_cap, plan_json=plan_json: {
                 **plan_json, **runfolder.outputs_of(run / formats.RUN_SCENE),
                 "previous capture.json": prev_cap / formats.CAPTURE_JSON}, do_capture),
            *_recon_report_stages(k, rdir, config, prev_rec, scene_ply, records, tick, 2, 4, executor),
        ]
        record = {"round": k, "before": state}
        records.append(record)
        more, made_before = _run_stage_list(stages[:1], rdir, overwrite, tick, set(), made_before, f"round {k} ")
        outcomes += more
        round_plan = formats.read_plan(d_plan)
        info = round_plan["stats"]["round"]
        record.update(_round_record(round_plan))
        formats.write_json(run / ROUNDS_JSON, {"format": ROUNDS_FORMAT, "rounds": records})
        if record["scans_added"] == 0:
            record["stopped"] = "no new viewpoint can fix the gaps: " + "; ".join(info["unfixable"])
            record["after"] = state
            shutil.rmtree(rdir, ignore_errors=True)
            break
        more, made_before = _run_stage_list(stages[1:], rdir, overwrite, tick, set(), made_before, f"round {k} ")
        outcomes += more
        cur = rdir
    n_made = sum(1 for r in records if r.get("scans_added"))
    for old in sorted((run / ROUNDS_DIR).glob("*")) if (run / ROUNDS_DIR).is_dir() else []:
        if not old.name.isdigit() or int(old.name) > n_made:
            shutil.rmtree(old, ignore_errors=True)  # rounds of an earlier run that this one did not need
    formats.write_json(run / ROUNDS_JSON, {"format": ROUNDS_FORMAT, "rounds": records, "final": str(cur)})
    return cur, records, outcomes


def merge_round(run: Path, taken: Path, overwrite: bool = False,
                progress: Callable[[str, int, int], None] | None = None, executor: Executor | None = None) -> dict:
    """Merge the scans a robot took on site for the round ``scanbot replan RUN/`` planned (docs/formats.md,
    "Rounds"): ``RUN/rounds/<k>/`` gets its capture (capture.merge_capture: the earlier scans by their path,
    the new ones linked in), the reconstruction made again reusing every registered scan's cloud and pairs,
    and its report; RUN/rounds.json gets the round. The close loop's stages after its capture, for scans
    no renderer made. Returns the round's report document, with ``rounds`` and ``final``."""
    from scanbot.capture.capture import merge_capture
    from scanbot.gaps import gaps_of_run

    run, taken = Path(run), Path(taken)
    _, config, _ = read_run_config(run)
    cur, k = latest_round(run)
    if overwrite and k and (formats.read_capture(capture_folder(cur)).get("source") or {}).get("taken"):
        k -= 1  # the last round was merged: merge it again
        cur = run / ROUNDS_DIR / str(k) if k else run
    k += 1
    rdir = run / ROUNDS_DIR / str(k)
    d_plan, d_cap, d_rep = rdir / formats.RUN_PLAN, rdir / formats.RUN_CAPTURES, rdir / formats.RUN_REPORT
    if not (d_plan / formats.PLAN_JSON).is_file():
        raise ScanbotError(f"{run} has no plan for round {k} to merge scans into: run scanbot replan {run} first"
                           + (f" (or merge round {k - 1} again with --overwrite)" if k > 1 else ""))
    prev_cap, prev_rec = capture_folder(cur), cur / formats.RUN_RECON
    scene_ply = run / formats.RUN_SCENE / formats.SCENE_PLY
    tick = progress or (lambda *a: None)
    with runfolder.locked(run):
        old = (json.loads((run / ROUNDS_JSON).read_text()).get("rounds", []) if (run / ROUNDS_JSON).is_file() else [])
        records = [r for r in old if r.get("round", 0) < k]
        round_plan = formats.read_plan(d_plan)
        before = _round_state(gaps_of_run(cur), json.loads((cur / formats.RUN_REPORT / formats.REPORT_JSON).read_text()))
        record = {"round": k, "before": before, **_round_record(round_plan), "merged": str(taken.resolve())}
        records.append(record)
        first = round_plan["stats"]["round"]["first_new"]
        plan_json = {"plan/plan.json": d_plan / formats.PLAN_JSON}
        stages = [
            ("capture", d_cap, True, {"round": k},
             lambda: {**plan_json, "previous capture.json": prev_cap / formats.CAPTURE_JSON,
                      **{f"taken/{n}": p for n, p in _capture_files(taken).items()}},
             lambda: merge_capture(round_plan, first, taken, d_cap, prev_cap, k)),
            *_recon_report_stages(k, rdir, config, prev_rec, scene_ply if scene_ply.is_file() else None, records,
                                  tick, 1, 3, executor),
        ]
        outcomes, _ = _run_stage_list(stages, rdir, overwrite, tick, {taken}, None, f"round {k} ")
        rep = json.loads((d_rep / formats.REPORT_JSON).read_text())
        record["after"] = _round_state(gaps_of_run(rdir), rep)
        formats.write_json(run / ROUNDS_JSON, {"format": ROUNDS_FORMAT, "rounds": records, "final": str(rdir)})
    rep["stages"] = [asdict(o) for o in outcomes]
    rep["rounds"] = records
    rep["final"] = str(rdir)
    return rep


def _recon_report_stages(k: int, rdir: Path, config: RunConfig, prev_rec: Path, scene_ply: Path | None,
                         records: list[dict], tick, step: int, steps: int, executor) -> list[tuple]:
    """The last two stages of round ``k`` in ``rdir`` (its plan and capture made): the reconstruction made
    again reusing every registered scan's cloud and pairs of ``prev_rec``, and the report with ``records``
    (the rounds table). ``step`` of ``steps``: where its progress ticks stand in the round."""
    from scanbot.recon.reconstruct import reconstruct
    from scanbot.report.report import make_report

    d_plan, d_cap, d_rec, d_rep = (rdir / formats.RUN_PLAN, rdir / formats.RUN_CAPTURES, rdir / formats.RUN_RECON,
                                   rdir / formats.RUN_REPORT)
    plan_json = {"plan/plan.json": d_plan / formats.PLAN_JSON}

    def do_recon():
        reconstruct(d_cap, config.recon, d_rec, formats.read_plan(d_plan), executor=executor, previous=prev_rec,
                    progress=lambda stage, a, n: tick(f"round {k} recon: {stage} {a}/{n}", step, steps))

    def do_report():
        make_report(d_rep, d_rec / formats.MESH_PLY, scene_ply, rdir, REPORT_TAU_M, rounds=records)

    return [("recon", d_rec, True, config.recon.to_dict(),
             lambda: {**plan_json, **{f"captures/{n}": p for n, p in _capture_files(d_cap).items()}}, do_recon),
            ("report", d_rep, True, {"tau_m": REPORT_TAU_M, "round": k},
             lambda: {**plan_json, **runfolder.outputs_of(d_rec)}, do_report)]


def _round_record(round_plan: dict) -> dict:
    """What a round plan adds, for the rounds table: scans, link and cover viewpoints, their bound, what
    no viewpoint fixes, the replan's time and the scans' time (capture and driving)."""
    info = round_plan["stats"]["round"]
    first = info["first_new"]
    n_new = len(round_plan["viewpoints"]) - first
    params = round_plan["params"]
    return {"scans_added": n_new, "link_viewpoints": info["link_viewpoints"], "cover_viewpoints": info["cover_viewpoints"],
            "cover_lower_bound": info.get("cover_lower_bound"), "cover_meets_target": info.get("cover_meets_target"),
            "unfixable": info["unfixable"], "replan_s": round_plan["metrics"]["planning_time_s"],
            "extra_scan_time_s": round(n_new * params["capture_time_s"] + sum(
                leg["length_m"] for leg in round_plan["legs"][first - 1:]) / params["speed_mps"], 1)}


def capture_folder(folder: Path) -> Path:
    """The capture folder of a run or round folder: its captures/, or, for a run of real scans
    (``--captures``), the folder its config.json names."""
    own = Path(folder) / formats.RUN_CAPTURES
    cfg = Path(folder) / formats.RUN_CONFIG
    if not (own / formats.CAPTURE_JSON).is_file() and cfg.is_file():
        given = read_run_config(cfg)[0].captures
        if given:
            return Path(given)
    return own


def latest_round(run: Path) -> tuple[Path, int]:
    """The folder of a run's last reconstruction and its round number (0: the run itself)."""
    k = 0
    while (run / ROUNDS_DIR / str(k + 1) / formats.RUN_RECON / formats.POSES_JSON).is_file():
        k += 1
    return (run / ROUNDS_DIR / str(k) if k else run), k


def _round_state(gaps, rep: dict) -> dict:
    """What a reconstruction delivered, for the rounds table."""
    v = (rep.get("registration") or {}).get("verdict") or {}
    whole = rep.get("mesh_quality_whole_truth") or {}
    return {"scans": v.get("n_scans"), "connected": v.get("n_connected"), "all_connected": v.get("all_connected"),
            "hop_pairs_rejected": len(v.get("hop_pairs_rejected", [])), "components": len(gaps.components),
            "target_cells_reconstructed": round(gaps.coverage, 5),
            "unreconstructed_regions": len(gaps.regions), "wall_holes": len(gaps.wall_holes),
            "ate_rmse_m": (rep.get("poses") or {}).get("ate_rmse_m"),
            "share_of_whole_truth": whole.get("reconstructed_share_of_truth"), "clean": gaps.clean}


def _write_stage_log(run: Path, stages) -> None:
    """stages.json: the seconds each stage took when it was made (from the manifests), for the report."""
    log_doc = {}
    for name, folder, *_ in stages:
        m = runfolder.read_manifest(folder)
        if m and m.get("seconds") is not None:
            log_doc[name] = m["seconds"]
    formats.write_json(run / formats.STAGE_LOG, log_doc)
