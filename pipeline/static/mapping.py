"""Mapping assistant: which keyword each marker of a static trial most likely is.

A static trial whose names the vocabulary does not know cannot be processed;
this module proposes the ``importVariables.txt`` that would fix it.  For every
marker it scores every keyword of the model by

* **name similarity** -- the marker's name without its side token against the
  keyword's spec names and landmark names (character-bigram Dice coefficient,
  substring bonus), times a side factor (same side 1, no side 0.7, other side 0.2);
* **position** -- the distance between the marker and where the keyword's model
  marker is in the static, after the model has been registered to the trial:
  ``score = exp(-d^2 / (2 sigma^2))`` with ``sigma^2 = SIGMA^2 + rms^2`` (rms: the
  registration residual, so a loose fit spreads the scores);

combined as independent evidence, ``1 - (1 - name)(1 - position)``, and assigns
markers to keywords one-to-one (optimal assignment, :mod:`.assignment`) with a
floor score below which a marker stays unmapped.

Registration (model -> trial similarity ``x = s R m + t``, then the model's pose):

1. with >= 4 markers matched by name: the similarity fit of those pairs (robust:
   pairs off by more than 3 median residuals are dropped and the fit repeated);
2. with fewer (random labels, a foreign naming scheme): a search over the six
   lab axes as "up" x 12 headings x 3 scales (height ratio, 0.8, 1.0), each
   refined by trimmed nearest-neighbour ICP; the best trimmed score wins.  The
   rotation is proper (det +1), so a mirror image -- left and right swapped --
   is not a solution: left/right follows from up, front and the fit;
3. refinement, 3 rounds: optimal assignment of the unmatched markers to the free
   model markers by distance, similarity refit on all pairs, then the model's
   pose (:func:`.fit.fit_static`, uniform scale, pose prior) fitted to the pairs,
   so arm and leg postures follow the subject.

Measured on every session built from ``../shared/data`` and on synthetic
subjects with random labels: ``tests/static/test_mapping.py`` and
``docs/markers.md`` section 8.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import torch

from ..core.vocabulary import COMPONENTS, Vocabulary, _expand, default_vocabulary, normalize_name
from ..io.lab_frame import rotation_to_y_up
from ..io.trial import Trial
from ..model.compile import CompiledModel, compile_model
from ..model.kinematics import fk
from ..model.loaders import load_model
from ..model.spec import Model
from .assignment import linear_assignment, similarity_transform
from .fit import fit_static

__all__ = [
    "Candidate",
    "MappingLine",
    "Registration",
    "MappingProposal",
    "propose_mapping",
    "propose_for_trial",
    "name_similarity",
    "is_virtual",
    "static_means",
]

SIGMA = 0.03  # m: position score scale (marker placement + model proportions)
TAU = 0.12  # m: registration pairs farther than this (subject metres) are not used
MIN_SCORE = 0.35  # a proposal needs this combined score
LOW_SCORE = 0.2  # ... or this, flagged, for a critical keyword the static cannot do without
GATE = 5.0  # name evidence fades beyond GATE position sigmas
TELLING = 0.5  # a name whose best keyword score reaches this says what it is
CONTRA = 0.8  # how much a name that reads like another keyword lowers a position score
#: how likely a keyword's marker is on a subject at all, by role: a lone elbow marker is the
#: lateral (critical) one rather than the medial one; finger markers are rare
ROLE_PRIOR = {"critical": 1.0, "semi-critical": 0.7, "optional": 0.6, "fixed": 0.4}
ALT_FACTOR = 0.75  # prior factor of a second alternative (RWristFront in RWristLat | RWristFront)
_PRIOR_M = 0.10  # m: a prior of 0 costs as much as this distance in the registration
#: computed points exported with the markers (joint centres, floor projections, midpoints:
#: R_HJC, R.KneeJoint, L.HeelGround, MidASIS, V_Pelvis_Origin) are rarely the marker
#: sought: their scores are multiplied by VIRTUAL_FACTOR
VIRTUAL_FACTOR = 0.3
_VIRTUAL_WORDS = {"jc", "joint", "ground", "floor", "mid", "virtual", "centre", "center", "origin", "proj"}
_VIRTUAL_END = re.compile(r"(?:[hkaswe]|hip|knee|ankle|shoulder|elbow|wrist)jc$")
_CAMEL = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")


def is_virtual(name: str) -> bool:
    """Does the name read like a computed point (joint centre, projection, midpoint)?"""
    words = {w.casefold() for part in _TOKENS.split(name) for w in _CAMEL.findall(part)}
    if words & _VIRTUAL_WORDS or name.startswith(("V_", "v_")):
        return True
    return any(_VIRTUAL_END.search(part.casefold()) for part in _TOKENS.split(name) if part)


_SIDE_FACTOR = {"same": 1.0, "none": 0.7, "other": 0.2}
_HEADINGS = 12
_REFINE = 4  # hypotheses refined by the full ICP
_POSE_PRIOR = 1e-4  # per rad^2: IK with few pairs must not fold the model


# --------------------------------------------------------------------- records
@dataclass(frozen=True)
class Candidate:
    """A trial marker that may be a keyword: combined ``score`` 0..1, its parts, the
    distance (m) to where the keyword's marker should be (None: no registration)."""

    marker: str
    score: float
    name_score: float
    distance: float | None

    def describe(self) -> str:
        pos = "" if self.distance is None else f", {1000 * self.distance:.0f} mm"
        return f"{self.marker!r} {self.score:.2f} (name {self.name_score:.2f}{pos})"


