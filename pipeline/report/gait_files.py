"""Write one subject's gait tables (:class:`pipeline.gait.SubjectGait`) into its session folder.

    write_gait_outputs(gait, folder, stems) -> [Path]

Per motion trial (``<stem>`` = the trial's output stem, as for its ``.mot``):

``<stem>_events.csv``     side, event (foot_strike / foot_off / event), frame (1-based),
                          time (s), source (file / detected:zeni / detected:velocity), label
``<stem>_cycles.csv``     the joint angles of every cycle at 0..100 % (``points`` rows per
                          cycle): trial, side, cycle, used, percent, <coordinate>_deg ...
                          (only for trials with cycles)

Per session:

``gait_trials.csv``             per trial: event sources, walking/running, treadmill, cycles
                                found and used, ``status`` ("ok" or why there are no cycles)
``spatiotemporal.csv``          per cycle: frames, times, validity, the parameters (units in
                                the column names)
``spatiotemporal_summary.csv``  per side (and both): mean, SD and cycles of each parameter
``gait_curves.csv``             per side, coordinate and percent: mean and SD (deg) over the
                                used cycles of all trials
``clinical_qc.csv``             marker-placement measures (knee crosstalk, static pose and
                                stillness, hip-method spread, leg lengths, stature): measure,
                                side, trial, value, unit, method, detail (JSON)

Formats and definitions: ``docs/gait.md``.  Every file goes through
:func:`pipeline.core.atomic.atomic_write`.

The same tables go into the run's dataset (``docs/dataset.md``) under the names of
:data:`DATASET_TABLES`: :func:`gait_dataset_tables` from the in-memory results (the worker,
next to the CSVs), :func:`pipeline.report.dataset.gait_tables_from_files` from a session
folder's CSVs (runs written before the dataset held them), both through
:func:`dataset_table`.  Both give the same columns; text cells that are
empty in the CSV are null in both.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from ..core.atomic import atomic_write
from ..core.csv_safe import csv_safe
from ..gait.analysis import SPATIOTEMPORAL_UNITS, SubjectGait

__all__ = [
    "write_gait_outputs",
    "GAIT_FILES",
    "CLINICAL_FILE",
    "DATASET_TABLES",
    "gait_dataset_tables",
    "dataset_table",
]

#: fixed names of the per-session gait files
GAIT_FILES = ("gait_trials.csv", "spatiotemporal.csv", "spatiotemporal_summary.csv", "gait_curves.csv")
CLINICAL_FILE = "clinical_qc.csv"
_FLOAT = "%.10g"
#: dataset table -> (SubjectGait.tables() key, per-session CSV); ``cycles`` holds one row per
#: cycle (spatiotemporal.csv), ``curves`` the 0..100 % joint angles of every cycle (the
#: ``<stem>_cycles.csv`` files) in the shape the report draws; ``gait_`` prefixes keep
#: clear of the IK tables (``trials``)
DATASET_TABLES = {
    "cycles": ("cycles", "spatiotemporal.csv"),
    "curves": ("curves", "<stem>_cycles.csv"),
    "gait_events": ("events", "<stem>_events.csv"),
    "gait_trials": ("trials", "gait_trials.csv"),
    "spatiotemporal_summary": ("spatiotemporal_summary", "spatiotemporal_summary.csv"),
    "gait_mean_curves": ("mean_curves", "gait_curves.csv"),
    "clinical_qc": (None, CLINICAL_FILE),
}


def _csv(df, path: Path) -> Path:
    # trial names and labels come from other people's files: no cell may start a formula
    return atomic_write(path, lambda p: csv_safe(df).to_csv(p, index=False, float_format=_FLOAT))


def write_gait_outputs(gait: SubjectGait, folder: str | Path, stems: Mapping[str, str]) -> list[Path]:
    """Write the files listed in the module docstring; ``stems[trial]`` = output stem of each trial
    (default: the trial name).  Returns the paths written."""
    folder = Path(folder)
    written = []
    for t in gait.trials:
        stem = stems.get(t.trial, t.trial)
        written.append(_csv(t.events_table(), folder / f"{stem}_events.csv"))
        if t.cycles:
            written.append(_csv(t.curves_table(), folder / f"{stem}_cycles.csv"))
    tables = gait.tables()
    for name, key in zip(GAIT_FILES, ("trials", "cycles", "spatiotemporal_summary", "mean_curves")):
        written.append(_csv(tables[key], folder / name))
    if gait.clinical is not None:
        df = gait.clinical.assign(detail=[json.dumps(d, sort_keys=True) for d in gait.clinical["detail"]])
        written.append(_csv(df, folder / CLINICAL_FILE))
    return written


def dataset_table(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """``df`` as dataset table ``name``: empty text cells as null (a CSV cannot tell them
    apart from missing ones), the spatiotemporal units in ``attrs`` for ``cycles``."""
    out = df.copy()
    for c in out.columns:
        if out[c].dtype == object or pd.api.types.is_string_dtype(out[c].dtype):
            out[c] = out[c].astype(object).map(lambda v: None if isinstance(v, str) and v == "" else v)
    out.attrs["units"] = dict(SPATIOTEMPORAL_UNITS) if name == "cycles" else dict(df.attrs.get("units") or {})
    return out


def gait_dataset_tables(gait: SubjectGait) -> dict[str, pd.DataFrame]:
    """The dataset tables of one subject's gait analysis (:data:`DATASET_TABLES`); empty
    tables are left out (a session without cycles has no ``cycles`` / ``curves`` partition)."""
    tables = gait.tables()
    out = {}
    for name, (key, _) in DATASET_TABLES.items():
        if key is None:
            if gait.clinical is None:
                continue
            df = gait.clinical.assign(detail=[json.dumps(d, sort_keys=True) for d in gait.clinical["detail"]])
        else:
            df = tables[key]
        if len(df):
            out[name] = dataset_table(name, df)
    return out
