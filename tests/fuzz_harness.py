"""Child-process fuzzing of the trial readers (issue 14 campaign): hangs, crashes and memory.

The in-process fuzzers (``tests/io/test_fuzz_readers.py``) check that a mutant gives a
:class:`~pipeline.io.trial.Trial` or a :class:`~pipeline.core.errors.PipelineError`.
They cannot see what only a separate process shows: a reader stuck in C code, a
crash (abort, segfault) of a compiled reader, a memory blow-up.  Here the mutants are
read by a **child process** with an address-space limit (``RLIMIT_AS``) and a
per-file alarm whose default action kills the child (so a hang in C is caught as
well); the parent restarts the child after the file that killed it.

Outcomes per mutant: ``trial``, ``own`` (a PipelineError), ``foreign`` (any other
exception: a bug), ``hang`` (the alarm fired), ``crash`` (the child died otherwise),
``memory`` (MemoryError, or a crash at the memory limit).  ``python -m
tests.fuzz_harness --child`` is the child; :func:`fuzz` the parent;
:func:`make_mutants` the mutation engine (bit flips, truncation, deletion,
duplication, insertion of tokens and extreme numbers, header fields replaced).
"""

from __future__ import annotations

import json
import os
import random
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["make_mutants", "fuzz", "FuzzReport", "TOKENS"]

ROOT = Path(__file__).resolve().parents[1]
TOKENS = [
    b"\t",
    b"\n",
    b"\r\n",
    b"",
    b"nan",
    b"inf",
    b"-inf",
    b"1e999",
    b"-1",
    b"0",
    b"9" * 30,
    b"\x00",
    b"\xff\xfe",
    b"\xc3\xa9",
    b"Frame#",
    b"mm",
    b"\t\t\t\t",
]
_NUMBERS = [0, 1, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF]
_FLOATS = [float("nan"), float("inf"), -float("inf"), 1e30, -1e30, 1e-30, -1.0]


def _mutate(data: bytes, rng: random.Random, kind: str) -> bytes:
    b = bytearray(data)
    n = len(b)
    if n == 0:
        return bytes(rng.choice(TOKENS))
    if kind == "flip":
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(n)
            b[i] ^= 1 << rng.randrange(8)
    elif kind == "truncate":
        del b[rng.randrange(n) :]
    elif kind == "delete":
        i = rng.randrange(n)
        del b[i : i + rng.randint(1, 256)]
    elif kind == "duplicate":
        i = rng.randrange(n)
        j = min(n, i + rng.randint(1, 512))
        b[j:j] = b[i:j] * rng.randint(1, 4)
    elif kind == "insert":
        i = rng.randrange(n)
        b[i:i] = rng.choice(TOKENS) * rng.randint(1, 3)
    elif kind == "u16":
        i = rng.randrange(max(n - 1, 1))
        b[i : i + 2] = struct.pack("<H", rng.choice(_NUMBERS) & 0xFFFF)
    elif kind == "f32":
        i = rng.randrange(max(n - 3, 1))
        b[i : i + 4] = struct.pack("<f", rng.choice(_FLOATS))
    elif kind == "trc_values" and data[:12].startswith(b"PathFileType"):
        lines = bytes(b).split(b"\n")
        if len(lines) > 2:  # the header values line: DataRate ... NumFrames NumMarkers Units ...
            vals = lines[2].split(b"\t")
            vals[rng.randrange(len(vals))] = rng.choice(
                [b"inf", b"-inf", b"nan", b"-1", b"1e30", b"0", b"abc"]
            )
            lines[2] = b"\t".join(vals)
        return b"\n".join(lines)
    elif kind == "wide_row" and data[:12].startswith(b"PathFileType"):
        lines = bytes(b).split(b"\n")
        if len(lines) > 6:  # one absurdly wide data row
            lines[6] = lines[6] + b"\t1.0" * rng.choice([1000, 50000])
        return b"\n".join(lines)
    elif kind == "header":  # text formats: replace one whitespace-separated field of the head
        head = bytes(b[:2048])
        fields = [k for k, c in enumerate(head) if c in b"\t\n "]
        if len(fields) >= 2:
            k = rng.randrange(len(fields) - 1)
            a, z = fields[k] + 1, fields[k + 1]
            b[a:z] = rng.choice([b"inf", b"-1", b"nan", b"1e30", b"abc", b"", b"99999999999"])
    return bytes(b)


