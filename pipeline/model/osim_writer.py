"""Write a (scaled) :class:`~pipeline.model.spec.Model` as an OpenSim 4.0 ``.osim``.

Mapping (docs/osim.md has the details and the reasons):

* Each joint's step sequence is cut into **chunks** that one CustomJoint can
  express: up to three pairwise non-collinear translations, then up to three
  pairwise non-collinear rotations (CustomJoint applies its translations, in the
  parent joint frame, before its rotations).  A step that does not fit starts a new
  chunk, e.g. a SIMM ``r1 r3 r2 t`` joint or four rotations.  Chunk k > 1 hangs
  from a **massless intermediate body** ``<joint>_link<k-1>`` through the joint
  ``<joint>_<k>``; the first keeps the joint's name and parent frame, the last
  carries the child frame.  A chunk without any coordinate-driven step is folded
  into the next joint's parent offset frame; a joint with no driven step at all
  becomes a WeldJoint.
* Unused TransformAxis slots get Constant 0 and axes chosen non-collinear with the
  used ones (OpenSim rejects collinear axes even on placeholders).
* OpenSim lets a coordinate drive only its own joint.  A coordinate is owned by
  the first written joint that uses it as a plain DOF (else the first that uses it);
  any other joint it drives gets a dependent coordinate ``<joint>_<coordinate>``
  tied to it by an identity ``CoordinateCouplerConstraint`` (the step's own
  function stays on the TransformAxis).
* Scaling (``scale (Nseg, 3)``, ``offsets (M, 3)``) is baked into the geometry by
  :func:`pipeline.model.scaling.scaled_model` (spec.py's rule), so OpenSim sees
  plain numbers, no MultiplierFunctions.
* Bodies without a mass get 1 kg and a 0.01 kg m^2 diagonal inertia (placeholders:
  the pipeline is kinematic); intermediate bodies are massless.  ``template``
  (a 4.0 ``.osim``) supplies mass, mass centre (scaled), inertia and display
  geometry (scale factors multiplied) for bodies of the same name.
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np

from ..core.atomic import atomic_write
from ..core.errors import ModelError
from ..core.rotations import euler_xyz
from .functions import evaluate
from .osim_joints import _chunks, _complete, _frame_of, _matrix, _step_frame
from .scaling import scaled_model
from .spec import (
    Composed,
    Constant,
    Coordinate,
    Expression,
    Frame,
    Function,
    GCVSpline,
    Linear,
    Model,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    Sine,
    Spline,
    Step,
    Transform,
)

__all__ = ["write_osim", "OsimWriteResult"]


@dataclass(frozen=True)
class OsimWriteResult:
    """What :func:`write_osim` wrote.

    ``dependent`` maps each added dependent coordinate to the (written) model
    coordinate it mirrors; ``links`` names the intermediate bodies; ``renamed``
    maps original names to the names written (OpenSim forbids whitespace and
    ``\\ / * +``); ``warnings`` what could not be carried over (also logged).
    """

    path: Path
    dependent: dict[str, str]
    links: tuple[str, ...]
    renamed: dict[str, str]
    warnings: tuple[str, ...]


def _num(v: float) -> str:
    return repr(float(v))


def _vec(v) -> str:
    return " ".join(_num(x) for x in v)


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrib) -> ET.Element:
    el = ET.SubElement(parent, tag, attrib)
    if text is not None:
        el.text = text
    return el


def _function(parent: ET.Element, f: Function, name: str | None = "function") -> None:
    """One function element (4.0 style: ``name="function"`` on a TransformAxis)."""
    attrib = {"name": name} if name else {}

    def el(tag: str, **values) -> ET.Element:
        e = _sub(parent, tag, **attrib)
        for k, v in values.items():
            _sub(e, k, v)
        return e

    if isinstance(f, Constant):
        el("Constant", value=_num(f.value))
    elif isinstance(f, Linear):
        el("LinearFunction", coefficients=f"{_num(f.slope)} {_num(f.intercept)}")
    elif isinstance(f, Polynomial):
        el("PolynomialFunction", coefficients=_vec(f.coefficients))
    elif isinstance(f, (Spline, PiecewiseLinear, PiecewiseConstant)):
        tag = {Spline: "SimmSpline", PiecewiseLinear: "PiecewiseLinearFunction"}.get(
            type(f), "PiecewiseConstantFunction"
        )
        el(tag, x=_vec(f.x), y=_vec(f.y))
    elif isinstance(f, GCVSpline) and f.scale != 1.0:  # the fit is of the unscaled y
        m = el("MultiplierFunction")
        _function(_sub(m, "function"), replace(f, scale=1.0), name=None)
        _sub(m, "scale", _num(f.scale))
    elif isinstance(f, GCVSpline):
        el(
            "GCVSpline",
            half_order=str((f.degree + 1) // 2),
            error_variance=_num(f.error_variance),
            x=_vec(f.x),
            y=_vec(f.y),
        )
    elif isinstance(f, Step):
        el(
            "StepFunction",
            transition_start_time=_num(f.start),
            transition_end_time=_num(f.end),
            start_value=_num(f.start_value),
            end_value=_num(f.end_value),
        )
    elif isinstance(f, Sine):
        el(
            "Sine",
            amplitude=_num(f.amplitude),
            omega=_num(f.omega),
            phase=_num(f.phase),
            offset=_num(f.offset),
        )
    elif isinstance(f, Expression):
        el("ExpressionBasedFunction", expression=f.expression, variables=f.variable)
    else:  # Composed is written as coupled coordinates by write_osim
        raise TypeError(f"cannot write {f!r} as one OpenSim function")


def _resolve_fallbacks(model: Model, active, path: Path) -> tuple[Model, list[str]]:
    """Bake one subject's active set into the steps; drop ``fallbacks``."""
    steps = [t for j in model.joints for t in j.transforms if t.fallbacks]
    if active is None:
        note = [
            f"{len(steps)} step(s) have fallbacks, which OpenSim cannot express; written "
            "with every coordinate free (pass active= to write one subject's set)"
        ]
        on = dict.fromkeys(model.coordinate_index, True)
    else:
        a = np.asarray(active, dtype=bool)
        if a.shape != (len(model.coordinates),):
            raise ModelError(f"active must be ({len(model.coordinates)},), got {a.shape}", path=path)
        on = dict(zip(model.coordinate_index, a.tolist()))
        note = []

    def drive(t: Transform) -> Transform:
        if t.coordinate is None or on[t.coordinate]:
            return replace(t, fallbacks=())
        fb = next((f for f in t.fallbacks if on[f]), None)
        return replace(t, coordinate=fb or t.coordinate, fallbacks=())

    joints = tuple(replace(j, transforms=tuple(drive(t) for t in j.transforms)) for j in model.joints)
    coords = tuple(c if on[c.name] else replace(c, locked=True) for c in model.coordinates)
    return replace(model, joints=joints, coordinates=coords), (note if steps else [])


