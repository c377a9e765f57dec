"""Worker processes die with their parent; staging folders of live processes are never
touched, those of dead ones are removed (issue 14 item 2)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.archive import run_archive
from pipeline.core.atomic import STAGING, clean_staging, release_staging
from tests.archive.conftest import copy_session
from tests.conftest import ROOT

#: a child process running ``mocap`` with this checkout's package
MOCAP = [sys.executable, "-c", "import sys; from pipeline.cli import main; sys.exit(main(sys.argv[1:]))"]


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _workers(pid: int) -> list[int]:
    """The pool's worker processes of ``pid`` (not multiprocessing's resource tracker)."""
    found = []
    for c in _children(pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            found.append(c)
    return found


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead, waiting for its reaper


def _wait(cond, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def start_run(root: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [*MOCAP, "run", str(root), "--out", str(out), *extra],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def wait_for_busy_workers(p: subprocess.Popen, out: Path, n: int = 2, timeout: float = 120) -> list[int]:
    """The ``n`` worker pids once each has staged a session (its initializer has run)."""
    state: dict[str, list[int]] = {"w": []}

    def busy() -> bool:
        assert p.poll() is None, p.communicate()
        state["w"] = _workers(p.pid)
        staging = out / STAGING
        owners = {int(d.name.split("-")[0]) for d in staging.iterdir()} if staging.is_dir() else set()
        return len(state["w"]) == n and set(state["w"]) <= owners

    _wait(busy, timeout, f"{n} busy workers")
    return state["w"]


@pytest.fixture()
def two(tiny_pool, tmp_path) -> Path:
    root = tmp_path / "archive"
    for k in (1, 2):
        copy_session(tiny_pool, f"S0{k}", root / f"S0{k}")
    return root


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_workers_die_with_the_run(two, tmp_path, sig):
    out = tmp_path / "out"
    p = start_run(two, out, "--jobs", "2", "--batch-size", "1")
    workers = wait_for_busy_workers(p, out)
    os.kill(p.pid, sig)
    code = p.wait(timeout=60)
    assert code == (-signal.SIGKILL if sig == signal.SIGKILL else 143)
    _wait(lambda: not any(_alive(w) for w in workers), 10, "the workers to exit")
    if sig == signal.SIGTERM:
        assert b"Traceback" not in p.stderr.read()
        return
    # the resume cleans what the killed run and its workers left, and finishes
    s = run_archive([two], out)
    assert s.done + s.skipped == 2 and s.failed == []
    assert not (out / STAGING).exists()


_HOLDER = """
import sys, time
from pipeline.core.atomic import staging_folder
f = staging_folder(sys.argv[1], "S01")
(f / "half.mot").write_text("x")
print(f, flush=True)
if sys.argv[2] == "live":
    time.sleep(120)
"""


def test_clean_staging_spares_live_owners(tmp_path, caplog):
    out = tmp_path / "out"
    dead = subprocess.run([sys.executable, "-c", _HOLDER, str(out), "dead"], cwd=ROOT, capture_output=True)
    dead_folder = Path(dead.stdout.decode().strip())
    live = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(out), "live"], cwd=ROOT, stdout=subprocess.PIPE
    )
    try:
        live_folder = Path(live.stdout.readline().decode().strip())
        legacy = out / STAGING / f"S02-{2**22 + 7}-0"  # the old layout, a pid that cannot exist
        legacy.mkdir()
        assert clean_staging(out) == 2
        assert not dead_folder.parent.exists() and not legacy.exists()
        assert (live_folder / "half.mot").is_file()  # a live process's files are never touched
        assert "live process left alone" in caplog.text
        release_staging(out)
        assert (out / STAGING).is_dir()  # still holds the live owner
    finally:
        live.kill()
        live.wait()
    assert clean_staging(out) == 1 and not live_folder.exists()
    release_staging(out)
    assert not (out / STAGING).exists()


_GRANDCHILD = """
import sys, time
import pipeline.core.lifeline as lifeline
if sys.argv[1] == "watchdog":
    lifeline._pdeathsig = lambda: False  # the portable fallback alone
lifeline.bind_to_parent(None if sys.argv[2] == "parent" else int(sys.argv[2]), interval=0.1)
print("bound", flush=True)
time.sleep(120)
"""
_MIDDLE = """
import subprocess, sys, time
c = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2], sys.argv[3]], stdout=subprocess.PIPE)
c.stdout.readline()
print(c.pid, flush=True)
time.sleep(120)
"""


@pytest.mark.parametrize("how, whom", [("pdeathsig", "parent"), ("watchdog", "parent"), ("watchdog", "pid")])
def test_bind_to_parent(how, whom):
    """A process bound to its parent (by the kernel, or by the watchdog alone) or to an
    explicit pid dies when that process is SIGKILLed."""
    target = None
    if whom == "pid":  # bound to another process than its parent
        target = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    mid = subprocess.Popen(
        [*[sys.executable, "-c", _MIDDLE, _GRANDCHILD], how, "parent" if target is None else str(target.pid)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    try:
        child = int(mid.stdout.readline())
        assert _alive(child)
        victim = mid if target is None else target
        victim.kill()
        victim.wait()
        _wait(lambda: not _alive(child), 10, "the bound process to exit")
    finally:
        for p in (mid, target):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
