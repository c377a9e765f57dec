"""The dask.distributed engine (issue 12 section 1): a LocalCluster (``--jobs 2``) and an
existing scheduler (``dask scheduler`` + ``dask worker`` processes, ``--scheduler``) write the
same files as ``--jobs 1``; a worker killed mid-run costs a retry of its batch only;
``--jobs 1`` never imports dask; without ``distributed`` the engine's options fail with the
install command.  The order of the manifest's records may differ (commits in the order the
batches finish); the sessions' durations (``seconds``) are the only other difference."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from pipeline.archive import Manifest, run_archive
from pipeline.cli import main
from tests.archive.conftest import copy_session
from tests.archive.test_workers import MOCAP, _alive, _wait, start_run, wait_for_busy_workers
from tests.conftest import ROOT

#: files that hold times, durations, run ids or the commit order
_TIMED = {"manifest.jsonl", "run.log", "report.html", ".lock"}
BIN = Path(sys.executable).parent


def outputs(out: Path) -> dict[str, bytes]:
    """Every output file but the timed ones; the two sessions tables without ``seconds``."""
    files = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out)
        if p.is_file() and rel.parts[0] != ".staging" and p.name not in _TIMED:
            files[str(rel)] = p.read_bytes()
    s = pd.read_csv(out / "qc" / "sessions.csv").drop(columns=["seconds"])
    files["qc/sessions.csv"] = s.to_csv(index=False).encode()
    t = pd.read_parquet(out / "dataset" / "sessions.parquet").drop(columns=["seconds"])
    files["dataset/sessions.parquet"] = t.to_csv(index=False).encode()
    return files


def assert_same_outputs(ref: Path, out: Path) -> None:
    a, b = outputs(ref), outputs(out)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []
    assert not (out / ".staging").exists()
    assert {n: r["status"] for n, r in Manifest.open(out).sessions.items()} == {
        n: r["status"] for n, r in Manifest.open(ref).sessions.items()
    }


@pytest.fixture(scope="module")
def four(tiny_pool, tmp_path_factory) -> tuple[Path, Path]:
    """4 sessions and their ``--jobs 1`` outputs (batches of 2)."""
    tmp = tmp_path_factory.mktemp("cluster")
    root = tmp / "archive"
    for k in (1, 2, 3, 4):
        copy_session(tiny_pool, f"S0{k}", root / f"S0{k}")
    ref = tmp / "ref"
    assert run_archive([root], ref, overrides={"run": {"batch_size": 2}}).done == 4
    return root, ref


def test_a_killed_worker_costs_a_retry_of_its_batch(four, tmp_path):
    """SIGKILL of one of the two LocalCluster workers while it solves: the nanny restarts
    it, the scheduler runs the batch again, every session is done with the same bytes."""
    root, ref = four
    out = tmp_path / "out"
    p = start_run(root, out, "--jobs", "2", "--batch-size", "1", "--no-progress")
    workers = wait_for_busy_workers(p, out)
    os.kill(workers[0], signal.SIGKILL)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0, stderr.decode()[-3000:]
    assert not _alive(workers[0])
    assert_same_outputs(ref, out)


def _read_address(path: Path) -> str:
    _wait(lambda: path.is_file() and path.stat().st_size > 0, 120, "the scheduler file")
    time.sleep(0.2)  # written in one go, but be sure the JSON is complete
    return json.loads(path.read_text())["address"]


def test_an_existing_scheduler_and_its_workers(four, tmp_path):
    """`dask scheduler` and `dask worker` processes on 127.0.0.1; `mocap run --scheduler`."""
    root, ref = four
    sched_file = tmp_path / "scheduler.json"
    procs = [
        subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
            + ["--scheduler-file", str(sched_file)],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        address = _read_address(sched_file)
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(
            subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--nworkers", "2", "--nthreads", "1"]
                + ["--no-dashboard", "--host", "127.0.0.1", "--memory-limit", "0"],
                cwd=tmp_path,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        out = tmp_path / "out"
        r = subprocess.run(
            [*MOCAP, "run", str(root), "--out", str(out), "--scheduler", address, "--batch-size", "2"],
            cwd=ROOT,
            capture_output=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr.decode()[-3000:]
        assert_same_outputs(ref, out)
        # the workers live on (they are the cluster's), their staging folders are released
        assert all(q.poll() is None for q in procs)
    finally:
        for q in reversed(procs):
            q.send_signal(signal.SIGINT)
        for q in reversed(procs):
            try:
                q.wait(timeout=30)
            except subprocess.TimeoutExpired:
                q.kill()
                q.wait()


def test_jobs_1_never_imports_dask(small_archive, tmp_path):
    code = (
        "import sys; from pipeline.archive import run_archive; "
        f"s = run_archive([{str(small_archive)!r}], {str(tmp_path / 'out')!r}); "
        "assert s.done == 2, s; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("args", [["--jobs", "2"], ["--scheduler", "tcp://127.0.0.1:1"]])
def test_without_distributed_the_engine_names_the_install(small_archive, tmp_path, monkeypatch, capsys, args):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    out = tmp_path / "out"
    assert main(["run", str(small_archive), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert "dask.distributed, which is not installed" in err and "pip install" in err and "[cluster]" in err
    assert not out.exists()  # refused before anything was created


def test_an_unreachable_scheduler_is_a_usage_error(small_archive, tmp_path, capsys):
    import dask
    import distributed  # noqa: F401 - its config defaults first: the set below restores on exit

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = main(
            ["run", str(small_archive), "--out", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:1"]
        )
    assert code == 2
    assert "cannot connect to the dask scheduler tcp://127.0.0.1:1" in capsys.readouterr().err


def test_progress_bars_on_a_terminal(small_archive, tmp_path):
    """On a TTY the tqdm bars are drawn (sessions, IK frames); elsewhere only log lines."""

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty = Tty()
    s = run_archive([small_archive], tmp_path / "a", progress_bar=None, stream=tty)
    assert s.done == 2
    text = tty.getvalue()
    assert "sessions" in text and "IK frames" in text and "2/2" in text
    plain = io.StringIO()
    run_archive([small_archive], tmp_path / "b", progress_bar=None, stream=plain)
    assert plain.getvalue() == ""
    assert "progress: 2/2 sessions" in (tmp_path / "b" / "run.log").read_text()
