"""Gauss-Newton normal equations without forming the Jacobian.

Marker m's Jacobian column for step k is ``A(x_m) xi_k`` with the screw
``xi_k = (omega_k, v_k)`` (``omega = f' w``, ``v = f' (o x w)`` for a rotation,
``omega = 0``, ``v = f' s w`` for a translation) and ``A(x) = [-[x]x, I]``.  So

    (J^T W J)_{ab} = xi_a^T  Phi(subtree(b))  xi_b,        (J^T W r)_a = xi_a . (sum w x x r, sum w r)

for steps a above-or-beside b on one path, where the 6x6 "marker inertia" of a
marker set is built from ``sum w``, ``c = sum w x`` and ``S = sum w (|x|^2 I - x x^T)``:

    Phi (omega, v) = (S omega + c x v,  W v - c x omega).

Per frame this costs O(M K + K^2) instead of O(M C^2) (IK_SPEED.md, "do not form
J"): subtree moments for every step come from one matrix product with the
constant marker/step incidence, the K x K step block from one batched product,
and steps on different branches are zeroed by a constant mask.  Positions are
taken relative to a per-frame origin (the weighted marker centroid) to keep
float32 well conditioned.  Tensors are laid out component-first ``(3, B, K)``.
"""

from __future__ import annotations

import torch

from ..core.rotations import cross
from ..model.compile import CompiledModel
from ..model.kinematics import Pose
from .structure import IKStructure

__all__ = ["normal_equations", "marker_cost"]


