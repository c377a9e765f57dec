"""Mapping assistant: every shared static resolves by name; with names hidden, the top candidate
is the right marker; synthetic subjects with random labels are mapped by position alone;
``mocap map`` drafts an importVariables.txt that makes the static processable in one edit."""

from __future__ import annotations

import json
import string

import numpy as np
import pytest

from pipeline import load_model
from pipeline.cli import main
from pipeline.core.errors import UnreadableTrialError
from pipeline.core.vocabulary import default_vocabulary
from pipeline.io.lab_frame import rotation_to_y_up
from pipeline.io.readers import read_trial
from pipeline.static.mapping import (
    is_virtual,
    name_similarity,
    propose_for_trial,
    propose_mapping,
    static_means,
)
from tests.static.test_real_statics import UNKNOWN_NAMES, renamed_trc

# Right-side (and midline) keywords each static needs -> the marker that is it, read from the
# files and the published set definitions (docs/markers.md section 7); left = mirrored name.
STATICS = {
    "gait2392": (
        "opensim/gait2392/subject01_static.trc",
        {
            "RASIS": "R.ASIS",
            "VSacral": "V.Sacral",
            "RKneeLat": "R.Knee.Lat",
            "RKneeMed": "R.Knee.Med",
            "RAnkleLat": "R.Ankle.Lat",
            "RAnkleMed": "R.Ankle.Med",
            "RHeel": "R.Heel",
            "RToe": "R.Toe.Tip",
            "RShoulder": "R.Acromium",
            "RElbowLat": "R.Elbow",
            "RWristLat": "R.Wrist.Lat",
            "RWristMed": "R.Wrist.Med",
        },
    ),
    "helen_hayes": (
        "btk/HHStatic.trb",
        {
            "RASIS": "R.ASIS",
            "VSacral": "V.Sacral",
            "RKneeLat": "R.Knee",
            "RKneeMed": "R.Knee.Medial",
            "RAnkleLat": "R.Ankle",
            "RAnkleMed": "R.Ankle.Medial",
            "RHeel": "R.Heel",
            "RToe": "R.Toe",
            "RShoulder": "R.Shoulder",
            "RElbowLat": "R.Elbow",
            "RWristLat": "R.Wrist",
            "HeadTop": "Top.Head",
            "HeadFront": "Front.Head",
            "HeadRear": "Rear.Head",
        },
    ),
    "plug_in_gait": (
        "btk/PiG_Calibration-FlatFoot-Full.c3d",
        {
            "RASIS": "RASI",
            "RPSIS": "RPSI",
            "RKneeLat": "RKNE",
            "RAnkleLat": "RANK",
            "RHeel": "RHEE",
            "RToe": "RTOE",
            "RShoulder": "RSHO",
            "RElbowLat": "RELB",
            "RWristFront": "RWRA",
            "RWristBack": "RWRB",
        },
    ),
    "fukuchi": (
        "fukuchi/RBDS001static.c3d",
        {
            "RASIS": "R.ASIS",
            "RPSIS": "R.PSIS",
            "RKneeLat": "R.Knee",
            "RKneeMed": "R.Knee.Medial",
            "RAnkleLat": "R.Ankle",
            "RAnkleMed": "R.Ankle.Medial",
            "RHeel": "R.Heel.Top",
            "RToe": "R.MT2",
        },
    ),
    "rajagopal_walk": (
        "opensim/rajagopal/static_walk_1.trc",
        {
            "RASIS": "R.ASIS",
            "RPSIS": "R.PSIS",
            "VSacral": "S2",
            "RKneeLat": "R.Knee",
            "RKneeMed": "R.MKnee",
            "RAnkleLat": "R.Ankle",
            "RAnkleMed": "R.MAnkle",
            "RHeel": "R.Heel",
            "RToe": "R.Toe",
            "RShoulder": "R.Shoulder",
            "RElbowLat": "R.Elbow",
            "RElbowMed": "R.MElbow",
            "RWristLat": "R.Wrist",
        },
    ),
    "rajagopal_run": (
        "opensim/rajagopal/static_run.trc",
        {
            "RASIS": "RASI",
            "RPSIS": "RPSI",
            "RKneeLat": "RLFC",
            "RKneeMed": "RMFC",
            "RAnkleLat": "RLMAL",
            "RAnkleMed": "RMMAL",
            "RHeel": "RCAL",
            "RToe": "RTOE",
            "RShoulder": "RACR",
            "RElbowLat": "RLEL",
            "RElbowMed": "RMEL",
            "RWristFront": "RFAradius",
            "RWristBack": "RFAulna",
        },
    ),
}
# where position cannot tell the right marker from its neighbours (docs/markers.md section 8):
# the true marker is then among the first three candidates
NEIGHBOURS = {
    ("plug_in_gait", "LWristBack"),  # PiG left forearm: predicted ulna 11 cm off, LFIN nearer
    ("rajagopal_run", "RShoulder"),  # Hamner: acromion between the anterior/posterior shoulder
    ("rajagopal_run", "LShoulder"),
}


