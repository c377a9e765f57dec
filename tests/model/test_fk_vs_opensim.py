"""Issue 3's correctness test: our FK on loaded .osim models == OpenSim 4.6's.

Poses are OpenSim's own IK solutions where they exist (every row), else random
in-range values.  Tolerance 1 um on markers; most comparisons agree to ~1e-15 m.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import opensim
import pytest
import torch

from pipeline.io.mot import read_motion
from pipeline.model.kinematics import fk
from pipeline.model.osim import load_osim
from pipeline.model.spec import Frame, Linear
from tests.opensim_util import OsimOracle, working_dir

REF = "opensim/reference"
S01 = f"{REF}/gait2392_pipeline/OutputReference/subject01_simbody.osim"
S01_IK = f"{REF}/gait2392_pipeline/subject01_walk1_ik.mot"
IK01 = f"{REF}/core_ik_test/subject01_simbody.osim"
IK01_STD = f"{REF}/core_ik_test/std_subject01_walk1_ik.mot"
STD01 = f"{REF}/core_scale_test/std_subject01_simbody.osim"
G2354 = "opensim/gait2392/gait2354_simbody.osim"
UM = 1e-6


def _ours(model, q):
    return fk(model, torch.as_tensor(q, dtype=torch.float64)).markers.numpy()


def _compare_markers(model, oracle, q):
    """Max |ours - OpenSim| over all markers at poses ``q (B, C)``."""
    theirs = oracle.markers([c.name for c in model.coordinates], q)
    perm = [model.marker_index[n] for n in oracle.marker_names]
    assert len(perm) == len(model.markers)
    return float(np.abs(_ours(model, q)[:, perm] - theirs).max())


def _random_poses(model, n, seed):
    rng = np.random.default_rng(seed)
    return np.array(
        [
            [
                rng.uniform(*c.range) if c.kind == "rotational" else c.default + rng.uniform(-0.5, 0.5)
                for c in model.coordinates
            ]
            for _ in range(n)
        ]
    )


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("osim_fk")


def test_gait2392_subject01_at_opensim_ik_poses(shared_data, work):
    """All 211 rows of OpenSim's IK result; 39 markers; scaled 4.0 model."""
    model = load_osim(shared_data / S01)
    oracle = OsimOracle(shared_data / S01, work)
    q = read_motion(shared_data / S01_IK).coordinate_values(model)
    assert q.shape == (211, 23)
    assert _compare_markers(model, oracle, q) <= UM


def test_core_ik_test_model_at_standard_poses(shared_data, work):
    """2.x (20303) model at the 73 rows of opensim-core's IK test standard."""
    model = load_osim(shared_data / IK01)
    oracle = OsimOracle(shared_data / IK01, work)
    q = read_motion(shared_data / IK01_STD).coordinate_values(model)
    assert q.shape == (73, 23)
    assert _compare_markers(model, oracle, q) <= UM


def test_std_subject01_30000_at_random_poses(shared_data, work):
    """3.0 model: within 1 um -- and exactly OpenSim once frames are rounded to 6 digits.

    OpenSim 4.6 converts pre-4.0 joint frames (location_in_parent, location) into
    offset frames through 6-significant-digit text, so its joints sit up to 0.2 um
    away from the file's values (this file has 15-digit locations).
    """
    model = load_osim(shared_data / STD01)
    oracle = OsimOracle(shared_data / STD01, work)
    q = _random_poses(model, 5, seed=3)
    err = _compare_markers(model, oracle, q)
    assert 1e-8 < err <= UM
    r6 = lambda f: Frame(tuple(float(f"{v:.6g}") for v in f.translation), f.rotation)  # noqa: E731
    rounded = replace(
        model,
        joints=tuple(
            replace(j, parent_frame=r6(j.parent_frame), child_frame=r6(j.child_frame)) for j in model.joints
        ),
    )
    assert _compare_markers(rounded, oracle, q) <= 1e-12


def test_generic_gait2354_body_poses(shared_data, work):
    """No markers: compare the 12 body frames (rotation and origin)."""
    model = load_osim(shared_data / G2354)
    oracle = OsimOracle(shared_data / G2354, work)
    q = _random_poses(model, 6, seed=4)
    theirs = oracle.bodies([c.name for c in model.coordinates], q)
    ours = fk(model, torch.as_tensor(q)).segments.numpy()
    idx = [model.segment_index[b] for b in oracle.body_names]
    assert np.abs(ours[:, idx] - theirs).max() <= 1e-12


