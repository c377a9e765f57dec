"""``QCOptions``: thresholds of the dataset QC (run-config section ``[qc]``).

Millimetres and seconds here because these are reporting thresholds people
type; the QC converts once.  Each field is declared once, with its default,
bounds and help (:mod:`pipeline.core.config`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core.config import Options, setting

__all__ = ["QCOptions"]


@dataclass(frozen=True)
class QCOptions(Options, section="qc", doc="Dataset QC thresholds (`mocap run`, `mocap qc`)"):
    """Thresholds of :func:`pipeline.report.qc.compute_qc` (the ``[qc]`` keys)."""

    z_threshold: float = setting(
        3.5,
        "misplaced markers: flag a marker offset whose robust z-score (|x - median| / (1.4826 MAD), "
        "largest axis) exceeds this ...",
        gt=0.0,
    )
    min_offset_mm: float = setting(
        15.0, "... and which is at least this far from the dataset median (mm)", ge=0.0
    )
    spread_floor_mm: float = setting(
        2.0,
        "smallest robust spread used for z-scores (mm; keeps a tight dataset from flagging millimetres)",
        gt=0.0,
    )
    min_subjects: int = setting(5, "a marker keyword needs this many subjects for offset statistics", ge=3)
    max_static_residual_mm: float = setting(
        20.0,
        "flag a marker with model offsets (critical markers) whose static-fit residual exceeds this (mm)",
        gt=0.0,
    )
    max_ik_residual_mm: float = setting(
        20.0,
        "flag a marker whose median IK residual over a session's motion frames exceeds this (mm)",
        gt=0.0,
    )
    max_missing_fraction: float = setting(
        0.2,
        "flag a marker missing in more than this fraction of a motion trial's frames",
        gt=0.0,
        le=1.0,
    )
    max_gap_s: float = setting(0.5, "flag a gap longer than this in a motion trial (s)", gt=0.0)
    max_asymmetry: float = setting(
        0.05, "flag left/right scale factors differing by more than this fraction of their mean", gt=0.0
    )
    max_rigid_change_mm: float = setting(
        15.0,
        "flag a marker whose distances to markers on the same rigid body change by more than this (mm) "
        "between the static and a motion trial (it was moved after the static; spec 2)",
        gt=0.0,
    )
    # clinical QC of marker placement (report/qc_checks.py; measures: pipeline/gait/clinical.py)
    crosstalk_r2: float = setting(
        0.6,
        "knee crosstalk: flag a side whose knee varus/valgus follows flexion over swing with r^2 >= this ...",
        gt=0.0,
        le=1.0,
    )
    crosstalk_min_deg: float = setting(
        10.0, "... and flexion explains at least this much varus/valgus per swing (deg)", gt=0.0
    )
    max_static_sd_mm: float = setting(
        20.0,
        "static stillness: flag a marker moving more than this (RMS SD over the static frames, mm)",
        gt=0.0,
    )
    max_static_median_sd_mm: float = setting(
        6.0,
        "static stillness: flag when the median marker moves more than this (the whole subject, mm)",
        gt=0.0,
    )
    max_pelvis_obliquity_deg: float = setting(
        5.0, "static pose: flag an ASIS line tilted more than this (deg; spec 3.1: the pelvis level)", gt=0.0
    )
    max_foot_height_difference_mm: float = setting(
        30.0, "static pose: flag right/left heel or toe heights differing by more than this (mm)", gt=0.0
    )
    max_leg_line_angle_deg: float = setting(
        10.0,
        "static pose: flag knee or ankle marker lines turned more than this from the ASIS line where a "
        "knee/ankle rule without medial markers needs parallel legs (deg; spec 5.2/5.3)",
        gt=0.0,
    )
    max_elbow_flexion_deg: float = setting(
        30.0,
        "static pose: flag an elbow flexed more than this where an elbow/wrist axis rule needs the arms "
        "straight at the side (deg; spec 5.5/5.6)",
        gt=0.0,
    )
    min_hip_method_dev_mm: float = setting(
        6.0,
        "hip-method disagreement: flag a Bell/Davis/Harrington hip-centre distance this far from the "
        "dataset's median (mm) and beyond z_threshold",
        gt=0.0,
    )
    max_stature_error: float = setting(
        0.10,
        "flag a stature implied by the scale factors more than this fraction off the entered one",
        gt=0.0,
    )
    max_leg_asymmetry: float = setting(
        0.04, "flag right/left leg lengths (hip to ankle centre) differing by more than this fraction", gt=0.0
    )
    min_bmi: float = setting(13.0, "flag a body-mass index (mass / height^2) below this (kg/m^2)", gt=0.0)
    max_bmi: float = setting(45.0, "flag a body-mass index (mass / height^2) above this (kg/m^2)", gt=0.0)
    max_rejected_fraction: float = setting(
        0.05,
        "flag a marker the robust IK rejected (far from the model, frozen, at the origin, duplicated) in "
        "more than this fraction of the motion-trial frames it was seen in (marker_outlier)",
        ge=0.0,
        le=1.0,
    )
    max_at_bound_fraction: float = setting(
        0.5,
        "flag a coordinate resting on a bound of its range in more than this fraction of a motion "
        "trial's frames (coordinate_at_bound: model or markers do not match the subject)",
        gt=0.0,
        le=1.0,
    )
