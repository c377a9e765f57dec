"""Progress of a long run: sessions done / total, frames/s, ETA -- log lines (``DIR/run.log``,
``-v`` on the console) and, on a terminal, two ``tqdm`` bars (sessions; IK motion frames,
which move within a batch)."""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any, TextIO

from tqdm import tqdm
from tqdm.contrib.logging import _TqdmLoggingHandler

__all__ = ["Progress", "format_seconds"]

_LOG = logging.getLogger("pipeline.archive")


def format_seconds(s: float) -> str:
    """``3725`` -> ``1h02m05s``; ``--`` when unknown."""
    if not math.isfinite(s) or s < 0:
        return "--"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}h{m:02d}m{sec:02d}s" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


def _columns(stream: TextIO) -> int:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):  # not a real file (a test's StringIO)
        return 0


class Progress:
    """Counts sessions and IK frames; logs a line at most every ``every`` seconds.

    **ETA from frames**: sessions are committed a batch at a time, so sessions done
    says little about the work done (the first commit of a batch of 8 comes when
    all 8 are solved).  The work is counted in motion frames instead: frames done
    (:meth:`add_frames`, as the IK finishes them) against an estimate of all frames,
    ``frames of the finished sessions + bytes of the others x frames per byte of the
    finished ones`` (``sizes``: the motion-trial bytes of every session to do, known
    before anything is read); ETA = elapsed / frames done x frames left.  Without
    sizes, remaining sessions x mean time per finished session.

    ``bar``: ``True`` / ``False``, or ``None`` = when ``stream`` is a terminal.  The bars are
    ``tqdm``'s (sessions with the failed count; frames against the estimate above, which
    tqdm turns into rate and ETA); while they are shown, console log lines are written
    above them (``tqdm.contrib.logging``) instead of tearing them.  :meth:`add_frames` may
    be called from another thread (the Dask client's event loop).
    """

    def __init__(
        self,
        total: int,
        *,
        every: float = 10.0,
        bar: bool | None = False,
        stream: TextIO | None = None,
        sizes: Sequence[int] | None = None,
    ) -> None:
        self.total = total
        self.done = 0
        self.failed = 0
        self.frames = 0
        self.every = every
        self.stream = stream or sys.stderr
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.bar = bool(tty if bar is None else bar and tty) and total > 0
        self.bytes_total = None if sizes is None else int(sum(max(int(b), 0) for b in sizes))
        self.bytes_done = 0
        self.frames_committed = 0
        self.t0 = time.perf_counter()
        self._last_log = -float("inf")
        self._lock = threading.Lock()
        self._bars: list[Any] = []
        self._swapped: list[tuple[logging.Handler, logging.Handler]] = []
        if self.bar:
            self._redirect_console()
            common: dict[str, Any] = {"file": self.stream, "leave": True, "mininterval": 0.2}
            if _columns(self.stream) > 0:
                common["dynamic_ncols"] = True  # follows a resized terminal
            else:  # a terminal that reports no size (a pty without one): tqdm would draw nothing
                common.update(ncols=100, nrows=24)
            self._bars = [
                tqdm(total=total, desc="sessions", unit="session", position=0, **common),
                tqdm(total=None, desc="IK frames", unit="frame", position=1, **common),
            ]

    def _redirect_console(self) -> None:
        """Console log handlers of the root logger write through ``tqdm.write`` while the bars
        are shown (same level, formatter and filters: the console shows what it showed)."""
        root = logging.getLogger()
        for h in list(root.handlers):
            if type(h) is logging.StreamHandler and h.stream in (sys.stdout, sys.stderr):
                t = _TqdmLoggingHandler(tqdm)
                t.stream = h.stream
                t.setLevel(h.level)
                t.setFormatter(h.formatter)
                t.filters = list(h.filters)
                root.removeHandler(h)
                root.addHandler(t)
                self._swapped.append((h, t))

    def frames_total(self) -> float:
        """Estimated motion frames of the whole run (NaN while unknown)."""
        if self.bytes_total is None or self.bytes_done <= 0:
            return float("nan")
        per_byte = self.frames_committed / self.bytes_done
        return self.frames_committed + max(self.bytes_total - self.bytes_done, 0) * per_byte

    def eta(self) -> float:
        """Seconds left (NaN while unknown), see the class docstring."""
        el = time.perf_counter() - self.t0
        if self.done >= self.total:
            return 0.0
        if self.bytes_total is None or self.bytes_done <= 0 or self.frames <= 0:
            return el / self.done * (self.total - self.done) if self.done else float("nan")
        return el / self.frames * max(self.frames_total() - self.frames, 0.0)

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        fps = self.frames / el if el > 0 else 0.0
        return (
            f"{self.done}/{self.total} sessions ({self.failed} failed), {self.frames} frames, "
            f"{fps:.0f} frames/s, elapsed {format_seconds(el)}, ETA {format_seconds(self.eta())}"
        )

    def add_frames(self, n: int) -> None:
        n = max(int(n), 0)
        with self._lock:
            self.frames += n
            if self._bars and n:
                self._bars[1].update(n)

    def session_finished(self, failed: bool, *, frames: int = 0, size: int = 0) -> None:
        """One session committed: its motion ``frames`` and motion-file bytes ``size``."""
        with self._lock:
            self.done += 1
            self.failed += bool(failed)
            self.frames_committed += max(int(frames), 0)
            self.bytes_done += max(int(size), 0)
            if self._bars:
                sessions, fr = self._bars
                sessions.set_postfix_str(f"{self.failed} failed", refresh=False)
                sessions.update(1)
                est = self.frames_total()
                if math.isfinite(est):
                    fr.total = max(int(round(est)), fr.n)
                    fr.refresh()
        now = time.perf_counter()
        if now - self._last_log >= self.every or self.done == self.total:
            self._last_log = now
            _LOG.info("progress: %s", self.line())

    def close(self) -> None:
        with self._lock:
            for b in self._bars:
                b.close()
            self._bars = []
        root = logging.getLogger()
        for h, t in self._swapped:
            root.removeHandler(t)
            root.addHandler(h)
        self._swapped = []
