"""``scanbot batch SITES.yaml -o OUT/``: many sites, each a plan-and-scan run folder ``OUT/<name>/``.

Sites are jobs of the executor (one site per worker; inside a site the stages run in that worker's
process). A site that fails is recorded with its one-line reason and the rest go on. A re-run skips
the sites whose report exists and resumes the others stage by stage (``plan_and_scan``).
``OUT/batch.json`` and ``OUT/index.html`` list every site with a summary and a link to its report.
"""

from __future__ import annotations

import html
import logging
import os
import re
import socket
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import yaml

from scanbot import formats
from scanbot.errors import Exit, ScanbotError
from scanbot.executor import Executor, LocalExecutor

log = logging.getLogger(__name__)

SITES_FORMAT = "scanbot.sites/1"
SITE_KEYS = {"name", "map", "image", "scene", "world", "model_path", "captures", "preset", "plan", "capture", "recon",
             "wall_height_m", "close_loop", "max_rounds", "config"}
STAGE_KEYS = ("plan", "capture", "recon")
"""A site's settings per stage: {field: value} on top of its preset, by the config's field names (scanbot/options.py)."""
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class Site:
    name: str
    map: str
    scene: str | None = None
    world: str | None = None
    captures: str | None = None
    preset: str = "default"
    model_path: tuple[str, ...] = ()
    image: str | None = None
    plan: dict = field(default_factory=dict)
    capture: dict = field(default_factory=dict)
    recon: dict = field(default_factory=dict)
    wall_height_m: float | None = None
    close_loop: bool = False
    max_rounds: int | None = None

    def config(self):
        """The site's RunConfig: its preset with its own settings on top."""
        from dataclasses import replace

        from scanbot.runconfig import RUN_PRESETS
        cfg = RUN_PRESETS[self.preset].updated(plan=self.plan, capture=self.capture, recon=self.recon)
        if self.wall_height_m is not None:
            cfg = replace(cfg, wall_height_m=float(self.wall_height_m))
        if self.close_loop:
            cfg = replace(cfg, close_loop=True)
        if self.max_rounds is not None:
            cfg = replace(cfg, max_rounds=int(self.max_rounds))
        return cfg