@dataclass(frozen=True)
class MappingLine:
    """One trial marker: its keyword (or None), confidence 0..1, why, and where it came from
    (``source``: "vocabulary", "mapping" (importVariables), "proposal", "none")."""

    marker: str
    keyword: str | None
    confidence: float
    reason: str
    source: str


@dataclass(frozen=True)
class Registration:
    """How the model was placed in the trial: ``method`` "names" or "position" (no usable
    names), uniform ``scale``, ``rms`` (m) over ``pairs`` paired markers, the lab ``up`` axis."""

    method: str
    scale: float
    rms: float
    pairs: int
    up: str


@dataclass(frozen=True)
class MappingProposal:
    """A complete name -> keyword proposal for one static trial.

    ``lines`` one per trial marker (file order); ``candidates`` keyword -> ranked
    unmatched markers for every keyword the model's critical terms need that the
    names alone do not give (``missing``); ``unresolved`` component -> the terms still
    unmet with the proposal applied.
    """

    trial: str | None
    model: str
    lines: tuple[MappingLine, ...]
    candidates: Mapping[str, tuple[Candidate, ...]]
    missing: tuple[str, ...]
    unresolved: Mapping[str, str]
    registration: Registration | None
    components: Mapping[str, bool] = field(default_factory=dict)

    def proposed(self) -> tuple[MappingLine, ...]:
        return tuple(x for x in self.lines if x.source == "proposal")

    def mapping(self) -> dict[str, str]:
        """``{marker: keyword}`` of the proposed lines (for ``Vocabulary.with_mappings``)."""
        return {x.marker: x.keyword for x in self.proposed() if x.keyword is not None}

    def summary(self, limit: int = 12) -> str:
        """``"map R.Toe.Nail -> RToe (0.93), ..."`` (missing keywords first), or ''."""
        lines = sorted(self.proposed(), key=lambda x: (x.keyword not in self.missing, -x.confidence))
        if not lines:
            return ""
        parts = [f"{x.marker} -> {x.keyword} ({x.confidence:.2f})" for x in lines[:limit]]
        more = f", ... ({len(lines) - limit} more)" if len(lines) > limit else ""
        return "map " + ", ".join(parts) + more

    def candidates_text(self, keywords: Iterable[str] | None = None, top: int = 3) -> str:
        """``"RToe: 'R.Toe.Nail' 0.93 (name 0.60, 12 mm), ...; LToe: ..."``."""
        kws = list(self.candidates) if keywords is None else [k for k in keywords if k in self.candidates]
        out = []
        for k in kws:
            c = [x for x in self.candidates[k][:top] if x.score >= 0.05]
            out.append(f"{k}: " + (", ".join(x.describe() for x in c) if c else "no likely marker"))
        return "; ".join(out)

    def import_variables_text(self, *, header: bool = True) -> str:
        """A draft ``importVariables.txt`` (format of :mod:`pipeline.io.import_variables`).

        Proposed lines are active, with their confidence and reason as a comment
        line above; names the vocabulary already knows and markers left unmapped
        are listed as comments only (an active line for a known name could clash
        with a better-named marker of the same keyword).
        """
        out = []
        if header:
            out += [
                f"# draft importVariables.txt for {self.trial or 'a static trial'} (model {self.model}),",
                "# written by `mocap map`: check every line, then keep this file in the session folder.",
                "# format: marker name<TAB>marker<TAB>keyword",
            ]
            if self.registration is not None:
                r = self.registration
                out.append(
                    f"# model registered by {r.method}: scale {r.scale:.3f}, {r.pairs} pairs, "
                    f"RMS {1000 * r.rms:.0f} mm, lab up {r.up}"
                )
            for comp, text in self.unresolved.items():
                out.append(f"# UNRESOLVED {comp}: {text}")
        for x in self.lines:
            if x.source == "proposal":
                out.append(f"# {x.confidence:.2f} {x.reason}")
                out.append(f"{x.marker}\tmarker\t{x.keyword}")
        known = [x for x in self.lines if x.source in ("vocabulary", "mapping")]
        if known:
            out.append("# already known (no line needed):")
            out += [f"#   {x.marker} -> {x.keyword} ({x.reason})" for x in known]
        none = [x for x in self.lines if x.source == "none"]
        if none:
            out.append("# left unmapped:")
            out += [f"#   {x.marker}: {x.reason}" for x in none]
        return "\n".join(out) + "\n"

    def to_dict(self) -> dict:
        reg = self.registration
        return {
            "trial": self.trial,
            "model": self.model,
            "registration": None if reg is None else dict(reg.__dict__),
            "lines": [dict(x.__dict__) for x in self.lines],
            "missing": list(self.missing),
            "candidates": {k: [dict(c.__dict__) for c in v] for k, v in self.candidates.items()},
            "unresolved": dict(self.unresolved),
            "components": dict(self.components),
        }


# ------------------------------------------------------------- name similarity
def _bigrams(s: str) -> frozenset[str]:
    return frozenset(s[i : i + 2] for i in range(len(s) - 1)) if len(s) > 1 else frozenset((s,))


_TOKENS = re.compile(r"[\s._\-]+")


@lru_cache(maxsize=8)
def _side_spellings(vocab: Vocabulary) -> tuple[tuple[str, str], ...]:
    """(normalised spelling, side), longest first."""
    r = vocab.rules
    sp = {(normalize_name(s), "right") for s in r.right} | {(normalize_name(s), "left") for s in r.left}
    return tuple(sorted(sp, key=lambda x: (-len(x[0]), x[0])))


