"""SessionBatch: many subjects' static and motion trials as torch tensors plus masks.

``load_sessions(paths, config=...)`` reads session folders (:mod:`.session`) into one batch;
``build_batch(loaded)`` stacks sessions already read.

Layout (S subjects, K canonical markers, T motion-trial slots)::

    batch.keywords              NameIndex of K markers: keywords (vocabulary order), then
                                markers without a keyword by normalised name
    batch.is_keyword            (K,) bool, False for those name-only markers
    batch.static.positions      (S, Fs, K, 3) metres, 0 where missing or padding
    batch.static.mask           (S, Fs, K) bool
    batch.motions[t].positions  (S, F_t, K, 3): the t-th motion trial of each subject
    batch.motions[t].present    (S,) bool: False for subjects with fewer than t+1 trials
    .n_frames (S,) int64, .rates (S,), .first_frames (S,), .paths, .source_names,
    .events (S,) each subject's Trial.events (gait events from the file; () if none)
    batch.model_columns(model.markers)  (S, M) column feeding each model marker (-1: none)

Subjects are padded to the longest trial of a slot; padding frames have mask
False.  NaN never enters a tensor.  ``batch.static.subject(s)`` (and
``motions[t].subject(s)``) gives cheap numpy views back for reports.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..core.config import Config, load_config
from ..core.errors import SessionError
from ..core.matching import ModelMarker, match_markers
from ..core.names import NameIndex
from ..core.vocabulary import ComponentStatus, Vocabulary, normalize_name
from .lab_frame import LabFrame
from .personal import Personal
from .session import SESSION_FILE, LoadedSession, Session, load_session
from .trial import Trial

__all__ = ["SubjectTrial", "TrialBatch", "SessionBatch", "build_batch", "load_sessions", "take_columns"]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class SubjectTrial:
    """One subject's slice of a :class:`TrialBatch` as numpy views (no copy).

    ``positions (F, K, 3)`` zero-filled, ``mask (F, K)``; ``names[k]`` is the
    marker name in the file for batch column k (None if the file lacks it).
    """

    subject: str
    path: Path
    positions: np.ndarray
    mask: np.ndarray
    rate: float
    first_frame: int
    names: tuple[str | None, ...]

    def nan_positions(self) -> np.ndarray:
        """``(F, K, 3)`` copy with NaN where the mask is False (the Trial convention)."""
        return np.where(self.mask[..., None], self.positions, np.nan)

    def times(self) -> np.ndarray:
        """``(F,)`` seconds from the first frame number and the rate."""
        return (self.first_frame - 1 + np.arange(self.positions.shape[0])) / self.rate


@dataclass(frozen=True, eq=False)
class TrialBatch:
    """One trial per subject (the static trials, or the t-th motion trials).

    positions ``(S, F, K, 3)``, mask ``(S, F, K)``, n_frames/present/rates/first_frames ``(S,)``.
    """

    subjects: tuple[str, ...]
    positions: torch.Tensor
    mask: torch.Tensor
    n_frames: torch.Tensor
    present: torch.Tensor
    rates: torch.Tensor
    first_frames: torch.Tensor
    paths: tuple[Path | None, ...]
    source_names: tuple[tuple[str | None, ...] | None, ...]
    events: tuple[tuple, ...] = ()  # per subject: Trial.events (pipeline.io.events.Event)

    @property
    def trial_names(self) -> tuple[str | None, ...]:
        """File stem of each subject's trial (None where absent)."""
        return tuple(None if p is None else p.stem for p in self.paths)

    def subject(self, s: int) -> SubjectTrial | None:
        """Numpy views of subject ``s`` (None when the subject has no trial here)."""
        if not bool(self.present[s]):
            return None
        f = int(self.n_frames[s])
        path, names = self.paths[s], self.source_names[s]
        assert path is not None and names is not None  # a present subject has both
        return SubjectTrial(
            self.subjects[s],
            path,
            self.positions[s, :f].numpy(),
            self.mask[s, :f].numpy(),
            float(self.rates[s]),
            int(self.first_frames[s]),
            names,
        )


