"""Every marker name of the SIMM spec resolves to the right keyword (spec parsed at test time)."""

from __future__ import annotations

import re

import pytest

from pipeline.core.marker_expr import expression_keywords
from pipeline.core.vocabulary import COMPONENTS, default_vocabulary, normalize_name
from pipeline.io.import_variables import read_import_variables
from tests.markers import simm_spec as S

# Which keyword each spec *description* means (our documented decisions; the
# names themselves come from the spec text).  Left entries are derived below.
RIGHT = {
    "right ASIS": "RASIS",
    "sacrum": "VSacral",
    "right PSIS": "RPSIS",
    "right lateral knee": "RKneeLat",
    "right lateral ankle": "RAnkleLat",
    "right heel": "RHeel",
    "right toe": "RToe",
    "right medial knee": "RKneeMed",
    "right medial ankle": "RAnkleMed",
    "right shoulder": "RShoulder",
    "right lateral elbow": "RElbowLat",
    "right wrist lateral": "RWristLat",
    "right wrist radius": "RWristFront",
    "right medial elbow": "RElbowMed",
    "right wrist medial": "RWristMed",
    "right wrist ulna": "RWristBack",
    "right thumb": "RThumb",
    "right middle finger": "RMiddleFinger",
    "rear of head": "HeadRear",
    "top of head": "HeadTop",
    "front of head": "HeadFront",
}
EXPECTED = {
    **RIGHT,
    **{d.replace("right", "left"): "L" + k[1:] for d, k in RIGHT.items() if d.startswith("right")},
}
SECTION_COMPONENT = {
    "3.2": "lower_body",
    "3.3": "upper_body",
    "3.4": "right_arm",
    "3.5": "left_arm",
    "3.6.1": "right_hand",
    "3.6.2": "left_hand",
    "3.7": "head",
}
# Spec typo (docs/markers.md): section 3.3 lists TRPV (the *right* PSIS name of 3.2)
# among the left PSIS names; we keep TRPV -> RPSIS.
TYPOS = {("3.3", "left PSIS", "TRPV"): "RPSIS"}


@pytest.fixture(scope="module")
def spec(shared_data) -> str:
    return S.spec_path(shared_data).read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def vocab():
    return default_vocabulary()


def test_parser_found_every_section(spec):
    found = {e.section for e in S.entries(spec)}
    assert found == set(SECTION_COMPONENT)
    # counted by hand in the spec: 17 + 19 + 7 + 7 + 6 + 6 + 3 entries; 64 table rows
    assert len(S.entries(spec)) == 65 and len(S.optional_table(spec)) == 64


def test_every_critical_and_semicritical_name_resolves(spec, vocab):
    checked = 0
    for e in S.entries(spec):
        want = EXPECTED[e.description]
        assert vocab.info(want).role == e.kind, e
        for name in e.names:
            expect = TYPOS.get((e.section, e.description, name), want)
            assert vocab.keyword(name) == expect, (e.section, e.description, name)
            # case-insensitive and tolerant of spaces / separators (spec section 2)
            for variant in (
                name.lower(),
                name.replace(".", " "),
                name.replace(".", "_"),
                " " + name.replace(".", " . ") + " ",
            ):
                assert vocab.keyword(variant) == expect, variant
            checked += 1
    assert checked == 246  # names counted over all sections (repeats included)


#: documented additions to the spec's lists (docs/markers.md): a Plug-in-Gait Knee Alignment
#: Device stands in for the lateral knee marker of a static trial
NOT_IN_SPEC = {("lower_body", "critical"): {"RKAX", "RKD1", "RKD2", "LKAX", "LKD1", "LKD2"}}


def test_component_requirements_match_the_spec_lists(spec, vocab):
    by_section: dict[str, list[S.Entry]] = {}
    for e in S.entries(spec):
        by_section.setdefault(e.section, []).append(e)
    for sec, comp in SECTION_COMPONENT.items():
        req = vocab.requirement(comp)
        for kind, terms in (("critical", req.critical), ("semi-critical", req.semi_critical)):
            spec_kw = {EXPECTED[e.description] for e in by_section[sec] if e.kind == kind}
            ours = {k for t in terms for k in _kws(vocab, t)} - NOT_IN_SPEC.get((comp, kind), set())
            assert ours == spec_kw, (comp, kind)


def _kws(vocab, term):
    return expression_keywords(vocab.expression(term))


