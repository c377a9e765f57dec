"""Find the session folders under one or more archive roots.

A folder is a **session candidate** when it directly holds a trial file
(``[session] extensions``) or a ``session.toml``.  Each candidate goes through
:func:`pipeline.io.session.discover_session`; one that cannot be assembled
(no or several static trials, a bad ``session.toml`` ...) is returned as a
failed session with its error -- never raised -- so the run reports it.

Walk: depth first, entries sorted by name (byte order of the names, not
locale), hidden folders (``.*``) skipped, symlinked folders followed once
(by real path), the output folder and everything under it skipped.

Names (the output sub-folder of each session): the path relative to its root
with ``__`` between the parts (``2015/P001`` -> ``2015__P001``; a root that is
itself a session takes its own folder name), made file-name safe.  Names that
collide case-insensitively (two roots holding ``S01``) are prefixed with
their root's folder name; any collision left gets ``_2``, ``_3`` ... in walk
order.  ``qc`` is reserved for the QC tables.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..core.config import Config
from ..core.errors import ConfigError, PipelineError, SessionError
from ..io.ik_files import safe_stem, unique_stems
from ..io.session import SESSION_FILE, Session, discover_session

__all__ = ["FoundSession", "discover_archive", "RESERVED_NAMES"]

_LOG = logging.getLogger(__name__)
#: names a session folder may not take inside the output folder
RESERVED_NAMES = ("qc", "report.html", "manifest.jsonl", "run.log")


@dataclass(frozen=True)
class FoundSession:
    """One session folder of the archive: assembled (``session``) or not (``error``)."""

    name: str
    folder: Path
    root: Path
    session: Session | None
    error: PipelineError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def input_files(self) -> tuple[Path, ...]:
        """Every file the session's results depend on (what the fingerprint covers).

        For a folder that could not be assembled: its visible files, so that
        fixing it (renaming a static, adding session.toml) changes the fingerprint.
        """
        if self.session is not None:
            s = self.session
            files = [s.static, *s.motions, s.import_variables, s.personal, s.vsk, s.settings]
            return tuple(dict.fromkeys(Path(p) for p in files if p is not None))
        try:
            return tuple(
                sorted(
                    (p for p in self.folder.iterdir() if p.is_file() and not p.name.startswith(".")),
                    key=lambda p: p.name,
                )
            )
        except OSError:
            return ()


def _is_candidate(folder: Path, exts: set[str]) -> bool:
    try:
        with os.scandir(folder) as it:
            for e in it:
                if e.name.startswith("."):
                    continue
                low = e.name.casefold()
                if (low == SESSION_FILE or os.path.splitext(low)[1] in exts) and e.is_file():
                    return True
    except OSError as e:
        _LOG.warning("%s: cannot list folder: %s", folder, e.strerror)
    return False


def _walk(root: Path, out: Path | None, exts: set[str]) -> list[Path]:
    found: list[Path] = []
    seen: set[str] = set()
    stack = [root]
    while stack:
        folder = stack.pop()
        real = os.path.realpath(folder)
        if real in seen:
            continue
        seen.add(real)
        if out is not None and (real == str(out) or real.startswith(str(out) + os.sep)):
            continue
        if _is_candidate(folder, exts):
            found.append(folder)
        try:
            subs = sorted(
                (Path(e.path) for e in os.scandir(folder) if not e.name.startswith(".") and e.is_dir()),
                key=lambda p: p.name,
            )
        except OSError as e:
            _LOG.warning("%s: cannot list folder: %s", folder, e.strerror)
            continue
        stack.extend(reversed(subs))  # depth first, in name order
    return found


def _names(found: Sequence[tuple[Path, Path]]) -> list[str]:
    """Unique output names for ``(root, folder)`` pairs (module docstring)."""

    def base(root: Path, folder: Path) -> str:
        rel = folder.relative_to(root).parts
        return "__".join(safe_stem(p) for p in rel) if rel else safe_stem(root.name or "session")

    bases = [base(r, f) for r, f in found]
    low = [b.casefold() for b in bases]
    clash = {b for b in low if low.count(b) > 1 or b in RESERVED_NAMES}
    named = [
        (None, f"{safe_stem(r.name or 'root')}__{b}" if b.casefold() in clash else b)
        for (r, _), b in zip(found, bases)
    ]
    return unique_stems(named, taken=RESERVED_NAMES)


def discover_archive(
    roots: Sequence[str | Path], config: Config, *, out: str | Path | None = None
) -> list[FoundSession]:
    """Every session folder under ``roots`` in a deterministic order (see the module docstring).

    Raises :class:`SessionError` only for a root that is not a folder.
    """
    exts = {e.casefold() for e in config["session"]["extensions"]}
    out_real = Path(os.path.realpath(out)) if out is not None else None
    pairs: list[tuple[Path, Path]] = []
    for r in roots:
        root = Path(os.path.abspath(r))
        if not root.is_dir():
            raise SessionError("archive root is not a folder", path=root, fix="pass existing folders")
        pairs += [(root, f) for f in _walk(root, out_real, exts)]
    # the same folder reached from two roots (nested roots) is one session
    unique: dict[str, tuple[Path, Path]] = {}
    for root, f in pairs:
        unique.setdefault(os.path.realpath(f), (root, f))
    pairs = list(unique.values())
    out_list = []
    for (root, folder), name in zip(pairs, _names(pairs)):
        try:
            out_list.append(FoundSession(name, folder, root, discover_session(folder, config)))
        except (SessionError, ConfigError) as e:
            out_list.append(FoundSession(name, folder, root, None, e))
    return out_list
