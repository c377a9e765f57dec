"""QC 'marker_moved': a marker moved after the static is found, clean subjects are not flagged."""

from __future__ import annotations

import pandas as pd

from pipeline.cli import main as cli_main
from tests.archive.synth_archive import write_test_archive


def test_marker_moved_after_static_is_flagged(tmp_path):
    root = tmp_path / "archive"
    # S02 (index 1): R.Thigh re-stuck 35 mm lower after the static was recorded
    write_test_archive(root, 3, seed=5, moved={1: {"R.Thigh": (0.0, -0.035, 0.0)}})
    out = tmp_path / "out"
    assert cli_main(["run", str(root), "--out", str(out)]) == 0
    rig = pd.read_csv(out / "S02" / "rigidity.csv")
    thigh = rig[(rig["marker_a"] == "R.Thigh") | (rig["marker_b"] == "R.Thigh")]
    assert len(thigh) and thigh["change_mm"].abs().max() > 20
    clean = pd.read_csv(out / "S01" / "rigidity.csv")
    assert clean["change_mm"].abs().max() < 10  # noise and sway only
    flags = pd.read_csv(out / "qc" / "flags.csv")
    moved = flags[flags["check"] == "marker_moved"]
    assert set(moved["session"]) == {"S02"}
    assert "R.Thigh" in set(moved["marker"])
    # with two markers on the body (this subject has no medial knee marker) both ends are named
    assert set(moved["segment"]) == {"femur_r"} and len(moved) <= 2
    assert "moved between the static" in moved["message"].iloc[0]
