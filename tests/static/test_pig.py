"""Plug-in-Gait compatibility: the chord function, the KAD vertex, the Davis hip with entered
values, knee_method / ankle_method = "pig" on synthetic geometry and on Vicon's own static
(its joint centres are stored in the file), and the fallbacks."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from pipeline import load_model
from pipeline.io.batch import build_batch
from pipeline.io.personal import personal_from_processing, personal_from_vsk
from pipeline.io.session import load_session
from pipeline.static import StaticOptions, process_static
from pipeline.static import joint_centers as jc
from tests.static.test_real_statics import session

DT = torch.float64
PIG = "btk/PiG_Calibration-FlatFoot-Full.c3d"


def _rand(g, *shape):
    return torch.randn(*shape, generator=g, dtype=DT)


def _random_leg(g, n):
    """n random (joint marker I, proximal centre J, reference K) triples like a leg: |J - I|
    ~ 0.4 m, K (a wand marker) 5-12 cm off the line IJ between 20 and 80 % of its length."""
    i = _rand(g, n, 3)
    u = jc.unit(_rand(g, n, 3))
    j = i + 0.4 * u
    off = _rand(g, n, 3)
    off = jc.unit(off - (off * u).sum(-1, keepdim=True) * u)
    t = 0.2 + 0.6 * torch.rand(n, 1, generator=g, dtype=DT)
    k = i + 0.4 * t * u + (0.05 + 0.07 * torch.rand(n, 1, generator=g, dtype=DT)) * off
    h = 0.04 + 0.03 * torch.rand(n, generator=g, dtype=DT)
    return i, j, k, h


def test_chord_is_the_right_angle_point_in_the_plane_away_from_the_reference():
    g = torch.Generator().manual_seed(1)
    i, j, k, h = _random_leg(g, 200)
    p = jc.chord(h, i, j, k)
    assert torch.allclose((p - i).norm(dim=-1), h, atol=1e-12)
    assert torch.allclose(((i - p) * (j - p)).sum(-1), torch.zeros(200, dtype=DT), atol=1e-12)  # right angle
    n = torch.linalg.cross(j - i, k - i)
    assert torch.allclose(((p - i) * jc.unit(n)).sum(-1), torch.zeros(200, dtype=DT), atol=1e-12)  # in plane
    # P and K on opposite sides of line IJ
    side_p = (torch.linalg.cross(j - i, p - i) * n).sum(-1)
    side_k = (torch.linalg.cross(j - i, k - i) * n).sum(-1)
    assert bool((side_p * side_k < 0).all())
    # batched == looped
    for s in range(0, 200, 37):
        assert torch.allclose(jc.chord(h[s], i[s], j[s], k[s]), p[s], atol=1e-14)


def test_rotated_chord_turns_the_reference_plane_by_beta():
    g = torch.Generator().manual_seed(2)
    i, j, k, h = _random_leg(g, 100)
    beta = torch.empty(100, dtype=DT).uniform_(-0.6, 0.6, generator=g)
    p = jc.chord(h, i, j, k, beta)
    assert torch.allclose((p - i).norm(dim=-1), h, atol=1e-10)
    assert torch.allclose(((i - p) * (j - p)).sum(-1), torch.zeros(100, dtype=DT), atol=1e-10)
    got = jc.signed_angle(k - p, i - p, j - p)
    assert torch.allclose(got, beta, atol=1e-8)
    # zero beta: the plain chord
    assert torch.allclose(jc.chord(h, i, j, k, torch.zeros(100, dtype=DT)), jc.chord(h, i, j, k), atol=1e-14)


def test_signed_angle_is_right_handed_and_projects():
    x, y, z = torch.eye(3, dtype=DT)
    assert math.isclose(float(jc.signed_angle(x, y, z)), math.pi / 2, abs_tol=1e-12)
    assert math.isclose(float(jc.signed_angle(y, x, z)), -math.pi / 2, abs_tol=1e-12)
    assert math.isclose(float(jc.signed_angle(x + 3 * z, y - 2 * z, z)), math.pi / 2, abs_tol=1e-12)


def _kad(vertex, lat, up, a=0.09):
    """KAD markers on three orthogonal arms of length a from the vertex: KAX along lat."""
    lat = jc.unit(lat)
    up = jc.unit(up - (up * lat).sum(-1, keepdim=True) * lat)
    fwd = torch.linalg.cross(up, lat)
    d1 = (up + fwd) / math.sqrt(2.0)
    d2 = (up - fwd) / math.sqrt(2.0)
    return vertex + a * lat, vertex + a * d1, vertex + a * d2


@pytest.mark.parametrize("swap", [False, True])
def test_kad_vertex_is_recovered_whatever_the_arm_labels(swap):
    g = torch.Generator().manual_seed(3)
    v = _rand(g, 50, 3)
    lat = _rand(g, 50, 3)
    kax, kd1, kd2 = _kad(v, lat, _rand(g, 50, 3))
    if swap:
        kd1, kd2 = kd2, kd1
    # "medial" need only be within ~35 deg of the knee axis (the normal is 54.7 deg off it)
    medial = -jc.unit(lat) + 0.1 * _rand(g, 50, 3)
    got = jc.kad_knee_point(kax, kd1, kd2, medial=medial)
    assert torch.allclose(got, v, atol=1e-12)


# ------------------------------------------------------------------ Davis with entered values


def test_davis_uses_entered_inter_asis_and_asis_trochanter_distances(tmp_path, shared_data):
    ls = load_session(session(tmp_path, "BELT_C", {"cal.c3d": shared_data / PIG}))
    body = load_model("full_body")
    batch = build_batch([ls])
    opts = StaticOptions(hip_method="davis")
    base = process_static(batch, body, options=opts)
    entered = dataclasses.replace(
        ls.personal,
        inter_asis_distance=0.23,
        asis_trochanter_distance_r=0.07,
        sources={**ls.personal.sources, "inter_asis_distance": "vsk S.vsk:InterAsisDistance"},
    )
    r = process_static(batch, body, options=opts, personal=entered)
    assert bool(r.ok[0]), r.errors[0]
    # the formula by hand with the entered values, on the averaged markers (model frame)
    obs = {
        k: torch.as_tensor(np.nanmean(ls.static.marker(n), 0)) for k, n in (("ra", "RASI"), ("la", "LASI"))
    }
    post = torch.as_tensor(
        0.5 * (np.nanmean(ls.static.marker("RPSI"), 0) + np.nanmean(ls.static.marker("LPSI"), 0))
    )
    want = jc.hip_davis(
        obs["ra"], obs["la"], post, 0.8, 0.07, 0.007, +1, inter_asis=torch.tensor(0.23, dtype=DT)
    )
    j = r.joints.index(("hip", "r"))
    assert float((r.jc_model[0, j] - want).norm()) < 1e-3  # frame-average vs average-marker centre
    # the left side keeps the regression ATD but takes the entered width: both moved
    for side in "rl":
        jj = r.joints.index(("hip", side))
        assert float((r.jc_model[0, jj] - base.jc_model[0, jj]).norm()) > 0.005
    used = r.report(0)["joint_centre_inputs"]
    assert used["hip_r"]["inter_asis_distance"] == {
        "value": pytest.approx(0.23),
        "unit": "m",
        "source": "vsk S.vsk:InterAsisDistance",
    }
    assert used["hip_l"]["asis_trochanter_distance"]["source"].startswith("regression 0.1288")
    assert "PROCESSING:RLegLength" in used["hip_r"]["leg_length"]["source"]
    assert base.report(0)["joint_centre_inputs"]["hip_r"]["inter_asis_distance"]["source"] == (
        "measured (static markers)"
    )


def test_plug_in_gait_parameters_are_read_with_their_units(tmp_path):
    p = personal_from_processing(
        {
            "InterAsisDistance": 199.9,
            "RAsisTrocanterDistance": 54.48,
            "LTibialTorsion": -12.5,
            "RThighRotation": 3.0,
            "LShankRotation": 0.0,  # 0 = not entered
            "MarkerDiameter": 16.0,
        },
        path="x.c3d",
    )
    assert p.inter_asis_distance == pytest.approx(0.1999) and p.asis_trochanter_distance_r == pytest.approx(
        0.05448
    )
    assert p.tibial_torsion_l == pytest.approx(math.radians(-12.5))  # negative angles are valid
    assert p.thigh_rotation_r == pytest.approx(math.radians(3.0)) and p.shank_rotation_l is None
    assert p.marker_diameter == pytest.approx(0.016)
    assert p.sources["inter_asis_distance"] == "c3d x.c3d:PROCESSING:InterAsisDistance"
    vsk = tmp_path / "s.vsk"
    vsk.write_text(
        '<KinematicModel><Parameters><Parameter NAME="LeftAsisTrocanterDistance" VALUE="60"/>'
        '<Parameter NAME="RightTibialTorsion" VALUE="15"/><Parameter NAME="InterAsisDistance" VALUE="0"/>'
        "</Parameters></KinematicModel>"
    )
    v = personal_from_vsk(vsk)
    assert v.asis_trochanter_distance_l == pytest.approx(0.06)
    assert v.tibial_torsion_r == pytest.approx(math.radians(15)) and v.inter_asis_distance is None


# ------------------------------------------------------------------ knee / ankle "pig" on Vicon's file


def _vicon(trial, name):
    return np.nanmean(np.asarray(trial.metadata["derived_points"][name]), axis=0)


@pytest.fixture(scope="module")
def pig_session(tmp_path_factory, shared_data):
    return load_session(session(tmp_path_factory.mktemp("pig"), "BELT_C", {"cal.c3d": shared_data / PIG}))


def test_pig_knee_and_ankle_match_vicon_within_5_mm(pig_session):
    from pipeline.io.readers import read_trial

    raw = read_trial(pig_session.static.path)  # the file itself, its own lab frame
    r = process_static(
        build_batch([pig_session]),
        load_model("full_body"),
        options=StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig"),
    )
    assert bool(r.ok[0]), r.errors[0]
    for (joint, side), vic in {
        ("hip", "r"): "RFEP",
        ("hip", "l"): "LFEP",
        ("knee", "r"): "RFEO",
        ("knee", "l"): "LFEO",
        ("ankle", "r"): "RTIO",
        ("ankle", "l"): "LTIO",
    }.items():
        j = r.joints.index((joint, side))
        d = float(np.linalg.norm(r.jc_lab[0, j].numpy() - _vicon(raw, vic)))
        assert d < 0.005, f"{joint}_{side} ({r.method(0, joint, side)}) is {1000 * d:.1f} mm from {vic}"
    assert r.method(0, "knee", "r") == "pig_wand" and r.method(0, "ankle", "l") == "pig_wand"
    # the ~1 mm left is the marker size: this session's markers are 16 mm (the file carries no
    # MarkerDiameter; ours defaults to 14 mm); with it Vicon's centres come back to micrometres
    r16 = process_static(
        build_batch([pig_session]),
        load_model("full_body"),
        options=StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig", marker_radius=0.008),
    )
    for (joint, side), vic in {("hip", "l"): "LFEP", ("knee", "l"): "LFEO", ("ankle", "r"): "RTIO"}.items():
        j = r16.joints.index((joint, side))
        assert float(np.linalg.norm(r16.jc_lab[0, j].numpy() - _vicon(raw, vic))) < 5e-5
    used = r.report(0)["joint_centre_inputs"]
    assert used["knee_r"]["knee_width"]["value"] == pytest.approx(0.105)
    assert "PROCESSING:RKneeWidth" in used["knee_r"]["knee_width"]["source"]
    assert used["ankle_l"]["offset"]["value"] == pytest.approx(0.055 / 2 + 0.007)


def test_pig_falls_back_to_the_simm_rules_without_widths(pig_session):
    body = load_model("full_body")
    nowidth = dataclasses.replace(
        pig_session.personal, knee_diameter_r=None, knee_diameter_l=None, ankle_diameter_l=None
    )
    r = process_static(
        build_batch([pig_session]),
        body,
        options=StaticOptions(knee_method="pig", ankle_method="pig"),
        personal=nowidth,
    )
    assert bool(r.ok[0]), r.errors[0]
    assert r.method(0, "knee", "r") == "ratio" and r.method(0, "ankle", "r") == "pig_wand"
    assert r.method(0, "ankle", "l") == "ratio"
    w = [x for x in r.warnings[0] if "Plug-in-Gait" in x]
    assert any(x.startswith("knee_r:") and "knee width" in x for x in w)
    assert any(x.startswith("ankle_l:") for x in w) and not any(x.startswith("ankle_r:") for x in w)


def test_marker_diameter_of_the_subject_wins_over_the_setting(pig_session):
    body = load_model("full_body")
    opts = StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig")
    batch = build_batch([pig_session])
    a = process_static(batch, body, options=opts)
    big = dataclasses.replace(
        pig_session.personal,
        marker_diameter=0.024,
        sources={**pig_session.personal.sources, "marker_diameter": "x"},
    )
    b = process_static(batch, body, options=opts, personal=big)
    j = a.joints.index(("knee", "r"))
    # 5 mm more radius -> the knee centre moves about 5 mm further from the knee marker
    assert 0.003 < float((a.jc_model[0, j] - b.jc_model[0, j]).norm()) < 0.008
    assert b.report(0)["joint_centre_inputs"]["knee_r"]["marker_radius"] == {
        "value": pytest.approx(0.012),
        "unit": "m",
        "source": "x (diameter / 2)",
    }


def _with_kad(ls, side: str, vicon_trial):
    """The static with the knee marker of ``side`` replaced by a KAD built on Vicon's own knee
    centre and femur axes (vertex on the lateral condyle, KneeWidth / 2 + r from the centre)."""
    st = ls.static
    X = side.upper()
    R = ls.lab_rotation
    o = _vicon(vicon_trial, f"{X}FEO") @ R.T
    lat_axis = (_vicon(vicon_trial, f"{X}FEL") @ R.T) - o
    lat = (-1 if side == "r" else 1) * lat_axis / np.linalg.norm(lat_axis)
    up = (_vicon(vicon_trial, f"{X}FEP") @ R.T) - o
    v = o + (0.105 / 2 + 0.007) * lat
    kax, kd1, kd2 = (x.numpy() for x in _kad(torch.as_tensor(v), torch.as_tensor(lat), torch.as_tensor(up)))
    F = st.n_frames
    keep = [i for i, n in enumerate(st.names) if n != f"{X}KNE"]
    names = [st.names[i] for i in keep] + [f"{X}KAX", f"{X}KD1", f"{X}KD2"]
    pos = np.concatenate(
        [st.positions[:, keep], np.stack([np.tile(p, (F, 1)) for p in (kax, kd1, kd2)], 1)], 1
    )
    kws = ls.vocabulary.keywords_for(names)
    return dataclasses.replace(ls, static=st.replace(names=tuple(names), keywords=tuple(kws), positions=pos))


def test_kad_static_gives_vicon_knee_centre(pig_session):
    from pipeline.io.readers import read_trial

    raw = read_trial(pig_session.static.path)
    ls = _with_kad(pig_session, "r", raw)
    body = load_model("full_body")
    simm = process_static(build_batch([ls]), body, options=StaticOptions(hip_method="davis"))
    assert not bool(simm.ok[0]) and 'knee_method = "pig"' in str(simm.errors[0])
    r = process_static(
        build_batch([ls]),
        body,
        options=StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig"),
    )
    assert bool(r.ok[0]), r.errors[0]
    assert r.method(0, "knee", "r") == "pig_kad" and r.method(0, "knee", "l") == "pig_wand"
    assert r.method(0, "ankle", "r") == "pig_kad"
    j = r.joints.index(("knee", "r"))
    assert float(np.linalg.norm(r.jc_lab[0, j].numpy() - _vicon(raw, "RFEO"))) < 0.003
    ja = r.joints.index(("ankle", "r"))
    # the KAD plane is the knee axis', Vicon's ankle came from the tibia wand's plane: 4.9 mm
    assert float(np.linalg.norm(r.jc_lab[0, ja].numpy() - _vicon(raw, "RTIO"))) < 0.01
    assert r.report(0)["joint_centre_inputs"]["ankle_r"]["tibial_torsion"]["value"] == 0.0
    # ... apart by this subject's tibial torsion: entered, it brings the ankle onto Vicon's
    R = ls.lab_rotation
    kjc = torch.as_tensor(_vicon(raw, "RFEO") @ R.T)
    ajc = torch.as_tensor(_vicon(raw, "RTIO") @ R.T)
    kax = torch.as_tensor(np.nanmean(ls.static.marker("RKAX"), 0))
    ank = torch.as_tensor(np.nanmean(ls.static.marker("RANK"), 0))
    tt = float(jc.signed_angle(kax - kjc, ank - ajc, kjc - ajc))  # side +1
    assert -15 < math.degrees(tt) < -3  # about -8 deg
    p = dataclasses.replace(
        ls.personal, tibial_torsion_r=tt, sources={**ls.personal.sources, "tibial_torsion_r": "t"}
    )
    r = process_static(
        build_batch([ls]),
        body,
        options=StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig"),
        personal=p,
    )
    assert float(np.linalg.norm(r.jc_lab[0, ja].numpy() - _vicon(raw, "RTIO"))) < 0.0015
    got = r.report(0)["joint_centre_inputs"]["ankle_r"]["tibial_torsion"]
    assert got == {"value": pytest.approx(math.degrees(tt)), "unit": "deg", "source": "t"}


def test_medial_malleolus_gives_the_ankle_and_a_measured_tibial_torsion(pig_session):
    from pipeline.io.readers import read_trial

    raw = read_trial(pig_session.static.path)
    st = pig_session.static
    R = pig_session.lab_rotation
    ank = np.nanmean(st.marker("RANK"), 0)
    tio = _vicon(raw, "RTIO") @ R.T
    med = ank + 0.07 * (tio - ank) / np.linalg.norm(tio - ank)  # medial malleolus across the AJC
    pos = np.concatenate([st.positions, np.tile(med, (st.n_frames, 1))[:, None]], 1)
    names = (*st.names, "RMMA")
    ls = dataclasses.replace(
        pig_session,
        static=st.replace(
            names=names, keywords=tuple(pig_session.vocabulary.keywords_for(names)), positions=pos
        ),
    )
    r = process_static(
        build_batch([ls]),
        load_model("full_body"),
        options=StaticOptions(hip_method="davis", knee_method="pig", ankle_method="pig"),
    )
    assert bool(r.ok[0]), r.errors[0]
    assert r.method(0, "ankle", "r") == "pig_medial" and r.method(0, "ankle", "l") == "pig_wand"
    ja, jk = r.joints.index(("ankle", "r")), r.joints.index(("knee", "r"))
    assert float(np.linalg.norm(r.jc_lab[0, ja].numpy() - _vicon(raw, "RTIO"))) < 0.002
    # tibial torsion: knee axis (knee marker - KJC) to ankle axis (ANK - AJC) about the shank
    kjc, ajc = r.jc_model[0, jk], r.jc_model[0, ja]
    kne = torch.as_tensor(np.nanmean(st.marker("RKNE"), 0))
    want = math.degrees(float(jc.signed_angle(kne - kjc, torch.as_tensor(ank) - ajc, kjc - ajc)))
    got = r.report(0)["joint_centre_inputs"]["ankle_r"]["tibial_torsion"]
    assert got["value"] == pytest.approx(want, abs=0.5) and got["source"].startswith("measured")
    assert abs(want) < 30
