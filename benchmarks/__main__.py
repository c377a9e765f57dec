"""``make bench`` / ``make bench-quick`` = ``python -m benchmarks [--quick] [--out FILE]``.

Runs every benchmark, each in its own process (clean memory, honest peak RSS): reading
(bench_read), FK (bench_fk), static (bench_static), archive (bench_archive) and IK (bench_ik:
ours at 1 and 2 torch threads vs OpenSim and biorbd, convergence profile, memory growth).
Every JSON line goes to stdout and to ``FILE`` (default ``out/bench.jsonl``, or
``out/bench-quick.jsonl`` with ``--quick``), each tagged with ``"bench"``; the **last line**
of both is IK's ratio line ``{"ratios_per_core": ..., "ratios_vs_biorbd_per_core": ...}``.
Speed on this shared 2-core machine drifts ~30 % within minutes: compare the ratios printed
in the same run, and record results in benchmarks/RESULTS.md.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ORDER = ("bench_read", "bench_fk", "bench_static", "bench_archive", "bench_ik")
#: extra arguments per benchmark for ``--quick`` (same JSON lines, fewer frames and repeats)
QUICK_ARGS = {
    "bench_read": ["--repeat-seconds", "0.05"],
    "bench_fk": ["--quick"],
    "bench_static": ["--subjects", "200", "--distinct", "20", "--repeat", "1"],
    "bench_archive": ["--subjects", "4", "--configs", "batch16"],
    "bench_ik": ["--quick"],
}


def _run(name: str, args: list[str], env: dict, sink) -> tuple[int, dict | None]:
    """Run one benchmark, echo its output, write its JSON lines to ``sink`` -> (exit status,
    its ratio line if it printed one)."""
    ratio = None
    with subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True, bufsize=1) as p:
        assert p.stdout is not None
        for line in p.stdout:
            print(line, end="", flush=True)
            if not line.startswith("{"):
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if "ratios_per_core" in rec:
                ratio = rec
            sink.write(json.dumps({"bench": name, **rec}) + "\n")
            sink.flush()
    return p.returncode, ratio


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    out = ROOT / "out" / ("bench-quick.jsonl" if quick else "bench.jsonl")
    if "--out" in argv:
        out = Path(argv[argv.index("--out") + 1]).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    status, ratio = 0, None
    t0 = time.perf_counter()
    with open(out, "w", encoding="utf-8") as sink:
        for name in ORDER:
            args = [sys.executable, "-m", f"benchmarks.{name}", *(QUICK_ARGS.get(name, []) if quick else [])]
            print(f"# {name}", flush=True)
            t = time.perf_counter()
            rc, r = _run(name, args, env, sink)
            print(f"# {name}: {time.perf_counter() - t:.0f} s", flush=True)
            ratio = r or ratio
            if rc:
                print(f"# {name} failed with exit status {rc}", flush=True)
                status = 1
        print(f"# total {time.perf_counter() - t0:.0f} s; JSON lines in {out}", flush=True)
        if ratio is None:
            print("# bench_ik printed no ratio line", flush=True)
            return 1
        # the ratio line last, in the file and on stdout
        sink.write(json.dumps(ratio) + "\n")
        print(json.dumps(ratio), flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
