"""Synthetic subjects with ground truth, in memory: :func:`make_subjects` -> :class:`SyntheticSubjects`.

Per subject ``s`` (every draw from ``SeedSequence(seed, spawn_key=(s, purpose))``,
so subject ``s`` is the same whatever ``n`` is):

1. body: stature, mass, scale factors per scale group (:mod:`.anthropometry`);
2. marker offsets: model offset x segment scale, plus placement noise
   ``N(0, placement_mm^2)`` per axis on every **non-fixed** marker (fixed markers --
   the hand markers -- keep the scaled model offset, as the static stage does).
   The truth is the perturbed offset;
3. trials: static (default pose + sway) and walking (:mod:`.gait`) coordinates, the
   floor rule for the pelvis height, FK -> noise-free markers;
4. measurement: Gaussian noise ``N(0, noise_mm^2)`` per axis, random dropouts
   (each sample missing with probability ``dropout``), gaps (``Poisson(gaps)``
   per trial, contiguous runs of ``gap_frames`` on random markers) and markers
   not placed at all (``markers`` / ``remove`` specs, :mod:`.naming`).

Tensors follow the project conventions: metres and radians, batch first,
measured positions zero where the mask is False.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from ..core.vocabulary import default_vocabulary
from ..io.events import Event
from ..model.compile import CompiledModel, compile_model
from ..model.kinematics import fk
from ..model.loaders import load_model
from ..model.spec import Model
from .anthropometry import ScaleOptions, sample_group_scales, segment_scales
from .gait import (
    GaitOptions,
    StaticOptions,
    floor_markers,
    gait_coordinates,
    gait_style,
    soft_min,
    static_coordinates,
    true_events,
)
from .naming import resolve_markers

__all__ = ["SynthOptions", "SyntheticTrial", "SyntheticSubjects", "make_subjects"]

F64 = torch.float64
# purposes of the per-subject random streams (spawn keys)
_BODY, _STATIC, _MOTION, _NOISE, _STYLE = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class SynthOptions:
    """Everything that shapes the synthetic data (units: s, Hz, mm, probabilities)."""

    rate: float = 100.0
    static_frames: int = 100
    motion_frames: int = 200
    motions: int = 2
    placement_mm: float = 3.0
    noise_mm: float = 0.5
    dropout: float = 0.01
    gaps: float = 1.0
    gap_frames: tuple[int, int] = (5, 25)
    scale: ScaleOptions = ScaleOptions()
    gait: GaitOptions = GaitOptions()
    static: StaticOptions = StaticOptions()

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError("rate must be > 0")
        if self.static_frames < 1 or self.motion_frames < 1 or self.motions < 0:
            raise ValueError("frame counts must be >= 1 and motions >= 0")
        if min(self.placement_mm, self.noise_mm, self.gaps) < 0 or not 0 <= self.dropout < 1:
            raise ValueError("noise levels and gaps must be >= 0, dropout in [0, 1)")
        if not 1 <= self.gap_frames[0] <= self.gap_frames[1]:
            raise ValueError("gap_frames must be (min, max) with 1 <= min <= max")


@dataclass(frozen=True, eq=False)
class SyntheticTrial:
    """One trial of every subject (S subjects, F frames, M model markers, C coordinates, J joints).

    ``q (S, F, C)`` true coordinates; ``clean (S, F, M, 3)`` noise-free marker
    positions (also for markers not placed); ``positions (S, F, M, 3)`` measured,
    zero where ``mask (S, F, M)`` is False; ``joint_centers (S, F, J, 3)`` origin of
    each joint's child segment in the lab (the joint centre; the knee's only at zero
    flexion, where its rolling translations vanish); ``gaps[s]`` = ``(marker, first
    frame, length)`` runs; ``info[s]`` = speed, cadence, heading, ... of the trial;
    ``events(s)`` its ground-truth gait events.
    """

    name: str
    kind: str
    rate: float
    q: torch.Tensor
    clean: torch.Tensor
    positions: torch.Tensor
    mask: torch.Tensor
    joint_centers: torch.Tensor
    gaps: tuple[tuple[tuple[int, int, int], ...], ...]
    info: tuple[dict, ...]

    @property
    def n_frames(self) -> int:
        return int(self.q.shape[1])

    def events(self, s: int) -> tuple[Event, ...]:
        """Ground-truth gait events of subject ``s`` (:func:`pipeline.synth.gait.true_events`);
        none for the static trial."""
        if self.kind != "motion":
            return ()
        return tuple(
            Event(e["side"], e["kind"], e["time"], e["frame"])
            for e in true_events(self.info[s], self.n_frames, self.rate)
        )

    def nan_positions(self, s: int) -> np.ndarray:
        """``(F, M, 3)`` numpy positions of subject ``s`` with NaN where missing (Trial convention)."""
        p = self.positions[s].numpy()
        return np.where(self.mask[s].numpy()[..., None], p, np.nan)


@dataclass(frozen=True, eq=False)
class SyntheticSubjects:
    """S synthetic subjects of one model with their ground truth.

    Attributes: ``names (S,)``; ``stature, mass (S,)`` m, kg; ``group_scale (S, G, 3)``
    in ``model.scale_groups`` order; ``scale (S, Nseg, 3)``; ``offsets (S, M, 3)`` true
    marker offsets in their scaled segment frames; ``placed (S, M)`` markers worn;
    ``active (S, C)`` coordinates that are not locked and whose ``requires`` holds on
    the placed markers' keywords (information only: the truth's FK drives every step by
    its own coordinate, not by the fallbacks ``active`` would switch on -- that differs
    only when some, not all, markers of a finger are removed); ``q_reference (S, C)`` the sway-free static pose and
    ``joint_centers (S, J, 3)`` its joint centres in the lab; ``trials``: static first,
    then the motions.
    """

    model: Model
    seed: int
    options: SynthOptions
    names: tuple[str, ...]
    stature: torch.Tensor
    mass: torch.Tensor
    group_scale: torch.Tensor
    scale: torch.Tensor
    offsets: torch.Tensor
    placed: torch.Tensor
    active: torch.Tensor
    q_reference: torch.Tensor
    joint_centers: torch.Tensor
    trials: tuple[SyntheticTrial, ...]
    compiled: CompiledModel = field(repr=False)

    @property
    def n_subjects(self) -> int:
        return len(self.names)

    @property
    def static_trial(self) -> SyntheticTrial:
        return self.trials[0]

    @property
    def motions(self) -> tuple[SyntheticTrial, ...]:
        return self.trials[1:]

    def _first_motion(self) -> SyntheticTrial:
        if len(self.trials) < 2:
            raise ValueError("these subjects have no motion trial (options.motions = 0)")
        return self.trials[1]

    # the brief's tensor views ------------------------------------------------
    @property
    def static(self) -> torch.Tensor:
        """``(S, Fs, M, 3)`` measured static markers (zeros where missing)."""
        return self.trials[0].positions

    @property
    def static_mask(self) -> torch.Tensor:
        return self.trials[0].mask

    @property
    def q_static(self) -> torch.Tensor:
        """``(S, Fs, C)`` true static coordinates (with sway)."""
        return self.trials[0].q

    @property
    def motion(self) -> torch.Tensor:
        """``(S, F, M, 3)`` measured markers of the first motion trial."""
        return self._first_motion().positions

    @property
    def motion_mask(self) -> torch.Tensor:
        return self._first_motion().mask

    @property
    def q_motion(self) -> torch.Tensor:
        """``(S, F, C)`` true coordinates of the first motion trial."""
        return self._first_motion().q


# ------------------------------------------------------------------ helpers
def _rng(seed: int, s: int, purpose: int, k: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(s, purpose, k)))


def _per_subject(spec, n: int, what: str) -> list:
    """A spec string (or None) for everybody, or a sequence of one spec per subject."""
    if spec is None or isinstance(spec, str):
        return [spec] * n
    spec = list(spec)
    if len(spec) != n or not all(x is None or isinstance(x, str) for x in spec):
        raise ValueError(
            f"{what}: give one spec string for all subjects or a sequence of {n} "
            "spec strings (or None), one per subject; join terms with '+'"
        )
    return spec


def _fk(cm: CompiledModel, q: np.ndarray, scale: np.ndarray, offsets: np.ndarray):
    """``q (F, C)`` for one subject -> markers ``(F, M, 3)``, segment origins ``(F, Nseg, 3)``."""
    qt = torch.as_tensor(q, dtype=F64)
    F = qt.shape[0]
    r = fk(
        cm,
        qt,
        torch.as_tensor(scale, dtype=F64).expand(F, -1, -1),
        torch.as_tensor(offsets, dtype=F64).expand(F, -1, -1),
    )
    assert r.positions is not None  # fk returns segment poses by default
    return r.markers.numpy(), r.positions.numpy()


def _apply_floor(cm, q, scale, offsets, floor_idx, target) -> np.ndarray:
    """Set ``pelvis_ty`` so the soft minimum of the floor markers' heights equals ``target``."""
    ix = cm.model.coordinate_index
    if not floor_idx or "pelvis_ty" not in ix:
        return q
    x, _ = _fk(cm, q, scale, offsets)
    h = soft_min(x[:, floor_idx, 1])
    q = q.copy()
    q[:, ix["pelvis_ty"]] += target - h  # pelvis_ty is a bare translation along ground Y
    return q


