"""TRC header and row variants from the field, checked against OpenSim's own reader.

Each variant is the same small trial (exampleFormat.trc) written the way some
writer writes it.  Our reader must give the same Trial for every variant;
where OpenSim's ``TRCFileAdapter`` reads the variant too, its numbers must be
ours (OpenSim 4.6 from the test extra, run in a temp dir).
"""

from __future__ import annotations

import logging
import tracemalloc

import numpy as np
import pytest

from pipeline.core.errors import UnreadableTrialError
from pipeline.io.trc import read_trc

logging.getLogger("pipeline.io.readers").setLevel(logging.ERROR)

KEYS = [
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
]
VALUES = ["100", "100", "5", "3", "mm", "100", "1", "5"]
NAMES = ["marker1", "marker2", "marker3"]
ROWS = [
    ["1", "0.01", "", "", "", "-152", "245", "-1710", "-51.7", "305", "-1700"],
    ["2", "0.02", "-273", "74.5", "-1570", "-152", "245", "-1710", "-51.7", "305", "-1700"],
    ["3", "0.03", "-273", "74.5", "-1570", "NaN", "nan", "NAN", "-51.7", "305", "-1700"],
    ["4", "0.04", "-273", "74.5", "-1570", "-152", "245", "-1710", "-51.7", "305", "-1700"],
    ["5", "0.05", "-273", "74.5", "-1570", "-152", "245", "-1710", "-51.7", "305", "-1700"],
]
MM = np.array(
    [[[np.nan] * 3, [-152, 245, -1710], [-51.7, 305, -1700]]]
    + [[[-273, 74.5, -1570], [-152, 245, -1710], [-51.7, 305, -1700]]] * 4
)
MM[2, 1] = np.nan


def _text(
    *,
    line1="PathFileType\t4\t(X/Y/Z)\tv.trc",
    keys=None,
    values=None,
    sep="\t",
    names_line=None,
    xyz=True,
    blank=True,
    rows=None,
    row_sep="\t",
    eol="\n",
):
    keys = KEYS if keys is None else keys
    values = VALUES if values is None else values
    lines = [line1, sep.join(keys), sep.join(values)]
    lines.append(names_line if names_line is not None else "Frame#\tTime\t" + "\t\t\t".join(NAMES) + "\t\t\t")
    if xyz:
        lines.append("\t\t" + "\t".join(f"{a}{i}" for i in range(1, 4) for a in "XYZ"))
    if blank:
        lines.append("")
    for r in ROWS if rows is None else rows:
        lines.append(row_sep.join(r))
    return eol.join(lines) + eol


def _opensim_reads(path):
    """OpenSim's TRCFileAdapter's (times, positions in file units) or None if it refuses the file."""
    import opensim

    try:
        table = opensim.TimeSeriesTableVec3(str(path))
    except Exception:  # noqa: BLE001 - OpenSim raises its own exception types; refusal is the answer
        return None
    n, m = table.getNumRows(), table.getNumColumns()
    out = np.empty((n, m, 3))
    for j in range(m):
        col = table.getDependentColumnAtIndex(j)
        out[:, j] = [[col[i][k] for k in range(3)] for i in range(n)]
    return np.array(table.getIndependentColumn()), out, list(table.getColumnLabels())


VARIANTS = {
    "canonical": dict(),
    # Rajagopal's motion_capture_walk.trc: values padded and separated by repeated TABs
    "repeated TABs between values": dict(
        values=["  100.0", "", "  100.0", "", "    5", "", "     3", "", " mm", "  100.0", "      1", "    5"]
    ),
    "PathFileType line with spaces": dict(line1="PathFileType  4\t(X/Y/Z) C:\\data\\v.trc"),
    "keys and values separated by spaces": dict(sep="   "),
    "trailing TABs on the header lines": dict(keys=KEYS + [""] * 20, values=VALUES + [""] * 20),
    "no blank line before the data": dict(blank=False),
    "no X/Y/Z line": dict(xyz=False),
    "CRLF line endings": dict(eol="\r\n"),
    "trailing TAB on every row": dict(rows=[r + [""] for r in ROWS]),
    "millimeters spelled out": dict(values=VALUES[:4] + ["millimeters"] + VALUES[5:]),
    "MM upper case": dict(values=VALUES[:4] + ["MM"] + VALUES[5:]),
    "names not on their X column": dict(names_line="Frame#\tTime\tmarker1\tmarker2\tmarker3"),
}


