"""Archive runner throughput: batch size, torch threads, worker processes, resume overhead.

    python -m benchmarks.bench_archive [--subjects 16] [--repeat 1] [--configs a,b,...]
    python -m benchmarks.bench_archive --case archive100   # 100 sessions, float64 and float32
    python -m benchmarks.bench_archive --case workers      # 1 vs 2 worker processes (Dask)

Writes a synthetic archive (``pipeline.synth``, the sample archive's four
layouts cycling, 0.8 s static + 2 x 1.2 s walking at 100 Hz per subject) into a
temporary folder and runs :func:`pipeline.archive.run_archive` on it with each
configuration into a fresh output folder.  One JSON line per run: wall time,
sessions/s, motion frames/s, and the per-stage seconds summed from the
manifest (load, static, ik, write; static and ik are batch times shared out
by frames).  The ``resume`` lines rerun a finished output folder (every
session up to date) to measure the cost of discovery + fingerprints.
Best of ``--repeat`` runs per configuration.

``frames_per_s_per_core`` divides by the worker processes used (``jobs``; the client of
a Dask run only commits) -- the figure issue 12 compares with the solver's own frames/s
per core (``bench_ik``, same model and dtype; target >= 2/3 at >= 100 sessions);
``stage_share`` is each stage's share of the summed per-session times.  ``--case
archive100`` (100 sessions, batch 16, float64 and float32) and ``--case workers`` (16
sessions, batch 8: ``--jobs 1`` in-process vs a LocalCluster of 2 workers, whose row
includes the cluster's start-up and shutdown) are the cases of RESULTS.md "Archive"; take
them on a quiet machine (``uptime``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from pipeline.archive import Manifest, run_archive
from pipeline.synth import write_archive

#: name -> [run] overrides ("ik.dtype": a key of another section)
CONFIGS = {
    "batch1": {"batch_size": 1, "threads": 1},
    "batch4": {"batch_size": 4, "threads": 1},
    "batch16": {"batch_size": 16, "threads": 1},
    "batch16_threads_default": {"batch_size": 16, "threads": 0},
    "jobs1_batch8": {"batch_size": 8, "threads": 1, "jobs": 1},
    "jobs2_batch8": {"batch_size": 8, "threads": 1, "jobs": 2},
    "float32_batch16": {"batch_size": 16, "threads": 1, "ik.dtype": "float32"},
}
#: named cases: (sessions, configs)
CASES = {
    "archive100": (100, ("batch16", "float32_batch16")),
    "workers": (16, ("jobs1_batch8", "jobs2_batch8")),
}


def _stages(out: Path) -> dict[str, float]:
    tot: dict[str, float] = {}
    for rec in Manifest.open(out).sessions.values():
        for k, v in (rec.get("timings") or {}).items():
            tot[k] = tot.get(k, 0.0) + v
    return {k: round(v, 3) for k, v in sorted(tot.items())}


def _sections(over: dict) -> dict[str, dict]:
    """``{"batch_size": 4, "ik.dtype": "float32"}`` -> ``{"run": {...}, "ik": {...}}``."""
    out: dict[str, dict] = {}
    for k, v in over.items():
        sec, _, key = k.rpartition(".")
        out.setdefault(sec or "run", {})[key] = v
    return out


def run_one(archive: Path, work: Path, name: str, over: dict, repeat: int) -> dict:
    best = None
    for _ in range(repeat):
        out = work / f"out_{name}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        s = run_archive([archive], out, overrides=_sections(over))
        wall = time.perf_counter() - t0
        row = {
            "config": name,
            **over,
            "sessions": s.done,
            "failed": s.failed,
            "frames": s.frames,
            "wall_s": round(wall, 3),
            "sessions_per_s": round(s.done / wall, 3),
            "frames_per_s": round(s.frames / wall, 1),
            "frames_per_s_per_core": round(s.frames / wall / max(int(over.get("jobs", 1)), 1), 1),
            "stages_s": _stages(out),
        }
        tot = sum(v for k, v in row["stages_s"].items() if k != "total") or 1.0
        row["stage_share"] = {k: round(v / tot, 3) for k, v in row["stages_s"].items() if k != "total"}
        if best is None or row["wall_s"] < best["wall_s"]:
            best = row
    return best


def resume(archive: Path, work: Path, fingerprint: str) -> dict:
    """Rerun of a finished folder.  Switching the fingerprint method changes every session's
    fingerprint, so a first rerun with it processes everything once; the second is timed."""
    out = work / "out_batch16"
    over = {"run": {"batch_size": 16, "fingerprint": fingerprint}}
    run_archive([archive], out, overrides=over)
    t0 = time.perf_counter()
    s = run_archive([archive], out, overrides=over)
    wall = time.perf_counter() - t0
    return {
        "config": f"resume_{fingerprint}",
        "sessions": s.sessions,
        "skipped": s.skipped,
        "processed": s.processed,
        "wall_s": round(wall, 3),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_archive", description=__doc__.split("\n")[0])
    p.add_argument("--subjects", type=int, default=16)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--configs", default=",".join(CONFIGS), help="comma list of " + ", ".join(CONFIGS))
    p.add_argument("--case", choices=sorted(CASES), help="a named case (sets --subjects and --configs)")
    a = p.parse_args(argv)
    if a.case:
        a.subjects, configs = CASES[a.case]
        a.configs = ",".join(configs)
    logging.basicConfig(level=logging.WARNING)
    logging.getLogger("pipeline").setLevel(logging.ERROR)
    print(
        json.dumps(
            {
                "machine": platform.processor() or platform.machine(),
                "cpus": os.cpu_count(),
                "python": platform.python_version(),
                "torch": torch.__version__,
                "load": os.getloadavg()[0],
                "subjects": a.subjects,
            }
        ),
        flush=True,
    )
    with tempfile.TemporaryDirectory(prefix="bench_archive_") as tmp:
        work = Path(tmp)
        archive = work / "archive"
        write_archive(archive, seed=20261213, n=a.subjects)
        for name in a.configs.split(","):
            print(json.dumps(run_one(archive, work, name, CONFIGS[name], a.repeat)), flush=True)
        if "batch16" in a.configs.split(","):
            for fp in ("stat", "sha256"):
                print(json.dumps(resume(archive, work, fp)), flush=True)
    return 0


if __name__ == "__main__":  # the Dask workers (spawn) re-import this module: keep the guard
    sys.exit(main())
