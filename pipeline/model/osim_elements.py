"""OpenSim model XML elements -> :mod:`.spec` parts, shared by both layouts of :mod:`.osim`.

Functions (every ``Function`` type OpenSim 4.x serialises in a TransformAxis or a
CoordinateCouplerConstraint, and the 2.x/3.x spellings; docs/osim.md §1 has the table),
a CustomJoint's SpatialTransform, the fixed-axis joints, coordinates, markers and
coordinate couplers.  A SpatialTransform becomes the step sequence
``[t1, t2, t3, r1, r2, r3]`` (translations along the parent joint-frame axes, then
successive body-fixed rotations); Constant-0 placeholder axes are dropped and axes
are normalised.  Values are taken as they are (OpenSim files are in radians and
metres).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..core.xml_lines import El, XmlReader
from .spec import (
    Constant,
    Coordinate,
    Expression,
    Frame,
    Function,
    GCVSpline,
    Linear,
    Marker,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    Sine,
    Spline,
    Step,
    Transform,
    scale_function,
)

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
_AXIS_DEFAULTS = {
    "rotation1": X,
    "rotation2": Y,
    "rotation3": Z,
    "translation1": X,
    "translation2": Y,
    "translation3": Z,
}
#: function element tags read (OpenSim 4.x names, then the renamed 2.x/3.x spellings)
FUNCTION_TAGS = (
    "Constant",
    "LinearFunction",
    "PolynomialFunction",
    "SimmSpline",
    "NaturalCubicSpline",
    "natCubicSpline",
    "GCVSpline",
    "PiecewiseLinearFunction",
    "PiecewiseConstantFunction",
    "StepFunction",
    "Sine",
    "MultiplierFunction",
    "ExpressionBasedFunction",
)
_SUPPORTED_FUNCTIONS = ", ".join(FUNCTION_TAGS[:4] + FUNCTION_TAGS[6:])
#: OpenSim Functions that are not functions of one coordinate value (a TransformAxis or
#: coupler cannot use them as such), with what to do instead
_OTHER_FUNCTIONS = {
    "MultivariatePolynomialFunction": "several coordinates drive it; express the coupling "
    "with one coordinate per function (e.g. a PolynomialFunction of one coordinate)",
    "ActiveForceLengthCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "FiberForceLengthCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "FiberCompressiveForceLengthCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "FiberCompressiveForceCosPennationCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "ForceVelocityCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "ForceVelocityInverseCurve": "it is a muscle curve; tabulate it as a SimmSpline",
    "TendonForceLengthCurve": "it is a muscle curve; tabulate it as a SimmSpline",
}
#: child elements of a TransformAxis / coupler that are properties, not the function
_NOT_FUNCTIONS = {
    "coordinates",
    "axis",
    "independent_coordinate_names",
    "dependent_coordinate_name",
    "scale_factor",
    "isEnforced",
    "isDisabled",
    "name",
    "scale",
    "is_rotation",
    "motion_type",
}
# Fixed-axis joints: (kind, axis, index into the joint's coordinate list), applied in
# this order.  Translations come first and are along the parent joint frame F.
_SIMPLE_JOINTS: dict[str, tuple[tuple[str, tuple[float, float, float], int], ...]] = {
    "WeldJoint": (),
    "PinJoint": (("rotation", Z, 0),),
    "SliderJoint": (("translation", X, 0),),
    "UniversalJoint": (("rotation", X, 0), ("rotation", Y, 1)),
    "BallJoint": (("rotation", X, 0), ("rotation", Y, 1), ("rotation", Z, 2)),
    "GimbalJoint": (("rotation", X, 0), ("rotation", Y, 1), ("rotation", Z, 2)),
    "FreeJoint": (
        ("translation", X, 3),
        ("translation", Y, 4),
        ("translation", Z, 5),
        ("rotation", X, 0),
        ("rotation", Y, 1),
        ("rotation", Z, 2),
    ),
    "PlanarJoint": (("translation", X, 1), ("translation", Y, 2), ("rotation", Z, 0)),
}


def _vector(rd: XmlReader, el: El) -> tuple[float, ...]:
    """A number list as OpenSim writes it: ``1 2 3`` or SimTK's ``~[1,2,3]``."""
    text = el.text.strip()
    if text.startswith("~[") and text.endswith("]"):
        text = text[2:-1]
    try:
        vals = tuple(float(v) for v in re.split(r"[\s,]+", text) if v)
    except ValueError:
        raise rd.fail(el, f"<{el.tag}>: not a number list: {el.text[:60]!r}") from None
    if not all(np.isfinite(vals)):
        raise rd.fail(el, f"<{el.tag}>: non-finite number in {el.text[:60]!r}")
    return vals


