"""Every OpenSim Function type in a SpatialTransform / coupler: our FK == OpenSim 4.6.

Each model is built here with OpenSim's Python API (written from a temporary directory),
read with ``load_osim`` and compared with OpenSim's marker and body positions at
coordinate values well outside the knot ranges.  ``MAX_ERR`` collects the measured
differences per type (printed by ``pytest -s``; docs/osim.md quotes them).
"""

from __future__ import annotations

import math
import re

import numpy as np
import opensim as osm
import pytest
import torch

from pipeline.core.errors import ModelError
from pipeline.model.functions import compose, evaluate
from pipeline.model.kinematics import fk, marker_jacobian
from pipeline.model.osim import load_osim
from pipeline.model.scaling import scaled_model
from pipeline.model.spec import (
    Composed,
    Constant,
    Expression,
    GCVSpline,
    Linear,
    PiecewiseConstant,
    Polynomial,
    Sine,
    Spline,
    Step,
    scale_function,
)
from tests.model.random_models import random_model
from tests.opensim_util import OsimOracle, working_dir

UM = 1e-6
MAX_ERR: dict[str, float] = {}
KX = (-1.2, -0.7, -0.1, 0.35, 0.8, 1.2)  # knots; poses go to +-3 (far outside)
KY = (0.3, -0.2, 0.45, 0.1, -0.35, 0.2)
GX = (-1.2, -0.9, -0.5, -0.1, 0.2, 0.45, 0.7, 1.0, 1.2)  # a heptic GCVSpline needs >= 8
GY = (0.3, -0.1, -0.2, 0.45, 0.3, 0.1, -0.35, -0.1, 0.2)


def _xy(fn):
    for x, y in zip(KX, KY):
        fn.addPoint(x, y)
    return fn


def _vector(values):
    v = osm.Vector(len(values), 0.0)
    for i, c in enumerate(values):
        v.set(i, float(c))
    return v


def _gcv(degree, ev):
    g = osm.GCVSpline()
    for x, y in zip(GX, GY):
        g.addPoint(x, y)
    g.setDegree(degree)
    g = g.clone()
    osm.PropertyHelper.setValueDouble(ev, g.updPropertyByName("error_variance"))
    for prop, value in (("weights", 1.0), ("coefficients", 0.0)):  # addPoint leaves them unset:
        for i in range(len(GX)):  # OpenSim would print garbage it cannot read back
            osm.PropertyHelper.setValueDouble(value, g.updPropertyByName(prop), i)
    return g.clone()


def _sine(a, w, p, off):
    s = osm.Sine(a, w, p)
    osm.PropertyHelper.setValueDouble(off, s.updPropertyByName("offset"))
    return s


def _expr(text):
    e = osm.ExpressionBasedFunction()
    e.setExpression(text)
    e.append_variables("x")
    return e


def _multiplier(inner, scale):
    m = osm.MultiplierFunction()
    m.setScale(scale)
    c = inner.clone()
    c.thisown = False  # the MultiplierFunction owns it
    m.setFunction(c)
    return m


