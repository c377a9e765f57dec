"""Gauss-Newton normal equations without forming the Jacobian.

Marker m's Jacobian column for step k is ``A(x_m) xi_k`` with the screw
``xi_k = (omega_k, v_k)`` (``omega = f' w``, ``v = f' (o x w)`` for a rotation,
``omega = 0``, ``v = f' s w`` for a translation) and ``A(x) = [-[x]x, I]``.  So

    (J^T W J)_{ab} = xi_a^T  Phi(subtree(b))  xi_b,        (J^T W r)_a = xi_a . (sum w x x r, sum w r)

for steps a above-or-beside b on one path, where the 6x6 "marker inertia" of a
marker set is built from ``sum w``, ``c = sum w x`` and ``S = sum w (|x|^2 I - x x^T)``:

    Phi (omega, v) = (S omega + c x v,  W v - c x omega).

Per frame this costs O(M + pairs) instead of O(M C^2) (IK_SPEED.md, "do not form
J").  Positions are taken relative to a per-frame origin (the weighted marker
centroid) to keep float32 well conditioned.
"""

from __future__ import annotations

import torch

from ..model.compile import CompiledModel
from ..model.kinematics import Pose
from .structure import IKStructure

__all__ = ["normal_equations", "marker_cost"]


def marker_cost(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``sum_m w_m |x_m - y_m|^2`` with ``w (B, M)`` already normalised -> ``(B,)``."""
    return (w * ((x - y) ** 2).sum(-1)).sum(-1)


def normal_equations(cm: CompiledModel, st: IKStructure, ps: Pose, y: torch.Tensor,
                     w: torch.Tensor, drivers: torch.Tensor | None = None):
    """``H (B, C, C)``, ``g (B, C)`` and the marker cost ``E (B,)`` at pose ``ps``.

    ``y (B, M, 3)`` targets; ``w (B, M)`` weights normalised to sum 1 per frame
    (0 = missing).  ``H = J^T W J``, ``g = J^T W r`` with ``r = x - y``;
    ``drivers (B, K)`` maps steps to coordinates when fallbacks are in use.
    """
    x = ps.x
    B, M, _ = x.shape
    C = cm.n_coords
    z = (w.unsqueeze(-1) * x).sum(1, keepdim=True)  # weighted centroid (B, 1, 3)
    xr = x - z
    r = x - y
    # per-marker moments -> per-joint subtree sums
    wx = w.unsqueeze(-1) * xr
    xx = wx.unsqueeze(-1) * xr.unsqueeze(-2)  # (B, M, 3, 3)
    feat = torch.cat([w.unsqueeze(-1), wx, xx.reshape(B, M, 9),
                      torch.linalg.cross(wx, r), w.unsqueeze(-1) * r], dim=-1)  # (B, M, 19)
    sub = torch.einsum("bmd,mj->bjd", feat, st.marker_joint.to(x.dtype))  # (B, J, 19)
    subk = sub[:, cm.step_joint]  # (B, K, 19)
    Wk = subk[..., 0:1]
    ck = subk[..., 1:4]
    XX = subk[..., 4:13].reshape(B, -1, 3, 3)
    Tk = subk[..., 13:16]
    Rk = subk[..., 16:19]
    # screws of every step
    o = ps.o - z
    rot = cm.step_is_rot.unsqueeze(-1)
    dv = ps.dv.unsqueeze(-1)
    om = torch.where(rot, ps.w * dv, torch.zeros_like(ps.w))
    v = torch.where(rot, torch.linalg.cross(o, ps.w), ps.w * ps.sk.unsqueeze(-1)) * dv
    # u = Phi_subtree(k) xi_k
    tr = XX.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True)
    Som = tr * om - (XX @ om.unsqueeze(-1)).squeeze(-1)
    u_om = Som + torch.linalg.cross(ck, v)
    u_v = Wk * v - torch.linalg.cross(ck, om)
    grad_k = (om * Tk).sum(-1) + (v * Rk).sum(-1)  # (B, K)
    a, b = st.pair_a, st.pair_b
    h = (om[:, a] * u_om[:, b]).sum(-1) + (v[:, a] * u_v[:, b]).sum(-1)  # (B, P)
    if drivers is None:
        ca = cm.step_coord[a].unsqueeze(0).expand(B, -1)
        cb = cm.step_coord[b].unsqueeze(0).expand(B, -1)
        ck_ = cm.step_coord.clamp_min(0).unsqueeze(0).expand(B, -1)
    else:
        ca, cb, ck_ = drivers[:, a], drivers[:, b], drivers
    off = (a != b).unsqueeze(0).expand(B, -1)
    H = torch.zeros(B, C * C, dtype=x.dtype)
    H.scatter_add_(1, ca * C + cb, h)
    H.scatter_add_(1, cb * C + ca, torch.where(off, h, torch.zeros_like(h)))
    g = torch.zeros(B, C, dtype=x.dtype)
    has = (cm.step_coord >= 0).unsqueeze(0)
    g.scatter_add_(1, ck_, torch.where(has, grad_k, torch.zeros_like(grad_k)))
    E = marker_cost(x, y, w)
    return H.reshape(B, C, C), g, E
