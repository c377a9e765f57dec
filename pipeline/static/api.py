"""``process_static``: the static trials of a whole batch -> :class:`ScaledSubjects`.

:func:`process_static` is a list of steps, each batched over subjects
(``docs/algorithms.md``):

1. :func:`_observe` -- presence, averages, usable frames;
2. :func:`_components` -- loaded parts, free coordinates, active markers;
3. :func:`_joint_centres` -- per-frame centres, averaged;
4. :func:`_scale` -- scale factors per group and segment;
5. :func:`_static_fit` -- the scaled model fitted to the critical markers (``solve_ik``),
   on the inputs of :func:`_fit_inputs`;
6. :func:`compute_offsets` -- marker offsets at the fitted pose;
7. :func:`_attach` -- the static's markers the model does not know, attached to a segment
   (``[static] attach_markers``; :mod:`.attach`);
8. :func:`_centres_in_segments` -- joint centres in their parent segment frames;
9. :func:`_result` -- neutral values for failed subjects, log, raise or exclude.

Every step adds its per-subject warnings and errors to one :class:`_Issues`; a subject
that cannot be processed is excluded with its first error kept (``[static] on_error =
"exclude"``, default) or raises (``"raise"``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..core.errors import MarkerSetError, PipelineError, SolverError
from ..ik.status import Status
from ..io.batch import SessionBatch, take_columns
from ..io.lab_frame import LabFrame
from ..io.personal import Personal
from ..model.compile import CompiledModel, compile_model
from ..model.loaders import load_model
from ..model.spec import Model
from .attach import AttachOptions, AttachResult, attach_markers
from .components import Components
from .components import evaluate as evaluate_components
from .fit import FitResult, fit_static
from .measures import JOINTS, PERSONAL_FIELDS, JointCentres, PersonalTable, compute_joint_centres
from .observed import StaticObservations, observe
from .offsets import OffsetResult, compute_offsets, marker_roles
from .options import StaticOptions
from .result import ScaledSubjects
from .scaling import ScaleResult, compute_scale

__all__ = ["process_static"]

_LOG = logging.getLogger(__name__)
#: a scale group factor outside this range is warned about (wrong units or marker names)
_PLAUSIBLE_SCALE = (0.5, 2.0)
#: which loaded part needs a joint's centre (the arm joints: the arm of their side)
_JOINT_COMPONENT = {"hip": "pelvis", "knee": "lower_body", "ankle": "lower_body"}


class _Issues:
    """Per-subject warnings (in the order the steps add them) and each subject's first error."""

    def __init__(self, S: int) -> None:
        self.warnings: list[list[str]] = [[] for _ in range(S)]
        self.errors: list[PipelineError | None] = [None] * S

    def warn(self, s: int, text: str) -> None:
        self.warnings[s].append(text)

    def fail(self, s: int, e: PipelineError) -> None:
        if self.errors[s] is None:
            self.errors[s] = e

    def ok(self) -> torch.Tensor:
        """``(S,)`` bool: no error so far."""
        return torch.tensor([e is None for e in self.errors])


def _personals(batch: SessionBatch, personal) -> tuple[Personal, ...]:
    if personal is None:
        return tuple(batch.personal)
    if isinstance(personal, Personal):
        return (personal,) * batch.n_subjects
    personal = tuple(personal)
    if len(personal) != batch.n_subjects:
        raise ValueError(f"personal: {len(personal)} entries for {batch.n_subjects} subjects")
    return personal


def _enabled(comps: Components) -> torch.Tensor:
    """``(S, J)`` bool: the joint centres each subject's loaded parts need."""
    cols = [
        comps.is_loaded(_JOINT_COMPONENT[joint]) if joint in _JOINT_COMPONENT else comps.arm_loaded(side)
        for joint, side in JOINTS
    ]
    return torch.stack(cols, 1)


