"""Which model parts each subject's static trial supports (spec sections 2 and 3), as masks.

Rules (``docs/algorithms.md`` "Components"):

* ``pelvis``: its critical markers are required by every model that has a pelvis;
  missing -> :class:`MarkerSetError` for that subject (names the keywords and
  their acceptable names).
* ``lower_body`` / ``upper_body``: loaded when all their critical terms hold
  (the pelvis terms included); one leg or one arm alone loads nothing (spec).
  A model with both parts and neither loadable -> error.
* ``head``: loaded with the upper body (spec 3.7); *scaled on its own* when
  HeadRear, HeadTop and HeadFront are present; the neck coordinates are free
  only when some head marker (critical or optional) is present.
* ``right_arm`` / ``left_arm`` (arm models): required, like the pelvis.
* ``right_hand`` / ``left_hand``: loaded when the arm is and RThumb,
  RMiddleFinger and a wrist marker are present; they free the wrist and the
  finger coordinates whose ``requires`` expression holds (fingers without
  their markers follow their ``fallbacks``).

Everything is a tensor over subjects: ``loaded (S, n_comp)`` in
:data:`pipeline.core.vocabulary.COMPONENTS` order, ``free (S, C)``, ``marker_active (S, M)``.
Only the texts of errors and reasons are built per subject.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch

from ..core.errors import MarkerSetError, PipelineError
from ..core.marker_expr import evaluate_expression_mask, expression_keywords
from ..core.vocabulary import COMPONENTS, Vocabulary
from ..model.spec import Model
from .mapping import naming_hint, propose_for_static
from .observed import StaticObservations

__all__ = ["Components", "evaluate"]

_LOG = logging.getLogger(__name__)

_NAMES = {
    "lower_body": "legs (lower body)",
    "upper_body": "torso, head and arms (upper body)",
    "right_hand": "right hand",
    "left_hand": "left hand",
    "head": "head scaling",
}


@dataclass(frozen=True, eq=False)
class Components:
    """Per-subject component decisions.

    names ``(n_comp,)`` = COMPONENTS; in_model ``(n_comp,)``; loaded ``(S, n_comp)``;
    own ``(S, n_comp)`` (the component's own critical terms hold); head_scaled,
    neck_free ``(S,)``; free ``(S, C)``; marker_active ``(S, M)`` (marker on a loaded part).
    """

    names: tuple[str, ...]
    in_model: torch.Tensor
    loaded: torch.Tensor
    own: torch.Tensor
    head_scaled: torch.Tensor
    neck_free: torch.Tensor
    free: torch.Tensor
    marker_active: torch.Tensor
    errors: tuple[PipelineError | None, ...]
    notes: tuple[tuple[str, ...], ...]
    warnings: tuple[tuple[str, ...], ...]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def is_loaded(self, name: str) -> torch.Tensor:
        """``(S,)`` bool."""
        return self.loaded[:, self.names.index(name)]

    def arm_loaded(self, side: str) -> torch.Tensor:
        """``(S,)``: the arm of ``side`` ('r'/'l') is part of this subject's model."""
        arm = "right_arm" if side == "r" else "left_arm"
        return self.is_loaded("upper_body") | self.is_loaded(arm)


def _model_components(model: Model) -> set[str]:
    comps = (
        {s.component for s in model.segments}
        | {c.component for c in model.coordinates}
        | {m.component for m in model.markers}
    )
    return {c for c in comps if c is not None}


def _missing_text(vocab: Vocabulary, present_kws: list[str], component: str, cache: dict) -> str:
    # subjects of one batch share marker sets: evaluate each distinct set once
    key = (id(vocab), frozenset(present_kws), component)
    if key not in cache:
        status = vocab.evaluate(present_kws)[component]
        cache[key] = "; ".join(m.describe() for m in status.missing) or "(required components missing)"
    return cache[key]


def _missing_keywords(vocab: Vocabulary, present_kws: list[str], components: tuple[str, ...]) -> list[str]:
    status = vocab.evaluate(present_kws)
    out: list[str] = []
    for c in components:
        for m in status[c].missing:
            for alt in m.alternatives:
                out += [k for k in alt if k not in out]
    return out


def _naming_hint(obs, s, model, vocab, kws, components, path) -> tuple[str, str | None]:
    """The mapping assistant's suggestion for a subject whose static fails for naming."""
    try:
        proposal = propose_for_static(obs, s, model, vocab, path=path)
    except Exception:  # noqa: BLE001 - a hint must never hide the error it explains
        _LOG.warning("mapping assistant failed for %s (a bug: please report it)", path, exc_info=True)
        return "", None
    if proposal is None:
        return "", None
    folder = Path(path).parent if path is not None else None
    return naming_hint(proposal, _missing_keywords(vocab, kws, components), folder)


def evaluate(obs: StaticObservations, model: Model, vocabularies, *, subjects, paths) -> Components:
    """Decide components, free coordinates and active markers for every subject."""
    vocab: Vocabulary = vocabularies[0]
    S = obs.n_subjects
    present = obs.present
    index = obs.keywords._index  # noqa: SLF001
    have = _model_components(model)
    in_model = torch.tensor([c in have for c in COMPONENTS])
    # own critical terms per component (requirement chains are applied below, per model)
    own = torch.zeros(S, len(COMPONENTS), dtype=torch.bool)
    term_ok: dict[str, list[torch.Tensor]] = {}
    for i, c in enumerate(COMPONENTS):
        req = vocab.requirement(c)
        oks = [evaluate_expression_mask(vocab.expression(t), present, index) for t in req.critical]
        term_ok[c] = oks
        own[:, i] = torch.stack(oks, 1).all(1) if oks else torch.ones(S, dtype=torch.bool)
    ix = {c: i for i, c in enumerate(COMPONENTS)}
    yes = torch.ones(S, dtype=torch.bool)
    no = torch.zeros(S, dtype=torch.bool)

    def o(c):
        return own[:, ix[c]] if c in have else no

    pelvis = o("pelvis") if "pelvis" in have else yes
    loaded = torch.zeros(S, len(COMPONENTS), dtype=torch.bool)
    loaded[:, ix["pelvis"]] = o("pelvis")
    loaded[:, ix["lower_body"]] = o("lower_body") & pelvis
    upper = o("upper_body") & pelvis
    loaded[:, ix["upper_body"]] = upper
    loaded[:, ix["head"]] = upper & ("head" in have)
    for side in ("right", "left"):
        arm = o(f"{side}_arm")
        loaded[:, ix[f"{side}_arm"]] = arm
        arm_any = upper | arm
        loaded[:, ix[f"{side}_hand"]] = o(f"{side}_hand") & arm_any
    head_scaled = o("head") & upper
    head_kws = [e.keyword for e in vocab.entries if e.segment == "head"]
    any_head = torch.zeros(S, dtype=torch.bool)
    for k in head_kws:
        any_head = any_head | obs.has(k)
    neck_free = loaded[:, ix["head"]] & any_head

    # free coordinates
    C = len(model.coordinates)
    free = torch.zeros(S, C, dtype=torch.bool)
    for j, coord in enumerate(model.coordinates):
        f = ~torch.tensor(coord.locked).expand(S)
        if coord.component is not None:
            f = f & loaded[:, ix[coord.component]]
            if coord.component == "head":
                f = f & neck_free
        if coord.requires:
            f = f & evaluate_expression_mask(vocab.expression(coord.requires), present, index)
        free[:, j] = f
    active = torch.ones(S, len(model.markers), dtype=torch.bool)
    for m, mk in enumerate(model.markers):
        comp = mk.component or model.segment(mk.segment).component
        if comp is not None:
            active[:, m] = loaded[:, ix[comp]]

    # errors, notes, warnings (texts only; built for the affected subjects)
    errors: list[PipelineError | None] = [None] * S
    notes: list[list[str]] = [[] for _ in range(S)]
    warns: list[list[str]] = [[] for _ in range(S)]
    kw_names = obs.keywords.names
    cache: dict = {}

    def kws_of(s: int) -> list[str]:
        return [k for k, p in zip(kw_names, present[s].tolist()) if p and vocab.is_keyword(k)]

    hints: dict[tuple[int, tuple[str, ...]], tuple[str, str | None]] = {}

    def hint(s: int, comps_: tuple[str, ...]) -> tuple[str, str | None]:
        key = (s, comps_)
        if key not in hints:
            hints[key] = _naming_hint(obs, s, model, vocabularies[s], kws_of(s), comps_, paths[s])
        return hints[key]

    def fail(s: int, what: str, comp: str) -> None:
        more, fix = hint(s, (comp,))
        errors[s] = MarkerSetError(
            f"subject {subjects[s]!r}: cannot load model {model.name!r}: {what} markers missing: "
            f"{_missing_text(vocabularies[s], kws_of(s), comp, cache)}{more}",
            path=paths[s],
            fix=fix
            or "add the markers to the static trial, or map the trial's marker names to these "
            "keywords in importVariables.txt (name<TAB>marker<TAB>keyword)",
        )

    required = [("pelvis", "pelvis")] if "pelvis" in have else []
    required += [(f"{sd}_arm", f"{sd} arm") for sd in ("right", "left") if f"{sd}_arm" in have]
    for comp, what in required:
        for s in torch.nonzero(~o(comp)).flatten().tolist():
            if errors[s] is None:
                fail(s, what, comp)
    if {"lower_body", "upper_body"} <= have:
        neither = pelvis & ~loaded[:, ix["lower_body"]] & ~upper
        for s in torch.nonzero(neither).flatten().tolist():
            if errors[s] is None:
                lo = _missing_text(vocabularies[s], kws_of(s), "lower_body", cache)
                up = _missing_text(vocabularies[s], kws_of(s), "upper_body", cache)
                more, fix = hint(s, ("lower_body", "upper_body"))
                errors[s] = MarkerSetError(
                    f"subject {subjects[s]!r}: neither the lower body nor the upper body of model "
                    f"{model.name!r} can be loaded; lower body needs {lo}; upper body needs {up}{more}",
                    path=paths[s],
                    fix=fix or "add the missing markers or map their names in importVariables.txt",
                )
    # not-loaded parts: a warning when some of their own markers are there (likely a mistake)
    pelvis_kws = {k for t in vocab.requirement("pelvis").critical for k in expression_keywords(t)}
    optional_parts = [c for c in ("lower_body", "upper_body", "right_hand", "left_hand") if c in have]
    for comp in optional_parts:
        own_kws = [
            k for t in vocab.requirement(comp).critical for k in expression_keywords(t) if k not in pelvis_kws
        ]
        some = torch.zeros(S, dtype=torch.bool)
        for k in own_kws:
            some = some | obs.has(k)
        missing = ~loaded[:, ix[comp]] & pelvis
        for s in torch.nonzero(missing).flatten().tolist():
            if errors[s] is not None:
                continue
            text = (
                f"{_NAMES[comp]} not loaded: missing {_missing_text(vocabularies[s], kws_of(s), comp, cache)}"
            )
            if comp in ("lower_body", "upper_body") and bool(some[s]):
                side_note = " (spec 3.2/3.3: one leg or one arm alone cannot be loaded)"
                more, fix = hint(s, (comp,))
                warns[s].append(text + side_note + more + (f" -- {fix}" if fix else ""))
            else:
                notes[s].append(text)
    if "head" in have:
        for s in torch.nonzero(upper & ~head_scaled).flatten().tolist():
            notes[s].append(
                "head scaled by the torso's Y factor (HeadRear, HeadTop, HeadFront not all present)"
            )
        for s in torch.nonzero(upper & ~neck_free).flatten().tolist():
            notes[s].append("no head markers: neck coordinates locked")
    return Components(
        COMPONENTS,
        in_model,
        loaded,
        own,
        head_scaled,
        neck_free,
        free,
        active,
        tuple(errors),
        tuple(tuple(n) for n in notes),
        tuple(tuple(w) for w in warns),
    )
