"""Progress of a long run: sessions done / total, frames/s, ETA (log line and optional TTY bar)."""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from typing import TextIO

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


class Progress:
    """Counts sessions and IK frames; logs a line at most every ``every`` seconds.

    **ETA from frames**: sessions are committed a batch at a time, so sessions done
    says little about the work done (the first commit of a batch of 8 comes when
    all 8 are solved).  The work is counted in motion frames instead: frames done
    (:meth:`add_frames`, as the IK finishes them) against an estimate of all frames,
    ``frames of the finished sessions + bytes of the others x frames per byte of the
    finished ones`` (``sizes``: the motion-trial bytes of every session to do, known
    before anything is read); ETA = elapsed / frames done x frames left.  Without
    sizes, remaining sessions x mean time per finished session.  With ``bar`` and a
    TTY, a one-line bar on ``stream`` is redrawn as IK frames finish.
    """

    def __init__(
        self,
        total: int,
        *,
        every: float = 10.0,
        bar: bool = False,
        stream: TextIO | None = None,
        sizes: Sequence[int] | None = None,
    ) -> None:
        self.total = total
        self.done = 0
        self.failed = 0
        self.frames = 0
        self.every = every
        self.stream = stream or sys.stderr
        self.bar = bar and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.bytes_total = None if sizes is None else int(sum(max(int(b), 0) for b in sizes))
        self.bytes_done = 0
        self.frames_committed = 0
        self.t0 = time.perf_counter()
        self._last_log = -float("inf")
        self._last_bar = -float("inf")

    def eta(self) -> float:
        """Seconds left (NaN while unknown), see the class docstring."""
        el = time.perf_counter() - self.t0
        if self.done >= self.total:
            return 0.0
        if self.bytes_total is None or self.bytes_done <= 0 or self.frames <= 0:
            return el / self.done * (self.total - self.done) if self.done else float("nan")
        per_byte = self.frames_committed / self.bytes_done
        total = self.frames_committed + max(self.bytes_total - self.bytes_done, 0) * per_byte
        return el / self.frames * max(total - self.frames, 0.0)

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        fps = self.frames / el if el > 0 else 0.0
        return (
            f"{self.done}/{self.total} sessions ({self.failed} failed), {self.frames} frames, "
            f"{fps:.0f} frames/s, elapsed {format_seconds(el)}, ETA {format_seconds(self.eta())}"
        )

    def add_frames(self, n: int) -> None:
        self.frames += max(int(n), 0)
        self._draw()

    def session_finished(self, failed: bool, *, frames: int = 0, size: int = 0) -> None:
        """One session committed: its motion ``frames`` and motion-file bytes ``size``."""
        self.done += 1
        self.failed += bool(failed)
        self.frames_committed += max(int(frames), 0)
        self.bytes_done += max(int(size), 0)
        now = time.perf_counter()
        if now - self._last_log >= self.every or self.done == self.total:
            self._last_log = now
            if self.bar:
                self._clear()
            _LOG.info("progress: %s", self.line())
        self._draw(force=True)

    def _clear(self) -> None:
        self.stream.write("\r\033[K")
        self.stream.flush()

    def _draw(self, force: bool = False) -> None:
        if not self.bar:
            return
        now = time.perf_counter()
        if not force and now - self._last_bar < 0.2:
            return
        self._last_bar = now
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self.line()}\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.bar:
            self.stream.write("\n")
            self.stream.flush()
