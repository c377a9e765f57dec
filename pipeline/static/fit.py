"""Static fit: the scaled model placed in each subject's averaged static markers.

SIMM (spec section 2): after scaling, "a least-squares optimization fits the
model within the cloud of static trial markers, considering only the critical
markers".  One frame per subject -- every marker averaged over its valid static
frames -- solved for all subjects at once with :func:`pipeline.ik.solve_ik`:
weights = the model's marker weights for present critical markers of loaded
components, 0 for everything else; free coordinates = the component mask.

Only the part of the tree that carries weighted markers matters: the fit runs
on the model *pruned* to the segments with a weighted marker (in any subject)
and their ancestors, and to those markers.  The coordinates of the pruned
branches move no weighted marker, so the full-model solver would hold them at
their start value (the default) anyway; they get the default here.  For the
full-body model without hand markers this halves the coordinates and cuts the
markers from 130 to ~25, which is most of the fit's cost.

A weak prior pulls every rotational coordinate below the root joint towards its
default (the reference static pose): cost ``+ pose_prior * sum (q_j - default_j)^2``
(``[static] pose_prior``, default 1e-5 per rad^2 -- one radian costs as much as
3 mm of marker RMS).  Critical markers leave some rotations nearly free (a
straight arm's axial rotation, the forearm's pronation with one wrist marker);
without the prior they drift to their bounds and the optional markers' offsets
are measured in a nonsensical pose.  On the real statics it also lowered the fit
RMS (gait2392 subject01: 22.7 -> 14.7 mm; unregularised LM stopped in a worse
minimum at the joint limits).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..ik.api import CoordinateTask, IKOptions, solve_ik
from ..ik.status import STATUS_DTYPE, Status, is_solved
from ..model.compile import CompiledModel, compile_model
from ..model.spec import Model

__all__ = ["FitResult", "Pruned", "prune_model", "fit_static"]


@dataclass(frozen=True, eq=False)
class FitResult:
    """q ``(S, C)`` fitted static pose (default pose where not solved); solved ``(S,)``;
    rms ``(S,)`` fit RMS over the weighted markers (m); iterations ``(S,)``; status ``(S,)``
    int8 (:class:`~pipeline.ik.status.Status`; NOT_ATTEMPTED where the fit was not tried)."""

    q: torch.Tensor
    solved: torch.Tensor
    rms: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor


@dataclass(frozen=True, eq=False)
class Pruned:
    """A sub-model and where its parts sit in the full model: ``segments (Nseg',)``,
    ``coordinates (C',)``, ``markers (M',)`` long indices into the full model."""

    model: Model
    segments: torch.Tensor
    coordinates: torch.Tensor
    markers: torch.Tensor


_PRUNED: dict[tuple[int, bytes], tuple[Model, Pruned]] = {}


def prune_model(model: Model, keep_markers: torch.Tensor) -> Pruned:
    """The model restricted to the markers ``keep_markers (M,)`` bool, their segments and
    every ancestor segment (joints, coordinates and scale groups follow); cached."""
    key = (id(model), keep_markers.numpy().tobytes())
    hit = _PRUNED.get(key)
    if hit is not None and hit[0] is model:
        return hit[1]
    seg_ix = model.segment_index
    parent = {j.child: j.parent for j in model.joints}
    keep_seg = {model.segments[0].name}
    for mk, k in zip(model.markers, keep_markers.tolist()):
        s = mk.segment if k else None
        while s is not None and s not in keep_seg:
            keep_seg.add(s)
            s = parent.get(s)
    segs = [s for s in model.segments if s.name in keep_seg]
    joints = [j for j in model.joints if j.child in keep_seg]
    used = {c for j in joints for t in j.transforms for c in (t.coordinate, *t.fallbacks) if c}
    coords = [c for c in model.coordinates if c.name in used]
    markers = [m for m, k in zip(model.markers, keep_markers.tolist()) if k]
    groups = {s.scale_group for s in segs}
    sub = Model(
        f"{model.name}_static_fit",
        tuple(segs),
        tuple(joints),
        tuple(coords),
        tuple(markers),
        tuple(g for g in model.scale_groups if g.name in groups),
    )
    ci = model.coordinate_index
    out = Pruned(
        sub,
        torch.tensor([seg_ix[s.name] for s in segs], dtype=torch.long),
        torch.tensor([ci[c.name] for c in coords], dtype=torch.long),
        torch.nonzero(keep_markers).flatten(),
    )
    if len(_PRUNED) > 16:
        _PRUNED.clear()
    _PRUNED[key] = (model, out)
    return out


def fit_static(
    cm: CompiledModel,
    targets: torch.Tensor,
    observed: torch.Tensor,
    scale: torch.Tensor,
    weights: torch.Tensor,
    free: torch.Tensor,
    attempt: torch.Tensor,
    *,
    max_iterations: int,
    pose_prior: float = 0.0,
    subjects=(),
) -> FitResult:
    """Fit ``attempt``-ed subjects: targets ``(S, M, 3)``, observed ``(S, M)``, scale
    ``(S, Nseg, 3)``, weights ``(S, M)``, free ``(S, C)``, attempt ``(S,)``."""
    S, C = free.shape
    dt = targets.dtype
    q = cm.coord_default.to(dt).unsqueeze(0).expand(S, -1).clone()
    rms = torch.zeros(S, dtype=dt)
    iters = torch.zeros(S, dtype=torch.int32)
    status = torch.full((S,), Status.NOT_ATTEMPTED, dtype=STATUS_DTYPE)
    idx = torch.nonzero(attempt).flatten()
    # one fit per set of weighted markers: a subject's fit must not depend on which markers its
    # batch mates carry (they would change the pruned model, hence the solver's sums)
    groups: dict[bytes, list[int]] = {}
    for i in idx.tolist():
        groups.setdefault((weights[i] > 0).numpy().tobytes(), []).append(i)
    for members in groups.values():
        g = torch.tensor(members, dtype=torch.long)
        keep = weights[members[0]] > 0
        if not bool(keep.any()):
            status[g] = Status.TOO_FEW_MARKERS  # no weighted marker at all
            continue
        pr = prune_model(cm.model, keep)
        res = _fit_group(
            pr,
            targets[g],
            observed[g],
            scale[g],
            weights[g],
            free[g],
            max_iterations,
            pose_prior,
            [subjects[i] for i in members] if subjects else None,
        )
        qi = res.coordinates[:, 0].to(dt)
        ok = torch.isfinite(qi).all(-1)
        q[g[ok].unsqueeze(1), pr.coordinates.unsqueeze(0)] = qi[ok]
        rms[g] = torch.nan_to_num(res.rms[:, 0].to(dt), nan=0.0)
        iters[g] = res.iterations[:, 0]
        status[g] = res.status[:, 0]
    solved = is_solved(status)
    return FitResult(q, solved, rms, iters, status)


def _fit_group(pr: Pruned, targets, observed, scale, weights, free, max_iterations, pose_prior, names):
    """``solve_ik`` of G subjects on the pruned model ``pr``: targets ``(G, M, 3)``, observed
    ``(G, M)``, scale ``(G, Nseg, 3)``, weights ``(G, M)``, free ``(G, C)`` (full model)."""
    mk, cs, sg = pr.markers, pr.coordinates, pr.segments
    root = {t.coordinate for t in pr.model.joints[0].transforms if t.coordinate} if pr.model.joints else set()
    tasks = tuple(
        CoordinateTask(c.name, pose_prior)
        for c in pr.model.coordinates
        if pose_prior > 0 and c.kind == "rotational" and c.name not in root
    )
    return solve_ik(
        compile_model(pr.model),
        targets[:, mk].unsqueeze(1),
        observed[:, mk].unsqueeze(1),
        scale=scale[:, sg],
        weights=weights[:, mk],
        active=free[:, cs],
        coordinate_tasks=tasks,
        subject_names=names,
        # sparse_start off: critical markers leave rotations held only by the weak pose prior
        # (module docstring), so LM stops where its tolerances are met along them and the
        # result follows its start; the static fit keeps the start values it was validated
        # with (sparse starts here not yet measured against the static truth)
        options=IKOptions(max_iterations=max_iterations, sparse_start=False),
    )
