"""Foot strike / foot off from the kinematics, when a trial carries no events.

**Zeni et al. (2008)** -- the default.  Per side, with ``d(t)`` the horizontal unit
vector the subject faces (:mod:`.markers`: from the pelvis, else the feet) and ``P``
the sacrum (or PSIS midpoint, else the pelvis centroid)::

    s_heel(t) = (heel(t) - P(t)) . d(t)       foot strike = local maxima of s_heel
    s_toe(t)  = (toe(t)  - P(t)) . d(t)       foot off    = local minima of s_toe

The foot is furthest ahead of the pelvis at initial contact and furthest behind
it at toe off.  Only the pelvis-relative horizontal motion is used, so the method
works in either direction along either lab axis, through turns (``d`` follows the
pelvis), and on a treadmill, where nothing progresses in the lab.

**Foot velocity (O'Connor et al. 2007)** -- the fallback when there is no pelvis
reference or Zeni's events fail the checks.  The foot centre ``c`` = midpoint of heel
and toe; its vertical velocity ``v(t) = dc_y/dt``: foot strike = the trough of ``v``
(the foot's fastest descent, ending at contact) in the lower part of the foot's
vertical range, foot off = the peak of ``v`` (the foot lifting) that follows a stance.
Vertical only, so it works on treadmills too.

Both run on gap-filled (``max_gap_s``), low-passed (``lowpass_hz``, zero-phase
Butterworth) positions.  Extrema are kept when their prominence is at least a
quarter of the signal's robust range (5th-95th percentile) and, within half a stride
period (autocorrelation), only the most prominent survives; positions are refined
to a sub-frame time by a parabola through the three samples around the extremum.

**Checks** (:func:`check_sequence`): per side strikes and offs must alternate (of two
strikes in a row the less prominent goes: a duplicate), stance and swing must each
last at least 0.1 x the stride period; a trial whose heel moves less than
``min_heel_excursion_m`` relative to the pelvis is not gait (no events).  Cycle
plausibility (duration, stance %, turning) is judged in :mod:`.cycles` for every
event source.  Detected events carry ``source = "detected:zeni"`` or
``"detected:velocity"``.

Zeni JA, Richards JG, Higginson JS (2008) Two simple methods for determining gait
events during treadmill and overground walking using kinematic data. *Gait Posture*
27(4):710-714.  O'Connor CM, Thorpe SK, O'Malley MJ, Vaughan CL (2007) Automatic
detection of gait events using kinematic data. *Gait Posture* 25(3):469-474.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.events import Event
from .markers import SIDES, VERTICAL, GaitMarkers
from .options import GaitAnalysisOptions
from .signals import Extremum, dominant_period, extrema, fill_gaps, lowpass

__all__ = ["Detection", "Candidate", "detect_events", "zeni_events", "velocity_events", "check_sequence"]

_MIN_PROMINENCE = 0.25  # of the signal's robust range
_SEPARATION = 0.5  # of the stride period: one event of a kind per half stride
_MIN_PHASE = 0.1  # of the stride period: shortest stance / swing
_MIN_SWING = 0.2  # velocity method: a foot off precedes the next strike by at least this
_STRIKE_PROMINENCE = 0.1  # velocity method: the contact trough is shallow; its height selects it
_FOOT_LOW = 0.35  # velocity method: strikes where the foot centre is in the lower 35 % of its range
_MIN_RISE_M = 0.02  # velocity method: a foot that rises less than this is not walking
_WINDOW = (0.05, 0.2)  # strike refinement window around the estimate (stride fractions)
_LANDING_M = 0.02  # a landing lies within 2 cm of the marker's stance level
_SWING_DESCENT_MPS = 0.1  # velocity method: a foot coming down to land, not standing
_DESCENT_MPS = 0.03  # a start-of-trial landing follows a descent of at least 30 mm/s
_LANDING_HALF = 1  # a landing is the lowest sample within +-2 samples
_FLIGHT_M = 0.015  # running: every foot marker this far above its stance level ...
_FLIGHT_FRACTION = 0.05  # ... in more than this fraction of the frames
_TAKEOFF_HZ = 10.0  # running foot off: low-pass of the toe height before its acceleration


@dataclass(frozen=True)
class Candidate:
    """A detected event before it becomes an :class:`~pipeline.io.events.Event`:
    side, kind, sub-frame ``position`` (0-based index) and ``score`` (prominence)."""

    side: str
    kind: str
    position: float
    score: float


@dataclass(frozen=True)
class Detection:
    """What :func:`detect_events` found: events (sorted by time), the method used (None if none
    worked), the stride period estimate (s), notes for the report, the gait ``mode``
    ("walking" / "running") and the fraction of frames with no foot on the ground."""

    events: tuple[Event, ...]
    method: str | None
    period_s: float | None
    notes: tuple[str, ...]
    mode: str = "walking"
    flight_fraction: float | None = None


def _prepare(x: np.ndarray | None, m: GaitMarkers, o: GaitAnalysisOptions) -> np.ndarray | None:
    if x is None:
        return None
    y = fill_gaps(x, int(round(o.max_gap_s * m.rate)))
    if o.lowpass_hz < m.rate / 2:
        y = lowpass(y, o.lowpass_hz, m.rate)
    return y


def _robust_range(x: np.ndarray) -> float:
    v = x[np.isfinite(x)]
    if v.size < 3:
        return 0.0
    lo, hi = np.percentile(v, [5, 95])
    return float(hi - lo)


def _pick(found: list[Extremum], rng: float, min_sep: float) -> list[Extremum]:
    """Extrema with prominence >= 25 % of ``rng``; within ``min_sep`` samples the most prominent."""
    keep = sorted((e for e in found if e.prominence >= _MIN_PROMINENCE * rng), key=lambda e: -e.prominence)
    chosen: list[Extremum] = []
    for e in keep:
        if all(abs(e.position - c.position) >= min_sep for c in chosen):
            chosen.append(e)
    return sorted(chosen, key=lambda e: e.position)


def _with_start(found: list[Extremum], x: np.ndarray, sep: float, plausible) -> list[Extremum]:
    """``found`` plus a provisional extremum at the first valid sample when ``x`` falls from it,
    nothing was found within ``sep`` samples and ``plausible(i)`` says the foot is about to land
    there: the strike may lie just inside the recording (a trial starting in terminal swing).
    :func:`refine_strikes` keeps it only if the foot then lands."""
    first = np.flatnonzero(np.isfinite(x))
    if first.size < 3 or (found and found[0].position <= first[0] + sep):
        return found
    i = int(first[0])
    if x[i] > x[i + 1] > x[i + 2] and plausible(i):
        return [Extremum(i, float(i), float(x[i]), 0.0)] + found
    return found


def _period(signals: list[np.ndarray | None], m: GaitMarkers, o: GaitAnalysisOptions) -> float | None:
    found = [
        p
        for x in signals
        if x is not None and (p := dominant_period(x, m.rate, o.min_stride_s, o.max_stride_s))
    ]
    return float(np.median(found)) if found else None


def _raw_heights(m: GaitMarkers, o: GaitAnalysisOptions) -> dict:
    """``{(side, "heel"|"toe"): (F,) height}``, gap-filled but not filtered (None when absent).

    Contact is a sharp event: a running heel lands, bounces a few millimetres and then
    compresses the shoe; a low-pass at gait frequencies moves the first minimum by tens of
    milliseconds (measured on the Fukuchi running trial: +68 ms at 7 Hz, +8 ms unfiltered)."""
    out = {}
    gap = int(round(o.max_gap_s * m.rate))
    for side in SIDES:
        for name, track in (("heel", m.heel[side]), ("toe", m.toe[side])):
            y = None if track is None else fill_gaps(track[:, VERTICAL], gap)
            out[side, name] = y if y is not None and np.isfinite(y).any() else None
    return out


def _landing(y: np.ndarray, lo: int, hi: int, floor: float) -> float | None:
    """Sub-frame position of the first sample in ``[lo, hi)`` that is the lowest of its
    ``+-_LANDING_HALF`` neighbours and within ``_LANDING_M`` of ``floor``, else None."""
    w = _LANDING_HALF
    lo, hi = max(lo, w), min(hi, y.size - w)
    for i in range(lo, hi):
        seg = y[i - w : i + w + 1]
        b = y[i]
        if not np.isfinite(seg).all() or b > floor + _LANDING_M or b > seg.min() or b == y[i + 1]:
            continue
        a, c = y[i - 1], y[i + 1]
        den = a - 2 * b + c
        return i + (float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 0 else 0.0)
    return None


def _descends_to(y: np.ndarray, start: int, landing: float, rate: float) -> bool:
    """A provisional strike at the trial's start is a landing only if the marker comes down to it:
    at least ``_DESCENT_MPS`` on average from the first sample (a foot already standing does not)."""
    k = int(np.floor(landing))
    if k <= start or not (np.isfinite(y[start]) and np.isfinite(y[k])):
        return False
    return (y[start] - y[k]) * rate / (k - start) >= _DESCENT_MPS


def refine_strikes(cands: list[Candidate], m: GaitMarkers, o: GaitAnalysisOptions, period: float):
    """Move each foot strike to the foot's landing: the first local minimum (over +-2 samples) of
    the unfiltered heel height -- or the toe's, when it lands first (forefoot contact) -- within
    ``[-0.05, +0.2]`` stride of the estimate and within 2 cm of that marker's stance level
    (its 5th height percentile).  Returns ``(candidates, number moved)``; a provisional
    start estimate (score 0) without a landing is dropped."""
    out, moved = [], 0
    heights = _raw_heights(m, o)
    floors = {k: float(np.nanpercentile(y, 5)) for k, y in heights.items() if y is not None}
    for c in cands:
        if c.kind != "foot_strike":
            out.append(c)
            continue
        lo = int(np.floor(c.position - _WINDOW[0] * period * m.rate))
        hi = int(np.ceil(c.position + _WINDOW[1] * period * m.rate)) + 1
        found = [
            p
            for name in ("heel", "toe")
            if (y := heights[c.side, name]) is not None
            and (p := _landing(y, lo, hi, floors[c.side, name])) is not None
            and (c.score > 0 or _descends_to(y, int(np.ceil(c.position)), p, m.rate))
        ]
        if found:
            out.append(Candidate(c.side, c.kind, min(found), c.score))
            moved += 1
        elif c.score > 0:
            out.append(c)
    return out, moved


def gait_mode(m: GaitMarkers, o: GaitAnalysisOptions = GaitAnalysisOptions()) -> tuple[str, float | None]:
    """``("running" | "walking", flight fraction)``: running when, in more than 5 % of the frames,
    both heels and both toes are more than 15 mm above their stance levels (a flight phase;
    walking always has a foot on the ground).  Without all four tracks: walking, fraction None."""
    heights = _raw_heights(m, o)
    if any(y is None for y in heights.values()):
        return "walking", None
    ys = np.stack([lowpass(y, min(o.lowpass_hz, 0.45 * m.rate), m.rate) for y in heights.values()])
    levels = np.nanpercentile(ys, 5, axis=1)[:, None]
    ok = np.isfinite(ys).all(axis=0)
    if not ok.any():
        return "walking", None
    airborne = (ys[:, ok] > levels + _FLIGHT_M).all(axis=0)
    frac = float(airborne.mean())
    return ("running" if frac > _FLIGHT_FRACTION else "walking"), frac


def refine_offs_running(cands: list[Candidate], m: GaitMarkers, o: GaitAnalysisOptions, period: float):
    """Running: move each foot off to the toe's peak upward acceleration (10 Hz low-pass) within
    ``[-0.35, +0.05]`` stride of the estimate.  The foot keeps travelling backwards after toe off
    in running, so Zeni's toe minimum comes ~0.1 s late (Fukuchi trial: +117 ms; refined +7 ms)."""
    out = []
    acc = {}
    for side in SIDES:
        y = _raw_heights(m, o)[side, "toe"]
        if y is not None:
            y = lowpass(y, min(_TAKEOFF_HZ, 0.45 * m.rate), m.rate)
            acc[side] = np.gradient(np.gradient(y)) * m.rate * m.rate
    for c in cands:
        if c.kind != "foot_off" or c.side not in acc:
            out.append(c)
            continue
        a = acc[c.side]
        lo = max(1, int(np.floor(c.position - 0.35 * period * m.rate)))
        hi = min(a.size - 1, int(np.ceil(c.position + 0.05 * period * m.rate)) + 1)
        seg = a[lo:hi]
        if hi - lo < 3 or not np.isfinite(seg).any():
            out.append(c)
            continue
        k = lo + int(np.nanargmax(seg))
        den = a[k - 1] - 2 * a[k] + a[k + 1]
        off = float(np.clip(0.5 * (a[k - 1] - a[k + 1]) / den, -0.5, 0.5)) if den < 0 else 0.0
        out.append(Candidate(c.side, c.kind, k + off, c.score))
    return out


