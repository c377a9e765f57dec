"""Wrong length units caught by body size: a subject must be human-sized.

A file in millimetres labelled metres reads as a 1,700 m tall subject; the static
stage then scales the model by ~1000 and fits with metres of RMS -- without an error.
:func:`check_units` measures the session's static trial and compares the result
with human anthropometric ranges; each motion trial is compared with the static.

Measures (distance between two marker keywords, median over the frames that see
both; ranges in metres, deliberately wide -- they only have to separate a factor of
2.54 or 10 from the truth, not judge a subject):

==========================  =================  ============  ==============================
measure                     keywords           range (m)     source of the range
==========================  =================  ============  ==============================
inter-ASIS distance         RASIS-LASIS        0.12 - 0.45   adults 0.20-0.30 (Bell et al.
                                                             1990); children from 0.15
thigh (ASIS to knee)        [RL]ASIS-[RL]Knee  0.15 - 0.85   0.245 H (Winter 2009, Tab. 4.1)
shank (knee to ankle)       Knee-Ankle         0.12 - 0.75   0.246 H
foot (heel to toe marker)   Heel-Toe           0.06 - 0.45   0.152 H
upper arm (shoulder-elbow)  Shoulder-Elbow     0.09 - 0.60   0.186 H
forearm (elbow-wrist)       Elbow-Wrist        0.07 - 0.50   0.146 H
marker cloud extent         all markers        0.03 - 3.00   stature <= 2.72 m (R. Wadlow);
                                                             arm span ~ stature
==========================  =================  ============  ==============================

``H`` = stature, 0.8 m (a two-year-old) to 2.3 m, widened for marker placement (an
ASIS marker sits above the hip centre, skin markers stand off the bone).  Bell, A.L.,
Pedersen, D.R., Brand, R.A. (1990) J Biomech 23(6):617-621; Winter, D.A. (2009)
*Biomechanics and Motor Control of Human Movement*, 4th ed., Wiley, Table 4.1.

A trial is **implausible** when any available measure is outside its range.  The
candidate corrections are the unit changes between mm, cm, m and in (factor =
metres per true unit / metres per declared unit); one candidate under which every
measure is plausible is the correction.  Motion trials are compared with the
(corrected) static: the median ratio of their measures to the static's must lie in
[0.5, 2], else the one unit change that brings it there is the correction.

``[session] units`` (or ``units`` in ``session.toml``):

- ``"auto"`` (default): correct, with an error-level finding ``units_corrected`` per
  corrected trial (QC flag), and say so in the warnings;
- ``"trust"``: use the files' units; an implausible trial with a correction fails the
  session naming the unit to set;
- ``"mm"``, ``"cm"``, ``"m"``, ``"in"``: every trial of the session is in that unit,
  whatever the files declare (the fix for a lab that exports wrong headers).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import SessionError
from .trial import Trial
from .units import metres_per_unit

__all__ = ["UNIT_CHOICES", "UnitFinding", "check_units", "body_measures", "MEASURES"]

_LOG = logging.getLogger(__name__)
UNIT_CHOICES = ("auto", "trust", "mm", "cm", "m", "in")
_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}
#: (name, keyword a, keyword b, low, high) in metres (module docstring)
MEASURES: tuple[tuple[str, str, str, float, float], ...] = (
    ("inter-ASIS distance", "RASIS", "LASIS", 0.12, 0.45),
    ("right thigh (ASIS to knee)", "RASIS", "RKneeLat", 0.15, 0.85),
    ("left thigh (ASIS to knee)", "LASIS", "LKneeLat", 0.15, 0.85),
    ("right shank (knee to ankle)", "RKneeLat", "RAnkleLat", 0.12, 0.75),
    ("left shank (knee to ankle)", "LKneeLat", "LAnkleLat", 0.12, 0.75),
    ("right foot (heel to toe)", "RHeel", "RToe", 0.06, 0.45),
    ("left foot (heel to toe)", "LHeel", "LToe", 0.06, 0.45),
    ("right upper arm (shoulder to elbow)", "RShoulder", "RElbowLat", 0.09, 0.60),
    ("left upper arm (shoulder to elbow)", "LShoulder", "LElbowLat", 0.09, 0.60),
    ("right forearm (elbow to wrist)", "RElbowLat", "RWristLat", 0.07, 0.50),
    ("left forearm (elbow to wrist)", "LElbowLat", "LWristLat", 0.07, 0.50),
)
EXTENT = ("marker cloud extent", 0.03, 3.0)
#: a motion trial's size relative to the static that needs no correction
_RATIO = (0.5, 2.0)
#: frames sampled for the extent (pairwise distances cost M^2 per frame)
_EXTENT_FRAMES = 25


@dataclass(frozen=True)
class UnitFinding:
    """A trial read in another unit than declared (``factor`` applied to its positions)."""

    file: str
    declared: str
    unit: str
    factor: float
    evidence: str
    details: dict[str, Any] = field(default_factory=dict)


def _symbol(trial: Trial) -> tuple[str, float]:
    f = metres_per_unit(trial.units, path=trial.path)
    sym = min(_UNITS, key=lambda u: abs(np.log(_UNITS[u] / f)))
    return sym, f


def _pair_median(trial: Trial, a: str, b: str) -> float | None:
    kw = list(trial.keywords)
    if a not in kw or b not in kw:
        return None
    d = np.linalg.norm(trial.positions[:, kw.index(a)] - trial.positions[:, kw.index(b)], axis=-1)
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else None


def _extent(trial: Trial) -> float | None:
    pos = trial.positions
    if pos.shape[0] == 0 or pos.shape[1] < 2:
        return None
    idx = np.unique(np.linspace(0, pos.shape[0] - 1, min(_EXTENT_FRAMES, pos.shape[0])).astype(int))
    best = []
    for f in idx:
        p = pos[f][np.isfinite(pos[f]).all(-1)]
        if len(p) >= 2:
            best.append(float(np.max(np.linalg.norm(p[:, None] - p[None], axis=-1))))
    return float(np.median(best)) if best else None


def body_measures(trial: Trial) -> dict[str, tuple[float, float, float]]:
    """``{measure: (value m as read, low, high)}`` of the measures the trial allows."""
    out = {}
    for name, a, b, lo, hi in MEASURES:
        v = _pair_median(trial, a, b)
        if v is not None and v > 0:
            out[name] = (v, lo, hi)
    ext = _extent(trial)
    if ext is not None and ext > 0:
        out[EXTENT[0]] = (ext, EXTENT[1], EXTENT[2])
    return out


def _plausible(meas: dict[str, tuple[float, float, float]], k: float) -> bool:
    return all(lo <= v * k <= hi for v, lo, hi in meas.values())


def _candidates(declared: str) -> list[tuple[str, float]]:
    return [(u, f / _UNITS[declared]) for u, f in _UNITS.items() if u != declared]


def _describe(meas: dict[str, tuple[float, float, float]], k: float = 1.0) -> str:
    """The first measure out of its range (else the first one), as a phrase."""
    bad = [(n, x) for n, x in meas.items() if not x[1] <= x[0] * k <= x[2]]
    name, (v, lo, hi) = (bad or list(meas.items()))[0]
    return f"{name} {v * k:.4g} m (humans: {lo:g}-{hi:g} m)"


def _scaled(trial: Trial, unit: str, factor: float, why: str) -> Trial:
    return trial.replace(
        positions=trial.positions * factor,
        units=unit,
        warnings=(*trial.warnings, why),
    )


def _correct(trial: Trial, declared: str, unit: str, k: float, evidence: str, mode: str, fix_where: str):
    if mode == "trust":
        raise SessionError(
            f"{trial.path.name}: impossible body size with the declared unit {declared!r}: {evidence}; "
            f"the coordinates fit {unit!r}",
            path=trial.path,
            fix=f'set units = "{unit}" {fix_where} (or [session] units = "auto"), or fix the file\'s unit',
        )
    why = (
        f"units corrected: declared {declared!r} but the body sizes fit {unit!r} ({evidence}); "
        f"read as {unit!r}"
    )
    _LOG.warning("%s: %s", trial.path.name, why)
    return _scaled(trial, unit, k, why), UnitFinding(trial.path.name, declared, unit, k, evidence)


def check_units(
    static: Trial, motions: Sequence[Trial], mode: str = "auto", *, fix_where: str = "in session.toml"
) -> tuple[Trial, tuple[Trial, ...], tuple[UnitFinding, ...], tuple[str, ...]]:
    """Body-size check and unit correction of a session's trials (module docstring).

    Returns ``(static, motions, corrections, warnings)``; raises :class:`SessionError`
    in ``"trust"`` mode for a trial whose declared unit is impossible.
    """
    if mode not in UNIT_CHOICES:
        raise ValueError(f"units must be one of {UNIT_CHOICES}, not {mode!r}")
    warnings: list[str] = []
    if mode in _UNITS:  # forced unit: whatever the files declare
        out = []
        for t in (static, *motions):
            sym, f = _symbol(t)
            out.append(
                t if sym == mode else _scaled(t, mode, _UNITS[mode] / f, f"read as {mode!r} (units setting)")
            )
        static, motions = out[0], tuple(out[1:])
        meas = body_measures(static)
        if meas and not _plausible(meas, 1.0):
            warnings.append(f"{static.path.name}: implausible body size in {mode!r}: {_describe(meas)}")
        return static, tuple(motions), (), tuple(warnings)
    found: list[UnitFinding] = []
    declared, _ = _symbol(static)
    meas = body_measures(static)
    if meas and not _plausible(meas, 1.0):
        fits = [(u, k) for u, k in _candidates(declared) if _plausible(meas, k)]
        if len(fits) == 1:
            u, k = fits[0]
            static, f = _correct(static, declared, u, k, _describe(meas), mode, fix_where)
            found.append(f)
            meas = {n: (v * k, lo, hi) for n, (v, lo, hi) in meas.items()}
        else:
            warnings.append(
                f"{static.path.name}: implausible body size ({_describe(meas)}) and no single unit "
                "explains it: check the file's unit and the marker labels"
            )
            meas = {}
    out_m = []
    for t in motions:
        t2, f = _check_motion(t, meas, mode, fix_where, warnings)
        out_m.append(t2)
        if f is not None:
            found.append(f)
    return static, tuple(out_m), tuple(found), tuple(warnings)


def _check_motion(t: Trial, static_meas, mode: str, fix_where: str, warnings: list[str]):
    declared, _ = _symbol(t)
    mine = body_measures(t)
    common = [n for n in mine if n in static_meas]
    if not common:  # nothing to compare with: the absolute ranges
        if mine and not _plausible(mine, 1.0):
            fits = [(u, k) for u, k in _candidates(declared) if _plausible(mine, k)]
            if len(fits) == 1:
                return _correct(t, declared, fits[0][0], fits[0][1], _describe(mine), mode, fix_where)
            warnings.append(f"{t.path.name}: implausible body size ({_describe(mine)})")
        return t, None
    r = float(np.median([mine[n][0] / static_meas[n][0] for n in common]))
    lo, hi = _RATIO
    if lo <= r <= hi:
        return t, None
    fits = [(u, k) for u, k in _candidates(declared) if lo <= r * k <= hi]
    evidence = f"its markers are {r:.4g} times as far apart as in the static trial"
    if len(fits) == 1:
        return _correct(t, declared, fits[0][0], fits[0][1], evidence, mode, fix_where)
    warnings.append(f"{t.path.name}: {evidence}, and no single unit explains it")
    return t, None