def test_every_joint_type_against_opensim(work):
    """A chain built with the OpenSim API: one of each supported joint, oblique frames."""
    kinds = [
        "PinJoint",
        "UniversalJoint",
        "BallJoint",
        "FreeJoint",
        "SliderJoint",
        "GimbalJoint",
        "PlanarJoint",
        "WeldJoint",
        "CustomJoint",
    ]
    m = opensim.Model()
    prev = m.getGround()
    rng = np.random.default_rng(7)
    for i, kind in enumerate(kinds):
        b = opensim.Body(f"b{i}", 1.0, opensim.Vec3(0), opensim.Inertia(1, 1, 1))
        m.addBody(b)
        v = lambda: opensim.Vec3(*rng.uniform(-0.5, 0.5, 3))  # noqa: E731
        if kind == "CustomJoint":  # oblique rotation axis, non-identity linear function
            st = opensim.SpatialTransform()
            for k, (cname, f) in {
                0: ("c_rz", opensim.LinearFunction(0.5, 0.1)),
                3: ("c_tx", opensim.LinearFunction(1, 0)),
            }.items():
                names = opensim.ArrayStr()
                names.append(cname)
                ax = st.updTransformAxis(k)
                ax.setCoordinateNames(names)
                ax.set_function(f)  # (setFunction would take ownership -> double free)
            st.updTransformAxis(0).setAxis(opensim.Vec3(0.3, 0.4, 0.866))
            j = opensim.CustomJoint("j_custom", prev, v(), v(), b, v(), v(), st)
        else:
            j = getattr(opensim, kind)(f"j{i}", prev, v(), v(), b, v(), v())
        m.addJoint(j)
        m.addMarker(opensim.Marker(f"m{i}", b, v()))
        prev = b
    path = work / "all_joints.osim"
    with working_dir(work):
        m.finalizeConnections()
        m.printToXML(str(path))
    model = load_osim(path)
    custom = model.joints[-1]
    assert custom.name == "j_custom" and custom.transforms[1].function == Linear(0.5, 0.1)
    assert [t.kind for t in custom.transforms] == ["translation", "rotation"]
    assert len(model.coordinates) == 1 + 2 + 3 + 6 + 1 + 3 + 3 + 0 + 2
    oracle = OsimOracle(path, work)
    q = rng.uniform(-1.2, 1.2, (5, len(model.coordinates)))
    assert _compare_markers(model, oracle, q) <= 1e-12
    theirs = oracle.bodies([c.name for c in model.coordinates], q)
    ours = fk(model, torch.as_tensor(q)).segments.numpy()
    idx = [model.segment_index[b] for b in oracle.body_names]
    assert np.abs(ours[:, idx] - theirs).max() <= 1e-12


RAJ = "opensim/rajagopal/Rajagopal2016.osim"


def _rajagopal_check(model, oracle, q_model, q_full):
    """Max |ours - OpenSim| over markers and body frames; ``q_full`` in OpenSim's order."""
    theirs = oracle.markers(oracle.coordinate_names, q_full)
    perm = [model.marker_index[n] for n in oracle.marker_names]
    res = fk(model, torch.as_tensor(q_model))
    m_err = float(np.abs(res.markers.numpy()[:, perm] - theirs).max())
    bodies = oracle.bodies(oracle.coordinate_names, q_full)
    idx = [model.segment_index[b] for b in oracle.body_names]
    b_err = float(np.abs(res.segments.numpy()[:, idx] - bodies).max())
    return m_err, b_err


def test_rajagopal2016_at_opensim_ik_poses(shared_data, work):
    """Rajagopal 2016 (patellofemoral couplers read as coupled coordinates): OpenSim's own
    IK of the walking trial (which enforces the couplers) gives the poses; markers and every
    body frame, the patellae included, agree to 1e-9 m."""
    from tests.opensim_util import copy_into, run_opensim_ik, working_dir

    # the generic model with the walking subject's marker set (as OpenSim's Scale step does)
    ms = shared_data / "opensim/rajagopal/markerset_walk_preScale.xml"
    raj = work / "rajagopal_walk_markers.osim"
    with working_dir(work):
        m = opensim.Model(str(copy_into(shared_data / RAJ, work)))
        m.updateMarkerSet(opensim.MarkerSet(str(copy_into(ms, work))))
        m.finalizeConnections()
        m.printToXML(str(raj))
    model = load_osim(shared_data / RAJ, marker_set=ms)
    assert sorted(load_osim(raj).marker_index) == sorted(model.marker_index)
    assert "knee_angle_r_beta" not in model.coordinate_index
    time, names, values = run_opensim_ik(
        raj,
        shared_data / "opensim/rajagopal/motion_capture_walk.trc",
        shared_data / "opensim/rajagopal/ik_setup_walk.xml",
        (0.5, 0.8),
        work,
    )
    oracle = OsimOracle(raj, work)
    # the IK tool writes degrees for OpenSim's Rotational coordinates only: the coupled
    # knee_angle_*_beta columns stay in radians
    cs = oracle.model.getCoordinateSet()
    deg = {n: cs.get(n).getMotionType() == opensim.Coordinate.Rotational for n in oracle.coordinate_names}
    col = {n: i for i, n in enumerate(names)}
    to_q = lambda n: values[:, col[n]] * (np.pi / 180.0 if deg[n] else 1.0)  # noqa: E731
    q_model = np.stack([to_q(c.name) for c in model.coordinates], 1)
    q_file = np.stack([to_q(n) for n in oracle.coordinate_names], 1)
    assert q_model.shape[0] == time.size >= 30
    # the file's dependents are OpenSim's coupler values (to its 8 printed decimals) ...
    names_m = [c.name for c in model.coordinates]
    q_full = np.array([oracle.pose(dict(zip(names_m, row))) for row in q_model])
    assert np.abs(q_full - q_file).max() <= 1e-8
    # ... and we evaluate the same functions
    m_err, b_err = _rajagopal_check(model, oracle, q_model, q_full)
    assert m_err <= 1e-9 and b_err <= 1e-9, (m_err, b_err)


def test_rajagopal2016_random_poses(shared_data, work):
    raj = shared_data / RAJ
    model = load_osim(raj)
    oracle = OsimOracle(raj, work)
    q = _random_poses(model, 12, seed=8)
    names = [c.name for c in model.coordinates]
    full = np.array([oracle.pose(dict(zip(names, row))) for row in q])
    m_err, b_err = _rajagopal_check(model, oracle, q, full)
    assert m_err <= 1e-9 and b_err <= 1e-9, (m_err, b_err)