KINDS = (
    "flip",
    "truncate",
    "delete",
    "duplicate",
    "insert",
    "u16",
    "f32",
    "header",
    "trc_values",
    "wide_row",
)


def make_mutants(seeds: list[Path], n: int, out: Path, *, seed: int = 0) -> list[Path]:
    """``n`` mutants of the ``seeds`` (round robin) written into ``out``; deterministic."""
    rng = random.Random(seed)
    out.mkdir(parents=True, exist_ok=True)
    data = [p.read_bytes() for p in seeds]
    files = []
    for k in range(n):
        s = k % len(seeds)
        m = data[s]
        for _ in range(rng.randint(1, 3)):
            m = _mutate(m, rng, rng.choice(KINDS))
        p = out / f"m{k:05d}{seeds[s].suffix}"
        p.write_bytes(m)
        files.append(p)
    return files


@dataclass
class FuzzReport:
    """Outcome counts and the files behind everything that is not ``trial`` / ``own``."""

    counts: Counter = field(default_factory=Counter)
    bad: list[tuple[str, str, str]] = field(default_factory=list)  # (outcome, file, detail)
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    slowest: tuple[float, str] = (0.0, "")

    @property
    def problems(self) -> list[tuple[str, str, str]]:
        return [x for x in self.bad if x[0] in ("foreign", "hang", "crash", "memory")]


def fuzz(files: list[Path], *, timeout_s: float = 20.0, memory_mb: int = 4096) -> FuzzReport:
    """Read every file in child processes (module docstring); returns the report."""
    rep = FuzzReport()
    t0 = time.perf_counter()
    todo = list(files)
    listing = Path(tempfile.mkdtemp(prefix="fuzz_list_")) / "files.txt"
    while todo:
        # the file list goes through a file, not stdin: a list larger than a pipe buffer
        # would deadlock the parent writing stdin against the child writing stdout
        listing.write_text("\n".join(map(str, todo)) + "\n")
        with open(listing) as names:
            child = subprocess.Popen(
                [sys.executable, "-m", "tests.fuzz_harness", "--child", str(timeout_s), str(memory_mb)],
                cwd=ROOT,
                stdin=names,
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
        assert child.stdout is not None
        done = 0
        for line in child.stdout:
            r = json.loads(line)
            if r.get("rss_mb"):
                rep.max_rss_mb = max(rep.max_rss_mb, r["rss_mb"])
                continue
            done += 1
            rep.counts[r["outcome"]] += 1
            if r["seconds"] > rep.slowest[0]:
                rep.slowest = (r["seconds"], r["file"])
            if r["outcome"] not in ("trial", "own"):
                rep.bad.append((r["outcome"], r["file"], r.get("detail", "")))
        code = child.wait()
        if done < len(todo):  # the child died on todo[done]
            why = "hang" if code == -signal.SIGALRM else "memory" if code in (-signal.SIGKILL,) else "crash"
            rep.counts[why] += 1
            rep.bad.append((why, str(todo[done]), f"child exit status {code}"))
            done += 1
        todo = todo[done:]
    shutil.rmtree(listing.parent, ignore_errors=True)
    rep.seconds = time.perf_counter() - t0
    return rep


def _child(timeout_s: float, memory_mb: int) -> None:
    import logging

    logging.disable(logging.CRITICAL)
    limit = memory_mb * 2**20
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    from pipeline.core.errors import PipelineError
    from pipeline.io.readers import read_trial

    signal.signal(signal.SIGALRM, signal.SIG_DFL)  # a hang (even in C code) kills the child
    for line in sys.stdin:
        path = line.strip()
        if not path:
            continue
        t = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            read_trial(path)
            outcome, detail = "trial", ""
        except PipelineError:
            outcome, detail = "own", ""
        except MemoryError:
            outcome, detail = "memory", "MemoryError"
        except Exception as e:  # noqa: BLE001 - a foreign exception is what we look for
            outcome, detail = "foreign", f"{type(e).__name__}: {e}"[:300]
        signal.setitimer(signal.ITIMER_REAL, 0)
        rec = {"file": path, "outcome": outcome, "detail": detail, "seconds": time.perf_counter() - t}
        sys.stdout.write(json.dumps(rec) + "\n")
        sys.stdout.flush()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    sys.stdout.write(json.dumps({"rss_mb": rss}) + "\n")


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "--child":
        _child(float(sys.argv[2]), int(sys.argv[3]))
    else:
        sys.exit("usage: python -m tests.fuzz_harness --child TIMEOUT_S MEMORY_MB < file list")
    os._exit(0)
