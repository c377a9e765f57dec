"""Outlier-robust marker IK: per-frame residual scale, IRLS weights, rejection, robust rigid fits.

Pure batched maths used by the robust stage of :func:`pipeline.ik.solve_ik`
(``docs/ik.md``, "Robust solve").  Shapes: B frames, M markers; ``r (B, M)`` distances
model -> observed marker (m), ``used (B, M)`` bool the markers that count in a frame
(observed, weight > 0).

Per frame the residual scale ``s`` comes from the frame's own residuals (robust
statistics, Iglewicz & Hoaglin 1993): ``median`` -- ``s = median(r)`` and the threshold
``tau = max(k s, minimum)``; ``mad`` -- ``tau = max(median(r) + k 1.4826 MAD(r), minimum)``;
``s`` is floored (``floor``) so that a frame fitted to a fraction of a millimetre does not
call its worst marker an outlier.  A marker with ``r > tau`` is *rejected* (weight 0 in
that frame).  Before rejecting, an iteratively reweighted least-squares pass (IRLS; Holland
& Welsch 1977) with the weight of a robust loss on ``u = r / (tau / 2)`` pulls the solution
away from the gross errors: Huber ``min(1, 1/u)``, Cauchy ``1 / (1 + u^2)``, Geman-McClure
``1 / (1 + u^2)^2`` (Geman & McClure 1987), or none (rejection only).

:func:`robust_kabsch` is the rigid cluster fit of the closed-form start with up to two
markers left out where one of them sits far from the cluster's fit.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from enum import IntEnum

import torch

from ..core.rotations import kabsch

__all__ = [
    "Reject",
    "sample_faults",
    "LOSSES",
    "SCALES",
    "RobustRule",
    "masked_median",
    "frame_threshold",
    "irls_weights",
    "reject",
    "truncated_cost",
    "robust_kabsch",
]

LOSSES = ("none", "huber", "cauchy", "geman_mcclure")
SCALES = ("median", "mad")
#: 1.4826 MAD estimates the SD of normal data (Iglewicz & Hoaglin 1993)
_MAD_TO_SD = 1.4826
#: the loss's scale is this fraction of the rejection threshold: a marker at the threshold
#: has u = 2 (Cauchy weight 0.2, Geman-McClure 0.04, Huber 0.5)
_LOSS_SCALE = 0.5
#: most markers left out of one rigid cluster fit by :func:`robust_kabsch`
_MAX_DROP = 2
#: a sample repeats the previous one when no coordinate differs by more than this (m): the
#: value an exporter repeats is the same number; a real marker jitters by 0.01-0.5 mm
_REPEAT_TOL = 1e-7
#: a marker repeating its position for this many frames in a row (while the others move) is
#: frozen: a gap filled with its last value, or a marker stuck in the labelling
_FROZEN_FRAMES = 5
#: at the lab origin: every coordinate within this of 0 (m) -- an exporter's "missing"
_ORIGIN_TOL = 1e-9


class Reject(IntEnum):
    """Why a sample (frame x marker) was left out of the solve: the codes of
    ``IKResult.rejected`` (int8), written by their lower-case names."""

    NONE = 0
    RESIDUAL = 1  # beyond the frame's outlier threshold at the robust solution
    FROZEN = 2  # the same position as the frames before, while the other markers moved
    ORIGIN = 3  # exactly at the lab origin (an exporter's placeholder for "missing")
    DUPLICATE = 4  # the same position as another marker in that frame (two labels, one marker)

    @property
    def label(self) -> str:
        return self.name.lower()


def sample_faults(y: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``(F, M)`` int8 :class:`Reject` codes of the samples of one trial that cannot be
    real marker positions, from the data alone: ``y (F, M, 3)``, ``mask (F, M)``.

    FROZEN: the frames after the first of a run of >= ``_FROZEN_FRAMES`` frames in which
    the marker repeats its position while most other observed markers move (a still
    subject, or a repeated frame, moves no marker and flags none).  ORIGIN: exactly at
    (0, 0, 0).  DUPLICATE: both markers of a pair at the same position in a frame (which
    one is right is for the solve to tell: :func:`pipeline.ik.solve_ik` gives the frame
    back the one nearer the model).
    """
    F, M = mask.shape
    out = torch.zeros(F, M, dtype=torch.int8)
    if F == 0 or M == 0:
        return out
    yv = torch.where(mask.unsqueeze(-1), y, torch.zeros((), dtype=y.dtype))
    origin = mask & (yv.abs().amax(-1) <= _ORIGIN_TOL)
    if F > 1:
        both = mask[1:] & mask[:-1] & ~origin[1:] & ~origin[:-1]
        still = both & ((yv[1:] - yv[:-1]).abs().amax(-1) <= _REPEAT_TOL)  # (F-1, M)
        n_both = both.sum(1, keepdim=True)
        others = (still.sum(1, keepdim=True) - still.to(torch.long)) / (n_both - 1).clamp_min(1)
        stale = still & (others < 0.5)  # frame f+1 repeats frame f while the others moved
        out[1:][_long_runs(stale, _FROZEN_FRAMES - 1)] = Reject.FROZEN
    out[origin] = Reject.ORIGIN
    live = mask & ~origin
    if bool(live.any()):
        out[_duplicates(yv, live) & (out == Reject.NONE)] = Reject.DUPLICATE
    return out


