"""What every trial reader shares: bytes in, size limits, notes, and the final :class:`Trial`.

The format modules (:mod:`.trc`, :mod:`.trb`, :mod:`.c3d`) import these
helpers and :mod:`.readers` imports the format modules, so the import graph
is a DAG: ``trial <- reader_base <- trc/trb/c3d_guard <- c3d <- readers``.

Two rules hold for every reader:

* **nothing is lost** -- duplicate labels keep every column
  (:func:`disambiguate`: ``RKNE``, ``RKNE#2``), the keyword going to the
  column with data;
* **never silently wrong** -- every inference or repair is a sentence in
  ``Trial.warnings`` and, where later QC may act on it, a :class:`Finding`
  with a stable code in ``Trial.findings`` (:class:`ReadNotes` collects both).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import UnreadableTrialError
from ..core.vocabulary import default_vocabulary
from .events import Event
from .trial import Finding, Trial

__all__ = [
    "ReadNotes",
    "read_bytes",
    "check_cells",
    "finish_trial",
    "duplicates",
    "disambiguate",
    "DUPLICATE_SEPARATOR",
]

# one logger for all readers (its name predates this module; tests and the CLI configure it)
log = logging.getLogger("pipeline.io.readers")

#: ``RKNE``, ``RKNE#2``, ``RKNE#3``: the suffix a repeated label gets
DUPLICATE_SEPARATOR = "#"


class ReadNotes(list):
    """The human warnings of one read (a ``list[str]``) plus the :class:`Finding` objects.

    ``notes.append(msg)`` records a warning only; ``notes.find(code, msg,
    **details)`` records the warning and a finding with that stable code.
    """

    def __init__(self, items: Sequence[str] = ()) -> None:
        super().__init__(items)
        self.findings: list[Finding] = []

    def find(self, code: str, message: str, **details: Any) -> None:
        self.append(message)
        self.findings.append(Finding(code, message, details))


def read_bytes(path: Path, *, limit: int | None = None) -> bytes:
    """The file's bytes (at most ``limit``); a missing, unreadable or empty file raises."""
    try:
        with open(path, "rb") as f:
            data = f.read() if limit is None else f.read(limit)
    except FileNotFoundError:
        raise UnreadableTrialError(
            "file not found", path=path, fix="check the path and the file name"
        ) from None
    except IsADirectoryError:
        raise UnreadableTrialError(
            "is a directory, not a trial file", path=path, fix="pass the .trc/.trb/.c3d file inside it"
        ) from None
    except OSError as e:
        raise UnreadableTrialError(
            f"cannot open the file: {e.strerror or e}", path=path, fix="check the file permissions"
        ) from None
    if not data:
        raise UnreadableTrialError(
            "empty file (0 bytes)", path=path, fix="re-export the trial; the file was not written"
        )
    return data


def check_cells(path: Path, n_frames: int, n_markers: int, file_size: int, *, per_byte: float = 16) -> None:
    """Refuse an output of ``n_frames * n_markers`` samples out of proportion to the file.

    Every reader calls this before allocating ``(F, M, 3)`` so that a corrupt
    count cannot ask for gigabytes: at most ``per_byte`` samples per byte of
    input (or 4 M samples for small files) -- real files use 1-30 bytes per
    sample, binary formats at least 8.
    """
    cells = int(n_frames) * int(n_markers)
    if cells > max(1 << 22, per_byte * int(file_size)):
        raise UnreadableTrialError(
            f"declares {n_frames} frames x {n_markers} markers, far more samples than a "
            f"{file_size}-byte file can hold (corrupt header?)",
            path=path,
            fix="re-export the trial from the capture software",
        )


def duplicates(names: Sequence[str]) -> list[str]:
    """Names that occur more than once, in first-seen order."""
    seen: set[str] = set()
    dup: list[str] = []
    for n in names:
        if n in seen and n not in dup:
            dup.append(n)
        seen.add(n)
    return dup


