"""Our TOML model format: loader (pipeline.model.toml) and writer (pipeline.model.toml_writer)."""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping

import numpy as np
import pytest
import torch

from pipeline.core.errors import ModelError
from pipeline.core.rotations import euler_xyz
from pipeline.model.kinematics import fk
from pipeline.model.loaders import MODELS_DIR, load_model
from pipeline.model.scaling import scaled_model
from pipeline.model.spec import (
    Constant,
    Coordinate,
    Frame,
    Joint,
    Linear,
    Marker,
    Model,
    PiecewiseLinear,
    ScaleGroup,
    Segment,
    Spline,
    Transform,
    order_joints,
)
from pipeline.model.toml import load_toml_model
from pipeline.model.toml_writer import model_to_toml, write_toml_model
from tests.model.random_models import random_model

STEMS = ("full_body", "full_body_3d", "right_arm", "left_arm")


def assert_close(a, b, rtol=1e-12, where="model"):
    """Structural equality with float tolerance (the file holds 15 significant digits)."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            assert_close(getattr(a, f.name), getattr(b, f.name), rtol, f"{where}.{f.name}")
    elif isinstance(a, float) and not isinstance(b, bool):
        assert isinstance(b, (int, float)) and abs(a - b) <= rtol * max(1.0, abs(a)), (where, a, b)
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b), (where, a, b)
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, rtol, f"{where}[{i}]")
    elif isinstance(a, Mapping):
        assert isinstance(b, Mapping) and set(a) == set(b), (where, set(a) ^ set(b))
        for k in a:
            assert_close(a[k], b[k], rtol, f"{where}[{k!r}]")
    else:
        assert a == b, (where, a, b)


def assert_models_close(a: Model, b: Model, rtol=1e-12) -> None:
    assert a.name == b.name
    for attr in ("segments", "coordinates", "markers", "scale_groups"):
        assert_close(getattr(a, attr), getattr(b, attr), rtol, attr)
    assert_close({j.name: j for j in a.joints}, {j.name: j for j in b.joints}, rtol, "joints")
    meta = {"description": "", **a.metadata}  # the loader always sets a description
    assert_close(toml_data(meta), dict(b.metadata), rtol, "metadata")


def toml_data(v):
    """What TOML can hold of a metadata value: no None, lists for tuples."""
    if isinstance(v, Mapping):
        return {k: toml_data(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [toml_data(x) for x in v if x is not None]
    return v


def every_function_model() -> Model:
    """Every function type, on rotations and translations, driven by both coordinate kinds."""
    deg = math.pi / 180
    coords = (
        Coordinate("a", "rotational", 10 * deg, (-90 * deg, 120 * deg), component="pelvis"),
        Coordinate("t", "translational", 0.25, (-1.0, 2.0), clamped=False),
        Coordinate("b", "rotational", 0.0, (-0.5, 0.5), locked=True, requires="RF2M1 & (RF2M2 | RF2M3)"),
        Coordinate("c", "rotational", -0.1, (-1.0, 1.0), component="right_hand"),
    )
    steps = (
        Transform("translation", (1, 0, 0), Linear(), "t"),
        Transform(
            "translation", (0, 2, 0), Spline((0.0, 0.5, 1.0, 1.5, 2.0), (0.0, 0.01, 0.03, 0.02, 0.0)), "a"
        ),
        Transform("translation", (0, 0, 1), PiecewiseLinear((-1.0, 0.0, 1.0), (0.1, 0.0, 0.3)), "t"),
        Transform("rotation", (0, 0, -1), Linear(), "a"),
        Transform("rotation", (1, 1, 0), Linear(0.37, 0.05), "a"),
        Transform("rotation", (0, 1, 0), Spline((-1.0, 1.0), (-0.2, 0.4)), "t"),
        Transform("rotation", (1, 0, 0), Constant(0.2)),
        Transform("translation", (0, 1, 0), Constant(-0.04)),
    )
    joints = [
        Joint("j1", "ground", "s1", steps, Frame.from_xyz_euler((0.1, 0.9, 0), (0.1, -0.2, 0.3))),
        Joint(
            "j2",
            "s1",
            "s2",
            (
                Transform("rotation", (0, 0, 1), Linear(), "b", ("c",)),
                Transform("rotation", (0, 0, 1), PiecewiseLinear((0.0, 1.0), (0.0, 2.0)), "c", ("b", "a")),
            ),
            Frame((0.0, -0.4, 0.05)),
            Frame.from_xyz_euler((0.01, 0, 0), (0, math.pi / 2, 0.4)),
        ),
        Joint("j3", "s1", "s3"),
    ]
    segs = (Segment("ground"), Segment("s1", "G1", "pelvis", 11.5), Segment("s2", "G2"), Segment("s3"))
    markers = (
        Marker("R.Knee", "s1", (0.0, -0.404, 0.05), 2.0, False, "RKneeLat", "lower_body"),
        Marker("C7 Spinous Process", "s2", (0.1, 0.2, -0.3), 0.0, True),
        Marker('odd "name"\t\u00e9', "s3"),
    )
    return Model(
        "every_function",
        segs,
        order_joints(joints, "ground"),
        coords,
        markers,
        (ScaleGroup("G1", (0.1844, 0.0922, 0.256)), ScaleGroup("G2", (0.3, 0.3, 0.3))),
        metadata={
            "description": "all function types",
            "count": 3,
            "ok": True,
            "solver": {"method": "LM", "accuracy": 1e-4, "limits": [1, 2]},
            "warnings": ("w1", "w2"),
        },
    ).check()


# ------------------------------------------------------------------- round trips
@pytest.mark.parametrize("unit", ["deg", "rad"])
def test_round_trip_every_function_type(tmp_path, unit):
    model = every_function_model()
    p = write_toml_model(model, tmp_path / "m.toml", angle_unit=unit)
    back = load_toml_model(p)
    assert back.source == str(p)
    assert_models_close(model, back)
    assert write_toml_model(back, tmp_path / "again.toml", angle_unit=unit).read_text() == p.read_text()
    q = torch.tensor([[0.3, 0.7, 0.1, -0.2], [-1.0, 1.8, -0.4, 0.9]], dtype=torch.float64)
    torch.testing.assert_close(fk(back, q).markers, fk(model, q).markers, atol=1e-12, rtol=0)


def test_round_trip_random_models(tmp_path):
    for seed in range(6):
        model = random_model(seed)
        back = load_toml_model(write_toml_model(model, tmp_path / f"r{seed}.toml"))
        assert_models_close(model, back, rtol=1e-11)


@pytest.mark.parametrize("unit", ["deg", "rad"])
def test_round_trip_opensim_function_types(tmp_path, unit):
    """Polynomial, step, sine, GCVSpline, expression, composed ... survive a TOML round trip
    (in radians unchanged; in degrees through exact unit changes)."""
    for seed in range(6):
        model = random_model(seed, every_function=True)
        back = load_toml_model(write_toml_model(model, tmp_path / f"f{seed}.toml", angle_unit=unit))
        if unit == "rad":
            assert_models_close(model, back, rtol=1e-13)
        q = torch.rand(5, len(model.coordinates), dtype=torch.float64) * 4 - 2
        torch.testing.assert_close(fk(back, q).markers, fk(model, q).markers, atol=1e-9, rtol=0)


@pytest.mark.parametrize("stem", STEMS)
def test_round_trip_builtin_models_reproduces_the_files(tmp_path, stem):
    src = MODELS_DIR / f"{stem}.toml"
    model = load_toml_model(src)
    out = write_toml_model(model, tmp_path / src.name)
    assert out.read_text() == src.read_text()
    assert_models_close(model, load_toml_model(out))


def test_round_trip_jnt_osim_and_scaled_models(tmp_path, shared_data, shared_reference):
    for src in (
        shared_reference / "simm" / "mocap.jnt",
        shared_data / "opensim" / "gait2392" / "gait2392_simbody.osim",
    ):
        model = load_model(src)
        p = write_toml_model(model, tmp_path / (src.stem + ".toml"))
        back = load_toml_model(p)
        assert_models_close(model, back, rtol=1e-11)
        assert model_to_toml(back) == p.read_text()
    fb = load_model("full_body")
    rng = np.random.default_rng(0)
    scale = rng.uniform(0.8, 1.25, size=(len(fb.segments), 3))
    sm = load_toml_model(write_toml_model(scaled_model(fb, scale), tmp_path / "subject.toml"))
    q = torch.tensor(
        np.array(
            [
                [
                    c.default + 0.2 * rng.normal() if c.kind == "rotational" else c.default
                    for c in fb.coordinates
                ]
            ]
        )
    )
    torch.testing.assert_close(fk(sm, q).markers, fk(fb, q, torch.tensor(scale)).markers, atol=1e-12, rtol=0)


def test_euler_xyz_inverts_frame_rotations():
    rng = np.random.default_rng(1)
    for angles in [*rng.uniform(-3, 3, size=(20, 3)), (0.3, math.pi / 2, 0.2), (1.0, -math.pi / 2, -0.5)]:
        R = np.array(Frame.from_xyz_euler((0, 0, 0), angles).rotation)
        back = np.array(Frame.from_xyz_euler((0, 0, 0), euler_xyz(R)).rotation)
        np.testing.assert_allclose(back, R, atol=1e-12)


def test_writer_metadata_rules(tmp_path, caplog):
    model = every_function_model()
    with caplog.at_level(logging.WARNING, logger="pipeline.model.toml_writer"):
        text = model_to_toml(dataclasses.replace(model, metadata={**model.metadata, "gone": None}))
    assert "gone" not in text and "gone" in caplog.text
    bad = dataclasses.replace(model, metadata={"when": object()})
    with pytest.raises(ModelError) as e:
        write_toml_model(bad, tmp_path / "bad.toml")
    assert "bad.toml" in str(e.value) and "when" in str(e.value)
    assert not (tmp_path / "bad.toml").exists()
    with pytest.raises(ModelError, match="no_such_dir"):
        write_toml_model(model, tmp_path / "no_such_dir" / "m.toml")


# ----------------------------------------------------------------- bad models
GOOD = """
[model]
name = "tiny"
angle_unit = "deg"

