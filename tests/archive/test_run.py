"""`mocap run` on a 7-session synthetic archive with a corrupt trial, a folder without a static
trial, a colliding trial name and a misplaced marker; then `mocap qc` on the result."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main as cli_main
from pipeline.io.mot import read_motion
from pipeline.synth import read_truth

DONE = ["S01", "S02", "S03", "S04", "S05", "S06", "S07"]
STATIC = {
    "scale_factors.csv",
    "joint_centers.csv",
    "markers.csv",
    "static_report.json",
    "static_report.txt",
    "ik_summary.csv",
    "missing_data.csv",
    "rigidity.csv",
    # the gait tables (docs/gait.md); these 0.25 s trials hold no cycle: no <trial>_cycles.csv
    "gait_trials.csv",
    "spatiotemporal.csv",
    "spatiotemporal_summary.csv",
    "gait_curves.csv",
    "clinical_qc.csv",
}


def _records(out):
    latest = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if rec["kind"] == "session":
            latest[rec["session"]] = rec
    return latest


def _trial_files(stem):
    return {
        f"{stem}.mot",
        f"{stem}.sto",
        f"{stem}_ik_frames.csv",
        f"{stem}_marker_errors.csv",
        f"{stem}_events.csv",
        f"{stem}_ik_events.csv",  # what the robust IK found (always written: the QC reads it)
    }


def test_exit_status_and_failed_sessions(big_run):
    archive, out, code = big_run
    assert code == 1  # a session and a trial failed, the rest was written
    rec = _records(out)
    assert sorted(rec) == sorted(DONE + ["nostatic"])
    assert [n for n in DONE if rec[n]["status"] == "done"] == DONE
    # S06: its only motion trial is cut short -> done (static outputs) with that trial failed
    (bad,) = rec["S06"]["failed_trials"]
    assert bad["file"] == "S06_walk01.c3d" and bad["type"] == "UnreadableTrialError"
    assert "truncated C3D" in bad["message"] and "re-export" in bad["fix"]
    assert not (out / "S06" / "error.txt").exists()
    ns = rec["nostatic"]
    assert ns["error"]["stage"] == "discover" and ns["error"]["type"] == "SessionError"
    assert "no static trial" in ns["error"]["message"] and "walk.c3d" in ns["error"]["message"]
    assert "static =" in (out / "nostatic" / "error.txt").read_text()  # the fix: name it in session.toml


def test_every_file_is_written(big_run):
    archive, out, _ = big_run
    rec = _records(out)
    for name in DONE:
        trials = [
            p.stem
            for p in sorted((archive / name).iterdir())
            if p.suffix in (".trc", ".c3d") and "static" not in p.stem and name != "S06"  # S06: unreadable
        ]
        stems = ["markers_2" if t == "markers" else t for t in trials]  # markers.* is ours
        want = STATIC | {f"{name}_scaled.osim", f"{name}_scaled.toml"}
        for s in stems:
            want |= _trial_files(s)
        have = {p.name for p in (out / name).iterdir()}
        assert have == want, name
        assert set(rec[name]["outputs"]) == want
        assert rec[name]["frames"] == sum(pd.read_csv(out / name / "ik_summary.csv")["frames"])
    assert not (out / ".staging").exists()
    assert {p.name for p in (out / "qc").iterdir()} >= {
        "flags.csv",
        "sessions.csv",
        "marker_offsets.csv",
        "missing.csv",
        "asymmetry.csv",
    }
    log = (out / "run.log").read_text()
    assert "progress: 8/8 sessions (1 failed)" in log and "frames/s" in log and "ETA" in log
    page = (out / "report.html").read_text()
    assert '<a href="S03/">S03</a>' in page and "truncated C3D" in page and "<script" not in page


def test_colliding_trial_name_gets_its_own_files(big_run):
    """markers.trc (a copy of S01_walk01.trc) -> markers_2.*; markers.csv stays the static table."""
    _, out, _ = big_run
    a = read_motion(out / "S01" / "S01_walk01.mot")
    b = read_motion(out / "S01" / "markers_2.mot")
    assert a.names == b.names
    np.testing.assert_array_equal(a.values, b.values)  # same data in another batch slot
    assert list(pd.read_csv(out / "S01" / "markers.csv").columns[:4]) == [
        "keyword",
        "name",
        "segment",
        "role",
    ]


@pytest.mark.parametrize("name", [n for n in DONE if n != "S06"])  # S06: its motion is unreadable
def test_outputs_agree_with_the_ground_truth(big_run, name):
    archive, out, _ = big_run
    truth, arrays = read_truth(archive / name)
    file_of = {m["model"]: m["file"] for m in truth["markers"]}
    miss = pd.read_csv(out / name / "missing_data.csv")
    summ = pd.read_csv(out / name / "ik_summary.csv").set_index("file")
    for t in truth["trials"]:
        rows = miss[(miss["file"] == t["file"]) & miss["in_file"]]
        assert int(rows["missing_frames"].sum()) == t["missing_samples"], t["file"]
        assert (rows["frames"] == t["frames"]).all()
        for g in t["gaps"]:
            if file_of[g["marker"]] is not None:
                gap = rows.loc[rows["name"] == file_of[g["marker"]], "longest_gap_frames"]
                assert int(gap.iloc[0]) >= g["frames"]
        if t["kind"] != "motion":
            continue
        assert int(summ.loc[t["file"], "frames"]) == t["frames"]
        mot = read_motion(out / name / f"{t['file'].rsplit('.', 1)[0]}.mot")
        q = np.degrees(arrays[t["q"]])
        for c in ("knee_flexion_r", "knee_flexion_l"):
            err = mot.values[:, mot.names.index(c)] - q[:, truth["coordinates"].index(c)]
            assert np.sqrt(np.mean(err**2)) < 3.0, (name, c)  # degrees


def test_qc_flags_the_misplaced_marker_only(big_run):
    _, out, _ = big_run
    flags = pd.read_csv(out / "qc" / "flags.csv")
    placement = flags[flags["check"].isin(["marker_offset", "static_residual", "ik_residual"])]
    assert len(placement) == 1  # clean subjects: no flag
    f = placement.iloc[0]
    assert (f["session"], f["marker"], f["keyword"], f["segment"]) == ("S03", "R.Thigh", "RThigh", "femur_r")
    assert 36.0 < f["deviation_mm"] < 46.0 and f["z"] > 3.5  # moved 40 mm
    assert "anterior" in f["message"] and "S03_static.trc" in f["message"]
    errors = flags[flags["severity"] == "error"]
    assert sorted(zip(errors["check"], errors["session"])) == [
        ("session_failed", "nostatic"),
        ("trial_failed", "S06"),
    ]
    offs = pd.read_csv(out / "qc" / "marker_offsets.csv")
    row = offs[(offs["session"] == "S03") & (offs["marker"] == "RThigh")].iloc[0]
    assert row["dev_x_mm"] == pytest.approx(40.0, abs=4.0) and bool(row["flagged"])


def test_mocap_qc_reproduces_the_run(big_run):
    _, out, _ = big_run
    before = {p.name: p.read_bytes() for p in (out / "qc").iterdir()}
    page = (out / "report.html").read_bytes()
    for p in (out / "qc").iterdir():
        p.unlink()
    (out / "report.html").unlink()
    assert cli_main(["qc", str(out)]) == 0
    assert {p.name: p.read_bytes() for p in (out / "qc").iterdir()} == before
    assert (out / "report.html").read_bytes() == page
