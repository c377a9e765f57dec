"""Closed-form start values: the root pose by Kabsch, then the joints between marker clusters.

Every frame is initialised on its own (no chain from the previous frame), so
frames can be solved in any order and in parallel:

1. Weighted Kabsch (Kabsch 1976; Umeyama 1991) fits the model's root-cluster
   markers (pelvis) to the observed ones -> target rotation ``R*`` and origin
   of the root segment.  With fewer than three usable cluster markers the
   whole observed marker set is fitted rigidly to the default pose instead.
2. With all root coordinates at 0 the root segment has rotation ``D`` and the
   three root rotation steps have world axes ``n1, n2, n3``; then
   ``R* D^T = R(n1, t1) R(n2, t2) R(n3, t3)`` is a Davenport-angle problem
   (Shuster & Markley 2003, J. Astronaut. Sci. 51:123; :func:`pipeline.core.rotations.davenport`): ``t2`` from
   ``n1 . M n3``, then ``t1`` and ``t3`` as planar angles.  Of the two ``t2``
   branches the one closer to the coordinates' defaults is kept.
3. The root translations enter linearly: one FK pass at the found angles gives
   the origin and the three world translation axes; a 3x3 solve gives them.
4. Joints below the root (``chains=True``): every segment whose rigid cluster
   holds >= 3 model markers is an *anchor*; per frame its world rotation comes
   from Kabsch on the observed cluster.  Between an anchor ``s`` and its nearest
   anchored ancestor ``a`` lies a chain of rotation steps driven by free
   coordinates.  With every free non-root coordinate at 0 the chain is
   ``R_a^T R_s = D`` and the world axes of its steps (in ``a``'s frame) are
   ``b_1 .. b_n`` -- model constants.  At a pose::

       R_a^T R_s D^T = R(b_1, s_1 t_1) ... R(b_n, s_n t_n)

   (``s`` = linear coupling slopes, 1 for plain DOFs).  One coordinate: the best
   single-axis fit ``t = atan2(b . w, tr M - b^T M b) / s`` with ``w`` the axial
   vector of ``M - M^T``; three distinct axes: Davenport angles (step 2); other
   chains: sequential single-axis fits.  Couplings through splines and joint
   translations are ignored -- this is a start value, Gauss-Newton does the rest.

All other coordinates start at their defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..core.rotations import davenport, kabsch, rotation_matrices
from ..core.rotations import tiny as _tiny
from ..model.compile import CompiledModel
from ..model.kinematics import pose
from ..model.spec import Linear
from .robust import robust_kabsch
from .structure import IKStructure

__all__ = ["initial_guess", "ChainInit", "chain_structure", "chain_guess"]


def _root_form(cm: CompiledModel, st: IKStructure):
    """Constants for the closed-form root when the root segment hangs from ground by one
    joint whose steps are its three translation DOFs followed by its three rotation DOFs
    (OpenSim CustomJoint, our models): ``(joint, R_P, p_P, A, R_C, p_C)``, else None."""
    cached = cm.__dict__.get("_root_form", False)
    if cached is not False:
        return cached
    out = None
    s = st.root_segment
    js = (cm.joint_child_seg == s).nonzero().flatten() if s is not None else torch.zeros(0, dtype=torch.long)
    if s is not None and js.numel() == 1 and int(cm.joint_parent_seg[js[0]]) == 0:
        j = int(js[0])
        ks = (cm.step_joint == j).nonzero().flatten().tolist()
        if ks == st.root_trans_steps.tolist() + st.root_rot_steps.tolist():
            out = (
                j,
                cm.parent_R[j],
                cm.parent_p[j],
                cm.step_axis[st.root_trans_steps].T,
                cm.child_R[j],
                cm.child_p[j],
            )
    object.__setattr__(cm, "_root_form", out)
    return out


def _zero_pose(cm, q0, scale, offsets, subject_index):
    """FK at the root-zeroed pose, per subject when ``subject_index`` maps frames to the rows
    of ``scale``/``offsets`` (the rigid cluster geometry depends on the subject only)."""
    if subject_index is None:
        return pose(cm, q0, scale, offsets), None
    uniq, inv = torch.unique(subject_index, return_inverse=True)
    qz = q0[:1].expand(uniq.numel(), -1)  # only the rigid cluster geometry is used
    return pose(
        cm, qz, None if scale is None else scale[uniq], None if offsets is None else offsets[uniq]
    ), inv


def cluster_local(ps, seg: int, markers: torch.Tensor, inv):
    """Model positions of ``markers`` in segment ``seg``'s frame from a pose: ``(B, n, 3)``."""
    R, p = ps.frame(seg)
    local = (R.transpose(1, 2).unsqueeze(1) @ (ps.x[:, markers] - p.unsqueeze(1)).unsqueeze(-1)).squeeze(-1)
    return local if inv is None else local[inv]


