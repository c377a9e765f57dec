"""One rule pairs trial markers with model markers (pipeline.core.matching), for both commands.

``mocap ik`` pairs a trial file's markers (``targets_from_trial``), ``mocap run`` the columns of
a session batch (``SessionBatch.model_columns``); on real trials both must give the same pairs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from pipeline.core.matching import match_markers, model_keyword
from pipeline.core.vocabulary import default_vocabulary
from pipeline.ik.problem import targets_from_trial
from pipeline.io.batch import build_batch
from pipeline.io.readers import read_trial
from pipeline.io.session import load_session
from pipeline.model.loaders import load_model
from pipeline.model.spec import Marker


def _markers(*spec):
    return [Marker(n, "pelvis", keyword=k) for n, k in spec]


def test_keyword_first_then_name_then_normalised_each_trial_marker_once():
    voc = default_vocabulary()
    model = _markers(
        ("R.ASIS", "RASIS"), ("LASI", None), ("Extra One", None), ("extra_two", None), ("Gone", None)
    )
    names = ["RASI", "extra two", "Extra One", "LASI", "R.ASIS"]
    keywords = [*voc.keywords_for(names)]
    m = match_markers(model, names, keywords, voc)
    # RASIS by keyword takes the first trial marker with that keyword (RASI), not the
    # identically named R.ASIS; LASI by keyword (the vocabulary knows the name); the
    # others by exact, then normalised, name; "Gone" has no partner
    assert m.trial_index.tolist() == [0, 3, 2, 1, -1]
    assert m.how == ("keyword", "keyword", "name", "normalised", "")
    assert m.unused == ("R.ASIS",)
    assert m.pairs(names, model) == {
        "R.ASIS": "RASI",
        "LASI": "LASI",
        "Extra One": "Extra One",
        "extra_two": "extra two",
    }


def test_model_keywords_are_canonicalised_and_unknown_ones_never_match_a_name():
    voc = default_vocabulary()
    syn = next(e for e in voc.entries if e.synonyms)
    mk = Marker("whatever", "pelvis", keyword=syn.synonyms[0].lower())
    assert model_keyword(mk, voc) == syn.keyword
    m = match_markers([mk], ["x"], [syn.keyword], voc)
    assert m.trial_index.tolist() == [0] and m.how == ("keyword",)
    # a keyword the vocabulary does not know only meets the same keyword, never a name
    odd = Marker("Thing", "pelvis", keyword="NotAKeyword")
    assert match_markers([odd], ["NotAKeyword"], [None], voc).trial_index.tolist() == [-1]
    assert match_markers([odd], ["thing"], [None], voc).how == ("normalised",)
    with pytest.raises(ValueError):
        match_markers([odd], ["a", "b"], [None], voc)


def _session(tmp_path, shared, static, motion):
    folder = tmp_path / "subject"
    folder.mkdir(parents=True)
    (folder / ("static" + static.suffix)).symlink_to(shared / static)
    (folder / ("walk" + motion.suffix)).symlink_to(shared / motion)
    return folder


def _full_body(shared):
    return load_model("full_body")


def _full_body_with_a_second_asis(shared):
    """A model marker the vocabulary gives the same keyword as another (``RASI`` ~ ``RASIS``):
    the old ``mocap ik`` rule gave the trial's RASI to it (name first), the old ``mocap run``
    rule fed one batch column to both; now the first by keyword takes it in both commands."""
    m = load_model("full_body")
    asis = m.marker("R.ASIS")
    return dataclasses.replace(m, markers=m.markers + (Marker("RASI", asis.segment, asis.offset),))


def _gait2392(shared):
    return load_model(shared / "opensim/reference/gait2392_pipeline/OutputReference/subject01_simbody.osim")


PIG = ("btk/PiG_Calibration-FlatFoot-Full.c3d", "btk/PiG_Motion-FlatFoot-Full.c3d")
REAL = [
    # Plug-in-Gait names (Vicon Nexus C3D) and our full-body model: pairs through keywords
    (_full_body, *PIG, 30),
    (_full_body_with_a_second_asis, *PIG, 30),
    # OpenSim names (TRC) and an OpenSim model without keywords: keywords where the
    # vocabulary knows the names, names for the rest
    (_gait2392, "opensim/gait2392/subject01_static.trc", "opensim/gait2392/subject01_walk1.trc", 30),
]


@pytest.mark.parametrize(
    "make_model, static, motion, at_least", REAL, ids=lambda v: getattr(v, "__name__", "")
)
def test_mocap_ik_and_mocap_run_pair_the_same_markers(
    tmp_path, shared_data, make_model, static, motion, at_least
):
    model = make_model(shared_data)
    # mocap ik: the trial file
    trial = read_trial(shared_data / motion)
    *_, match = targets_from_trial(model, trial)
    by_ik = match.pairs(trial.names, model.markers)
    # mocap run: the session folder -> batch -> columns
    folder = _session(tmp_path, shared_data, Path(static), Path(motion))
    batch = build_batch([load_session(folder)])
    cols = batch.model_columns(model.markers)[0].tolist()
    source = batch.motions[0].source_names[0]
    by_run = {m.name: source[c] for m, c in zip(model.markers, cols) if c >= 0 and source[c] is not None}
    assert len(by_ik) >= at_least
    assert by_run == by_ik
    if make_model is _full_body_with_a_second_asis:
        assert by_ik["R.ASIS"] == "RASI" and "RASI" not in by_ik


def test_take_columns_gathers_each_subjects_columns():
    from pipeline.io.batch import take_columns

    x = torch.arange(2 * 3 * 4 * 3, dtype=torch.float64).reshape(2, 3, 4, 3)  # (S, F, K, 3)
    same = torch.tensor([[3, 0], [3, 0]])
    assert torch.equal(take_columns(x, same, 2), x[:, :, [3, 0]])
    differ = torch.tensor([[3, 0], [1, 1]])
    out = take_columns(x, differ, 2)
    assert out.shape == (2, 3, 2, 3)
    assert torch.equal(out[0], x[0][:, [3, 0]]) and torch.equal(out[1], x[1][:, [1, 1]])
    present = torch.tensor([[True, False, True, False], [False, True, False, True]])  # (S, K)
    assert take_columns(present, differ, 1).tolist() == [[False, True], [True, True]]
    assert take_columns(x[:0], torch.zeros(0, 2, dtype=torch.long), 2).shape == (0, 3, 2, 3)


def test_each_subject_pairs_with_its_own_vocabulary(tmp_path, shared_data):
    """A model that uses the lab's names (gait2392: ``R.Midfoot.Sup``, a name no vocabulary
    knows) and two sessions, one mapping that name to a keyword in importVariables.txt
    (``RShank``: a keyword the trial has no other marker for; only the pairing matters):
    in the batch the marker sits in the ``RShank`` column for that subject and in an
    unknown-name column for the other, and each subject's model marker reads its own
    column (the old rule used one vocabulary for the whole batch and lost the mapped
    subject's marker)."""
    g = Path("opensim/gait2392")
    a = _session(tmp_path / "a", shared_data, g / "subject01_static.trc", g / "subject01_walk1.trc")
    b = _session(tmp_path / "b", shared_data, g / "subject01_static.trc", g / "subject01_walk1.trc")
    (a / "importVariables.txt").write_text("R.Midfoot.Sup\tmarker\tRShank\n")
    (a / "session.toml").write_text('subject = "A"\n')
    (b / "session.toml").write_text('subject = "B"\n')
    batch = build_batch([load_session(a), load_session(b)])
    model = _gait2392(shared_data)
    cols = batch.model_columns(model.markers)
    toe = model.marker_index["R.Midfoot.Sup"]
    labels = batch.keywords.names
    assert labels[cols[0, toe]] == "RShank" and labels[cols[1, toe]] == "rmidfootsup"
    for s in (0, 1):
        assert batch.motions[0].source_names[s][cols[s, toe]] == "R.Midfoot.Sup"
