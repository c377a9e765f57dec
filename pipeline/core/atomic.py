"""Crash-safe file output, the one helper every writer of the package uses.

:func:`atomic_write` calls the writer on a temp name in the same folder, flushes
the temp file to disk (``fsync``), then renames it over the target with
``os.replace``.  A reader (or a resumed run) therefore sees either the old file or
the complete new one, never a truncated file under a final name -- not even after
a power cut: without the fsync a file system may commit the rename before the data
(the zero-length-file problem of delayed allocation), and a resume would trust a
file whose manifest record says "done".  The fsync is always done (measured: ~4 ms
per file on this machine, a few seconds per 1000 sessions); directory entries are
not fsynced one by one -- the manifest append after each session is.
``os.replace`` is atomic on POSIX and Windows when source and target are on the
same file system, which a temp name in the same folder guarantees.  Whatever goes
wrong (the writer raises, the disk is full, Ctrl-C), the temp file is removed and
the previous target is left as it was.

:func:`staging_folder` / :func:`commit_folder` do the same for a whole
session folder: everything is written into ``.staging/<owner>/<name>-<n>`` under
the output folder, and the finished folder replaces the old one with two renames
(old -> ``<staged>-old``, new -> final).

**Owners.**  ``<owner>`` is ``<pid>-<random>``, one per process (the main process and
every worker), holding ``owner.lock`` with ``flock`` for as long as the process lives.
:func:`clean_staging` removes the folders of owners that are gone (their lock can be
taken: the kernel drops a dead process's locks, whatever killed it) and never touches a
live owner's folder -- e.g. a worker of a killed run still finishing its batch -- so a
resume can neither delete what a live process is writing nor reuse it.  This
process's own folder is emptied (the caller holds the output folder's run lock, so
nothing of this process is being written there).

Names: a temp name adds ~30 bytes to its target's; a target name near the 255-byte
file-system limit gets a hashed temp name instead (:data:`_MAX_NAME`).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import itertools
import logging
import os
import re
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path

from .errors import OutputError

__all__ = [
    "atomic_write_text",
    "atomic_write_bytes",
    "atomic_write",
    "STAGING",
    "staging_folder",
    "commit_folder",
    "clean_staging",
    "release_staging",
    "detach_staging",
    "clean_temp_files",
    "TEMP_PATTERN",
    "output_error",
]

STAGING = ".staging"
OWNER_LOCK = "owner.lock"
_COUNTER = itertools.count()
_LOG = logging.getLogger(__name__)
#: longest file name (bytes) left as the stem of a temp name; longer ones are hashed
_MAX_NAME = 200
#: temp names written by :func:`atomic_write` (``.<stem>.tmp-<pid>-<n><suffix>``)
TEMP_PATTERN = re.compile(r"^\..*\.tmp-\d+-\d+")
#: (pid, staging root) -> (owner folder, lock fd) of this process
_OWNERS: dict[tuple[int, str], tuple[Path, int]] = {}


def _tmp_name(path: Path) -> Path:
    # keep the suffix: some writers check it (.osim, .toml)
    stem = path.stem
    if len(path.name.encode("utf-8")) > _MAX_NAME:
        stem = hashlib.sha256(path.name.encode("utf-8")).hexdigest()[:16]
    return path.with_name(f".{stem}.tmp-{os.getpid()}-{next(_COUNTER)}{path.suffix}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)``, fsync it and rename it to ``path``; returns ``path``.

    ``write`` may be any writer taking a path (``df.to_csv``, a model writer ...).  The
    folder must exist (a mistyped output path is an error, not a new folder).  On any
    exception the temp file is removed and ``path`` is untouched; the exception propagates.
    """
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except OSError as e:  # name the file being written, not its temp name
        if e.filename is None or str(e.filename) == str(tmp):
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    finally:
        # after a successful replace the temp name no longer exists
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """:func:`atomic_write` of ``data``."""
    return atomic_write(path, lambda p: Path(p).write_bytes(data))


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write` of ``text`` as UTF-8, line ends as given (no newline translation)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _owner(root: Path) -> Path:
    """This process's owner folder under the staging ``root`` (created and locked once)."""
    key = (os.getpid(), str(root))
    hit = _OWNERS.get(key)
    if hit is not None and hit[0].is_dir():
        return hit[0]
    root.mkdir(parents=True, exist_ok=True)
    folder = root / f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    folder.mkdir()
    fd = os.open(folder / OWNER_LOCK, os.O_CREAT | os.O_RDWR, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)  # released by the kernel when this process ends
    _OWNERS[key] = (folder, fd)
    return folder


def staging_folder(out_dir: str | Path, name: str) -> Path:
    """A fresh, empty folder ``out_dir/.staging/<owner>/<name>-<n>`` to write a session into."""
    folder = _owner(Path(out_dir) / STAGING) / f"{name}-{next(_COUNTER)}"
    folder.mkdir()
    return folder


def commit_folder(staged: str | Path, final: str | Path) -> Path:
    """Replace ``final`` by the complete folder ``staged`` (same file system).

    Between the two renames ``final`` does not exist for a moment; a resume
    treats a missing folder as not done, so no half state is ever trusted.
    """
    staged, final = Path(staged), Path(final)
    old = None
    if final.exists() or final.is_symlink():
        old = staged.with_name(staged.name + "-old")
        os.replace(final, old)
    os.replace(staged, final)
    if old is not None:
        _remove(old)
    return final


def _remove(p: Path) -> None:
    shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()


def _owner_is_dead(folder: Path) -> bool:
    """Whether the process owning ``folder`` is gone (its lock can be taken)."""
    lock = folder / OWNER_LOCK
    if not lock.is_file():  # not an owner folder (older layout ``<name>-<pid>-<n>``)
        m = re.search(r"-(\d+)-\d+$", folder.name)
        return m is None or not _pid_alive(int(m.group(1)))
    fd = os.open(lock, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise
    finally:
        os.close(fd)  # also drops the lock just taken
    return True


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def clean_staging(out_dir: str | Path) -> int:
    """Remove what dead processes left in ``out_dir/.staging`` and empty this process's own
    folder; live owners' folders are left alone (module docstring).  Returns the number of
    folders removed."""
    root = Path(out_dir) / STAGING
    if not root.is_dir():
        return 0
    own = _OWNERS.get((os.getpid(), str(root)))
    n = 0
    for p in sorted(root.iterdir()):
        if own is not None and p == own[0]:
            for q in sorted(p.iterdir()):
                if q.name != OWNER_LOCK:
                    _remove(q)
                    n += 1
        elif not p.is_dir() or p.is_symlink() or _owner_is_dead(p):
            _remove(p)
            n += 1
        else:
            _LOG.warning("%s: staging folder of a live process left alone", p)
    return n


def release_staging(out_dir: str | Path) -> None:
    """End of a run: drop this process's owner folder if it holds nothing but its lock, then
    ``.staging`` itself when it is empty (whatever is left is for :func:`clean_staging`)."""
    root = Path(out_dir) / STAGING
    own = _OWNERS.get((os.getpid(), str(root)))
    if own is not None:
        folder, fd = own
        if not [q for q in folder.iterdir() if q.name != OWNER_LOCK]:
            del _OWNERS[(os.getpid(), str(root))]
            shutil.rmtree(folder, ignore_errors=True)
            os.close(fd)
    try:
        root.rmdir()  # only when empty
    except OSError:
        pass


def detach_staging(out_dir: str | Path) -> None:
    """Hand this process's owner folder under ``out_dir/.staging`` over to whoever commits it:
    its lock is dropped (not the folder), so a long-lived process (a Dask worker serving
    many runs) does not pin it after its task.  Only a run holding ``DIR/.lock`` cleans
    staging, so the folders stay until that run commits them or, if it died, the next run
    removes them; the next :func:`staging_folder` call here starts a fresh owner folder."""
    own = _OWNERS.pop((os.getpid(), str(Path(out_dir) / STAGING)), None)
    if own is not None:
        os.close(own[1])


def clean_temp_files(folder: str | Path) -> int:
    """Remove :func:`atomic_write` temp files a killed process left in ``folder`` (not
    recursive).  Only call it while holding the folder's run lock: a live writer's temp
    file looks the same.  Returns the count."""
    n = 0
    try:
        entries = sorted(Path(folder).iterdir())
    except FileNotFoundError:
        return 0
    for p in entries:
        if TEMP_PATTERN.match(p.name) and (p.is_file() or p.is_symlink()):
            p.unlink(missing_ok=True)
            n += 1
    return n


#: errno -> (what happened, how to fix it) for errors while writing outputs
_OS_REASONS = {
    errno.ENOSPC: ("disk full", "free space on that disk (or choose another --out), then run again"),
    errno.EDQUOT: ("disk quota exceeded", "free space or raise the quota, then run again"),
    errno.EROFS: ("read-only file system", "choose a writable --out"),
    errno.EACCES: ("permission denied", "make the folder writable for this user or choose another --out"),
    errno.EPERM: (
        "operation not permitted",
        "make the folder writable for this user or choose another --out",
    ),
    errno.ENAMETOOLONG: ("file name too long", "use shorter folder or file names (or a shorter --out)"),
    errno.EMFILE: ("too many open files", "raise the open-file limit (ulimit -n) or lower --jobs"),
    errno.EIO: ("input/output error", "check the disk or network share holding --out"),
}


def output_error(e: OSError, doing: str = "writing") -> OutputError:
    """An :class:`OutputError` for ``e`` raised while ``doing`` (e.g. "writing"): says what
    happened in words (``disk full``) and how to fix it, names the file."""
    what, fix = _OS_REASONS.get(e.errno or 0, (e.strerror or type(e).__name__, "check the output folder"))
    path = e.filename if e.filename is not None else None
    return OutputError(f"{what} while {doing} ({e.strerror or e})", path=path, fix=fix)
