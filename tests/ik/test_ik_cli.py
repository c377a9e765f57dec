"""`mocap ik` end to end on the gait2392 subject and the output file naming."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd

from pipeline.cli import main
from pipeline.io.ik_files import safe_stem, unique_stems
from pipeline.io.mot import read_motion


def test_unique_stems_never_collide():
    stems = unique_stems([("S 1", "walk/1"), ("S_1", "walk 1"), (None, "walk"), ("s_1", "WALK_1")])
    assert stems == ["S_1__walk_1", "S_1__walk_1_2", "walk", "s_1__WALK_1_3"]
    assert len({s.lower() for s in stems}) == 4
    assert safe_stem("../../etc") == "etc"


def test_mocap_ik_writes_angles_and_reports(shared_data, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = shared_data / "opensim"
    model = base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim"
    trc = base / "gait2392/subject01_walk1.trc"
    out = tmp_path / "ik"
    rc = main(
        [
            "ik",
            str(model),
            str(trc),
            "--setup",
            str(base / "gait2392/subject01_Setup_IK.xml"),
            "--out",
            str(out),
            "--format",
            "mot,sto,simm",
            "--json",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 121 and summary["converged"] == 121
    assert 21.0 < summary["marker_rms_mm_mean"] < 23.5
    for name in ("subject01_walk1.mot", "subject01_walk1.sto", "subject01_walk1_simm.mot"):
        m = read_motion(out / name)
        assert m.n_frames == 121 and m.in_degrees
        assert np.isclose(m.time[0], 0.5) and np.isclose(m.time[-1], 2.5)
        assert "knee_angle_r" in m.names
    mot = read_motion(out / "subject01_walk1.mot")
    assert np.isclose(mot.column("knee_angle_r").min(), -70, atol=15)  # gait knee flexion, degrees
    frames = pd.read_csv(out / "subject01_walk1_ik_frames.csv")
    assert list(frames.columns[:2]) == ["time", "pelvis_tilt"]
    assert (frames["status"] == "converged").all()
    errs = pd.read_csv(out / "subject01_walk1_marker_errors.csv")
    assert "R.ASIS" in errs.columns and errs.shape[0] == 121


def test_mocap_ik_reports_unmatched_markers(shared_data, tmp_path, capsys):
    base = shared_data / "opensim"
    model = base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim"
    # Anto.trc's R.Acromion is an acromion marker (landmark vocabulary): rename every marker
    src = (shared_data / "btk/Anto.trc").read_text(encoding="utf-8").splitlines(keepends=True)
    cells = src[3].split("\t")
    src[3] = "\t".join(
        c if i < 2 or not c.strip() else f"X{i}" + c[len(c.rstrip()) :] for i, c in enumerate(cells)
    )
    trial = tmp_path / "anto_renamed.trc"
    trial.write_text("".join(src), encoding="utf-8")
    rc = main(["ik", str(model), str(trial), "--out", str(tmp_path)])
    assert rc == 1
    assert "no trial marker matches a model marker" in capsys.readouterr().err


def test_mocap_ik_takes_the_ik_section_of_a_config(shared_data, tmp_path, capsys):
    base = shared_data / "opensim"
    model = base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim"
    trc = base / "gait2392/subject01_walk1.trc"
    cfg = tmp_path / "ik.toml"
    cfg.write_text("[ik]\nmin_markers = 1000\n")  # no frame has that many markers
    args = ["ik", str(model), str(trc), "--out", str(tmp_path / "o"), "--config", str(cfg)]
    assert main(args) == 1
    assert "no frame could be solved" in capsys.readouterr().err
    cfg.write_text('[ik]\nmax_iterations = 2\ndtype = "float64"\n')
    assert main([*args, "--dtype", "float32", "--json"]) == 0  # the flag overrides the file
    summary = json.loads(capsys.readouterr().out)
    assert summary["converged"] < summary["frames"]  # max_iterations = 2 from the file
    cfg.write_text("[ik]\nchunk = 0\n")
    assert main(args) == 1
    assert f"{cfg}:2: [ik].chunk: must be >= 1" in capsys.readouterr().err