def _valid_names(model: Model, path: Path) -> tuple[Model, dict[str, str], list[str]]:
    """Replace characters OpenSim rejects in names (whitespace, \\ / * +) by ``_``."""
    renamed: dict[str, str] = {}
    warnings: list[str] = []

    def fix(what: str, name: str, table: dict[str, str]) -> str:
        new = re.sub(r"[\s\\/*+]", "_", name)
        if not new:
            raise ModelError(f"{what} with an empty name", path=path)
        if new != name:
            renamed[name] = new  # reported once by write_osim (INFO) and on the result
        if new in table.values() and table.get(name) != new:
            raise ModelError(
                f"{what} names {name!r} and another one both become {new!r}",
                path=path,
                fix="rename one of them",
            )
        table[name] = new
        return new

    seg: dict[str, str] = {}
    crd: dict[str, str] = {}
    jnt: dict[str, str] = {}
    mrk: dict[str, str] = {}
    segments = tuple(replace(x, name=fix("segment", x.name, seg)) for x in model.segments)
    coords = tuple(replace(x, name=fix("coordinate", x.name, crd)) for x in model.coordinates)
    joints = tuple(
        replace(
            j,
            name=fix("joint", j.name, jnt),
            parent=seg[j.parent],
            child=seg[j.child],
            transforms=tuple(
                replace(
                    t,
                    coordinate=crd.get(t.coordinate) if t.coordinate else None,
                    fallbacks=tuple(crd[f] for f in t.fallbacks),
                )
                for t in j.transforms
            ),
        )
        for j in model.joints
    )
    markers = tuple(
        replace(m, name=fix("marker", m.name, mrk), segment=seg[m.segment]) for m in model.markers
    )
    name = re.sub(r"[\s\\/*+]", "_", model.name) or "model"
    return (
        replace(model, name=name, segments=segments, coordinates=coords, joints=joints, markers=markers),
        renamed,
        warnings,
    )