def _long_runs(flag: torch.Tensor, n: int) -> torch.Tensor:
    """``(T, M)`` bool: entries of runs of at least ``n`` consecutive True along dim 0."""
    T, M = flag.shape
    col = torch.cat([flag.T, torch.zeros(M, 1, dtype=torch.bool)], 1).reshape(-1)  # runs end per column
    start = col & ~torch.cat([torch.zeros(1, dtype=torch.bool), col[:-1]])
    run_id = torch.cumsum(start.to(torch.long), 0) * col.to(torch.long)
    length = torch.bincount(run_id)[run_id]
    long_ = (col & (length >= n)).reshape(M, T + 1)[:, :T]
    return long_.T


def _duplicates(yv: torch.Tensor, live: torch.Tensor) -> torch.Tensor:
    """``(F, M)`` bool: live markers with exactly the position of another live marker in
    the same frame (positions sorted by x, then y, then z; equal neighbours)."""
    F, M = live.shape
    key = torch.where(live.unsqueeze(-1), yv, torch.full((), float("nan"), dtype=yv.dtype))
    order = torch.arange(M).expand(F, M)
    for c in (2, 1, 0):  # stable sorts: the last key sorted is the first in the order
        order = order.gather(1, torch.sort(key[..., c].gather(1, order), dim=1, stable=True).indices)
    ks = key.gather(1, order.unsqueeze(-1).expand(-1, -1, 3))
    same = (ks[:, 1:] == ks[:, :-1]).all(-1)  # NaN is never equal: missing markers excluded
    dup = torch.zeros(F, M, dtype=torch.bool)
    dup.scatter_(1, order[:, 1:], same)
    dup2 = torch.zeros(F, M, dtype=torch.bool)
    dup2.scatter_(1, order[:, :-1], same)
    return dup | dup2


@dataclass(frozen=True)
class RobustRule:
    """The robust settings of one solve (from :class:`pipeline.ik.IKOptions`), lengths in m.

    loss: IRLS weight (:data:`LOSSES`); scale: ``median`` or ``mad``; floor: smallest scale;
    k: threshold in scales; minimum: smallest threshold; iterations: IRLS passes before
    the rejection; rounds: rejection / re-solve rounds at most.
    """

    loss: str = "geman_mcclure"
    scale: str = "median"
    floor: float = 0.005
    k: float = 6.0
    minimum: float = 0.1
    iterations: int = 2
    rounds: int = 3


def masked_median(v: torch.Tensor, used: torch.Tensor) -> torch.Tensor:
    """``(B,)`` median of ``v (B, M)`` over ``used (B, M)`` (NaN where a row has none).

    The lower median for an even count (``torch.nanmedian``): one outlier among four markers
    does not move it."""
    nan = torch.full((), float("nan"), dtype=v.dtype)
    return torch.nanmedian(torch.where(used, v, nan), dim=1).values


def frame_threshold(r: torch.Tensor, used: torch.Tensor, rule: RobustRule) -> torch.Tensor:
    """``(B,)`` rejection threshold ``tau`` of each frame (m); +inf where no marker is used."""
    med = masked_median(r, used)
    if rule.scale == "median":
        tau = rule.k * med.clamp_min(rule.floor)
    else:
        mad = masked_median((r - med.unsqueeze(1)).abs(), used)
        tau = med + rule.k * (_MAD_TO_SD * mad).clamp_min(rule.floor)
    tau = tau.clamp_min(rule.minimum)
    return torch.where(torch.isfinite(tau), tau, torch.full_like(tau, float("inf")))


