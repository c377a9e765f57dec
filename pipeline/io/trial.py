"""The value every reader returns: one marker trial, in metres, NaN for missing."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .events import Event

__all__ = ["Trial", "Finding", "FINDING_CODES", "Event"]

#: every stable reader finding code -> what it means (docs/formats.md "Reader findings")
FINDING_CODES: dict[str, str] = {
    "truncated": "the file holds fewer frames than its header declares; the frames present were read",
    "duplicate_labels": "points share a label; every column kept, the one with most samples keeps the name",
    "labels_generated": "points without a label were named by the reader (Unlabel#k, uname*k, unlabeled_k)",
    "units_inferred": "no usable length unit in the file; inferred from the coordinate magnitudes",
    "units_spelling": "the length unit was written in a non-standard or truncated spelling (e.g. 'mete')",
    "prefix_stripped": "a common 'Subject:' label prefix not declared in SUBJECTS:LABEL_PREFIXES was removed",
    "bad_formatting_fallback": "the file breaks the format's rules; read by the project's lenient decoder",
    "big_endian_converted": "big-endian (SGI/MIPS) C3D converted to native numbers by the project's decoder",
    "header_mismatch": "header counts or rates disagree with the data; the data were followed",
    "extra_columns": "data rows hold values beyond the last marker; those values were ignored",
}


@dataclass(frozen=True)
class Finding:
    """One machine-readable fact a reader found while repairing or inferring.

    ``code`` is one of :data:`FINDING_CODES` (stable: QC flags key on it),
    ``message`` the human sentence (also in ``Trial.warnings``) and
    ``details`` the numbers behind it (e.g. ``{"declared_frames": 120,
    "frames": 60}`` for ``truncated``).
    """

    code: str
    message: str
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.code not in FINDING_CODES:
            raise ValueError(f"unknown finding code {self.code!r}; known: {sorted(FINDING_CODES)}")


@dataclass(frozen=True, eq=False)
class Trial:
    """One marker trial (a TRC, TRB or C3D file) as read.

    Attributes
    ----------
    path : Path
        The file it came from.
    format : str
        ``"trc"``, ``"trb"`` or ``"c3d"``.
    names : tuple[str, ...]
        Marker names exactly as written in the file (prefixes such as
        ``Subject:`` stripped, see ``subject``), length M.
    keywords : tuple[str | None, ...]
        Canonical keyword of each marker (``configs/markers.toml``), or None
        when the name is not in the vocabulary.  Length M.
    positions : np.ndarray
        ``(F, M, 3)`` float64 in **metres**; NaN where a sample is missing.
        This is the only place NaN is allowed; torch code sees zeros + mask.
    rate : float
        Frames per second.
    first_frame : int
        1-based number of the first frame in the source recording.
    units : str
        Length unit as found in the file (or inferred; then a warning says so).
    subject : str | None
        Subject name when the file names one (C3D prefixes, SUBJECTS group).
    time : np.ndarray | None
        ``(F,)`` seconds from the file's own time column (TRC), else None and
        :meth:`times` derives it from ``first_frame`` and ``rate``.
    warnings : tuple[str, ...]
        Everything the reader inferred or repaired.  Reaches the reports.
    metadata : Mapping[str, Any]
        Format-specific extras (C3D PROCESSING parameters, TRC header, ...).
    findings : tuple[Finding, ...]
        The machine-readable subset of ``warnings``: stable codes
        (:data:`FINDING_CODES`) with their numbers, for QC flags.
    events : tuple[Event, ...]
        Gait events the file holds (C3D ``EVENT`` group or header events), sorted
        by time; empty for TRC/TRB (they have none).  :mod:`pipeline.io.events`.
    """

    path: Path
    format: str
    names: tuple[str, ...]
    keywords: tuple[str | None, ...]
    positions: np.ndarray
    rate: float
    first_frame: int = 1
    units: str = "m"
    subject: str | None = None
    time: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)
    findings: tuple[Finding, ...] = ()
    events: tuple[Event, ...] = ()

    def __post_init__(self) -> None:
        p = self.positions
        if p.ndim != 3 or p.shape[2] != 3 or p.shape[1] != len(self.names):
            raise ValueError(f"positions must be (F, {len(self.names)}, 3), got {p.shape}")
        if len(self.keywords) != len(self.names):
            raise ValueError("keywords and names differ in length")

    # ------------------------------------------------------------------ views
    @property
    def n_frames(self) -> int:
        """F, the number of frames."""
        return int(self.positions.shape[0])

    @property
    def n_markers(self) -> int:
        """M, the number of markers."""
        return int(self.positions.shape[1])

    @property
    def mask(self) -> np.ndarray:
        """``(F, M)`` bool, True where a marker sample is present."""
        return np.isfinite(self.positions).all(axis=2)

    def times(self) -> np.ndarray:
        """``(F,)`` seconds: the file's time column, else ``(first_frame-1+i)/rate``."""
        if self.time is not None:
            return self.time
        return (self.first_frame - 1 + np.arange(self.n_frames)) / float(self.rate)

    def missing_fraction(self) -> dict[str, float]:
        """Fraction of frames in which each marker is missing, keyed by name."""
        if self.n_frames == 0:
            return {n: 1.0 for n in self.names}
        miss = 1.0 - self.mask.mean(axis=0)
        return {n: float(v) for n, v in zip(self.names, miss)}

    def marker(self, name: str) -> np.ndarray:
        """``(F, 3)`` positions of the marker called ``name`` (exact, as written)."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise KeyError(f"{self.path}: no marker named {name!r}") from None
        return self.positions[:, i, :]

    def finding(self, code: str) -> Finding | None:
        """The first finding with ``code`` (see :data:`FINDING_CODES`), or None."""
        if code not in FINDING_CODES:
            raise ValueError(f"unknown finding code {code!r}; known: {sorted(FINDING_CODES)}")
        return next((f for f in self.findings if f.code == code), None)

    def replace(self, **changes: Any) -> Trial:
        """A copy with some fields changed (the dataclass is frozen)."""
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        return (
            f"Trial({self.path.name!r}, {self.format}, {self.n_frames} frames x "
            f"{self.n_markers} markers @ {self.rate:g} Hz, units {self.units!r}"
            + (f", subject {self.subject!r}" if self.subject else "")
            + (f", {len(self.events)} events" if self.events else "")
            + (f", {len(self.warnings)} warnings" if self.warnings else "")
            + ")"
        )
