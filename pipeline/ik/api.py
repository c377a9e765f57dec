"""``solve_ik``: marker IK for S subjects x F frames as one batch of S*F frames.

:func:`solve_ik` is a list of stages over the B = S x F rows (``docs/ik.md``):

1. :func:`_prepare` -- validate the inputs and resolve everything per subject once
   (weights, free coordinates, fallback drivers, coordinate tasks, chunk size, the data
   faults of the samples) into an :class:`_IKProblem`; its ``frame_batch(idx)`` gathers any
   set of rows as a :class:`~pipeline.ik.frames.FrameBatch` (zero-filled targets, per-frame
   weights without the rejected samples, swapped labels exchanged).
2. :func:`_cold_pass` -- every real frame from its closed-form start (:func:`initial_guess`).
3. :func:`_robust_pass` (``robust``) -- frames with a marker beyond the outlier threshold:
   IRLS, rejection, re-solve (docs/ik.md "Outlier-robust solve").
4. :func:`_swap_pass` (``detect_swaps``) -- label swaps tested where two markers are high together.
5. :func:`_warm_pass` (``warm_start``) -- again from the previous frame's solution.
6. :func:`_rescue` (``rescue``) -- frames far worse than their trial, from the
   neighbours' solutions and from the anatomical zero pose.
7. :func:`_flip_pass` (``flips``) -- wrap-around unwrapped; frames at a jump re-solved from
   their neighbours, stretches in another basin repaired from their ends.
8. :func:`_residuals` -- per-marker distances at the solutions.
9. :func:`_result` -- the :class:`IKResult` (S, F, ...) with its warnings.

Passes 5-7 keep a new solution only where it beats the current one
(:meth:`_Solutions.keep_better`, :func:`_preferred`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import torch

from ..core.errors import ConfigError, SolverError
from ..model.compile import CompiledModel, compile_model
from ..model.kinematics import pose
from ..model.spec import Model
from .continuity import branch_penalty, periodic_coordinates, unwrap
from .frames import FrameBatch
from .init import initial_guess
from .options import IKOptions
from .result import IKResult
from .robust import (
    Reject,
    RobustRule,
    frame_threshold,
    irls_weights,
    masked_median,
    reject,
    sample_faults,
    swap_gain,
    swap_pairs,
    truncated_cost,
)
from .solver import LMOptions, LMOutput, solve_frames
from .status import STATUS_DTYPE, Status
from .structure import IKStructure, ik_structure

__all__ = ["IKOptions", "CoordinateTask", "solve_ik"]

log = logging.getLogger(__name__)

# Memory model of one frame in the solver, in scalars of the solve dtype (sets the chunk
# size under ``memory_mb``): H, its damped and projected copies and their Cholesky factors
# (~8 C x C), the structured normal equations' step blocks (~4 K x K), per-step screws and
# subtree moments (~60 K), per-marker positions, residuals and weights (~40 M), segment
# poses (~60 Nseg).  Rough upper counts: it only has to keep a chunk's working set in cache
# and memory, not be exact.
_FRAME_CC_MATRICES = 8
_FRAME_KK_BLOCKS = 4
_FRAME_PER_STEP = 60
_FRAME_PER_MARKER = 40
_FRAME_PER_SEGMENT = 60
#: smallest chunk whatever memory_mb says: below it the per-call overhead dominates
_MIN_CHUNK = 64
#: a later pass's solution replaces the current one only if it lowers the cost by more than
#: this fraction: equal costs (the same minimum, reached again) keep the first solution, so
#: round-off never flips a frame between passes or flags a disagreement for nothing
_BETTER_RTOL = 1e-9
#: two solutions whose costs differ by less than this fraction are the same minimum (e.g.
#: the two Euler-angle triples of one pose): the branch inside the ranges and nearer the
#: defaults is kept (continuity.branch_penalty)
_SAME_COST_RTOL = 1e-6
#: solutions of one minimum differ by less than this (rad, summed over the rotations) where
#: they are not different branches: the convergence tolerance is ~1e-5 rad per coordinate
_SAME_BRANCH_RAD = 0.02
#: rounds of the flip stage: each re-solves the frames next to a jump from their neighbours,
#: so a stretch of frames in another basin is repaired from both ends
_FLIP_ROUNDS = 50
#: ... and from every frame whose cost fell by more than ``_FRONT_GAIN`` the ``_FRONT_WINDOW``
#: frames beyond it (away from the neighbour it was re-solved from) from its new solution,
#: round by round: a long stretch is repaired from its ends in a few rounds (Plug-in-Gait
#: motion on full_body, the left forearm in the other pronation basin over most of the
#: trial).  Another basin costs more by percents (10 % in the Rajagopal walk case below);
#: re-solving in a flat valley, e.g. an unmarked forearm rotation, lowers the cost by tenths
#: of a percent round after round, which must not carry a front on
_FRONT_WINDOW = 32
_FRONT_GAIN = 0.01
#: a trial with jumps in more than this fraction of its frames is not repaired frame by
#: frame: those frames are not a motion sampled in time (independent poses, a frame rate far
#: too low for the motion), neighbours mean nothing
_MAX_SPIKE_FRACTION = 0.2
#: rotations whose markers are nearer their joint than this (m: fingers, toes, the hand's
#: carpometacarpal joints; wrists and ankles have 0.16-0.2 m on full_body) are not judged
#: for jumps: with 1-10 cm levers, noise and dropouts move them by tens of degrees from
#: frame to frame (synthetic full_body, 20 % dropouts: dip/pip flexions 40-67 deg)
_MIN_LEVER = 0.15
#: LM iterations of the cold pass at most when the robust stage follows (clean frames
#: converge in 3-7; the robust stage re-solves the others from their iterate)
_COLD_ITERATIONS = 15
#: LM iterations of one IRLS pass at most: it only has to move the solution away from the
#: gross errors; the solve after the rejection converges
_IRLS_ITERATIONS = 10
#: a clamped coordinate this close to a bound (rad or m) rests on it (the solver's projection
#: puts it exactly there; 1e-5 rad = 0.0006 deg)
_AT_BOUND = 1e-5
#: codes of ``_Solutions.flip`` / ``IKResult.flip``
FLIP_NONE, FLIP_FIXED, FLIP_KEPT = 0, 1, 2


@dataclass(frozen=True)
class CoordinateTask:
    """Pull coordinate ``name`` towards ``value`` (None = its default) with ``weight``."""

    name: str
    weight: float
    value: float | None = None


# ---------------------------------------------------------------------------------------
# stage 1: the problem, prepared once


@dataclass(frozen=True, eq=False)
class _IKProblem:
    """What every stage shares (S subjects, F frames, B = S F rows, M markers, C coords).

    targets ``(B, M, 3)`` and mask ``(B, M)``: views of the caller's tensors (gathered,
    zero-filled and weighted one chunk at a time: bounded memory); subject ``(B,)`` row ->
    subject; real ``(S, F)`` bool frames that are not padding; frames ``(S,)``.
    Per subject: weights ``(S, M)``, free ``(S, C)``, scale ``(S, Nseg, 3)`` / offsets
    ``(S, M, 3)`` / drivers ``(S, K)`` or None, plain ``(S,)`` (no driver changed by a
    fallback: solved without drivers).  Coordinate tasks: task_weight, task_ref
    ``(C,)``.  lo, hi ``(C,)`` coordinate ranges; rotational ``(C,)`` bool.
    """

    cm: CompiledModel
    st: IKStructure
    options: IKOptions
    lm: LMOptions
    dtype: torch.dtype
    S: int
    F: int
    targets: torch.Tensor
    mask: torch.Tensor
    subject: torch.Tensor
    real: torch.Tensor
    frames: torch.Tensor
    weights: torch.Tensor
    free: torch.Tensor
    scale: torch.Tensor | None
    offsets: torch.Tensor | None
    drivers: torch.Tensor | None
    plain: torch.Tensor
    task_weight: torch.Tensor
    task_ref: torch.Tensor
    lo: torch.Tensor
    hi: torch.Tensor
    rotational: torch.Tensor
    chunk: int
    rule: RobustRule | None
    faults: torch.Tensor
    pairs: torch.Tensor

    @property
    def B(self) -> int:
        return self.S * self.F

    @property
    def real_rows(self) -> torch.Tensor:
        """``(n,)`` long rows of the real frames, in order."""
        return torch.nonzero(self.real.reshape(self.B)).flatten()

    def chunks(self, rows: torch.Tensor) -> Iterator[tuple[int, torch.Tensor]]:
        """``(start, rows[start:start + n])`` over ``rows`` (ascending): at most ``chunk`` rows,
        and never rows of two subjects, counted from each subject's first row -- so every
        solver call is the one the subject would get alone, and its numbers do not depend on
        its batch mates (SIMD remainders and kernel choices depend on a call's size)."""
        subj = rows // self.F
        cut = (torch.nonzero(subj[1:] != subj[:-1]).flatten() + 1).tolist()
        for a, b in zip([0, *cut], [*cut, rows.numel()]):
            for c in range(a, b, self.chunk):
                yield c, rows[c : min(c + self.chunk, b)]

    def frame_batch(
        self,
        idx: torch.Tensor,
        sol: _Solutions | None = None,
        *,
        reject: bool = True,
        source: torch.Tensor | None = None,
    ) -> FrameBatch:
        """Rows ``idx (n,)`` as solver input: targets zero-filled where missing, weights
        ``(n, M)`` the subject's marker weights times observed.  Given the current solutions
        ``sol``: each model marker takes the data of its corrected label (``sol.source``,
        after a fixed label swap) and, with ``reject``, weight 0 where it was rejected in
        that frame.  ``source (n, M)`` overrides the labels (a swap under test)."""
        dt = self.dtype
        sb = self.subject[idx]
        mk = self.mask[idx]
        y = self.targets[idx]
        if source is None and sol is not None and bool(sol.relabelled[idx].any()):
            source = sol.source[idx].long()
        if source is not None:
            y = y.gather(1, source.unsqueeze(-1).expand(-1, -1, 3))
            mk = mk.gather(1, source)
        if sol is not None and reject:
            mk = mk & (sol.rejected[idx] == Reject.NONE)
        return FrameBatch(
            targets=torch.where(mk.unsqueeze(-1), y.to(dt), torch.zeros((), dtype=dt)),
            weights=self.weights[sb] * mk.to(dt),
            free=self.free[sb],
            task_ref=self.task_ref.expand(idx.numel(), -1),
            subject=sb,
            scale=None if self.scale is None else self.scale[sb],
            offsets=None if self.offsets is None else self.offsets[sb],
            # per subject: a subject without fallbacks takes the static-driver path even when a
            # batch mate needs drivers (the two paths round differently; chunks hold one subject)
            drivers=None if self.drivers is None or bool(self.plain[sb].all()) else self.drivers[sb],
        )


def _per_subject(t, S, shape, dtype, name):
    if t is None:
        return None
    t = torch.as_tensor(t, dtype=dtype)
    if t.ndim == len(shape):
        t = t.unsqueeze(0).expand(S, *shape)
    if tuple(t.shape) != (S, *shape):
        raise SolverError(f"{name} must be {(S, *shape)} or {shape}, got {tuple(t.shape)}")
    return t


def _frame_bytes(cm: CompiledModel, dtype: torch.dtype) -> int:
    """Bytes of one frame's solver working set (the memory model above)."""
    C, K, M = cm.n_coords, int(cm.step_coord.numel()), cm.n_markers
    scalars = (
        _FRAME_CC_MATRICES * C * C
        + _FRAME_KK_BLOCKS * K * K
        + _FRAME_PER_STEP * K
        + _FRAME_PER_MARKER * M
        + _FRAME_PER_SEGMENT * cm.n_segments
    )
    return torch.finfo(dtype).bits // 8 * scalars


def _sample_faults(targets, mask, frames, options: IKOptions) -> torch.Tensor:
    """``(B, M)`` int8 :class:`~pipeline.ik.robust.Reject` codes of samples that cannot be
    marker positions (frozen, at the origin, duplicated), per trial; none without ``robust``."""
    S, F, M = mask.shape
    out = torch.zeros(S, F, M, dtype=torch.int8)
    if options.robust:
        for s_ in range(S):
            n = int(frames[s_])
            out[s_, :n] = sample_faults(targets[s_, :n], mask[s_, :n])
    return out.reshape(S * F, M)


def _prepare(
    model, targets, mask, *, scale, offsets, weights, active, coordinate_tasks, frames, options
) -> _IKProblem:
    """Validate the inputs and resolve them per subject (see :func:`solve_ik`)."""
    cm = model if isinstance(model, CompiledModel) else compile_model(model)
    dt = options.torch_dtype
    cm = cm.to(dt)
    m = cm.model
    targets = torch.as_tensor(targets)
    if targets.ndim == 3:
        targets = targets.unsqueeze(0)
        mask = None if mask is None else torch.as_tensor(mask).unsqueeze(0)
    S, F, M, _ = targets.shape
    if M != cm.n_markers:
        raise SolverError(
            f"targets have {M} markers, model {m.name!r} has {cm.n_markers}",
            fix="align the trial's markers to model.markers first",
        )
    if mask is None:
        mask = torch.isfinite(targets).all(-1)
    mask = torch.as_tensor(mask, dtype=torch.bool)
    C = cm.n_coords
    # per subject: scale, offsets, marker weights (options.marker_weights override by name)
    scale = _per_subject(scale, S, (cm.n_segments, 3), dt, "scale")
    offsets = _per_subject(offsets, S, (M, 3), dt, "offsets")
    if weights is None:
        weights = torch.tensor([mk.weight for mk in m.markers], dtype=dt)
    weights = _per_subject(weights, S, (M,), dt, "weights").clone()
    unknown = sorted(set(options.marker_weights) - set(m.marker_index))
    if unknown:
        raise ConfigError(
            f"[ik].marker_weights: {unknown} not markers of model {m.name!r}", fix="use model marker names"
        )
    for name, wv in options.marker_weights.items():
        weights[:, m.marker_index[name]] = float(wv)
    # free coordinates and the steps their fallbacks drive
    free = (~cm.coord_locked).unsqueeze(0).expand(S, -1)
    if active is not None:
        free = free & torch.as_tensor(active, dtype=torch.bool).expand(S, -1)
    drivers = cm.drivers(free) if active is not None else None
    # (S,) subjects whose fallbacks change no driver: the faster static-driver path
    plain = (
        torch.ones(S, dtype=torch.bool)
        if drivers is None
        else (drivers == cm.step_coord.clamp_min(0)).all(-1).expand(S)
    )
    if bool(plain.all()):
        drivers = None
    # coordinate tasks
    task_w = torch.zeros(C, dtype=dt)
    task_r = cm.coord_default.to(dt).clone()
    for t in coordinate_tasks:
        c = m.coordinate_index[t.name]
        task_w[c] = float(t.weight)
        if t.value is not None:
            task_r[c] = float(t.value)
    frames = torch.full((S,), F, dtype=torch.long) if frames is None else torch.as_tensor(frames)
    real = torch.arange(F).unsqueeze(0) < frames.unsqueeze(1)  # (S, F)
    chunk = max(_MIN_CHUNK, min(options.chunk, int(options.memory_mb * 2**20 // _frame_bytes(cm, dt))))
    B = S * F
    return _IKProblem(
        cm=cm,
        st=ik_structure(cm),
        options=options,
        lm=options.lm(),
        dtype=dt,
        S=S,
        F=F,
        targets=targets.reshape(B, M, 3),
        mask=mask.reshape(B, M),
        subject=torch.arange(S).repeat_interleave(F),
        real=real,
        frames=frames,
        weights=weights,
        free=free,
        scale=scale,
        offsets=offsets,
        drivers=drivers,
        plain=plain,
        task_weight=task_w,
        task_ref=task_r,
        lo=cm.coord_min.to(dt),
        hi=cm.coord_max.to(dt),
        rotational=torch.tensor([c.kind == "rotational" for c in m.coordinates]),
        chunk=chunk,
        rule=options.robust_rule(),
        faults=_sample_faults(targets, mask, frames, options),
        pairs=swap_pairs([mk.name for mk in m.markers], cm.marker_seg.tolist()),
    )


# ---------------------------------------------------------------------------------------
# the solutions the passes improve


@dataclass(frozen=True, eq=False)
class _Solutions:
    """Best solution so far of every row, updated in place by the passes: q ``(B, C)`` (NaN
    until solved), cost ``(B,)``, iterations ``(B,)`` int32 (summed over the passes that
    won), status ``(B,)`` int8, unobservable ``(B, C)``, disagreement ``(B,)`` bool,
    rejected ``(B, M)`` int8 :class:`~pipeline.ik.robust.Reject` code of the samples left
    out of each frame (data faults from the start, outliers of the robust stage); wrapped
    ``(B, C)`` bool coordinates moved by whole turns (continuity); flip ``(B,)`` int8
    (:data:`FLIP_FIXED` re-solved from a neighbour, :data:`FLIP_KEPT` a jump that stays);
    swapped ``(B, M)`` int16 the marker whose label marker m's was found exchanged with
    (-1 none); source ``(B, M)`` int16 the label (data column) each model marker takes --
    itself unless ``fix_swaps`` exchanged them; relabelled ``(B,)`` rows where it did."""

    q: torch.Tensor
    cost: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor
    unobservable: torch.Tensor
    disagreement: torch.Tensor
    rejected: torch.Tensor
    wrapped: torch.Tensor
    flip: torch.Tensor
    swapped: torch.Tensor
    source: torch.Tensor
    relabelled: torch.Tensor

    @staticmethod
    def empty(p: _IKProblem) -> _Solutions:
        B, C, M, dt = p.B, p.cm.n_coords, p.cm.n_markers, p.dtype
        return _Solutions(
            q=torch.full((B, C), float("nan"), dtype=dt),
            cost=torch.full((B,), float("nan"), dtype=dt),
            iterations=torch.zeros(B, dtype=torch.int32),
            status=torch.full((B,), Status.PADDING, dtype=STATUS_DTYPE),
            unobservable=torch.zeros(B, C, dtype=torch.bool),
            disagreement=torch.zeros(B, dtype=torch.bool),
            rejected=p.faults.clone(),
            wrapped=torch.zeros(B, C, dtype=torch.bool),
            flip=torch.zeros(B, dtype=torch.int8),
            swapped=torch.full((B, M), -1, dtype=torch.int16),
            source=torch.arange(M, dtype=torch.int16).expand(B, M).clone(),
            relabelled=torch.zeros(B, dtype=torch.bool),
        )

    @staticmethod
    def _unobservable(p: _IKProblem, rows: torch.Tensor, observable: torch.Tensor) -> torch.Tensor:
        # a coordinate pinned by a task is determined even without markers
        return ~observable & p.free[p.subject[rows]] & (p.task_weight == 0)

    def store(self, p: _IKProblem, idx: torch.Tensor, out: LMOutput) -> None:
        """Rows ``idx`` take ``out`` (the first pass)."""
        self.q[idx] = out.q
        self.cost[idx] = out.cost
        self.iterations[idx] = out.iterations
        self.status[idx] = out.status
        self.unobservable[idx] = self._unobservable(p, idx, out.observable)

    def keep_better(self, p: _IKProblem, idx: torch.Tensor, out: LMOutput, *, flag: bool) -> None:
        """Rows ``idx`` take ``out`` where it converged and lowers the cost (or the current
        solution did not converge); with ``flag``, rows whose two solutions differ by more
        than ``disagreement_deg`` in some rotation are flagged."""
        rot_c = p.rotational
        diff = (
            (out.q - self.q[idx]).abs()[:, rot_c].amax(-1)
            if bool(rot_c.any())
            else torch.zeros(idx.numel(), dtype=p.dtype)
        )
        converged = out.status == Status.CONVERGED
        better = converged & (
            (out.cost < self.cost[idx] * (1 - _BETTER_RTOL)) | (self.status[idx] != Status.CONVERGED)
        )
        if flag:
            self.disagreement[idx] |= (diff > math.radians(p.options.disagreement_deg)) & torch.isfinite(diff)
        sel = idx[better]
        self.q[sel], self.cost[sel] = out.q[better], out.cost[better]
        self.iterations[sel] += out.iterations[better]
        self.status[sel] = out.status[better]
        self.unobservable[sel] = self._unobservable(p, sel, out.observable[better])


# ---------------------------------------------------------------------------------------
# starts and one solve


def _solve(p: _IKProblem, fb: FrameBatch, q0: torch.Tensor, *, max_iterations: int | None = None) -> LMOutput:
    lm = (
        p.lm
        if max_iterations is None
        else dataclasses.replace(p.lm, max_iterations=min(max_iterations, p.lm.max_iterations))
    )
    return solve_frames(p.cm, fb, q0, task_weight=p.task_weight, options=lm)


def _outlier_tol(p: _IKProblem) -> float | None:
    """Cluster-fit tolerance of the robust start (m), None for the plain start."""
    return p.rule.minimum if p.rule is not None and p.options.robust_start else None


def _cold_start(p: _IKProblem, fb: FrameBatch) -> torch.Tensor:
    """Closed-form start (root Kabsch + chains); the zero-pose FK runs once per subject."""
    q0, _ = initial_guess(
        p.cm,
        p.st,
        fb.targets,
        fb.weights,
        p.scale,
        p.offsets,
        sparse=p.options.sparse_start,
        subject_index=fb.subject,
        outlier_tol=_outlier_tol(p),
    )
    return q0


def _zero_start(p: _IKProblem, fb: FrameBatch) -> torch.Tensor:
    """Root from Kabsch, every other free coordinate at its anatomical zero (within range)."""
    q0, _ = initial_guess(
        p.cm,
        p.st,
        fb.targets,
        fb.weights,
        p.scale,
        p.offsets,
        chains=False,
        subject_index=fb.subject,
        outlier_tol=_outlier_tol(p),
    )
    z = torch.clamp(torch.zeros_like(q0), p.lo, p.hi)
    keep = torch.zeros(p.cm.n_coords, dtype=torch.bool)
    keep[p.st.root_coords] = True
    return torch.where(keep | ~fb.free, q0, z)


# ---------------------------------------------------------------------------------------
# stages 2-4: the passes


def _cold_pass(p: _IKProblem, progress) -> _Solutions:
    """Every real frame from its closed-form start.  With the robust stage, at most
    ``_COLD_ITERATIONS`` iterations: a frame not converged by then (a gross error drags
    least squares along for dozens of iterations) is solved again by the robust stage."""
    sol = _Solutions.empty(p)
    rows = p.real_rows
    done = 0
    cap = _COLD_ITERATIONS if p.rule is not None else None
    for _, idx in p.chunks(rows):
        fb = p.frame_batch(idx, sol)
        sol.store(p, idx, _solve(p, fb, _cold_start(p, fb), max_iterations=cap))
        done += idx.numel()
        if progress is not None:
            progress(done, rows.numel())
    return sol


def _preferred(p: _IKProblem, cost_a, q_a, cost_b, q_b, seen: torch.Tensor | None = None) -> torch.Tensor:
    """``(n,)`` bool: solution a (``cost (n,)``, ``q (n, C)``) is preferred to b -- a lower
    cost, or the same cost (``_SAME_COST_RTOL``) in a better branch: less outside the
    coordinate ranges, else nearer the defaults (:func:`~pipeline.ik.continuity.branch_penalty`)
    over the rotational coordinates (``seen (n, C)``: those observable in both, when known)."""
    lower = cost_a < cost_b * (1 - _SAME_COST_RTOL)
    same = (cost_a - cost_b).abs() <= _SAME_COST_RTOL * cost_b.abs().clamp_min(torch.finfo(p.dtype).tiny)
    default = p.cm.coord_default.to(p.dtype)
    cols = p.rotational if seen is None else p.rotational & seen
    out_a, dist_a = branch_penalty(q_a, cols, p.lo, p.hi, default)
    out_b, dist_b = branch_penalty(q_b, cols, p.lo, p.hi, default)
    eps = _SAME_BRANCH_RAD
    branch = (out_a < out_b - eps) | (((out_a - out_b).abs() <= eps) & (dist_a < dist_b - eps))
    return lower | (same & branch)


def _pick(p: _IKProblem, costs: list[torch.Tensor], outs: list[LMOutput]) -> torch.Tensor:
    """``(n,)`` index of the preferred of several solutions of the same n frames
    (:func:`_preferred` over the coordinates observable in both; the first on a tie);
    solutions with a non-finite cost or coordinates never win over finite ones."""
    best = torch.zeros(costs[0].shape[0], dtype=torch.long)
    c_b, q_b, o_b = costs[0], outs[0].q, outs[0].observable
    for h in range(1, len(costs)):
        c_h, q_h, o_h = costs[h], outs[h].q, outs[h].observable
        ok = torch.isfinite(q_h).all(-1) & torch.isfinite(c_h)
        take = ok & (_preferred(p, c_h, q_h, c_b, q_b, o_h & o_b) | ~torch.isfinite(c_b))
        best = torch.where(take, h, best)
        c_b = torch.where(take, c_h, c_b)
        q_b = torch.where(take.unsqueeze(-1), q_h, q_b)
        o_b = torch.where(take.unsqueeze(-1), o_h, o_b)
    return best


def _distances(p: _IKProblem, fb: FrameBatch, q: torch.Tensor) -> torch.Tensor:
    """``(n, M)`` distance model -> target of every marker at ``q (n, C)`` (m), with the
    fallback drivers of inactive coordinates (the model the solver fits)."""
    x = pose(p.cm, q, fb.scale, fb.offsets, fb.drivers).x
    return (x - fb.targets).norm(dim=-1)


@dataclass(frozen=True)
class _Robust:
    """One robust solve of n frames: the solver output and ``rejected (n, M)``."""

    out: LMOutput
    rejected: torch.Tensor
    tau: torch.Tensor


def _robust_solve(p: _IKProblem, fb: FrameBatch, q0: torch.Tensor, *, plain_first: bool = False) -> _Robust:
    """IRLS passes from ``q0``, then rejection of the markers above each frame's threshold
    and a plain solve without them, repeated until the rejected set holds (``rule.rounds``).

    ``plain_first``: a plain solve from ``q0`` first; frames with no marker above the
    threshold there are done (a test of exchanged labels on an otherwise clean frame)."""
    rule = p.rule
    assert rule is not None
    if plain_first:
        out = _solve(p, fb, q0)
        r = _distances(p, fb, out.q)
        used = fb.weights > 0
        tau = frame_threshold(r, used, rule)
        clean = ~((r > tau.unsqueeze(1)) & used).any(1) & (out.status == Status.CONVERGED)
        done = _Robust(out, torch.zeros_like(used), tau)
        if bool(clean.all()):
            return done
        rest = torch.nonzero(~clean).flatten()
        part = _robust_solve(p, fb.take(rest), q0[rest])
        part = dataclasses.replace(
            part, out=dataclasses.replace(part.out, iterations=part.out.iterations + out.iterations[rest])
        )
        return _scatter_robust(done, rest, part)
    w0 = fb.weights
    used = w0 > 0
    q = q0
    iters = torch.zeros(q0.shape[0], dtype=torch.int32)
    if rule.loss != "none":
        for _ in range(rule.iterations):
            r = _distances(p, fb, q)
            tau = frame_threshold(r, used, rule)
            out = _solve(
                p,
                fb.replace(weights=w0 * irls_weights(r, tau, rule.loss)),
                q,
                max_iterations=_IRLS_ITERATIONS,
            )
            q, iters = torch.where(torch.isfinite(out.q), out.q, q), iters + out.iterations
    rej = torch.zeros_like(used)
    for k in range(rule.rounds):
        r = _distances(p, fb, q)
        tau = frame_threshold(r, used, rule)
        new = reject(r, used, tau, p.options.min_markers)
        if k > 0 and torch.equal(new, rej):
            break
        rej = new
        out = _solve(p, fb.replace(weights=w0 * (~rej).to(w0.dtype)), q)
        q, iters = out.q, iters + out.iterations
    out = dataclasses.replace(out, iterations=iters)
    return _Robust(out, rej, tau)


def _duplicate_winners(
    y: torch.Tensor, dup: torch.Tensor, r: torch.Tensor, tau: torch.Tensor
) -> torch.Tensor:
    """``(n, M)`` bool: of each group of markers sharing one position (``dup (n, M)``,
    targets ``y (n, M, 3)``), the one nearest the model (``r (n, M)``), if within ``tau (n,)``."""
    same = dup.unsqueeze(2) & dup.unsqueeze(1) & (y.unsqueeze(2) == y.unsqueeze(1)).all(-1)  # (n, M, M)
    M = r.shape[1]
    idx = torch.arange(M)
    # j beats i: nearer, or as near with a lower index
    beats = (r.unsqueeze(1) < r.unsqueeze(2)) | (
        (r.unsqueeze(1) == r.unsqueeze(2)) & (idx < idx.unsqueeze(1))
    )
    beaten = (same & beats & ~torch.eye(M, dtype=torch.bool)).any(2)
    return dup & ~beaten & (r <= tau.unsqueeze(1))


def _rows_of(out: LMOutput, idx: torch.Tensor) -> LMOutput:
    """Rows ``idx`` of a solver output."""
    return LMOutput(*(getattr(out, f.name)[idx] for f in dataclasses.fields(out)))


def _scatter_robust(base: _Robust, idx: torch.Tensor, part: _Robust) -> _Robust:
    """``base`` with its rows ``idx`` replaced by ``part`` (same shapes otherwise)."""
    fields = {}
    for f in dataclasses.fields(base.out):
        t = getattr(base.out, f.name).clone()
        t[idx] = getattr(part.out, f.name)
        fields[f.name] = t
    rej, tau = base.rejected.clone(), base.tau.clone()
    rej[idx], tau[idx] = part.rejected, part.tau
    return _Robust(LMOutput(**fields), rej, tau)


def _robust_pass(p: _IKProblem, sol: _Solutions) -> None:
    """Frames with a sample fault (:func:`~pipeline.ik.robust.sample_faults`), a marker
    beyond the frame's threshold ``tau`` at its solution, or stopped at the cold pass's
    iteration cap are solved robustly
    (:func:`_robust_solve`) from their solution and from the robust closed-form start; the
    preferred one by truncated cost (:func:`~pipeline.ik.robust.truncated_cost`,
    :func:`_preferred`) wins, with its rejected markers.  Of markers sharing one position,
    the one nearest the model is given back to the frame first."""
    rule = p.rule
    if rule is None:
        return
    rows = p.real_rows
    rows = rows[sol.status[rows] != Status.TOO_FEW_MARKERS]
    n_gated = 0
    for _, idx in p.chunks(rows):
        fb = p.frame_batch(idx, sol, reject=False)  # every observed sample
        code = sol.rejected[idx]
        used = (fb.weights > 0) & (code == Reject.NONE)
        r = _distances(p, fb, sol.q[idx])
        tau = frame_threshold(r, used, rule)
        dup = code == Reject.DUPLICATE
        back = _duplicate_winners(fb.targets, dup, r, tau) if bool(dup.any()) else torch.zeros_like(dup)
        used |= back
        code = torch.where(back, torch.zeros_like(code), code)
        gate = ((r > tau.unsqueeze(1)) & used).any(1) | (code != Reject.NONE).any(1) | back.any(1)
        gate |= sol.status[idx] == Status.MAX_ITERATIONS  # stopped at the cold pass's cap
        if not bool(gate.any()):
            continue
        g = idx[gate]
        fbg = fb.take(gate)
        fbg = fbg.replace(weights=fbg.weights * used[gate].to(p.dtype))
        n_gated += g.numel()
        # first from the robust closed-form start; from the least-squares solution as well
        # where that start ended worse than the least-squares solution itself, rejected more
        # than one marker, or did not converge
        usedg = used[gate]
        first = _robust_solve(p, fbg, _cold_start(p, fbg))
        d1 = _distances(p, fbg, first.out.q)
        r_ls = r[gate]
        tau_c = torch.minimum(frame_threshold(d1, usedg, rule), frame_threshold(r_ls, usedg, rule))
        tc1 = truncated_cost(d1, fbg.weights, tau_c)
        doubt = (tc1 > truncated_cost(r_ls, fbg.weights, tau_c)) | (first.rejected.sum(1) > 1)
        doubt |= first.out.status != Status.CONVERGED
        tries = [first]
        best = torch.zeros(g.numel(), dtype=torch.long)
        if bool(doubt.any()):
            di = torch.nonzero(doubt).flatten()
            second = _robust_solve(p, fbg.take(di), sol.q[g[di]])
            d2 = _distances(p, fbg.take(di), second.out.q)
            tc2 = truncated_cost(d2, fbg.weights[di], tau_c[di])
            pick = _pick(p, [tc1[di], tc2], [_rows_of(first.out, di), second.out])
            tries.append(_scatter_robust(first, di, second))
            best[di] = pick
        code_g = code[gate]
        for h, t in enumerate(tries):
            pick = best == h
            if not bool(pick.any()):
                continue
            rows_h = g[pick]
            o = t.out
            sol.q[rows_h] = o.q[pick]
            sol.cost[rows_h] = o.cost[pick]
            sol.iterations[rows_h] += o.iterations[pick]
            sol.status[rows_h] = o.status[pick]
            sol.unobservable[rows_h] = sol._unobservable(p, rows_h, o.observable[pick])
            sol.rejected[rows_h] = torch.where(
                t.rejected[pick], torch.full_like(code_g[pick], Reject.RESIDUAL), code_g[pick]
            )
    if n_gated:
        log.info(
            "ik: %d frame(s) with a sample fault or a marker beyond the outlier threshold solved robustly",
            n_gated,
        )


@dataclass(frozen=True)
class _SwapTest:
    """Outcome of exchanging the labels of one pair in n frames: ``found (n,)`` bool, the
    robust solve with the labels exchanged, its ``source (n, M)`` and sample codes."""

    found: torch.Tensor
    solve: _Robust
    source: torch.Tensor
    codes: torch.Tensor
    cost: torch.Tensor


def _swap_test(
    p: _IKProblem, sol: _Solutions, rows: torch.Tensor, pr: torch.Tensor, q_extra=None
) -> _SwapTest:
    """Exchange the labels of pair ``pr (n, 2)`` in ``rows (n,)`` and solve robustly from the
    robust closed-form start of the exchanged labels -- and, for the frames that does not
    fit, from ``q_extra (n, C)`` and from the current solution.  Found where the exchanged
    solution converged, fits the pair's observed markers as inliers (within ``reject_k`` x
    the frame's median residual) and is preferred (:func:`_preferred`) to the current
    solution, both judged by the truncated cost of all their markers at one threshold."""
    rule = p.rule
    assert rule is not None
    n = rows.numel()
    ar = torch.arange(n)
    a, b = pr[:, 0], pr[:, 1]
    src = sol.source[rows].long().clone()
    src[ar, a], src[ar, b] = src[ar, b].clone(), src[ar, a].clone()
    code = sol.rejected[rows].clone()
    code[ar, a], code[ar, b] = code[ar, b].clone(), code[ar, a].clone()
    code = torch.where(code == Reject.RESIDUAL, torch.zeros_like(code), code)
    fbs = p.frame_batch(rows, sol, reject=False, source=src)
    fbs = fbs.replace(weights=fbs.weights * (code == Reject.NONE).to(p.dtype))
    # the current labelling and solution, judged on the same footing
    base = p.frame_batch(rows, sol, reject=False)
    used_now = (
        (base.weights > 0) & (sol.rejected[rows] != Reject.FROZEN) & (sol.rejected[rows] != Reject.ORIGIN)
    )
    r_now = _distances(p, base, sol.q[rows])
    inl_now = used_now & (sol.rejected[rows] == Reject.NONE)
    tau_now = frame_threshold(r_now, inl_now, rule)
    w_new = fbs.weights

    def attempt(sub: torch.Tensor, q0: torch.Tensor):
        """Robust solve of rows ``sub`` from ``q0`` -> (truncated cost, inf unless it fits
        the pair as inliers; threshold; the solve)."""
        fb_s = fbs.take(sub)
        t = _robust_solve(p, fb_s, q0, plain_first=True)
        r_new = _distances(p, fb_s, t.out.q)
        w_s = w_new[sub]
        tau = torch.minimum(tau_now[sub], frame_threshold(r_new, w_s > 0, rule))
        scale = masked_median(r_new, (w_s > 0) & ~t.rejected).clamp_min(rule.floor)
        pr_s = pr[sub]
        seen_pr = w_s.gather(1, pr_s) > 0  # a pair member may be missing (its data went to the other)
        near = r_new.gather(1, pr_s) <= rule.k * scale.unsqueeze(1)
        fits = (near | ~seen_pr).all(1) & seen_pr.any(1) & ~t.rejected.gather(1, pr_s).any(1)
        good = torch.isfinite(t.out.q).all(-1) & fits & (t.out.status == Status.CONVERGED)
        tc = truncated_cost(r_new, w_s, tau)
        return torch.where(good, tc, torch.full_like(tc, float("inf"))), tau, t

    # the closed-form start of the exchanged labels first; the other starts only for the
    # frames it did not fit
    tc_b, tau_b, best = attempt(ar, _cold_start(p, fbs))
    for q0 in ([] if q_extra is None else [q_extra]) + [sol.q[rows]]:
        miss = torch.nonzero(~torch.isfinite(tc_b)).flatten()
        if not miss.numel():
            break
        tc_m, tau_m, t_m = attempt(miss, q0[miss])
        take = torch.isfinite(tc_m)
        if bool(take.any()):
            sel_rows = miss[take]
            tc_b, tau_b = tc_b.clone(), tau_b.clone()
            tc_b[sel_rows], tau_b[sel_rows] = tc_m[take], tau_m[take]
            best = _scatter_robust(
                best,
                sel_rows,
                _Robust(_rows_of(t_m.out, torch.nonzero(take).flatten()), t_m.rejected[take], t_m.tau[take]),
            )
    out, q_b = best.out, best.out.q
    rej = best.rejected
    tc_now = truncated_cost(r_now, base.weights * used_now, tau_b)
    found = torch.isfinite(tc_b) & _preferred(
        p, tc_b, q_b, tc_now, sol.q[rows], out.observable & ~sol.unobservable[rows]
    )
    return _SwapTest(found, _Robust(out, rej, tau_b), src, code, tc_b)


def _swap_candidates(p: _IKProblem, sol: _Solutions, idx: torch.Tensor):
    """Rows of ``idx`` where exchanging one candidate pair's labels would fit far better at
    the current solution -> ``(rows (n,), pairs (n, 2))``, the best pair per frame."""
    rule, pairs = p.rule, p.pairs
    assert rule is not None
    fb = p.frame_batch(idx, sol, reject=False)
    code = sol.rejected[idx]
    used = (fb.weights > 0) & ((code == Reject.NONE) | (code == Reject.RESIDUAL))
    x = pose(p.cm, sol.q[idx], fb.scale, fb.offsets, fb.drivers).x
    r = (x - fb.targets).norm(dim=-1)
    tau = frame_threshold(r, used & (code == Reject.NONE), rule)
    now, swapped = swap_gain(x, fb.targets, used, pairs, tau)  # (n, P, 2)
    c0, c1 = (now**2).sum(-1), (swapped**2).sum(-1)
    hi = p.options.swap_min_mm * 1e-3
    big = (now > hi).all(-1) & (c1 < 0.25 * c0) & ((now - swapped).sum(-1) > hi)
    gain = torch.where(big, c0 - c1, torch.zeros_like(c0))
    best_gain, best = gain.max(1)
    test = best_gain > 0
    return idx[test], pairs[best[test]]


def _swap_pass(p: _IKProblem, sol: _Solutions) -> None:
    """Label swaps (docs/ik.md "Label swaps"): frames where exchanging the labels of one
    candidate pair (left / right counterparts, markers of one segment), both above
    ``swap_min_mm``, would fit far better at the current solution are tested by a robust
    solve with the labels exchanged (:func:`_swap_test`); a pair found in a trial is then
    tested in every other frame of that trial where both markers are seen (a swap holds
    over a stretch of frames, and a frame spoilt by it may not show the pattern).  Found
    pairs go to ``sol.swapped``; with ``fix_swaps`` the exchanged labels and solution are
    kept, otherwise the frame is solved without both markers from the exchanged solution
    (its basin), where that is preferred to the current solution."""
    rule = p.rule
    if rule is None or p.pairs.numel() == 0:
        return
    rows = p.real_rows
    rows = rows[torch.isfinite(sol.q[rows]).all(-1)]
    tests: list[tuple[torch.Tensor, torch.Tensor, _SwapTest]] = []
    for _, idx in p.chunks(rows):
        cr, cp = _swap_candidates(p, sol, idx)
        if cr.numel():
            t = _swap_test(p, sol, cr, cp)
            tests.append((cr, cp, t))
    # every other frame of a trial where a pair was found, the pairs found in most frames
    # first; a frame found with one of them is not tested for the next (a wrong pair can
    # look better than the current solution while the right one is still unapplied)
    found_keys: dict[tuple[int, int, int], int] = {}
    for cr, cp, t in tests:
        for s_, a, b in torch.stack([cr[t.found] // p.F, cp[t.found, 0], cp[t.found, 1]], 1).tolist():
            found_keys[(s_, a, b)] = found_keys.get((s_, a, b), 0) + 1
    done = torch.zeros(p.B, dtype=torch.bool)  # found with a pair extended so far
    for (s_, a, b), _ in sorted(found_keys.items(), key=lambda kv: (-kv[1], kv[0])):
        for cr2, cp2, t2 in tests:
            done[cr2[t2.found & (cp2[:, 0] == a) & (cp2[:, 1] == b)]] = True
        trial = _trial_rows(p, s_)
        # frames where one of the two is missing too: its data may be under the other label
        seen = p.mask[trial][:, [a, b]].any(1) & torch.isfinite(sol.q[trial]).all(-1)
        rest = trial[seen & ~done[trial]]
        if not rest.numel():
            continue
        hit_rows = torch.cat([cr2[t2.found & (cp2[:, 0] == a) & (cp2[:, 1] == b)] for cr2, cp2, t2 in tests])
        hit_q = torch.cat(
            [t2.solve.out.q[t2.found & (cp2[:, 0] == a) & (cp2[:, 1] == b)] for cr2, cp2, t2 in tests]
        )
        near = (rest.unsqueeze(1) - hit_rows.unsqueeze(0)).abs().argmin(1)
        for _, chunk in p.chunks(rest):
            sel = torch.searchsorted(rest, chunk)
            pr = torch.tensor([a, b]).expand(chunk.numel(), 2)
            t_new = _swap_test(p, sol, chunk, pr, q_extra=hit_q[near[sel]])
            tests.append((chunk, pr, t_new))
            done[chunk[t_new.found]] = True
    # one pair per frame: the found exchange with the lowest truncated cost
    best_tc = torch.full((p.B,), float("inf"), dtype=p.dtype)
    for cr, _, t in tests:
        c = torch.where(t.found, t.cost, torch.full_like(t.cost, float("inf")))
        best_tc[cr] = torch.minimum(best_tc[cr], c)
    picked = []
    for cr, _, t in tests:
        f = t.found & (t.cost <= best_tc[cr])
        best_tc[cr[f]] = -1.0  # taken: a tie in a later test does not apply twice
        picked.append(f)
    # a labelling error holds until the tracker loses a marker: an "exchange" found in fewer
    # than swap_min_frames frames of a trial is a pose the labels merely fit better (a joint
    # at its bound, neighbouring markers); the robust rejection deals with those frames
    frames_of: dict[tuple[int, int, int], int] = {}
    for (cr, cp, _), f in zip(tests, picked):
        for key in torch.stack([cr[f] // p.F, cp[f, 0], cp[f, 1]], 1).tolist():
            frames_of[tuple(key)] = frames_of.get(tuple(key), 0) + 1
    n_found = 0
    for (cr, cp, t), f in zip(tests, picked):
        if not bool(f.any()):
            continue
        n_of = torch.tensor(
            [frames_of.get((int(r // p.F), int(x), int(y)), 0) for r, (x, y) in zip(cr.tolist(), cp.tolist())]
        )
        f = f & (n_of >= p.options.swap_min_frames)
        if not bool(f.any()):
            continue
        f_rows, f_pr = cr[f], cp[f]
        n_found += f_rows.numel()
        sol.swapped[f_rows, f_pr[:, 0]] = f_pr[:, 1].to(torch.int16)
        sol.swapped[f_rows, f_pr[:, 1]] = f_pr[:, 0].to(torch.int16)
        o = t.solve.out
        if p.options.fix_swaps:
            _take(p, sol, f_rows, o, f)
            sol.source[f_rows] = t.source[f].to(torch.int16)
            sol.relabelled[f_rows] = True
            sol.rejected[f_rows] = torch.where(
                t.solve.rejected[f], torch.full_like(t.codes[f], Reject.RESIDUAL), t.codes[f]
            )
        else:
            # the labels as recorded, without the pair, from the exchanged solution's basin
            codes = sol.rejected[f_rows].clone()
            ar = torch.arange(f_rows.numel())
            for side in (0, 1):
                m_ = f_pr[:, side]
                free_ = (codes[ar, m_] == Reject.NONE) & p.mask[f_rows, m_]
                codes[ar[free_], m_[free_]] = Reject.RESIDUAL
            fbn = p.frame_batch(f_rows, sol, reject=False)
            fbn = fbn.replace(weights=fbn.weights * (codes == Reject.NONE).to(p.dtype))
            out = _solve(p, fbn, o.q[f])
            base = p.frame_batch(f_rows, sol, reject=False)
            used = base.weights > 0
            r_cur = _distances(p, base, sol.q[f_rows])
            r_new = _distances(p, base, out.q)
            tau = frame_threshold(r_new, codes == Reject.NONE, rule)
            better = (out.status == Status.CONVERGED) & _preferred(
                p,
                truncated_cost(r_new, base.weights * used, tau),
                out.q,
                truncated_cost(r_cur, base.weights * used, tau),
                sol.q[f_rows],
                out.observable & ~sol.unobservable[f_rows],
            )
            if bool(better.any()):
                _take(p, sol, f_rows[better], out, better)
                sol.rejected[f_rows[better]] = codes[better]
    if n_found:
        log.info(
            "ik: label swaps found in %d frame(s)%s", n_found, " and fixed" if p.options.fix_swaps else ""
        )


def _take(p: _IKProblem, sol: _Solutions, rows: torch.Tensor, out: LMOutput, pick: torch.Tensor) -> None:
    """Rows ``rows`` take the solutions ``out[pick]`` (q, cost, status, observability);
    their iterations add up."""
    sol.q[rows], sol.cost[rows] = out.q[pick], out.cost[pick]
    sol.iterations[rows] += out.iterations[pick]
    sol.status[rows] = out.status[pick]
    sol.unobservable[rows] = sol._unobservable(p, rows, out.observable[pick])


def _warm_pass(p: _IKProblem, sol: _Solutions) -> None:
    """Every real frame again from the previous frame's solution (frame 0 from its own);
    chunk by chunk, so a chunk starts from the previous chunk's updated solutions."""
    rows = p.real_rows
    prev = torch.where(rows % p.F > 0, rows - 1, rows)
    for a, idx in p.chunks(rows):
        qs = sol.q[prev[a : a + idx.numel()]]
        ok = torch.isfinite(qs).all(-1)
        if bool(ok.any()):
            sel = idx[ok]
            sol.keep_better(p, sel, _solve(p, p.frame_batch(sel, sol), qs[ok]), flag=True)


def _trial_medians(p: _IKProblem, fit: torch.Tensor, solved: torch.Tensor) -> torch.Tensor:
    """``(S,)`` median fit error of each subject's converged frames (NaN if none)."""
    med = torch.full((p.S,), float("nan"), dtype=p.dtype)
    for s_ in range(p.S):  # per-row median: a loop over subjects of one scalar each
        v = fit.reshape(p.S, p.F)[s_][solved.reshape(p.S, p.F)[s_]]
        if v.numel():
            med[s_] = v.median()
    return med


def _rescue_candidates(p: _IKProblem, sol: _Solutions) -> torch.Tensor:
    """``(n,)`` real rows whose fit error exceeds ``rescue_factor`` x their trial's median
    + ``rescue_margin``, or that stopped without converging."""
    fit = torch.sqrt(sol.cost.clamp_min(0))
    solved = (sol.status == Status.CONVERGED) & torch.isfinite(fit)
    thr = p.options.rescue_factor * _trial_medians(p, fit, solved)[p.subject] + p.options.rescue_margin
    stopped = (sol.status == Status.MAX_ITERATIONS) | (sol.status == Status.STALLED)
    sus = torch.nonzero(solved & (fit > thr) | stopped).flatten()
    return sus[p.real.reshape(p.B)[sus]]


def _rescue(p: _IKProblem, sol: _Solutions) -> None:
    """Re-solve the rescue candidates from each neighbouring frame's solution (same trial,
    not itself a candidate) and from the anatomical zero pose; the lowest cost wins."""
    if not p.real_rows.numel():
        return
    sus = _rescue_candidates(p, sol)
    if not sus.numel():
        return
    log.info("ik: re-solving %d frame(s) with a fit error far above their trial's", sus.numel())
    B, F = p.B, p.F
    for _, idx in p.chunks(sus):
        for nb in (idx - 1, idx + 1):
            inside = (nb >= 0) & (nb < B) & (nb // F == idx // F)
            nbc = nb.clamp(0, B - 1)
            ok = inside & torch.isfinite(sol.q[nbc]).all(-1) & ~torch.isin(nbc, sus)
            if bool(ok.any()):
                sel = idx[ok]
                sol.keep_better(p, sel, _solve(p, p.frame_batch(sel, sol), sol.q[nbc[ok]]), flag=True)
        fb = p.frame_batch(idx, sol)
        sol.keep_better(p, idx, _solve(p, fb, _zero_start(p, fb)), flag=True)


def _trial_rows(p: _IKProblem, s_: int) -> torch.Tensor:
    """``(n,)`` rows of subject ``s_``'s real frames."""
    return s_ * p.F + torch.arange(int(p.frames[s_]))


def _unwrap_pass(p: _IKProblem, sol: _Solutions, rows_of: list[torch.Tensor]) -> None:
    """Periodic coordinates moved by whole turns for continuity (the pose is unchanged)."""
    periodic = periodic_coordinates(p.cm)
    if not bool(periodic.any()):
        return
    inf = torch.tensor(float("inf"), dtype=p.dtype)
    lo = torch.where(p.cm.coord_clamped, p.lo, -inf)
    hi = torch.where(p.cm.coord_clamped, p.hi, inf)
    for rows in rows_of:
        q = sol.q[rows]
        qu = unwrap(q, periodic, lo, hi)
        moved = (qu != q) & torch.isfinite(q)
        if bool(moved.any()):
            sol.q[rows] = qu
            sol.wrapped[rows] |= moved


def _levers(p: _IKProblem) -> torch.Tensor:
    """``(S, C)`` lever of each coordinate (m): the largest distance, at the default pose of
    each subject, from the origin of a step the coordinate drives to a marker that step's
    joint moves (0 for coordinates that move no marker)."""
    C, K = p.cm.n_coords, p.cm.step_coord.numel()
    q0 = p.cm.coord_default.to(p.dtype).expand(p.S, -1)
    fb = p.frame_batch(torch.arange(p.S) * p.F)  # one row per subject: its scale and offsets
    ps = pose(p.cm, q0, fb.scale, fb.offsets, fb.drivers, twists=True)
    assert ps.o is not None
    moved = p.cm.subtree[p.cm.marker_seg][:, p.cm.step_joint]  # (M, K): step k moves marker m
    dist = (ps.x.unsqueeze(2) - ps.o.unsqueeze(1)).norm(dim=-1)  # (S, M, K)
    step_lever = torch.where(moved, dist, torch.zeros((), dtype=p.dtype)).amax(1)  # (S, K)
    lever = torch.zeros(p.S, C + 1, dtype=p.dtype)
    sc = torch.where(p.cm.step_coord >= 0, p.cm.step_coord, C)
    lever.scatter_reduce_(1, sc.expand(p.S, K), step_lever, reduce="amax")
    return lever[:, :C]


def _spikes(
    p: _IKProblem, sol: _Solutions, rows: torch.Tensor, thr: float, levers: torch.Tensor
) -> torch.Tensor:
    """``(n,)`` bool: frames of one trial (``rows``) whose free, observable rotational
    coordinates with a lever (``levers (S, C)``, :func:`_levers`) of at least ``_MIN_LEVER`` changed by more than ``thr`` (rad)
    from the previous solved frame."""
    q = sol.q[rows]
    ok = torch.isfinite(q).all(-1)
    out = torch.zeros(rows.numel(), dtype=torch.bool)
    idx = torch.nonzero(ok).flatten()
    if idx.numel() < 2:
        return out
    a, b = idx[:-1], idx[1:]
    s_ = p.subject[rows[0]]
    cols = p.rotational & p.free[s_] & (levers[s_] >= _MIN_LEVER)
    valid = cols & ~sol.unobservable[rows[a]] & ~sol.unobservable[rows[b]]
    d = torch.where(valid, (q[b] - q[a]).abs(), torch.zeros((), dtype=p.dtype)).amax(-1)
    out[b] = d > thr
    return out


def _re_solve(
    p: _IKProblem,
    sol: _Solutions,
    rows: torch.Tensor,
    starts: torch.Tensor,
    thr: float,
    fixed: torch.Tensor,
    levers: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-solve ``rows`` from the solutions of ``starts`` (one row each); a re-solution that
    converged and is preferred (:func:`_preferred`: lower cost, or the same minimum in the
    better branch) and differs from the current one (``_SAME_BRANCH_RAD``) is kept; rows
    whose solution moved by more than ``thr`` (rad) in an observable rotation with a lever of at
    least ``_MIN_LEVER`` (``levers (S, C)``) are marked in
    ``fixed (B,)`` (a flip repaired).  Returns ``(kept rows, the kept rows whose cost fell
    by more than _FRONT_GAIN)``: another basin left, a front goes on from them."""
    kept, gained = [], []
    for a, sel in p.chunks(rows):
        src = starts[a : a + sel.numel()]
        out = _solve(p, p.frame_batch(sel, sol), sol.q[src])
        seen = p.rotational & ~sol.unobservable[sel] & ~sol._unobservable(p, sel, out.observable)
        moved = torch.where(seen, (out.q - sol.q[sel]).abs(), torch.zeros((), dtype=p.dtype)).amax(-1)
        judged = seen & (levers[p.subject[sel]] >= _MIN_LEVER)
        big = torch.where(judged, (out.q - sol.q[sel]).abs(), torch.zeros((), dtype=p.dtype)).amax(-1) > thr
        good = (out.status == Status.CONVERGED) & (moved > _SAME_BRANCH_RAD)
        good &= _preferred(p, out.cost, out.q, sol.cost[sel], sol.q[sel], seen)
        if not bool(good.any()):
            continue
        rows_g = sel[good]
        gain = out.cost[good] < sol.cost[rows_g] * (1 - _FRONT_GAIN)
        # a flip repaired is a pose of lower cost; the same minimum in another branch (equal
        # cost, angles > jump_deg apart) is kept for continuity but not reported
        lower = out.cost[good] < sol.cost[rows_g] * (1 - _SAME_COST_RTOL)
        sol.q[rows_g], sol.cost[rows_g] = out.q[good], out.cost[good]
        sol.iterations[rows_g] += out.iterations[good]
        sol.status[rows_g] = out.status[good]
        sol.unobservable[rows_g] = sol._unobservable(p, rows_g, out.observable[good])
        fixed[rows_g] |= big[good] & lower
        kept.append(rows_g)
        gained.append(rows_g[gain])
    if not kept:
        return rows[:0], rows[:0]
    return torch.cat(kept), torch.cat(gained)


def _beyond(
    p: _IKProblem, sol: _Solutions, front: torch.Tensor, step: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows up to ``_FRONT_WINDOW`` frames after (``step`` +1) or before (-1) the ``front``
    rows in the same trial, not in the front themselves, each with its start: the nearest
    front row on that side.  ``(rows (n,), start (n,))``."""
    c = torch.sort(front).values
    k = torch.arange(1, _FRONT_WINDOW + 1)
    cand = (c.unsqueeze(1) + step * k.unsqueeze(0)).flatten()
    cand = torch.unique(cand[(cand >= 0) & (cand < p.B)])
    cand = cand[p.real.reshape(p.B)[cand] & ~torch.isin(cand, c)]
    cand = cand[sol.status[cand] != Status.TOO_FEW_MARKERS]
    if not cand.numel():
        return cand, cand
    if step > 0:
        at = torch.searchsorted(c, cand) - 1  # the last front row before
        start, ok = c[at.clamp_min(0)], at >= 0
    else:
        at = torch.searchsorted(c, cand, right=True)  # the first front row after
        start, ok = c[at.clamp_max(c.numel() - 1)], at < c.numel()
    ok &= ((cand - start).abs() <= _FRONT_WINDOW) & (start // p.F == cand // p.F)
    ok &= torch.isfinite(sol.q[start]).all(-1)
    return cand[ok], start[ok]


def _flip_pass(p: _IKProblem, sol: _Solutions) -> None:
    """Wrap-around, flips and stretches in another basin (docs/ik.md "Flips, jumps and
    wrap-around"): periodic coordinates are unwrapped; then, for up to ``_FLIP_ROUNDS``
    rounds, the two frames at every jump above ``jump_deg`` are re-solved from their
    neighbours' solutions (:func:`_re_solve`); from every frame whose cost fell by more than
    ``_FRONT_GAIN`` a front of ``_FRONT_WINDOW`` frames on the side away from its start is
    re-solved from its new solution, round by round while frames improve.  Frames whose
    solution moved by more than ``jump_deg`` are marked FLIP_FIXED; frames where a jump above
    ``flip_deg`` stays, FLIP_KEPT."""
    rows_of = [_trial_rows(p, s_) for s_ in range(p.S) if int(p.frames[s_]) > 1]
    _unwrap_pass(p, sol, rows_of)
    if not rows_of:
        return
    thr = math.radians(p.options.jump_deg)
    levers = _levers(p)
    fixed = torch.zeros(p.B, dtype=torch.bool)
    seq = [
        rows
        for rows in rows_of
        if float(_spikes(p, sol, rows, thr, levers).float().mean()) <= _MAX_SPIKE_FRACTION
    ]
    for _ in range(_FLIP_ROUNDS):
        cand = []
        for rows in seq:
            sp = torch.nonzero(_spikes(p, sol, rows, thr, levers)).flatten()
            if sp.numel():
                cand.append(torch.cat([rows[sp], rows[sp - 1]]))
        if not cand:
            break
        cand_rows = torch.unique(torch.cat(cand))
        cand_rows = cand_rows[sol.status[cand_rows] != Status.TOO_FEW_MARKERS]
        # a row improved from the frame before it repairs forwards, from the frame after it backwards
        fronts: dict[int, torch.Tensor] = {}
        changed = False
        for step, nb in ((1, cand_rows - 1), (-1, cand_rows + 1)):
            inside = (nb >= 0) & (nb < p.B) & (nb // p.F == cand_rows // p.F)
            inside &= (nb % p.F) < p.frames[(cand_rows // p.F)]
            ok = inside & torch.isfinite(sol.q[nb.clamp(0, p.B - 1)]).all(-1)
            kept, fronts[step] = _re_solve(p, sol, cand_rows[ok], nb[ok], thr, fixed, levers)
            changed |= bool(kept.numel())
        if not changed:
            break
        for _ in range(_FLIP_ROUNDS):
            if not any(f.numel() for f in fronts.values()):
                break
            for step, front in fronts.items():
                r, st = _beyond(p, sol, front, step) if front.numel() else (front, front)
                fronts[step] = _re_solve(p, sol, r, st, thr, fixed, levers)[1] if r.numel() else front[:0]
        _unwrap_pass(p, sol, rows_of)
    sol.flip[fixed] = FLIP_FIXED
    big = math.radians(p.options.flip_deg)
    for rows in rows_of:
        sp = _spikes(p, sol, rows, big, levers)
        sol.flip[rows[sp]] = FLIP_KEPT
    if bool(fixed.any()):
        log.info("ik: %d frame(s) re-solved from their neighbours to remove a flip", int(fixed.sum()))


# ---------------------------------------------------------------------------------------
# stages 5-6: residuals and the result


def _residuals(p: _IKProblem, sol: _Solutions) -> torch.Tensor:
    """``(B, M)`` distance model -> observed marker at the solutions (m), through the
    fallback drivers of inactive coordinates; NaN where the marker has no weight in that
    frame or the frame has no solution.  Rejected markers keep their distance (how far
    off they are is what a person checking them needs)."""
    ok = torch.isfinite(sol.q).all(-1)
    resid = torch.full((p.B, p.cm.n_markers), float("nan"), dtype=p.dtype)
    if bool(ok.any()):
        for _, idx in p.chunks(torch.nonzero(ok).flatten()):
            fb = p.frame_batch(idx, sol, reject=False)
            d = _distances(p, fb, sol.q[idx])
            resid[idx] = torch.where(fb.weights > 0, d, torch.full_like(d, float("nan")))
    return resid


def _driven_values(p: _IKProblem, q: torch.Tensor) -> torch.Tensor:
    """``q (B, C)`` with every inactive coordinate whose steps a fallback drives set to its
    driver's value (the value those steps take), so the angles written are the pose fitted.

    A coordinate's first step decides (SIMM finger rules give all its steps one fallback)."""
    if p.drivers is None:
        return q
    own = p.cm.step_coord
    q = q.view(p.S, p.F, -1).clone()
    for s_ in range(p.S):
        seen: set[int] = set()
        for k in torch.nonzero(own >= 0).flatten().tolist():
            c, d = int(own[k]), int(p.drivers[s_, k])
            if c in seen:
                continue
            seen.add(c)
            if d != c:
                q[s_, :, c] = q[s_, :, d]
    return q.view(p.B, -1)


def _frame_errors(resid: torch.Tensor, rejected: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """RMS and max ``(B,)`` over the finite entries of ``resid (B, M)`` that were not
    ``rejected (B, M)`` (NaN if none)."""
    B = resid.shape[0]
    obs = torch.isfinite(resid) & (rejected == Reject.NONE)
    nobs = obs.sum(-1)
    r0 = torch.where(obs, resid, torch.zeros_like(resid))
    none = torch.full((B,), float("nan"), dtype=resid.dtype)
    rms = torch.where(nobs > 0, torch.sqrt((r0**2).sum(-1) / nobs.clamp_min(1)), none)
    mx = torch.where(nobs > 0, r0.amax(-1), none)
    return rms, mx


def _warnings(p: _IKProblem, sol: _Solutions) -> tuple[str, ...]:
    warnings = []
    n_few = int((sol.status == Status.TOO_FEW_MARKERS).sum())
    if n_few:
        warnings.append(
            f"{n_few} frame(s) had fewer than {p.options.min_markers} observed markers "
            "and were not solved (NaN)"
        )
    n_max = int((sol.status == Status.MAX_ITERATIONS).sum())
    if n_max:
        warnings.append(f"{n_max} frame(s) stopped at max_iterations={p.options.max_iterations}")
    rej = sol.rejected != Reject.NONE
    if bool(rej.any()):
        m = p.cm.model
        worst = torch.argsort(-rej.sum(0), stable=True)[:3].tolist()
        names = ", ".join(m.markers[k].name for k in worst if bool(rej[:, k].any()))
        warnings.append(
            f"{int(rej.sum())} marker sample(s) in {int(rej.any(1).sum())} frame(s) rejected as outliers "
            f"(most: {names}); see rejected_markers in the per-frame report and the IK events"
        )
    n_swap = int((sol.swapped >= 0).any(1).sum())
    if n_swap:
        done = "fitted with the labels exchanged" if p.options.fix_swaps else "left out"
        warnings.append(f"label swaps found in {n_swap} frame(s) ({done}); see the IK events")
    n_flip = int((sol.flip == FLIP_KEPT).sum())
    if n_flip:
        warnings.append(f"joint angles jump by more than {p.options.flip_deg:g} deg in {n_flip} frame(s)")
    n_stall = int((sol.status == Status.STALLED).sum())
    if n_stall:
        warnings.append(
            f"{n_stall} frame(s) stalled: no step lowered the cost any more before the tolerances "
            "were met (the last iterate is kept; status 'stalled')"
        )
    for w_ in warnings:
        log.warning(w_)
    return tuple(warnings)


def _at_bound(p: _IKProblem, sol: _Solutions) -> torch.Tensor:
    """``(B, C)`` int8: -1 / +1 where a free, observable, clamped coordinate of a solved
    frame lies within ``_AT_BOUND`` of its lower / upper bound."""
    q = sol.q
    ok = torch.isfinite(q) & p.free[p.subject] & ~sol.unobservable & p.cm.coord_clamped
    lo = ok & (q <= p.lo + _AT_BOUND)
    hi = ok & (q >= p.hi - _AT_BOUND)
    return hi.to(torch.int8) - lo.to(torch.int8)


def _result(p: _IKProblem, sol: _Solutions, resid: torch.Tensor, time, subject_names) -> IKResult:
    S, F, dt = p.S, p.F, p.dtype
    C, M = p.cm.n_coords, p.cm.n_markers
    m = p.cm.model
    rms, mx = _frame_errors(resid, sol.rejected)
    if time is None:
        time = torch.where(
            p.real,
            torch.arange(F, dtype=dt).unsqueeze(0).expand(S, -1),
            torch.full((S, F), float("nan"), dtype=dt),
        )
    names = tuple(subject_names) if subject_names is not None else tuple(f"subject{s}" for s in range(S))
    return IKResult(
        coordinates=_driven_values(p, sol.q).reshape(S, F, C),
        residuals=resid.reshape(S, F, M),
        rms=rms.reshape(S, F),
        max_error=mx.reshape(S, F),
        cost=sol.cost.reshape(S, F),
        iterations=sol.iterations.reshape(S, F),
        status=sol.status.reshape(S, F),
        unobservable=sol.unobservable.reshape(S, F, C),
        init_disagreement=sol.disagreement.reshape(S, F),
        rejected=sol.rejected.reshape(S, F, M),
        swapped=sol.swapped.reshape(S, F, M),
        source=sol.source.reshape(S, F, M),
        flip=sol.flip.reshape(S, F),
        wrapped=sol.wrapped.reshape(S, F, C),
        at_bound=_at_bound(p, sol).reshape(S, F, C),
        frames=p.frames,
        time=torch.as_tensor(time, dtype=dt),
        coordinate_names=tuple(c.name for c in m.coordinates),
        marker_names=tuple(mk.name for mk in m.markers),
        subject_names=names,
        rotational=tuple(c.kind == "rotational" for c in m.coordinates),
        warnings=_warnings(p, sol),
    )


def solve_ik(
    model: Model | CompiledModel,
    targets: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    scale: torch.Tensor | None = None,
    offsets: torch.Tensor | None = None,
    weights: torch.Tensor | None = None,
    active: torch.Tensor | None = None,
    coordinate_tasks: Sequence[CoordinateTask] = (),
    frames: torch.Tensor | None = None,
    time: torch.Tensor | None = None,
    subject_names: Sequence[str] | None = None,
    options: IKOptions = IKOptions(),
    progress: Callable[[int, int], object] | None = None,
) -> IKResult:
    """Inverse kinematics of every frame.

    Parameters
    ----------
    targets : ``(S, F, M, 3)`` (or ``(F, M, 3)``) observed positions in metres, aligned to
        ``model.markers``; zeros where missing.
    mask : ``(S, F, M)`` bool observed; default ``isfinite`` of targets (NaN is then
        replaced by 0 here, at the boundary).
    scale : ``(S, Nseg, 3)`` segment scale factors; offsets ``(S, M, 3)`` marker offsets.
    weights : ``(M,)`` or ``(S, M)`` marker weights; default the model's marker weights.
        ``options.marker_weights`` (name -> weight) override per marker.
    active : ``(S, C)`` bool free coordinates per subject (component masks); default:
        every coordinate that is not locked.  Inactive steps use their fallbacks.
    coordinate_tasks : extra quadratic pulls on coordinates (OpenSim IKCoordinateTask).
    frames : ``(S,)`` real frame counts (padding after them); time ``(S, F)`` seconds.
    progress : optional callable ``progress(done_frames, total_frames)``.
    """
    problem = _prepare(
        model,
        targets,
        mask,
        scale=scale,
        offsets=offsets,
        weights=weights,
        active=active,
        coordinate_tasks=coordinate_tasks,
        frames=frames,
        options=options,
    )
    solutions = _cold_pass(problem, progress)
    if problem.rule is not None:
        _robust_pass(problem, solutions)
        if options.detect_swaps:
            _swap_pass(problem, solutions)
    if options.warm_start:
        _warm_pass(problem, solutions)
    if options.rescue:
        _rescue(problem, solutions)
    if options.flips:
        _flip_pass(problem, solutions)
    # frames without enough markers have no solution (the solver returns their start)
    solutions.q[solutions.status == Status.TOO_FEW_MARKERS] = float("nan")
    residuals = _residuals(problem, solutions)
    return _result(problem, solutions, residuals, time, subject_names)
