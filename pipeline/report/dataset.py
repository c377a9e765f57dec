"""Writers of ``DIR/dataset/`` (layout and reader: :mod:`pipeline.io.dataset`, ``docs/dataset.md``).

Per session, in the worker that processed it::

    stage_session_dataset(staged, scaled, ik_results, batch, s, session=..., subject=...)
        -> staged/.dataset/<table>/part-0.parquet       (angles, marker_errors, trials,
                                                         scale_factors, joint_centers, markers,
                                                         missing_data)
    stage_tables(staged, {"cycles": df, ...}, subject=...)   # any further per-session table

then, where the run commits the session (the one process that writes the manifest),
just before the session folder itself (``pipeline.core.atomic.commit_folder``)::

    commit_session_dataset(staged, DIR, name)
        each staged table folder replaces DIR/dataset/<table>/session=<name>/ (tables the
        session no longer has lose their partition)

so a session redone replaces exactly its own partitions, and a session whose last
manifest record is not ``done`` is redone on resume whatever a kill left behind.
At the end of a run (and in ``mocap qc``) :func:`write_run_tables` rewrites the run-level
tables (``sessions``, ``qc_flags``, ``qc_<table>``; each an atomic write) and
:func:`sync_dataset` removes partitions of sessions the run no longer knows and builds the
missing partitions of finished sessions from their CSV files (runs written before the
dataset existed; ``mocap qc DIR`` therefore gives any run folder a dataset).

Values are written at full precision (the CSVs round them: ``%.10g``, marker errors
``%.4f`` mm), except the big per-frame tables: joint angles, frame RMS and marker
residuals are float32 (7 digits: finer than their CSVs).  Units: :func:`column_units`.
"""

from __future__ import annotations

import logging
import re
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..core.atomic import atomic_write, commit_folder
from ..core.errors import PipelineError
from ..gait.analysis import EVENT_COLUMNS
from ..io.dataset import (
    DATASET,
    PART_FILE,
    partition_dir,
    session_of_partition,
    table_metadata,
)
from ..model.loaders import load_model
from .gait_files import DATASET_TABLES, dataset_table
from .qc import _read_csv as _read
from .subject_files import motion_stems
from .tables import ik_summary_table, missing_data_from_batch, subject_rows
from .tables import subject_tables as _subject_tables

__all__ = [
    "STAGED",
    "UNITS",
    "column_units",
    "to_arrow",
    "write_parquet",
    "angles_table",
    "marker_errors_table",
    "session_dataset",
    "stage_tables",
    "stage_session_dataset",
    "commit_session_dataset",
    "write_run_tables",
    "session_dataset_from_files",
    "gait_tables_from_files",
    "sync_dataset",
]

_LOG = logging.getLogger(__name__)
#: the staged tables of a session, inside its staging folder (moved out by commit_session_dataset)
STAGED = ".dataset"
_COMPRESSION = "zstd"

