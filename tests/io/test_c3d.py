"""C3D: marker semantics on the real files, writer round trip, and the structural guard.

``build_c3d`` writes a minimal Intel C3D from scratch so that each hostile
header can be made exactly (ezc3d's own writer would refuse or repair it).
"""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import MarkerSetError, UnreadableTrialError
from pipeline.io import c3d as c3d_mod
from pipeline.io.c3d import check_c3d_structure, read_c3d, write_c3d
from pipeline.io.trial import Trial

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)
PIG_CAL = "btk/PiG_Calibration-FlatFoot-Full.c3d"
PIG_MOT = "btk/PiG_Motion-FlatFoot-Full.c3d"


# --------------------------------------------------------------------------- builder
def _record(gid: int, name: str, body: bytes) -> bytes:
    n = name.encode()
    return struct.pack("<bb", len(n), gid) + n + struct.pack("<H", 2 + len(body)) + body


def _param(gid, name, ptype, dims, payload, desc=b"") -> bytes:
    body = struct.pack("<bb", ptype, len(dims)) + bytes(dims) + payload
    return _record(gid, name, body + struct.pack("<b", len(desc)) + desc)


def _chars(strings, width):
    return b"".join(s.encode().ljust(width) for s in strings)


def build_c3d(
    xyz,
    labels,
    *,
    rate=100.0,
    first=1,
    extra=(),
    drop=(),
    header=None,
    proc=84,
    raw_params=None,
    residual=None,
    pad_data=0,
    analog_words=0,
):
    """Bytes of a float C3D holding ``xyz`` ``(F, N, 3)`` (file units, mm).

    ``extra``: (group, name, type, dims, payload) records appended (or
    replacing a default with the same name); ``drop``: default names left out;
    ``analog_words``: float analog samples stored after each frame's points.
    """
    f, n = xyz.shape[:2]
    width = max(4, max(len(s) for s in labels))
    params = {
        ("POINT", "USED"): (2, (), struct.pack("<h", n)),
        ("POINT", "RATE"): (4, (), struct.pack("<f", rate)),
        ("POINT", "SCALE"): (4, (), struct.pack("<f", -1.0)),
        ("POINT", "FRAMES"): (2, (), struct.pack("<H", f & 0xFFFF)),
        ("POINT", "LABELS"): (-1, (width, n), _chars(labels, width)),
        ("POINT", "UNITS"): (-1, (2,), b"mm"),
        ("ANALOG", "USED"): (2, (), struct.pack("<h", 0)),
        ("ANALOG", "RATE"): (4, (), struct.pack("<f", 0.0)),
    }
    for key in drop:
        params.pop(key)
    for g, name, ptype, dims, payload in extra:
        params[(g, name)] = (ptype, dims, payload)
    groups = list(dict.fromkeys(g for g, _ in params))
    body = b"".join(_record(-(k + 1), g, b"\x00") for k, g in enumerate(groups))
    body += b"".join(_param(groups.index(g) + 1, name, *v) for (g, name), v in params.items())
    if raw_params is not None:
        body = raw_params(body)
    section = bytes([1, 0x50, 0, proc]) + body + b"\x00" * 8
    section += b"\x00" * (-len(section) % 512)
    blocks = len(section) // 512
    section = section[:2] + bytes([blocks]) + section[3:]
    data_block = 2 + blocks
    hdr = bytearray(512)
    hdr[0], hdr[1] = 2, 0x50
    struct.pack_into("<HHHHH", hdr, 2, n, 0, first, min(first + f - 1, 0xFFFF), 10)
    struct.pack_into("<f", hdr, 12, -1.0)
    struct.pack_into("<HH", hdr, 16, data_block, 0)
    struct.pack_into("<f", hdr, 20, rate)
    for word, value in (header or {}).items():
        struct.pack_into("<H", hdr, 2 * (word - 1), value)
    res = np.zeros((f, n)) if residual is None else residual
    rec = np.concatenate([xyz, res[..., None]], axis=2).astype("<f4").reshape(f, 4 * n)
    # analog_words float32 analog samples after the points of each frame
    rec = np.concatenate([rec, np.zeros((f, analog_words), "<f4")], axis=1).astype("<f4").tobytes()
    data = rec + b"\x00" * (pad_data + (-len(rec) % 512))
    return bytes(hdr) + section + data


