"""personal.dat, VSK and C3D PROCESSING -> Personal; precedence and provenance."""

from __future__ import annotations

import pytest

from pipeline.core.errors import ConfigError
from pipeline.io.personal import (
    DEFAULTS,
    FIELDS,
    Personal,
    merge_personal,
    parse_personal,
    personal_from_processing,
    personal_from_vsk,
    read_personal,
)

PERSONAL = """\
# subject S01 -- clinical measurements
mass = 72.6 kg
height = 1.803 m            # metres
knee_diameter_r = 105       # mm by default
knee_diameter_l = 10.4 cm
ankle_diameter_r = 2.75 in
hip_lateral_r = 30 %
hip_inferior_l = 36%
shoulder_anterior_r = -1.25
LEG_LENGTH_L = 880 mm
"""


def test_personal_dat(tmp_path):
    f = tmp_path / "personal.dat"
    f.write_text(PERSONAL)
    p = read_personal(f)
    assert p.mass == 72.6 and p.height == pytest.approx(1.803)
    assert p.knee_diameter_r == pytest.approx(0.105) and p.knee_diameter_l == pytest.approx(0.104)
    assert p.ankle_diameter_r == pytest.approx(0.06985)
    assert p.hip_lateral_r == pytest.approx(0.30) and p.hip_inferior_l == pytest.approx(0.36)
    assert p.shoulder_anterior_r == pytest.approx(-0.0125) and p.leg_length_l == pytest.approx(0.88)
    assert p.sources["knee_diameter_l"] == f"personal.dat {f}:5"
    # not given -> None, but the percentage fields fall back to the spec defaults
    assert p.hip_lateral_l is None and p.value("hip_lateral_l") == 0.32 == DEFAULTS["hip_lateral"]
    assert p.source("hip_lateral_l") == "default" and p.value("knee_diameter_l") == pytest.approx(0.104)
    assert p.value("shoulder_inferior_r") == 0.125 and p.value("hip_posterior_r") == 0.22
    assert p.value("foot_length_r") is None and p.source("foot_length_r") is None
    assert p.warnings == ()


@pytest.mark.parametrize(
    "text, line, message",
    [
        ("mass = 70\nknee_width_r = 100\n", 2, "unknown key 'knee_width_r'.*knee_diameter_r"),
        ("mass = seventy\n", 1, "not a number"),
        ("mass = nan\n", 1, "finite"),
        ("height = 180 ft\n", 1, "unknown length unit 'ft'"),
        ("hip_lateral_r = 0.3 fraction\n", 1, "unknown fraction unit"),
        ("mass = 70 kg extra\n", 1, "a number and an optional unit"),
        ("mass 70\n", 1, "expected 'key = value"),
        ("\n\nmass = 70\nMass = 71\n", 4, "given twice \\(first on line 3\\)"),
        ("knee_diameter_r = 0\n", 1, "must be > 0"),
    ],
)
def test_personal_dat_errors(tmp_path, text, line, message):
    f = tmp_path / "personal.dat"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as ei:
        read_personal(f)
    assert (ei.value.path, ei.value.line) == (str(f), line)


def test_personal_dat_unreadable_and_implausible(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        read_personal(tmp_path / "none.dat")
    (tmp_path / "bin.dat").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ConfigError, match="not a text file"):
        read_personal(tmp_path / "bin.dat")
    p = parse_personal("knee_diameter_r = 105 m\n", path="p.dat")  # wrong unit: warn, keep
    assert p.knee_diameter_r == 105.0 and "check the unit" in p.warnings[0]


# A tiny VSK written from the published Plug-in-Gait subject parameter names.
VSK = """<?xml version="1.0" encoding="UTF-8" standalone="no" ?>
<KinematicModel MODEL="PlugInGait" VERSION="2.5">
  <Parameters>
    <StaticParameter NAME="Bodymass" QUANTITY="mass" REQUIRED="1" VALUE="61.2"/>
    <StaticParameter NAME="Height" QUANTITY="length" REQUIRED="1" VALUE="1712"/>
    <StaticParameter NAME="LeftLegLength" QUANTITY="length" VALUE="905"/>
    <StaticParameter NAME="RightLegLength" QUANTITY="length" VALUE="910"/>
    <StaticParameter NAME="LeftKneeWidth" QUANTITY="length" VALUE="101.5"/>
    <StaticParameter NAME="RightKneeWidth" QUANTITY="length" VALUE="0"/>
    <StaticParameter NAME="RightAnkleWidth" QUANTITY="length" VALUE="71"/>
    <StaticParameter NAME="LeftAsisTrocanterDistance" QUANTITY="length" EXPRESSION="0.1288 * LeftLegLength - 48.56"/>
    <StaticParameter NAME="LeftShoulderOffset" QUANTITY="length" VALUE="45"/>
    <StaticParameter NAME="RightElbowWidth" QUANTITY="length" VALUE="72"/>
    <StaticParameter NAME="RightWristWidth" QUANTITY="length" VALUE="52"/>
    <StaticParameter NAME="LeftHandThickness" QUANTITY="length" VALUE="21"/>
    <StaticParameter NAME="HeadOffset" QUANTITY="angle" VALUE="0.29"/>
    <Parameter NAME="LeftFemurLength" PRIOR="400" VALUE="401.6"/>
  </Parameters>
</KinematicModel>
"""