def initial_guess(
    cm: CompiledModel,
    st: IKStructure,
    y: torch.Tensor,
    w: torch.Tensor,
    scale=None,
    offsets=None,
    q_default: torch.Tensor | None = None,
    *,
    chains: bool = True,
    sparse: bool = True,
    subject_index: torch.Tensor | None = None,
    outlier_tol: float | None = None,
):
    """Start values ``q0 (B, C)`` and ``root_ok (B,)`` (cluster markers sufficed).

    With ``chains`` the joints between marker-carrying segments are also started
    in closed form (:func:`chain_guess`); otherwise they start at their defaults.
    With ``outlier_tol`` (m) every cluster fit leaves out up to two markers that sit
    further than that from the fit of the others (:func:`~pipeline.ik.robust.robust_kabsch`:
    one mislabelled pelvis marker must not turn the start upside down).

    ``y (B, M, 3)`` observed targets, ``w (B, M)`` weights (0 = missing).  ``scale`` and
    ``offsets`` are per frame, or per subject ``(S, ...)`` with ``subject_index (B,)``.
    """
    B = y.shape[0]
    dt = y.dtype
    q = cm.coord_default.to(dt).unsqueeze(0).expand(B, -1).clone() if q_default is None else q_default.clone()
    if st.root_segment is None:
        return q, torch.zeros(B, dtype=torch.bool)

    def per_frame(t):
        return t if (t is None or subject_index is None) else t[subject_index]

    rc = st.root_coords
    rot_c, tr_c = rc[:3], rc[3:]
    prefer = q[:, rot_c].clone()
    q0 = q.clone()
    q0[:, rc] = 0.0
    s = st.root_segment
    ps0, inv = _zero_pose(cm, q0, scale, offsets, subject_index)
    mk = st.root_markers
    fit = _fitter(outlier_tol)
    R_c, t_c, ok = fit(cluster_local(ps0, s, mk, inv), y[:, mk], w[:, mk])
    R_t, p_t = R_c, t_c
    use = ok.clone()
    if not bool(ok.all()):
        # whole-body rigid fallback for the frames whose root cluster failed
        bad = (~ok).nonzero().flatten()
        psd = pose(cm, q[bad], _rows(per_frame(scale), bad), _rows(per_frame(offsets), bad))
        R_b, t_b, ok_b = kabsch(psd.x, y[bad], w[bad])  # not posed alike: no outlier test
        R_t, p_t = R_t.clone(), p_t.clone()
        Rs, ps_ = psd.frame(s)
        R_t[bad] = R_b @ Rs
        p_t[bad] = (R_b @ ps_.unsqueeze(-1)).squeeze(-1) + t_b
        use[bad] = ok_b
    form = _root_form(cm, st)
    lo, hi = cm.coord_min[rot_c].to(dt), cm.coord_max[rot_c].to(dt)
    q1 = q0.clone()
    if form is not None:
        _, RP, pP, A, RC, pC = (v.to(dt) if isinstance(v, torch.Tensor) else v for v in form)
        n = (RP @ cm.step_axis[st.root_rot_steps].to(dt).T).T.expand(B, 3, 3)  # zero-angle axes
        D = (RP @ RC.T).expand(B, 3, 3)
        ang = davenport(R_t @ D.transpose(1, 2), n[:, 0], n[:, 1], n[:, 2], prefer, lo, hi)
        sc = per_frame(scale)
        s_root = sc[:, s] if sc is not None else torch.ones(B, 3, dtype=dt)
        s_gnd = sc[:, 0] if sc is not None else torch.ones(B, 3, dtype=dt)
        # position = p_P + R_P A t - R_world p_C  =>  solve for t
        rhs = p_t - pP * s_gnd + (R_t @ (pC * s_root).unsqueeze(-1)).squeeze(-1)
        RA = (RP @ A).expand(B, 3, 3)
        q1[:, rot_c] = ang
        q1[:, tr_c] = torch.linalg.solve(RA, rhs.unsqueeze(-1)).squeeze(-1)
    else:  # general root chain: axes and translations from FK passes
        ps = pose(cm, q0, per_frame(scale), per_frame(offsets), twists=True)
        assert ps.w is not None  # twists=True
        D = ps.seg_R[:, s]
        n = ps.w[:, st.root_rot_steps]
        ang = davenport(R_t @ D.transpose(1, 2), n[:, 0], n[:, 1], n[:, 2], prefer, lo, hi)
        q1[:, rot_c] = ang
        ps1 = pose(cm, q1, per_frame(scale), per_frame(offsets), twists=True)
        assert ps1.w is not None and ps1.sk is not None  # twists=True
        A = (ps1.w[:, st.root_trans_steps] * ps1.sk[:, st.root_trans_steps].unsqueeze(-1)).transpose(1, 2)
        sol = torch.linalg.lstsq(A, (p_t - ps1.seg_p[:, s]).unsqueeze(-1)).solution.squeeze(-1)
        q1[:, tr_c] = sol
    out = torch.where(use.unsqueeze(-1), q1, q)
    if chains:
        ci = chain_structure(cm, st.root_segment)
        out = chain_guess(
            cm,
            ci,
            R_t,
            use,
            y,
            w,
            out,
            ps0,
            inv,
            st.root_segment,
            p_t,
            per_frame(scale),
            sparse=sparse,
            outlier_tol=outlier_tol,
        )
    return out, ok


