"""Acceptance on real sessions (issue 9, section 5): ``mocap run`` with the default
configuration and no importVariables.txt on five sessions of public data from four labs,
each a folder of symlinks made here:

* Rajagopal et al. 2016 walk (``static_walk_1`` + ``motion_capture_walk``) and run
  (``static_run`` + ``motion_capture_run``): OpenSim's full-body data, thigh/shank/arm
  clusters the built-in model does not have;
* Fukuchi et al. 2017 (``RBDS001static`` + ``RBDS001runT35``, 3.5 m/s on a treadmill):
  thighs and shanks carry *only* clusters in the running trial;
* OpenSim gait2392 subject01 (``subject01_static`` + ``subject01_walk1``);
* Vicon Plug-in-Gait (``PiG_Calibration-FlatFoot-Full`` + ``PiG_Motion-FlatFoot-Full``).

Every session must be ``done`` with the static fit RMS and the IK RMS in the report, and
its results must be plausible: marker RMS in millimetres, lower-limb joint angles in
physiological ranges over the trial (walking: peak knee flexion 50-75 deg; running:
larger), no sagittal angle resting on its bound, the clusters attached to their segments.

Two sessions carry real data faults, which the QC flags and the bounds below name:
Fukuchi's running trial has R.MT1 and R.MT5 swapped (their distances to the heel markers
swap between the static and the run), gait2392's acromion markers are 77 mm further
apart in the walk than in the static (shoulder girdle posture the model's fixed clavicles
cannot follow) -- the upper body then pulls pelvis and hips (docs/algorithms.md
"Attached markers", measured table).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.io.mot import read_motion

SESSIONS = {
    "raj_walk": (
        "walk",
        ["opensim/rajagopal/static_walk_1.trc", "opensim/rajagopal/motion_capture_walk.trc"],
    ),
    "raj_run": ("run", ["opensim/rajagopal/static_run.trc", "opensim/rajagopal/motion_capture_run.trc"]),
    "fukuchi": ("run", ["fukuchi/RBDS001static.c3d", "fukuchi/RBDS001runT35.c3d"]),
    "g2392": ("walk", ["opensim/gait2392/subject01_static.trc", "opensim/gait2392/subject01_walk1.trc"]),
    "pig": ("walk", ["btk/PiG_Calibration-FlatFoot-Full.c3d", "btk/PiG_Motion-FlatFoot-Full.c3d"]),
}
# physiological excursions over a trial (deg): (min, max) of the range max - min, and of the peak
WALK = {"knee_peak": (50, 75), "knee": (50, 80), "hip": (30, 55), "ankle": (20, 50), "pelvis_tilt": (0, 15)}
RUN = {"knee_peak": (90, 130), "knee": (80, 125), "hip": (45, 85), "ankle": (35, 75), "pelvis_tilt": (0, 20)}
# mean marker RMS over the trial (mm): a walk or run with skin markers, all markers counted
IK_RMS_MM = {"raj_walk": 30, "raj_run": 25, "fukuchi": 35, "g2392": 40, "pig": 20}
# the two data faults above, as the QC must report them: (session, marker)
MOVED = {("fukuchi", "R.MedFoot"), ("g2392", "L.Shoulder")}


@pytest.fixture(scope="module")
def run(tmp_path_factory, shared_data):
    root = tmp_path_factory.mktemp("accept") / "labs"
    for name, (_, files) in SESSIONS.items():
        d = root / name
        d.mkdir(parents=True)
        for rel in files:
            src = shared_data / rel
            assert src.is_file(), src
            (d / src.name).symlink_to(src)
    out = root.parent / "out"
    code = main(["run", str(root), "--out", str(out)])
    return out, code


def _records(out):
    rec = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["kind"] == "session":
            rec[r["session"]] = r
    return rec


def _angles(out, name):
    mots = [p for p in (out / name).glob("*.mot")]
    assert len(mots) == 1, mots
    m = read_motion(mots[0])
    return {n: m.values[:, i] for i, n in enumerate(m.names)}


def test_every_session_is_done_with_fit_and_ik_rms_in_the_report(run):
    out, code = run
    assert code == 0
    rec = _records(out)
    assert {k: v["status"] for k, v in rec.items()} == dict.fromkeys(SESSIONS, "done")
    sessions = pd.read_csv(out / "qc" / "sessions.csv").set_index("session")
    html = (out / "report.html").read_text()
    rows = []
    for name in SESSIONS:
        fit, ik = float(sessions.loc[name, "fit_rms_mm"]), float(sessions.loc[name, "ik_rms_mm"])
        summ = pd.read_csv(out / name / "ik_summary.csv").iloc[0]
        rep = json.loads((out / name / "static_report.json").read_text())
        assert rep["ok"] and 1000 * rep["fit_rms_m"] == pytest.approx(fit, rel=1e-6)
        assert summ["marker_rms_mm_mean"] == pytest.approx(ik, rel=1e-6)
        assert name in html
        # millimetres, not metres or centimetres: a static fit of a few mm, IK of 1-4 cm
        assert 1.0 < fit < 15.0, (name, fit)
        assert 5.0 < ik < IK_RMS_MM[name], (name, ik)
        assert summ["converged"] >= 0.99 * summ["frames"], summ.to_dict()
        rows.append((name, fit, ik, summ["iterations_mean"]))
    print("\nsession    static fit RMS mm   IK RMS mm   iterations")
    for r in rows:
        print(f"{r[0]:10s} {r[1]:10.1f} {r[2]:14.1f} {r[3]:10.1f}")


@pytest.mark.parametrize("name", list(SESSIONS))
def test_lower_limb_angles_are_physiological(run, name):
    out, _ = run
    kind, _ = SESSIONS[name]
    band = WALK if kind == "walk" else RUN
    a = _angles(out, name)
    for side in "rl":
        knee, hip, ankle = a[f"knee_flexion_{side}"], a[f"hip_flexion_{side}"], a[f"ankle_angle_{side}"]
        for key, v in (("knee", knee), ("hip", hip), ("ankle", ankle)):
            rng = float(np.nanmax(v) - np.nanmin(v))
            lo, hi = band[key]
            assert lo <= rng <= hi, f"{name}: {key} {side} range {rng:.1f} deg outside [{lo}, {hi}]"
        lo, hi = band["knee_peak"]
        assert lo <= float(np.nanmax(knee)) <= hi, f"{name}: peak knee flexion {side} {np.nanmax(knee):.1f}"
        # no hyperextension beyond the model's bound and no hip resting on its bound
        assert float(np.nanmin(knee)) > -10.0 - 1e-6
        at_bound = float(np.mean(hip <= -30.0 + 0.05))
        if name == "g2392":  # the upper body (acromion markers moved, see the module docstring)
            assert at_bound < 0.35, at_bound
        else:
            assert at_bound < 0.02, f"{name}: hip flexion {side} at its -30 deg bound in {at_bound:.0%}"
    tilt = a["pelvis_tilt"]
    assert float(np.nanmax(tilt) - np.nanmin(tilt)) <= band["pelvis_tilt"][1]


def test_clusters_are_attached_and_reported(run):
    out, _ = run
    expect = {
        "fukuchi": {
            f"{s}.{p}.{q}.{r}": f"{'femur' if p == 'Thigh' else 'tibia'}_{s.lower()}"
            for s in "RL"
            for p in ("Thigh", "Shank")
            for q in ("Top", "Bottom")
            for r in ("Lateral", "Medial")
        },
        "raj_walk": {f"R.TH{i}": "femur_r" for i in (1, 2, 3)} | {f"L.SH{i}": "tibia_l" for i in (1, 2, 3)},
        "raj_run": {"RTH1": "femur_r", "LTB2": "tibia_l", "RUA3": "humerus_r", "LFAsuperior": "radius_l"},
        "g2392": {"R.Midfoot.Sup": "foot_r", "L.Midfoot.Lat": "foot_l"},
        "pig": {"RFIN": "radius_r", "LFIN": "radius_l"},
    }
    for name, want in expect.items():
        mk = pd.read_csv(out / name / "markers.csv").set_index("name")
        rep = json.loads((out / name / "static_report.json").read_text())
        att = {a["name"]: a for a in rep["attached_markers"]}
        for marker, seg in want.items():
            assert att[marker]["segment"] == seg, (name, att[marker])
            assert bool(mk.loc[marker, "attached"]) and mk.loc[marker, "segment"] == seg
            assert mk.loc[marker, "attach_how"] and mk.loc[marker, "attach_confidence"] > 0
        # the attached markers are used in IK: they have residuals in the marker errors
        errs = pd.read_csv(next((out / name).glob("*_marker_errors.csv")))
        some = next(iter(want))
        assert errs[some].notna().mean() > 0.9, (name, some)
    # what could not be attached is listed with the reason (Rajagopal's virtual joint centres)
    rep = json.loads((out / "raj_run" / "static_report.json").read_text())
    un = {a["name"]: a["reason"] for a in rep["unattached_markers"]}
    assert "RKJC" in un and "ambiguous" in un["RKJC"]


def test_the_data_faults_are_flagged(run):
    out, _ = run
    flags = pd.read_csv(out / "qc" / "flags.csv")
    moved = flags[flags["check"] == "marker_moved"]
    got = set(zip(moved["session"], moved["marker"]))
    assert MOVED <= got, got
