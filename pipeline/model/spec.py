"""Kinematic model definition: frozen dataclasses, one representation for every source.

Loaders (``toml.py``, ``jnt.py``, ``osim.py``) all build a :class:`Model`; the
maths works on its compiled form (``compile.py``).  Units inside a ``Model`` are
**metres and radians** throughout; loaders convert degrees on the way in.

Joint semantics
---------------
A joint places its child segment in its parent segment::

    X_parent<-child = X_parent_offset * T_1(v_1) * ... * T_n(v_n) * inverse(X_child_offset)

where each elementary transform ``T_k`` is a rotation by ``v_k`` radians about
the unit ``axis`` or a translation by ``v_k`` metres along it, **expressed in the
current moving frame** (body-fixed, applied left to right).  This covers:

* OpenSim CustomJoint: three translations (in the parent joint frame F), then
  rotation1..3 -- ``T = [tx, ty, tz, r1, r2, r3]`` (FORMATS.md §5.3);
* SIMM ``order t r1 r2 r3`` and any permutation: each listed step in order
  (SIMM_JNT.md §3.1: translation along the axes rotated by earlier rotations);
* Pin (one rotation about z), Universal (x then y), Weld (no transform).

Each value ``v_k`` is ``function(q[coordinate])`` where ``function`` is a
:class:`Constant` (then ``coordinate`` is None), :class:`Linear`,
:class:`Spline` (Forsythe-Malcolm-Moler cubic, SIMM "natural cubic" and OpenSim
SimmSpline/NaturalCubicSpline), :class:`PiecewiseLinear`, or one of OpenSim's
other function types (:class:`PiecewiseConstant`, :class:`Polynomial`,
:class:`Step`, :class:`Sine`, :class:`GCVSpline`, :class:`Expression`);
:class:`Composed` chains them (a coordinate driven through a
CoordinateCouplerConstraint's function).  Evaluation: :mod:`.functions`;
semantics and sources: docs/osim.md.  ``fallbacks``
name coordinates that drive the transform when ``coordinate`` is switched off
for a subject (SIMM finger joints: only M1 present -> distal joints follow the
proximal one).

Scaling
-------
Per-segment scale factors ``s = (sx, sy, sz)`` scale: marker offsets on the
segment; the translation of the parent-side offset frame by the parent's ``s``
and of the child-side one by the child's ``s`` (element-wise); and every
translation transform that is not a bare coordinate (identity function) by
``|axis| . s_parent`` -- OpenSim's SpatialTransform::scale rule.  Segments in
one ``scale_group`` share a factor (SIMM ``gait_scale REF``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from ..core.errors import ModelError
from ..core.names import NameIndex
from ..core.rotations import xyz_euler_matrix
from .expression import parse as parse_expression

__all__ = [
    "Constant",
    "Linear",
    "Spline",
    "PiecewiseLinear",
    "PiecewiseConstant",
    "Polynomial",
    "Step",
    "Sine",
    "GCVSpline",
    "Expression",
    "Composed",
    "Function",
    "scale_function",
    "Frame",
    "Transform",
    "Joint",
    "Coordinate",
    "Marker",
    "Segment",
    "ScaleGroup",
    "Model",
    "check_model",
    "order_joints",
]

# three values (three rows of three for Mat3); typed tuple[float, ...] because the loaders
# build them with tuple(...) from parsed numbers, whose length mypy cannot know
Vec3 = tuple[float, ...]
Mat3 = tuple[Vec3, ...]

IDENTITY3: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# --------------------------------------------------------------------- functions
@dataclass(frozen=True)
class Constant:
    """f(x) = value."""

    value: float = 0.0


@dataclass(frozen=True)
class Linear:
    """f(x) = slope * x + intercept (OpenSim LinearFunction ``a b``)."""

    slope: float = 1.0
    intercept: float = 0.0

    @property
    def is_identity(self) -> bool:
        return self.slope == 1.0 and self.intercept == 0.0


@dataclass(frozen=True)
class Spline:
    """Cubic spline through knots ``(x_i, y_i)``, Forsythe-Malcolm-Moler end conditions.

    Linear extrapolation with the end slopes outside ``[x_0, x_n]``; 2 knots give
    a straight line, 3 a parabola (SIMM_JNT.md §2.6).  ``x`` strictly increasing.
    """

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        _knots("spline", self.x, self.y, 2)


@dataclass(frozen=True)
class PiecewiseLinear:
    """Straight segments between knots, extrapolated with the first/last slope."""

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        _knots("piecewise-linear function", self.x, self.y, 2)


def _knots(what: str, x: Sequence[float], y: Sequence[float], least: int) -> None:
    if len(x) != len(y) or len(x) < least:
        raise ValueError(f"{what} needs >= {least} knot(s) and as many x as y")
    if any(b <= a for a, b in zip(x, x[1:])):
        raise ValueError(f"{what} x must be strictly increasing")


@dataclass(frozen=True)
class PiecewiseConstant:
    """OpenSim PiecewiseConstantFunction: ``y_0`` for ``x < x_1``, ``y_i`` on
    ``[x_i, x_{i+1})``, ``y_{n-1}`` for ``x >= x_{n-1}``; derivative 0."""

    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self) -> None:
        _knots("piecewise-constant function", self.x, self.y, 1)


@dataclass(frozen=True)
class Polynomial:
    """f(x) = c_0 x^n + c_1 x^(n-1) + ... + c_n (OpenSim PolynomialFunction: highest power first)."""

    coefficients: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.coefficients) < 1:
            raise ValueError("a polynomial needs >= 1 coefficient")


@dataclass(frozen=True)
class Step:
    """SimTK ``Function::Step`` (OpenSim StepFunction): ``start_value`` up to ``start``,
    ``end_value`` from ``end`` on, and in between the quintic smooth step
    ``y0 + (y1 - y0) t^3 (10 - 15 t + 6 t^2)``, ``t = (x - start) / (end - start)``
    (zero first and second derivatives at both ends).  ``start > end`` mirrors it."""

    start: float = 0.99
    end: float = 1.01
    start_value: float = 0.0
    end_value: float = 1.0

    def __post_init__(self) -> None:
        if self.start == self.end:
            raise ValueError("a step function needs transition_start_time != transition_end_time")


@dataclass(frozen=True)
class Sine:
    """f(x) = amplitude * sin(omega * x + phase) + offset (OpenSim Sine)."""

    amplitude: float = 1.0
    omega: float = 1.0
    phase: float = 0.0
    offset: float = 0.0


@dataclass(frozen=True)
class GCVSpline:
    """OpenSim GCVSpline: Woltring's GCVSPL natural spline of odd ``degree`` (2 half_order - 1)
    fitted to ``(x, y)`` with unit weights -- for ``error_variance >= 0`` with that known
    variance (0: interpolation up to GCVSPL's smallest smoothing), for ``< 0`` by
    generalized cross-validation (SimTK::SplineFitter).  Outside the knots it continues
    as the polynomial of degree ``(degree - 1) / 2`` of the natural end conditions.
    The value is ``scale`` times the fitted spline."""

    degree: int
    x: tuple[float, ...]
    y: tuple[float, ...]
    error_variance: float = 0.0
    scale: float = 1.0  # output factor (a MultiplierFunction folded in; the fit is not redone)

    def __post_init__(self) -> None:
        if self.degree < 1 or self.degree % 2 != 1:
            raise ValueError(f"GCVSpline degree must be odd and >= 1 (half_order >= 1), got {self.degree}")
        _knots(f"a degree-{self.degree} GCVSpline (2*half_order knots)", self.x, self.y, self.degree + 1)


@dataclass(frozen=True)
class Expression:
    """OpenSim ExpressionBasedFunction of one variable, in Lepton syntax (``x^2+sin(x)``)."""

    expression: str
    variable: str = "x"

    def __post_init__(self) -> None:
        parse_expression(self.expression, self.variable)  # ValueError naming the problem


@dataclass(frozen=True)
class Composed:
    """f(x) = stages[-1](... stages[1](stages[0](x))): a transform driven through a
    CoordinateCouplerConstraint (``stages[0]`` is the coupler function of the independent
    coordinate, the last stage the transform's own function).  Stages are not Composed."""

    stages: tuple

    def __post_init__(self) -> None:
        if len(self.stages) < 2 or any(isinstance(s, Composed) for s in self.stages):
            raise ValueError("a composed function needs >= 2 stages, none of them composed")


Function = (
    Constant
    | Linear
    | Spline
    | PiecewiseLinear
    | PiecewiseConstant
    | Polynomial
    | Step
    | Sine
    | GCVSpline
    | Expression
    | Composed
)


def scale_function(f: Function, *, x: float = 1.0, y: float = 1.0) -> Function:
    """``g(u) = y * f(u / x)`` (``x > 0``): re-express a function in other input/output units.

    Loaders use it to turn degree-based SIMM/OpenSim functions into radians
    (``x = y = pi/180``), ``MultiplierFunction`` s into plain ones (``y = s``) and
    scaling bakes translation factors in (``y = s``).  Exact for every type: knots
    and coefficients are mapped; a GCVSpline keeps its fit (``scale`` takes ``y``);
    an Expression, and a GCVSpline's abscissa, get Linear stages (Composed).
    """
    if not x > 0:
        raise ValueError(f"scale_function needs x > 0, got {x}")
    if x == 1.0 and y == 1.0:
        return f
    if isinstance(f, Constant):
        return Constant(f.value * y)
    if isinstance(f, Linear):
        return Linear(f.slope * y / x, f.intercept * y)
    if isinstance(f, (Spline, PiecewiseLinear, PiecewiseConstant)):
        return type(f)(tuple(v * x for v in f.x), tuple(v * y for v in f.y))
    if isinstance(f, GCVSpline) and x == 1.0:  # refitting scaled data could move GCVSPL's p
        return GCVSpline(f.degree, f.x, f.y, f.error_variance, f.scale * y)
    if isinstance(f, Polynomial):
        n = len(f.coefficients) - 1
        return Polynomial(tuple(c * y / x ** (n - k) for k, c in enumerate(f.coefficients)))
    if isinstance(f, Step):
        return Step(f.start * x, f.end * x, f.start_value * y, f.end_value * y)
    if isinstance(f, Sine):
        return Sine(f.amplitude * y, f.omega / x, f.phase, f.offset * y)
    if isinstance(f, Composed):
        st = list(f.stages)
        st[0] = scale_function(st[0], x=x)
        st[-1] = scale_function(st[-1], y=y)
        return Composed(tuple(p for g in st for p in (g.stages if isinstance(g, Composed) else (g,))))
    if isinstance(f, (Expression, GCVSpline)):
        g = scale_function(f, y=y) if isinstance(f, GCVSpline) else f
        stages = (
            ((Linear(1.0 / x),) if x != 1.0 else ()) + (g,) + ((Linear(y),) if y != 1.0 and g is f else ())
        )
        return Composed(stages) if len(stages) > 1 else stages[0]
    raise TypeError(f"not a model function: {f!r}")


# ------------------------------------------------------------------------ frames
@dataclass(frozen=True)
class Frame:
    """A fixed rigid offset: ``p_outer = rotation @ p_inner + translation``."""

    translation: Vec3 = (0.0, 0.0, 0.0)
    rotation: Mat3 = IDENTITY3

    @staticmethod
    def from_xyz_euler(translation: Sequence[float], angles: Sequence[float]) -> Frame:
        """Body-fixed X-Y-Z Euler angles in radians, R = Rx(a) Ry(b) Rz(c) (OpenSim)."""
        return Frame(tuple(float(v) for v in translation), xyz_euler_matrix(angles))

    @property
    def is_identity(self) -> bool:
        return self.translation == (0.0, 0.0, 0.0) and self.rotation == IDENTITY3


# ----------------------------------------------------------------- model pieces
@dataclass(frozen=True)
class Transform:
    """One elementary step of a joint, in the current moving frame.

    ``value = function(q[coordinate])`` (radians for rotations, metres for
    translations); ``coordinate`` is None iff ``function`` is a Constant.
    """

    kind: Literal["rotation", "translation"]
    axis: Vec3
    function: Function = Constant(0.0)
    coordinate: str | None = None
    fallbacks: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in ("rotation", "translation"):
            raise ValueError(f"transform kind must be rotation/translation, not {self.kind!r}")
        n = math.sqrt(sum(v * v for v in self.axis))
        if not n > 1e-12:
            raise ValueError("transform axis must be non-zero")
        if (self.coordinate is None) != isinstance(self.function, Constant):
            raise ValueError("a transform has a coordinate iff its function is not Constant")

    @property
    def unit_axis(self) -> Vec3:
        n = math.sqrt(sum(v * v for v in self.axis))
        return tuple(v / n for v in self.axis)

    @property
    def is_dof(self) -> bool:
        """True when the value is the coordinate itself (identity function)."""
        return isinstance(self.function, Linear) and self.function.is_identity


@dataclass(frozen=True)
class Joint:
    """Connects ``parent`` to ``child``; see the module docstring for the maths."""

    name: str
    parent: str
    child: str
    transforms: tuple[Transform, ...] = ()
    parent_frame: Frame = Frame()
    child_frame: Frame = Frame()


@dataclass(frozen=True)
class Coordinate:
    """A generalized coordinate (radians for rotational, metres for translational).

    ``component`` names the model part it belongs to (``pelvis``, ``lower_body``,
    ``upper_body``, ``head``, ``right_arm``, ``left_arm``, ``right_hand``,
    ``left_hand``).  ``requires`` is an optional boolean expression over marker
    keywords (``"RF2M1 & (RF2M2 | RF2M3)"``) that must hold in the static trial
    for the coordinate to be free; otherwise it is locked at ``default`` and
    transforms listing it fall back to their ``fallbacks`` (SIMM finger rules).
    """

    name: str
    kind: Literal["rotational", "translational"] = "rotational"
    default: float = 0.0
    range: tuple[float, float] = (-math.pi, math.pi)
    clamped: bool = True
    locked: bool = False
    component: str | None = None
    requires: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("rotational", "translational"):
            raise ValueError(f"coordinate kind must be rotational/translational, not {self.kind!r}")
        if not self.range[0] <= self.range[1]:
            raise ValueError(f"coordinate {self.name!r}: range min > max")


@dataclass(frozen=True)
class Marker:
    """A model marker: ``offset`` in metres in ``segment``'s frame."""

    name: str
    segment: str
    offset: Vec3 = (0.0, 0.0, 0.0)
    weight: float = 1.0
    fixed: bool = False
    keyword: str | None = None
    component: str | None = None


@dataclass(frozen=True)
class ScaleGroup:
    """A SIMM ``gait_scale`` reference: the unscaled size of one measured body part.

    ``reference_size`` (x, y, z) in metres is compared with the subject's
    measurement of the same part (``scale = measured / reference``).
    """

    name: str
    reference_size: Vec3


@dataclass(frozen=True)
class Segment:
    """A rigid body. ``scale_group`` names the :class:`ScaleGroup` that scales it."""

    name: str
    scale_group: str | None = None
    component: str | None = None
    mass: float | None = None


@dataclass(frozen=True)
class Model:
    """A complete kinematic model.  Build with a loader, validate with :meth:`check`.

    Collections are tuples in a fixed order; ``segments[0]`` is the root
    (``ground``).  Joints are in topological order (parent before child), one
    per non-root segment.
    """

    name: str
    segments: tuple[Segment, ...]
    joints: tuple[Joint, ...]
    coordinates: tuple[Coordinate, ...]
    markers: tuple[Marker, ...] = ()
    scale_groups: tuple[ScaleGroup, ...] = ()
    source: str | None = None
    metadata: Mapping[str, object] = field(default_factory=dict)

    # Name lookups, built lazily (frozen dataclass => cache via object.__setattr__)
    def _idx(self, attr: str, what: str) -> NameIndex:
        key = "_cache_" + attr
        try:
            return self.__dict__[key]
        except KeyError:
            ix = NameIndex((x.name for x in getattr(self, attr)), what)
            object.__setattr__(self, key, ix)
            return ix

    @property
    def segment_index(self) -> NameIndex:
        return self._idx("segments", "segment")

    @property
    def coordinate_index(self) -> NameIndex:
        return self._idx("coordinates", "coordinate")

    @property
    def marker_index(self) -> NameIndex:
        return self._idx("markers", "marker")

    @property
    def joint_index(self) -> NameIndex:
        return self._idx("joints", "joint")

    def segment(self, name: str) -> Segment:
        return self.segments[self.segment_index[name]]

    def coordinate(self, name: str) -> Coordinate:
        return self.coordinates[self.coordinate_index[name]]

    def marker(self, name: str) -> Marker:
        return self.markers[self.marker_index[name]]

    def coupled_coordinates(self) -> dict[str, list[str]]:
        """Coordinates that drive a transform through a non-identity function.

        Returns ``{coordinate: ["joint.kind[k]", ...]}`` naming each coupled step.
        """
        out: dict[str, list[str]] = {}
        for j in self.joints:
            for k, t in enumerate(j.transforms):
                if t.coordinate is not None and not t.is_dof:
                    out.setdefault(t.coordinate, []).append(f"{j.name}.{t.kind}[{k}]")
        return out

    def check(self) -> Model:
        """Validate references and the tree (:func:`check_model`); return self.  Raises ModelError."""
        check_model(self)
        return self


# ------------------------------------------------------------ structural checks
# shared by every loader: tree, references, ordering


def order_joints(joints: Sequence[Joint], root: str, *, source: str | None = None) -> tuple[Joint, ...]:
    """Return ``joints`` in parent-before-child order starting at ``root``.

    Raises :class:`ModelError` for a segment with two parent joints, a cycle, or
    a joint unreachable from the root (naming the joint and segments).
    """
    by_child: dict[str, Joint] = {}
    for j in joints:
        if j.child == root:
            raise ModelError(
                f"joint {j.name!r} makes the root {root!r} a child",
                path=source,
                fix="the root segment (ground) cannot have a parent joint",
            )
        if j.child in by_child:
            raise ModelError(
                f"segment {j.child!r} is the child of two joints ({by_child[j.child].name!r} and {j.name!r})",
                path=source,
                fix="each segment needs exactly one parent joint (kinematic tree)",
            )
        by_child[j.child] = j
    children: dict[str, list[Joint]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    out: list[Joint] = []
    seen = {root}
    stack = [root]
    while stack:
        seg = stack.pop()
        for j in reversed(children.get(seg, [])):
            if j.child in seen:  # pragma: no cover - excluded by the by_child check
                raise ModelError(f"cycle at segment {j.child!r}", path=source)
            seen.add(j.child)
            out.append(j)
            stack.append(j.child)
    if len(out) != len(joints):
        lost = [j for j in joints if j.child not in seen]
        # walk parents of the first lost joint to tell a cycle from a dangling parent
        j = lost[0]
        path = [j.child]
        cur = j
        while cur.parent in by_child and cur.parent not in path:
            path.append(cur.parent)
            cur = by_child[cur.parent]
        if cur.parent in path:
            raise ModelError(
                f"cycle in the segment tree: {' <- '.join(path + [cur.parent])}",
                path=source,
                fix="remove one of the joints so every segment hangs from the root",
            )
        raise ModelError(
            f"joint {cur.name!r} has parent segment {cur.parent!r}, which is not "
            f"connected to the root {root!r}",
            path=source,
            fix="define that segment and a joint connecting it, or fix the name",
        )
    return tuple(out)


def check_model(model: Model) -> None:
    """Raise :class:`ModelError` unless ``model`` is a well-formed tree with valid names."""
    src = model.source
    try:
        seg_ix = model.segment_index
        coord_ix = model.coordinate_index
        _ = model.marker_index, model.joint_index  # built to reject duplicate names
    except ValueError as e:
        raise ModelError(str(e), path=src, fix="names must be unique") from None
    if not model.segments:
        raise ModelError("model has no segments", path=src)
    root = model.segments[0].name
    for j in model.joints:
        for end in (j.parent, j.child):
            if end not in seg_ix:
                raise ModelError(
                    f"joint {j.name!r} names unknown segment {end!r}",
                    path=src,
                    fix="define the segment or correct the joint's segment names",
                )
        for t in j.transforms:
            for c in (t.coordinate, *t.fallbacks):
                if c is not None and c not in coord_ix:
                    raise ModelError(
                        f"joint {j.name!r}: function references unknown coordinate {c!r}",
                        path=src,
                        fix="define the coordinate or correct its name",
                    )
    order_joints(model.joints, root, source=src)  # tree errors: cycles, dangling parents
    placed = {root}
    for j in model.joints:
        if j.parent not in placed:
            raise ModelError(
                f"joint {j.name!r} comes before the joint of its parent {j.parent!r}",
                path=src,
                fix="build the model with validate.order_joints",
            )
        placed.add(j.child)
    if len(model.joints) != len(model.segments) - 1:
        missing = set(seg_ix) - {j.child for j in model.joints} - {root}
        raise ModelError(
            f"segments without a parent joint: {sorted(missing)}",
            path=src,
            fix="connect every segment to the tree with a joint",
        )
    groups = {g.name for g in model.scale_groups}
    for s in model.segments:
        if s.scale_group is not None and s.scale_group not in groups:
            raise ModelError(
                f"segment {s.name!r} uses unknown scale group {s.scale_group!r}",
                path=src,
                fix="define it under [scale_groups]",
            )
    for m in model.markers:
        if m.segment not in seg_ix:
            raise ModelError(
                f"marker {m.name!r} is on unknown segment {m.segment!r}",
                path=src,
                marker=m.name,
                fix="attach it to a defined segment",
            )
        if not m.weight >= 0:
            raise ModelError(f"marker {m.name!r} has negative weight", path=src, marker=m.name)
