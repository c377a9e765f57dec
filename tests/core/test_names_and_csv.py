"""Output names (issue 14 items 1, 15) and CSV cells safe from formula injection (item 16)."""

from __future__ import annotations

import io
import unicodedata

import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.csv_safe import csv_safe, neutralise
from pipeline.core.filenames import MAX_NAME_BYTES, safe_stem, unique_stems


@pytest.mark.parametrize(
    "raw, safe",
    [
        ("Pätiënt_日本語_ü", "Pätiënt_日本語_ü"),  # letters of any script are kept
        ("Pa\u0308tie\u0308nt", "Pätiënt"),  # NFD (macOS) and NFC (Windows) are one name
        ("हिन्दी नाम", "हिन्दी_नाम"),  # combining marks of Devanagari kept
        ("-rf", "rf"),
        ("--force", "force"),
        ("+cmd", "cmd"),
        (".hidden", "hidden"),
        ("../../etc", "etc"),
        ("a/b\\c:d", "a_b_c_d"),
        ("x\u202eexe.fdp", "x_exe.fdp"),  # a bidi override is not a letter
        ("a\x00b\x1b[31m", "a_b_31m"),
        ("CON", "CON_"),  # a Windows device name
        ("", "unnamed"),
        ("///", "unnamed"),
    ],
)
def test_safe_stem(raw, safe):
    assert safe_stem(raw) == safe


def test_long_names_keep_a_stable_distinct_hash():
    a, b = "L" * 250, "L" * 249 + "M"
    sa, sb = safe_stem(a), safe_stem(b)
    assert len(sa.encode()) == len(sb.encode()) == MAX_NAME_BYTES
    assert sa != sb and sa == safe_stem(a) and sa.startswith("L" * 100)
    cjk = safe_stem("日本語" * 100)  # 3 bytes per character: cut at a character boundary
    assert len(cjk.encode()) <= MAX_NAME_BYTES and cjk.startswith("日本語")


def test_unique_stems_ignore_case_and_stay_bounded():
    stems = unique_stems([(None, "Pätiënt"), (None, "PÄTIËNT"), (None, "x" * 300), (None, "X" * 300)])
    assert stems[:2] == ["Pätiënt", "PÄTIËNT_2"]
    assert len({s.casefold() for s in stems}) == 4
    assert all(len(s.encode()) <= MAX_NAME_BYTES for s in stems)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.text(min_size=0, max_size=400))
def test_safe_stem_properties(text):
    s = safe_stem(text)
    assert s and len(s.encode()) <= MAX_NAME_BYTES
    assert safe_stem(s) == s  # writers may sanitise again
    assert s[0] not in "-+._" and "/" not in s and "\x00" not in s
    assert unicodedata.normalize("NFC", s) == s
    assert all(c in "._+-" or unicodedata.category(c)[0] in "LMN" for c in s)


def test_formula_cells_are_neutralised():
    for bad in [
        '=HYPERLINK("http://x/?"&A1)',
        "=cmd|' /C calc'!A0",
        "+1+2",
        "-2+3",
        "@SUM(A1)",
        "\tx",
        "\rx",
    ]:
        assert neutralise(bad) == "'" + bad
    for ok in ["R.ASIS", "-1.5", "+3", "-inf", "nan", "1e-3", "'=already", ""]:
        assert neutralise(ok) == ok
    df = pd.DataFrame({"name": ["=HYPERLINK(1)", "RASI", None], "x": [-1.0, 2.0, 3.0]})
    df["=evil"] = ["a", "b", "c"]
    safe = csv_safe(df)
    assert safe["name"].tolist()[:2] == ["'=HYPERLINK(1)", "RASI"] and safe["x"].tolist() == [-1.0, 2.0, 3.0]
    assert list(safe.columns) == ["name", "x", "'=evil"]
    assert df["name"].iloc[0] == "=HYPERLINK(1)"  # the caller's table is not changed
    assert csv_safe(csv_safe(df)).equals(safe)  # idempotent
    back = pd.read_csv(io.StringIO(safe.to_csv(index=False)))
    assert back["x"].tolist() == [-1.0, 2.0, 3.0]
    clean = pd.DataFrame({"name": ["a"]})
    assert csv_safe(clean) is clean  # nothing to change: no copy
