"""Clinical QC of marker placement: the measures (pipeline/gait/clinical.py), the dataset checks
(report/qc_checks.py) and planted faults in synthetic archives (tests/gait/qc_archive.py)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.cli import main as cli_main
from pipeline.gait.clinical import (
    conventional_knee_angles,
    crosstalk,
    knee_angles_from_centres,
    static_reference,
)
from pipeline.gait.markers import nanmean
from pipeline.report.options import QCOptions
from pipeline.report.qc_checks import (
    anthropometry_check,
    crosstalk_check,
    hip_method_check,
    static_pose_check,
)
from pipeline.static.joint_centers import chord
from pipeline.synth import SynthOptions, make_subjects
from pipeline.synth.faults import misplace_marker
from tests.gait.qc_archive import FAULTS, MARKERS, REMOVE, write_pig_lab
from tests.gait.real_data import pig_motion

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)
KINDS = {"knee_crosstalk", "static_pose", "hip_method_disagreement", "anthropometry"}


# ----------------------------------------------------------------------------- measures
def test_knee_angles_reproduce_vicons_plug_in_gait(shared_data):
    """From Vicon's own centres (femur/tibia bones RFEP, RFEO, RTIO) and its knee and ankle markers,
    the knee angles equal Vicon's RKneeAngles / LKneeAngles; their crosstalk is reported."""
    t, _, _ = pig_motion(shared_data)
    dp = t.metadata["derived_points"]
    for side, p in (("right", "R"), ("left", "L")):
        fl, va = knee_angles_from_centres(
            dp[f"{p}FEP"], dp[f"{p}FEO"], dp[f"{p}TIO"], t.marker(f"{p}KNE"), t.marker(f"{p}ANK"), side
        )
        vicon = dp[f"{p}KneeAngles"]
        ok = np.isfinite(fl) & np.isfinite(vicon[:, 0])
        assert ok.sum() > 300
        np.testing.assert_allclose(fl[ok], vicon[ok, 0], atol=1e-3)
        np.testing.assert_allclose(va[ok], vicon[ok, 1], atol=1e-3)
        swing = []
        ev = sorted((e for e in t.events if e.side == side), key=lambda e: e.time)
        for a, b in zip(ev[:-1], ev[1:]):
            if a.kind == "foot_off" and b.kind == "foot_strike":
                swing += range(a.index(t.first_frame), b.index(t.first_frame) + 1)
        x = crosstalk(vicon[swing, 0], vicon[swing, 1])
        print(
            f"PiG_Motion {side} (Vicon's angles): r2 {x['r2']:.2f} slope {x['slope']:+.2f} explained {x['explained_deg']:.1f} deg"
        )
        assert 0.4 < x["r2"] < 0.8 and 8 < x["explained_deg"] < 15  # this sample has some crosstalk


def test_crosstalk_of_a_rotated_axis():
    flex = np.linspace(0, 60, 50)
    for deg in (0.0, 5.0, 15.0):
        varus = np.degrees(np.arcsin(np.sin(np.radians(deg)) * np.sin(np.radians(flex))))
        x = crosstalk(flex, varus + np.random.default_rng(1).normal(0, 0.3, 50))
        if deg:
            assert x["r2"] > 0.9 and x["slope"] == pytest.approx(np.sin(np.radians(deg)) * 0.87, rel=0.2)
        else:
            assert x["r2"] < 0.2 and x["explained_deg"] < 1.0
    assert np.isnan(crosstalk(np.ones(10), np.ones(10))["r2"])  # no flexion range: no measure


def _kw(subj):
    return [mk.keyword for mk in subj.model.markers]


