"""Compile a :class:`~pipeline.model.spec.Model` into flat tensors for batched kinematics.

Names are resolved to indices here, once.  The compiled form describes:

* the tree as **levels**: joints grouped by depth, so world poses are
  composed level by level (tree depth batched ops instead of one per joint);
* every elementary joint step ``k`` (K of them) with its joint, slot within
  the joint, kind, unit axis, driving coordinate, fallbacks and function;
* per joint the fixed parent-side and child-side frames;
* per marker its segment and offset; the marker/step pairs ``(m, k)`` for
  which step ``k`` moves marker ``m`` (marker in the subtree of ``k``'s joint).

All tensors are float64 on CPU; :meth:`CompiledModel.to` gives other dtypes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from .functions import FunctionBank
from .spec import Model

__all__ = ["CompiledModel", "compile_model"]


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """Tensor form of a model.  Shapes: K steps, J joints, L slots/joint, M markers, C coords."""

    model: Model
    # tree
    joint_parent_seg: torch.Tensor  # (J,) long
    joint_child_seg: torch.Tensor  # (J,) long
    levels: tuple[torch.Tensor, ...]  # joint indices per depth
    level_parent_pos: tuple[
        torch.Tensor, ...
    ]  # (len(level),) position of the parent joint in previous level, -1 = root
    seg_perm: torch.Tensor  # (Nseg,) position of each segment in cat([root] + levels)
    n_slots: int  # L
    # slot program: joints in internal order ``jorder`` (most steps first), so slot l
    # applies to the prefix [0, slot_n[l]) of that order; slot_steps[l] lists the steps
    jorder: torch.Tensor  # (J,) long: internal position -> joint index
    slot_n: tuple[int, ...]  # per slot: number of joints with a step there
    slot_steps: tuple[torch.Tensor, ...]  # per slot: (slot_n[l],) step index of each of them
    slot_has_rot: tuple[bool, ...]
    slot_has_trans: tuple[bool, ...]
    child_frame_any: bool  # some joint has a non-identity child frame
    level_modes: tuple[tuple[str, int], ...]  # per level: root / slice(start) / gather
    level_order: torch.Tensor  # (J,) positions in jorder of the joints in level order
    level_joints: torch.Tensor  # (J,) joint indices in level order
    marker_pos: torch.Tensor  # (M,) position of each marker's segment in level order
    slot_order_inverse: torch.Tensor  # (K,) inverse permutation of slot_order
    jorder_level_pos: torch.Tensor  # (J,) position in level order of each jorder joint
    slot_order: torch.Tensor  # (K,) steps in slot-major order: slot l = slot_order[slot_start[l]:...]
    slot_start: tuple[int, ...]
    step_aat: torch.Tensor  # (K, 3, 3) a a^T  (Rodrigues constants)
    step_perp: torch.Tensor  # (K, 3, 3) I - a a^T
    step_skew: torch.Tensor  # (K, 3, 3) [a]x
    # fixed frames
    parent_R: torch.Tensor  # (J, 3, 3)
    parent_p: torch.Tensor  # (J, 3)
    child_R: torch.Tensor  # (J, 3, 3)
    child_p: torch.Tensor  # (J, 3)
    # elementary steps
    step_joint: torch.Tensor  # (K,) long
    step_slot_flat: torch.Tensor  # (K,) long: joint * L + slot
    step_is_rot: torch.Tensor  # (K,) bool
    step_axis: torch.Tensor  # (K, 3) unit
    step_scale_axis: torch.Tensor  # (K, 3) |axis| for scaled translations, zeros otherwise
    step_coord: torch.Tensor  # (K,) long, -1 for constant steps
    step_fallbacks: torch.Tensor  # (K, Lf) long, -1 padded
    step_functions: FunctionBank  # the K step functions: q (B, K) -> value, derivative (B, K)
    # markers
    marker_seg: torch.Tensor  # (M,) long
    marker_offset: torch.Tensor  # (M, 3)
    pair_marker: torch.Tensor  # (P,) long
    pair_step: torch.Tensor  # (P,) long
    # coordinates
    coord_default: torch.Tensor  # (C,)
    coord_min: torch.Tensor  # (C,)
    coord_max: torch.Tensor  # (C,)
    coord_clamped: torch.Tensor  # (C,) bool
    coord_locked: torch.Tensor  # (C,) bool
    subtree: torch.Tensor  # (Nseg, J) bool: segment s is in the subtree moved by joint j

    @property
    def n_coords(self) -> int:
        return len(self.model.coordinates)

    @property
    def n_markers(self) -> int:
        return len(self.model.markers)

    @property
    def n_segments(self) -> int:
        return len(self.model.segments)

    @property
    def dtype(self) -> torch.dtype:
        return self.parent_R.dtype

    def to(self, dtype: torch.dtype) -> CompiledModel:
        """The same model with floating tensors in ``dtype`` (cached per dtype)."""
        if dtype == self.dtype:
            return self
        cache = self.__dict__.setdefault("_dtype_cache", {})
        if dtype not in cache:
            kw = {}
            for f in fields(self):
                v = getattr(self, f.name)
                if isinstance(v, torch.Tensor) and v.is_floating_point():
                    v = v.to(dtype)
                elif isinstance(v, FunctionBank):
                    v = v.to(dtype)
                kw[f.name] = v
            cache[dtype] = CompiledModel(**kw)
        return cache[dtype]

    def default_q(self, batch: int = 1) -> torch.Tensor:
        """``(batch, C)`` default coordinate values."""
        return self.coord_default.unsqueeze(0).expand(batch, -1).clone()

    def drivers(self, active: torch.Tensor) -> torch.Tensor:
        """Coordinate driving each step given free coordinates ``active (B, C)`` -> ``(B, K)``.

        A step is driven by its own coordinate if active, else by its first
        active fallback, else by its own coordinate (which then sits at its
        locked value).  Constant steps get index 0 (their value ignores q).
        """
        B = active.shape[0]
        own = self.step_coord.clamp_min(0)
        drv = own.unsqueeze(0).expand(B, -1).clone()
        if self.step_fallbacks.shape[1] == 0:
            return drv
        chosen = active[:, own] & (self.step_coord >= 0)
        for f in range(self.step_fallbacks.shape[1]):
            fb = self.step_fallbacks[:, f]
            ok = (fb >= 0) & ~chosen
            fb_active = active[:, fb.clamp_min(0)] & ok
            drv = torch.where(fb_active, fb.clamp_min(0).unsqueeze(0).expand(B, -1), drv)
            chosen = chosen | fb_active
        return drv


def _levels(model: Model, parent_seg: Sequence[int], child_seg: Sequence[int]):
    """Joints grouped by depth, each level sorted by the position of its parent in the level
    above, so that a level's parents are often one contiguous slice (a view, no gather)."""
    depth = {0: 0}
    joint_depth = []
    for p, c in zip(parent_seg, child_seg):
        depth[c] = depth[p] + 1
        joint_depth.append(depth[c])
    n_levels = max(joint_depth, default=0)
    child_joint = {c: j for j, c in enumerate(child_seg)}
    levels: list[list[int]] = []
    parent_pos: list[list[int]] = []
    for lv in range(1, n_levels + 1):
        js = [j for j, d in enumerate(joint_depth) if d == lv]
        if lv == 1:
            pp = [-1] * len(js)
        else:
            prev = {j: i for i, j in enumerate(levels[-1])}
            pp = [prev[child_joint[parent_seg[j]]] for j in js]
            order = sorted(range(len(js)), key=lambda i: pp[i])
            js, pp = [js[i] for i in order], [pp[i] for i in order]
        levels.append(js)
        parent_pos.append(pp)
    # position of each segment in cat([root] + levels)
    pos = {0: 0}
    off = 1
    for js in levels:
        for i, j in enumerate(js):
            pos[child_seg[j]] = off + i
        off += len(js)
    perm = [pos[s] for s in range(len(model.segments))]
    return levels, parent_pos, perm


