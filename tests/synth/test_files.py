"""pipeline.synth on disk: session folders, ground-truth files, the committed data_samples archive."""

from __future__ import annotations

import dataclasses
import json
import shlex
from pathlib import Path

import numpy as np
import pytest
import torch

import pipeline
from pipeline.core.errors import ConfigError, SessionError
from pipeline.io.personal import read_personal
from pipeline.io.readers import read_trial
from pipeline.model.kinematics import fk
from pipeline.synth import (
    ARCHIVE_PLANS,
    SessionLayout,
    SynthOptions,
    make_subjects,
    read_truth,
    write_archive,
    write_session,
)
from pipeline.synth.__main__ import main
from pipeline.synth.faults import cut_file, misplace_marker

ROOT = Path(__file__).resolve().parents[2]
SAMPLES = ROOT / "data_samples"
SMALL = SynthOptions(static_frames=20, motion_frames=30, motions=2, gaps=2.0)
TRC_TOL = 0.005e-3 + 1e-12  # 2 decimals in mm: half a unit of the last digit
C3D_TOL = 2e-7  # float32 in mm at < 3 m: 3000 x 2^-24 mm = 1.8e-4 mm


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    folders = write_archive(root, seed=7, n=4, options=SMALL)
    subj = make_subjects(
        "full_body",
        4,
        7,
        options=SMALL,
        markers=[p.markers for p in ARCHIVE_PLANS],
        remove=[p.remove for p in ARCHIVE_PLANS],
    )
    return folders, subj


def _sessions(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir())


def test_files_read_back_equal_the_in_memory_data(archive):
    folders, subj = archive
    m = subj.model
    for s, folder in enumerate(folders):
        truth, arrays = read_truth(folder)
        file_of = {d["model"]: d["file"] for d in truth["markers"]}
        for tr, meta in zip(subj.trials, truth["trials"]):
            t = read_trial(folder / meta["file"])
            assert t.format == meta["format"] and t.rate == tr.rate and t.n_frames == tr.n_frames
            assert t.warnings == ()
            cols = [
                m.marker_index[n] for n, f in file_of.items() if f is not None and n not in meta["omitted"]
            ]
            assert t.names == tuple(file_of[m.markers[i].name] for i in cols)
            want = tr.nan_positions(s)[:, cols]
            assert np.array_equal(np.isnan(t.positions), np.isnan(want))
            tol = TRC_TOL if t.format == "trc" else C3D_TOL
            assert np.nanmax(np.abs(t.positions - want)) <= tol
            assert np.array_equal(arrays[meta["q"]], tr.q[s].numpy().astype(np.float32))
            assert meta["missing_samples"] == int(np.isnan(want[..., 0]).sum())


def test_truth_file_matches_the_tensors(archive):
    folders, subj = archive
    m = subj.model
    for s, folder in enumerate(folders):
        truth, _ = read_truth(folder)
        assert truth["subject"] == subj.names[s] and truth["model"] == "full_body"
        assert truth["coordinates"] == [c.name for c in m.coordinates]
        for k, g in enumerate(m.scale_groups):
            assert np.allclose(truth["scale_groups"][g.name], subj.group_scale[s, k], atol=1e-10, rtol=0)
        for k, seg in enumerate(m.segments):
            assert np.allclose(truth["segment_scale"][seg.name], subj.scale[s, k], atol=1e-10, rtol=0)
        off = np.array([truth["marker_offsets"][mk.segment][mk.name] for mk in m.markers])
        assert np.allclose(off, subj.offsets[s], atol=1e-10, rtol=0)
        jc = np.array([truth["joint_centers"][j.name]["position"] for j in m.joints])
        assert np.allclose(jc, subj.joint_centers[s], atol=1e-10, rtol=0)
        q = torch.tensor([truth["reference_pose"][c.name] for c in m.coordinates], dtype=torch.float64)
        assert torch.allclose(q, subj.q_reference[s], atol=1e-10, rtol=0)
        # the file alone reproduces the joint centres: FK of its pose, scale and offsets
        sc = torch.tensor([truth["segment_scale"][g.name] for g in m.segments], dtype=torch.float64)
        r = fk(m, q[None], sc[None], torch.tensor(off)[None])
        child = [m.segment_index[j.child] for j in m.joints]
        assert np.allclose(r.positions[0, child], jc, atol=1e-8, rtol=0)
        placed = [d["placed"] for d in truth["markers"]]
        assert placed == subj.placed[s].tolist()
        assert [c for c in truth["active_coordinates"]] == [
            c.name for c, a in zip(m.coordinates, subj.active[s]) if a
        ]