def test_the_static_calibrates_a_thigh_marker_placed_anywhere():
    """A thigh marker 15 deg off the knee's frontal plane in every trial: when the static knee
    centre comes from elsewhere (medial marker, diameter rule) the wand's rotation is calibrated
    and the knee angles show no crosstalk; when the wand itself defines the knee centre
    (Plug-in-Gait without KAD) nothing can calibrate it and they do."""
    o = SynthOptions(static_frames=40, motion_frames=250, motions=1, placement_mm=0.0, noise_mm=0.0, gaps=0.0)
    subj = make_subjects("full_body", 1, 4, options=o, markers=MARKERS, remove=REMOVE)
    clean = subj
    marker, delta = FAULTS["thigh_rotated"]
    subj = misplace_marker(subj, 0, marker, delta)
    m = subj.model
    kws = _kw(subj)
    ix = {j.name: k for k, j in enumerate(m.joints)}
    true = {
        (j.split("_")[0], j.split("_")[1]): subj.joint_centers[0, ix[j]].numpy()
        for j in ("hip_r", "knee_r", "ankle_r")
    }
    mean = {k: nanmean(subj.static_trial.nan_positions(0)[:, i], axis=0) for i, k in enumerate(kws) if k}
    mean.pop("RKneeMed", None)  # no medial knee marker: the wand has to define the knee
    mean.pop("RAnkleMed", None)
    tr = subj.motions[0]
    pos = tr.nan_positions(0)
    pos[:, kws.index("RKneeMed")] = np.nan
    pos[:, kws.index("RAnkleMed")] = np.nan
    knee = tr.q[0, :, m.coordinate_index["knee_flexion_r"]].numpy()
    swing = np.degrees(knee) > 20
    # 1) the static's knee centre is the true one: the wand is calibrated
    ref = static_reference(mean, true, "right")
    fl, va = conventional_knee_angles(pos, kws, "right", ref)
    calibrated = crosstalk(fl[swing], va[swing])
    # 2) the static's knee centre comes from the rotated wand (the chord): no calibration
    h = float(np.linalg.norm(mean["RKneeLat"] - true[("knee", "r")]))
    chord_knee = chord(
        h, *(torch.as_tensor(v)[None] for v in (mean["RKneeLat"], true[("hip", "r")], mean["RTHI"]))
    )
    wand = dict(true)
    wand[("knee", "r")] = np.asarray(chord_knee)[0]
    ref_w = static_reference(mean, wand, "right")
    assert abs(ref_w.beta_knee) < 1e-6
    fl, va = conventional_knee_angles(pos, kws, "right", ref_w)
    uncalibrated = crosstalk(fl[swing], va[swing])
    # the clean subject's wand defines the knee in its frontal plane: little crosstalk
    cpos = clean.motions[0].nan_positions(0)
    cpos[:, kws.index("RKneeMed")] = np.nan
    cpos[:, kws.index("RAnkleMed")] = np.nan
    cmean = {k: nanmean(clean.static_trial.nan_positions(0)[:, i], axis=0) for i, k in enumerate(kws) if k}
    cmean.pop("RKneeMed"), cmean.pop("RAnkleMed")
    c_knee = chord(
        h, *(torch.as_tensor(v)[None] for v in (cmean["RKneeLat"], true[("hip", "r")], cmean["RTHI"]))
    )
    cw = dict(true)
    cw[("knee", "r")] = np.asarray(c_knee)[0]
    fl, va = conventional_knee_angles(cpos, kws, "right", static_reference(cmean, cw, "right"))
    clean_x = crosstalk(fl[swing], va[swing])
    print("calibrated", calibrated, "uncalibrated", uncalibrated, "clean", clean_x)
    assert uncalibrated["explained_deg"] > 15 and uncalibrated["r2"] > 0.9
    assert calibrated["explained_deg"] < 6 and clean_x["explained_deg"] < 6


# ----------------------------------------------------------------------------- checks
def _clin(rows):
    df = pd.DataFrame(rows)
    df["detail"] = [json.dumps(d) for d in df["detail"]]
    return df


def test_crosstalk_check_thresholds_and_message():
    rows = []
    for k in range(6):
        rows.append(
            dict(
                session=f"S{k}",
                subject=f"S{k}",
                measure="knee_crosstalk",
                side="right",
                trial="walk01",
                value=0.5,
                unit="r2",
                method="markers",
                detail={"r2": 0.5, "slope": 0.05, "explained_deg": 3.0 + 0.2 * k, "cycles": 3},
            )
        )
    rows.append(
        dict(
            session="BAD",
            subject="BAD",
            measure="knee_crosstalk",
            side="right",
            trial="walk01",
            value=0.83,
            unit="r2",
            method="markers",
            detail={"r2": 0.83, "slope": 0.3, "explained_deg": 18.0, "cycles": 3},
        )
    )
    table, flags = crosstalk_check(_clin(rows), QCOptions())
    assert flags["session"].tolist() == ["BAD"] and table["flagged"].sum() == 1
    assert (
        "thigh marker of the right leg probably rotated: knee varus/valgus follows flexion (r\u00b2 = 0.83)"
        in flags["message"][0]
    )
    assert flags["marker"][0] == "RTHI"
    # the model's own knee angles: the fitted axis is misaligned, no marker is blamed
    ik = [dict(r, method="ik") for r in rows]
    _, flags = crosstalk_check(_clin(ik), QCOptions())
    assert flags["session"].tolist() == ["BAD"]
    assert "fitted knee flexion axis is misaligned" in flags["message"][0]
    assert "probably rotated" not in flags["message"][0] and pd.isna(flags["marker"][0])
    # below the absolute limits but a dataset outlier
    rows[-1]["detail"] = {"r2": 0.55, "slope": 0.12, "explained_deg": 8.0, "cycles": 3}
    _, flags = crosstalk_check(_clin(rows), QCOptions())
    assert flags["session"].tolist() == ["BAD"] and flags["z"][0] > 3.5
    _, flags = crosstalk_check(_clin(rows[:-1]), QCOptions())
    assert flags.empty