XYZ = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3) * 10 + 100
LABELS = ["A", "B", "C"]


def _write(tmp_path, data, name="b.c3d"):
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_builder_makes_a_readable_file(tmp_path):
    t = read_c3d(_write(tmp_path, build_c3d(XYZ, LABELS, first=7)))
    assert t.names == ("A", "B", "C") and t.first_frame == 7 and t.rate == 100.0
    np.testing.assert_allclose(t.positions, XYZ * 1e-3)


# --------------------------------------------------------------------------- real files
def _raw_point(path, frame, point):
    """X, Y, Z, 4th word of one float sample, decoded straight from the file bytes."""
    b = path.read_bytes()
    n_points, analog_words = struct.unpack_from("<HH", b, 2)
    data = (struct.unpack_from("<H", b, 16)[0] - 1) * 512
    stride = n_points * 16 + analog_words * 4
    return struct.unpack_from("<4f", b, data + frame * stride + point * 16)


def test_values_equal_the_raw_file(shared_data):
    p = shared_data / PIG_CAL
    t = read_c3d(p)
    labels = list(t.metadata["labels"])
    for frame in (0, 50, 93):
        x, y, z, _ = _raw_point(p, frame, 0)  # LFHD is point 0
        assert t.marker("LFHD")[frame] == pytest.approx(np.array([x, y, z]) * 1e-3, abs=1e-12)
    assert labels[0] == "LFHD"


def test_plug_in_gait_outputs_are_not_markers(shared_data):
    cal = read_c3d(shared_data / PIG_CAL)
    kinds = cal.metadata["derived_point_types"]
    assert sum(k == "bone" for k in kinds.values()) == 76
    assert sum(k == "angle" for k in kinds.values()) == 26
    assert not set(kinds) & set(cal.names)
    d = cal.metadata["derived_points"]
    for name in ("LFEP", "RFEP", "LFEO", "LTIO", "LHUP", "LHUO", "LRAO", "PELO", "HEDA"):
        assert kinds[name] == "bone" and d[name].shape == (94, 3)
        assert 0.0 < np.linalg.norm(d[name][0]) < 3.0  # metres, inside the lab
    assert kinds["LHipAngles"] == "angle"
    assert np.abs(d["LHipAngles"]).max() < 180  # degrees, left raw
    mot = read_c3d(shared_data / PIG_MOT)
    mk = mot.metadata["derived_point_types"]
    assert {k: sum(v == k for v in mk.values()) for k in set(mk.values())} == {
        "bone": 76,
        "centre_of_mass": 2,
        "angle": 26,
        "force": 20,
        "moment": 18,
        "power": 16,
    }
    assert mot.n_markers == 35 and mot.names[-1] == "LFHD"
    assert mk["CentreOfMass"] == "centre_of_mass" and mk["CentreOfMassFloor"] == "centre_of_mass"


def test_bone_points_converted_from_the_raw_file(shared_data):
    p = shared_data / PIG_CAL
    t = read_c3d(p)
    labels = read_trial(p).metadata["labels"]
    assert labels == t.metadata["labels"]
    import ezc3d

    all_labels = ezc3d.c3d(str(p))["parameters"]["POINT"]["LABELS"]["value"]
    k = all_labels.index("LFEP")
    x, y, z, _ = _raw_point(p, 10, k)
    assert t.metadata["derived_points"]["LFEP"][10] == pytest.approx(np.array([x, y, z]) * 1e-3, abs=1e-12)


