"""Dataset QC of marker placement, recomputed from the files a run wrote.

    qc = compute_qc(out_dir, QCOptions())     # reads DIR/manifest.jsonl + DIR/<session>/*.csv
    write_qc(out_dir, qc)                     # DIR/qc/<table>.csv

``mocap run`` and ``mocap qc`` both call these on the written outputs, so the
two give the same tables byte for byte.  Without a manifest (e.g. a folder of
``mocap static`` outputs) every sub-folder with a ``static_report.json`` is a
session.  Tables (``docs/reports.md``):

========================  =====================================================
``flags``                 every flag, errors first: severity, check, session, marker, value, message
``sessions``              status, error, trials, failed trials, frames, warnings, fit / IK RMS
``trial_findings``        per session x trial: unreadable, truncated, units corrected (manifest)
``marker_offsets``        per session x personalised marker: normalised offset, deviation (mm), z
``offset_stats``          per marker: subjects, median normalised offset, robust spread (mm)
``static_residuals``      markers with model offsets: static-fit residual (mm)
``ik_residuals``          per session x marker: median and 95th percentile IK residual (mm)
``missing``               per motion trial x keyword marker: missing fraction, longest gap
``asymmetry``             right vs left scale groups
``ik_events``             per motion trial: markers rejected, label swaps, flips, unwrapped
                          coordinates, coordinates at a bound (from ``<stem>_ik_events.csv``)
``joint_centre_methods``  sessions per joint-centre method
``knee_crosstalk``        per session x side x angle source: r^2, slope, explained varus (clinical QC)
``static_pose``           static stillness and pose measures with their thresholds (clinical QC)
``hip_methods``           Bell / Davis / Harrington hip-centre distances vs the dataset (clinical QC)
``anthropometry``         implied stature, BMI, leg lengths and their asymmetry (clinical QC)
``lab_frames``            per session: the lab's vertical axis, how it was found, from which
                          trial, the lab -> model rotation (static_report.json ``lab_frame``)
========================  =====================================================
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write, commit_folder, staging_folder
from ..core.csv_safe import csv_safe
from ..io.manifest import Manifest
from .gait_files import CLINICAL_FILE
from .options import QCOptions
from .qc_checks import (
    FINDING_COLUMNS,
    FLAG_COLUMNS,
    asymmetry_check,
    clinical_checks,
    failed_flags,
    finding_flags,
    ik_event_check,
    ik_residual_check,
    joint_centre_methods,
    missing_check,
    offset_check,
    rigidity_check,
    static_residual_check,
)
from .subject_files import CSV_FLOAT

__all__ = ["QCResult", "compute_qc", "write_qc", "load_sessions_table", "QC_DIR"]

_LOG = logging.getLogger(__name__)
QC_DIR = "qc"
_CHECK_ORDER = [
    "session_failed",
    "trial_failed",
    "units_corrected",
    "trial_truncated",
    "marker_offset",
    "marker_moved",
    "static_residual",
    "ik_residual",
    "marker_outlier",
    "label_swap",
    "ik_flip",
    "coordinate_at_bound",
    "missing_data",
    "asymmetry",
    "knee_crosstalk",
    "static_pose",
    "hip_method_disagreement",
    "anthropometry",
]
SESSION_COLUMNS = [
    "session",
    "status",
    "subject",
    "folder",
    "stage",
    "error",
    "error_path",
    "error_marker",
    "fix",
    "trials",
    "trials_failed",
    "frames",
    "warnings",
    "seconds",
    "fit_rms_mm",
    "ik_rms_mm",
    "flags",
]


@dataclass
class QCResult:
    """QC tables by name (written to ``qc/<name>.csv``), ``flags`` among them; ``run`` = the
    last run's manifest records (for the report)."""

    tables: dict[str, pd.DataFrame]
    run: list[dict] = field(default_factory=list)

    @property
    def flags(self) -> pd.DataFrame:
        return self.tables["flags"]

    @property
    def sessions(self) -> pd.DataFrame:
        return self.tables["sessions"]


def _read_csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as e:
        _LOG.warning("%s: unreadable, left out of the QC: %s", path, e)
        return None


def findings_table(out_dir: str | Path) -> pd.DataFrame:
    """One row per trial finding of the sessions' latest manifest records (``FINDING_COLUMNS``)."""
    man = Manifest.open(out_dir)
    rows = []
    for name in sorted(man.sessions):
        rec = man.sessions[name]
        for f in rec.get("findings") or ():
            d = f.get("details") or {}
            rows.append(
                {
                    "session": name,
                    "subject": rec.get("subject"),
                    "status": rec.get("status"),
                    "code": f.get("code"),
                    "severity": f.get("severity"),
                    "file": f.get("file"),
                    "message": f.get("message"),
                    "fix": f.get("fix"),
                    "declared_frames": d.get("declared_frames"),
                    "frames": d.get("frames_used", d.get("frames")),
                    "factor": d.get("factor"),
                }
            )
    return pd.DataFrame(rows, columns=FINDING_COLUMNS)


