"""``GaitAnalysisOptions``: the settings of the gait stage (run-config section ``[gait]``).

Seconds, hertz, metres and percent of the gait cycle, as people type them.  Each field
is declared once, with its default, bounds and help (:mod:`pipeline.core.config`); the
methods and their sources are in ``docs/gait.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from ..core.config import Options, setting
from ..core.errors import ConfigError

__all__ = ["GaitAnalysisOptions", "EVENT_CHOICES", "METHOD_CHOICES"]

EventSource = Literal["auto", "file", "detect"]
DetectionMethod = Literal["auto", "zeni", "velocity"]
EVENT_CHOICES: tuple[str, ...] = get_args(EventSource)
METHOD_CHOICES: tuple[str, ...] = get_args(DetectionMethod)


@dataclass(frozen=True)
class GaitAnalysisOptions(
    Options, section="gait", doc="Gait events, cycles and spatiotemporal parameters (pipeline/gait/)"
):
    """Settings of :mod:`pipeline.gait` (the ``[gait]`` keys)."""

    events: EventSource = setting(
        "auto",
        'gait events: "auto" (the file\'s foot strikes/offs for a side that has both, else detected), '
        '"file" (only the file\'s), "detect" (always detected from the kinematics)',
    )
    method: DetectionMethod = setting(
        "auto",
        'event detection: "auto" (Zeni et al. 2008 when pelvis, heel and toe markers are there and its '
        'events pass the checks, else the foot-velocity method), "zeni", "velocity"',
    )
    lowpass_hz: float = setting(
        7.0, "cut-off of the zero-phase Butterworth applied before detection (Hz)", gt=0.0
    )
    max_gap_s: float = setting(
        0.1, "marker gaps up to this long are interpolated before detection (s)", gt=0.0
    )
    min_stride_s: float = setting(0.4, "shortest plausible stride (gait cycle) duration (s)", gt=0.0)
    max_stride_s: float = setting(3.0, "longest plausible stride duration (s)", gt=0.0)
    max_stride_deviation: float = setting(
        0.35,
        "a cycle whose duration differs from the median of its side by more than this fraction is rejected",
        gt=0.0,
    )
    min_stance_percent: float = setting(
        20.0, "shortest plausible stance phase (% of the cycle)", gt=0.0, le=99.0
    )
    max_stance_percent: float = setting(
        90.0, "longest plausible stance phase (% of the cycle)", gt=0.0, le=99.0
    )
    min_heel_excursion_m: float = setting(
        0.08,
        "a trial is gait only if the heel moves at least this far fore-aft relative to the pelvis (m)",
        gt=0.0,
    )
    max_turn_deg: float = setting(
        30.0,
        "a cycle during which the walking direction turns by more than this is kept but left out of the "
        "averages (deg; turns at the end of a walkway)",
        gt=0.0,
    )
    min_progression_speed: float = setting(
        0.25,
        "below this median pelvis speed a trial with cycles is on a treadmill (or in place): stride length "
        "and walking speed are not computed (m/s)",
        gt=0.0,
    )
    points: int = setting(101, "samples per normalised cycle (101 = 0, 1, ..., 100 %)", ge=11)

    def __post_init__(self) -> None:
        if self.min_stride_s >= self.max_stride_s:
            raise ConfigError("[gait] min_stride_s must be below max_stride_s")
        if self.min_stance_percent >= self.max_stance_percent:
            raise ConfigError("[gait] min_stance_percent must be below max_stance_percent")
