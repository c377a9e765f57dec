"""`mocap run` / `mocap qc` usage errors (exit status 2) and dry runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.cli import main

SAMPLES = Path(__file__).resolve().parents[2] / "data_samples"


@pytest.fixture()
def root(tmp_path, shared_data):
    s = tmp_path / "archive" / "S01"
    s.mkdir(parents=True)
    for name in ("subject01_static.trc", "subject01_walk1.trc"):
        (s / name).symlink_to(shared_data / "opensim" / "gait2392" / name)
    return tmp_path / "archive"


def test_usage_errors_exit_2(root, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert main(["run", str(root), "--out", str(root)]) == 2  # root is the output
    assert main(["run", str(root / "S01"), "--out", str(root)]) == 2  # root inside the output
    assert main(["run", str(root), "--out", str(out), "--model", "no_such_model"]) == 2
    assert main(["run", str(root), "--out", str(out), "--format", "mot,xls"]) == 2
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[run]\nthreds = 2\n")
    assert main(["run", str(root), "--out", str(out), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert "threds" in err and "no_such_model" in err and "xls" in err
    with pytest.raises(SystemExit) as e:
        main(["run", str(root), "--out", str(out), "--force", "--retry-failed"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        main(["run", str(root), "--out", str(out), "--batch-size", "0"])
    assert e.value.code == 2
    assert not out.exists()  # nothing was started
    assert main(["qc", str(tmp_path)]) == 2  # not a run's output


def test_dry_run_lists_and_writes_nothing_but_the_log(root, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(root), "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "process  S01" in text and "new" in text
    assert not (out / "manifest.jsonl").exists() and not (out / "S01").exists()


def test_ik_section_reaches_the_runs_solver(tmp_path, capsys):
    """`mocap run --config` takes an [ik] section (every IKOptions field is a key)."""
    import pandas as pd

    root = tmp_path / "archive"
    (root / "S01").mkdir(parents=True)
    for f in (SAMPLES / "S01").glob("S01_*.trc"):
        (root / "S01" / f.name).symlink_to(f)
    cfg = tmp_path / "ik.toml"
    cfg.write_text("[ik]\nmax_iterations = 1\nrescue = false\n")
    out = tmp_path / "out"
    assert main(["run", str(root), "--out", str(out), "--config", str(cfg)]) == 0
    frames = pd.read_csv(out / "S01" / "S01_walk01_ik_frames.csv")
    assert (frames["status"] == "max_iterations").mean() > 0.5  # one LM step is not enough
    cfg.write_text('[run]\nik_dtype = "float32"\n')  # the pre-[ik] spelling says where it went
    assert main(["run", str(root), "--out", str(out), "--config", str(cfg)]) == 2
    assert "moved to [ik] dtype" in capsys.readouterr().err
