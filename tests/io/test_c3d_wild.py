"""C3D from every vendor and processor: decoders cross-checked on real files.

* The c3d.org sample suites hold one recording written by PC (Intel), SGI
  (MIPS, big-endian) and DEC (VAX floats) processors: they give equal Trials.
* The project's decoder and ezc3d give identical Trials on every shared file
  ezc3d reads correctly; where ezc3d drifts (no ANALOG:RATE, a parameter name
  with a space), the trajectories prove which one is right.
* VAX F-float conversion is exact (bit patterns), unlike a float32 shortcut.
* Labels: Cortex/EVaRT names from DESCRIPTIONS equal the TRC export; Vicon
  subject prefixes without SUBJECTS:LABEL_PREFIXES are stripped (issue 14 item 18).
"""

from __future__ import annotations

import dataclasses
import logging
import struct
import sys

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import UnreadableTrialError
from pipeline.io import c3d as c3d_mod
from pipeline.io.c3d import read_c3d
from pipeline.io.c3d_guard import check_c3d_structure, decode_floats

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)
W = "wild/c3d/c3d.org_"

#: one recording per group, written by different processors / in different storages
TWINS = [
    ("sample01_Eb015pi.c3d", "sample01_Eb015si.c3d", "sample01_Eb015vi.c3d"),  # integer
    ("sample01_Eb015pr.c3d", "sample01_Eb015sr.c3d", "sample01_Eb015vr.c3d"),  # float
    ("sample02_pc_real.c3d", "sample02_sgi_real.c3d", "sample02_Dec_real.c3d"),
    ("sample02_pc_int.c3d", "sample02_sgi_int.c3d"),
    ("sample08_TESTAPI.c3d", "sample08_TESTBPI.c3d", "sample08_TESTCPI.c3d", "sample08_TESTDPI.c3d"),
    ("sample10_TYPE-2.C3D", "sample10_TYPE-4.C3D"),
]


@pytest.mark.parametrize("group", TWINS, ids=lambda g: g[0].split("_")[0] + "/" + g[0].split("_")[-1])
def test_processor_twins_give_equal_trials(shared_data, group):
    trials = [read_trial(shared_data / (W + f)) for f in group]
    ref = trials[0]
    for f, t in zip(group[1:], trials[1:]):
        assert t.names == ref.names and t.rate == ref.rate and t.first_frame == ref.first_frame, f
        assert t.units == ref.units
        np.testing.assert_array_equal(t.positions, ref.positions, err_msg=f)


def test_big_endian_twins_are_decoded_by_the_project(shared_data):
    t = read_trial(shared_data / (W + "sample01_Eb015sr.c3d"))
    assert t.metadata["processor"] == "mips" and t.metadata["decoder"] == "project"
    f = t.finding("big_endian_converted")
    assert f.details == {"processor": "mips"} and f.message in t.warnings


def test_dec_integer_twin_differs_by_one_count_where_btk_says(shared_data):
    """DEC_INT stores RSK1 frame 16 Y one count above pc_int (BTK's tests assert both values)."""
    pc = read_trial(shared_data / (W + "sample02_pc_int.c3d"))
    dec = read_trial(shared_data / (W + "sample02_DEC_INT.C3D"))
    scale = abs(pc.metadata["point_scale"]) * 1e-3
    diff = np.abs(dec.positions - pc.positions)
    assert np.nanmax(diff) == pytest.approx(scale, rel=1e-9)  # one count at most
    assert dec.positions[16, 3, 1] * 1e3 == pytest.approx(523.8418, abs=1e-4)
    assert pc.positions[16, 3, 1] * 1e3 == pytest.approx(523.5606, abs=1e-4)


def test_a_lying_processor_byte_is_detected(tmp_path, shared_data):
    """A big-endian file whose processor byte says Intel: read as big-endian, with a finding."""
    raw = bytearray((shared_data / (W + "sample02_sgi_real.c3d")).read_bytes())
    poff = (raw[0] - 1) * 512
    assert raw[poff + 3] == 86
    raw[poff + 3] = 84
    p = tmp_path / "lie.c3d"
    p.write_bytes(bytes(raw))
    t = read_trial(p)
    ref = read_trial(shared_data / (W + "sample02_pc_real.c3d"))
    np.testing.assert_array_equal(t.positions, ref.positions)
    assert any("processor byte says intel" in w for w in t.warnings)


