"""The bookkeeping of a run folder: who writes it (a lock), and how each stage was made (its manifest).

**Lock** (``RUN/.scanbot.lock``, JSON: host, pid, started, command). A writer holds it for the whole
run and touches it every ``HEARTBEAT_S``; a second writer is refused with a one-line error (at once on
the same host; after waiting up to ``STALE_S`` for a holder on another host, which may have died). A
lock whose holder is gone is taken over: on this host when its process no longer exists, from another
host when it has not been touched for ``STALE_S``.

**Manifest** (``RUN/<stage>/manifest.json``, docs/formats.md "Stage manifests"): the stage's resolved
config, its inputs with their SHA-256, the scanbot version and its outputs with theirs. A stage is done
only when its manifest matches what it would be made from now and its outputs are still what it
wrote; ``why_stale`` says in words why not. Digests are cached by (size, mtime) in the manifest, so a
check of an unchanged run reads no image twice.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from scanbot import __version__, formats
from scanbot.errors import ScanbotError
from scanbot.owners import STALE_S, owner_alive
from scanbot.owners import host as _host

log = logging.getLogger(__name__)

LOCK_NAME = ".scanbot.lock"
MANIFEST_FORMAT = "scanbot.manifest/1"
HEARTBEAT_S = 20.0
SKIP_OUTPUTS = ("cache", "tiles")
"""Sub-folders of a stage that hold its intermediate files, not its outputs (recon's cloud cache, fusion tiles)."""


# --------------------------------------------------------------------------- digests

def sha256_of(path: Path, known: dict | None = None) -> str:
    """SHA-256 of a file; ``known`` ({"size", "mtime_ns", "sha256"}) is reused when size and mtime match."""
    st = path.stat()
    if known and known.get("size") == st.st_size and known.get("mtime_ns") == st.st_mtime_ns:
        return known["sha256"]
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def describe(path: Path, known: dict | None = None) -> dict:
    st = path.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": sha256_of(path, known)}


def stage_files(folder: Path) -> list[Path]:
    """The output files of a stage folder: everything but its manifest, temporaries and SKIP_OUTPUTS."""
    if not folder.is_dir():
        return []
    out = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if not p.is_file() or rel.parts[0] in SKIP_OUTPUTS or p.name == formats.MANIFEST_JSON or \
                formats.is_temp(p):
            continue
        out.append(p)
    return out


# --------------------------------------------------------------------------- manifests

def wanted(stage: str, config: dict, inputs: dict[str, Path], old: dict | None = None) -> dict:
    """The manifest a stage would have if it were made now from ``inputs`` ({name: file}) with
    ``config`` (outputs still to add). ``old`` is the manifest on disk, for its digest cache."""
    old_in = (old or {}).get("inputs", {})
    desc = {}
    for name, path in inputs.items():
        path = Path(path)
        if not path.is_file():
            raise ScanbotError(f"its input {path} does not exist")
        known = old_in.get(name)
        full = str(path.resolve())
        desc[name] = {"path": full, **describe(path, known if known and known.get("path") == full else None)}
    return {"format": MANIFEST_FORMAT, "stage": stage, "scanbot_version": __version__,
            "config": json.loads(json.dumps(config)), "inputs": desc}


def read_manifest(folder: Path) -> dict | None:
    path = folder / formats.MANIFEST_JSON
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):  # a broken manifest: the stage is made again
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == MANIFEST_FORMAT else None


