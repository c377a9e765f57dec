"""Closed-form start values: root pose by Kabsch, split into the root joint's angles.

Every frame is initialised on its own (no chain from the previous frame), so
frames can be solved in any order and in parallel:

1. Weighted Kabsch (Kabsch 1976; Umeyama 1991) fits the model's root-cluster
   markers (pelvis) to the observed ones -> target rotation ``R*`` and origin
   of the root segment.  With fewer than three usable cluster markers the
   whole observed marker set is fitted rigidly to the default pose instead.
2. With all root coordinates at 0 the root segment has rotation ``D`` and the
   three root rotation steps have world axes ``n1, n2, n3``; then
   ``R* D^T = R(n1, t1) R(n2, t2) R(n3, t3)`` is a Davenport-angle problem
   (Shuster & Markley 2003, J. Astronaut. Sci. 51:123): ``t2`` from
   ``n1 . M n3``, then ``t1`` and ``t3`` as planar angles.  Of the two ``t2``
   branches the one closer to the coordinates' defaults is kept.
3. The root translations enter linearly: one FK pass at the found angles gives
   the origin and the three world translation axes; a 3x3 solve gives them.

All other coordinates start at their defaults.
"""

from __future__ import annotations

import math

import torch

from ..model.compile import CompiledModel
from ..model.kinematics import pose
from .structure import IKStructure

__all__ = ["kabsch", "initial_guess"]


def _tiny(t: torch.Tensor) -> float:
    """Smallest normal number of ``t``'s dtype (1e-300 would underflow to 0 in float32)."""
    return torch.finfo(t.dtype).tiny