_COUNT = "1"  # dimensionless: counts, ratios, scale factors, z scores
#: units of the known columns per table ("" = a label, a flag or text)
UNITS: dict[str, dict[str, str]] = {
    "angles": {"frame": "", "time": "s", "status": "", "rms": "mm", "rejected": _COUNT},
    "marker_errors": {"frame": "", "residual": "mm", "rejected": ""},
    "trials": {
        "frames": _COUNT,
        "converged": _COUNT,
        "max_iterations": _COUNT,
        "too_few_markers": _COUNT,
        "unobservable_coordinate_frames": _COUNT,
        "init_disagreements": _COUNT,
        "iterations_mean": _COUNT,
        "rejected_samples": _COUNT,  # the robust IK's (docs/ik.md); *_frames by pattern
        "stalled": _COUNT,
        "frames_with_rejections": _COUNT,
        "status": "",
        "error": "",
    },
    "scale_factors": {"sx": _COUNT, "sy": _COUNT, "sz": _COUNT},
    "joint_centers": {"spread": "m", "frames": _COUNT, "to_model": "m"},
    "markers": {
        "static_residual": "m",
        "attach_distance": "m",  # static/attach.py: distance to the segment's bone
        "attach_confidence": _COUNT,
        "attach_rigidity": "m",
    },
    "missing_data": {
        "frames": _COUNT,
        "rate": "Hz",
        "missing_frames": _COUNT,
        "missing_fraction": _COUNT,
        "longest_gap_frames": _COUNT,
    },
    "sessions": {
        "trials": _COUNT,
        "trials_failed": _COUNT,
        "frames": _COUNT,
        "warnings": _COUNT,
        "seconds": "s",
        "flags": _COUNT,
    },
    "qc_flags": {
        "value": "see column unit",
        "dataset_median": "see column unit",
        "threshold": "see column unit (z for marker_offset)",
        "z": _COUNT,
    },
    "qc_marker_offsets": {"norm_x": "m", "norm_y": "m", "norm_z": "m", "n_subjects": _COUNT},
    "qc_offset_stats": {"median_x": "m", "median_y": "m", "median_z": "m", "n_subjects": _COUNT},
    "qc_ik_residuals": {"frames": _COUNT},
    "qc_missing": {"frames": _COUNT, "missing_fraction": _COUNT, "longest_gap_frames": _COUNT},
    "qc_asymmetry": {"right": _COUNT, "left": _COUNT, "asymmetry": _COUNT},
    "qc_joint_centre_methods": {"sessions": _COUNT},
    "qc_moved_markers": {"pairs": _COUNT, "changed_pairs": _COUNT},
    "qc_ik_events": {"first_frame": "", "last_frame": "", "frames": _COUNT, "fraction": _COUNT},
    # the clinical QC tables (report/qc_checks.py; docs/reports.md)
    "qc_knee_crosstalk": {"cycles": _COUNT, "r2": _COUNT, "slope": "deg/deg"},
    "qc_static_pose": {"value": "see column unit", "threshold": "see column unit"},
    "qc_anthropometry": {"value": "see column unit"},
    # the gait tables (report/gait_files.py; docs/gait.md): frame numbers are labels, as in angles
    "cycles": {
        "cycle": "",
        "start_frame": "",
        "end_frame": "",
        "foot_off_frame": "",
        "turn_deg": "deg",
    },
    "curves": {"cycle": "", "percent": "% cycle"},
    "gait_events": {"frame": "", "time": "s"},
    "gait_trials": {
        "frames": _COUNT,
        "events": _COUNT,
        "progression_speed_m_per_s": "m/s",
        "cycles_right": _COUNT,
        "cycles_left": _COUNT,
        "used_right": _COUNT,
        "used_left": _COUNT,
    },
    "spatiotemporal_summary": {"mean": "see column unit", "sd": "see column unit", "cycles": _COUNT},
    "gait_mean_curves": {"percent": "% cycle", "cycles": _COUNT},
    "clinical_qc": {"value": "see column unit"},
}
#: units by column-name pattern, after the table's own list (first match wins)
_PATTERNS = (
    (re.compile(r".*_mm(_|$).*"), "mm"),
    (re.compile(r".*_deg$"), "deg"),
    (re.compile(r".*_s$"), "s"),
    (re.compile(r".*_m$"), "m"),
    (re.compile(r".*_percent$"), "%"),
    (re.compile(r"^(x|y|z|model_[xyz]|seg_[xyz]|offset_[xyz]|static_[xyz]|fitted_[xyz])$"), "m"),
    (re.compile(r"^z(_[xyz])?$"), _COUNT),
    (re.compile(r"^(n_.*|.*_count|.*_frames)$"), _COUNT),
)