def write_osim(
    model: Model,
    path: str | Path,
    *,
    scale=None,
    offsets=None,
    template: str | Path | None = None,
    active=None,
) -> OsimWriteResult:
    """Write ``model`` (optionally scaled) as a 4.0 ``.osim`` that OpenSim 4.6 loads.

    ``scale (Nseg, 3)`` per-segment factors and ``offsets (M, 3)`` marker offsets
    in the scaled segment frames follow :func:`pipeline.model.scaling.scaled_model`.
    ``active (C,)`` bool: one subject's free coordinates (as ``fk(..., active=)``);
    a step of an inactive coordinate is driven by its first active fallback, and an
    inactive coordinate that still drives a step is written locked.  Without
    ``active`` every coordinate is free and fallbacks are dropped (with a warning).
    Returns an :class:`OsimWriteResult`.  The file is written atomically.
    """
    p = Path(path)
    if scale is not None or offsets is not None:
        s = np.ones((len(model.segments), 3)) if scale is None else np.asarray(scale, float)
        try:
            model = scaled_model(model, s, offsets, name=model.name)
        except ValueError as e:
            raise ModelError(f"cannot scale model {model.name!r}: {e}", path=p) from None
    else:
        s = np.ones((len(model.segments), 3))
    model, fallback_note = _resolve_fallbacks(model, active, p)
    model, renamed, warnings = _valid_names(model, p)
    warnings[:0] = fallback_note
    root_name = model.segments[0].name
    seg_ix = model.segment_index

    def frame_path(seg: str) -> str:
        return "/ground" if seg == root_name else f"/bodyset/{seg}"

    # 1. cut joints into CustomJoint-sized pieces: (name, parent, child, steps, pframe, cframe)
    pieces: list[tuple[str, str, str, list[Transform], Frame, Frame]] = []
    links: list[str] = []
    for j in model.joints:
        chunks = _chunks(j.transforms)
        driven = [c for c in chunks if any(t.coordinate is not None for t in c)]
        pending = _matrix(j.parent_frame)
        parent, k = j.parent, 0
        for n, c in enumerate(chunks):
            if not any(t.coordinate is not None for t in c):
                pending = pending @ _matrix(_step_frame(c))
                continue
            k += 1
            last = c is driven[-1]
            child = j.child if last else f"{j.name}_link{k}"
            if not last:
                links.append(child)
            tail = Frame()
            if last:  # constants after the last driven chunk, folded into the child frame
                rest = [t for cc in chunks[n + 1 :] for t in cc]
                tail = _step_frame(rest) if rest else Frame()
                tail = _frame_of(_matrix(j.child_frame) @ np.linalg.inv(_matrix(tail)))
            pieces.append((j.name if k == 1 else f"{j.name}_{k}", parent, child, c, _frame_of(pending), tail))
            pending, parent = np.eye(4), child
        if not driven:
            pieces.append((j.name, j.parent, j.child, [], _frame_of(pending), j.child_frame))

    # 2. coordinate ownership: first piece using it as a DOF, else first using it directly
    #    (a Composed step uses it only through couplers); a coordinate used only through
    #    couplers is held by a placeholder axis of the first piece that uses it
    owner: dict[str, str] = {}
    for want_dof in (True, False):
        for name, _, _, steps, _, _ in pieces:
            for t in steps:
                cn = t.coordinate
                direct = cn is not None and not isinstance(t.function, Composed)
                if cn is not None and direct and cn not in owner and (t.is_dof or not want_dof):
                    owner[cn] = name
    held: dict[str, str] = {}
    for name, _, _, steps, _, _ in pieces:
        for t in steps:
            if t.coordinate is not None and t.coordinate not in owner:
                owner[t.coordinate] = held[t.coordinate] = name
    # OpenSim orders coordinates by joint: list joints by their first owned coordinate
    # so that a model read back has (as far as possible) the original order
    cix = model.coordinate_index
    first = {
        name: min((cix[c] for c, o in owner.items() if o == name), default=len(cix)) for name, *_ in pieces
    }
    pieces.sort(key=lambda pc: first[pc[0]])
    coords = {c.name: c for c in model.coordinates}
    unused = [c for c in coords if c not in owner]
    if unused:
        warnings.append(f"coordinates that drive nothing are not written: {unused}")
    dependent: dict[str, str] = {}
    couplers: list[tuple[str, str, Function]] = []  # (dependent, independent, function) in order

    # 3. XML
    doc = ET.Element("OpenSimDocument", Version="40000")
    mel = _sub(doc, "Model", name=model.name)
    _sub(mel, "credits", f"written by mocap-pipeline from {model.source or model.name}")
    _sub(mel, "length_units", "meters")
    _sub(mel, "force_units", "N")
    _sub(mel, "gravity", "0 -9.8066499999999994 0")
    _sub(mel, "Ground", name="ground")
    bodies = _sub(_sub(mel, "BodySet", name="bodyset"), "objects")
    tmpl = _template_bodies(template, p) if template is not None else {}
    for seg in model.segments[1:]:
        b = _sub(bodies, "Body", name=seg.name)
        si = s[seg_ix[seg.name]]
        if seg.name in tmpl:
            _copy_template(b, tmpl[seg.name], si)
        else:
            _sub(b, "mass", _num(seg.mass if seg.mass is not None else 1.0))
            _sub(b, "mass_center", "0 0 0")
            _sub(b, "inertia", "0.01 0.01 0.01 0 0 0")
    for name in links:
        b = _sub(bodies, "Body", name=name)
        _sub(b, "mass", "0")
        _sub(b, "mass_center", "0 0 0")
        _sub(b, "inertia", "0 0 0 0 0 0")
    jobj = _sub(_sub(mel, "JointSet", name="jointset"), "objects")
    for name, parent, child, steps, pf, cf in pieces:
        jel = _sub(jobj, "CustomJoint" if steps else "WeldJoint", name=name)
        _sub(jel, "socket_parent_frame", f"{parent}_offset")
        _sub(jel, "socket_child_frame", f"{child}_offset")
        trans = [t for t in steps if t.kind == "translation"]
        rots = [t for t in steps if t.kind == "rotation"]
        slots, decl = _axes(name, rots, trans, owner, held, coords, couplers, dependent, p)
        if steps:
            cel = _sub(jel, "coordinates")
            for lname, c, is_dep in decl:
                _coordinate(cel, c, lname, is_dep)
        frames = _sub(jel, "frames")
        for fname, seg_name, fr in ((f"{parent}_offset", parent, pf), (f"{child}_offset", child, cf)):
            fe = _sub(frames, "PhysicalOffsetFrame", name=fname)
            _sub(fe, "socket_parent", frame_path(seg_name))
            _sub(fe, "translation", _vec(fr.translation))
            _sub(fe, "orientation", _vec(euler_xyz(fr.rotation)))
        if steps:
            st = _sub(jel, "SpatialTransform")
            for kind, used in (("rotation", rots), ("translation", trans)):
                axes = _complete([t.unit_axis for t in used])
                for i in range(3):
                    ta = _sub(st, "TransformAxis", name=f"{kind}{i + 1}")
                    cname, fn = slots[f"{kind}{i + 1}"]
                    _sub(ta, "coordinates", cname or "")
                    _sub(ta, "axis", _vec(axes[i]))
                    _function(ta, fn)
    cons = _sub(_sub(mel, "ConstraintSet", name="constraintset"), "objects")
    for dep, ind, fn in couplers:
        ce = _sub(cons, "CoordinateCouplerConstraint", name=f"{dep}_coupler")
        _function(_sub(ce, "coupled_coordinates_function"), fn, name=None)
        _sub(ce, "independent_coordinate_names", ind)
        _sub(ce, "dependent_coordinate_name", dep)
    mobj = _sub(_sub(mel, "MarkerSet", name="markerset"), "objects")
    for m in model.markers:
        me = _sub(mobj, "Marker", name=m.name)
        _sub(me, "socket_parent_frame", frame_path(m.segment))
        _sub(me, "location", _vec(m.offset))
        _sub(me, "fixed", "true" if m.fixed else "false")
    ET.indent(doc, space="\t")
    atomic_write(p, lambda tmp: ET.ElementTree(doc).write(tmp, encoding="UTF-8", xml_declaration=True))
    log = logging.getLogger(__name__)
    for w in warnings:
        log.warning("%s: %s", p, w)
    if renamed:  # expected for names with spaces; recorded on the result, not worth a warning
        log.info(
            "%s: %d name(s) written with '_' for characters OpenSim forbids: %s",
            p,
            len(renamed),
            ", ".join(f"{a!r}->{b!r}" for a, b in renamed.items()),
        )
    return OsimWriteResult(p, dependent, tuple(links), renamed, tuple(warnings))