def _knots(rd: XmlReader, el: El) -> tuple[tuple[float, ...], tuple[float, ...]]:
    x, y = _vector(rd, rd.child(el, "x")), _vector(rd, rd.child(el, "y"))
    if len(x) != len(y):
        raise rd.fail(el, f"<{el.tag}> has {len(x)} x but {len(y)} y values", "give as many x as y")
    return x, y


def _function(rd: XmlReader, el: El) -> Function:
    """One OpenSim function element (any supported type) as a spec function."""
    tag = el.tag
    try:
        if tag == "Constant":
            return Constant(rd.number(el, "value", 0.0))
        if tag == "LinearFunction":
            c = el.find("coefficients")
            a, b = _vector(rd, c) if c is not None else (1.0, 0.0)
            if c is not None and len(_vector(rd, c)) != 2:
                raise rd.fail(c, "<LinearFunction> needs 2 coefficients (slope intercept)")
            return Linear(a, b)
        if tag == "PolynomialFunction":  # SimTK::Function::Polynomial, highest power first
            c = el.find("coefficients")
            return Polynomial(_vector(rd, c) if c is not None else (1.0,))
        if tag in ("SimmSpline", "NaturalCubicSpline", "natCubicSpline"):
            return Spline(*_knots(rd, el))  # OpenSim renames the latter two to SimmSpline
        if tag == "PiecewiseLinearFunction":
            return PiecewiseLinear(*_knots(rd, el))
        if tag == "PiecewiseConstantFunction":
            return PiecewiseConstant(*_knots(rd, el))
        if tag == "GCVSpline":
            half = rd.number(el, "half_order", 0.0)
            if half != int(half) or half < 1:
                raise rd.fail(
                    el,
                    f"<GCVSpline> half_order {half:g}: OpenSim cannot fit it (degree 2*half_order-1)",
                    "give <half_order> 1 (linear), 2 (cubic), 3 (quintic) or 4 (heptic)",
                )
            x, y = _knots(rd, el)
            return GCVSpline(2 * int(half) - 1, x, y, rd.number(el, "error_variance", 0.0))
        if tag == "StepFunction":
            if el.find("x") is not None or el.find("y") is not None:
                raise rd.fail(
                    el,
                    "<StepFunction> with <x>/<y> knots is the OpenSim 1.x/2.x step table; OpenSim 4 "
                    "ignores the knots and evaluates its default 0->1 step at 0.99..1.01",
                    "replace <StepFunction> by <PiecewiseConstantFunction> with the same <x> and <y>",
                )
            return Step(
                rd.number(el, "transition_start_time", 0.99),
                rd.number(el, "transition_end_time", 1.01),
                rd.number(el, "start_value", 0.0),
                rd.number(el, "end_value", 1.0),
            )
        if tag == "Sine":
            return Sine(
                rd.number(el, "amplitude", 1.0),
                rd.number(el, "omega", 1.0),
                rd.number(el, "phase", 0.0),
                rd.number(el, "offset", 0.0),
            )
        if tag == "MultiplierFunction":
            inner = _function_element(rd, el)
            if inner is None:
                raise rd.fail(el, "<MultiplierFunction> without an inner function", "add its <function>")
            return scale_function(_function(rd, inner), y=rd.number(el, "scale", 1.0))
        if tag == "ExpressionBasedFunction":
            names = rd.text(el, "variables", "").split()
            if len(names) > 1:
                raise rd.fail(
                    el,
                    f"<ExpressionBasedFunction> of {len(names)} variables {names}: a transform or "
                    "coupler function here has one argument",
                    "write it as a function of one variable",
                )
            return Expression(rd.text(el, "expression", ""), names[0] if names else "x")
    except ValueError as e:  # spec invariants (knot order, counts, expression syntax)
        raise rd.fail(el, f"<{tag}>: {e}", "fix the function's values") from None
    if tag in _OTHER_FUNCTIONS:
        raise rd.fail(el, f"function type <{tag}> is not supported here: {_OTHER_FUNCTIONS[tag]}")
    raise rd.fail(el, f"unsupported function type <{tag}>", f"use {_SUPPORTED_FUNCTIONS}")


