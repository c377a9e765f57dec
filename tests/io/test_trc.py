"""TRC reader quirks, header/data disagreements, writer round trip and OpenSim compatibility."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from pipeline import read_trial
from pipeline.core.errors import MarkerSetError, UnreadableTrialError
from pipeline.io import trc
from pipeline.io.trc import read_trc, write_trc

QUIRKS = "trc_quirks"
logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)


def _variant(tmp_path, shared_data, rel, edit, name="v.trc"):
    """A copy of a shared TRC with its text changed by ``edit(lines) -> lines``."""
    text = (shared_data / rel).read_text().replace("\r\n", "\n")
    p = tmp_path / name
    p.write_text("\n".join(edit(text.split("\n"))))
    return p


def test_missing_spellings(shared_data):
    cases = read_trc(shared_data / QUIRKS / "dataWithNaNsOfDifferentCases.trc")
    # every row spells NaN differently for the 9th marker (columns 27-29), nothing else missing
    thigh = cases.marker("thigh")
    assert np.isnan(thigh).all()
    assert int((~cases.mask).sum()) == 5
    assert cases.names[-1] == "lASIS"
    ex = read_trc(shared_data / QUIRKS / "exampleFormat.trc")
    assert np.isnan(ex.marker("marker1")[0]).all()  # row 1: three empty cells
    assert np.isnan(ex.marker("marker2")[2]).all()  # row 3: Nan nan NAN
    assert ex.marker("marker3")[4] == pytest.approx([-0.0517, 0.305, -1.7])
    spaces = read_trc(shared_data / QUIRKS / "dataWithNaNsWithSpaces.trc")
    assert np.isnan(spaces.marker("LASI")[1]).all()  # "       NaN" cells


def test_blank_cells_and_short_rows(shared_data):
    t = read_trc(shared_data / QUIRKS / "dataWithBlanksForMissingMarkers.trc")
    assert int((~t.mask).sum()) == 15005  # 45015 empty cells
    assert np.isnan(t.positions[3]).all()  # row 4: only Frame# and Time
    assert t.metadata["header"]["OrigNumFrames"] == "1103"
    assert not any("fewer cells" in w for w in t.warnings)


def test_crlf_equals_lf_twin(shared_data):
    crlf = read_trc(shared_data / QUIRKS / "gait10dof18musc_walk_CRLF_line_ending.trc")
    walk = read_trc(shared_data / "opensim/gait2392/subject01_walk1.trc")
    assert crlf.names == walk.names
    np.testing.assert_array_equal(crlf.positions, walk.positions[:10])
    np.testing.assert_array_equal(crlf.time, walk.time[:10])


def test_names_shifted_by_one_cell(shared_data):
    # "Frame#\tTime\t\tSternum\t\tR.Acromium..." with data starting in column 3
    t = read_trc(shared_data / "opensim/reference/core_ik_test/subject01_synthetic_marker_data.trc")
    assert t.names[:3] == ("Sternum", "R.Acromium", "L.Acromium")
    assert t.marker("Sternum")[0] == pytest.approx([0.67076, 1.3961, -0.025106])


def test_fast_and_slow_parsers_agree(shared_data):
    for p in sorted((shared_data / QUIRKS).glob("*.trc")):
        lines = p.read_text().replace("\r\n", "\n").split("\n")
        rows = [ln for ln in lines[5:] if ln.strip()]
        head = read_trc(p)
        ncols = 2 + 3 * head.n_markers
        width = max(max(r.count("\t") for r in rows) + 1, ncols)
        fast = trc._parse_fast(rows, width)[:, :ncols]
        slow = trc._parse_slow(rows, range(len(rows)), ncols, head.names, 2, p)[:, :ncols]
        np.testing.assert_array_equal(fast, slow)


def test_header_counts_disagreeing_with_data(tmp_path, shared_data):
    def edit(lines):
        lines[2] = "100\t100\t7\t4\tm\t100\t1\t5"  # NumFrames 7, NumMarkers 4
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert (t.n_frames, t.n_markers) == (5, 3)
    assert any("frames = 7" in w and "5 data rows" in w for w in t.warnings)
    assert any("markers = 4" in w and "3 marker names" in w for w in t.warnings)


def test_path_file_type_3_and_cm(tmp_path, shared_data):
    def edit(lines):
        lines[0] = "PathFileType\t3\t(X/Y/Z)\tex.trc"
        lines[1] = "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits"
        lines[2] = "100\t100\t5\t3\tcm"
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert t.units == "cm"
    assert t.marker("marker1")[1] == pytest.approx([-0.00273, 0.000745, -0.0157])
    assert t.warnings == ()


def test_space_separated(tmp_path, shared_data):
    def edit(lines):
        lines[5] = lines[5].replace("\t\t\t\t", "\tNaN\tNaN\tNaN\t")
        return [" ".join(ln.split("\t")) for ln in lines]

    p = _variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit)
    assert "\t" not in p.read_text().split("\n")[6]
    t = read_trc(p)
    ref = read_trc(shared_data / QUIRKS / "exampleFormat.trc")
    np.testing.assert_array_equal(t.positions[1:], ref.positions[1:])


def test_fewer_data_columns_than_names_are_padded(tmp_path, shared_data):
    def edit(lines):
        lines[6] = "\t".join(lines[6].split("\t")[:-3])  # row 2 loses marker3
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert np.isnan(t.marker("marker3")[1]).all()
    assert any("fewer cells" in w for w in t.warnings)


def test_extra_data_columns_are_ignored_with_a_warning(tmp_path, shared_data):
    def edit(lines):
        lines[7] += "\t1.0\t2.0\t3.0"
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert t.n_markers == 3
    assert any("beyond the last named marker" in w for w in t.warnings)


def test_partial_triple_becomes_missing(tmp_path, shared_data):
    def edit(lines):
        cells = lines[6].split("\t")
        cells[3] = ""  # marker1 Y of row 2
        lines[6] = "\t".join(cells)
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert np.isnan(t.marker("marker1")[1]).all()
    assert any("only some of X/Y/Z" in w for w in t.warnings)


def test_missing_units_are_inferred(tmp_path, shared_data):
    def edit(lines):
        lines[1] = "DataRate\tCameraRate\tNumFrames\tNumMarkers"
        lines[2] = "60\t60\t10\t41"
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/gait10dof18musc_walk_CRLF_line_ending.trc", edit))
    assert t.units == "mm"
    assert t.marker("R.ASIS")[0] == pytest.approx([0.61724762, 1.05527502, 0.17078198])
    assert any("inferred 'mm'" in w for w in t.warnings)


def test_text_in_a_number_cell_names_line_and_marker(tmp_path, shared_data):
    def edit(lines):
        lines[7] = lines[7].replace("-0.0517", "-0.05x7")
        return lines

    with pytest.raises(UnreadableTrialError) as e:
        read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    assert e.value.line == 8 and e.value.marker == "marker3"
    assert "'-0.05x7'" in str(e.value)


def test_duplicate_names(tmp_path, shared_data):
    def edit(lines):
        lines[3] = lines[3].replace("marker3", "marker1")
        return lines

    t = read_trc(_variant(tmp_path, shared_data, f"{QUIRKS}/exampleFormat.trc", edit))
    # the 1st marker1 misses row 1, the 2nd (ex marker3) is complete: it keeps the bare name
    assert t.names == ("marker1#2", "marker2", "marker1")
    assert any("marker1 x2" in w for w in t.warnings)


# --------------------------------------------------------------------------- writer
@pytest.mark.parametrize(
    "rel,units",
    [
        ("btk/Anto.trc", "mm"),
        (f"{QUIRKS}/dataWithBlanksForMissingMarkers.trc", "mm"),
        (f"{QUIRKS}/dataWithEformat.trc", "m"),
        (f"{QUIRKS}/exampleFormat.trc", "cm"),
    ],
)
def test_write_read_round_trip(tmp_path, shared_data, rel, units):
    src = read_trial(shared_data / rel)
    out = write_trc(tmp_path / "out.trc", src, units=units, precision=5)
    back = read_trial(out)
    assert back.names == src.names and back.units == units
    assert back.rate == pytest.approx(src.rate, rel=1e-9)
    assert back.first_frame == src.first_frame
    np.testing.assert_array_equal(np.isnan(back.positions), np.isnan(src.positions))
    factor = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[units]
    # exact to the written precision: at most half a unit in the 5th decimal
    err = np.nanmax(np.abs(back.positions - src.positions))
    assert err <= 0.5e-5 * factor * (1 + 1e-9)
    np.testing.assert_allclose(back.times(), src.times(), atol=5e-7)
    assert back.warnings == ()


def test_writer_layout(tmp_path, shared_data):
    src = read_trial(shared_data / QUIRKS / "exampleFormat.trc")
    lines = write_trc(tmp_path / "w.trc", src).read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\tw.trc"
    assert lines[2] == "100\t100\t5\t3\tmm\t100\t1\t5"
    assert lines[3] == "Frame#\tTime\tmarker1\t\t\tmarker2\t\t\tmarker3\t\t\t"
    assert lines[4].startswith("\t\tX1\tY1\tZ1\tX2")
    assert lines[5] == ""
    assert (
        lines[6] == "1\t0.010000\tNaN\tNaN\tNaN\t-152.000000\t245.000000\t-1710.000000\t"
        "-51.700000\t305.000000\t-1700.000000"
    )


def test_opensim_reads_what_we_write(tmp_path, shared_data, monkeypatch):
    import opensim

    monkeypatch.chdir(tmp_path)  # opensim.log lands here
    src = read_trial(shared_data / QUIRKS / "dataWithNaNsOfDifferentCases.trc")
    out = write_trc(tmp_path / "for_opensim.trc", src)
    assert "markers" in opensim.TRCFileAdapter().read(str(out))
    table = opensim.TimeSeriesTableVec3(str(out))  # parsed by TRCFileAdapter
    assert table.getNumRows() == src.n_frames
    assert list(table.getColumnLabels()) == list(src.names)
    assert table.getTableMetaDataAsString("Units") == "mm"
    times = np.array(table.getIndependentColumn())
    np.testing.assert_allclose(times, src.times(), atol=1e-9)
    for j, name in enumerate(src.names):
        col = table.getDependentColumnAtIndex(j)
        got = np.array([[col[i][k] for k in range(3)] for i in range(table.getNumRows())])
        np.testing.assert_allclose(got * 1e-3, src.marker(name), atol=1e-9)
    thigh = table.getDependentColumn("thigh")
    assert all(np.isnan(thigh[i][0]) for i in range(table.getNumRows()))


def test_writer_refuses_bad_names(tmp_path, shared_data):
    src = read_trial(shared_data / QUIRKS / "exampleFormat.trc")
    with pytest.raises(MarkerSetError):
        write_trc(tmp_path / "x.trc", src.replace(names=("a", "a", "b")))
    with pytest.raises(MarkerSetError):
        write_trc(tmp_path / "x.trc", src.replace(names=("a\tb", "c", "d")))