def _strip_side(name: str, vocab: Vocabulary) -> tuple[str, str | None]:
    """(normalised core, side) of a marker name with its side token removed.

    A name with separators has its side as the first or last token (``L.Shoulder.Pad``,
    ``ASIS_r``); without separators the longest side spelling at the start wins, then
    at the end (a one-letter one only after ``min_suffix_base`` letters).
    """
    spellings = _side_spellings(vocab)
    side_of = dict(spellings)
    tokens = [x for x in _TOKENS.split(name.strip()) if x]
    if len(tokens) > 1:
        first, last = tokens[0].casefold(), tokens[-1].casefold()
        if first in side_of:
            return normalize_name("".join(tokens[1:])), side_of[first]
        if last in side_of:
            return normalize_name("".join(tokens[:-1])), side_of[last]
    key = normalize_name(name)
    for sp, side in spellings:
        if len(key) > len(sp) and key.startswith(sp):
            return key[len(sp) :], side
    for sp, side in spellings:
        if len(key) > len(sp) and key.endswith(sp):
            if len(sp) > 1 or len(key) - len(sp) >= vocab.rules.min_suffix_base:
                return key[: -len(sp)], side
    return key, None


@lru_cache(maxsize=8)
def _qualifier_spellings(vocab: Vocabulary) -> tuple[tuple[str, str], ...]:
    """(normalised spelling, qualifier), longest first."""
    sp = {(normalize_name(s), q) for q, ss in vocab.rules.qualifiers.items() for s in ss}
    return tuple(sorted(sp, key=lambda x: (-len(x[0]), x[0])))


def _split_qualifiers(core: str, vocab: Vocabulary) -> tuple[str, frozenset[str]]:
    """(landmark part, qualifiers) of a side-free normalised name: qualifier spellings
    removed from both ends (``midfootlat`` -> ``midfoot`` + lat), at least 3 letters kept."""
    quals: set[str] = set()
    changed = True
    while changed:
        changed = False
        for sp, q in _qualifier_spellings(vocab):
            if len(core) - len(sp) >= 3:
                if core.endswith(sp):
                    core, changed = core[: -len(sp)], True
                elif core.startswith(sp):
                    core, changed = core[len(sp) :], True
                if changed:
                    quals.add(q)
                    break
    return core, frozenset(quals)


@lru_cache(maxsize=8)
def _keyword_bases(vocab: Vocabulary) -> dict[str, tuple[tuple[str, frozenset[str], frozenset[str]], ...]]:
    """keyword -> (landmark part, its bigrams, qualifiers) of every side-free name: spec names
    without their side, landmark spellings with every qualifier spelled out."""
    out: dict[str, set[str]] = {}
    for e in vocab.entries:
        names = out.setdefault(e.keyword, set())
        for n in (e.keyword,) + e.names + e.synonyms:
            core, _ = _strip_side(n, vocab) if e.side in ("right", "left") else (normalize_name(n), None)
            names.add(core)
    for lm in vocab.landmarks:
        for kw in (lm.keyword, lm.left):
            if kw is None:
                continue
            for tpl in lm.exact + lm.approx:
                for b in _expand(tpl, vocab.rules.qualifiers):
                    out[kw].add(normalize_name(b.replace("{side}", "")))
    res = {}
    for k, v in out.items():
        items: dict[tuple[str, frozenset[str]], None] = {}
        for n in v:
            if n:
                base, quals = _split_qualifiers(n, vocab)
                items[(base, quals)] = None
        res[k] = tuple((b, _bigrams(b), q) for b, q in sorted(items, key=lambda x: (x[0], sorted(x[1]))))
    return res


def name_similarity(name: str, keyword: str, vocabulary: Vocabulary | None = None) -> float:
    """0..1: how much ``name`` reads like a name of ``keyword`` (module docstring)."""
    vocab = vocabulary or default_vocabulary()
    return _NameScorer(vocab).score(name, vocab.canonical(keyword))


class _NameScorer:
    """Name scores: landmark parts compared by bigram Dice (substring bonus), qualifiers
    that disagree (lat vs med) x0.6, side factor (module docstring)."""

    def __init__(self, vocab: Vocabulary) -> None:
        self.vocab = vocab
        self.bases = _keyword_bases(vocab)
        self.sides = {e.keyword: e.side for e in vocab.entries}

    def _parse(self, name: str) -> tuple[str, frozenset[str], str | None, frozenset[str], frozenset[str]]:
        core, side = _strip_side(name, self.vocab)
        base, quals = _split_qualifiers(core, self.vocab)
        # the name's words (separators, CamelCase): "R.Toe.Nail" -> {toe, nail}
        words = frozenset(
            w.casefold() for part in _TOKENS.split(name) for w in _CAMEL.findall(part) if len(w) >= 3
        )
        return base, quals, side, _bigrams(base), words

    def score(self, name: str, keyword: str) -> float:
        return self._score(*self._parse(name), keyword)

    def _score(
        self,
        core: str,
        quals: frozenset[str],
        side: str | None,
        grams: frozenset[str],
        words: frozenset[str],
        keyword: str,
    ) -> float:
        best = 0.0
        for b, bg, bq in self.bases.get(keyword, ()):
            if b == core:
                s = 1.0
            else:
                s = 2 * len(grams & bg) / (len(grams) + len(bg))
                # a whole word of the name, or a long enough part of it, is the landmark
                if (len(b) >= 4 and len(core) >= 4 and (b in core or core in b)) or b in words:
                    s = max(s, 0.5 + 0.45 * min(len(b), len(core)) / max(len(b), len(core)))
            if quals != bq:
                s *= 0.6 if (quals and bq) else 0.9
            best = max(best, s)
            if best >= 1.0:
                break
        ks = self.sides.get(keyword)
        if ks in ("right", "left"):
            f = _SIDE_FACTOR["none" if side is None else "same" if side == ks else "other"]
        else:
            f = 1.0 if side is None else _SIDE_FACTOR["none"]
        return best * f

    def matrix(self, names: Sequence[str], keywords: Sequence[str]) -> np.ndarray:
        """``(N, K)`` name scores."""
        out = np.zeros((len(names), len(keywords)))
        for i, n in enumerate(names):
            parsed = self._parse(n)
            for j, k in enumerate(keywords):
                out[i, j] = self._score(*parsed, k)
        return out