# name -> (factory of a fresh OpenSim function, file-text edit applied after printing)
FUNCTIONS = {
    "Constant": (lambda: osm.Constant(0.4), None),
    "LinearFunction": (lambda: osm.LinearFunction(0.8, -0.3), None),
    "PolynomialFunction (degree 2)": (lambda: osm.PolynomialFunction(_vector([0.3, -0.5, 0.2])), None),
    "PolynomialFunction (degree 5)": (
        lambda: osm.PolynomialFunction(_vector([0.01, -0.02, 0.05, 0.2, -0.6, 0.1])),
        None,
    ),
    "SimmSpline": (lambda: _xy(osm.SimmSpline()), None),
    "NaturalCubicSpline": (lambda: _xy(osm.SimmSpline()), ("SimmSpline", "NaturalCubicSpline")),
    "natCubicSpline": (lambda: _xy(osm.SimmSpline()), ("SimmSpline", "natCubicSpline")),
    "PiecewiseLinearFunction": (lambda: _xy(osm.PiecewiseLinearFunction()), None),
    "PiecewiseConstantFunction": (lambda: _xy(osm.PiecewiseConstantFunction()), None),
    "StepFunction": (lambda: osm.StepFunction(-0.4, 0.9, 0.25, -0.6), None),
    "StepFunction (reversed)": (lambda: osm.StepFunction(0.9, -0.4, 0.25, -0.6), None),
    "Sine": (lambda: _sine(0.5, 2.3, 0.4, 0.1), None),
    "GCVSpline (degree 1)": (lambda: _gcv(1, 0.0), None),
    "GCVSpline (degree 3)": (lambda: _gcv(3, 0.0), None),
    "GCVSpline (degree 5)": (lambda: _gcv(5, 0.0), None),
    "GCVSpline (degree 7)": (lambda: _gcv(7, 0.0), None),
    "GCVSpline (degree 5, error variance 0.002)": (lambda: _gcv(5, 0.002), None),
    "GCVSpline (degree 3, GCV)": (lambda: _gcv(3, -1.0), None),
    "ExpressionBasedFunction": (lambda: _expr("0.3*x^2-sin(2*x)+exp(-x^2)/4"), None),
    "MultiplierFunction (SimmSpline)": (lambda: _multiplier(_xy(osm.SimmSpline()), 1.7), None),
    "MultiplierFunction (GCVSpline)": (lambda: _multiplier(_gcv(5, 0.002), -0.6), None),
    "MultiplierFunction (Sine)": (lambda: _multiplier(_sine(0.5, 2.3, 0.4, 0.1), 0.8), None),
    "MultiplierFunction (StepFunction)": (
        lambda: _multiplier(osm.StepFunction(-0.4, 0.9, 0.25, -0.6), 2.0),
        None,
    ),
    "MultiplierFunction (PolynomialFunction)": (
        lambda: _multiplier(osm.PolynomialFunction(_vector([0.3, -0.5, 0.2])), -1.3),
        None,
    ),
    "MultiplierFunction (ExpressionBasedFunction)": (lambda: _multiplier(_expr("x^3/5-x"), 0.5), None),
}


def _chain_model(factory, path, n=3, seed=0):
    """n bodies; body k: CustomJoint rotation1 = f(c_k) (oblique axis), rotation2 = e_k,
    translation1 = f(c_k) (scaled 0.2 by a Multiplier of the axis), translation2 = e_k."""
    rng = np.random.default_rng(seed)
    m = osm.Model()
    m.setName(path.stem)
    prev = m.getGround()
    v = lambda s=0.3: osm.Vec3(*rng.uniform(-s, s, 3))  # noqa: E731
    for k in range(n):
        b = osm.Body(f"b{k}", 1.0, osm.Vec3(0), osm.Inertia(1, 1, 1))
        m.addBody(b)
        st = osm.SpatialTransform()
        for slot, cname, fn in (
            (0, f"c{k}", factory()),
            (1, f"e{k}", None),
            (3, f"c{k}", factory()),
            (4, f"e{k}", None),
        ):
            names = osm.ArrayStr()
            names.append(cname)
            ax = st.updTransformAxis(slot)
            ax.setCoordinateNames(names)
            ax.set_function(fn if fn is not None else osm.LinearFunction(1, 0))
        st.updTransformAxis(0).setAxis(osm.Vec3(0.3, 0.4, 0.866))
        st.updTransformAxis(3).setAxis(osm.Vec3(0.6, 0.0, 0.8))
        j = osm.CustomJoint(f"j{k}", prev, v(), v(1.0), b, v(), v(1.0), st)
        m.addJoint(j)
        for i in range(2):
            m.addMarker(osm.Marker(f"m{k}_{i}", b, v()))
        prev = b
    with working_dir(path.parent):
        m.finalizeConnections()
        m.printToXML(str(path))
    return path


