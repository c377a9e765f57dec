"""Write IK results: joint angles (.mot/.sto/SIMM .mot) and per-frame/per-marker reports.

File stems are built from subject and trial names, sanitised for every file
system, and made unique within one output folder (``_2``, ``_3`` ... on
collision), so results of many subjects and trials never overwrite each other
(:mod:`pipeline.core.filenames`; ``safe_stem`` and ``unique_stems`` are re-exported
here).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write, atomic_write_text
from ..core.csv_safe import csv_safe, safe_header
from ..core.errors import ConfigError
from ..core.filenames import safe_stem, unique_stems
from .mot import Motion, write_mot, write_simm_mot, write_sto

__all__ = ["safe_stem", "unique_stems", "write_ik_outputs", "FORMATS", "EVENT_COLUMNS"]

FORMATS = {"mot": (".mot", write_mot), "sto": (".sto", write_sto), "simm": ("_simm.mot", write_simm_mot)}
#: columns of ``<stem>_ik_events.csv`` (rows: ``IKEvent.row()``, pipeline/ik/events.py)
EVENT_COLUMNS = [
    "trial",
    "kind",
    "names",
    "first_frame",
    "last_frame",
    "first_time_s",
    "last_time_s",
    "frames",
    "fraction",
    "fixed",
    "detail",
    "message",
]


def _numeric_csv(path: Path, columns: Sequence[str], values: np.ndarray, fmt: str) -> None:
    """What ``DataFrame.to_csv(index=False, float_format=fmt)`` writes for an all-float table
    (NaN as an empty cell), ~5x faster: the frames x markers tables dominate writing."""
    head = io.StringIO()
    csv.writer(head, lineterminator="\n").writerow(safe_header(columns))  # names from model files
    body = io.StringIO()
    np.savetxt(body, values, fmt=fmt, delimiter=",")
    atomic_write_text(path, head.getvalue() + body.getvalue().replace("nan", ""))  # numbers only


def _csv_frame(path: Path, df: pd.DataFrame) -> None:
    atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.6g"))


def write_ik_outputs(
    result,
    model,
    out_dir: str | Path,
    stems: Sequence[str],
    *,
    formats: Sequence[str] = ("mot",),
    reports: bool = True,
) -> list[Path]:
    """Write one set of files per subject row of ``result`` (an :class:`~pipeline.ik.IKResult`).

    ``stems[s]`` names row s.  Formats: ``mot`` (OpenSim legacy, degrees), ``sto``
    (OpenSim v3), ``simm`` (SIMM motion layout).  With ``reports``, also
    ``<stem>_ik_frames.csv`` (time, per-frame marker RMS/max in mm, iterations,
    status, unobservable coordinates, rejected markers, label swaps, flips, coordinates at
    a bound) and ``<stem>_marker_errors.csv`` (mm; rejected markers keep their distance).
    Always ``<stem>_ik_events.csv``: what the robust stages found (rejected markers, label
    swaps, flips, unwrapped coordinates, coordinates resting on a bound; one row each,
    :mod:`pipeline.ik.events`) -- the QC reads it, so it is written even without reports.
    Frames that could not be solved are written as NaN (never dropped silently).
    """
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise ConfigError(f"unknown output format(s) {bad}", fix=f"choose from {sorted(FORMATS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for s, stem in enumerate(stems):
        n = int(result.frames[s])
        t = result.time[s, :n].double().cpu().numpy()
        q = result.coordinates[s, :n].double().cpu().numpy()
        motion = Motion.from_coordinates(model, t, q, name=stem)
        for f in formats:
            suffix, writer = FORMATS[f]
            written.append(writer(motion, out / f"{stem}{suffix}"))
        if reports:
            p = out / f"{stem}_ik_frames.csv"
            frame = result.to_frame(s)
            # called at once (atomic_write is synchronous): no late-binding default needed
            atomic_write(p, lambda tmp: csv_safe(frame).to_csv(tmp, index=False, float_format="%.6g"))
            written.append(p)
            p = out / f"{stem}_marker_errors.csv"
            err = result.residuals[s, :n].double().cpu().numpy() * 1e3
            _numeric_csv(p, ["time", *result.marker_names], np.column_stack([t, err]), "%.4f")
            written.append(p)
        p = out / f"{stem}_ik_events.csv"
        rows = [{**e.row(), "trial": stem} for e in result.events(s)]
        events = pd.DataFrame(rows, columns=EVENT_COLUMNS)
        _csv_frame(p, events)
        written.append(p)
    return written