def test_processing_parameters(shared_data):
    cal = read_c3d(shared_data / PIG_CAL).metadata["processing"]
    mot = read_c3d(shared_data / PIG_MOT).metadata["processing"]
    assert cal["Bodymass"] == 47.5 and cal["Height"] == 1505.0
    assert cal["LLegLength"] == 800.0 and cal["RKneeWidth"] == 105.0
    assert cal["InterAsisDistance"] == 0.0
    assert mot["InterAsisDistance"] == pytest.approx(199.90, abs=0.01)
    assert mot["LAsisTrocanterDistance"] == pytest.approx(54.48, abs=0.01)
    assert "PelvisOffset" in mot and "PelvisOffset" not in cal


def test_two_subjects(shared_data):
    p = shared_data / "c3d_vendors/Vicon.c3d"
    t = read_c3d(p)
    assert t.subject == "Daphnee"
    subj = t.metadata["subjects"]
    assert subj.count("Daphnee") == 43 and subj.count("boite") == 8
    assert [n for n in t.names if ":" in n] == [
        f"boite:{n}"
        for n in (
            "gauche_ext",
            "gauche_int",
            "droite_int",
            "droite_ext",
            "avant_gauche",
            "avant_droit",
            "arriere_droit",
            "arriere_gauche",
        )
    ]
    assert "ASISr" in t.names
    assert any("2 subjects" in w for w in t.warnings)
    box = read_c3d(p, subject="boite")
    assert box.subject == "boite" and box.n_markers == 8 and box.names[0] == "gauche_ext"
    np.testing.assert_array_equal(box.marker("gauche_ext"), t.marker("boite:gauche_ext"))
    with pytest.raises(MarkerSetError, match="Daphnee"):
        read_c3d(p, subject="nobody")


def test_bts_labels_and_no_subject(shared_data):
    t = read_c3d(shared_data / "c3d_vendors/BTS.c3d")
    assert t.names[:4] == ("c7", "r should", "l should", "sacrum")
    assert t.subject is None and t.metadata["manufacturer"] == {}


def test_walking2_matches_its_trc_export(shared_data):
    c = read_c3d(shared_data / "opensim/c3d_trc_pair/walking2.c3d")
    t = read_trial(shared_data / "opensim/c3d_trc_pair/std_walking2_markers.trc")
    assert c.names == t.names and c.subject == "Treadmill"
    rows = np.round(t.time * 250).astype(int)  # 0, 10, ..., 1240, 1248
    assert rows[-1] == 1248
    np.testing.assert_array_equal(np.isnan(c.positions[rows]), np.isnan(t.positions))
    assert np.nanmax(np.abs(c.positions[rows] - t.positions)) <= 0.05e-3 + 1e-9


# --------------------------------------------------------------------------- semantics
def test_invalid_sample_conventions(tmp_path):
    xyz = XYZ.copy()
    xyz[0, 1] = 0.0  # valid residual, exact zeros
    xyz[1, 2] = 9999999.0  # Cortex "missing"
    res = np.zeros((2, 3))
    res[1, 0] = -1.0  # c3d.org invalid
    t = read_c3d(_write(tmp_path, build_c3d(xyz, LABELS, residual=res)))
    assert t.mask.tolist() == [[True, False, True], [False, True, False]]
    assert any("(0, 0, 0)" in w for w in t.warnings)
    assert any("9999999" in w for w in t.warnings)


def test_motion_analysis_descriptions(tmp_path):
    descr = ["R.ASIS", "L.ASIS", ""]
    extra = [
        ("POINT", "DESCRIPTIONS", -1, (6, 3), _chars(descr, 6)),
        ("MANUFACTURER", "COMPANY", -1, (20,), b"Motion Analysis Corp"),
    ]
    t = read_c3d(_write(tmp_path, build_c3d(XYZ, ["M001", "M002", "M003"], extra=extra)))
    assert t.names == ("R.ASIS", "L.ASIS", "M003")
    assert any("DESCRIPTIONS" in w for w in t.warnings)
    plain = read_c3d(_write(tmp_path, build_c3d(XYZ, ["M001", "M002", "M003"], extra=extra[:1]), "plain.c3d"))
    assert plain.names == ("M001", "M002", "M003")  # not Motion Analysis: labels