def irls_weights(r: torch.Tensor, tau: torch.Tensor, loss: str) -> torch.Tensor:
    """``(B, M)`` IRLS weight factors in (0, 1] of residuals ``r`` with thresholds ``tau (B,)``."""
    u = r / (_LOSS_SCALE * tau.unsqueeze(1))
    if loss == "huber":
        return torch.where(u <= 1, torch.ones_like(u), 1.0 / u.clamp_min(1.0))
    if loss == "cauchy":
        return 1.0 / (1.0 + u * u)
    if loss == "geman_mcclure":
        return 1.0 / (1.0 + u * u) ** 2
    return torch.ones_like(u)


def reject(r: torch.Tensor, used: torch.Tensor, tau: torch.Tensor, keep: int) -> torch.Tensor:
    """``(B, M)`` bool: used markers with ``r > tau``, the largest first, leaving at least
    ``keep`` used markers in each frame (and never more than half of them rejected)."""
    over = used & (r > tau.unsqueeze(1))
    if not bool(over.any()):
        return over
    n_used = used.sum(1)
    allowed = torch.minimum(n_used - keep, n_used // 2).clamp_min(0)  # (B,)
    # rank of each marker among the used ones by residual, largest first
    key = torch.where(used, r, torch.full_like(r, -1.0))
    order = key.argsort(dim=1, descending=True)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(r.shape[1]).expand_as(order))
    return over & (rank < allowed.unsqueeze(1))