def test_truncated_big_endian_file_keeps_its_frames(tmp_path, shared_data):
    src = shared_data / (W + "sample02_sgi_real.c3d")
    lay = check_c3d_structure(src)
    p = tmp_path / "cut.c3d"
    p.write_bytes(src.read_bytes()[: lay.data_offset + 30 * lay.frame_bytes + 7])
    t = read_trial(p)
    full = read_trial(src)
    assert t.n_frames == 30 and t.finding("truncated").details == {"declared_frames": 89, "frames": 30}
    np.testing.assert_array_equal(t.positions, full.positions[:30])


# --------------------------------------------------------------------------- ezc3d vs ours
def _ezc3d_files(shared_data):
    out = []
    for p in sorted(shared_data.rglob("*")):
        if p.suffix.lower() == ".c3d":
            try:
                t = read_trial(p)
            except UnreadableTrialError:
                continue
            if t.metadata["decoder"] == "ezc3d":
                out.append(p.relative_to(shared_data).as_posix())
    return out


def test_project_decoder_equals_ezc3d_wherever_ezc3d_reads(shared_data, monkeypatch):
    files = _ezc3d_files(shared_data)
    assert len(files) >= 30
    for rel in files:
        a = read_c3d(shared_data / rel)
        real = c3d_mod.check_c3d_structure
        monkeypatch.setattr(
            c3d_mod, "check_c3d_structure", lambda p: dataclasses.replace(real(p), ezc3d_safe=False)
        )
        b = read_c3d(shared_data / rel)
        monkeypatch.undo()
        assert b.metadata["decoder"] == "project"
        assert (a.names, a.rate, a.first_frame, a.units, a.subject) == (
            b.names,
            b.rate,
            b.first_frame,
            b.units,
            b.subject,
        ), rel
        np.testing.assert_array_equal(a.positions, b.positions, err_msg=rel)
        assert a.metadata["derived_point_types"] == b.metadata["derived_point_types"], rel
        for k, v in a.metadata["derived_points"].items():
            np.testing.assert_array_equal(v, b.metadata["derived_points"][k], err_msg=f"{rel} {k}")
        assert a.metadata["processing"] == b.metadata["processing"], rel
        assert a.events == b.events, rel
        assert a.warnings == b.warnings, rel


@pytest.mark.parametrize(
    "name",
    ["wild/c3d/c3d.org_sample28_type1.C3D", "wild/c3d/others_561xxa01_anonym.C3D"],
)
def test_where_ezc3d_drifts_the_project_decoder_is_right(shared_data, name):
    """ezc3d reads these with a wrong frame stride (6 analog words dropped for want of
    ANALOG:RATE; ANALOG:USED lost behind parameter names with spaces): after frame 0
    its points jump by metres from frame to frame.  Ours move by centimetres."""
    import ezc3d

    p = shared_data / name
    t = read_trial(p)
    assert t.finding("bad_formatting_fallback") is not None and t.metadata["decoder"] == "project"
    lay = check_c3d_structure(p)
    assert (
        lay.frame_bytes * lay.frames
        <= p.stat().st_size - lay.data_offset
        < lay.frame_bytes * lay.frames + 512
    )
    ez = np.asarray(ezc3d.c3d(str(p))["data"]["points"])[:3].transpose(2, 1, 0) * 1e-3
    ez[(ez == 0).all(axis=2)] = np.nan
    ours_step = np.nanpercentile(np.linalg.norm(np.diff(t.positions, axis=0), axis=2), 99)
    ez_step = np.nanpercentile(np.linalg.norm(np.diff(ez, axis=0), axis=2), 99)
    assert ours_step < 0.06 and ez_step > 0.3


def test_bkin_robot_hands_are_decoded_in_their_plane(shared_data):
    """BKIN (KINARM robot) writes a group description length > 127, which ezc3d refuses
    (and with ignore_bad_formatting=True it returns 1.0 for every coordinate, in 26 s).
    The two hand points of this planar robot have Z = 0 exactly in every frame: any
    misaligned frame stride would break that."""
    t = read_trial(shared_data / (W + "sample22_BKINtechnologies.c3d"))
    assert t.names == ("Right_Hand", "Left_Hand") and t.units == "m" and t.n_frames == 5065
    assert (t.positions[:, :, 2] == 0).all() and t.mask.all()
    assert 0.3 < np.ptp(t.positions[:, 0, 0]) < 1.0  # the right hand reaches across the workspace