def _observe(batch: SessionBatch, options: StaticOptions, issues: _Issues) -> StaticObservations:
    """Presence and averages; frames without any valid marker and markers seen too rarely
    do not count (warned; a static without a usable frame is an error)."""
    subjects, paths = batch.subjects, batch.static.paths
    obs = observe(batch, options.min_present_fraction)
    n_real = batch.static.n_frames
    n_usable = obs.usable.sum(1)
    for s in torch.nonzero(n_usable < n_real).flatten().tolist():
        if int(n_usable[s]) == 0:
            issues.fail(
                s,
                SolverError(
                    f"subject {subjects[s]!r}: the static trial has no frame with a valid marker",
                    path=paths[s],
                    fix="check the file (all samples missing?)",
                ),
            )
        else:
            issues.warn(
                s,
                f"{int(n_real[s] - n_usable[s])} of {int(n_real[s])} static frames have no "
                "valid marker and were ignored",
            )
    seen = (obs.mask.any(1) & ~obs.present) & batch.is_keyword.unsqueeze(0)
    for s, k in torch.nonzero(seen).tolist():
        issues.warn(
            s,
            f"marker {obs.keywords.names[k]} valid in only {100 * float(obs.fraction[s, k]):.0f} % "
            f"of the static frames: treated as absent (min_present_fraction "
            f"{options.min_present_fraction:g})",
        )
    return obs


def _components(obs: StaticObservations, model: Model, batch: SessionBatch, issues: _Issues) -> Components:
    comps = evaluate_components(
        obs, model, batch.vocabularies, subjects=batch.subjects, paths=batch.static.paths
    )
    for s in range(obs.n_subjects):
        e = comps.errors[s]
        if e is not None:
            issues.fail(s, e)
        issues.warnings[s].extend(comps.warnings[s])
    return comps


def _joint_centres(
    obs: StaticObservations,
    comps: Components,
    batch: SessionBatch,
    personals: tuple[Personal, ...],
    options: StaticOptions,
    issues: _Issues,
) -> JointCentres:
    """The joint centres the loaded parts need; a missing one is an error, a centre that
    moves over the static frames a warning."""
    subjects, paths = batch.subjects, batch.static.paths
    table = PersonalTable.build(personals, PERSONAL_FIELDS, dtype=obs.positions.dtype)
    centres = compute_joint_centres(
        obs,
        _enabled(comps),
        table,
        hip_method=options.hip_method,
        knee_method=options.knee_method,
        ankle_method=options.ankle_method,
        marker_radius=options.marker_radius,
        subjects=subjects,
    )
    for s in range(obs.n_subjects):
        issues.warnings[s].extend(centres.warnings[s])
        if centres.errors[s] is not None:
            issues.fail(
                s,
                MarkerSetError(
                    f"subject {subjects[s]!r}: {centres.errors[s]}",
                    path=paths[s],
                    fix="add the markers the joint-centre rules need (docs/algorithms.md)",
                ),
            )
    spread_hi = centres.valid & (centres.spread > options.max_spread)
    for s, j in torch.nonzero(spread_hi).tolist():
        issues.warn(
            s,
            f"{'_'.join(JOINTS[j])} centre moves {1000 * float(centres.spread[s, j]):.1f} mm RMS "
            "over the static frames (subject moved?)",
        )
    return centres


def _scale(
    model: Model, obs: StaticObservations, centres: JointCentres, comps: Components, issues: _Issues
) -> ScaleResult:
    sc = compute_scale(model, obs, centres, comps)
    gs = sc.group_scale
    bad = (gs < _PLAUSIBLE_SCALE[0]) | (gs > _PLAUSIBLE_SCALE[1])
    for s, g in torch.nonzero(bad.any(-1)).tolist():
        issues.warn(
            s,
            f"scale group {sc.groups[g]} factor {gs[s, g].tolist()} is implausible "
            "(wrong units or marker names?)",
        )
    return sc


@dataclass(frozen=True, eq=False)
class _FitInputs:
    """The static fit's data: averaged ``targets (S, M, 3)`` aligned to the model markers,
    ``observed (S, M)``, marker ``roles (M,)``, ``weights (S, M)`` (critical markers of
    loaded parts; head markers only with a scaled head) and ``free (S, C)``."""

    targets: torch.Tensor
    observed: torch.Tensor
    roles: tuple[str, ...]
    weights: torch.Tensor
    free: torch.Tensor