def truncated_cost(r: torch.Tensor, w: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``(B,)`` ``sum_m w_m min(r_m, tau)^2 / sum_m w_m``: the cost rejection at ``tau``
    minimises, comparable between solutions that reject different markers."""
    t = torch.minimum(r, tau.unsqueeze(1))
    return (w * t * t).sum(1) / w.sum(1).clamp_min(torch.finfo(w.dtype).tiny)


def _fit_residuals(P, Y, R, t):
    return ((R.unsqueeze(1) @ P.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(1) - Y).norm(dim=-1)


def robust_kabsch(P: torch.Tensor, Y: torch.Tensor, w: torch.Tensor, tol: float):
    """Rigid fit ``Y ~ R P + t`` (:func:`~pipeline.core.rotations.kabsch`) that leaves out
    up to two markers when the fit of all leaves one further than ``tol`` (m) from its
    observation.  ``P, Y (B, N, 3)``, ``w (B, N)`` -> ``R (B, 3, 3)``, ``t (B, 3)``,
    ``ok (B,)``, ``dropped (B, N)`` bool.

    Of every subset with one (then two) markers left out, at least three left, the one
    whose worst kept marker fits best wins -- if it fits within ``tol``.  A cluster that no
    such subset fits within ``tol`` (three markers, one of them far off) comes back with
    ``ok`` False, so the caller uses its fallback (the whole-body fit for the root, the
    joint centre as one more point for other clusters).  Frames whose full fit is within
    ``tol`` pay nothing more.
    """
    R, t, ok = kabsch(P, Y, w)
    B, N = w.shape
    dropped = torch.zeros(B, N, dtype=torch.bool)
    used = w > 0
    r = torch.where(used, _fit_residuals(P, Y, R, t), torch.zeros((), dtype=P.dtype))
    far = ok & (r.amax(1) > tol)
    todo = far & (used.sum(1) >= 4)
    for d in range(1, _MAX_DROP + 1):
        if not bool(todo.any()) or N - d < 3:
            break
        idx = torch.nonzero(todo).flatten()
        subsets = torch.tensor(list(itertools.combinations(range(N), d)), dtype=torch.long)  # (H, d)
        H = subsets.shape[0]
        drop = torch.zeros(H, N, dtype=torch.bool)
        drop[torch.arange(H).unsqueeze(1), subsets] = True
        wi = w[idx].unsqueeze(1) * (~drop).to(w.dtype)  # (n, H, N)
        n, dt = idx.numel(), P.dtype
        Pi = P[idx].unsqueeze(1).expand(n, H, N, 3).reshape(n * H, N, 3)
        Yi = Y[idx].unsqueeze(1).expand(n, H, N, 3).reshape(n * H, N, 3)
        Rh, th, okh = kabsch(Pi, Yi, wi.reshape(n * H, N))
        rh = _fit_residuals(Pi, Yi, Rh, th).reshape(n, H, N)
        kept = wi > 0
        # a subset counts only if it drops observed markers and keeps >= 3
        valid = okh.reshape(n, H) & (drop & used[idx].unsqueeze(1)).sum(-1).eq(d) & (kept.sum(-1) >= 3)
        worst = torch.where(kept, rh, torch.zeros((), dtype=dt)).amax(-1)
        worst = torch.where(valid, worst, torch.full_like(worst, float("inf")))
        best = worst.argmin(1)  # (n,)
        good = worst.gather(1, best.unsqueeze(1)).squeeze(1) <= tol
        if bool(good.any()):
            gi, gb = idx[good], best[good]
            pick = torch.arange(n)[good] * H + gb
            R, t = R.clone(), t.clone()
            R[gi], t[gi] = Rh[pick], th[pick]
            dropped[gi] = drop[gb] & used[gi]
            todo[gi] = False
            far[gi] = False
    return R, t, ok & ~far, dropped


# ------------------------------------------------------------------- label swaps

_SIDE_WORDS = (("right", "left"), ("Right", "Left"), ("RIGHT", "LEFT"))


def mirror_name(name: str) -> str | None:
    """The other side's spelling of a sided marker name, or None: a leading ``R``/``L``
    (``RASI``, ``R.ASIS``, ``r_knee``), a leading ``Right``/``Left``, or a trailing
    ``_r``/``_l`` (any separator, either case).  Only the first rule that applies is used."""
    for a, b in _SIDE_WORDS:
        for x, y in ((a, b), (b, a)):
            if name.startswith(x):
                return y + name[len(x) :]
    if len(name) >= 2:
        head, nxt = name[0], name[1]
        swap = {"R": "L", "L": "R", "r": "l", "l": "r"}
        # a side letter followed by a separator, a digit or (for upper case) a capital
        if head in swap and (not nxt.isalpha() or (head.isupper() and nxt.isupper())):
            return swap[head] + name[1:]
        tail, prev = name[-1], name[-2]
        if tail in swap and not prev.isalnum():
            return name[:-1] + swap[tail]
    return None


def swap_pairs(names, segments) -> torch.Tensor:
    """``(P, 2)`` long candidate label swaps among markers ``names`` on ``segments`` (ids):
    left/right counterparts (:func:`mirror_name`) and every pair of markers of one segment."""
    index = {n: i for i, n in enumerate(names)}
    pairs: set[tuple[int, int]] = set()
    for i, n in enumerate(names):
        m = mirror_name(n)
        j = index.get(m) if m is not None else None
        if j is not None and j != i:
            pairs.add((min(i, j), max(i, j)))
    by_seg: dict[int, list[int]] = {}
    for i, s in enumerate(segments):
        by_seg.setdefault(int(s), []).append(i)
    for members in by_seg.values():
        pairs.update(itertools.combinations(members, 2))
    if not pairs:
        return torch.zeros(0, 2, dtype=torch.long)
    return torch.tensor(sorted(pairs), dtype=torch.long)


def swap_gain(x: torch.Tensor, y: torch.Tensor, used: torch.Tensor, pairs: torch.Tensor, tau: torch.Tensor):
    """For every frame and candidate pair (a, b): the residuals ``(n, P, 2)`` as labelled
    and ``(n, P, 2)`` with the two labels exchanged, at model positions ``x (n, M, 3)`` and
    targets ``y (n, M, 3)``; pairs not both ``used (n, M)`` get +inf as exchanged residuals.
    ``tau (n,)`` caps both (truncated cost)."""
    a, b = pairs[:, 0], pairs[:, 1]
    r_ab = torch.stack([(x[:, a] - y[:, a]).norm(dim=-1), (x[:, b] - y[:, b]).norm(dim=-1)], -1)
    r_ba = torch.stack([(x[:, a] - y[:, b]).norm(dim=-1), (x[:, b] - y[:, a]).norm(dim=-1)], -1)
    both = (used[:, a] & used[:, b]).unsqueeze(-1)
    r_ba = torch.where(both, r_ba, torch.full_like(r_ba, float("inf")))
    t = tau.view(-1, 1, 1)
    return torch.minimum(r_ab, t), torch.minimum(r_ba, t)