# --------------------------------------------------------------------------- VAX floats
def _vax_bytes(sign: int, exp: int, frac: int) -> bytes:
    hi = (sign << 15) | (exp << 7) | (frac >> 16)
    return struct.pack("<HH", hi, frac & 0xFFFF)


@pytest.mark.parametrize(
    "sign,exp,frac,value",
    [
        (0, 129, 0, 1.0),
        (1, 129, 0, -1.0),
        (0, 128, 0, 0.5),
        (0, 130, 0x400000, 3.0),
        (0, 0, 0, 0.0),
        (0, 1, 0, 2.0**-128),  # float32 cannot hold these (exponent - 2 < 1): exact in float64
        (1, 2, 0x7FFFFF, -(2.0**-127) * (1 - 2.0**-24) * 2),
        (0, 255, 0x7FFFFF, (1 - 2.0**-24) * 2.0**127),
    ],
)
def test_vax_f_floats_are_exact(sign, exp, frac, value):
    assert decode_floats(_vax_bytes(sign, exp, frac), "dec")[0] == value


def test_vax_reserved_operand_is_nan():
    assert np.isnan(decode_floats(_vax_bytes(1, 0, 5), "dec")[0])


def test_vax_decoding_equals_ieee_for_every_normal_float32():
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**32, 200_000, dtype=np.uint64).astype(np.uint32)
    ieee = bits.view(np.float32)
    e = (bits >> 23) & 0xFF
    keep = (e >= 1) & (e <= 252)  # VAX exponent e + 2 must fit in 8 bits
    bits, ieee = bits[keep], ieee[keep]
    vax = bits + np.uint32(2 << 23)  # same fraction, exponent + 2 (bias 128, hidden 0.1)
    words = np.stack([(vax >> 16).astype("<u2"), (vax & 0xFFFF).astype("<u2")], axis=1)
    np.testing.assert_array_equal(decode_floats(words.tobytes(), "dec"), ieee.astype(np.float64))


# --------------------------------------------------------------------------- labels
def test_cortex_names_are_the_descriptions_like_its_trc_export(shared_data):
    c = read_trial(shared_data / "wild/c3d/others_Res16bits.c3d")
    t = read_trial(shared_data / "wild/trc/Res16bits.trc")
    assert c.names == t.names  # LABELS are 4-letter short names (RCOU twice ...)
    np.testing.assert_array_equal(np.isnan(c.positions), np.isnan(t.positions))
    assert np.nanmax(np.abs(c.positions - t.positions)) <= 0.5e-5 * 1e-3 + 1e-12  # TRC's 5 decimals


def test_evart_repeated_labels_become_their_descriptions(shared_data):
    t = read_trial(shared_data / (W + "sample21_sample21.c3d"))
    assert (
        "R.Knee.Lateral" in t.names and "R.Knee.Medial" in t.names and t.finding("duplicate_labels") is None
    )


def test_repeated_labels_without_descriptions_keep_every_column(shared_data):
    t = read_trial(shared_data / "wild/c3d/others_561xxa01_anonym.C3D")
    f = t.finding("duplicate_labels")
    assert sorted(f.details["columns"]["r should"]) == ["r should", "r should#2"] and t.n_markers == 34
    for label, cols in f.details["columns"].items():
        counts = [t.mask[:, t.names.index(c)].sum() for c in cols]
        bare = t.names.index(label)
        assert f.details["keyword_column"][label] == bare
        assert t.mask[:, bare].sum() == max(counts)
        assert t.keywords[t.names.index(label + "#2")] is None


def _prefixed(tmp_path, labels, subjects=None, name="p.c3d"):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_c3d import XYZ, _chars, _write, build_c3d

    extra = []
    if subjects is not None:
        extra += [("SUBJECTS", "USES_PREFIXES", 2, (), struct.pack("<h", subjects[0]))]
        if subjects[1]:
            extra += [("SUBJECTS", "NAMES", -1, (len(subjects[1]), 1), subjects[1].encode())]
    width = max(len(s) for s in labels)
    extra += [("POINT", "LABELS", -1, (width, 3), _chars(labels, width))]
    return _write(tmp_path, build_c3d(XYZ, labels, extra=extra), name)


