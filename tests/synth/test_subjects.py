"""pipeline.synth in memory: determinism, shapes, truth consistency, statistics of the noise."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from pipeline.core.errors import MarkerSetError
from pipeline.core.vocabulary import default_vocabulary
from pipeline.model.kinematics import fk
from pipeline.synth import GaitOptions, ScaleOptions, SynthOptions, file_names, make_subjects, resolve_markers
from pipeline.synth.anthropometry import CV, H_REF
from pipeline.synth.gait import KEYFRAMES, floor_markers, periodic_spline, soft_min

SMALL = SynthOptions(static_frames=30, motion_frames=60, motions=2, gaps=2.0)


@pytest.fixture(scope="module")
def subj():
    return make_subjects(
        "full_body", 4, 11, options=SMALL, remove=[None, "no_medial_knee", "hands+no_sacral", "RKneeLat"]
    )


def _unit(v):
    return v / np.linalg.norm(v)


def test_shapes_and_names(subj):
    m = subj.model
    S, M, C, N, J, G = (
        4,
        len(m.markers),
        len(m.coordinates),
        len(m.segments),
        len(m.joints),
        len(m.scale_groups),
    )
    assert subj.names == ("S01", "S02", "S03", "S04")
    assert subj.static.shape == (S, 30, M, 3) and subj.static_mask.shape == (S, 30, M)
    assert subj.motion.shape == (S, 60, M, 3) and subj.motion_mask.shape == (S, 60, M)
    assert subj.q_static.shape == (S, 30, C) and subj.q_motion.shape == (S, 60, C)
    assert subj.scale.shape == (S, N, 3) and subj.group_scale.shape == (S, G, 3)
    assert subj.offsets.shape == (S, M, 3) and subj.placed.shape == (S, M)
    assert subj.active.shape == (S, C) and subj.q_reference.shape == (S, C)
    assert subj.joint_centers.shape == (S, J, 3)
    assert [t.name for t in subj.trials] == ["static", "walk01", "walk02"]
    assert [t.kind for t in subj.trials] == ["static", "motion", "motion"]
    for t in subj.trials:
        assert t.joint_centers.shape == (S, t.n_frames, J, 3)
        assert t.positions.dtype == torch.float64 and t.mask.dtype == torch.bool
    with pytest.raises(ValueError, match="no motion"):
        make_subjects("full_body", 1, 0, options=dataclasses.replace(SMALL, motions=0)).motion


def test_deterministic_and_independent_of_n(subj):
    again = make_subjects(
        "full_body", 4, 11, options=SMALL, remove=[None, "no_medial_knee", "hands+no_sacral", "RKneeLat"]
    )
    for a, b in zip(subj.trials, again.trials):
        for f in ("q", "clean", "positions", "mask", "joint_centers"):
            assert torch.equal(getattr(a, f), getattr(b, f))
        assert a.gaps == b.gaps
    assert torch.equal(subj.offsets, again.offsets) and torch.equal(subj.scale, again.scale)
    one = make_subjects("full_body", 1, 11, options=SMALL)
    assert torch.equal(one.trials[1].positions[0], subj.trials[1].positions[0])
    assert torch.equal(one.scale[0], subj.scale[0])
    other = make_subjects("full_body", 1, 12, options=SMALL)
    assert not torch.equal(other.scale[0], subj.scale[0])
    assert not torch.equal(subj.scale[0], subj.scale[1])


def test_fk_of_truth_reproduces_clean_markers_and_joint_centres(subj):
    m = subj.model
    child = [m.segment_index[j.child] for j in m.joints]
    for t in subj.trials:
        S, F, C = t.q.shape
        sc = subj.scale.repeat_interleave(F, 0)
        of = subj.offsets.repeat_interleave(F, 0)
        r = fk(m, t.q.reshape(S * F, C), sc, of)
        assert torch.allclose(r.markers.reshape(t.clean.shape), t.clean, atol=1e-12, rtol=0)
        assert torch.allclose(
            r.positions[:, child].reshape(t.joint_centers.shape), t.joint_centers, atol=1e-12, rtol=0
        )
    r = fk(m, subj.q_reference, subj.scale, subj.offsets)
    assert torch.allclose(r.positions[:, child], subj.joint_centers, atol=1e-12, rtol=0)


def test_measurement_noise_dropouts_gaps_and_removed_markers(subj):
    o = SMALL
    d, missing = [], []
    for t in subj.trials:
        assert torch.all(t.positions[~t.mask] == 0)
        assert not torch.any(t.mask & ~subj.placed.unsqueeze(1))  # removed = never seen
        d.append((t.positions - t.clean)[t.mask].flatten())
        in_gap = torch.zeros_like(t.mask)
        for s, gaps in enumerate(t.gaps):
            for mk, start, length in gaps:
                assert length >= 1 and start + length <= t.n_frames
                assert not t.mask[s, start : start + length, mk].any()
                in_gap[s, start : start + length, mk] = True
        assert sum(len(g) for g in t.gaps) > 0
        free = subj.placed.unsqueeze(1).expand_as(t.mask) & ~in_gap
        missing.append((~t.mask[free]).double())
    d = torch.cat(d)
    n = d.numel()
    # sample SD of n Gaussian values: relative standard error 1/sqrt(2n); 6 SE
    assert abs(float(d.std()) / (o.noise_mm * 1e-3) - 1) < 6 / math.sqrt(2 * n)
    assert abs(float(d.mean())) < 6 * o.noise_mm * 1e-3 / math.sqrt(n)
    k = torch.cat(missing)  # outside gaps: Bernoulli(dropout)
    assert abs(float(k.mean()) - o.dropout) < 6 * math.sqrt(o.dropout * (1 - o.dropout) / k.numel())
    m = subj.model
    v = default_vocabulary()
    kw = [mk.keyword for mk in m.markers]
    assert not subj.placed[1, kw.index("RKneeMed")] and not subj.placed[1, kw.index("LKneeMed")]
    assert subj.placed[1].sum() == len(m.markers) - 2
    assert not subj.placed[2, kw.index("VSacral")] and not subj.placed[2, kw.index("RHand")]
    assert subj.placed[3].sum() == len(m.markers) - 1 and v.keyword("R.Knee") == "RKneeLat"


def test_scale_factors(subj):
    m = subj.model
    gi = {g.name: k for k, g in enumerate(m.scale_groups)}
    H = subj.stature
    assert torch.all((H >= 1.50) & (H <= 1.95))
    for s in range(4):
        for k, seg in enumerate(m.segments):
            want = (
                subj.group_scale[s, gi[seg.scale_group]]
                if seg.scale_group
                else torch.ones(3, dtype=torch.float64)
            )
            assert torch.equal(subj.scale[s, k], want)
        for g, k in gi.items():
            f = subj.group_scale[s, k]
            base = g[2:] if g[:2] in ("R_", "L_") else g
            # (1 + e)(1 +- a): |e| <= 2.5 CV, |a| <= 2.5 x 1 %
            lim = (1 + 2.5 * CV[base]) * (1 + 2.5 * 0.01)
            assert torch.all(f / (H[s] / H_REF) <= lim) and torch.all(f / (H[s] / H_REF) >= 1 / lim)
            if g == "TORSO":
                assert f[0] == f[2] and f[0] != f[1]
            else:
                assert f[0] == f[1] == f[2]  # limbs and the pelvis: uniform by default
    xyz = make_subjects(
        "full_body", 2, 11, options=dataclasses.replace(SMALL, motions=0, scale=ScaleOptions(pelvis_xyz=True))
    )
    p = xyz.group_scale[:, gi["PELVIS"]]
    assert torch.all(p[:, 0] != p[:, 1]) and torch.all(p[:, 1] != p[:, 2])
    assert torch.all(subj.mass / subj.stature**2 >= 18.5 - 1e-9)
    assert torch.all(subj.mass / subj.stature**2 <= 32 + 1e-9)


def test_marker_offsets_placement_noise(subj):
    m = subj.model
    base = torch.tensor([mk.offset for mk in m.markers], dtype=torch.float64)
    seg = torch.tensor([m.segment_index[mk.segment] for mk in m.markers])
    fixed = torch.tensor([mk.fixed for mk in m.markers])
    scaled = base * subj.scale[:, seg]
    assert torch.equal(subj.offsets[:, fixed], scaled[:, fixed])  # fixed markers: model offsets
    d = (subj.offsets - scaled)[:, ~fixed].flatten()
    n = d.numel()
    assert abs(float(d.std()) / (SMALL.placement_mm * 1e-3) - 1) < 6 / math.sqrt(2 * n)


def test_joint_centre_rules_hold_on_the_truth_without_placement_noise():
    """Bell (spec 5.1), knee/ankle midpoints: exact for a uniform pelvis, broken by pelvis_xyz."""
    o = dataclasses.replace(SMALL, placement_mm=0.0, motions=0)
    for opts, exact in ((o, True), (dataclasses.replace(o, scale=ScaleOptions(pelvis_xyz=True)), False)):
        sj = make_subjects("full_body", 3, 5, options=opts)
        m = sj.model
        mi, ji = m.marker_index, m.joint_index
        x = fk(m, sj.q_reference, sj.scale, sj.offsets).markers.numpy()
        for s in range(3):
            ra, la, sac = x[s, mi["R.ASIS"]], x[s, mi["L.ASIS"]], x[s, mi["V.Sacral"]]
            O, W = (ra + la) / 2, np.linalg.norm(ra - la)
            post, inf = _unit(sac - O), _unit(np.cross(ra - la, sac - O))
            for side, asis in (("r", ra), ("l", la)):
                hjc = O + W * (0.32 * _unit(asis - O) + 0.34 * inf + 0.22 * post)
                err = np.linalg.norm(hjc - sj.joint_centers[s, ji[f"hip_{side}"]].numpy())
                assert (err < 1e-9) if exact else (err > 1e-4)
            for joint, lat, med in (
                ("knee_r", "R.Knee", "R.Knee.Medial"),
                ("ankle_l", "L.Ankle", "L.Ankle.Medial"),
            ):
                mid = (x[s, mi[lat]] + x[s, mi[med]]) / 2
                assert np.linalg.norm(mid - sj.joint_centers[s, ji[joint]].numpy()) < 1e-9


def test_active_coordinates_follow_requires(subj):
    m = subj.model
    names = [c.name for c in m.coordinates]
    locked = torch.tensor([c.locked for c in m.coordinates])
    assert torch.equal(subj.active[0], ~locked)  # every marker worn
    fingers = [i for i, c in enumerate(m.coordinates) if c.requires]
    assert not subj.active[2, fingers].any()  # hands removed
    assert subj.active[2, names.index("wrist_flexion_r")]  # no `requires`: stays active
    one = make_subjects(
        "full_body", 1, 0, options=dataclasses.replace(SMALL, motions=0), remove="R.Finger2.M3"
    )
    act = dict(zip(names, one.active[0].tolist()))
    assert act["pip2_flexion_r"] and not act["dip2_flexion_r"]  # dip needs RF2M2 & RF2M3


def test_periodic_spline():
    knots = np.array([0.0, 0.12, 0.3, 0.52, 0.62, 0.75, 0.87])
    vals = np.array([30.0, 28, 12, -9, 2, 22, 33])
    assert np.allclose(periodic_spline(knots, vals, knots), vals, atol=1e-12)
    assert np.allclose(periodic_spline(knots, vals, knots + 3.0), vals, atol=1e-9)
    eps = 1e-6
    for x in (0.0, 0.3):  # value, slope and curvature continuous at the wrap and at a knot
        f = lambda u: periodic_spline(knots, vals, np.array([u]))[0]  # noqa: E731
        left = [(f(x - k * eps)) for k in range(3)]
        right = [(f(x + k * eps)) for k in range(3)]
        assert abs(left[0] - right[0]) < 1e-9
        assert abs((left[0] - left[1]) - (right[1] - right[0])) < 1e-9
        assert abs((left[0] - 2 * left[1] + left[2]) - (right[2] - 2 * right[1] + right[0])) < 1e-9


def test_gait_curves_match_published_ranges_timing_and_symmetry():
    """Sagittal peaks as in Winter (2009) / Perry & Burnfield (2010); left = right + half a stride."""
    # 110 steps/min at 110 Hz: one stride = 120 frames, half a stride = 60 frames
    g = GaitOptions(speed_cv=0.0, cadence_cv=0.0, trial_cv=0.0, amplitude_cv=0.0, offset_deg=0.0)
    o = SynthOptions(
        rate=110.0, static_frames=2, motion_frames=240, motions=1, gait=g, scale=ScaleOptions(cv_scale=0.0)
    )
    sj = make_subjects("full_body", 1, 3, options=o)
    m = sj.model
    q = sj.q_motion[0].numpy()
    ix = m.coordinate_index
    deg = lambda n: np.degrees(q[:120, ix[n]])  # noqa: E731
    phase0 = sj.motions[0].info[0]["start_phase"]
    pct = lambda i: (100 * (phase0 + i / 120)) % 100  # noqa: E731
    knee, hip, ankle = deg("knee_flexion_r"), deg("hip_flexion_r"), deg("ankle_angle_r")
    assert 55 <= knee.max() <= 70 and 65 <= pct(knee.argmax()) <= 80  # swing peak ~60-65 deg at ~73 %
    assert 35 <= hip.max() - hip.min() <= 50  # ~40 deg flexion-extension
    assert -25 <= ankle.min() <= -10 and 55 <= pct(ankle.argmin()) <= 70  # plantarflexion at toe-off
    for base in ("hip_flexion", "knee_flexion", "ankle_angle", "shoulder_flexion", "elbow_flexion"):
        r, left = q[:, ix[base + "_r"]], q[:, ix[base + "_l"]]
        assert np.allclose(left[:180], r[60:240], atol=1e-12)
    # arm swing in antiphase with the ipsilateral hip
    assert np.corrcoef(q[:, ix["shoulder_flexion_r"]], q[:, ix["hip_flexion_r"]])[0, 1] < -0.8
    # progression along +X at the set speed over whole strides (the fluctuation is periodic)
    tx = q[:, ix["pelvis_tx"]]
    assert abs((tx[120] - tx[0]) / (120 / 110.0) - g.speed) < 1e-12
    for c, col in zip(m.coordinates, q.T):
        if c.clamped:
            assert c.range[0] <= col.min() and col.max() <= c.range[1], c.name


def test_floor_rule_and_static_pose(subj):
    m = subj.model
    fm = floor_markers(m)
    assert sorted(m.markers[i].keyword for i in fm) == ["LHeel", "LToe", "RHeel", "RToe"]
    for t in subj.trials:
        h = soft_min(t.clean[:, :, fm, 1].numpy())  # (S, F)
        assert np.allclose(h, h[:, :1], atol=1e-12)  # constant per subject
    ix = m.coordinate_index
    default = torch.tensor([c.default for c in m.coordinates], dtype=torch.float64)
    pelvis = [
        ix[n]
        for n in ("pelvis_tx", "pelvis_ty", "pelvis_tz", "pelvis_tilt", "pelvis_list", "pelvis_rotation")
    ]
    rest = [i for i in range(len(m.coordinates)) if i not in pelvis]
    qs = subj.q_static
    assert torch.equal(qs[:, :, rest], default[rest].expand(4, qs.shape[1], -1))  # T-pose
    dq = qs - subj.q_reference.unsqueeze(1)
    assert dq[..., [ix["pelvis_tx"], ix["pelvis_tz"]]].abs().max() <= 0.003
    assert dq[..., [ix["pelvis_tilt"], ix["pelvis_list"], ix["pelvis_rotation"]]].abs().max() <= math.radians(
        0.5
    )
    assert subj.q_reference[:, ix["pelvis_rotation"]].abs().max() <= math.radians(15)


def test_keyframes_are_within_the_coordinate_ranges():
    from pipeline.model.loaders import load_model

    m = load_model("full_body")
    for base, kf in KEYFRAMES.items():
        names = [n for n in (base, base + "_r", base + "_l") if n in m.coordinate_index]
        assert names, base
        for n in names:
            lo, hi = (math.degrees(v) for v in m.coordinate(n).range)
            assert all(lo < v < hi for _, v in kf), n
            assert all(0 <= p < 100 for p, _ in kf) and [p for p, _ in kf] == sorted({p for p, _ in kf})


def test_naming_styles_resolve_to_the_marker_keywords(tmp_path):
    from pipeline.core.vocabulary import normalize_name
    from pipeline.io.import_variables import read_import_variables
    from pipeline.model.loaders import load_model
    from pipeline.synth.naming import import_variables_text

    m = load_model("full_body")
    v = default_vocabulary()
    kws = [mk.keyword for mk in m.markers]
    short = file_names(m, "short")
    assert short[m.marker_index["R.ASIS"]] == "RASI" and short[m.marker_index["V.Sacral"]] == "SACR"
    for style in ("model", "short", "keyword"):
        names = file_names(m, style)
        assert len({normalize_name(n) for n in names}) == len(names)
        assert list(v.keywords_for(names)) == kws
    lab = file_names(m, "lab")
    assert all(k is None for k in v.keywords_for(lab)) and any(" " in n for n in lab)
    p = tmp_path / "importVariables.txt"
    p.write_text(import_variables_text(lab, kws, "X"), encoding="utf-8")
    iv = read_import_variables(p, vocabulary=v)
    assert list(v.with_mappings(iv).keywords_for(lab)) == kws and not iv.warnings
    with pytest.raises(ValueError, match="naming style"):
        file_names(m, "fancy")


def test_marker_specs():
    from pipeline.model.loaders import load_model

    m = load_model("full_body")
    v = default_vocabulary()
    clin = {m.markers[i].keyword for i in resolve_markers(m, "clinical")}
    # the Plug-in-Gait KAD (a static-only device, an alternative to the lateral knee marker)
    # is in the lower-body terms but on no model
    kad = {f"{s}{k}" for s in "RL" for k in ("KAX", "KD1", "KD2")}
    for comp in ("pelvis", "lower_body", "upper_body", "head"):
        req = v.requirement(comp)
        for term in req.critical + req.semi_critical:
            for kw in term.replace("(", " ").replace(")", " ").replace("|", " ").replace("&", " ").split():
                assert kw in clin or kw in kad, (comp, kw)
    assert not any(m.markers[i].component.endswith("hand") for i in resolve_markers(m, "clinical"))
    hand = resolve_markers(m, "right_hand")
    assert len(hand) == 16 and all(m.markers[i].component == "right_hand" for i in hand)
    assert resolve_markers(m, "no_medial_knee") == sorted(
        m.marker_index[n] for n in ("R.Knee.Medial", "L.Knee.Medial")
    )
    assert resolve_markers(m, "RKneeLat+L.Knee") == sorted(
        [m.marker_index["R.Knee"], m.marker_index["L.Knee"]]
    )
    assert resolve_markers(m, None, default_all=False) == []
    with pytest.raises(MarkerSetError, match="no marker preset"):
        resolve_markers(m, "clinical+R.Nose")
    with pytest.raises(ValueError, match="one per subject"):
        make_subjects("full_body", 2, 0, options=SMALL, remove=["VSacral"])


def test_option_validation():
    for bad in (
        dict(rate=0.0),
        dict(static_frames=0),
        dict(dropout=1.0),
        dict(noise_mm=-1.0),
        dict(gap_frames=(5, 2)),
    ):
        with pytest.raises(ValueError):
            SynthOptions(**bad)
    with pytest.raises(ValueError, match="adult range"):
        ScaleOptions(stature_range=(1.9, 1.5))
    with pytest.raises(ValueError):
        GaitOptions(speed=0.0)
    with pytest.raises(ValueError, match="n must be"):
        make_subjects("full_body", 0, 0)


def test_true_events_follow_the_design_phases():
    from pipeline.synth.gait import EVENT_PHASES, true_events

    info = {"cadence": 120.0, "start_phase": 0.25}  # one stride per second, starting at 25 %
    ev = true_events(info, 301, 100.0)  # 0 .. 3 s
    by = {}
    for e in ev:
        by.setdefault((e["side"], e["kind"]), []).append(e["time"])
        assert e["frame"] == round(e["time"] * 100) + 1
    for key, p in EVENT_PHASES.items():
        first = (p - 0.25) % 1.0
        assert np.allclose(by[key], first + np.arange(len(by[key]))), key
        assert by[key][-1] <= 3.0 < by[key][-1] + 1.0
    assert [e["time"] for e in ev] == sorted(e["time"] for e in ev)
