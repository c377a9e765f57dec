"""``run_archive``: discover -> skip what is done -> batches -> commit -> manifest -> QC + report.

Resuming (``docs/archive.md``): a session is skipped when its last manifest
record is ``done`` with the same fingerprint (input files, config hash, model
hash, package version) and its outputs exist; ``force`` redoes everything,
``retry_failed`` only sessions whose last record is not ``done``.

Atomicity: each session is written into ``DIR/.staging/<owner>/...`` and committed
by :func:`pipeline.core.atomic.commit_folder` after a ``started`` record;
the ``done`` record follows the commit.  What dead processes left in ``.staging``
is removed when a run starts (a live process's folder is never touched), so
whatever a kill left there is never used.  The lock (:mod:`.lock`, ``DIR/.lock``)
refuses a second run or QC into the same folder.

File-system errors: one that concerns a session (its staging folder, its files, its
commit: a name too long, a full disk) fails that session only; one that makes the
run's own records impossible (the manifest cannot be appended) stops the run with an
:class:`~pipeline.core.errors.OutputError` -- what was committed stays valid and a
rerun resumes from it.
"""

from __future__ import annotations

import hashlib
import logging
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
from ..core.atomic import clean_staging, commit_folder, output_error, release_staging
from ..core.config import Config
from ..core.errors import ConfigError, OutputError, SessionError
from ..io.manifest import Manifest, config_hash, file_entry, fingerprint
from ..model.loaders import builtin_model_path
from ..report.dataset import commit_session_dataset
from ..report.html import qc_folder
from .cluster import run_on_cluster
from .discover import FoundSession, discover_archive
from .lock import lock_output
from .options import SPEED_KEYS, RunOptions
from .process import (
    Outcome,
    QuietFileHandler,
    RunContext,
    WorkItem,
    discard_folder,
    error_record,
    process_batch,
)
from .progress import Progress

__all__ = ["run_archive", "RunSummary", "plan_archive", "model_hash", "RUN_LOG", "require_distributed"]

_LOG = logging.getLogger("pipeline.archive")
RUN_LOG = "run.log"
_MAX_WARNINGS = 20


@dataclass
class RunSummary:
    """What a run did.  ``exit_code``: 0 every session done, 1 any session (or one of its
    trials) failed or the QC failed."""

    out_dir: Path
    sessions: int = 0
    processed: int = 0
    skipped: int = 0
    done: int = 0
    failed: list[str] = field(default_factory=list)  # failed in this run or still failed
    failed_trials: list[str] = field(default_factory=list)  # "session/file" of unreadable trials
    frames: int = 0
    seconds: float = 0.0
    qc_flags: int | None = None
    qc_error: str | None = None

    @property
    def exit_code(self) -> int:
        return 1 if self.failed or self.failed_trials or self.qc_error else 0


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


class _RunLog:
    """Attach ``DIR/run.log`` (INFO and up of ``pipeline.*``) without making the console chattier."""

    def __init__(self, path: Path) -> None:
        self.handler = QuietFileHandler(path, encoding="utf-8")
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
        "failed_trials": o.failed_trials,
        "findings": o.findings,
        "lab_frame": o.lab_frame,
        "run_id": run_id,
        "time": _now(),
    }


def motion_bytes(item: WorkItem) -> int:
    """Bytes of the session's motion-trial files (from the fingerprint's entries: no I/O)."""
    if item.found.session is None:
        return 0
    motions = {str(p) for p in item.found.session.motions}
    return sum(max(int(e.get("size", 0)), 0) for e in item.inputs if e.get("path") in motions)


def _batches(items: list[WorkItem], size: int) -> list[list[WorkItem]]:
    return [items[i : i + size] for i in range(0, len(items), size)]


#: how to get the dask.distributed engine (the error without it names it)
INSTALL_CLUSTER = "pip install 'mocap-pipeline[cluster]'  (or: pip install distributed)"