def _max_error(path, model, q, tmp):
    oracle = OsimOracle(path, tmp)
    names = [c.name for c in model.coordinates]
    full = np.array([oracle.pose(dict(zip(names, row))) for row in q])
    theirs = oracle.markers(oracle.coordinate_names, full)
    perm = [model.marker_index[n] for n in oracle.marker_names]
    ours = fk(model, torch.as_tensor(q)).markers.numpy()[:, perm]
    bod = oracle.bodies(oracle.coordinate_names, full)
    idx = [model.segment_index[b] for b in oracle.body_names]
    seg = fk(model, torch.as_tensor(q)).segments.numpy()[:, idx]
    return max(float(np.abs(ours - theirs).max()), float(np.abs(seg - bod).max()))


def _poses(model, n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-3.0, 3.0, (n, len(model.coordinates)))
    q[:, : min(3, q.shape[1])] = np.linspace(-3.0, 3.0, n)[:, None]  # sweep across every knot
    return q


@pytest.mark.parametrize("name", list(FUNCTIONS))
def test_function_type_fk_equals_opensim(name, tmp_path):
    factory, edit = FUNCTIONS[name]
    path = _chain_model(factory, tmp_path / "chain.osim")
    if edit is not None:
        text = path.read_text()
        assert f"<{edit[0]}" in text
        path.write_text(text.replace(f"<{edit[0]}", f"<{edit[1]}").replace(f"</{edit[0]}>", f"</{edit[1]}>"))
    model = load_osim(path)
    assert len(model.coordinates) == 6
    q = _poses(model, 41, 1)
    err = _max_error(path, model, q, tmp_path)
    MAX_ERR[name] = err
    print(f"\n{name}: max |ours - OpenSim| = {err:.1e} m")
    assert err <= UM


def test_function_kinds_read_as_expected(tmp_path):
    """The loader maps each element to its spec type (and folds the Multiplier in)."""
    want = {
        "Constant": Constant,
        "PolynomialFunction (degree 5)": Polynomial,
        "natCubicSpline": Spline,
        "PiecewiseConstantFunction": PiecewiseConstant,
        "StepFunction (reversed)": Step,
        "Sine": Sine,
        "GCVSpline (degree 7)": GCVSpline,
        "ExpressionBasedFunction": Expression,
        "MultiplierFunction (GCVSpline)": GCVSpline,
        "MultiplierFunction (ExpressionBasedFunction)": Composed,
    }
    for name, cls in want.items():
        factory, edit = FUNCTIONS[name]
        path = _chain_model(factory, tmp_path / f"k{len(name)}.osim")
        if edit is not None:
            path.write_text(path.read_text().replace(edit[0], edit[1]))
        f = load_osim(path).joints[0].transforms[0].function
        assert isinstance(f, cls), (name, f)
    g = load_osim(_chain_model(FUNCTIONS["MultiplierFunction (GCVSpline)"][0], tmp_path / "m.osim"))
    f = g.joints[0].transforms[0].function
    assert f.error_variance == 0.002 and f.y == GY and f.scale == -0.6  # the fit is OpenSim's


def test_jacobian_of_every_function_equals_autograd(tmp_path):
    paths = [
        _chain_model(FUNCTIONS[n][0], tmp_path / f"j{i}.osim", n=2, seed=i) for i, n in enumerate(FUNCTIONS)
    ]
    for path in paths:
        model = load_osim(path)
        q = torch.as_tensor(_poses(model, 5, 2))
        _, J = marker_jacobian(model, q)
        for b in range(q.shape[0]):
            Ja = torch.autograd.functional.jacobian(lambda qq: fk(model, qq[None]).markers[0], q[b])  # noqa: B023
            assert torch.allclose(J[b], Ja, atol=1e-9, rtol=0), (path.name, float((J[b] - Ja).abs().max()))


