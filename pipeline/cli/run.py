"""``mocap run ROOT... --out DIR``: every session under the roots -> outputs, manifest, QC, report.

Exit status (also in ``mocap run --help`` and ``docs/archive.md``): see :data:`EPILOG`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from ..archive.lock import EXIT_BUSY, OutputFolderBusy, OutputNotWritable
from ..archive.options import RunOptions
from ..archive.runner import engine_of, model_hash, require_distributed, run_archive
from ..core.config import config_from_dict, load_config
from ..core.errors import ConfigError, ModelError, SessionError

HELP = "process an archive: discover sessions, static + IK in batches, resumable, QC + report.html"
#: exit status of a run stopped by SIGTERM (128 + 15, the shell's convention)
EXIT_TERMINATED = 128 + signal.SIGTERM
EPILOG = f"""exit status:
  0    every session done
  1    a session or one of its trials failed (everything else is written), the QC
       could not be computed, or the run stopped because DIR could no longer be
       written (disk full): what was committed is kept, run again to resume
  2    usage: bad arguments, a root that is not a folder or lies inside DIR, a bad
       config file or model, DIR cannot be written (read-only, permissions)
  {EXIT_BUSY}   refused: another `mocap run` / `mocap qc` is writing to DIR (nothing was
       done; try again later)
  130  interrupted (Ctrl-C); {EXIT_TERMINATED} stopped by SIGTERM: resumable
"""


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError("must be >= 1")
    return v


def add_arguments(p) -> None:
    p.add_argument("roots", nargs="+", metavar="ROOT", help="archive folders to search for sessions")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (resumable)")
    p.add_argument(
        "--config",
        help="run configuration TOML ([session], [static], [ik], [run], [qc]; docs/configuration.md)",
    )
    p.add_argument("--model", help="built-in model name or model file (default [run] model)")
    p.add_argument("--batch-size", type=_positive, help="subjects per batch (default [run] batch_size)")
    p.add_argument(
        "--jobs",
        type=_positive,
        help="worker processes (default [run] jobs); N > 1 starts a dask.distributed LocalCluster of N "
        "single-threaded workers (the `cluster` extra)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the batches on the workers of an existing dask.distributed scheduler, e.g. "
        "tcp://10.0.0.5:8786 (default [run] scheduler; the archive and DIR must be at the same paths "
        "on every worker: a shared file system)",
    )
    p.add_argument("--format", help="comma list of mot, sto, simm (default [run] formats)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--force", action="store_true", help="redo every session")
    again.add_argument(
        "--retry-failed",
        action="store_true",
        help="only redo sessions whose last attempt failed or was interrupted",
    )
    p.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="progress bars (sessions, IK frames) on stderr; default: on when stderr is a terminal "
        "(progress lines go to DIR/run.log either way)",
    )
    p.add_argument("--dry-run", action="store_true", help="list what would be processed and stop")


def _terminate(signum, frame) -> None:
    """SIGTERM: unwind like Ctrl-C (workers are killed, nothing half-committed), exit 143."""
    raise SystemExit(EXIT_TERMINATED)


def _usage(msg: str) -> int:
    print(f"mocap run: error: {msg}", file=sys.stderr)
    return 2


def run(args) -> int:
    over: dict = {}
    if args.model:
        over["model"] = args.model
    if args.batch_size:
        over["batch_size"] = args.batch_size
    if args.jobs:
        over["jobs"] = args.jobs
    if args.scheduler is not None:
        over["scheduler"] = args.scheduler
    if getattr(args, "threads", None) is not None:  # the global `mocap --threads N` (default 1)
        over["threads"] = args.threads
    if args.format:
        over["formats"] = [f.strip() for f in args.format.split(",") if f.strip()]
    for r in args.roots:
        if not Path(r).is_dir():
            return _usage(f"{r}: not a folder")
    out_real = os.path.realpath(args.out)
    for r in args.roots:
        rp = os.path.realpath(r)
        if rp == out_real or rp.startswith(out_real + os.sep):
            return _usage(f"{r}: the archive root is the output folder or inside it; choose another --out")
    try:
        cfg = load_config(args.config)
        if over:
            cfg = config_from_dict({"run": over}, source="<command line>", base=cfg)
        options = RunOptions.from_config(cfg)
        model_hash(options.model)
        why = engine_of(options)
        if why is not None and not args.dry_run:
            require_distributed(why)
    except (ConfigError, ModelError, SessionError) as e:
        return _usage(str(e))
    old = signal.signal(signal.SIGTERM, _terminate)
    try:
        summary = run_archive(
            args.roots,
            args.out,
            config=args.config,
            overrides={"run": over} if over else None,
            force=args.force,
            retry_failed=args.retry_failed,
            progress_bar=args.progress,
            dry_run=args.dry_run,
            argv=sys.argv,
        )
    except OutputFolderBusy as e:
        print(f"mocap run: {e}", file=sys.stderr)
        return EXIT_BUSY
    except (OutputNotWritable, ConfigError) as e:  # ConfigError: e.g. the scheduler cannot be reached
        return _usage(str(e))
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.dry_run:
        return 0
    print(
        f"run: {summary.sessions} session(s): {summary.processed} processed ({summary.done} done), "
        f"{summary.skipped} up to date, {len(summary.failed)} failed; {summary.frames} frames in "
        f"{summary.seconds:.1f} s; QC flags: {summary.qc_flags if summary.qc_flags is not None else '-'} "
        f"-> {Path(args.out) / 'report.html'}"
    )
    for name in summary.failed:
        print(f"  failed: {name} (see {Path(args.out) / name / 'error.txt'})")
    for name in summary.failed_trials:
        print(f"  failed trial: {name} (see {Path(args.out) / 'report.html'})")
    if summary.qc_error:
        print(f"  QC failed: {summary.qc_error} (see {Path(args.out) / 'run.log'})")
    return summary.exit_code
