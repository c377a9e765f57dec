"""What a session still runs with, recorded as findings for the QC (issue 14): wrong length
units (item 5), truncated trials (item 4), and session.toml errors that name their line and
fix (item 14).  Unreadable motion trials (item 7): tests/session/test_discover.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.cli import main
from pipeline.core.config import config_from_dict
from pipeline.core.errors import ConfigError, SessionError
from pipeline.io.body_size import body_measures
from pipeline.io.readers import read_trial
from pipeline.io.session import discover_session, load_session
from pipeline.io.trc import write_trc
from tests.conftest import ROOT

SAMPLE = ROOT / "data_samples" / "S01"  # TRC in mm: static + two walks


def _relabel(src: Path, dst: Path, unit: str) -> Path:
    """A copy of a TRC whose header declares ``unit``; the numbers are unchanged."""
    lines = src.read_text().split("\n")
    fields = lines[2].split("\t")
    fields[lines[1].split("\t").index("Units")] = unit
    lines[2] = "\t".join(fields)
    dst.write_text("\n".join(lines))
    return dst


@pytest.fixture()
def sample(tmp_path) -> Path:
    folder = tmp_path / "S01"
    folder.mkdir()
    for p in SAMPLE.glob("*.trc"):
        shutil.copyfile(p, folder / p.name)
    return folder


def test_sample_body_sizes_are_human():
    meas = body_measures(read_trial(SAMPLE / "S01_static.trc"))
    assert {"inter-ASIS distance", "right thigh (ASIS to knee)", "marker cloud extent"} <= set(meas)
    assert all(lo <= v <= hi for v, lo, hi in meas.values())


def test_mm_labelled_m_is_corrected_with_an_error_finding(sample):
    ref = load_session(SAMPLE)
    _relabel(SAMPLE / "S01_static.trc", sample / "S01_static.trc", "m")
    _relabel(SAMPLE / "S01_walk02.trc", sample / "S01_walk02.trc", "m")  # one wrong motion among good
    ls = load_session(sample)
    np.testing.assert_array_equal(ls.static.positions, ref.static.positions)  # same metres, bit for bit
    for a, b in zip(ls.motions, ref.motions):
        np.testing.assert_array_equal(a.positions, b.positions)
    fixed = {f.file: f for f in ls.findings if f.code == "units_corrected"}
    assert sorted(fixed) == ["S01_static.trc", "S01_walk02.trc"]
    f = fixed["S01_static.trc"]
    assert f.severity == "error" and f.details["unit"] == "mm" and f.details["factor"] == pytest.approx(1e-3)
    assert "inter-ASIS distance" in f.message and 'units = "mm"' in f.fix
    assert "static trial" in fixed["S01_walk02.trc"].message  # found by comparison with the static
    assert ls.static.units == "mm"
    assert not [f for f in ref.findings if f.code == "units_corrected"]  # a correct session: none


def test_m_labelled_mm_is_corrected(sample, tmp_path):
    for p in SAMPLE.glob("*.trc"):  # the whole session written in metres, labelled mm
        write_trc(tmp_path / p.name, read_trial(p), units="m")
        _relabel(tmp_path / p.name, sample / p.name, "mm")
    ls = load_session(sample)
    assert sorted(f.file for f in ls.findings if f.code == "units_corrected") == sorted(
        p.name for p in SAMPLE.glob("*.trc")
    )
    np.testing.assert_allclose(ls.static.positions, load_session(SAMPLE).static.positions, atol=1e-9)


def test_trust_fails_naming_the_unit_and_a_forced_unit_reads_it(sample):
    _relabel(SAMPLE / "S01_static.trc", sample / "S01_static.trc", "m")
    cfg = config_from_dict({"session": {"units": "trust"}})
    with pytest.raises(SessionError) as e:
        load_session(sample, cfg)
    assert "'m'" in e.value.message and "fit 'mm'" in e.value.message
    assert 'units = "mm"' in e.value.fix and "session.toml" in e.value.fix
    (sample / "session.toml").write_text('units = "mm"\n')  # the fix the error names
    ls = load_session(sample, cfg)
    np.testing.assert_array_equal(ls.static.positions, load_session(SAMPLE).static.positions)
    assert not [f for f in ls.findings if f.code == "units_corrected"]


def test_wrong_units_are_flagged_by_mocap_run(sample, tmp_path, capsys):
    _relabel(SAMPLE / "S01_static.trc", sample / "S01_static.trc", "m")
    for p in SAMPLE.glob("S01_walk*.trc"):
        _relabel(p, sample / p.name, "m")
    out = tmp_path / "out"
    assert main(["run", str(sample.parent), "--out", str(out)]) == 0
    sf = pd.read_csv(out / "S01" / "scale_factors.csv")
    assert sf[["sx", "sy", "sz"]].to_numpy().max() < 1.5  # not ~980
    flags = pd.read_csv(out / "qc" / "flags.csv")
    uc = flags[flags["check"] == "units_corrected"]
    assert (
        len(uc) == 3
        and set(uc["severity"]) == {"error"}
        and set(uc["trial"]) == {p.name for p in SAMPLE.glob("*.trc")}
    )
    assert "wrong length unit" in uc["message"].iloc[0]


def test_truncated_trial_is_flagged(sample, tmp_path):
    """The reader's ``truncated`` finding (Trial.findings) becomes a trial_truncated flag; the
    outputs use the frames read."""
    lines = (SAMPLE / "S01_walk01.trc").read_text().split("\n")
    (sample / "S01_walk01.trc").write_text("\n".join(lines[:66]) + "\n")  # `head -n 66`: 60 of 120 rows
    out = tmp_path / "out"
    assert main(["run", str(sample.parent), "--out", str(out)]) == 0
    summ = pd.read_csv(out / "S01" / "ik_summary.csv").set_index("file")
    assert summ.loc["S01_walk01.trc", "frames"] == 60 and summ.loc["S01_walk02.trc", "frames"] == 120
    flags = pd.read_csv(out / "qc" / "flags.csv")
    (t,) = flags[flags["check"] == "trial_truncated"].itertuples()
    assert (t.severity, t.trial, t.value, t.threshold) == ("error", "S01_walk01.trc", 60, 120)
    assert "re-export" in t.message
    assert "trial_truncated" in (out / "report.html").read_text()


@pytest.mark.parametrize(
    "text, line, words",
    [
        ('subject = "S01"\nstatic = S01_static.trc\n', 2, "strings need quotes"),
        ('static = "S01_static.trc"\n\nstatik = "x"\n', 3, "allowed keys"),
        ('motions = "walk*.trc"\n', 1, '["walk*.c3d"]'),
        ('units = "furlongs"\n', 1, 'units = "mm"'),
    ],
)
def test_invalid_session_toml_names_its_line_and_fix(sample, text, line, words):
    (sample / "session.toml").write_text(text)
    with pytest.raises(ConfigError) as e:
        discover_session(sample)
    assert e.value.line == line and e.value.path.endswith("session.toml")
    assert words in (e.value.fix or "") + e.value.message
    assert f"session.toml:{line}:" in str(e.value)
