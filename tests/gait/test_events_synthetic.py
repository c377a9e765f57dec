"""Event detection on synthetic walking with known events (pipeline.synth ground truth).

Accuracy is checked on symmetric subjects (no curve, placement or size variation: their
feet reach the floor at the designed phases); robustness on the varied ones: the lab
frame, the walking direction, a treadmill, a turn, gaps and a standing trial.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.gait import GaitAnalysisOptions, analyse_trial, detect_events, gait_markers
from pipeline.synth import GaitOptions, ScaleOptions, SynthOptions, make_subjects
from tests.gait.real_data import frame_errors

WALK = SynthOptions(static_frames=100, motion_frames=500, motions=1)
SYMMETRIC = dataclasses.replace(
    WALK,
    placement_mm=0.0,
    gait=GaitOptions(amplitude_cv=0.0, offset_deg=0.0),
    scale=ScaleOptions(cv_scale=0.0, cv_side=0.0),
)


def _keywords(subj):
    return [mk.keyword for mk in subj.model.markers]


@pytest.fixture(scope="module")
def symmetric():
    return make_subjects("full_body", 6, 21, options=SYMMETRIC)


@pytest.fixture(scope="module")
def varied():
    return make_subjects("full_body", 4, 5, options=WALK)


def _inner(events, n_frames, rate, margin_s):
    """Reference events further than ``margin_s`` from both ends of the trial."""
    return [e for e in events if margin_s * rate <= e.index(1) <= n_frames - 1 - margin_s * rate]


@pytest.mark.parametrize("method", ["zeni", "velocity"])
def test_synthetic_events_match_the_truth(symmetric, method):
    tr = symmetric.motions[0]
    kws = _keywords(symmetric)
    errs: dict[str, list[float]] = {}
    for s in range(symmetric.n_subjects):
        d = detect_events(
            gait_markers(tr.nan_positions(s), kws, tr.rate, 1), GaitAnalysisOptions(method=method)
        )
        assert d.method == method and d.mode == "walking"
        stride = 120.0 / tr.info[s]["cadence"]
        truth = _inner(tr.events(s), tr.n_frames, tr.rate, 0.1 * stride)
        for k, v in frame_errors(
            d.events, [(e.side, e.kind, e.index(1)) for e in truth], 1, tr.rate, 15
        ).items():
            errs.setdefault(k, []).extend(v)
        # nothing spurious: every detected event away from the ends is one of the truth's (at the
        # very start a strike just before the recording is found where the synthetic heel, which
        # glides onto the floor, comes to rest)
        truth_all = tr.events(s)
        for e in _inner(d.events, tr.n_frames, tr.rate, 0.3 * stride):
            assert (
                min(abs(e.time - x.time) for x in truth_all if (x.side, x.kind) == (e.side, e.kind)) < 0.1
            ), e
    print(
        method,
        {k: (len(v), round(float(np.mean(v)), 2), round(float(np.std(v)), 2)) for k, v in errs.items()},
    )
    assert "foot_strike_missed" not in errs and "foot_off_missed" not in errs
    fs, fo = np.asarray(errs["foot_strike"]), np.asarray(errs["foot_off"])
    assert len(fs) >= 50 and len(fo) >= 50
    # measured (docs/gait.md): strikes +2.0 +- 2.1 frames (the synthetic heel glides onto the
    # floor); offs +3.7 +- 0.3 (Zeni: the curves' toe is furthest back at 63.6 %, not at the
    # designed 60 %) and +1.7 +- 0.3 (velocity)
    assert -1.0 <= np.mean(fs) <= 3.5 and np.max(np.abs(fs)) <= 8.0
    assert -1.0 <= np.mean(fo) <= 4.5 and np.std(fo) <= 1.5


def _rotated(pos, deg, shift=(0.0, 0.0, 0.0)):
    a = math.radians(deg)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])  # about +Y
    return pos @ R.T + np.asarray(shift)


def _frames(d):
    return [(e.side, e.kind, e.frame) for e in d.events]


@pytest.mark.parametrize("deg", [37.0, 90.0, 180.0, -90.0])
def test_events_do_not_depend_on_the_walking_direction(varied, deg):
    """Along -X, +-Z or any heading: the same events (the method is relative to the pelvis)."""
    tr = varied.motions[0]
    kws = _keywords(varied)
    for s in range(varied.n_subjects):
        pos = tr.nan_positions(s)
        a = detect_events(gait_markers(pos, kws, tr.rate, 1))
        b = detect_events(gait_markers(_rotated(pos, deg, (3.0, 0.0, -7.0)), kws, tr.rate, 1))
        assert a.events and _frames(a) == _frames(b)
        assert max(abs(x.time - y.time) for x, y in zip(a.events, b.events)) < 1e-6


def test_a_treadmill_gives_the_same_events_and_no_stride_length(varied):
    tr = varied.motions[0]
    kws = _keywords(varied)
    ix = varied.model.coordinate_index["pelvis_tx"]
    for s in range(varied.n_subjects):
        pos = tr.nan_positions(s)
        belt = pos.copy()
        belt[:, :, 0] -= tr.q[s, :, ix].numpy()[:, None]  # the pelvis no longer progresses
        a = detect_events(gait_markers(pos, kws, tr.rate, 1))
        b = detect_events(gait_markers(belt, kws, tr.rate, 1))
        assert _frames(a) == _frames(b)
        g = analyse_trial(belt, kws, tr.rate, 1, None, trial="belt")
        assert g.treadmill and g.status == "ok" and any("belt speed" in n for n in g.notes)
        cyc = g.cycles_table()
        assert cyc["stride_length_m"].isna().all() and cyc["speed_m_per_s"].isna().all()
        assert cyc["cadence_steps_per_min"].notna().all()
        over = analyse_trial(pos, kws, tr.rate, 1, None, trial="over").cycles_table()
        used = over[over["used"]].dropna(subset=["speed_m_per_s"])
        speed = tr.info[s]["speed"]
        assert len(used) >= 4 and np.allclose(used["speed_m_per_s"], speed, rtol=0.06), (used, speed)
        assert np.allclose(used["stride_length_m"], speed * used["stride_time_s"], rtol=0.06)


def _u_turn(pos, pelvis, rate, t0, t1):
    """The trial bent into a U: the heading turns by 180 deg between ``t0`` and ``t1`` (s),
    the body keeps walking forwards (its path turns with it)."""
    F = pos.shape[0]
    t = np.arange(F) / rate
    theta = np.pi * np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    c = pelvis.copy()
    c[:, 1] = 0.0
    step = np.diff(c, axis=0, prepend=c[:1])
    out = np.empty_like(pos)
    path = np.zeros(3)
    path[:] = c[0]
    for i in range(F):
        a = theta[i]
        R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
        path = path + R @ step[i] if i else path
        out[i] = (pos[i] - c[i]) @ R.T + path
    return out


def test_a_turn_at_the_end_of_the_walkway(varied):
    tr = varied.motions[0]
    kws = _keywords(varied)
    ix = varied.model.coordinate_index
    s = 0
    pos = tr.nan_positions(s)
    q = tr.q[s].numpy()
    pelvis = np.stack([q[:, ix["pelvis_tx"]], q[:, ix["pelvis_ty"]], q[:, ix["pelvis_tz"]]], axis=1)
    turned = _u_turn(pos, pelvis, tr.rate, 2.0, 3.2)
    a = detect_events(gait_markers(pos, kws, tr.rate, 1))
    b = detect_events(gait_markers(turned, kws, tr.rate, 1))
    before = [x for x in _frames(a) if x[2] < 190]
    assert before and [x for x in _frames(b) if x[2] < 190] == before
    g = analyse_trial(turned, kws, tr.rate, 1, None, trial="turn")
    turning = [c for c in g.cycles if c.turn_deg > 30]
    # the walking direction is smoothed at 0.5 Hz: it starts turning ~0.5 s before the turn
    straight = [c for c in g.cycles if c.end.frame < 150]
    assert turning and all(not c.used(g.options.max_turn_deg) for c in turning)
    assert straight and all(c.used(g.options.max_turn_deg) and c.turn_deg < 10 for c in straight)
    assert g.cycles_table().query("reason == 'turning'").shape[0] == len([c for c in turning if c.valid])


def test_events_around_a_long_gap(varied):
    tr = varied.motions[0]
    kws = _keywords(varied)
    pos = tr.nan_positions(1)
    heel = varied.model.marker_index["R.Heel"]
    gap = pos.copy()
    gap[200:240, heel] = np.nan  # 0.4 s: longer than max_gap_s, not interpolated
    a = detect_events(gait_markers(pos, kws, tr.rate, 1))
    b = detect_events(gait_markers(gap, kws, tr.rate, 1))
    # right strikes come from the heel: none inside the gap; everything away from it is unchanged
    assert not [
        e for e in b.events if e.side == "right" and e.kind == "foot_strike" and 200 <= e.index(1) < 240
    ]
    far = [x for x in _frames(a) if not 150 <= x[2] <= 290]
    assert [x for x in _frames(b) if not 150 <= x[2] <= 290] == far


def test_a_standing_trial_has_no_events_and_says_so(varied):
    st = varied.static_trial
    kws = _keywords(varied)
    for s in range(varied.n_subjects):
        m = gait_markers(st.nan_positions(s), kws, st.rate, 1)
        d = detect_events(m)
        assert d.events == () and d.method is None
        g = analyse_trial(st.nan_positions(s), kws, st.rate, 1, None, trial="static")
        assert g.cycles == () and g.status.startswith("no cycles")
