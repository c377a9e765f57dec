"""OpenSim .osim loader: every shared model, marker sets, OpenSim's own view, bad files."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from pipeline.core.errors import ModelError
from pipeline.model.functions import evaluate
from pipeline.model.loaders import load_model
from pipeline.model.osim import attach_marker_set, load_marker_set, load_osim
from pipeline.model.spec import Linear, Spline
from tests.opensim_util import OsimOracle

S01 = "opensim/reference/gait2392_pipeline/OutputReference/subject01_simbody.osim"
IK01 = "opensim/reference/core_ik_test/subject01_simbody.osim"
STD01 = "opensim/reference/core_scale_test/std_subject01_simbody.osim"
G2354_20302 = "opensim/reference/core_scale_test/gait2354_simbody.osim"
G2392 = "opensim/gait2392/gait2392_simbody.osim"
G2354 = "opensim/gait2392/gait2354_simbody.osim"
MARKERSET_2392 = "opensim/gait2392/gait2392_Scale_MarkerSet.xml"

# FORMATS.md §5.1 / MANIFEST.md: version, markers; every model: 12 bodies + ground,
# 12 CustomJoints, 23 coordinates
MODELS = {
    S01: (40000, 39),
    IK01: (20303, 39),
    STD01: (30000, 39),
    G2354_20302: (20302, 0),
    G2392: (40000, 0),
    G2354: (40000, 0),
}


@pytest.fixture(scope="module")
def models(shared_data):
    return {k: load_osim(shared_data / k) for k in MODELS}


@pytest.mark.parametrize("rel", sorted(MODELS))
def test_shared_models_counts(models, rel):
    m = models[rel]
    version, n_markers = MODELS[rel]
    assert m.metadata["document_version"] == version
    assert len(m.segments) == 13 and m.segments[0].name == "ground"
    assert len(m.joints) == 12 and len(m.coordinates) == 23
    assert len(m.markers) == n_markers
    assert m.metadata["warnings"] == ()
    assert {c.name for c in m.coordinates if c.kind == "translational"} == {
        "pelvis_tx",
        "pelvis_ty",
        "pelvis_tz",
    }
    # FORMATS.md §5.1: std_subject01 has all 23 clamped, the others none; nothing locked
    assert sum(c.clamped for c in m.coordinates) == (23 if rel in (STD01, G2354_20302) else 0)
    assert not any(c.locked for c in m.coordinates)
    # every axis is a unit vector (placeholder axes such as subtalar rotation3 are dropped)
    for j in m.joints:
        for t in j.transforms:
            assert math.isclose(np.linalg.norm(t.axis), 1.0, abs_tol=1e-15)


def _xml_joint(path, name):
    root = ET.parse(path).getroot()
    return next(e for e in root.iter() if e.get("name") == name and e.tag.endswith("Joint"))


def test_knee_spline_is_file_knots_times_multiplier(models, shared_data):
    """subject01 knee translation1 = 1.14724 * SimmSpline(x, y) as written in the file."""
    jel = _xml_joint(shared_data / S01, "knee_r")
    ta = next(t for t in jel.iter("TransformAxis") if t.get("name") == "translation1")
    x = [float(v) for v in ta.find(".//SimmSpline/x").text.split()]
    y = [float(v) for v in ta.find(".//SimmSpline/y").text.split()]
    s = float(ta.find(".//MultiplierFunction/scale").text)
    assert s == 1.14724
    knee = next(j for j in models[S01].joints if j.name == "knee_r")
    tx = knee.transforms[0]
    assert (tx.kind, tx.coordinate, tx.axis) == ("translation", "knee_angle_r", (1.0, 0.0, 0.0))
    assert isinstance(tx.function, Spline) and tx.function.x == tuple(x)
    np.testing.assert_allclose(evaluate(tx.function, x)[0], np.array(y) * s, atol=1e-15)
    # the step order is [t1, t2, r1] (rotation2/3 are Constant-0 placeholders)
    assert [(t.kind, t.coordinate) for t in knee.transforms] == [
        ("translation", "knee_angle_r"),
        ("translation", "knee_angle_r"),
        ("rotation", "knee_angle_r"),
    ]
    assert knee.transforms[2].function == Linear(1.0, 0.0)


def test_natural_cubic_spline_equals_simm_spline(models, shared_data):
    """20302 gait2354 writes NaturalCubicSpline; the 4.0 copy of the same model SimmSpline."""
    old = next(j for j in models[G2354_20302].joints if j.name == "knee_r").transforms[1]
    new = next(j for j in models[G2354].joints if j.name == "knee_r").transforms[1]
    assert "NaturalCubicSpline" in (shared_data / G2354_20302).read_text()
    assert isinstance(old.function, Spline) and isinstance(new.function, Spline)
    xs = np.linspace(-2.5, 0.5, 31)  # includes linear extrapolation beyond the knots
    np.testing.assert_allclose(
        evaluate(old.function, xs)[0], evaluate(new.function, xs)[0], atol=1e-6
    )  # the two files round the knots differently


def test_offset_frames_are_resolved_per_joint(models, shared_data):
    """Two different 'pelvis_offset' frames exist (ground_pelvis and hip_r)."""
    hip = next(j for j in models[S01].joints if j.name == "hip_r")
    gp = next(j for j in models[S01].joints if j.name == "ground_pelvis")
    el = _xml_joint(shared_data / S01, "hip_r")
    frame = next(f for f in el.iter("PhysicalOffsetFrame") if f.get("name") == "pelvis_offset")
    want = tuple(float(v) for v in frame.find("translation").text.split())
    assert hip.parent_frame.translation == want and want[0] < 0
    assert gp.child_frame.translation == (0.0, 0.0, 0.0)
    # 2.x: location_in_parent of the same joint in the IK test model
    el2 = _xml_joint(shared_data / IK01, "hip_r")
    hip2 = next(j for j in models[IK01].joints if j.name == "hip_r")
    assert hip2.parent_frame.translation == tuple(
        float(v) for v in el2.find("location_in_parent").text.split()
    )


def test_coordinates_and_markers_from_file(models, shared_data):
    m = models[S01]
    root = ET.parse(shared_data / S01).getroot()
    for c in root.iter("Coordinate"):
        ours = m.coordinate(c.get("name"))
        assert ours.default == float(c.find("default_value").text)
        assert ours.range == tuple(float(v) for v in c.find("range").text.split())
    assert m.coordinate("pelvis_ty").default == 1.0149999999999999
    for mk in root.iter("Marker"):
        ours = m.marker(mk.get("name"))
        assert ours.segment == mk.find("socket_parent_frame").text.split("/")[-1]
        assert ours.offset == tuple(float(v) for v in mk.find("location").text.split())
        assert ours.fixed == (mk.find("fixed").text.strip() == "true")
    assert m.marker("Sternum").segment == "torso"
    assert load_model(shared_data / S01).markers == m.markers  # loaders.py dispatch


def test_coordinate_kinds_agree_with_opensim(models, shared_data, tmp_path):
    """OpenSim: 1 rotational, 2 translational, 3 coupled (its CustomJoint marks
    pelvis_tx/ty/tz coupled -- see docs/osim.md); ours never says coupled."""
    oracle = OsimOracle(shared_data / S01, tmp_path)
    cs = oracle.model.getCoordinateSet()
    for c in models[S01].coordinates:
        mt = cs.get(c.name).getMotionType()
        assert mt in (1, 3) if c.kind == "rotational" else mt in (2, 3)
        if mt == 3:
            assert c.name.startswith("pelvis_t")


def test_marker_set_file(shared_data):
    markers = load_marker_set(shared_data / MARKERSET_2392)
    root = ET.parse(shared_data / MARKERSET_2392).getroot()
    xml = root.findall(".//Marker")
    assert len(markers) == len(xml) == 39
    for m, x in zip(markers, xml):
        assert m.name == x.get("name") and m.segment == x.find("body").text.strip()
        assert m.offset == tuple(float(v) for v in x.find("location").text.split())
    assert markers[0].name == "Sternum" and markers[0].offset == (0.07, 0.3, 0.0)


def test_marker_set_attaches_to_generic_model(shared_data, models):
    m = load_osim(shared_data / G2392, marker_set=shared_data / MARKERSET_2392)
    assert len(m.markers) == 39 and m.marker("R.ASIS").segment == "pelvis"
    # same names replace the scaled model's placed markers, order kept
    placed = models[S01]
    replaced = attach_marker_set(placed, shared_data / MARKERSET_2392)
    assert [x.name for x in replaced.markers] == [x.name for x in placed.markers]
    assert replaced.marker("Sternum").offset == (0.07, 0.3, 0.0)
    assert placed.marker("Sternum").offset != (0.07, 0.3, 0.0)


# ------------------------------------------------------------------------ bad files
def _bad(tmp_path, shared_data, rel, old, new, count=1):
    text = (shared_data / rel).read_text()
    assert old in text
    text = text.replace(old, new, count)
    p = tmp_path / "bad.osim"
    p.write_text(text)
    line = text[: text.index(new)].count("\n") + 1 if new else None
    return p, line


def _line_before(text: str, tag: str, anchor: str) -> int:
    """Line of the last ``tag`` opening before ``anchor``."""
    return text[: text.rindex(tag, 0, text.index(anchor))].count("\n") + 1


def test_bad_xml_reports_line(tmp_path, shared_data):
    p, line = _bad(tmp_path, shared_data, S01, '<Body name="femur_r">', '<Body name="femur_r"')
    with pytest.raises(ModelError, match=r"invalid XML") as e:
        load_osim(p)
    assert e.value.path == str(p) and e.value.line is not None
    assert abs(e.value.line - line) <= 1


def test_unknown_body_in_frame(tmp_path, shared_data):
    p, line = _bad(
        tmp_path,
        shared_data,
        S01,
        "<socket_parent>/bodyset/femur_r</socket_parent>",
        "<socket_parent>/bodyset/femurr</socket_parent>",
    )
    with pytest.raises(ModelError, match=r"unknown frame '/bodyset/femurr'") as e:
        load_osim(p)
    assert e.value.line == _line_before(p.read_text(), "<PhysicalOffsetFrame", "femurr")
    assert "bad.osim" in str(e.value)


def test_unknown_coordinate_in_transform_axis(tmp_path, shared_data):
    p, line = _bad(
        tmp_path,
        shared_data,
        S01,
        "<coordinates>knee_angle_r</coordinates>",
        "<coordinates>knee_angle_x</coordinates>",
    )
    with pytest.raises(ModelError, match=r"unknown coordinate 'knee_angle_x'") as e:
        load_osim(p)
    assert e.value.line == _line_before(p.read_text(), "<TransformAxis", "knee_angle_x")


def test_multi_coordinate_axis_is_unsupported(tmp_path, shared_data):
    p, _ = _bad(
        tmp_path,
        shared_data,
        S01,
        "<coordinates>knee_angle_r</coordinates>",
        "<coordinates>knee_angle_r hip_flexion_r</coordinates>",
    )
    with pytest.raises(ModelError, match=r"several coordinates.*not supported"):
        load_osim(p)


def test_unsupported_function_and_joint(tmp_path, shared_data):
    p, _ = _bad(tmp_path, shared_data, S01, "<SimmSpline>", "<BezierSpline>")
    p.write_text(p.read_text().replace("</SimmSpline>", "</BezierSpline>", 1))
    with pytest.raises(ModelError, match=r"unsupported function type <BezierSpline>") as e:
        load_osim(p)
    text = p.read_text()
    assert e.value.line == text[: text.index("<BezierSpline")].count("\n") + 1
    assert "SimmSpline" in e.value.fix and "GCVSpline" in e.value.fix
    q, _ = _bad(tmp_path, shared_data, IK01, '<CustomJoint name="back">', '<EllipsoidJoint name="back">')
    q.write_text(
        re.sub(
            r"(<EllipsoidJoint name=\"back\">.*?)</CustomJoint>",
            r"\1</EllipsoidJoint>",
            q.read_text(),
            count=1,
            flags=re.S,
        )
    )
    with pytest.raises(ModelError, match=r"unsupported joint type <EllipsoidJoint>"):
        load_osim(q)


def test_reverse_joint_is_rejected(tmp_path, shared_data):
    p, line = _bad(tmp_path, shared_data, IK01, "<reverse>false</reverse>", "<reverse>true</reverse>")
    with pytest.raises(ModelError, match=r"reversed.*unsupported"):
        load_osim(p)


def test_marker_on_unknown_body(tmp_path, shared_data):
    text = (shared_data / IK01).read_text()
    text = re.sub(
        r'(<Marker name="Sternum">.*?)<body>torso</body>', r"\1<body>torsoo</body>", text, count=1, flags=re.S
    )
    p = tmp_path / "bad.osim"
    p.write_text(text)
    with pytest.raises(ModelError, match=r"marker 'Sternum' is on unknown body 'torsoo'") as e:
        load_osim(p)
    assert e.value.marker == "Sternum"
    assert e.value.line == _line_before(text, "<Marker ", "torsoo")
    ms = tmp_path / "ms.xml"
    ms.write_text(
        (shared_data / MARKERSET_2392).read_text().replace("<body> torso </body>", "<body> torsoo </body>", 1)
    )
    with pytest.raises(ModelError, match=r"does not have"):
        attach_marker_set(load_osim(shared_data / G2392), ms)


def test_spline_knots_mismatch(tmp_path, shared_data):
    p, line = _bad(tmp_path, shared_data, S01, "<y> -0.0032 0.00179", "<y> 0.00179")
    with pytest.raises(ModelError, match=r"SimmSpline") as e:
        load_osim(p)
    assert e.value.line is not None


def test_bad_number_and_range(tmp_path, shared_data):
    p, line = _bad(
        tmp_path,
        shared_data,
        S01,
        "<default_value>1.0149999999999999</default_value>",
        "<default_value>1.0.1</default_value>",
    )
    with pytest.raises(ModelError, match=r"not a number") as e:
        load_osim(p)
    assert e.value.line == line
    q, line = _bad(tmp_path, shared_data, S01, "<range>-1 2</range>", "<range>2 -1</range>")
    with pytest.raises(ModelError, match=r"range min 2.0 > max -1.0"):
        load_osim(q)


def test_not_a_model(tmp_path, shared_data):
    with pytest.raises(ModelError, match=r"not an OpenSim model"):
        load_osim(shared_data / MARKERSET_2392)
    old = tmp_path / "old.osim"
    old.write_text('<?xml version="1.0"?><OpenSimDocument Version="10901"><Model/></OpenSimDocument>')
    with pytest.raises(ModelError, match=r"version 10901 is not supported"):
        load_osim(old)
    with pytest.raises(ModelError, match=r"cannot read file"):
        load_osim(tmp_path / "missing.osim")
    empty = tmp_path / "empty.osim"
    empty.write_text("")
    with pytest.raises(ModelError, match=r"invalid XML"):
        load_osim(empty)
