"""Gait events read from C3D files (EVENT group, header events) into ``Trial.events``.

Both C3D paths (ezc3d and the project's decoder) must give identical events; times
past 60 s come as (minutes, seconds) pairs; the first-frame offset, label spellings and
multi-subject files are handled; TRC/TRB trials have no events.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.io import c3d as c3d_mod
from pipeline.io.c3d import read_c3d, write_c3d
from pipeline.io.events import Event, classify_event, frame_of_time
from pipeline.io.trial import Trial

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)
PIG_MOT = "btk/PiG_Motion-FlatFoot-Full.c3d"
#: Vicon's events of PiG_Motion (EVENT:CONTEXTS/LABELS/TIMES as stored), frame = round(100 t) + 1
PIG_EVENTS = {
    ("left", "foot_strike"): [203, 306, 406],
    ("right", "foot_strike"): [154, 255, 358, 460],
    ("left", "foot_off"): [266, 367],
    ("right", "foot_off"): [213, 315, 418],
}


def _project(path, monkeypatch):
    """Read ``path`` with the project's decoder (ezc3d not allowed to see it)."""
    real = c3d_mod.check_c3d_structure
    with monkeypatch.context() as mp:
        mp.setattr(c3d_mod, "check_c3d_structure", lambda p: dataclasses.replace(real(p), ezc3d_safe=False))
        t = read_c3d(path)
    assert t.metadata["decoder"] == "project"
    return t


@pytest.mark.parametrize(
    "label, context, icon, desc, side, kind",
    [
        ("Foot Strike", "Right", 1, "", "right", "foot_strike"),
        ("Foot Off", "Left", 2, "", "left", "foot_off"),
        ("Event", "General", 0, "", "general", "event"),
        ("RHS", "", None, "", "right", "foot_strike"),
        ("LTO", "", None, "", "left", "foot_off"),
        ("RIC", "", None, "", "right", "foot_strike"),
        ("RFO", "", None, "", "right", "foot_off"),
        ("Left Foot Strike", "", None, "", "left", "foot_strike"),
        ("Right_Toe_Off", "", None, "", "right", "foot_off"),
        ("HS_L", "", None, "", "left", "foot_strike"),
        ("heel strike", "Left", None, "", "left", "foot_strike"),
        ("Initial Contact", "Right", None, "", "right", "foot_strike"),
        ("ROFF", "", None, "", "right", "foot_off"),
        ("STRT", "", None, "", "general", "event"),
        ("EOF", "", None, "", "general", "event"),
        ("RMS", "", None, "", "general", "event"),  # mid-stance: not a foot strike or off
        ("Custom", "Right", 1, "", "right", "foot_strike"),  # the icon decides
        ("Custom", "Left", 0, "The instant the toe leaves the ground", "left", "foot_off"),
        (
            "Custom",
            "",
            None,
            "The moment any part of the foot first contacts the floor",
            "general",
            "foot_strike",
        ),
    ],
)
def test_event_labels_are_classified(label, context, icon, desc, side, kind):
    assert classify_event(label, context, icon, desc)[:2] == (side, kind)


def test_context_wins_over_a_contradicting_label():
    side, kind, conflict = classify_event("LHS", "Right")
    assert (side, kind) == ("right", "foot_strike") and "disagree" in conflict


def test_event_validates_its_fields():
    with pytest.raises(ValueError, match="side"):
        Event("up", "foot_strike", 1.0, 101)
    with pytest.raises(ValueError, match="kind"):
        Event("right", "heel", 1.0, 101)
    with pytest.raises(ValueError, match="source"):
        Event("right", "foot_off", 1.0, 101, source="guess")
    assert frame_of_time(1.53, 100.0) == 154 and frame_of_time(0.0, 100.0) == 1


def test_vicon_events_of_pig_motion(shared_data, monkeypatch):
    t = read_trial(shared_data / PIG_MOT)
    assert t.first_frame == 148 and t.n_frames == 315 and len(t.events) == 12
    got: dict = {}
    for e in t.events:
        got.setdefault((e.side, e.kind), []).append(e.frame)
        assert e.source == "file" and e.subject == "BELT_C" and e.frame == round(e.time * 100) + 1
        assert 0 <= e.index(t.first_frame) < t.n_frames
    assert got == PIG_EVENTS
    assert [e.time for e in t.events] == sorted(e.time for e in t.events)
    assert _project(shared_data / PIG_MOT, monkeypatch).events == t.events


def test_both_decoders_give_the_same_events_on_every_shared_c3d(shared_data, monkeypatch):
    seen = 0
    for p in sorted(shared_data.rglob("*")):
        if p.suffix.lower() != ".c3d":
            continue
        try:
            a = read_c3d(p)
        except Exception:  # noqa: BLE001 - unreadable files are the readers' tests' business
            continue
        b = _project(p, monkeypatch) if a.metadata["decoder"] == "ezc3d" else a
        assert a.events == b.events, p.name
        seen += bool(a.events)
    assert seen >= 20  # PiG, c3d.org samples 01/02/04/08/09/15/18 and their processor twins