[scale_groups.G]
reference_size = [0.1, 0.2, 0.3]

[[segments]]
name = "a"
scale_group = "G"

[[segments]]
name = "b"

[[coordinates]]
name = "q"
range = [-90, 90]

[functions.f]
type = "spline"
x = [0, 45, 90]
y = [0, 0.01, 0.02]

[[joints]]
name = "ja"
parent = "ground"
child = "a"
transforms = [{ type = "rotation", axis = [0, 0, 1], coordinate = "q" }]

[[joints]]
name = "jb"
parent = "a"
child = "b"
transforms = [{ type = "translation", axis = [1, 0, 0], coordinate = "q", function = "f" }]

[[markers]]
name = "m"
segment = "b"
offset = [0, 0.1, 0]
"""

BAD = {
    "unknown top-level key": (GOOD + "\n[extras]\nx = 1\n", "unknown key"),
    "unknown model key": (
        GOOD.replace('angle_unit = "deg"', 'angle_unit = "deg"\nunits = "m"'),
        "unknown key",
    ),
    "unknown segment key": (GOOD.replace('name = "b"\n', 'name = "b"\ncolour = "red"\n', 1), "unknown key"),
    "unknown coordinate key": (
        GOOD.replace("range = [-90, 90]", "range = [-90, 90]\nspeed = 1"),
        "unknown key",
    ),
    "unknown transform key": (
        GOOD.replace('coordinate = "q" }', 'coordinate = "q", scale = 2 }', 1),
        "unknown key",
    ),
    "unknown marker key": (GOOD + "visible = true\n", "unknown key"),
    "unknown function key": (GOOD.replace('type = "spline"', 'type = "spline"\nknots = 3'), "unknown key"),
    "unknown frame key": (
        GOOD.replace('child = "b"', 'child = "b"\nparent_frame = { shift = [0, 0, 0] }'),
        "unknown key",
    ),
    "joint with unknown parent segment": (GOOD.replace('parent = "a"', 'parent = "nowhere"'), "nowhere"),
    "joint with unknown child segment": (GOOD.replace('child = "b"', 'child = "c"'), "'c'"),
    "marker on unknown segment": (GOOD.replace('segment = "b"', 'segment = "elsewhere"'), "elsewhere"),
    "unknown scale group": (GOOD.replace('scale_group = "G"', 'scale_group = "H"'), "'H'"),
    "cycle": (GOOD.replace('parent = "ground"\nchild = "a"', 'parent = "b"\nchild = "a"'), "cycle"),
    "function of a missing coordinate": (
        GOOD.replace('coordinate = "q", function', 'coordinate = "p", function'),
        "'p'",
    ),
    "fallback to a missing coordinate": (
        GOOD.replace('coordinate = "q" }', 'coordinate = "q", fallbacks = ["z"] }', 1),
        "'z'",
    ),
    "undefined named function": (GOOD.replace('function = "f"', 'function = "g"'), "'g'"),
    "malformed number (TOML)": (GOOD.replace("0.01", "0.0.1"), "invalid TOML"),
    "string instead of number": (GOOD.replace("offset = [0, 0.1, 0]", 'offset = [0, "0.1", 0]'), "number"),
    "boolean instead of number": (
        GOOD.replace("reference_size = [0.1, 0.2, 0.3]", "reference_size = [0.1, true, 0.3]"),
        "number",
    ),
    "vector of the wrong length": (GOOD.replace("offset = [0, 0.1, 0]", "offset = [0, 0.1]"), "3 numbers"),
    "bad angle unit": (GOOD.replace('angle_unit = "deg"', 'angle_unit = "grad"'), "angle_unit"),
    "spline x not increasing": (GOOD.replace("x = [0, 45, 90]", "x = [0, 90, 45]"), "increasing"),
    "zero axis": (GOOD.replace("axis = [0, 0, 1]", "axis = [0, 0, 0]"), "axis"),
    "value and coordinate": (
        GOOD.replace('coordinate = "q" }', 'coordinate = "q", value = 3 }', 1),
        "not both",
    ),
    "missing marker segment": (GOOD.replace('segment = "b"\n', ""), "missing key"),
    "non-positive reference size": (GOOD.replace("[0.1, 0.2, 0.3]", "[0.1, 0.0, 0.3]"), "> 0"),
    "duplicate segment": (GOOD.replace('name = "b"\n', 'name = "a"\n', 1), "duplicate"),
}


def test_good_file_loads(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(GOOD)
    m = load_toml_model(p)
    assert [s.name for s in m.segments] == ["ground", "a", "b"]
    assert m.coordinate("q").range == pytest.approx((-math.pi / 2, math.pi / 2))
    fn = m.joints[1].transforms[0].function
    assert isinstance(fn, Spline) and fn.x == pytest.approx((0, math.pi / 4, math.pi / 2))
    assert load_model(p).name == "tiny"


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_model_raises_model_error_naming_the_file(tmp_path, case):
    text, fragment = BAD[case]
    p = tmp_path / "broken_model.toml"
    p.write_text(text)
    with pytest.raises(ModelError) as e:
        load_toml_model(p)
    msg = str(e.value)
    assert e.value.path == str(p) and str(p) in msg, msg
    assert fragment in msg, msg


def test_unreadable_model_file(tmp_path):
    with pytest.raises(ModelError) as e:
        load_toml_model(tmp_path / "absent.toml")
    assert "absent.toml" in str(e.value)
    with pytest.raises(ModelError, match="no built-in model"):
        load_model("no_such_builtin")