def _name_info(scorer: _NameScorer, names: Sequence[str], vocab: Vocabulary) -> np.ndarray:
    """``(N,)`` how telling each name is: its best name score over all keywords."""
    kws = vocab.keywords
    return scorer.matrix(names, kws).max(1) if len(names) else np.zeros(0)


# ------------------------------------------------------------------ the model
@dataclass(frozen=True, eq=False)
class _ModelCloud:
    """The model's keyword markers: ``index (K,)`` model marker per keyword, ``keywords (K,)``,
    ``rest (K, 3)`` default-pose positions (model frame, Y up)."""

    model: Model
    cm: CompiledModel
    index: np.ndarray
    keywords: tuple[str, ...]
    rest: np.ndarray
    variants: tuple[torch.Tensor, ...] = ()  # start poses: default, arms 45 deg down, arms down
    prior: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) ROLE_PRIOR

    def posed(self, q: torch.Tensor) -> np.ndarray:
        return fk(self.cm, q.unsqueeze(0), segments=False).markers[0].numpy()[self.index]


def _model_cloud(model: Model, vocab: Vocabulary) -> _ModelCloud:
    key = (id(model), id(vocab))
    hit = _CLOUDS.get(key)
    if hit is not None and hit.model is model:
        return hit
    cm = compile_model(model)
    idx, kws, seen = [], [], set()
    by_name = vocab.keywords_for([mk.name for mk in model.markers])  # as core/matching.py
    for j, mk in enumerate(model.markers):
        kw = mk.keyword or by_name[j]
        if kw is None or not vocab.is_keyword(kw):
            continue
        kw = vocab.canonical(kw)
        if kw in seen:
            continue
        seen.add(kw)
        idx.append(j)
        kws.append(kw)
    cloud = _ModelCloud(model, cm, np.array(idx, dtype=np.int64), tuple(kws), np.zeros((0, 3)))
    q0 = cm.coord_default.to(torch.float64)
    rest = cloud.posed(q0)
    prior = np.array([_role_prior(vocab, k) * _alternative_factor(vocab, k) for k in kws])
    cloud = _ModelCloud(model, cm, cloud.index, cloud.keywords, rest, _arm_variants(cm, cloud, q0), prior)
    if len(_CLOUDS) > 8:
        _CLOUDS.clear()
    _CLOUDS[key] = cloud
    return cloud


_CLOUDS: dict[tuple[int, int], _ModelCloud] = {}


def _role_prior(vocab: Vocabulary, keyword: str) -> float:
    """ROLE_PRIOR of the keyword's role; hand-only critical markers (thumb and middle-finger
    tips) count as optional: few gait labs put markers on the fingers."""
    info = vocab.info(keyword)
    if info.role == "critical" and set(info.components) <= {"right_hand", "left_hand"}:
        return ROLE_PRIOR["optional"]
    return ROLE_PRIOR[info.role]


def _alternative_factor(vocab: Vocabulary, keyword: str) -> float:
    """ALT_FACTOR for a keyword that is only ever the second choice of an ``A | B`` term
    (RWristFront after RWristLat): with one wrist marker, SIMM's lateral wrist is likelier."""
    firsts: set[str] = set()
    seconds: set[str] = set()
    for req in vocab.requirements:
        for term in req.critical + req.semi_critical:
            e = vocab.expression(term)
            if e[0] == "or":  # single-keyword choices only: a PSIS pair is no second choice
                for i, sub in enumerate(e[1]):
                    if sub[0] == "kw":
                        (firsts if i == 0 else seconds).add(sub[1])
    return ALT_FACTOR if keyword in seconds and keyword not in firsts else 1.0


def _leaves(e: tuple) -> list[tuple]:
    return [e] if e[0] == "kw" else [x for s in e[1] for x in _leaves(s)]


#: marker patterns of the published sets around one site: lateral + medial (SIMM, OpenSim,
#: Helen Hayes) or front + back (radius + ulna: Plug-in Gait WRA/WRB, Hamner FAradius/FAulna)
_PATTERNS = (("Lat", "Med"), ("Front", "Back"))