@dataclass(frozen=True, eq=False)
class SessionBatch:
    """Static + motion trials of S subjects over one canonical marker list K."""

    subjects: tuple[str, ...]
    keywords: NameIndex
    is_keyword: torch.Tensor
    static: TrialBatch
    motions: tuple[TrialBatch, ...]
    n_motions: torch.Tensor
    personal: tuple[Personal, ...]
    vocabularies: tuple[Vocabulary, ...]
    sessions: tuple[Session, ...]
    warnings: tuple[tuple[str, ...], ...]
    lab_frames: tuple[LabFrame, ...] = ()  # per subject: the vertical rotation (lab -> model frame)

    @property
    def lab_rotations(self) -> tuple[np.ndarray, ...]:
        """Per subject ``(3, 3)`` lab -> model frame (``lab_frames[s].rotation``)."""
        return tuple(f.rotation for f in self.lab_frames)

    @property
    def n_subjects(self) -> int:
        return len(self.subjects)

    @property
    def n_markers(self) -> int:
        return len(self.keywords)

    def subject_index(self, name: str) -> int:
        try:
            return self.subjects.index(name)
        except ValueError:
            raise KeyError(f"no subject {name!r}; subjects: {list(self.subjects)}") from None

    def static_present(self) -> torch.Tensor:
        """``(S, K)`` bool: marker k seen in at least one static frame of subject s."""
        return self.static.mask.any(dim=1)

    def model_columns(self, markers: Sequence[ModelMarker]) -> torch.Tensor:
        """``(S, M)`` long: the batch column feeding each model marker, per subject; -1 if none.

        The pairing rule is :func:`pipeline.core.matching.match_markers` (the one ``mocap ik``
        uses on a trial file), with each subject's vocabulary: a keyword column carries its
        keyword, the column of a marker without a keyword its normalised name.  Gather with
        :func:`take_columns`.
        """
        labels = self.keywords.names
        is_kw = self.is_keyword.tolist()
        names = [None if k else label for label, k in zip(labels, is_kw)]
        kws = [label if k else None for label, k in zip(labels, is_kw)]
        done: dict[int, np.ndarray] = {}
        rows = []
        for voc in self.vocabularies:
            if id(voc) not in done:
                done[id(voc)] = match_markers(markers, names, kws, voc).trial_index
            rows.append(done[id(voc)])
        if not rows:
            return torch.zeros((0, len(markers)), dtype=torch.long)
        return torch.from_numpy(np.stack(rows))

    def component_status(self, s: int) -> dict[str, ComponentStatus]:
        """Which components subject ``s``'s static trial supports (see ``Vocabulary.evaluate``)."""
        present = self.static_present()[s]
        kws = [
            k
            for k, ok, isk in zip(self.keywords.names, present.tolist(), self.is_keyword.tolist())
            if ok and isk
        ]
        return self.vocabularies[s].evaluate(kws)


def take_columns(x: torch.Tensor, cols: torch.Tensor, dim: int) -> torch.Tensor:
    """``x`` (subjects first) with its batch-column dimension ``dim`` (size K) replaced by each
    subject's columns ``cols (S, M)`` (non-negative, e.g. ``model_columns(...).clamp_min(0)``).

    ``x (S, ..., K, ...)`` -> ``(S, ..., M, ...)``.  When every subject has the same columns
    (the usual case) this is plain indexing ``x[..., cols[0], ...]``.
    """
    if cols.shape[0] == 0 or bool((cols == cols[:1]).all()):
        c = cols[0] if cols.shape[0] else torch.zeros(cols.shape[1], dtype=torch.long)
        return x[(slice(None),) * dim + (c,)]
    return torch.stack([x[s].index_select(dim - 1, cols[s]) for s in range(x.shape[0])])


def _labels(trial: Trial, keep_unknown: bool, warnings: list[str]) -> list[str | None]:
    """Batch label of each marker: its keyword, its normalised name, or None (dropped)."""
    out: list[str | None] = []
    seen: set[str] = set()
    for name, kw in zip(trial.names, trial.keywords):
        label = kw if kw is not None else (normalize_name(name) if keep_unknown else None)
        if label is not None and label in seen:
            # keyword duplicates were rejected on loading; this is two unknown names alike
            warnings.append(
                f"{trial.path.name}: marker {name!r} dropped: same normalised name "
                f"{label!r} as an earlier marker"
            )
            label = None
        if label is not None:
            seen.add(label)
        out.append(label)
    return out


