"""Write any :class:`~pipeline.model.spec.Model` as our TOML model format.

``write_toml_model(model, path)`` is the inverse of
:func:`pipeline.model.toml.load_toml_model` (layout in that module's
docstring): loading the written file gives back the same model up to float
rounding (values are written with 15 significant digits, so a model survives
any number of write -> load cycles unchanged and the text is stable).
Models from ``.jnt`` / ``.osim`` files and scaled subject models
(``pipeline.model.scaling.scaled_model``) are written the same way.

Conversions on the way out (the loader applies the inverse):

* angles -- coordinate defaults/ranges of rotational coordinates, rotation
  values, the y of functions driving rotations and the x of functions driven
  by rotational coordinates, and joint-frame Euler angles -- go from radians
  to ``angle_unit`` (``"deg"`` by default);
* joint-frame rotation matrices become body-fixed X-Y-Z Euler angles
  (``R = Rx(a) Ry(b) Rz(c)``, OpenSim's convention), with ``c = 0`` at the
  gimbal lock ``|b| = 90 deg``;
* an identity coupling (slope 1, intercept 0 in file units) is written as a
  bare ``coordinate``; splines, piecewise-linear and every other function type
  (OpenSim's set, :mod:`pipeline.model.toml`) go to named
  ``[functions.<joint>_<step>]`` tables, lines and constants inline.

``Model.source`` is not written (the loader sets it to the new path).
``Model.metadata["description"]`` becomes ``[model].description``; the rest
of the metadata goes to ``[model.metadata]`` and must be TOML data (str,
bool, int, float, lists and string-keyed tables of those; tuples become
lists); ``None`` values (also nested ones) cannot be represented and are
dropped with a logged warning.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..core.atomic import atomic_write_text
from ..core.errors import ModelError
from ..core.rotations import euler_xyz
from .spec import (
    Composed,
    Constant,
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
    order_joints,
    scale_function,
)

__all__ = ["write_toml_model", "model_to_toml"]

log = logging.getLogger(__name__)

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _num(v: float) -> str:
    """A finite float as TOML, 15 significant digits (stable across write/load cycles)."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"cannot write non-finite number {v!r}")
    v = float(f"{v:.15g}")
    return repr(v + 0.0)  # + 0.0 turns -0.0 into 0.0


def _str(s: str) -> str:
    return json.dumps(str(s), ensure_ascii=True)  # JSON string escapes are valid TOML


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _str(k)


def _vec(values, f: float = 1.0) -> str:
    return "[" + ", ".join(_num(v / f) for v in values) + "]"


def _drop_none(v: Any, where: str, dropped: list[str]) -> Any:
    """``v`` without None values (TOML has no null), noting their places in ``dropped``."""
    if isinstance(v, Mapping):
        out = {}
        for k, x in v.items():
            if x is None:
                dropped.append(f"{where}.{k}")
            else:
                out[k] = _drop_none(x, f"{where}.{k}", dropped)
        return out
    if isinstance(v, (list, tuple)):
        if any(x is None for x in v):
            dropped.append(f"{where}[None]")
        return [_drop_none(x, where, dropped) for x in v if x is not None]
    return v


