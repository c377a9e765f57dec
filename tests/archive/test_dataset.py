"""DIR/dataset/: the Parquet tables equal the CSVs, filters read the right rows (and only the
selected partitions), resumed runs equal fresh ones, a redone session replaces only its own
partitions, and `mocap qc` builds the dataset of a run that has none."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pandas as pd
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

import pipeline
import pipeline.archive.runner as runner
from pipeline.archive import run_archive
from pipeline.cli import main as cli_main
from pipeline.core.errors import SessionError
from pipeline.io.dataset import DATASET, partition_dir
from pipeline.io.mot import read_motion
from tests.tables import assert_same_table as _same

DONE = ["S01", "S02", "S03", "S04", "S05", "S06", "S07"]  # big_run: nostatic failed; S06 lost its trial
STATIC_TABLES = ("scale_factors", "joint_centers", "markers", "missing_data")


def test_round_trip_equals_the_csvs(big_run):
    _, out, _ = big_run
    run = pipeline.open_run(out)
    assert set(run.tables) >= {"angles", "marker_errors", "trials", *STATIC_TABLES, "sessions", "qc_flags"}
    for name in DONE:
        one = run.where(sessions=name)
        for t in STATIC_TABLES:
            df = one.table(t)
            assert set(df["session"]) == {name} and set(df["subject"]) == {name}
            _same(
                df.drop(columns=["session", "subject"]),
                pd.read_csv(out / name / f"{t}.csv"),
                what=f"{name} {t}",
            )
        summ = pd.read_csv(out / name / "ik_summary.csv")
        _same(one.trials.drop(columns=["session", "subject"]), summ, rtol=1e-6, what=f"{name} trials")
        ok = summ[summ["status"] == "done"]  # S06's only trial failed: a row, no angles
        ang, err = one.angles, one.marker_errors
        if not len(ok):
            assert ang.empty and err.empty
            continue
        assert list(ang["trial"].unique()) == list(ok["stem"]) == list(err["trial"].unique())
        rates = pd.read_csv(out / name / "missing_data.csv").groupby("trial")["rate"].first()
        for trial, stem in zip(ok["trial"], ok["stem"]):
            a = ang[ang["trial"] == stem].reset_index(drop=True)
            frames = pd.read_csv(out / name / f"{stem}_ik_frames.csv")
            coords = list(frames.columns[1 : list(frames.columns).index("marker_rms_mm")])
            assert list(a.columns) == [
                "session",
                "subject",
                "trial",
                "frame",
                "time",
                *coords,
                "status",
                "rms",
            ]
            np.testing.assert_allclose(a["time"], frames["time"], atol=1e-12)
            # the file's frame numbers: time = (frame - 1) / rate
            np.testing.assert_allclose((a["frame"] - 1) / rates[trial], a["time"], atol=1e-9)
            assert list(a["status"]) == list(frames["status"])
            # ik_frames.csv has 6 significant digits, the .mot 8 decimals; float32 is finer than both
            np.testing.assert_allclose(
                a[coords].to_numpy(float), frames[coords].to_numpy(float), rtol=6e-6, atol=1e-5
            )
            np.testing.assert_allclose(a["rms"], frames["marker_rms_mm"], rtol=6e-6)
            mot = read_motion(out / name / f"{stem}.mot")
            np.testing.assert_allclose(a[list(mot.names)].to_numpy(float), mot.values, rtol=1e-6, atol=2e-5)
            wide = pd.read_csv(out / name / f"{stem}_marker_errors.csv").drop(columns=["time"])
            e = err[err["trial"] == stem]
            back = e.pivot(index="frame", columns="marker", values="residual")
            back = back.reindex(index=a["frame"], columns=wide.columns)
            np.testing.assert_allclose(back.to_numpy(float), wide.to_numpy(float), atol=1.2e-4)  # %.4f mm
            assert not e["rejected"].any()
    for t in ("angles", *STATIC_TABLES):  # failed sessions have no partition
        assert not (out / DATASET / t / "session=nostatic").exists()
    # a session whose only motion trial failed: static tables and its failed trial, no angles
    assert not (out / DATASET / "angles" / "session=S06").exists()
    assert list(run.where(sessions="S06").trials["status"]) == ["failed"]
    # other tools read the per-session tables as plain Hive-partitioned Parquet
    hive = ds.dataset(out / DATASET / "angles", format="parquet", partitioning="hive").to_table()
    assert hive.num_rows == len(run.angles) and set(hive.column("session").to_pylist()) == set(DONE) - {"S06"}
    _same(run.qc_flags, pd.read_csv(out / "qc" / "flags.csv"), what="flags")
    _same(run.sessions, pd.read_csv(out / "qc" / "sessions.csv"), what="sessions")
    _same(run.qc_marker_offsets, pd.read_csv(out / "qc" / "marker_offsets.csv"), what="offsets")


def test_every_column_has_a_unit(big_run):
    _, out, _ = big_run
    run = pipeline.open_run(out)
    for t in run.tables:
        units = run.units(t)
        schema = run.schema(t)
        missing = [f.name for f in schema if f.name != "session" and f.name not in units]
        assert not missing, (t, missing)
        assert "unknown" not in units.values(), (t, [c for c, u in units.items() if u == "unknown"])
    u = run.units("angles")
    assert u["knee_flexion_r"] == "deg" and u["pelvis_tx"] == "m" and u["time"] == "s" and u["rms"] == "mm"
    assert run.units("marker_errors")["residual"] == "mm" and run.units("joint_centers")["x"] == "m"
    assert run.angles.attrs["units"]["hip_flexion_l"] == "deg"
    meta = pq.read_schema(partition_dir(out, "angles", "S01") / "part-0.parquet").metadata[b"mocap"]
    assert b'"table": "angles"' in meta and b'"format_version": 1' in meta


def test_filters_return_the_right_rows_and_prune_partitions(big_run, tmp_path):
    _, out, _ = big_run
    full = pipeline.open_run(out)
    ang = full.angles
    sel = full.where(sessions=["S02", "S04"], trials=["S02_walk01", "S04_walk01", "S01_walk01"])
    got = sel.angles
    want = ang[ang["session"].isin(["S02", "S04"]) & ang["trial"].isin(["S02_walk01", "S04_walk01"])]
    pd.testing.assert_frame_equal(got.reset_index(drop=True), want.reset_index(drop=True))
    assert set(got["trial"]) == {"S02_walk01", "S04_walk01"}
    # run-level tables filter by session too; a view of a view narrows
    assert set(sel.sessions["session"]) == {"S02", "S04"}
    assert set(sel.where(sessions=["S04", "S05"]).marker_errors["session"]) == {"S04"}
    assert set(pipeline.open_run(out, sessions="S07").markers["session"]) == {"S07"}
    cols = full.where(sessions="S03").table("angles", columns=["trial", "knee_flexion_r"])
    assert (
        list(cols.columns) == ["session", "trial", "knee_flexion_r"]
        and len(cols) == (ang["session"] == "S03").sum()
    )
    # the session filter opens only the selected partitions: a corrupt other partition is never read
    copy = tmp_path / "copy"
    shutil.copytree(out / DATASET, copy / DATASET)
    (partition_dir(copy, "angles", "S01") / "part-0.parquet").write_bytes(b"not parquet")
    assert len(pipeline.open_run(copy, sessions="S02").angles) == (ang["session"] == "S02").sum()
    with pytest.raises(Exception):  # noqa: B017 - pyarrow's own error for the corrupt file
        pipeline.open_run(copy).angles


def test_to_dask_equals_pandas(big_run):
    dd = pytest.importorskip("dask.dataframe", reason="dask is in the test extra")
    assert dd is not None
    _, out, _ = big_run
    run = pipeline.open_run(out).where(trials=["S02_walk01", "S05_walk01"])
    d = run.to_dask("marker_errors")
    assert d.npartitions == len(run.partitions("marker_errors"))
    got = d.compute().reset_index(drop=True)
    pd.testing.assert_frame_equal(got, run.marker_errors.reset_index(drop=True), check_dtype=False)
    assert set(run.to_dask()) == set(run.tables)


def test_open_run_without_a_dataset_says_what_to_do(tmp_path):
    with pytest.raises(SessionError, match="no dataset/") as e:
        pipeline.open_run(tmp_path)
    assert "mocap qc" in str(e.value)


def _parts(out):
    """{relative path: (inode, mtime_ns)} of every per-session partition file."""
    return {
        str(p.relative_to(out)): (p.stat().st_ino, p.stat().st_mtime_ns)
        for p in sorted((out / DATASET).rglob("part-0.parquet"))
    }


def _tables(out):
    run = pipeline.open_run(out)
    return {t: run.table(t) for t in run.tables if run.is_session_table(t)}


def test_resumed_run_equals_fresh_and_redo_replaces_own_partitions(small_archive, tmp_path, monkeypatch):
    fresh = tmp_path / "fresh"
    run_archive([small_archive], fresh)
    # interrupted after S01's partitions were committed, before its folder was: S01 is
    # "started", S02 never ran; the resume redoes both
    out = tmp_path / "out"

    def killed(staged, final):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "commit_folder", killed)
    with pytest.raises(KeyboardInterrupt):
        run_archive([small_archive], out, overrides={"run": {"batch_size": 1}})
    assert (partition_dir(out, "angles", "S01") / "part-0.parquet").is_file()
    monkeypatch.undo()
    s = run_archive([small_archive], out)
    assert (s.processed, s.done) == (2, 2)
    a, b = _tables(fresh), _tables(out)
    assert a.keys() == b.keys()
    for t in a:
        pd.testing.assert_frame_equal(a[t], b[t], check_exact=False, rtol=1e-6, atol=1e-6, obj=t)
    assert not list((out / DATASET).rglob("*stale*")) and not (out / ".staging").exists()

    before = _parts(out)
    static = small_archive / "S02" / "S02_static.trc"
    st = static.stat()
    os.utime(static, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))  # "edited"
    assert run_archive([small_archive], out).processed == 1
    now = _parts(out)
    assert now.keys() == before.keys()
    assert all(now[k] == before[k] for k in now if "session=S01" in k)  # untouched
    assert all(now[k][0] != before[k][0] for k in now if "session=S02" in k)  # replaced

    # S02 redone and now failing: its partitions go, S01's stay
    (small_archive / "S02" / "session.toml").write_text('statik = "S02_static.trc"\n')
    assert run_archive([small_archive], out).failed == ["S02"]
    left = _parts(out)
    assert not any("session=S02" in k for k in left)
    assert {k: v for k, v in left.items()} == {k: v for k, v in now.items() if "session=S01" in k}
    assert set(pipeline.open_run(out).angles["session"]) == {"S01"}


def test_mocap_qc_builds_the_dataset_of_a_run_without_one(small_archive, tmp_path):
    out = tmp_path / "out"
    run_archive([small_archive], out)
    want = _tables(out)
    shutil.rmtree(out / DATASET)
    assert cli_main(["qc", str(out)]) == 0
    got = _tables(out)
    assert got.keys() == want.keys()
    for t in want:  # rebuilt from the CSVs: their precision
        _same(got[t], want[t], rtol=6e-6, atol=1.2e-4, what=t)
    assert got["angles"].attrs["units"] == want["angles"].attrs["units"]
    # a partition of a session the run does not know is removed
    ghost = partition_dir(out, "angles", "ghost")
    shutil.copytree(partition_dir(out, "angles", "S01"), ghost)
    assert cli_main(["qc", str(out)]) == 0
    assert not ghost.exists() and set(pipeline.open_run(out).angles["session"]) == {"S01", "S02"}