def _rows(t, idx):
    return None if t is None else t[idx]


def _fitter(outlier_tol: float | None):
    """The cluster fit: plain Kabsch, or one that leaves out far markers (``outlier_tol``)."""
    if outlier_tol is None:
        return kabsch
    return lambda P, Y, w: robust_kabsch(P, Y, w, outlier_tol)[:3]


# ------------------------------------------------ joints between marker clusters


@dataclass(frozen=True)
class Chain:
    anchor: int  # segment a
    segment: int  # segment s
    coords: tuple[int, ...]  # coordinates fitted, chain order
    slopes: tuple[float, ...]
    axes: torch.Tensor  # (n, 3) b_i in a's frame at zero angles
    D: torch.Tensor  # (3, 3)
    first: int  # the segment below a on the path to s (its origin: a's joint centre there)


@dataclass(frozen=True)
class SparseJoint:
    """A joint below a placed segment whose child has too few markers for its own fit
    (an upper arm with one epicondyle marker, a forearm with one or two): its angles come
    from the markers of the child's whole subtree, as they sit at the descendants' current
    angles, about the joint centre."""

    chain: Chain  # anchor = the placed segment above (root, anchor or sparse), segment = the child
    joint: int  # the joint whose free rotation steps the chain holds
    markers: torch.Tensor  # (n,) model markers in the child's subtree
    own: torch.Tensor  # (n_own,) model markers rigidly attached to the child
    hinge: bool  # one coordinate on one axis: single-axis point fit