def column_units(table: str, df: pd.DataFrame, extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """``{column: unit}`` for every column of ``df`` written as ``table``.

    Order: ``extra`` (e.g. the coordinates of ``angles``), ``df.attrs["units"]`` (tables that
    know their own units), :data:`UNITS`, name patterns (``*_mm``, ``*_s``, ...); text, flags
    and labels get ``""``; a numeric column nobody knows gets ``"unknown"`` (a test keeps
    the written tables free of it).
    """
    known = {**UNITS.get(table, {}), **(df.attrs.get("units") or {}), **(extra or {})}
    out = {}
    for c in df.columns:
        c = str(c)
        if c in known:
            out[c] = known[c]
            continue
        for pat, unit in _PATTERNS:
            if pat.match(c):
                out[c] = unit
                break
        else:
            kind = df[c].dtype.kind
            out[c] = "unknown" if kind in "iuf" else ""
    return out


def _text(v) -> str | None:
    return None if v is None or (isinstance(v, float) and np.isnan(v)) or v is pd.NA else str(v)


def _column(col: pd.Series) -> pa.Array:
    """One column as Arrow: numbers and bools as they are; object columns of only bools or
    only numbers as such; any other text column as ``string`` (never ``null`` when empty)."""
    if col.dtype.kind in "biuf" or isinstance(col.dtype, pd.BooleanDtype):
        return pa.array(col.to_numpy(), from_pandas=True)
    vals = col.dropna()
    if len(vals) and all(isinstance(v, (bool, np.bool_)) for v in vals):
        return pa.array([None if pd.isna(v) else bool(v) for v in col], type=pa.bool_())
    if len(vals) and all(
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
        for v in vals
    ):
        return pa.array([None if pd.isna(v) else float(v) for v in col], type=pa.float64())
    return pa.array([_text(v) for v in col], type=pa.string())


#: text columns that may be all-empty in one partition (e.g. ``error`` of a session whose
#: trials all ran, ``stem`` of one whose trials all failed): typed from this list, not from
#: the values, so every partition of a table has one schema
TEXT_COLUMNS: dict[str, frozenset[str]] = {
    "trials": frozenset(
        {
            "trial",
            "file",
            "stem",
            "status",
            "error",
            "rejected_markers",
            "label_swaps",
            "coordinates_at_bound",
        }
    ),
    "markers": frozenset({"attach_how"}),
}


def to_arrow(table: str, df: pd.DataFrame, extra_units: Mapping[str, str] | None = None) -> pa.Table:
    """``df`` as an Arrow table with a ``unit`` per field and the ``mocap`` schema metadata."""
    units = column_units(table, df, extra_units)
    text = TEXT_COLUMNS.get(table, frozenset())
    arrays, fields = [], []
    for c in df.columns:
        # an empty text cell is null, as the CSV (which cannot tell "" from missing) reads it back
        arr = pa.array([_text(v) or None for v in df[c]], type=pa.string()) if c in text else _column(df[c])
        arrays.append(arr)
        fields.append(pa.field(str(c), arr.type, metadata={"unit": units[str(c)]}))
    schema = pa.schema(fields, metadata=table_metadata(table, units, __version__))
    return pa.Table.from_arrays(arrays, schema=schema)


def write_parquet(path: str | Path, table: str, df: pd.DataFrame, extra_units=None) -> Path:
    """``df`` as one Parquet file (zstd, atomic write: temp name, fsync, rename)."""
    tab = to_arrow(table, df, extra_units)
    floats = [f.name for f in tab.schema if pa.types.is_floating(f.type)]
    # floats: byte-stream-split (exponent bytes together) compresses them ~2x better than
    # dictionaries of unique values; labels and integers keep dictionaries
    return atomic_write(
        path,
        lambda p: pq.write_table(
            tab,
            p,
            compression=_COMPRESSION,
            use_dictionary=[c for c in tab.column_names if c not in floats],
            column_encoding=dict.fromkeys(floats, "BYTE_STREAM_SPLIT"),
        ),
    )


# ------------------------------------------------------------------ per-session tables
def angles_table(row_result, trial: str, first_frame: int, rotational: Sequence[bool]) -> pd.DataFrame:
    """``trial, frame, time, <coordinate>..., status, rms`` of a one-subject IKResult row.

    Coordinates in degrees (rotational) / metres and ``rms`` (the frame's marker RMS, mm)
    as float32 (1.5e-5 deg at 180 deg, 1 um at 10 m: finer than the CSVs' 6 digits, half
    the bytes); ``frame`` is the file's frame number (``first_frame`` + row); ``time``
    float64; unsolved frames are NaN.
    """
    f = row_result.to_frame(0)
    n = len(f)
    coords = list(row_result.coordinate_names)
    out = pd.DataFrame(
        {"trial": [trial] * n, "frame": np.arange(first_frame, first_frame + n, dtype=np.int32)}
    )
    out["time"] = f["time"].to_numpy(np.float64)
    out = pd.concat([out, f[coords].astype(np.float32)], axis=1)
    out["status"] = f["status"].to_numpy()
    out["rms"] = f["marker_rms_mm"].to_numpy(np.float32)
    out.attrs["units"] = {c: "deg" if r else "m" for c, r in zip(coords, rotational)}
    return out


def _rejected(row_result, n: int) -> np.ndarray:
    """``(n, M)`` bool: samples the solver left out (``IKResult.rejected`` where it exists)."""
    rej = getattr(row_result, "rejected", None)
    M = len(row_result.marker_names)
    if rej is None:
        return np.zeros((n, M), dtype=bool)
    return rej[0, :n].cpu().numpy() != 0


def marker_errors_table(row_result, trial: str, first_frame: int) -> pd.DataFrame:
    """Long form ``trial, frame, marker, residual, rejected``: one row per observed sample
    (residual mm, float32) or rejected one; unobserved samples have no row."""
    n = int(row_result.frames[0])
    res = row_result.residuals[0, :n].double().cpu().numpy() * 1e3
    return _long_errors(res, _rejected(row_result, n), row_result.marker_names, trial, first_frame)


def _long_errors(
    res: np.ndarray, rej: np.ndarray, names: Sequence[str], trial: str, first: int
) -> pd.DataFrame:
    """``res (F, M)`` mm, ``rej (F, M)`` bool -> the long table (rows: finite or rejected)."""
    fi, mi = np.nonzero(np.isfinite(res) | rej)
    return pd.DataFrame(
        {
            "trial": pd.Series([trial] * fi.size, dtype=object),
            "frame": (fi + first).astype(np.int32),
            "marker": np.asarray(names, dtype=object)[mi],
            "residual": res[fi, mi].astype(np.float32),
            "rejected": rej[fi, mi],
        }
    )


def session_dataset(
    scaled,
    ik_results,
    batch,
    s: int,
    *,
    session: str,
    failed_trials: Sequence[tuple[str, str, str | None]] = (),
) -> dict[str, pd.DataFrame]:
    """Every per-session table of subject ``s`` (what ``write_subject_outputs`` writes as CSV).

    ``failed_trials``: ``(file, message, fix)`` of motion trials that could not be read; they
    are rows of ``trials`` with status ``failed``, as in ``ik_summary.csv``."""
    static = _subject_tables(scaled, None, s)
    tables: dict[str, pd.DataFrame] = {
        "scale_factors": static["scale_factors"],
        "joint_centers": static["joint_centers"],
        "markers": static["markers"],
        "missing_data": missing_data_from_batch(batch, s),
    }
    slots, trials, stems = motion_stems(batch, s, session)
    T = len(batch.motions)
    names: list[str | None] = [None] * T
    files: list[str | None] = [None] * T
    stem_of: list[str | None] = [None] * T
    ang, err = [], []
    for t, trial, stem in zip(slots, trials, stems):
        row = subject_rows(ik_results[t], s)
        first = int(batch.motions[t].first_frames[s])
        ang.append(angles_table(row, stem, first, row.rotational))
        err.append(marker_errors_table(row, stem, first))
        names[t], files[t], stem_of[t] = trial, Path(batch.motions[t].paths[s]).name, stem
    if ang:
        tables["angles"] = pd.concat(ang, ignore_index=True)
        tables["angles"].attrs["units"] = ang[0].attrs["units"]
        tables["marker_errors"] = pd.concat(err, ignore_index=True)
    if ang or failed_trials:  # the same rows as ik_summary.csv
        tables["trials"] = ik_summary_table(ik_results, s, names, files, stem_of, failed=failed_trials)
    return tables


def stage_tables(
    staged: str | Path, tables: Mapping[str, pd.DataFrame], *, subject: str | None
) -> list[Path]:
    """Write per-session ``tables`` into ``staged/.dataset/<name>/part-0.parquet``.

    ``subject`` becomes the first column; :func:`commit_session_dataset` moves the files into
    ``DIR/dataset/``.  One call per further table set, e.g. a gait stage's
    ``stage_tables(staged, {"cycles": df, "curves": df2}, subject=...)``.
    """
    written = []
    for name, df in tables.items():
        if df is None:
            continue
        folder = Path(staged) / STAGED / name
        folder.mkdir(parents=True, exist_ok=True)
        out = df.drop(columns=["session", "subject"], errors="ignore")
        out.insert(0, "subject", pd.Series([subject] * len(out), index=out.index, dtype=object))
        out.attrs = dict(df.attrs)
        written.append(write_parquet(folder / PART_FILE, name, out))
    return written


def stage_session_dataset(
    staged: str | Path,
    scaled,
    ik_results,
    batch,
    s: int,
    *,
    session: str,
    subject: str | None = None,
    failed_trials: Sequence[tuple[str, str, str | None]] = (),
) -> list[Path]:
    """:func:`session_dataset` of subject ``s`` staged for :func:`commit_session_dataset`."""
    tables = session_dataset(scaled, ik_results, batch, s, session=session, failed_trials=failed_trials)
    return stage_tables(staged, tables, subject=subject if subject is not None else session)


def _drop_partition(part: Path) -> None:
    """Remove a partition folder: its one file goes with one unlink, so a kill leaves the
    old partition or an empty folder (read as no partition), never part of a file."""
    shutil.rmtree(part)


def commit_session_dataset(staged: str | Path, out_dir: str | Path, name: str) -> None:
    """Move a staged session's dataset partitions into ``DIR/dataset/`` (see the module docstring).

    Each table's partition is replaced with one rename pair (``commit_folder``); a table
    the session had but no longer stages loses its partition; ``staged/.dataset`` is gone
    afterwards, so the caller then commits the session folder itself.
    """
    staged, out = Path(staged), Path(out_dir)
    sd = staged / STAGED
    new = {p.name: p for p in sorted(sd.iterdir()) if p.is_dir()} if sd.is_dir() else {}
    root = out / DATASET
    if root.is_dir():
        for t in sorted(root.iterdir()):
            if t.is_dir() and t.name not in new and (old := partition_dir(out, t.name, name)).exists():
                _drop_partition(old)
    for table, folder in new.items():
        dest = partition_dir(out, table, name)
        dest.parent.mkdir(parents=True, exist_ok=True)
        commit_folder(folder, dest)
    if sd.exists():
        shutil.rmtree(sd)


# ------------------------------------------------------------------ run-level tables
def write_run_tables(out_dir: str | Path, qc) -> list[Path]:
    """``DIR/dataset/sessions.parquet``, ``qc_flags.parquet`` and ``qc_<table>.parquet`` for
    every other QC table of ``qc`` (a :class:`~pipeline.report.qc.QCResult`); atomic writes."""
    root = Path(out_dir) / DATASET
    root.mkdir(parents=True, exist_ok=True)
    written = []
    for name, df in qc.tables.items():
        table = "sessions" if name == "sessions" else f"qc_{name}"
        written.append(write_parquet(root / f"{table}.parquet", table, df))
    keep = {p.name for p in written}
    for p in root.glob("qc_*.parquet"):  # a QC table that no longer exists
        if p.name not in keep:
            p.unlink()
    return written


# ------------------------------------------------------------------ from the CSV files
def session_dataset_from_files(folder: str | Path) -> dict[str, pd.DataFrame]:
    """The per-session tables rebuilt from a session folder's files (CSV precision).

    For run folders written before the dataset existed.  Angles come from
    ``<stem>_ik_frames.csv`` (coordinates between ``time`` and ``marker_rms_mm``, degrees for
    rotations), which are translations from the session's ``*_scaled.toml`` (else: names
    ending in ``_tx/_ty/_tz``).
    """
    folder = Path(folder)
    tables: dict[str, pd.DataFrame] = {}
    for name in ("scale_factors", "joint_centers", "markers", "missing_data"):
        df = _read(folder / f"{name}.csv")
        if df is not None:
            tables[name] = df
    summ = _read(folder / "ik_summary.csv")
    if summ is None or not len(summ):
        return tables
    rates = {}
    md = tables.get("missing_data")
    if md is not None and len(md):
        rates = dict(zip(md["trial"], md["rate"]))
    ang, err = [], []
    coord_units = _coordinate_units(folder)
    for r in summ.to_dict("records"):
        stem = r.get("stem") if isinstance(r.get("stem"), str) else r["trial"]
        frames = _read(folder / f"{stem}_ik_frames.csv")
        if frames is None or "marker_rms_mm" not in frames.columns:
            continue
        cols = list(frames.columns)
        coords = cols[cols.index("time") + 1 : cols.index("marker_rms_mm")]
        rate = rates.get(r["trial"])
        t = frames["time"].to_numpy(float)
        first = int(round(t[0] * rate)) + 1 if rate and len(t) else 1
        a = pd.DataFrame(
            {"trial": stem, "frame": np.arange(first, first + len(t), dtype=np.int32), "time": t}
        )
        a = pd.concat([a, frames[coords].astype(np.float32)], axis=1)
        a["status"] = frames["status"].astype(object).to_numpy()
        a["rms"] = frames["marker_rms_mm"].to_numpy(np.float32)
        a.attrs["units"] = {
            c: coord_units.get(c, "m" if c.endswith(("_tx", "_ty", "_tz")) else "deg") for c in coords
        }
        ang.append(a)
        e = _read(folder / f"{stem}_marker_errors.csv")
        if e is not None:
            vals = e.drop(columns=["time"]).to_numpy(float)
            err.append(
                _long_errors(vals, np.zeros(vals.shape, bool), list(e.columns.drop("time")), stem, first)
            )
    tables["trials"] = summ
    stems = dict(zip(summ["trial"].astype(str), summ["stem"].astype(str))) if "stem" in summ.columns else {}
    tables.update(gait_tables_from_files(folder, stems))
    if ang:
        tables["angles"] = pd.concat(ang, ignore_index=True)
        tables["angles"].attrs["units"] = {k: v for a in ang for k, v in a.attrs["units"].items()}
    if err:
        tables["marker_errors"] = pd.concat(err, ignore_index=True)
    return tables


def gait_tables_from_files(folder: str | Path, stems: Mapping[str, str]) -> dict[str, pd.DataFrame]:
    """:func:`~pipeline.report.gait_files.gait_dataset_tables` rebuilt from a session folder's CSVs (their precision);
    ``stems[trial]`` = the trial's output stem (default: the trial name).  ``{}`` without
    ``gait_trials.csv`` (no gait analysis in that run)."""
    folder = Path(folder)
    trials = _read(folder / "gait_trials.csv")
    if trials is None:
        return {}
    found: dict[str, pd.DataFrame | None] = {"gait_trials": trials}
    events, curves = [], []
    for trial in trials["trial"].astype(str) if len(trials) else []:
        stem = stems.get(trial, trial)
        ev = _read(folder / f"{stem}_events.csv")
        if ev is not None:
            events.append(ev.assign(trial=trial)[["trial", *EVENT_COLUMNS]])
        cyc = _read(folder / f"{stem}_cycles.csv")
        if cyc is not None:
            curves.append(cyc)
    found["gait_events"] = pd.concat(events, ignore_index=True) if events else None
    found["curves"] = pd.concat(curves, ignore_index=True) if curves else None
    for name in ("cycles", "spatiotemporal_summary", "gait_mean_curves", "clinical_qc"):
        found[name] = _read(folder / DATASET_TABLES[name][1])
    out = {}
    for name in DATASET_TABLES:
        df = found.get(name)
        if df is not None and len(df):
            out[name] = dataset_table(name, df)
    return out


def _coordinate_units(folder: Path) -> dict[str, str]:
    """``{coordinate: "deg" | "m"}`` from the session's scaled model (``*_scaled.toml``)."""
    for p in sorted(folder.glob("*_scaled.toml")):
        try:
            model = load_model(p)
        except PipelineError as e:
            _LOG.warning("%s: %s; coordinate units from their names", p, e)
            return {}
        return {c.name: "deg" if c.kind == "rotational" else "m" for c in model.coordinates}
    return {}


def sync_dataset(out_dir: str | Path, sessions: pd.DataFrame) -> dict[str, list[str]]:
    """Make ``DIR/dataset/`` hold exactly the sessions of ``sessions`` (the QC sessions table).

    Partitions of sessions not in the table are removed; a session with outputs but no
    partition at all (a run written before the dataset existed) gets its tables from its
    files (:func:`session_dataset_from_files`).  Returns ``{"removed": [...], "built": [...]}``.
    """
    out = Path(out_dir)
    root = out / DATASET
    root.mkdir(parents=True, exist_ok=True)
    known = set(sessions["session"]) if len(sessions) else set()
    removed: set[str] = set()
    have: set[str] = set()
    for t in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for part in sorted(t.iterdir()):
            s = session_of_partition(part.name)
            if s is None:
                continue
            if s in known:
                have.add(s)
            else:
                _drop_partition(part)
                removed.add(s)
    built = []
    subj = dict(zip(sessions["session"], sessions["subject"])) if len(sessions) else {}
    status = dict(zip(sessions["session"], sessions["status"])) if len(sessions) else {}
    for s in sorted(known - have):
        folder = out / s
        if status.get(s) != "done" or not folder.is_dir():
            continue
        tables = session_dataset_from_files(folder)
        if not tables:
            continue
        stage = root / ".build" / s
        shutil.rmtree(stage, ignore_errors=True)
        stage_tables(stage, tables, subject=subj.get(s) if isinstance(subj.get(s), str) else s)
        for table in sorted(p.name for p in (stage / STAGED).iterdir()):
            dest = partition_dir(out, table, s)
            dest.parent.mkdir(parents=True, exist_ok=True)
            commit_folder(stage / STAGED / table, dest)
        shutil.rmtree(stage, ignore_errors=True)
        built.append(s)
        _LOG.info("%s: dataset partitions built from its files (no partition found)", s)
    shutil.rmtree(root / ".build", ignore_errors=True)
    return {"removed": sorted(removed), "built": built}
