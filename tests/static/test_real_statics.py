"""The static stage on the real statics in ../shared/data (read in place through session folders
of symlinks): OpenSim gait2392 subject01 (TRC, importVariables mapping), Helen Hayes (TRB),
Vicon Plug-in-Gait calibration (C3D, Vicon's own joint centres as reference)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline import load_model
from pipeline.io.batch import build_batch
from pipeline.io.readers import read_trial
from pipeline.io.session import load_session
from pipeline.static import StaticOptions, process_static
from pipeline.static.measures import METHODS

GAIT2392_MAP = (
    "R.Toe.Tip\tmarker\tRToe\nL.Toe.Tip\tmarker\tLToe\n"
    "R.Acromium\tmarker\tRShoulder\nL.Acromium\tmarker\tLShoulder\n"
)
# Vicon Plug-in-Gait "bone" points = its joint centres (femur proximal = hip, femur origin =
# knee, tibia origin = ankle, humerus proximal/origin = shoulder/elbow, radius origin = wrist)
VICON = {
    ("hip", "r"): "RFEP",
    ("hip", "l"): "LFEP",
    ("knee", "r"): "RFEO",
    ("knee", "l"): "LFEO",
    ("ankle", "r"): "RTIO",
    ("ankle", "l"): "LTIO",
    ("shoulder", "r"): "RHUP",
    ("shoulder", "l"): "LHUP",
    ("elbow", "r"): "RHUO",
    ("elbow", "l"): "LHUO",
    ("wrist", "r"): "RRAO",
    ("wrist", "l"): "LRAO",
}


# subject01's toe and acromion markers under names no vocabulary knows: a static that
# fails for naming (neither legs nor arms can be loaded)
UNKNOWN_NAMES = {
    "R.Toe.Tip": "R.Toe.Nail",
    "L.Toe.Tip": "L.Toe.Nail",
    "R.Acromium": "R.Shoulder.Pad",
    "L.Acromium": "L.Shoulder.Pad",
}


def renamed_trc(src, dst, renames: dict):
    """Copy TRC ``src`` to ``dst`` with marker names (header line 4) renamed."""
    lines = src.read_text(encoding="utf-8").splitlines(keepends=True)
    cells = lines[3].split("\t")
    assert all(r in cells for r in renames), renames
    lines[3] = "\t".join(renames.get(c, c) for c in cells)
    dst.write_text("".join(lines), encoding="utf-8")
    return dst


def session(tmp_path, name, files: dict, extra: dict | None = None):
    folder = tmp_path / name
    folder.mkdir()
    for link, target in files.items():
        assert target.is_file(), target
        (folder / link).symlink_to(target)
    for fname, text in (extra or {}).items():
        (folder / fname).write_text(text, encoding="utf-8")
    return folder


@pytest.fixture(scope="module")
def body():
    return load_model("full_body")


def mean_marker(trial, name):
    return np.nanmean(trial.marker(name), axis=0)


def test_gait2392_static_with_import_variables(tmp_path, shared_data, body):
    src = shared_data / "opensim/gait2392/subject01_static.trc"
    ls = load_session(
        session(tmp_path, "subject01", {"subject01_static.trc": src}, {"importVariables.txt": GAIT2392_MAP})
    )
    r = process_static(build_batch([ls]), body)
    assert bool(r.ok[0]), r.errors[0]
    rep = r.report(0)
    assert rep["components"]["lower_body"] and rep["components"]["upper_body"]
    assert not rep["components"]["right_hand"]
    assert rep["joint_centres"] == {
        "hip_r": "bell",
        "hip_l": "bell",
        "knee_r": "medial",
        "knee_l": "medial",
        "ankle_r": "medial",
        "ankle_l": "medial",
        "shoulder_r": "trunk",
        "elbow_r": "axis",
        "wrist_r": "lat_med",
        "shoulder_l": "trunk",
        "elbow_l": "axis",
        "wrist_l": "lat_med",
    }
    # against the file itself (numpy on the raw trial; OpenSim's TRC is Y-up, so no rotation)
    t = read_trial(src)
    knee = 0.5 * (mean_marker(t, "R.Knee.Lat") + mean_marker(t, "R.Knee.Med"))
    jt = r.joint_centers(0).set_index(["joint", "side"])
    assert np.allclose(jt.loc[("knee", "r"), ["x", "y", "z"]].to_numpy(float), knee, atol=1e-9)
    pel = r.group_measured[0, r.groups.index("PELVIS")].numpy()
    assert pel[2] == pytest.approx(
        np.linalg.norm(mean_marker(t, "R.ASIS") - mean_marker(t, "L.ASIS")), abs=1e-9
    )
    tor = r.group_measured[0, r.groups.index("TORSO")].numpy()
    assert tor[0] == pytest.approx(
        np.linalg.norm(mean_marker(t, "R.Acromium") - mean_marker(t, "L.Acromium")), abs=1e-9
    )
    # subject01 (1.80 m, 72.6 kg) is a little larger than the 1.74 m reference male
    gs = dict(zip(r.groups, r.group_scale[0, :, 0].tolist()))
    assert 1.0 < gs["R_THIGH"] < 1.2 and 0.9 < gs["R_SHANK"] < 1.15
    # optional markers in the model get personalised offsets; unknown names are left alone
    mk = r.markers(0).set_index("name")
    assert mk.loc["R.Thigh.Upper", "personalised"] and mk.loc["Sternum", "personalised"]
    assert not mk.loc["R.Knee", "personalised"]  # critical: scaled model offset
    assert mk.loc["R.Knee.Medial", "personalised"]  # semi-critical: measured
    assert float(r.fit_rms[0]) < 0.02


def test_gait2392_without_a_mapping_by_landmark_names(tmp_path, shared_data, body):
    """R.Toe.Tip (approximation of the toe) and R.Acromium (acromion) need no importVariables.txt
    any more: the result equals the mapped one, and the toe approximation is a warning."""
    src = shared_data / "opensim/gait2392/subject01_static.trc"
    plain = load_session(session(tmp_path, "plain", {"subject01_static.trc": src}))
    mapped = load_session(
        session(tmp_path, "mapped", {"subject01_static.trc": src}, {"importVariables.txt": GAIT2392_MAP})
    )
    assert plain.static.keywords == mapped.static.keywords
    assert any("'R.Toe.Tip' used as RToe (approximation" in w for w in plain.warnings)
    r = process_static(build_batch([plain, mapped]), body)
    assert bool(r.ok.all()), r.errors
    torch_equal = np.array_equal(r.scale[0].numpy(), r.scale[1].numpy())
    assert torch_equal and np.array_equal(r.offsets[0].numpy(), r.offsets[1].numpy())


def test_gait2392_with_unknown_names_cannot_load(tmp_path, shared_data, body):
    folder = tmp_path / "subject01"
    folder.mkdir()
    src = shared_data / "opensim/gait2392/subject01_static.trc"
    renamed_trc(src, folder / "subject01_static.trc", UNKNOWN_NAMES)
    ls = load_session(folder)
    r = process_static(build_batch([ls]), body)
    msg = str(r.errors[0])
    assert not bool(r.ok[0]) and "subject01_static.trc" in msg
    assert "neither the lower body nor the upper body" in msg
    assert "RToe (R.TOE, RTOE, RMET)" in msg and "RShoulder (R.SHOULDER, RSHO)" in msg
    # the mapping assistant: likeliest unmatched markers per missing keyword, and the fix
    assert "likeliest unmatched markers: RToe: 'R.Toe.Nail'" in msg
    assert "LShoulder: 'L.Shoulder.Pad'" in msg
    fix = r.errors[0].fix
    for pair in ("R.Toe.Nail -> RToe", "L.Toe.Nail -> LToe", "R.Shoulder.Pad -> RShoulder"):
        assert pair in fix
    assert f"mocap map {folder} --write importVariables.txt" in fix


def test_helen_hayes_static_trb(tmp_path, shared_data, body):
    src = shared_data / "btk/HHStatic.trb"
    ls = load_session(session(tmp_path, "HH", {"HHStatic.trb": src}))
    r = process_static(build_batch([ls]), body)
    assert bool(r.ok[0]), r.errors[0]
    rep = r.report(0)
    # Helen Hayes: medial knee and ankle markers, one wrist marker, head markers
    assert rep["joint_centres"]["knee_l"] == "medial" and rep["joint_centres"]["wrist_r"] == "axis"
    assert rep["joint_centres"]["elbow_l"] == "axis"
    g = r.groups.index("HEAD")
    assert r.group_source[0, g] == 0  # Front/Rear/Top present
    t = read_trial(src)
    head = np.linalg.norm(mean_marker(t, "Front.Head") - mean_marker(t, "Rear.Head"))
    assert float(r.group_measured[0, g, 0]) == pytest.approx(head, abs=1e-9)
    assert bool(r.free[0, body.coordinate_index["neck_flexion"]])
    # every frame holds every marker: all 247 frames used
    assert int(r.jc_frames[0].max()) == 247


def _vicon_centres(trial):
    dp = trial.metadata["derived_points"]
    return {k: np.nanmean(np.asarray(dp[v]), axis=0) for k, v in VICON.items()}


def distance_table(tmp_path, shared_data, body):
    """Every method path's distance (m) to Vicon's centres on the PiG calibration, in the
    file's own lab frame (the session is rotated Z-up -> Y-up and written back)."""
    src = shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d"
    ls = load_session(session(tmp_path, "BELT_C", {"PiG_Calibration-FlatFoot-Full.c3d": src}))
    assert ls.lab_frame.axis == "+z" and ls.lab_frame.rotated
    vic = _vicon_centres(read_trial(src))  # straight from the file: no rotation
    batch = build_batch([ls])
    rows = {}

    def add(r):
        assert bool(r.ok[0]), r.errors[0]
        for j, key in enumerate(r.joints):
            m = METHODS[key[0]][int(r.jc_method[0, j])]
            rows[(key, m)] = float(np.linalg.norm(r.jc_lab[0, j].numpy() - vic[key]))
        return r

    for hip in ("davis", "bell", "harrington"):
        add(process_static(batch, body, options=StaticOptions(hip_method=hip)))
    pig = StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig")
    add(process_static(batch, body, options=pig))
    # without the PROCESSING diameters the 10 % rules
    nodiam = dict(knee_diameter_r=None, knee_diameter_l=None, ankle_diameter_r=None, ankle_diameter_l=None)
    add(process_static(batch, body, personal=dataclasses.replace(ls.personal, **nodiam)))
    return ls, rows


