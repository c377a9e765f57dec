"""Markers the model does not know, attached from the static trial (pipeline/static/attach.py).

Synthetic subjects (known truth) wear technical clusters on thighs and shanks, as CAST /
IOR / sports labs do; the anatomical knee and ankle markers are on for the static only.
The pipeline's model (full_body) knows none of the cluster markers: they must be attached
to the right segments with the right offsets and then observe the legs in IK.  Planted
faults: a marker that slides against every segment, one far from the body, one at a joint.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline import load_model
from pipeline.core.vocabulary import default_vocabulary
from pipeline.ik.session import solve_motions
from pipeline.io.batch import build_batch
from pipeline.io.personal import Personal
from pipeline.io.session import LoadedSession, Session
from pipeline.io.trial import Trial
from pipeline.model.spec import Marker
from pipeline.static import StaticOptions, process_static
from pipeline.static.attach import bone_distances, name_part, segment_spread
from pipeline.synth.subjects import SynthOptions, make_subjects

# three markers per cluster, in the segment frame of the unscaled model (y along the bone,
# +z lateral on the right; the left side mirrors z)
CLUSTERS = {
    "TH": ("femur", [(0.04, -0.20, 0.085), (-0.03, -0.24, 0.09), (0.01, -0.29, 0.095)]),
    "SH": ("tibia", [(0.04, -0.15, 0.06), (-0.02, -0.19, 0.065), (0.02, -0.24, 0.06)]),
}
# static-only anatomical markers of a cluster protocol
STATIC_ONLY = {"R.Knee", "L.Knee", "R.Knee.Medial", "L.Knee.Medial", "R.Ankle", "L.Ankle"}
STATIC_ONLY |= {"R.Ankle.Medial", "L.Ankle.Medial", "R.Thigh", "L.Thigh", "R.Shank", "L.Shank"}
STATIC_ONLY |= {"RTHI", "LTHI", "RTIB", "LTIB"}
STATIC_ONLY |= {f"{s}.{p}.{q}" for s in "RL" for p in ("Thigh", "Shank") for q in ("Upper", "Front", "Rear")}


def cluster_model():
    """full_body plus the cluster markers (the truth the subjects are generated from)."""
    base = load_model("full_body")
    extra = []
    for side, sign in (("R", 1.0), ("L", -1.0)):
        for tag, (seg, offs) in CLUSTERS.items():
            for i, (x, y, z) in enumerate(offs, 1):
                extra.append(Marker(f"{side}.{tag}{i}", f"{seg}_{side.lower()}", (x, y, sign * z)))
    return base, dataclasses.replace(base, markers=base.markers + tuple(extra))


def _trial(path, names, xyz, rate=100.0) -> Trial:
    voc = default_vocabulary()
    return Trial(
        path=Path(path),
        format="trc",
        names=tuple(names),
        keywords=voc.keywords_for(names),
        positions=xyz,
        rate=rate,
    )


def sessions(subjects, model, *, motion_drop=STATIC_ONLY, extra=None, rename=None):
    """LoadedSessions of the synthetic subjects: every marker in the static, the clusters
    (not the anatomical leg markers) in the motions.  ``extra(s, kind, t) -> {name: (F, 3)}``
    adds markers; ``rename[s]`` renames markers of subject s."""
    names = [m.name for m in model.markers]
    voc = default_vocabulary()
    out = []
    for s in range(subjects.n_subjects):
        sub = subjects.names[s]
        folder = Path(f"/synthetic/{sub}")
        trials = []
        for t, tr in enumerate(subjects.trials):
            keep = [i for i, n in enumerate(names) if tr.kind == "static" or n not in motion_drop]
            xyz = tr.nan_positions(s)[:, keep]
            nm = [names[i] for i in keep]
            if extra is not None:
                for n, p in extra(s, tr.kind, t).items():
                    nm.append(n)
                    xyz = np.concatenate([xyz, p[:, None]], 1)
            if rename is not None and rename[s]:
                nm = [rename[s].get(n, n) for n in nm]
            trials.append(_trial(folder / f"{sub}_{tr.name}.trc", nm, np.ascontiguousarray(xyz)))
        sess = Session(folder, sub, trials[0].path, tuple(t.path for t in trials[1:]))
        out.append(LoadedSession(sess, voc, trials[0], tuple(trials[1:]), Personal()))
    return out


@pytest.fixture(scope="module")
def synth():
    base, truth = cluster_model()
    opts = SynthOptions(static_frames=40, motion_frames=120, motions=1, dropout=0.0, gaps=0.0)
    return base, truth, make_subjects(truth, n=2, seed=3, options=opts)


def _knee_error(result, subjects, model, s=0):
    n = int(result.frames[s])
    q = result.coordinates[s, :n]
    truth = subjects.motions[0].q[s, :n]
    out = {}
    for c in ("knee_flexion_r", "knee_flexion_l", "hip_flexion_r", "ankle_angle_l"):
        i = model.coordinate_index[c]
        out[c] = float(torch.rad2deg((q[:, i] - truth[:, i]).abs()).max())
    return out


def test_clusters_are_attached_to_their_segments(synth):
    base, truth, subj = synth
    batch = build_batch(sessions(subj, truth))
    r = process_static(batch, base)
    assert bool(r.ok.all()), r.errors
    for s in range(2):
        recs = {a.name: a for a in r.attachments[s]}
        for side in "RL":
            for tag, (seg, offs) in CLUSTERS.items():
                for i in range(1, len(offs) + 1):
                    a = recs[f"{side}.{tag}{i}"]
                    assert a.segment == f"{seg}_{side.lower()}", a
                    assert "rigidity" in a.how and a.rigidity < 0.002 and a.confidence > 0.5, a
        # the measured offsets are the true ones (placement noise included) up to the static
        # fit's pose error (a few degrees of axial rotation move a lateral cluster by millimetres)
        mk = r.markers(s).set_index("name")
        for side in "RL":
            for tag in CLUSTERS:
                for i in (1, 2, 3):
                    n = f"{side}.{tag}{i}"
                    assert bool(mk.loc[n, "attached"]) and bool(mk.loc[n, "personalised"])
                    got = mk.loc[n, ["offset_x", "offset_y", "offset_z"]].to_numpy(float)
                    want = subj.offsets[s, truth.marker_index[n]].numpy()
                    assert np.linalg.norm(got - want) < 0.01, (n, got, want)
        rep = r.report(s)
        assert {a["name"] for a in rep["attached_markers"]} >= {"R.TH1", "L.SH3"}
        assert rep["unattached_markers"] == []
    # the IK weight: [static] attached_weight x the mean weight of the segment's markers
    assert {r.model.marker(n).weight for n in ("R.TH1", "L.SH2")} == {2.0}  # full_body legs: 2
    r3 = process_static(batch, base, options=StaticOptions(attached_weight=0.5))
    assert r3.model.marker("R.TH1").weight == 1.0


def test_attached_clusters_observe_the_legs_in_ik(synth):
    base, truth, subj = synth
    batch = build_batch(sessions(subj, truth))
    with_att = process_static(batch, base)
    without = process_static(batch, base, options=StaticOptions(attach_markers=False))
    assert len(without.model.markers) == len(base.markers) and without.attachments == ((), ())
    r1 = solve_motions(with_att, batch)[0]
    r0 = solve_motions(without, batch)[0]
    e1, e0 = _knee_error(r1, subj, base), _knee_error(r0, subj, base)
    # with the clusters the legs follow the truth (noise 0.5 mm, placement 3 mm)
    assert max(e1.values()) < 3.0, e1
    # without them thighs and shanks are unobserved: knee flexion is far off
    assert e0["knee_flexion_r"] > 3 * e1["knee_flexion_r"] + 5.0, (e0, e1)
    rms = float(torch.nanmean(r1.rms[0, : int(r1.frames[0])]))
    assert rms < 0.004


def test_planted_faults_are_not_attached(synth):
    """A marker sliding along the thigh in the motion (a loose or re-stuck marker), a
    reference marker on the floor 1.2 m away, a virtual point at the knee in the static only."""
    base, truth, subj = synth
    cm_truth = truth.marker_index
    rng = np.random.default_rng(5)

    def extra(s, kind, t):
        tr = subj.trials[t]
        th = tr.clean[s, :, cm_truth["R.TH2"]].numpy()
        knee = 0.5 * (tr.clean[s, :, cm_truth["R.Knee"]] + tr.clean[s, :, cm_truth["R.Knee.Medial"]]).numpy()
        F = th.shape[0]
        if kind == "static":
            slide = np.zeros((F, 3))
        else:  # drifts 8 cm along and around the thigh over the trial
            walk = np.cumsum(rng.normal(0, 0.004, (F, 3)), 0)
            slide = 0.08 * walk / max(1e-9, np.abs(walk).max())
        floor = np.tile(th.mean(0) * [1, 0, 1] + [1.2, 0.0, 0.0], (F, 1))
        out = {"LOOSE": th + [0.0, 0.02, 0.02] + slide, "FLOOR": floor}
        if kind == "static":
            out["KJC"] = knee
        return out

    batch = build_batch(sessions(subj, truth, extra=extra))
    r = process_static(batch, base)
    recs = {a.name: a for a in r.attachments[0]}
    assert not recs["LOOSE"].attached and "moves against" in recs["LOOSE"].reason, recs["LOOSE"]
    assert not recs["FLOOR"].attached and "attach_max_distance" in recs["FLOOR"].reason
    assert not recs["KJC"].attached and "ambiguous" in recs["KJC"].reason
    assert not recs["KJC"].in_motion
    warned = [w for w in r.warnings[0] if "not attached" in w]
    assert any("'LOOSE'" in w for w in warned) and any("'FLOOR'" in w for w in warned)
    assert not any("'KJC'" in w for w in warned)  # static only: listed, not warned
    names = set(r.markers(0)["name"])
    assert {"LOOSE", "FLOOR", "KJC"}.isdisjoint(names) and "R.TH2" in names
    unatt = {a["name"]: a["reason"] for a in r.report(0)["unattached_markers"]}
    assert set(unatt) == {"LOOSE", "FLOOR", "KJC"}


def test_subjects_of_one_batch_carry_their_own_markers(synth, tmp_path):
    """Subject 2 calls its right thigh cluster M1-M3 and its right shank cluster R.TH1-3:
    one name on two segments in one batch.  Each subject's outputs hold its own markers
    under its own names, equal to what it gets alone."""
    base, truth, subj = synth
    ren = {f"R.TH{i}": f"M{i}" for i in (1, 2, 3)} | {f"R.SH{i}": f"R.TH{i}" for i in (1, 2, 3)}
    loaded = sessions(subj, truth, rename=[None, ren])
    both = process_static(build_batch(loaded), base)
    alone = process_static(build_batch([loaded[1]]), base)
    seg = {a.name: a.segment for a in both.attachments[1] if a.attached}
    assert seg["M1"] == "femur_r" and seg["R.TH1"] == "tibia_r"
    assert {a.name: a.segment for a in both.attachments[0]}["R.TH1"] == "femur_r"
    # the union model holds R.TH1 twice (two segments), made unique
    assert "R.TH1 (tibia_r)" in both.model.marker_index
    m_both, m_alone = both.markers(1), alone.markers(0)
    assert m_both["name"].tolist() == m_alone["name"].tolist()
    np.testing.assert_allclose(
        m_both[["offset_x", "offset_y", "offset_z"]].to_numpy(float),
        m_alone[["offset_x", "offset_y", "offset_z"]].to_numpy(float),
        atol=1e-9,
    )
    assert "M1" not in set(both.markers(0)["name"])
    # the scaled model of subject 2 has its markers under its names, on their segments
    sm = both.scaled_model(1)
    assert sm.marker("R.TH1").segment == "tibia_r" and sm.marker("M2").segment == "femur_r"
    assert "R.TH1 (tibia_r)" not in sm.marker_index
    # IK pairs each subject's columns: subject 2's right knee follows the truth too
    batch = build_batch(loaded)
    res = solve_motions(both, batch)[0]
    assert _knee_error(res, subj, base, s=1)["knee_flexion_r"] < 3.0
    # outputs written per subject: marker errors only over the subject's own markers
    from pipeline.report.subject_files import write_subject_outputs

    write_subject_outputs(both, [res], batch, 1, tmp_path / "s2", name="S02")
    cols = (tmp_path / "s2" / "S02_walk01_marker_errors.csv").read_text().splitlines()[0].split(",")
    assert "M1" in cols and "R.TH1" in cols and "R.TH1 (tibia_r)" not in cols
    text = (tmp_path / "s2" / "static_report.txt").read_text()
    assert "attached: M1 -> femur_r" in text and "attached: R.TH1 -> tibia_r" in text
    osim = (tmp_path / "s2" / "S02_scaled.osim").read_text()
    assert '<Marker name="M1">' in osim


def test_bone_distance_geometry():
    a = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    b = torch.tensor([[0.0, -0.4, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)  # a line and a point
    seg = torch.tensor([1, 2])
    p = torch.tensor([[0.1, -0.2, 0.0], [0.0, 0.3, 0.0], [0.0, -0.7, 0.05]], dtype=torch.float64)
    d = bone_distances(p, a, b, seg, 3)
    assert math.isinf(float(d[0, 0]))
    np.testing.assert_allclose(d[:, 1].numpy(), [0.1, 0.3, math.hypot(0.3, 0.05)], atol=1e-12)
    np.testing.assert_allclose(d[:, 2].numpy(), p.norm(dim=-1).numpy(), atol=1e-12)


def test_segment_spread_is_robust_and_needs_frames():
    F = 200
    t = torch.linspace(0, 2 * math.pi, F, dtype=torch.float64)
    ref = torch.zeros(F, 3, 3, dtype=torch.float64)
    ref[:, 1, 0] = 0.1
    ref[:, 2, 1] = 0.1
    x = torch.zeros(F, 3, dtype=torch.float64)
    x[:, 2] = 0.05  # rigid
    v = torch.ones(F, dtype=torch.bool)
    V = torch.ones(F, 3, dtype=torch.bool)
    assert segment_spread(ref, V, x, v) < 1e-12
    moving = x.clone()
    moving[:, 2] = 0.05 + 0.05 * torch.sin(t)  # slides 5 cm to and from the references
    assert segment_spread(ref, V, moving, v) > 0.02
    # one reference mislabelled (swapped with a far marker in every frame) does not count
    bad = ref.clone()
    bad[:, 2] = torch.tensor([0.4, 0.0, 0.0]) + 0.1 * torch.stack([torch.sin(t), torch.cos(t), 0 * t], 1)
    assert segment_spread(bad, V, x, v) < 1e-12
    few = torch.zeros(F, dtype=torch.bool)
    few[:5] = True
    assert math.isnan(segment_spread(ref, V, x, few))


@pytest.mark.parametrize(
    "name, part",
    [
        ("R.TH1", "thigh"),
        ("LTH2", "thigh"),
        ("L.Thigh.Top.Lateral", "thigh"),
        ("RTB1", "shank"),
        ("R.SH4", "shank"),
        ("L.Shank.Bottom.Medial", "shank"),
        ("R.Heel.Lateral", "foot"),
        ("RUA2", "upper_arm"),
        ("LFAsuperior", "forearm"),
        ("R.Iliac.Crest", "pelvis"),
        ("XYZ7", None),
    ],
)
def test_name_hints(name, part):
    assert name_part(name) == part