def test_static_pose_and_anthropometry_checks():
    o = QCOptions()
    base = dict(subject="S", trial="", method="static")
    rows = [
        dict(
            base,
            session="A",
            measure="static_marker_sd",
            side="",
            value=4.0,
            unit="mm",
            detail={"marker": "LToe", "median_mm": 2.0, "frames": 80},
        ),
        dict(
            base,
            session="B",
            measure="static_marker_sd",
            side="",
            value=12.0,
            unit="mm",
            detail={"marker": "HeadTop", "median_mm": 9.0, "frames": 80},
        ),
        dict(base, session="C", measure="pelvis_obliquity", side="", value=-7.5, unit="deg", detail={}),
        dict(base, session="D", measure="knee_line_angle", side="", value=14.0, unit="deg", detail={}),
        dict(base, session="E", measure="elbow_flexion", side="left", value=40.0, unit="deg", detail={}),
        dict(base, session="F", measure="heel_height_difference", side="", value=12.0, unit="mm", detail={}),
    ]
    _, flags = static_pose_check(_clin(rows), o)
    assert sorted(flags["session"]) == ["B", "C", "D", "E"]
    assert "moved during the static" in flags.set_index("session").loc["B", "message"]
    rows = [
        dict(
            base,
            session="A",
            measure="stature_ratio",
            side="",
            value=0.85,
            unit="ratio",
            detail={"implied_m": 1.53, "entered_m": 1.80},
        ),
        dict(
            base,
            session="B",
            measure="stature_ratio",
            side="",
            value=1.03,
            unit="ratio",
            detail={"implied_m": 1.85, "entered_m": 1.80},
        ),
        dict(base, session="C", measure="bmi", side="", value=70.0, unit="kg/m2", detail={}),
        dict(
            base, session="D", measure="leg_length_asymmetry", side="", value=0.06, unit="fraction", detail={}
        ),
    ]
    _, flags = anthropometry_check(_clin(rows), o)
    assert sorted(flags["session"]) == ["A", "C", "D"]


def test_hip_method_check_needs_the_dataset():
    rows = []
    for k in range(7):
        d = {
            "bell_davis_mm": 16.0 + 0.5 * k,
            "bell_harrington_mm": 12.0 + 0.3 * k,
            "davis_harrington_mm": 17.0,
        }
        if k == 6:
            d["bell_harrington_mm"] = 24.0
        rows.append(
            dict(
                session=f"S{k}",
                subject=f"S{k}",
                measure="hip_method_spread",
                side="right",
                trial="",
                value=max(d.values()),
                unit="mm",
                method="bell+davis+harrington",
                detail=d,
            )
        )
    table, flags = hip_method_check(_clin(rows), QCOptions())
    assert flags["session"].tolist() == ["S6"] and "Bell-Harrington 24 mm" in flags["message"][0]
    _, flags = hip_method_check(_clin(rows[2:]), QCOptions())  # 5 sessions: still evaluated
    assert flags["session"].tolist() == ["S6"]
    _, flags = hip_method_check(_clin(rows[3:]), QCOptions())  # 4: too few for statistics
    assert flags.empty


# ----------------------------------------------------------------------------- planted faults
def _run(root, faults, config=True):
    folder = root / "archive"
    write_pig_lab(folder, 7, faults=faults)
    out = root / "out"
    args = ["run", str(folder), "--out", str(out)] + (
        ["--config", str(folder / "pig.toml")] if config else []
    )
    assert cli_main(args) == 0
    return pd.read_csv(out / "qc" / "flags.csv"), out


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("faulty"), {1: "thigh_rotated", 2: "static_moving", 3: "asis_off"})


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("clean"), {})


def test_each_planted_fault_is_found(faulty):
    flags, out = faulty
    mine = flags[flags["check"].isin(KINDS)]
    print(mine[["check", "session", "value", "message"]].to_string())
    by = {c: sorted(set(g["session"])) for c, g in mine.groupby("check")}
    assert by.get("knee_crosstalk") == ["S02"]
    x = mine[mine["check"] == "knee_crosstalk"].iloc[0]
    assert x["message"].startswith(
        "S02: thigh marker of the right leg probably rotated: knee varus/valgus follows flexion (r\u00b2 = 0."
    )
    assert (
        by.get("static_pose") == ["S03"]
        and "moved during the static" in mine[mine["check"] == "static_pose"]["message"].iloc[0]
    )
    assert by.get("hip_method_disagreement") == ["S04"]
    assert "knee_crosstalk" not in by.get("anthropometry", [])
    for name in ("knee_crosstalk", "static_pose", "hip_methods", "anthropometry"):
        assert (out / "qc" / f"{name}.csv").is_file()
    assert "thigh marker of the right leg probably rotated" in (out / "report.html").read_text(
        encoding="utf-8"
    )


def test_a_clean_archive_gives_no_flag_of_these_kinds(clean):
    flags, _ = clean
    assert flags[flags["check"].isin(KINDS)].empty, flags[flags["check"].isin(KINDS)]["message"].tolist()
