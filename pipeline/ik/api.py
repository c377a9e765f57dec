"""``solve_ik``: marker IK for S subjects x F frames as one batch of S*F frames.

:func:`solve_ik` is a list of stages over the B = S x F rows (``docs/ik.md``):

1. :func:`_prepare` -- validate the inputs and resolve everything per subject once
   (weights, free coordinates, fallback drivers, coordinate tasks, chunk size) into an
   :class:`_IKProblem`; its ``frame_batch(idx)`` gathers any set of rows as a
   :class:`~pipeline.ik.frames.FrameBatch` (zero-filled targets, per-frame weights).
2. :func:`_cold_pass` -- every real frame from its closed-form start (:func:`initial_guess`).
3. :func:`_warm_pass` (``warm_start``) -- again from the previous frame's solution.
4. :func:`_rescue` (``rescue``) -- frames far worse than their trial, from the
   neighbours' solutions and from the anatomical zero pose.
5. :func:`_residuals` -- per-marker distances at the solutions.
6. :func:`_result` -- the :class:`IKResult` (S, F, ...) with its warnings.

Passes 3 and 4 keep a new solution only where it beats the current one
(:meth:`_Solutions.keep_better`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import torch

from ..core.errors import ConfigError, SolverError
from ..model.compile import CompiledModel, compile_model
from ..model.kinematics import fk
from ..model.spec import Model
from .frames import FrameBatch
from .init import initial_guess
from .options import IKOptions
from .result import IKResult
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

    def frame_batch(self, idx: torch.Tensor) -> FrameBatch:
        """Rows ``idx (n,)`` as solver input: targets zero-filled where missing, weights
        ``(n, M)`` the subject's marker weights times observed."""
        dt = self.dtype
        sb = self.subject[idx]
        mk = self.mask[idx]
        return FrameBatch(
            targets=torch.where(mk.unsqueeze(-1), self.targets[idx].to(dt), torch.zeros((), dtype=dt)),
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
    )


# ---------------------------------------------------------------------------------------
# the solutions the passes improve


