"""Joint-centre formulas on the built-in model's markers: values, signs, medial landing."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline import load_model
from pipeline.model.compile import compile_model
from pipeline.model.kinematics import fk
from pipeline.static import joint_centers as jc


@pytest.fixture(scope="module")
def body():
    m = load_model("full_body")
    return m, compile_model(m)


def _pose(model, cm, **coords):
    q = cm.default_q(1)
    for name, v in coords.items():
        q[0, model.coordinate_index[name]] = v
    r = fk(cm, q)
    mk = {m.name: r.markers[0, i] for i, m in enumerate(model.markers)}
    seg = {s.name: r.positions[0, i] for i, s in enumerate(model.segments)}
    return mk, seg


def test_bell_recovers_the_model_hip_centres_with_sacrum_and_psis(body):
    m, cm = body
    mk, seg = _pose(m, cm, pelvis_rotation=0.7, pelvis_tilt=0.2, pelvis_list=-0.1)
    psis = jc.midpoint(mk["R.PSIS"], mk["L.PSIS"])
    for post in (mk["V.Sacral"], psis):
        for side, name in ((1, "femur_r"), (-1, "femur_l")):
            h = jc.hip_bell(mk["R.ASIS"], mk["L.ASIS"], post, 0.32, 0.34, 0.22, side)
            assert (h - seg[name]).norm() < 1e-8  # model geometry is rounded to 1e-9 m
    # docs/model.md: (-0.22 W, -0.34 W, 0.32 W) with W = 0.245 in the pelvis frame
    mk0, seg0 = _pose(m, cm)
    h = jc.hip_bell(mk0["R.ASIS"], mk0["L.ASIS"], mk0["V.Sacral"], 0.32, 0.34, 0.22, 1) - seg0["pelvis"]
    assert torch.allclose(h, torch.tensor([-0.0539, -0.0833, 0.0784], dtype=h.dtype), atol=1e-8)


def test_bell_personal_percentages_move_the_centre(body):
    m, cm = body
    mk, seg = _pose(m, cm)
    h = jc.hip_bell(mk["R.ASIS"], mk["L.ASIS"], mk["V.Sacral"], 0.30, 0.34, 0.22, 1)
    # 2 % less lateral of W = 0.245 m: 4.9 mm medially (towards -Z for the right hip)
    assert torch.allclose(h - seg["femur_r"], torch.tensor([0.0, 0.0, -0.0049], dtype=h.dtype), atol=1e-8)


def test_harrington_values_for_the_reference_pelvis(body):
    m, cm = body
    mk, seg = _pose(m, cm)
    # PW = 245 mm, PD = 160 mm: x = -0.24*160 - 9.9, y = -0.30*245 - 10.9, z = 0.33*245 + 7.3 (mm)
    want = torch.tensor([-0.24 * 160 - 9.9, -0.30 * 245 - 10.9, 0.33 * 245 + 7.3], dtype=torch.float64) / 1000
    for side in (1, -1):
        h = jc.hip_harrington(mk["R.ASIS"], mk["L.ASIS"], mk["V.Sacral"], side) - seg["pelvis"]
        assert torch.allclose(h, want * torch.tensor([1, 1, side]), atol=1e-12)


def test_davis_values_for_the_reference_pelvis(body):
    m, cm = body
    mk, seg = _pose(m, cm)
    ll, r = 0.9, 0.007
    c = 0.115 * ll - 0.0153
    atd = 0.1288 * ll - 0.04856
    th, b = 0.5, 0.314  # Plug-in-Gait's (Davis 1991: 28.4 deg, 18 deg)
    want = torch.tensor(
        [
            c * math.cos(th) * math.sin(b) - (atd + r) * math.cos(b),
            -c * math.cos(th) * math.cos(b) - (atd + r) * math.sin(b),
            0.1225 - c * math.sin(th),
        ],
        dtype=torch.float64,
    )
    for side in (1, -1):
        h = jc.hip_davis(mk["R.ASIS"], mk["L.ASIS"], mk["V.Sacral"], ll, atd, r, side) - seg["pelvis"]
        assert torch.allclose(h, want * torch.tensor([1, 1, side]), atol=1e-12)
    # the numbers themselves (mm): posterior 46.8, inferior 96.6, lateral 80.2
    assert torch.allclose(want * 1000, torch.tensor([-46.82, -96.59, 80.21], dtype=torch.float64), atol=0.01)


def test_trunk_axes_point_anterior_inferior_right(body):
    m, cm = body
    mk, _ = _pose(m, cm)
    o = jc.midpoint(mk["R.ASIS"], mk["L.ASIS"])
    mid = jc.midpoint(mk["R.Shoulder"], mk["L.Shoulder"])
    ant, inf, lat = jc.trunk_axes(o, mk["R.Shoulder"], mk["L.Shoulder"])
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(lat, eye[2], atol=1e-12)
    # anterior is perpendicular to the pelvis-centre -> shoulders line, which leans back in the
    # reference pose (shoulders 55 mm behind the mid-ASIS, 445 mm above): 7.0 deg from +X
    assert float(ant @ (mid - o)) == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(math.acos(float(ant @ eye[0]))) == pytest.approx(
        math.degrees(math.atan2(0.055, 0.4505)), abs=1e-6
    )
    assert float(ant[1]) > 0 and float(inf[1]) < -0.99 and float(inf @ ant) == pytest.approx(0, abs=1e-12)


def test_shoulder_rule_recovers_the_model_shoulder_centres(body):
    m, cm = body
    mk, seg = _pose(m, cm, pelvis_rotation=-1.2)
    o = jc.midpoint(mk["R.ASIS"], mk["L.ASIS"])
    ant, inf, lat = jc.trunk_axes(o, mk["R.Shoulder"], mk["L.Shoulder"])
    for side, S in ((1, "R"), (-1, "L")):
        c = jc.shoulder_centre(
            mk[f"{S}.Shoulder"], mk[f"{S}.Elbow"], ant, inf, lat, side, -0.025, 0.125, -0.0125
        )
        assert (c - seg[f"humerus_{S.lower()}"]).norm() < 1e-6  # model rounded to 1e-9 m


@pytest.mark.parametrize(
    "pose", [{}, {"shoulder_adduction_r": 0.0, "shoulder_adduction_l": 0.0}], ids=["t_pose", "arms_down"]
)
def test_elbow_and_wrist_fallbacks_land_medially_on_both_sides(body, pose):
    m, cm = body
    mk, seg = _pose(m, cm, **pose)
    o = jc.midpoint(mk["R.ASIS"], mk["L.ASIS"])
    ant, _, _ = jc.trunk_axes(o, mk["R.Shoulder"], mk["L.Shoulder"])
    for side, S in ((1, "R"), (-1, "L")):
        e = jc.limb_axis_offset(mk[f"{S}.Elbow"], mk[f"{S}.Shoulder"], ant, side, 0.14)
        towards_medial = jc.unit(mk[f"{S}.Elbow.Medial"] - mk[f"{S}.Elbow"])
        step = e - mk[f"{S}.Elbow"]
        # within the 7 deg trunk lean of the epicondylar line, and towards the medial side
        assert float(step @ towards_medial) / float(step.norm()) > math.cos(math.radians(8.0))
        # 14 % of the shoulder-elbow marker distance
        assert float(step.norm()) == pytest.approx(
            0.14 * float((mk[f"{S}.Elbow"] - mk[f"{S}.Shoulder"]).norm())
        )
        w = jc.limb_axis_offset(mk[f"{S}.Wrist"], mk[f"{S}.Elbow"], ant, side, 0.15)
        towards_palm = jc.unit(mk[f"{S}.Wrist.Medial"] - mk[f"{S}.Wrist"])
        step = w - mk[f"{S}.Wrist"]
        assert float(step @ towards_palm) / float(step.norm()) > math.cos(math.radians(8.0))
        # the uncorrected cross product points away from the joint on the left side only
        raw = jc.unit(torch.linalg.cross(ant, mk[f"{S}.Elbow"] - mk[f"{S}.Shoulder"]))
        assert float(raw @ towards_medial) == pytest.approx(float(side), abs=0.01)


def test_arm_frames_from_arm_markers_match_the_t_pose(body):
    """Arm models: the frame comes from the arm (no trunk markers).  At the default pose it is
    the lab frame (epicondyles vertical, radius in front of the ulna), i.e. the trunk frame
    without the trunk's 7 deg lean -- an approximation documented in docs/algorithms.md."""
    m, cm = body
    mk, seg = _pose(m, cm)
    eye = torch.eye(3, dtype=torch.float64)
    deg = lambda a, b: math.degrees(math.acos(min(1.0, float(a @ b))))  # noqa: E731
    for side, S in ((1, "R"), (-1, "L")):
        sh, el = mk[f"{S}.Shoulder"], mk[f"{S}.Elbow"]
        # (frame, max angle of ant to +X, of inf to -Y, max SJC error in m) at the default pose
        for kw, a_ant, a_inf, e_max in (
            ({"inferior": mk[f"{S}.Elbow.Medial"] - el}, 0.2, 1e-6, 0.0045),
            ({"anterior": mk[f"{S}.Radius"] - mk[f"{S}.Ulna"]}, 8.0, 1.8, 0.0048),
            ({"inferior": mk[f"{S}.Wrist.Medial"] - mk[f"{S}.Wrist"]}, 0.2, 8.0, 0.0068),
        ):
            ant, inf, lat = jc.arm_axes(sh, el, side, **kw)
            assert deg(ant, eye[0]) < a_ant and deg(-inf, eye[1]) < a_inf
            assert deg(lat, eye[2]) < max(a_ant, a_inf) + 1.0
            assert float(ant @ inf) == pytest.approx(0.0, abs=1e-12)
            c = jc.shoulder_centre(sh, el, ant, inf, lat, side, -0.025, 0.125, -0.0125)
            err = float((c - seg[f"humerus_{S.lower()}"]).norm())
            # 12.5 % of 0.28 m turned by the missing 7 deg trunk lean (and the forearm's tilt)
            assert 0.003 < err < e_max


def test_toward_moves_along_the_line_to_the_other_marker():
    a = torch.tensor([[0.0, 0.5, 0.1]], dtype=torch.float64)
    b = torch.tensor([[0.0, 0.5, -0.1]], dtype=torch.float64)
    out = jc.toward(a, b, torch.tensor([0.05], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([[0.0, 0.5, 0.05]], dtype=torch.float64))
