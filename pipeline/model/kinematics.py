"""Batched forward kinematics and analytic marker Jacobians (torch).

For joint j with steps ``T_1 .. T_n`` (spec.py) the local transform is

    X_j(q) = P_j * T_1(v_1) * ... * T_n(v_n) * C_j^{-1},   v_k = f_k(q_{c(k)})

and world poses compose down the tree.  The marker Jacobian uses the screw
of each step: with ``w_k`` the step's axis in ground and ``o_k`` the origin
of the frame it acts in,

    d x_m / d q_c = sum_{k : c(k) = c, m below k}  f_k'(q_c) * ( w_k x (x_m - o_k)   rotation
                                                                 s_k w_k            translation )

where ``s_k`` is the step's scale factor (``|axis| . s_parent``, 1 for DOFs).
Both are checked against autograd in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch

from .compile import CompiledModel, compile_model
from .spec import Model

__all__ = ["FKResult", "Pose", "fk", "pose", "marker_jacobian"]

#: frames per internal chunk for large batches (bounds temporaries, not the output)
DEFAULT_CHUNK = 16384


@dataclass(frozen=True)
class FKResult:
    """Output of :func:`fk`.

    rotations ``(B, Nseg, 3, 3)`` and positions ``(B, Nseg, 3)`` of every segment
    frame in ground (``model.segments`` order); markers ``(B, M, 3)``
    (``model.markers`` order); jacobian ``(B, M, 3, C)`` when requested.
    """

    rotations: torch.Tensor | None
    positions: torch.Tensor | None
    markers: torch.Tensor
    jacobian: torch.Tensor | None = None

    @property
    def segments(self) -> torch.Tensor:
        """``(B, Nseg, 4, 4)`` homogeneous transforms ground <- segment."""
        if self.rotations is None:
            raise ValueError("segment poses were not requested (segments=False)")
        B, N = self.rotations.shape[:2]
        T = torch.zeros(B, N, 4, 4, dtype=self.rotations.dtype)
        assert self.positions is not None  # requested together with the rotations
        T[..., :3, :3] = self.rotations
        T[..., :3, 3] = self.positions
        T[..., 3, 3] = 1.0
        return T


def _as_compiled(model: Model | CompiledModel, dtype: torch.dtype) -> CompiledModel:
    cm = model if isinstance(model, CompiledModel) else compile_model(model)
    return cm.to(dtype)


def _step_values(cm: CompiledModel, q: torch.Tensor, drivers: torch.Tensor | None):
    """Values and derivatives of every step: ``q (B, C)`` -> ``v, dv (B, K)``."""
    if drivers is None:
        qk = q[:, cm.step_coord.clamp_min(0)]
    else:
        qk = torch.gather(q, 1, drivers)
    return cm.step_functions(qk)


@dataclass(frozen=True)
class Pose:
    """Everything one FK pass computes (internal; the IK solver reuses it).

    Segment frames are kept as computed, batch-last in the compiled level order
    (``frames_R (3, 3, Nseg, B)``, ``frames_p (3, Nseg, B)``, ``seg_pos (Nseg,)`` = position of
    each model segment); ``lev_R (B, Nseg, 3, 3)`` / ``lev_p (B, Nseg, 3)`` are their
    batch-first copies (made on first use), ``seg_R`` / ``seg_p`` in model order, ``frame(s)``
    one segment (a view).  Markers ``xc (3, B, M)``; with ``twists``: ``wc (3, B, K)`` world
    axis and ``oc (3, B, K)`` world origin of the frame each step acts in, ``dv (B, K)`` step
    derivatives ``f'``, ``sk (B, K)`` translation scale factors.  The component-first
    layout is the one the normal equations read; ``x (B, M, 3)``, ``w``, ``o (B, K, 3)`` are
    views of it.
    """

    frames_R: torch.Tensor
    frames_p: torch.Tensor
    seg_pos: torch.Tensor
    xc: torch.Tensor
    wc: torch.Tensor | None = None
    oc: torch.Tensor | None = None
    dv: torch.Tensor | None = None
    sk: torch.Tensor | None = None

    @property
    def x(self) -> torch.Tensor:
        return self.xc.permute(1, 2, 0)

    @property
    def w(self) -> torch.Tensor | None:
        return None if self.wc is None else self.wc.permute(1, 2, 0)

    @property
    def o(self) -> torch.Tensor | None:
        return None if self.oc is None else self.oc.permute(1, 2, 0)

    @cached_property
    def lev_R(self) -> torch.Tensor:
        return self.frames_R.permute(3, 2, 0, 1).contiguous()

    @cached_property
    def lev_p(self) -> torch.Tensor:
        return self.frames_p.permute(2, 1, 0).contiguous()

    @property
    def seg_R(self) -> torch.Tensor:
        return self.lev_R[:, self.seg_pos]

    @property
    def seg_p(self) -> torch.Tensor:
        return self.lev_p[:, self.seg_pos]

    def frame(self, segment: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(R (B, 3, 3), p (B, 3))`` of one model segment (views)."""
        i = int(self.seg_pos[segment])
        return self.frames_R[:, :, i].permute(2, 0, 1), self.frames_p[:, i].T


