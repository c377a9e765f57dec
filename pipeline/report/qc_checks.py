"""The dataset QC checks: pure functions from concatenated per-session tables to QC tables + flags.

Robust statistics (Iglewicz & Hoaglin 1993, *How to Detect and Handle
Outliers*): per marker keyword and axis, centre = median, spread
``sigma = 1.4826 MAD`` (consistent with the SD for normal data), raised to a
floor so a very tight dataset does not flag millimetres; robust z =
``(x - median) / sigma``.  Marker offsets are compared **normalised by the
segment's scale factors** (offset / s, per axis), i.e. in the unscaled
model's frame, so body size does not look like misplacement; deviations are
reported back in the subject's own millimetres.

Every flag row says which session, marker and trial, how far from the
dataset (mm, z), the threshold, and what to check (``message``).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from .options import QCOptions

__all__ = [
    "FLAG_COLUMNS",
    "offset_check",
    "static_residual_check",
    "ik_residual_check",
    "missing_check",
    "asymmetry_check",
    "rigidity_check",
    "joint_centre_methods",
    "failed_flags",
    "crosstalk_check",
    "static_pose_check",
    "hip_method_check",
    "anthropometry_check",
    "clinical_checks",
    "ik_event_check",
    "finding_flags",
    "FINDING_COLUMNS",
]

FLAG_COLUMNS = [
    "severity",
    "check",
    "session",
    "subject",
    "trial",
    "marker",
    "keyword",
    "segment",
    "value",
    "unit",
    "dataset_median",
    "deviation_mm",
    "z",
    "threshold",
    "message",
]
#: columns of the trial-findings table (pipeline.io.session.SessionFinding, via the manifest)
FINDING_COLUMNS = [
    "session",
    "subject",
    "status",
    "code",
    "severity",
    "file",
    "message",
    "fix",
    "declared_frames",
    "frames",
    "factor",
]
_MAD_TO_SD = 1.4826
_AX = ("x", "y", "z")


def _flags(rows: list[dict]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=FLAG_COLUMNS)


def _direction(axis: int, value_mm: float, segment: str) -> str:
    """Segment-frame axis in anatomical words (model frames: X anterior, Y superior, Z right)."""
    if axis == 0:
        return "anterior" if value_mm > 0 else "posterior"
    if axis == 1:
        return "superior" if value_mm > 0 else "inferior"
    side = "r" if str(segment).endswith("_r") else "l" if str(segment).endswith("_l") else None
    if side is None:
        return "to the right" if value_mm > 0 else "to the left"
    lateral = (value_mm > 0) == (side == "r")
    return "lateral" if lateral else "medial"


def _label(df: pd.DataFrame) -> pd.Series:
    """Marker identity across sessions: the keyword, else the model marker name."""
    return df["keyword"].where(df["keyword"].notna() & (df["keyword"].astype(str) != ""), df["name"])


def offset_check(markers: pd.DataFrame, scales: pd.DataFrame, opts: QCOptions):
    """Personalised marker offsets vs the dataset -> ``(per_subject, stats, flags)``.

    ``markers``: concatenated ``markers.csv`` with a ``session`` (and ``subject``,
    ``static``) column; ``scales``: concatenated ``scale_factors.csv`` with ``session``.
    """
    cols = [
        "session",
        "subject",
        "marker",
        "keyword",
        "name",
        "segment",
        "n_subjects",
        "norm_x",
        "norm_y",
        "norm_z",
        "dev_x_mm",
        "dev_y_mm",
        "dev_z_mm",
        "distance_mm",
        "z_x",
        "z_y",
        "z_z",
        "z",
        "flagged",
    ]
    scols = [
        "marker",
        "segment",
        "n_subjects",
        "median_x",
        "median_y",
        "median_z",
        "sigma_x_mm",
        "sigma_y_mm",
        "sigma_z_mm",
        "evaluated",
    ]
    m = markers[markers["personalised"].astype(bool)].copy() if len(markers) else markers
    if not len(m):
        return pd.DataFrame(columns=cols), pd.DataFrame(columns=scols), _flags([])
    sc = scales[["session", "segment", "sx", "sy", "sz"]]
    m = m.merge(sc, on=["session", "segment"], how="left", validate="many_to_one")
    m["marker"] = _label(m)
    off = m[["offset_x", "offset_y", "offset_z"]].to_numpy(float)
    s = m[["sx", "sy", "sz"]].to_numpy(float)
    norm = off / s
    for a, ax in enumerate(_AX):
        m[f"norm_{ax}"] = norm[:, a]
    g = m.groupby("marker", sort=True)
    med = np.stack([g[f"norm_{ax}"].transform("median").to_numpy() for ax in _AX], 1)
    absdev = np.abs(norm - med)
    m[["_a0", "_a1", "_a2"]] = absdev
    mad = np.stack([m.groupby("marker")[f"_a{a}"].transform("median").to_numpy() for a in range(3)], 1)
    sigma = np.maximum(_MAD_TO_SD * mad, opts.spread_floor_mm / 1000.0)
    n = g["session"].transform("nunique").to_numpy()
    dev_mm = (norm - med) * s * 1000.0
    z = (norm - med) / sigma
    m["n_subjects"] = n
    for a, ax in enumerate(_AX):
        m[f"dev_{ax}_mm"] = dev_mm[:, a]
        m[f"z_{ax}"] = z[:, a]
    m["distance_mm"] = np.linalg.norm(dev_mm, axis=1)
    m["z"] = np.abs(z).max(1)
    evaluated = n >= opts.min_subjects
    m["flagged"] = evaluated & (m["z"] > opts.z_threshold) & (m["distance_mm"] >= opts.min_offset_mm)
    stats = (
        m.assign(
            _sx=sigma[:, 0] * 1000,
            _sy=sigma[:, 1] * 1000,
            _sz=sigma[:, 2] * 1000,
            _mx=med[:, 0],
            _my=med[:, 1],
            _mz=med[:, 2],
        )
        .groupby("marker", sort=True)
        .agg(
            segment=("segment", "first"),
            n_subjects=("session", "nunique"),
            median_x=("_mx", "first"),
            median_y=("_my", "first"),
            median_z=("_mz", "first"),
            sigma_x_mm=("_sx", "first"),
            sigma_y_mm=("_sy", "first"),
            sigma_z_mm=("_sz", "first"),
        )
        .reset_index()
    )
    stats["evaluated"] = stats["n_subjects"] >= opts.min_subjects
    rows = []
    for r in m[m["flagged"]].itertuples(index=False):
        dv = np.array([r.dev_x_mm, r.dev_y_mm, r.dev_z_mm])
        a = int(np.argmax(np.abs(dv)))  # describe the largest displacement in mm
        where = f" on {r.static}" if isinstance(getattr(r, "static", None), str) else ""
        rows.append(
            {
                "severity": "warning",
                "check": "marker_offset",
                "session": r.session,
                "subject": r.subject,
                "trial": None,
                "marker": r.name,
                "keyword": r.keyword,
                "segment": r.segment,
                "value": r.distance_mm,
                "unit": "mm",
                "dataset_median": 0.0,
                "deviation_mm": r.distance_mm,
                "z": r.z,
                "threshold": opts.z_threshold,
                "message": (
                    f"{r.session}: marker {r.name} ({r.marker}) on {r.segment} sits "
                    f"{r.distance_mm:.0f} mm from where the other {int(r.n_subjects) - 1} subjects "
                    f"have it (robust z {r.z:.1f}; {abs(dv[a]):.0f} mm {_direction(a, dv[a], r.segment)}). "
                    f"Check its placement and label{where}. If several markers of {r.segment} are "
                    "flagged together, check the markers that define the segment (its joint "
                    "centres) instead; if it was placed there on purpose, ignore this."
                ),
            }
        )
    per = m[cols].sort_values(["marker", "session"], kind="stable").reset_index(drop=True)
    return per, stats[scols], _flags(rows)


def static_residual_check(markers: pd.DataFrame, opts: QCOptions):
    """Static-fit residuals of markers that keep model offsets -> ``(table, flags)``."""
    cols = [
        "session",
        "subject",
        "marker",
        "keyword",
        "name",
        "segment",
        "role",
        "residual_mm",
        "dataset_median_mm",
        "n_subjects",
        "flagged",
    ]
    if not len(markers):
        return pd.DataFrame(columns=cols), _flags([])
    m = markers[
        markers["present"].astype(bool)
        & ~markers["personalised"].astype(bool)
        & markers["static_residual"].notna()
    ].copy()
    m["marker"] = _label(m)
    m["residual_mm"] = m["static_residual"].astype(float) * 1000.0
    g = m.groupby("marker")
    m["dataset_median_mm"] = g["residual_mm"].transform("median")
    m["n_subjects"] = g["session"].transform("nunique")
    m["flagged"] = m["residual_mm"] > opts.max_static_residual_mm
    rows = []
    for r in m[m["flagged"]].itertuples(index=False):
        where = f" on the static trial {r.static}" if isinstance(getattr(r, "static", None), str) else ""
        rows.append(
            {
                "severity": "warning",
                "check": "static_residual",
                "session": r.session,
                "subject": r.subject,
                "trial": None,
                "marker": r.name,
                "keyword": r.keyword,
                "segment": r.segment,
                "value": r.residual_mm,
                "unit": "mm",
                "dataset_median": r.dataset_median_mm,
                "deviation_mm": r.residual_mm - r.dataset_median_mm,
                "z": np.nan,
                "threshold": opts.max_static_residual_mm,
                "message": (
                    f"{r.session}: the static fit misses {r.name} ({r.marker}, {r.role}) by "
                    f"{r.residual_mm:.0f} mm (dataset median {r.dataset_median_mm:.0f} mm, "
                    f"{int(r.n_subjects)} subjects). It keeps the model's offset, so it is probably "
                    f"misplaced or mislabelled: check it{where}."
                ),
            }
        )
    return m[cols].sort_values(["marker", "session"], kind="stable").reset_index(drop=True), _flags(rows)


def ik_residual_check(ik: pd.DataFrame, opts: QCOptions):
    """Per session x marker median IK residual (mm) vs threshold -> ``(table, flags)``.

    ``ik`` columns: session, subject, name, keyword, segment, frames, median_mm, p95_mm.
    """
    cols = [
        "session",
        "subject",
        "marker",
        "keyword",
        "name",
        "segment",
        "frames",
        "median_mm",
        "p95_mm",
        "dataset_median_mm",
        "flagged",
    ]
    if not len(ik):
        return pd.DataFrame(columns=cols), _flags([])
    m = ik.copy()
    m["marker"] = _label(m)
    m["dataset_median_mm"] = m.groupby("marker")["median_mm"].transform("median")
    m["flagged"] = m["median_mm"] > opts.max_ik_residual_mm
    rows = []
    for r in m[m["flagged"]].itertuples(index=False):
        rows.append(
            {
                "severity": "warning",
                "check": "ik_residual",
                "session": r.session,
                "subject": r.subject,
                "trial": None,
                "marker": r.name,
                "keyword": r.keyword,
                "segment": r.segment,
                "value": r.median_mm,
                "unit": "mm",
                "dataset_median": r.dataset_median_mm,
                "deviation_mm": r.median_mm - r.dataset_median_mm,
                "z": np.nan,
                "threshold": opts.max_ik_residual_mm,
                "message": (
                    f"{r.session}: {r.name} ({r.marker}) is {r.median_mm:.0f} mm from the model in "
                    f"the median motion frame ({int(r.frames)} frames; dataset median "
                    f"{r.dataset_median_mm:.0f} mm). Check its label and placement in the motion "
                    "trials (swapped labels, a marker that moved or fell off?)."
                ),
            }
        )
    return m[cols].sort_values(["marker", "session"], kind="stable").reset_index(drop=True), _flags(rows)


def missing_check(missing: pd.DataFrame, opts: QCOptions):
    """Missing data of keyword markers in motion trials -> ``(table, flags)`` (one row per
    session x trial x marker)."""
    cols = [
        "session",
        "subject",
        "trial",
        "file",
        "marker",
        "name",
        "in_file",
        "frames",
        "missing_fraction",
        "longest_gap_frames",
        "longest_gap_s",
        "flagged",
    ]
    if not len(missing):
        return pd.DataFrame(columns=cols), _flags([])
    m = missing[(missing["kind"] == "motion") & missing["is_keyword"].astype(bool)].copy()
    m["flagged"] = (m["missing_fraction"] > opts.max_missing_fraction) | (m["longest_gap_s"] > opts.max_gap_s)
    rows = []
    for r in m[m["flagged"]].itertuples(index=False):
        name = r.name if isinstance(r.name, str) else r.marker
        if not bool(r.in_file):
            msg = (
                f"{r.session}/{r.trial}: {r.marker} is in the static trial but absent from {r.file}. "
                "Check the marker's label in this trial (renamed or not labelled?)."
            )
        else:
            msg = (
                f"{r.session}/{r.trial}: {name} ({r.marker}) is missing in "
                f"{100 * r.missing_fraction:.0f} % of {int(r.frames)} frames, longest gap "
                f"{r.longest_gap_s:.2f} s ({int(r.longest_gap_frames)} frames). Check labelling and "
                f"gap filling of {r.file} in the capture software."
            )
        rows.append(
            {
                "severity": "warning",
                "check": "missing_data",
                "session": r.session,
                "subject": r.subject,
                "trial": r.trial,
                "marker": name,
                "keyword": r.marker,
                "segment": None,
                "value": r.missing_fraction,
                "unit": "fraction",
                "dataset_median": np.nan,
                "deviation_mm": np.nan,
                "z": np.nan,
                "threshold": opts.max_missing_fraction,
                "message": msg,
            }
        )
    return m[cols].reset_index(drop=True), _flags(rows)


def asymmetry_check(scales: pd.DataFrame, opts: QCOptions):
    """Left/right scale-group factors (``R_X`` vs ``L_X``) -> ``(table, flags)``.

    asymmetry = (right - left) / mean(right, left), largest over the three axes; flagged only
    where both sides were measured (not copied from a neighbour group or defaulted).
    """
    cols = [
        "session",
        "subject",
        "group",
        "right",
        "left",
        "right_source",
        "left_source",
        "asymmetry",
        "flagged",
    ]
    if not len(scales):
        return pd.DataFrame(columns=cols), _flags([])
    g = scales[scales["scale_group"].notna()].drop_duplicates(["session", "scale_group"])
    right = g[g["scale_group"].astype(str).str.startswith("R_")].copy()
    right["group"] = right["scale_group"].str[2:]
    left = g[g["scale_group"].astype(str).str.startswith("L_")].copy()
    left["group"] = left["scale_group"].str[2:]
    m = right.merge(left, on=["session", "group"], suffixes=("_r", "_l"))
    if not len(m):
        return pd.DataFrame(columns=cols), _flags([])
    R = m[["sx_r", "sy_r", "sz_r"]].to_numpy(float)
    L = m[["sx_l", "sy_l", "sz_l"]].to_numpy(float)
    asym = (R - L) / ((R + L) / 2)
    k = np.abs(asym).argmax(1)
    m["asymmetry"] = asym[np.arange(len(m)), k]
    m["right"] = R[np.arange(len(m)), k]
    m["left"] = L[np.arange(len(m)), k]
    m["subject"] = m["subject_r"]
    m["right_source"], m["left_source"] = m["source_r"], m["source_l"]
    # a factor copied from a neighbour group or a default says nothing about the subject
    both = (m["right_source"] == "measured") & (m["left_source"] == "measured")
    m["flagged"] = both & (m["asymmetry"].abs() > opts.max_asymmetry)
    rows = []
    for r in m[m["flagged"]].itertuples(index=False):
        rows.append(
            {
                "severity": "warning",
                "check": "asymmetry",
                "session": r.session,
                "subject": r.subject,
                "trial": None,
                "marker": None,
                "keyword": None,
                "segment": r.group,
                "value": r.asymmetry,
                "unit": "fraction",
                "dataset_median": np.nan,
                "deviation_mm": np.nan,
                "z": np.nan,
                "threshold": opts.max_asymmetry,
                "message": (
                    f"{r.session}: R_{r.group} scale {r.right:.3f} vs L_{r.group} {r.left:.3f} "
                    f"(both measured), {100 * r.asymmetry:+.1f} %. Check the markers "
                    "that size these segments on both sides (one misplaced knee, ankle or elbow "
                    "marker changes one side) and the subject's measurements."
                ),
            }
        )
    return m[cols].sort_values(["session", "group"]).reset_index(drop=True), _flags(rows)


def joint_centre_methods(joints: pd.DataFrame) -> pd.DataFrame:
    """How many sessions used each joint-centre method: ``joint, side, method, sessions``."""
    cols = ["joint", "side", "method", "sessions"]
    if not len(joints):
        return pd.DataFrame(columns=cols)
    return (
        joints.groupby(["joint", "side", "method"], sort=True)["session"]
        .nunique()
        .rename("sessions")
        .reset_index()[cols]
    )


def failed_flags(sessions: pd.DataFrame) -> pd.DataFrame:
    """One error flag per failed session (``sessions`` = the QC's session table)."""
    rows = []
    for r in sessions[sessions["status"] != "done"].itertuples(index=False):
        fix = f" Fix: {r.fix}" if isinstance(r.fix, str) and r.fix and "-- fix:" not in str(r.error) else ""
        rows.append(
            {
                "severity": "error",
                "check": "session_failed",
                "session": r.session,
                "subject": r.subject,
                "trial": None,
                "marker": r.error_marker if isinstance(r.error_marker, str) else None,
                "keyword": None,
                "segment": None,
                "value": np.nan,
                "unit": None,
                "dataset_median": np.nan,
                "deviation_mm": np.nan,
                "z": np.nan,
                "threshold": np.nan,
                "message": f"{r.session}: {r.status} at {r.stage}: {r.error}{fix}",
            }
        )
    return _flags(rows)


def rigidity_check(rig: pd.DataFrame, opts: QCOptions):
    """Markers moved after the static -> ``(table, flags)``.

    ``rig``: per session rows of ``rigidity.csv`` (trial, body, marker_a, marker_b, static_mm,
    trial_mm, change_mm).  A pair changing by more than ``max_rigid_change_mm`` implicates both
    markers; on a body with three or more markers the one in most such pairs is the one that
    moved (one flag per session, trial and marker).
    """
    cols = [
        "session",
        "subject",
        "trial",
        "body",
        "marker",
        "pairs",
        "changed_pairs",
        "max_change_mm",
        "flagged",
    ]
    if not len(rig):
        return pd.DataFrame(columns=cols), _flags([])
    thr = opts.max_rigid_change_mm
    r = rig.assign(bad=rig["change_mm"].abs() > thr)
    long = pd.concat(
        [
            r.rename(columns={"marker_a": "marker", "marker_b": "other"}),
            r.rename(columns={"marker_b": "marker", "marker_a": "other"}),
        ],
        ignore_index=True,
    )
    g = long.groupby(["session", "subject", "trial", "body", "marker"], sort=True)
    t = g.agg(
        pairs=("bad", "size"),
        changed_pairs=("bad", "sum"),
        max_change_mm=("change_mm", lambda v: v.abs().max()),
    ).reset_index()
    # within a body, flag the marker(s) in the most changed pairs; a tie (e.g. one changed pair)
    # flags both ends: one of them moved
    top = t.groupby(["session", "trial", "body"])["changed_pairs"].transform("max")
    t["flagged"] = (t["changed_pairs"] > 0) & (t["changed_pairs"] == top)
    rows = []
    for x in t[t["flagged"]].itertuples(index=False):
        others = long[
            (long["session"] == x.session)
            & (long["trial"] == x.trial)
            & (long["marker"] == x.marker)
            & long["bad"]
        ]
        worst = others.loc[others["change_mm"].abs().idxmax()]
        rows.append(
            {
                "severity": "warning",
                "check": "marker_moved",
                "session": x.session,
                "subject": x.subject,
                "trial": x.trial,
                "marker": x.marker,
                "keyword": None,
                "segment": x.body,
                "value": float(worst["change_mm"]),
                "unit": "mm",
                "dataset_median": float(worst["static_mm"]),
                "deviation_mm": float(worst["change_mm"]),
                "z": np.nan,
                "threshold": thr,
                "message": (
                    f"{x.session}: {x.marker} seems to have moved between the static and "
                    f"{x.trial}: its distance to {int(x.changed_pairs)} of {int(x.pairs)} "
                    f"marker(s) on the same rigid body ({x.body}) changed, up to "
                    f"{worst['change_mm']:+.0f} mm (to {worst['other']}: "
                    f"{worst['static_mm']:.0f} -> {worst['trial_mm']:.0f} mm). Markers must not "
                    "move after the static: re-record the static, or check whether it was "
                    "re-stuck, swapped or mislabelled."
                ),
            }
        )
    return t[cols].reset_index(drop=True), _flags(rows)


# ============================================================ clinical QC of marker placement
# Inputs: the concatenated clinical_qc.csv of the sessions (pipeline/gait/clinical.py) with
# ``session`` and ``subject`` columns; ``detail`` is a JSON object per row.


def _flag(check, r, value, unit, threshold, message, *, marker=None, segment=None, z=np.nan, median=np.nan):
    return {
        "severity": "warning",
        "check": check,
        "session": r["session"],
        "subject": r.get("subject"),
        "trial": r.get("trial") or None,
        "marker": marker,
        "keyword": None,
        "segment": segment,
        "value": value,
        "unit": unit,
        "dataset_median": median,
        "deviation_mm": np.nan,
        "z": z,
        "threshold": threshold,
        "message": message,
    }


def _details(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with the JSON ``detail`` column expanded into columns (prefixed ``d_``)."""
    parsed = [
        json.loads(d) if isinstance(d, str) and d else (d if isinstance(d, dict) else {})
        for d in df["detail"]
    ]
    extra = pd.DataFrame(parsed, index=df.index).add_prefix("d_")
    return pd.concat([df, extra], axis=1)


def _robust_z(values: pd.Series, groups: pd.Series, floor: float) -> tuple[pd.Series, pd.Series, pd.Series]:
    """Per group: median, sigma = max(1.4826 MAD, floor), z = (value - median) / sigma."""
    med = values.groupby(groups).transform("median")
    mad = (values - med).abs().groupby(groups).transform("median")
    sigma = np.maximum(_MAD_TO_SD * mad, floor)
    return med, sigma, (values - med) / sigma


_SIDE_WORD = {"right": "right", "left": "left"}


def crosstalk_check(clin: pd.DataFrame, opts: QCOptions):
    """Knee crosstalk per session, side and angle source -> ``(table, flags)``.

    Over the trials of a session: the median ``r^2``, slope and explained varus range.  Flagged
    when ``r^2 >= crosstalk_r2`` and the explained range ``>= crosstalk_min_deg``, or when the
    explained range is a dataset outlier (robust z > ``z_threshold``, same source, at least
    ``min_subjects`` sessions) with ``r^2 >= 0.5`` and at least half ``crosstalk_min_deg``.
    """
    cols = [
        "session",
        "subject",
        "side",
        "method",
        "trials",
        "cycles",
        "r2",
        "slope",
        "explained_deg",
        "z",
        "flagged",
    ]
    x = clin[clin["measure"] == "knee_crosstalk"] if len(clin) else clin
    if not len(x):
        return pd.DataFrame(columns=cols), _flags([])
    x = _details(x)
    g = x.groupby(["session", "subject", "side", "method"], sort=True, dropna=False)
    t = g.agg(
        trials=("trial", lambda v: ", ".join(sorted(map(str, v)))),
        cycles=("d_cycles", "sum"),
        r2=("d_r2", "median"),
        slope=("d_slope", "median"),
        explained_deg=("d_explained_deg", "median"),
    ).reset_index()
    n = t.groupby("method")["session"].transform("nunique")
    _, _, z = _robust_z(t["explained_deg"], t["method"], 1.0)
    t["z"] = np.where(n >= opts.min_subjects, z, np.nan)
    absolute = (t["r2"] >= opts.crosstalk_r2) & (t["explained_deg"] >= opts.crosstalk_min_deg)
    outlier = (
        (t["z"] > opts.z_threshold) & (t["r2"] >= 0.5) & (t["explained_deg"] >= 0.5 * opts.crosstalk_min_deg)
    )
    t["flagged"] = absolute | outlier
    rows = []
    for r in t[t["flagged"]].to_dict("records"):
        side = _SIDE_WORD.get(r["side"], r["side"])
        numbers = (
            f"over the swing phase of {int(r['cycles'])} cycle(s) in {r['trials']} ({r['slope']:+.2f} deg per "
            f"deg of flexion, {r['explained_deg']:.0f} deg of varus/valgus"
        )
        if r["method"] == "markers":
            msg = (
                f"{r['session']}: thigh marker of the {side} leg probably rotated: knee varus/valgus follows "
                f"flexion (r\u00b2 = {r['r2']:.2f}) {numbers}, in a conventional model's knee angles from the "
                f"markers). Check the {side} thigh wand / KAD alignment with the knee flexion axis and the "
                "lateral knee marker; if the thigh marker moved after the static, re-record it."
            )
        else:
            msg = (
                f"{r['session']}: knee varus/valgus of the {side} leg follows flexion in the model's knee angles "
                f"(r\u00b2 = {r['r2']:.2f}) {numbers}): the fitted knee flexion axis is misaligned with this "
                f"subject's knee (a rotated thigh or knee marker, or a marker set without a medial knee marker "
                "that cannot fix the axis). Read the knee varus/valgus of these trials with caution."
            )
        rows.append(
            _flag(
                "knee_crosstalk",
                r,
                r["r2"],
                "r2",
                opts.crosstalk_r2,
                msg,
                marker=f"{'R' if side == 'right' else 'L'}THI" if r["method"] == "markers" else None,
                segment=f"femur_{side[0]}",
                z=r["z"],
            )
        )
    return t[cols], _flags(rows)


def static_pose_check(clin: pd.DataFrame, opts: QCOptions):
    """Static stillness and pose (the seed's requirements) -> ``(table, flags)``, per session."""
    measures = {
        "static_marker_sd",
        "pelvis_obliquity",
        "heel_height_difference",
        "toe_height_difference",
        "knee_line_angle",
        "ankle_line_angle",
        "elbow_flexion",
    }
    cols = ["session", "subject", "measure", "side", "value", "unit", "threshold", "flagged"]
    x = clin[clin["measure"].isin(measures)] if len(clin) else clin
    if not len(x):
        return pd.DataFrame(columns=cols), _flags([])
    x = _details(x)
    limit = {
        "static_marker_sd": opts.max_static_sd_mm,
        "pelvis_obliquity": opts.max_pelvis_obliquity_deg,
        "heel_height_difference": opts.max_foot_height_difference_mm,
        "toe_height_difference": opts.max_foot_height_difference_mm,
        "knee_line_angle": opts.max_leg_line_angle_deg,
        "ankle_line_angle": opts.max_leg_line_angle_deg,
        "elbow_flexion": opts.max_elbow_flexion_deg,
    }
    x = x.assign(threshold=x["measure"].map(limit))
    v = x["value"].astype(float).abs()
    median_sd = x.get("d_median_mm", pd.Series(np.nan, index=x.index)).astype(float)
    moving = (x["measure"] == "static_marker_sd") & (median_sd > opts.max_static_median_sd_mm)
    x["flagged"] = (v > x["threshold"]) | moving
    rows = []
    for r in x[x["flagged"]].to_dict("records"):
        m, val, s = r["measure"], float(r["value"]), r["session"]
        if m == "static_marker_sd":
            msg = (
                f"{s}: the subject moved during the static trial: markers move {r.get('d_median_mm', np.nan):.0f} mm "
                f"(median RMS over {int(r.get('d_frames', 0))} frames), {r.get('d_marker')} {val:.0f} mm. The static "
                "must be still: re-record it, or cut it to a still part (the static frames are averaged)."
            )
        elif m == "pelvis_obliquity":
            msg = (
                f"{s}: the ASIS markers differ in height by {abs(val):.1f} deg in the static (the pelvis should be "
                "level, spec 3.1): a misplaced or mislabelled ASIS marker, or the subject not standing evenly."
            )
        elif m in ("heel_height_difference", "toe_height_difference"):
            what = m.split("_")[0]
            msg = (
                f"{s}: right and left {what} markers differ in height by {abs(val):.0f} mm in the static: standing "
                f"on tiptoe or a step, or a {what} marker placed higher on one foot."
            )
        elif m in ("knee_line_angle", "ankle_line_angle"):
            joint = m.split("_")[0]
            msg = (
                f"{s}: the {joint} markers' line is turned {val:.0f} deg from the ASIS line in the static, and the "
                f"{joint} centres come from the rule without medial markers, which assumes parallel legs (spec "
                f"5.2/5.3): stand with the legs parallel and the feet forward, or add the medial {joint} markers."
            )
        else:
            msg = (
                f"{s}: the {r['side']} elbow is flexed {val:.0f} deg in the static, and the elbow/wrist centre comes "
                "from the axis rule, which needs the arms at the side with the thumbs forward (spec 5.5/5.6)."
            )
        rows.append(
            _flag(
                "static_pose",
                r,
                val,
                r["unit"],
                r["threshold"],
                msg,
                marker=r.get("d_marker") if m == "static_marker_sd" else None,
            )
        )
    return x[cols].reset_index(drop=True), _flags(rows)


def hip_method_check(clin: pd.DataFrame, opts: QCOptions):
    """Bell / Davis / Harrington hip-centre distances vs the dataset -> ``(table, flags)``.

    Per method pair and side, robust z over the sessions (spread floor ``spread_floor_mm``);
    flagged when z > ``z_threshold`` and the distance is ``min_hip_method_dev_mm`` from the
    dataset median (at least ``min_subjects`` sessions).
    """
    cols = ["session", "subject", "side", "pair", "distance_mm", "dataset_median_mm", "z", "flagged"]
    x = clin[clin["measure"] == "hip_method_spread"] if len(clin) else clin
    if not len(x):
        return pd.DataFrame(columns=cols), _flags([])
    x = _details(x)
    pairs = [c for c in x.columns if c.startswith("d_") and c.endswith("_mm")]
    long = x.melt(
        id_vars=["session", "subject", "side"], value_vars=pairs, var_name="pair", value_name="distance_mm"
    )
    long = long.dropna(subset=["distance_mm"])
    long["pair"] = long["pair"].str[2:-3]
    key = long["pair"] + "/" + long["side"]
    med, _, z = _robust_z(long["distance_mm"], key, opts.spread_floor_mm)
    n = long.groupby(key)["session"].transform("nunique")
    long["dataset_median_mm"] = med
    long["z"] = np.where(n >= opts.min_subjects, z, np.nan)
    long["flagged"] = (long["z"].abs() > opts.z_threshold) & (
        (long["distance_mm"] - med).abs() >= opts.min_hip_method_dev_mm
    )
    rows = []
    bad = long[long["flagged"]]
    for (session, side), part in bad.groupby(["session", "side"], sort=True):
        part = part.assign(_a=part["z"].abs()).sort_values("_a", ascending=False)
        worst = part.iloc[0].to_dict()
        listed = "; ".join(
            f"{p['pair'].replace('_', '-').title()} {p['distance_mm']:.0f} mm (dataset median "
            f"{p['dataset_median_mm']:.0f} mm, robust z {p['z']:+.1f})"
            for p in part.to_dict("records")
        )
        rows.append(
            _flag(
                "hip_method_disagreement",
                worst,
                worst["distance_mm"],
                "mm",
                opts.z_threshold,
                f"{session}: the Bell, Davis and Harrington {side} hip centres disagree unlike the rest of the "
                f"dataset: {listed}. The rules weigh pelvis width and depth differently: a pelvis marker (ASIS, "
                "PSIS or sacrum) placed off its landmark moves them apart. Check the pelvis markers in the static.",
                segment="pelvis",
                z=worst["z"],
                median=worst["dataset_median_mm"],
            )
        )
    return long[cols].sort_values(["pair", "side", "session"]).reset_index(drop=True), _flags(rows)


def anthropometry_check(clin: pd.DataFrame, opts: QCOptions):
    """Stature implied by the scale factors, body-mass index, leg-length asymmetry -> ``(table, flags)``."""
    cols = ["session", "subject", "measure", "side", "value", "unit", "flagged"]
    x = (
        clin[clin["measure"].isin({"stature_ratio", "bmi", "leg_length_asymmetry", "leg_length"})]
        if len(clin)
        else clin
    )
    if not len(x):
        return pd.DataFrame(columns=cols), _flags([])
    x = _details(x)
    v = x["value"].astype(float)
    lo, hi = opts.min_bmi, opts.max_bmi
    x["flagged"] = (
        ((x["measure"] == "stature_ratio") & ((v - 1.0).abs() > opts.max_stature_error))
        | ((x["measure"] == "bmi") & ((v < lo) | (v > hi)))
        | ((x["measure"] == "leg_length_asymmetry") & (v.abs() > opts.max_leg_asymmetry))
    )
    rows = []
    for r in x[x["flagged"]].to_dict("records"):
        s, val, m = r["session"], float(r["value"]), r["measure"]
        if m == "stature_ratio":
            msg = (
                f"{s}: the scale factors make the subject {r.get('d_implied_m', np.nan):.2f} m tall, the personal "
                f"data say {r.get('d_entered_m', np.nan):.2f} m ({100 * (val - 1):+.0f} %). Check the entered height "
                "(units?) and the markers that size the legs and trunk."
            )
            thr = opts.max_stature_error
        elif m == "bmi":
            msg = f"{s}: body-mass index {val:.1f} kg/m\u00b2 from the personal data: check mass and height (units?)."
            thr = hi if val > hi else lo
        else:
            msg = (
                f"{s}: right and left legs (hip to ankle centre) differ by {100 * val:+.1f} %: a misplaced knee, "
                "ankle or pelvis marker on one side, or a real leg-length difference (check the notes)."
            )
            thr = opts.max_leg_asymmetry
        rows.append(_flag("anthropometry", r, val, r["unit"], thr, msg))
    return x[cols].reset_index(drop=True), _flags(rows)


def clinical_checks(clin: pd.DataFrame, opts: QCOptions) -> tuple[dict[str, pd.DataFrame], pd.DataFrame]:
    """Every clinical marker-placement check: ``({table name: table}, flags)``."""
    tables, flags = {}, []
    for name, fn in (
        ("knee_crosstalk", crosstalk_check),
        ("static_pose", static_pose_check),
        ("hip_methods", hip_method_check),
        ("anthropometry", anthropometry_check),
    ):
        table, f = fn(clin, opts)
        tables[name] = table
        if len(f):
            flags.append(f)
    return tables, (pd.concat(flags, ignore_index=True) if flags else _flags([]))


def ik_event_check(events: pd.DataFrame, opts: QCOptions):
    """What the robust IK found in the motion trials -> ``(table, flags)``.

    ``events``: concatenated ``<stem>_ik_events.csv`` (pipeline/ik/events.py) with session,
    subject and trial.  Flags: ``marker_outlier`` (a marker rejected in more than
    ``max_rejected_fraction`` of the frames it was seen in), ``label_swap`` (always),
    ``ik_flip`` (a jump of the joint angles that stays: warning; one re-solved: info),
    ``coordinate_at_bound`` (resting on a bound in more than ``max_at_bound_fraction`` of
    the frames).  Unwrapped coordinates are in the table only (the pose is unchanged).
    """
    cols = ["session", "subject", "trial", "kind", "names", "first_frame", "last_frame", "first_time_s"]
    cols += ["last_time_s", "frames", "fraction", "fixed", "detail", "message", "flagged"]
    if not len(events):
        return pd.DataFrame(columns=cols), _flags([])
    e = events.copy()
    e["names"] = e["names"].fillna("").astype(str)
    e["detail"] = e["detail"].fillna("").astype(str)
    fixed = e["fixed"].astype(str).str.lower().isin(("true", "1"))
    kind = e["kind"]
    e["flagged"] = (
        ((kind == "marker_outlier") & (e["fraction"] > opts.max_rejected_fraction))
        | (kind == "label_swap")
        | ((kind == "flip") & ~fixed)  # a re-solved flip needs no check: ik_events only
        | ((kind == "coordinate_at_bound") & (e["fraction"] > opts.max_at_bound_fraction))
    )
    rows = []
    for r, fx in zip(e.itertuples(index=False), fixed):
        if not r.flagged:
            continue
        where = f"{r.session}/{r.trial}"
        frames = (
            f"frame {int(r.first_frame)}"
            if r.first_frame == r.last_frame
            else (f"frames {int(r.first_frame)}-{int(r.last_frame)}")
        )
        names = r.names.split(";") if r.names else []
        base = {
            "severity": "warning",
            "session": r.session,
            "subject": r.subject,
            "trial": r.trial,
            "keyword": None,
            "segment": None,
            "dataset_median": np.nan,
            "deviation_mm": np.nan,
            "z": np.nan,
        }
        if r.kind == "marker_outlier":
            pct = 100.0 * r.fraction
            rows.append(
                {
                    **base,
                    "check": "marker_outlier",
                    "marker": names[0] if names else None,
                    "value": r.fraction,
                    "unit": "fraction",
                    "threshold": opts.max_rejected_fraction,
                    "message": (
                        f"{where}: {r.names} rejected in {pct:.0f} % of the frames of {r.trial} "
                        f"({frames}; {r.detail}): mislabelled, moved or fell off -- check the labelling "
                        f"from frame {int(r.first_frame)} (t = {r.first_time_s:.3f} s)."
                    ),
                }
            )
        elif r.kind == "label_swap":
            a, b = (names + ["?", "?"])[:2]
            rows.append(
                {
                    **base,
                    "check": "label_swap",
                    "marker": f"{a}<->{b}",
                    "value": float(r.frames),
                    "unit": "frames",
                    "threshold": np.nan,
                    "message": (
                        f"{where}: labels {a} and {b} exchanged in {frames} (t = {r.first_time_s:.3f}-"
                        f"{r.last_time_s:.3f} s, {int(r.frames)} frames). "
                        + (
                            "The IK outputs fit them the other way round ([ik] fix_swaps); correct the "
                            "labels in the capture software."
                            if fx
                            else "Both were left out of those frames; correct the labels (or set "
                            "[ik] fix_swaps = true)."
                        )
                    ),
                }
            )
        elif r.kind == "flip":
            rows.append(
                {
                    **base,
                    "check": "ik_flip",
                    "marker": None,
                    "value": float(r.frames),
                    "unit": "frames",
                    "threshold": np.nan,
                    "message": (
                        f"{where}: joint angles jump between frames in {frames} "
                        f"(t = {r.first_time_s:.3f} s). Check the markers there (swapped or misplaced "
                        "labels, a segment with too few markers)."
                    ),
                }
            )
        else:  # coordinate_at_bound
            rows.append(
                {
                    **base,
                    "check": "coordinate_at_bound",
                    "marker": None,
                    "segment": r.names,
                    "value": r.fraction,
                    "unit": "fraction",
                    "threshold": opts.max_at_bound_fraction,
                    "message": (
                        f"{where}: {r.names} rests {r.detail} in {100.0 * r.fraction:.0f} % of the frames. "
                        "The model may not match the subject or the markers: check the scaling, the "
                        "marker offsets and the coordinate's range."
                    ),
                }
            )
    return e[cols].reset_index(drop=True), _flags(rows)


#: what each trial finding means for the person reading the flags
_FINDING_WHAT = {
    "trial_failed": "unreadable, left out of the session (its other trials were processed)",
    "trial_truncated": "truncated: fewer frames than its header declares; the frames present were used",
    "units_corrected": "wrong length unit: the body sizes show another unit; read in that unit",
}


def finding_flags(findings: pd.DataFrame) -> pd.DataFrame:
    """One flag per trial finding (``FINDING_COLUMNS`` rows): ``trial_failed`` (error),
    ``trial_truncated`` (error, or warning for at most 1 % of the frames missing),
    ``units_corrected`` (error).  ``value``: frames used (truncated) or the unit factor."""
    rows = []
    for r in findings.itertuples(index=False):
        what = _FINDING_WHAT.get(r.code, r.code)
        fix = f" Fix: {r.fix}" if isinstance(r.fix, str) and r.fix else ""
        if r.code == "trial_truncated":
            value, unit = r.frames, "frames"
            threshold = r.declared_frames
        elif r.code == "units_corrected":
            value, unit, threshold = r.factor, "factor", np.nan
        else:
            value, unit, threshold = np.nan, None, np.nan
        rows.append(
            {
                "severity": r.severity,
                "check": r.code,
                "session": r.session,
                "subject": r.subject,
                "trial": r.file,
                "marker": None,
                "keyword": None,
                "segment": None,
                "value": value,
                "unit": unit,
                "dataset_median": np.nan,
                "deviation_mm": np.nan,
                "z": np.nan,
                "threshold": threshold,
                "message": f"{r.session}/{r.file}: {what}: {r.message}.{fix}",
            }
        )
    return _flags(rows)