def zeni_events(m: GaitMarkers, o: GaitAnalysisOptions = GaitAnalysisOptions()):
    """``(candidates, period_s, notes)`` by Zeni et al. 2008 (module docstring); empty if impossible."""
    notes: list[str] = []
    if m.posterior is None or m.anterior is None:
        return [], None, ["Zeni method needs pelvis markers and a walking direction"]
    P = _prepare(m.posterior, m, o)
    heel: dict[str, np.ndarray | None] = {}
    toe: dict[str, np.ndarray | None] = {}
    for side in SIDES:
        for store, track in ((heel, m.heel[side]), (toe, m.toe[side])):
            x = _prepare(track, m, o)
            store[side] = (
                None if x is None else np.einsum("fi,fi->f", (x - P)[:, [0, 2]], m.anterior[:, [0, 2]])
            )
    period = _period([heel[s] for s in SIDES], m, o)
    if period is None:
        return [], None, ["no repeating foot motion relative to the pelvis (not gait?)"]
    sep = _SEPARATION * period * m.rate
    out: list[Candidate] = []
    for side in SIDES:
        h, t = heel[side], toe[side]
        if h is None or t is None:
            notes.append(f"{side}: no heel or toe marker")
            continue
        rng = _robust_range(h)
        if rng < o.min_heel_excursion_m:
            notes.append(
                f"{side}: the heel moves {100 * rng:.0f} cm fore-aft relative to the pelvis "
                f"(< {100 * o.min_heel_excursion_m:.0f} cm): not gait"
            )
            continue
        p5 = float(np.nanpercentile(h, 5))
        # terminal swing: the heel is (nearly) as far forward as it ever gets
        strikes = _with_start(_pick(extrema(h), rng, sep), h, sep, lambda i: h[i] >= p5 + 0.9 * rng)
        out += [Candidate(side, "foot_strike", e.position, e.prominence) for e in strikes]
        rt = _robust_range(t)
        out += [
            Candidate(side, "foot_off", e.position, e.prominence)
            for e in _pick(extrema(t, minima=True), rt, sep)
        ]
    return out, period, notes


