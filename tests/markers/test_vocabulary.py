"""Vocabulary behaviour, the markers.toml validator, and keyword expressions."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import ConfigError, MarkerSetError
from pipeline.core.marker_expr import (
    evaluate_expression,
    evaluate_expression_mask,
    expression_alternatives,
    expression_keywords,
    parse_expression,
)
from pipeline.core.vocabulary import (
    DEFAULT_PATH,
    default_vocabulary,
    load_vocabulary,
    normalize_name,
    vocabulary_from_dict,
)


@pytest.fixture(scope="module")
def vocab():
    return default_vocabulary()


@pytest.fixture()
def raw():
    return tomllib.loads(DEFAULT_PATH.read_text(encoding="utf-8"))


def test_normalisation_rule():
    assert normalize_name(" R.Knee\tLat ") == normalize_name("r_knee-lat") == "rkneelat"
    assert normalize_name("C7 Spinous Process") == "c7spinousprocess"
    assert normalize_name("R.Angulus Acromialis") == normalize_name("r angulus-acromialis")


def test_unknown_names_have_no_keyword(vocab):
    assert vocab.keywords_for(["my_toe_tip", "RFIN", "", "R.ASIS"]) == (None, None, None, "RASIS")


def test_keyword_records(vocab):
    info = vocab.info("rwristlat")  # canonical() is case-insensitive
    assert (info.keyword, info.role, info.side, info.segment) == (
        "RWristLat",
        "critical",
        "right",
        "radius_r",
    )
    assert info.components == ("upper_body", "right_arm", "right_hand")
    assert vocab.info("RASIS").components == ("pelvis", "lower_body", "upper_body")
    assert vocab.info("RBicep").components == ("upper_body", "right_arm")
    assert vocab.info("RF2M1").components == ("right_hand",) and vocab.info("RF2M1").role == "fixed"
    assert vocab.canonical("RF3M3") == "RMiddleFinger" and vocab.canonical("lf1m3") == "LThumb"
    # the keyword itself is an accepted name, and so is a synonym
    assert vocab.keyword("RWristFront") == "RWristFront" and vocab.keyword("RF1M3") == "RThumb"
    with pytest.raises(MarkerSetError, match="unknown keyword 'RASI'.*RASIS"):
        vocab.canonical("RASI")
    with pytest.raises(KeyError, match="unknown component"):
        vocab.requirement("torso")


def test_with_mappings_is_a_new_vocabulary(vocab):
    mapped = vocab.with_mappings({"My.Toe.Tip": "RToe", "my knee": "rkneelat"})
    assert mapped.keyword("my toe tip") == "RToe" and mapped.keyword("MY_KNEE") == "RKneeLat"
    assert vocab.keyword("My.Toe.Tip") is None and vocab.mappings == ()
    assert "My.Toe.Tip" in mapped.names_for("RToe")
    # the generated table is shared, not rebuilt, by derived vocabularies
    assert mapped.table is vocab.table
    with pytest.raises(MarkerSetError, match="unknown keyword 'RToeTip'"):
        vocab.with_mappings({"x": "RToeTip"})
    with pytest.raises(MarkerSetError, match="'my_toe_tip' mapped to LToe but 'My.Toe.Tip'"):
        vocab.with_mappings([("My.Toe.Tip", "RToe"), ("my_toe_tip", "LToe")])


def test_check_unique_keywords():
    from pipeline.core.vocabulary import check_unique_keywords

    check_unique_keywords(["a", "b"], ["RASIS", None], path="x.trc")
    with pytest.raises(MarkerSetError, match="'R.ASIS' and 'RASI' both resolve to keyword RASIS"):
        check_unique_keywords(["R.ASIS", "RASI"], ["RASIS", "RASIS"], path="x.trc")


def test_real_trial_components(shared_data, vocab):
    """Helen Hayes static (all but hands) and OpenSim subject01 (toe tip, acromion: landmark names)."""
    from pipeline.io.readers import read_trial

    def status(path):
        t = read_trial(shared_data / path)
        present = [k for k, seen in zip(t.keywords, t.mask.any(axis=0)) if k and seen]
        return vocab.evaluate(present)

    hh = status("btk/HHStatic.trb")
    assert [c for c, s in hh.items() if not s.satisfied] == ["right_hand", "left_hand"]
    assert [m.term for m in hh["right_hand"].missing] == ["RThumb", "RMiddleFinger"]
    s01 = status("opensim/gait2392/subject01_static.trc")
    assert s01["pelvis"].satisfied and s01["lower_body"].satisfied and s01["upper_body"].satisfied
    # only Top.Head on the head: head scaling is not possible
    assert [m.term for m in s01["head"].missing] == ["HeadRear", "HeadFront"]
    assert "REAR.HEAD" in s01["head"].missing[0].describe()


# ------------------------------------------------------------ file validation
@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(extra=1), "unknown top-level key"),
        (lambda d: d["components"].pop("head"), "must define exactly"),
        (
            lambda d: d["components"]["pelvis"].update(critical=["RASIS", "NoSuch"]),
            "unknown keyword 'NoSuch'",
        ),
        (lambda d: d["components"]["pelvis"].update(critical=["RASIS &"]), "bad keyword expression"),
        (lambda d: d["keywords"]["RASIS"].update(role="optional"), "disagrees with the component terms"),
        (lambda d: d["keywords"]["RBicep"].update(role="critical"), "disagrees with the component terms"),
        (lambda d: d["keywords"]["RASIS"].update(side="up"), "side one of"),
        (lambda d: d["keywords"]["RASIS"].update(segment="pelvic"), "not listed under"),
        (lambda d: d["keywords"]["RASIS"].update(colour="red"), "allowed keys"),
        (lambda d: d["keywords"]["LASIS"]["names"].append("r_asis"), "accepted for both RASIS and LASIS"),
        (lambda d: d["keywords"]["RThumb"].update(synonyms=["rasis"]), "used by RASIS and RThumb"),
        (lambda d: d["segments"].update(foo=["torso"]), "unknown component"),
    ],
)
def test_bad_vocabulary_files(raw, edit, message):
    data = copy.deepcopy(raw)
    edit(data)
    with pytest.raises((ConfigError, MarkerSetError), match=message):
        vocabulary_from_dict(data, source="markers.toml")


def test_unreadable_vocabulary_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_vocabulary(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("[keywords\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_vocabulary(tmp_path / "bad.toml")


# ----------------------------------------------------------------- expressions
def test_expression_parsing():
    assert parse_expression("A & (B | C)") == ("and", (("kw", "A"), ("or", (("kw", "B"), ("kw", "C")))))
    assert parse_expression("A | B & C") == ("or", (("kw", "A"), ("and", (("kw", "B"), ("kw", "C")))))
    assert parse_expression("A & B & C") == ("and", (("kw", "A"), ("kw", "B"), ("kw", "C")))
    assert expression_keywords("A & (B | A) | C") == ("A", "B", "C")
    for bad in ["", "A &", "A + B", "R.ASIS", "A B", "f(x)", "not A", "(A", "A | 1"]:
        with pytest.raises(MarkerSetError, match="bad keyword expression"):
            parse_expression(bad)


def test_finger_rules_with_synonyms(vocab):
    """SIMM finger rule PIP free iff M1 & (M2 | M3); the middle-finger M3 is RMiddleFinger."""
    pip = "RF3M1 & (RF3M2 | RF3M3)"
    assert vocab.evaluate_expression(pip, ["RF3M1", "RMiddleFinger"])
    assert vocab.evaluate_expression(pip, ["RF3M1", "RF3M2"])
    assert not vocab.evaluate_expression(pip, ["RF3M2", "RMiddleFinger"])
    assert expression_alternatives(vocab.expression(pip), {"RF3M2"}) == (("RF3M1",),)
    assert expression_alternatives("A & (B | C)", set()) == (("A", "B"), ("A", "C"))
    assert expression_alternatives("A & (B | C)", {"A", "C"}) == ((),)
    with pytest.raises(MarkerSetError, match="unknown keyword"):
        vocab.evaluate_expression("RF9M1", [])


_NAMES = ["A", "B", "C", "D", "E"]


@st.composite
def expressions(draw, depth=0):
    if depth > 2 or draw(st.booleans()):
        return draw(st.sampled_from(_NAMES))
    parts = draw(st.lists(expressions(depth=depth + 1), min_size=2, max_size=3))
    return "(" + draw(st.sampled_from([" & ", " | "])).join(parts) + ")"


@settings(max_examples=150, deadline=None, derandomize=True)
@given(expressions(), st.lists(st.sets(st.sampled_from(_NAMES)), min_size=1, max_size=6))
def test_expression_properties(expr, rows):
    index = {k: i for i, k in enumerate(_NAMES[:4])}  # "E" has no column: always absent
    mask = np.array([[k in r for k in _NAMES[:4]] for r in rows], dtype=bool)
    got = evaluate_expression_mask(expr, mask, index)
    got_t = evaluate_expression_mask(expr, torch.from_numpy(mask), index)
    for i, r in enumerate(rows):
        have = r - {"E"}
        want = evaluate_expression(expr, have)
        assert bool(got[i]) == want == bool(got_t[i])
        alts = expression_alternatives(expr, have)
        assert (alts == ((),)) == want
        for a in alts:  # each alternative suffices and is minimal
            assert evaluate_expression(expr, have | set(a))
            for k in a:
                assert not evaluate_expression(expr, have | (set(a) - {k}))
