"""Subject measurements: ``personal.dat``, Vicon VSK, C3D PROCESSING -> :class:`Personal`.

The spec names ``personal.dat`` (hip-centre percentages, knee/ankle diameters,
shoulder offsets) but not its syntax, so we define one (``docs/markers.md``)::

    # subject S01            comments start with '#', anywhere on a line
    mass = 72.6 kg            key = value [unit]; keys case-insensitive
    height = 1.80 m
    knee_diameter_r = 105     lengths: mm (default), cm, m, in
    hip_lateral_l = 30 %      percentages: '%' (default)

Keys: ``mass``, ``height``, ``inter_asis_distance`` and ``marker_diameter``
(Plug-in-Gait's InterAsisDistance and MarkerDiameter) and, per side (suffix
``_r``/``_l``), ``leg_length``, ``foot_length``, ``knee_diameter``,
``ankle_diameter`` (Plug-in-Gait's knee / ankle width), ``elbow_width``,
``wrist_width``, ``hand_thickness``, ``shoulder_offset`` (Plug-in-Gait, a length),
``asis_trochanter_distance`` (Plug-in-Gait), ``thigh_rotation``,
``shank_rotation``, ``tibial_torsion`` (Plug-in-Gait angle offsets; degrees by
default, ``rad`` accepted), ``hip_lateral``/``hip_inferior``/``hip_posterior`` (%
of the inter-ASIS distance, spec 5.1; default 32/34/22, Bell et al. 1990) and
``shoulder_lateral``/``shoulder_inferior``/``shoulder_anterior`` (% of the
shoulder-elbow length, spec 5.4; default -2.5/12.5/-1.25).  Inside, lengths are
metres, mass kg, angles radians, percentages fractions (32 % -> 0.32).  Unknown
key, duplicate key, bad number or unit, non-positive length/mass -> ``ConfigError``
with file and line; an implausible value (wrong unit?) -> a warning.

VSK (XML ``<Parameter>``/``<StaticParameter NAME=... VALUE=...>``) and C3D
PROCESSING carry the Plug-in-Gait names (``Bodymass`` kg, ``Height`` mm,
``LeftKneeWidth``/``LKneeWidth`` mm, ``InterAsisDistance``,
``LeftAsisTrocanterDistance`` mm, ``LeftTibialTorsion`` deg, ...); 0 or no VALUE
means "not entered" -- as in Plug-in-Gait, where an entered (non-zero) value wins
over the one it would compute.
:func:`merge_personal` combines sources, the first given value winning; the
session uses ``[session] personal_precedence`` (default personal.dat > VSK > C3D)
and every value records where it came from in ``Personal.sources``.
"""

from __future__ import annotations

import difflib
import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from ..core.errors import ConfigError
from .units import LENGTH_UNITS

__all__ = [
    "Personal",
    "FIELDS",
    "DEFAULTS",
    "parse_personal",
    "read_personal",
    "personal_from_vsk",
    "personal_from_processing",
    "merge_personal",
]

