"""Planted bad sessions (issue 14 campaign): good sessions beside broken ones of every kind we
know; every good one is done, every broken one fails (or, for a bad motion trial, runs
without it) with an error that names its file -- none takes another session down."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from pipeline.cli import main
from tests.archive.conftest import copy_session


def _trc_with(src: Path, dst: Path, *, names=None, unit=None, rows=None, nan=False) -> None:
    """A copy of a TRC with marker names, unit, data rows or all values replaced."""
    lines = src.read_text().split("\n")
    head, data = lines[:5], [x for x in lines[5:] if x.strip()]
    if unit is not None:
        keys, vals = head[1].split("\t"), head[2].split("\t")
        vals[keys.index("Units")] = unit
        head[2] = "\t".join(vals)
    if names is not None:
        cells = head[3].split("\t")
        k = 2
        for n in names:
            cells[k] = n
            k += 3
        head[3] = "\t".join(cells)
    if nan:
        data = ["\t".join(c.split("\t")[:2] + ["NaN"] * (len(c.split("\t")) - 2)) for c in data]
    if rows is not None:
        data = data[:rows]
    dst.write_text("\n".join(head + data) + "\n")


def _n_markers(trc: Path) -> int:
    h = trc.read_text().split("\n")[1:3]
    return int(h[1].split("\t")[h[0].split("\t").index("NumMarkers")])


def build_planted(pool: Path, root: Path, good: int = 4) -> dict[str, str]:
    """``good`` copies of the pool sessions (cycling) and one broken session of every kind
    under ``root``; returns ``{broken session: the file its error must name}``."""
    for k in range(good):
        copy_session(pool, f"S0{k % 4 + 1}", root / f"good{k + 1}")
    static, walk = pool / "S01" / "S01_static.trc", pool / "S01" / "S01_walk01.trc"
    c3d = pool / "S02" / "S02_static.c3d"
    bad: dict[str, str] = {}

    def session(name: str, files: dict, expect: str) -> Path:
        d = root / name
        d.mkdir(parents=True)
        for fname, content in files.items():
            if isinstance(content, Path):
                shutil.copyfile(content, d / fname)
            else:
                (d / fname).write_bytes(content.encode() if isinstance(content, str) else content)
        bad[name] = expect
        return d

    session("empty_static", {"x_static.trc": b"", "walk.trc": walk}, "x_static.trc")
    session("garbage_static", {"x_static.c3d": bytes(range(256)) * 40, "walk.trc": walk}, "x_static.c3d")
    session("c3d_named_trc", {"x_static.trc": c3d, "walk.trc": walk}, "x_static.trc")
    session("no_static", {"walk1.trc": walk, "walk2.trc": walk}, "walk1.trc")
    session("two_statics", {"a_static.trc": static, "b_static.trc": static, "walk.trc": walk}, "a_static.trc")
    session(
        "bad_toml",
        {"S_static.trc": static, "walk.trc": walk, "session.toml": "static = S_static.trc\n"},
        "session.toml",
    )
    d = session("unknown_markers", {"walk.trc": walk}, "x_static.trc")
    _trc_with(static, d / "x_static.trc", names=[f"M{k}" for k in range(_n_markers(static))])
    _trc_with(static, session("nan_static", {"walk.trc": walk}, "x_static.trc") / "x_static.trc", nan=True)
    _trc_with(
        static, session("bad_unit", {"walk.trc": walk}, "x_static.trc") / "x_static.trc", unit="furlongs"
    )
    _trc_with(static, session("no_rows", {"walk.trc": walk}, "x_static.trc") / "x_static.trc", rows=0)
    session(
        "bad_motion",
        {"S_static.trc": static, "walk.trc": walk, "broken.trc": b"PathFileType\t4\n"},
        "broken.trc",
    )
    return bad


def check_planted(out: Path, bad: dict[str, str], good: int = 4) -> None:
    """Every good session done; every broken one failed naming its file (module docstring)."""
    rec = {}
    for line in (out / "manifest.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["kind"] == "session":
            rec[r["session"]] = r
    assert len(rec) == good + len(bad)
    assert all(rec[f"good{k + 1}"]["status"] == "done" for k in range(good))
    for name, file in bad.items():
        r = rec[name]
        if name == "bad_motion":  # a bad motion trial: the session runs without it
            assert r["status"] == "done" and [t["file"] for t in r["failed_trials"]] == [file]
            continue
        assert r["status"] == "failed", name
        err = r["error"]
        assert file in f"{err['path']} {err['message']}", (name, err)
        assert err.get("fix"), (name, err)
        text = (out / name / "error.txt").read_text()
        assert file in text and "fix:" in text
    flags = pd.read_csv(out / "qc" / "flags.csv")
    failed = set(flags.loc[flags["check"] == "session_failed", "session"])
    assert failed == set(bad) - {"bad_motion"}
    assert flags.loc[flags["check"] == "trial_failed", "session"].tolist() == ["bad_motion"]
    page = (out / "report.html").read_text()
    assert all(name in page for name in bad)


@pytest.fixture(scope="module")
def planted(tiny_pool, tmp_path_factory):
    root = tmp_path_factory.mktemp("planted") / "archive"
    bad = build_planted(tiny_pool, root)
    out = root.parent / "out"
    code = main(["run", str(root), "--out", str(out), "--batch-size", "4"])
    return root, out, code, bad


def test_good_sessions_are_done_beside_bad_ones(planted):
    root, out, code, bad = planted
    assert code == 1
    check_planted(out, bad)
