"""``mocap static``: per-session outputs, failures reported and isolated; outputs load back
(our TOML loader, OpenSim 4.6 for the .osim)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline import load_model
from pipeline.cli import main
from pipeline.model.kinematics import fk
from tests.opensim_util import OsimOracle
from tests.static.test_real_statics import GAIT2392_MAP, UNKNOWN_NAMES, renamed_trc, session


@pytest.fixture()
def sessions(tmp_path, shared_data):
    root = tmp_path / "in"
    root.mkdir()
    good = [
        session(
            root,
            "subject01",
            {"subject01_static.trc": shared_data / "opensim/gait2392/subject01_static.trc"},
            {"importVariables.txt": GAIT2392_MAP},
        ),
        session(root, "HH", {"HHStatic.trb": shared_data / "btk/HHStatic.trb"}),
        session(
            root,
            "BELT_C",
            {"PiG_Calibration-FlatFoot-Full.c3d": shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d"},
        ),
    ]
    # processable file, unprocessable static (toe and acromion markers under unknown names)
    nomap = root / "nomap"
    nomap.mkdir()
    renamed_trc(
        shared_data / "opensim/gait2392/subject01_static.trc", nomap / "subject01_static.trc", UNKNOWN_NAMES
    )
    # unreadable static: a truncated TRC
    broken = root / "broken"
    broken.mkdir()
    text = (shared_data / "opensim/gait2392/subject01_static.trc").read_text().splitlines()[:3]
    (broken / "broken_static.trc").write_text("\n".join(text) + "\n", encoding="utf-8")
    return good, nomap, broken


def test_cli_writes_each_session_and_isolates_failures(tmp_path, sessions, capsys):
    good, nomap, broken = sessions
    out = tmp_path / "out"
    rc = main(["static", *map(str, good), str(nomap), str(broken), "--out", str(out)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "nomap: error:" in err and "RToe (R.TOE, RTOE, RMET)" in err
    assert "broken" in err
    for folder in good:
        d = out / folder.name
        names = {p.name for p in d.iterdir()}
        assert {
            "scale_factors.csv",
            "joint_centers.csv",
            "markers.csv",
            "static_report.txt",
            "static_report.json",
            f"{folder.name}_scaled.osim",
            f"{folder.name}_scaled.toml",
        } <= names
        sf = pd.read_csv(d / "scale_factors.csv")
        assert {"segment", "sx", "sy", "sz"} <= set(sf.columns) and len(sf) == 58
        jt = pd.read_csv(d / "joint_centers.csv")
        assert {"joint", "side", "method", "x", "y", "z", "spread"} <= set(jt.columns)
        assert set(jt["joint"]) == {"hip", "knee", "ankle", "shoulder", "elbow", "wrist"}
        assert set(jt["side"]) == {"r", "l"}
        mk = pd.read_csv(d / "markers.csv")
        assert {
            "keyword",
            "name",
            "segment",
            "role",
            "offset_x",
            "offset_y",
            "offset_z",
            "static_residual",
            "personalised",
        } <= set(mk.columns)
        rep = json.loads((d / "static_report.json").read_text())
        assert rep["ok"] and rep["components"]["lower_body"] and "hip_r" in rep["joint_centres"]
        assert "components:" in (d / "static_report.txt").read_text()
    for bad in ("nomap", "broken"):
        d = out / bad
        rep = json.loads((d / "static_report.json").read_text())
        assert rep["ok"] is False and rep["error"]
        assert not list(d.glob("*.osim")) and "ERROR" in (d / "static_report.txt").read_text()
    assert (
        "neither the lower body nor the upper body"
        in json.loads((out / "nomap" / "static_report.json").read_text())["error"]
    )


def test_cli_outputs_load_back(tmp_path, sessions):
    good, _, _ = sessions
    out = tmp_path / "out"
    assert main(["static", str(good[2]), "--out", str(out), "--model", "full_body"]) == 0
    d = out / "BELT_C"
    model = load_model(d / "BELT_C_scaled.toml")
    meta = model.metadata
    assert meta["static_subject"] == "BELT_C" and "knee_flexion_r" in meta["static_free_coordinates"]
    mk = pd.read_csv(d / "markers.csv")
    offsets = np.array([m.offset for m in model.markers])
    assert np.allclose(offsets, mk[["offset_x", "offset_y", "offset_z"]].to_numpy(), atol=1e-12)
    # the scaled model at the fitted static pose: our FK vs OpenSim on the written .osim
    names = [c.name for c in model.coordinates]
    q = torch.tensor([[meta["static_pose"][n] for n in names]], dtype=torch.float64)
    free = torch.tensor([[n in meta["static_free_coordinates"] for n in names]])
    ours = fk(model, q, active=free).markers[0].numpy()
    oracle = OsimOracle(d / "BELT_C_scaled.osim", tmp_path)
    values = {n: meta["static_pose"][n] for n in oracle.coordinate_names if n in meta["static_pose"]}
    theirs = oracle.markers(oracle.coordinate_names, oracle.pose(values)[None])[0]
    idx = {m.name: i for i, m in enumerate(model.markers)}
    common = [n for n in oracle.marker_names if n in idx]
    assert len(common) > 100
    d_ = np.linalg.norm(
        theirs[[oracle.marker_names.index(n) for n in common]] - ours[[idx[n] for n in common]], axis=1
    )
    assert float(d_.max()) < 1e-6
    # the static markers themselves are where the model (with personalised offsets) puts them
    rep = json.loads((d / "static_report.json").read_text())
    assert rep["fit_rms_m"] < 0.02 and "RTHI" in rep["personalised_markers"]


def test_cli_writes_positions_in_the_files_own_lab_frame(tmp_path, sessions, shared_data):
    """Vicon writes Z-up; the session is turned Y-up for the models, and everything written
    as a position is turned back: the Davis hips land on Vicon's RFEP/LFEP read straight
    from the file, the static markers on the file's own averages."""
    from pipeline.io.readers import read_trial

    good, _, _ = sessions
    cfg = tmp_path / "run.toml"
    cfg.write_text('[static]\nhip_method = "davis"\nknee_method = "pig"\nankle_method = "pig"\n')
    out = tmp_path / "out"
    assert main(["static", str(good[2]), "--out", str(out), "--config", str(cfg)]) == 0
    d = out / "BELT_C"
    raw = read_trial(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")
    dp = raw.metadata["derived_points"]
    jt = pd.read_csv(d / "joint_centers.csv").set_index(["joint", "side"])
    rep = json.loads((d / "static_report.json").read_text())
    lf = rep["lab_frame"]
    assert lf["vertical_axis"] == "+z" and lf["source"] == "markers" and lf["rotated"]
    assert lf["from_trial"].endswith("PiG_Calibration-FlatFoot-Full.c3d")
    R = np.array(lf["rotation_lab_to_model"])
    assert np.allclose(R, [[1, 0, 0], [0, 0, 1], [0, -1, 0]])
    for (joint, side), vic in {("hip", "r"): "RFEP", ("hip", "l"): "LFEP", ("knee", "r"): "RFEO"}.items():
        ours = jt.loc[(joint, side), ["x", "y", "z"]].to_numpy(float)
        d_ = np.linalg.norm(ours - np.nanmean(np.asarray(dp[vic]), 0))
        assert d_ < 0.005, f"{joint}_{side}: {1000 * d_:.1f} mm from {vic}"
        # the model-frame columns are the same point turned Y-up
        assert np.allclose(jt.loc[(joint, side), ["model_x", "model_y", "model_z"]].to_numpy(float), R @ ours)
    mk = pd.read_csv(d / "markers.csv").set_index("name")
    want = np.nanmean(raw.marker("RASI"), 0)
    assert np.allclose(
        mk.loc["R.ASIS", ["static_x", "static_y", "static_z"]].to_numpy(float), want, atol=1e-9
    )
    # fitted = the scaled model's marker at the fitted pose, in the lab frame
    model = load_model(d / "BELT_C_scaled.toml")
    meta = model.metadata
    names = [c.name for c in model.coordinates]
    q = torch.tensor([[meta["static_pose"][n] for n in names]], dtype=torch.float64)
    free = torch.tensor([[n in meta["static_free_coordinates"] for n in names]])
    ours = fk(model, q, active=free).markers[0].numpy() @ R  # model frame -> lab
    fitted = mk.loc[[m.name for m in model.markers], ["fitted_x", "fitted_y", "fitted_z"]].to_numpy(float)
    assert np.allclose(fitted, ours, atol=1e-9)
    assert "lab frame: vertical +z (markers)" in (d / "static_report.txt").read_text()
    assert "pig_wand" in (d / "static_report.txt").read_text()