@pytest.mark.parametrize("seed", range(6))
def test_every_function_random_models_properties(seed):
    """analytic == autograd, batched == looped, float32 ~ float64, baked == runtime scaling."""
    model = random_model(seed, every_function=True)
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(4, len(model.coordinates), generator=g, dtype=torch.float64) * 5 - 2.5
    scale = 0.7 + 0.6 * torch.rand(4, len(model.segments), 3, generator=g, dtype=torch.float64)
    x, J = marker_jacobian(model, q, scale)
    for b in range(q.shape[0]):
        f = lambda qq: fk(model, qq[None], scale[b : b + 1]).markers[0]  # noqa: B023, E731
        assert torch.allclose(J[b], torch.autograd.functional.jacobian(f, q[b]), atol=1e-8, rtol=0)
        one = fk(model, q[b : b + 1], scale[b : b + 1], jacobian=True)
        assert torch.equal(one.markers[0], x[b]) and torch.equal(one.jacobian[0], J[b])
    x32 = fk(model, q.float(), scale.float()).markers
    assert torch.allclose(x32.double(), x, atol=2e-4 * max(1.0, float(x.abs().max())))
    baked = scaled_model(model, scale[0].numpy())
    assert torch.allclose(fk(baked, q[:1]).markers, x[:1], atol=1e-12)


def test_function_semantics_at_the_edges():
    """OpenSim's definitions at and beyond the knots (values from the source code)."""
    pc = PiecewiseConstant((0.0, 1.0, 2.0), (5.0, 6.0, 7.0))
    v, d = evaluate(pc, [-1.0, 0.0, 0.5, 1.5, 2.0, 9.0])
    assert v.tolist() == [5.0, 5.0, 5.0, 6.0, 7.0, 7.0] and not d.any()
    st = Step(0.0, 2.0, 1.0, 3.0)
    v, d = evaluate(st, [-1.0, 0.0, 1.0, 2.0, 5.0])
    assert v.tolist() == pytest.approx([1.0, 1.0, 2.0, 3.0, 3.0]) and d[2] == pytest.approx(
        30 * 0.5**4 * 2.0 / 2.0
    )  # 30 t^2 (1-t)^2 dy/h
    sp = Spline((0.0, 1.0, 2.0, 4.0), (0.0, 1.0, 0.0, 2.0))
    (v0, v1), (d0, d1) = evaluate(sp, [4.0, 5.0])
    assert v0 == 2.0 and v1 == pytest.approx(2.0 + d0) and d1 == d0  # linear beyond the last knot
    p = Polynomial((2.0, -1.0, 0.5))  # 2x^2 - x + 0.5, highest power first
    v, d = evaluate(p, [3.0])
    assert v[0] == 15.5 and d[0] == 11.0
    s = Sine(2.0, 3.0, 0.5, 0.25)
    v, d = evaluate(s, [0.7])
    assert v[0] == pytest.approx(2 * math.sin(2.6) + 0.25) and d[0] == pytest.approx(6 * math.cos(2.6))
    e = Expression("-x^2+2^-x; unused = 3")
    v, d = evaluate(e, [1.5])
    assert v[0] == pytest.approx(-2.25 + 2**-1.5) and d[0] == pytest.approx(-3.0 - math.log(2) * 2**-1.5)


def test_scale_and_compose_are_exact():
    rng = np.random.default_rng(3)
    x = np.linspace(-4, 4, 97)
    fs = [
        Spline(KX, KY),
        PiecewiseConstant(KX, KY),
        Polynomial((0.1, -0.3, 0.2, 0.5)),
        Step(0.9, -0.4, 0.2, -0.1),
        Sine(0.4, 1.7, 0.3, 0.05),
        GCVSpline(5, KX, KY, 0.002),
        GCVSpline(3, KX, KY, -1.0),
        Expression("x^3/5-x"),
    ]
    for f in fs:
        for sx, sy in ((2.0, 1.0), (0.5, -1.5), (math.pi / 180, math.pi / 180)):
            g = scale_function(f, x=sx, y=sy)
            assert np.allclose(evaluate(g, x * sx)[0], sy * evaluate(f, x)[0], atol=1e-9, rtol=1e-9), (
                f,
                sx,
                sy,
            )
        inner = fs[int(rng.integers(0, len(fs)))]
        for outer in (Linear(1.3, 0.2), Linear(0.7), f):
            h = compose(outer, inner)
            assert np.allclose(evaluate(h, x)[0], evaluate(outer, evaluate(inner, x)[0])[0], atol=1e-9)
        assert compose(f, Linear()) is f and compose(Linear(), f) is f
        assert isinstance(compose(f, Constant(0.3)), Constant)


