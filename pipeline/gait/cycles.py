"""Gait cycles from events, their plausibility, time normalisation and spatiotemporal parameters.

A **cycle** (stride) of a side runs from one foot strike of that side to the next
one of the same side, with no other strike of that side in between.  Within it:
the same side's foot off (end of stance), and the other side's foot off and foot
strike (the double-support boundaries).  Each cycle is judged:

* duration within ``[min_stride_s, max_stride_s]`` and within
  ``max_stride_deviation`` of the trial's median cycle (per side);
* exactly one foot off of its side inside, with stance between
  ``min_stance_percent`` and ``max_stance_percent``;
* every frame of the cycle inside the recording, the joint angles solved in at
  least 90 % of its frames.

A rejected cycle keeps a ``reason`` and is left out of every average.  A cycle
whose walking direction turns by more than ``max_turn_deg`` is kept (``turning``)
but also left out of the averages.

**Normalisation**: each coordinate is linearly interpolated at
``t_k = t_start + k / (N - 1) (t_end - t_start)``, ``k = 0 .. N-1`` (N = 101:
0, 1, ..., 100 % of the cycle) on the event times (sub-frame for detected events).

**Spatiotemporal parameters** (per cycle; units in the column names)::

    stride time T = t(FS_next) - t(FS)                    [s]
    cadence = 120 / T                                    [steps/min]  (one stride = 2 steps)
    step time = t(FS_next) - t(contralateral FS)          [s]   (the step ending the cycle)
    stance = 100 (t(FO) - t(FS)) / T, swing = 100 - stance                       [% cycle]
    initial double support = 100 (t(contralateral FO) - t(FS)) / T, when the other foot
        leaves after this one lands; terminal = 100 (t(FO) - t(contralateral FS)) / T;
        double support = their sum (0 with a flight phase: running)               [% cycle]
    stride length = |heel(FS_next) - heel(FS)|, horizontal                           [m]
    step length = heel(FS_next) - contralateral heel at its strike, along the stride  [m]
    step width = the same, horizontal and perpendicular to the stride               [m]
    walking speed = stride length / T                                              [m/s]

On a treadmill (median pelvis speed below ``min_progression_speed``) the feet do
not progress in the lab: stride length, step length and walking speed need the
belt speed, which marker files do not hold; they are NaN and the table says why.

Perry J, Burnfield JM (2010) *Gait Analysis: Normal and Pathological Function*,
2nd ed., Slack (phases of the cycle).  Baker R (2013) *Measuring Walking: A Handbook
of Clinical Gait Analysis*, Mac Keith Press (spatiotemporal definitions).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..io.events import Event
from .markers import SIDES, VERTICAL, GaitMarkers
from .options import GaitAnalysisOptions

__all__ = ["Cycle", "find_cycles", "normalise", "spatiotemporal", "progression_speed", "OTHER_SIDE"]

OTHER_SIDE = {"right": "left", "left": "right"}
_MIN_SOLVED = 0.9


@dataclass(frozen=True)
class Cycle:
    """One gait cycle of ``side``: event times (s, NaN where absent) and frames (1-based), the
    heading change (deg, NaN without a direction), and ``reason`` (None = valid)."""

    side: str
    number: int
    start: Event
    end: Event
    foot_off: Event | None = None
    opposite_off: Event | None = None
    opposite_strike: Event | None = None
    turn_deg: float = math.nan
    reason: str | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def valid(self) -> bool:
        return self.reason is None

    @property
    def duration(self) -> float:
        return float(self.end.time - self.start.time)

    def used(self, max_turn_deg: float) -> bool:
        """Valid and not turning more than ``max_turn_deg``: enters the averages."""
        return self.valid and not (np.isfinite(self.turn_deg) and self.turn_deg > max_turn_deg)


def _heading_change(m: GaitMarkers | None, a: int, b: int) -> float:
    """Largest angle (deg) between the walking direction at frame index ``a`` and any frame up to ``b``."""
    if m is None or m.anterior is None:
        return math.nan
    d = m.anterior[max(a, 0) : min(b, m.n_frames - 1) + 1][:, [0, 2]]
    d = d[np.isfinite(d).all(axis=1)]
    if len(d) < 2:
        return math.nan
    cos = np.clip(d @ d[0], -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


def find_cycles(
    events: Sequence[Event],
    first_frame: int,
    n_frames: int,
    options: GaitAnalysisOptions = GaitAnalysisOptions(),
    *,
    markers: GaitMarkers | None = None,
    solved: np.ndarray | None = None,
) -> list[Cycle]:
    """Every cycle of both sides (module docstring), valid or with a ``reason``, by start time.

    ``events``: the trial's events (any source); only foot strikes/offs inside the
    recording count.  ``solved (F,)`` bool marks frames with joint angles.
    """
    o = options
    last = first_frame + n_frames - 1
    inside = [e for e in events if first_frame <= e.frame <= last and e.kind in ("foot_strike", "foot_off")]
    out: list[Cycle] = []
    for side in SIDES:
        fs = sorted((e for e in inside if e.side == side and e.kind == "foot_strike"), key=lambda e: e.time)
        own_off = [e for e in inside if e.side == side and e.kind == "foot_off"]
        other = OTHER_SIDE[side]
        opp_fs = [e for e in inside if e.side == other and e.kind == "foot_strike"]
        opp_fo = [e for e in inside if e.side == other and e.kind == "foot_off"]
        cycles = []
        for k, (a, b) in enumerate(zip(fs[:-1], fs[1:])):

            def within(lst, a=a, b=b):
                return sorted((e for e in lst if a.time < e.time < b.time), key=lambda e: e.time)

            offs = within(own_off)
            ofo, ofs = within(opp_fo), within(opp_fs)
            reason = None
            if len(offs) != 1:
                reason = f"{len(offs)} foot offs of the {side} side between its strikes (need 1)"
            c = Cycle(
                side,
                k + 1,
                a,
                b,
                offs[0] if len(offs) == 1 else None,
                ofo[0] if ofo else None,
                ofs[0] if ofs else None,
                _heading_change(markers, a.index(first_frame), b.index(first_frame)),
                reason,
            )
            cycles.append(c)
        # duration plausibility against the limits and this side's median
        durs = np.array([c.duration for c in cycles])
        ok = (durs >= o.min_stride_s) & (durs <= o.max_stride_s)
        med = float(np.median(durs[ok])) if ok.any() else math.nan
        judged = []
        for c, d in zip(cycles, durs):
            reason = c.reason
            if reason is None and not (o.min_stride_s <= d <= o.max_stride_s):
                reason = f"cycle lasts {d:.2f} s, outside [{o.min_stride_s:g}, {o.max_stride_s:g}] s"
            elif reason is None and abs(d - med) > o.max_stride_deviation * med:
                reason = f"cycle lasts {d:.2f} s, {100 * abs(d / med - 1):.0f} % off the median {med:.2f} s"
            if reason is None and c.foot_off is not None:
                stance = 100 * (c.foot_off.time - c.start.time) / d
                if not o.min_stance_percent <= stance <= o.max_stance_percent:
                    reason = (
                        f"stance {stance:.0f} % of the cycle, outside "
                        f"[{o.min_stance_percent:g}, {o.max_stance_percent:g}] %"
                    )
            if reason is None and solved is not None:
                i0, i1 = c.start.index(first_frame), c.end.index(first_frame)
                frac = float(np.mean(solved[i0 : i1 + 1])) if i1 >= i0 else 0.0
                if frac < _MIN_SOLVED:
                    reason = f"joint angles solved in {100 * frac:.0f} % of the cycle's frames"
            judged.append(dataclasses.replace(c, reason=reason))
        out += judged
    return sorted(out, key=lambda c: (c.start.time, c.side))


def normalise(
    values: np.ndarray, times: np.ndarray, cycles: Sequence[Cycle], points: int = 101
) -> np.ndarray:
    """``(N, points, C)`` values of each cycle at 0..100 % (module docstring).

    ``values (F, C)`` with NaN where unsolved; ``times (F,)`` s.  Short NaN runs inside a
    cycle are bridged by the interpolation only where both neighbours exist; a point
    whose nearest frames are NaN stays NaN.
    """
    F, C = values.shape
    out = np.full((len(cycles), points, C), np.nan)
    for n, c in enumerate(cycles):
        t = np.linspace(c.start.time, c.end.time, points)
        i0 = max(int(np.searchsorted(times, c.start.time) - 1), 0)
        i1 = min(int(np.searchsorted(times, c.end.time) + 1), F)
        tt, vv = times[i0:i1], values[i0:i1]
        for j in range(C):
            col = vv[:, j]
            ok = np.isfinite(col)
            if ok.sum() < 2:
                continue
            y = np.interp(t, tt[ok], col[ok], left=np.nan, right=np.nan)
            # do not bridge gaps: a point between two frames needs both of them
            k = np.clip(np.searchsorted(tt, t), 1, len(tt) - 1)
            bad = ~(ok[k - 1] & ok[k])
            exact = np.isclose(tt[np.clip(k, 0, len(tt) - 1)], t) & ok[np.clip(k, 0, len(tt) - 1)]
            y[bad & ~exact] = np.nan
            out[n, :, j] = y
    return out


def progression_speed(m: GaitMarkers | None) -> float:
    """Median horizontal speed (m/s) of the pelvis over the trial; NaN without pelvis markers."""
    if m is None or m.pelvis is None:
        return math.nan
    p = m.pelvis[:, [0, 2]]
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) * m.rate
    v = v[np.isfinite(v)]
    if not v.size:
        return math.nan
    # median over 0.5 s windows: sway and noise average out, a walkway's turn does not dominate
    w = max(1, int(0.5 * m.rate))
    disp = np.linalg.norm(p[w:] - p[:-w], axis=1) * m.rate / w
    disp = disp[np.isfinite(disp)]
    return float(np.median(disp)) if disp.size else float(np.median(v))


def _at(track: np.ndarray | None, e: Event | None, m: GaitMarkers) -> np.ndarray:
    """Position of ``track (F, 3)`` at event ``e`` (linear in time between frames), NaN if unknown."""
    if track is None or e is None:
        return np.full(3, np.nan)
    x = float(np.clip(e.time * m.rate - (m.first_frame - 1), 0, track.shape[0] - 1))
    i = int(np.floor(x))
    j = min(i + 1, track.shape[0] - 1)
    w = x - i
    return (1 - w) * track[i] + w * track[j]


def spatiotemporal(cycle: Cycle, markers: GaitMarkers | None, treadmill: bool) -> dict[str, float]:
    """Spatiotemporal parameters of one cycle (module docstring); NaN where an event or marker is missing."""
    T = cycle.duration
    nan = math.nan

    def pct(a: Event | None, b: Event | None) -> float:
        return 100.0 * (b.time - a.time) / T if a is not None and b is not None else nan

    stance = pct(cycle.start, cycle.foot_off)
    ofo, ofs = cycle.opposite_off, cycle.opposite_strike
    initial = pct(cycle.start, ofo) if ofo is not None and cycle.foot_off is not None else nan
    terminal = pct(ofs, cycle.foot_off) if ofs is not None and cycle.foot_off is not None else nan
    if np.isfinite(initial) and initial > stance:  # the other foot leaves after this one: flight before
        initial = 0.0
    if ofs is not None and cycle.foot_off is not None and ofs.time > cycle.foot_off.time:
        terminal = 0.0  # the other foot lands after this one left: a flight phase (running)
    if ofo is not None and ofs is not None and ofo.time > ofs.time:
        initial = 0.0  # running: the other foot's off belongs to the previous stance
    row = {
        "stride_time_s": T,
        "cadence_steps_per_min": 120.0 / T if T > 0 else nan,
        "step_time_s": float(cycle.end.time - ofs.time) if ofs is not None else nan,
        "stance_percent": stance,
        "swing_percent": 100.0 - stance if np.isfinite(stance) else nan,
        "initial_double_support_percent": initial,
        "terminal_double_support_percent": terminal,
        "double_support_percent": initial + terminal,
        "stride_length_m": nan,
        "step_length_m": nan,
        "step_width_m": nan,
        "speed_m_per_s": nan,
    }
    if markers is None or treadmill:
        return row
    heel = markers.heel[cycle.side]
    other = markers.heel[OTHER_SIDE[cycle.side]]
    a, b = _at(heel, cycle.start, markers), _at(heel, cycle.end, markers)
    # the direction of travel is the stride itself: the pelvis may face a few degrees off it
    # (marker placement, pelvic rotation), and the step width is sensitive to that
    d = b - a
    d[VERTICAL] = 0.0
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n < 1e-3:
        return row
    d /= n
    lateral = np.cross(np.eye(3)[VERTICAL], d)
    stride = b - a
    stride[VERTICAL] = 0.0
    row["stride_length_m"] = float(abs(stride @ d))
    row["speed_m_per_s"] = row["stride_length_m"] / T if T > 0 else nan
    c = _at(other, cycle.opposite_strike, markers)  # the other heel where it landed
    step = b - c
    step[VERTICAL] = 0.0
    row["step_length_m"] = float(step @ d)
    row["step_width_m"] = float(abs(step @ lateral))
    return row
