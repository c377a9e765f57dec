"""Per-subject pandas tables: static results, IK summaries, missing data.

    subject_tables(scaled, ik_results, s, batch=None) -> {name: DataFrame}

``name`` is the CSV stem the archive writes (``scale_factors``,
``joint_centers``, ``markers``, ``ik_summary``, ``missing_data``).  The
static tables come from :class:`~pipeline.static.ScaledSubjects`; the IK ones
from the list of :class:`~pipeline.ik.IKResult` (one per motion slot) that
:func:`pipeline.ik.session.solve_motions` returns; missing data from the
:class:`~pipeline.io.batch.SessionBatch` masks (NaN never enters torch, so
the masks are the truth about what was measured).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

__all__ = [
    "subject_tables",
    "subject_rows",
    "ik_summary_table",
    "longest_gaps",
    "missing_table",
    "missing_data_from_batch",
    "missing_data_from_trial",
    "MISSING_COLUMNS",
    "IK_SUMMARY_COLUMNS",
]

MISSING_COLUMNS = [
    "trial",
    "kind",
    "file",
    "marker",
    "name",
    "is_keyword",
    "in_file",
    "frames",
    "rate",
    "missing_frames",
    "missing_fraction",
    "longest_gap_frames",
    "longest_gap_s",
]
IK_SUMMARY_COLUMNS = [
    "trial",
    "file",
    "stem",
    "frames",
    "converged",
    "max_iterations",
    "too_few_markers",
    "stalled",
    "unobservable_coordinate_frames",
    "init_disagreements",
    "marker_rms_mm_mean",
    "marker_rms_mm_max",
    "iterations_mean",
    "rejected_samples",
    "frames_with_rejections",
    "rejected_markers",
    "label_swap_frames",
    "label_swaps",
    "flip_frames",
    "coordinates_at_bound",
    "status",
    "error",
]


#: the per-trial frame counts of IK_SUMMARY_COLUMNS
_FRAME_COUNTS = (
    "frames",
    "converged",
    "max_iterations",
    "too_few_markers",
    "stalled",
    "unobservable_coordinate_frames",
    "init_disagreements",
    "rejected_samples",
    "frames_with_rejections",
    "label_swap_frames",
    "flip_frames",
)


def longest_gaps(mask: np.ndarray) -> np.ndarray:
    """Longest run of missing frames per column: ``mask (F, K)`` bool valid -> ``(K,)`` int.

    Vectorised: with ``c`` the running count of missing frames, the current
    gap length is ``c`` minus its value at the last valid frame.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.shape[0] == 0:
        return np.zeros(mask.shape[1:], dtype=np.int64)
    c = np.cumsum(~mask, axis=0)
    at_valid = np.maximum.accumulate(np.where(mask, c, 0), axis=0)
    return (c - at_valid).max(axis=0).astype(np.int64)


def missing_table(
    trial: str,
    kind: str,
    file: str | None,
    labels: Sequence[str],
    names: Sequence[str | None],
    is_keyword: Sequence[bool],
    mask: np.ndarray,
    rate: float,
    expected: Sequence[bool] | None = None,
) -> pd.DataFrame:
    """One row per marker of one trial.

    ``labels (K,)`` batch marker labels (keywords), ``names (K,)`` the file's marker
    names (None: not in the file), ``mask (F, K)`` valid samples.  Markers not in
    the file are listed (``in_file`` False, fraction 1) only where ``expected[k]``
    (e.g. seen in the static trial), so a motion trial that lost a marker shows it.
    """
    mask = np.asarray(mask, dtype=bool)
    F = mask.shape[0]
    in_file = np.array([n is not None for n in names], dtype=bool)
    keep = in_file | (np.asarray(expected, dtype=bool) if expected is not None else False)
    miss = F - mask.sum(0)
    gaps = longest_gaps(mask)
    rows = {
        "trial": trial,
        "kind": kind,
        "file": file,
        "marker": [labels[k] for k in np.flatnonzero(keep).tolist()],
        "name": [names[k] for k in np.flatnonzero(keep).tolist()],
        "is_keyword": np.asarray(is_keyword, dtype=bool)[keep],
        "in_file": in_file[keep],
        "frames": F,
        "rate": float(rate),
        "missing_frames": miss[keep].astype(np.int64),
        "missing_fraction": miss[keep] / F if F else np.ones(int(keep.sum())),
        "longest_gap_frames": gaps[keep],
        "longest_gap_s": gaps[keep] / float(rate),
    }
    return pd.DataFrame(rows, columns=MISSING_COLUMNS)


