"""``mocap qc DIR [--config FILE]``: recompute the dataset QC and report.html from a run's outputs.

Reads ``DIR/manifest.jsonl`` and the per-session files, writes ``DIR/qc/*.csv``
and ``DIR/report.html`` (the same files ``mocap run`` writes at its end; use
this after changing ``[qc]`` thresholds).  It takes the output folder's lock, so it
never writes into a folder a live run is writing (``docs/archive.md``).

Exit status: 0 written; 2 a folder that is not a run's output or cannot be written;
75 another ``mocap run`` / ``mocap qc`` is writing to it (try again later).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..archive.lock import EXIT_BUSY, OutputFolderBusy, OutputNotWritable, lock_output
from ..core.atomic import release_staging
from ..core.config import load_config
from ..io.manifest import MANIFEST
from ..report.html import qc_folder

HELP = "dataset QC (marker placement, residuals, missing data, asymmetry) + report.html of a run"


def add_arguments(p) -> None:
    p.add_argument("out", metavar="DIR", help="output folder of `mocap run` (or `mocap static`)")
    p.add_argument("--config", help="run configuration TOML ([qc] thresholds)")


def run(args) -> int:
    out = Path(args.out)
    if not out.is_dir() or not ((out / MANIFEST).is_file() or any(out.glob("*/static_report.json"))):
        print(
            f"mocap qc: error: {out} holds no run outputs (no {MANIFEST}, no */static_report.json)",
            file=sys.stderr,
        )
        return 2
    cfg = load_config(args.config)
    try:
        with lock_output(out, create=False):
            try:
                qc = qc_folder(out, cfg)
            finally:  # an interrupted QC leaves nothing behind (write_qc removed its tables)
                release_staging(out)
    except OutputFolderBusy as e:
        print(f"mocap qc: {e}", file=sys.stderr)
        return EXIT_BUSY
    except OutputNotWritable as e:
        print(f"mocap qc: error: {e}", file=sys.stderr)
        return 2
    s = qc.sessions
    print(
        f"qc: {len(s)} session(s) ({int((s['status'] != 'done').sum())} failed), {len(qc.flags)} flag(s) "
        f"-> {out / 'qc'}, {out / 'report.html'}"
    )
    for msg in qc.flags["message"].head(20):
        print(f"  {msg}")
    if len(qc.flags) > 20:
        print(f"  ... {len(qc.flags) - 20} more in {out / 'qc' / 'flags.csv'}")
    return 0
