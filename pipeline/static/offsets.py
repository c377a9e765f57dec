"""Marker roles and personalised marker offsets from the fitted static pose.

Spec section 1/2 roles: *critical* markers define the joint centres and the fit
and keep their scaled model offsets (SIMM places them "in their corresponding
locations" and then scales; ``[static] critical_offsets = "measured"`` measures
them like the others instead; a critical marker the fit did not use -- the head's
when the head is not scaled on its own -- is measured too); *semi-critical* and *optional* markers get the
offset measured in their segment frame at the fitted pose,
``o = R_seg^T (y - p_seg)``; *fixed* markers keep the model offset scaled with
the segment.  A marker absent from the static trial (or on a part that is not
loaded) keeps its scaled model offset and is not personalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.vocabulary import Vocabulary
from ..model.compile import CompiledModel
from ..model.kinematics import fk
from ..model.spec import Model

__all__ = ["ROLES", "marker_roles", "OffsetResult", "compute_offsets"]

ROLES = ("critical", "semi-critical", "optional", "fixed")


def marker_roles(model: Model, vocabulary: Vocabulary) -> tuple[str, ...]:
    """Role of each model marker: its keyword's role (``configs/markers.toml``), ``optional``
    without a keyword; a model marker flagged ``fixed`` is ``fixed`` unless it is critical."""
    out = []
    by_name = vocabulary.keywords_for([mk.name for mk in model.markers])  # as core/matching.py
    for mk, name_kw in zip(model.markers, by_name):
        kw = mk.keyword or name_kw
        role = vocabulary.info(kw).role if kw is not None and vocabulary.is_keyword(kw) else "optional"
        if mk.fixed and role != "critical":
            role = "fixed"
        out.append(role)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class OffsetResult:
    """offsets ``(S, M, 3)`` in the scaled segment frames; personalised ``(S, M)``;
    residuals ``(S, M)`` distance observed -> model marker (scaled model offset) at the
    fitted pose, 0 where not observed; segment rotations ``(S, Nseg, 3, 3)`` and
    positions ``(S, Nseg, 3)`` and the model markers ``(S, M, 3)`` (scaled model
    offsets) at the fitted pose."""

    offsets: torch.Tensor
    personalised: torch.Tensor
    residuals: torch.Tensor
    seg_R: torch.Tensor
    seg_p: torch.Tensor
    model_markers: torch.Tensor


def compute_offsets(
    cm: CompiledModel,
    q: torch.Tensor,
    scale: torch.Tensor,
    free: torch.Tensor,
    targets: torch.Tensor,
    observed: torch.Tensor,
    roles: tuple[str, ...],
    usable: torch.Tensor,
    *,
    critical_measured: bool,
    in_fit: torch.Tensor | None = None,
) -> OffsetResult:
    """``q (S, C)``, ``scale (S, Nseg, 3)``, ``free (S, C)``, ``targets (S, M, 3)``,
    ``observed (S, M)``; ``usable (S, M)``: marker on a loaded part of a fitted subject;
    ``in_fit (S, M)``: the marker had a weight in the static fit (None: every critical
    marker did).  A critical marker left out of the fit (the head's when the head is not
    scaled on its own) placed nothing, so its scaled model offset is a guess: it is
    measured like an optional marker's."""
    dt = q.dtype
    res = fk(cm, q, scale, active=free)
    assert res.rotations is not None and res.positions is not None  # segments=True (default)
    seg = cm.marker_seg
    R = res.rotations[:, seg]  # (S, M, 3, 3)
    p = res.positions[:, seg]  # (S, M, 3)
    measured = (R.transpose(-1, -2) @ (targets - p).unsqueeze(-1)).squeeze(-1)
    model_off = cm.marker_offset.to(dt) * scale[:, seg]
    role = torch.tensor([ROLES.index(r) for r in roles])
    own = (role == ROLES.index("semi-critical")) | (role == ROLES.index("optional"))
    crit = role == ROLES.index("critical")
    if critical_measured:
        own = own | crit
    own = own.unsqueeze(0).expand_as(observed)
    if in_fit is not None:
        own = own | (crit.unsqueeze(0) & ~in_fit)
    personalised = own & observed & usable
    offsets = torch.where(personalised.unsqueeze(-1), measured, model_off)
    resid = torch.where(observed, (res.markers - targets).norm(dim=-1), torch.zeros((), dtype=dt))
    return OffsetResult(offsets, personalised, resid, res.rotations, res.positions, res.markers)