def test_header_events_when_the_event_group_is_missing_or_broken(shared_data):
    # c3d.org sample02: 9 header events (RHS, STRT, RMS, LHS, RTO, LMS, STOP, LTO, EOF) at 50 Hz
    t = read_trial(shared_data / "wild/c3d/c3d.org_sample02_pc_real.c3d")
    assert [(e.side, e.kind, e.frame, e.label) for e in t.events][:5] == [
        ("right", "foot_strike", 20, "RHS"),
        ("general", "event", 35, "STRT"),
        ("general", "event", 37, "RMS"),
        ("left", "foot_strike", 43, "LHS"),
        ("right", "foot_off", 47, "RTO"),
    ]
    # sample18: the EVENT group lost its LABELS and TIMES; the header still holds 7 events
    t = read_trial(shared_data / "wild/c3d/c3d.org_sample18_bad_parameter_section.c3d")
    assert [e.label for e in t.events] == ["LHS", "RFO", "RHS", "LTO", "LIC", "RTO", "RIC"]
    assert [e.kind for e in t.events].count("foot_strike") == 4


def test_processor_twins_give_the_same_events(shared_data):
    base = shared_data / "wild/c3d"
    ev = {x: read_trial(base / f"c3d.org_sample01_Eb015{x}.c3d").events for x in ("pi", "si", "vi")}
    assert ev["pi"] == ev["si"] == ev["vi"] and len(ev["pi"]) == 3


def _trial(tmp_path, events, *, frames=200, rate=100.0, first=1, subject="S1"):
    pos = np.zeros((frames, 2, 3))
    pos[:, 0, 0] = np.linspace(0, 1, frames)
    pos[:, 1, 1] = 1.0
    return Trial(
        tmp_path / "t.c3d",
        "c3d",
        ("A", "B"),
        (None, None),
        pos,
        rate,
        first_frame=first,
        subject=subject,
        events=tuple(events),
    )


def test_written_events_read_back_with_both_decoders_past_60_s(tmp_path, monkeypatch):
    rate, frames = 100.0, 7000  # 70 s
    evs = [
        Event("right", "foot_strike", 0.5, 51, subject="S1"),
        Event("left", "foot_off", 59.99, 6000, subject="S1"),
        Event("left", "foot_strike", 61.25, 6126, "Foot Strike", subject="S1"),
        Event("general", "event", 65.0, 6501, "Start", subject="S1"),
    ]
    p = write_c3d(tmp_path / "long.c3d", _trial(tmp_path, evs, frames=frames, rate=rate))
    a = read_c3d(p)
    assert a.metadata["decoder"] == "ezc3d"
    assert [(e.side, e.kind, e.frame) for e in a.events] == [(e.side, e.kind, e.frame) for e in evs]
    np.testing.assert_allclose([e.time for e in a.events], [e.time for e in evs], atol=1e-5)
    assert [e.label for e in a.events] == ["Foot Strike", "Foot Off", "Foot Strike", "Start"]
    assert _project(p, monkeypatch).events == a.events
    import ezc3d

    times = ezc3d.c3d(str(p))["parameters"]["EVENT"]["TIMES"]["value"]
    assert times.shape == (2, 4) and times[0].tolist() == [0, 0, 1, 1]  # (minutes, seconds) pairs


def test_first_frame_offset_and_relative_times(tmp_path):
    # absolute times (Vicon): frame 600 of a recording starting at frame 500 is at 5.99 s
    p = write_c3d(
        tmp_path / "abs.c3d", _trial(tmp_path, [Event("right", "foot_strike", 5.99, 600)], first=500)
    )
    t = read_c3d(p)
    assert t.first_frame == 500 and t.events[0].frame == 600 and t.events[0].index(500) == 100
    # times counted from the start of the recording: every event before the first frame
    p = write_c3d(
        tmp_path / "rel.c3d",
        _trial(
            tmp_path,
            [Event("right", "foot_strike", 1.0, 101), Event("right", "foot_off", 1.5, 151)],
            first=500,
        ),
    )
    t = read_c3d(p)
    assert [e.frame for e in t.events] == [600, 650]
    assert any("relative to the first frame" in w for w in t.warnings)
    # events outside the recording are kept, and said
    p = write_c3d(
        tmp_path / "out.c3d",
        _trial(tmp_path, [Event("right", "foot_strike", 0.5, 51), Event("left", "foot_off", 9.0, 901)]),
    )
    t = read_c3d(p)
    assert len(t.events) == 2 and any("outside the recorded frames" in w for w in t.warnings)


def test_events_of_another_subject_are_left_out(tmp_path):
    evs = [
        Event("right", "foot_strike", 0.5, 51, subject="S1"),
        Event("left", "foot_strike", 0.6, 61, subject="S2"),
    ]
    t = read_c3d(write_c3d(tmp_path / "two.c3d", _trial(tmp_path, evs)))
    assert [e.subject for e in t.events] == ["S1"]
    assert any("other subjects" in w for w in t.warnings)


def test_trc_and_trb_have_no_events(shared_data):
    assert read_trial(shared_data / "btk/Anto.trc").events == ()
    assert read_trial(shared_data / "btk/Anto.trb").events == ()