def _fit_inputs(
    model: Model, obs: StaticObservations, comps: Components, vocab, cols: torch.Tensor
) -> _FitInputs:
    """``cols (S, M)``: the batch column of each model marker (``SessionBatch.model_columns``,
    the pairing rule ``mocap ik`` uses too)."""
    has_col = cols >= 0
    c = cols.clamp_min(0)
    targets = torch.where(
        has_col.unsqueeze(-1), take_columns(obs.mean, c, 1), torch.zeros((), dtype=obs.mean.dtype)
    )
    observed = take_columns(obs.present, c, 1) & has_col
    roles = marker_roles(model, vocab)
    crit = torch.tensor([r == "critical" for r in roles])
    w_model = torch.tensor([mk.weight for mk in model.markers], dtype=targets.dtype)
    weights = w_model * (crit.unsqueeze(0) & observed & comps.marker_active).to(targets.dtype)
    # held at the reference (default) pose in the static fit, free again for IK: the finger
    # joints (coordinates with a `requires` rule; the hand has two critical markers) and the
    # neck unless all three critical head markers are there (one marker cannot fix 3 DOF)
    fingers = torch.tensor([c.requires is not None for c in model.coordinates])
    neck = torch.tensor([c.component == "head" for c in model.coordinates])
    neck_held = neck.unsqueeze(0) & ~comps.head_scaled.unsqueeze(1)
    fit_free = comps.free & ~fingers & ~neck_held
    # ... and then the head's markers must not pull the trunk
    head_mk = torch.tensor(
        [(mk.component or model.segment(mk.segment).component) == "head" for mk in model.markers]
    )
    weights = weights * ~(head_mk.unsqueeze(0) & ~comps.head_scaled.unsqueeze(1))
    return _FitInputs(targets, observed, roles, weights, fit_free)


def _static_fit(
    cm: CompiledModel,
    inputs: _FitInputs,
    sc: ScaleResult,
    batch: SessionBatch,
    options: StaticOptions,
    issues: _Issues,
) -> FitResult:
    """Fit the subjects without an error so far; too few critical markers is an error."""
    subjects, paths = batch.subjects, batch.static.paths
    attempt = issues.ok()
    fit = fit_static(
        cm,
        inputs.targets,
        inputs.observed,
        sc.segment_scale,
        inputs.weights,
        inputs.free,
        attempt,
        max_iterations=options.max_iterations,
        pose_prior=options.pose_prior,
        subjects=subjects,
    )
    for s in torch.nonzero(attempt & ~fit.solved).flatten().tolist():
        issues.fail(
            s,
            SolverError(
                f"subject {subjects[s]!r}: the static fit has fewer than 3 usable critical markers",
                path=paths[s],
                fix="check the marker names and the static trial",
            ),
        )
    for s in torch.nonzero(fit.status == Status.MAX_ITERATIONS).flatten().tolist():
        issues.warn(s, f"static fit stopped at max_iterations={options.max_iterations}")
    for s in torch.nonzero(fit.solved & (fit.rms > options.max_fit_rms)).flatten().tolist():
        issues.warn(
            s,
            f"static fit RMS {1000 * float(fit.rms[s]):.1f} mm over the critical markers "
            "(markers misplaced or mislabelled?)",
        )
    return fit


def _attach(
    model: Model,
    batch: SessionBatch,
    obs: StaticObservations,
    comps: Components,
    cols: torch.Tensor,
    sc: ScaleResult,
    off: OffsetResult,
    ok: torch.Tensor,
    options: StaticOptions,
    issues: _Issues,
) -> AttachResult:
    """Attach the static's markers the model does not know (``[static] attach_markers``).

    A marker the motion trials carry but that cannot be attached is a warning (it is not
    used in IK); every candidate is listed in the report (``ScaledSubjects.attachments``)."""
    S = obs.n_subjects
    use = ok & torch.tensor(bool(options.attach_markers)).expand(S)
    loaded = [dict(zip(comps.names, comps.loaded[s].tolist())) for s in range(S)]
    att = attach_markers(
        model,
        batch,
        obs.mean,
        obs.present,
        obs.source_names,
        cols,
        sc.segment_scale,
        off.seg_R,
        off.seg_p,
        off.model_markers,
        loaded,
        comps.marker_active,
        use,
        weight=options.attached_weight,
        opts=AttachOptions(options.attach_max_distance, options.attach_max_rigidity),
    )
    for s, recs in enumerate(att.records):
        for a in recs:
            if a.in_motion and not a.attached:
                issues.warn(
                    s,
                    f"marker {a.name!r} is not on the model and was not attached (not used in IK): {a.reason}",
                )
    return att


