"""The ``dask.distributed`` engine of ``mocap run``: ``--jobs N > 1`` (a ``LocalCluster`` of N
single-threaded worker processes) or ``--scheduler ADDRESS`` (an existing scheduler's workers).

``dask`` and ``distributed`` are imported inside the functions, which only those runs call
(``--jobs 1`` never imports dask; without ``distributed`` installed the runner refuses the
engine's options with the install command, :func:`pipeline.archive.runner.require_distributed`).  The division of labour
(``docs/archive.md`` "Engines"):

- a **worker** runs whole batches (:func:`run_batch` = :func:`.process.process_batch`): it
  reads the inputs *by path* (a shared file system: the archive and ``DIR`` must be mounted
  at the same paths on every worker) and writes each session into its own staging folder
  ``DIR/.staging/<owner>/`` (locked while the task runs, released when it returns);
- the **client** (this process) alone appends to the manifest and commits the staged
  folders, in the order the batches finish;
- a worker **lost** mid-batch (killed, out of memory): the scheduler runs the batch again on
  another worker (``distributed.scheduler.allowed-failures``: 1 for our ``LocalCluster``, the
  scheduler's own setting for ``--scheduler``); when it is lost again (``KilledWorker``) the
  batch's sessions are redone one per task, and a session that still kills its worker is
  failed (stage ``worker``) with the reason;
- Ctrl-C / SIGTERM / an exception here: the cluster's worker processes are killed at once
  (the batches in flight are redone by the next run); a SIGKILL of the client takes our
  ``LocalCluster``'s workers down through :func:`pipeline.core.lifeline.bind_to_parent`
  (:func:`bind_worker`), and the scheduler of ``--scheduler`` drops the client's
  tasks (a task already running finishes into its own, locked, staging folder, which a
  resumed run leaves alone).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import torch

from ..core.atomic import detach_staging
from ..core.errors import ConfigError, SessionError
from ..core.lifeline import bind_to_parent
from .process import Outcome, QuietFileHandler, RunContext, WorkItem, error_record, process_batch, stage_error

__all__ = ["run_batch", "run_on_cluster", "bind_worker"]

_LOG = logging.getLogger("pipeline.archive")
#: the event topic of IK frames finished on a worker (live progress on the client)
_FRAMES_TOPIC = "mocap-ik-frames"
#: a worker reports its finished frames at most this often (s)
_REPORT_EVERY = 0.5


def bind_worker() -> None:
    """Setup of every worker of our ``LocalCluster`` (``register_worker_callbacks``, also run
    on the workers a nanny restarts): the worker dies with the client process
    (:func:`~pipeline.core.lifeline.bind_to_parent`; the nanny that starts it lives in the
    client, so the client is its parent process)."""
    bind_to_parent()


class _FrameReporter:
    """``progress(n)`` of :func:`process_batch` on a worker: sends the frames finished to the
    client as ``log_event`` messages, at most every :data:`_REPORT_EVERY` seconds."""

    def __init__(self, key: str) -> None:
        from distributed import get_worker

        self.key, self.pending, self.last = key, 0, time.monotonic()
        self.worker: Any
        try:
            self.worker = get_worker()
        except ValueError:  # not on a worker (tests calling run_batch directly)
            self.worker = None

    def __call__(self, n: int) -> None:
        self.pending += int(n)
        now = time.monotonic()
        if self.worker is not None and self.pending and now - self.last >= _REPORT_EVERY:
            self.flush()
            self.last = now

    def flush(self) -> None:
        if self.worker is not None and self.pending:
            self.worker.log_event(_FRAMES_TOPIC, {"key": self.key, "frames": self.pending})
        self.pending = 0


def run_batch(items: Sequence[WorkItem], ctx: RunContext, threads: int, key: str) -> list[Outcome]:
    """One batch on a worker: :func:`process_batch` with the run's torch threads and its log
    lines in ``DIR/run.log``; the staging folders it wrote are handed over to the client
    (:func:`~pipeline.core.atomic.detach_staging`) when it returns."""
    old = torch.get_num_threads()
    if threads > 0:
        torch.set_num_threads(threads)
    handler = QuietFileHandler(str(Path(ctx.out_dir) / "run.log"), encoding="utf-8")
    handler.setFormatter(
        logging.Formatter("%(asctime)s %(levelname)s %(name)s [worker %(process)d]: %(message)s")
    )
    handler.setLevel(logging.INFO)
    lg = logging.getLogger("pipeline")
    old_level, old_propagate = lg.level, lg.propagate
    lg.propagate = False  # DIR/run.log is the record; the console (and its bars) is the client's
    lg.addHandler(handler)
    if lg.getEffectiveLevel() > logging.INFO:
        lg.setLevel(logging.INFO)
    report = _FrameReporter(key)
    try:
        return process_batch(items, ctx, progress=report)
    finally:
        report.flush()
        lg.removeHandler(handler)
        handler.close()
        lg.setLevel(old_level)
        lg.propagate = old_propagate
        torch.set_num_threads(old)
        detach_staging(ctx.out_dir)


def _worker_lost(ctx: RunContext, it: WorkItem, e: BaseException) -> Outcome:
    err = error_record(
        "worker",
        SessionError(
            f"the worker process died while processing this session, twice (killed, or out of memory?): {e}",
            path=it.found.folder,
            fix="run it alone with --jobs 1 -v, or give the workers more memory",
        ),
    )
    return Outcome(it.name, "failed", stage_error(ctx.out_dir, it.name, it.found.folder, err), error=err)


def _task_failed(ctx: RunContext, it: WorkItem, e: BaseException) -> Outcome:
    """A batch task that raised on its worker (process_batch itself fails sessions, so this is
    the worker's environment: a package it cannot import, a path it cannot reach)."""
    err = error_record(
        "worker",
        SessionError(
            f"the worker could not run this session's batch: {type(e).__name__}: {e}",
            path=it.found.folder,
            fix="the workers need mocap-pipeline installed and the archive and the output folder "
            "at the same paths as this machine (a shared file system)",
        ),
    )
    return Outcome(it.name, "failed", stage_error(ctx.out_dir, it.name, it.found.folder, err), error=err)


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """The scheduler's and nannies' INFO / WARNING lines (in this process) are not the run's:
    only their errors reach the console while the engine runs."""
    lg = logging.getLogger("distributed")
    old = lg.level
    lg.setLevel(logging.ERROR)
    try:
        yield
    finally:
        lg.setLevel(old)


@contextlib.contextmanager
def _client(jobs: int, scheduler: str) -> Iterator[Any]:
    """A connected ``distributed.Client``: to ``scheduler``, or to a fresh ``LocalCluster`` of
    ``jobs`` single-threaded worker processes (killed at once on the way out)."""
    import dask
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=dask.config.get("distributed.comm.timeouts.connect"))
        except OSError as e:
            raise ConfigError(
                f"cannot connect to the dask scheduler {scheduler}: {e}",
                fix="start it (`dask scheduler`) or correct --scheduler / [run] scheduler",
            ) from None
        try:
            yield client
        finally:
            client.close()
        return
    with dask.config.set(
        {
            "distributed.scheduler.allowed-failures": 1,  # a lost worker costs one retry of its batch
            "distributed.admin.system-monitor.gil.enabled": False,
        }
    ):
        cluster = LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            scheduler_port=0,
            host="127.0.0.1",
            silence_logs=logging.ERROR,
            memory_limit=0,
        )
    client = Client(cluster)
    ok = False
    try:
        client.register_worker_callbacks(setup=bind_worker)
        yield client
        ok = True
    finally:
        if not ok:  # Ctrl-C, SIGTERM, an error: no waiting for batches in flight
            _kill_local_workers(cluster)
        with contextlib.suppress(Exception):
            client.close(timeout=10)
        with contextlib.suppress(Exception):
            cluster.close(timeout=10)