def marker_cost(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``sum_m w_m |x_m - y_m|^2`` with ``w (B, M)`` already normalised -> ``(B,)``."""
    return (w * ((x - y) ** 2).sum(-1)).sum(-1)


def _subset(cm: CompiledModel, st: IKStructure, coords: torch.Tensor | None):
    """Unit tables restricted to the units of ``coords`` (cached per coordinate set)."""
    key = None if coords is None else tuple(coords.tolist())
    cache = st.__dict__.setdefault("_subsets", {})
    if key in cache:
        return cache[key]
    C = cm.n_coords
    idx = torch.arange(C) if coords is None else coords
    pos = torch.full((C,), -1, dtype=torch.long)
    pos[idx] = torch.arange(idx.numel())
    keep = torch.nonzero(pos[st.unit_coord] >= 0).flatten()
    uc = pos[st.unit_coord[keep]]
    # one unit per solved coordinate (no coordinate in two joints): put the units in
    # coordinate order, so H needs no reduction
    direct = uc.numel() == idx.numel() and torch.unique(uc).numel() == uc.numel()
    if direct:
        order = torch.argsort(uc)
        keep, uc = keep[order], uc[order]
    out = (
        st.step_unit[:, keep],
        st.marker_unit[:, keep],
        st.unit_above[keep][:, keep],
        st.unit_related[keep][:, keep],
        None if direct else torch.nn.functional.one_hot(uc, idx.numel()).to(torch.float64),
        pos,
    )
    cache[key] = out
    return out


def normal_equations(
    cm: CompiledModel,
    st: IKStructure,
    ps: Pose,
    y: torch.Tensor,
    w: torch.Tensor,
    drivers: torch.Tensor | None = None,
    coords: torch.Tensor | None = None,
):
    """``H (B, n, n)``, ``g (B, n)`` and the marker cost ``E (B,)`` at pose ``ps``.

    ``y (B, M, 3)`` targets; ``w (B, M)`` weights normalised to sum 1 per frame
    (0 = missing).  ``H = J^T W J``, ``g = J^T W r`` with ``r = x - y`` over the
    coordinates ``coords (n,)`` (default all C; the solver passes the ones free
    somewhere in its batch, so locked finger chains cost nothing);
    ``drivers (B, K)`` maps steps to coordinates when fallbacks are in use.

    Internally component-first (``(3, B, M)``, ``(16, B, M)``, ...): every element-wise
    operation runs over contiguous ``(B, N)`` blocks, the subtree sums are one matrix
    product each, and no concatenation copies the moments.
    """
    xc = ps.xc  # (3, B, M)
    _, B, M = xc.shape
    dt = xc.dtype
    r = xc - y.permute(2, 0, 1)  # (3, B, M)
    E = (w * (r * r).sum(0)).sum(-1)
    z = (w.unsqueeze(0) * xc).sum(-1, keepdim=True)  # weighted centroid (3, B, 1)
    xr = xc - z
    x0, x1, x2 = xr.unbind(0)
    r0, r1, r2 = r.unbind(0)
    # marker features (16, B, M): w, w x, w x_i x_j (6), w x × r, w r
    feat = torch.empty(16, B, M, dtype=dt)
    feat[0] = w
    wx = torch.mul(w.unsqueeze(0), xr, out=feat[1:4])
    wx0, wx1, wx2 = wx.unbind(0)
    torch.mul(wx, xr, out=feat[4:7])
    torch.mul(wx0, x1, out=feat[7])
    torch.mul(wx0, x2, out=feat[8])
    torch.mul(wx1, x2, out=feat[9])
    torch.addcmul(wx1 * r2, wx2, r1, value=-1, out=feat[10])
    torch.addcmul(wx2 * r0, wx0, r2, value=-1, out=feat[11])
    torch.addcmul(wx0 * r1, wx1, r0, value=-1, out=feat[12])
    torch.mul(w.unsqueeze(0), r, out=feat[13:16])
    # screws of every step (6, B, K): omega = f' w (rotations), v = f' (o x w) or f' s w
    assert ps.wc is not None and ps.oc is not None and ps.dv is not None and ps.sk is not None  # twists=True
    wv = ps.wc  # (3, B, K)
    o = ps.oc - z
    K = wv.shape[-1]
    dv = ps.dv.unsqueeze(0)
    rot = cm.step_is_rot
    xi = torch.empty(6, B, K, dtype=dt)
    torch.mul(wv, (dv * rot.to(dt)), out=xi[:3])
    ov = cross(o, wv, dim=0)
    torch.mul(torch.where(rot, ov, wv * ps.sk.unsqueeze(0)), dv, out=xi[3:])
    SU, MU, above, related, UC, pos = _subset(cm, st, coords)
    if drivers is None:
        # static drivers: merge each (joint, coordinate) unit's steps first -- they share a
        # subtree, hence Phi; units are the coordinates when each lives in one joint
        H, g = _blocks(_rows_times(xi, SU.to(dt)), _rows_times(feat, MU.to(dt)), above, related)
        if UC is None:
            return H, g, E
        UC = UC.to(dt)  # (U, n)
        return UC.T @ H @ UC, g @ UC, E
    Hk, gk = _blocks(xi, _rows_times(feat, st.marker_step.to(dt)), st.step_above, st.step_related)
    n = int((pos >= 0).sum())
    col = pos[drivers]  # (B, K): reduced column of each step's driver, -1 if not solved
    S = torch.nn.functional.one_hot(col.clamp_min(0), n).to(dt)
    S = S * ((cm.step_coord >= 0).view(1, -1) & (col >= 0)).to(dt).unsqueeze(-1)
    return S.transpose(1, 2) @ Hk @ S, (gk.unsqueeze(1) @ S).squeeze(1), E


def _rows_times(t: torch.Tensor, A: torch.Tensor) -> torch.Tensor:
    """``t (c, B, N) @ A (N, U)`` as one matrix product -> ``(c, B, U)``."""
    c, B, N = t.shape
    return (t.reshape(c * B, N) @ A).view(c, B, A.shape[1])


def _blocks(xi: torch.Tensor, sub: torch.Tensor, above: torch.Tensor, related: torch.Tensor):
    """Gauss-Newton block and gradient of N screws ``xi (6, B, N)`` with the moments of
    their subtrees ``sub (16, B, N)``: ``P[a, b] = xi_a . Phi(subtree b) xi_b`` taken from
    the deeper side of each related pair, zero across branches -> ``(B, N, N), (B, N)``."""
    dt = xi.dtype
    W = sub[0:1]
    c = sub[1:4]
    s00, s11, s22, s01, s02, s12 = sub[4:10].unbind(0)
    om, v = xi[:3], xi[3:]
    o0, o1, o2 = om.unbind(0)
    tr = s00 + s11 + s22
    # u = Phi xi = (S omega + c x v, W v - c x omega), S omega = tr(XX) omega - XX omega,
    # laid out (B, 6, N) for the product below
    _, B, N = xi.shape
    u = torch.empty(B, 6, N, dtype=dt)
    cv = cross(c, v, dim=0)
    u[:, 0] = tr * o0 - (s00 * o0 + s01 * o1 + s02 * o2) + cv[0]
    u[:, 1] = tr * o1 - (s01 * o0 + s11 * o1 + s12 * o2) + cv[1]
    u[:, 2] = tr * o2 - (s02 * o0 + s12 * o1 + s22 * o2) + cv[2]
    u[:, 3:] = (W * v - cross(c, om, dim=0)).permute(1, 0, 2)
    grad = (om * sub[10:13]).sum(0) + (v * sub[13:16]).sum(0)
    P = xi.permute(1, 2, 0) @ u  # (B, N, 6) @ (B, 6, N)
    # H = P where a is above b, P^T where b is above a, 0 across branches (masks as 0/1)
    lower = related & ~above
    return torch.addcmul(P * above.to(dt), P.transpose(1, 2), lower.to(dt)), grad