@pytest.mark.parametrize("case", sorted(VARIANTS))
def test_header_variants_read_alike_and_like_opensim(tmp_path, case, monkeypatch):
    p = tmp_path / "v.trc"
    p.write_bytes(_text(**VARIANTS[case]).encode())
    t = read_trc(p)
    assert t.names == tuple(NAMES) and t.n_frames == 5 and t.rate == 100.0 and t.units == "mm"
    np.testing.assert_allclose(t.positions, MM * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t.time, [0.01, 0.02, 0.03, 0.04, 0.05])
    assert not {f.code for f in t.findings} & {"truncated", "units_inferred", "header_mismatch"}, t.warnings
    monkeypatch.chdir(tmp_path)  # opensim.log lands here
    theirs = _opensim_reads(p)
    # OpenSim 4.6 refuses these two (we are more lenient); it must read all the others
    assert (theirs is None) == (case in ("keys and values separated by spaces", "no X/Y/Z line"))
    if theirs is not None:
        times, pos, labels = theirs
        assert labels == list(t.names)
        np.testing.assert_allclose(times, t.time)
        np.testing.assert_allclose(pos * 1e-3, t.positions, rtol=0, atol=1e-12)


def test_opensim_reads_the_rajagopal_repeated_tab_header_as_we_do(shared_data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = shared_data / "opensim/rajagopal/motion_capture_walk.trc"
    t = read_trc(p)
    times, pos, labels = _opensim_reads(p)
    assert labels == list(t.names) and t.units == "mm" and t.rate == 100.0
    np.testing.assert_allclose(times, t.time)
    np.testing.assert_allclose(pos * 1e-3, t.positions, rtol=0, atol=1e-12, equal_nan=True)


@pytest.mark.parametrize(
    "unit,factor",
    [
        ("mm", 1e-3),
        ("millimeters", 1e-3),
        ("Millimetres", 1e-3),
        ("m", 1.0),
        ("meters", 1.0),
        ("METRES", 1.0),
        ("cm", 1e-2),
        ("centimeters", 1e-2),
        ("in", 0.0254),
    ],
)
def test_unit_spellings(tmp_path, unit, factor):
    p = tmp_path / "u.trc"
    p.write_bytes(_text(values=VALUES[:4] + [unit] + VALUES[5:]).encode())
    t = read_trc(p)
    np.testing.assert_allclose(t.positions, MM * factor, rtol=1e-12)
    assert t.units in ("mm", "m", "cm", "in")


def test_truncated_unit_spelling_is_read_and_reported(tmp_path):
    p = tmp_path / "u.trc"
    p.write_bytes(_text(values=VALUES[:4] + ["millim"] + VALUES[5:]).encode())
    t = read_trc(p)
    assert t.units == "mm" and t.finding("units_spelling").details == {"raw": "millim", "unit": "mm"}


@pytest.mark.parametrize("scale,unit", [(1.0, "mm"), (1e-3, "m")])
def test_missing_units_inferred_from_magnitudes(tmp_path, scale, unit):
    rows = [
        r[:2] + [c if c in ("", "NaN", "nan", "NAN") else f"{float(c) * scale:g}" for c in r[2:]]
        for r in ROWS
    ]
    p = tmp_path / "u.trc"
    p.write_bytes(_text(keys=KEYS[:4], values=VALUES[:4], rows=rows).encode())
    t = read_trc(p)
    assert t.units == unit
    np.testing.assert_allclose(t.positions, MM * 1e-3, rtol=1e-6)
    f = t.finding("units_inferred")
    assert f.details["unit"] == unit and f.message in t.warnings


def test_missing_header_values(tmp_path):
    values = list(VALUES)
    values[2] = ""  # NumFrames left empty under its key
    p = tmp_path / "m.trc"
    p.write_bytes(_text(values=values).encode())
    t = read_trc(p)
    np.testing.assert_allclose(t.positions, MM * 1e-3)
    assert "NumFrames" in t.finding("header_mismatch").details["missing_values"]
    # PathFileType 3 style: five values under eight keys
    p.write_bytes(_text(values=VALUES[:5]).encode())
    t = read_trc(p)
    np.testing.assert_allclose(t.positions, MM * 1e-3)
    assert t.finding("header_mismatch").details["missing_values"] == [
        "OrigDataRate",
        "OrigDataStartFrame",
        "OrigNumFrames",
    ]
    # no DataRate at all: the Time column gives the rate
    p.write_bytes(_text(keys=KEYS[2:], values=VALUES[2:]).encode())
    assert read_trc(p).rate == 100.0


def test_extra_columns_are_ignored_and_reported(tmp_path):
    p = tmp_path / "x.trc"
    p.write_bytes(_text(rows=[r + ["1", "2", "3"] for r in ROWS]).encode())
    t = read_trc(p)
    np.testing.assert_allclose(t.positions, MM * 1e-3)
    assert t.finding("extra_columns").details == {"rows": 5}


def test_names_missing_for_declared_markers(tmp_path):
    """NumMarkers 3 but only 2 names: the third column is kept as Unlabel#3."""
    p = tmp_path / "n.trc"
    p.write_bytes(_text(names_line="Frame#\tTime\tmarker1\t\t\tmarker2\t\t\t").encode())
    t = read_trc(p)
    assert t.names == ("marker1", "marker2", "Unlabel#3")
    np.testing.assert_allclose(t.positions, MM * 1e-3)
    assert t.finding("labels_generated").details["count"] == 1


def test_no_names_at_all(tmp_path):
    values = list(VALUES)
    values[3] = "0"
    p = tmp_path / "n.trc"
    p.write_bytes(_text(values=values, names_line="Frame#\tTime\t", xyz=False).encode())
    t = read_trc(p)
    assert t.names == ("Unlabel#1", "Unlabel#2", "Unlabel#3")
    np.testing.assert_allclose(t.positions, MM * 1e-3)


def test_decimal_comma(tmp_path):
    rows = [[c.replace(".", ",") for c in r] for r in ROWS]
    p = tmp_path / "c.trc"
    p.write_bytes(_text(rows=rows).encode())
    t = read_trc(p)
    np.testing.assert_allclose(t.positions, MM * 1e-3)
    assert any("decimal comma" in w for w in t.warnings)


def test_truncated_rows_finding(tmp_path):
    values = list(VALUES)
    values[2] = "9"
    p = tmp_path / "t.trc"
    p.write_bytes(_text(values=values).encode())
    t = read_trc(p)
    assert t.finding("truncated").details == {"declared_frames": 9, "frames": 5}
    assert "header says frames = 9 but the file has 5 data rows" in t.finding("truncated").message


@pytest.mark.parametrize("key", ["NumFrames", "NumMarkers"])
@pytest.mark.parametrize("bad", ["inf", "-inf", "nan", "1e400", "-3", "2.5"])
def test_impossible_header_counts_are_our_error(tmp_path, key, bad):
    """Issue 14 item 9: ``inf`` made int() raise OverflowError; now the project's error."""
    values = list(VALUES)
    values[KEYS.index(key)] = bad
    p = tmp_path / "inf.trc"
    p.write_bytes(_text(values=values).encode())
    with pytest.raises(UnreadableTrialError) as e:
        read_trc(p)
    assert key.lower() in str(e.value) and e.value.line == 3 and e.value.fix


def test_text_header_counts_are_ignored_with_a_warning(tmp_path):
    values = list(VALUES)
    values[2] = "n/a"
    p = tmp_path / "t.trc"
    p.write_bytes(_text(values=values).encode())
    t = read_trc(p)
    assert t.n_frames == 5 and any("'n/a' is not a number" in w for w in t.warnings)


# --------------------------------------------------------------------------- memory (issue 14 item 8)
def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
    except UnreadableTrialError:
        pass
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


@pytest.mark.parametrize(
    "kind",
    ["one row of 1,000,000 numbers", "one row of 2,000,000 TABs", "one row of spaces", "unnamed wide row"],
)
def test_one_very_wide_row_costs_a_small_multiple_of_the_file(tmp_path, kind):
    """A 2 MB file whose 4th data row is absurdly wide: memory stays within 20x the file
    (it was 1,300-1,700x: every row was padded to the widest one)."""
    rows = [list(r) for r in ROWS]
    names_line = None
    if kind == "one row of 1,000,000 numbers":
        rows[3] += ["1.5"] * 1_000_000
    elif kind == "one row of 2,000,000 TABs":
        rows[3] += [""] * 2_000_000
    elif kind == "one row of spaces":
        rows[3] = [" ".join(rows[3] + ["7"] * 1_000_000)]
    else:
        names_line = "Frame#\tTime\t"
        rows[3] += ["2.5"] * 1_000_000
    p = tmp_path / "wide.trc"
    text = _text(rows=rows, names_line=names_line, row_sep="\t")
    p.write_bytes(text.encode())
    size = p.stat().st_size
    assert size > 1_900_000
    peak = _peak_bytes(lambda: read_trc(p))
    assert peak < 20 * size, f"{peak / size:.0f} bytes of RAM per byte of file"


def test_legit_file_memory_is_a_small_multiple(shared_data):
    p = shared_data / "opensim/gait2392/subject01_static.trc"
    read_trc(p)  # warm imports
    peak = _peak_bytes(lambda: read_trc(p))
    assert peak < 12 * p.stat().st_size
