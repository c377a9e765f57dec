"""``DIR/manifest.jsonl``: what each session's outputs were made from, for resuming.

Written by the archive runner (:mod:`pipeline.archive`), read by it to resume and by
the dataset QC (:mod:`pipeline.report.qc`); it lives in ``io`` so that neither of
those layers imports the other for it.

One JSON object per line, appended and flushed as the run goes (a line cut
short by a kill is ignored on reading).  Two kinds of record:

``{"kind": "run", "event": "start" | "end", "run_id", "time", ...}``
    run start (roots, argv, version, config hash, model) and end (counts, seconds).
``{"kind": "session", "session": NAME, "status": "started" | "done" | "failed", ...}``
    ``folder``, ``subject``, ``fingerprint`` (sha256 over ``inputs``, ``config_hash``,
    ``model_hash`` and ``version``), ``inputs`` (path, size, mtime_ns[, sha256] of every
    input file), ``outputs`` (file names in ``DIR/NAME/``), ``timings`` (s: load, static,
    ik, write, total; static/ik are the batch's time shared by frames), ``frames``
    (motion frames), ``trials``, ``warnings`` (count) and ``warning_list`` (first 20),
    ``error`` (``{"stage", "type", "message", "path", "marker", "fix"}``), ``lab_frame``
    (the session's vertical rotation: axis, 3x3 lab -> model matrix, the trial it was
    found from; ``LabFrame.to_dict()``; None when the session did not load), ``run_id``,
    ``time``.

The **last** record of a session wins.  ``started`` is written just before a
session's folder is replaced, so an interruption between the two renames
leaves a non-done last record.  A rerun trusts a session only when its last
record is ``done``, its fingerprint equals the new one and every listed
output exists.  At the end of a run the file is rewritten (atomically) with
the latest record of every session and the records of the last run.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..core.atomic import atomic_write_text

__all__ = ["MANIFEST", "Manifest", "file_entry", "fingerprint", "config_hash", "read_records"]

MANIFEST = "manifest.jsonl"
_LOG = logging.getLogger(__name__)
_CHUNK = 1 << 20


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_entry(path: str | Path, *, content: bool = False) -> dict[str, Any]:
    """``{"path", "size", "mtime_ns"[, "sha256"]}`` of one input file (``size`` -1: missing)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return {"path": str(p), "size": -1, "mtime_ns": 0}
    e: dict[str, Any] = {"path": str(p), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if content:
        e["sha256"] = _sha256(p)
    return e


def _jsonable(v):
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in sorted(v.items())}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, Path):
        return str(v)
    return v


def config_hash(sections: Mapping[str, Mapping[str, Any]], *, drop: Mapping[str, Iterable[str]] = {}) -> str:
    """sha256 of the canonical JSON of config sections (keys in ``drop[section]`` left out)."""
    data = {
        s: {k: v for k, v in vals.items() if k not in set(drop.get(s, ()))} for s, vals in sections.items()
    }
    return hashlib.sha256(json.dumps(_jsonable(data), sort_keys=True).encode()).hexdigest()


def fingerprint(inputs: list[dict[str, Any]], cfg_hash: str, model_hash: str, version: str) -> str:
    """sha256 over the input entries (mtimes dropped when content hashes are present)."""
    ins = [{k: v for k, v in e.items() if not ("sha256" in e and k == "mtime_ns")} for e in inputs]
    blob = json.dumps(
        {"inputs": ins, "config": cfg_hash, "model": model_hash, "version": version}, sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def read_records(path: str | Path) -> list[dict]:
    """All records of a manifest; unparsable lines (a cut-off last line) are skipped with a warning."""
    p = Path(path)
    if not p.is_file():
        return []
    out = []
    with open(p, encoding="utf-8", errors="replace") as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                _LOG.warning("%s:%d: unreadable manifest line ignored (interrupted write?)", p, n)
                continue
            if isinstance(rec, dict) and rec.get("kind") in ("run", "session"):
                out.append(rec)
    return out


@dataclass
class Manifest:
    """The manifest of one output folder: latest record per session plus appends."""

    path: Path
    sessions: dict[str, dict]
    runs: list[dict]

    @staticmethod
    def open(out_dir: str | Path) -> Manifest:
        path = Path(out_dir) / MANIFEST
        sessions: dict[str, dict] = {}
        runs: list[dict] = []
        for rec in read_records(path):
            if rec["kind"] == "session" and isinstance(rec.get("session"), str):
                sessions[rec["session"]] = rec
            elif rec["kind"] == "run":
                runs.append(rec)
        return Manifest(path, sessions, runs)

    def append(self, record: dict) -> None:
        """Append one record (flushed and fsynced: it is what a resume trusts)."""
        line = json.dumps(_jsonable(record), separators=(",", ":")) + "\n"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = line.encode("utf-8")
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            end = os.lseek(fd, 0, os.SEEK_END)
            try:
                done = 0
                while done < len(data):  # unbuffered: nothing is left to flush at close
                    done += os.write(fd, data[done:])
                os.fsync(fd)
            except OSError:
                # a full disk writes part of the line: cut it off, so that the manifest
                # stays whole records (the caller reports the failure)
                os.ftruncate(fd, end)
                raise
        finally:
            os.close(fd)
        if record["kind"] == "session":
            self.sessions[record["session"]] = record
        else:
            self.runs.append(record)

    def is_done(self, name: str, fp: str, out_dir: str | Path) -> bool:
        """Last record ``done`` with fingerprint ``fp`` and all its outputs present."""
        rec = self.sessions.get(name)
        if rec is None or rec.get("status") != "done" or rec.get("fingerprint") != fp:
            return False
        folder = Path(out_dir) / name
        return all((folder / f).is_file() for f in rec.get("outputs", ()))

    def last_run(self) -> list[dict]:
        """Records of the most recent run (its start, and its end if it finished)."""
        if not self.runs:
            return []
        rid = self.runs[-1].get("run_id")
        return [r for r in self.runs if r.get("run_id") == rid]

    def compact(self) -> None:
        """Rewrite with the latest record per session and the last run's records (atomic)."""
        lines = [
            json.dumps(_jsonable(r), separators=(",", ":"))
            for r in self.last_run() + [self.sessions[k] for k in sorted(self.sessions)]
        ]
        atomic_write_text(self.path, "\n".join(lines) + ("\n" if lines else ""))