def _mirror(kw: str, name: str) -> tuple[str, str] | None:
    if not kw.startswith("R"):
        return None
    return "L" + kw[1:], ("L." + name[2:] if name.startswith("R.") else "L" + name[1:])


def _needed(table: dict) -> dict:
    out = dict(table)
    for kw, name in table.items():
        m = _mirror(kw, name)
        if m is not None:
            out[m[0]] = m[1]
    return out


def _read_trc_rows(path):
    """Minimal TRC parse for the Rajagopal files (header values separated by repeated tabs),
    used only if the reader refuses them (the readers helper fixes that)."""
    lines = path.read_text().splitlines()
    names = [c for c in lines[3].split("\t")[2:] if c.strip()]
    rows = [r.split("\t") for r in lines[5:] if r.strip()]
    data = np.array([[float(x) if x.strip() else np.nan for x in r[2 : 2 + 3 * len(names)]] for r in rows])
    return names, data.reshape(len(rows), len(names), 3) / 1000.0  # mm


@pytest.fixture(scope="module")
def statics(shared_data):
    out = {}
    for key, (rel, table) in STATICS.items():
        path = shared_data / rel
        try:
            t = read_trial(path)
            names = list(t.names)
            mean, present = static_means(t)
        except UnreadableTrialError:
            names, pos = _read_trc_rows(path)
            ok = np.isfinite(pos).all(-1)
            mean = np.nan_to_num(np.nanmedian(pos, 0))
            present = ok.mean(0) >= 0.5
        out[key] = (names, mean, present, _needed(table))
    return out


@pytest.fixture(scope="module")
def body():
    return load_model("full_body")


@pytest.mark.parametrize("key", sorted(STATICS))
def test_statics_resolve_every_critical_keyword_by_name(statics, key):
    """Default vocabulary, no importVariables.txt: the needed names resolve as the sets define
    them, and the lower body (and upper body where the arms are marked) can be loaded."""
    vocab = default_vocabulary()
    names, _, present, needed = statics[key]
    kws = vocab.keywords_for(names)
    got = {kw: names[kws.index(kw)] for kw in needed if kw in kws}
    assert got == needed
    status = vocab.evaluate([k for k, p in zip(kws, present) if k and p])
    assert status["lower_body"].satisfied, status["lower_body"].missing
    if "RShoulder" in needed:
        assert status["upper_body"].satisfied, status["upper_body"].missing


@pytest.mark.parametrize("key", sorted(STATICS))
def test_hidden_names_top_candidate_is_right(statics, body, key):
    """Each needed keyword pair under random labels (two pairs per proposal, far apart in the
    table): whenever it is missing, its top candidate is the hidden marker and the proposal
    maps it (second candidate for the documented NEIGHBOURS)."""
    vocab = default_vocabulary()
    names, mean, present, needed = statics[key]
    rng = np.random.default_rng(7)
    right = [k for k in STATICS[key][1]]
    half = (len(right) + 1) // 2
    groups = [right[i::half] for i in range(half)]
    checked = 0
    for group in groups:
        hide = {}
        for kw in group:
            hide[kw] = needed[kw]
            m = _mirror(kw, needed[kw])
            if m is not None:
                hide[m[0]] = m[1]
        new = list(names)
        label = {}
        for kw, n in hide.items():
            i = names.index(n)
            new[i] = "".join(rng.choice(list(string.ascii_uppercase), 6))
            label[kw] = new[i]
        p = propose_mapping(new, mean, present, body, vocabulary=vocab)
        line = {x.marker: x.keyword for x in p.lines}
        for kw, lab in label.items():
            if kw not in p.missing:
                continue  # another named marker gives the term (e.g. S2 for the PSIS pair)
            ranked = [c.marker for c in p.candidates[kw]]
            checked += 1
            if (key, kw) in NEIGHBOURS:
                assert lab in ranked[:3], (kw, ranked[:3])
                continue
            assert ranked[0] == lab, (kw, [names[new.index(r)] for r in ranked[:3]])
            # the one-to-one proposal agrees, but among the four SIMM wrist keywords a lone
            # wrist marker may go to a sibling (same site; see docs/markers.md section 8)
            if "Wrist" not in kw:
                assert line[lab] == kw, (kw, line[lab])
    assert checked >= len(needed) - 4


def _random_lab_frame(points: np.ndarray, rng) -> np.ndarray:
    """Z-up lab, random heading, random offset."""
    th = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(th), np.sin(th)
    heading = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return points @ heading.T @ rotation_to_y_up("+z") + rng.uniform(-3, 3, 3)


def _same_place(model, kw_a: str, kw_b: str) -> bool:
    """Two keywords whose model markers coincide (R.Scapula.Top / R.Angulus Acromialis)."""
    a = [m for m in model.markers if m.keyword == kw_a]
    b = [m for m in model.markers if m.keyword == kw_b]
    return bool(a and b) and a[0].segment == b[0].segment and np.allclose(a[0].offset, b[0].offset)


