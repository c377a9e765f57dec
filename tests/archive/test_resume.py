"""Resuming: skip what is done, redo what changed or failed; interrupted runs leave nothing trusted."""

from __future__ import annotations

import json
import os

import pytest

import pipeline.archive.runner as runner
import pipeline.report.subject_files as subject_files
from pipeline.archive import Manifest, run_archive
from pipeline.io.mot import read_motion


def _files(out):
    """{relative path: (inode, mtime_ns)} of every session output (not the run-level files)."""
    return {
        str(p.relative_to(out)): (p.stat().st_ino, p.stat().st_mtime_ns)
        for d in sorted(out.iterdir())
        if d.is_dir() and d.name[0] == "S"
        for p in sorted(d.iterdir())
    }


def test_resume_skips_done_and_redoes_changed(small_archive, tmp_path):
    out = tmp_path / "out"
    first = run_archive([small_archive], out)
    assert (first.processed, first.done, first.failed, first.exit_code) == (2, 2, [], 0)
    files = _files(out)
    rec1 = dict(Manifest.open(out).sessions)

    again = run_archive([small_archive], out)
    assert (again.processed, again.skipped, again.exit_code) == (0, 2, 0)
    assert _files(out) == files  # nothing rewritten
    assert Manifest.open(out).sessions == rec1  # same records, same timings

    static = small_archive / "S02" / "S02_static.trc"
    st = static.stat()
    os.utime(static, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))  # "edited"
    third = run_archive([small_archive], out)
    assert (third.processed, third.skipped) == (1, 1)
    rec3 = Manifest.open(out).sessions
    assert rec3["S01"] == rec1["S01"]
    assert rec3["S02"]["run_id"] != rec1["S02"]["run_id"] and rec3["S02"]["status"] == "done"
    assert rec3["S02"]["fingerprint"] != rec1["S02"]["fingerprint"]
    now = _files(out)
    assert {k: v for k, v in now.items() if k.startswith("S01/")} == {
        k: v for k, v in files.items() if k.startswith("S01/")
    }
    assert all(now[k][0] != files[k][0] for k in now if k.startswith("S02/"))  # new files

    assert run_archive([small_archive], out, force=True).processed == 2
    assert run_archive([small_archive], out, retry_failed=True).processed == 0  # nothing failed
    # the manifest is compacted: last run's two records + one per session
    kinds = [json.loads(x)["kind"] for x in (out / "manifest.jsonl").read_text().splitlines()]
    assert kinds == ["run", "run", "session", "session"]


def test_failed_session_is_retried_and_config_changes_redo(small_archive, tmp_path):
    out = tmp_path / "out"
    bad = small_archive / "S02" / "session.toml"
    bad.write_text('statik = "S02_static.trc"\n')  # unknown key
    s = run_archive([small_archive], out)
    assert s.failed == ["S02"] and s.exit_code == 1
    err = Manifest.open(out).sessions["S02"]["error"]
    assert err["type"] == "ConfigError" and "statik" in err["message"]
    assert run_archive([small_archive], out, retry_failed=True).processed == 1  # still broken
    bad.unlink()
    s = run_archive([small_archive], out)
    assert (s.processed, s.done, s.failed) == (1, 1, [])
    assert not (out / "S02" / "error.txt").exists()
    # a result-changing config key redoes everything; a speed-only key does not
    cfg = tmp_path / "run.toml"
    cfg.write_text("[run]\nbatch_size = 1\njobs = 1\n")
    assert run_archive([small_archive], out, config=cfg).processed == 0
    cfg.write_text("[run]\nformats = ['mot', 'simm']\n")
    s = run_archive([small_archive], out, config=cfg)
    assert s.processed == 2 and (out / "S01" / "S01_walk01_simm.mot").is_file()


def test_interrupt_while_writing_leaves_nothing_trusted(small_archive, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = subject_files.write_ik_outputs
    calls = []

    def dying(result, model, folder, stems, **kw):
        calls.append(stems[0])
        if stems[0].startswith("S02"):
            (folder / f"{stems[0]}.mot").write_text("half a file")  # a partial file, then Ctrl-C
            raise KeyboardInterrupt
        return real(result, model, folder, stems, **kw)

    monkeypatch.setattr(subject_files, "write_ik_outputs", dying)
    with pytest.raises(KeyboardInterrupt):
        run_archive([small_archive], out, overrides={"run": {"batch_size": 1}})
    man = Manifest.open(out)
    assert man.sessions["S01"]["status"] == "done"
    assert "S02" not in man.sessions  # no record, let alone done
    assert not (out / "S02").exists()  # no file under a final name
    assert any((out / ".staging").rglob("S02_walk01.mot"))  # the partial file is hidden

    monkeypatch.setattr(subject_files, "write_ik_outputs", real)
    s = run_archive([small_archive], out)
    assert (s.processed, s.skipped, s.done) == (1, 1, 1)
    assert not (out / ".staging").exists()  # cleaned, then removed
    assert read_motion(out / "S02" / "S02_walk01.mot").values.shape[0] == 25


def test_interrupt_between_the_folder_renames_is_redone(small_archive, tmp_path, monkeypatch):
    out = tmp_path / "out"
    run_archive([small_archive], out)

    def killed(staged, final):  # the old folder is moved away, then the process dies
        os.replace(final, str(staged) + "-old")
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "commit_folder", killed)
    with pytest.raises(KeyboardInterrupt):
        run_archive([small_archive], out, force=True)
    assert Manifest.open(out).sessions["S01"]["status"] == "started"
    assert not (out / "S01").exists()
    monkeypatch.undo()
    s = run_archive([small_archive], out)
    assert (s.processed, s.skipped) == (1, 1)  # S01 redone, S02 trusted
    assert (out / "S01" / "S01_walk01.mot").is_file()


def test_worker_processes_give_the_same_results(small_archive, tmp_path):
    one = run_archive([small_archive], tmp_path / "one")
    two = run_archive([small_archive], tmp_path / "two", overrides={"run": {"jobs": 2, "batch_size": 1}})
    assert one.done == two.done == 2
    for name in ("S01", "S02"):
        # batch of 2 in this process vs 1 subject per batch in workers: the same bytes
        for f in sorted((tmp_path / "one" / name).iterdir()):
            assert f.read_bytes() == (tmp_path / "two" / name / f.name).read_bytes(), f.name


def _dies_on_s02(items, ctx, threads, key):
    """Stands in for run_batch on a Dask worker: a worker given S02 is killed (os._exit)."""
    from pipeline.archive.cluster import run_batch

    if any(it.name == "S02" for it in items):
        os._exit(9)
    return run_batch(items, ctx, threads, key)


def test_a_dying_worker_fails_only_its_session(small_archive, tmp_path, monkeypatch):
    """S02 kills its worker on every attempt: the batch is retried once (on the restarted
    worker), then S02 alone is failed with the reason; S01 is done."""
    from pipeline.archive import cluster

    monkeypatch.setattr(cluster, "run_batch", _dies_on_s02)
    s = run_archive([small_archive], tmp_path / "out", overrides={"run": {"jobs": 2, "batch_size": 2}})
    assert s.failed == ["S02"] and s.done == 1
    err = Manifest.open(tmp_path / "out").sessions["S02"]["error"]
    assert err["stage"] == "worker" and "died" in err["message"]
    assert "worker process died" in (tmp_path / "out" / "S02" / "error.txt").read_text()
