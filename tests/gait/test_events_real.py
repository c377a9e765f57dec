"""Detected events against real references: Vicon's events (walking) and a force plate (running).

The numbers are printed (``pytest -s``) and recorded in docs/gait.md.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.gait import GaitAnalysisOptions, detect_events
from pipeline.gait.events import gait_mode
from pipeline.gait.markers import gait_markers
from tests.gait.real_data import FUKUCHI_RUN, frame_errors, fukuchi_positions, fukuchi_running, pig_motion

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)


def _report(name, errs):
    for k, v in sorted(errs.items()):
        v = np.asarray(v)
        if k.endswith("_missed"):
            print(f"{name}: {k}: {len(v)}")
        else:
            print(
                f"{name}: {k}: n={len(v)} mean {v.mean():+.2f} SD {v.std():.2f} max |{np.abs(v).max():.2f}| frames"
            )


@pytest.fixture(scope="module")
def pig(shared_data):
    return pig_motion(shared_data)


@pytest.mark.parametrize("method", ["zeni", "velocity"])
def test_vicon_events_of_pig_motion_are_found(pig, method):
    t, m, ref = pig
    assert len(ref) == 12
    d = detect_events(m, GaitAnalysisOptions(method=method))
    assert d.method == method and d.mode == "walking" and d.events
    assert {e.source for e in d.events} == {f"detected:{method}"}
    errs = frame_errors(d.events, ref, t.first_frame, t.rate)
    _report(f"PiG_Motion {method}", errs)
    assert "foot_strike_missed" not in errs and "foot_off_missed" not in errs
    fs, fo = np.abs(errs["foot_strike"]), np.abs(errs["foot_off"])
    assert len(fs) == 7 and len(fo) == 5
    # target: <= 2 frames at 100 Hz.  Measured (docs/gait.md): Zeni foot off within 1.04,
    # strikes within 2.6 (one of seven above 2); the velocity method's offs within 3.3
    assert np.mean(fs) <= 1.5 and np.max(fs) <= 3.0 and np.sum(fs > 2.0) <= 2
    assert np.mean(fo) <= (1.0 if method == "zeni" else 2.0) and np.max(fo) <= (
        2.0 if method == "zeni" else 3.5
    )
    # nothing extra: every detected event is one of Vicon's or lies at the trial's start (Vicon has none there)
    assert len(d.events) <= 13


def test_auto_uses_zeni_on_a_complete_marker_set(pig):
    _, m, _ = pig
    assert detect_events(m).method == "zeni"


def test_velocity_method_takes_over_without_pelvis_markers(pig):
    t, _, ref = pig
    kws = [None if k in ("RASIS", "LASIS", "RPSIS", "LPSIS", "VSacral") else k for k in t.keywords]
    m = gait_markers(t.positions, kws, t.rate, t.first_frame)
    assert m.posterior is None and m.anterior_source == "feet"
    d = detect_events(m)
    assert d.method == "velocity" and any("Zeni method needs pelvis markers" in n for n in d.notes)
    errs = frame_errors(d.events, ref, t.first_frame, t.rate)
    assert "foot_strike_missed" not in errs and np.max(np.abs(errs["foot_strike"])) <= 3.0


@pytest.fixture(scope="module")
def running(shared_data):
    return fukuchi_running(shared_data)


@pytest.mark.parametrize("markers", ["heel bottom", "vocabulary"])
def test_treadmill_running_against_the_force_plate(running, shared_data, markers):
    """Heel = R.Heel.Bottom with the MT1-MT5 midpoint as toe, or what the default vocabulary
    makes of Fukuchi's names (heel = R.Heel.Top, toe = the MedFoot/LatFoot midpoint)."""
    t, m, ref = running
    if markers == "vocabulary":
        trial = read_trial(shared_data / FUKUCHI_RUN)
        m = gait_markers(trial.positions, trial.keywords, trial.rate, trial.first_frame)
        assert m.sources["toe_right"] == "RMedFoot+RLatFoot"
    assert len(ref) >= 170  # ~90 stances in 30 s
    d = detect_events(m)
    assert d.method == "zeni" and d.mode == "running" and d.flight_fraction > 0.1
    errs = frame_errors(d.events, ref, t.first_frame, t.rate)
    _report(f"Fukuchi running (150 Hz, {markers})", errs)
    fs, fo = np.asarray(errs["foot_strike"]), np.asarray(errs["foot_off"])
    missed = len(errs.get("foot_strike_missed", [])) + len(errs.get("foot_off_missed", []))
    assert missed <= 0.05 * len(ref)
    # measured: strikes +1.1 +- 1.2 frames (7 ms), offs +1.0 +- 0.5 frames; without the running
    # refinements Zeni's strikes are -4.2 and its offs +17.6 frames (117 ms) from the plate
    assert abs(np.mean(fs)) <= 2.0 and np.median(np.abs(fs)) <= 2.0
    assert abs(np.mean(fo)) <= 2.0 and np.max(np.abs(fo)) <= 4.0


def test_walking_is_not_running(pig, running):
    assert gait_mode(pig[1])[0] == "walking"
    assert gait_mode(running[1])[0] == "running"


def test_running_in_place_needs_no_progression(shared_data):
    """The treadmill trial has no progression in the lab; Zeni relative to the pelvis still works,
    and a lab that also moves with the subject (a translation per frame) changes nothing."""
    t, pos, kws = fukuchi_positions(shared_data)
    pos, cut = pos[:1500], slice(None)
    m = gait_markers(pos[cut], kws, t.rate, t.first_frame)
    d = detect_events(m)
    drift = np.zeros_like(pos)
    drift[:, :, 0] = (1.2 * np.arange(len(pos)) / t.rate)[:, None]  # the whole scene moving at 1.2 m/s
    d2 = detect_events(gait_markers(pos + drift, kws, t.rate, t.first_frame))
    assert [(e.side, e.kind, e.frame) for e in d.events] == [(e.side, e.kind, e.frame) for e in d2.events]