def velocity_events(m: GaitMarkers, o: GaitAnalysisOptions = GaitAnalysisOptions()):
    """``(candidates, period_s, notes)`` by the foot-velocity method (module docstring)."""
    notes: list[str] = []
    vel: dict[str, np.ndarray | None] = {}
    height: dict[str, np.ndarray | None] = {}
    for side in SIDES:
        heel, toe = m.heel[side], m.toe[side]
        if heel is None or toe is None:
            notes.append(f"{side}: no heel or toe marker")
            vel[side] = height[side] = None
            continue
        c = _prepare(0.5 * (heel + toe), m, o)
        assert c is not None
        foot = c[:, VERTICAL]
        height[side] = foot
        vel[side] = np.gradient(foot) * m.rate
    period = _period([height[s] for s in SIDES], m, o)
    if period is None:
        return [], None, notes + ["no repeating vertical foot motion (not gait?)"]
    sep = _SEPARATION * period * m.rate
    out: list[Candidate] = []
    for side in SIDES:
        v, y = vel[side], height[side]
        if v is None or y is None:
            continue
        ok = np.isfinite(y)
        lo, hi = np.percentile(y[ok], [2, 98])
        if hi - lo < _MIN_RISE_M:
            notes.append(f"{side}: the foot rises {1000 * (hi - lo):.0f} mm: not gait")
            continue
        rng = _robust_range(v)
        # the descent that ends in contact, not the mid-swing one: foot centre near the floor
        low = [e for e in extrema(v, minima=True) if y[e.index] <= lo + _FOOT_LOW * (hi - lo)]
        strikes = _with_start(
            _pick(low, rng * _STRIKE_PROMINENCE / _MIN_PROMINENCE, sep),
            -v,
            sep,
            lambda i: v[i] <= -_SWING_DESCENT_MPS and y[i] <= lo + _FOOT_LOW * (hi - lo),
        )
        out += [Candidate(side, "foot_strike", e.position, e.prominence) for e in strikes]
        # foot off: the fastest lift between two strikes (and before the first / after the last)
        peaks = [e for e in extrema(v) if e.prominence >= _MIN_PROMINENCE * rng and e.value > 0]
        bounds = [-np.inf] + [e.position for e in strikes] + [np.inf]
        for a, b in zip(bounds[:-1], bounds[1:]):
            # stance of at least 0.1 stride before it, swing of at least 0.2 stride after it
            inside = [
                e
                for e in peaks
                if a + _MIN_PHASE * period * m.rate < e.position < b - _MIN_SWING * period * m.rate
            ]
            if inside:
                e = max(inside, key=lambda e: e.value)
                out.append(Candidate(side, "foot_off", e.position, e.prominence))
    return out, period, notes


