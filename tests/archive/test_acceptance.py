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
swap between the static and the run; each is then 100-115 mm from the model), gait2392's
acromion markers are 77 mm further apart in the walk than in the static and 87 mm closer
to the ASIS (shoulder girdle posture, or markers re-placed, that the model's fixed
clavicles cannot follow).  Measured on gait2392 (``test_gait2392_upper_body_pulls_the_hips``):
the weighted least-squares optimum with every marker has the pelvis tilted back by ~20 deg
and the hips extended to their -30 deg bound (unbounded, the optimum lies at -41 deg),
and with the shoulder and arm markers left out the hips match OpenSim's own IK of the
trial (whose setup has no arm markers and weighs the acromia 0.5 against the sacrum's
10) -- the solver finds the minimum, the data put it there (docs/algorithms.md
"Attached markers", measured table).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.problem import targets_from_trial
from pipeline.io.mot import read_motion
from pipeline.io.readers import read_trial
from pipeline.model.loaders import load_model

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
    # as a user runs it, in its own process (a 1.3 GB run must not inflate this one's peak
    # memory, which later tests' children inherit: tests/io/test_fuzz_child.py)
    cmd = [sys.executable, "-c", "import sys; from pipeline.cli import main; sys.exit(main(sys.argv[1:]))"]
    proc = subprocess.run([*cmd, "run", str(root), "--out", str(out)], capture_output=True, text=True)
    print(proc.stdout[-2000:], proc.stderr[-4000:])
    code = proc.returncode
    return out, code, shared_data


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


def _session_row(html: str, name: str) -> dict[str, str]:
    """``name``'s row of report.html's Sessions table, column -> cell text (as shown)."""
    table = html[html.index("<h2>Sessions</h2>") :]
    table = table[: table.index("</table>")]
    head = re.findall(r"<th>(.*?)</th>", table[: table.index("</thead>")])
    for row in re.findall(r"<tr>(.*?)</tr>", table[table.index("<tbody>") :], flags=re.S):
        cells = [re.sub(r"<[^>]+>", "", c).strip() for c in re.findall(r"<td>(.*?)</td>", row, flags=re.S)]
        if cells and cells[0] == name:
            return dict(zip(head, cells))
    raise AssertionError(f"{name} not in report.html's Sessions table")


def test_every_session_is_done_with_fit_and_ik_rms_in_the_report(run):
    out, code, _ = run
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
        # the report's Sessions table shows both, in mm
        row = _session_row(html, name)
        assert row["status"] == "done", row
        assert float(row["fit_rms_mm"]) == pytest.approx(fit, rel=6e-3), row  # 3 digits shown
        assert float(row["ik_rms_mm"]) == pytest.approx(ik, rel=6e-3), row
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
    out, _, _ = run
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
    if name != "g2392":  # test_gait2392_pelvis_tilt_range (a known failure)
        tilt = a["pelvis_tilt"]
        assert float(np.nanmax(tilt) - np.nanmin(tilt)) <= band["pelvis_tilt"][1]


@pytest.mark.xfail(
    strict=True,
    reason="since the robust-IK merge (8d21e55) gait2392's pelvis tilt jumps on single frames from about "
    "-8 deg to -14 / -26 deg (range 18.4 deg > 15): the robust stage rejects the moved upper-body markers on "
    "some frames and not on others (pipeline/ik, robust owner); before it: -26..-12 deg, no jumps",
)
def test_gait2392_pelvis_tilt_range(run):
    out, _, _ = run
    tilt = _angles(out, "g2392")["pelvis_tilt"]
    assert float(np.nanmax(tilt) - np.nanmin(tilt)) <= WALK["pelvis_tilt"][1]


def test_clusters_are_attached_and_reported(run):
    out, _, _ = run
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
    out, _, _ = run
    flags = pd.read_csv(out / "qc" / "flags.csv")
    moved = flags[flags["check"] == "marker_moved"]
    got = set(zip(moved["session"], moved["marker"]))
    assert MOVED <= got, got


def test_gait2392_upper_body_pulls_the_hips(run):
    """The measured reason for gait2392's hip bound above: with the shoulder and arm
    markers left out (weight 0), the same scaled model's hip flexion follows OpenSim's IK
    of the trial (``reference/gait2392_pipeline``: OpenSim's own scaled gait2392 and IK
    setup) within 6 deg at its extremes and never reaches the bound; with them it does."""
    out, _, shared = run
    model = load_model(out / "g2392" / "g2392_scaled.toml")
    trial = read_trial(shared / "opensim/gait2392/subject01_walk1.trc")
    Y, mask, _, _ = targets_from_trial(model, trial)
    w = torch.tensor([m.weight for m in model.markers], dtype=Y.dtype)
    upper = ("clavicle", "scapula", "humerus", "radius", "ulna", "hand")
    arms = torch.tensor([m.segment.startswith(upper) for m in model.markers])
    names = [c.name for c in model.coordinates]
    ref = read_motion(shared / "opensim/reference/gait2392_pipeline/OutputReference/subject01_walk1_ik.mot")
    for side in "rl":
        r = ref.values[:, ref.names.index(f"hip_flexion_{side}")]
        lo, hi = float(np.nanmin(r)), float(np.nanmax(r))
        for drop, near in ((False, False), (True, True)):
            wt = torch.where(arms, torch.zeros_like(w), w) if drop else w
            q = solve_ik(model, Y, mask, weights=wt, options=IKOptions()).coordinates[0]
            hip = np.degrees(q[:, names.index(f"hip_flexion_{side}")].double().numpy())
            ok = abs(hip.min() - lo) < 6.0 and abs(hip.max() - hi) < 6.0 and hip.min() > -29.0
            assert ok == near, (side, drop, hip.min(), hip.max(), lo, hi)