def _axes(name, rots, trans, owner, held, coords, couplers, dependent, path):
    """TransformAxis contents of one piece and the coordinates it declares.

    Returns ``slots {"rotation1": (coordinate name or None, function), ...}`` and
    ``decl [(name, Coordinate, is_dependent)]`` in SpatialTransform order (OpenSim maps
    the ``<coordinates>`` list to mobilities by position).  A coordinate another piece
    owns gets an identity-coupled dependent ``<piece>_<coordinate>``; a Composed step
    ``f o g_k o ... o g_1`` of ``c`` a chain of dependents ``<piece>_<c>_<slot>_<i>``
    (``D_1 = g_1(c)``, ``D_i = g_i(D_{i-1})``), the last one driving the axis through
    ``f``.  Coordinates that drive no axis here (intermediate dependents, a coordinate
    used only through couplers) sit on free slots with ``LinearFunction 0 0``.
    ``couplers`` and ``dependent`` are extended in place.
    """
    slots: dict[str, tuple[str | None, Function]] = {}
    info: dict[str, tuple[Coordinate, bool]] = {}
    holders: list[str] = [c for c, h in held.items() if h == name]
    for c in holders:
        info[c] = (coords[c], False)

    def chain_coordinate(
        dname: str, c: str, fn_chain, kind: Literal["rotational", "translational"]
    ) -> Coordinate:
        base = coords[c]
        v = base.default
        for g in fn_chain:
            v = float(evaluate(g, v)[0])
        return Coordinate(dname, kind, v, (min(-10.0, v), max(10.0, v)), clamped=False)

    for kind, used in (("rotation", rots), ("translation", trans)):
        for i, t in enumerate(used):
            slot, c = f"{kind}{i + 1}", t.coordinate
            if c is None:
                slots[slot] = (None, t.function)
            elif isinstance(t.function, Composed):
                st = t.function.stages
                deps = [f"{name}_{c}_{kind[0]}{i + 1}_{k}" for k in range(1, len(st))]
                prev = c
                for k, (d, g) in enumerate(zip(deps, st[:-1])):
                    couplers.append((d, prev, g))
                    dependent[d] = c
                    info[d] = (
                        chain_coordinate(
                            d, c, st[: k + 1], "rotational" if kind == "rotation" else "translational"
                        ),
                        True,
                    )
                    prev = d
                holders += deps[:-1]
                slots[slot] = (deps[-1], st[-1])
            else:
                lname = c if owner[c] == name else f"{name}_{c}"
                if lname != c and lname not in dependent:
                    couplers.append((lname, c, Linear()))
                    dependent[lname] = c
                info[lname] = (coords[c], lname != c)
                slots[slot] = (lname, t.function)
    free = [f"rotation{i + 1}" for i in range(len(rots), 3)] + [
        f"translation{i + 1}" for i in range(len(trans), 3)
    ]
    if len(holders) > len(free):
        raise ModelError(
            f"joint {name!r}: {len(holders)} coordinate(s) {holders} need a free TransformAxis to exist in "
            f"OpenSim, but only {len(free)} are free",
            path=path,
            fix="split the joint or fold its coupling functions",
        )
    for slot in free:
        slots[slot] = (holders.pop(0), Linear(0.0, 0.0)) if holders else (None, Constant(0.0))
    order = [f"rotation{i}" for i in (1, 2, 3)] + [f"translation{i}" for i in (1, 2, 3)]
    decl, seen = [], set()
    for slot in order:
        cname = slots[slot][0]
        if cname is not None and cname not in seen:
            seen.add(cname)
            decl.append((cname, info[cname][0], info[cname][1]))
    return slots, decl