@dataclass(frozen=True, eq=False)
class ChainInit:
    anchors: tuple[int, ...]  # segments with a cluster of >= 3 markers (root excluded)
    anchor_markers: tuple[torch.Tensor, ...]
    chains: tuple[Chain, ...]
    sparse: tuple[SparseJoint, ...] = ()  # parents first


def _free_chain(cm: CompiledModel, seg: int, joint_of_child, steps_of_joint) -> list[int]:
    out: list[int] = []
    while seg != 0:
        j = joint_of_child[seg]
        out = steps_of_joint.get(j, []) + out
        seg = int(cm.joint_parent_seg[j])
    return out


def chain_structure(cm: CompiledModel, root_segment: int | None) -> ChainInit:
    """Anchors and chains of ``cm`` (cached on the compiled model)."""
    cached = cm.__dict__.get("_chain_init")
    if cached is not None:
        return cached
    model = cm.model
    steps = [t for j in model.joints for t in j.transforms]
    coord = cm.step_coord.tolist()
    locked = cm.coord_locked.tolist()
    child = cm.joint_child_seg.tolist()
    joint_of_child = {c: j for j, c in enumerate(child)}
    steps_of_joint: dict[int, list[int]] = {}
    for k, j in enumerate(cm.step_joint.tolist()):
        steps_of_joint.setdefault(j, []).append(k)

    def free_key(seg):
        return frozenset(
            k
            for k in _free_chain(cm, seg, joint_of_child, steps_of_joint)
            if coord[k] >= 0 and not locked[coord[k]]
        )

    marker_seg = cm.marker_seg.tolist()
    keys = {s: free_key(s) for s in range(len(model.segments))}
    # cluster representative = the segment closest to the root with that key
    anchors, members = [], []
    for s in range(1, len(model.segments)):
        if s == root_segment or (root_segment is not None and keys[s] == keys.get(root_segment)):
            continue
        parent_key = keys[int(cm.joint_parent_seg[joint_of_child[s]])]
        if parent_key == keys[s]:
            continue  # rigidly attached to its parent: not a representative
        mk = [m for m, ms in enumerate(marker_seg) if keys[ms] == keys[s]]
        if len(mk) >= 3:
            anchors.append(s)
            members.append(torch.tensor(mk, dtype=torch.long))
    # zero pose: free non-root coordinates 0, locked at default
    q0 = cm.coord_default.clone()
    free = ~cm.coord_locked
    q0[free] = 0.0
    ps = pose(cm, q0.unsqueeze(0), twists=True)
    assert ps.w is not None  # twists=True
    R0, w0 = ps.seg_R[0], ps.w[0]
    anchored = set(anchors) | ({root_segment} if root_segment is not None else set())
    chains = []

    def make_chain(a: int, s: int, ks: list[int], first: int) -> Chain | None:
        cs: list[int] = []
        slopes: list[float] = []
        axes: list[torch.Tensor] = []
        for k in ks:
            c = coord[k]
            t = steps[k]
            if c < 0 or locked[c] or t.kind != "rotation" or not isinstance(t.function, Linear):
                continue
            if t.function.intercept != 0.0 or t.function.slope == 0.0:
                continue
            b = R0[a].T @ w0[k]
            if c in cs:  # distributed coordinate: accumulate its slope on the first axis
                i = cs.index(c)
                slopes[i] += t.function.slope * float(b @ axes[i])
                continue
            cs.append(c)
            slopes.append(t.function.slope)
            axes.append(b)
        if not cs:
            return None
        return Chain(a, s, tuple(cs), tuple(slopes), torch.stack(axes), R0[a].T @ R0[s], first)

    for s in anchors:
        # nearest anchored ancestor and the steps in between
        first, a = s, int(cm.joint_parent_seg[joint_of_child[s]])
        ks = list(steps_of_joint.get(joint_of_child[s], []))
        while a not in anchored and a != 0:
            ks = steps_of_joint.get(joint_of_child[a], []) + ks
            first, a = a, int(cm.joint_parent_seg[joint_of_child[a]])
        if a == 0 or (a == root_segment and root_segment is None):
            continue
        ch = make_chain(a, s, ks, first)
        if ch is not None:
            chains.append(ch)
    sparse = _sparse_joints(
        cm, root_segment, anchors, chains, keys, joint_of_child, steps_of_joint, make_chain
    )
    out = ChainInit(tuple(anchors), tuple(members), tuple(chains), sparse)
    object.__setattr__(cm, "_chain_init", out)
    return out