def test_units_missing_inferred_or_unknown(tmp_path):
    t = read_c3d(_write(tmp_path, build_c3d(XYZ * 10, LABELS, drop=[("POINT", "UNITS")])))
    assert t.units == "mm" and any("inferred 'mm'" in w for w in t.warnings)
    t = read_c3d(_write(tmp_path, build_c3d(XYZ, LABELS, extra=[("POINT", "UNITS", -1, (2,), b"cm")])))
    np.testing.assert_allclose(t.positions, XYZ * 1e-2)
    with pytest.raises(UnreadableTrialError, match="unit"):
        read_c3d(_write(tmp_path, build_c3d(XYZ, LABELS, extra=[("POINT", "UNITS", -1, (2,), b"ft")])))


def test_integer_storage_uses_point_scale(tmp_path, shared_data):
    """An integer C3D (positive POINT:SCALE) holds int16 = value / scale."""
    src = read_trial(shared_data / "trc_quirks/exampleFormat.trc")
    pf = write_c3d(tmp_path / "float.c3d", src)
    lay = check_c3d_structure(pf)
    b = bytearray(pf.read_bytes())
    scale = 0.1  # mm per count
    data = np.frombuffer(
        bytes(b[lay.data_offset : lay.data_offset + lay.frames * lay.points * 16]), "<f4"
    ).reshape(lay.frames, lay.points, 4)
    ok = data[..., 3] >= 0
    ints = np.zeros(data.shape, "<i2")
    ints[..., :3] = np.where(ok[..., None], np.round(data[..., :3] / scale), 0)
    ints[..., 3] = np.where(ok, 0, -1)
    struct.pack_into("<f", b, 12, scale)
    struct.pack_into("<f", b, lay.parameters[("POINT", "SCALE")][3], scale)
    pi = _write(tmp_path, bytes(b[: lay.data_offset]) + ints.tobytes() + bytes(512), "int.c3d")
    t = read_c3d(pi)
    np.testing.assert_array_equal(t.mask, src.mask)
    assert np.nanmax(np.abs(t.positions - src.positions)) <= 0.5 * scale * 1e-3 + 1e-9
    assert t.metadata["point_scale"] == pytest.approx(scale)


# --------------------------------------------------------------------------- writer
def test_write_read_round_trip(tmp_path, shared_data):
    src = read_trial(shared_data / "trc_quirks/dataWithNaNsOfDifferentCases.trc")
    src = src.replace(first_frame=30, subject="S01", time=None)
    back = read_c3d(write_c3d(tmp_path / "rt.c3d", src))
    assert back.names == src.names and back.subject == "S01"
    assert back.first_frame == 30 and back.rate == src.rate and back.units == "mm"
    np.testing.assert_array_equal(back.mask, src.mask)
    # float32 storage in mm: relative error below 2^-24
    np.testing.assert_allclose(back.positions, src.positions, rtol=1e-7, atol=1e-9)
    assert back.warnings == ()


def test_write_more_than_255_markers(tmp_path):
    rng = np.random.default_rng(4)
    names = tuple(f"M{i:03d}" for i in range(300))
    pos = rng.uniform(-1, 2, (4, 300, 3))
    pos[2, 299] = np.nan
    t = Trial(
        path=tmp_path / "x", format="trc", names=names, keywords=(None,) * 300, positions=pos, rate=120.0
    )
    back = read_c3d(write_c3d(tmp_path / "many.c3d", t))
    assert back.names == names  # LABELS + LABELS2
    np.testing.assert_allclose(back.positions, pos, rtol=1e-7, atol=1e-9)


# --------------------------------------------------------------------------- guard
def _u16(v):
    return struct.pack("<H", v)


