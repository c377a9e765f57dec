"""Our own model format: ``configs/models/*.toml`` -> :class:`~pipeline.model.spec.Model`.

Layout (every key is checked; unknown keys are errors)::

    [model]
    name = "full_body"
    angle_unit = "deg"            # "deg" or "rad": rotation values, ranges, defaults,
                                  # joint-frame Euler angles, x of rotational couplings
    description = "..."           # optional free text
    root = "ground"               # optional, default "ground"

    [scale_groups.PELVIS]         # SIMM gait_scale reference sizes (metres)
    reference_size = [0.1844, 0.0922, 0.256]

    [[segments]]
    name = "pelvis"
    scale_group = "PELVIS"        # optional
    component = "pelvis"          # optional: which model part it belongs to
    mass = 11.8                   # optional, kg

    [[coordinates]]
    name = "knee_flex_r"
    kind = "rotational"           # or "translational" (metres)
    default = 0.0
    range = [-10, 120]
    clamped = true                # optional, default true
    locked = false                # optional, default false
    component = "lower_body"      # optional
    requires = "RF2M1 & (RF2M2 | RF2M3)"   # optional: keywords that switch it on

    [functions.knee_tx_r]         # named coupling functions
    type = "spline"               # spline | linear | piecewise_linear | constant | ... (below)
    x = [0, 30, 60, 90, 120]      # knots; x in the coordinate's unit
    y = [...]                     # y in the transform's unit (deg/rad or m)
    # linear: slope = .., intercept = ..;  constant: value = ..
    # OpenSim's other types (semantics in docs/osim.md), in the same units:
    #   piecewise_constant: x, y;  polynomial: coefficients (highest power first);
    #   step: start, end, start_value, end_value;  sine: amplitude, omega, phase, offset;
    #   gcv_spline: degree, x, y, error_variance, scale;  expression: expression, variable;
    #   composed: stages = [{...}, {...}] applied in order -- the first takes the
    #   coordinate in file units, the last returns file units, values in between are
    #   in radians / metres

    [[joints]]
    name = "knee_r"
    parent = "femur_r"
    child = "tibia_r"
    parent_frame = { translation = [0, -0.4, 0], rotation = [0, 0, 0] }   # optional
    child_frame = { translation = [0, 0, 0] }                              # optional
    transforms = [
      { type = "translation", axis = [1, 0, 0], coordinate = "knee_flex_r", function = "knee_tx_r" },
      { type = "rotation", axis = [0, 0, -1], coordinate = "knee_flex_r" },        # identity
      { type = "rotation", axis = [0, 1, 0], value = 5.0 },                        # constant
      { type = "rotation", axis = [0, 0, 1], coordinate = "pip2_r", fallbacks = ["mcp2_r"],
        function = { type = "linear", slope = 1.0 } },                             # inline
    ]

    [[markers]]
    name = "R.Knee"
    segment = "femur_r"
    offset = [0, -0.404, 0.05]
    weight = 2.0                  # optional, default 1
    fixed = false                 # optional, default false
    component = "lower_body"      # optional

Frame rotations are body-fixed X-Y-Z Euler angles (OpenSim's convention).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any, overload

from ..core.errors import MarkerSetError, ModelError
from ..core.marker_expr import parse_expression
from .spec import (
    Composed,
    Constant,
    Coordinate,
    Expression,
    Frame,
    Function,
    GCVSpline,
    Joint,
    Linear,
    Marker,
    Model,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    ScaleGroup,
    Segment,
    Sine,
    Spline,
    Step,
    Transform,
    check_model,
    order_joints,
    scale_function,
)

__all__ = ["load_toml_model", "model_from_dict"]

_TOP = {"model", "scale_groups", "segments", "coordinates", "functions", "joints", "markers"}
_MODEL = {"name", "angle_unit", "description", "root", "metadata"}
_FUNCTION_TYPES = (
    "spline",
    "linear",
    "piecewise_linear",
    "constant",
    "piecewise_constant",
    "polynomial",
    "step",
    "sine",
    "gcv_spline",
    "expression",
    "composed",
)
_SEG = {"name", "scale_group", "component", "mass"}
_COORD = {"name", "kind", "default", "range", "clamped", "locked", "component", "requires"}
_JOINT = {"name", "parent", "child", "parent_frame", "child_frame", "transforms"}
_FRAME = {"translation", "rotation"}
_TRANSFORM = {"type", "axis", "coordinate", "function", "value", "fallbacks"}
_MARKER = {"name", "segment", "offset", "weight", "fixed", "component", "keyword"}


class _Ctx:
    def __init__(self, source: str | None) -> None:
        self.source = source

    def fail(self, where: str, msg: str, fix: str | None = None) -> ModelError:
        return ModelError(f"{where}: {msg}", path=self.source, fix=fix)

    def keys(
        self,
        where: str,
        table: Mapping[str, Any],
        allowed: set[str],
        required: AbstractSet[str] = frozenset(),
    ) -> None:
        if not isinstance(table, Mapping):
            raise self.fail(where, f"expected a table, got {type(table).__name__}")
        unknown = set(table) - allowed
        if unknown:
            raise self.fail(
                where, f"unknown key(s) {sorted(unknown)}", fix=f"allowed keys: {sorted(allowed)}"
            )
        missing = set(required) - set(table)
        if missing:
            raise self.fail(where, f"missing key(s) {sorted(missing)}")

    def num(self, where: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.fail(where, f"expected a finite number, got {v!r}")
        return float(v)

    def vec(self, where: str, v: Any, n: int = 3) -> tuple[float, ...]:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.fail(where, f"expected {n} numbers, got {v!r}")
        return tuple(self.num(where, x) for x in v)

    def boolean(self, where: str, v: Any) -> bool:
        if not isinstance(v, bool):
            raise self.fail(where, f"expected true or false, got {v!r}")
        return v

    @overload
    def string(self, where: str, v: Any) -> str: ...
    @overload
    def string(self, where: str, v: Any, *, optional: bool) -> str | None: ...
    def string(self, where: str, v: Any, *, optional: bool = False) -> str | None:
        if v is None and optional:
            return None
        if not isinstance(v, str) or not v.strip():
            raise self.fail(where, f"expected a non-empty string, got {v!r}")
        return v

    def strings(self, where: str, v: Any) -> tuple[str, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(where, f"expected a list of names, got {v!r}")
        return tuple(self.string(where, x) for x in v)

    def tables(self, where: str, v: Any) -> list:
        if not isinstance(v, list) or not all(isinstance(x, Mapping) for x in v):
            raise self.fail(where, "expected an array of tables ([[...]] entries)")
        return v

    def nums(self, where: str, v: Any) -> tuple[float, ...]:
        if not isinstance(v, (list, tuple)):
            raise self.fail(where, f"expected a list of numbers, got {v!r}")
        return tuple(self.num(where, x) for x in v)


def load_toml_model(path: str | Path, **options: Any) -> Model:
    """Read a model TOML file (see the module docstring for the layout)."""
    p = Path(path)
    if options:
        raise ModelError(
            f"TOML models take no loader options, got {sorted(options)}",
            path=p,
            fix="options such as defines= apply to SIMM .jnt files only",
        )
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ModelError(f"cannot read model file: {e.strerror}", path=p) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ModelError(
            f"invalid TOML: {e}", path=p, fix="check the line and column given in the message"
        ) from None
    return model_from_dict(data, source=str(p))


def model_from_dict(data: Mapping[str, Any], *, source: str | None = None) -> Model:
    """Build and validate a :class:`Model` from the parsed TOML structure."""
    cx = _Ctx(source)
    cx.keys("top level", data, _TOP, {"model", "segments"})
    head = data["model"]
    cx.keys("[model]", head, _MODEL, {"name"})
    if not isinstance(head.get("metadata", {}), Mapping):
        raise cx.fail("[model].metadata", "expected a table")
    unit = head.get("angle_unit", "deg")
    if unit not in ("deg", "rad"):
        raise cx.fail("[model].angle_unit", f"must be 'deg' or 'rad', not {unit!r}")
    ang = math.pi / 180.0 if unit == "deg" else 1.0
    root = head.get("root", "ground")

    groups = []
    for gname, g in (data.get("scale_groups") or {}).items():
        cx.keys(f"[scale_groups.{gname}]", g, {"reference_size"}, {"reference_size"})
        size = cx.vec(f"[scale_groups.{gname}].reference_size", g["reference_size"])
        if min(size) <= 0:
            raise cx.fail(f"[scale_groups.{gname}]", "reference sizes must be > 0")
        groups.append(ScaleGroup(gname, size))

    segments = [Segment(root)]
    for i, s in enumerate(cx.tables("segments", data["segments"])):
        w = f"segments[{i}]"
        cx.keys(w, s, _SEG, {"name"})
        if s["name"] == root:
            raise cx.fail(w, f"the root segment {root!r} is implicit; do not list it")
        cx.string(w + ".name", s["name"])
        segments.append(
            Segment(
                s["name"],
                cx.string(w + ".scale_group", s.get("scale_group"), optional=True),
                cx.string(w + ".component", s.get("component"), optional=True),
                None if "mass" not in s else cx.num(w + ".mass", s["mass"]),
            )
        )

    coords: list[Coordinate] = []
    kinds: dict[str, str] = {}
    for i, c in enumerate(cx.tables("coordinates", data.get("coordinates", []))):
        w = f"coordinates[{i}] ({c.get('name', '?')})"
        cx.keys(w, c, _COORD, {"name"})
        kind = c.get("kind", "rotational")
        if kind not in ("rotational", "translational"):
            raise cx.fail(w, f"kind must be rotational or translational, not {kind!r}")
        f = ang if kind == "rotational" else 1.0
        if "range" in c:
            lo, hi = cx.vec(w + ".range", c["range"], 2)
            rng = (lo * f, hi * f)
        else:
            rng = (-math.pi, math.pi) if kind == "rotational" else (-10.0, 10.0)
        cx.string(w + ".name", c["name"])
        default = cx.num(w + ".default", c.get("default", 0.0)) * f
        if not rng[0] - 1e-12 <= default <= rng[1] + 1e-12:
            raise cx.fail(w, "default lies outside the range", fix="widen the range or fix the default")
        requires = cx.string(w + ".requires", c.get("requires"), optional=True)
        if requires is not None:
            try:
                parse_expression(requires)
            except MarkerSetError as e:
                raise cx.fail(w + ".requires", e.message, fix=e.fix) from None
        try:
            coords.append(
                Coordinate(
                    c["name"],
                    kind,
                    default,
                    (float(rng[0]), float(rng[1])),
                    cx.boolean(w + ".clamped", c.get("clamped", True)),
                    cx.boolean(w + ".locked", c.get("locked", False)),
                    cx.string(w + ".component", c.get("component"), optional=True),
                    requires,
                )
            )
        except ValueError as e:
            raise cx.fail(w, str(e)) from None
        kinds[c["name"]] = kind

    named = dict(data.get("functions") or {})

    def function(where: str, spec: Any, x_unit: float, y_unit: float) -> Function:
        if isinstance(spec, str):
            if spec not in named:
                raise cx.fail(where, f"unknown function {spec!r}", fix="define it under [functions.NAME]")
            where, spec = f"[functions.{spec}]", named[spec]
        if not isinstance(spec, Mapping) or "type" not in spec:
            raise cx.fail(where, "a function needs a 'type'")
        t = spec["type"]
        try:
            if t == "linear":
                cx.keys(where, spec, {"type", "slope", "intercept"})
                return Linear(
                    cx.num(where, spec.get("slope", 1.0)) * y_unit / x_unit,
                    cx.num(where, spec.get("intercept", 0.0)) * y_unit,
                )
            if t == "constant":
                cx.keys(where, spec, {"type", "value"}, {"value"})
                return Constant(cx.num(where, spec["value"]) * y_unit)
            if t in ("spline", "piecewise_linear"):
                cx.keys(where, spec, {"type", "x", "y"}, {"x", "y"})
                xs = tuple(v * x_unit for v in cx.nums(where + ".x", spec["x"]))
                ys = tuple(v * y_unit for v in cx.nums(where + ".y", spec["y"]))
                return (Spline if t == "spline" else PiecewiseLinear)(xs, ys)
            raw = other_function(where, spec, t)
            if raw is not None:
                return scale_function(raw, x=x_unit, y=y_unit)
        except ValueError as e:
            raise cx.fail(where, str(e)) from None
        raise cx.fail(where, f"unknown function type {t!r}", fix=f"use one of {', '.join(_FUNCTION_TYPES)}")

    def other_function(where: str, spec: Mapping, t: str) -> Function | None:
        """OpenSim's other function types, as written (no unit conversion)."""
        if t == "piecewise_constant":
            cx.keys(where, spec, {"type", "x", "y"}, {"x", "y"})
            return PiecewiseConstant(cx.nums(where + ".x", spec["x"]), cx.nums(where + ".y", spec["y"]))
        if t == "polynomial":
            cx.keys(where, spec, {"type", "coefficients"}, {"coefficients"})
            return Polynomial(cx.nums(where + ".coefficients", spec["coefficients"]))
        if t == "step":
            cx.keys(where, spec, {"type", "start", "end", "start_value", "end_value"}, {"start", "end"})
            vals = {k: cx.num(f"{where}.{k}", v) for k, v in spec.items() if k != "type"}
            return Step(**vals)
        if t == "sine":
            cx.keys(where, spec, {"type", "amplitude", "omega", "phase", "offset"})
            return Sine(**{k: cx.num(f"{where}.{k}", v) for k, v in spec.items() if k != "type"})
        if t == "gcv_spline":
            cx.keys(
                where, spec, {"type", "degree", "x", "y", "error_variance", "scale"}, {"degree", "x", "y"}
            )
            deg = spec["degree"]
            if not isinstance(deg, int) or isinstance(deg, bool):
                raise cx.fail(where + ".degree", "expected an odd integer")
            return GCVSpline(
                deg,
                cx.nums(where + ".x", spec["x"]),
                cx.nums(where + ".y", spec["y"]),
                cx.num(where + ".error_variance", spec.get("error_variance", 0.0)),
                cx.num(where + ".scale", spec.get("scale", 1.0)),
            )
        if t == "expression":
            cx.keys(where, spec, {"type", "expression", "variable"}, {"expression"})
            return Expression(
                cx.string(where + ".expression", spec["expression"]),
                cx.string(where + ".variable", spec.get("variable", "x")),
            )
        if t == "composed":
            cx.keys(where, spec, {"type", "stages"}, {"stages"})
            stages = spec["stages"]
            if not isinstance(stages, list) or len(stages) < 2:
                raise cx.fail(where + ".stages", "expected a list of >= 2 function tables")
            out = []
            for i, st in enumerate(stages):
                w = f"{where}.stages[{i}]"
                if not isinstance(st, Mapping) or st.get("type") in (None, "composed"):
                    raise cx.fail(w, "expected a function table (not composed)")
                out.append(function(w, st, 1.0, 1.0))
            return Composed(tuple(out))
        return None

    def frame(where: str, spec: Any) -> Frame:
        if spec is None:
            return Frame()
        cx.keys(where, spec, _FRAME)
        tr = cx.vec(where + ".translation", spec.get("translation", [0, 0, 0]))
        rot = cx.vec(where + ".rotation", spec.get("rotation", [0, 0, 0]))
        return Frame.from_xyz_euler(tr, [v * ang for v in rot])

    joints: list[Joint] = []
    for i, j in enumerate(cx.tables("joints", data.get("joints", []))):
        w = f"joints[{i}] ({j.get('name', '?')})"
        cx.keys(w, j, _JOINT, {"name", "parent", "child"})
        for key in ("name", "parent", "child"):
            cx.string(f"{w}.{key}", j[key])
        steps = []
        for k, t in enumerate(cx.tables(w + ".transforms", j.get("transforms", []))):
            wt = f"{w}.transforms[{k}]"
            cx.keys(wt, t, _TRANSFORM, {"type", "axis"})
            kind = t["type"]
            if kind not in ("rotation", "translation"):
                raise cx.fail(wt, f"type must be rotation or translation, not {kind!r}")
            y_unit = ang if kind == "rotation" else 1.0
            axis = cx.vec(wt + ".axis", t["axis"])
            coord = t.get("coordinate")
            if coord is None:
                if "function" in t or "fallbacks" in t:
                    raise cx.fail(wt, "a function or fallbacks need a 'coordinate'")
                fn: Function = Constant(cx.num(wt + ".value", t.get("value", 0.0)) * y_unit)
            else:
                if "value" in t:
                    raise cx.fail(wt, "give either 'value' (constant) or 'coordinate', not both")
                if coord not in kinds:
                    raise cx.fail(wt, f"unknown coordinate {coord!r}", fix="define it under [[coordinates]]")
                x_unit = ang if kinds[coord] == "rotational" else 1.0
                fn = (
                    function(wt + ".function", t["function"], x_unit, y_unit)
                    if "function" in t
                    else Linear(y_unit / x_unit, 0.0)
                )
                if isinstance(fn, Constant):
                    raise cx.fail(wt, "a constant function needs no coordinate; use 'value'")
            fb = cx.strings(wt + ".fallbacks", t.get("fallbacks", []))
            for name in fb:
                if name not in kinds:
                    raise cx.fail(wt, f"unknown fallback coordinate {name!r}")
            if math.sqrt(sum(a * a for a in axis)) < 1e-12:
                raise cx.fail(wt, "axis must be non-zero")
            steps.append(Transform(kind, axis, fn, coord, fb))
        joints.append(
            Joint(
                j["name"],
                j["parent"],
                j["child"],
                tuple(steps),
                frame(w + ".parent_frame", j.get("parent_frame")),
                frame(w + ".child_frame", j.get("child_frame")),
            )
        )

    markers = []
    for i, m in enumerate(cx.tables("markers", data.get("markers", []))):
        w = f"markers[{i}] ({m.get('name', '?')})"
        cx.keys(w, m, _MARKER, {"name", "segment"})
        markers.append(
            Marker(
                cx.string(w + ".name", m["name"]),
                cx.string(w + ".segment", m["segment"]),
                cx.vec(w + ".offset", m.get("offset", [0, 0, 0])),
                cx.num(w + ".weight", m.get("weight", 1.0)),
                cx.boolean(w + ".fixed", m.get("fixed", False)),
                cx.string(w + ".keyword", m.get("keyword"), optional=True),
                cx.string(w + ".component", m.get("component"), optional=True),
            )
        )

    ordered = order_joints(joints, root, source=source)
    model = Model(
        head["name"],
        tuple(segments),
        ordered,
        tuple(coords),
        tuple(markers),
        tuple(groups),
        source=source,
        metadata={"description": head.get("description", ""), **head.get("metadata", {})},
    )
    check_model(model)
    return model