def _sparse_joints(cm, root_segment, anchors, chains, keys, joint_of_child, steps_of_joint, make_chain):
    """The :class:`SparseJoint` s of ``cm``, parents first: every marker-cluster segment
    ("representative": its free coordinates differ from its parent's) that is neither the
    root nor an anchor, whose coordinates no anchored chain sets, with model markers in
    its subtree and a placed representative above it (root, anchor or an earlier one)."""
    if root_segment is None:
        return ()
    n_seg = len(cm.model.segments)
    parent = [0] * n_seg
    for s_ in range(1, n_seg):
        if s_ in joint_of_child:
            parent[s_] = int(cm.joint_parent_seg[joint_of_child[s_]])

    def depth(s_: int) -> int:
        d = 0
        while s_ != 0:
            s_, d = parent[s_], d + 1
        return d

    root_key = keys[root_segment]
    reps = {
        s_
        for s_ in range(1, n_seg)
        if s_ in joint_of_child and keys[s_] != root_key and keys[parent[s_]] != keys[s_]
    }
    taken = {c for ch in chains for c in ch.coords}
    placed = {root_segment, *anchors}
    marker_joint = cm.subtree[cm.marker_seg]  # (M, J)
    out = []
    for s_ in sorted(reps - set(anchors), key=depth):
        a = parent[s_]
        while a not in reps and a != root_segment and a != 0:
            a = parent[a]
        if a not in placed:
            continue
        j = joint_of_child[s_]
        mk = torch.nonzero(marker_joint[:, j] > 0).flatten()
        ch = make_chain(a, s_, list(steps_of_joint.get(j, [])), s_)
        if ch is None or mk.numel() == 0 or taken & set(ch.coords):
            continue
        own = torch.tensor(
            [m for m, ms in enumerate(cm.marker_seg.tolist()) if keys[ms] == keys[s_]], dtype=torch.long
        )
        out.append(SparseJoint(ch, j, mk, own, len(ch.coords) == 1))
        placed.add(s_)
    return tuple(out)


def _in_frame(ps0, seg: int, p: torch.Tensor, inv) -> torch.Tensor:
    """World point ``p`` of pose ``ps0`` in segment ``seg``'s frame, per frame: ``(B, 3)``."""
    R0, o0 = ps0.frame(seg)
    v = (R0.transpose(1, 2) @ (p - o0).unsqueeze(-1)).squeeze(-1)
    return v if inv is None else v[inv]


