"""Batched Levenberg-Marquardt marker IK: every frame its own small problem, all at once.

Per frame b minimise over the free coordinates

    E(q) = sum_m w_m |x_m(q) - y_m|^2 / sum_m w_m  +  sum_j u_j (q_j - r_j)^2

(OpenSim's IK cost up to a factor 2: marker term normalised by the observed
weights, coordinate tasks ``u`` not; FORMATS.md §5.6).  Gauss-Newton steps
``(H + lambda diag H) d = -g`` with the structured ``H = J^T W J`` of
:mod:`normal`, Nielsen's damping update (Nielsen 1999, IMM-REP-1999-05), a
per-frame accept/reject rule, projection onto the bounds of clamped
coordinates (coordinates at a bound with the gradient pointing out are held
for that step), and per-frame convergence: converged frames leave the batch.

Structure of :func:`solve_frames`: select the frames with enough markers -> restrict to
the coordinates free somewhere in the batch (:class:`_Columns`) -> linearise at the start
-> iterate :func:`_lm_step` on the live frames (an :class:`_Iterate` and the
:class:`~pipeline.ik.frames.FrameBatch` they solve, both compacted by ``take`` when frames
finish) -> write each finished frame's solution, cost, status and observability.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ..core.rotations import tiny as _tiny
from ..model.compile import CompiledModel
from ..model.kinematics import pose
from .frames import FrameBatch
from .normal import normal_equations
from .status import STATUS_DTYPE, Status
from .structure import IKStructure, ik_structure

__all__ = ["LMOptions", "LMOutput", "solve_frames"]

#: floor of diag(H) in Marquardt's scaled damping ``lam diag(H)``: a coordinate that moves
#: no marker (diag 0) still gets a positive damping term, so the damped matrix stays SPD
_DIAG_FLOOR = 1e-12
#: Nielsen's initial (and reset) factor by which lambda grows on a rejected step
_NU0 = 2.0
#: a coordinate takes part in a null direction of H when its component in a (unit) null
#: eigenvector exceeds this
_NULL_COMPONENT = 1e-3


@dataclass(frozen=True)
class LMOptions:
    """Stopping and damping settings (validated by :class:`pipeline.ik.IKOptions`)."""

    max_iterations: int = 60
    xtol: float = 1e-6  # max |step| in rad/m
    mtol: float = 2e-5  # RMS marker motion of an accepted step (m): sqrt(step' H step)
    ftol: float = 1e-10  # relative cost decrease
    gtol: float = 1e-12  # max |gradient| (normalised cost units)
    lambda0: float = 1e-3
    # damping above this means the step is ~1/lambda of a Gauss-Newton step: no step lowers
    # the cost any more (a frame stuck at a kink or at round-off); the frame stops, status
    # STALLED, with its last iterate
    lambda_max: float = 1e16
    observability: float = 1e-9  # m^2 per rad^2 of mean squared marker motion
    rank_tol: float = 1e-10  # normalised pivot / eigenvalue below which a direction is undetermined
    min_markers: int = 3


@dataclass(frozen=True)
class LMOutput:
    """Per frame: ``q (B, C)``, ``cost (B,)``, ``iterations (B,)``, ``status (B,)`` int8
    (:class:`~pipeline.ik.status.Status`), ``observable (B, C)`` bool: at the solution the
    coordinate moves some observed marker and is not part of a direction the markers leave
    undetermined (rank deficiency)."""

    q: torch.Tensor
    cost: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor
    observable: torch.Tensor


@dataclass(frozen=True)
class _Columns:
    """The ``n`` coordinates solved in this batch (free in some frame): ``ic (n,)`` their
    indices in q; ``tw (n,)`` coordinate-task weights; ``lo, hi (1, n)`` bounds (infinite
    where not clamped); ``eye (n, n)`` the stand-in factor of failed Cholesky rows."""

    ic: torch.Tensor
    tw: torch.Tensor
    lo: torch.Tensor
    hi: torch.Tensor
    eye: torch.Tensor


@dataclass(frozen=True)
class _Iterate:
    """LM state of the ``n`` live frames (rows match the live :class:`FrameBatch`).

    q ``(n, C)``; H ``(n, c, c)``, g ``(n, c)``, E ``(n,)`` the linearisation at q over the
    solved columns; lam, nu ``(n,)`` damping and its growth factor; iterations ``(n,)``
    int32; solve ``(n, c)`` bool columns each frame solves (free and observed or tasked).
    """

    q: torch.Tensor
    H: torch.Tensor
    g: torch.Tensor
    E: torch.Tensor
    lam: torch.Tensor
    nu: torch.Tensor
    iterations: torch.Tensor
    solve: torch.Tensor

    def take(self, idx: torch.Tensor) -> _Iterate:
        return _Iterate(*(getattr(self, f.name)[idx] for f in dataclasses.fields(self)))


def _null_participants(H: torch.Tensor, free: torch.Tensor, tol: float) -> torch.Tensor:
    """``(B, C)`` bool: free coordinates in the (near) null space of ``H`` -- determined only
    jointly with others, not individually (rank deficiency).

    ``H`` is diagonal-normalised over the free coordinates; a Cholesky screens for
    pivots below ``tol`` and only flagged frames pay for an eigendecomposition.
    """
    B, C = free.shape
    out = torch.zeros(B, C, dtype=torch.bool)
    if B == 0:
        return out
    dt = H.dtype
    keep = free.to(dt)
    d = H.diagonal(dim1=1, dim2=2).clamp_min(_tiny(H)).rsqrt() * keep
    Hn = H * d.unsqueeze(1) * d.unsqueeze(2) + torch.diag_embed(1.0 - keep)
    L, info = torch.linalg.cholesky_ex(Hn)
    piv = L.diagonal(dim1=1, dim2=2) ** 2
    bad = (info != 0) | (piv < tol).any(-1)
    if bool(bad.any()):
        idx = torch.nonzero(bad).flatten()
        ev, vec = torch.linalg.eigh(Hn[idx].double())
        small = ev < tol  # (b, C)
        part = (vec.abs() * small.unsqueeze(1)).amax(-1) > _NULL_COMPONENT  # component in a null vector
        out[idx] = part & free[idx]
    return out


def _damped(H: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """``H + lam diag(H)`` for ``H (B, n, n)``, ``lam (B,)`` (Marquardt's scaled damping)."""
    Hd = H.clone()
    dg = Hd.diagonal(dim1=1, dim2=2)
    dg.add_(lam.unsqueeze(1) * dg.clamp_min(_DIAG_FLOOR))
    return Hd


def _damped_step(H: torch.Tensor, gs: torch.Tensor, lam: torch.Tensor, held: torch.Tensor, eye):
    """The damped Gauss-Newton step with the ``held (n, c)`` coordinates fixed: solves
    ``(H_p + lam diag H_p) step = -gs`` where ``H_p`` is ``H (n, c, c)`` with the held rows and
    columns replaced by the identity (``gs`` is already 0 there) -> ``step (n, c)`` (0 where
    the factorisation failed) and ``good (n,)``.  Only frames that hold something pay for
    the projection."""
    Hd = _damped(H, lam)
    rows = held.any(-1)
    if bool(rows.any()):
        r = torch.nonzero(rows).flatten()
        keep = (~held[r]).to(H.dtype)
        Hd[r] = _damped(
            H[r] * keep.unsqueeze(1) * keep.unsqueeze(2) + torch.diag_embed(held[r].to(H.dtype)), lam[r]
        )
    L, info = torch.linalg.cholesky_ex(Hd)
    good = info == 0
    if bool(good.all()):
        return -torch.cholesky_solve(gs.unsqueeze(-1), L).squeeze(-1), good
    L = torch.where(good.view(-1, 1, 1), L, eye)
    step = -torch.cholesky_solve(gs.unsqueeze(-1), L).squeeze(-1)
    return torch.where(good.unsqueeze(-1), step, torch.zeros_like(step)), good


def _bounds(cm: CompiledModel, dtype):
    inf = torch.tensor(float("inf"), dtype=dtype)
    lo = torch.where(cm.coord_clamped, cm.coord_min.to(dtype), -inf)
    hi = torch.where(cm.coord_clamped, cm.coord_max.to(dtype), inf)
    return lo, hi


def _linearise(cm: CompiledModel, st: IKStructure, cols: _Columns, q: torch.Tensor, fb: FrameBatch):
    """``H (B, n, n)``, ``g (B, n)``, ``E (B,)`` at ``q (B, C)`` over the solved columns,
    coordinate tasks included (``fb.weights`` normalised per frame)."""
    ps = pose(cm, q, fb.scale, fb.offsets, fb.drivers, twists=True)
    H, g, E = normal_equations(cm, st, ps, fb.targets, fb.weights, fb.drivers, coords=cols.ic)
    d = (q - fb.task_ref)[:, cols.ic]
    E = E + (cols.tw * d * d).sum(-1)
    g = g + cols.tw * d
    H.diagonal(dim1=1, dim2=2).add_(cols.tw)  # H is fresh: in place
    return H, g, E


def _observable(H: torch.Tensor, solve: torch.Tensor, cols: _Columns, opt: LMOptions) -> torch.Tensor:
    """``(n, c)`` bool at the solution: moves some observed marker, and is not only jointly
    determined (the task weights are taken off the diagonal first)."""
    diag_m = H.diagonal(dim1=1, dim2=2) - cols.tw
    return (diag_m > opt.observability) & ~_null_participants(H, solve, opt.rank_tol)


def _lm_step(
    cm: CompiledModel, st: IKStructure, cols: _Columns, it: _Iterate, fb: FrameBatch, opt: LMOptions
) -> tuple[_Iterate, torch.Tensor]:
    """One damped Gauss-Newton step of every live frame -> the new iterate and ``(n,)``
    bool converged."""
    q, H, g, E, lam, nu = it.q, it.H, it.g, it.E, it.lam, it.nu
    n = q.shape[0]
    dt = q.dtype
    lo_, hi_, eye = cols.lo, cols.hi, cols.eye
    # coordinates held this step: not free, or at a bound with the gradient pushing out
    qr = q[:, cols.ic]
    held = ~it.solve | ((qr <= lo_) & (g > 0)) | ((qr >= hi_) & (g < 0))
    gs = g * (~held).to(dt) if bool(held.any()) else g
    step, good = _damped_step(H, gs, lam, held, eye)
    qtr = torch.minimum(torch.maximum(qr + step, lo_), hi_)
    hit = (qtr != qr + step) & ~held
    rows = hit.any(-1)
    if bool(rows.any()):
        # coordinates that hit a bound stay there; re-solve the others (projected step), only
        # in the frames where some coordinate did
        r = torch.nonzero(rows).flatten()
        dh = torch.where(hit[r], qtr[r] - qr[r], torch.zeros_like(qr[r]))
        held2 = held[r] | hit[r]
        gs2 = (g[r] + (H[r] @ dh.unsqueeze(-1)).squeeze(-1)) * (~held2).to(dt)
        s2, ok2 = _damped_step(H[r], gs2, lam[r], held2, eye)
        q2 = torch.where(ok2.unsqueeze(-1), torch.minimum(torch.maximum(qr[r] + s2 + dh, lo_), hi_), qtr[r])
        qtr = qtr.index_put((r,), q2)
    step = qtr - qr
    qt = q.clone()
    qt[:, cols.ic] = qtr
    # held coordinates have step 0, so H gives the model decrease of the projected step
    quad = (step.unsqueeze(1) @ H @ step.unsqueeze(-1)).view(n)
    pred = -(2.0 * (gs * step).sum(-1) + quad)
    # marker motion the step causes (weighted RMS, m): undetermined directions move no marker
    mstep = torch.sqrt(quad.clamp_min(0))
    small_g = gs.abs().amax(-1) <= opt.gtol
    # converged by the model's own prediction: a descent step below a tolerance is taken
    # without evaluating the trial point (saves the last linearisation of every frame)
    tiny = (
        good
        & (pred >= 0)
        & ((pred <= opt.ftol * E) | small_g | (mstep <= opt.mtol) | (step.abs().amax(-1) <= opt.xtol))
    )
    good = good & (pred > 0)
    ev = ~tiny
    if bool(ev.all()):
        Ht, gt, Et = _linearise(cm, st, cols, qt, fb)
    else:
        Ht, gt = torch.empty_like(H), torch.empty_like(g)
        Et = torch.full_like(E, float("inf"))
        if bool(ev.any()):
            e = torch.nonzero(ev).flatten()
            Ht[e], gt[e], Et[e] = _linearise(cm, st, cols, qt[e], fb.take(e))
    iters = it.iterations + 1
    accept = good & (Et < E)
    rho = (E - Et) / pred.clamp_min(_tiny(pred))
    # Nielsen: shrink lambda by up to 3x on good agreement, double (and more) on rejection
    factor = torch.clamp(1.0 - (2.0 * rho - 1.0) ** 3, min=1.0 / 3.0)
    lam = torch.where(accept, lam * factor, lam * nu)
    nu = torch.where(accept, torch.full_like(nu, _NU0), nu * 2.0)
    dE = E - Et
    conv = tiny | (accept & (dE <= opt.ftol * E))
    q = torch.where((accept | tiny).unsqueeze(-1), qt, q)
    rej = ~accept
    if bool(rej.any()):  # rejections are rare: patch those rows back instead of copying all
        Ht[rej] = H[rej]
        gt[rej] = g[rej]
    E = torch.where(accept, Et, torch.where(tiny, E - pred, E))
    return _Iterate(q, Ht, gt, E, lam, nu, iters, it.solve), conv


def solve_frames(
    cm: CompiledModel,
    frames: FrameBatch,
    q0: torch.Tensor,
    *,
    task_weight: torch.Tensor | None = None,
    options: LMOptions = LMOptions(),
) -> LMOutput:
    """Solve the B independent frames of ``frames`` from ``q0 (B, C)``.

    ``frames``: targets ``(B, M, 3)`` (zeros where missing), weights ``(B, M)`` (0 =
    missing), free ``(B, C)``, coordinate-task references ``(B, C)``, optional scale,
    offsets and drivers (:class:`~pipeline.ik.frames.FrameBatch`); ``task_weight (C,)``
    the coordinate-task weights (default none).
    """
    st = ik_structure(cm)
    B, C = q0.shape
    dt = q0.dtype
    opt = options
    lo, hi = _bounds(cm, dt)
    tw = torch.zeros(C, dtype=dt) if task_weight is None else task_weight.to(dt)
    w = frames.weights
    nobs = (w > 0).sum(1)
    enough = nobs >= opt.min_markers
    wsum = w.sum(1, keepdim=True)
    wn = torch.where(enough.unsqueeze(1), w / wsum.clamp_min(_tiny(w)), torch.zeros_like(w))

    q_out = q0.clone()
    cost_out = torch.full((B,), float("nan"), dtype=dt)
    it_out = torch.zeros(B, dtype=torch.int32)
    status = torch.full((B,), Status.MAX_ITERATIONS, dtype=STATUS_DTYPE)
    status[~enough] = Status.TOO_FEW_MARKERS
    observable = torch.zeros(B, C, dtype=torch.bool)

    alive = torch.nonzero(enough).flatten()
    if alive.numel() == 0:
        return LMOutput(q_out, cost_out, it_out, status, observable)
    # the live frames, weights normalised per frame (the cost's marker term)
    fb = frames.take(alive).replace(weights=wn[alive])
    q = q0[alive].clone()

    # solve only the coordinates free somewhere in this batch (locked finger chains, parts
    # not loaded): H, g and every step below live on these n columns ``ic`` of q
    ic = torch.nonzero(fb.free.any(0)).flatten()
    n_c = ic.numel()
    if n_c == 0:  # nothing to solve: the start is the answer
        ps = pose(cm, q, fb.scale, fb.offsets, fb.drivers)
        d = (ps.x - fb.targets) ** 2
        cost_out[alive] = (fb.weights * d.sum(-1)).sum(-1)
        status[alive] = Status.CONVERGED
        return LMOutput(q_out, cost_out, it_out, status, observable)
    cols = _Columns(ic, tw[ic], lo[ic].unsqueeze(0), hi[ic].unsqueeze(0), torch.eye(n_c, dtype=dt))

    H, g, E = _linearise(cm, st, cols, q, fb)
    # solved per frame: free, and moving some observed marker (or pulled by a task)
    obs = H.diagonal(dim1=1, dim2=2) - cols.tw > opt.observability
    lam = torch.full((alive.numel(),), opt.lambda0, dtype=dt)
    it = _Iterate(
        q=q,
        H=H,
        g=g,
        E=E,
        lam=lam,
        nu=torch.full_like(lam, _NU0),
        iterations=torch.zeros(alive.numel(), dtype=torch.int32),
        solve=fb.free[:, ic] & (obs | (cols.tw > 0)),
    )

    def finish(rows: torch.Tensor, fin: _Iterate, st_: torch.Tensor) -> None:
        q_out[rows] = fin.q
        cost_out[rows] = fin.E
        it_out[rows] = fin.iterations
        status[rows] = st_
        observable[rows.unsqueeze(1), ic] = _observable(fin.H, fin.solve, cols, opt)

    for _ in range(opt.max_iterations):
        it, conv = _lm_step(cm, st, cols, it, fb, opt)
        done = conv | (it.lam > opt.lambda_max)
        if bool(done.any()):
            st_done = torch.where(conv[done], Status.CONVERGED, Status.STALLED).to(STATUS_DTYPE)
            finish(alive[done], it.take(done), st_done)
            k = ~done
            alive = alive[k]
            if alive.numel() == 0:
                break
            it, fb = it.take(k), fb.take(k)
    if alive.numel():  # out of iterations: MAX_ITERATIONS (already set) with the last iterate
        finish(alive, it, status[alive])
    return LMOutput(q_out, cost_out, it_out, status, observable)
