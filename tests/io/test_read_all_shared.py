"""Every trial file in the shared data is read and its facts asserted.

Facts come from the files themselves (header text, data rows copied by eye
from the file) and from ../shared/notes/FORMATS.md and MANIFEST.md (BTK test
values, counts verified there with independent scratch readers).  A new
trial file in the shared folder makes ``test_every_trial_file_is_covered``
fail until its facts are added here.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import PipelineError, UnreadableTrialError

MM = 1e-3

# path: format, markers, frames, rate, units, first frame, missing samples,
#       first name, sample (row, name, xyz in the file's unit)
FACTS = {
    "btk/Anto.trc": (
        "trc",
        34,
        128,
        100.0,
        "mm",
        1,
        0,
        "R.Poignee",
        (0, "R.Poignee", (-200.79666, -116.65780, 721.55182)),
    ),
    "btk/Anto.trb": (
        "trb",
        34,
        128,
        100.0,
        "mm",
        1,
        0,
        "R.Poignee",
        (0, "R.Poignee", (-200.79666, -116.65780, 721.55182)),
    ),
    "btk/gait.trb": (
        "trb",
        33,
        487,
        100.0,
        "mm",
        1,
        None,
        "R.Shoulder",
        (133, "R.Shoulder", (2229.475342, None, None)),
    ),
    "btk/HHStatic.trb": ("trb", 37, 247, 100.0, "mm", 1, 0, "Top.Head", None),
    "btk/HHMotion.trb": ("trb", 37, 545, 100.0, "mm", 1, 283 * 37, "Top.Head", None),
    "btk/PiG_Calibration-FlatFoot-Full.c3d": ("c3d", 35, 94, 100.0, "mm", 30, 0, "LFHD", None),
    "btk/PiG_Motion-FlatFoot-Full.c3d": ("c3d", 35, 315, 100.0, "mm", 148, None, "RFHD", None),
    "c3d_vendors/Vicon.c3d": ("c3d", 51, 580, 100.0, "mm", 1, None, "boite:gauche_ext", None),
    "c3d_vendors/BTS.c3d": ("c3d", 22, 675, 100.0, "mm", 1, None, "c7", None),
    "opensim/c3d_trc_pair/walking2.c3d": ("c3d", 44, 1249, 250.0, "mm", 1, None, "RTH1", None),
    # header says 250 Hz, the Time column steps 0.04 s: the column wins (warning)
    "opensim/c3d_trc_pair/std_walking2_markers.trc": (
        "trc",
        44,
        126,
        25.0,
        "mm",
        1,
        8427 // 3,
        "RTH1",
        (53, "RTH1", (-549.42, 321.52, 867.64)),
    ),
    "opensim/gait2392/subject01_static.trc": (
        "trc",
        49,
        300,
        60.0,
        "mm",
        1,
        0,
        "R.ASIS",
        (0, "R.ASIS", (608.664310, 1072.713130, 157.442150)),
    ),
    "opensim/gait2392/subject01_walk1.trc": (
        "trc",
        41,
        151,
        60.0,
        "mm",
        1,
        0,
        "R.ASIS",
        (0, "R.ASIS", (617.247620, 1055.275020, 170.781980)),
    ),
    "opensim/reference/core_ik_test/subject01_synthetic_marker_data.trc": (
        "trc",
        31,
        73,
        60.0,
        "m",
        1,
        0,
        "Sternum",
        (57, "Top.Head", (None, None, -3.81e-6)),
    ),  # the 3-digit exponent cell
    "trc_quirks/dataWithBlanksForMissingMarkers.trc": ("trc", 40, 464, 250.0, "mm", 1, 15005, "LTH3", None),
    "trc_quirks/dataWithEformat.trc": (
        "trc",
        14,
        5,
        119.88012,
        "m",
        1,
        0,
        "RFAsuperior",
        (0, "RFAsuperior", (-2.73e-01, 7.46e-02, -1.57e00)),
    ),
    "trc_quirks/dataWithNaNsOfDifferentCases.trc": (
        "trc",
        14,
        5,
        250.0,
        "mm",
        1,
        5,
        "toe",
        (0, "toe", (175.798014, -333.753526, 33.121135)),
    ),
    "trc_quirks/dataWithNaNsWithSpaces.trc": (
        "trc",
        42,
        427,
        100.0,
        "mm",
        1,
        66 // 3,
        "LASI",
        (1, "RASI", (1006.513977, 1014.924316, -195.748917)),
    ),
    "trc_quirks/exampleFormat.trc": (
        "trc",
        3,
        5,
        100.0,
        "m",
        1,
        2,
        "marker1",
        (1, "marker1", (-0.273, 0.0745, -1.57)),
    ),
    "trc_quirks/gait10dof18musc_walk_CRLF_line_ending.trc": (
        "trc",
        41,
        10,
        60.0,
        "mm",
        1,
        0,
        "R.ASIS",
        (0, "R.ASIS", (617.247620, 1055.275020, 170.781980)),
    ),
    # header values separated by repeated TABs ("  100.0\t\t  100.0\t\t    238"): OpenSim
    # reads them (TRCFileAdapter drops empty cells); values copied from line 7 of each file
    "opensim/rajagopal/motion_capture_run.trc": (
        "trc",
        42,
        510,
        100.0,
        "mm",
        23,
        0,
        "LPSI",
        (0, "LPSI", (878.948715, 1067.420124, -433.885912)),
    ),
    "opensim/rajagopal/motion_capture_walk.trc": (
        "trc",
        41,
        238,
        100.0,
        "mm",
        1,
        0,
        "R.Shoulder",
        (0, "R.Shoulder", (-652.630, 1529.542, -94.520)),
    ),
    "opensim/rajagopal/static_run.trc": (
        "trc",
        64,
        397,
        100.0,
        "mm",
        1,
        0,
        "LASI",
        (0, "LASI", (629.6712, 1082.20154, -356.61258)),
    ),
    "opensim/rajagopal/static_walk_1.trc": (
        "trc",
        64,
        287,
        100.0,
        "mm",
        1,
        0,
        "R.Shoulder",
        (0, "R.Shoulder", (463.565, 1572.120, -254.468)),
    ),
    "opensim/rajagopal/static_walk_2.trc": (
        "trc",
        41,
        153,
        100.0,
        "mm",
        1,
        0,
        "R.Shoulder",
        (0, "R.Shoulder", (410.290, 1568.444, -313.711)),
    ),
    # MANIFEST: ezc3d 32 points x 4500 frames @ 150 Hz and 48 x 150 @ 150 Hz, mm
    "fukuchi/RBDS001runT35.c3d": ("c3d", 32, 4500, 150.0, "mm", 1, 2, "L.ASIS", None),
    "fukuchi/RBDS001static.c3d": ("c3d", 48, 150, 150.0, "mm", 1, 0, "L.Ankle", None),
}

# invalid samples over *all* points of the C3D (markers + model outputs), FORMATS.md §3.6
C3D_INVALID = {
    "btk/PiG_Calibration-FlatFoot-Full.c3d": 0,
    "btk/PiG_Motion-FlatFoot-Full.c3d": 6048,
    "c3d_vendors/Vicon.c3d": 305,
    "c3d_vendors/BTS.c3d": 7661,
    "opensim/c3d_trc_pair/walking2.c3d": 27567,
}


@pytest.fixture(scope="module")
def trials(shared_data):
    logging.disable(logging.WARNING)
    try:
        return {rel: read_trial(shared_data / rel) for rel in FACTS}
    finally:
        logging.disable(logging.NOTSET)


def test_every_trial_file_is_covered(shared_data):
    found = {
        p.relative_to(shared_data).as_posix()
        for p in shared_data.rglob("*")
        if p.suffix.lower() in (".trc", ".trb", ".c3d")
    }
    assert found == set(FACTS) | {f"wild/{rel}" for rel in WILD}


# --------------------------------------------------------------------------- wild/
# Every file of ../shared/data/wild (BTKData's reader test material) with its outcome.
# Trial: format, frames, markers, rate (Hz), units, first frame, first name, the finding
# codes the reader must report, and a sample (frame, marker index, xyz in the file's
# unit, tolerance) taken from BTK's reader tests (Testing/C++/C3DFileReaderTest.h,
# TRCFileReaderTest.h) where they give one.  Counts and rates agree with MANIFEST.md
# (ezc3d 1.7.2) where ezc3d reads the file correctly, and with BTK's tests where it does
# not (sample13 499/514 frames at 65.05/107.53 Hz, phasespace 40 x 701 @ 30 Hz,
# badParameterOffset 41 x 111 @ 250 Hz).  Error: the file holds no marker sample, and
# the needle is the reason the project's error gives.
class T(tuple):
    def __new__(cls, fmt, frames, markers, rate, units, first, name, codes=frozenset(), sample=None):
        return super().__new__(cls, (fmt, frames, markers, rate, units, first, name, set(codes), sample))


class E(str):
    pass


_EB015 = (8, 0, (250.4166, None, None), 1e-4)  # BTK Sample01_*: point 0, frame 8, X
_REAL02 = (16, 3, (384.0944, 523.8417, 311.2683), 1e-4)  # BTK Sample02_*_real: RSK1 frame 16
_INT02 = (16, 3, (384.0944, 523.5606, 311.2683), 1e-4)  # BTK Sample02_pc_int / sgi_int
_BE = {"big_endian_converted"}
_BAD = {"bad_formatting_fallback"}
WILD = {
    "c3d/c3d.org_sample01_Eb015pi.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample01_Eb015pr.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample01_Eb015si.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", _BE, _EB015),
    "c3d/c3d.org_sample01_Eb015sr.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", _BE, _EB015),
    "c3d/c3d.org_sample01_Eb015vi.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample01_Eb015vr.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample02_DEC_INT.C3D": T(
        "c3d", 89, 36, 50.0, "mm", 1, "RFT1", (), (16, 3, (384.0944, 523.8418, 311.2683), 1e-4)
    ),
    "c3d/c3d.org_sample02_Dec_real.c3d": T("c3d", 89, 36, 50.0, "mm", 1, "RFT1", (), _REAL02),
    "c3d/c3d.org_sample02_pc_int.c3d": T("c3d", 89, 36, 50.0, "mm", 1, "RFT1", (), _INT02),
    "c3d/c3d.org_sample02_pc_real.c3d": T("c3d", 89, 36, 50.0, "mm", 1, "RFT1", (), _REAL02),
    # the SGI twins' last LABELS record points nowhere (a big-endian writer's slip)
    "c3d/c3d.org_sample02_sgi_int.c3d": T("c3d", 89, 36, 50.0, "mm", 1, "RFT1", _BE | _BAD, _INT02),
    "c3d/c3d.org_sample02_sgi_real.c3d": T("c3d", 89, 36, 50.0, "mm", 1, "RFT1", _BE | _BAD, _REAL02),
    # 114 points: subject Matt's 50 markers + unprefixed points and model outputs
    "c3d/c3d.org_sample04_sub_labels.c3d": T("c3d", 333, 50, 60.0, "mm", 1, "C7"),
    # Motion Analysis file (no MANUFACTURER group): LABELS truncated to 4 letters repeat
    "c3d/c3d.org_sample06_MACsample.c3d": T(
        "c3d", 180, 33, 60.0, "mm", 1, "RSHO", _BE | {"duplicate_labels"}
    ),
    "c3d/c3d.org_sample08_TESTAPI.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample08_TESTBPI.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample08_TESTCPI.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    "c3d/c3d.org_sample08_TESTDPI.c3d": T("c3d", 450, 26, 50.0, "mm", 1, "RFT1", (), _EB015),
    # 86 points = 18 markers + angles, forces, moments, powers (BTK: point 18 Angle ...)
    "c3d/c3d.org_sample09_PlugInC3D.c3d": T("c3d", 281, 18, 60.0, "mm", 1, "RKNE"),
    "c3d/c3d.org_sample10_TYPE-2.C3D": T("c3d", 199, 13, 60.0, "mm", 1, "H"),
    "c3d/c3d.org_sample10_TYPE-4.C3D": T("c3d", 199, 13, 60.0, "mm", 1, "H"),
    # EVaRT: POINT:LABELS repeat (RKNE = R.Knee and R.Knee.Medial), DESCRIPTIONS hold the names
    "c3d/c3d.org_sample10_type-2a.c3d": T("c3d", 360, 25, 60.0, "mm", 1, "R.Wrist"),
    "c3d/c3d.org_sample10_type-4a.c3d": T("c3d", 360, 25, 60.0, "mm", 1, "R.Wrist"),
    # ANALOG:OFFSET stored as floats (ezc3d refuses it); POINT:FRAMES one more than the data
    "c3d/c3d.org_sample13_Dance.c3d": T("c3d", 499, 40, 65.053345, "mm", 1, "Channel101", _BAD),
    "c3d/c3d.org_sample13_golfswing.c3d": T("c3d", 514, 29, 107.52688, "mm", 1, "Channel103", _BAD),
    "c3d/c3d.org_sample15_FP1.C3D": T("c3d", 480, 8, 60.0, "m", 1, "PT00", {"units_spelling"}),
    "c3d/c3d.org_sample15_FP2.C3D": T("c3d", 480, 8, 60.0, "m", 1, "PT00", {"units_spelling"}),
    # the last parameter (EVENT:LABELS) runs into the data; the points before it are intact
    "c3d/c3d.org_sample18_bad_parameter_section.c3d": T("c3d", 332, 45, 120.0, "mm", 1, "P1", _BAD),
    # empty parameter section: header counts only (ezc3d reads 0 points)
    "c3d/c3d.org_sample20_phasespace_sample.c3d": T(
        "c3d", 701, 40, 30.0, "mm", 1, "unlabeled_1", _BAD | {"labels_generated", "units_inferred"}
    ),
    "c3d/c3d.org_sample21_sample21.c3d": T("c3d", 574, 14, 60.0, "mm", 1, "L.ASIS"),
    # a group description length > 127 (BTK reads it unsigned); two robot hand points
    "c3d/c3d.org_sample22_BKINtechnologies.c3d": T("c3d", 5065, 2, 1000.0, "m", 1, "Right_Hand", _BAD),
    "c3d/c3d.org_sample24_MotionMonitorC3D.c3d": T(
        "c3d", 840, 8, 140.0, "m", 1, "unlabeled_1", {"labels_generated"}
    ),
    # no ANALOG:RATE: ezc3d drops the 6 analog words of every frame and drifts (silently)
    "c3d/c3d.org_sample28_type1.C3D": T("c3d", 296, 28, 100.0, "mm", 1, "RASI", _BAD),
    "c3d/others_1123x01EMG.c3d": E("analog-only C3D"),
    # parameter names with spaces: ezc3d loses ANALOG:USED and drifts; duplicate labels
    "c3d/others_561xxa01_anonym.C3D": T(
        "c3d", 361, 34, 100.0, "mm", 1, "r should", _BAD | {"duplicate_labels", "units_inferred"}
    ),
    "c3d/others_ADemo1_rewrite_c3d_pc_float.c3d": T("c3d", 512, 24, 200.0, "mm", 1, "L.Sac.Wand"),
    "c3d/others_ADemo1_rewrite_c3d_pc_integer.c3d": T("c3d", 512, 24, 200.0, "mm", 1, "L.Sac.Wand"),
    "c3d/others_Analysis.c3d": E("no marker points (only model outputs)"),
    "c3d/others_Empty.c3d": E("empty file (0 bytes)"),
    "c3d/others_MyCube.c3d": T("c3d", 1, 14, 50.0, "mm", 1, "PBLeiden01_1"),
    # Cortex: the names are the DESCRIPTIONS, equal to the TRC export Res16bits.trc
    "c3d/others_Res16bits.c3d": T("c3d", 100, 44, 100.0, "mm", 1, "R.TETE"),
    # LABELS records lack their description byte (BTK test BadParameterOffset values)
    "c3d/others_badParameterOffset.c3d": T(
        "c3d", 111, 41, 250.0, "mm", 1, "Point    1", _BAD, (0, 0, (168.093002, None, None), 1e-5)
    ),
    "c3d/others_mocap36.c3d": T("c3d", 1380, 36, 100.0, "mm", 1, "Skeleton_Hip2", _BAD),
    # 142 points: PiG model outputs with data, 70 marker labels whose samples are all (0, 0, 0)
    "c3d/others_parameterOverflow.c3d": E("no marker samples: all 70 markers are missing in all 101 frames"),
    "c3d/others_shd01.c3d": T("c3d", 237, 27, 250.0, "mm", 91, "RASI"),  # BTK UTF8 test: 91..327
    "trb/Empty.trb": E("empty file (0 bytes)"),
    "trb/False.trb": E("content looks like unrecognised binary data"),
    "trb/barefoot_walking1.trb": T("trb", 908, 41, 100.0, "mm", 1, "L.Shoulder", {"labels_generated"}),
    # NumMarkers 0, no names: one point per X/Y/Z triple of the widest row (BTK Unamed1/2)
    "trc/10002-20130626160334-Unnamed.trc": T(
        "trc",
        882,
        10,
        400.0,
        "mm",
        1,
        "Unlabel#1",
        {"labels_generated"},
        (11, 0, (19.91857, 1362.18750, -124.33382), 1e-5),
    ),
    "trc/10002-20130731010438-Unnamed.trc": T(
        "trc",
        1313,
        37,
        400.0,
        "mm",
        1,
        "Unlabel#1",
        {"labels_generated"},
        (0, 12, (799.99994, 1593.03601, 427.78055), 1e-5),
    ),
    "trc/Empty.trc": E("empty file (0 bytes)"),
    "trc/Knee.trc": T(
        "trc", 200, 71, 200.0, "mm", 1, "genou1_ NewMarker", (), (83, 1, (301.65476, None, None), 1e-6)
    ),
    "trc/Res16bits.trc": T("trc", 100, 44, 100.0, "mm", 1, "R.TETE"),
    "trc/Truncated.trc": E("TRC header is cut short"),
    "trc/UpperLimbStatic.trc": T("trc", 146, 34, 100.0, "mm", 1, "R.Poignee", {"extra_columns"}),
}


@pytest.fixture(scope="module")
def wild(shared_data):
    logging.disable(logging.WARNING)
    out = {}
    try:
        for rel in WILD:
            try:
                out[rel] = read_trial(shared_data / "wild" / rel)
            except PipelineError as e:
                out[rel] = e
    finally:
        logging.disable(logging.NOTSET)
    return out


def test_wild_outcomes_count():
    trials = sum(isinstance(v, T) for v in WILD.values())
    assert len(WILD) == 55 and trials == 47  # was 27 of 55 before issue 9


@pytest.mark.parametrize("rel", sorted(WILD))
def test_wild_file(wild, rel):
    want, got = WILD[rel], wild[rel]
    if isinstance(want, E):
        assert isinstance(got, UnreadableTrialError), f"{rel}: expected our error, got {got!r}"
        assert want in got.message and got.fix and got.path.endswith(rel)
        return
    assert not isinstance(got, Exception), f"{rel}: {got}"
    fmt, frames, markers, rate, units, first, name, codes, sample = want
    t = got
    assert (t.format, t.n_frames, t.n_markers, t.units, t.first_frame) == (fmt, frames, markers, units, first)
    assert t.rate == pytest.approx(rate, rel=1e-6)
    assert t.names[0] == name
    assert {f.code for f in t.findings} == codes, [f.message for f in t.findings]
    assert len(set(t.names)) == t.n_markers and len(t.keywords) == t.n_markers
    assert t.mask.any(), "a trial must hold marker samples"
    nan = np.isnan(t.positions)
    assert (nan.any(axis=2) == nan.all(axis=2)).all()
    scale = MM if units == "mm" else 1.0
    assert np.nanmax(np.abs(t.positions)) < 20.0  # metres: inside any lab
    if sample is not None:
        frame, point, xyz, tol = sample
        for axis, v in enumerate(xyz):
            if v is not None:
                assert t.positions[frame, point, axis] == pytest.approx(v * scale, abs=tol * scale)
    for w in t.warnings:  # every finding is also a human warning
        assert isinstance(w, str) and w
    assert {f.message for f in t.findings} <= set(t.warnings)


@pytest.mark.parametrize("rel", sorted(FACTS))
def test_facts(trials, rel):
    fmt, m, f, rate, units, first, missing, first_name, sample = FACTS[rel]
    t = trials[rel]
    assert t.format == fmt
    assert (t.n_markers, t.n_frames) == (m, f)
    assert t.positions.shape == (f, m, 3) and t.positions.dtype == np.float64
    assert t.rate == pytest.approx(rate, rel=1e-6)
    assert t.units == units
    assert t.first_frame == first
    assert t.names[0] == first_name
    assert len(t.keywords) == m
    if missing is not None:
        assert int((~t.mask).sum()) == missing
    # NaN comes only as whole samples: a marker is either fully present or fully missing
    nan = np.isnan(t.positions)
    assert (nan.any(axis=2) == nan.all(axis=2)).all()
    if sample is not None:
        row, name, xyz = sample
        scale = MM if units == "mm" else 1.0
        tol = 1e-9 if fmt == "trc" else 1e-7  # binary formats store float32 (half ulp at 2 m)
        for axis, v in enumerate(xyz):
            if v is not None:
                assert t.marker(name)[row, axis] == pytest.approx(v * scale, abs=tol)


@pytest.mark.parametrize("rel", sorted(C3D_INVALID))
def test_c3d_invalid_samples_match_the_notes(trials, rel):
    t = trials[rel]
    derived = t.metadata["derived_points"].values()
    invalid = int((~t.mask).sum()) + sum(int(np.isnan(d).any(axis=1).sum()) for d in derived)
    assert invalid == C3D_INVALID[rel]


def test_time_columns_kept(trials):
    assert trials["btk/Anto.trc"].time[-1] == pytest.approx(1.27)
    assert trials["opensim/gait2392/subject01_static.trc"].time[-1] == pytest.approx(4.983)
    synth = trials["opensim/reference/core_ik_test/subject01_synthetic_marker_data.trc"]
    assert synth.time[0] == pytest.approx(0.4) and synth.time[-1] == pytest.approx(1.6)
    eform = trials["trc_quirks/dataWithEformat.trc"]
    assert eform.time[0] == pytest.approx(0.008342) and eform.time[-1] == pytest.approx(0.041708)
    walk = trials["opensim/c3d_trc_pair/std_walking2_markers.trc"]
    assert walk.time[-1] == pytest.approx(4.992)
    assert np.diff(walk.time)[-1] == pytest.approx(0.032)
    assert any("DataRate 250" in w for w in walk.warnings)


def test_no_warnings_on_clean_files(trials):
    for rel in (
        "btk/Anto.trc",
        "opensim/gait2392/subject01_walk1.trc",
        "trc_quirks/gait10dof18musc_walk_CRLF_line_ending.trc",
        "btk/PiG_Calibration-FlatFoot-Full.c3d",
        "opensim/c3d_trc_pair/walking2.c3d",
    ):
        assert trials[rel].warnings == (), rel


def test_trb_says_it_assumed_millimetres(trials):
    for _rel, t in trials.items():
        if t.format == "trb":
            assert any("millimetres assumed" in w for w in t.warnings)


def test_keywords_come_from_the_given_vocabulary(shared_data):
    class Stub:
        def keywords_for(self, names):
            return tuple("KW_" + n if n.startswith("R.") else None for n in names)

    for rel in ("btk/Anto.trc", "btk/Anto.trb"):
        t = read_trial(shared_data / rel, vocabulary=Stub())
        assert t.keywords[0] == "KW_R.Poignee" and t.keywords[2] is None
    c = read_trial(shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d", vocabulary=Stub())
    assert c.keywords == (None,) * 35


def test_read_trial_selects_one_subject_of_a_multi_subject_c3d(shared_data):
    both = read_trial(shared_data / "c3d_vendors/Vicon.c3d")
    boite = read_trial(shared_data / "c3d_vendors/Vicon.c3d", subject="boite")
    assert both.subject == "Daphnee" and boite.subject == "boite"
    assert boite.n_markers == 8 and not any(":" in n for n in boite.names)