def missing_data_from_batch(batch, s: int) -> pd.DataFrame:
    """``missing_data`` of subject ``s`` of a SessionBatch: static, then each motion trial."""
    labels = list(batch.keywords.names)
    is_kw = batch.is_keyword.tolist()
    st = batch.static.subject(s)
    seen = st.mask.any(0)
    parts = [
        missing_table(
            Path(st.path).stem, "static", Path(st.path).name, labels, st.names, is_kw, st.mask, st.rate
        )
    ]
    for tb in batch.motions:
        tr = tb.subject(s)
        if tr is None:
            continue
        parts.append(
            missing_table(
                Path(tr.path).stem,
                "motion",
                Path(tr.path).name,
                labels,
                tr.names,
                is_kw,
                tr.mask,
                tr.rate,
                expected=seen,
            )
        )
    return pd.concat(parts, ignore_index=True)


def missing_data_from_trial(trial, kind: str = "motion") -> pd.DataFrame:
    """``missing_data`` rows of one :class:`~pipeline.io.trial.Trial` (names as labels)."""
    mask = np.isfinite(trial.positions).all(-1)
    labels = [k if k is not None else n for n, k in zip(trial.names, trial.keywords)]
    return missing_table(
        trial.path.stem,
        kind,
        trial.path.name,
        labels,
        list(trial.names),
        [k is not None for k in trial.keywords],
        mask,
        trial.rate,
    )


def subject_rows(result, s: int):
    """Row ``s`` of an :class:`~pipeline.ik.IKResult` as a one-subject IKResult (views, no copy)."""
    S = len(result.subject_names)
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(result):
        v = getattr(result, f.name)
        if isinstance(v, torch.Tensor) and v.ndim >= 1 and v.shape[0] == S:
            changes[f.name] = v[s : s + 1]
    changes["subject_names"] = (result.subject_names[s],)
    return dataclasses.replace(result, **changes)


def ik_summary_table(
    ik_results: Sequence,
    s: int,
    trials: Sequence[str | None],
    files: Sequence[str | None] | None = None,
    stems: Sequence[str | None] | None = None,
    failed: Sequence[tuple[str, str, str | None]] = (),
) -> pd.DataFrame:
    """One row per motion trial of subject ``s``: ``IKResult.summary()`` of that row,
    ``status`` ``done``; plus one row per unreadable trial ``failed (file, message, fix)``
    (``status`` ``failed``, 0 frames, the reason in ``error``).

    ``trials[t]`` names slot t (None where the subject has no t-th trial: skipped).
    """
    rows = []
    for t, r in enumerate(ik_results):
        if trials[t] is None:
            continue
        summ = subject_rows(r, s).summary()
        rows.append(
            {
                "trial": trials[t],
                "file": None if files is None else files[t],
                "stem": None if stems is None else stems[t],
                **summ,
                "status": "done",
            }
        )
    for file, message, fix in failed:
        error = message if not fix else f"{message} -- fix: {fix}"
        rows.append(
            {
                "trial": Path(file).stem,
                "file": file,
                "stem": None,  # no outputs; None keeps the column text in a failed-only table
                # no frame was solved: every count is 0 (the RMS and iteration means stay NaN)
                **dict.fromkeys(_FRAME_COUNTS, 0),
                "status": "failed",
                "error": error,
            }
        )
    df = pd.DataFrame(rows, columns=IK_SUMMARY_COLUMNS)
    if failed:  # in file order, as the trials were found
        df = df.sort_values("file", kind="stable").reset_index(drop=True)
    return df


def subject_tables(scaled, ik_results: Sequence | None, s: int, batch=None) -> dict[str, pd.DataFrame]:
    """Every per-subject table of subject ``s`` (index into ``scaled.subjects``).

    Returns ``scale_factors``, ``joint_centers``, ``markers`` (static stage; the subject
    must have a static result), ``ik_summary`` (when ``ik_results`` are given) and
    ``missing_data`` (when the ``batch`` is given).  Lengths in metres except the IK
    summary (mm, as its column names say).
    """
    out = {
        "scale_factors": scaled.scale_factors(s),
        "joint_centers": scaled.joint_centers(s),
        "markers": scaled.markers(s),
    }
    if ik_results is not None:
        if batch is not None:
            trials = [None if not bool(tb.present[s]) else Path(tb.paths[s]).stem for tb in batch.motions]
            files = [None if not bool(tb.present[s]) else Path(tb.paths[s]).name for tb in batch.motions]
        else:
            trials = [f"motion{t + 1}" if int(r.frames[s]) > 0 else None for t, r in enumerate(ik_results)]
            files = None
        out["ik_summary"] = ik_summary_table(ik_results, s, trials, files)
    if batch is not None:
        out["missing_data"] = missing_data_from_batch(batch, s)
    return out
