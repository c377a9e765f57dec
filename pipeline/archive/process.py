"""Process one batch of sessions: load -> ``process_static`` -> ``solve_motions`` -> write.

Runs in the main process or on a Dask worker (``--jobs N > 1``, ``--scheduler``:
:mod:`.cluster`); everything it gets and returns is picklable.  Each session is written into its own staging folder
(:func:`pipeline.core.atomic.staging_folder`); the caller commits it and
records it in the manifest.  Nothing here stops for one bad session:

- a session that fails to load is failed (stage ``load``), the others go on;
- if the static stage, IK or building the batch raises for the batch, its
  sessions are retried one by one, so only the bad one fails;
- a subject whose static cannot be processed is failed (stage ``static``) with
  ``ScaledSubjects.errors[s]``; one whose motion frames all come back
  ``too_few_markers`` is failed (stage ``ik``) but keeps its outputs.

Non-pipeline exceptions (bugs) fail the session too, with the traceback in
its ``error.txt``; ``KeyboardInterrupt`` still stops the run.  A file-system error
(a full disk, a name too long) while staging or writing a session fails that
session (stage ``write``) with an :class:`~pipeline.core.errors.OutputError`; its
partial files are removed first, to free the space the error needs.
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

from ..core.atomic import atomic_write_text, output_error, staging_folder
from ..core.config import Config, config_from_dict, load_config
from ..core.errors import PipelineError, SolverError
from ..gait.analysis import analyse_subject
from ..gait.clinical import clinical_measures
from ..gait.options import GaitAnalysisOptions
from ..ik.options import IKOptions
from ..ik.session import solve_motions
from ..ik.status import Status, is_solved
from ..io.batch import build_batch
from ..io.session import load_session
from ..model.loaders import load_model
from ..report.dataset import stage_session_dataset, stage_tables
from ..report.gait_files import gait_dataset_tables
from ..report.subject_files import write_static_outputs, write_subject_outputs
from ..static.api import process_static
from ..static.options import StaticOptions
from .discover import FoundSession
from .options import RunOptions

__all__ = [
    "WorkItem",
    "RunContext",
    "Outcome",
    "process_batch",
    "error_record",
    "error_text",
    "stage_error",
    "discard_folder",
    "QuietFileHandler",
]

_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkItem:
    """One session to process, with the fingerprint it will be recorded under."""

    found: FoundSession
    fingerprint: str
    inputs: tuple[dict, ...]

    @property
    def name(self) -> str:
        return self.found.name


@dataclass(frozen=True)
class RunContext:
    """What a worker needs to rebuild the run's settings (a Config is not picklable)."""

    out_dir: str
    config_path: str | None = None
    overrides: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()

    def config(self) -> Config:
        cfg = load_config(self.config_path)
        if self.overrides:
            cfg = config_from_dict(
                {s: dict(kv) for s, kv in self.overrides}, source="<command line>", base=cfg
            )
        return cfg


@dataclass
class Outcome:
    """Result of one session: ``status`` ``done`` / ``failed``, its staged folder and record data."""

    name: str
    status: str
    staged: str | None
    subject: str | None = None
    outputs: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    frames: int = 0
    trials: int = 0
    warnings: list[str] = field(default_factory=list)
    error: dict | None = None
    lab_frame: dict | None = None  # the session's vertical rotation (LabFrame.to_dict())
    findings: list[dict] = field(default_factory=list)  # SessionFinding.to_dict() of each

    @property
    def failed_trials(self) -> list[dict]:
        """``{file, type, message, fix}`` of the motion trials left out as unreadable."""
        return [
            {"file": f["file"], "type": f["details"].get("type"), "message": f["message"], "fix": f["fix"]}
            for f in self.findings
            if f["code"] == "trial_failed"
        ]