#: headers ezc3d could crash, hang or over-allocate on, that hold nothing readable: our error
HOSTILE_REFUSED = {
    "POINT:USED beyond the data": (dict(extra=[("POINT", "USED", 2, (), _u16(32000))]), "truncated"),
    "last frame before first": (
        dict(header={4: 50, 5: 3}, extra=[("POINT", "FRAMES", 2, (), _u16(0))]),
        "impossible",
    ),
    "data start beyond the file": (dict(header={9: 4000}), "data start"),
    "group id 0": (dict(raw_params=lambda b: _record(0, "X", b"\x00") + b), "group id 0"),
    "first record of an unknown type": (
        dict(raw_params=lambda b: _param(1, "JUNK", 3, (1,), b"\x00\x00\x00") + b),
        "type 3",
    ),
}

#: headers ezc3d must not see, repaired by the lenient decoder: the three points come out
#: right, with the finding codes listed (BTK reads these the same way)
HOSTILE_READ = {
    "empty POINT:USED": (dict(extra=[("POINT", "USED", 2, (0,), b"")]), {"bad_formatting_fallback"}),
    "text POINT:USED": (dict(extra=[("POINT", "USED", -1, (2,), b"10")]), {"bad_formatting_fallback"}),
    "float POINT:USED": (
        dict(extra=[("POINT", "USED", 4, (), struct.pack("<f", 3.0))]),
        {"bad_formatting_fallback"},
    ),
    "CHAR without dimensions": (dict(extra=[("POINT", "JUNK", -1, (), b"x")]), {"bad_formatting_fallback"}),
    "255^7 values": (dict(extra=[("POINT", "JUNK", 4, (255,) * 7, b"")]), {"bad_formatting_fallback"}),
    "8 dimensions": (dict(extra=[("POINT", "JUNK", 1, (1,) * 8, b"\x00")]), {"bad_formatting_fallback"}),
    "bad type": (dict(extra=[("POINT", "JUNK", 3, (1,), b"\x00\x00\x00")]), {"bad_formatting_fallback"}),
    "negative description length": (
        dict(extra=[("POINT", "JUNK", 1, (1,), b"\x00")], raw_params=lambda b: b[:-1] + b"\x80"),
        {"bad_formatting_fallback"},
    ),
    "POINT:FRAMES -1": (
        dict(extra=[("POINT", "FRAMES", 2, (), struct.pack("<h", -1))]),
        {"bad_formatting_fallback"},
    ),
    "POINT:FRAMES huge": (dict(extra=[("POINT", "FRAMES", 2, (), _u16(30000))]), {"bad_formatting_fallback"}),
    "POINT:FRAMES beyond the data": (
        dict(extra=[("POINT", "FRAMES", 2, (), _u16(20))]),
        {"bad_formatting_fallback"},
    ),
    "NaN rate": (
        dict(extra=[("POINT", "RATE", 4, (), struct.pack("<f", np.nan))]),
        {"bad_formatting_fallback"},
    ),
    "huge analog ratio": (
        dict(
            extra=[
                ("ANALOG", "RATE", 4, (), struct.pack("<f", 9e6)),
                ("POINT", "RATE", 4, (), struct.pack("<f", 100.0)),
            ]
        ),
        set(),
    ),
    "ANALOG:SCALE shorter than USED": (
        dict(
            extra=[
                ("ANALOG", "USED", 2, (), _u16(2)),
                ("ANALOG", "RATE", 4, (), struct.pack("<f", 100.0)),
                ("ANALOG", "SCALE", 4, (1,), struct.pack("<f", 1.0)),
                ("ANALOG", "OFFSET", 2, (2,), bytes(4)),
            ],
            analog_words=2,
        ),
        set(),
    ),
    "ROTATION without RATIO": (
        dict(extra=[("ROTATION", "USED", 2, (), _u16(1)), ("ROTATION", "DATA_START", 2, (), _u16(9))]),
        set(),
    ),
    "little-endian data with the MIPS processor byte": (dict(proc=86), {"bad_formatting_fallback"}),
    "next pointer off by one": (
        dict(
            raw_params=lambda b: (
                b[:7]
                + _u16(  # group POINT's
                    struct.unpack_from("<H", b, 7)[0] + 1
                )
                + b[9:]
            )
        ),
        {"bad_formatting_fallback"},
    ),
}