def _level_modes(parent_pos) -> tuple[tuple[str, int], ...]:
    """Per level: ("root", 0), ("slice", start) when its parents are a contiguous run of
    the previous level, else ("gather", 0)."""
    out = []
    for pp in parent_pos:
        if all(v < 0 for v in pp):
            out.append(("root", 0))
        elif pp == list(range(pp[0], pp[0] + len(pp))):
            out.append(("slice", pp[0]))
        else:
            out.append(("gather", 0))
    return tuple(out)


def compile_model(model: Model) -> CompiledModel:
    """Compile (and cache on the model object) the tensor form of ``model``."""
    cached = model.__dict__.get("_compiled")
    if cached is not None:
        return cached
    seg_ix = model.segment_index
    coord_ix = model.coordinate_index
    J = len(model.joints)
    parent_seg = [seg_ix[j.parent] for j in model.joints]
    child_seg = [seg_ix[j.child] for j in model.joints]
    levels, parent_pos, perm = _levels(model, parent_seg, child_seg)
    L = max([len(j.transforms) for j in model.joints] + [1])

    f64 = torch.float64
    parent_R = torch.tensor([j.parent_frame.rotation for j in model.joints], dtype=f64).reshape(J, 3, 3)
    parent_p = torch.tensor([j.parent_frame.translation for j in model.joints], dtype=f64).reshape(J, 3)
    child_R = torch.tensor([j.child_frame.rotation for j in model.joints], dtype=f64).reshape(J, 3, 3)
    child_p = torch.tensor([j.child_frame.translation for j in model.joints], dtype=f64).reshape(J, 3)

    steps = [(ji, si, t) for ji, j in enumerate(model.joints) for si, t in enumerate(j.transforms)]
    K = len(steps)
    Lf = max([len(t.fallbacks) for _, _, t in steps] + [0])
    step_joint = torch.tensor([s[0] for s in steps], dtype=torch.long)
    step_slot = torch.tensor([s[0] * L + s[1] for s in steps], dtype=torch.long)
    is_rot = torch.tensor([t.kind == "rotation" for _, _, t in steps], dtype=torch.bool)
    axis = torch.tensor([t.unit_axis for _, _, t in steps], dtype=f64).reshape(K, 3)
    scale_axis = torch.zeros(K, 3, dtype=f64)
    coord = torch.full((K,), -1, dtype=torch.long)
    fallbacks = torch.full((K, Lf), -1, dtype=torch.long)
    for k, (_, _, t) in enumerate(steps):
        if t.coordinate is not None:
            coord[k] = coord_ix[t.coordinate]
        for f, name in enumerate(t.fallbacks):
            fallbacks[k, f] = coord_ix[name]
        if t.kind == "translation" and not t.is_dof:
            # OpenSim SpatialTransform::scale: factor = |axis| . s_parent
            scale_axis[k] = axis[k].abs()
    # marker/step pairs: step k moves marker m iff m's segment lies in the subtree of k's joint
    Nseg = len(model.segments)
    subtree = np.zeros((Nseg, J), dtype=bool)
    joint_of_child = {c: j for j, c in enumerate(child_seg)}
    for s in range(Nseg):
        cur = s
        while cur != 0:
            j = joint_of_child[cur]
            subtree[s, j] = True
            cur = parent_seg[j]
    marker_seg = [seg_ix[m.segment] for m in model.markers]
    pm, pk = [], []
    for mi, s in enumerate(marker_seg):
        for k, (ji, _, t) in enumerate(steps):
            if t.coordinate is not None and subtree[s, ji]:
                pm.append(mi)
                pk.append(k)
    # slot program (see the field comments)
    n_steps = [len(j.transforms) for j in model.joints]
    jorder = sorted(range(J), key=lambda j: -n_steps[j])
    first_step: dict[int, int] = {}
    for k, (ji, _si, _) in enumerate(steps):
        first_step.setdefault(ji, k)
    slot_n, slot_steps, slot_rot, slot_tr = [], [], [], []
    for slot in range(max(n_steps + [0])):
        js = [j for j in jorder if n_steps[j] > slot]
        ks = [first_step[j] + slot for j in js]
        slot_n.append(len(js))
        slot_steps.append(torch.tensor(ks, dtype=torch.long))
        slot_rot.append(any(steps[k][2].kind == "rotation" for k in ks))
        slot_tr.append(any(steps[k][2].kind == "translation" for k in ks))
    child_any = any(not j.child_frame.is_identity for j in model.joints)
    flat_levels = [j for js in levels for j in js]
    pos_in_jorder = {j: i for i, j in enumerate(jorder)}
    pos_in_levels = {j: i for i, j in enumerate(flat_levels)}
    slot_order = torch.cat(slot_steps) if slot_steps else torch.zeros(0, dtype=torch.long)
    starts = [0]
    for n in slot_n:
        starts.append(starts[-1] + n)
    ax = axis
    aat = ax.unsqueeze(-1) * ax.unsqueeze(-2)
    zero = torch.zeros(K, dtype=f64)
    skew = torch.stack(
        [zero, -ax[:, 2], ax[:, 1], ax[:, 2], zero, -ax[:, 0], -ax[:, 1], ax[:, 0], zero], -1
    ).reshape(K, 3, 3)
    coords = model.coordinates
    cm = CompiledModel(
        jorder=torch.tensor(jorder, dtype=torch.long),
        slot_n=tuple(slot_n),
        slot_steps=tuple(slot_steps),
        slot_has_rot=tuple(slot_rot),
        slot_has_trans=tuple(slot_tr),
        child_frame_any=child_any,
        slot_order=slot_order,
        slot_start=tuple(starts),
        level_modes=_level_modes(parent_pos),
        level_order=torch.tensor([pos_in_jorder[j] for j in flat_levels], dtype=torch.long),
        level_joints=torch.tensor(flat_levels, dtype=torch.long),
        marker_pos=torch.tensor([perm[s_] for s_ in marker_seg], dtype=torch.long),
        slot_order_inverse=torch.argsort(slot_order),
        jorder_level_pos=torch.tensor([pos_in_levels[j] for j in jorder], dtype=torch.long),
        step_aat=aat,
        step_perp=torch.eye(3, dtype=f64) - aat,
        step_skew=skew,
        model=model,
        joint_parent_seg=torch.tensor(parent_seg, dtype=torch.long),
        joint_child_seg=torch.tensor(child_seg, dtype=torch.long),
        levels=tuple(torch.tensor(js, dtype=torch.long) for js in levels),
        level_parent_pos=tuple(torch.tensor(pp, dtype=torch.long) for pp in parent_pos),
        seg_perm=torch.tensor(perm, dtype=torch.long),
        n_slots=L,
        parent_R=parent_R,
        parent_p=parent_p,
        child_R=child_R,
        child_p=child_p,
        step_joint=step_joint,
        step_slot_flat=step_slot,
        step_is_rot=is_rot,
        step_axis=axis,
        step_scale_axis=scale_axis,
        step_coord=coord,
        step_fallbacks=fallbacks,
        step_functions=FunctionBank.build([t.function for _, _, t in steps]),
        marker_seg=torch.tensor(marker_seg, dtype=torch.long),
        marker_offset=torch.tensor([m.offset for m in model.markers], dtype=f64).reshape(-1, 3),
        pair_marker=torch.tensor(pm, dtype=torch.long),
        pair_step=torch.tensor(pk, dtype=torch.long),
        coord_default=torch.tensor([c.default for c in coords], dtype=f64),
        coord_min=torch.tensor([c.range[0] for c in coords], dtype=f64),
        coord_max=torch.tensor([c.range[1] for c in coords], dtype=f64),
        coord_clamped=torch.tensor([c.clamped for c in coords], dtype=torch.bool),
        coord_locked=torch.tensor([c.locked for c in coords], dtype=torch.bool),
        subtree=torch.from_numpy(subtree),
    )
    object.__setattr__(model, "_compiled", cm)
    return cm
