"""Lab vertical axis: detection from the static, rotation of whole sessions."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import ConfigError
from pipeline.io.lab_frame import detect_vertical, rotate_trial, rotation_to_y_up
from pipeline.io.readers import read_trial
from pipeline.io.session import load_session


@pytest.mark.parametrize(
    "axis, up",
    [
        ("+x", [1, 0, 0]),
        ("-x", [-1, 0, 0]),
        ("+y", [0, 1, 0]),
        ("-y", [0, -1, 0]),
        ("+z", [0, 0, 1]),
        ("-z", [0, 0, -1]),
    ],
)
def test_rotations_are_proper_and_map_up_to_y(axis, up):
    R = rotation_to_y_up(axis)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R @ np.array(up, float), [0, 1, 0])


def test_bad_axis_is_a_config_error():
    with pytest.raises(ConfigError, match="vertical axis"):
        rotation_to_y_up("up")


def test_detects_vicon_z_up_and_opensim_y_up(shared_data):
    pig = read_trial(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")
    axis, why = detect_vertical(pig)
    assert axis == "+z" and "from the markers" in why
    osim = read_trial(shared_data / "opensim/gait2392/subject01_static.trc")
    assert detect_vertical(osim)[0] == "+y"


def test_rotation_moves_markers_and_vicon_bone_points_together(shared_data):
    pig = read_trial(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")
    R = rotation_to_y_up("+z")
    r = rotate_trial(pig, R)
    i = pig.names.index("LASI")
    assert np.allclose(r.positions[:, i], pig.positions[:, i] @ R.T, equal_nan=True)
    # heel below pelvis along +Y after the rotation
    h, a = r.names.index("LHEE"), r.names.index("LASI")
    assert np.nanmean(r.positions[:, a, 1] - r.positions[:, h, 1]) > 0.7
    d0, d1 = pig.metadata["derived_points"], r.metadata["derived_points"]
    assert np.allclose(d1["LFEP"], d0["LFEP"] @ R.T)
    assert r.metadata["lab_rotation"] is R


def test_session_loading_rotates_every_trial(shared_data, tmp_path):
    s = tmp_path / "pig"
    s.mkdir()
    (s / "static_cal.c3d").symlink_to(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")
    (s / "walk01.c3d").symlink_to(shared_data / "btk/PiG_Motion-FlatFoot-Full.c3d")
    loaded = load_session(s)
    assert np.allclose(loaded.lab_rotation, rotation_to_y_up("+z"))
    lf = loaded.lab_frame
    assert lf.axis == "+z" and lf.source == "markers" and lf.trial.name == "static_cal.c3d" and lf.rotated
    rec = lf.to_dict()
    assert rec["vertical_axis"] == "+z" and rec["rotation_lab_to_model"] == [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    # to_lab undoes the rotation: the file's own coordinates come back
    raw = read_trial(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d")
    i = raw.names.index("LASI")
    back = lf.to_lab(loaded.static.positions[:, loaded.static.names.index("LASI")])
    assert np.allclose(back, raw.positions[:, i], equal_nan=True)
    assert any("trials rotated so that up is +Y" in w for w in loaded.warnings)
    walk = loaded.motions[0]
    i = walk.names.index("LASI")
    assert 0.7 < np.nanmean(walk.positions[:, i, 1]) < 1.2  # pelvis height is now Y
    cfg = tmp_path / "run.toml"
    cfg.write_text('[session]\nvertical = "none"\n')
    kept = load_session(s, cfg)
    assert np.allclose(kept.lab_rotation, np.eye(3))
    assert kept.lab_frame.source == "none" and not kept.lab_frame.rotated
    cfg.write_text('[session]\nvertical = "+z"\n')
    forced = load_session(s, cfg)
    assert forced.lab_frame.source == "configuration" and forced.lab_frame.axis == "+z"