def test_plug_in_gait_calibration_against_vicon(tmp_path, shared_data, body):
    ls, rows = distance_table(tmp_path, shared_data, body)
    # PROCESSING: leg length 800 mm, knee 105, ankle 55 (no medial markers: diameter methods)
    assert ls.personal.leg_length_r == pytest.approx(0.8) and ls.personal.knee_diameter_l == pytest.approx(
        0.105
    )
    print("\nPlug-in-Gait calibration BELT_C: our centre -> Vicon's (mm), the file's lab frame")
    for (key, m), d in sorted(rows.items()):
        print(f"  {key[0]:8s} {key[1]}  {m:16s} {1000 * d:6.1f}")
    # Vicon's own methods reproduced: Davis hips, the chord knees and ankles
    for joint, m in (("hip", "davis"), ("knee", "pig_wand"), ("ankle", "pig_wand")):
        for sd in "rl":
            d = rows[((joint, sd), m)]
            assert d < 0.005, f"{m} {joint}_{sd} is {1000 * d:.1f} mm from Vicon's"
    # the spec's rules are other definitions, within a few centimetres
    assert max(rows.values()) < 0.05
    assert {m for (_, m) in rows} >= {
        "davis",
        "bell",
        "harrington",
        "diameter",
        "ratio",
        "pig_wand",
        "trunk",
        "axis",
        "radius_ulna",
    }


