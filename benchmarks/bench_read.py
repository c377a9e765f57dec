"""Reading speed of ``read_trial`` on every shared trial file (+ two large synthetic ones).

    python -m benchmarks.bench_read [--repeat-seconds 0.3]

One JSON line per file: bytes, frames, markers, best wall time of our reader,
MB/s and frames/s, the time to just read the bytes (``raw_read_s``), and for
C3D ezc3d's own ``ezc3d.c3d(path)`` time next to ours plus the time of our
Python structure guard.  Times are the best of repeated warm runs (files in
the page cache), so they measure parsing, not the disk.
"""

from __future__ import annotations

import argparse
import json
import logging
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import read_trial
from pipeline.core.errors import PipelineError
from pipeline.io.c3d import check_c3d_structure
from pipeline.io.trc import write_trc
from pipeline.io.trial import Trial

from . import find_shared

ROOT = Path(__file__).resolve().parents[1]
SHARED = find_shared() / "data"


def best_time(fn, budget: float) -> float:
    """Best wall time of ``fn()`` over at least 3 runs and ``budget`` seconds."""
    best, spent, runs = float("inf"), 0.0, 0
    while runs < 3 or spent < budget:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best, spent, runs = min(best, dt), spent + dt, runs + 1
    return best


def synthetic_files(tmp: Path) -> list[Path]:
    """A 10 000-frame x 60-marker TRC with gaps, and HHStatic.trb repeated to 9 880 frames."""
    rng = np.random.default_rng(0)
    pos = rng.normal(0.8, 0.4, (10_000, 60, 3))
    pos[rng.random((10_000, 60)) < 0.05] = np.nan
    t = Trial(
        path=tmp / "big",
        format="trc",
        names=tuple(f"M{i:02d}" for i in range(60)),
        keywords=(None,) * 60,
        positions=pos,
        rate=200.0,
    )
    big_trc = write_trc(tmp / "synthetic_10000x60.trc", t)
    raw = (SHARED / "btk/HHStatic.trb").read_bytes()
    hi, lo = struct.unpack_from("<HH", raw, 8)
    head, body = raw[: (hi << 16 | lo) * 4], raw[(hi << 16 | lo) * 4 :]
    blocks, pos_ = [], 0
    while pos_ < len(body):
        n = 4 * struct.unpack_from("<H", body, pos_ + 8)[0]
        blocks.append(bytearray(body[pos_ : pos_ + n]))
        pos_ += n
    out = bytearray(head)
    for k in range(40 * len(blocks)):
        b = bytearray(blocks[k % len(blocks)])
        struct.pack_into("<H", b, 6, k + 1)
        out += b
    big_trb = tmp / "synthetic_9880frames.trb"
    big_trb.write_bytes(bytes(out))
    return [big_trc, big_trb]


def bench(path: Path, budget: float) -> dict:
    size = path.stat().st_size
    trial = read_trial(path)
    ours = best_time(lambda: read_trial(path), budget)
    raw = best_time(path.read_bytes, budget / 3)
    row = {
        "file": str(path.relative_to(SHARED)) if SHARED in path.parents else path.name,
        "format": trial.format,
        "bytes": size,
        "frames": trial.n_frames,
        "markers": trial.n_markers,
        "read_s": round(ours, 6),
        "mb_per_s": round(size / ours / 1e6, 2),
        "frames_per_s": round(trial.n_frames / ours),
        "raw_read_s": round(raw, 6),
    }
    if trial.format == "c3d":
        import ezc3d

        guard = best_time(lambda: check_c3d_structure(path), budget / 3)
        row.update(guard_s=round(guard, 6))
        try:
            ez = best_time(lambda: ezc3d.c3d(str(path)), budget)
        except (RuntimeError, ValueError, IndexError, OSError) as e:  # ezc3d cannot read some
            # wild files ("MIPS processor type not supported yet", "OFFSET parameter is not an
            # INT"): ours reads them; the peer's failure is recorded
            row.update(ezc3d_error=str(e))
        else:
            row.update(ezc3d_s=round(ez, 6), ours_over_ezc3d=round(ours / ez, 3))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--repeat-seconds", type=float, default=0.3, help="minimum time spent timing each file (default 0.3)"
    )
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    files = sorted(p for p in SHARED.rglob("*") if p.suffix.lower() in (".trc", ".trb", ".c3d"))
    with tempfile.TemporaryDirectory() as tmp:
        for p in files + synthetic_files(Path(tmp)):
            try:
                row = bench(p, args.repeat_seconds)
            except PipelineError as e:  # wild/ holds files with no marker sample
                row = {"file": str(p.relative_to(SHARED)), "error": e.message}
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
