"""Gait analysis of trials and subjects: events -> cycles -> curves and spatiotemporal tables.

    g = analyse_trial(positions (F, K, 3), keywords, rate, first_frame, q (F, C),
                      coordinate_names, rotational, file_events=..., options=...)   # TrialGait
    g.events_table(); g.cycles_table(); g.curves_table()                       # pandas
    sg = analyse_subject(batch, s, ik_results, options)                         # SubjectGait
    sg.tables() -> {"events", "cycles", "curves", "mean_curves", "spatiotemporal_summary", "trials"}

Which events a trial uses (``[gait] events``): ``auto`` takes, per side, the file's foot
strikes and offs when the file has both kinds for that side inside the recording, and
detects the others (:mod:`.events`); ``file`` only the file's; ``detect`` always
detects.  Every event row says where it came from (``source``).  A trial without a
complete cycle keeps its time-based outputs (the IK files); its row in ``trials``
says why there are no cycles.

Curves are joint angles in degrees (rotational coordinates only).  A cycle of the
right side carries the coordinates ending in ``_r`` and the unsided ones (pelvis,
trunk), named without the suffix (``knee_flexion``), so right and left tables have
the same columns; left cycles carry the ``_l`` coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..io.events import Event
from .cycles import Cycle, find_cycles, normalise, progression_speed, spatiotemporal
from .events import detect_events
from .markers import SIDES, gait_markers, nanmean
from .options import GaitAnalysisOptions

__all__ = [
    "TrialGait",
    "SubjectGait",
    "analyse_trial",
    "analyse_subject",
    "side_coordinates",
    "EVENT_COLUMNS",
    "CYCLE_COLUMNS",
    "SPATIOTEMPORAL_UNITS",
]

EVENT_COLUMNS = ["side", "event", "frame", "time", "source", "label"]
#: spatiotemporal column -> unit (also in the column name)
SPATIOTEMPORAL_UNITS = {
    "stride_time_s": "s",
    "cadence_steps_per_min": "steps/min",
    "step_time_s": "s",
    "stance_percent": "% cycle",
    "swing_percent": "% cycle",
    "initial_double_support_percent": "% cycle",
    "terminal_double_support_percent": "% cycle",
    "double_support_percent": "% cycle",
    "stride_length_m": "m",
    "step_length_m": "m",
    "step_width_m": "m",
    "speed_m_per_s": "m/s",
}
#: columns of the cycles table (one row per cycle)
CYCLE_COLUMNS = [
    "trial",
    "side",
    "cycle",
    "start_frame",
    "end_frame",
    "foot_off_frame",
    "start_time_s",
    "end_time_s",
    "source",
    "valid",
    "used",
    "reason",
    "turn_deg",
    "treadmill",
    *SPATIOTEMPORAL_UNITS,
]
_SUFFIX = {"right": "_r", "left": "_l"}


def side_coordinates(names: Sequence[str], rotational: Sequence[bool], side: str) -> list[tuple[str, int]]:
    """``[(base name, column), ...]`` of the rotational coordinates a ``side`` cycle carries."""
    own, other = _SUFFIX[side], _SUFFIX["left" if side == "right" else "right"]
    out = []
    for j, (n, rot) in enumerate(zip(names, rotational)):
        if not rot or n.endswith(other):
            continue
        out.append((n[: -len(own)] if n.endswith(own) else n, j))
    return out


def _curve_columns(names: Sequence[str], rotational: Sequence[bool]) -> list[str]:
    """Base names in model order, unsided and sided together (right order)."""
    seen: dict[str, None] = {}
    for side in SIDES:
        for base, _ in side_coordinates(names, rotational, side):
            seen.setdefault(base, None)
    return list(seen)


@dataclass(frozen=True, eq=False)
class TrialGait:
    """Gait analysis of one trial (module docstring).

    ``curves (N, points, B)`` degrees for the N cycles (``cycles`` order) and the B curve
    columns ``coordinates`` (NaN where a side lacks the coordinate or the angles are
    unsolved); ``spatial (N,)`` dicts of spatiotemporal parameters; ``source`` per side.
    """

    trial: str
    file: str | None
    rate: float
    first_frame: int
    n_frames: int
    events: tuple[Event, ...]
    file_events: tuple[Event, ...]
    source: dict
    mode: str
    treadmill: bool
    progression_speed: float
    cycles: tuple[Cycle, ...]
    coordinates: tuple[str, ...]
    curves: np.ndarray
    spatial: tuple[dict, ...]
    notes: tuple[str, ...]
    options: GaitAnalysisOptions

    @property
    def status(self) -> str:
        """ "ok" with at least one usable cycle, else why there is none."""
        if any(c.used(self.options.max_turn_deg) for c in self.cycles):
            return "ok"
        if not self.events:
            return (
                "no cycles: no gait events (" + "; ".join(self.notes[-2:]) + ")"
                if self.notes
                else "no cycles"
            )
        if not self.cycles:
            return "no cycles: no two foot strikes of the same side"
        reasons = sorted({c.reason for c in self.cycles if c.reason})
        return "no cycles: " + ("; ".join(reasons) if reasons else "every cycle turns")

    def events_table(self) -> pd.DataFrame:
        """``side, event, frame, time, source, label`` (frame 1-based, time s), by time."""
        rows = [
            {
                "side": e.side,
                "event": e.kind,
                "frame": e.frame,
                "time": e.time,
                "source": e.source,
                "label": e.label,
            }
            for e in self.events
        ]
        return pd.DataFrame(rows, columns=EVENT_COLUMNS)

    def cycles_table(self) -> pd.DataFrame:
        """One row per cycle: frames, times, validity, turn and the spatiotemporal parameters."""
        rows = []
        for c, sp in zip(self.cycles, self.spatial):
            rows.append(
                {
                    "trial": self.trial,
                    "side": c.side,
                    "cycle": c.number,
                    "start_frame": c.start.frame,
                    "end_frame": c.end.frame,
                    "foot_off_frame": c.foot_off.frame if c.foot_off is not None else np.nan,
                    "start_time_s": c.start.time,
                    "end_time_s": c.end.time,
                    "source": c.start.source,
                    "valid": c.valid,
                    "used": c.used(self.options.max_turn_deg),
                    "reason": c.reason or ("turning" if not c.used(self.options.max_turn_deg) else ""),
                    "turn_deg": c.turn_deg,
                    "treadmill": self.treadmill,
                    **sp,
                }
            )
        df = pd.DataFrame(rows, columns=CYCLE_COLUMNS)
        df.attrs["units"] = dict(SPATIOTEMPORAL_UNITS)
        return df

    def curves_table(self) -> pd.DataFrame:
        """Per cycle and percent: ``trial, side, cycle, used, percent, <coordinate>_deg ...``."""
        P = self.options.points
        pct = np.linspace(0.0, 100.0, P)
        parts = []
        for n, c in enumerate(self.cycles):
            d = {
                "trial": self.trial,
                "side": c.side,
                "cycle": c.number,
                "used": c.used(self.options.max_turn_deg),
                "percent": pct,
            }
            for b, name in enumerate(self.coordinates):
                d[f"{name}_deg"] = self.curves[n, :, b]
            parts.append(pd.DataFrame(d))
        cols = ["trial", "side", "cycle", "used", "percent"] + [f"{x}_deg" for x in self.coordinates]
        return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)

    def summary(self) -> dict:
        """One row of the ``trials`` table."""
        used = {s: sum(c.used(self.options.max_turn_deg) for c in self.cycles if c.side == s) for s in SIDES}
        return {
            "trial": self.trial,
            "file": self.file,
            "frames": self.n_frames,
            "events": len(self.events),
            "events_right": self.source.get("right", "none"),
            "events_left": self.source.get("left", "none"),
            "mode": self.mode,
            "treadmill": self.treadmill,
            "progression_speed_m_per_s": self.progression_speed,
            "cycles_right": sum(c.side == "right" for c in self.cycles),
            "cycles_left": sum(c.side == "left" for c in self.cycles),
            "used_right": used["right"],
            "used_left": used["left"],
            "status": self.status,
            "notes": " | ".join(self.notes),
        }


def _foot_events(events: Sequence[Event], side: str, first: int, last: int) -> list[Event]:
    return [e for e in events if e.side == side and e.kind != "event" and first <= e.frame <= last]


def analyse_trial(
    positions: np.ndarray,
    keywords: Sequence[str | None],
    rate: float,
    first_frame: int,
    q: np.ndarray | None,
    coordinate_names: Sequence[str] = (),
    rotational: Sequence[bool] = (),
    *,
    file_events: Sequence[Event] = (),
    trial: str = "",
    file: str | None = None,
    options: GaitAnalysisOptions = GaitAnalysisOptions(),
) -> TrialGait:
    """Events, cycles, normalised curves and spatiotemporal parameters of one trial.

    ``positions (F, K, 3)`` metres in the model-aligned lab frame (+Y up), NaN where
    missing, columns named by ``keywords``; ``q (F, C)`` joint coordinates (radians /
    metres, NaN unsolved) or None (events and timing only); ``file_events`` the
    trial's own events (``Trial.events``).
    """
    o = options
    F = positions.shape[0]
    last = first_frame + F - 1
    m = gait_markers(positions, keywords, rate, first_frame)
    notes: list[str] = []
    source: dict[str, str] = {}
    chosen: list[Event] = []
    need_detect = []
    for side in SIDES:
        fe = _foot_events(file_events, side, first_frame, last)
        has = {e.kind for e in fe} >= {"foot_strike", "foot_off"}
        if o.events == "detect" or (o.events == "auto" and not has):
            need_detect.append(side)
        elif fe:
            chosen += fe
            source[side] = "file"
        else:
            notes.append(f"{side}: the file has no foot strike / foot off events")
    general = [e for e in file_events if e.kind == "event" or e.side == "general"]
    mode = "walking"
    if need_detect:
        det = detect_events(m, o)
        mode = det.mode
        notes += list(det.notes)
        got = [e for e in det.events if e.side in need_detect]
        chosen += got
        for side in need_detect:
            if any(e.side == side for e in got):
                source[side] = f"detected:{det.method}"
    events = tuple(sorted(chosen + general, key=lambda e: (e.time, e.side, e.kind)))
    solved = np.isfinite(q).all(axis=1) if q is not None and q.size else None
    cycles = find_cycles(events, first_frame, F, o, markers=m, solved=solved)
    speed = progression_speed(m)
    treadmill = bool(cycles) and np.isfinite(speed) and speed < o.min_progression_speed
    if treadmill:
        notes.append(
            f"treadmill or walking in place: the pelvis moves {speed:.2f} m/s in the lab; stride length, "
            "step length and walking speed need the belt speed, which the file does not give (left empty)"
        )
    coords = tuple(_curve_columns(coordinate_names, rotational)) if q is not None else ()
    curves = np.full((len(cycles), o.points, len(coords)), np.nan)
    if q is not None and cycles:
        times = (first_frame - 1 + np.arange(F)) / float(rate)
        col = {name: b for b, name in enumerate(coords)}
        for side in SIDES:
            idx = [n for n, c in enumerate(cycles) if c.side == side]
            if not idx:
                continue
            pairs = side_coordinates(coordinate_names, rotational, side)
            vals = np.degrees(q[:, [j for _, j in pairs]])
            norm = normalise(vals, times, [cycles[n] for n in idx], o.points)
            for k, (base, _) in enumerate(pairs):
                curves[idx, :, col[base]] = norm[:, :, k]
    spatial = tuple(spatiotemporal(c, m, treadmill) for c in cycles)
    return TrialGait(
        trial=trial,
        file=file,
        rate=float(rate),
        first_frame=int(first_frame),
        n_frames=int(F),
        events=events,
        file_events=tuple(file_events),
        source=source,
        mode=mode,
        treadmill=treadmill,
        progression_speed=float(speed),
        cycles=tuple(cycles),
        coordinates=coords,
        curves=curves,
        spatial=spatial,
        notes=tuple(notes),
        options=o,
    )


@dataclass(frozen=True, eq=False)
class SubjectGait:
    """Gait analysis of one subject's motion trials (``trials`` in slot order); ``clinical``:
    the marker-placement measures of :func:`pipeline.gait.clinical.clinical_measures` when
    they were computed (None otherwise)."""

    subject: str
    trials: tuple[TrialGait, ...]
    options: GaitAnalysisOptions
    clinical: pd.DataFrame | None = None

    @property
    def warnings(self) -> tuple[str, ...]:
        """One line per trial without usable cycles (for the manifest and the report)."""
        return tuple(f"{t.file or t.trial}: {t.status}" for t in self.trials if t.status != "ok")

    def events(self) -> pd.DataFrame:
        parts = [t.events_table().assign(trial=t.trial) for t in self.trials]
        cols = ["trial"] + EVENT_COLUMNS
        return pd.concat(parts, ignore_index=True)[cols] if parts else pd.DataFrame(columns=cols)

    def cycles(self) -> pd.DataFrame:
        parts = [t.cycles_table() for t in self.trials if t.cycles]
        df = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=CYCLE_COLUMNS)
        df.attrs["units"] = dict(SPATIOTEMPORAL_UNITS)
        return df

    def curves(self) -> pd.DataFrame:
        parts = [t.curves_table() for t in self.trials if t.cycles]
        if not parts:
            return pd.DataFrame(columns=["trial", "side", "cycle", "used", "percent"])
        return pd.concat(parts, ignore_index=True)

    def mean_curves(self) -> pd.DataFrame:
        """``side, coordinate, percent, mean_deg, sd_deg, cycles`` over the used cycles of all trials."""
        cols = ["side", "coordinate", "percent", "mean_deg", "sd_deg", "cycles"]
        rows = []
        names = list(dict.fromkeys(n for t in self.trials for n in t.coordinates))
        P = self.options.points
        pct = np.linspace(0.0, 100.0, P)
        for side in SIDES:
            stack = []
            for t in self.trials:
                use = [
                    n for n, c in enumerate(t.cycles) if c.side == side and c.used(self.options.max_turn_deg)
                ]
                if not use:
                    continue
                block = np.full((len(use), P, len(names)), np.nan)
                for b, name in enumerate(t.coordinates):
                    block[:, :, names.index(name)] = t.curves[use, :, b]
                stack.append(block)
            if not stack:
                continue
            x = np.concatenate(stack)  # (N, P, B)
            n = np.isfinite(x).sum(axis=0)
            mean = nanmean(x, axis=0)
            with np.errstate(invalid="ignore", divide="ignore"):
                dev = np.where(np.isfinite(x), x - mean, 0.0)
                sd = np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1))
            sd = np.where(n >= 2, sd, np.nan)
            for b, name in enumerate(names):
                if not n[:, b].any():
                    continue
                rows.append(
                    pd.DataFrame(
                        {
                            "side": side,
                            "coordinate": name,
                            "percent": pct,
                            "mean_deg": mean[:, b],
                            "sd_deg": sd[:, b],
                            "cycles": n[:, b],
                        }
                    )
                )
        return pd.concat(rows, ignore_index=True)[cols] if rows else pd.DataFrame(columns=cols)

    def spatiotemporal_summary(self) -> pd.DataFrame:
        """``side, parameter, unit, mean, sd, cycles`` over the used cycles (``both`` = pooled)."""
        cols = ["side", "parameter", "unit", "mean", "sd", "cycles"]
        df = self.cycles()
        if not len(df):
            return pd.DataFrame(columns=cols)
        df = df[df["used"].astype(bool)]
        rows = []
        for side, part in [(s, df[df["side"] == s]) for s in SIDES] + [("both", df)]:
            for p, unit in SPATIOTEMPORAL_UNITS.items():
                v = part[p].to_numpy(dtype=float)
                v = v[np.isfinite(v)]
                rows.append(
                    {
                        "side": side,
                        "parameter": p,
                        "unit": unit,
                        "mean": float(v.mean()) if v.size else math.nan,
                        "sd": float(v.std(ddof=1)) if v.size > 1 else math.nan,
                        "cycles": int(v.size),
                    }
                )
        return pd.DataFrame(rows, columns=cols)

    def trials_table(self) -> pd.DataFrame:
        return pd.DataFrame([t.summary() for t in self.trials])

    def tables(self) -> dict[str, pd.DataFrame]:
        return {
            "events": self.events(),
            "cycles": self.cycles(),
            "curves": self.curves(),
            "mean_curves": self.mean_curves(),
            "spatiotemporal_summary": self.spatiotemporal_summary(),
            "trials": self.trials_table(),
        }


def analyse_subject(
    batch, s: int, ik_results: Sequence, options: GaitAnalysisOptions = GaitAnalysisOptions()
) -> SubjectGait:
    """:func:`analyse_trial` for every motion trial of subject ``s`` of a
    :class:`~pipeline.io.batch.SessionBatch`, with the joint angles of ``ik_results[t]``
    (the IKResult of motion slot t; None for events and timing only)."""
    labels = batch.keywords.names
    is_kw = batch.is_keyword.tolist()
    keywords = [lab if k else None for lab, k in zip(labels, is_kw)]
    trials = []
    for t, tb in enumerate(batch.motions):
        st = tb.subject(s)
        if st is None:
            continue
        r = ik_results[t] if t < len(ik_results) else None
        F = st.positions.shape[0]
        q = r.coordinates[s, :F].detach().cpu().numpy().astype(np.float64) if r is not None else None
        names = r.coordinate_names if r is not None else ()
        rot = r.rotational if r is not None else ()
        events = tb.events[s] if tb.events else ()
        trials.append(
            analyse_trial(
                st.nan_positions(),
                keywords,
                st.rate,
                st.first_frame,
                q,
                names,
                rot,
                file_events=events or (),
                trial=st.path.stem,
                file=st.path.name,
                options=options,
            )
        )
    return SubjectGait(batch.subjects[s], tuple(trials), options)
