"""Worker processes that die with their parent, whatever engine started them.

A worker (``mocap run --jobs N``, or a Dask worker of the scale-out engine) that
outlives the run that started it keeps hundreds of MB, keeps appending to
``run.log`` and keeps writing into ``DIR/.staging`` while the next run resumes.
Nothing in the parent can prevent that when the parent is killed with SIGKILL, so
the worker binds itself to its parent when it starts (:func:`bind_to_parent`, call it
first thing in the worker's initializer, e.g. ``ProcessPoolExecutor(initializer=...)``
or a Dask worker setup callback, as ``pipeline.archive.cluster.bind_worker`` does):

1. **Linux**: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` through ``ctypes``: the kernel kills
   the worker the moment its parent ends, however it ends (SIGKILL, SIGTERM, a crash).
   Set after ``exec``, so it survives the ``spawn`` start method; checked against a race
   (the parent dying before the call) by comparing ``getppid()`` afterwards.
2. **Everywhere** (the portable fallback, and on Linux the second line when the parent
   pid is not the direct parent, e.g. a Dask nanny between them): a daemon thread that
   polls every ``interval`` seconds whether the parent is still there -- re-parented
   (``getppid()`` changed) or, for an explicit pid, no longer alive (with the process
   start time compared on Linux, so a reused pid does not fool it) -- and kills its own
   process (SIGKILL, the same as 1.) when it is not.

What a killed worker leaves (a half-written staging folder) is cleaned by the next run
(:func:`pipeline.core.atomic.clean_staging`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import signal
import sys
import threading
import time

__all__ = ["bind_to_parent", "parent_alive"]

_LOG = logging.getLogger(__name__)
#: <linux/prctl.h>
_PR_SET_PDEATHSIG = 1
_started: set[int] = set()


def _start_time(pid: int) -> str | None:
    """Linux: the process start time (clock ticks since boot, /proc/<pid>/stat field 22)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode("ascii", "replace")
    except OSError:
        return None
    # the command name (field 2) is in parentheses and may contain spaces
    return stat.rsplit(")", 1)[-1].split()[19]


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:  # Windows: os.kill(pid, 0) is not a probe
        return True
    return True


def parent_alive(parent_pid: int, direct: bool, start: str | None = None) -> bool:
    """Whether the parent ``parent_pid`` still runs (``direct``: it is our parent process;
    ``start``: its :func:`_start_time` when we bound to it)."""
    if direct and os.getppid() != parent_pid:
        return False  # re-parented to init or a subreaper: the parent is gone
    if not direct:
        if not _pid_exists(parent_pid):
            return False
        if start is not None and _start_time(parent_pid) not in (None, start):
            return False  # the pid was reused by another process
    return True


def _pdeathsig() -> bool:
    """Ask the Linux kernel to SIGKILL this process when its parent ends."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no libc prctl: the watchdog covers it
        return False


def _die() -> None:
    if hasattr(signal, "SIGKILL"):
        os.kill(os.getpid(), signal.SIGKILL)
    os._exit(1)  # Windows


def _watch(parent_pid: int, direct: bool, start: str | None, interval: float) -> None:
    while True:
        time.sleep(interval)
        if not parent_alive(parent_pid, direct, start):
            _die()


def bind_to_parent(parent_pid: int | None = None, *, interval: float = 1.0) -> None:
    """Make this process die when its parent (``parent_pid``, default the direct parent)
    ends: the Linux parent-death signal plus a watchdog thread (module docstring).

    Idempotent per process.  Returns at once; a parent already gone kills us here.
    """
    pid = os.getpid()
    if pid in _started:
        return
    direct = parent_pid is None or parent_pid == os.getppid()
    ppid = os.getppid() if parent_pid is None else parent_pid
    start = _start_time(ppid)
    if direct:
        _pdeathsig()
    if not parent_alive(ppid, direct, start):
        _die()
    _started.add(pid)
    threading.Thread(
        target=_watch, args=(ppid, direct, start, interval), name="mocap-lifeline", daemon=True
    ).start()