def _value(v: Any, where: str) -> str:
    """TOML text of a metadata value (inline form, None already removed)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _num(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x, where) for x in v) + "]"
    if isinstance(v, Mapping):
        items = [f"{_key(str(k))} = {_value(x, where)}" for k, x in v.items()]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    raise ModelError(
        f"metadata {where!r} has a value of type {type(v).__name__} that TOML cannot hold",
        fix="store str, bool, int, float, lists or tables in Model.metadata",
    )


def _frame(f: Frame, ang: float) -> str | None:
    if f.is_identity:
        return None
    parts = [f"translation = {_vec(f.translation)}"]
    if f.rotation != Frame().rotation:
        parts.append(f"rotation = {_vec(euler_xyz(f.rotation), ang)}")
    return "{ " + ", ".join(parts) + " }"


def _function_body(fn: Function, x_unit: float, y_unit: float) -> list[tuple[str, str]]:
    """Key/value pairs of a function in file units."""
    if isinstance(fn, Linear):
        pairs = [("type", '"linear"'), ("slope", _num(fn.slope * x_unit / y_unit))]
        if fn.intercept != 0.0:
            pairs.append(("intercept", _num(fn.intercept / y_unit)))
        return pairs
    if isinstance(fn, (Spline, PiecewiseLinear)):
        kind = "spline" if isinstance(fn, Spline) else "piecewise_linear"
        return [("type", _str(kind)), ("x", _vec(fn.x, x_unit)), ("y", _vec(fn.y, y_unit))]
    if isinstance(fn, Constant):
        raise TypeError(f"not a coupling function: {fn!r}")  # Constant is handled by the caller
    # the other types: the function in file units (exact: spec.scale_function), written raw
    return _raw_body(scale_function(fn, x=1.0 / x_unit, y=1.0 / y_unit))


def _raw_body(fn: Function) -> list[tuple[str, str]]:
    """Key/value pairs of a function as it is (no unit conversion)."""
    if isinstance(fn, Constant):
        return [("type", '"constant"'), ("value", _num(fn.value))]
    if isinstance(fn, Linear):
        return [("type", '"linear"'), ("slope", _num(fn.slope)), ("intercept", _num(fn.intercept))]
    if isinstance(fn, (Spline, PiecewiseLinear, PiecewiseConstant)):
        kind = {Spline: "spline", PiecewiseLinear: "piecewise_linear"}.get(type(fn), "piecewise_constant")
        return [("type", _str(kind)), ("x", _vec(fn.x)), ("y", _vec(fn.y))]
    if isinstance(fn, Polynomial):
        return [("type", '"polynomial"'), ("coefficients", _vec(fn.coefficients))]
    if isinstance(fn, Step):
        return [("type", '"step"')] + [
            (k, _num(getattr(fn, k))) for k in ("start", "end", "start_value", "end_value")
        ]
    if isinstance(fn, Sine):
        return [("type", '"sine"')] + [
            (k, _num(getattr(fn, k))) for k in ("amplitude", "omega", "phase", "offset")
        ]
    if isinstance(fn, GCVSpline):  # exact digits: GCVSPL's search for p is sensitive to the data
        exact = lambda v: "[" + ", ".join(repr(float(a) + 0.0) for a in v) + "]"  # noqa: E731
        return [
            ("type", '"gcv_spline"'),
            ("degree", str(fn.degree)),
            ("x", exact(fn.x)),
            ("y", exact(fn.y)),
            ("error_variance", repr(float(fn.error_variance) + 0.0)),
            ("scale", _num(fn.scale)),
        ]
    if isinstance(fn, Expression):
        return [
            ("type", '"expression"'),
            ("expression", _str(fn.expression)),
            ("variable", _str(fn.variable)),
        ]
    if isinstance(fn, Composed):
        stages = ["{ " + ", ".join(f"{a} = {b}" for a, b in _raw_body(g)) + " }" for g in fn.stages]
        return [("type", '"composed"'), ("stages", "[" + ", ".join(stages) + "]")]
    raise TypeError(f"not a coupling function: {fn!r}")


def _transform(
    t: Transform, joint: str, k: int, kinds: Mapping[str, str], ang: float, functions: list[str]
) -> str:
    y_unit = ang if t.kind == "rotation" else 1.0
    parts = [f'type = "{t.kind}"', f"axis = {_vec(t.axis)}"]
    if t.coordinate is None:
        value = t.function.value if isinstance(t.function, Constant) else 0.0
        parts.append(f"value = {_num(value / y_unit)}")
    else:
        if t.coordinate not in kinds:
            raise ModelError(
                f"joint {joint!r} step {k} uses unknown coordinate {t.coordinate!r}",
                fix="check the model with Model.check() before writing it",
            )
        x_unit = ang if kinds[t.coordinate] == "rotational" else 1.0
        parts.append(f"coordinate = {_str(t.coordinate)}")
        fn = t.function
        body = _function_body(fn, x_unit, y_unit)
        identity = (
            isinstance(fn, Linear) and fn.intercept == 0.0 and float(_num(fn.slope * x_unit / y_unit)) == 1.0
        )
        if isinstance(fn, Linear) and not identity:
            parts.append("function = { " + ", ".join(f"{a} = {b}" for a, b in body) + " }")
        elif not identity:
            name = f"{joint}_{k}"
            functions.append(f"[functions.{_key(name)}]\n" + "".join(f"{a} = {b}\n" for a, b in body))
            parts.append(f"function = {_str(name)}")
        if t.fallbacks:
            parts.append("fallbacks = [" + ", ".join(_str(c) for c in t.fallbacks) + "]")
    return "{ " + ", ".join(parts) + " }"


def model_to_toml(model: Model, *, angle_unit: str = "deg") -> str:
    """The TOML text of ``model`` (see the module docstring)."""
    if angle_unit not in ("deg", "rad"):
        raise ValueError(f"angle_unit must be 'deg' or 'rad', not {angle_unit!r}")
    ang = math.pi / 180.0 if angle_unit == "deg" else 1.0
    out: list[str] = []
    meta = dict(model.metadata)
    description = str(meta.pop("description", ""))
    root = model.segments[0].name
    out.append("[model]")
    out.append(f"name = {_str(model.name)}")
    out.append(f'angle_unit = "{angle_unit}"')
    if description:
        out.append(f"description = {_str(description)}")
    if root != "ground":
        out.append(f"root = {_str(root)}")
    dropped: list[str] = []
    meta = _drop_none(meta, "metadata", dropped)
    if dropped:
        log.warning(
            "model %r: None values are not written (TOML has no null): %s", model.name, ", ".join(dropped)
        )
    if meta:
        out.append("\n[model.metadata]")
        out.extend(f"{_key(str(k))} = {_value(v, str(k))}" for k, v in meta.items())
    for g in model.scale_groups:
        out.append(f"\n[scale_groups.{_key(g.name)}]\nreference_size = {_vec(g.reference_size)}")
    for s in model.segments[1:]:
        out.append(f"\n[[segments]]\nname = {_str(s.name)}")
        if s.scale_group is not None:
            out.append(f"scale_group = {_str(s.scale_group)}")
        if s.component is not None:
            out.append(f"component = {_str(s.component)}")
        if s.mass is not None:
            out.append(f"mass = {_num(s.mass)}")
    kinds = {c.name: c.kind for c in model.coordinates}
    for c in model.coordinates:
        f = ang if c.kind == "rotational" else 1.0
        out.append(f"\n[[coordinates]]\nname = {_str(c.name)}")
        if c.kind != "rotational":
            out.append(f'kind = "{c.kind}"')
        out.append(f"default = {_num(c.default / f)}\nrange = {_vec(c.range, f)}")
        if not c.clamped:
            out.append("clamped = false")
        if c.locked:
            out.append("locked = true")
        if c.component is not None:
            out.append(f"component = {_str(c.component)}")
        if c.requires is not None:
            out.append(f"requires = {_str(c.requires)}")
    functions: list[str] = []
    joint_text: list[str] = []
    # the loader orders joints depth-first (spec.order_joints); writing them in that
    # order makes write -> load -> write reproduce the text exactly
    for j in order_joints(model.joints, root, source=model.source):
        lines = [
            "\n[[joints]]",
            f"name = {_str(j.name)}",
            f"parent = {_str(j.parent)}",
            f"child = {_str(j.child)}",
        ]
        for key, fr in (("parent_frame", j.parent_frame), ("child_frame", j.child_frame)):
            text = _frame(fr, ang)
            if text is not None:
                lines.append(f"{key} = {text}")
        steps = [_transform(t, j.name, k, kinds, ang, functions) for k, t in enumerate(j.transforms)]
        if steps:
            lines.append("transforms = [\n" + "".join(f"  {s},\n" for s in steps) + "]")
        joint_text.append("\n".join(lines))
    out.extend("\n" + f.rstrip("\n") for f in functions)
    out.extend(joint_text)
    for m in model.markers:
        out.append(
            f"\n[[markers]]\nname = {_str(m.name)}\nsegment = {_str(m.segment)}\noffset = {_vec(m.offset)}"
        )
        if m.weight != 1.0:
            out.append(f"weight = {_num(m.weight)}")
        if m.fixed:
            out.append("fixed = true")
        if m.keyword is not None:
            out.append(f"keyword = {_str(m.keyword)}")
        if m.component is not None:
            out.append(f"component = {_str(m.component)}")
    return "\n".join(out) + "\n"


def write_toml_model(model: Model, path: str | os.PathLike[str], *, angle_unit: str = "deg") -> Path:
    """Write ``model`` to ``path`` as TOML (atomically: temp file + rename); return the path.

    Raises :class:`~pipeline.core.errors.ModelError` (with ``path``) if the model
    holds something the format cannot express.
    """
    p = Path(path)
    try:
        text = model_to_toml(model, angle_unit=angle_unit)
    except ModelError as e:
        raise ModelError(e.message, path=p, fix=e.fix) from None
    except ValueError as e:
        raise ModelError(str(e), path=p) from None
    try:
        return atomic_write_text(p, text)
    except OSError as e:
        raise ModelError(
            f"cannot write model file: {e.strerror}",
            path=p,
            fix="check that the folder exists and is writable",
        ) from None
