"""``run_archive``: discover -> skip what is done -> batches -> commit -> manifest -> QC + report.

Resuming (``docs/archive.md``): a session is skipped when its last manifest
record is ``done`` with the same fingerprint (input files, config hash, model
hash, package version) and its outputs exist; ``force`` redoes everything,
``retry_failed`` only sessions whose last record is not ``done``.

Atomicity: each session is written into ``DIR/.staging/...`` and committed
by :func:`pipeline.core.atomic.commit_folder` after a ``started`` record;
the ``done`` record follows the commit.  ``.staging`` is emptied when a run
starts, so whatever a kill left there is never used.  A lock file
(``DIR/.lock``, ``flock``) refuses a second run into the same folder.
"""

from __future__ import annotations

import concurrent.futures as cf
import fcntl
import hashlib
import logging
import multiprocessing
import os
import sys
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import torch

from .. import __version__
from ..core.atomic import STAGING, atomic_write_text, clean_staging, commit_folder, staging_folder
from ..core.config import Config
from ..core.errors import SessionError
from ..io.manifest import Manifest, config_hash, file_entry, fingerprint
from ..model.loaders import builtin_model_path
from ..report.html import qc_folder
from .discover import FoundSession, discover_archive
from .options import SPEED_KEYS, RunOptions
from .process import Outcome, RunContext, WorkItem, _worker_init, error_record, error_text, process_batch
from .progress import Progress

__all__ = ["run_archive", "RunSummary", "plan_archive", "model_hash", "RUN_LOG"]

_LOG = logging.getLogger("pipeline.archive")
RUN_LOG = "run.log"
_MAX_WARNINGS = 20


@dataclass
class RunSummary:
    """What a run did.  ``exit_code``: 0 every session done, 1 any failed."""

    out_dir: Path
    sessions: int = 0
    processed: int = 0
    skipped: int = 0
    done: int = 0
    failed: list[str] = field(default_factory=list)  # failed in this run or still failed
    frames: int = 0
    seconds: float = 0.0
    qc_flags: int | None = None
    qc_error: str | None = None

    @property
    def exit_code(self) -> int:
        return 1 if self.failed or self.qc_error else 0


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def model_hash(spec: str) -> str:
    """sha256 of a model file's name and bytes (``spec``: a path or a built-in model name)."""
    p = Path(spec)
    if not p.suffix and not p.exists():
        p = builtin_model_path(spec)
    h = hashlib.sha256(p.name.encode())
    h.update(p.read_bytes())
    return h.hexdigest()


def _lock(out: Path):
    f = open(out / ".lock", "a+")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise SessionError(
            "another `mocap run` is writing to this folder",
            path=out,
            fix="wait for it to finish, or choose another --out",
        ) from None
    return f


class _RunLog:
    """Attach ``DIR/run.log`` (INFO and up of ``pipeline.*``) without making the console chattier."""

    def __init__(self, path: Path) -> None:
        self.handler = logging.FileHandler(path, encoding="utf-8")
        self.handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        self.handler.setLevel(logging.INFO)
        self.logger = logging.getLogger("pipeline")
        self.old_level = self.logger.level
        root = logging.getLogger()
        # console handlers keep showing what they showed before (their effective level)
        self.raised = [(h, h.level) for h in root.handlers if h.level == logging.NOTSET]
        for h, _ in self.raised:
            h.setLevel(root.level)

    def __enter__(self):
        self.logger.addHandler(self.handler)
        if self.logger.getEffectiveLevel() > logging.INFO:
            self.logger.setLevel(logging.INFO)
        return self

    def __exit__(self, *exc) -> None:
        self.logger.removeHandler(self.handler)
        self.handler.close()
        self.logger.setLevel(self.old_level)
        for h, lvl in self.raised:
            h.setLevel(lvl)