def pose(cm: CompiledModel, q, scale=None, offsets=None, drivers=None, *, twists: bool = False) -> Pose:
    """One FK pass over ``q (B, C)`` with per-frame ``scale (B, Nseg, 3)`` / ``offsets (B, M, 3)``."""
    return _fk_chunk(cm, q, scale, offsets, drivers, twists)


# The hot loop works "batch-last": a rotation is ``(3, 3, n, B)``, a vector ``(3, n, B)``, so
# every 3x3 product is three fused multiply-adds over contiguous runs of the batch
# (``_mm``, ``_mv``).  Batched ``bmm`` on 3x3 matrices, or element-wise products in the
# batch-first layout, were 4-9x slower (measured at 10^4-10^5 matrices, one thread).


def _mm(A: torch.Tensor, Bm: torch.Tensor) -> torch.Tensor:
    """``A @ B`` for batch-last 3x3 matrices ``(3, 3, ...)`` (broadcasting over ``...``)."""
    C = A[:, 0:1] * Bm[0:1]
    C = C.addcmul(A[:, 1:2], Bm[1:2])
    return C.addcmul(A[:, 2:3], Bm[2:3])


def _mv(A: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``A @ v`` for batch-last ``A (3, 3, ...)``, ``v (3, ...)`` -> ``(3, ...)``."""
    out = A[:, 0] * v[0:1]
    out = out.addcmul(A[:, 1], v[1:2])
    return out.addcmul(A[:, 2], v[2:3])


def _bl_constants(cm: CompiledModel):
    """Model constants in the batch-last layout (cached on the compiled model)."""
    cached = cm.__dict__.get("_bl_constants")
    if cached is not None:
        return cached
    so = cm.slot_order

    def m3(t):  # (N, 3, 3) -> (3, 3, N, 1)
        return t.permute(1, 2, 0).unsqueeze(-1).contiguous()

    out = {
        "aat": m3(cm.step_aat[so]),
        "perp": m3(cm.step_perp[so]),
        "skew": m3(cm.step_skew[so]),
        "axis": cm.step_axis[so].T.unsqueeze(-1).contiguous(),  # (3, K, 1)
        "parent_R": m3(cm.parent_R[cm.jorder]),
        "child_RT": m3(cm.child_R[cm.level_joints].transpose(-1, -2)),
        "offset": cm.marker_offset.T.unsqueeze(-1).contiguous(),  # (3, M, 1)
        "rot_so": cm.step_is_rot[so],
        "steps_rot": any(cm.slot_has_rot),
    }
    object.__setattr__(cm, "_bl_constants", out)
    return out


def _fk_chunk(cm: CompiledModel, q, scale, offsets, drivers, want_jac: bool) -> Pose:
    B = q.shape[0]
    dt = q.dtype
    k = _bl_constants(cm)
    v, dv = _step_values(cm, q, drivers)
    # per-step scale factor of translations (1 for DOFs / unscaled)
    if scale is not None:
        s_parent_j = scale[:, cm.joint_parent_seg]  # (B, J, 3)
        sk = (cm.step_scale_axis * s_parent_j[:, cm.step_joint]).sum(-1)  # (B, K)
        sk = torch.where(cm.step_scale_axis.sum(-1) > 0, sk, torch.ones_like(sk))
        pP = (cm.parent_p * s_parent_j)[:, cm.jorder].permute(2, 1, 0)  # (3, J, B)
        pC = (cm.child_p * scale[:, cm.joint_child_seg])[:, cm.level_joints].permute(2, 1, 0)
        vt = v * sk
    else:
        sk = torch.ones_like(v)
        pP = cm.parent_p[cm.jorder].T.unsqueeze(-1)  # (3, J, 1)
        pC = cm.child_p[cm.level_joints].T.unsqueeze(-1)
        vt = v
    so = cm.slot_order
    rot = k["rot_so"]
    zero_v = torch.zeros((), dtype=dt)
    # steps in slot-major order, so each slot below is a contiguous slice (no gathers);
    # Rodrigues with per-step constants: R = a a^T + cos(v) (I - a a^T) + sin(v) [a]x
    # (the general form is pipeline.core.rotations.rotation_matrices; this one is the hot loop)
    vT = v.T.index_select(0, so)
    ang = torch.where(rot.unsqueeze(-1), vT, zero_v)  # (K, B)
    R_step = k["aat"] + torch.cos(ang) * k["perp"]
    R_step = R_step.addcmul(torch.sin(ang), k["skew"])  # (3, 3, K, B)
    p_step = k["axis"] * torch.where(rot.unsqueeze(-1), zero_v, vt.T.index_select(0, so))  # (3, K, B)
    axis = k["axis"]
    # joint frames in internal order; slot l touches the prefix [0, slot_n[l])
    J = cm.jorder.numel()
    # in place when no gradient is needed; out of place (cat) keeps autograd valid
    grad = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in (q, scale, offsets))
    # fresh storage (a .contiguous() of an already contiguous constant would alias it)
    R = k["parent_R"].expand(3, 3, J, B).clone(memory_format=torch.contiguous_format)
    p = pP.expand(3, J, B).clone(memory_format=torch.contiguous_format)
    w_loc, o_loc = [], []  # per slot (3, n, B), slot-major
    for n, a, has_r, has_t in zip(cm.slot_n, cm.slot_start, cm.slot_has_rot, cm.slot_has_trans):
        Rn = R[:, :, :n]
        sl = slice(a, a + n)
        if want_jac:
            w_loc.append(_mv(Rn, axis[:, sl]))
            o_loc.append(p[:, :n] if grad else p[:, :n].clone())  # p is updated in place below
        if has_t:
            pn = p[:, :n] + _mv(Rn, p_step[:, sl])
            if grad:
                p = pn if n == J else torch.cat([pn, p[:, n:]], 1)
            else:
                p[:, :n] = pn
        if has_r:
            Rr = _mm(Rn, R_step[:, :, sl])
            if grad:
                R = Rr if n == J else torch.cat([Rr, R[:, :, n:]], 2)
            else:
                R[:, :, :n] = Rr
    # local transforms in level order (one gather); local = prefix * C^{-1}
    lvl = cm.level_order
    R = R.index_select(2, lvl)
    p = p.index_select(1, lvl)
    if cm.child_frame_any:
        R = _mm(R, k["child_RT"])
        p = p - _mv(R, pC)
    # world poses level by level; a level's parents are a slice of the previous level
    # whenever the tree allows (compile._levels sorts them so)
    eye = torch.eye(3, dtype=dt).view(3, 3, 1, 1).expand(3, 3, 1, B)
    zero = torch.zeros(3, 1, B, dtype=dt)
    lev_R, lev_p, par_R, par_p = [eye], [zero], [], []
    a = 0
    for pp, (mode, st) in zip(cm.level_parent_pos, cm.level_modes):
        n = pp.numel()
        Rl, pl = R[:, :, a : a + n], p[:, a : a + n]
        a += n
        if mode == "root":
            PR, Pp = eye.expand(3, 3, n, B), zero.expand(3, n, B)
            WR, Wp = Rl, pl
        else:
            prevR, prevp = lev_R[-1], lev_p[-1]
            if mode == "slice":
                PR, Pp = prevR[:, :, st : st + n], prevp[:, st : st + n]
            else:
                PR, Pp = prevR.index_select(2, pp), prevp.index_select(1, pp)
            WR, Wp = _mm(PR, Rl), _mv(PR, pl) + Pp
        lev_R.append(WR)
        lev_p.append(Wp)
        if want_jac:
            par_R.append(PR)
            par_p.append(Pp)
    catR = torch.cat(lev_R, 2)  # (3, 3, Nseg, B)
    catp = torch.cat(lev_p, 1)  # (3, Nseg, B)
    # markers: x_m = R_s(m) off_m + p_s(m) (element-wise: a frame's result never depends on
    # the batch, as a matrix product's blocking would make it)
    mp = cm.marker_pos
    if offsets is not None:
        off = offsets.permute(2, 1, 0)
    elif scale is not None:
        off = k["offset"] * scale[:, cm.marker_seg].permute(2, 1, 0)
    else:
        off = k["offset"]
    x = _mv(catR.index_select(2, mp), off) + catp.index_select(1, mp)  # (3, M, B)
    xc = x.permute(0, 2, 1).contiguous()  # (3, B, M)
    if not want_jac:
        return Pose(catR, catp, cm.seg_perm, xc)
    # each step's frame in ground: parent pose of its joint o joint prefix before the step;
    # per slot the joints are a prefix of jorder, so the parents are a contiguous view
    PRj = torch.cat(par_R, 2).index_select(2, cm.jorder_level_pos)
    Ppj = torch.cat(par_p, 1).index_select(1, cm.jorder_level_pos)
    ws, os_ = [], []
    for n, wl, ol in zip(cm.slot_n, w_loc, o_loc):
        ws.append(_mv(PRj[:, :, :n], wl))
        os_.append(_mv(PRj[:, :, :n], ol) + Ppj[:, :n])
    inv_so = cm.slot_order_inverse
    wc = torch.cat(ws, 1).index_select(1, inv_so).permute(0, 2, 1).contiguous()  # (3, B, K)
    oc = torch.cat(os_, 1).index_select(1, inv_so).permute(0, 2, 1).contiguous()
    return Pose(catR, catp, cm.seg_perm, xc, wc, oc, dv, sk)


def _jacobian(cm: CompiledModel, ps: Pose, drivers: torch.Tensor | None) -> torch.Tensor:
    x, w, oW, dv, sk = ps.x, ps.w, ps.o, ps.dv, ps.sk
    assert w is not None and oW is not None and dv is not None and sk is not None  # a Jacobian pass
    B, M = x.shape[:2]
    C = cm.n_coords
    pm, pk = cm.pair_marker, cm.pair_step
    wk = w[:, pk]
    rot = cm.step_is_rot[pk].unsqueeze(-1)
    lever = x[:, pm] - oW[:, pk]
    col = torch.where(rot, torch.linalg.cross(wk, lever), wk * sk[:, pk].unsqueeze(-1))
    col = col * dv[:, pk].unsqueeze(-1)  # (B, P, 3)
    jac = torch.zeros(B, M * C, 3, dtype=x.dtype)
    if drivers is None:
        idx = pm * C + cm.step_coord[pk]
        jac = jac.index_add(1, idx, col)
    else:
        idx = (pm * C).unsqueeze(0) + drivers[:, pk]  # (B, P)
        jac = jac.scatter_add(1, idx.unsqueeze(-1).expand(-1, -1, 3), col)
    return jac.reshape(B, M, C, 3).transpose(-1, -2)


def fk(
    model: Model | CompiledModel,
    q: torch.Tensor,
    scale: torch.Tensor | None = None,
    offsets: torch.Tensor | None = None,
    *,
    active: torch.Tensor | None = None,
    jacobian: bool = False,
    segments: bool = True,
    chunk: int = DEFAULT_CHUNK,
) -> FKResult:
    """Forward kinematics for a batch of poses.

    Parameters
    ----------
    model : Model or CompiledModel
    q : ``(B, C)`` coordinates (radians / metres) in ``model.coordinates`` order.
        float64 or float32; the result has the same dtype.
    scale : ``(B, Nseg, 3)`` per-segment scale factors, default 1 (``(Nseg, 3)`` broadcasts).
    offsets : ``(B, M, 3)`` marker offsets in their (scaled) segment frames, used as
        given (not scaled); default the model's offsets times ``scale``.
    active : ``(B, C)`` bool free coordinates; steps whose coordinate is inactive are
        driven by their first active fallback (SIMM finger coupling).  Default: all.
    jacobian : also return ``d markers / d q`` ``(B, M, 3, C)``.
    segments : return segment poses (set False to save memory for huge B).
    chunk : frames per internal chunk; bounds the temporaries for large B.
    """
    if q.ndim != 2:
        raise ValueError(f"q must be (B, C), got shape {tuple(q.shape)}")
    cm = _as_compiled(model, q.dtype)
    B, C = q.shape
    if C != cm.n_coords:
        raise ValueError(f"q has {C} coordinates, model {cm.model.name!r} has {cm.n_coords}")
    if scale is not None:
        scale = scale.to(q.dtype)
        if scale.ndim == 2:
            scale = scale.unsqueeze(0).expand(B, -1, -1)
    if offsets is not None:
        offsets = offsets.to(q.dtype)
        if offsets.ndim == 2:
            offsets = offsets.unsqueeze(0).expand(B, -1, -1)
    drivers = cm.drivers(active.expand(B, -1)) if active is not None else None
    outs: list[tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor, torch.Tensor | None]] = []
    for a in range(0, max(B, 1), chunk):
        b = slice(a, min(a + chunk, B))
        d = None if drivers is None else drivers[b]
        ps = _fk_chunk(
            cm,
            q[b],
            None if scale is None else scale[b],
            None if offsets is None else offsets[b],
            d,
            jacobian,
        )
        outs.append(
            (
                ps.seg_R if segments else None,
                ps.seg_p if segments else None,
                ps.x.contiguous(),
                _jacobian(cm, ps, d) if jacobian else None,
            )
        )
    if len(outs) == 1:
        R, p, x, jac = outs[0]
    else:

        def cat(i: int) -> torch.Tensor | None:
            parts = [o[i] for o in outs]
            return None if parts[0] is None else torch.cat([t for t in parts if t is not None])

        R, p, jac = cat(0), cat(1), cat(3)
        x = torch.cat([o[2] for o in outs])
    return FKResult(R, p, x, jac)


def marker_jacobian(
    model: Model | CompiledModel,
    q: torch.Tensor,
    scale: torch.Tensor | None = None,
    offsets: torch.Tensor | None = None,
    *,
    active: torch.Tensor | None = None,
    chunk: int = DEFAULT_CHUNK,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(markers (B, M, 3), jacobian (B, M, 3, C))`` at ``q (B, C)``; see :func:`fk`."""
    r = fk(model, q, scale, offsets, active=active, jacobian=True, segments=False, chunk=chunk)
    assert r.jacobian is not None  # jacobian=True
    return r.markers, r.jacobian