def _centres_in_segments(model: Model, centres: JointCentres, off: OffsetResult):
    """Joint centres in their parent segment frames at the fitted pose: ``(S, J, 3)``, the
    parent names ``(J,)`` (None: the model has no such joint) and the distance ``(S, J)``
    to the fitted model's joint (child segment origin)."""
    S, J = centres.xyz.shape[0], len(JOINTS)
    dt = centres.xyz.dtype
    seg_names: list[str | None] = []
    jc_seg = torch.zeros(S, J, 3, dtype=dt)
    to_model = torch.zeros(S, J, dtype=dt)
    joint_ix = model.joint_index._index  # noqa: SLF001
    seg_ix = model.segment_index
    for j, (joint, side) in enumerate(JOINTS):
        mj = joint_ix.get(f"{joint}_{side}")
        if mj is None:
            seg_names.append(None)
            continue
        par, child = seg_ix[model.joints[mj].parent], seg_ix[model.joints[mj].child]
        seg_names.append(model.joints[mj].parent)
        R, p = off.seg_R[:, par], off.seg_p[:, par]
        jc_seg[:, j] = (R.transpose(-1, -2) @ (centres.xyz[:, j] - p).unsqueeze(-1)).squeeze(-1)
        to_model[:, j] = (centres.xyz[:, j] - off.seg_p[:, child]).norm(dim=-1)
    return jc_seg, tuple(seg_names), to_model


def process_static(
    batch: SessionBatch,
    model: Model | str,
    *,
    options: StaticOptions = StaticOptions(),
    personal: Personal | Sequence[Personal] | None = None,
) -> ScaledSubjects:
    """Components, joint centres, scale factors, static fit and marker offsets of every subject.

    Parameters
    ----------
    batch : the sessions; uses ``batch.static.positions (S, Fs, K, 3)`` and its mask.
    model : a Model whose markers carry keywords (e.g. ``load_model("full_body")``), or a
        built-in model name.
    options : :class:`StaticOptions` (the ``[static]`` config section).
    personal : overrides ``batch.personal``: one :class:`Personal` for all or one per subject.

    Returns :class:`ScaledSubjects` (``scale (S, Nseg, 3)``, ``offsets (S, M, 3)``,
    ``free (S, C)``, ...).  Raises the first subject's error with ``on_error = "raise"``.
    """
    if isinstance(model, str):
        model = load_model(model)
    issues = _Issues(batch.n_subjects)
    obs = _observe(batch, options, issues)
    comps = _components(obs, model, batch, issues)
    centres = _joint_centres(obs, comps, batch, _personals(batch, personal), options, issues)
    sc = _scale(model, obs, centres, comps, issues)
    cm = compile_model(model)
    cols = batch.model_columns(model.markers)
    inputs = _fit_inputs(model, obs, comps, batch.vocabularies[0], cols)
    fit = _static_fit(cm, inputs, sc, batch, options, issues)
    ok = issues.ok()
    off = compute_offsets(
        cm,
        fit.q,
        sc.segment_scale,
        comps.free,
        inputs.targets,
        inputs.observed,
        inputs.roles,
        comps.marker_active & ok.unsqueeze(1),
        critical_measured=options.critical_offsets == "measured",
        in_fit=inputs.weights > 0,
    )
    att = _attach(model, batch, obs, comps, cols, sc, off, ok, options, issues)
    jc_seg, seg_names, to_model = _centres_in_segments(model, centres, off)
    scale, offsets = _neutral_if_failed(cm, sc, off, ok)
    fitted = _fitted_markers(cm, off, offsets)
    _log_and_raise(model, sc, batch.subjects, issues, options)
    S, A = ok.shape[0], att.attached.shape[1]
    dt = offsets.dtype
    more = att.attached & ok.unsqueeze(1)
    ext = att.model
    at_static = take_columns(obs.mean, att.columns[:, att.n_base :].clamp_min(0), 1)
    at_static = torch.where(more.unsqueeze(-1), at_static.to(dt), 0.0)
    return ScaledSubjects(
        subjects=batch.subjects,
        paths=tuple(batch.static.paths),
        model=ext,
        ok=ok,
        errors=tuple(issues.errors),
        warnings=tuple(tuple(sc.warnings) + tuple(w) for w in issues.warnings),
        notes=comps.notes,
        component_names=comps.names,
        components=comps.loaded & ok.unsqueeze(1),
        free=comps.free & ok.unsqueeze(1),
        static_pose=fit.q,
        scale=scale,
        groups=sc.groups,
        group_scale=sc.group_scale,
        group_measured=sc.measured,
        group_source=sc.source,
        group_neighbour=sc.neighbour,
        joints=JOINTS,
        jc_model=centres.xyz,
        jc_segment=jc_seg,
        jc_segment_names=seg_names,
        jc_valid=centres.valid & ok.unsqueeze(1),
        jc_method=centres.method,
        jc_spread=centres.spread,
        jc_frames=centres.frames,
        jc_to_model=to_model,
        marker_names=tuple(mk.name for mk in ext.markers),
        marker_keywords=tuple(mk.keyword for mk in ext.markers),
        marker_segments=tuple(mk.segment for mk in ext.markers),
        roles=inputs.roles + ("optional",) * A,
        offsets=torch.cat([offsets, torch.where(more.unsqueeze(-1), att.offsets.to(dt), 0.0)], 1),
        personalised=torch.cat([off.personalised & ok.unsqueeze(1), more], 1),
        residuals=torch.cat([off.residuals, torch.zeros(S, A, dtype=off.residuals.dtype)], 1),
        observed=torch.cat([inputs.observed, more], 1),
        marker_active=torch.cat([comps.marker_active, more], 1),
        fit_rms=fit.rms,
        options=options,
        columns=att.columns,
        column_keys=batch.keywords.names,
        subject_markers=torch.cat([torch.ones(S, att.n_base, dtype=torch.bool), more], 1),
        marker_spelling=att.spelling,
        attachments=att.records,
        lab_frames=_lab_frames(batch),
        static_markers=torch.cat([inputs.targets, at_static], 1),
        fitted_markers=torch.cat([fitted, at_static], 1),  # measured offsets: exactly there
        jc_inputs=centres.inputs,
    )