def plan_archive(
    found: Sequence[FoundSession],
    manifest: Manifest,
    out: Path,
    options: RunOptions,
    cfg_hash: str,
    model_hash: str,
    *,
    force: bool = False,
    retry_failed: bool = False,
) -> tuple[list[WorkItem], list[WorkItem]]:
    """``(to_process, skipped)`` work items, both in discovery order."""
    todo: list[WorkItem] = []
    skip: list[WorkItem] = []
    for f in found:
        inputs = tuple(file_entry(p, content=options.fingerprint == "sha256") for p in f.input_files())
        fp = fingerprint(list(inputs), cfg_hash, model_hash, __version__)
        item = WorkItem(f, fp, inputs)
        rec = manifest.sessions.get(f.name)
        if force:
            todo.append(item)
        elif retry_failed:
            (todo if rec is not None and rec.get("status") != "done" else skip).append(item)
        else:
            (skip if manifest.is_done(f.name, fp, out) else todo).append(item)
    return todo, skip


def _record(item: WorkItem, o: Outcome, run_id: str, status: str | None = None) -> dict:
    return {
        "kind": "session",
        "session": item.name,
        "status": status or o.status,
        "folder": str(item.found.folder),
        "subject": o.subject,
        "fingerprint": item.fingerprint,
        "inputs": list(item.inputs),
        "outputs": o.outputs,
        "timings": o.timings,
        "frames": o.frames,
        "trials": o.trials,
        "warnings": len(o.warnings),
        "warning_list": o.warnings[:_MAX_WARNINGS],
        "error": o.error,
        "lab_frame": o.lab_frame,
        "run_id": run_id,
        "time": _now(),
    }


def _batches(items: list[WorkItem], size: int) -> list[list[WorkItem]]:
    return [items[i : i + size] for i in range(0, len(items), size)]


def _pool(jobs: int, threads: int, log_path: Path) -> cf.ProcessPoolExecutor:
    mp = multiprocessing.get_context("spawn")  # no fork of a process holding torch threads
    return cf.ProcessPoolExecutor(
        max_workers=jobs, mp_context=mp, initializer=_worker_init, initargs=(threads, str(log_path))
    )


def _worker_died(ctx: RunContext, it: WorkItem) -> Outcome:
    e = SessionError(
        "the worker process died while processing this session (killed, or out of memory?)",
        path=it.found.folder,
        fix="run it alone with --jobs 1 -v, or lower [run] batch_size",
    )
    err = error_record("worker", e)
    staged = staging_folder(ctx.out_dir, it.name)
    atomic_write_text(staged / "error.txt", error_text(it.name, it.found.folder, err))
    return Outcome(it.name, "failed", str(staged), error=err)


def _run_pool(batches, ctx: RunContext, jobs: int, threads: int, commit, log_path: Path) -> None:
    """Batches in ``jobs`` worker processes.

    A dead worker breaks the whole pool, so every batch without a result is then redone one
    session at a time in a one-worker pool: sessions run in submission order there, so the
    first one without a result when that pool breaks is the one that killed it (failed,
    stage ``worker``); the sessions after it are queued again.
    """
    singles: list[WorkItem] = []
    with _pool(jobs, threads, log_path) as pool:
        futures = {pool.submit(process_batch, b, ctx): b for b in batches}
        try:
            for fut in cf.as_completed(futures):
                try:
                    outcomes = fut.result()
                except cf.process.BrokenProcessPool:
                    singles += futures[fut]
                    continue
                for item, o in zip(futures[fut], outcomes):
                    commit(item, o)
        except KeyboardInterrupt:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
    order = {it.name: k for k, b in enumerate(batches) for it in b}
    singles.sort(key=lambda it: order[it.name])
    while singles:
        _LOG.warning("a worker process died; redoing %d session(s) one at a time", len(singles))
        with _pool(1, threads, log_path) as pool:
            futs = [(it, pool.submit(process_batch, [it], ctx)) for it in singles]
            rest: list[WorkItem] = []
            for k, (it, fut) in enumerate(futs):
                try:
                    commit(it, fut.result()[0])
                except cf.process.BrokenProcessPool:
                    commit(it, _worker_died(ctx, it))
                    rest = [x for x, f in futs[k + 1 :]]
                    break
        singles = rest


