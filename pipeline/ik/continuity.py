"""Continuity of joint angles along a trial: wrap-around, jumps between frames, branches.

Pure functions used by the flip stage of :func:`pipeline.ik.solve_ik` (``docs/ik.md``,
"Flips and wrap-around").  Shapes: F frames of one trial, C coordinates.

* A rotational coordinate is *periodic* when every step it drives is a rotation by
  ``+-q + c`` (a Linear function of slope +-1): ``q`` and ``q + 2 pi`` give the same pose.
  :func:`unwrap` moves such coordinates by whole turns so that consecutive frames differ
  by at most half a turn (and the first solved frame lies in ``(-pi, pi]``), within the
  coordinate's range when it is clamped.
* :func:`jumps` is the largest change of a free rotational coordinate between
  consecutive frames (after unwrapping): a solution that flips to another branch (a 180 deg
  segment flip, the other Euler-angle triple of a three-axis joint) shows as a spike.
* :func:`branch_penalty` orders solutions of (nearly) equal cost: first by how far their
  coordinates lie outside their ranges, then by their distance from the defaults.
"""

from __future__ import annotations

import math

import torch

from ..model.compile import CompiledModel
from ..model.spec import Linear

__all__ = ["periodic_coordinates", "wrap_angle", "unwrap", "jumps", "branch_penalty"]

_TWO_PI = 2.0 * math.pi


def periodic_coordinates(cm: CompiledModel) -> torch.Tensor:
    """``(C,)`` bool: rotational coordinates whose every step is a rotation by ``+-q + c``."""
    model = cm.model
    steps = [t for j in model.joints for t in j.transforms]
    C = cm.n_coords
    ok = torch.tensor([c.kind == "rotational" for c in model.coordinates], dtype=torch.bool)
    seen = torch.zeros(C, dtype=torch.bool)
    for k, c in enumerate(cm.step_coord.tolist()):
        if c < 0:
            continue
        t = steps[k]
        seen[c] = True
        if (
            t.kind != "rotation"
            or not isinstance(t.function, Linear)
            or abs(abs(t.function.slope) - 1.0) > 1e-12
        ):
            ok[c] = False
    return ok & seen


def wrap_angle(d: torch.Tensor) -> torch.Tensor:
    """``d`` wrapped into ``[-pi, pi)`` (same shape)."""
    return torch.remainder(d + math.pi, _TWO_PI) - math.pi


def unwrap(q: torch.Tensor, periodic: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """``q (F, C)`` (NaN rows = unsolved, skipped) with periodic coordinates moved by whole
    turns: the first solved frame into ``(-pi, pi]``, every later one to within half a turn
    of the previous solved frame -- where the moved value stays inside ``[lo, hi] (C,)``."""
    out = q.clone()
    rows = torch.nonzero(torch.isfinite(q).all(-1)).flatten().tolist()
    if not rows or not bool(periodic.any()):
        return out
    cols = torch.nonzero(periodic).flatten()
    lo_c, hi_c = lo[cols], hi[cols]

    def move(v: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        turns = torch.round((ref - v) / _TWO_PI)
        cand = v + turns * _TWO_PI
        return torch.where((cand >= lo_c) & (cand <= hi_c), cand, v)

    first = out[rows[0], cols]
    out[rows[0], cols] = move(first, torch.zeros_like(first))
    for a, b in zip(rows[:-1], rows[1:]):
        out[b, cols] = move(out[b, cols], out[a, cols])
    return out


def jumps(q: torch.Tensor, rotational: torch.Tensor) -> torch.Tensor:
    """``(F,)`` largest change of a rotational coordinate from the previous frame (rad; 0
    for the first frame and where either frame is unsolved)."""
    d = (q[1:] - q[:-1])[:, rotational].abs()
    d = torch.nan_to_num(d, nan=0.0)
    out = torch.zeros(q.shape[0], dtype=q.dtype)
    if d.numel():
        out[1:] = d.amax(-1)
    return out


def branch_penalty(
    q: torch.Tensor, cols: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor, default: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(outside, distance)``, each ``(B,)``: summed range violation and summed (wrapped)
    distance from the defaults over the coordinates ``cols`` (``(C,)`` or ``(B, C)`` bool:
    the rotational ones, observable in the frame) of ``q (B, C)`` (rad)."""
    zero = torch.zeros((), dtype=q.dtype)
    out = (lo - q).clamp_min(0) + (q - hi).clamp_min(0)
    dist = wrap_angle(q - default).abs()
    cols = cols.expand_as(q)
    return torch.where(cols, out, zero).sum(-1), torch.where(cols, dist, zero).sum(-1)
