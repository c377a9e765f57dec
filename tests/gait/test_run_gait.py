"""``mocap run`` writes the gait tables per session (events, cycles, curves, spatiotemporal)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

import pipeline
from pipeline.cli import main as cli_main
from pipeline.gait.analysis import EVENT_COLUMNS
from pipeline.io.dataset import partition_dir
from pipeline.io.manifest import Manifest
from pipeline.report.dataset import gait_tables_from_files
from pipeline.report.figures import AnglesFigure
from pipeline.report.gait_files import DATASET_TABLES, GAIT_FILES
from pipeline.synth import ARCHIVE_OPTIONS, read_truth
from tests.archive.synth_archive import write_test_archive
from tests.tables import assert_same_table

#: 3 s walking trials (three cycles per side) and one 0.3 s trial (no cycle)
OPTS = dataclasses.replace(ARCHIVE_OPTIONS, static_frames=40, motion_frames=300, motions=1)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("gait") / "archive"
    write_test_archive(root, 2, options=OPTS)  # S01: TRC, no events; S02: C3D with Vicon-style events
    short = dataclasses.replace(OPTS, motion_frames=30)
    write_test_archive(root / "short", 1, options=short, seed=9)
    out = root.parent / "out"
    assert cli_main(["run", str(root), "--out", str(out)]) == 0
    return root, out


def test_gait_files_per_session(run):
    root, out = run
    for s in ("S01", "S02"):
        folder = out / s
        for name in GAIT_FILES:
            assert (folder / name).is_file(), (s, name)
        ev = pd.read_csv(folder / f"{s}_walk01_events.csv")
        assert list(ev.columns) == ["side", "event", "frame", "time", "source", "label"]
        cyc = pd.read_csv(folder / f"{s}_walk01_cycles.csv")
        assert {"trial", "side", "cycle", "used", "percent", "knee_flexion_deg", "hip_flexion_deg"} <= set(
            cyc
        )
        assert (cyc.groupby(["side", "cycle"]).size() == 101).all()
        trials = pd.read_csv(folder / "gait_trials.csv")
        assert trials["status"].tolist() == ["ok"]
        st = pd.read_csv(folder / "spatiotemporal.csv")
        assert st["used"].sum() >= 3 and st["cadence_steps_per_min"].between(90, 140).all()
        mean = pd.read_csv(folder / "gait_curves.csv")
        assert (
            set(mean["side"]) == {"right", "left"}
            and (mean.groupby(["side", "coordinate"]).size() == 101).all()
        )
        summary = pd.read_csv(folder / "spatiotemporal_summary.csv")
        assert set(summary["unit"]) >= {"s", "steps/min", "m", "m/s", "% cycle"}


def test_file_events_are_used_where_the_file_has_them(run):
    root, out = run
    ev1 = pd.read_csv(out / "S01" / "S01_walk01_events.csv")
    assert set(ev1["source"]) == {"detected:zeni"}  # TRC: no events in the file
    ev2 = pd.read_csv(out / "S02" / "S02_walk01_events.csv")
    assert set(ev2["source"]) == {"file"}
    truth, _ = read_truth(root / "S02")
    t = next(t for t in truth["trials"] if t["kind"] == "motion")
    assert t["events_in_file"] and ev2["frame"].tolist() == [e["frame"] for e in t["events"]]
    # the detected events of S01 lie within a few frames of its truth
    truth1, _ = read_truth(root / "S01")
    t1 = next(t for t in truth1["trials"] if t["kind"] == "motion")
    for e in t1["events"]:
        if e["time"] < 0.2:  # a strike at the very start: the synthetic heel glides onto the floor
            continue
        near = ev1[(ev1["side"] == e["side"]) & (ev1["event"] == e["kind"])]
        if len(near):
            assert (near["frame"] - e["frame"]).abs().min() <= 12


def test_a_trial_without_cycles_says_so_and_keeps_its_angles(run):
    root, out = run
    folder = out / "short__S01"  # the session short/S01
    trials = pd.read_csv(folder / "gait_trials.csv")
    assert trials["status"].iloc[0].startswith("no cycles")
    assert list(folder.glob("*_walk01.mot"))  # the time-based outputs are there
    assert not list(folder.glob("*_cycles.csv"))
    rec = Manifest.open(out).sessions[folder.name]
    assert rec["status"] == "done" and any("no cycles" in w for w in rec["warning_list"])


# ----------------------------------------------------------------------------- the dataset
def _csv_tables(folder, stems):
    trials = pd.read_csv(folder / "gait_trials.csv")
    events = [
        pd.read_csv(folder / f"{stems[t]}_events.csv").assign(trial=t)[["trial", *EVENT_COLUMNS]]
        for t in trials["trial"]
    ]
    curves = [
        pd.read_csv(folder / f"{stems[t]}_cycles.csv")
        for t in trials["trial"]
        if (folder / f"{stems[t]}_cycles.csv").is_file()
    ]
    out = {
        "gait_trials": trials,
        "gait_events": pd.concat(events, ignore_index=True),
        "cycles": pd.read_csv(folder / "spatiotemporal.csv"),
        "spatiotemporal_summary": pd.read_csv(folder / "spatiotemporal_summary.csv"),
        "gait_mean_curves": pd.read_csv(folder / "gait_curves.csv"),
        "clinical_qc": pd.read_csv(folder / "clinical_qc.csv"),
    }
    if curves:
        out["curves"] = pd.concat(curves, ignore_index=True)
    return {k: v for k, v in out.items() if len(v)}


def _stems(folder):
    summ = pd.read_csv(folder / "ik_summary.csv")
    return dict(zip(summ["trial"], summ["stem"]))


def test_dataset_gait_tables_equal_the_csvs(run):
    """Every gait table in DIR/dataset/ holds the rows of the session's CSVs (full precision
    against their %.10g), with its units; rebuilt from the CSVs it is the same table."""
    _, out = run
    data = pipeline.open_run(out)
    assert set(data.tables) >= set(DATASET_TABLES)
    for s in ("S01", "S02", "short__S01"):
        folder = out / s
        want = _csv_tables(folder, _stems(folder))
        have = {t for t in DATASET_TABLES if (partition_dir(out, t, s) / "part-0.parquet").is_file()}
        assert have == set(want), (s, have ^ set(want))
        rebuilt = gait_tables_from_files(folder, _stems(folder))
        assert set(rebuilt) == set(want)
        for t, csv in want.items():
            df = data.session_table(t, s)
            assert set(df["session"]) == {s} and set(df["subject"]) == {s.split("__")[-1]}, (s, t)
            df = df.drop(columns=["session", "subject"])
            assert_same_table(df, csv, rtol=1e-9, atol=1e-12, what=f"{s} {t}")
            assert_same_table(
                df, rebuilt[t].reset_index(drop=True), rtol=1e-9, atol=1e-12, what=f"{s} {t} rebuilt"
            )
    # the short trial has no cycle: no curves/cycles partitions, its trial row says why
    assert not partition_dir(out, "curves", "short__S01").exists()
    assert data.session_table("gait_trials", "short__S01")["status"].iloc[0].startswith("no cycles")
    u = {t: data.units(t) for t in DATASET_TABLES}
    assert u["cycles"]["stride_length_m"] == "m" and u["cycles"]["speed_m_per_s"] == "m/s"
    assert u["cycles"]["cadence_steps_per_min"] == "steps/min" and u["cycles"]["stance_percent"] == "% cycle"
    assert u["cycles"]["start_time_s"] == "s" and u["cycles"]["start_frame"] == ""
    assert u["curves"]["knee_flexion_deg"] == "deg" and u["curves"]["percent"] == "% cycle"
    assert u["gait_events"]["time"] == "s" and u["gait_trials"]["progression_speed_m_per_s"] == "m/s"
    assert u["gait_mean_curves"]["mean_deg"] == "deg" and u["spatiotemporal_summary"]["cycles"] == "1"
    for t in DATASET_TABLES:
        assert "unknown" not in u[t].values(), (t, u[t])
    # the file events of S02 and the detected ones of S01 stay told apart
    ev = data.gait_events
    assert set(ev[ev["session"] == "S02"]["source"]) == {"file"}
    assert set(ev[ev["session"] == "S01"]["source"]) == {"detected:zeni"}


def test_report_draws_per_cycle_curves_for_the_demos_gait_sessions(demo_run):
    """make demo: every done session with used gait cycles is drawn as mean +- SD per cycle,
    from the dataset's curves table; the panels' means are those of gait_curves.csv."""
    data = pipeline.open_run(demo_run)
    page = (demo_run / "report.html").read_text(encoding="utf-8")
    sessions = data.sessions
    done = sessions[sessions["status"] == "done"]["session"].tolist()
    gait = []
    for s in done:
        trials = data.session_table("gait_trials", s)
        used = int((trials["used_right"] + trials["used_left"]).sum())
        section = page[page.index(f'id="session-{s}"') :].split("</details>", 1)[0]
        kind = "mean ± SD per gait cycle" if used else "over time, every trial"
        assert kind in section, (s, used)
        if used:
            gait.append(s)
    assert len(gait) >= 3, gait  # the sample trials are 1.2 s: most hold one full stride
    s = gait[0]
    curves = data.session_table("curves", s)
    fig = AnglesFigure([("knee_flexion", "knee_flexion_r", "knee_flexion_l")])
    assert fig.render(data.session_table("angles", s), curves=curves[curves["used"]]) is not None
    mean = pd.read_csv(demo_run / s / "gait_curves.csv")
    sides = [x for x in ("right", "left") if (curves["used"] & (curves["side"] == x)).any()]
    assert len(fig.axes[0].lines) == len(sides)
    for line, side in zip(fig.axes[0].lines, sides):
        want = mean[(mean["side"] == side) & (mean["coordinate"] == "knee_flexion")]
        np.testing.assert_allclose(line.get_xdata(), want["percent"], atol=1e-9)
        np.testing.assert_allclose(line.get_ydata(), want["mean_deg"], rtol=1e-8, atol=1e-8)