def _pattern_prior(cloud: _ModelCloud, named: set[str]) -> np.ndarray:
    """The role priors adjusted by what the named markers show of the lab's pattern: the
    mirror of a named marker gets prior 1; at each site (``Wrist``, ``Knee``, ...; either
    side) the unnamed partners of the named pattern get prior 1, the site's keywords of the
    other pattern half their prior."""
    prior = cloud.prior.copy()

    def split(k: str):
        for i, pat in enumerate(_PATTERNS):
            for suf in pat:
                if k.endswith(suf) and len(k) > len(suf) + 1:
                    stem = k[: -len(suf)]
                    return (stem[1:] if stem[0] in "RL" else stem), i
        return None

    seen: dict[str, set[int]] = {}
    col = {k: j for j, k in enumerate(cloud.keywords)}
    for k in named:
        sp = split(k)
        if sp is not None:
            seen.setdefault(sp[0], set()).add(sp[1])
        # labs mark both sides alike: the unnamed mirror of a named marker is likely there
        if k[:1] in "RL" and len(k) > 1:
            j = col.get(("L" if k[0] == "R" else "R") + k[1:])
            if j is not None:
                prior[j] = max(prior[j], 1.0)
    for j, k in enumerate(cloud.keywords):
        sp = split(k)
        if sp is None or len(seen.get(sp[0], ())) != 1:
            continue
        prior[j] = 1.0 if sp[1] in seen[sp[0]] else 0.5 * prior[j]
    return prior


def _arm_variants(cm, cloud: _ModelCloud, q0: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Start poses for the registration: the default pose and the arms lowered by 45 and
    90 deg.  Found generically: per side, the coordinate that moves the lateral elbow
    marker most vertically without moving the shoulder marker (the glenohumeral
    elevation), turned the way that lowers the elbow, within its range."""
    col = {k: i for i, k in enumerate(cloud.keywords)}
    jac = fk(cm, q0.unsqueeze(0), jacobian=True, segments=False).jacobian
    assert jac is not None  # jacobian=True
    J = jac[0].numpy()[cloud.index]  # (K,3,C)
    moves: list[tuple[int, float]] = []
    for side in "RL":
        sh, el = col.get(f"{side}Shoulder"), col.get(f"{side}ElbowLat")
        if sh is None or el is None:
            continue
        ok = (np.abs(J[sh]).max(0) < 1e-6) & (np.abs(J[el]).max(0) > 1e-3) & ~cm.coord_locked.numpy()
        if not ok.any():
            continue
        vert = np.where(ok, np.abs(J[el, 1]), -1.0)
        c = int(np.argmax(vert))
        moves.append((c, -float(np.sign(J[el, 1, c]))))
    out = [q0]
    if not moves:
        return tuple(out)
    lo, hi = cm.coord_min.to(torch.float64), cm.coord_max.to(torch.float64)
    for deg in (45.0, 90.0):
        q = q0.clone()
        for c, sgn in moves:
            q[c] = q[c] + sgn * math.radians(deg)
        out.append(torch.minimum(torch.maximum(q, lo), hi))
    return tuple(out)


# --------------------------------------------------------------- registration
def _transform(s: float, R: np.ndarray, t: np.ndarray, m: np.ndarray) -> np.ndarray:
    return s * m @ R.T + t


def _robust_fit(m: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Similarity m -> x on pairs, dropping pairs off by > 3 median residuals (3 rounds)."""
    keep = np.ones(len(m), dtype=bool)
    for _ in range(3):
        s, R, t = similarity_transform(m[keep], x[keep])
        res = np.linalg.norm(_transform(s, R, t, m) - x, axis=1)
        med = float(np.median(res[keep]))
        new = res <= max(3 * med, 0.02)
        if new.sum() < 4 or (new == keep).all():
            break
        keep = new
    return s, R, t, keep


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, k)`` squared distances."""
    return np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2 * a @ b.T, 0.0)


def _icp(x: np.ndarray, m: np.ndarray, s: float, R: np.ndarray, t: np.ndarray, iters: int = 25):
    """Trimmed nearest-neighbour ICP (similarity); score in model units (lower is better).

    The trimming radius shrinks from 30 to 8 cm (model units) over ``iters`` steps.
    """
    taus = np.linspace(0.30, 0.08, 25)[-iters:] if iters < 25 else np.linspace(0.30, 0.08, iters)
    score = math.inf
    for k in range(len(taus)):
        y = _transform(s, R, t, m)
        d2 = _sqdist(x, y)
        j = d2.argmin(1)
        d = np.sqrt(d2[np.arange(len(x)), j])
        score = float(np.mean(np.minimum(d / s, 0.08) ** 2))
        use = d < taus[k] * s
        if use.sum() < 4:
            break
        s2, R2, t2 = similarity_transform(m[j[use]], x[use])
        if not (0.4 < s2 < 2.0):
            break
        s, R, t = s2, R2, t2
    return score, s, R, t


def _heading(theta: float) -> np.ndarray:
    c, sn = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]])


def _up_candidates(x: np.ndarray) -> tuple[str, ...]:
    """Lab axes that may be up: a standing subject's height is the largest extent, or
    within 30 % of it (arms out: span ~ height); both signs."""
    ext = np.ptp(x, axis=0)
    out = []
    for i in np.argsort(-ext):
        if ext[i] >= 0.7 * ext.max():
            out += ["+" + "xyz"[i], "-" + "xyz"[i]]
    return tuple(out)


def _global_search(x: np.ndarray, m: np.ndarray, axes: Sequence[str]):
    """Best (score, s, R, t, up) over up axes x headings x scales (module docstring):
    every hypothesis gets a short ICP, the best few a full one."""
    ext_m = float(np.ptp(m[:, 1]))
    starts = []
    for ax in axes:
        B = rotation_to_y_up(ax).T  # model +Y -> lab axis
        u = B[:, 1]
        h = x @ u
        ext_x = float(np.ptp(h))
        for s in sorted({round(ext_x / ext_m, 3), 0.8, 1.0}):
            if not 0.3 < s < 2.0:
                continue
            for k in range(_HEADINGS):
                R = B @ _heading(2 * math.pi * k / _HEADINGS)
                y = _transform(s, R, np.zeros(3), m)
                t = np.mean(x, 0) - np.mean(y, 0)
                t = t - u * ((y @ u).min() + t @ u - h.min())  # feet on the trial's floor
                sc, s2, R2, t2 = _icp(x, m, s, R, t, iters=6)
                starts.append((sc, s2, R2, t2, ax))
    starts.sort(key=lambda z: z[0])
    best = (math.inf, 1.0, np.eye(3), np.zeros(3), axes[0])
    for _, s, R, t, ax in starts[:_REFINE]:
        sc, s2, R2, t2 = _icp(x, m, s, R, t)
        if sc < best[0]:
            best = (sc, s2, R2, t2, ax)
    return best


def _axis_of(R: np.ndarray) -> str:
    """Lab axis closest to the model's up (+Y) under rotation R."""
    u = R[:, 1]
    i = int(np.argmax(np.abs(u)))
    return ("+" if u[i] > 0 else "-") + "xyz"[i]