@pytest.mark.parametrize(
    "rel",
    [
        "opensim/rajagopal/static_walk_1.trc",
        "opensim/rajagopal/static_run.trc",
        "fukuchi/RBDS001static.c3d",
        "opensim/gait2392/subject01_static.trc",
    ],
)
def test_published_marker_sets_need_no_import_variables(tmp_path, shared_data, body, rel):
    """Default configuration, no importVariables.txt: the static is processed (the names are
    the Rajagopal / Hamner, Fukuchi 2017 and gait2392 sets' own)."""
    src = shared_data / rel
    ls = load_session(session(tmp_path, "S", {src.name: src}))
    r = process_static(build_batch([ls]), body)
    assert bool(r.ok[0]), r.errors[0]
    rep = r.report(0)
    assert rep["components"]["pelvis"] and rep["components"]["lower_body"]
    if "fukuchi" not in rel:  # Fukuchi's set has no arm markers
        assert rep["components"]["upper_body"]
    assert float(r.fit_rms[0]) < 0.02


def test_critical_markers_left_out_of_the_fit_are_measured(tmp_path, shared_data, body):
    """gait2392 subject01 has one head marker of the three the head's own scaling needs: the
    head is scaled by the torso and its markers are left out of the static fit.  Head.Top
    (critical) then placed nothing, so its model offset -- 145 mm from where the subject's
    marker is -- must not be kept: it is measured like an optional marker, and IK of the
    static frames puts it within millimetres (with the model offset: 86 mm, and the trunk
    bent to reach it)."""
    from pipeline.ik.session import solve_motions

    src = shared_data / "opensim/gait2392/subject01_static.trc"
    ls = load_session(session(tmp_path, "S", {src.name: src}))
    batch = build_batch([ls])
    r = process_static(batch, body)
    assert bool(r.ok[0]), r.errors[0]
    mk = r.markers(0).set_index("name")
    assert mk.loc["Head.Top", "role"] == "critical" and bool(mk.loc["Head.Top", "personalised"])
    assert float(mk.loc["Head.Top", "static_residual"]) > 0.1  # the scaled model's guess
    assert not bool(mk.loc["R.ASIS", "personalised"])  # critical markers of the fit keep theirs
    import dataclasses

    static_as_motion = dataclasses.replace(batch, motions=(batch.static,))
    res = solve_motions(r, static_as_motion)[0]
    n = int(res.frames[0])
    err = res.residuals[0, :n, r.model.marker_index["Head.Top"]]
    assert float(err.median()) < 0.01
    assert float(res.rms[0, :n].mean()) < 0.01