def read_sites(path: str | Path) -> list[Site]:
    """Read and check SITES.yaml (docs/formats.md#sites). Paths are relative to the file. Whether a
    site's inputs exist is not checked here: a site with a missing input fails alone when it runs."""
    from scanbot.runconfig import RUN_PRESETS

    path = Path(path)
    if path.is_dir():
        raise ScanbotError(f"{path} is a folder; give the sites file (SITES.yaml)")
    if not path.is_file():
        raise ScanbotError(f"sites file {path} does not exist")
    try:
        doc = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as exc:
        raise ScanbotError(f"sites file {path} is not valid YAML: "
                           f"{(str(exc).splitlines() or [type(exc).__name__])[0]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("sites"), list) or not doc["sites"]:
        raise ScanbotError(f"sites file {path} needs a non-empty list under 'sites:'")
    if doc.get("format", SITES_FORMAT) != SITES_FORMAT:
        raise ScanbotError(f"sites file {path}: format {doc['format']!r} is not {SITES_FORMAT!r}")
    default_preset = doc.get("preset", "default")
    sites, names = [], set()
    for k, entry in enumerate(doc["sites"]):
        where = f"sites file {path}, site {k + 1}"
        if not isinstance(entry, dict):
            raise ScanbotError(f"{where}: expected a mapping with at least name and map")
        unknown = set(entry) - SITE_KEYS
        if unknown:
            raise ScanbotError(f"{where}: unknown key(s) {', '.join(repr(k) for k in sorted(map(str, unknown)))} "
                               f"(known: {', '.join(sorted(SITE_KEYS))})")
        name = str(entry.get("name", ""))
        if not _NAME.match(name):
            raise ScanbotError(f"{where}: name {name!r} must be letters, digits, '_', '-' or '.', "
                               "starting with a letter or digit (it names the site's folder)")
        if name in names:
            raise ScanbotError(f"{where}: the name {name!r} is used twice")
        names.add(name)
        if entry.get("config"):  # a run's config.json: its inputs and every setting, replayed
            from dataclasses import asdict as _asdict

            from scanbot.runconfig import read_run_config
            base, cfg, base_preset = read_run_config(path.parent / str(entry["config"]))
            entry = {"map": base.map, "image": base.image, "scene": base.scene, "world": base.world,
                     "captures": base.captures, "model_path": list(base.model_path), "preset": base_preset or "default",
                     "plan": _asdict(cfg.plan), "capture": _asdict(cfg.capture), "recon": _asdict(cfg.recon),
                     "wall_height_m": cfg.wall_height_m, "close_loop": cfg.close_loop, "max_rounds": cfg.max_rounds,
                     **{k: v for k, v in entry.items() if k != "config"}}
            if isinstance(entry["plan"].get("start_xy_m"), tuple):
                entry["plan"]["start_xy_m"] = list(entry["plan"]["start_xy_m"])
        if not entry.get("map"):
            raise ScanbotError(f"{where} ({name}): 'map:' is required")
        sources = [key for key in ("scene", "world", "captures") if entry.get(key)]
        if len(sources) > 1:
            raise ScanbotError(f"{where} ({name}): give at most one of scene, world and captures")
        preset = entry.get("preset", default_preset)
        if not isinstance(preset, str) or preset not in RUN_PRESETS:
            raise ScanbotError(f"{where} ({name}): preset {preset!r} is not one of {', '.join(RUN_PRESETS)}")

        def rel(key):
            v = entry.get(key)
            return None if not v else str((path.parent / str(v)).resolve())
        folders = entry.get("model_path") or []
        folders = [folders] if isinstance(folders, str) else folders
        if not isinstance(folders, list):
            raise ScanbotError(f"{where} ({name}): model_path must be a folder or a list of folders")
        model_path = tuple(str((path.parent / str(f)).resolve()) for f in folders)
        from scanbot.capture.config import CaptureConfig
        from scanbot.options import coerce
        from scanbot.plan.config import PlanConfig
        from scanbot.recon.config import ReconConfig
        stages = {}
        for key, cls in zip(STAGE_KEYS, (PlanConfig, CaptureConfig, ReconConfig)):
            given = entry.get(key) or {}
            if not isinstance(given, dict):
                raise ScanbotError(f"{where} ({name}): '{key}:' must be a mapping of settings, e.g. "
                                   f"{key}: {{{next(iter(f.name for f in fields(cls)))}: ...}}")
            stages[key] = coerce(cls, given, f"{where} ({name}), {key}")
        wall = entry.get("wall_height_m")
        if not isinstance(entry.get("close_loop", False), bool):
            raise ScanbotError(f"{where} ({name}): close_loop must be true or false")
        site = Site(name, rel("map"), rel("scene"), rel("world"), rel("captures"), preset, model_path, rel("image"),
                    wall_height_m=wall, close_loop=bool(entry.get("close_loop", False)),
                    max_rounds=entry.get("max_rounds"), **stages)
        try:
            site.config()  # every setting checked now, not when the site's turn comes
        except ScanbotError as exc:
            raise ScanbotError(f"{where} ({name}): {exc}") from None
        sites.append(site)
    return sites


def run_site(args) -> dict:
    """One site, a job: its plan-and-scan run folder, in this process. Never raises for the site's own
    failure: returns its status, its exit code, timings and this worker's peak memory."""
    import resource

    from scanbot.pipeline import exit_code_of, plan_and_scan

    site_d, out = args
    site = Site(**site_d)
    run = Path(out) / site.name
    t0 = time.perf_counter()
    row = {"name": site.name, "preset": site.preset, "host": socket.gethostname(), "pid": os.getpid()}
    (run / formats.SITE_ERROR_TXT).unlink(missing_ok=True)  # from an earlier failed try
    try:
        for key in ("map", "image", "scene", "world", "captures"):
            v = getattr(site, key)
            if v and not Path(v).exists():
                raise ScanbotError(f"its {key} {v} does not exist")
        rep = plan_and_scan(Path(site.map), run, site.config(), scene=site.scene and Path(site.scene),
                            world=site.world and Path(site.world), model_path=site.model_path,
                            captures=site.captures and Path(site.captures), image=site.image and Path(site.image),
                            preset=site.preset)
        code = exit_code_of(rep)
        row.update(status="ok", summary=summary_of(rep), exit_code=int(code), outcome=OUTCOMES[code],
                   stages={st["stage"]: st["status"] for st in rep["stages"]})
        if all(st["status"] != "made" for st in rep["stages"]):
            row["resumed"] = "done before"
    except ScanbotError as exc:
        row.update(status="failed", error=str(exc))
    except OSError as exc:  # its folder cannot be written (permissions, a full disk): its own failure
        from scanbot.pipeline import os_error_text
        row.update(status="failed", error=f"its run folder cannot be written: {os_error_text(exc)}")
    except Exception as exc:  # a bug in one site must not stop the batch; the trace is kept for us
        row.update(status="failed", error=f"internal error {type(exc).__name__}: {exc}")
        run.mkdir(parents=True, exist_ok=True)
        formats.write_text(run / formats.SITE_ERROR_TXT, traceback.format_exc())
    row["seconds"] = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    row["worker_peak_mb"] = rss / 1024 if sys.platform != "darwin" else rss / 2**20
    return row


OUTCOMES = {Exit.OK: "met its targets", Exit.COVERAGE: "coverage below its target",
            Exit.REGISTRATION: "registration verdict not clean"}


def summary_of(rep: dict) -> dict:
    """The few numbers of a site's report.json that the index shows."""
    p, r, q = rep.get("plan", {}), rep.get("registration", {}), rep.get("mesh_quality") or {}
    whole = rep.get("mesh_quality_whole_truth") or {}
    v = r.get("verdict", {})
    return {"viewpoints": p.get("n_viewpoints"), "coverage": p.get("coverage"),
            "coverage_target": p.get("coverage_target"),
            "hop_violations": p.get("hop_violations"), "scans_connected": v.get("n_connected"),
            "scans": v.get("n_scans"), "all_connected": v.get("all_connected"),
            "hop_rule_holds": v.get("hop_rule_holds"),
            "ate_rmse_m": (rep.get("poses") or {}).get("ate_rmse_m"), "f_score": q.get("f_score"),
            "share_of_whole_truth": whole.get("reconstructed_share_of_truth"),
            "triangles": (rep.get("mesh_statistics") or {}).get("triangles")}


def run_batch(sites: list[Site], out: str | Path, executor: Executor | None = None,
              progress: Callable[[int, int], None] | None = None) -> dict:
    """Run every site through ``executor`` (default: one at a time), each in a worker process of its
    own, and write batch.json and index.html. A site whose stages are all current is reused stage by
    stage (plan_and_scan); a site that fails, its worker's death included, fails alone. Returns the
    batch document."""
    out = Path(out).resolve()  # workers may run in another folder
    out.mkdir(parents=True, exist_ok=True)
    ex = executor or LocalExecutor(1)
    rows: dict[str, dict] = {}
    t0 = time.perf_counter()
    if progress:
        progress(0, len(sites))
    for i, row in ex.map_isolated(run_site, [(asdict(s), str(out)) for s in sites]):
        if isinstance(row, BaseException):  # the job itself failed: its worker died, or the backend failed it
            row = {"name": sites[i].name, "preset": sites[i].preset, "status": "failed",
                   "error": f"{row} ({type(row).__name__}); its stages made so far are kept: run the same "
                            "command again to resume it"}
        rows[row["name"]] = row
        write_index(out, sites, rows, ex.name)  # after every site, so a stopped batch still has its index
        if progress:
            progress(len(rows), len(sites))
    return write_index(out, sites, rows, ex.name, wall_s=time.perf_counter() - t0)


def write_index(out: Path, sites: list[Site], rows: dict[str, dict], backend: str, wall_s: float | None = None) -> dict:
    ordered = [rows[s.name] for s in sites if s.name in rows]
    doc = {"format": formats.BATCH_FORMAT, "backend": backend, "wall_s": wall_s,
           "n_sites": len(sites), "n_ok": sum(r["status"] == "ok" for r in ordered),
           "n_failed": sum(r["status"] == "failed" for r in ordered), "sites": ordered}
    formats.write_json(out / formats.BATCH_JSON, doc)
    formats.write_text(out / formats.INDEX_HTML, index_html(out, sites, rows, doc))
    return doc


def _fmt(v, spec: str, scale: float | None = None) -> str:
    return "–" if v is None else format(v if scale is None else v * scale, spec)


def index_html(out: Path, sites: list[Site], rows: dict[str, dict], doc: dict) -> str:
    head = ("<tr><th>site</th><th>status</th><th>plan</th><th>viewpoints</th><th>coverage %</th>"
            "<th>scans connected</th><th>hop rule</th><th>ATE cm</th><th>F-score on the surface the scans saw</th>"
            "<th>% of the whole true surface</th><th>triangles</th>"
            "<th>seconds</th></tr>")
    body = []
    for s in sites:
        r = rows.get(s.name)
        e = html.escape
        if r is None:
            body.append(f"<tr><td>{e(s.name)}</td><td>not run yet</td>" + "<td></td>" * 10 + "</tr>")
            continue
        link = f"{e(s.name)}/{formats.RUN_REPORT}/{formats.REPORT_HTML}"
        name = f'<a href="{link}">{e(s.name)}</a>' if r["status"] == "ok" else e(s.name)
        if r["status"] != "ok":
            body.append(f'<tr class="failed"><td>{name}</td><td colspan="11">failed: {e(r.get("error", ""))}</td></tr>')
            continue
        m = r["summary"]
        plan_png = out / s.name / formats.RUN_PLAN / formats.PLAN_PNG
        thumb = (f'<a href="{link}"><img src="{e(s.name)}/{formats.RUN_PLAN}/{formats.PLAN_PNG}" height="90"></a>'
                 if plan_png.is_file() else "")
        status = ("ok" if not r.get("exit_code") else r.get("outcome", "")) + (" (done before)" if r.get("resumed") else "")
        hop = "holds" if m.get("hop_rule_holds") else "broken"
        body.append(
            f"<tr><td>{name}</td><td>{status}</td><td>{thumb}</td><td>{_fmt(m.get('viewpoints'), 'd')}</td>"
            f"<td>{_fmt(m.get('coverage'), '.2f', 100)}</td><td>{m.get('scans_connected')} / {m.get('scans')}</td>"
            f"<td>{hop}</td><td>{_fmt(m.get('ate_rmse_m'), '.2f', 100)}</td><td>{_fmt(m.get('f_score'), '.3f')}</td>"
            f"<td>{_fmt(m.get('share_of_whole_truth'), '.0f', 100)}</td>"
            f"<td>{_fmt(m.get('triangles'), ',d')}</td><td>{_fmt(r.get('seconds'), '.1f')}</td></tr>")
    wall = "" if doc["wall_s"] is None else f", {doc['wall_s']:.0f} s of wall time this run"
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>scanbot batch</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}td:first-child{{text-align:left}}
tr.failed td{{background:#fee;text-align:left}}</style></head><body>
<h1>scanbot batch: {doc['n_ok']} of {doc['n_sites']} sites done, {doc['n_failed']} failed</h1>
<p>backend {html.escape(doc['backend'])}{wall}. Each site links to its report; failed sites say why
(run the same command again to retry them, finished sites are kept).</p>
<table>{head}{''.join(body)}</table></body></html>
"""
