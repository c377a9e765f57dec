"""Cycles from events, their checks, time normalisation, spatiotemporal parameters, subject tables."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from pipeline.gait import GaitAnalysisOptions, analyse_trial, find_cycles, normalise, spatiotemporal
from pipeline.gait.analysis import SubjectGait, side_coordinates
from pipeline.io.events import Event
from pipeline.synth import GaitOptions, ScaleOptions, SynthOptions, make_subjects
from pipeline.synth.gait import gait_angles
from tests.gait.real_data import pig_motion

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)
RATE = 100.0


def _ev(side, kind, t):
    return Event(side, kind, t, int(round(t * RATE)) + 1)


def _walking(strides=4, T=1.0, offset=0.2):
    """Textbook walking: right strike 0, left off 10 %, left strike 50 %, right off 60 %."""
    out = []
    for k in range(strides + 1):
        t0 = offset + k * T
        out += [_ev("right", "foot_strike", t0), _ev("right", "foot_off", t0 + 0.6 * T)]
        out += [_ev("left", "foot_off", t0 + 0.1 * T), _ev("left", "foot_strike", t0 + 0.5 * T)]
    return sorted(out, key=lambda e: e.time)


def test_walking_cycles_and_their_phases():
    cycles = find_cycles(_walking(), 1, 600)
    right = [c for c in cycles if c.side == "right"]
    assert len(right) == 4 and all(c.valid for c in cycles)
    sp = spatiotemporal(right[1], None, False)
    assert sp["stride_time_s"] == pytest.approx(1.0) and sp["cadence_steps_per_min"] == pytest.approx(120.0)
    assert sp["stance_percent"] == pytest.approx(60.0) and sp["swing_percent"] == pytest.approx(40.0)
    assert sp["initial_double_support_percent"] == pytest.approx(10.0)
    assert sp["terminal_double_support_percent"] == pytest.approx(10.0)
    assert sp["double_support_percent"] == pytest.approx(20.0) and sp["step_time_s"] == pytest.approx(0.5)
    assert np.isnan(sp["stride_length_m"])  # no markers


def test_running_has_no_double_support():
    out = []
    for k in range(4):
        t0 = 0.1 + 0.7 * k
        out += [_ev("right", "foot_strike", t0), _ev("right", "foot_off", t0 + 0.25)]
        out += [_ev("left", "foot_strike", t0 + 0.35), _ev("left", "foot_off", t0 + 0.6)]
    cycles = find_cycles(sorted(out, key=lambda e: e.time), 1, 400)
    c = next(c for c in cycles if c.side == "right" and c.number == 2)
    sp = spatiotemporal(c, None, False)
    assert c.valid and sp["stance_percent"] == pytest.approx(100 * 0.25 / 0.7)
    assert sp["double_support_percent"] == 0.0


def test_implausible_cycles_are_rejected_with_a_reason():
    ev = _walking(strides=5)
    # a missed right strike: one "cycle" of 2 s next to 1 s ones
    ev = [e for e in ev if not (e.side == "right" and e.kind == "foot_strike" and abs(e.time - 2.2) < 1e-9)]
    # an extra right foot off inside the last right cycle
    ev.append(_ev("right", "foot_off", 4.5))
    cycles = {c.start.time: c for c in find_cycles(ev, 1, 700) if c.side == "right"}
    assert "2 foot offs" in cycles[1.2].reason  # the 2 s cycle has two offs (from both strides)
    assert "foot offs" in cycles[4.2].reason
    assert cycles[0.2].valid and cycles[3.2].valid
    long = find_cycles(_walking(strides=2, T=3.5), 1, 1000, GaitAnalysisOptions())
    assert all("outside" in c.reason for c in long)
    stance = [
        e if e.kind != "foot_off" or e.side != "left" else _ev("left", "foot_off", e.time - 0.09)
        for e in _walking()
    ]
    assert all(c.valid for c in find_cycles(stance, 1, 600))
    solved = np.ones(600, dtype=bool)
    solved[150:300] = False
    bad = [c for c in find_cycles(_walking(), 1, 600, solved=solved) if not c.valid]
    assert bad and all("solved" in c.reason for c in bad)


def test_events_outside_the_recording_make_no_cycle():
    cycles = find_cycles(_walking(), 1, 250)  # 2.49 s recorded
    assert all(c.end.frame <= 250 for c in cycles)


def test_normalise_is_linear_in_the_event_times():
    times = np.arange(300) / RATE
    values = np.stack([2.0 * times + 1.0, np.sin(times)], axis=1)
    cycles = find_cycles(_walking(strides=2), 1, 300)
    out = normalise(values, times, cycles, 101)
    for n, c in enumerate(cycles):
        t = np.linspace(c.start.time, c.end.time, 101)
        np.testing.assert_allclose(out[n, :, 0], 2.0 * t + 1.0, atol=1e-12)
        np.testing.assert_allclose(out[n, :, 1], np.sin(t), atol=1e-4)
    values[100:110, 1] = np.nan  # unsolved frames are not bridged
    out = normalise(values, times, cycles, 101)
    assert np.isnan(out[..., 1]).any() and np.isfinite(out[..., 0]).all()


def test_side_coordinates_pick_the_side_and_the_unsided():
    names = ("pelvis_tx", "pelvis_tilt", "hip_flexion_r", "hip_flexion_l", "lumbar_flexion")
    rot = (False, True, True, True, True)
    assert side_coordinates(names, rot, "right") == [
        ("pelvis_tilt", 1),
        ("hip_flexion", 2),
        ("lumbar_flexion", 4),
    ]
    assert side_coordinates(names, rot, "left") == [
        ("pelvis_tilt", 1),
        ("hip_flexion", 3),
        ("lumbar_flexion", 4),
    ]


@pytest.fixture(scope="module")
def walker():
    o = SynthOptions(
        static_frames=10,
        motion_frames=400,
        motions=1,
        placement_mm=0.0,
        gait=GaitOptions(amplitude_cv=0.0, offset_deg=0.0),
        scale=ScaleOptions(cv_scale=0.0, cv_side=0.0),
    )
    return make_subjects("full_body", 2, 3, options=o)


def test_curves_of_the_true_events_are_the_generators_curves(walker):
    """With the true events and the true angles, each normalised cycle is the generator's
    curve at 0..100 % of its phase (right: phase 0 at right strike; left: half a cycle on)."""
    tr = walker.motions[0]
    m = walker.model
    kws = [mk.keyword for mk in m.markers]
    names = tuple(c.name for c in m.coordinates)
    rot = tuple(c.kind == "rotational" for c in m.coordinates)
    style_free = GaitOptions(amplitude_cv=0.0, offset_deg=0.0)
    from pipeline.synth.gait import gait_style

    style = gait_style(np.random.default_rng(0), style_free)
    for s in range(walker.n_subjects):
        g = analyse_trial(
            tr.nan_positions(s),
            kws,
            tr.rate,
            1,
            tr.q[s].numpy(),
            names,
            rot,
            file_events=tr.events(s),
            trial="w",
        )
        assert g.source == {"right": "file", "left": "file"} and g.status == "ok"
        table = g.curves_table()
        for side, shift in (("right", 0.0), ("left", 0.5)):
            want = gait_angles(m, np.linspace(0, 1, 101) + shift, style)
            col = m.coordinate_index["knee_flexion_r" if side == "right" else "knee_flexion_l"]
            for _, part in table[table["side"] == side].groupby("cycle"):
                np.testing.assert_allclose(part["knee_flexion_deg"], np.degrees(want[:, col]), atol=0.1)
        # mean over cycles equals the numpy mean of the used ones
        sg = SubjectGait("S", (g,), g.options)
        mean = sg.mean_curves()
        knee = mean[(mean["side"] == "right") & (mean["coordinate"] == "knee_flexion")]
        used = table[(table["side"] == "right") & table["used"]]
        np.testing.assert_allclose(
            knee["mean_deg"], used.groupby("percent")["knee_flexion_deg"].mean(), atol=1e-9
        )
        np.testing.assert_allclose(
            knee["sd_deg"], used.groupby("percent")["knee_flexion_deg"].std(), atol=1e-9
        )
        assert (knee["cycles"] == used["cycle"].nunique()).all()


def test_spatiotemporal_parameters_of_synthetic_walking(walker):
    tr = walker.motions[0]
    kws = [mk.keyword for mk in walker.model.markers]
    for s in range(walker.n_subjects):
        g = analyse_trial(tr.nan_positions(s), kws, tr.rate, 1, None, file_events=tr.events(s), trial="w")
        cyc = g.cycles_table()
        used = cyc[cyc["used"]]
        info = tr.info[s]
        assert np.allclose(used["cadence_steps_per_min"], info["cadence"], rtol=1e-6)  # true events
        assert np.allclose(used["stance_percent"], 60.0) and np.allclose(used["double_support_percent"], 20.0)
        assert np.allclose(used["speed_m_per_s"], info["speed"], rtol=0.03)
        assert np.allclose(used["step_length_m"], info["speed"] * 60 / info["cadence"], rtol=0.06)
        assert cyc.attrs["units"]["speed_m_per_s"] == "m/s"
        summ = SubjectGait("S", (g,), g.options).spatiotemporal_summary()
        row = summ[(summ["side"] == "both") & (summ["parameter"] == "cadence_steps_per_min")].iloc[0]
        assert row["unit"] == "steps/min" and row["cycles"] == len(used)


def test_event_sources_per_side(shared_data):
    t, _, _ = pig_motion(shared_data)
    args = (t.positions, t.keywords, t.rate, t.first_frame, None)
    g = analyse_trial(*args, file_events=t.events, trial="pig")
    assert g.source == {"right": "file", "left": "file"} and len(g.events) == 12
    assert set(g.events_table()["source"]) == {"file"}
    only_right = [e for e in t.events if e.side == "right"]
    g = analyse_trial(*args, file_events=only_right, trial="pig")
    assert g.source == {"right": "file", "left": "detected:zeni"}
    tab = g.events_table()
    assert set(tab[tab["side"] == "left"]["source"]) == {"detected:zeni"}
    g = analyse_trial(*args, file_events=t.events, options=GaitAnalysisOptions(events="detect"), trial="pig")
    assert g.source == {"right": "detected:zeni", "left": "detected:zeni"}
    g = analyse_trial(*args, file_events=(), options=GaitAnalysisOptions(events="file"), trial="pig")
    assert g.cycles == () and g.status.startswith("no cycles") and any("no foot strike" in n for n in g.notes)
    row = SubjectGait("S", (g,), g.options).trials_table().iloc[0]
    assert row["status"].startswith("no cycles") and row["events_right"] == "none"


def test_options_are_validated():
    from pipeline.core.errors import ConfigError

    with pytest.raises(ConfigError, match="events"):
        GaitAnalysisOptions(events="maybe")
    with pytest.raises(ConfigError, match="min_stride_s"):
        GaitAnalysisOptions(min_stride_s=3.0, max_stride_s=2.0)
    with pytest.raises(ConfigError, match="lowpass_hz"):
        GaitAnalysisOptions(lowpass_hz=-1.0)
    with pytest.raises(ConfigError, match="unknown"):
        GaitAnalysisOptions.from_dict({"bogus": 1})
    assert dataclasses.replace(GaitAnalysisOptions(), points=51).points == 51