def _no_ezc3d(monkeypatch):
    def never(path):
        raise AssertionError("ezc3d must not see this file")

    monkeypatch.setattr(c3d_mod, "_open_ezc3d", never)


@pytest.mark.parametrize("case", sorted(HOSTILE_REFUSED))
def test_guard_refuses_hostile_headers_before_ezc3d(tmp_path, monkeypatch, case):
    kwargs, needle = HOSTILE_REFUSED[case]
    p = _write(tmp_path, build_c3d(XYZ, LABELS, **kwargs))
    _no_ezc3d(monkeypatch)
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    assert needle in str(e.value) and str(p) in str(e.value) and e.value.fix


@pytest.mark.parametrize("case", sorted(HOSTILE_READ))
def test_hostile_headers_are_repaired_without_ezc3d(tmp_path, monkeypatch, case):
    kwargs, codes = HOSTILE_READ[case]
    p = _write(tmp_path, build_c3d(XYZ, LABELS, **kwargs))
    _no_ezc3d(monkeypatch)
    t = read_trial(p)
    assert t.names == tuple(LABELS) and t.metadata["decoder"] == "project"
    np.testing.assert_allclose(t.positions, XYZ * 1e-3)
    assert t.rate == 100.0 and t.units == "mm"
    assert {f.code for f in t.findings} - {"header_mismatch"} == codes, t.warnings


def test_ezc3d_refusal_falls_back_to_the_project_decoder(tmp_path, monkeypatch):
    p = _write(tmp_path, build_c3d(XYZ, LABELS))

    def refuses(path):
        raise UnreadableTrialError("ezc3d cannot read it: OFFSET parameter is not an INT", path=path)

    monkeypatch.setattr(c3d_mod, "_open_ezc3d", refuses)
    t = read_c3d(p)
    np.testing.assert_allclose(t.positions, XYZ * 1e-3)
    f = t.finding("bad_formatting_fallback")
    assert f.details["ezc3d_error"] == "ezc3d cannot read it: OFFSET parameter is not an INT"
    assert any("OFFSET parameter is not an INT" in w for w in t.warnings)


def test_ezc3d_drift_is_caught(tmp_path, monkeypatch):
    """ezc3d returns the right shape but the wrong frames: the spot check sends the file to our decoder."""
    p = _write(tmp_path, build_c3d(XYZ, LABELS))
    real = c3d_mod._open_ezc3d

    def drifting(path):
        c = real(path)
        c["data"]["points"][:3, :, 1] += 1.0
        return c

    monkeypatch.setattr(c3d_mod, "_open_ezc3d", drifting)
    t = read_c3d(p)
    np.testing.assert_allclose(t.positions, XYZ * 1e-3)
    assert "disagree" in t.finding("bad_formatting_fallback").details["ezc3d_error"]


def test_only_model_outputs_is_not_a_trial(tmp_path):
    extra = [("POINT", "ANGLES", -1, (1, 3), b"ABC")]
    with pytest.raises(UnreadableTrialError, match="no marker points"):
        read_c3d(_write(tmp_path, build_c3d(XYZ, LABELS, extra=extra)))
    t = read_c3d(
        _write(tmp_path, build_c3d(XYZ, LABELS, extra=[("POINT", "ANGLES", -1, (1, 2), b"AB")]), "two.c3d")
    )
    assert t.names == ("C",) and t.metadata["derived_point_types"] == {"A": "angle", "B": "angle"}
    np.testing.assert_array_equal(t.metadata["derived_points"]["A"], XYZ[:, 0])  # raw