def test_alternatives_behave_as_the_spec_says(spec, vocab):
    """Option a or option b of each group satisfies the component; removing any
    single non-alternative critical marker breaks it and is reported."""
    extra = set().union(*NOT_IN_SPEC.values())
    full = {k for k in vocab.keywords if vocab.info(k).role == "critical"} - extra
    for sec, comp in SECTION_COMPONENT.items():
        crit = [e for e in S.entries(spec) if e.section == sec and e.kind == "critical"]
        groups = {e.group for e in crit if e.group is not None}
        assert vocab.evaluate(full)[comp].satisfied
        for g in groups:
            opt = {o: {EXPECTED[e.description] for e in crit if e.group == g and e.option == o} for o in "ab"}
            for keep, drop in (("a", "b"), ("b", "a")):
                assert vocab.evaluate(full - opt[drop])[comp].satisfied, (comp, keep)
            status = vocab.evaluate(full - opt["a"] - {sorted(opt["b"])[0]})[comp]
            assert not status.satisfied
            alts = [set(a) for m in status.missing for a in m.alternatives]
            assert opt["a"] in alts and {sorted(opt["b"])[0]} in alts
        for e in crit:
            if e.group is None:
                kw = EXPECTED[e.description]
                status = vocab.evaluate(full - {kw})[comp]
                assert not status.satisfied
                alts = [m.alternatives for m in status.missing]
                # the lateral knee marker's documented alternative (the KAD) is listed after it
                assert len(alts) == 1 and alts[0][0] == (kw,) and set().union(*alts[0][1:]) <= extra
                # the report lists the acceptable names of the missing marker
                assert set(e.names) <= set(status.missing[0].names[kw])


def test_hand_marker_keywords(spec, vocab):
    names = S.hand_markers(spec)
    assert len(names) == 16
    for name in names + [re.sub(r"^R\.", "L.", n) for n in names]:
        kw = vocab.keyword(name)
        info = vocab.info(kw)
        assert info.side == ("right" if name[0] == "R" else "left")
        m = re.match(r"^[RL]\.(?:Thumb|Finger(\d))\.M(\d)$", name)
        if m is None:
            assert name[2:] == "Hand" and kw == name[0] + "Hand" and info.role == "fixed"
            continue
        ray = m.group(1) or "1"
        # RF<ray>M<m>; the thumb and middle-finger tips are the critical RThumb / RMiddleFinger
        assert vocab.canonical(f"{name[0]}F{ray}M{m.group(2)}") == kw
        critical = m.group(2) == "3" and ray in ("1", "3")
        assert info.role == ("critical" if critical else "fixed"), name
        assert (name[0] == "R") == ("right_hand" in info.components)


def test_optional_markers_with_segments(spec, vocab):
    for name, segment in S.optional_table(spec):
        kw = vocab.keyword(name)
        assert kw is not None, name
        info = vocab.info(kw)
        assert info.role == "optional" and info.segment == segment, name
    assert vocab.keyword("R.Trochanter") == "RGreaterTroc"


def test_keyword_list_of_section_31(spec, vocab, tmp_path):
    """The 3.1 example importVariables lines parse and use exactly our 44 OrthoTrak keywords."""
    lines = S.example_mappings(spec)
    f = tmp_path / "importVariables.txt"
    f.write_text("\n".join(lines) + "\n", encoding="utf-8")
    iv = read_import_variables(f, vocabulary=vocab)
    assert len(iv) == 44 == len(set(iv.values()))
    mapped = vocab.with_mappings(iv)
    for line in lines:
        name, _, keyword = line.split("\t")
        assert mapped.keyword(name) == keyword  # spec spelling == our canonical spelling
    assert mapped.keyword("my.lthumb") == "LThumb" and mapped.keyword("MY_LRWIST_B") == "LWristBack"
    assert vocab.keyword("my_sacral") is None  # the original is untouched


def test_no_two_keywords_share_a_normalised_name(vocab):
    owner: dict[str, str] = {}
    for e in vocab.entries:
        for n in (e.keyword,) + e.synonyms + e.names:
            assert owner.setdefault(normalize_name(n), e.keyword) == e.keyword, n
    assert len(owner) > 270


def test_every_component_is_described(vocab):
    for comp in COMPONENTS:
        assert vocab.requirement(comp).critical
    assert vocab.requirement("head").requires == ("upper_body",)
