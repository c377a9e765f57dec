"""The gait stage: events, cycles, normalised joint angles and spatiotemporal parameters.

    analyse_trial(positions, keywords, rate, first_frame, q, names, rotational, file_events=...)
        -> TrialGait (.events_table(), .cycles_table(), .curves_table(), .status)
    analyse_subject(batch, s, ik_results, options) -> SubjectGait (.tables(): events, cycles,
        curves, mean_curves, spatiotemporal_summary, trials)
    detect_events(gait_markers(positions, keywords, rate, first_frame)) -> Detection
    GaitAnalysisOptions                                   the [gait] section

Layer: between ``static`` and ``report`` (it reads the io batch and IK results and
writes nothing).  Methods, equations, sources and measured errors: ``docs/gait.md``.
"""

from __future__ import annotations

from ..core.lazy import lazy_exports

_LAZY = {
    "analyse_trial": ".analysis",
    "analyse_subject": ".analysis",
    "TrialGait": ".analysis",
    "SubjectGait": ".analysis",
    "side_coordinates": ".analysis",
    "SPATIOTEMPORAL_UNITS": ".analysis",
    "Cycle": ".cycles",
    "find_cycles": ".cycles",
    "normalise": ".cycles",
    "spatiotemporal": ".cycles",
    "Detection": ".events",
    "detect_events": ".events",
    "GaitMarkers": ".markers",
    "gait_markers": ".markers",
    "GaitAnalysisOptions": ".options",
}
__all__ = list(_LAZY)

__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