def test_layouts_side_files_and_names(archive):
    folders, subj = archive
    names = {f.name: sorted(p.name for p in f.iterdir()) for f in folders}
    assert names["S01"] == ["S01_static.trc", "S01_walk01.trc", "S01_walk02.trc", "truth.json", "truth.npz"]
    assert "personal.dat" in names["S02"] and all(
        n.endswith((".c3d", ".dat", ".json", ".npz")) for n in names["S02"]
    )
    assert "importVariables.txt" in names["S03"]
    assert "S04_static.c3d" in names["S04"] and "S04_walk01.trc" in names["S04"]
    t1 = read_trial(folders[1] / "S02_static.c3d")
    assert "RASI" in t1.names and "RKN2" not in t1.names and t1.subject == "S02"
    t3 = read_trial(folders[2] / "S03_walk01.trc")
    assert "my_rasis" in t3.names and all(k is None for k in t3.keywords)
    t4 = read_trial(folders[3] / "S04_walk01.trc")
    assert "RKneeLat" in t4.names and "RHand" in t4.names and "RElbowMed" not in t4.names
    # personal.dat: the diameters the spec's method 2 needs, 2 x |lateral marker - true centre|
    p = read_personal(folders[1] / "personal.dat")
    truth, _ = read_truth(folders[1])
    m = subj.model
    x = fk(m, subj.q_reference[1:2], subj.scale[1:2], subj.offsets[1:2]).markers[0].numpy()
    jc = truth["joint_centers"]["knee_l"]["position"]
    assert abs(p.knee_diameter_l - 2 * np.linalg.norm(x[m.marker_index["L.Knee"]] - jc)) < 1e-4
    assert abs(p.height - truth["stature"]) < 5e-4 and abs(p.mass - truth["mass"]) < 0.05


def test_archive_loads_as_sessions(archive):
    folders, _ = archive
    b = pipeline.load_sessions(folders)
    assert b.subjects == ("S01", "S02", "S03", "S04") and bool(b.is_keyword.all())
    assert b.warnings == ((), (), (), ())
    assert b.personal[1].knee_diameter_r is not None
    status = b.component_status(2)  # lab names resolved through the mapping
    assert status["lower_body"].satisfied and status["upper_body"].satisfied
    assert b.static_present()[2, b.keywords["VSacral"]].item() is False
    assert b.static_present()[2, b.keywords["RPSIS"]].item() is True


def test_committed_samples_load_and_are_small():
    sessions = _sessions(SAMPLES)
    assert [p.name for p in sessions] == ["S01", "S02", "S03", "S04", "S05", "S06"]
    good = sessions[:5]
    b = pipeline.load_sessions(good)
    assert b.n_subjects == 5 and len(b.motions) == 2 and bool(b.n_motions.eq(2).all())
    assert b.static.positions.shape[1] == 80 and b.motions[0].positions.shape[1] == 120
    assert {b.static.paths[s].suffix for s in range(5)} == {".trc", ".c3d"}
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total < 2_200_000
    for s in sessions:
        truth, arrays = read_truth(s)
        assert truth["seed"] == 20261213 and len(arrays) == 3
    # the planted faults: S05 wears R.Thigh 40 mm anterior, S06's static is cut short
    assert read_truth(SAMPLES / "S05")[0]["faults"] == {
        "misplaced": [{"marker": "R.Thigh", "delta": [0.04, 0.0, 0.0], "frame": "segment"}]
    }
    assert read_truth(SAMPLES / "S06")[0]["faults"] == {"cut": {"trial": "static", "bytes_kept": 300}}
    assert all("faults" not in read_truth(s)[0] for s in sessions[:4])
    assert (SAMPLES / "S06" / "S06_static.c3d").stat().st_size == 300
    with pytest.raises(pipeline.UnreadableTrialError, match="truncated C3D"):
        read_trial(SAMPLES / "S06" / "S06_static.c3d")


def test_misplaced_marker_moves_by_delta_in_its_segment_frame(tmp_path):
    """misplace_marker: the marker's observed positions move by R_segment delta, nothing else does."""
    subj = make_subjects("full_body", 2, 5, options=dataclasses.replace(SMALL, motions=1))
    moved = misplace_marker(subj, 1, "R.Thigh", (0.04, 0.0, 0.0))
    i = subj.model.marker_index["R.Thigh"]
    assert torch.allclose(
        moved.offsets[1, i] - subj.offsets[1, i], torch.tensor([0.04, 0.0, 0.0], dtype=subj.offsets.dtype)
    )
    assert torch.equal(moved.offsets[0], subj.offsets[0])
    for a, b in zip(subj.trials, moved.trials):
        d = (b.positions - a.positions).nan_to_num()
        ok = a.mask[1, :, i]
        assert torch.equal(d[0], torch.zeros_like(d[0]))  # the other subject is untouched
        others = torch.ones(d.shape[2], dtype=torch.bool)
        others[i] = False
        assert float(d[1][:, others].abs().max()) == 0.0
        dist = d[1, ok, i].norm(dim=-1)  # 40 mm, whatever the segment's pose
        assert torch.allclose(dist, torch.full_like(dist, 0.04), atol=1e-9)
    with pytest.raises(ValueError, match="keep_bytes"):
        f = tmp_path / "x.bin"
        f.write_bytes(b"abc")
        cut_file(f, 3)