@pytest.mark.parametrize("markers, n, floor", [("clinical", 3, 1.0), (None, 1, 0.98)])
def test_random_labels_are_mapped_by_position_alone(body, markers, n, floor):
    from pipeline.synth import make_subjects

    vocab = default_vocabulary()
    subj = make_subjects(body, n=n, seed=11, markers=markers)
    rng = np.random.default_rng(3)
    for s in range(n):
        idx = np.flatnonzero(subj.placed[s].numpy())
        pos = np.where(subj.static_mask[s].numpy()[..., None], subj.static[s].numpy(), np.nan)[:, idx]
        mean = np.nanmedian(pos, 0)
        labels = ["".join(rng.choice(list(string.ascii_uppercase + string.digits), 6)) for _ in idx]
        p = propose_mapping(
            labels, _random_lab_frame(mean, rng), np.isfinite(mean).all(1), body, vocabulary=vocab
        )
        assert p.registration.method == "position" and p.registration.up == "+z"
        truth = [body.markers[j].keyword for j in idx]
        got = [x.keyword for x in p.lines]
        crit = [(t, g) for t, g in zip(truth, got) if vocab.info(t).role in ("critical", "semi-critical")]
        assert all(t == g for t, g in crit), [c for c in crit if c[0] != c[1]]
        right = sum(t == g or (g is not None and _same_place(body, t, g)) for t, g in zip(truth, got))
        assert right / len(truth) >= floor, (right, len(truth))


def test_name_similarity_and_virtual_points():
    assert name_similarity("R.Toe.Nail", "RToe") > 0.6 > name_similarity("L.Toe.Nail", "RToe")
    assert name_similarity("R.Midfoot.Lat", "RAnkleLat") < 0.3  # qualifiers alone do not match
    assert name_similarity("XKCDQZ", "RKneeLat") < 0.2
    assert all(
        is_virtual(n) for n in ("R_HJC", "R.KneeJoint", "L.HeelGround", "MidASIS", "LSJC", "RHJC_study")
    )
    assert not any(is_virtual(n) for n in ("R.Heel", "R.Midfoot.Sup", "RTOE", "Q_HeadFront"))


# ------------------------------------------------------------ command line
def _unknown_session(tmp_path, shared_data):
    folder = tmp_path / "S01"
    folder.mkdir()
    renamed_trc(
        shared_data / "opensim/gait2392/subject01_static.trc", folder / "S01_static.trc", UNKNOWN_NAMES
    )
    return folder


def test_mocap_map_draft_is_accepted_in_one_edit(tmp_path, shared_data, capsys, body):
    from pipeline.io.batch import build_batch
    from pipeline.io.session import load_session
    from pipeline.static import process_static

    folder = _unknown_session(tmp_path, shared_data)
    r0 = process_static(build_batch([load_session(folder)]), body)
    assert not bool(r0.ok[0])
    assert main(["map", str(folder), "--write", "importVariables.txt"]) == 0
    out = capsys.readouterr().out
    assert "map R.Shoulder.Pad -> RShoulder" in out and "draft written" in out
    draft = (folder / "importVariables.txt").read_text()
    for name, kw in [("R.Toe.Nail", "RToe"), ("L.Toe.Nail", "LToe"), ("R.Shoulder.Pad", "RShoulder")]:
        assert f"{name}\tmarker\t{kw}\n" in draft
    # the one edit: keep the draft; the static now equals the one with the original names
    r1 = process_static(build_batch([load_session(folder)]), body)
    ref = tmp_path / "ref"
    ref.mkdir()
    (ref / "S01_static.trc").symlink_to(shared_data / "opensim/gait2392/subject01_static.trc")
    r2 = process_static(build_batch([load_session(ref)]), body)
    assert bool(r1.ok[0]) and np.array_equal(r1.scale.numpy(), r2.scale.numpy())
    # never overwrites without --force
    assert main(["map", str(folder), "--write", "importVariables.txt"]) == 1
    assert "not overwritten" in capsys.readouterr().err
    assert main(["map", str(folder), "--write", "importVariables.txt", "--force", "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)[0]
    assert rec["written"].endswith("importVariables.txt") and rec["registration"]["method"] == "names"
    assert {x["marker"]: x["source"] for x in rec["lines"]}["R.Toe.Nail"] == "mapping"


def test_mocap_map_on_a_trial_file(tmp_path, shared_data, capsys):
    folder = _unknown_session(tmp_path, shared_data)
    assert main(["map", str(folder / "S01_static.trc"), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)[0]
    proposed = {x["marker"]: x["keyword"] for x in rec["lines"] if x["source"] == "proposal"}
    assert proposed["L.Toe.Nail"] == "LToe" and proposed["L.Shoulder.Pad"] == "LShoulder"
    assert set(rec["unresolved"]) == {"head", "right_hand", "left_hand"}
    assert main(["map", str(tmp_path / "nope.trc")]) == 1


def test_proposal_for_a_trial_names_unresolved_components(shared_data):
    p = propose_for_trial(read_trial(shared_data / "fukuchi/RBDS001static.c3d"))
    assert p.proposed() == () or all(x.confidence >= 0.35 for x in p.proposed())
    assert p.components["lower_body"] and "upper_body" in p.unresolved