def _axis_fit(M: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Best angle of a rotation about unit ``b (3,)`` to ``M (B, 3, 3)`` (max trace)."""
    w = torch.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], -1)
    tr = M.diagonal(dim1=1, dim2=2).sum(-1)
    bMb = (b @ M @ b) if M.ndim == 2 else torch.einsum("i,bij,j->b", b, M, b)
    return torch.atan2(w @ b, tr - bMb)


def _axis_rotation(b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    return rotation_matrices(b.expand(t.shape[0], 3), t)


def chain_guess(
    cm: CompiledModel,
    ci: ChainInit,
    root_R: torch.Tensor | None,
    root_ok,
    y: torch.Tensor,
    w: torch.Tensor,
    q: torch.Tensor,
    ps0,
    inv,
    root_segment: int | None,
    root_p: torch.Tensor | None = None,
    scale: torch.Tensor | None = None,
    *,
    sparse: bool = True,
    outlier_tol: float | None = None,
) -> torch.Tensor:
    """``q (B, C)`` with the chain coordinates filled in (a new tensor); ``sparse``: also the
    :class:`SparseJoint` s (``[ik] sparse_start``).

    ``ps0``: an FK pose (per frame, or per subject with ``inv (B,)`` mapping frames to its
    rows) -- only the rigid cluster geometry is read; ``y (B, M, 3)``, ``w (B, M)``.
    A segment whose cluster has fewer than 3 observed markers in a frame (an upper arm
    with only its elbow markers) gets its joint centre as an extra point: its position is
    fixed in the anchor above, whose pose is known (rotations-only chains); if that is not
    enough, the joint centre below it, fixed in the anchored segment underneath, is added
    (an upper arm with one elbow marker between a thorax and a forearm cluster).
    """
    if not ci.chains and not (sparse and ci.sparse):
        return q
    dt = y.dtype
    q = q.clone()
    rots: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
    if root_segment is not None and root_R is not None and root_p is not None:
        rots[root_segment] = (root_R, root_p, root_ok)
    parent_of = {ch.segment: ch.anchor for ch in ci.chains}
    # per anchor: the cluster and joint-centre points used (model-local, observed, weight)
    points: dict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}
    fit = _fitter(outlier_tol)
    for s, mk in zip(ci.anchors, ci.anchor_markers):  # segment order: parents come first
        local = cluster_local(ps0, s, mk, inv)
        R, t, ok = fit(local, y[:, mk], w[:, mk])
        points[s] = (local, y[:, mk], w[:, mk])
        a = parent_of.get(s)
        if a in rots and not bool(ok.all()):
            Ra, ta, oka = rots[a]
            o_in_a = _in_frame(ps0, a, ps0.frame(s)[1], inv)
            centre = (Ra @ o_in_a.unsqueeze(-1)).squeeze(-1) + ta  # (B, 3) joint centre in ground
            P2 = torch.cat([local, torch.zeros_like(local[:, :1])], 1)
            Y2 = torch.cat([y[:, mk], centre.unsqueeze(1)], 1)
            w2 = torch.cat(
                [w[:, mk], w[:, mk].amax(1, keepdim=True).clamp_min(1.0) * oka.to(dt).unsqueeze(1)], 1
            )
            points[s] = (P2, Y2, w2)
            R2, t2, ok2 = fit(P2, Y2, w2)
            use = ~ok & ok2 & oka
            R = torch.where(use.view(-1, 1, 1), R2, R)
            t = torch.where(use.unsqueeze(-1), t2, t)
            ok = ok | use
        rots[s] = (R, t, ok)
    # second pass, children first: an anchor still unresolved takes the joint centre below
    # it (origin of ``first``), placed by an anchored child, as one more point
    for ch in reversed(ci.chains):
        h, s = ch.anchor, ch.segment
        if h not in points or s not in rots or bool(rots[h][2].all()):
            continue
        Rh, th, okh = rots[h]
        Rs, ts, oks = rots[s]
        need = ~okh & oks
        if not bool(need.any()):
            continue
        pf0 = ps0.frame(ch.first)[1]
        in_h, in_s = _in_frame(ps0, h, pf0, inv), _in_frame(ps0, s, pf0, inv)
        centre = (Rs @ in_s.unsqueeze(-1)).squeeze(-1) + ts
        P, Y, W = points[h]
        P3 = torch.cat([P, in_h.unsqueeze(1)], 1)
        Y3 = torch.cat([Y, centre.unsqueeze(1)], 1)
        W3 = torch.cat([W, W.amax(1, keepdim=True).clamp_min(1.0) * oks.to(dt).unsqueeze(1)], 1)
        R3, t3, ok3 = fit(P3, Y3, W3)
        use = need & ok3
        rots[h] = (torch.where(use.view(-1, 1, 1), R3, Rh), torch.where(use.unsqueeze(-1), t3, th), okh | use)
    for ch in ci.chains:
        if ch.anchor not in rots:
            continue
        Ra, _, oka = rots[ch.anchor]
        Rs, _, oks = rots[ch.segment]
        ok = oka & oks
        if not bool(ok.any()):
            continue
        M = Ra.transpose(1, 2) @ Rs @ ch.D.to(dt).T
        for c, v in zip(ch.coords, _decompose(cm, ch, M, None, None)):
            q[:, c] = torch.where(ok, v, q[:, c])
    if sparse and ci.sparse:
        q = _sparse_guess(cm, ci.sparse, rots, y, w, q, ps0, inv, scale)
    return q


def _decompose(cm: CompiledModel, ch: Chain, M: torch.Tensor, lo, hi) -> list[torch.Tensor]:
    """Coordinate values ``(B,)`` each (chain order, clamped to range) with
    ``M (B, 3, 3) = prod R(b_i, s_i t_i)``; ``lo, hi (n,)`` given: Davenport's in-range branch."""
    B, dt = M.shape[0], M.dtype
    axes = ch.axes.to(dt)
    n = len(ch.coords)
    if n == 3 and torch.linalg.matrix_rank(axes) == 3:
        prefer = cm.coord_default.to(dt)[list(ch.coords)].expand(B, 3)
        ang = davenport(M, axes[0].expand(B, 3), axes[1].expand(B, 3), axes[2].expand(B, 3), prefer, lo, hi)
        vals = [ang[:, i] for i in range(3)]
    else:
        vals, rest = [], M
        for i in range(n):
            t = _axis_fit(rest, axes[i])
            vals.append(t)
            rest = _axis_rotation(axes[i], -t) @ rest
    cmin, cmax = cm.coord_min.to(dt), cm.coord_max.to(dt)
    return [torch.clamp(v / sl, cmin[c], cmax[c]) for c, sl, v in zip(ch.coords, ch.slopes, vals)]


def _chain_rotation(ch: Chain, q: torch.Tensor) -> torch.Tensor:
    """``prod R(b_i, s_i q_i) (B, 3, 3)``: the chain's rotation in its anchor's frame (less D)."""
    axes = ch.axes.to(q.dtype)
    R = None
    for i, (c, sl) in enumerate(zip(ch.coords, ch.slopes)):
        Ri = _axis_rotation(axes[i], sl * q[:, c])
        R = Ri if R is None else R @ Ri
    assert R is not None  # a chain holds >= 1 coordinate (make_chain)
    return R


def _shortest_arc(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest rotation taking direction ``a`` to ``b`` ``(B, 3)`` -> ``R (B, 3, 3)``, ok (not
    zero, not opposite)."""
    an = torch.nn.functional.normalize(a, dim=-1)
    bn = torch.nn.functional.normalize(b, dim=-1)
    k = torch.linalg.cross(an, bn)
    c = (an * bn).sum(-1)
    K = torch.zeros(a.shape[0], 3, 3, dtype=a.dtype)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(1, 2)
    ok = (a.norm(dim=-1) > _tiny(a)) & (b.norm(dim=-1) > _tiny(b)) & (c > -1.0 + 1e-6)
    R = torch.eye(3, dtype=a.dtype) + K + K @ K / (1.0 + c).clamp_min(1e-6).view(-1, 1, 1)
    return R, ok


def _sparse_guess(cm, sparse, rots, y, w, q, ps0, inv, scale):
    """Fill in the coordinates of the :class:`SparseJoint` s, parents first (module docstring)."""
    dt = y.dtype
    lo, hi = cm.coord_min.to(dt), cm.coord_max.to(dt)
    for sp in sparse:
        ch = sp.chain
        a, s, j = ch.anchor, ch.segment, sp.joint
        if a not in rots:
            continue
        Ra, ta, oka = rots[a]
        # joint centre: the joint's parent-side frame origin, fixed in both segments
        x = int(cm.joint_parent_seg[j])
        Rx, px = _frame_rows(ps0, x, inv)
        pP = cm.parent_p[j].to(dt)
        pP = pP * scale[:, x] if scale is not None else pP.expand_as(px)
        c0 = px + (Rx @ pP.unsqueeze(-1)).squeeze(-1)
        ca = _in_frame_rows(ps0, a, c0, inv)
        cs = _in_frame_rows(ps0, s, c0, inv)
        c = (Ra @ ca.unsqueeze(-1)).squeeze(-1) + ta  # (B, 3) world
        D = ch.D.to(dt)
        if sp.hinge:
            # one axis: every marker below the joint pins the angle (the descendants at their
            # current values); best angle of the weighted points about the axis through c
            u = cluster_local(ps0, s, sp.markers, inv) - cs.unsqueeze(1)  # (B, n, 3) about c
            v = y[:, sp.markers] - c.unsqueeze(1)
            wt = w[:, sp.markers]
            b = (Ra @ ch.axes[0].to(dt)).unsqueeze(1)  # (B, 1, 3) world axis
            uw = ((Ra @ D).unsqueeze(1) @ u.unsqueeze(-1)).squeeze(-1)  # world, at angle 0
            num = (wt * (b * torch.linalg.cross(uw, v)).sum(-1)).sum(1)
            den = (wt * ((uw * v).sum(-1) - (b * uw).sum(-1) * (b * v).sum(-1))).sum(1)
            ok = oka & (wt > 0).any(1) & (num.abs() + den.abs() > _tiny(num))
            cc = ch.coords[0]
            val = torch.clamp(torch.atan2(num, den) / ch.slopes[0], lo[cc], hi[cc])
            q[:, cc] = torch.where(ok, val, q[:, cc])
        else:
            # several axes: only the segment's own markers (the descendants' angles are not
            # known yet, and a straight-limb guess for them misleads more than it helps)
            u = cluster_local(ps0, s, sp.own, inv) - cs.unsqueeze(1)
            v = y[:, sp.own] - c.unsqueeze(1)
            wt = w[:, sp.own]
            # two or more directions: rotation about c (Wahba; the mirrored points put the
            # centroid at c); one direction: the smallest turn of the current pose onto it
            Rw, _, ok_w = kabsch(torch.cat([u, -u], 1), torch.cat([v, -v], 1), torch.cat([wt, wt], 1))
            R_cur = Ra @ _chain_rotation(ch, q) @ D
            d0 = (wt.unsqueeze(-1) * (R_cur.unsqueeze(1) @ u.unsqueeze(-1)).squeeze(-1)).sum(1)
            R_arc, ok_arc = _shortest_arc(d0, (wt.unsqueeze(-1) * v).sum(1))
            Rw = torch.where(ok_w.view(-1, 1, 1), Rw, R_arc @ R_cur)
            ok = oka & (wt > 0).any(1) & (ok_w | ok_arc)
            idx = list(ch.coords)
            M = Ra.transpose(1, 2) @ Rw @ D.T
            for cc, val in zip(ch.coords, _decompose(cm, ch, M, lo[idx], hi[idx])):
                q[:, cc] = torch.where(ok, val, q[:, cc])
        # this segment's pose at the angles found (or kept), for the joints below it
        Rs = Ra @ _chain_rotation(ch, q) @ D
        rots[s] = (Rs, c - (Rs @ cs.unsqueeze(-1)).squeeze(-1), oka)
    return q


def _frame_rows(ps0, seg: int, inv) -> tuple[torch.Tensor, torch.Tensor]:
    R, p = ps0.frame(seg)
    return (R, p) if inv is None else (R[inv], p[inv])


def _in_frame_rows(ps0, seg: int, p: torch.Tensor, inv) -> torch.Tensor:
    """World point ``p (B, 3)`` (per frame) of pose ``ps0`` in segment ``seg``'s frame."""
    R0, o0 = _frame_rows(ps0, seg, inv)
    return (R0.transpose(1, 2) @ (p - o0).unsqueeze(-1)).squeeze(-1)
