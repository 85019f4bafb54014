"""Who writes a file: this host's name, whether a process lives, and whether the writer of a lock or
a temporary file (its host, pid and last touch) may still be writing it. The run folder's lock
(runfolder.py) and the sweep of temporary files (formats.sweep_temps) both ask this."""

from __future__ import annotations

import os
import socket
import time

STALE_S = 120.0
"""A lock (or a temporary file) of another host that has not been touched for this long has no live owner."""


def host() -> str:
    return socket.gethostname()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def owner_alive(host_name: str, pid: int, touched: float) -> bool:
    """Whether a lock or temporary file of (host, pid), last touched at ``touched``, may still be written."""
    if host_name == host():
        return pid_alive(pid)
    return time.time() - touched < STALE_S