def disambiguate(
    names: Sequence[str], keep: Mapping[str, int] | None = None
) -> tuple[list[str], dict[str, list[int]]]:
    """Unique names for every column: a repeated ``RKNE`` becomes ``RKNE``, ``RKNE#2``, ``RKNE#3``.

    ``keep`` maps a repeated label to the column that keeps the bare name
    (default: its first column); the others are numbered from 2 in file
    order.  Returns the new names and ``{label: [column, ...]}`` for every
    repeated label (columns in file order).  A generated name never collides
    with a name already in the file (``RKNE#2`` present -> ``RKNE#3``).
    """
    names = list(names)
    dup = duplicates(names)
    if not dup:
        return names, {}
    taken = set(names)
    groups = {d: [i for i, n in enumerate(names) if n == d] for d in dup}
    out = list(names)
    for label, cols in groups.items():
        bare = (keep or {}).get(label, cols[0])
        k = 1
        for c in cols:
            if c == bare:
                continue
            k += 1
            while f"{label}{DUPLICATE_SEPARATOR}{k}" in taken:
                k += 1
            out[c] = f"{label}{DUPLICATE_SEPARATOR}{k}"
            taken.add(out[c])
    return out, groups


def finish_trial(
    *,
    path: Path,
    fmt: str,
    names: Sequence[str],
    positions: np.ndarray,
    rate: float,
    first_frame: int,
    units: str,
    vocabulary=None,
    subject: str | None = None,
    time: np.ndarray | None = None,
    warnings: Sequence[str] = (),
    metadata: Mapping[str, Any] | None = None,
    events: Sequence[Event] = (),
) -> Trial:
    """Build the :class:`Trial` every reader returns: duplicates resolved, keywords filled, notes logged.

    ``positions`` ``(F, M, 3)`` float64 metres (NaN = missing).  Repeated
    names are disambiguated (:func:`disambiguate`): the column of a repeated
    label with the most present samples (the first on a tie) keeps the bare
    name and the vocabulary keyword, the others become ``NAME#2``, ... with no
    keyword.  ``warnings`` may be a
    :class:`ReadNotes` (its findings reach ``Trial.findings``).
    """
    if vocabulary is None:
        vocabulary = default_vocabulary()
    notes = warnings if isinstance(warnings, ReadNotes) else ReadNotes(warnings)
    positions = np.ascontiguousarray(positions, dtype=np.float64)
    if positions.size and not np.isfinite(positions).any():
        derived = len((metadata or {}).get("derived_points", ()))
        raise UnreadableTrialError(
            f"no marker samples: all {positions.shape[1]} markers are missing in all "
            f"{positions.shape[0]} frames"
            + (f" (the file's data are model outputs: {derived} derived points)" if derived else ""),
            path=path,
            fix="pass the trial with the marker trajectories (or re-export it with the markers)",
        )
    raw = tuple(names)
    keywords = list(vocabulary.keywords_for(raw))
    unique, groups = disambiguate(raw)
    if groups:
        # the column with most samples keeps the bare label (and so the keyword,
        # for any vocabulary applied later); the first one on a tie
        present = np.isfinite(positions).all(axis=2).sum(axis=0) if positions.size else np.zeros(len(raw))
        best = {label: max(cols, key=lambda c: (int(present[c]), -c)) for label, cols in groups.items()}
        unique, groups = disambiguate(raw, keep=best)
        for label, cols in groups.items():
            for c in cols:
                if c != best[label]:
                    keywords[c] = None
        listed = "; ".join(
            f"{label} x{len(cols)} -> " + ", ".join(f"{unique[c]} ({int(present[c])} frames)" for c in cols)
            for label, cols in groups.items()
        )
        notes.find(
            "duplicate_labels",
            f"duplicate point label(s): {listed}; every column kept, the bare name (and keyword) "
            "on the column with most samples",
            columns={label: [unique[c] for c in cols] for label, cols in groups.items()},
            keyword_column={label: best[label] for label in groups},
        )
    for w in notes:
        log.warning("%s: %s", path, w)
    return Trial(
        path=Path(path),
        format=fmt,
        names=tuple(unique),
        keywords=tuple(keywords),
        positions=positions,
        rate=float(rate),
        first_frame=int(first_frame),
        units=units,
        subject=subject,
        time=time,
        warnings=tuple(notes),
        metadata=dict(metadata or {}),
        findings=tuple(notes.findings),
        events=tuple(events),
    )