# --------------------------------------------------------------------------- couplers
def _coupled_model(path, coupler_functions, *, extra=()):
    """Knee-like chain: j0 rotation = c0; j1 (child) driven by dependents d_i through
    SimmSplines, d_i = scale_i * g_i(c0) by CoordinateCouplerConstraints; ``extra`` adds
    (constraint factory) items."""
    rng = np.random.default_rng(5)
    m = osm.Model()
    m.setName("coupled")
    v = lambda s=0.3: osm.Vec3(*rng.uniform(-s, s, 3))  # noqa: E731
    b0 = osm.Body("thigh", 1.0, osm.Vec3(0), osm.Inertia(1, 1, 1))
    b1 = osm.Body("patella", 1.0, osm.Vec3(0), osm.Inertia(1, 1, 1))
    m.addBody(b0)
    m.addBody(b1)
    m.addJoint(osm.PinJoint("hip", m.getGround(), v(), v(1), b0, v(), v(1)))
    st = osm.SpatialTransform()
    deps = [f"d{i}" for i in range(len(coupler_functions))]
    for slot, cname in zip((0, 3, 4, 1), deps + ["free"]):
        names = osm.ArrayStr()
        names.append(cname)
        ax = st.updTransformAxis(slot)
        ax.setCoordinateNames(names)
        ax.set_function(_xy(osm.SimmSpline()) if cname != "free" else osm.LinearFunction(1, 0))
    m.addJoint(osm.CustomJoint("pf", b0, v(), v(1), b1, v(), v(1), st))
    for i in range(2):
        m.addMarker(osm.Marker(f"m{i}", b1, v()))
    m.addMarker(osm.Marker("mt", b0, v()))
    for i, (ind, fn, scale) in enumerate(coupler_functions):
        cc = osm.CoordinateCouplerConstraint()
        cc.setName(f"d{i}_con")
        names = osm.ArrayStr()
        for n in ind.split():
            names.append(n)
        cc.setIndependentCoordinateNames(names)
        cc.setDependentCoordinateName(deps[i])
        cc.setFunction(fn)
        osm.PropertyHelper.setValueDouble(scale, cc.updPropertyByName("scale_factor"))
        m.addConstraint(cc)
    for make in extra:
        m.addConstraint(make(m))
    with working_dir(path.parent):
        m.finalizeConnections()
        m.printToXML(str(path))
    return path


def test_couplers_read_as_coupled_coordinates(tmp_path):
    """Rajagopal-style identity, a scaled spline, a chain (d2 = f(d1)), a Sine coupler."""
    hip = "hip_coord_0"
    path = _coupled_model(
        tmp_path / "c.osim",
        [
            (hip, osm.LinearFunction(1, 0), 1.0),
            (hip, _xy(osm.SimmSpline()), -1.4),
            ("d1", _sine(0.5, 2.0, 0.1, 0.0), 1.0),
        ],
    )
    model = load_osim(path)
    names = [c.name for c in model.coordinates]
    assert names == [hip, "free"]  # the dependents are no IK unknowns
    steps = {t.coordinate for j in model.joints for t in j.transforms}
    assert steps == {hip, "free"}
    assert model.metadata["coupled_coordinates"]["d2"] == {"independent": hip, "constraint": "d2_con"}
    assert not model.metadata["warnings"]
    chain = next(j for j in model.joints if j.name == "pf").transforms
    assert any(isinstance(t.function, Composed) for t in chain)  # spline o sine o spline
    q = np.stack([np.linspace(-3, 3, 31), np.linspace(1, -1, 31)], 1)
    err = _max_error(path, model, q, tmp_path)
    MAX_ERR["CoordinateCouplerConstraint"] = err
    print(f"\nCoordinateCouplerConstraint: max |ours - OpenSim| = {err:.1e} m")
    assert err <= UM
    _, J = marker_jacobian(model, torch.as_tensor(q[:3]))
    for b in range(3):
        qb = torch.as_tensor(q[b])
        Ja = torch.autograd.functional.jacobian(lambda qq: fk(model, qq[None]).markers[0], qb)  # noqa: B023
        assert torch.allclose(J[b], Ja, atol=1e-9, rtol=0)