def _fill(
    subjects: tuple[str, ...],
    trials: Sequence[Trial | None],
    labels: Sequence[list[str | None] | None],
    index: NameIndex,
    dtype,
) -> TrialBatch:
    S, K = len(trials), len(index)
    F = max((t.n_frames for t in trials if t is not None), default=0)
    pos = np.zeros((S, F, K, 3), dtype=dtype)
    mask = np.zeros((S, F, K), dtype=bool)
    nf = np.zeros(S, np.int64)
    rates = np.zeros(S, np.float64)
    first = np.zeros(S, np.int64)
    names: list[tuple[str | None, ...] | None] = []
    for s, (t, lab) in enumerate(zip(trials, labels)):
        if t is None:
            names.append(None)
            continue
        assert lab is not None  # every trial has its labels
        sel = np.array([i for i, x in enumerate(lab) if x is not None], dtype=np.int64)
        cols = np.array([index[x] for x in lab if x is not None], dtype=np.int64)
        m = t.mask[:, sel]  # (F_s, M')
        f = t.n_frames
        # whole-array numpy work: no Python loop over frames or samples
        pos[s, :f][:, cols] = np.where(m[..., None], t.positions[:, sel], 0.0)
        mask[s, :f][:, cols] = m
        nf[s], rates[s], first[s] = f, t.rate, t.first_frame
        col_name: list[str | None] = [None] * K
        for i, c in zip(sel.tolist(), cols.tolist()):
            col_name[c] = t.names[i]
        names.append(tuple(col_name))
    present = np.array([t is not None for t in trials], dtype=bool)
    return TrialBatch(
        subjects,
        torch.from_numpy(pos),
        torch.from_numpy(mask),
        torch.from_numpy(nf),
        torch.from_numpy(present),
        torch.from_numpy(rates),
        torch.from_numpy(first),
        tuple(None if t is None else t.path for t in trials),
        tuple(names),
        tuple(() if t is None else t.events for t in trials),
    )


def build_batch(
    loaded: Sequence[LoadedSession], *, keep_unknown: bool = True, dtype: str = "float64"
) -> SessionBatch:
    """Stack loaded sessions into a :class:`SessionBatch` (see the module docstring)."""
    np_dtype = {"float64": np.float64, "float32": np.float32}[dtype]
    subjects = tuple(x.session.subject for x in loaded)
    warn: list[list[str]] = [list(x.warnings) for x in loaded]
    static_labels = [_labels(x.static, keep_unknown, warn[s]) for s, x in enumerate(loaded)]
    motion_labels = [[_labels(t, keep_unknown, warn[s]) for t in x.motions] for s, x in enumerate(loaded)]
    used_kw: set[str] = set()
    unknown: dict[str, None] = {}
    order = loaded[0].vocabulary.keywords
    known = set(order)
    for lab in static_labels + [m for ms in motion_labels for m in ms]:
        for x in lab:
            if x is None:
                continue
            if x in known:
                used_kw.add(x)
            else:
                unknown.setdefault(x, None)
    names = [k for k in order if k in used_kw] + list(unknown)
    index = NameIndex(names, "marker")
    is_kw = torch.tensor([k in known for k in names], dtype=torch.bool)
    static = _fill(subjects, [x.static for x in loaded], static_labels, index, np_dtype)
    T = max((len(x.motions) for x in loaded), default=0)
    motions = tuple(
        _fill(
            subjects,
            [x.motions[t] if t < len(x.motions) else None for x in loaded],
            [motion_labels[s][t] if t < len(x.motions) else None for s, x in enumerate(loaded)],
            index,
            np_dtype,
        )
        for t in range(T)
    )
    for s, w in enumerate(warn):
        for msg in w[len(loaded[s].warnings) :]:
            _LOG.warning(msg)
    return SessionBatch(
        subjects,
        index,
        is_kw,
        static,
        motions,
        torch.tensor([len(x.motions) for x in loaded], dtype=torch.int64),
        tuple(x.personal for x in loaded),
        tuple(x.vocabulary for x in loaded),
        tuple(x.session for x in loaded),
        tuple(tuple(w) for w in warn),
        tuple(x.lab_frame for x in loaded),
    )


def load_sessions(
    paths: Iterable[str | Path | Session | LoadedSession] | str | Path,
    *,
    config: Config | str | Path | None = None,
    vocabulary: Vocabulary | None = None,
) -> SessionBatch:
    """Load several sessions into one :class:`SessionBatch`.

    Shapes: static ``(S, Fs, K, 3)``, each motion slot ``(S, F, K, 3)``, masks
    ``(S, F, K)``; see the module docstring.
    """
    cfg = config if isinstance(config, Config) else load_config(config)
    items: Sequence = [paths] if isinstance(paths, (str, Path, Session, LoadedSession)) else list(paths)
    if not items:
        raise SessionError("no sessions given", fix="pass at least one session folder")
    loaded = [
        x if isinstance(x, LoadedSession) else load_session(x, cfg, vocabulary=vocabulary) for x in items
    ]
    subjects = [x.session.subject for x in loaded]
    dup = sorted({n for n in subjects if subjects.count(n) > 1})
    if dup:
        raise SessionError(
            f"subject name(s) {dup} used by several sessions",
            fix=f'set subject = "..." in each {SESSION_FILE}',
        )
    return build_batch(
        loaded, keep_unknown=cfg["session"]["keep_unknown_markers"], dtype=cfg["session"]["dtype"]
    )