def _coordinate(parent: ET.Element, c, name: str, dependent: bool) -> None:
    el = _sub(parent, "Coordinate", name=name)
    _sub(el, "default_value", _num(c.default))
    _sub(el, "default_speed_value", "0")
    _sub(el, "range", f"{_num(c.range[0])} {_num(c.range[1])}")
    _sub(el, "clamped", "false" if dependent else str(c.clamped).lower())
    _sub(el, "locked", "false" if dependent else str(c.locked).lower())
    _sub(el, "is_free_to_satisfy_constraints", "true" if dependent else "false")


def _template_bodies(template: str | Path, out: Path) -> dict[str, ET.Element]:
    try:
        root = ET.parse(template).getroot()
    except (OSError, ET.ParseError) as e:
        raise ModelError(f"cannot read template model: {e}", path=template) from None
    if not root.get("Version", "0").isdigit() or int(root.get("Version", "0")) < 40000:
        raise ModelError(
            "the template must be a 4.0 .osim (OpenSimDocument Version >= 40000)",
            path=template,
            fix="open and re-save it with OpenSim 4",
        )
    return {b.get("name", ""): b for b in root.iterfind("./Model/BodySet/objects/Body")}


def _copy_template(dst: ET.Element, src: ET.Element, s: np.ndarray) -> None:
    for tag in ("mass", "mass_center", "inertia", "attached_geometry"):
        el = src.find(tag)
        if el is None:
            continue
        el = ET.fromstring(ET.tostring(el))  # deep copy
        if tag == "mass_center":
            el.text = _vec(np.array([float(v) for v in (el.text or "").split()]) * s)
        for sf in el.iter("scale_factors"):
            sf.text = _vec(np.array([float(v) for v in (sf.text or "").split()]) * s)
        dst.append(el)