def kabsch(P: torch.Tensor, Y: torch.Tensor, w: torch.Tensor):
    """Weighted rigid fit ``Y ~ R P + t``: ``P, Y (B, N, 3)``, ``w (B, N)`` -> ``R (B,3,3), t (B,3), ok (B,)``.

    ``ok`` is False where fewer than 3 weighted points or a (near) collinear set.
    """
    ws = w.sum(1, keepdim=True).clamp_min(_tiny(w))
    wn = (w / ws).unsqueeze(-1)
    pc = (wn * P).sum(1, keepdim=True)
    yc = (wn * Y).sum(1, keepdim=True)
    Hm = ((P - pc) * wn).transpose(1, 2) @ (Y - yc)  # (B, 3, 3)
    U, S, Vh = torch.linalg.svd(Hm)
    d = torch.sign(torch.linalg.det(Vh.transpose(1, 2) @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    Dm = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    R = Vh.transpose(1, 2) @ Dm @ U.transpose(1, 2)
    t = yc.squeeze(1) - (R @ pc.transpose(1, 2)).squeeze(-1)
    n = (w > 0).sum(1)
    # second singular value of the spread relative to the first: collinear if ~0
    ok = (n >= 3) & (S[:, 1] > 1e-6 * S[:, 0].clamp_min(_tiny(S))) & (S[:, 0] > 1e-12)
    return R, t, ok


def _rot(n: torch.Tensor, t: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` about unit ``n`` by ``t`` (Rodrigues), all batched (..., 3)."""
    c, s = torch.cos(t).unsqueeze(-1), torch.sin(t).unsqueeze(-1)
    return c * v + s * torch.linalg.cross(n, v) + (1 - c) * (n * v).sum(-1, keepdim=True) * n


def _planar_angle(n, a, b):
    """Signed angle rotating ``a`` into ``b`` about ``n`` (components along n removed)."""
    a = a - (a * n).sum(-1, keepdim=True) * n
    b = b - (b * n).sum(-1, keepdim=True) * n
    return torch.atan2((n * torch.linalg.cross(a, b)).sum(-1), (a * b).sum(-1))


def davenport(M: torch.Tensor, n1, n2, n3, prefer: torch.Tensor, lo=None, hi=None):
    """Angles with ``M = R(n1,t1) R(n2,t2) R(n3,t3)``: ``M (B,3,3)``, ``n* (B,3)`` -> ``(B, 3)``.

    Of the two solutions (each wrapped to within pi of ``prefer (B, 3)``), return
    the one with fewer angles outside ``[lo, hi] (3,)``, then the one closer to
    ``prefer``.
    """
    dot = lambda a, b: (a * b).sum(-1)  # noqa: E731
    A = dot(n1, n3) - dot(n2, n3) * dot(n1, n2)
    Bc = dot(n1, torch.linalg.cross(n2, n3))
    T = (n1.unsqueeze(1) @ M @ n3.unsqueeze(-1)).squeeze(-1).squeeze(-1) - dot(n2, n3) * dot(n1, n2)
    rho = torch.sqrt(A * A + Bc * Bc).clamp_min(_tiny(A))
    phi = torch.atan2(Bc, A)
    delta = torch.acos((T / rho).clamp(-1.0, 1.0))
    sols = []
    for t2 in (phi + delta, phi - delta):
        u = _rot(n2, t2, n3)
        t1 = _planar_angle(n1, u, (M @ n3.unsqueeze(-1)).squeeze(-1))
        p = (M.transpose(1, 2) @ n1.unsqueeze(-1)).squeeze(-1)
        s = _rot(n2, -t2, n1)
        t3 = _planar_angle(n3, p, s)
        sols.append(torch.stack([t1, t2, t3], -1))
    wrap = lambda a: torch.remainder(a + math.pi, 2 * math.pi) - math.pi  # noqa: E731
    sols = [wrap(s - prefer) + prefer for s in sols]

    def badness(a):
        out = torch.zeros(a.shape[0], dtype=a.dtype)
        if lo is not None:
            out = out + 100.0 * ((a < lo) | (a > hi)).sum(-1)
        return out + (a - prefer).abs().sum(-1)

    return torch.where((badness(sols[0]) <= badness(sols[1])).unsqueeze(-1), sols[0], sols[1])


def initial_guess(cm: CompiledModel, st: IKStructure, y: torch.Tensor, w: torch.Tensor,
                  scale=None, offsets=None, q_default: torch.Tensor | None = None, *,
                  chains: bool = True):
    """Start values ``q0 (B, C)`` and ``root_ok (B,)`` (cluster markers sufficed).

    With ``chains`` the joints between marker-carrying segments are also started
    in closed form (:mod:`init_chains`); otherwise they start at their defaults.

    ``y (B, M, 3)`` observed targets, ``w (B, M)`` weights (0 = missing).
    """
    B = y.shape[0]
    dt = y.dtype
    q = (cm.coord_default.to(dt).unsqueeze(0).expand(B, -1).clone() if q_default is None
         else q_default.clone())
    if st.root_segment is None:
        return q, torch.zeros(B, dtype=torch.bool)
    rc = st.root_coords
    rot_c, tr_c = rc[:3], rc[3:]
    prefer = q[:, rot_c].clone()
    q0 = q.clone()
    q0[:, rc] = 0.0
    ps = pose(cm, q0, scale, offsets, twists=True)
    s = st.root_segment
    D = ps.seg_R[:, s]
    # model cluster marker positions in the root segment frame
    Pw = ps.x - ps.seg_p[:, s].unsqueeze(1)
    P_local = (D.transpose(1, 2).unsqueeze(1) @ Pw.unsqueeze(-1)).squeeze(-1)  # (B, M, 3)
    mk = st.root_markers
    R_c, t_c, ok = kabsch(P_local[:, mk], y[:, mk], w[:, mk])
    # whole-body rigid fallback: observed markers vs the default pose
    psd = pose(cm, q, scale, offsets)
    R_b, t_b, ok_b = kabsch(psd.x, y, w)
    R_fb = R_b @ psd.seg_R[:, s]
    t_fb = (R_b @ psd.seg_p[:, s].unsqueeze(-1)).squeeze(-1) + t_b
    R_t = torch.where(ok.view(B, 1, 1), R_c, R_fb)
    p_t = torch.where(ok.view(B, 1), t_c, t_fb)
    use = ok | ok_b
    n = ps.w[:, st.root_rot_steps]  # (B, 3, 3) world axes at zero angles
    ang = davenport(R_t @ D.transpose(1, 2), n[:, 0], n[:, 1], n[:, 2], prefer,
                    cm.coord_min[rot_c].to(dt), cm.coord_max[rot_c].to(dt))
    q1 = q0.clone()
    q1[:, rot_c] = ang
    ps1 = pose(cm, q1, scale, offsets, twists=True)
    A = (ps1.w[:, st.root_trans_steps] * ps1.sk[:, st.root_trans_steps].unsqueeze(-1)).transpose(1, 2)
    rhs = p_t - ps1.seg_p[:, s]
    sol = torch.linalg.lstsq(A, rhs.unsqueeze(-1)).solution.squeeze(-1)
    q1[:, tr_c] = sol
    out = torch.where(use.unsqueeze(-1), q1, q)
    if chains:
        from .init_chains import chain_guess, chain_structure

        ci = chain_structure(cm, st.root_segment)
        out = chain_guess(cm, ci, R_t, use, y, w, out, ps, st.root_segment)
    return out, ok