_LOG = logging.getLogger(__name__)
_SIDED = {
    "leg_length": "length",
    "foot_length": "length",
    "knee_diameter": "length",
    "ankle_diameter": "length",
    "elbow_width": "length",
    "wrist_width": "length",
    "hand_thickness": "length",
    "shoulder_offset": "length",
    "asis_trochanter_distance": "length",
    "thigh_rotation": "angle",
    "shank_rotation": "angle",
    "tibial_torsion": "angle",
    "hip_lateral": "fraction",
    "hip_inferior": "fraction",
    "hip_posterior": "fraction",
    "shoulder_lateral": "fraction",
    "shoulder_inferior": "fraction",
    "shoulder_anterior": "fraction",
}
#: field name -> quantity kind ("length" m, "mass" kg, "angle" rad, "fraction")
FIELDS: dict[str, str] = {
    "mass": "mass",
    "height": "length",
    "inter_asis_distance": "length",
    "marker_diameter": "length",
    **{f"{b}_{s}": k for b, k in _SIDED.items() for s in "rl"},
}
#: defaults for the percentage fields (spec 5.1 Bell 1990; spec 5.4), as fractions
DEFAULTS: dict[str, float] = {
    "hip_lateral": 0.32,
    "hip_inferior": 0.34,
    "hip_posterior": 0.22,
    "shoulder_lateral": -0.025,
    "shoulder_inferior": 0.125,
    "shoulder_anterior": -0.0125,
}
_UNITS = {
    "length": LENGTH_UNITS,
    "mass": {"kg": 1.0, "g": 1e-3, "lb": 0.45359237, "lbs": 0.45359237},
    "fraction": {"%": 0.01, "percent": 0.01},
    "angle": {"deg": math.pi / 180.0, "degrees": math.pi / 180.0, "rad": 1.0},
}
_DEFAULT_UNIT = {"length": "mm", "mass": "kg", "fraction": "%", "angle": "deg"}
# plausible ranges inside (m, kg); outside -> warning "check the unit"
_RANGE = {
    "mass": (2.0, 300.0),
    "height": (0.4, 2.6),
    "leg_length": (0.2, 1.5),
    "foot_length": (0.05, 0.4),
    "shoulder_offset": (0.0, 0.2),
    "hand_thickness": (0.005, 0.1),
    "inter_asis_distance": (0.1, 0.5),
    "asis_trochanter_distance": (0.01, 0.2),
    "marker_diameter": (0.003, 0.05),
}
#: angle offsets beyond this (rad) are implausible (degrees entered as radians?)
_ANGLE_RANGE = (-math.pi / 2, math.pi / 2)
_WIDTH_RANGE = (0.01, 0.3)
# Plug-in-Gait parameter base names (VSK: Left/Right prefix, C3D: L/R prefix) -> our base
_PIG_SIDED = {
    "legLength": "leg_length",
    "kneeWidth": "knee_diameter",
    "ankleWidth": "ankle_diameter",
    "elbowWidth": "elbow_width",
    "wristWidth": "wrist_width",
    "handThickness": "hand_thickness",
    "shoulderOffset": "shoulder_offset",
    "asisTrocanterDistance": "asis_trochanter_distance",
    "thighRotation": "thigh_rotation",
    "shankRotation": "shank_rotation",
    "tibialTorsion": "tibial_torsion",
}
#: Plug-in-Gait parameters without a side
_PIG_UNSIDED = {
    "bodymass": "mass",
    "height": "height",
    "interasisdistance": "inter_asis_distance",
    "markerdiameter": "marker_diameter",
}
# PiG stores mm, kg and (these offsets) degrees
_PIG_UNIT = {"length": 1e-3, "mass": 1.0, "angle": math.pi / 180.0}


@dataclass(frozen=True)
class Personal:
    """One subject's measurements; None = not given.  Metres, kg, radians, fractions.

    ``sources`` maps each given field to where it came from (``"personal.dat
    /path:3"``, ``"vsk /path:LeftKneeWidth"``, ``"c3d /path:PROCESSING:Height"``).
    """

    mass: float | None = None
    height: float | None = None
    inter_asis_distance: float | None = None
    marker_diameter: float | None = None
    leg_length_r: float | None = None
    leg_length_l: float | None = None
    foot_length_r: float | None = None
    foot_length_l: float | None = None
    knee_diameter_r: float | None = None
    knee_diameter_l: float | None = None
    ankle_diameter_r: float | None = None
    ankle_diameter_l: float | None = None
    elbow_width_r: float | None = None
    elbow_width_l: float | None = None
    wrist_width_r: float | None = None
    wrist_width_l: float | None = None
    hand_thickness_r: float | None = None
    hand_thickness_l: float | None = None
    shoulder_offset_r: float | None = None
    shoulder_offset_l: float | None = None
    asis_trochanter_distance_r: float | None = None
    asis_trochanter_distance_l: float | None = None
    thigh_rotation_r: float | None = None
    thigh_rotation_l: float | None = None
    shank_rotation_r: float | None = None
    shank_rotation_l: float | None = None
    tibial_torsion_r: float | None = None
    tibial_torsion_l: float | None = None
    hip_lateral_r: float | None = None
    hip_lateral_l: float | None = None
    hip_inferior_r: float | None = None
    hip_inferior_l: float | None = None
    hip_posterior_r: float | None = None
    hip_posterior_l: float | None = None
    shoulder_lateral_r: float | None = None
    shoulder_lateral_l: float | None = None
    shoulder_inferior_r: float | None = None
    shoulder_inferior_l: float | None = None
    shoulder_anterior_r: float | None = None
    shoulder_anterior_l: float | None = None
    sources: Mapping[str, str] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def value(self, name: str) -> float | None:
        """The given value, else the documented default (percentage fields), else None."""
        v = getattr(self, name)
        return DEFAULTS.get(name[:-2]) if v is None and name[-2:] in ("_r", "_l") else v

    def source(self, name: str) -> str | None:
        """Where :meth:`value` comes from: a source string, ``"default"`` or None."""
        if name in self.sources:
            return self.sources[name]
        return "default" if self.value(name) is not None else None

    def given(self) -> dict[str, float]:
        """``{field: value}`` of the fields that were given."""
        return {f: getattr(self, f) for f in FIELDS if getattr(self, f) is not None}