def _function_element(rd: XmlReader, owner: El) -> El | None:
    """The function of a TransformAxis / MultiplierFunction / coupler, or None.

    4.0 writes it as a child named ``function`` (any type); 2.x/3.x (and the
    MultiplierFunction's own property) wrap it in ``<function>``; couplers use
    ``<coupled_coordinates_function>``.  Any other child that is not a known property
    is taken as the function, so an unknown type is reported, not ignored.
    """
    for wrap_tag in ("function", "coupled_coordinates_function"):
        wrap = owner.find(wrap_tag)
        if wrap is not None:
            kids = wrap.children
            if len(kids) > 1:
                raise rd.fail(wrap, f"<{wrap_tag}> holds more than one function", "keep one")
            return kids[0] if kids else None
    cands = [c for c in owner.children if c.tag not in _NOT_FUNCTIONS]
    named = [c for c in cands if c.attrib.get("name") == "function"] or cands
    if len(named) > 1:
        raise rd.fail(
            owner,
            f"<{owner.tag}> has several function-like children {[c.tag for c in named]}",
            "keep one function",
        )
    return named[0] if named else None


def _spatial_transform(rd: XmlReader, jel: El, jname: str, coords: set[str]) -> list[Transform]:
    st = rd.child(jel, "SpatialTransform")
    axes = {a.attrib.get("name"): a for a in st.findall("TransformAxis")}
    out: list[Transform] = []
    for name in ("translation1", "translation2", "translation3", "rotation1", "rotation2", "rotation3"):
        ta = axes.get(name)
        if ta is None:
            continue  # OpenSim fills a missing axis with Constant 0
        names = rd.text(ta, "coordinates", "").split()
        if len(names) > 1:
            raise rd.fail(
                ta,
                f"joint {jname!r} {name}: a TransformAxis driven by several "
                f"coordinates {names} is not supported",
                "express the coupling with one coordinate per axis",
            )
        coord = names[0] if names else None
        if coord is not None and coord not in coords:
            raise rd.fail(
                ta,
                f"joint {jname!r} {name}: unknown coordinate {coord!r}",
                f"define it in the joint's coordinates ({sorted(coords)})",
            )
        fel = _function_element(rd, ta)
        f = _function(rd, fel) if fel is not None else (Linear() if coord else Constant())
        if isinstance(f, Linear) and f.slope == 0.0:  # e.g. a placeholder axis holding a coordinate
            f = Constant(f.intercept)
        if isinstance(f, Constant):
            coord = None
            if f.value == 0.0:
                continue  # placeholder axis
        elif coord is None:
            raise rd.fail(
                ta,
                f"joint {jname!r} {name}: a non-constant function needs a coordinate",
                "name the coordinate in <coordinates>",
            )
        axis = rd.vec3(ta, "axis", _AXIS_DEFAULTS[name])
        n = float(np.linalg.norm(axis))
        if not n > 1e-12:
            raise rd.fail(ta, f"joint {jname!r} {name}: zero axis")
        kind = "rotation" if name.startswith("rotation") else "translation"
        out.append(Transform(kind, tuple(v / n for v in axis), f, coord))  # type: ignore[arg-type]
    return out


def _transforms(rd: XmlReader, jel: El, jname: str, coord_names: list[str]) -> list[Transform]:
    if jel.tag == "CustomJoint":
        return _spatial_transform(rd, jel, jname, set(coord_names))
    if jel.tag not in _SIMPLE_JOINTS:
        raise rd.fail(
            jel,
            f"joint {jname!r}: unsupported joint type <{jel.tag}>",
            f"use CustomJoint or one of {sorted(_SIMPLE_JOINTS)}",
        )
    steps = _SIMPLE_JOINTS[jel.tag]
    need = max((i for _, _, i in steps), default=-1) + 1
    if len(coord_names) != need:
        raise rd.fail(jel, f"joint {jname!r}: <{jel.tag}> needs {need} coordinates, found {len(coord_names)}")
    return [Transform(k, a, Linear(), coord_names[i]) for k, a, i in steps]  # type: ignore[arg-type]


