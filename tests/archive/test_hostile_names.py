"""Hostile names (issue 14 campaign, items 1, 15, 16): folder, subject, trial and marker names
with leading dashes, path parts, control characters, several scripts, 5,000 characters,
HTML and spreadsheet formulas.  Nothing may be written outside the output folder, names must
stay distinct, bounded and safe, the report must escape everything and no CSV cell may be a
formula."""

from __future__ import annotations

import csv
import json
import unicodedata
from pathlib import Path

import pytest

from pipeline.cli import main
from pipeline.core.csv_safe import neutralise
from tests.archive.conftest import copy_session

FORMULA = '=HYPERLINK("http://evil.example/?"&A1,"x")'
SCRIPT = "<script>alert('x')</script>"
LONG_LABEL = "M" * 5000
NFC = "Pätiënt_日本語_ü"
NFD = unicodedata.normalize("NFD", NFC)


def _relabel(trc: Path, renames: dict[str, str]) -> None:
    lines = trc.read_text().split("\n")
    lines[3] = "\t".join(renames.get(c, c) for c in lines[3].split("\t"))
    trc.write_text("\n".join(lines))


def _tree(base: Path, skip: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in base.rglob("*")
        if p.is_file() and skip not in p.parents
    }


def build_hostile(pool: Path, root: Path) -> None:
    """The seven hostile sessions under ``root`` (module docstring)."""
    copy_session(pool, "S01", root / "-rf")
    copy_session(pool, "S01", root / "--force")
    copy_session(pool, "S03", root / NFC)
    copy_session(pool, "S03", root / NFD)  # the same name typed on macOS: must not collide
    copy_session(pool, "S01", root / "ctl\x1b[31m\x07name")
    copy_session(pool, "S01", root / ("ü" * 120))  # 240 bytes
    s = copy_session(pool, "S01", root / "labels")
    _relabel(s / "S01_walk01.trc", {"R.Thigh": FORMULA, "L.Thigh": SCRIPT, "R.Shank": LONG_LABEL})
    (s / "S01_walk01.trc").rename(s / "=cmd|' -C notepad'!A0.trc")
    subject = json.dumps(f"../../../escape\n{SCRIPT}")  # a TOML basic string is a JSON string
    (s / "session.toml").write_text(f"subject = {subject}\n")


@pytest.fixture(scope="module")
def hostile(tiny_pool, tmp_path_factory):
    base = tmp_path_factory.mktemp("hostile")
    root = base / "archive"
    build_hostile(tiny_pool, root)
    out = base / "out"
    before = _tree(base, out)
    code = main(["run", str(root), "--out", str(out)])
    return base, root, out, code, before


def test_nothing_is_written_outside_the_output_folder(hostile):
    base, _, out, code, before = hostile
    assert code == 0
    assert _tree(base, out) == before
    assert not (base.parent / "escape").exists() and not (base / "escape").exists()


def test_names_are_distinct_bounded_and_safe(hostile):
    _, _, out, _, _ = hostile
    names = sorted(p.name for p in out.iterdir() if p.is_dir() and not p.name.startswith("."))
    sessions = [n for n in names if n not in ("qc", "dataset")]
    # NFC and NFD spellings are one name: they collide, so both get the root prefix (then _2)
    assert len(sessions) == 7 and {"rf", "force", f"archive__{NFC}", f"archive__{NFC}_2"} <= set(sessions)
    assert len({n.casefold() for n in sessions}) == 7
    for n in sessions:
        assert len(n.encode()) <= 120 and n[0] not in "-+._" and unicodedata.normalize("NFC", n) == n
        assert not any(unicodedata.category(c)[0] == "C" for c in n)  # no control characters
        for f in (out / n).iterdir():
            assert len(f.name.encode()) <= 255 and f.name[0] not in "-+" and "|" not in f.name
    rerun = main(["run", str(hostile[1]), "--out", str(out)])
    assert rerun == 0


def test_report_and_csv_cells_are_inert(hostile):
    _, _, out, _, _ = hostile
    page = (out / "report.html").read_text()
    assert "<script" not in page.lower() and "&lt;script&gt;" in page
    cells = 0
    for p in out.rglob("*.csv"):
        with open(p, newline="", encoding="utf-8") as f:
            for row in csv.reader(f):
                for cell in row:
                    cells += 1
                    assert neutralise(cell) == cell, (p.name, cell[:80])  # nothing left to quote
    assert cells > 1000
    labels = out / "labels"
    text = (labels / "missing_data.csv").read_text()
    assert "'" + FORMULA.replace('"', '""') in text  # the label is kept, as text
    assert LONG_LABEL in text