def _build(values: dict[str, float], sources: dict[str, str], warnings: list[str]) -> Personal:
    for name, v in values.items():
        lo, hi = _RANGE.get(
            name[:-2] if name[-2:] in ("_r", "_l") else name,
            _WIDTH_RANGE if FIELDS[name] == "length" else (-math.inf, math.inf),
        )
        if FIELDS[name] == "fraction":
            lo, hi = -1.0, 1.0
        elif FIELDS[name] == "angle":
            lo, hi = _ANGLE_RANGE
        if not lo <= v <= hi:
            msg = f"{sources[name]}: {name} = {v:g} (SI) is outside the plausible {lo:g}..{hi:g}; check the unit"
            warnings.append(msg)
            _LOG.warning(msg)
    return Personal(**values, sources=dict(sources), warnings=tuple(warnings))


def parse_personal(text: str, *, path: str | Path | None = None) -> Personal:
    """Parse personal.dat text (format in the module docstring)."""
    values: dict[str, float] = {}
    sources: dict[str, str] = {}
    lines: dict[str, int] = {}
    for ln, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue

        def fail(msg: str, fix: str | None = None) -> ConfigError:
            return ConfigError(msg, path=path, line=ln, fix=fix)

        if "=" not in line:
            raise fail(f"expected 'key = value [unit]', got {line!r}")
        key, rhs = (s.strip() for s in line.split("=", 1))
        key = key.casefold()
        if key not in FIELDS:
            near = difflib.get_close_matches(key, list(FIELDS), n=3)
            raise fail(
                f"unknown key {key!r}",
                fix=f"did you mean {near}?" if near else f"known keys: {', '.join(FIELDS)}",
            )
        if key in lines:
            raise fail(f"{key} given twice (first on line {lines[key]})", fix="keep one")
        parts = rhs.replace("%", " %").split()
        if not 1 <= len(parts) <= 2:
            raise fail(f"{key}: expected a number and an optional unit, got {rhs!r}")
        kind = FIELDS[key]
        try:
            number = float(parts[0])
        except ValueError:
            raise fail(f"{key}: {parts[0]!r} is not a number") from None
        if not math.isfinite(number):
            raise fail(f"{key}: value must be finite")
        unit = parts[1] if len(parts) == 2 else _DEFAULT_UNIT[kind]
        try:
            factor = _UNITS[kind][unit.casefold()]
        except KeyError:
            raise fail(
                f"{key}: unknown {kind} unit {unit!r}", fix=f"use one of {sorted(_UNITS[kind])}"
            ) from None
        if kind in ("length", "mass") and number <= 0:
            raise fail(f"{key} must be > 0, got {number:g}", fix="leave the key out if it is unknown")
        values[key], lines[key] = number * factor, ln
        sources[key] = f"personal.dat {path}:{ln}"
    return _build(values, sources, [])


def read_personal(path: str | Path) -> Personal:
    """Read a personal.dat file; ``ConfigError`` names the file and line."""
    p = Path(path)
    try:
        if p.stat().st_size > 1_000_000:
            raise ConfigError("personal.dat is larger than 1 MB; wrong file?", path=p)
        text = p.read_text(encoding="utf-8-sig", errors="strict")
    except OSError as e:
        raise ConfigError(f"cannot read personal data: {e.strerror}", path=p) from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"not a text file ({e.reason})", path=p) from None
    return parse_personal(text, path=p)