def _kill_local_workers(cluster: Any) -> None:
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(nanny, "process", None), "pid", None)
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, 9)


def run_on_cluster(
    batches: Sequence[Sequence[WorkItem]],
    ctx: RunContext,
    *,
    jobs: int,
    scheduler: str,
    threads: int,
    commit: Callable[[WorkItem, Outcome], None],
    frames: Callable[[int], None] | None = None,
) -> None:
    """Every batch as one task; ``commit(item, outcome)`` here as results arrive (module
    docstring); ``frames(n)``: IK frames finished on the workers, as they report them."""

    token = uuid.uuid4().hex[:8]
    reported: dict[str, int] = {}
    lock = threading.Lock()

    def on_event(event: Any) -> None:  # the client's event-loop thread
        _, msg = event
        if not isinstance(msg, dict) or not str(msg.get("key", "")).endswith(token):
            return
        with lock:
            reported[msg["key"]] = reported.get(msg["key"], 0) + int(msg["frames"])
        if frames is not None:
            frames(int(msg["frames"]))

    from distributed import KilledWorker, as_completed

    with _quiet_dask(), _client(jobs, scheduler) as client:
        if frames is not None:
            client.subscribe_topic(_FRAMES_TOPIC, on_event)
        of: dict[str, list[WorkItem]] = {}

        def submit(b: Sequence[WorkItem]) -> Any:
            key = f"mocap-batch-{b[0].name}-{len(of)}-{token}"
            of[key] = list(b)
            return client.submit(run_batch, list(b), ctx, threads, key, key=key, pure=False)

        ac = as_completed([submit(b) for b in batches])
        for fut in ac:
            items = of[fut.key]
            try:
                outcomes = fut.result()
            except KilledWorker as e:
                if len(items) > 1:
                    _LOG.warning(
                        "a worker died twice on a batch of %d sessions; redoing them one per task", len(items)
                    )
                    for it in items:
                        ac.add(submit([it]))
                else:
                    commit(items[0], _worker_lost(ctx, items[0], e))
                continue
            except Exception as e:  # noqa: BLE001 - the worker's environment, not a session
                _LOG.error("a batch failed on its worker: %s", e)
                for it in items:
                    commit(it, _task_failed(ctx, it, e))
                continue
            if frames is not None:  # what the worker did not report live
                with lock:
                    seen = reported.pop(fut.key, 0)
                frames(max(sum(o.frames for o in outcomes) - seen, 0))
            for item, o in zip(items, outcomes):
                commit(item, o)
        if frames is not None:
            with contextlib.suppress(Exception):
                client.unsubscribe_topic(_FRAMES_TOPIC)