def _lab_frames(batch: SessionBatch) -> tuple[LabFrame, ...]:
    """Each subject's vertical rotation (identity when the batch does not carry one)."""
    frames = tuple(batch.lab_frames)
    return frames if len(frames) == batch.n_subjects else tuple(LabFrame() for _ in batch.subjects)


def _fitted_markers(cm: CompiledModel, off: OffsetResult, offsets: torch.Tensor) -> torch.Tensor:
    """``(S, M, 3)`` model markers at the fitted static pose with the final offsets."""
    seg = cm.marker_seg
    R, p = off.seg_R[:, seg], off.seg_p[:, seg]
    return p + (R @ offsets.unsqueeze(-1)).squeeze(-1)


def _neutral_if_failed(cm: CompiledModel, sc: ScaleResult, off: OffsetResult, ok: torch.Tensor):
    """Scale ``(S, Nseg, 3)`` and offsets ``(S, M, 3)``: failed subjects get 1 and the
    model's offsets (nothing personalised)."""
    S = ok.shape[0]
    okc = ok.view(S, 1, 1)
    scale = torch.where(okc, sc.segment_scale, torch.ones_like(sc.segment_scale))
    offsets = torch.where(okc, off.offsets, cm.marker_offset.to(off.offsets.dtype).expand(S, -1, -1))
    return scale, offsets


def _log_and_raise(model: Model, sc: ScaleResult, subjects, issues: _Issues, options: StaticOptions) -> None:
    """Log the warnings; raise the first error with ``on_error = "raise"``, else log the
    excluded subjects."""
    for w in sc.warnings:
        _LOG.warning("model %s: %s", model.name, w)
    for s, warns in enumerate(issues.warnings):
        for w in warns:
            _LOG.warning("%s: %s", subjects[s], w)
    if options.on_error == "raise":
        for e in issues.errors:
            if e is not None:
                raise e
    for s, e in enumerate(issues.errors):
        if e is not None:
            _LOG.error("%s excluded: %s", subjects[s], e)
