"""Motion trials of a :class:`SessionBatch` solved with each subject's scaled model.

Spec §2: for motion trials every marker is optional.  Each subject's frames
use that subject's scale factors, personalised marker offsets and free
coordinates (from :func:`pipeline.process_static`); markers on parts that were
not loaded, and subjects whose static failed, get weight 0 (their frames come
back unsolved with status ``too_few_markers`` rather than silently guessed).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import torch

from ..io.batch import SessionBatch, take_columns
from ..model.spec import Model
from .api import IKOptions, solve_ik
from .result import IKResult

__all__ = ["solve_motions", "motion_targets"]


def motion_targets(model, batch: SessionBatch, t: int, columns: torch.Tensor | None = None):
    """Slot ``t`` aligned to ``model.markers``: ``targets (S, F, M, 3)``, ``mask (S, F, M)``,
    ``frames (S,)`` (0 for subjects without a t-th trial), ``time (S, F)``.  Markers are
    paired by ``columns (S, M)`` (the static stage's pairing,
    :meth:`~pipeline.static.ScaledSubjects.batch_columns`, which includes the markers it
    attached), by default :meth:`SessionBatch.model_columns` (the rule ``mocap ik`` uses too)."""
    tb = batch.motions[t]
    cols = batch.model_columns(model.markers) if columns is None else columns  # (S, M)
    have = cols >= 0
    c = cols.clamp_min(0)
    Y = take_columns(tb.positions, c, 2)  # (S, F, M, 3)
    mask = take_columns(tb.mask, c, 2) & have.unsqueeze(1)
    frames = torch.where(tb.present, tb.n_frames, torch.zeros_like(tb.n_frames))
    F = Y.shape[1]
    time = (
        tb.first_frames.to(torch.float64).unsqueeze(1) - 1 + torch.arange(F, dtype=torch.float64)
    ) / tb.rates.to(torch.float64).unsqueeze(1)
    real = torch.arange(F).unsqueeze(0) < frames.unsqueeze(1)
    time = torch.where(real, time, torch.full_like(time, float("nan")))
    return Y, mask, frames, time


class ScaledInputs(Protocol):
    """What :func:`solve_motions` reads of a :class:`~pipeline.static.ScaledSubjects`
    (a protocol: the static layer sits above this one)."""

    @property
    def subjects(self) -> Sequence[str]: ...
    @property
    def model(self) -> Model: ...
    @property
    def ok(self) -> torch.Tensor: ...  # (S,) bool
    @property
    def marker_active(self) -> torch.Tensor: ...  # (S, M) bool
    @property
    def scale(self) -> torch.Tensor: ...  # (S, Nseg, 3)
    @property
    def offsets(self) -> torch.Tensor: ...  # (S, M, 3)
    @property
    def free(self) -> torch.Tensor: ...  # (S, C) bool
    def batch_columns(self, batch: SessionBatch) -> torch.Tensor: ...  # (S, M) long, -1 missing


def solve_motions(
    scaled: ScaledInputs,
    batch: SessionBatch,
    *,
    options: IKOptions = IKOptions(),
    progress: Callable[[int, int, int], object] | None = None,
) -> list[IKResult]:
    """One :class:`IKResult` per motion slot ``t`` (rows = subjects of the batch).

    ``scaled`` is the :class:`~pipeline.static.ScaledSubjects` of the same batch;
    ``progress(t, done, total)``.
    """

    def slot_progress(t: int) -> Callable[[int, int], object] | None:
        if progress is None:
            return None
        return lambda done, total: progress(t, done, total)

    if tuple(scaled.subjects) != tuple(batch.subjects):
        raise ValueError("scaled subjects and batch subjects differ (use the same batch)")
    model = scaled.model
    base_w = torch.tensor([m.weight for m in model.markers], dtype=torch.float64)
    ok = scaled.ok.to(torch.bool)
    weights = base_w.unsqueeze(0) * scaled.marker_active.to(torch.float64) * ok.unsqueeze(1).to(torch.float64)
    cols = scaled.batch_columns(batch)
    out = []
    for t in range(len(batch.motions)):
        Y, mask, frames, time = motion_targets(model, batch, t, cols)
        r = solve_ik(
            model,
            Y,
            mask,
            scale=scaled.scale,
            offsets=scaled.offsets,
            weights=weights,
            active=scaled.free,
            frames=frames,
            time=time,
            subject_names=batch.subjects,
            options=options,
            progress=slot_progress(t),
        )
        out.append(r)
    return out
