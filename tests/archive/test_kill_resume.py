"""Kill-and-resume campaign (issue 14): `mocap run` in a child process, SIGKILLed while it
solves, between two commits and during the final QC, then resumed -- the outputs must be
byte for byte those of an uninterrupted run (run ids, times and durations aside), no
session may be redone needlessly, and nothing may be left behind.  ``make stress`` runs the
long version (random kill points, ``--jobs 2``, kills during the resume itself)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd

from pipeline.archive import Manifest, run_archive
from tests.archive.conftest import copy_session
from tests.archive.test_workers import MOCAP, _alive, _children
from tests.conftest import ROOT

#: files of a run that may differ between runs: times, durations, run ids
_TIMED = {"manifest.jsonl", "run.log", "report.html"}


def outputs(out: Path) -> dict[str, bytes]:
    """Every output file that must not depend on interruptions (module docstring)."""
    files = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out)
        if p.is_file() and rel.parts[0] not in (".staging",) and p.name not in _TIMED | {".lock"}:
            files[str(rel)] = p.read_bytes()
    # the durations of the sessions table are the only timed column of the QC
    s = pd.read_csv(out / "qc" / "sessions.csv").drop(columns=["seconds"])
    files["qc/sessions.csv"] = s.to_csv(index=False).encode()
    ds = out / "dataset" / "sessions.parquet"  # the dataset's copy of that table
    if ds.is_file():
        files[str(ds.relative_to(out))] = (
            pd.read_parquet(ds).drop(columns=["seconds"]).to_csv(index=False).encode()
        )
    return files


def _records(out: Path) -> list[dict]:
    p = out / "manifest.jsonl"
    if not p.is_file():
        return []
    recs = []
    for line in p.read_text().splitlines():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by the kill
            pass
    return recs


def _starts(recs: list[dict]) -> list[int]:
    return [k for k, r in enumerate(recs) if r["kind"] == "run" and r["event"] == "start"]


def _kill_when(cond, *args: str, out: Path, timeout: float = 180) -> tuple[str, list[dict]]:
    """Start `mocap run`, SIGKILL it as soon as ``cond(out, records of this run)`` holds;
    ``(state, records of this run)``, state ``killed`` or ``finished`` (it ended first)."""
    n0 = len(_starts(_records(out)))

    def this_run() -> list[dict]:
        recs = _records(out)
        st = _starts(recs)
        return recs[st[n0] :] if len(st) > n0 else []

    p = subprocess.Popen([*MOCAP, "run", *args, "--out", str(out)], cwd=ROOT, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while p.poll() is None and not cond(out, this_run()):
        if time.monotonic() - t0 > timeout:
            p.kill()
            raise AssertionError("the kill point was never reached")
        time.sleep(0.005)
    state = "finished" if p.poll() is not None else "killed"
    kids = _children(p.pid)
    if state == "killed":
        os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not [k for k in kids if _alive(k)]  # nothing outlives the run
    return state, this_run()


def staging_has_a_session(out: Path, run: list[dict]) -> bool:
    return bool(run) and any((out / ".staging").glob("*/S0*"))


def a_session_committed(out: Path, run: list[dict]) -> bool:
    return any(r.get("status") == "done" for r in run)


def in_the_qc(out: Path, run: list[dict]) -> bool:
    return any(r["kind"] == "run" and r["event"] == "end" for r in run)


def _done(out: Path) -> set[str]:
    man = Manifest.open(out)
    return {n for n in man.sessions if man.sessions[n]["status"] == "done" and (out / n).is_dir()}


def test_killed_runs_resume_to_the_uninterrupted_outputs(tiny_pool, tmp_path):
    root = tmp_path / "archive"
    for k in (1, 2, 3, 4):
        copy_session(tiny_pool, f"S0{k}", root / f"S0{k}")
    ref = tmp_path / "ref"
    assert run_archive([root], ref, overrides={"run": {"batch_size": 2}}).done == 4
    out = tmp_path / "out"
    args = (str(root), "--batch-size", "2")
    kills = [
        ("while writing the first batch", staging_has_a_session),
        ("between two commits", a_session_committed),
        ("during the final QC", in_the_qc),
    ]
    hits = []
    for what, cond in kills:
        done_before = _done(out) if out.exists() else set()
        state, run = _kill_when(cond, *args, out=out)
        if run:  # no session was redone needlessly: the resume took exactly the unfinished ones
            assert run[0]["to_process"] == 4 - len(done_before), what
        hits.append((what, state))
    assert [s for _, s in hits].count("killed") >= 2, hits  # the QC may finish before the poll sees it
    final = subprocess.run([*MOCAP, "run", *args, "--out", str(out)], cwd=ROOT, capture_output=True)
    assert final.returncode == 0, final.stderr.decode()[-2000:]
    a, b = outputs(ref), outputs(out)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []
    assert not (out / ".staging").exists() and not list(out.rglob("*.tmp-*"))
    man = Manifest.open(out)
    assert {n: r["status"] for n, r in man.sessions.items()} == dict.fromkeys(
        ["S01", "S02", "S03", "S04"], "done"
    )
    assert {n: r["fingerprint"] for n, r in man.sessions.items()} == {
        n: r["fingerprint"] for n, r in Manifest.open(ref).sessions.items()
    }
    page = (out / "report.html").read_text()
    assert "Every session done" in page