def run_archive(
    roots: Sequence[str | Path],
    out: str | Path,
    *,
    config: str | Path | None = None,
    overrides: dict[str, dict] | None = None,
    force: bool = False,
    retry_failed: bool = False,
    progress_bar: bool = False,
    dry_run: bool = False,
    argv: Sequence[str] | None = None,
    stream=None,
) -> RunSummary:
    """Process every session under ``roots`` into ``out`` (see the module docstring).

    ``overrides`` = ``{section: {key: value}}`` laid over the config file (command line).
    Returns a :class:`RunSummary`; per-session problems never raise.
    """
    if force and retry_failed:
        raise ValueError("force and retry_failed exclude each other")
    out = Path(os.path.abspath(out))
    _check_roots(roots, out)
    ctx = RunContext(
        str(out),
        None if config is None else str(Path(config).resolve()),
        tuple((s, tuple(sorted(kv.items()))) for s, kv in (overrides or {}).items()),
    )
    cfg = ctx.config()
    options = RunOptions.from_config(cfg)
    out.mkdir(parents=True, exist_ok=True)
    summary = RunSummary(out)
    t_start = time.perf_counter()
    with _lock(out), _RunLog(out / RUN_LOG):
        _clean_staging(out)
        plan = _plan(roots, out, cfg, options, force=force, retry_failed=retry_failed)
        summary.sessions, summary.skipped = len(plan.found), len(plan.skipped)
        if dry_run:
            _print_plan(plan, force, stream or sys.stdout)
            return summary
        run_id = _start_run(plan, ctx, options, roots, argv)
        _process(plan, ctx, options, _Commit(plan.manifest, out, run_id, summary), progress_bar, stream)
        _remove_empty_staging(out)
        _end_run(plan, run_id, summary, t_start)
        _qc_and_report(out, cfg, summary)
        _log_finished(summary)
    return summary


# ------------------------------------------------------------------ the stages
def _check_roots(roots: Sequence[str | Path], out: Path) -> None:
    out_real = os.path.realpath(out)
    for r in roots:
        rp = os.path.realpath(r)
        if rp == out_real or rp.startswith(out_real + os.sep):
            raise SessionError(
                "archive root is the output folder or inside it",
                path=r,
                fix="write the outputs somewhere else (--out)",
            )


def _clean_staging(out: Path) -> None:
    n_stale = clean_staging(out)
    if n_stale:
        _LOG.info("removed %d unfinished staging folder(s) of an interrupted run", n_stale)


@dataclass
class _Plan:
    """What a run found and will do: sessions in discovery order, split into work and skips."""

    found: list[FoundSession]
    manifest: Manifest
    todo: list[WorkItem]
    skipped: list[WorkItem]
    config_hash: str
    model_hash: str


def _plan(
    roots: Sequence[str | Path],
    out: Path,
    cfg: Config,
    options: RunOptions,
    *,
    force: bool,
    retry_failed: bool,
) -> _Plan:
    """Discover the sessions, read the manifest, fingerprint the inputs, decide what to redo."""
    found = discover_archive(roots, cfg, out=out)
    manifest = Manifest.open(out)
    drop = {"run": SPEED_KEYS, "qc": set(cfg["qc"])}
    c_hash = config_hash(cfg.sections, drop=drop)
    m_hash = model_hash(options.model)
    todo, skipped = plan_archive(
        found, manifest, out, options, c_hash, m_hash, force=force, retry_failed=retry_failed
    )
    _LOG.info(
        "%d session(s) under %s: %d to process, %d up to date",
        len(found),
        ", ".join(map(str, roots)),
        len(todo),
        len(skipped),
    )
    return _Plan(found, manifest, todo, skipped, c_hash, m_hash)


def _print_plan(plan: _Plan, force: bool, stream) -> None:
    """``--dry-run``: one line per session, what would happen and why."""
    for it in plan.todo:
        rec = plan.manifest.sessions.get(it.name)
        if rec is None:
            why = "new"
        elif rec.get("status") != "done":
            why = rec["status"]
        else:
            why = "forced" if force else "changed"
        print(f"process  {it.name:30s} {why:8s} {it.found.folder}", file=stream)
    for it in plan.skipped:
        print(f"skip     {it.name:30s} {'':8s} {it.found.folder}", file=stream)


def _start_run(plan: _Plan, ctx: RunContext, options: RunOptions, roots: Sequence[str | Path], argv) -> str:
    """Append the run's ``start`` record; returns the run id."""
    run_id = uuid.uuid4().hex[:12]
    plan.manifest.append(
        {
            "kind": "run",
            "event": "start",
            "run_id": run_id,
            "time": _now(),
            "roots": [str(Path(r).resolve()) for r in roots],
            "out": ctx.out_dir,
            "argv": list(argv) if argv is not None else None,
            "version": __version__,
            "config_hash": plan.config_hash,
            "model": options.model,
            "model_hash": plan.model_hash,
            "config": ctx.config_path,
            "sessions": len(plan.found),
            "to_process": len(plan.todo),
        }
    )
    return run_id