def test_make_samples_regenerates_the_committed_archive_byte_for_byte(tmp_path):
    line = next(ln for ln in (ROOT / "Makefile").read_text().splitlines() if "-m pipeline.synth" in ln)
    args = shlex.split(line.split("-m pipeline.synth", 1)[1])
    args[args.index("--archive") + 1] = str(tmp_path)
    assert main(args) == 0
    fresh = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(
        p.relative_to(SAMPLES) for p in SAMPLES.rglob("*") if p.is_file() and p.parent != SAMPLES
    )
    assert fresh == committed
    for rel in fresh:
        assert (tmp_path / rel).read_bytes() == (SAMPLES / rel).read_bytes(), rel


def test_c3d_leaves_out_plug_in_gait_bone_names(tmp_path):
    subj = make_subjects("full_body", 1, 3, options=dataclasses.replace(SMALL, motions=1))
    folder = write_session(tmp_path / "all", subj, 0, SessionLayout("model", "c3d", "trc"))
    truth, _ = read_truth(folder)
    files = {d["model"]: d["file"] for d in truth["markers"]}
    assert truth["trials"][0]["omitted"] == ["HEDO", "HEDP", "HEDA", "HEDL"]
    assert truth["trials"][1]["omitted"] == [] and files["HEDO"] == "HEDO"
    st = read_trial(folder / "S01_static.c3d")
    assert "HEDO" not in st.names and st.metadata["derived_points"] == {}
    assert st.n_markers == len(files) - 4
    assert "HEDO" in read_trial(folder / "S01_walk01.trc").names


def test_write_session_refuses_foreign_folders_and_replaces_its_own(tmp_path, archive):
    _, subj = archive
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(SessionError, match="not written by pipeline.synth"):
        write_session(foreign, subj, 0)
    assert (foreign / "notes.txt").read_text() == "keep me"
    out = write_session(tmp_path / "gen", subj, 0, SessionLayout(personal=True))
    assert (out / "personal.dat").is_file()
    write_session(out, subj, 0)  # regenerated in place
    assert not (out / "personal.dat").exists()


def test_read_truth_bad_input(tmp_path, archive):
    folders, _ = archive
    src = folders[0]

    def copy(name: str) -> Path:
        d = tmp_path / name
        d.mkdir()
        for f in src.iterdir():
            (d / f.name).write_bytes(f.read_bytes())
        return d

    with pytest.raises(ConfigError, match="cannot read ground truth") as e:
        read_truth(tmp_path / "nothing")
    assert "truth.json" in str(e.value)
    d = copy("badjson")
    (d / "truth.json").write_text("{not json")
    with pytest.raises(ConfigError, match="invalid ground-truth JSON"):
        read_truth(d)
    d = copy("other")
    (d / "truth.json").write_text(json.dumps({"format": "something else", "version": 1}))
    with pytest.raises(ConfigError, match="not a pipeline.synth"):
        read_truth(d)
    d = copy("version")
    t = json.loads((d / "truth.json").read_text())
    t["version"] = 2
    (d / "truth.json").write_text(json.dumps(t))
    with pytest.raises(ConfigError, match="version 2"):
        read_truth(d)
    d = copy("nonpz")
    (d / "truth.npz").unlink()
    with pytest.raises(ConfigError, match="cannot read ground-truth arrays"):
        read_truth(d)
    d = copy("trunc")
    raw = (d / "truth.npz").read_bytes()
    (d / "truth.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ConfigError, match="cannot read ground-truth arrays"):
        read_truth(d)
    d = copy("shape")
    t = json.loads((d / "truth.json").read_text())
    t["trials"][0]["frames"] += 1
    (d / "truth.json").write_text(json.dumps(t))
    with pytest.raises(ConfigError, match="wrong shape"):
        read_truth(d)


def test_cli_errors(tmp_path, capsys):
    assert main(["--archive", str(tmp_path / "a"), "--seed", "1", "--subjects", "0"]) == 1
    assert "n must be >= 1" in capsys.readouterr().err
    assert main(["--archive", str(tmp_path / "b"), "--seed", "1", "--dropout", "1.5"]) == 1
    with pytest.raises(SystemExit):
        main(["--seed", "1"])  # --archive is required


def test_truth_lists_the_gait_events_and_c3d_motions_carry_them(archive):
    folders, subj = archive
    for s, folder in enumerate(folders):
        truth, _ = read_truth(folder)
        for k, t in enumerate(truth["trials"]):
            want = subj.trials[k].events(s)
            assert [(e["side"], e["kind"], e["frame"]) for e in t["events"]] == [
                (e.side, e.kind, e.frame) for e in want
            ]
            if t["kind"] == "static":
                assert t["events"] == [] and not t["events_in_file"]
            trial = read_trial(folder / t["file"])
            if t["events_in_file"]:  # S02: Vicon-style EVENT group in the C3D motions
                assert [(e.side, e.kind, e.frame) for e in trial.events] == [
                    (e["side"], e["kind"], e["frame"]) for e in t["events"]
                ]
                assert {e.label for e in trial.events} <= {"Foot Strike", "Foot Off"}
            else:
                assert trial.events == ()
    assert any(t["events_in_file"] for t in read_truth(folders[1])[0]["trials"])
