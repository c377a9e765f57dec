"""The output folder's lock: one writer at a time (``mocap run`` and ``mocap qc``).

``DIR/.lock`` is held with ``flock`` (exclusive, non-blocking) for as long as a run or a
QC writes into ``DIR``; the kernel drops it when the process ends, however it ends, so
a killed run never leaves a stale lock.  A second writer is refused with
:class:`OutputFolderBusy` (exit status :data:`EXIT_BUSY` from the command line: "try
later", distinct from 1 "ran, with failures"); a folder that cannot be written at all
(read-only mount, permissions) with :class:`OutputNotWritable` (exit status 2, as for
other unusable arguments).  While holding the lock, :func:`lock_output` also removes
the temp files a killed writer left at the top of ``DIR`` and in ``DIR/qc``.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from ..core.atomic import clean_temp_files, output_error
from ..core.errors import OutputError, SessionError

__all__ = ["lock_output", "OutputFolderBusy", "OutputNotWritable", "EXIT_BUSY", "LOCK_FILE"]

LOCK_FILE = ".lock"
#: exit status when another process holds the lock: EX_TEMPFAIL of BSD sysexits.h
#: ("temporary failure, the user is invited to retry later")
EXIT_BUSY = 75
_QC_DIR = "qc"


class OutputFolderBusy(SessionError):
    """Another ``mocap run`` / ``mocap qc`` is writing to the output folder."""


class OutputNotWritable(OutputError):
    """The output folder cannot be created or written (read-only, permissions)."""


def _not_writable(e: OSError, out: Path, what: str) -> OutputNotWritable:
    err = output_error(e, what)
    return OutputNotWritable(err.message, path=out, fix=err.fix)


@contextlib.contextmanager
def lock_output(out: str | Path, *, create: bool = True) -> Iterator[Path]:
    """Hold ``out/.lock`` (creating ``out`` when ``create``) and clean stale temp files.

    Raises :class:`OutputFolderBusy` when another process holds it and
    :class:`OutputNotWritable` when the folder cannot be written.
    """
    out = Path(out)
    try:
        if create:
            out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK_FILE, os.O_CREAT | os.O_RDWR, 0o644)
    except OSError as e:
        raise _not_writable(e, out, "opening the output folder's lock file") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputFolderBusy(
                    "another `mocap run` or `mocap qc` is writing to this folder",
                    path=out,
                    fix="wait for it to finish (then run again: finished sessions are kept), "
                    "or choose another --out",
                ) from None
            raise _not_writable(e, out, "locking the output folder") from None
        try:
            clean_temp_files(out)
            clean_temp_files(out / _QC_DIR)
        except OSError as e:
            raise _not_writable(e, out, "removing temp files of an interrupted run") from None
        yield out
    finally:
        os.close(fd)