def load_sessions_table(out_dir: str | Path) -> tuple[pd.DataFrame, list[dict]]:
    """One row per session (manifest's latest records, else sub-folders with a static report)."""
    out = Path(out_dir)
    man = Manifest.open(out)
    rows = []
    if man.sessions:
        for name in sorted(man.sessions):
            rec = man.sessions[name]
            err = rec.get("error") or {}
            rows.append(
                {
                    "session": name,
                    "status": rec.get("status"),
                    "subject": rec.get("subject"),
                    "folder": rec.get("folder"),
                    "stage": err.get("stage"),
                    "error": err.get("message"),
                    "error_path": err.get("path"),
                    "error_marker": err.get("marker"),
                    "fix": err.get("fix"),
                    "trials": rec.get("trials"),
                    "trials_failed": len(rec.get("failed_trials") or ()),
                    "frames": rec.get("frames"),
                    "warnings": rec.get("warnings"),
                    "seconds": (rec.get("timings") or {}).get("total"),
                }
            )
    else:
        for p in sorted(q for q in out.iterdir() if (q / "static_report.json").is_file()):
            rep = json.loads((p / "static_report.json").read_text(encoding="utf-8"))
            rows.append(
                {
                    "session": p.name,
                    "status": "done" if rep.get("ok") else "failed",
                    "subject": rep.get("subject"),
                    "folder": None,
                    "stage": None if rep.get("ok") else "static",
                    "error": rep.get("error"),
                }
            )
    df = pd.DataFrame(rows, columns=SESSION_COLUMNS)
    return df, man.last_run()


def _ik_markers(folder: Path, summary: pd.DataFrame | None, markers: pd.DataFrame | None) -> pd.DataFrame:
    """Median / 95th percentile per marker over every motion frame of a session (mm)."""
    if summary is None or not len(summary):
        return pd.DataFrame()
    parts = []
    for stem in summary["stem"].dropna():
        df = _read_csv(folder / f"{stem}_marker_errors.csv")
        if df is not None:
            parts.append(df.drop(columns=["time"], errors="ignore"))
    if not parts:
        return pd.DataFrame()
    allf = pd.concat(parts, ignore_index=True)
    vals = allf.to_numpy(float)
    seen = np.isfinite(vals)
    keep = seen.any(0)
    with np.errstate(all="ignore"):
        med = np.nanmedian(vals[:, keep], axis=0)
        p95 = np.nanpercentile(vals[:, keep], 95, axis=0)
    out = pd.DataFrame(
        {"name": allf.columns[keep], "frames": seen[:, keep].sum(0), "median_mm": med, "p95_mm": p95}
    )
    if markers is not None:
        out = out.merge(
            markers[["name", "keyword", "segment"]].drop_duplicates("name"), on="name", how="left"
        )
    return out


def _ik_events(folder: Path, summary: pd.DataFrame | None, tag: dict) -> list[pd.DataFrame]:
    """The ``<stem>_ik_events.csv`` of a session's motion trials, tagged with session,
    subject and the trial's name from ``ik_summary.csv``."""
    if summary is None or not len(summary) or "stem" not in summary:
        return []
    out = []
    for stem, trial in zip(summary["stem"], summary["trial"]):
        if not isinstance(stem, str):
            continue
        df = _read_csv(folder / f"{stem}_ik_events.csv")
        if df is not None and len(df):
            out.append(df.assign(**tag, trial=trial))
    return out