@dataclass(frozen=True, eq=False)
class _Solutions:
    """Best solution so far of every row, updated in place by the passes: q ``(B, C)`` (NaN
    until solved), cost ``(B,)``, iterations ``(B,)`` int32 (summed over the passes that
    won), status ``(B,)`` int8, unobservable ``(B, C)``, disagreement ``(B,)`` bool."""

    q: torch.Tensor
    cost: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor
    unobservable: torch.Tensor
    disagreement: torch.Tensor

    @staticmethod
    def empty(p: _IKProblem) -> _Solutions:
        B, C, dt = p.B, p.cm.n_coords, p.dtype
        return _Solutions(
            q=torch.full((B, C), float("nan"), dtype=dt),
            cost=torch.full((B,), float("nan"), dtype=dt),
            iterations=torch.zeros(B, dtype=torch.int32),
            status=torch.full((B,), Status.PADDING, dtype=STATUS_DTYPE),
            unobservable=torch.zeros(B, C, dtype=torch.bool),
            disagreement=torch.zeros(B, dtype=torch.bool),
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


def _solve(p: _IKProblem, fb: FrameBatch, q0: torch.Tensor) -> LMOutput:
    return solve_frames(p.cm, fb, q0, task_weight=p.task_weight, options=p.lm)


def _cold_start(p: _IKProblem, fb: FrameBatch) -> torch.Tensor:
    """Closed-form start (root Kabsch + chains); the zero-pose FK runs once per subject."""
    q0, _ = initial_guess(p.cm, p.st, fb.targets, fb.weights, p.scale, p.offsets, subject_index=fb.subject)
    return q0


def _zero_start(p: _IKProblem, fb: FrameBatch) -> torch.Tensor:
    """Root from Kabsch, every other free coordinate at its anatomical zero (within range)."""
    q0, _ = initial_guess(
        p.cm, p.st, fb.targets, fb.weights, p.scale, p.offsets, chains=False, subject_index=fb.subject
    )
    z = torch.clamp(torch.zeros_like(q0), p.lo, p.hi)
    keep = torch.zeros(p.cm.n_coords, dtype=torch.bool)
    keep[p.st.root_coords] = True
    return torch.where(keep | ~fb.free, q0, z)


# ---------------------------------------------------------------------------------------
# stages 2-4: the passes


def _cold_pass(p: _IKProblem, progress) -> _Solutions:
    """Every real frame from its closed-form start."""
    sol = _Solutions.empty(p)
    rows = p.real_rows
    done = 0
    for _, idx in p.chunks(rows):
        fb = p.frame_batch(idx)
        sol.store(p, idx, _solve(p, fb, _cold_start(p, fb)))
        done += idx.numel()
        if progress is not None:
            progress(done, rows.numel())
    return sol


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
            sol.keep_better(p, sel, _solve(p, p.frame_batch(sel), qs[ok]), flag=True)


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
    sus = torch.nonzero(solved & (fit > thr) | (sol.status == Status.MAX_ITERATIONS)).flatten()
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
                sol.keep_better(p, sel, _solve(p, p.frame_batch(sel), sol.q[nbc[ok]]), flag=True)
        fb = p.frame_batch(idx)
        sol.keep_better(p, idx, _solve(p, fb, _zero_start(p, fb)), flag=True)


# ---------------------------------------------------------------------------------------
# stages 5-6: residuals and the result


def _residuals(p: _IKProblem, sol: _Solutions) -> torch.Tensor:
    """``(B, M)`` distance model -> observed marker at the solutions (m); NaN where the
    marker has no weight in that frame or the frame has no solution."""
    ok = torch.isfinite(sol.q).all(-1)
    resid = torch.full((p.B, p.cm.n_markers), float("nan"), dtype=p.dtype)
    if bool(ok.any()):
        for _, idx in p.chunks(torch.nonzero(ok).flatten()):
            fb = p.frame_batch(idx)
            x = fk(p.cm, sol.q[idx], fb.scale, fb.offsets, segments=False).markers
            d = (x - fb.targets).norm(dim=-1)
            resid[idx] = torch.where(fb.weights > 0, d, torch.full_like(d, float("nan")))
    return resid


def _frame_errors(resid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """RMS and max ``(B,)`` over the finite entries of ``resid (B, M)`` (NaN if none)."""
    B = resid.shape[0]
    obs = torch.isfinite(resid)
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
    for w_ in warnings:
        log.warning(w_)
    return tuple(warnings)


def _result(p: _IKProblem, sol: _Solutions, resid: torch.Tensor, time, subject_names) -> IKResult:
    S, F, dt = p.S, p.F, p.dtype
    C, M = p.cm.n_coords, p.cm.n_markers
    m = p.cm.model
    rms, mx = _frame_errors(resid)
    if time is None:
        time = torch.where(
            p.real,
            torch.arange(F, dtype=dt).unsqueeze(0).expand(S, -1),
            torch.full((S, F), float("nan"), dtype=dt),
        )
    names = tuple(subject_names) if subject_names is not None else tuple(f"subject{s}" for s in range(S))
    return IKResult(
        coordinates=sol.q.reshape(S, F, C),
        residuals=resid.reshape(S, F, M),
        rms=rms.reshape(S, F),
        max_error=mx.reshape(S, F),
        cost=sol.cost.reshape(S, F),
        iterations=sol.iterations.reshape(S, F),
        status=sol.status.reshape(S, F),
        unobservable=sol.unobservable.reshape(S, F, C),
        init_disagreement=sol.disagreement.reshape(S, F),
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
    if options.warm_start:
        _warm_pass(problem, solutions)
    if options.rescue:
        _rescue(problem, solutions)
    # frames without enough markers have no solution (the solver returns their start)
    solutions.q[solutions.status == Status.TOO_FEW_MARKERS] = float("nan")
    residuals = _residuals(problem, solutions)
    return _result(problem, solutions, residuals, time, subject_names)
