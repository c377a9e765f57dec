"""Small synthetic archives for the archive/QC tests (pipeline.synth), with optional misplaced
markers (:func:`pipeline.synth.faults.misplace_marker`: moved in the segment frame, every trial)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.synth import ARCHIVE_OPTIONS, ARCHIVE_PLANS, make_subjects, write_session
from pipeline.synth.faults import misplace_marker

#: short trials: tests stay fast, > 1 s of gait is not needed here
TINY = dataclasses.replace(ARCHIVE_OPTIONS, static_frames=30, motion_frames=25, motions=1)


def write_test_archive(
    root: Path,
    n: int = 6,
    *,
    seed: int = 7,
    options=TINY,
    plans=ARCHIVE_PLANS,
    misplace: dict[int, dict[str, tuple[float, float, float]]] | None = None,
    moved: dict[int, dict[str, tuple[float, float, float]]] | None = None,
) -> list[Path]:
    """``n`` session folders under ``root`` (plans cycle); ``misplace = {s: {marker: delta_m}}``;
    ``moved``: the same, but only in the motion trials (marker moved after the static)."""
    pl = [plans[s % len(plans)] for s in range(n)]
    subj = make_subjects(
        "full_body", n, seed, options=options, markers=[p.markers for p in pl], remove=[p.remove for p in pl]
    )
    for s, moves in (misplace or {}).items():
        for marker, delta in moves.items():
            subj = misplace_marker(subj, s, marker, delta)
    for s, moves in (moved or {}).items():
        for marker, delta in moves.items():
            subj = misplace_marker(subj, s, marker, delta, motions_only=True)
    root.mkdir(parents=True, exist_ok=True)
    return [write_session(root / subj.names[s], subj, s, pl[s].layout) for s in range(n)]