def _measure(clean: np.ndarray, placed: np.ndarray, rng: np.random.Generator, o: SynthOptions):
    """Noise, dropouts, gaps: ``clean (F, M, 3)`` -> measured, mask ``(F, M)``, gaps."""
    F, M, _ = clean.shape
    noisy = clean + rng.normal(0.0, o.noise_mm * 1e-3, size=clean.shape)
    mask = np.broadcast_to(placed, (F, M)).copy()
    mask &= rng.uniform(size=(F, M)) >= o.dropout
    gaps = []
    worn = np.flatnonzero(placed)
    for _ in range(int(rng.poisson(o.gaps)) if worn.size else 0):
        m = int(rng.choice(worn))
        length = int(rng.integers(o.gap_frames[0], o.gap_frames[1] + 1))
        start = int(rng.integers(0, max(F - length, 0) + 1))
        length = min(length, F - start)
        mask[start : start + length, m] = False
        gaps.append((m, start, length))
    return np.where(mask[..., None], noisy, 0.0), mask, tuple(gaps)


def _active(model: Model, placed: np.ndarray) -> np.ndarray:
    vocab = default_vocabulary()
    kws = {
        k
        for m, p in zip(model.markers, placed)
        if p and (k := m.keyword or vocab.keyword(m.name)) is not None
    }
    return np.array(
        [
            not c.locked and (c.requires is None or vocab.evaluate_expression(c.requires, kws))
            for c in model.coordinates
        ]
    )


