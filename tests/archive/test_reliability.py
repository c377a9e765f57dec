"""Overnight reliability of `mocap run` / `mocap qc` (issue 14): each test reproduces one
defect of the fault-injection campaign.  The kill-and-resume, planted-bad-sessions and
hostile-names campaigns are in their own files (test_kill_resume.py, test_planted.py,
test_hostile_names.py)."""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import pytest

import pipeline.archive.runner as runner
import pipeline.core.atomic as atomic
import pipeline.report.qc as report_qc
from pipeline.archive import Manifest, run_archive
from pipeline.archive.lock import EXIT_BUSY, lock_output
from pipeline.archive.progress import Progress
from pipeline.cli import main
from pipeline.core.errors import OutputError
from tests.archive.conftest import copy_session


def _records(out: Path) -> dict:
    return dict(Manifest.open(out).sessions)


def _lines_are_json(path: Path) -> None:
    for line in path.read_text().splitlines():
        json.loads(line)


@pytest.fixture()
def two(tiny_pool, tmp_path) -> Path:
    root = tmp_path / "archive"
    copy_session(tiny_pool, "S01", root / "S01")
    copy_session(tiny_pool, "S03", root / "S03")
    return root


@pytest.fixture(scope="module")
def finished(tiny_pool, tmp_path_factory) -> tuple[Path, Path]:
    """A finished run of one session (read-only uses are shared)."""
    base = tmp_path_factory.mktemp("finished")
    root = base / "archive"
    copy_session(tiny_pool, "S01", root / "S01")
    out = base / "out"
    assert main(["run", str(root), "--out", str(out)]) == 0
    return root, out


# ----------------------------------------------------------------- item 1: long names
def test_long_session_names_are_bounded_and_rerun(tiny_pool, tmp_path):
    root = tmp_path / "archive"
    long = "L" * 250
    copy_session(tiny_pool, "S01", root / long)
    copy_session(tiny_pool, "S03", root / ("N" * 130) / ("M" * 130))  # nested: N...__M... > 255
    copy_session(tiny_pool, "S04", root / "S04")
    out = tmp_path / "out"
    s = run_archive([root], out)
    assert (s.done, s.failed) == (3, [])
    names = sorted(_records(out))
    assert all(len(n.encode()) <= 120 for n in names) and "S04" in names
    assert names[0].startswith("L" * 100) and names[0] != names[1]
    for n in names:
        assert (out / n / "static_report.json").is_file()
        assert all(len(p.name.encode()) <= 255 for p in (out / n).iterdir())
    again = run_archive([root], out)  # the archive finishes again: nothing to redo
    assert (again.skipped, again.processed, again.exit_code) == (3, 0, 0)


def test_a_file_system_error_fails_only_its_session(two, tmp_path, monkeypatch):
    real = runner.commit_folder

    def commit(staged, final):
        if Path(final).name == "S03":
            raise OSError(errno.ENAMETOOLONG, "File name too long", str(final))
        return real(staged, final)

    monkeypatch.setattr(runner, "commit_folder", commit)
    s = run_archive([two], tmp_path / "out")
    assert (s.done, s.failed) == (1, ["S03"])
    err = _records(tmp_path / "out")["S03"]["error"]
    assert (err["stage"], err["type"]) == ("commit", "OutputError")
    assert "file name too long" in err["message"] and "shorter" in err["fix"]


# ----------------------------------------------------------------- item 3: full disk
def test_disk_full_fails_the_session_being_written(two, tmp_path, monkeypatch):
    real = atomic._fsync

    def fsync(path):
        if "S03" in str(path):  # every file of S03 hits a full disk
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path)

    monkeypatch.setattr(atomic, "_fsync", fsync)
    out = tmp_path / "out"
    s = run_archive([two], out)
    assert (s.done, s.failed) == (1, ["S03"])
    rec = _records(out)
    err = rec["S03"]["error"]
    assert err["stage"] == "write" and "disk full while writing" in err["message"]
    assert err["path"].endswith(".csv") and ".tmp-" not in err["path"]
    assert "free space" in err["fix"]
    assert "error.txt could not be written" in err["note"]  # error.txt is on the full disk too
    assert not (out / "S03").exists()  # nothing half-written under the final name
    assert all((out / "S01" / f).stat().st_size > 0 for f in rec["S01"]["outputs"])
    assert not (out / ".staging").exists()  # the partial files were removed


