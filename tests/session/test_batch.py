"""load_sessions: several subjects with different marker sets and trial counts -> SessionBatch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import pipeline
from pipeline.core.vocabulary import default_vocabulary, normalize_name
from pipeline.io.session import load_session
from tests.session.conftest import GAIT2392, HELEN_HAYES, PIG


@pytest.fixture(scope="module")
def folders(tmp_path_factory, shared_data):
    root = tmp_path_factory.mktemp("sessions")
    out = []
    for name, links in (("S01", GAIT2392), ("HH", HELEN_HAYES), ("BELT_C", PIG)):
        (root / name).mkdir()
        for link, target in links.items():
            (root / name / link).symlink_to(shared_data / target)
        out.append(root / name)
    return out


@pytest.fixture(scope="module")
def loaded(folders):
    return [load_session(f) for f in folders]


@pytest.fixture(scope="module")
def batch(loaded):
    return pipeline.load_sessions(loaded)


def _label(name, kw):
    return kw if kw is not None else normalize_name(name)


def test_layout(batch, loaded):
    assert batch.subjects == ("S01", "HH", "BELT_C")
    S, K = 3, len(batch.keywords)
    assert batch.static.positions.shape == (S, 300, K, 3)  # 300 = subject01_static frames
    assert [m.positions.shape[1] for m in batch.motions] == [545, 487]  # HHMotion, gait.trb
    assert batch.motions[1].present.tolist() == [False, True, False]
    assert batch.n_motions.tolist() == [1, 2, 1]
    assert batch.static.n_frames.tolist() == [300, 247, 94]
    assert batch.static.rates.tolist() == [60.0, 100.0, 100.0]
    assert batch.static.first_frames.tolist() == [1, 1, 30]
    assert batch.motions[0].first_frames.tolist() == [1, 1, 148]
    assert batch.motions[0].trial_names == ("subject01_walk1", "HHMotion", "PiG_Motion-FlatFoot-Full")
    assert batch.motions[1].paths[0] is None and batch.motions[1].subject(0) is None
    assert batch.static.positions.dtype == torch.float64 and batch.static.mask.dtype == torch.bool


def test_canonical_markers_are_the_union(batch, loaded):
    vocab = default_vocabulary()
    labels = {
        _label(n, k) for x in loaded for t in (x.static,) + x.motions for n, k in zip(t.names, t.keywords)
    }
    assert set(batch.keywords.names) == labels
    kw = [k for k, isk in zip(batch.keywords.names, batch.is_keyword.tolist()) if isk]
    assert kw == [k for k in vocab.keywords if k in labels]  # vocabulary order first
    unknown = [k for k, isk in zip(batch.keywords.names, batch.is_keyword.tolist()) if not isk]
    assert batch.keywords.names[len(kw) :] == tuple(unknown)  # then name-only markers
    assert {"rmidfootsup", "rfin", "lfin"} <= set(unknown)  # no SIMM landmark for these
    assert "RASIS" in kw and "RWristFront" in kw and "HeadTop" in kw


def test_values_masks_and_zero_fill(batch, loaded):
    for tb, trials in [(batch.static, [x.static for x in loaded])] + [
        (m, [x.motions[t] if t < len(x.motions) else None for x in loaded])
        for t, m in enumerate(batch.motions)
    ]:
        pos, mask = tb.positions.numpy(), tb.mask.numpy()
        assert np.isfinite(pos).all()  # NaN never enters torch
        for s, trial in enumerate(trials):
            if trial is None:
                assert not mask[s].any() and not pos[s].any()
                continue
            F = trial.n_frames
            cols = [batch.keywords[_label(n, k)] for n, k in zip(trial.names, trial.keywords)]
            np.testing.assert_array_equal(mask[s, :F, cols].T, trial.mask)
            expect = np.where(trial.mask[..., None], trial.positions, 0.0)
            np.testing.assert_array_equal(pos[s, :F][:, cols], expect)
            assert not mask[s, F:].any() and not pos[s, F:].any()  # padding frames
            other = np.setdiff1d(np.arange(len(batch.keywords)), cols)
            assert not mask[s][:, other].any() and not pos[s][:, other].any()
            assert tb.source_names[s][cols[0]] == trial.names[0]


def test_real_values_in_metres(batch):
    """Spot values straight from the files (TRC text / BTK test value), in metres."""
    s01 = batch.static.subject(0)
    k = batch.keywords["RASIS"]
    # subject01_static.trc frame 1, R.ASIS X (mm in the file)
    first = batch.sessions[0].static.read_text().splitlines()[6].split("\t")
    assert s01.positions[0, k, 0] == pytest.approx(float(first[2]) / 1000.0)
    gait = batch.motions[1].subject(1)  # gait.trb: R.Shoulder X at frame 134
    assert gait.positions[133, batch.keywords["RShoulder"], 0] == pytest.approx(2.229475342, abs=1e-9)
    assert not gait.mask[:133].any()  # 133 empty frames before
    assert batch.motions[1].n_frames[1] == 487


def test_numpy_views_round_trip(batch, loaded):
    v = batch.static.subject(2)
    assert v.subject == "BELT_C" and v.path.name.startswith("PiG_Calibration")
    assert np.shares_memory(v.positions, batch.static.positions.numpy())
    trial = loaded[2].static
    cols = [batch.keywords[_label(n, k)] for n, k in zip(trial.names, trial.keywords)]
    np.testing.assert_array_equal(v.nan_positions()[:, cols], trial.positions)
    np.testing.assert_allclose(v.times(), trial.times())
    assert v.names[cols[0]] == trial.names[0]


def test_per_subject_state(batch):
    assert batch.personal[2].mass == 47.5 and batch.personal[0].mass is None
    assert any("millimetres assumed" in w for w in batch.warnings[1])
    assert batch.subject_index("HH") == 1
    with pytest.raises(KeyError, match="no subject 'X'"):
        batch.subject_index("X")
    assert batch.vocabularies[0] is default_vocabulary()
    pig = batch.component_status(2)
    assert pig["pelvis"].satisfied and pig["lower_body"].satisfied and pig["upper_body"].satisfied
    assert [m.term for m in pig["head"].missing] == ["HeadRear", "HeadTop", "HeadFront"]
    present = batch.static_present()
    assert present.shape == (3, len(batch.keywords))
    assert bool(present[1, batch.keywords["HeadTop"]]) and not bool(present[2, batch.keywords["HeadTop"]])


def test_options(loaded, tmp_path):
    run = tmp_path / "run.toml"
    run.write_text("[session]\nkeep_unknown_markers = false\ndtype = 'float32'\n")
    b = pipeline.load_sessions(loaded, config=run)
    assert bool(b.is_keyword.all()) and "rtoetip" not in b.keywords
    assert b.static.positions.dtype == torch.float32
    k = b.keywords["RASIS"]
    np.testing.assert_allclose(
        b.static.subject(1).positions[:, k], np.nan_to_num(loaded[1].static.marker("R.ASIS")), rtol=1e-6
    )
    with pytest.raises(pipeline.SessionError, match="used by several sessions"):
        pipeline.load_sessions([loaded[0], loaded[0]])
    with pytest.raises(pipeline.SessionError, match="no sessions"):
        pipeline.load_sessions([])