def _changes(old, new, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _changes(old.get(k), new.get(k), f"{prefix}.{k}" if prefix else str(k))
        return out
    return [] if old == new else [f"{prefix} {json.dumps(old)} -> {json.dumps(new)}"]


def why_stale(folder: Path, want: dict) -> str | None:
    """Why the stage in ``folder`` is not done for the manifest ``want`` (None: it is done)."""
    old = read_manifest(folder)
    if old is None:
        return "not made yet" if not stage_files(folder) else "no manifest (made by an older scanbot, or stopped)"
    if old.get("scanbot_version") != want["scanbot_version"]:
        return f"made by scanbot {old.get('scanbot_version')}, this is {want['scanbot_version']}"
    changed = _changes(old.get("config"), want["config"])
    if changed:
        return "config changed: " + "; ".join(changed[:4]) + (f" (and {len(changed) - 4} more)" if len(changed) > 4 else "")
    old_in, new_in = old.get("inputs", {}), want["inputs"]
    for name in sorted(set(old_in) | set(new_in)):
        a, b = old_in.get(name), new_in.get(name)
        if a is None or b is None:
            return f"input {name} {'added' if a is None else 'removed'}"
        if a["sha256"] != b["sha256"]:  # the content decides: a run folder may be moved, a map copied
            return f"input {name} changed" + (f" (now {b['path']}, was {a['path']})" if a["path"] != b["path"]
                                              else f" ({b['path']})")
    outputs = old.get("outputs", {})
    if not outputs:
        return "its manifest lists no outputs"
    for rel, d in outputs.items():
        p = folder / rel
        if not p.is_file():
            return f"its output {rel} is missing"
        if sha256_of(p, d) != d["sha256"]:
            return f"its output {rel} was changed"
    return None


def write_manifest(folder: Path, want: dict, seconds: float) -> Path:
    """Finish a stage: its manifest with the digests of every output file now in ``folder``."""
    doc = dict(want)
    doc["outputs"] = {str(p.relative_to(folder)): describe(p) for p in stage_files(folder)}
    doc["seconds"] = round(seconds, 3)
    doc["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return formats.write_json(folder / formats.MANIFEST_JSON, doc)


def outputs_of(folder: Path) -> dict[str, Path]:
    """A finished stage's outputs as inputs of the next: {'<stage>/<file>': path}."""
    return {f"{folder.name}/{p.relative_to(folder)}": p for p in stage_files(folder)}


# --------------------------------------------------------------------------- lock

@contextmanager
def locked(run: Path) -> Iterator[Path]:
    """Hold the run folder's lock for the block (see the module docstring)."""
    run.mkdir(parents=True, exist_ok=True)
    path = run / LOCK_NAME
    me = {"host": _host(), "pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
          "command": " ".join(sys.argv[:6])}
    deadline = None
    for _ in range(10_000):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                other = json.loads(path.read_text())
                touched = path.stat().st_mtime
            except (OSError, json.JSONDecodeError, UnicodeDecodeError):
                time.sleep(0.2)  # being written this instant
                continue
            if owner_alive(other.get("host", ""), int(other.get("pid", -1)), touched):
                if other.get("host") != _host():
                    # another host's holder may have died (a task rescheduled by Dask): its heartbeat
                    # stops, and the lock goes stale within STALE_S
                    deadline = deadline or time.time() + STALE_S + HEARTBEAT_S
                    if time.time() < deadline:
                        time.sleep(2.0)
                        continue
                raise ScanbotError(
                    f"run folder {run} is in use by another scanbot (pid {other.get('pid')} on {other.get('host')}, "
                    f"since {other.get('started')}); wait for it to finish, or if that process is gone, delete "
                    f"{path} and run the same command again") from None
            log.warning("run folder %s: taking over the lock of pid %s on %s, which is gone", run,
                        other.get("pid"), other.get("host"))
            path.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        break
    else:
        raise ScanbotError(f"run folder {run}: cannot take the lock {path}")
    stop = threading.Event()

    def beat():
        while not stop.wait(HEARTBEAT_S):
            try:
                os.utime(path)
            except OSError:
                return
    t = threading.Thread(target=beat, daemon=True, name="scanbot-lock")
    t.start()
    try:
        yield path
    finally:
        stop.set()
        try:
            if json.loads(path.read_text()).get("pid") == me["pid"]:
                path.unlink()
        except (OSError, json.JSONDecodeError):
            pass