def test_disk_full_for_the_manifest_stops_the_run_cleanly(two, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    real = Manifest.append
    appended = []

    def append(self, record):
        if len(appended) >= 3:  # run start, S01 started, S01 done; then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        appended.append(record)
        return real(self, record)

    monkeypatch.setattr(Manifest, "append", append)
    code = main(["run", str(two), "--out", str(out), "--batch-size", "1"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert "the run stopped: disk full" in err and "rerun resumes" in err
    _lines_are_json(out / "manifest.jsonl")
    assert {k: v["status"] for k, v in _records(out).items()} == {"S01": "done"}
    monkeypatch.setattr(Manifest, "append", real)
    s = run_archive([two], out)  # space freed: the run resumes
    assert (s.skipped, s.processed, s.done) == (1, 1, 1)


@pytest.fixture()
def tiny_tmpfs(tmp_path):
    """A 1 MB tmpfs (root only): a real full disk (a session writes ~0.36 MB)."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; the fault-injection tests above cover ENOSPC")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_real_full_disk(tiny_pool, tmp_path, tiny_tmpfs, capsys):
    root = tmp_path / "archive"
    for k in range(1, 5):
        copy_session(tiny_pool, f"S0{k}", root / f"S0{k}")
    out = tiny_tmpfs / "out"
    code = main(["run", str(root), "--out", str(out), "--batch-size", "1"])
    std = capsys.readouterr()
    assert code == 1 and "Traceback" not in std.err
    rec = _records(out)
    done = [n for n, r in rec.items() if r["status"] == "done"]
    failed = [r for r in rec.values() if r["status"] == "failed"]
    assert done and (failed or "the run stopped: disk full" in std.err)
    assert all("disk full" in r["error"]["message"] for r in failed)
    for n in done:  # what was committed stays valid
        assert all((out / n / f).stat().st_size > 0 for f in rec[n]["outputs"])
    _lines_are_json(out / "manifest.jsonl")


# ----------------------------------------------------------------- item 6: read-only DIR
@pytest.fixture()
def read_only(tmp_path):
    """``make_ro(folder)``: turn a folder read-only (chmod, or a read-only bind mount as root)."""
    mounts = []

    def make_ro(folder: Path) -> None:
        if os.geteuid() != 0:
            for p in [folder, *folder.rglob("*")]:
                p.chmod(0o555 if p.is_dir() else 0o444)
            return
        r = subprocess.run(["mount", "--bind", "-o", "ro", str(folder), str(folder)], capture_output=True)
        r2 = subprocess.run(["mount", "-o", "remount,bind,ro", str(folder)], capture_output=True)
        if r.returncode or r2.returncode:
            pytest.skip(f"cannot make a read-only mount: {(r.stderr or r2.stderr).decode().strip()}")
        mounts.append(folder)

    yield make_ro
    for m in mounts:
        subprocess.run(["umount", "-l", str(m)], check=False)


def test_read_only_output_folder(tiny_pool, tmp_path, read_only, capsys):
    root = tmp_path / "archive"
    copy_session(tiny_pool, "S01", root / "S01")
    out = tmp_path / "out"
    assert main(["run", str(root), "--out", str(out)]) == 0
    capsys.readouterr()
    read_only(out)
    assert main(["run", str(root), "--out", str(out)]) == 2  # the no-op rerun
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(out) in err and ("read-only" in err or "permission" in err) and "--out" in err
    assert main(["run", str(root), "--out", str(out), "--dry-run"]) == 0  # needs no write access
    assert "skip     S01" in capsys.readouterr().out
    assert main(["qc", str(out)]) == 2
    assert "Traceback" not in capsys.readouterr().err
    assert main(["run", str(root), "--out", str(out / "new")]) == 2  # cannot even be created


def test_dry_run_creates_nothing(two, tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["run", str(two), "--out", str(out), "--dry-run"]) == 0
    assert "process  S01" in capsys.readouterr().out and not out.exists()


# ----------------------------------------------------------------- items 12, 13: the lock
def test_qc_and_run_refuse_while_another_writer_holds_the_lock(finished, capsys):
    root, out = finished
    before = {p.name: p.read_bytes() for p in (out / "qc").iterdir()}
    manifest = (out / "manifest.jsonl").read_bytes()
    with lock_output(out):
        assert main(["qc", str(out)]) == EXIT_BUSY
        assert main(["run", str(root), "--out", str(out), "--force"]) == EXIT_BUSY
        err = capsys.readouterr().err
        assert err.count("another `mocap run` or `mocap qc` is writing") == 2 and "Traceback" not in err
        assert main(["run", str(root), "--out", str(out), "--dry-run"]) == 0  # reading is fine
    assert {p.name: p.read_bytes() for p in (out / "qc").iterdir()} == before
    assert (out / "manifest.jsonl").read_bytes() == manifest
    assert main(["qc", str(out)]) == 0  # free again


# ----------------------------------------------------------------- item 10: QC temp files
def test_qc_leaves_no_temp_files_and_is_committed_whole(finished, monkeypatch):
    _, out = finished
    (out / "qc" / ".sessions.tmp-999999-3.csv").write_text("half")  # a kill during the QC
    (out / ".report.tmp-999999-1.html").write_text("half")
    assert main(["qc", str(out)]) == 0
    assert not [p for p in out.rglob("*.tmp-*")]
    before = {p.name: p.read_bytes() for p in (out / "qc").iterdir()}
    real, calls = report_qc.atomic_write, []

    def dying(path, write):
        calls.append(path)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the tables
        return real(path, write)

    monkeypatch.setattr(report_qc, "atomic_write", dying)
    assert main(["qc", str(out)]) == 130  # interrupted
    assert {p.name: p.read_bytes() for p in (out / "qc").iterdir()} == before  # old tables, whole
    assert not [p for p in out.rglob("*.tmp-*")] and not (out / ".staging").exists()


# ----------------------------------------------------------------- item 17: ETA
def test_eta_counts_frames_not_sessions(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr("pipeline.archive.progress.time.perf_counter", lambda: clock[0])
    # 16 sessions of 100 frames (1000 bytes) each, 1 s per session, committed per batch of 8
    p = Progress(16, every=0.0, sizes=[1000] * 16)
    clock[0] = 8.0
    p.add_frames(800)  # the whole first batch is solved ...
    p.session_finished(False, frames=100, size=1000)  # ... and its first session committed
    assert p.eta() == pytest.approx(8.0, rel=0.05)  # was 8 s / 1 session x 15 = 120 s
    for _ in range(7):
        p.session_finished(False, frames=100, size=1000)
    assert p.eta() == pytest.approx(8.0, rel=0.05)
    assert "ETA 8s" in p.line()
    clock[0] = 0.0
    q = Progress(4)  # sizes unknown: sessions as before
    clock[0] = 10.0
    q.session_finished(False)
    assert q.eta() == pytest.approx(30.0)


def test_output_error_wording():
    e = atomic.output_error(OSError(errno.ENOSPC, "No space left on device", "/x/y.csv"))
    assert isinstance(e, OutputError) and e.path == "/x/y.csv"
    assert str(e).startswith("/x/y.csv: disk full while writing") and "free space" in e.fix
