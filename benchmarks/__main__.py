"""``make bench`` = ``python -m benchmarks [--quick]``: every benchmark, one JSON line per case.

Runs, in this order and each in its own process (clean memory, honest peak RSS):
reading (bench_read), FK (bench_fk), IK (bench_ik: ours vs OpenSim and biorbd, time and
memory growth), static (bench_static), archive (bench_archive).  Speed on this shared
2-core machine drifts ~30 % within minutes: compare the ratios printed in the same run,
and record results in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = ("bench_read", "bench_fk", "bench_ik", "bench_static", "bench_archive")


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    status = 0
    for name in ORDER:
        args = [sys.executable, "-m", f"benchmarks.{name}"]
        if quick and name in ("bench_fk", "bench_ik"):
            args.append("--quick")
        print(f"# {name}", flush=True)
        rc = subprocess.call(args, cwd=ROOT, env=env)
        if rc:
            print(f"# {name} failed with exit status {rc}", flush=True)
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
