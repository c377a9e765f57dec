"""Bad input through ``read_trial``: always our own error, naming the file and the fix."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import PipelineError, UnreadableTrialError


def _check(err: PipelineError, path, *needles):
    text = str(err)
    assert str(path) in text, text
    assert err.fix, text
    for n in needles:
        assert n in text, text


@pytest.mark.parametrize("ext", [".trc", ".trb", ".c3d", ".TRC"])
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "empty")


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(tmp_path / "nope.trc")
    _check(e.value, tmp_path / "nope.trc", "not found")
    d = tmp_path / "dir.c3d"
    d.mkdir()
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(d)
    _check(e.value, d, "directory")


@pytest.mark.parametrize("ext", [".trc", ".trb", ".c3d"])
def test_garbage_bytes(tmp_path, ext):
    p = tmp_path / f"garbage{ext}"
    p.write_bytes(bytes(range(7, 256)) * 40)
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "looks like")


def test_header_only_trc(tmp_path, shared_data):
    lines = (shared_data / "trc_quirks/exampleFormat.trc").read_text().split("\n")
    p = tmp_path / "header.trc"
    p.write_text("\n".join(lines[:5]) + "\n\n")
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "no data rows")
    p.write_text("\n".join(lines[:2]) + "\n")
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "cut short")


@pytest.mark.parametrize("src,cut", [("btk/Anto.trb", 2100), ("btk/gait.trb", 200)])
def test_trb_cut_before_its_first_frame(tmp_path, shared_data, src, cut):
    p = tmp_path / "cut.trb"
    p.write_bytes((shared_data / src).read_bytes()[:cut])
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p)


# PiG_Calibration: parameters end at byte 18944, one frame is 3712 bytes, 94 frames
@pytest.mark.parametrize("cut", [300, 600, 18944 + 3000])
def test_c3d_cut_before_its_first_frame(tmp_path, shared_data, cut):
    p = tmp_path / "cut.c3d"
    p.write_bytes((shared_data / "btk/PiG_Calibration-FlatFoot-Full.c3d").read_bytes()[:cut])
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "C3D")


@pytest.mark.parametrize(
    "src,cut,frames",
    [
        ("btk/PiG_Calibration-FlatFoot-Full.c3d", 18944 + 3712 * 40 + 100, 40),
        ("btk/Anto.trb", 2092 + 828 * 7 + 30, 7),
        ("btk/Anto.trc", None, 60),
    ],
)
def test_truncated_files_keep_their_complete_frames(tmp_path, shared_data, src, cut, frames):
    """A copy cut short keeps what it holds, with a ``truncated`` finding (QC flags it)."""
    raw = (shared_data / src).read_bytes()
    if cut is None:  # TRC: 6 header lines, then the first 60 of 128 rows (issue 14 item 4)
        raw = b"\n".join(raw.split(b"\n")[: 6 + frames])
    else:
        raw = raw[:cut]
    p = tmp_path / f"cut{(shared_data / src).suffix}"
    p.write_bytes(raw)
    t = read_trial(p)
    full = read_trial(shared_data / src)
    assert t.n_frames == frames
    np.testing.assert_array_equal(t.positions, full.positions[:frames])
    f = t.finding("truncated")
    assert f is not None and f.details["frames"] == frames
    if src.endswith(".c3d"):
        assert f.details["declared_frames"] == 94
    if src.endswith(".trc"):
        assert f.details["declared_frames"] == 128
    assert any("truncated" in w for w in t.warnings)


@pytest.mark.parametrize(
    "src,name,looks",
    [
        ("btk/PiG_Calibration-FlatFoot-Full.c3d", "trial.trc", "rename the file to trial.c3d"),
        ("btk/Anto.trb", "trial.c3d", "rename the file to trial.trb"),
        ("btk/Anto.trc", "trial.trb", "rename the file to trial.trc"),
        ("btk/Anto.trc", "trial.txt", "rename it to .trc"),
        ("btk/Anto.trb", "trial", "rename it to .trb"),
        ("opensim/reference/gait2392_pipeline/subject01_walk1_ik.mot", "walk.trc", ".mot/.sto"),
        ("opensim/gait2392/gait2392_simbody.osim", "model.c3d", "XML"),
    ],
)
def test_wrong_extension(tmp_path, shared_data, src, name, looks):
    p = tmp_path / name
    p.write_bytes((shared_data / src).read_bytes())
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, looks)


def test_duplicate_labels_in_every_format(tmp_path, shared_data):
    """A repeated label keeps every column (RTH1, RTH1#2); the keyword goes to the one with data."""
    text = (shared_data / "trc_quirks/exampleFormat.trc").read_text()
    p = tmp_path / "dup.trc"
    p.write_text(text.replace("marker2", "marker1"))
    t = read_trial(p)
    assert t.names == ("marker1", "marker1#2", "marker3")
    ref = read_trial(shared_data / "trc_quirks/exampleFormat.trc")
    np.testing.assert_array_equal(t.positions, ref.positions)
    assert t.finding("duplicate_labels").details["columns"] == {"marker1": ["marker1", "marker1#2"]}
    raw = (shared_data / "btk/Anto.trb").read_bytes()
    p = tmp_path / "dup.trb"
    p.write_bytes(raw.replace(b"L.Roue\x00", b"R.Roue\x00"))
    t = read_trial(p)
    assert t.names.count("R.Roue") == 1 and "R.Roue#2" in t.names and t.n_markers == 34
    raw = (shared_data / "opensim/c3d_trc_pair/walking2.c3d").read_bytes()
    p = tmp_path / "dup.c3d"
    p.write_bytes(raw.replace(b"RTH3", b"RTH1", 1))
    t = read_trial(p)
    ref = read_trial(shared_data / "opensim/c3d_trc_pair/walking2.c3d")
    i, j = ref.names.index("RTH1"), ref.names.index("RTH3")
    assert {t.names[i], t.names[j]} == {"RTH1", "RTH1#2"} and t.n_markers == ref.n_markers
    bare = t.names.index("RTH1")
    assert t.mask[:, bare].sum() >= t.mask[:, ({i, j} - {bare}).pop()].sum()
    np.testing.assert_array_equal(t.positions, ref.positions)
    assert any("RTH1 x2" in w for w in t.warnings)


def test_duplicate_keyword_goes_to_the_column_with_data(tmp_path, shared_data):
    """The column with most samples keeps the bare name, so any vocabulary gives it the keyword."""
    lines = (shared_data / "trc_quirks/exampleFormat.trc").read_text().split("\n")
    lines[3] = lines[3].replace("marker1", "RASI").replace("marker2", "RASI")
    p = tmp_path / "dup.trc"
    p.write_text("\n".join(lines))
    t = read_trial(p)
    # marker1 (now RASI) misses a sample in row 1, marker2 (now RASI#2) in row 3
    present = t.mask.sum(axis=0)
    assert present[0] == present[1] == 4
    assert t.names[:2] == ("RASI", "RASI#2")
    assert t.keywords[0] is not None and t.keywords[1] is None  # tie: the first
    lines[6] = "\t".join(lines[6].split("\t")[:5] + ["", "", ""] + lines[6].split("\t")[8:])
    p.write_text("\n".join(lines))
    t = read_trial(p)
    assert t.mask.sum(axis=0)[0] > t.mask.sum(axis=0)[1]
    assert t.keywords[0] is not None and t.keywords[1] is None
    lines[5] = lines[5].replace("\t\t\t\t", "\t1\t2\t3\t", 1)
    lines[7] = "\t".join(lines[7].split("\t")[:2] + ["", "", ""] + lines[7].split("\t")[5:])
    lines[8] = "\t".join(lines[8].split("\t")[:2] + ["", "", ""] + lines[8].split("\t")[5:])
    lines[9] = "\t".join(lines[9].split("\t")[:2] + ["", "", ""] + lines[9].split("\t")[5:])
    p.write_text("\n".join(lines))
    t = read_trial(p)
    assert t.mask.sum(axis=0)[1] > t.mask.sum(axis=0)[0]
    assert t.names[:2] == ("RASI#2", "RASI")
    assert t.keywords[0] is None and t.keywords[1] is not None
    assert t.finding("duplicate_labels").details["keyword_column"] == {"RASI": 1}


def test_unknown_units(tmp_path, shared_data):
    text = (shared_data / "trc_quirks/exampleFormat.trc").read_text()
    p = tmp_path / "units.trc"
    p.write_text(text.replace("\t5\t3\tm\t", "\t5\t3\tfurlong\t"))
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "furlong")
    raw = (shared_data / "opensim/c3d_trc_pair/walking2.c3d").read_bytes()
    at = raw.index(b"UNITS")
    p = tmp_path / "units.c3d"
    p.write_bytes(raw[:at] + raw[at:].replace(b"mm", b"yd", 1))
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "'yd'")


def test_utf16_trc(tmp_path, shared_data):
    p = tmp_path / "u16.trc"
    p.write_bytes((shared_data / "trc_quirks/exampleFormat.trc").read_text().encode("utf-16"))
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "UTF-16")


def test_trc_without_pathfiletype(tmp_path):
    p = tmp_path / "x.trc"
    p.write_text("Frame#\tTime\tA\n1\t0\t1\t2\t3\n")
    with pytest.raises(UnreadableTrialError) as e:
        read_trial(p)
    _check(e.value, p, "PathFileType")
