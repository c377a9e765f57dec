"""Manifest records, fingerprints, staging folders, [run]/[qc] config validation (atomic writes:
tests/core/test_atomic.py)."""

from __future__ import annotations

import json
import os

import pytest

from pipeline.core.atomic import (
    clean_staging,
    commit_folder,
    release_staging,
    staging_folder,
)
from pipeline.core.config import config_from_dict, load_config
from pipeline.core.errors import ConfigError
from pipeline.io.manifest import MANIFEST, Manifest, config_hash, file_entry, fingerprint


def _rec(name, status, fp="f", outputs=()):
    return {"kind": "session", "session": name, "status": status, "fingerprint": fp, "outputs": list(outputs)}


def test_last_record_wins_and_a_cut_off_line_is_ignored(tmp_path):
    m = Manifest.open(tmp_path)
    m.append({"kind": "run", "event": "start", "run_id": "r1"})
    m.append(_rec("S01", "started"))
    (tmp_path / "S01").mkdir()
    (tmp_path / "S01" / "a.csv").write_text("x\n")
    m.append(_rec("S01", "done", outputs=["a.csv"]))
    m.append(_rec("S02", "done", outputs=["b.csv"]))
    with open(tmp_path / MANIFEST, "a") as f:
        f.write('{"kind": "session", "session": "S03", "status": "do')  # killed mid-write
    again = Manifest.open(tmp_path)
    assert sorted(again.sessions) == ["S01", "S02"]
    assert again.is_done("S01", "f", tmp_path)
    assert not again.is_done("S01", "other", tmp_path)  # inputs changed
    assert not again.is_done("S02", "f", tmp_path)  # its outputs are gone
    again.append({"kind": "run", "event": "start", "run_id": "r2"})
    again.compact()
    lines = [json.loads(x) for x in (tmp_path / MANIFEST).read_text().splitlines()]
    assert [x.get("run_id") or x["session"] for x in lines] == ["r2", "S01", "S02"]


def test_fingerprint_follows_inputs_config_and_content(tmp_path):
    p = tmp_path / "t.trc"
    p.write_text("abc")
    cfg = config_hash({"run": {"model": "full_body"}})
    fp = fingerprint([file_entry(p)], cfg, "m", "0.1.0")
    st = p.stat()
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert fingerprint([file_entry(p)], cfg, "m", "0.1.0") != fp  # stat mode sees a touch
    sha = fingerprint([file_entry(p, content=True)], cfg, "m", "0.1.0")
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 5 * 10**9))
    assert fingerprint([file_entry(p, content=True)], cfg, "m", "0.1.0") == sha  # sha256 mode does not
    p.write_text("abd")
    assert fingerprint([file_entry(p, content=True)], cfg, "m", "0.1.0") != sha
    assert fingerprint([file_entry(p)], cfg, "m", "0.2.0") != fingerprint([file_entry(p)], cfg, "m", "0.1.0")
    assert config_hash({"run": {"model": "x", "jobs": 4}}, drop={"run": {"jobs"}}) == config_hash(
        {"run": {"model": "x", "jobs": 1}}, drop={"run": {"jobs"}}
    )
    assert file_entry(tmp_path / "gone.trc")["size"] == -1


def test_staging_and_commit(tmp_path):
    final = tmp_path / "S01"
    final.mkdir()
    (final / "old.csv").write_text("old")
    st = staging_folder(tmp_path, "S01")
    (st / "new.csv").write_text("new")
    commit_folder(st, final)
    assert [p.name for p in final.iterdir()] == ["new.csv"]  # stale outputs do not survive
    left = staging_folder(tmp_path, "S02")
    assert clean_staging(tmp_path) == 1 and not left.exists()  # this process's own leftovers
    assert [p.name for p in left.parent.iterdir()] == ["owner.lock"]
    release_staging(tmp_path)
    assert not (tmp_path / ".staging").exists()


@pytest.mark.parametrize(
    "section, values, words",
    [
        ("run", {"batch_sise": 4}, "batch_size"),
        ("run", {"formats": ["mot", "xls"]}, "xls"),
        ("run", {"batch_size": 0}, ">= 1"),
        ("ik", {"dtype": "float16"}, "float16"),
        ("run", {"ik_dtype": "float32"}, "[ik] dtype"),
        ("qc", {"z_threshold": -1.0}, "> 0"),
        ("qc", {"max_missing_fraction": 1.5}, "(0, 1]"),
        ("qc", {"min_subjects": 2}, ">= 3"),
    ],
)
def test_run_and_qc_sections_reject_bad_values(section, values, words):
    with pytest.raises(ConfigError) as e:
        config_from_dict({section: values})
    assert words in str(e.value)


def test_defaults_load():
    cfg = load_config()
    assert cfg["run"]["formats"] == ("mot",) and cfg["run"]["threads"] == 1
    assert cfg["qc"]["z_threshold"] == 3.5