def check_sequence(cands: list[Candidate], period_s: float, rate: float) -> tuple[list[Candidate], list[str]]:
    """Alternate strike/off per side, drop duplicates and too-short phases (module docstring)."""
    notes: list[str] = []
    kept: list[Candidate] = []
    min_phase = _MIN_PHASE * period_s * rate
    for side in SIDES:
        seq = sorted((c for c in cands if c.side == side), key=lambda c: c.position)
        dropped = 0
        changed = True
        while changed:
            changed = False
            for i in range(len(seq) - 1):
                a, b = seq[i], seq[i + 1]
                if a.kind == b.kind or b.position - a.position < min_phase:
                    gone = seq.pop(i if a.score < b.score else i + 1)
                    dropped += gone.score > 0  # a provisional start estimate goes silently
                    changed = True
                    break
        if dropped:
            notes.append(
                f"{side}: {dropped} detected event(s) dropped (two strikes or two offs in a row, "
                "or stance/swing shorter than 0.1 stride)"
            )
        kept += seq
    return kept, notes


def _to_events(cands: list[Candidate], m: GaitMarkers, source: str) -> tuple[Event, ...]:
    out = []
    for c in cands:
        t = (m.first_frame - 1 + c.position) / m.rate
        out.append(Event(c.side, c.kind, float(t), m.first_frame + int(round(c.position)), "", source))
    return tuple(sorted(out, key=lambda e: (e.time, e.side)))