def compute_qc(out_dir: str | Path, options: QCOptions = QCOptions()) -> QCResult:
    """Every QC table of the run in ``out_dir`` (see the module docstring)."""
    out = Path(out_dir)
    sessions, run = load_sessions_table(out)
    findings = findings_table(out)
    mk: list[pd.DataFrame] = []
    sc: list[pd.DataFrame] = []
    jc: list[pd.DataFrame] = []
    ms: list[pd.DataFrame] = []
    ik: list[pd.DataFrame] = []
    rg: list[pd.DataFrame] = []
    cl: list[pd.DataFrame] = []
    ev: list[pd.DataFrame] = []
    frames: list[pd.DataFrame] = []
    fit: dict[str, float] = {}
    ikrms: dict[str, float] = {}
    for r in sessions[sessions["status"] == "done"].itertuples(index=False):
        folder = out / r.session
        tag = {"session": r.session, "subject": r.subject}
        rep_p = folder / "static_report.json"
        rep = json.loads(rep_p.read_text(encoding="utf-8")) if rep_p.is_file() else {}
        static = Path(rep["static"]).name if rep.get("static") else None
        if rep.get("lab_frame"):
            frames.append(lab_frame_row(r.session, rep["lab_frame"]))
        if rep.get("fit_rms_m") is not None:
            fit[r.session] = 1000.0 * rep["fit_rms_m"]
        markers = _read_csv(folder / "markers.csv")
        if markers is not None:
            mk.append(markers.assign(**tag, static=static))
        for lst, name in (
            (sc, "scale_factors.csv"),
            (jc, "joint_centers.csv"),
            (ms, "missing_data.csv"),
            (rg, "rigidity.csv"),
            (cl, CLINICAL_FILE),
        ):
            df = _read_csv(folder / name)
            if df is not None:
                lst.append(df.assign(**tag))
        summ = _read_csv(folder / "ik_summary.csv")
        if summ is not None and len(summ) and summ["frames"].sum() > 0:
            w = summ["frames"].to_numpy(float)
            v = summ["marker_rms_mm_mean"].to_numpy(float)
            ok = np.isfinite(v)
            if ok.any():
                ikrms[r.session] = float((v[ok] * w[ok]).sum() / w[ok].sum())
        ikm = _ik_markers(folder, summ, markers)
        if len(ikm):
            ik.append(ikm.assign(**tag))
        ev.extend(_ik_events(folder, summ, tag))

    def cat(parts):
        return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()

    markers_all, scales_all, joints_all, missing_all, ik_all, rigid_all = map(cat, (mk, sc, jc, ms, ik, rg))
    opts = options
    per, stats, f_off = offset_check(
        markers_all if len(scales_all) else markers_all.iloc[0:0], scales_all, opts
    )
    res, f_res = static_residual_check(markers_all, opts)
    ikr, f_ik = ik_residual_check(ik_all, opts)
    mis, f_mis = missing_check(missing_all, opts)
    asy, f_asy = asymmetry_check(scales_all, opts)
    rig, f_rig = rigidity_check(rigid_all, opts)
    ike, f_ike = ik_event_check(cat(ev), opts)
    methods = joint_centre_methods(joints_all)
    clinical, f_clin = clinical_checks(cat(cl), opts)
    f_find = finding_flags(findings)
    parts = [
        x
        for x in (failed_flags(sessions), f_find, f_off, f_rig, f_res, f_ik, f_ike, f_mis, f_asy, f_clin)
        if len(x)
    ]
    flags = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=FLAG_COLUMNS)
    if len(flags):
        flags["_o"] = flags["check"].map({c: i for i, c in enumerate(_CHECK_ORDER)})
        flags["_s"] = (flags["severity"] != "error").astype(int)
        flags = (
            flags.sort_values(["_s", "_o", "session", "marker", "trial"], kind="stable", na_position="first")
            .drop(columns=["_o", "_s"])
            .reset_index(drop=True)
        )
    sessions = sessions.copy()
    sessions["fit_rms_mm"] = sessions["session"].map(fit)
    sessions["ik_rms_mm"] = sessions["session"].map(ikrms)
    counts = flags.groupby("session").size() if len(flags) else pd.Series(dtype=int)
    sessions["flags"] = sessions["session"].map(counts).fillna(0).astype(int)
    tables = {
        "flags": flags,
        "sessions": sessions,
        "trial_findings": findings,
        "marker_offsets": per,
        "offset_stats": stats,
        "static_residuals": res,
        "ik_residuals": ikr,
        "missing": mis,
        "asymmetry": asy,
        "moved_markers": rig,
        "ik_events": ike,
        "joint_centre_methods": methods,
        "lab_frames": pd.DataFrame(frames, columns=LAB_FRAME_COLUMNS),
        **clinical,
    }
    return QCResult(tables, run)


LAB_FRAME_COLUMNS = ["session", "vertical_axis", "source", "from_trial", "rotation_lab_to_model"]


def lab_frame_row(session: str, lf: dict) -> dict:
    """One ``lab_frames`` row from a static report's ``lab_frame`` record."""
    R = lf.get("rotation_lab_to_model") or []
    return {
        "session": session,
        "vertical_axis": lf.get("vertical_axis")
        if lf.get("rotated")
        else f"{lf.get('vertical_axis')} (kept)",
        "source": lf.get("source"),
        "from_trial": Path(lf["from_trial"]).name if lf.get("from_trial") else None,
        "rotation_lab_to_model": "[" + "; ".join(" ".join(f"{x:g}" for x in row) for row in R) + "]",
    }


def write_qc(out_dir: str | Path, qc: QCResult) -> list[Path]:
    """``DIR/qc/<name>.csv`` for every table, written into a staging folder and committed
    as one folder (a kill leaves either the old tables or the new ones, never a mix, and
    no temp file in ``DIR/qc``)."""
    out = Path(out_dir)
    staged = staging_folder(out, QC_DIR)
    try:
        for name, df in qc.tables.items():
            # called at once (atomic_write is synchronous): no late-binding default needed
            atomic_write(
                staged / f"{name}.csv", lambda p: csv_safe(df).to_csv(p, index=False, float_format=CSV_FLOAT)
            )
        commit_folder(staged, out / QC_DIR)
    except BaseException:
        shutil.rmtree(staged, ignore_errors=True)
        raise
    return [out / QC_DIR / f"{name}.csv" for name in qc.tables]
