"""SIMM joint files (``.jnt``) -> :class:`~pipeline.model.spec.Model`.

The file goes through the acpp emulation (:mod:`.jnt_preprocess`) and is then
read token by token like SIMM's ``read_model_file`` (notes/SIMM_JNT.md §2;
:mod:`.jnt_read`): segments (markers, ``gait_scale``, ``mass``), joints,
gencoords and function blocks are kept; display objects are skipped.  Forward
references are allowed; this module checks names once everything is read and
builds the model, and every error names the original file line.

Kinematics (§3.1): a joint's steps run in its ``order``; ``t`` is ``tx, ty, tz``
along the x, y, z axes of the current frame, ``rK`` a body-fixed rotation
about ``axisK`` (normalised).  Constant steps equal to 0 are dropped; joint
frames stay identity.  Units (§2.4-2.6): SIMM works in degrees, so rotational
gencoord ranges/defaults, the x of functions of rotational gencoords and the
y of functions driving ``r`` steps are converted to radians with
:func:`~pipeline.model.spec.scale_function`.  Two-point functions become
:class:`Linear` (exact), so identity couplings are plain DOFs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from ..core.errors import ModelError
from .jnt_preprocess import preprocess_file
from .jnt_read import _DOFS, _ROUNDOFF, _Fn, _Gc, _Jnt, _Parser
from .spec import (
    Constant,
    Coordinate,
    Function,
    Joint,
    Linear,
    Marker,
    Model,
    PiecewiseLinear,
    ScaleGroup,
    Segment,
    Spline,
    Transform,
    check_model,
    order_joints,
    scale_function,
)

__all__ = ["load_jnt"]

log = logging.getLogger(__name__)

DEG = math.pi / 180.0
_T_AXES = {"tx": (1.0, 0.0, 0.0), "ty": (0.0, 1.0, 0.0), "tz": (0.0, 0.0, 1.0)}


def load_jnt(path: str | Path, *, defines: Mapping[str, object] | None = None) -> Model:
    """Load a SIMM joint file as a :class:`Model` (metres, radians, topological joints).

    ``defines`` act like acpp ``-D`` options (``{"LOWER_EXTREMITY": 0}``); only
    symbols the file guards with ``#ifndef`` can be changed that way.
    ``Model.metadata`` holds ``name``, ``defines``, ``symbols`` (every tested
    preprocessor symbol and its value), ``solver`` settings, ``gravity``,
    units, ``muscle_file``, function counts and ``warnings``.
    """
    src = str(Path(path))
    pre = preprocess_file(path, defines=defines)
    p = _Parser(pre.cursor(), src)
    p.parse()
    return _build(p, pre.warnings, pre.symbols, dict(defines or {}), src)


def _build(p: _Parser, pre_warnings, symbols, defines, src: str) -> Model:
    warnings = list(pre_warnings) + p.warnings
    if p.meta.get("length_units", "m") not in ("m", "meters", "metres", "meter", "metre"):
        raise ModelError(
            f"length_units {p.meta['length_units']!r} is not supported",
            path=src,
            fix="convert the model to metres",
        )
    if "ground" not in p.segments:
        raise ModelError(
            "no 'beginsegment ground' block", path=src, fix="SIMM models are rooted at a segment named ground"
        )
    used: set[int] = set()
    for jnt in p.joints.values():
        for end in (jnt.parent, jnt.child):
            if end not in p.segments:
                raise ModelError(
                    f"joint {jnt.name!r} names unknown segment {end!r}",
                    path=src,
                    line=jnt.line,
                    fix="define it with beginsegment or fix the name",
                )
        for dof in jnt.dofs.values():
            if dof.fnum is None:
                continue
            fn = p.functions.get(dof.fnum)
            if fn is None:
                raise ModelError(
                    f"joint {jnt.name!r} uses undefined function f{dof.fnum}",
                    path=src,
                    line=dof.line,
                    fix=f"add a beginfunction f{dof.fnum}",
                )
            if fn.kind in ("step", "gcv"):
                raise ModelError(
                    f"function f{dof.fnum} is a {fn.kind} function; unsupported (joint {jnt.name!r})",
                    path=src,
                    line=dof.line,
                    fix="use beginfunction/beginnaturalcubicspline/beginlinearfunction",
                )
            if dof.gencoord not in p.gencoords:
                raise ModelError(
                    f"function f{dof.fnum}({dof.gencoord}) in joint {jnt.name!r} "
                    f"references missing gencoord {dof.gencoord!r}",
                    path=src,
                    line=dof.line,
                    fix="define it with begingencoord or fix the name",
                )
            used.add(dof.fnum)
    for fnum, line in p.restraints:
        if fnum not in p.functions:
            raise ModelError(f"restraint uses undefined function f{fnum}", path=src, line=line)
        used.add(fnum)
    _check_tree(p, src)

    kinds = _gencoord_kinds(p)
    joints = [_joint(j, p.functions, kinds, src) for j in p.joints.values()]
    driven = {t.coordinate for j in joints for t in j.transforms}
    coords = []
    for gc in p.gencoords.values():
        if gc.name not in driven:
            warnings.append(f"line {gc.line}: gencoord {gc.name!r} drives no joint")
        coords.append(_coordinate(gc, kinds.get(gc.name, "translational"), warnings))

    groups: dict[str, ScaleGroup] = {}
    markers: list[Marker] = []
    seen: dict[str, str] = {}
    for seg in p.segments.values():
        if seg.gait:
            ref, size, line = seg.gait
            if ref in groups and groups[ref].reference_size != size:
                raise ModelError(
                    f"gait_scale {ref} of segment {seg.name!r} gives {size}, other "
                    f"segments {groups[ref].reference_size}",
                    path=src,
                    line=line,
                    fix="one reference size per gait_scale name",
                )
            groups.setdefault(ref, ScaleGroup(ref, size))
        for name, offset, weight, fixed, line in seg.markers:
            if name in seen:
                new = f"{name}@{seg.name}"
                warnings.append(
                    f"line {line}: marker {name!r} also on segment {seen[name]!r}; "
                    f"this one is renamed {new!r}"
                )
                name = new
            seen.setdefault(name, seg.name)
            markers.append(Marker(name, seg.name, offset, weight, fixed))
    segments = [Segment(s.name, s.gait[0] if s.gait else None, None, s.mass) for s in p.segments.values()]
    segments.sort(key=lambda s: s.name != "ground")

    for w in warnings:
        log.warning("%s: %s", src, w)
    meta = dict(p.meta)
    meta.update(
        format="SIMM joint file",
        defines=defines,
        symbols=dict(symbols),
        functions_defined=len(p.functions),
        functions_referenced=len(used),
        warnings=tuple(warnings),
    )
    meta.setdefault("name", Path(src).stem)
    model = Model(
        str(meta["name"]),
        tuple(segments),
        order_joints(joints, "ground", source=src),
        tuple(coords),
        tuple(markers),
        tuple(groups.values()),
        source=src,
        metadata=meta,
    )
    check_model(model)
    return model


def _check_tree(p: _Parser, src: str) -> None:
    """Tree errors with file lines (spec.order_joints repeats them without)."""
    parent_joint: dict[str, _Jnt] = {}
    for j in p.joints.values():
        if j.child == "ground":
            raise ModelError(
                f"joint {j.name!r} makes ground a child",
                path=src,
                line=j.line,
                fix="write segments PARENT CHILD with ground first",
            )
        if j.child in parent_joint:
            raise ModelError(
                f"segment {j.child!r} is the child of joints {parent_joint[j.child].name!r} and {j.name!r}",
                path=src,
                line=j.line,
                fix="each segment hangs from exactly one joint "
                "(SIMM loops and reversed joints are not supported)",
            )
        parent_joint[j.child] = j  # type: ignore[index]
    for seg in p.segments.values():
        chain, cur = [seg.name], seg.name
        while cur != "ground":
            if cur not in parent_joint:
                raise ModelError(
                    f"segment {cur!r} has no joint connecting it to ground",
                    path=src,
                    line=p.segments[cur].line,
                    fix="add a joint with it as child",
                )
            cur = parent_joint[cur].parent  # type: ignore[assignment]
            if cur in chain:
                cycle = chain[chain.index(cur) :] + [cur]
                raise ModelError(
                    f"cycle in the segment tree: {' <- '.join(cycle)}",
                    path=src,
                    line=parent_joint[cur].line,
                    fix="remove one joint of the loop",
                )
            chain.append(cur)


def _gencoord_kinds(p: _Parser) -> dict[str, str]:
    """SIMM ``determine_gencoord_type``: first 2-point slope-+-1 DOF through x0 = y0 wins."""
    kinds: dict[str, str] = {}
    rot: set[str] = set()
    for j in p.joints.values():
        for d in _DOFS:
            dof = j.dofs[d]
            if dof.gencoord is None:
                continue
            if d[0] == "r":
                rot.add(dof.gencoord)
            f = p.functions[dof.fnum]  # type: ignore[index]
            if dof.gencoord in kinds or len(f.x) != 2 or abs(f.x[0] - f.y[0]) > _ROUNDOFF:
                continue
            slope = (f.y[1] - f.y[0]) / (f.x[1] - f.x[0])
            if abs(abs(slope) - 1.0) <= _ROUNDOFF:
                kinds[dof.gencoord] = "rotational" if d[0] == "r" else "translational"
    for g in rot:
        kinds.setdefault(g, "rotational")
    return kinds


def _joint(j: _Jnt, functions: dict[int, _Fn], kinds: dict[str, str], src: str) -> Joint:
    steps = []
    for step in j.order:
        for d in ("tx", "ty", "tz") if step == "t" else (step,):
            dof, rotation = j.dofs[d], d[0] == "r"
            if dof.fnum is None and dof.value == 0.0:
                continue  # identity step
            if rotation and int(d[1]) not in j.axes:
                raise ModelError(
                    f"joint {j.name!r}: {d} is used but axis{d[1]} is not given",
                    path=src,
                    line=j.line,
                    fix=f"add axis{d[1]} x y z",
                )
            axis = j.axes[int(d[1])] if rotation else _T_AXES[d]
            kind: Literal["rotation", "translation"] = "rotation" if rotation else "translation"
            if dof.fnum is None:
                steps.append(Transform(kind, axis, Constant(dof.value * (DEG if rotation else 1))))
                continue
            fn = functions[dof.fnum]
            xs = DEG if kinds.get(dof.gencoord) == "rotational" else 1.0  # type: ignore[arg-type]
            raw: Function
            if len(fn.x) == 2:
                slope = (fn.y[1] - fn.y[0]) / (fn.x[1] - fn.x[0])
                raw = Linear(slope, fn.y[0] - slope * fn.x[0])
            else:
                raw = (Spline if fn.kind == "spline" else PiecewiseLinear)(fn.x, fn.y)
            f = scale_function(raw, x=xs, y=DEG if rotation else 1.0)
            steps.append(Transform(kind, axis, f, dof.gencoord))
    return Joint(j.name, j.parent, j.child, tuple(steps))  # type: ignore[arg-type]


def _coordinate(gc: _Gc, kind: str, warnings: list[str]) -> Coordinate:
    lo, hi = gc.range  # type: ignore[misc]
    # SIMM init_gencoords: the default if inside the range, else 0 if inside, else range start
    if gc.default is not None and lo <= gc.default <= hi:
        value = gc.default
    else:
        if gc.default is not None:
            warnings.append(
                f"line {gc.line}: default_value {gc.default} of gencoord "
                f"{gc.name!r} is outside its range [{lo}, {hi}]"
            )
        value = 0.0 if lo <= 0.0 <= hi else lo
    u = DEG if kind == "rotational" else 1.0
    return Coordinate(gc.name, kind, value * u, (lo * u, hi * u), gc.clamped, gc.locked)  # type: ignore[arg-type]
