"""Real trials for the event tests, with their reference events.

* ``pig_motion``: Vicon's PiG_Motion-FlatFoot-Full.c3d (BTKData), 100 Hz overground walking,
  12 events stored by Vicon Nexus in its EVENT group (the reference).
* ``fukuchi_running``: RBDS001runT35.c3d (Fukuchi et al. 2017, CC-BY 4.0), treadmill running
  at 3.5 m/s, 150 Hz, no events; the reference comes from the treadmill's force plate
  (FP1 vertical force > 50 N: contact; dips under 50 N shorter than 10 ms bridged, contacts
  shorter than 0.1 s dropped), each stance given to the foot that is lower at mid-stance.  Its markers (``R.Heel.Bottom``, ``R.MT1`` / ``R.MT5``) are not in the
  default vocabulary: heel = Heel.Bottom, toe = the MT1-MT5 midpoint.
"""

from __future__ import annotations

import numpy as np

from pipeline import read_trial
from pipeline.gait.markers import gait_markers
from pipeline.io.lab_frame import rotate_trial, rotation_to_y_up

PIG_MOT = "btk/PiG_Motion-FlatFoot-Full.c3d"
FUKUCHI_RUN = "fukuchi/RBDS001runT35.c3d"
_FZ_CONTACT_N = 50.0


def pig_motion(shared_data):
    """``(trial in the +Y-up frame, GaitMarkers, reference events [(side, kind, index)])``."""
    t = rotate_trial(read_trial(shared_data / PIG_MOT), rotation_to_y_up("+z"))
    m = gait_markers(t.positions, t.keywords, t.rate, t.first_frame)
    ref = [(e.side, e.kind, float(e.index(t.first_frame))) for e in t.events]
    return t, m, ref


def fukuchi_positions(shared_data):
    """``(trial, positions (F, K, 3), keywords)`` with the heel/toe/pelvis keywords set (+Y is up)."""
    t = read_trial(shared_data / FUKUCHI_RUN)
    names = list(t.names)

    def mk(n):
        return t.positions[:, names.index(n)]

    kws: list[str | None] = [None] * len(names)
    for n, k in {
        "R.Heel.Bottom": "RHeel",
        "L.Heel.Bottom": "LHeel",
        "R.ASIS": "RASIS",
        "L.ASIS": "LASIS",
        "R.PSIS": "RPSIS",
        "L.PSIS": "LPSIS",
    }.items():
        kws[names.index(n)] = k
    toes = np.stack([0.5 * (mk(f"{s}.MT1") + mk(f"{s}.MT5")) for s in "RL"], axis=1)
    return t, np.concatenate([t.positions, toes], axis=1), kws + ["RToe", "LToe"]


def fukuchi_running(shared_data):
    """``(trial, GaitMarkers, reference events [(side, kind, sub-frame index)])`` from the force plate."""
    import ezc3d  # test dependency: the force plate's analog channels

    t, pos, kws = fukuchi_positions(shared_data)
    m = gait_markers(pos, kws, t.rate, t.first_frame)
    c = ezc3d.c3d(str(shared_data / FUKUCHI_RUN))
    fz = -1000.0 * np.asarray(c["data"]["analogs"])[0][2]  # FP1 Fz: 1000 N/V (CAL_MATRIX), down is -
    ratio = float(c["header"]["analogs"]["frame_rate"]) / t.rate
    on = fz > _FZ_CONTACT_N
    edges = np.flatnonzero(np.diff(on.astype(np.int8))) + 1
    starts = [int(e) for e in edges if on[e]]
    ends = [int(e) for e in edges if not on[e]]
    stances = []
    for a in starts:
        b = next((x for x in ends if x > a), None)
        if b is None:
            continue
        if stances and a - stances[-1][1] < 0.01 * ratio * t.rate:  # the force dipped under 50 N for < 10 ms
            stances[-1] = (stances[-1][0], b)
        else:
            stances.append((a, b))
    ref = []
    for a, b in stances:
        if b - a < 0.1 * ratio * t.rate:  # not a stance (the plate's noise around the threshold)
            continue
        a, b = a / ratio, b / ratio
        mid = int((a + b) / 2)
        low = {s: m.heel[s][mid, 1] + m.toe[s][mid, 1] for s in ("right", "left")}
        side = min(low, key=low.get)
        ref += [(side, "foot_strike", a), (side, "foot_off", b)]
    return t, m, ref


def frame_errors(events, ref, first_frame: int, rate: float, max_frames: float = 25.0):
    """``{kind: [detected - reference (frames)]}`` for the nearest detected event of the same side
    and kind; references without one within ``max_frames`` go to ``{kind + "_missed": [...]}``."""
    out: dict[str, list[float]] = {}
    for side, kind, idx in ref:
        cand = [e for e in events if e.side == side and e.kind == kind]
        pos = [e.time * rate - (first_frame - 1) for e in cand]
        d = min((p - idx for p in pos), key=abs, default=None)
        if d is None or abs(d) > max_frames:
            out.setdefault(kind + "_missed", []).append(idx)
        else:
            out.setdefault(kind, []).append(d)
    return out