def error_record(stage: str, e: BaseException) -> dict:
    """The manifest's ``error`` field: where it failed and the error's context."""
    rec: dict[str, Any] = {"stage": stage, "type": type(e).__name__, "message": str(e)}
    if isinstance(e, PipelineError):
        rec.update(path=e.path, line=e.line, marker=e.marker, fix=e.fix)
    else:
        rec.update(
            path=None,
            line=None,
            marker=None,
            fix="this is a bug in mocap-pipeline: report it with the session's error.txt",
            traceback="".join(traceback.format_exception(type(e), e, e.__traceback__)),
        )
    return rec


def error_text(name: str, folder: Path, err: dict) -> str:
    lines = [
        f"session: {name}",
        f"folder:  {folder}",
        f"stage:   {err['stage']}",
        f"error:   {err['type']}: {err['message']}",
    ]
    for k in ("path", "line", "marker", "fix"):
        if err.get(k) is not None:
            lines.append(f"{k + ':':<8} {err[k]}")
    if err.get("traceback"):
        lines += ["", err["traceback"]]
    return "\n".join(lines) + "\n"


def _os_error(e: BaseException | None) -> OSError | None:
    """The OSError behind ``e`` (itself, or its cause / context), if any."""
    seen = 0
    while e is not None and seen < 8:
        if isinstance(e, OSError):
            return e
        e, seen = e.__cause__ or e.__context__, seen + 1
    return None


def discard_folder(folder: str | Path | None) -> None:
    """Remove a staging folder that will not be committed (never raises: it only frees space)."""
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def stage_error(
    out_dir: str | Path, name: str, folder: Path, err: dict, staged: Path | None = None
) -> str | None:
    """``error.txt`` of a failed session in ``staged`` (default a new staging folder); the
    folder to commit, or None when not even that can be written (then the manifest record
    alone carries the error, with a note)."""
    try:
        staged = staged or staging_folder(out_dir, name)
        atomic_write_text(staged / "error.txt", error_text(name, folder, err))
    except OSError as e:
        discard_folder(staged)
        err["note"] = f"error.txt could not be written: {output_error(e)}"
        return None
    return str(staged)


class QuietFileHandler(logging.FileHandler):
    """A log file that cannot be written (a full disk) says so once on stderr instead of a
    traceback per line; the run goes on (its manifest is what must be written)."""

    _warned = False

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        if not self._warned:
            self._warned = True
            e = sys.exc_info()[1]
            detail = output_error(e) if isinstance(e, OSError) else e
            sys.stderr.write(f"mocap: cannot write {self.baseFilename}: {detail}; log lines dropped\n")


@lru_cache(maxsize=4)
def _model(spec: str):
    return load_model(spec)


