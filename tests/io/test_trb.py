"""TRB reader: BTK's test values, the TRC twin, sparse frames, rebuilt small files."""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import UnreadableTrialError
from pipeline.io.trb import read_trb

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)


def small_trb(raw: bytes, frames: int) -> bytes:
    """Anto.trb-style file cut to its header and first ``frames`` frame blocks."""
    hi, lo = struct.unpack_from("<HH", raw, 8)
    pos = (hi << 16 | lo) * 4
    for _ in range(frames):
        pos += 4 * struct.unpack_from("<H", raw, pos + 8)[0]
    return raw[:pos]


def test_anto_trb_equals_anto_trc(shared_data):
    b = read_trial(shared_data / "btk/Anto.trb")
    c = read_trial(shared_data / "btk/Anto.trc")
    assert b.names == c.names
    assert np.abs(b.positions - c.positions).max() < 1e-5  # metres (FORMATS: 5e-6 mm)
    assert b.rate == c.rate and b.first_frame == c.first_frame == 1


def test_gait_matches_btk_test_values(shared_data):
    t = read_trb(shared_data / "btk/gait.trb")
    # BTKCore Testing/C++/TRBFileReaderTest.h (FORMATS.md §1.4)
    assert t.positions[133, 0, 0] == pytest.approx(2229.475342e-3, abs=1e-9)
    assert t.positions[142, 10, 1] == pytest.approx(125.505516e-3, abs=1e-9)
    assert t.metadata["residuals"][142, 15] == pytest.approx(0.231882, abs=1e-6)
    per_frame = t.mask.sum(axis=1)
    assert int((per_frame == 0).sum()) == 293
    assert int(np.argmax(per_frame > 0)) == 133  # first populated frame 134
    assert set(per_frame[per_frame > 0].tolist()) <= set(range(30, 34))
    assert np.isnan(t.metadata["residuals"][~t.mask]).all()


def test_hh_files(shared_data):
    static = read_trb(shared_data / "btk/HHStatic.trb")
    assert static.mask.all()
    assert static.names[:8] == (
        "Top.Head",
        "Front.Head",
        "Rear.Head",
        "L.Ear",
        "R.Ear",
        "Occip",
        "C7",
        "R.Shoulder",
    )
    assert 1.70 < np.nanmax(static.positions[..., 2]) < 1.739  # "z up to 1738" mm
    assert (static.metadata["camera_masks"] < 64).all()  # 6-camera system
    motion = read_trb(shared_data / "btk/HHMotion.trb")
    per_frame = motion.mask.sum(axis=1)
    assert set(per_frame.tolist()) == {0, 37}
    assert int(np.argmax(per_frame > 0)) == 189  # first populated 190
    assert motion.names == static.names


def test_links_and_header_values(shared_data):
    counts = {"Anto": 70, "gait": 80, "HHStatic": 85, "HHMotion": 85}
    for stem, n in counts.items():
        t = read_trb(shared_data / f"btk/{stem}.trb")
        assert len(t.metadata["links"]) == n
        assert t.metadata["camera_rate"] == 100.0
    anto = read_trb(shared_data / "btk/Anto.trb")
    assert anto.metadata["residuals"][anto.mask].min() == pytest.approx(0.39, abs=0.01)
    assert anto.metadata["residuals"][anto.mask].max() == pytest.approx(3.47, abs=0.01)
    assert anto.metadata["camera_masks"].max() < 4096  # 12-camera system


def test_rebuilt_small_file(tmp_path, shared_data):
    raw = (shared_data / "btk/Anto.trb").read_bytes()
    p = tmp_path / "small.trb"
    p.write_bytes(small_trb(raw, 3))
    t = read_trb(p)
    full = read_trb(shared_data / "btk/Anto.trb")
    assert t.n_frames == 3
    np.testing.assert_array_equal(t.positions, full.positions[:3])


def test_unknown_marker_index_and_missing_frame(tmp_path, shared_data):
    buf = bytearray(small_trb((shared_data / "btk/Anto.trb").read_bytes(), 3))
    hi, lo = struct.unpack_from("<HH", buf, 8)
    first = (hi << 16 | lo) * 4
    struct.pack_into("<H", buf, first + 12, 99)  # record 1 of frame 1 -> index 99
    second = first + 4 * struct.unpack_from("<H", buf, first + 8)[0]
    struct.pack_into("<H", buf, second + 6, 5)  # frame 2 renumbered 5
    p = tmp_path / "odd.trb"
    p.write_bytes(bytes(buf))
    t = read_trb(p)
    assert t.names[-1] == "uname*99" and t.n_markers == 35
    assert np.isnan(t.marker("R.Poignee")[0]).all()
    assert t.marker("uname*99")[0] == pytest.approx(
        read_trb(shared_data / "btk/Anto.trb").marker("R.Poignee")[0]
    )
    assert t.n_frames == 5 and np.isnan(t.positions[[1, 3]]).all()
    assert any("uname" in w for w in t.warnings)
    assert any("no frame block" in w for w in t.warnings)


def test_duplicate_labels(tmp_path, shared_data):
    buf = bytearray((shared_data / "btk/Anto.trb").read_bytes())
    at = buf.index(b"L.Poignee")
    buf[at : at + 9] = b"R.Poignee"
    p = tmp_path / "dup.trb"
    p.write_bytes(bytes(buf))
    t = read_trb(p)
    ref = read_trb(shared_data / "btk/Anto.trb")
    k = ref.names.index("L.Poignee")
    assert t.names[k] == "R.Poignee#2" and t.names[0] == "R.Poignee"
    np.testing.assert_array_equal(t.positions, ref.positions)
    assert t.finding("duplicate_labels") is not None


@pytest.mark.parametrize("cut", [10, 100, 2092 + 5])
def test_truncated_before_a_frame(tmp_path, shared_data, cut):
    raw = (shared_data / "btk/Anto.trb").read_bytes()
    p = tmp_path / "cut.trb"
    p.write_bytes(raw[:cut])
    with pytest.raises(UnreadableTrialError) as e:
        read_trb(p)
    assert str(p) in str(e.value) and e.value.fix


def test_truncated_after_a_frame_keeps_it(tmp_path, shared_data):
    raw = (shared_data / "btk/Anto.trb").read_bytes()
    p = tmp_path / "cut.trb"
    p.write_bytes(raw[: 2092 + 828 + 100])
    t = read_trb(p)
    assert t.n_frames == 1 and t.finding("truncated").details["frames"] == 1
    np.testing.assert_array_equal(t.positions[0], read_trb(shared_data / "btk/Anto.trb").positions[0])


def test_huge_data_address_and_frame_length(tmp_path, shared_data):
    raw = bytearray((shared_data / "btk/Anto.trb").read_bytes())
    bad = bytearray(raw)
    bad[8:12] = b"\xff\xff\xff\xff"
    p = tmp_path / "a.trb"
    p.write_bytes(bytes(bad))
    with pytest.raises(UnreadableTrialError, match="data address"):
        read_trb(p)
    bad = bytearray(raw)
    struct.pack_into("<H", bad, 2092 + 8, 0xFFFF)  # frame 1 length
    p.write_bytes(bytes(bad))
    with pytest.raises(UnreadableTrialError, match="truncated|corrupt"):
        read_trb(p)