def _from_pig(params: Mapping[str, float], *, prefixes: tuple[str, str], label: str) -> Personal:
    """Plug-in-Gait parameters (mm, kg; 0 = not entered) -> Personal."""
    table = dict(_PIG_UNSIDED)
    for base, field_base in _PIG_SIDED.items():
        for side, pre in zip("rl", prefixes):
            table[(pre + base).casefold()] = f"{field_base}_{side}"
    values: dict[str, float] = {}
    sources: dict[str, str] = {}
    warnings: list[str] = []
    for name, v in params.items():
        ours = table.get(name.casefold())
        if ours is None or v == 0:
            continue
        if not math.isfinite(v) or (v < 0 and FIELDS[ours] != "angle"):
            warnings.append(f"{label}:{name} = {v!r} ignored (not a positive number)")
            continue
        value = v * _PIG_UNIT[FIELDS[ours]]
        if ours in values and abs(values[ours] - value) > 1e-9:
            warnings.append(f"{label}:{name} = {v:g} disagrees with {sources[ours]}; first kept")
            continue
        values.setdefault(ours, value)
        sources.setdefault(ours, f"{label}:{name}")
    return _build(values, sources, warnings)


def personal_from_processing(processing: Mapping[str, float], *, path: str | Path | None = None) -> Personal:
    """From C3D PROCESSING scalars (``trial.metadata["processing"]``): ``Bodymass``, ``LKneeWidth``, ..."""
    return _from_pig(
        {k: float(v) for k, v in processing.items()}, prefixes=("R", "L"), label=f"c3d {path}:PROCESSING"
    )


def personal_from_vsk(path: str | Path) -> Personal:
    """From a Vicon VSK subject file (XML; ``LeftKneeWidth``, ``Bodymass``, ``Height``, ...)."""
    p = Path(path)
    try:
        if p.stat().st_size > 50_000_000:
            raise ConfigError("VSK file is larger than 50 MB; wrong file?", path=p)
        root = ET.parse(p).getroot()
    except OSError as e:
        raise ConfigError(f"cannot read VSK file: {e.strerror}", path=p) from None
    except ET.ParseError as e:
        raise ConfigError(
            f"not valid XML: {e}", path=p, line=e.position[0], fix="export the subject again from Nexus"
        ) from None
    if root.tag.rsplit("}", 1)[-1] != "KinematicModel":
        raise ConfigError(f"root element is <{root.tag}>, not <KinematicModel>: not a Vicon VSK", path=p)
    params: dict[str, float] = {}
    for el in root.iter():
        if el.tag.rsplit("}", 1)[-1] not in ("Parameter", "StaticParameter"):
            continue
        name, value = el.get("NAME"), el.get("VALUE")
        if not name or value is None:  # EXPRESSION-only parameters carry no measurement
            continue
        try:
            params.setdefault(name, float(value))
        except ValueError:
            raise ConfigError(f"parameter {name}: VALUE {value!r} is not a number", path=p) from None
    return _from_pig(params, prefixes=("Right", "Left"), label=f"vsk {p}")


def merge_personal(sources: Sequence[Personal]) -> Personal:
    """Combine sources in precedence order: each field from the first source that gives it.

    A lower-precedence source that disagrees (> 1e-6 relative) adds a warning.
    """
    values: dict[str, float] = {}
    origin: dict[str, str] = {}
    warnings: list[str] = [w for s in sources for w in s.warnings]
    for src in sources:
        for name, v in src.given().items():
            if name not in values:
                values[name], origin[name] = v, src.sources.get(name, "?")
            elif abs(values[name] - v) > 1e-6 * max(1.0, abs(v)):
                msg = (
                    f"{name}: {values[name]:g} from {origin[name]} overrides {v:g} "
                    f"from {src.sources.get(name, '?')}"
                )
                warnings.append(msg)
                _LOG.warning(msg)
    return replace(Personal(), **values, sources=origin, warnings=tuple(warnings))


assert {f.name for f in fields(Personal)} - {"sources", "warnings"} == set(FIELDS)