# ------------------------------------------------------------------- proposal
def static_means(trial: Trial, min_present_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """``(M, 3)`` median position of each marker over its valid frames, ``(M,)`` present
    (valid in >= ``min_present_fraction`` of the frames)."""
    pos = trial.positions
    ok = np.isfinite(pos).all(-1)
    frac = ok.mean(0) if len(pos) else np.zeros(pos.shape[1])
    present = ok.any(0) & (frac >= min_present_fraction - 1e-12)
    with np.errstate(all="ignore"):
        mean = np.where(present[:, None], np.nanmedian(np.where(ok[..., None], pos, np.nan), axis=0), 0.0)
    return np.nan_to_num(mean), present


def propose_for_trial(
    trial: Trial, model: Model | str = "full_body", *, vocabulary: Vocabulary | None = None
) -> MappingProposal:
    """:func:`propose_mapping` for a static :class:`Trial` (keywords recomputed with ``vocabulary``)."""
    mean, present = static_means(trial)
    return propose_mapping(
        trial.names,
        mean,
        present,
        model,
        vocabulary=vocabulary,
        trial=str(trial.path) if trial.path else None,
    )


def propose_mapping(
    names: Sequence[str],
    positions: np.ndarray,
    present: np.ndarray,
    model: Model | str = "full_body",
    *,
    vocabulary: Vocabulary | None = None,
    trial: str | None = None,
    up_known: bool = False,
) -> MappingProposal:
    """Propose a keyword for every marker of one static trial.

    ``names (N,)`` file marker names; ``positions (N, 3)`` averaged static positions in
    metres (any lab frame); ``present (N,)`` which are usable.  ``up_known``: the
    positions are already Y-up (a loaded session), so only +Y is tried as up when
    no names match.  Returns a :class:`MappingProposal`.
    """
    vocab = vocabulary or default_vocabulary()
    if isinstance(model, str):
        model = load_model(model)
    names = list(names)
    x_all = np.asarray(positions, dtype=float)
    present = np.asarray(present, dtype=bool) & np.isfinite(x_all).all(1)
    matches = vocab.explain(names)
    cloud = _model_cloud(model, vocab)
    kw_col = {k: j for j, k in enumerate(cloud.keywords)}
    known = {i: m.keyword for i, m in enumerate(matches) if m.keyword is not None}
    pairs = [(i, kw_col[k]) for i, k in known.items() if present[i] and k in kw_col]
    free_rows = [i for i in range(len(names)) if present[i] and i not in known]
    taken = {j for _, j in pairs}
    free_cols = [j for j in range(len(cloud.keywords)) if j not in taken]

    prior = _pattern_prior(cloud, {k for i, k in known.items() if present[i]})
    reg, predicted = _register(x_all, present, pairs, free_rows, free_cols, cloud, up_known, prior)
    scorer = _NameScorer(vocab)
    fk_names = [names[i] for i in free_rows]
    fk_kws = [cloud.keywords[j] for j in free_cols]
    name_sc = scorer.matrix(fk_names, fk_kws)
    if predicted is not None and free_rows and free_cols:
        d = np.linalg.norm(x_all[free_rows][:, None, :] - predicted[free_cols][None, :, :], axis=-1)
        sig2 = SIGMA**2 + reg.rms**2
        pos_sc = np.exp(-0.5 * d**2 / sig2)
        # a name counts only where the marker could be the keyword's (within ~GATE sigma)
        gate = np.exp(-0.5 * d**2 / (GATE**2 * sig2))
    else:
        d = None
        pos_sc = np.zeros_like(name_sc)
        gate = np.ones_like(name_sc)
    virt = np.array([VIRTUAL_FACTOR if is_virtual(n) else 1.0 for n in fk_names])[:, None]
    # a telling name counts against the other keywords: R.Midfoot.Sup reads like a foot
    # marker, so it is no medial ankle however close it is; a random label tells nothing
    telling = _name_info(scorer, fk_names, vocab)[:, None]
    telling = np.where(telling >= TELLING, telling, 0.0)
    contra = 1 - CONTRA * np.clip(telling - name_sc, 0.0, None)
    score = (1 - (1 - name_sc * gate) * (1 - pos_sc * contra)) * virt

    # one-to-one proposal (dummy columns: "stays unmapped" at the floor score)
    # the role/pattern prior decides between keywords a marker fits equally well (a lone elbow
    # marker is the lateral one); the evidence itself (score) is what is reported and must
    # reach MIN_SCORE
    chosen: dict[int, int] = {}
    if free_rows and free_cols:
        weighted = score * prior[free_cols][None, :]
        floor = MIN_SCORE * float(min(ROLE_PRIOR.values())) * ALT_FACTOR
        cost = np.concatenate([1 - weighted, np.full((len(free_rows), len(free_rows)), 1 - floor)], 1)
        rows, cols = linear_assignment(cost)
        chosen = {
            int(r): int(c) for r, c in zip(rows, cols) if c < len(free_cols) and score[r, c] >= MIN_SCORE
        }

    # what the model's components need, with names alone
    comps = _model_components(model)
    name_kws = {k for i, k in known.items() if present[i]}
    status = vocab.evaluate(name_kws)
    missing: list[str] = []
    critical_missing: list[str] = []
    for c in comps:
        for mi in status[c].missing + status[c].semi_missing:
            for alt in mi.alternatives:
                missing += [k for k in alt if k not in missing]
                if mi in status[c].missing:
                    critical_missing += [k for k in alt if k not in critical_missing]
    # a critical keyword the static cannot do without gets its best free marker even below
    # MIN_SCORE (down to LOW_SCORE), flagged as low confidence
    col_of = {k: col for col, k in enumerate(fk_kws)}
    taken_cols = set(chosen.values())
    low: set[int] = set()
    for k in critical_missing:
        col = col_of.get(k)
        if col is None or col in taken_cols:
            continue
        free_r = [r for r in np.argsort(-score[:, col], kind="stable") if int(r) not in chosen]
        if free_r and score[free_r[0], col] >= LOW_SCORE:
            chosen[int(free_r[0])] = col
            taken_cols.add(col)
            low.add(int(free_r[0]))

    lines = []
    row_of = {i: r for r, i in enumerate(free_rows)}
    for i, n in enumerate(names):
        m = matches[i]
        if m.keyword is not None:
            src = "mapping" if m.priority is not None and m.priority < 0 else "vocabulary"
            conf = 1.0 if m.exact else 0.9
            why = m.kind if m.kind != "approximation" else f"approximation ({m.form})"
            if m.kind == "exact equivalent":
                why = f"exact equivalent ({m.form})"
            lines.append(MappingLine(n, m.keyword, conf, why, src))
            continue
        if not present[i]:
            lines.append(MappingLine(n, None, 0.0, "not present in the static", "none"))
            continue
        r = row_of[i]
        if r in chosen:
            col = chosen[r]
            parts = []
            if name_sc[r, col] >= 0.05:
                parts.append(f"name {name_sc[r, col]:.2f}")
            if d is not None:
                parts.append(f"position {1000 * d[r, col]:.0f} mm")
            why = " + ".join(parts) or "best remaining"
            if r in low:
                why += " (low confidence: check it)"
            if m.displaced_by:
                why += f" (its name is an alias of a keyword taken by {m.displaced_by!r})"
            lines.append(MappingLine(n, fk_kws[col], float(score[r, col]), why, "proposal"))
        else:
            why = f"no keyword scores above {MIN_SCORE:.2f}"
            if m.displaced_by:
                why = f"its keyword went to {m.displaced_by!r} (better name)"
            elif len(fk_kws):
                col = int(np.argmax(score[r]))
                why += f" (best: {fk_kws[col]} {score[r, col]:.2f})"
            lines.append(MappingLine(n, None, 0.0, why, "none"))

    cands: dict[str, tuple[Candidate, ...]] = {}
    for k in missing:
        col = col_of.get(k)
        if col is None:
            cands[k] = ()
            continue
        order = np.argsort(-score[:, col], kind="stable")[:5]
        cands[k] = tuple(
            Candidate(
                fk_names[r],
                float(score[r, col]),
                float(name_sc[r, col]),
                None if d is None else float(d[r, col]),
            )
            for r in order
        )
    proposed_kws = name_kws | {x.keyword for x in lines if x.source == "proposal" and x.keyword is not None}
    after = vocab.evaluate(proposed_kws)
    unresolved = {
        c: "; ".join(mi.describe() for mi in after[c].missing) or "needs " + ", ".join(after[c].blocked_by)
        for c in comps
        if not after[c].satisfied
    }
    return MappingProposal(
        trial,
        model.name,
        tuple(lines),
        cands,
        tuple(missing),
        unresolved,
        reg,
        {c: bool(after[c].satisfied) for c in comps},
    )


def _model_components(model: Model) -> tuple[str, ...]:
    have = (
        {s.component for s in model.segments}
        | {c.component for c in model.coordinates}
        | {m.component for m in model.markers}
    )
    return tuple(c for c in COMPONENTS if c in have)


def _register(x_all, present, pairs, free_rows, free_cols, cloud: _ModelCloud, up_known: bool, prior):
    """Registration + pose refinement; returns (Registration, predicted (K, 3) trial frame)."""
    valid = np.flatnonzero(present)
    if len(valid) < 4 or len(cloud.keywords) < 4:
        return None, None
    m = cloud.rest
    method = "names"
    sc = None
    if len(pairs) >= 4:
        I = np.array([i for i, _ in pairs])
        J = np.array([j for _, j in pairs])
        spread = np.linalg.svd(x_all[I] - x_all[I].mean(0), compute_uv=False)
        if spread[1] > 0.05:  # not (nearly) collinear
            s, R, t, _ = _robust_fit(m[J], x_all[I])
            sc = 0.0
    if sc is None:
        method = "position"
        axes = ("+y",) if up_known else _up_candidates(x_all[valid])
        sc, s, R, t, _ = _global_search(x_all[valid], m, axes)
    cm = cloud.cm
    # start pose: the arm variant that best fits the trial's cloud (trimmed nearest distance)
    xv = x_all[valid]
    best = math.inf
    q = cloud.variants[0] if cloud.variants else cm.coord_default.to(torch.float64)
    for qv in cloud.variants:
        d = np.sqrt(_sqdist(xv, _transform(s, R, t, cloud.posed(qv))).min(1))
        sc_v = float(np.mean(np.minimum(d, TAU * s) ** 2))
        if sc_v < best:
            best, q = sc_v, qv
    q = q.clone()
    free = ~cm.coord_locked
    known = dict(pairs)  # trial row -> model keyword column
    fr = np.array(free_rows, dtype=np.int64)
    fc = np.array(free_cols, dtype=np.int64)
    rms = 0.0
    used: dict[int, int] = dict(known)
    for _ in range(3):
        P = _transform(s, R, t, cloud.posed(q))  # (K, 3) trial frame
        used = dict(known)
        if len(fr) and len(fc):
            d = np.linalg.norm(x_all[fr][:, None, :] - P[fc][None, :, :], axis=-1)
            tau = TAU * s
            pen = (1 - prior[fc])[None, :] * (_PRIOR_M * s) ** 2
            cost = np.concatenate([np.minimum(d, tau) ** 2 + pen, np.full((len(fr), len(fr)), tau**2)], 1)
            rows, cols = linear_assignment(cost)
            for r, c in zip(rows, cols):
                if c < len(fc) and d[r, c] < tau:
                    used[int(fr[r])] = int(fc[c])
        if len(used) < 4:
            break
        I = np.array(list(used))
        J = np.array([used[i] for i in I])
        # the similarity from the pairs that fit rigidly; the pose from all of them (the
        # arms of a subject standing arms-down are outliers of the rigid fit, not of IK)
        s, R, t, _ = _robust_fit(cloud.posed(q)[J], x_all[I])
        # pose: targets in the model frame (uniform scale folded in)
        y = (x_all[I] - t) @ R / s
        M = len(cloud.model.markers)
        targets = torch.zeros(1, M, 3, dtype=torch.float64)
        observed = torch.zeros(1, M, dtype=torch.bool)
        weights = torch.zeros(1, M, dtype=torch.float64)
        mi = torch.as_tensor(cloud.index[J])
        targets[0, mi] = torch.as_tensor(y)
        observed[0, mi] = True
        weights[0, mi] = torch.as_tensor(
            [1.0 if i in known else 0.5 for i in I.tolist()], dtype=torch.float64
        )
        fit = fit_static(
            cm,
            targets,
            observed,
            torch.ones(1, len(cloud.model.segments), 3, dtype=torch.float64),
            weights,
            free.unsqueeze(0),
            torch.ones(1, dtype=torch.bool),
            max_iterations=100,
            pose_prior=_POSE_PRIOR,
            subjects=("mapping",),
        )
        if bool(fit.solved[0]):
            q = fit.q[0]
        P = _transform(s, R, t, cloud.posed(q))
        rms = float(np.sqrt(np.mean(np.sum((P[J] - x_all[I]) ** 2, 1))))
    P = _transform(s, R, t, cloud.posed(q))
    return Registration(method, float(s), rms, len(used), _axis_of(R)), P


# ------------------------------------------------------------ static stage
def propose_for_static(
    obs, s: int, model: Model, vocabulary: Vocabulary, *, path=None
) -> MappingProposal | None:
    """The proposal for subject ``s`` of a static batch (:class:`.observed.StaticObservations`):
    its file marker names, averaged positions and presence.  None without source names."""
    names_s = obs.source_names[s] if obs.source_names else None
    if not names_s:
        return None
    cols = [k for k, n in enumerate(names_s) if n is not None]
    if not cols:
        return None
    names = [names_s[k] for k in cols]
    pos = obs.mean[s, cols].to(torch.float64).numpy()
    present = obs.present[s, cols].numpy()
    return propose_mapping(
        names, pos, present, model, vocabulary=vocabulary, trial=None if path is None else str(path)
    )


def naming_hint(proposal: MappingProposal, keywords: Iterable[str], folder=None) -> tuple[str, str | None]:
    """(message suffix, fix) for a static that fails for naming: the likeliest unmatched
    markers of each missing keyword, and the proposed importVariables lines."""
    kws = [k for k in dict.fromkeys(keywords) if k in proposal.candidates]
    text = proposal.candidates_text(kws)
    suffix = f"; likeliest unmatched markers: {text}" if text else ""
    relevant = [x for x in proposal.proposed() if x.keyword in set(kws)]
    if not relevant:
        return suffix, None
    lines = ", ".join(f"{x.marker} -> {x.keyword} ({x.confidence:.2f})" for x in relevant)
    where = (
        f"mocap map {folder} --write importVariables.txt"
        if folder
        else "mocap map SESSION --write importVariables.txt"
    )
    fix = (
        f"map {lines}: put these as name<TAB>marker<TAB>keyword lines in the session's "
        f"importVariables.txt, or run `{where}` for a complete draft to check"
    )
    return suffix, fix