class _Batch:
    """State of one batch while it is processed (keeps process_batch readable)."""

    def __init__(
        self, items: Sequence[WorkItem], ctx: RunContext, progress: Callable[[int], None] | None
    ) -> None:
        self.ctx = ctx
        self.cfg = ctx.config()
        self.run = RunOptions.from_config(self.cfg)
        self.static_options = dataclasses.replace(StaticOptions.from_config(self.cfg), on_error="exclude")
        self.ik_options = IKOptions.from_config(self.cfg)
        self.gait_options = GaitAnalysisOptions.from_config(self.cfg)
        self.items = list(items)
        self.progress = progress
        self.outcomes: dict[str, Outcome] = {}
        self.findings: dict[str, list[dict]] = {}

    # ------------------------------------------------------------------ helpers
    def stage(self, name: str) -> Path:
        return staging_folder(self.ctx.out_dir, name)

    def fail(
        self,
        it: WorkItem,
        stage: str,
        e: BaseException,
        timings: dict | None = None,
        staged: Path | None = None,
        outcome: Outcome | None = None,
    ) -> None:
        os_error = _os_error(e) if stage == "write" else None
        if os_error is not None:  # also one a writer wrapped in its own error (a model writer)
            e = output_error(os_error)
            discard_folder(staged)  # partial files: free the space error.txt needs
            staged = None
        err = error_record(stage, e)
        log = _LOG.error if isinstance(e, PipelineError) else _LOG.exception
        log("%s: failed (%s): %s", it.name, stage, e)
        o = outcome or Outcome(
            it.name,
            "failed",
            None,
            subject=None if it.found.session is None else it.found.session.subject,
        )
        o.staged = stage_error(self.ctx.out_dir, it.name, it.found.folder, err, staged)
        o.status, o.error = "failed", err
        o.outputs = (
            [] if o.staged is None else sorted(p.name for p in Path(o.staged).iterdir() if p.is_file())
        )
        o.timings = {**o.timings, **(timings or {})}
        self.outcomes[it.name] = o

    def gait(self, batch, scaled, results, s: int, warns: list[str]):
        """Gait events, cycles and parameters of subject ``s`` and its marker-placement measures
        (pipeline.gait); a failure there is a warning, the session keeps its IK outputs."""
        try:
            g = analyse_subject(batch, s, results, self.gait_options)
            g = dataclasses.replace(g, clinical=clinical_measures(batch, s, scaled, g, self.static_options))
        except Exception as e:  # noqa: BLE001 - gait is an add-on: never lose the IK outputs for it
            _LOG.exception("%s: gait analysis failed", batch.subjects[s])
            warns.append(f"gait analysis failed ({type(e).__name__}: {e}); IK outputs kept, no gait files")
            return None
        warns.extend(g.warnings)
        return g

    # ------------------------------------------------------------------ stages
    def load(self) -> list[tuple[WorkItem, Any, float]]:
        loaded = []
        for it in self.items:
            if it.found.error is not None:
                self.fail(it, "discover", it.found.error)
                continue
            t0 = time.perf_counter()
            assert it.found.session is not None  # no error: assembled
            try:
                ls = load_session(it.found.session, self.cfg)
            except Exception as e:  # noqa: BLE001 - one bad session never stops the run
                self.fail(it, "load", e, {"load": time.perf_counter() - t0})
                continue
            # the unique session name is the batch key: two roots may both hold "S01"
            ls = dataclasses.replace(ls, session=dataclasses.replace(ls.session, subject=it.name))
            self.findings[it.name] = [f.to_dict() for f in ls.findings]
            loaded.append((it, ls, time.perf_counter() - t0))
        return loaded

    def solve(self, group: list[tuple[WorkItem, Any, float]]) -> None:
        """Static + IK + write for ``group``; on a batch-level exception retry one by one."""
        stage = "batch"
        try:
            batch = build_batch(
                [x[1] for x in group],
                keep_unknown=self.cfg["session"]["keep_unknown_markers"],
                dtype=self.cfg["session"]["dtype"],
            )
            stage = "static"
            t0 = time.perf_counter()
            scaled = process_static(batch, _model(self.run.model), options=self.static_options)
            t1 = time.perf_counter()
            stage = "ik"
            last: dict[int, int] = {}

            def on_frames(t, d, n):  # solve_ik reports cumulative frames per motion slot
                if self.progress is not None:
                    self.progress(d - last.get(t, 0))
                    last[t] = d

            results = solve_motions(scaled, batch, options=self.ik_options, progress=on_frames)
            t2 = time.perf_counter()
        except Exception as e:  # noqa: BLE001 - isolate the bad session
            if len(group) > 1:
                _LOG.warning(
                    "batch of %d sessions failed at %s (%s); retrying them one by one", len(group), stage, e
                )
                for g in group:
                    self.solve([g])
                return
            it, _, t_load = group[0]
            self.fail(it, stage, e, {"load": t_load})
            return
        frames = [
            sum(int(tb.n_frames[s]) for tb in batch.motions if bool(tb.present[s]))
            for s in range(batch.n_subjects)
        ]
        total = sum(frames) or 1
        for s, (it, _, t_load) in enumerate(group):
            timings = {
                "load": t_load,
                "static": (t1 - t0) / len(group),
                "ik": (t2 - t1) * (frames[s] / total if sum(frames) else 1 / len(group)),
            }
            self.write(it, batch, scaled, results, s, frames[s], timings)

    def write(self, it: WorkItem, batch, scaled, results, s: int, frames: int, timings: dict) -> None:
        assert it.found.session is not None  # only assembled sessions get this far
        o = Outcome(
            it.name,
            "done",
            None,
            subject=it.found.session.subject,
            frames=frames,
            trials=int(batch.n_motions[s]),
            lab_frame=batch.lab_frames[s].to_dict() if batch.lab_frames else None,
        )
        warns = list(batch.warnings[s]) + list(scaled.warnings[s])
        t0 = time.perf_counter()
        staged: Path | None = None
        failed_trials = [
            (f["file"], f["message"], f["fix"])
            for f in self.findings.get(it.name, ())
            if f["code"] == "trial_failed"
        ]
        try:
            staged = self.stage(it.name)
            o.staged = str(staged)
            if not bool(scaled.ok[s]):
                write_static_outputs(scaled, s, staged, name=it.name, input_warnings=batch.warnings[s])
                o.warnings = warns
                self.fail(it, "static", scaled.errors[s], timings, staged, o)
                return
            gait = self.gait(batch, scaled, results, s, warns)
            write_subject_outputs(
                scaled,
                results,
                batch,
                s,
                staged,
                name=it.name,
                formats=self.run.formats,
                reports=self.run.ik_reports,
                gait=gait,
                failed_trials=failed_trials,
            )
            stage_session_dataset(
                staged,
                scaled,
                results,
                batch,
                s,
                session=it.name,
                subject=o.subject,
                failed_trials=failed_trials,
            )
            if gait is not None:
                # cycles, curves (the report's per-cycle pictures), events, ...: docs/dataset.md
                stage_tables(staged, gait_dataset_tables(gait), subject=o.subject or it.name)
        except Exception as e:  # noqa: BLE001 - e.g. a full disk for this session only
            o.warnings = warns
            self.fail(it, "write", e, {**timings, "write": time.perf_counter() - t0}, staged, o)
            return
        timings["write"] = time.perf_counter() - t0
        unsolved, solved = [], 0
        for tb, r in zip(batch.motions, results):
            if not bool(tb.present[s]):
                continue
            st = r.status[s, : int(r.frames[s])]
            n_few, n_max = int((st == Status.TOO_FEW_MARKERS).sum()), int((st == Status.MAX_ITERATIONS).sum())
            solved += int(is_solved(st).sum())
            trial = Path(tb.paths[s]).name
            if n_few:
                unsolved.append(
                    f"{trial}: {n_few} of {int(r.frames[s])} frames have too few markers (written as NaN)"
                )
            if n_max:
                warns.append(f"{trial}: {n_max} frame(s) stopped at max_iterations")
        warns += unsolved
        o.warnings = warns
        o.timings = timings
        assert staged is not None  # set in the try above, which returns on failure
        o.outputs = sorted(p.name for p in staged.iterdir() if p.is_file())
        if frames and not solved:
            self.fail(
                it,
                "ik",
                SolverError(
                    "no motion frame could be solved (too few markers matched the model)",
                    path=it.found.folder,
                    fix="check the marker names against the model "
                    "(`mocap inspect`, `mocap model`) or importVariables.txt",
                ),
                timings,
                staged,
                o,
            )
            return
        self.outcomes[it.name] = o


def process_batch(
    items: Sequence[WorkItem], ctx: RunContext, progress: Callable[[int], None] | None = None
) -> list[Outcome]:
    """Process ``items`` as one batch; one :class:`Outcome` per item, in item order.

    ``progress(n)`` is called with the number of IK frames just finished.
    """
    b = _Batch(items, ctx, progress)
    loaded = b.load()
    if loaded:
        b.solve(loaded)
    for o in b.outcomes.values():
        o.timings["total"] = sum(v for k, v in o.timings.items() if k != "total")
        o.findings = b.findings.get(o.name, [])
    return [b.outcomes[it.name] for it in items]
