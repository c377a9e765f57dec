"""`mocap inspect` on real files: human and --json output, and the error path."""

from __future__ import annotations

import json

from pipeline.cli import main


def test_inspect_json_trb(shared_data, capsys):
    assert main(["inspect", str(shared_data / "btk/gait.trb"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "trb" and info["frames"] == 487 and info["rate_hz"] == 100.0
    assert info["n_markers"] == 33 and info["units"] == "mm" and info["first_frame"] == 1
    names = [m["name"] for m in info["markers"]]
    assert names[:4] == ["R.Shoulder", "R.Offset", "R.Elbow", "R.Wrist"]
    # 293 of 487 frames are empty, so every marker misses at least that share
    assert all(m["missing_fraction"] >= 293 / 487 - 1e-9 for m in info["markers"])
    assert all(set(m) == {"name", "keyword", "missing_fraction"} for m in info["markers"])
    assert any("millimetres assumed" in w for w in info["warnings"])


def test_inspect_human_c3d(shared_data, capsys):
    assert main(["inspect", str(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")]) == 0
    out = capsys.readouterr().out
    assert "C3D" in out and "94 frames @ 100 Hz from frame 30" in out
    assert "units mm, subject BELT_C" in out
    assert "35 markers" in out and "LFHD" in out
    assert "76 bone" in out and "26 angle" in out


def test_inspect_json_c3d_two_subjects(shared_data, capsys):
    assert main(["inspect", str(shared_data / "c3d_vendors/Vicon.c3d"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["subject"] == "Daphnee" and info["n_markers"] == 51
    assert any("2 subjects" in w for w in info["warnings"])


def test_inspect_trc_with_gaps(shared_data, capsys):
    assert main(["inspect", str(shared_data / "trc_quirks/exampleFormat.trc")]) == 0
    out = capsys.readouterr().out
    assert "5 frames @ 100 Hz from frame 1 (0.040 s), units m" in out
    assert "marker1" in out and "missing  20.0%" in out


def test_inspect_error_is_one_line(tmp_path, capsys):
    p = tmp_path / "empty.c3d"
    p.write_bytes(b"")
    assert main(["inspect", str(p)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(p) in err and "empty" in err


def test_inspect_prints_reader_warnings_once(shared_data, capsys, caplog):
    caplog.set_level("WARNING")
    assert main(["inspect", str(shared_data / "btk/HHStatic.trb")]) == 0
    out = capsys.readouterr().out
    assert out.count("millimetres assumed") == 1 and "warning:" in out
    assert not [r for r in caplog.records if "millimetres assumed" in r.getMessage()]
