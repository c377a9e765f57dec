"""Planted faults for synthetic archives: a misplaced marker, a damaged trial file.

    misplace_marker(subjects, s, marker, delta, motions_only=False) -> SyntheticSubjects
    cut_file(path, keep_bytes) -> Path

A **misplaced marker** is moved by ``delta`` (m) **in its segment frame** in every trial
of subject ``s``: the measured positions get ``fk(offset + delta) - fk(offset)`` added
frame by frame, so noise, gaps and the rigid-body relation stay as generated, and the
returned subjects' true offsets include the move (the truth is where the marker is).
With ``motions_only`` the marker moves after the static (offsets unchanged): a marker
that slipped or was re-attached between the trials.

A **damaged file** is a trial cut after ``keep_bytes`` bytes, as an interrupted copy or
export leaves it.  Cut inside a C3D header, no reader can recover a frame of it, so the
session fails at load with the file named and the fix (re-export) -- the sample archive's
broken session (``data_samples/README.md``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from ..core.atomic import atomic_write_bytes
from ..model.kinematics import fk
from .subjects import SyntheticSubjects

__all__ = ["misplace_marker", "cut_file"]


def misplace_marker(
    subjects: SyntheticSubjects,
    s: int,
    marker: str,
    delta: tuple[float, float, float],
    *,
    motions_only: bool = False,
) -> SyntheticSubjects:
    """Subjects with model marker ``marker`` of subject ``s`` moved by ``delta`` (segment frame, m)."""
    m = subjects.model
    i = m.marker_index[marker]
    off_new = subjects.offsets.clone()
    off_new[s, i] += torch.tensor(delta, dtype=off_new.dtype)
    trials = []
    for k, tr in enumerate(subjects.trials):
        if motions_only and k == 0:  # trials[0] is the static
            trials.append(tr)
            continue
        q = tr.q[s]
        F = q.shape[0]
        sc = subjects.scale[s].expand(F, -1, -1)
        active = subjects.active[s].expand(F, -1)
        a = fk(subjects.compiled, q, sc, subjects.offsets[s].expand(F, -1, -1), active=active).markers
        b = fk(subjects.compiled, q, sc, off_new[s].expand(F, -1, -1), active=active).markers
        pos = tr.positions.clone()
        ok = tr.mask[s, :, i]
        pos[s, ok, i] += (b[ok, i] - a[ok, i]).to(pos.dtype)
        trials.append(dataclasses.replace(tr, positions=pos))
    return dataclasses.replace(
        subjects, trials=tuple(trials), offsets=subjects.offsets if motions_only else off_new
    )


def cut_file(path: str | Path, keep_bytes: int) -> Path:
    """Keep the first ``keep_bytes`` bytes of ``path`` (a file cut short)."""
    p = Path(path)
    data = p.read_bytes()
    if not 0 < keep_bytes < len(data):
        raise ValueError(f"keep_bytes must be in 1..{len(data) - 1} for {p}")
    return atomic_write_bytes(p, data[:keep_bytes])
