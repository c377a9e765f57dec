"""Length units: the one table that converts file units to metres.

Files spell units many ways: ``mm``, ``MM``, ``millimeters``, ``Millimetres``,
``m``, ``meters``, ``cm`` (OpenSim's ``Units`` class accepts ``mm``,
``millimeters``, ``cm``, ``centimeters``, ``m``, ``meters`` in either case),
and C3D writers cut ``POINT:UNITS`` to its declared CHAR width (``mete`` in
the c3d.org sample15 files, a 4-byte field).  :func:`parse_length_unit`
accepts all of them and says when the spelling was not a standard one;
anything else stays an error (a wrong guess would scale a subject by 1000).
"""

from __future__ import annotations

import re
from os import PathLike

import numpy as np

from ..core.errors import UnreadableTrialError

__all__ = [
    "LENGTH_UNITS",
    "metres_per_unit",
    "parse_length_unit",
    "unknown_unit",
    "infer_unit_from_magnitude",
]

#: metres per unit, keyed by the lower-cased unit string as files spell it
LENGTH_UNITS: dict[str, float] = {
    "mm": 1e-3,
    "millimeter": 1e-3,
    "millimeters": 1e-3,
    "millimetre": 1e-3,
    "millimetres": 1e-3,
    "cm": 1e-2,
    "centimeter": 1e-2,
    "centimeters": 1e-2,
    "centimetre": 1e-2,
    "centimetres": 1e-2,
    "dm": 1e-1,
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "in": 0.0254,
    "inch": 0.0254,
    "inches": 0.0254,
}
#: the short symbol of each factor (what Trial.units reports for a long or truncated spelling)
_SYMBOL = {1e-3: "mm", 1e-2: "cm", 1e-1: "dm", 1.0: "m", 0.0254: "in"}
#: long spellings a truncated field may be cut from (the prefix must be >= 3 letters)
_LONG = ("millimeter", "millimetre", "centimeter", "centimetre", "meter", "metre", "inches")
_PUNCT = re.compile(r"[\s\[\]().]+")


def parse_length_unit(unit: str) -> tuple[str, float, bool] | None:
    """``(symbol, metres per unit, standard spelling?)`` for a unit as written, or None.

    Case, surrounding spaces, brackets and a trailing dot are ignored
    (``" MM"``, ``"[mm]"``, ``"mm."``); a prefix of at least 3 letters of a
    long spelling is accepted as truncated (``"mete"`` -> metres,
    ``"millim"`` -> millimetres), standard = False.

    >>> parse_length_unit("Millimeters")
    ('mm', 0.001, True)
    >>> parse_length_unit("mete")
    ('m', 1.0, False)
    """
    key = _PUNCT.sub("", unit).lower()
    if not key:
        return None
    if key in LENGTH_UNITS:
        f = LENGTH_UNITS[key]
        return _SYMBOL[f], f, key == unit.strip().lower()
    if len(key) >= 3:
        hits = {LENGTH_UNITS[w] for w in _LONG if w.startswith(key)}
        if len(hits) == 1:
            f = hits.pop()
            return _SYMBOL[f], f, False
    return None


def metres_per_unit(unit: str, *, path: str | PathLike[str] | None = None) -> float:
    """Return the factor that turns ``unit`` into metres, or raise naming the file.

    >>> metres_per_unit("MM")
    0.001
    """
    hit = parse_length_unit(unit)
    if hit is None:
        raise unknown_unit(unit, path=path)
    return hit[1]


def unknown_unit(unit: str, *, path: str | PathLike[str] | None = None) -> UnreadableTrialError:
    """The error for a length unit :func:`parse_length_unit` does not know."""
    return UnreadableTrialError(
        f"unknown length unit {unit!r}",
        path=path,
        fix="use one of ['cm', 'in', 'm', 'mm'] (or millimeters, meters, ...) in the file's units field",
    )


def infer_unit_from_magnitude(values) -> str:
    """Guess the unit of lab coordinates from their magnitude (metres vs millimetres).

    Human motion capture spans about 0.1-10 m.  A 95th-percentile absolute
    coordinate above 20 means millimetres, below 20 metres.  Callers must record
    the guess in ``Trial.warnings`` (and a ``units_inferred`` finding).
    """
    a = np.abs(np.asarray(values, dtype=float))
    a = a[np.isfinite(a) & (a > 0)]
    if a.size == 0:
        return "mm"
    return "mm" if float(np.percentile(a, 95)) > 20.0 else "m"