def test_other_constraints_in_one_warning(tmp_path):
    """Several independents, a WeldConstraint and a PointOnLineConstraint: one warning
    that lists them (with lines) and says what was done; their coordinates stay free."""

    def weld(m):
        z = osm.Vec3(0)
        return osm.WeldConstraint("weld_it", m.getBodySet().get("thigh"), z, z, m.getGround(), z, z)

    def point_on_line(m):
        c = osm.PointOnLineConstraint()
        c.setName("on_line")
        c.setLineBodyByName("/bodyset/thigh")
        c.setFollowerBodyByName("/bodyset/patella")
        return c

    mv = osm.MultivariatePolynomialFunction()
    mv.setDimension(2)
    mv.setOrder(1)
    mv.setCoefficients(_vector([0.1, 0.5, -0.3]))
    path = _coupled_model(
        tmp_path / "w.osim",
        [("hip_coord_0", osm.LinearFunction(1, 0), 1.0), ("hip_coord_0 free", mv, 1.0)],
        extra=(weld, point_on_line),
    )
    model = load_osim(path)
    (w,) = model.metadata["warnings"]
    assert "3 constraint(s) not enforced" in w
    for bit in (
        "CoordinateCouplerConstraint 'd1_con'",
        "2 independent coordinates ['hip_coord_0', 'free']",
        "'d1' is solved as a free coordinate",
        "WeldConstraint 'weld_it'",
        "PointOnLineConstraint 'on_line'",
        "1 coupler(s) of one coordinate are read as coupled coordinates",
    ):
        assert bit in w, (bit, w)
    text = path.read_text()
    assert f"(line {text[: text.index('<WeldConstraint')].count(chr(10)) + 1})" in w
    assert [c.name for c in model.coordinates] == ["hip_coord_0", "d1", "free"]


def test_disabled_coupler_is_ignored_like_opensim(tmp_path):
    path = _coupled_model(tmp_path / "off.osim", [("hip_coord_0", osm.LinearFunction(2, 0), 1.0)])
    _edit(
        path,
        '<CoordinateCouplerConstraint name="d0_con">',
        '<CoordinateCouplerConstraint name="d0_con"><isEnforced>false</isEnforced>',
    )
    model = load_osim(path)
    assert [c.name for c in model.coordinates] == ["hip_coord_0", "d0", "free"]
    assert not model.metadata["warnings"]


def _line_of(text: str, needle: str) -> int:
    return text[: text.index(needle)].count("\n") + 1


def _retag(text: str, nth: int, tag: str, body_prefix: str = "") -> str:
    """Rename the nth <SimmSpline ...>...</SimmSpline> element to ``tag``."""
    spans = list(re.finditer(r"<SimmSpline( name=\"function\")?>(.*?)</SimmSpline>", text, flags=re.S))
    mt = spans[nth]
    new = f"<{tag}{mt.group(1) or ''}>{body_prefix}{mt.group(2)}</{tag}>"
    return text[: mt.start()] + new + text[mt.end() :]


