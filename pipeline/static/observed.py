"""The static trials of a batch as the static stage sees them: presence, averages, per-frame points.

Presence rule (documented in ``docs/algorithms.md``): a frame is *usable* when
at least one marker is valid in it (NaN-only frames are dropped); a marker is
*present* when it is valid in at least ``min_present_fraction`` (default 50 %)
of the usable frames.  Averages are over the marker's own valid frames.

Points are handed to the joint-centre maths as ``(S, F + 1, 3)``: the F static
frames followed by one extra "frame" holding the averaged position, so one
evaluation of a formula gives the per-frame centres and the centre of the
averaged markers (used when no single frame has all of a method's markers).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.names import NameIndex
from ..core.reduce import ordered_sum
from ..io.batch import SessionBatch

__all__ = ["Point", "StaticObservations", "observe"]


@dataclass(frozen=True)
class Point:
    """One keyword across subjects: ``xyz (S, F+1, 3)`` (last = average), ``valid (S, F+1)``,
    ``present (S,)``.  Zero and invalid where the marker is missing."""

    xyz: torch.Tensor
    valid: torch.Tensor
    present: torch.Tensor

    @property
    def mean(self) -> torch.Tensor:
        """``(S, 3)`` averaged position."""
        return self.xyz[:, -1]


@dataclass(frozen=True, eq=False)
class StaticObservations:
    """Static frames of S subjects over the batch's K markers.

    positions ``(S, F, K, 3)``, mask ``(S, F, K)`` (valid samples of usable frames),
    usable ``(S, F)``, fraction ``(S, K)`` valid share of the usable frames,
    present ``(S, K)``, mean ``(S, K, 3)`` (0 where never valid); source_names ``(S,)`` the
    file marker name of each column per subject (None where absent; for the mapping
    assistant's messages).
    """

    keywords: NameIndex
    positions: torch.Tensor
    mask: torch.Tensor
    usable: torch.Tensor
    fraction: torch.Tensor
    present: torch.Tensor
    mean: torch.Tensor
    source_names: tuple = ()

    @property
    def n_subjects(self) -> int:
        return int(self.positions.shape[0])

    def column(self, keyword: str) -> int | None:
        return self.keywords._index.get(keyword)  # noqa: SLF001 - NameIndex lookup without raising

    def point(self, keyword: str) -> Point:
        """The keyword's :class:`Point` (all invalid when the batch has no such column)."""
        c = self.column(keyword)
        S, F = self.positions.shape[:2]
        if c is None:
            z = torch.zeros(S, F + 1, 3, dtype=self.positions.dtype)
            return Point(z, torch.zeros(S, F + 1, dtype=torch.bool), torch.zeros(S, dtype=torch.bool))
        xyz = torch.cat([self.positions[:, :, c], self.mean[:, c].unsqueeze(1)], 1)
        pres = self.present[:, c]
        valid = torch.cat([self.mask[:, :, c] & pres.unsqueeze(1), pres.unsqueeze(1)], 1)
        return Point(xyz, valid, pres)

    def has(self, keyword: str) -> torch.Tensor:
        """``(S,)`` bool present."""
        c = self.column(keyword)
        return self.present[:, c] if c is not None else torch.zeros(self.n_subjects, dtype=torch.bool)


def observe(batch: SessionBatch, min_present_fraction: float, dtype=torch.float64) -> StaticObservations:
    """Presence, usable frames and averages of ``batch.static`` (see the module docstring)."""
    st = batch.static
    pos = st.positions.to(dtype)
    S, F = pos.shape[:2]
    real = torch.arange(F).unsqueeze(0) < st.n_frames.unsqueeze(1)  # (S, F) not padding
    mask = st.mask & real.unsqueeze(-1) & st.present.view(S, 1, 1)
    usable = mask.any(-1)
    mask = mask & usable.unsqueeze(-1)
    n_usable = usable.sum(1, keepdim=True)  # (S, 1)
    count = mask.sum(1)  # (S, K)
    fraction = count.to(dtype) / n_usable.clamp_min(1).to(dtype)
    # a tiny slack so that exactly 50 % counts as present
    present = (count > 0) & (fraction >= min_present_fraction - 1e-12)
    # the batch holds zeros wherever its mask is False (and frames that are not usable have no
    # valid sample), so plain sums are masked sums; summed in frame order so that a subject's
    # average does not depend on its batch mates' padding (core/reduce.py)
    mean = ordered_sum(pos, 1) / count.clamp_min(1).unsqueeze(-1).to(dtype)
    return StaticObservations(
        batch.keywords, pos, mask, usable, fraction, present, mean, tuple(st.source_names)
    )