class _Commit:
    """Called once per processed session (in this process, whichever worker did the work):
    ``started`` record, staged folder -> final folder, the session's record, counts, log."""

    def __init__(self, manifest: Manifest, out: Path, run_id: str, summary: RunSummary) -> None:
        self.manifest, self.out, self.run_id, self.summary = manifest, out, run_id, summary
        self.progress: Progress | None = None

    def __call__(self, item: WorkItem, o: Outcome) -> None:
        if o.staged is not None:
            self.manifest.append(_record(item, o, self.run_id, status="started"))
            commit_folder(o.staged, self.out / item.name)
            o.outputs = sorted(p.name for p in (self.out / item.name).iterdir() if p.is_file())
        self.manifest.append(_record(item, o, self.run_id))
        self.summary.processed += 1
        self.summary.frames += o.frames
        if o.status == "done":
            self.summary.done += 1
            _LOG.info(
                "%s: done (%d trial(s), %d frames, %.1f s, %d warning(s))",
                item.name,
                o.trials,
                o.frames,
                o.timings.get("total", 0.0),
                len(o.warnings),
            )
        else:
            assert o.error is not None  # a failed outcome carries its error
            _LOG.info("%s: FAILED at %s: %s", item.name, o.error["stage"], o.error["message"])
        if self.progress is not None:
            self.progress.session_finished(o.status != "done")


def _process(
    plan: _Plan, ctx: RunContext, options: RunOptions, commit: _Commit, progress_bar: bool, stream
) -> None:
    """The sessions to do, in batches: in this process, or in ``jobs`` worker processes."""
    prog = Progress(len(plan.todo), every=options.progress_seconds, bar=progress_bar, stream=stream)
    commit.progress = prog
    batches = _batches(plan.todo, options.batch_size)
    old_threads = _set_threads(options.threads)
    try:
        if options.jobs > 1 and len(batches) > 1:
            log_path = Path(ctx.out_dir) / RUN_LOG
            _run_pool(batches, ctx, min(options.jobs, len(batches)), options.threads, commit, log_path)
        else:
            for b in batches:
                for item, o in zip(b, process_batch(b, ctx, progress=prog.add_frames)):
                    commit(item, o)
    finally:
        _set_threads(old_threads)
        prog.close()


def _remove_empty_staging(out: Path) -> None:
    try:
        (out / STAGING).rmdir()  # only when empty: leftovers stay for clean_staging
    except OSError:
        pass


def _end_run(plan: _Plan, run_id: str, summary: RunSummary, t_start: float) -> None:
    """Sessions still failed, the run's ``end`` record, and the manifest compacted."""
    summary.failed = [
        f.name for f in plan.found if plan.manifest.sessions.get(f.name, {}).get("status") != "done"
    ]
    summary.seconds = time.perf_counter() - t_start
    plan.manifest.append(
        {
            "kind": "run",
            "event": "end",
            "run_id": run_id,
            "time": _now(),
            "seconds": round(summary.seconds, 3),
            "processed": summary.processed,
            "done": summary.done,
            "skipped": summary.skipped,
            "failed": summary.failed,
            "frames": summary.frames,
        }
    )
    plan.manifest.compact()


def _set_threads(n: int) -> int:
    old = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    return old


def _qc_and_report(out: Path, cfg: Config, summary: RunSummary) -> None:
    """``DIR/qc/*.csv`` and ``DIR/report.html`` from the written outputs (as ``mocap qc`` does)."""
    try:
        summary.qc_flags = len(qc_folder(out, cfg).flags)
    except Exception as e:  # noqa: BLE001 - the sessions are written; report the QC problem
        _LOG.exception("dataset QC / report.html failed: %s", e)
        summary.qc_error = f"{type(e).__name__}: {e}"


def _log_finished(summary: RunSummary) -> None:
    _LOG.info(
        "run finished: %d processed (%d done, %d failed now), %d up to date, %.1f s",
        summary.processed,
        summary.done,
        len(summary.failed),
        summary.skipped,
        summary.seconds,
    )