@pytest.mark.parametrize(
    ("tag", "prefix", "message", "fix"),
    [
        (
            "ActiveForceLengthCurve",
            "",
            r"<ActiveForceLengthCurve> is not supported here: it is a muscle curve",
            None,
        ),
        (
            "StepFunction",
            "",
            r"<StepFunction> with <x>/<y> knots is the OpenSim 1.x/2.x",
            "PiecewiseConstantFunction",
        ),
        ("GCVSpline", "<half_order>0</half_order>", r"<GCVSpline> half_order 0", "half_order"),
        ("FooSpline", "", r"unsupported function type <FooSpline>", "GCVSpline"),
        (
            "ExpressionBasedFunction",
            "<expression>x*y</expression><variables>x y</variables>",
            r"<ExpressionBasedFunction> of 2 variables",
            "one variable",
        ),
        (
            "ExpressionBasedFunction",
            "<expression>floor(x)</expression><variables>x</variables>",
            r"unknown function 'floor'",
            None,
        ),
    ],
)
def test_unsupported_function_names_element_line_and_fix(tmp_path, tag, prefix, message, fix):
    path = _coupled_model(tmp_path / "bad.osim", [("hip_coord_0", osm.LinearFunction(1, 0), 1.0)])
    text = _retag(path.read_text(), 0, tag, prefix)
    path.write_text(text)
    with pytest.raises(ModelError, match=message) as e:
        load_osim(path)
    assert "bad.osim" in str(e.value)
    assert e.value.line == _line_of(text, f"<{tag}")
    if fix:
        assert fix in e.value.fix


def test_bad_knots_and_couplers_name_line_and_fix(tmp_path):
    path = _coupled_model(tmp_path / "k.osim", [("hip_coord_0", osm.LinearFunction(1, 0), 1.0)])
    good = path.read_text()
    text = good.replace("<x>", "<x>3 ", 1)
    path.write_text(text)
    with pytest.raises(ModelError, match=r"7 x but 6 y") as e:
        load_osim(path)
    assert e.value.line == _line_of(text, "<SimmSpline") and "as many x as y" in e.value.fix
    text = good.replace(
        f"<x>{' '.join(repr(v) for v in KX)}", "<x>" + " ".join(repr(v) for v in reversed(KX))
    )
    if text != good:
        path.write_text(text)
        with pytest.raises(ModelError, match=r"strictly increasing"):
            load_osim(path)
    text = good.replace("<dependent_coordinate_name>d0<", "<dependent_coordinate_name>dx<")
    path.write_text(text)
    with pytest.raises(ModelError, match=r"'d0_con': unknown coordinate 'dx'") as e:
        load_osim(path)
    assert e.value.line == _line_of(text, "<CoordinateCouplerConstraint") and e.value.fix


def test_coupler_cycle_and_double_dependent_fail(tmp_path):
    path = _coupled_model(
        tmp_path / "cyc.osim", [("d1", osm.LinearFunction(1, 0), 1.0), ("d0", osm.LinearFunction(1, 0), 1.0)]
    )
    with pytest.raises(ModelError, match=r"cycle"):
        load_osim(path)
    path = _coupled_model(
        tmp_path / "dbl.osim",
        [("hip_coord_0", osm.LinearFunction(1, 0), 1.0), ("hip_coord_0", osm.LinearFunction(1, 0), 1.0)],
    )
    _edit(path, "<dependent_coordinate_name>d1<", "<dependent_coordinate_name>d0<")
    with pytest.raises(ModelError, match=r"already the dependent") as e:
        load_osim(path)
    assert e.value.fix


def _edit(path, old, new, count=1):
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, count))
    return path


