"""`mocap run` on an archive of real shared sessions (symlinks): Plug-in-Gait C3D (BELT_C),
OpenSim gait2392 TRC with an importVariables.txt, and a truncated copy of a real C3D."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.io.mot import read_motion

IMPORT = (
    "R.Toe.Tip\tmarker\tRToe\nL.Toe.Tip\tmarker\tLToe\nR.Acromium\tmarker\tRShoulder\n"
    "L.Acromium\tmarker\tLShoulder\n"
)


@pytest.fixture(scope="module")
def real_run(tmp_path_factory, shared_data):
    root = tmp_path_factory.mktemp("real") / "lab"
    pig, g, bad = root / "2013" / "BELT_C", root / "2014" / "subject01", root / "2014" / "broken"
    for d in (pig, g, bad):
        d.mkdir(parents=True)
    for n in ("PiG_Calibration-FlatFoot-Full.c3d", "PiG_Motion-FlatFoot-Full.c3d"):
        (pig / n).symlink_to(shared_data / "btk" / n)
    for n in ("subject01_static.trc", "subject01_walk1.trc"):
        (g / n).symlink_to(shared_data / "opensim" / "gait2392" / n)
    (g / "importVariables.txt").write_text(IMPORT)
    (bad / "PiG_Calibration-FlatFoot-Full.c3d").symlink_to(
        shared_data / "btk" / "PiG_Calibration-FlatFoot-Full.c3d"
    )
    data = (shared_data / "btk" / "PiG_Motion-FlatFoot-Full.c3d").read_bytes()
    # a copy cut inside its header (one cut in the data keeps its complete frames)
    (bad / "PiG_Motion-FlatFoot-Full.c3d").write_bytes(data[:300])
    out = root.parent / "out"
    return root, out, main(["run", str(root), "--out", str(out)])


def test_real_sessions(real_run):
    root, out, code = real_run
    assert code == 1
    rec = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["kind"] == "session":
            rec[r["session"]] = r
    assert {k: v["status"] for k, v in rec.items()} == {
        "2013__BELT_C": "done",
        "2014__subject01": "done",
        "2014__broken": "done",  # its static is fine: only the cut motion trial fails
    }
    (bad,) = rec["2014__broken"]["failed_trials"]
    assert bad["file"] == "PiG_Motion-FlatFoot-Full.c3d" and bad["type"] == "UnreadableTrialError"
    assert "truncated C3D" in bad["message"] and "re-export" in bad["fix"]
    summ = pd.read_csv(out / "2014__broken" / "ik_summary.csv")
    assert summ[["file", "status", "frames"]].values.tolist() == [
        ["PiG_Motion-FlatFoot-Full.c3d", "failed", 0]
    ]
    # MANIFEST.md: PiG motion 315 frames @ 100 Hz from frame 148; static 94 frames from frame 30
    pig = out / "2013__BELT_C"
    summ = pd.read_csv(pig / "ik_summary.csv")
    assert summ["frames"].tolist() == [315] and rec["2013__BELT_C"]["frames"] == 315
    mot = read_motion(pig / "PiG_Motion-FlatFoot-Full.mot")
    assert mot.values.shape[0] == 315
    np.testing.assert_allclose(mot.time[[0, -1]], [1.47, 4.61], atol=1e-9)
    miss = pd.read_csv(pig / "missing_data.csv")
    assert set(miss.loc[miss["kind"] == "static", "frames"]) == {94}
    assert set(miss.loc[miss["kind"] == "motion", "rate"]) == {100.0}
    # gait2392 walk: 151 frames @ 60 Hz, t 0-2.5 s; the mapped toe markers are used
    g = out / "2014__subject01"
    mot = read_motion(g / "subject01_walk1.mot")
    assert mot.values.shape[0] == 151
    np.testing.assert_allclose(mot.time[[0, -1]], [0.0, 2.5], atol=1e-9)
    markers = pd.read_csv(g / "markers.csv").set_index("keyword")
    assert bool(markers.loc["RToe", "present"]) and bool(markers.loc["LShoulder", "present"])
    rep = json.loads((g / "static_report.json").read_text())
    assert rep["ok"] and rep["joint_centres"]["hip_r"] == "bell"
    flags = pd.read_csv(out / "qc" / "flags.csv")
    errors = flags[flags["severity"] == "error"]
    assert errors[["check", "session", "trial"]].values.tolist() == [
        ["trial_failed", "2014__broken", "PiG_Motion-FlatFoot-Full.c3d"]
    ]
    assert "Fix: re-export" in errors["message"].iloc[0]
    page = (out / "report.html").read_text()
    assert "Failed trials" in page and "PiG_Motion-FlatFoot-Full.c3d" in page


def test_the_vertical_rotation_is_recorded_everywhere(real_run):
    """Vicon's Z-up session is turned Y-up: the manifest, static_report.json, qc/lab_frames.csv
    and report.html say so (axis, matrix, trial); the gait2392 TRC is Y-up already."""
    _, out, _ = real_run
    rec = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["kind"] == "session":
            rec[r["session"]] = r
    lf = rec["2013__BELT_C"]["lab_frame"]
    assert lf["vertical_axis"] == "+z" and lf["rotated"] and lf["source"] == "markers"
    assert lf["from_trial"].endswith("PiG_Calibration-FlatFoot-Full.c3d")
    assert np.allclose(lf["rotation_lab_to_model"], [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    assert rec["2014__subject01"]["lab_frame"]["vertical_axis"] == "+y"
    assert not rec["2014__subject01"]["lab_frame"]["rotated"]
    rep = json.loads((out / "2013__BELT_C" / "static_report.json").read_text())
    assert rep["lab_frame"] == lf
    frames = pd.read_csv(out / "qc" / "lab_frames.csv").set_index("session")
    assert frames.loc["2013__BELT_C", "vertical_axis"] == "+z"
    assert frames.loc["2013__BELT_C", "rotation_lab_to_model"] == "[1 0 0; 0 0 1; 0 -1 0]"
    assert frames.loc["2013__BELT_C", "from_trial"] == "PiG_Calibration-FlatFoot-Full.c3d"
    page = (out / "report.html").read_text()
    assert "<h2>Lab frames</h2>" in page and "[1 0 0; 0 0 1; 0 -1 0]" in page
    # the static's positions are written in the file's frame
    jt = pd.read_csv(out / "2013__BELT_C" / "joint_centers.csv").set_index(["joint", "side"])
    assert jt.loc[("hip", "r"), "z"] > 0.7  # Z is up in the file: the hip is ~0.8 m high
