"""Writer <-> reader round trips with every function type and coupled coordinates.

``write_osim`` expresses a Composed step (``f o g``, a coordinate driven through a
coupler) as dependent coordinates tied by CoordinateCouplerConstraints carrying the
functions; ``load_osim`` reads them back as coupled coordinates.  OpenSim 4.6 on the
written file must agree with our FK, and the model read back must have the original
coordinates and FK.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import torch

from pipeline.core.errors import ModelError
from pipeline.model.functions import compose
from pipeline.model.kinematics import fk
from pipeline.model.osim import load_osim
from pipeline.model.osim_writer import write_osim
from pipeline.model.spec import (
    Composed,
    Coordinate,
    Expression,
    GCVSpline,
    Joint,
    Linear,
    Marker,
    Model,
    PiecewiseConstant,
    PiecewiseLinear,
    Polynomial,
    Segment,
    Sine,
    Spline,
    Step,
    Transform,
    order_joints,
)
from tests.model.test_osim_writer import TOL, _check, _poses

R, T = "rotation", "translation"
X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
KX = (-1.2, -0.7, -0.1, 0.35, 0.8, 1.2, 1.5, 1.9)
KY = (0.3, -0.2, 0.45, 0.1, -0.35, 0.2, 0.1, -0.1)
SPLINE = Spline(KX[:6], KY[:6])
FUNCTIONS = (
    SPLINE,
    PiecewiseLinear(KX[:5], KY[:5]),
    PiecewiseConstant(KX[:4], KY[:4]),
    Polynomial((0.02, -0.1, 0.3, 0.5, -0.2)),
    Step(0.9, -0.4, 0.2, -0.5),
    Sine(0.4, 1.7, 0.3, 0.05),
    GCVSpline(5, KX, KY, 0.001),
    GCVSpline(3, KX, KY, 0.0, scale=-1.5),  # a MultiplierFunction in the file
    Expression("0.3*x^2-sin(2*x)"),
)


def _every_function_model() -> Model:
    """Each function on a rotation and (scaled down) a translation; composed steps with 2
    and 3 stages (the latter needs a placeholder axis for the middle dependent); q_c
    drives steps only through couplers (it is held by a placeholder axis)."""
    joints, segs = [], ["ground"]
    coords = [Coordinate(f"q{i}", default=0.1) for i in range(len(FUNCTIONS))]
    for i, f in enumerate(FUNCTIONS):
        parent, child = segs[-1], f"b{i}"
        segs.append(child)
        steps = (
            Transform(R, (0.3, 0.4, 0.866), f, f"q{i}"),
            Transform(T, X, compose(Linear(0.2), f), f"q{i}"),
            Transform(R, Y, Linear(), f"q{(i + 1) % len(FUNCTIONS)}"),
        )
        joints.append(Joint(f"j{i}", parent, child, steps))
    coords.append(Coordinate("qc", default=-0.2))
    two = Composed((Sine(0.5, 2.0, 0.1), SPLINE))
    three = Composed((PiecewiseLinear((-2.0, 0.0, 2.0), (-1.0, 0.5, 1.5)), Expression("x^3/5-x"), SPLINE))
    joints.append(
        Joint(
            "jc",
            segs[-1],
            "bc",
            (
                Transform(R, Z, two, "qc"),
                Transform(T, Y, compose(Linear(0.1), three), "qc"),
                Transform(R, X, Linear(), "q0"),
            ),
        )
    )
    segs.append("bc")
    markers = tuple(Marker(f"m{s}", s, (0.05, -0.02 * k, 0.03)) for k, s in enumerate(segs[1:]))
    return Model(
        "every_function",
        tuple(Segment(s) for s in segs),
        order_joints(joints, "ground"),
        tuple(coords),
        markers,
    ).check()


def _same_fk(a: Model, b: Model, q, renamed=None) -> float:
    """Max marker difference of ``a`` and ``b`` (read back; ``renamed`` by the writer)."""
    back = {v: k for k, v in (renamed or {}).items()}
    ix = b.coordinate_index
    qb = q[:, [a.coordinate_index[back.get(c.name, c.name)] for c in b.coordinates]]
    xa = fk(a, torch.as_tensor(q)).markers.numpy()
    xb = fk(b, torch.as_tensor(qb)).markers.numpy()
    perm = [a.marker_index[back.get(m.name, m.name)] for m in b.markers]
    assert len(ix) == len(a.coordinates)
    return float(np.abs(xa[:, perm] - xb).max())


def test_every_function_written_read_back_and_opensim_agrees(tmp_path):
    model = _every_function_model()
    r = write_osim(model, tmp_path / "every.osim")
    root = ET.parse(r.path).getroot()
    tags = {el.tag for el in root.iter()}
    for tag in (
        "SimmSpline",
        "PiecewiseLinearFunction",
        "PiecewiseConstantFunction",
        "PolynomialFunction",
        "StepFunction",
        "Sine",
        "GCVSpline",
        "MultiplierFunction",
        "ExpressionBasedFunction",
        "CoordinateCouplerConstraint",
    ):
        assert tag in tags, tag
    # qc is held by a placeholder axis; the 3-stage chain adds two dependents
    assert {d for d, c in r.dependent.items() if c == "qc"} == {"jc_qc_r1_1", "jc_2_qc_t1_1", "jc_2_qc_t1_2"}
    q = np.vstack([[[c.default for c in model.coordinates]], _poses(model, 6, 11) * 1.6])
    err = _check(model, r, q)
    print(f"\nevery function written: max |OpenSim - ours| = {err:.1e} m")
    assert err <= TOL
    back = load_osim(r.path)
    assert [c.name for c in back.coordinates] == [c.name for c in model.coordinates]
    assert not back.metadata["warnings"]
    assert set(back.metadata["coupled_coordinates"]) == set(r.dependent)
    assert _same_fk(model, back, q) <= 1e-12


def test_distributed_joint_couplers_read_back(tmp_path):
    """The writer's identity couplers (a coordinate driving several written joints)."""
    from tests.model.test_osim_writer import _split_model

    model = _split_model()
    r = write_osim(model, tmp_path / "split.osim", active=np.ones(len(model.coordinates), bool))
    back = load_osim(r.path)
    assert sorted(c.name for c in back.coordinates) == sorted(c.name for c in model.coordinates)
    assert not back.metadata["warnings"]
    q = _poses(model, 5, 3)
    assert _same_fk(model, back, q, r.renamed) <= 1e-12


def test_rajagopal_written_and_read_back(shared_data, tmp_path):
    src = load_osim(shared_data / "opensim/rajagopal/Rajagopal2016.osim")
    r = write_osim(src, tmp_path / "raj.osim")
    back = load_osim(r.path)
    assert [c.name for c in back.coordinates] == [c.name for c in src.coordinates]
    q = _poses(src, 4, 5)
    assert _same_fk(src, back, q) <= 1e-12
    assert _check(src, r, q) <= TOL


def test_no_free_axis_for_a_coupling_chain_is_an_error(tmp_path):
    chain = Composed((Sine(0.5, 2.0), Expression("x^3"), SPLINE))
    steps = tuple(Transform(R, a, chain, "q") for a in (X, Y, Z)) + tuple(
        Transform(T, a, chain, "q") for a in (X, Y, Z)
    )
    model = Model(
        "full",
        (Segment("ground"), Segment("b")),
        (Joint("j", "ground", "b", steps),),
        (Coordinate("q"),),
        (Marker("m", "b"),),
    ).check()
    with pytest.raises(ModelError, match=r"need a free TransformAxis") as e:
        write_osim(model, tmp_path / "full.osim")
    assert e.value.fix
