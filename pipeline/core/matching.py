"""The one rule that pairs a trial's markers with a model's markers.

``mocap ik`` pairs the markers of one trial file (:func:`pipeline.ik.problem.targets_from_trial`),
``mocap run`` the columns of a session batch (:meth:`pipeline.io.batch.SessionBatch.model_columns`);
both call :func:`match_markers`, so a trial gives the same pairs either way.

Rule, in three passes over the model markers (model order); a trial marker feeds at most
one model marker, the first that claims it:

1. ``keyword``: the model marker's keyword -- its own ``Marker.keyword``, else the
   vocabulary's keyword of its name, in the vocabulary's canonical spelling -- equals the
   trial marker's keyword (``Trial.keywords``: from the lab's names and importVariables.txt);
2. ``name``: the names are identical;
3. ``normalised``: the names are equal after :func:`~pipeline.core.vocabulary.normalize_name`
   (case, whitespace and ``. _ -`` ignored).

Keywords come first because they are the project's matching currency: a model marker
``R.ASIS`` and a trial marker ``RASI`` (or ``Patient:R_ASIS``) meet through ``RASIS``.
Names catch the markers no vocabulary knows (OpenSim models, a lab's extra markers).
The vocabulary passed in is the trial's: the one its keywords were resolved with.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .vocabulary import Vocabulary, normalize_name

__all__ = ["MarkerMatch", "ModelMarker", "model_keyword", "match_markers"]


class ModelMarker(Protocol):
    """What the rule reads of a model marker (:class:`pipeline.model.spec.Marker`)."""

    @property
    def name(self) -> str: ...
    @property
    def keyword(self) -> str | None: ...


@dataclass(frozen=True)
class MarkerMatch:
    """``trial_index (M,)`` int64: the trial column feeding each model marker, -1 if none;
    ``how (M,)``: ``"keyword"``, ``"name"``, ``"normalised"`` or ``""``; ``unused``: names of
    the trial's markers that feed no model marker (unnamed columns left out)."""

    trial_index: np.ndarray
    how: tuple[str, ...]
    unused: tuple[str, ...]

    def pairs(self, names: Sequence[str | None], markers: Sequence[ModelMarker]) -> dict[str, str | None]:
        """``{model marker name: trial marker name}`` of the matched markers."""
        return {m.name: names[i] for m, i in zip(markers, self.trial_index.tolist()) if i >= 0}


def model_keyword(marker: ModelMarker, vocabulary: Vocabulary) -> str | None:
    """The keyword a model marker is matched by: ``marker.keyword``, else the vocabulary's
    keyword of its name; canonical spelling when the vocabulary knows it."""
    kw = marker.keyword or vocabulary.keyword(marker.name)
    if kw is not None and vocabulary.is_keyword(kw):
        kw = vocabulary.canonical(kw)
    return kw


def match_markers(
    markers: Sequence[ModelMarker],
    names: Sequence[str | None],
    keywords: Sequence[str | None],
    vocabulary: Vocabulary,
) -> MarkerMatch:
    """Pair model ``markers (M)`` with trial columns ``names (N)`` / ``keywords (N)`` (see the
    module docstring for the rule).

    ``names[i]`` is the trial's name of column ``i`` (None for a column without one, e.g.
    a batch column gathered by keyword), ``keywords[i]`` its canonical keyword or None.
    """
    if len(names) != len(keywords):
        raise ValueError(f"{len(names)} names but {len(keywords)} keywords")
    by_kw: dict[str, int] = {}
    exact: dict[str, int] = {}
    normal: dict[str, int] = {}
    for i, (n, k) in enumerate(zip(names, keywords)):
        if k is not None:
            by_kw.setdefault(k, i)
        if n is not None:
            exact.setdefault(n, i)
            normal.setdefault(normalize_name(n), i)
    # a model's names resolve as a trial's do (Vocabulary.keywords_for): of R.Toe.Lat and
    # R.Midfoot.Lat (both names of RLatFoot) only the better one carries the keyword
    by_name = vocabulary.keywords_for([m.name for m in markers])
    wanted = [model_keyword(m, vocabulary) if m.keyword else k for m, k in zip(markers, by_name)]

    def keyword_column(j: int) -> int | None:
        w = wanted[j]
        return None if w is None else by_kw.get(w)

    passes: tuple[tuple[str, Callable[[int], int | None]], ...] = (
        ("keyword", keyword_column),
        ("name", lambda j: exact.get(markers[j].name)),
        ("normalised", lambda j: normal.get(normalize_name(markers[j].name))),
    )
    idx = np.full(len(markers), -1, dtype=np.int64)
    how = [""] * len(markers)
    used: set[int] = set()
    for label, find in passes:
        for j in range(len(markers)):
            if idx[j] >= 0:
                continue
            col = find(j)
            if col is not None and col not in used:
                idx[j], how[j] = col, label
                used.add(col)
    unused = tuple(n for i, n in enumerate(names) if i not in used and n is not None)
    return MarkerMatch(idx, tuple(how), unused)