def test_legacy_layout_function_spellings(shared_data, tmp_path):
    """A 2.x (20303) model: <function> wrappers with natCubicSpline, NaturalCubicSpline,
    MultiplierFunction and GCVSpline; OpenSim 4.6 reads the same file."""
    src = shared_data / "opensim/reference/core_ik_test/subject01_simbody.osim"
    path = tmp_path / "legacy.osim"
    text = src.read_text()
    spl = list(re.finditer(r"<SimmSpline[^>]*>(.*?)</SimmSpline>", text, flags=re.S))
    assert len(spl) >= 4
    repl = [
        lambda body: f"<natCubicSpline>{body}</natCubicSpline>",
        lambda body: f"<NaturalCubicSpline>{body}</NaturalCubicSpline>",
        lambda body: (
            "<MultiplierFunction><function><SimmSpline>"
            + body
            + "</SimmSpline></function><scale>1.3</scale></MultiplierFunction>"
        ),
        lambda body: (
            f"<GCVSpline><half_order>2</half_order><error_variance>0</error_variance>{body}</GCVSpline>"
        ),
    ]
    out, last = [], 0
    for mt, r in zip(spl, repl):
        out += [text[last : mt.start()], r(mt.group(1))]
        last = mt.end()
    path.write_text("".join(out) + text[last:])
    model = load_osim(path)
    q = np.array([[c.default for c in model.coordinates]] * 9)
    knee = [i for i, c in enumerate(model.coordinates) if "knee" in c.name]
    q[:, knee] = np.linspace(-2.5, 0.6, 9)[:, None]
    err = _max_error(path, model, q, tmp_path)
    MAX_ERR["2.x spellings"] = err
    print(f"\n2.x spellings: max |ours - OpenSim| = {err:.1e} m")
    assert err <= UM


def test_coupled_translation_scales_like_opensim(tmp_path):
    """A translational dependent coupled to another coordinate: OpenSim's ScaleTool scales the
    coupler (CoordinateCouplerConstraint::scale), so the step must scale with the parent."""
    rng = np.random.default_rng(9)
    m = osm.Model()
    v = lambda s=0.3: osm.Vec3(*rng.uniform(-s, s, 3))  # noqa: E731
    b0 = osm.Body("thigh", 1.0, osm.Vec3(0), osm.Inertia(1, 1, 1))
    b1 = osm.Body("patella", 1.0, osm.Vec3(0), osm.Inertia(1, 1, 1))
    m.addBody(b0)
    m.addBody(b1)
    m.addJoint(osm.SliderJoint("slide", m.getGround(), v(), v(1), b0, v(), v(1)))
    m.addJoint(osm.SliderJoint("pf", b0, v(), v(1), b1, v(), v(1)))
    for b in (b0, b1):
        m.addMarker(osm.Marker(f"m_{b.getName()}", b, v()))
    cc = osm.CoordinateCouplerConstraint()
    cc.setName("pf_con")
    names = osm.ArrayStr()
    names.append("slide_coord_0")
    cc.setIndependentCoordinateNames(names)
    cc.setDependentCoordinateName("pf_coord_0")
    cc.setFunction(osm.LinearFunction(1, 0))
    m.addConstraint(cc)
    path = tmp_path / "slide.osim"
    with working_dir(tmp_path):
        m.finalizeConnections()
        m.printToXML(str(path))
    model = load_osim(path)
    assert [c.name for c in model.coordinates] == ["slide_coord_0"]
    factors = {"thigh": 1.3, "patella": 0.8}
    scaled = tmp_path / "slide_scaled.osim"
    with working_dir(tmp_path):
        om = osm.Model(str(path))
        s = om.initSystem()
        ss = osm.ScaleSet()
        for body, k in factors.items():
            sc = osm.Scale()
            sc.setSegmentName(body)
            sc.setScaleFactors(osm.Vec3(k))
            sc.setApply(True)
            ss.cloneAndAppend(sc)
        om.scale(s, ss, True)
        om.printToXML(str(scaled))
    scale = np.ones((len(model.segments), 3))
    for body, k in factors.items():
        scale[model.segment_index[body]] = k
    oracle = OsimOracle(scaled, tmp_path)
    q = np.linspace(-0.4, 0.5, 7)[:, None]
    full = np.array([oracle.pose({"slide_coord_0": float(x)}) for x in q[:, 0]])
    theirs = oracle.markers(oracle.coordinate_names, full)
    ours = fk(model, torch.as_tensor(q), torch.as_tensor(scale)).markers.numpy()
    perm = [model.marker_index[n] for n in oracle.marker_names]
    assert np.abs(ours[:, perm] - theirs).max() <= 1e-9