def _usable(cands: list[Candidate]) -> bool:
    """At least one strike - off - strike on some side."""
    for side in SIDES:
        kinds = [c.kind for c in sorted((c for c in cands if c.side == side), key=lambda c: c.position)]
        for i in range(len(kinds) - 2):
            if kinds[i : i + 3] == ["foot_strike", "foot_off", "foot_strike"]:
                return True
    return False


def detect_events(m: GaitMarkers, options: GaitAnalysisOptions = GaitAnalysisOptions()) -> Detection:
    """Foot strikes and offs of one trial from its markers (module docstring).

    Stages: gait mode (walking / running, :func:`gait_mode`) -> candidate events of the
    method (Zeni, else the foot-velocity method) -> strikes refined to the foot's landing
    (:func:`refine_strikes`) -> in running, offs refined to the toe's take-off
    (:func:`refine_offs_running`) -> sequence checks (:func:`check_sequence`).
    """
    notes: list[str] = []
    mode, flight = gait_mode(m, options)
    methods = ("zeni", "velocity") if options.method == "auto" else (options.method,)
    for method in methods:
        fn = zeni_events if method == "zeni" else velocity_events
        cands, period, why = fn(m, options)
        if cands and period is not None:
            cands, _ = refine_strikes(cands, m, options, period)
            if mode == "running":
                cands = refine_offs_running(cands, m, options, period)
            cands, more = check_sequence(cands, period, m.rate)
            why = why + more
        if _usable(cands):
            events = _to_events(cands, m, f"detected:{method}")
            return Detection(events, method, period, tuple(notes + why), mode, flight)
        notes += [f"{method}: {w}" for w in why] + [
            f"{method}: no complete cycle (strike, off, strike) found"
        ]
    return Detection((), None, None, tuple(notes), mode, flight)