def test_undeclared_subject_prefix_is_stripped(tmp_path):
    """Issue 14 item 18: USES_PREFIXES = 1 without SUBJECTS:LABEL_PREFIXES."""
    t = read_c3d(_prefixed(tmp_path, ["Pat:RASI", "Pat:LASI", "Pat:SACR"], (1, "Patient_01")))
    assert t.names == ("RASI", "LASI", "SACR") and t.subject == "Patient_01"
    f = t.finding("prefix_stripped")
    assert f.details == {"prefixes": ("Pat:",), "count": 3}
    assert t.keywords[0] is not None  # RASI is a keyword again
    t = read_c3d(_prefixed(tmp_path, ["Pat:RASI", "Pat:LASI", "Pat:SACR"], None, "none.c3d"))
    assert t.names == ("RASI", "LASI", "SACR") and t.subject == "Pat"


def test_prefix_kept_when_the_file_says_it_uses_none(tmp_path):
    t = read_c3d(_prefixed(tmp_path, ["Pat:RASI", "Pat:LASI", "Pat:SACR"], (0, "")))
    assert t.names == ("Pat:RASI", "Pat:LASI", "Pat:SACR") and t.finding("prefix_stripped") is None
    assert any("carry the prefix 'Pat:'" in w for w in t.warnings)


def test_two_undeclared_prefixes_are_two_subjects(tmp_path):
    t = read_c3d(_prefixed(tmp_path, ["Ann:RASI", "Ann:LASI", "Bob:RASI"], (1, "")))
    assert t.subject == "Ann" and t.names == ("RASI", "LASI", "Bob:RASI")
    assert read_c3d(
        _prefixed(tmp_path, ["Ann:RASI", "Ann:LASI", "Bob:RASI"], (1, ""), "b.c3d"), subject="Bob"
    ).names == ("RASI",)


@pytest.mark.parametrize(
    "unit,factor,standard",
    [
        ("mm", 1e-3, True),
        ("MM", 1e-3, True),
        ("millimeters", 1e-3, True),
        ("mete", 1.0, False),
        ("[mm]", 1e-3, False),
        ("cm", 1e-2, True),
    ],
)
def test_c3d_unit_spellings(tmp_path, unit, factor, standard):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_c3d import LABELS, XYZ, _write, build_c3d

    u = unit.encode()
    t = read_c3d(_write(tmp_path, build_c3d(XYZ, LABELS, extra=[("POINT", "UNITS", -1, (len(u),), u)])))
    np.testing.assert_allclose(t.positions, XYZ * factor)
    assert (t.finding("units_spelling") is None) == standard


@pytest.mark.parametrize("how", ["TRIAL:ACTUAL_END_FIELD", "POINT:LONG_FRAMES"])
def test_more_than_65535_frames(tmp_path, how):
    """Header words and POINT:FRAMES are 16-bit: the count comes from TRIAL or LONG_FRAMES."""
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_c3d import _write, build_c3d

    f = 70_000
    xyz = np.zeros((f, 1, 3))
    xyz[:, 0, 0] = np.arange(f) * 1e-3 + 1.0
    xyz[:, 0, 1:] = 500.0
    extra = [("POINT", "FRAMES", 2, (), struct.pack("<h", -1))]
    if how == "POINT:LONG_FRAMES":
        extra.append(("POINT", "LONG_FRAMES", 4, (), struct.pack("<f", f)))
    else:
        extra += [
            ("TRIAL", "ACTUAL_START_FIELD", 2, (2,), struct.pack("<hh", 1, 0)),
            ("TRIAL", "ACTUAL_END_FIELD", 2, (2,), struct.pack("<HH", f & 0xFFFF, f >> 16)),
        ]
    data = build_c3d(xyz, ["M"], extra=extra, header={5: 65535})
    t = read_c3d(_write(tmp_path, data))
    assert t.n_frames == f
    np.testing.assert_allclose(t.positions[:, 0, 0], xyz[:, 0, 0] * 1e-3)


def test_without_ezc3d_the_project_decoder_reads(shared_data, monkeypatch):
    """ezc3d is a compiled extension: where it cannot load, C3D still reads (and says so)."""
    p = shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d"
    ref = read_c3d(p)
    monkeypatch.setitem(sys.modules, "ezc3d", None)  # import ezc3d -> ImportError
    t = read_c3d(p)
    assert t.metadata["decoder"] == "project" and t.findings == ()  # the environment, not the file
    assert any("ezc3d cannot be loaded" in w for w in t.warnings)
    np.testing.assert_array_equal(t.positions, ref.positions)
    assert t.names == ref.names