def require_distributed(why: str) -> None:
    """A :class:`ConfigError` naming the install command when ``distributed`` is missing."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError(
            f"{why} runs on dask.distributed, which is not installed",
            fix=f"install it: {INSTALL_CLUSTER}; or run in this process with --jobs 1",
        ) from None


def engine_of(options: RunOptions) -> str | None:
    """Why this run needs the dask.distributed engine (``None``: it runs in this process)."""
    if options.scheduler.strip():
        return f"--scheduler {options.scheduler.strip()}"
    if options.jobs > 1:
        return f"--jobs {options.jobs}"
    return None


def run_archive(
    roots: Sequence[str | Path],
    out: str | Path,
    *,
    config: str | Path | None = None,
    overrides: dict[str, dict] | None = None,
    force: bool = False,
    retry_failed: bool = False,
    progress_bar: bool | None = False,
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
    why = engine_of(options)
    if why is not None and not dry_run:
        require_distributed(why)
    summary = RunSummary(out)
    t_start = time.perf_counter()
    if dry_run:  # reads only: no lock, no log, no folder created
        plan = _plan(roots, out, cfg, options, force=force, retry_failed=retry_failed)
        summary.sessions, summary.skipped = len(plan.found), len(plan.skipped)
        _print_plan(plan, force, stream or sys.stdout)
        return summary
    with lock_output(out), _RunLog(out / RUN_LOG):
        _clean_staging(out)
        plan = _plan(roots, out, cfg, options, force=force, retry_failed=retry_failed)
        summary.sessions, summary.skipped = len(plan.found), len(plan.skipped)
        run_id = _start_run(plan, ctx, options, roots, argv)
        _process(plan, ctx, options, _Commit(plan.manifest, out, run_id, summary), progress_bar, stream)
        _end_run(plan, run_id, summary, t_start)
        _qc_and_report(out, cfg, summary)
        _release_staging(out)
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
    try:
        n_stale = clean_staging(out)
    except OSError as e:
        raise output_error(e, "removing the staging folders of an interrupted run") from None
    if n_stale:
        _LOG.info("removed %d unfinished staging folder(s) of an interrupted run", n_stale)


def _append(manifest: Manifest, record: dict) -> None:
    """A manifest record, or stop the run: without its records a run cannot be resumed."""
    try:
        manifest.append(record)
    except OSError as e:
        err = output_error(e, f"appending to {manifest.path.name}")
        raise OutputError(
            f"the run stopped: {err.message}",
            path=manifest.path,
            fix=f"{err.fix}; sessions recorded as done are kept and a rerun resumes from them",
        ) from None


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
    _append(
        plan.manifest,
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
        },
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
            _append(self.manifest, _record(item, o, self.run_id, status="started"))
            try:
                commit_session_dataset(o.staged, self.out, item.name)  # its DIR/dataset/ partitions
                commit_folder(o.staged, self.out / item.name)
                o.outputs = sorted(p.name for p in (self.out / item.name).iterdir() if p.is_file())
            except OSError as e:  # this session only (a full disk, a name too long)
                discard_folder(o.staged)
                err = output_error(e, "committing the session's folder")
                _LOG.error("%s: failed (commit): %s", item.name, err)
                o.status, o.staged, o.outputs, o.error = "failed", None, [], error_record("commit", err)
        _append(self.manifest, _record(item, o, self.run_id))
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
            self.progress.session_finished(o.status != "done", frames=o.frames, size=motion_bytes(item))


def _process(
    plan: _Plan, ctx: RunContext, options: RunOptions, commit: _Commit, progress_bar: bool | None, stream
) -> None:
    """The sessions to do, in batches: in this process, or in ``jobs`` worker processes."""
    prog = Progress(
        len(plan.todo),
        every=options.progress_seconds,
        bar=progress_bar,
        stream=stream,
        sizes=[motion_bytes(it) for it in plan.todo],
    )
    commit.progress = prog
    engine = engine_of(options) if plan.todo else None
    size = options.batch_size
    if engine is not None and not options.scheduler.strip():
        # every local worker gets a batch (outputs do not depend on batch mates)
        size = max(1, min(size, -(-len(plan.todo) // options.jobs)))
    batches = _batches(plan.todo, size)
    old_threads = _set_threads(options.threads)
    try:
        if engine is not None:
            run_on_cluster(
                batches,
                ctx,
                jobs=min(options.jobs, len(batches)),
                scheduler=options.scheduler.strip(),
                threads=options.threads,
                commit=commit,
                frames=prog.add_frames,
            )
        else:
            for b in batches:
                for item, o in zip(b, process_batch(b, ctx, progress=prog.add_frames)):
                    commit(item, o)
    finally:
        _set_threads(old_threads)
        prog.close()


def _release_staging(out: Path) -> None:
    """The workers' staging folders (they have exited) and this process's own, if empty."""
    try:
        clean_staging(out)
        release_staging(out)
    except OSError as e:  # leftovers are removed by the next run
        _LOG.warning("could not remove the staging folders: %s", output_error(e))


def _end_run(plan: _Plan, run_id: str, summary: RunSummary, t_start: float) -> None:
    """Sessions still failed, the run's ``end`` record, and the manifest compacted."""
    summary.failed = [
        f.name for f in plan.found if plan.manifest.sessions.get(f.name, {}).get("status") != "done"
    ]
    summary.failed_trials = [
        f"{f.name}/{t['file']}"
        for f in plan.found
        if plan.manifest.sessions.get(f.name, {}).get("status") == "done"
        for t in plan.manifest.sessions[f.name].get("failed_trials") or ()
    ]
    summary.seconds = time.perf_counter() - t_start
    _append(
        plan.manifest,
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
            "failed_trials": summary.failed_trials,
            "frames": summary.frames,
        },
    )
    try:
        plan.manifest.compact()
    except OSError as e:  # the appended file is complete: only the rewrite is lost
        _LOG.warning("manifest not compacted: %s", output_error(e))


def _set_threads(n: int) -> int:
    old = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    return old


def _qc_and_report(out: Path, cfg: Config, summary: RunSummary) -> None:
    """``DIR/qc/*.csv`` and ``DIR/report.html`` from the written outputs (as ``mocap qc`` does)."""
    try:
        summary.qc_flags = len(qc_folder(out, cfg).flags)
    except OSError as e:  # a full disk: the sessions are committed, say so in one line
        err = output_error(e, "writing the QC tables and report.html")
        _LOG.error("dataset QC / report.html failed: %s", err)
        summary.qc_error = f"{err} (rerun `mocap qc {out}` once fixed)"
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
