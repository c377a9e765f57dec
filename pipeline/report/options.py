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