# ---------------------------------------------------------------- generator
def make_subjects(
    model: Model | str = "full_body",
    n: int = 4,
    seed: int = 0,
    *,
    options: SynthOptions = SynthOptions(),
    markers=None,
    remove=None,
    names: Sequence[str] | None = None,
) -> SyntheticSubjects:
    """Generate ``n`` subjects of ``model`` (a Model or a model name/path).

    ``markers`` / ``remove``: a marker spec string (``"clinical+right_hand"``,
    :func:`pipeline.synth.naming.resolve_markers`) for every subject, or a sequence of
    one spec (or None) per subject; placed = markers - remove (markers None = all).
    ``names`` default ``S01, S02, ...``.  Deterministic in ``(model, n, seed, options,
    markers, remove)``; subject ``s`` does not depend on ``n``.
    """
    if n < 1:
        raise ValueError("n must be >= 1")
    model = load_model(model) if not isinstance(model, Model) else model
    cm = compile_model(model)
    o = options
    names = tuple(names) if names is not None else tuple(f"S{s + 1:02d}" for s in range(n))
    if len(names) != n:
        raise ValueError(f"{len(names)} names for {n} subjects")
    mk_specs, rm_specs = _per_subject(markers, n, "markers"), _per_subject(remove, n, "remove")
    M = len(model.markers)
    fixed = np.array([m.fixed for m in model.markers])
    base_off = np.array([m.offset for m in model.markers], dtype=float)
    mseg = np.array([model.segment_index[m.segment] for m in model.markers])
    floor_idx = floor_markers(model)
    # floor target: soft-min floor-marker height of the unscaled model standing in its default pose
    q_def = np.array([[c.default for c in model.coordinates]])
    if floor_idx:
        x0, _ = _fk(cm, q_def, np.ones((len(model.segments), 3)), base_off)
        h_ref = float(soft_min(x0[:, floor_idx, 1])[0])
    child = np.array([model.segment_index[j.child] for j in model.joints])

    out: dict[str, list] = {
        k: [] for k in ("stature", "mass", "gs", "scale", "off", "placed", "active", "qref", "jc")
    }
    trial_parts: list[list[dict]] = []
    for s in range(n):
        rb = _rng(seed, s, _BODY)
        H, gs = sample_group_scales(model, rb, o.scale)
        bmi = float(np.clip(rb.normal(23.5, 3.0), 18.5, 32.0))
        sc = segment_scales(model, gs)
        off = base_off * sc[mseg]
        pert = rb.normal(0.0, o.placement_mm * 1e-3, size=(M, 3))
        off = off + np.where(fixed[:, None], 0.0, pert)
        placed = np.zeros(M, dtype=bool)
        placed[resolve_markers(model, mk_specs[s])] = True
        placed[resolve_markers(model, rm_specs[s], default_all=False)] = False
        target = h_ref * float(np.mean(sc[mseg[floor_idx], 1])) if floor_idx else 0.0
        parts = []
        qs, qref, sinfo = static_coordinates(model, o.static_frames, o.rate, _rng(seed, s, _STATIC), o.static)
        qref = _apply_floor(cm, qref[None], sc, off, floor_idx, target)[0]
        qs = _apply_floor(cm, qs, sc, off, floor_idx, target)
        parts.append(("static", "static", qs, sinfo))
        style = gait_style(_rng(seed, s, _STYLE), o.gait)
        for t in range(o.motions):
            qm, minfo = gait_coordinates(
                model, o.motion_frames, o.rate, _rng(seed, s, _MOTION, t), style, o.gait
            )
            qm = _apply_floor(cm, qm, sc, off, floor_idx, target)
            parts.append((f"walk{t + 1:02d}", "motion", qm, minfo))
        trial_dicts: list[dict] = []
        for k, (tname, kind, q, info) in enumerate(parts):
            clean, origins = _fk(cm, q, sc, off)
            meas, mask, gaps = _measure(clean, placed, _rng(seed, s, _NOISE, k), o)
            trial_dicts.append(
                dict(
                    name=tname,
                    kind=kind,
                    q=q,
                    clean=clean,
                    positions=meas,
                    mask=mask,
                    jc=origins[:, child],
                    gaps=gaps,
                    info=info,
                )
            )
        trial_parts.append(trial_dicts)
        _, origins_ref = _fk(cm, qref[None], sc, off)
        for key, v in (
            ("stature", H),
            ("mass", bmi * H * H),
            ("gs", gs),
            ("scale", sc),
            ("off", off),
            ("placed", placed),
            ("active", _active(model, placed)),
            ("qref", qref),
            ("jc", origins_ref[0, child]),
        ):
            out[key].append(v)

    def stack(key, dtype=F64):
        return torch.as_tensor(np.stack([np.asarray(v) for v in out[key]]), dtype=dtype)

    trials: list[SyntheticTrial] = []
    for k in range(len(trial_parts[0])):
        col = [tp[k] for tp in trial_parts]
        st = lambda key, dt=F64: torch.as_tensor(np.stack([c[key] for c in col]), dtype=dt)  # noqa: E731
        trials.append(
            SyntheticTrial(
                col[0]["name"],
                col[0]["kind"],
                float(o.rate),
                st("q"),
                st("clean"),
                st("positions"),
                st("mask", torch.bool),
                st("jc"),
                tuple(c["gaps"] for c in col),
                tuple(c["info"] for c in col),
            )
        )
    return SyntheticSubjects(
        model=model,
        seed=int(seed),
        options=o,
        names=names,
        stature=stack("stature"),
        mass=stack("mass"),
        group_scale=stack("gs"),
        scale=stack("scale"),
        offsets=stack("off"),
        placed=stack("placed", torch.bool),
        active=stack("active", torch.bool),
        q_reference=stack("qref"),
        joint_centers=stack("jc"),
        trials=tuple(trials),
        compiled=cm,
    )
