"""Fuzzing campaign, child-process form (issue 14): mutants of real TRC, TRB and C3D files are
read in a child process with a 4 GB address-space limit and a 20 s alarm per file, so a
hang (even in compiled code), a crash or a memory blow-up is seen, not just an exception.
Every mutant must give a Trial or the project's own error.  ``make stress`` runs the long
version (``python -m benchmarks.stress``)."""

from __future__ import annotations

import pytest

from tests.conftest import ROOT
from tests.fuzz_harness import fuzz, make_mutants

#: mutants in the suite (about 5 s); the stress run uses thousands
N_MUTANTS = 300


@pytest.fixture(scope="module")
def seeds(shared_data):
    q = shared_data / "trc_quirks"
    return [
        q / "exampleFormat.trc",
        q / "dataWithEformat.trc",
        q / "gait10dof18musc_walk_CRLF_line_ending.trc",
        ROOT / "data_samples" / "S02" / "S02_static.c3d",
        shared_data / "btk" / "Anto.trb",
    ]


def test_mutants_give_a_trial_or_our_error(seeds, tmp_path):
    files = make_mutants(seeds, N_MUTANTS, tmp_path / "mutants", seed=14)
    rep = fuzz(files, timeout_s=20.0, memory_mb=4096)
    assert sum(rep.counts.values()) == N_MUTANTS
    assert rep.problems == [], rep.problems[:5]
    assert rep.counts["trial"] > 20 and rep.counts["own"] > 20  # both outcomes are exercised
    assert rep.max_rss_mb < 1024  # small seeds: no mutant may blow the memory up


def test_the_harness_sees_hangs_crashes_and_foreign_errors(tmp_path, monkeypatch):
    """The harness itself: a reader that hangs, crashes or raises a foreign error is reported
    as such, and the files after it are still read (the child is restarted)."""
    import json
    import subprocess
    import sys

    good = ROOT / "data_samples" / "S01" / "S01_static.trc"
    files = []
    for name in ("hang", "crash", "foreign", "ok"):
        p = tmp_path / f"{name}.trc"
        p.write_bytes(good.read_bytes())
        files.append(p)
    script = f"""
import os, signal, sys, time, json
sys.path.insert(0, {str(ROOT)!r})
import tests.fuzz_harness as h
import pipeline.io.readers as readers
real = readers.read_trial
def fake(path, **kw):
    name = os.path.basename(path)
    if name == "hang.trc":
        time.sleep(60)
    if name == "crash.trc":
        os.abort()
    if name == "foreign.trc":
        raise KeyError("boom")
    return real(path, **kw)
readers.read_trial = fake
h._child(float(sys.argv[1]), int(sys.argv[2]))
"""
    runner = tmp_path / "child.py"
    runner.write_text(script)
    real_popen = subprocess.Popen

    def popen(cmd, **kw):  # the harness's child, with the faulty reader patched in
        return real_popen([sys.executable, str(runner), cmd[-2], cmd[-1]], **kw)

    monkeypatch.setattr(subprocess, "Popen", popen)
    rep = fuzz(files, timeout_s=1.0)
    outcomes = {f.rsplit("/", 1)[-1]: o for o, f, _ in rep.bad}
    assert outcomes == {"hang.trc": "hang", "crash.trc": "crash", "foreign.trc": "foreign"}
    assert rep.counts["trial"] == 1
    assert json.loads(json.dumps(dict(rep.counts)))  # plain counts for the stress report
