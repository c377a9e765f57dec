"""Marker vocabulary: canonical keywords, their accepted names, component requirements.

The data lives in ``configs/markers.toml`` (format and decisions: ``docs/markers.md``).
Readers call :func:`normalize_name` and ``default_vocabulary().keywords_for(names)``;
sessions add ``importVariables.txt`` mappings with :meth:`Vocabulary.with_mappings`;
the static stage asks :meth:`Vocabulary.evaluate` which model components the
static trial supports and, when one is not, which keywords are missing.

Name matching: ``normalize_name`` case-folds, then deletes whitespace, ``.``,
``_`` and ``-``, so ``"R.ASIS"``, ``"r asis"``, ``"R_ASIS"`` and ``"RASIS"`` match.
Besides the spec's own names, every keyword accepts the names *generated* from
the ``[landmarks]`` table by the ``[rules]`` (side spellings before, after or
inside a side-free landmark name, qualifier spellings): ``ASIS_R``, ``EIAS.D``,
``r_knee_study``, ``WaistRFront``, ``R.Toe.Tip`` ...  Each name has a priority
(0 spec name, 1 exact landmark equivalent, 2+ approximation, -1 importVariables
mapping); when two markers of one trial resolve to the same keyword,
:meth:`Vocabulary.keywords_for` gives it to the better one.  The table is built
once per vocabulary and shared by its :meth:`~Vocabulary.with_mappings` copies;
a lookup is one dict access.

Keyword expressions (``Coordinate.requires``, component terms; :mod:`pipeline.core.marker_expr`)
use ``&``, ``|`` and parentheses over keywords, ``&`` binding tighter:
``"RF2M1 & (RF2M2 | RF2M3)"``; for each unmet term the vocabulary reports the
minimal sets of keywords whose presence would make it true.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import itertools
import os
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from .config import CONFIGS_DIR
from .errors import ConfigError, MarkerSetError
from .marker_expr import evaluate_expression, expression_alternatives, expression_keywords, parse_expression

__all__ = [
    "COMPONENTS",
    "ROLES",
    "SIDES",
    "normalize_name",
    "KeywordInfo",
    "NameRules",
    "Landmark",
    "NameMatch",
    "Requirement",
    "Missing",
    "ComponentStatus",
    "Vocabulary",
    "load_vocabulary",
    "load_user_vocabulary",
    "default_vocabulary",
    "vocabulary_for",
    "merge_vocabulary_data",
    "evaluate_components",
    "check_unique_keywords",
]

COMPONENTS = (
    "pelvis",
    "lower_body",
    "upper_body",
    "head",
    "right_arm",
    "left_arm",
    "right_hand",
    "left_hand",
)
ROLES = ("critical", "semi-critical", "optional", "fixed")
SIDES = ("right", "left", "midline", "unsided")
DEFAULT_PATH = CONFIGS_DIR / "markers.toml"

_SEP = re.compile(r"[\s._\-]+")
_KEYWORD = re.compile(r"[A-Za-z][A-Za-z0-9]*\Z")


def normalize_name(name: str) -> str:
    """Matching key of a marker name: case-folded, whitespace and ``. _ -`` removed.

    >>> normalize_name(" R.Knee  Lat ") == normalize_name("r_knee-lat") == "rkneelat"
    True
    """
    return _SEP.sub("", name.casefold())


# -------------------------------------------------------------------- records
@dataclass(frozen=True)
class KeywordInfo:
    """One canonical marker keyword (``configs/markers.toml``)."""

    keyword: str
    role: str  # critical | semi-critical | optional | fixed
    side: str  # right | left | midline | unsided
    segment: str  # SIMM segment name
    names: tuple[str, ...]  # accepted names as the spec spells them
    label: str  # display / model-marker name
    components: tuple[str, ...] = ()
    synonyms: tuple[str, ...] = ()


#: what each name priority means (NameMatch.kind); >= 2 is an approximation
PRIORITY_KIND = {-1: "mapping", 0: "spec name", 1: "exact equivalent"}
APPROXIMATION = "approximation"


@dataclass(frozen=True)
class NameRules:
    """How side-free landmark names become marker names (``[rules]`` of markers.toml).

    ``right``/``left`` side spellings go before or after a landmark name (or in
    place of ``{side}``); a one-letter spelling goes after it only when the
    landmark has ``min_suffix_base`` letters or more.  ``qualifiers`` are the
    spellings of ``{lat}``, ``{med}``, ...; ``strip_prefixes``/``strip_suffixes``
    are decorations removed from a name that matches nothing as it is.
    """

    right: tuple[str, ...] = ("R",)
    left: tuple[str, ...] = ("L",)
    min_suffix_base: int = 4
    strip_prefixes: tuple[str, ...] = ()
    strip_suffixes: tuple[str, ...] = ()
    qualifiers: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


@dataclass(frozen=True)
class Landmark:
    """Side-free names of one keyword's landmark (``[landmarks]`` of markers.toml).

    ``keyword`` is the right keyword of a pair (``left`` its partner) or a
    midline/unsided keyword (``left`` None).  ``exact`` names have priority 1,
    ``approx[i]`` priority ``2 + i``; ``note`` says what an approximation costs.
    """

    keyword: str
    left: str | None
    exact: tuple[str, ...]
    approx: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    note: str | None = None


@dataclass(frozen=True)
class NameMatch:
    """How one marker name resolved (:meth:`Vocabulary.explain`).

    ``priority`` -1 mapping, 0 spec name, 1 exact equivalent, >= 2 approximation;
    ``form`` the accepted name or landmark template that matched (``"{lat}Knee"``);
    ``displaced_by`` the trial marker that kept the keyword (better priority).
    """

    name: str
    keyword: str | None
    priority: int | None = None
    kind: str = "unknown"
    form: str | None = None
    note: str | None = None
    displaced_by: str | None = None

    @property
    def exact(self) -> bool:
        return self.priority is not None and self.priority < 2


@dataclass(frozen=True)
class Requirement:
    """What one model component needs in the static trial (terms are expressions)."""

    component: str
    critical: tuple[str, ...] = ()
    semi_critical: tuple[str, ...] = ()
    requires: tuple[str, ...] = ()

    def keywords(self) -> tuple[str, ...]:
        """Every keyword named by a critical or semi-critical term."""
        return tuple(
            dict.fromkeys(k for t in self.critical + self.semi_critical for k in expression_keywords(t))
        )


@dataclass(frozen=True)
class Missing:
    """An unmet term: ``alternatives`` are the keyword sets that would satisfy it."""

    term: str
    alternatives: tuple[tuple[str, ...], ...]
    names: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def describe(self) -> str:
        """``"VSacral (V.SACRAL, SACRUM, ...) or RPSIS (R.PSIS, ...)"`` for reports."""

        def kw(k: str) -> str:
            n = self.names.get(k, ())
            return f"{k} ({', '.join(n)})" if n else k

        return " or ".join(" and ".join(kw(k) for k in a) for a in self.alternatives)


@dataclass(frozen=True)
class ComponentStatus:
    """Result of checking one component against the keywords of a static trial."""

    component: str
    satisfied: bool  # all critical terms hold and required components too
    missing: tuple[Missing, ...]  # unmet critical terms
    semi_missing: tuple[Missing, ...]  # unmet semi-critical terms (informational)
    blocked_by: tuple[str, ...] = ()  # required components that are not satisfied


def evaluate_components(vocabulary: Vocabulary, present: Iterable[str]) -> dict[str, ComponentStatus]:
    """Check every component's requirement against the present keywords (pure).

    Returns ``{component: ComponentStatus}`` in :data:`COMPONENTS` order.
    """
    have = {vocabulary.canonical(k) for k in present}
    own: dict[str, tuple[tuple[Missing, ...], tuple[Missing, ...]]] = {}
    for req in vocabulary.requirements:

        def unmet(terms: tuple[str, ...]) -> tuple[Missing, ...]:
            out = []
            for t in terms:
                alts = expression_alternatives(t, have)
                if alts != ((),):
                    names = {k: vocabulary.names_for(k) for a in alts for k in a}
                    out.append(Missing(t, alts, names))
            return tuple(out)

        own[req.component] = (unmet(req.critical), unmet(req.semi_critical))
    status: dict[str, ComponentStatus] = {}

    def resolve(comp: str, stack: tuple[str, ...] = ()) -> ComponentStatus:
        if comp in status:
            return status[comp]
        req = vocabulary.requirement(comp)
        blocked = tuple(
            r for r in req.requires if r not in stack and not resolve(r, stack + (comp,)).satisfied
        )
        crit, semi = own[comp]
        status[comp] = ComponentStatus(comp, not crit and not blocked, crit, semi, blocked)
        return status[comp]

    for r in vocabulary.requirements:
        resolve(r.component)
    return {c: status[c] for c in COMPONENTS if c in status}


# ------------------------------------------------------------------ name table
_PLACEHOLDER = re.compile(r"\{([a-z]+)(\?)?\}")


def _expand(template: str, qualifiers: Mapping[str, tuple[str, ...]]) -> list[str]:
    """Every spelling of a landmark template: ``"Knee{lat?}"`` -> Knee, KneeLat, KneeOut, ...

    ``{side}`` is kept for :func:`_sided`.
    """
    parts = _PLACEHOLDER.split(template)
    # re.split with 2 groups: text, name, optional-mark, text, ...
    options: list[list[str]] = []
    for i in range(0, len(parts), 3):
        options.append([parts[i]])
        if i + 1 < len(parts):
            name, optional = parts[i + 1], parts[i + 2]
            if name == "side":
                options.append(["{side}"])
            else:
                options.append(([""] if optional else []) + list(qualifiers[name]))
    return ["".join(c) for c in itertools.product(*options)]


def _sided(base: str, spellings: Sequence[str], min_suffix_base: int) -> list[str]:
    """Normalised names of ``base`` with each side spelling before, after or at ``{side}``."""
    if "{side}" in base:
        return [normalize_name(base.replace("{side}", s)) for s in spellings]
    nb = normalize_name(base)
    out = []
    for s in spellings:
        ns = normalize_name(s)
        out.append(ns + nb)
        if len(ns) > 1 or len(nb) >= min_suffix_base:
            out.append(nb + ns)
    return out


@dataclass(frozen=True, eq=False)
class _NameTable:
    """normalised name -> (keyword, priority, form); built once, shared by derived vocabularies."""

    names: Mapping[str, tuple[str, int, str]]
    notes: Mapping[str, str]  # keyword -> what its approximations cost
    strip_prefixes: tuple[str, ...]
    strip_suffixes: tuple[str, ...]

    def get(self, key: str) -> tuple[str, int, str] | None:
        hit = self.names.get(key)
        if hit is not None or not key:
            return hit
        for p in self.strip_prefixes:
            if key.startswith(p) and len(key) > len(p):
                hit = self.names.get(key[len(p) :])
                if hit is not None:
                    return hit
        for s in self.strip_suffixes:
            if key.endswith(s) and len(key) > len(s):
                core = key[: -len(s)]
                hit = self.names.get(core)
                if hit is not None:
                    return hit
                for p in self.strip_prefixes:
                    if core.startswith(p) and len(core) > len(p):
                        hit = self.names.get(core[len(p) :])
                        if hit is not None:
                            return hit
        return None


def _build_table(
    entries: Sequence[KeywordInfo],
    landmarks: Sequence[Landmark],
    rules: NameRules,
    user: frozenset[tuple[str, str]],
    source: str | None,
) -> _NameTable:
    """Spec names (priority 0) then every generated landmark name; collisions are errors.

    A name given in a user vocabulary file (``user``: (keyword, name) pairs) wins
    over a built-in name of another keyword.
    """
    names: dict[str, tuple[str, int, str]] = {}
    from_user: dict[str, bool] = {}

    def add(key: str, kw: str, prio: int, form: str, is_user: bool) -> None:
        if not key:
            return
        prev = names.get(key)
        if prev is None or (prev[0] == kw and prio < prev[1]):
            names[key] = (kw, prio, form)
            from_user[key] = is_user
        elif prev[0] != kw:
            if is_user and not from_user[key]:
                names[key] = (kw, prio, form)
                from_user[key] = True
            elif from_user[key] and not is_user:
                return
            else:
                raise ConfigError(
                    f"marker name {form!r} is accepted for both {prev[0]} and {kw} "
                    f"(as {prev[2]!r} and {form!r}; names match ignoring case, spaces, . _ -)",
                    path=source,
                    fix="give each name to one keyword",
                )

    for e in entries:
        for n in (e.keyword,) + e.synonyms + e.names:
            add(normalize_name(n), e.keyword, 0, n, (e.keyword, n) in user)
    side = {e.keyword: e.side for e in entries}
    notes: dict[str, str] = {}
    for lm in landmarks:
        tiers = [(1, t) for t in lm.exact] + [(2 + i, t) for i, t in enumerate(lm.approx)]
        sided = side[lm.keyword] in ("right", "left")
        for prio, tpl in tiers:
            is_user = (lm.keyword, tpl) in user
            for base in _expand(tpl, rules.qualifiers):
                if not sided:
                    add(normalize_name(base), lm.keyword, prio, tpl, is_user)
                    continue
                for kw, spellings in ((lm.keyword, rules.right), (lm.left, rules.left)):
                    if kw is None:
                        continue
                    for key in _sided(base, spellings, rules.min_suffix_base):
                        add(key, kw, prio, tpl, is_user)
        if lm.note:
            for kw in (lm.keyword, lm.left):
                if kw is not None:
                    notes[kw] = lm.note
    strip = (
        tuple(map(normalize_name, rules.strip_prefixes)),
        tuple(map(normalize_name, rules.strip_suffixes)),
    )
    return _NameTable(names, notes, *strip)


# ------------------------------------------------------------------ vocabulary
@dataclass(frozen=True, eq=False)
class Vocabulary:
    """Immutable keyword table plus name lookup; build with :func:`load_vocabulary`.

    ``mappings`` are extra ``(name, keyword)`` pairs (importVariables.txt) that
    take precedence over the built-in names.  ``landmarks`` and ``rules`` generate
    the non-spec names (module docstring); ``user_names`` are the (keyword, name)
    pairs a user vocabulary file added (they win over built-in names).  Lookups
    are dict-based, O(1); the generated table is shared with derived vocabularies.
    """

    entries: tuple[KeywordInfo, ...]
    requirements: tuple[Requirement, ...]
    mappings: tuple[tuple[str, str], ...] = ()
    source: str | None = None
    landmarks: tuple[Landmark, ...] = ()
    rules: NameRules = field(default_factory=NameRules)
    user_names: frozenset[tuple[str, str]] = frozenset()
    table: _NameTable | None = field(default=None, repr=False)
    # lookup tables built by __post_init__
    _info: dict[str, KeywordInfo] = field(init=False, repr=False, compare=False)
    _canon: dict[str, str] = field(init=False, repr=False, compare=False)
    _mapped: dict[str, tuple[str, int, str]] = field(init=False, repr=False, compare=False)
    _req: dict[str, Requirement] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        info = {e.keyword: e for e in self.entries}
        canon: dict[str, str] = {}
        for e in self.entries:
            for s in (e.keyword,) + e.synonyms:
                other = canon.setdefault(s.casefold(), e.keyword)
                if other != e.keyword:
                    raise ConfigError(
                        f"keyword spelling {s!r} used by {other} and {e.keyword}", path=self.source
                    )
        if self.table is None:
            table = _build_table(self.entries, self.landmarks, self.rules, self.user_names, self.source)
            object.__setattr__(self, "table", table)
        mapped: dict[str, tuple[str, str]] = {}
        for name, kw in self.mappings:
            key = normalize_name(name)
            if not key:
                raise MarkerSetError(f"empty marker name mapped to {kw!r}")
            target = canon.get(kw.casefold())
            if target is None:
                raise MarkerSetError(
                    f"unknown keyword {kw!r} for marker {name!r}", marker=name, fix=_near(kw, list(info))
                )
            prev = mapped.get(key)
            if prev is not None and prev[1] != target:
                raise MarkerSetError(
                    f"marker {name!r} mapped to {target} but {prev[0]!r} "
                    f"(same name ignoring case/spaces/. _ -) to {prev[1]}",
                    marker=name,
                )
            mapped[key] = (name, target)
        object.__setattr__(self, "_info", info)
        object.__setattr__(self, "_canon", canon)
        object.__setattr__(self, "_mapped", {k: (v[1], -1, v[0]) for k, v in mapped.items()})
        object.__setattr__(self, "_req", {r.component: r for r in self.requirements})

    @property
    def _table(self) -> _NameTable:
        assert self.table is not None  # built by __post_init__
        return self.table

    # lookups ---------------------------------------------------------------
    def _hit(self, name: str) -> tuple[str, int, str] | None:
        """(keyword, priority, form) of a marker name, or None."""
        key = normalize_name(name)
        return self._mapped.get(key) or self._table.get(key)

    @property
    def keywords(self) -> tuple[str, ...]:
        """All canonical keywords in file order."""
        return tuple(e.keyword for e in self.entries)

    @property
    def n_names(self) -> int:
        """Number of accepted normalised names (spec, generated and mapped)."""
        return len(self._table.names.keys() | self._mapped.keys())

    def keyword(self, name: str, *, approximate: bool = False) -> str | None:
        """Canonical keyword of one marker name, or None when the name is unknown.

        Out of a trial's context only certain names count: spec names, exact landmark
        equivalents and mappings.  An approximation (``R.Toe.Tip`` for RToe) is given
        only with ``approximate=True`` -- :meth:`keywords_for` uses it for a trial, where
        a better-named marker of the same keyword can take precedence.  This is what
        makes model markers (``mk.keyword or vocabulary.keyword(mk.name)``) safe: an
        OpenSim model with both ``R.Toe.Lat`` and ``R.Midfoot.Lat`` gives only the first
        the keyword RLatFoot, the second is matched by its name.
        """
        hit = self._hit(name)
        if hit is None or (hit[1] >= 2 and not approximate):
            return None
        return hit[0]

    def keywords_for(self, names: Sequence[str]) -> tuple[str | None, ...]:
        """Keywords of one trial's marker names (what readers store in ``Trial.keywords``).

        When several names resolve to one keyword, the one with the best priority
        keeps it and the others get None (``R.MT2`` beats ``R.Toe.Tip`` for RToe);
        equal best priorities, and any clash involving an importVariables mapping,
        are kept, so :func:`check_unique_keywords` reports them.
        """
        # hot path (every trial of an archive): local names, no per-name method calls
        mapped, table, stripped, sub = self._mapped, self._table.names, self._table.get, _SEP.sub
        hits: list[tuple[str, int, str] | None] = []
        out: list[str | None] = []
        seen: set[str] = set()
        dup = False
        for n in names:
            key = sub("", n.casefold())
            h = mapped.get(key) or table.get(key) or stripped(key)
            hits.append(h)
            if h is None:
                out.append(None)
            else:
                k = h[0]
                dup = dup or k in seen
                seen.add(k)
                out.append(k)
        if not dup:  # the usual case: no keyword claimed twice
            return tuple(out)
        for _winner, losers in self._displaced(hits):
            for i in losers:
                out[i] = None
        return tuple(out)

    def _displaced(self, hits: list) -> list[tuple[int, list[int]]]:
        """(winner, losers) index groups where names share a keyword (see keywords_for)."""
        groups: dict[str, list[int]] = {}
        for i, h in enumerate(hits):
            if h is not None:
                groups.setdefault(h[0], []).append(i)
        out = []
        for idx in groups.values():
            # an importVariables mapping never silently displaces another marker: the
            # clash stays visible (check_unique_keywords names both markers)
            if len(idx) < 2 or any(hits[i][1] < 0 for i in idx):
                continue
            best = min(hits[i][1] for i in idx)
            winners = [i for i in idx if hits[i][1] == best]
            losers = [i for i in idx if hits[i][1] != best]
            if losers:
                out.append((winners[0], losers))
        return out

    def explain(self, names: Sequence[str]) -> tuple[NameMatch, ...]:
        """:meth:`keywords_for` with the reason for each name (:class:`NameMatch`)."""
        return self._resolve(names)

    def approximations(self, names: Sequence[str]) -> tuple[str, ...]:
        """One warning text per name that got a critical or semi-critical keyword as an
        approximation (optional markers get measured offsets: no cost, no warning)."""
        out = []
        for m in self._resolve(names):
            if m.keyword is None or m.exact:
                continue
            if self._info[m.keyword].role in ("critical", "semi-critical"):
                cost = f": {m.note}" if m.note else ""
                out.append(f"marker {m.name!r} used as {m.keyword} (approximation, {m.form!r}){cost}")
        return tuple(out)

    def _resolve(self, names: Sequence[str]) -> tuple[NameMatch, ...]:
        hits = [self._hit(n) for n in names]
        out: list[NameMatch] = []
        for n, h in zip(names, hits):
            if h is None:
                out.append(NameMatch(n, None))
                continue
            kind = PRIORITY_KIND.get(h[1], APPROXIMATION)
            note = self._table.notes.get(h[0]) if h[1] >= 2 else None
            out.append(NameMatch(n, h[0], h[1], kind, h[2], note))
        for winner, losers in self._displaced(hits):
            for i in losers:
                out[i] = dataclasses.replace(out[i], keyword=None, displaced_by=out[winner].name)
        return tuple(out)

    def canonical(self, keyword: str) -> str:
        """Canonical spelling of a keyword or synonym (case-insensitive), e.g. RF3M3 -> RMiddleFinger."""
        try:
            return self._canon[keyword.casefold()]
        except KeyError:
            raise MarkerSetError(f"unknown keyword {keyword!r}", fix=_near(keyword, self.keywords)) from None

    def is_keyword(self, keyword: str) -> bool:
        return keyword.casefold() in self._canon

    def info(self, keyword: str) -> KeywordInfo:
        return self._info[self.canonical(keyword)]

    def names_for(self, keyword: str) -> tuple[str, ...]:
        """Accepted names (spec names plus mapped) of a keyword (generated names are not listed)."""
        kw = self.canonical(keyword)
        return self._info[kw].names + tuple(n for n, k in self.mappings if self.canonical(k) == kw)

    def landmark_names(self, keyword: str) -> tuple[str, ...]:
        """Side-free landmark names (templates) of a keyword, exact first (for name similarity)."""
        kw = self.canonical(keyword)
        out: list[str] = []
        for lm in self.landmarks:
            if kw in (lm.keyword, lm.left):
                out += list(lm.exact) + list(lm.approx)
        return tuple(out)

    def requirement(self, component: str) -> Requirement:
        try:
            return self._req[component]
        except KeyError:
            raise KeyError(f"unknown component {component!r}; known: {list(self._req)}") from None

    # derived vocabularies and checks --------------------------------------
    def with_mappings(self, mappings: Mapping[str, str] | Iterable[tuple[str, str]]) -> Vocabulary:
        """A new vocabulary where ``name -> keyword`` pairs override the built-in names."""
        pairs = tuple(mappings.items()) if isinstance(mappings, Mapping) else tuple(mappings)
        return dataclasses.replace(self, mappings=self.mappings + pairs)

    def expression(self, text: str) -> tuple:
        """Parse an expression and canonicalise its keywords (synonyms, case)."""

        def canon(e: tuple) -> tuple:
            if e[0] == "kw":
                return ("kw", self.canonical(e[1]))
            return (e[0], tuple(canon(s) for s in e[1]))

        return canon(parse_expression(text))

    def evaluate_expression(self, text: str, present: Iterable[str]) -> bool:
        return evaluate_expression(self.expression(text), {self.canonical(k) for k in present})

    def evaluate(self, present: Iterable[str]) -> dict[str, ComponentStatus]:
        """:func:`evaluate_components` for this vocabulary."""
        return evaluate_components(self, present)

    def __repr__(self) -> str:
        return (
            f"Vocabulary({len(self.entries)} keywords, {self.n_names} names, {len(self.mappings)} mappings)"
        )


def _near(word: str, choices: Sequence[str]) -> str:
    near = difflib.get_close_matches(word, choices, n=3)
    return f"did you mean {near}?" if near else "see configs/markers.toml for the keywords"


def check_unique_keywords(names: Sequence[str], keywords: Sequence[str | None], *, path=None) -> None:
    """Raise MarkerSetError when two markers of one trial resolve to the same keyword."""
    seen: dict[str, str] = {}
    for n, k in zip(names, keywords):
        if k is None:
            continue
        if k in seen:
            raise MarkerSetError(
                f"markers {seen[k]!r} and {n!r} both resolve to keyword {k}",
                path=path,
                marker=n,
                fix="rename or remove one, or map one to another keyword in importVariables.txt",
            )
        seen[k] = n


# --------------------------------------------------------------------- loading
_TOP = {"vocabulary", "components", "segments", "keywords", "rules", "landmarks", "sources"}
_ENTRY = {"role", "side", "segment", "names", "label", "synonyms"}
_COMP = {"critical", "semi_critical", "requires"}
_RULES = {"right", "left", "min_suffix_base", "strip_prefixes", "strip_suffixes", "qualifiers"}
_LANDMARK = {"exact", "approx", "sources", "note", "left"}


def vocabulary_from_dict(
    data: Mapping[str, Any],
    *,
    source: str | None = None,
    user_names: frozenset[tuple[str, str]] = frozenset(),
) -> Vocabulary:
    """Validate the parsed markers.toml structure and build a :class:`Vocabulary`."""

    def fail(msg: str, fix: str | None = None) -> ConfigError:
        return ConfigError(msg, path=source, fix=fix)

    def strs(where: str, v: Any) -> tuple[str, ...]:
        if not isinstance(v, list) or not all(isinstance(x, str) and x.strip() for x in v):
            raise fail(f"{where}: expected a list of non-empty strings")
        return tuple(v)

    unknown = set(data) - _TOP
    if unknown:
        raise fail(f"unknown top-level key(s) {sorted(unknown)}", fix=f"allowed: {sorted(_TOP)}")
    comps = data.get("components", {})
    if set(comps) != set(COMPONENTS):
        raise fail(f"[components] must define exactly {list(COMPONENTS)}, got {list(comps)}")
    segments = {s: strs(f"[segments].{s}", c) for s, c in data.get("segments", {}).items()}
    for s, cs in segments.items():
        if set(cs) - set(COMPONENTS):
            raise fail(f"[segments].{s}: unknown component(s) {sorted(set(cs) - set(COMPONENTS))}")
    raw = data.get("keywords", {})
    reqs = []
    for c in COMPONENTS:
        spec = comps[c]
        if set(spec) - _COMP:
            raise fail(f"[components.{c}]: unknown key(s) {sorted(set(spec) - _COMP)}")
        r = Requirement(
            c,
            strs(f"{c}.critical", spec.get("critical", [])),
            strs(f"{c}.semi_critical", spec.get("semi_critical", [])),
            strs(f"{c}.requires", spec.get("requires", [])),
        )
        for t in r.critical + r.semi_critical:
            for k in expression_keywords(t):
                if k not in raw:
                    raise fail(f"[components.{c}]: term {t!r} names unknown keyword {k!r}")
        if set(r.requires) - set(COMPONENTS):
            raise fail(f"[components.{c}].requires: unknown component(s)")
        reqs.append(r)
    crit = {k for r in reqs for t in r.critical for k in expression_keywords(t)}
    semi = {k for r in reqs for t in r.semi_critical for k in expression_keywords(t)}
    entries = []
    for kw, e in raw.items():
        w = f"[keywords].{kw}"
        if not _KEYWORD.match(kw):
            raise fail(f"{w}: keywords must be letters and digits, starting with a letter")
        if (
            not isinstance(e, Mapping)
            or set(e) - _ENTRY
            or not {"role", "side", "segment", "names"} <= set(e)
        ):
            raise fail(
                f"{w}: needs role, side, segment, names (optional label, synonyms); "
                f"allowed keys {sorted(_ENTRY)}"
            )
        role, side, seg = e["role"], e["side"], e["segment"]
        if role not in ROLES or side not in SIDES:
            raise fail(f"{w}: role must be one of {ROLES} and side one of {SIDES}")
        if seg not in segments:
            raise fail(f"{w}: segment {seg!r} is not listed under [segments]")
        want = "critical" if kw in crit else "semi-critical" if kw in semi else None
        if (want or "optional") != role and not (want is None and role == "fixed"):
            raise fail(f"{w}: role {role!r} disagrees with the component terms ({want or 'not in any term'})")
        names = strs(f"{w}.names", e["names"])
        comp = {c for r in reqs if kw in r.keywords() for c in [r.component]} | set(segments[seg])
        syn = strs(f"{w}.synonyms", e.get("synonyms", []))
        if not all(_KEYWORD.match(s) for s in syn):
            raise fail(f"{w}: synonyms must be letters and digits")
        entries.append(
            KeywordInfo(
                kw,
                role,
                side,
                seg,
                names,
                e.get("label", names[0]),
                tuple(c for c in COMPONENTS if c in comp),
                syn,
            )
        )
    rules = _rules_from_dict(data.get("rules", {}), fail, strs)
    sources = data.get("sources", {})
    if not isinstance(sources, Mapping) or not all(isinstance(v, str) for v in sources.values()):
        raise fail('[sources]: expected tag = "citation" strings')
    by_kw = {e.keyword: e for e in entries}
    landmarks = tuple(
        _landmark_from_dict(kw, v, by_kw, rules, set(sources), fail, strs)
        for kw, v in data.get("landmarks", {}).items()
    )
    return Vocabulary(
        tuple(entries), tuple(reqs), source=source, landmarks=landmarks, rules=rules, user_names=user_names
    )


def _rules_from_dict(r: Any, fail, strs) -> NameRules:
    if not isinstance(r, Mapping) or set(r) - _RULES:
        raise fail(f"[rules]: allowed keys {sorted(_RULES)}")
    quals = r.get("qualifiers", {})
    if not isinstance(quals, Mapping):
        raise fail("[rules.qualifiers]: expected name = [spellings] entries")
    for q in quals:
        if not re.fullmatch(r"[a-z]+", q) or q == "side":
            raise fail(f"[rules.qualifiers].{q}: qualifier names are lower-case letters (not 'side')")
    n = r.get("min_suffix_base", 4)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise fail("[rules].min_suffix_base: expected a positive integer")
    return NameRules(
        right=strs("[rules].right", r.get("right", ["R"])),
        left=strs("[rules].left", r.get("left", ["L"])),
        min_suffix_base=n,
        strip_prefixes=strs("[rules].strip_prefixes", r.get("strip_prefixes", [])),
        strip_suffixes=strs("[rules].strip_suffixes", r.get("strip_suffixes", [])),
        qualifiers={q: strs(f"[rules.qualifiers].{q}", v) for q, v in quals.items()},
    )


def _landmark_from_dict(kw: str, v: Any, by_kw, rules: NameRules, sources: set, fail, strs) -> Landmark:
    w = f"[landmarks].{kw}"
    if not isinstance(v, Mapping) or set(v) - _LANDMARK or "exact" not in v and "approx" not in v:
        raise fail(
            f"{w}: needs exact and/or approx (optional sources, note, left); allowed {sorted(_LANDMARK)}"
        )
    if kw not in by_kw:
        raise fail(f"{w}: unknown keyword {kw!r}", fix=_near(kw, list(by_kw)))
    side = by_kw[kw].side
    left: str | None = None
    if side in ("right", "left"):
        if side != "right":
            raise fail(f"{w}: name the right keyword of a pair (its left partner is derived)")
        left = v.get("left") or ("L" + kw[1:] if kw.startswith("R") else None)
        if left is not None and left not in by_kw:
            if "left" in v:
                raise fail(f"{w}: left partner {left!r} is not a keyword")
            left = None  # a right-only keyword (RBAK)
        if left is not None and by_kw[left].side != "left":
            raise fail(f"{w}: partner {left!r} is not a left keyword")
    elif "left" in v:
        raise fail(f"{w}: 'left' only for sided keywords")
    exact = strs(f"{w}.exact", v.get("exact", []))
    approx = strs(f"{w}.approx", v.get("approx", []))
    for tpl in exact + approx:
        for name, _ in _PLACEHOLDER.findall(tpl):
            if name == "side" and left is None and side not in ("right", "left"):
                raise fail(f"{w}: {{side}} in {tpl!r} but {kw} has no side")
            if name != "side" and name not in rules.qualifiers:
                raise fail(
                    f"{w}: unknown placeholder {{{name}}} in {tpl!r}",
                    fix=f"known: {sorted(rules.qualifiers)}",
                )
        if re.search(r"[{}]", _PLACEHOLDER.sub("", tpl)):
            raise fail(f"{w}: unbalanced braces in {tpl!r}")
    src = strs(f"{w}.sources", v.get("sources", []))
    if set(src) - sources:
        raise fail(f"{w}: unknown source tag(s) {sorted(set(src) - sources)}", fix="add them to [sources]")
    note = v.get("note")
    if note is not None and not isinstance(note, str):
        raise fail(f"{w}.note: expected a string")
    return Landmark(kw, left, exact, approx, src, note)


def _read_toml(p: Path) -> dict:
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read marker vocabulary: {e.strerror}", path=p) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"invalid TOML: {e}", path=p) from None


def load_vocabulary(path: str | Path | None = None) -> Vocabulary:
    """Read a complete vocabulary TOML file (default ``configs/markers.toml``)."""
    p = Path(path) if path is not None else DEFAULT_PATH
    return vocabulary_from_dict(_read_toml(p), source=str(p))


def merge_vocabulary_data(
    base: Mapping[str, Any], user: Mapping[str, Any], *, source: str | None = None
) -> tuple[dict, frozenset[tuple[str, str]]]:
    """Merge a user vocabulary file into the built-in data (``[session] vocabulary``).

    Returns (merged data, the (keyword, name) pairs the user added).  Rules:
    ``[keywords.X]`` and ``[landmarks.X]`` of an existing X extend its name lists
    (``names``, ``synonyms``, ``exact``, ``approx``, ``sources``) and override the
    other fields; new X are added whole; ``[components.X]`` replaces X;
    ``[segments]``, ``[sources]`` and ``[rules]`` scalars update, ``[rules]`` lists
    and qualifiers extend.  A user name that the built-in file gives to another
    keyword moves to the user's keyword.
    """
    unknown = set(user) - _TOP
    if unknown:
        raise ConfigError(
            f"unknown top-level key(s) {sorted(unknown)}", path=source, fix=f"allowed: {sorted(_TOP)}"
        )
    out = copy.deepcopy(dict(base))
    added: set[tuple[str, str]] = set()
    lists = {"names", "synonyms", "exact", "approx", "sources"}
    for table in ("keywords", "landmarks"):
        dest = out.setdefault(table, {})
        for kw, entry in user.get(table, {}).items():
            if not isinstance(entry, Mapping):
                raise ConfigError(f"[{table}].{kw}: expected a table", path=source)
            cur = dest.setdefault(kw, {})
            for k, v in entry.items():
                if k in lists and isinstance(v, list):
                    cur[k] = list(cur.get(k, [])) + [x for x in v if x not in cur.get(k, [])]
                    if k in ("names", "exact", "approx"):
                        added.update((kw, x) for x in v if isinstance(x, str))
                else:
                    cur[k] = v
    for kw, spec in user.get("components", {}).items():
        out.setdefault("components", {})[kw] = spec
    for table in ("segments", "sources", "vocabulary"):
        out.setdefault(table, {}).update(user.get(table, {}))
    rules = out.setdefault("rules", {})
    for k, v in user.get("rules", {}).items():
        if k == "qualifiers" and isinstance(v, Mapping):
            q = rules.setdefault("qualifiers", {})
            for name, sp in v.items():
                q[name] = list(q.get(name, [])) + [
                    x for x in (sp if isinstance(sp, list) else [sp]) if x not in q.get(name, [])
                ]
        elif isinstance(v, list):
            rules[k] = list(rules.get(k, [])) + [x for x in v if x not in rules.get(k, [])]
        else:
            rules[k] = v
    return out, frozenset(added)


def load_user_vocabulary(path: str | Path, *, base: str | Path | None = None) -> Vocabulary:
    """The built-in vocabulary (or ``base``) extended/overridden by the user file ``path``."""
    p = Path(path)
    b = Path(base) if base is not None else DEFAULT_PATH
    merged, added = merge_vocabulary_data(_read_toml(b), _read_toml(p), source=str(p))
    return vocabulary_from_dict(merged, source=str(p), user_names=added)


@lru_cache(maxsize=1)
def default_vocabulary() -> Vocabulary:
    """The built-in vocabulary (``configs/markers.toml``), loaded once per process."""
    return load_vocabulary()


_USER_CACHE: dict[tuple[str, int], Vocabulary] = {}


def vocabulary_for(path: str | Path | None) -> Vocabulary:
    """The run's vocabulary: built-in when ``path`` is None/"", else the user file merged in.

    Cached per process by (resolved path, modification time).
    """
    if path is None or str(path) == "":
        return default_vocabulary()
    p = Path(path).resolve()
    try:
        key = (str(p), os.stat(p).st_mtime_ns)
    except OSError as e:
        raise ConfigError(
            f"cannot read marker vocabulary: {e.strerror}", path=p, fix="check [session] vocabulary"
        ) from None
    if key not in _USER_CACHE:
        if len(_USER_CACHE) > 8:
            _USER_CACHE.clear()
        _USER_CACHE[key] = load_user_vocabulary(p)
    return _USER_CACHE[key]