def test_vsk(tmp_path):
    f = tmp_path / "S01.vsk"
    f.write_text(VSK)
    p = personal_from_vsk(f)
    assert p.given() == pytest.approx(
        {
            "mass": 61.2,
            "height": 1.712,
            "leg_length_l": 0.905,
            "leg_length_r": 0.910,
            "knee_diameter_l": 0.1015,
            "ankle_diameter_r": 0.071,
            "shoulder_offset_l": 0.045,
            "elbow_width_r": 0.072,
            "wrist_width_r": 0.052,
            "hand_thickness_l": 0.021,
        }
    )
    assert p.knee_diameter_r is None  # VALUE="0": not entered
    assert p.sources["knee_diameter_l"] == f"vsk {f}:LeftKneeWidth"


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "<KinematicModel><Parameters><Parameter NAME='Height' VALUE='tall'/></Parameters></KinematicModel>",
            "VALUE 'tall' is not a number",
        ),
        ("<KinematicModel><Parameters>", "not valid XML"),
        ("<OpenSimDocument/>", "not a Vicon VSK"),
    ],
)
def test_vsk_errors(tmp_path, text, message):
    f = tmp_path / "bad.vsk"
    f.write_text(text)
    with pytest.raises(ConfigError, match=message) as ei:
        personal_from_vsk(f)
    assert ei.value.path == str(f)


def test_c3d_processing_from_real_calibration(shared_data):
    """FORMATS.md 3.5: Bodymass 47.5, Height 1505, L/RKneeWidth 105 ... (mm, kg)."""
    from pipeline.io.readers import read_trial

    path = shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d"
    trial = read_trial(path)
    p = personal_from_processing(trial.metadata["processing"], path=path)
    assert p.given() == pytest.approx(
        {
            "mass": 47.5,
            "height": 1.505,
            "leg_length_l": 0.8,
            "leg_length_r": 0.8,
            "knee_diameter_l": 0.105,
            "knee_diameter_r": 0.105,
            "ankle_diameter_l": 0.055,
            "ankle_diameter_r": 0.055,
            "shoulder_offset_l": 0.05,
            "shoulder_offset_r": 0.05,
            "elbow_width_l": 0.08,
            "elbow_width_r": 0.08,
            "wrist_width_l": 0.04,
            "wrist_width_r": 0.04,
            "hand_thickness_l": 0.03,
            "hand_thickness_r": 0.03,
        }
    )
    assert p.sources["height"] == f"c3d {path}:PROCESSING:Height"


def test_merge_precedence_and_conflicts():
    a = parse_personal("mass = 70\nknee_diameter_r = 100\n", path="personal.dat")
    b = personal_from_processing(
        {"Bodymass": 71.0, "RKneeWidth": 100.0, "LKneeWidth": 98.0, "InterAsisDistance": 0.0}, path="x.c3d"
    )
    m = merge_personal([a, b])
    assert (m.mass, m.knee_diameter_r, m.knee_diameter_l) == (70.0, 0.1, pytest.approx(0.098))
    assert m.sources["mass"] == "personal.dat personal.dat:1"
    assert m.sources["knee_diameter_l"] == "c3d x.c3d:PROCESSING:LKneeWidth"
    assert len(m.warnings) == 1 and "mass: 70 from personal.dat" in m.warnings[0]
    assert merge_personal([b, a]).mass == 71.0
    assert merge_personal([]) == Personal()


def test_fields_cover_the_brief():
    sided = {f[:-2] for f in FIELDS if f.endswith(("_r", "_l"))}
    assert {
        "hip_lateral",
        "hip_inferior",
        "hip_posterior",
        "knee_diameter",
        "ankle_diameter",
        "elbow_width",
        "wrist_width",
        "shoulder_lateral",
        "shoulder_inferior",
        "shoulder_anterior",
        "leg_length",
        "foot_length",
    } <= sided
    assert {"mass", "height"} <= set(FIELDS)


def test_plug_in_gait_fields_in_personal_dat(tmp_path):
    import math

    p = parse_personal(
        "inter_asis_distance = 23 cm\nasis_trochanter_distance_l = 61\nmarker_diameter = 14\n"
        "tibial_torsion_r = -12.5\nthigh_rotation_l = 0.1 rad\nshank_rotation_r = 4 deg\n",
        path=tmp_path / "personal.dat",
    )
    assert p.inter_asis_distance == pytest.approx(0.23) and p.asis_trochanter_distance_l == pytest.approx(
        0.061
    )
    assert p.marker_diameter == pytest.approx(0.014)
    assert p.tibial_torsion_r == pytest.approx(math.radians(-12.5))  # degrees by default, sign kept
    assert p.thigh_rotation_l == pytest.approx(0.1) and p.shank_rotation_r == pytest.approx(math.radians(4))
    assert p.sources["tibial_torsion_r"].endswith("personal.dat:4") and not p.warnings
    # radians entered as degrees' worth: warned, kept
    w = parse_personal("tibial_torsion_l = 2 rad\n").warnings
    assert len(w) == 1 and "tibial_torsion_l" in w[0] and "check the unit" in w[0]
    with pytest.raises(ConfigError, match="inter_asis_distance must be > 0"):
        parse_personal("inter_asis_distance = -3\n")
    with pytest.raises(ConfigError, match="unknown angle unit"):
        parse_personal("tibial_torsion_r = 3 mm\n")
    # Plug-in-Gait's names: a negative length is ignored with a warning, a negative angle kept
    pig = personal_from_processing({"LAsisTrocanterDistance": -5.0, "RShankRotation": -3.0})
    assert pig.asis_trochanter_distance_l is None and pig.shank_rotation_r == pytest.approx(math.radians(-3))
    assert any("LAsisTrocanterDistance" in x for x in pig.warnings)
