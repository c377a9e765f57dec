"""``make stress`` = ``python -m benchmarks.stress``: the long fault-injection campaign (issue 14).

    python -m benchmarks.stress [--kills 30] [--sessions 12] [--mutants 8100] [--seed 14]
                                [--only kill,fuzz,planted,hostile]

The suite runs a small version of each campaign (tests/archive/test_kill_resume.py,
test_planted.py, test_hostile_names.py, tests/io/test_fuzz_child.py); this is the long one,
with its figures for ``benchmarks/RESULTS.md``:

- **kill**: an archive of ``--sessions`` synthetic sessions (the four sample layouts) plus
  two real shared sessions (gait2392 TRC with importVariables.txt, Plug-in-Gait C3D).  An
  uninterrupted run is the reference.  Each of ``--kills`` trials starts `mocap run` in a
  child process (``--jobs 1`` or ``2``, ``--batch-size`` 1-4, random) and SIGKILLs it at a
  random moment of its run -- half of them at a random moment of the final QC/report --
  then resumes, a fifth of the resumes being killed again at random; the last resume must
  finish.  Counted: outputs equal to the reference byte for byte (run ids, times and
  durations aside), crashes of a resume, sessions redone needlessly (a resume that
  processed a session recorded ``done`` with its outputs), processes left alive.
- **fuzz**: ``--mutants`` mutants of the shared TRC/TRB/C3D files read in child processes
  (4 GB address-space limit, 20 s alarm per file): counts of Trials, own errors, foreign
  errors, hangs, crashes, memory blow-ups, peak RSS, slowest file.
- **planted**: 20 good sessions beside the 12 broken ones of tests/archive/test_planted.py.
- **hostile**: the hostile-names archive of tests/archive/test_hostile_names.py.

One JSON line per campaign on stdout; exit status 1 if any campaign found a problem.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.archive.synth_archive import write_test_archive  # noqa: E402
from tests.archive.test_kill_resume import outputs  # noqa: E402
from tests.archive.test_planted import build_planted, check_planted  # noqa: E402
from tests.archive.test_workers import MOCAP, _alive, _children  # noqa: E402
from tests.conftest import DATA  # noqa: E402
from tests.fuzz_harness import fuzz, make_mutants  # noqa: E402

IMPORT = (
    "R.Toe.Tip\tmarker\tRToe\nL.Toe.Tip\tmarker\tLToe\nR.Acromium\tmarker\tRShoulder\n"
    "L.Acromium\tmarker\tLShoulder\n"
)


def _archive(root: Path, n: int, seed: int) -> None:
    from pipeline.synth import ARCHIVE_PLANS

    write_test_archive(root, n, seed=seed, plans=ARCHIVE_PLANS)
    g = root / "real" / "gait2392"
    g.mkdir(parents=True)
    for f in ("subject01_static.trc", "subject01_walk1.trc"):
        (g / f).symlink_to(DATA / "opensim" / "gait2392" / f)
    (g / "importVariables.txt").write_text(IMPORT)
    pig = root / "real" / "BELT_C"
    pig.mkdir()
    for f in ("PiG_Calibration-FlatFoot-Full.c3d", "PiG_Motion-FlatFoot-Full.c3d"):
        (pig / f).symlink_to(DATA / "btk" / f)


def _records(out: Path) -> list[dict]:
    recs = []
    p = out / "manifest.jsonl"
    for line in p.read_text().splitlines() if p.is_file() else ():
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return recs


def _done(out: Path) -> set[str]:
    last: dict[str, dict] = {}
    for r in _records(out):
        if r["kind"] == "session":
            last[r["session"]] = r
    return {
        n
        for n, r in last.items()
        if r["status"] == "done" and all((out / n / f).is_file() for f in r["outputs"])
    }


def _run(
    args: list[str], kill_after: float | None, kill_in_qc: bool, out: Path
) -> tuple[str, int, list[int]]:
    """One child `mocap run`; SIGKILL after ``kill_after`` s (or, with ``kill_in_qc``, that
    long after its end record).  Returns ``(killed|finished, exit status, its children)``."""
    n0 = sum(r["kind"] == "run" and r["event"] == "start" for r in _records(out))
    p = subprocess.Popen(
        [*MOCAP, "run", *args, "--out", str(out)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    t0 = time.monotonic()
    kids: set[int] = set()
    armed = None if kill_in_qc else t0 + (kill_after or 1e9)
    while p.poll() is None:
        kids |= set(_children(p.pid))
        now = time.monotonic()
        if armed is None and kill_in_qc:
            recs = _records(out)
            starts = [k for k, r in enumerate(recs) if r["kind"] == "run" and r["event"] == "start"]
            mine = recs[starts[n0] :] if len(starts) > n0 else []
            if any(r["kind"] == "run" and r["event"] == "end" for r in mine):
                armed = now + (kill_after or 0.0)
        if armed is not None and now >= armed:
            os.kill(p.pid, signal.SIGKILL)
            p.wait()
            return "killed", p.returncode, sorted(kids)
        time.sleep(0.01)
    err = p.stderr.read().decode(errors="replace") if p.stderr else ""
    if p.returncode not in (0, 1) or "Traceback" in err:
        print(err[-3000:], file=sys.stderr)
    return "finished", p.returncode, sorted(kids)


def kill_campaign(n_kills: int, n_sessions: int, seed: int) -> dict:
    rng = random.Random(seed)
    tmp = Path(tempfile.mkdtemp(prefix="stress_kill_"))
    root = tmp / "archive"
    _archive(root, n_sessions, seed)
    ref = tmp / "ref"
    t = time.monotonic()
    state, code, _ = _run([str(root)], None, False, ref)
    t_ref = time.monotonic() - t
    reference = outputs(ref)
    stats = dict(
        trials=0,
        equal=0,
        kills=0,
        kills_in_qc=0,
        kills_of_resumes=0,
        resume_crashes=0,
        redone_needlessly=0,
        left_alive=0,
    )
    for k in range(n_kills):
        out = tmp / f"out{k}"
        jobs = rng.choice(["1", "1", "2"])
        args = [str(root), "--jobs", jobs, "--batch-size", str(rng.randint(1, 4))]
        in_qc = k % 2 == 1
        delay = rng.uniform(0.0, 0.4) if in_qc else rng.uniform(0.3, 0.9) * t_ref
        state, code, kids = _run(args, delay, in_qc, out)
        stats["trials"] += 1
        stats["kills"] += state == "killed"
        stats["kills_in_qc"] += state == "killed" and in_qc
        time.sleep(0.2)
        stats["left_alive"] += sum(_alive(c) for c in kids)
        for attempt in range(4):
            before = _done(out)
            kill_resume = attempt == 0 and rng.random() < 0.2
            state, code, kids = _run(args, rng.uniform(0.2, 0.6) * t_ref if kill_resume else None, False, out)
            recs = _records(out)
            starts = [i for i, r in enumerate(recs) if r["kind"] == "run" and r["event"] == "start"]
            this = recs[starts[-1] :] if starts else []
            redone = {
                r["session"] for r in this if r["kind"] == "session" and r["status"] == "started"
            } & before
            stats["redone_needlessly"] += len(redone)
            if state == "killed":
                stats["kills_of_resumes"] += 1
                continue
            stats["resume_crashes"] += code not in (0, 1)
            break
        try:
            got = outputs(out)
            stats["equal"] += got == reference
            diff = sorted(f for f in set(got) | set(reference) if got.get(f) != reference.get(f))
        except (OSError, KeyError, ValueError) as e:
            diff = [f"unreadable outputs: {e}"]
        if diff:
            stats.setdefault("differing", []).append({"trial": k, "args": args[1:], "files": diff[:8]})
        shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    ok = stats["equal"] == stats["trials"] and not (
        stats["resume_crashes"] or stats["redone_needlessly"] or stats["left_alive"]
    )
    return {"campaign": "kill", "sessions": n_sessions + 2, "reference_s": round(t_ref, 1), **stats, "ok": ok}


def fuzz_campaign(n: int, seed: int) -> dict:
    seeds = sorted(
        p
        for d in (
            DATA / "trc_quirks",
            DATA / "btk",
            DATA / "c3d_vendors",
            DATA / "opensim" / "gait2392",
            DATA / "wild" / "trc",
            DATA / "wild" / "trb",
            DATA / "wild" / "c3d",
            ROOT / "data_samples",
        )
        for p in d.rglob("*")
        if p.suffix.lower() in (".trc", ".trb", ".c3d") and p.stat().st_size <= 2_500_000
    )
    tmp = Path(tempfile.mkdtemp(prefix="stress_fuzz_"))
    files = make_mutants(seeds, n, tmp, seed=seed)
    rep = fuzz(files, timeout_s=20.0, memory_mb=4096)
    shutil.rmtree(tmp, ignore_errors=True)
    return {
        "campaign": "fuzz",
        "seeds": len(seeds),
        "mutants": n,
        **{k: rep.counts.get(k, 0) for k in ("trial", "own", "foreign", "hang", "crash", "memory")},
        "seconds": round(rep.seconds, 1),
        "peak_rss_mb": round(rep.max_rss_mb),
        "slowest_s": round(rep.slowest[0], 2),
        "problems": rep.problems[:10],
        "ok": not rep.problems,
    }


def _pool(tmp: Path) -> Path:
    from pipeline.synth import ARCHIVE_PLANS

    pool = tmp / "pool"
    write_test_archive(pool, 4, seed=11, plans=ARCHIVE_PLANS)
    return pool


def planted_campaign(good: int) -> dict:
    from pipeline.cli import main

    tmp = Path(tempfile.mkdtemp(prefix="stress_planted_"))
    root = tmp / "archive"
    bad = build_planted(_pool(tmp), root, good=good)
    code = main(["run", str(root), "--out", str(tmp / "out"), "--batch-size", "8"])
    try:
        check_planted(tmp / "out", bad, good=good)
        ok, why = code == 1, ""
    except AssertionError as e:
        ok, why = False, str(e)[:500]
    shutil.rmtree(tmp, ignore_errors=True)
    return {"campaign": "planted", "good": good, "bad": len(bad), "exit": code, "ok": ok, "why": why}


def hostile_campaign() -> dict:
    import pytest

    tmp = Path(tempfile.mkdtemp(prefix="stress_hostile_"))
    rc = pytest.main(
        [
            "-q",
            "-p",
            "no:cacheprovider",
            str(ROOT / "tests" / "archive" / "test_hostile_names.py"),
            "--basetemp",
            str(tmp / "t"),
        ]
    )
    shutil.rmtree(tmp, ignore_errors=True)
    return {"campaign": "hostile", "pytest_exit": int(rc), "ok": rc == 0}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.stress", description=__doc__.split("\n")[0])
    ap.add_argument("--kills", type=int, default=30)
    ap.add_argument("--sessions", type=int, default=12)
    ap.add_argument("--mutants", type=int, default=8100)
    ap.add_argument("--good", type=int, default=20)
    ap.add_argument("--seed", type=int, default=14)
    ap.add_argument("--only", default="kill,fuzz,planted,hostile")
    a = ap.parse_args(argv)
    only = set(a.only.split(","))
    ok = True
    for name, run in (
        ("fuzz", lambda: fuzz_campaign(a.mutants, a.seed)),
        ("planted", lambda: planted_campaign(a.good)),
        ("hostile", hostile_campaign),
        ("kill", lambda: kill_campaign(a.kills, a.sessions, a.seed)),
    ):
        if name in only:
            t = time.monotonic()
            res = run()
            res["wall_s"] = round(time.monotonic() - t, 1)
            print(json.dumps(res), flush=True)
            ok &= bool(res["ok"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