def _coordinate(rd: XmlReader, el: El, transforms: list[Transform]) -> Coordinate:
    name = el.attrib.get("name", "")
    rng = el.find("range")
    lo, hi = rd.floats(rng, 2) if rng is not None else (-10.0, 10.0)
    if lo > hi:
        raise rd.fail(el, f"coordinate {name!r}: range min {lo} > max {hi}", "swap the values")
    drives = [t for t in transforms if t.coordinate == name]
    mt = rd.text(el, "motion_type", "").lower()
    kind: Literal["rotational", "translational"]
    if any(t.kind == "translation" and t.is_dof for t in drives):
        kind = "translational"
    elif any(t.kind == "rotation" for t in drives):
        kind = "rotational"
    else:  # couples translations only, or drives nothing: trust the file
        kind = "translational" if mt == "translational" or (not mt and drives) else "rotational"
    return Coordinate(
        name,
        kind,
        rd.number(el, "default_value", 0.0),
        (lo, hi),
        rd.flag(el, "clamped", False),
        rd.flag(el, "locked", False),
    )


def _markers(rd: XmlReader, ms: El, resolve: Callable[[str, El], tuple[str, Frame]]):
    objects = ms.find("objects")
    for m in objects.findall("Marker") if objects is not None else []:
        name = m.attrib.get("name", "")
        if m.find("socket_parent_frame") is not None:
            seg, fr = resolve(rd.text(m, "socket_parent_frame"), m)
        elif m.find("body") is not None:
            seg, fr = rd.text(m, "body"), Frame()
        else:
            raise rd.fail(m, f"marker {name!r} names no body", marker=name)
        loc = np.array(rd.vec3(m, "location", (0.0, 0.0, 0.0)))
        off = np.array(fr.rotation) @ loc + np.array(fr.translation)
        yield Marker(name, seg, tuple(float(v) for v in off), fixed=rd.flag(m, "fixed", False))


def _check_reverse(rd: XmlReader, jel: El, name: str) -> None:
    if jel.find("reverse") is not None and rd.flag(jel, "reverse", False):
        raise rd.fail(
            jel,
            f"joint {name!r} is reversed (<reverse>true</reverse>): unsupported",
            "re-author the joint from parent to child",
        )


# --------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class Coupler:
    """A CoordinateCouplerConstraint: ``dependent = scale * function(independent...)``.

    ``function`` is read only for one independent coordinate (None otherwise);
    ``enforced`` is 4.x ``isEnforced`` (3.x: not ``isDisabled``); ``line`` its line.
    """

    name: str
    dependent: str
    independent: tuple[str, ...]
    function: Function | None
    scale: float
    enforced: bool
    line: int


def _constraints(rd: XmlReader, mel: El) -> tuple[list[Coupler], list[tuple[str, str, int]]]:
    """Couplers and the other constraints ``(type, name, line)`` of a model's ConstraintSet."""
    cs = mel.find("ConstraintSet")
    objs = cs.find("objects") if cs is not None else None
    couplers, others = [], []
    for c in objs.children if objs is not None else []:
        name = c.attrib.get("name", "")
        if c.find("isEnforced") is not None:
            enforced = rd.flag(c, "isEnforced", True)
        else:
            enforced = not rd.flag(c, "isDisabled", False)
        if c.tag != "CoordinateCouplerConstraint":
            others.append((c.tag, name, c.line))
            continue
        dep = rd.text(c, "dependent_coordinate_name", "").strip()
        ind = tuple(rd.text(c, "independent_coordinate_names", "").split())
        if not dep or not ind:
            raise rd.fail(
                c,
                f"CoordinateCouplerConstraint {name!r} names no "
                + ("dependent" if not dep else "independent")
                + " coordinate",
                "give <dependent_coordinate_name> and <independent_coordinate_names>",
            )
        fn = None
        if len(ind) == 1 and enforced:
            fel = _function_element(rd, c)
            if fel is None:
                raise rd.fail(
                    c,
                    f"CoordinateCouplerConstraint {name!r} has no <coupled_coordinates_function>",
                    "add the function of the independent coordinate",
                )
            fn = _function(rd, fel)
        couplers.append(Coupler(name, dep, ind, fn, rd.number(c, "scale_factor", 1.0), enforced, c.line))
    return couplers, others
