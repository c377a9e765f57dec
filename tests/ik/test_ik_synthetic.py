"""solve_ik on synthetic full-body trials with the true scale and offsets (issue 4).

Noise-free: every free coordinate recovered (the locked ``mtp_angle_*`` are not
solved: no standard marker observes the toes).  5 mm noise + 20 % dropouts, plus
frames where all markers of a segment (group) are missing: every coordinate that
moves no observed marker and every one the markers fix only jointly with others
is flagged in ``IKResult.unobservable``; the error of each other coordinate must
be what the noise implies.  Linearising the weighted least-squares problem at
the truth, ``e = (J^T W J)^+ J^T W n`` with
``n ~ N(0, sigma^2 I)``, so ``Cov(e) = sigma^2 A^+ (J^T W^2 J) A^+``, ``A = J^T W J``
(the sandwich form: IK's weights are not the inverse noise variances, so this
is the estimator's covariance, above the Cramer-Rao bound).  Asserted:

* every (frame, coordinate) error ``|e| <= k sigma_c`` with the Bonferroni
  quantile ``k = Phi^-1(1 - alpha / 2N)`` for N tests, family-wise alpha = 1e-3;
* the squared Mahalanobis errors of all frames sum to a chi-square value
  inside its two-sided 1e-3 interval (Wilson-Hilferty), i.e. IK is as
  accurate as the noise allows -- not worse, and not suspiciously better.

Linear regime.  The bound is checked on coordinates with ``sigma_c < 0.1 rad``
(the first neglected term is ~sigma/2 relative) that are not coupled to one
outside it: the error a nonlinear coordinate ``n`` passes on to ``c`` is about
``rho_cn sigma_c`` per ``sigma_n`` of nonlinear departure, so ``|rho_cn| > 0.2``
excludes ``c`` (e.g. elbow flexion when a frame keeps a single radius marker
and the pronation sigma reaches 20 deg).  For the same reason the bound is
checked on the body marker set (every marker but the 32 hand markers): with
5 mm noise on markers 1-10 cm from the finger and wrist joints the fingers have
sigma of 20-70 deg and correlations up to 0.9 reach into wrist and arm.  The
hands take part in the flag test.
"""

from __future__ import annotations

import dataclasses
import math
from statistics import NormalDist

import pytest
import torch

from pipeline.ik import solve_ik
from pipeline.model.kinematics import marker_jacobian
from pipeline.synth import SynthOptions, make_subjects

F64 = torch.float64
BASE = SynthOptions(static_frames=30, motion_frames=120, motions=1, gaps=0.0)
STEP = 10  # every 10th frame of 1.2 s: the whole gait cycle in 12 frames
ALPHA = 1e-3
LINEAR_SIGMA = 0.1  # rad
MAX_RHO = 0.2  # correlation with a nonlinear coordinate that still leaves c linear


def _structurally_unobservable(model, observed: torch.Tensor) -> torch.Tensor:
    """``(B, C)``: free coordinates that move no observed marker, from the model tree alone.

    Independent of the solver: a coordinate moves the markers on the subtree below
    every joint one of whose steps it drives.
    """
    parent = {j.child: j.parent for j in model.joints}

    def below(seg: str, top: str) -> bool:
        while seg is not None:
            if seg == top:
                return True
            seg = parent.get(seg)
        return False

    out = torch.zeros(observed.shape[0], len(model.coordinates), dtype=torch.bool)
    for c, coord in enumerate(model.coordinates):
        if coord.locked:
            continue
        tops = [j.child for j in model.joints if any(t.coordinate == coord.name for t in j.transforms)]
        moves = torch.tensor([any(below(mk.segment, t) for t in tops) for mk in model.markers])
        out[:, c] = ~(observed & moves).any(-1)
    return out


@pytest.fixture(scope="module")
def clean_subjects():
    o = dataclasses.replace(BASE, noise_mm=0.0, dropout=0.0)
    return make_subjects("full_body", 2, 2026, options=o)


def test_noise_free_coordinates_recovered(clean_subjects):
    sj = clean_subjects
    st, mo = sj.static_trial, sj.motions[0]
    # static T-pose (3 frames) and the gait cycle: the clean markers of every model marker
    y = torch.cat([st.clean[:, ::14], mo.clean[:, ::STEP]], 1)
    q = torch.cat([st.q[:, ::14], mo.q[:, ::STEP]], 1)
    res = solve_ik(
        sj.compiled, y, torch.ones(y.shape[:3], dtype=torch.bool), scale=sj.scale, offsets=sj.offsets
    )
    assert bool(res.converged.all())
    assert not bool(res.unobservable.any())
    m = sj.model
    free = [i for i, c in enumerate(m.coordinates) if not c.locked]
    assert [c.name for c in m.coordinates if c.locked] == ["mtp_angle_r", "mtp_angle_l"]
    err = (res.coordinates - q).abs()[..., free].amax((0, 1))
    for i, e in zip(free, err.tolist()):
        c = m.coordinates[i]
        if c.kind == "rotational":
            assert math.degrees(e) < 0.01, c.name
        else:
            assert e < 1e-5, c.name  # 0.01 mm
    assert float(res.rms.max()) < 1e-6


def _blank(model, mask, s, f, segments):
    segs = set(segments)
    for k, mk in enumerate(model.markers):
        if mk.segment in segs:
            mask[s, f, k] = False


@pytest.fixture(scope="module")
def noisy():
    o = dataclasses.replace(BASE, noise_mm=5.0, dropout=0.2)
    sj = make_subjects("full_body", 2, 4242, options=o)
    m = sj.model
    tr = sj.motions[0]
    y = tr.positions[:, ::STEP].clone()
    mask = tr.mask[:, ::STEP].clone()
    q = tr.q[:, ::STEP]
    fingers_r = [s.name for s in m.segments if s.component == "right_hand"]
    left_arm = ["humerus_l", "ulna_l", "radius_l"] + [
        s.name for s in m.segments if s.component == "left_hand"
    ]
    # frames where every marker of a segment (group) is missing
    for f, segs in enumerate(
        (
            ["foot_r"],
            ["head"],
            fingers_r,
            ["tibia_l", "foot_l"],
            ["index_3_r"],
            ["metacarpal1_r", "thumb_2_r", "thumb_3_r"],
        )
    ):
        _blank(m, mask, 0, f, segs)
    for f, segs in enumerate((left_arm, ["femur_r", "tibia_r", "foot_r"], ["cerv7", "head"])):
        _blank(m, mask, 1, f, segs)
    res = solve_ik(sj.compiled, y, mask, scale=sj.scale, offsets=sj.offsets)
    return sj, y, mask, q, res


def test_noisy_unobservable_coordinates_flagged(noisy):
    sj, y, mask, q, res = noisy
    m = sj.model
    S, F, M = mask.shape
    C = q.shape[-1]
    flag = res.unobservable.reshape(S * F, C)
    # 1. every coordinate that moves no observed marker (from the model tree alone)
    struct = _structurally_unobservable(m, mask.reshape(S * F, M))
    assert not bool((struct & ~flag).any())
    # 2. every coordinate the observed markers determine only jointly (rank deficiency at
    #    the truth, e.g. a finger whose only visible marker is its tip)
    free = ~struct & torch.tensor([not c.locked for c in m.coordinates])
    cov, ident = _covariance(sj, q, mask, free)
    unident = free & ~ident
    assert bool(unident.any()) and not bool((unident & ~flag).any())
    # 3. anything else flagged is a coordinate the noise leaves undetermined anyway
    extra = flag & ~struct & ~unident
    sig = cov.diagonal(dim1=1, dim2=2).sqrt()
    assert bool((sig[extra] >= LINEAR_SIGMA).all())
    names = [c.name for c in m.coordinates]
    fl = res.unobservable
    flagged = lambda s, f: {names[i] for i in torch.nonzero(fl[s, f]).flatten()}  # noqa: E731
    assert {"ankle_angle_r", "subtalar_angle_r"} <= flagged(0, 0)
    assert not {"neck_flexion", "neck_bending", "neck_rotation"} & flagged(0, 1)  # C7 still sees the neck
    assert {"wrist_flexion_r", "wrist_deviation_r", "dip5_flexion_r", "cmc1_abduction_r"} <= flagged(0, 2)
    assert {"knee_flexion_l", "knee_varus_l", "ankle_angle_l", "subtalar_angle_l"} <= flagged(0, 3)
    assert "dip2_flexion_r" in flagged(0, 4)
    assert {"cmc1_abduction_r", "cmc1_flexion_r", "mcp1_flexion_r", "ip1_flexion_r"} <= flagged(0, 5)
    assert {
        "shoulder_adduction_l",
        "shoulder_rotation_l",
        "elbow_flexion_l",
        "forearm_pronation_l",
    } <= flagged(1, 0)
    assert {"hip_flexion_r", "hip_rotation_r", "knee_flexion_r"} <= flagged(1, 1)
    assert {"neck_flexion", "neck_bending", "neck_rotation"} <= flagged(1, 2)
    assert "lumbar_flexion" not in flagged(1, 2)  # arms still observe the trunk
    body = [i for i, c in enumerate(m.coordinates) if not (c.component or "").endswith("hand")]
    assert not bool(extra[:, body].any())  # body flags: exactly 1. and 2.


def _covariance(sj, q, mask, free):
    """Per frame ``sigma^2 A^+ B A^+`` over the free, observable coordinates; identifiable set."""
    S, F, C = q.shape
    B = S * F
    M = mask.shape[-1]
    sc = sj.scale.repeat_interleave(F, 0)
    of = sj.offsets.repeat_interleave(F, 0)
    _, J = marker_jacobian(sj.compiled, q.reshape(B, C), sc, of)
    w = torch.tensor([mk.weight for mk in sj.model.markers], dtype=F64)
    W = (w * mask.reshape(B, M)).repeat_interleave(3, 1)  # (B, 3M), xyz order
    Jf = J.reshape(B, M * 3, C)
    sigma2 = (sj.options.noise_mm * 1e-3) ** 2
    cov = torch.full((B, C, C), float("nan"), dtype=F64)
    ident = torch.zeros(B, C, dtype=torch.bool)
    for b in range(B):
        fi = torch.nonzero(free[b]).flatten()
        Jb = Jf[b][:, fi] * W[b].sqrt().unsqueeze(1)
        _, sv, vh = torch.linalg.svd(Jb, full_matrices=False)
        null = vh[sv <= sv[0] * 1e-9]
        ident[b, fi] = null.abs().amax(0) < 1e-6 if null.numel() else True
        A = Jb.T @ Jb
        Bm = Jf[b][:, fi].T @ ((W[b] ** 2).unsqueeze(1) * Jf[b][:, fi])
        Ai = torch.linalg.pinv(A, hermitian=True)
        cov[b][fi.unsqueeze(1), fi] = sigma2 * Ai @ Bm @ Ai
    return cov, ident


@pytest.fixture(scope="module")
def noisy_body():
    o = dataclasses.replace(BASE, noise_mm=5.0, dropout=0.2)
    sj = make_subjects("full_body", 2, 4242, options=o, remove="hands")
    tr = sj.motions[0]
    y, mask, q = tr.positions[:, ::STEP], tr.mask[:, ::STEP], tr.q[:, ::STEP]
    return sj, y, mask, q, solve_ik(sj.compiled, y, mask, scale=sj.scale, offsets=sj.offsets)


def test_noisy_errors_within_what_the_noise_implies(noisy_body):
    sj, y, mask, q, res = noisy_body
    m = sj.model
    S, F, C = q.shape
    free = (~res.unobservable & torch.tensor([not c.locked for c in m.coordinates])).reshape(S * F, C)
    cov, ident = _covariance(sj, q, mask, free)
    sig = cov.diagonal(dim1=1, dim2=2).sqrt()
    rot = torch.tensor([c.kind == "rotational" for c in m.coordinates])
    nonlin = free & rot & ((sig >= LINEAR_SIGMA) | ~ident)
    rho = (cov / (sig.unsqueeze(2) * sig.unsqueeze(1))).nan_to_num(0.0).abs()
    coupled = (rho * nonlin.unsqueeze(1)).amax(-1) > MAX_RHO
    lin = free & ident & ~nonlin & ~coupled
    assert int(lin.sum()) > 0.75 * int(free.sum())  # most coordinate-frames are tested
    assert not bool(free[:, [i for i, c in enumerate(m.coordinates) if c.requires]].any())  # fingers held
    err = (res.coordinates - q).reshape(S * F, C)
    z = err[lin] / sig[lin]
    N = int(lin.sum())
    k = NormalDist().inv_cdf(1 - ALPHA / (2 * N))
    assert float(z.abs().max()) <= k, f"max |z| {float(z.abs().max()):.2f} > {k:.2f}"
    # chi-square of the whitened errors over all frames, dof = sum of tested coordinates
    d2 = 0.0
    for b in range(S * F):
        li = torch.nonzero(lin[b]).flatten()
        e = err[b, li]
        d2 += float(e @ torch.linalg.solve(cov[b][li.unsqueeze(1), li], e))
    wh = lambda p: N * (1 - 2 / (9 * N) + NormalDist().inv_cdf(p) * math.sqrt(2 / (9 * N))) ** 3  # noqa: E731
    print(
        f"max |z| {float(z.abs().max()):.2f} (bound {k:.2f}); chi2 {d2:.0f} in "
        f"({wh(ALPHA / 2):.0f}, {wh(1 - ALPHA / 2):.0f}), dof {N}"
    )
    assert wh(ALPHA / 2) < d2 < wh(1 - ALPHA / 2), (d2, N)


def test_arms_down_frame_with_dropouts_fits_exactly(monkeypatch):
    """Frame 90: both elbow markers dropped.  The chain start (with joint-centre points for
    under-marked segments) fits every frame exactly.  A start with the left arm over the head
    (what an earlier start gave) ends in a local minimum at 8.7 mm RMS on noise-free markers;
    the rescue pass re-solves frames whose fit is far worse than their trial's from the
    neighbours and from the anatomical zero pose, and flags them."""
    import pipeline.ik.api as api
    from pipeline.ik import IKOptions

    o = dataclasses.replace(BASE, noise_mm=0.0, dropout=0.2)
    sj = make_subjects("full_body", 2, 8, options=o)
    tr = sj.motions[0]
    win = slice(80, 101)
    args = (sj.compiled, tr.clean[1:2, win], tr.mask[1:2, win])
    kw = dict(scale=sj.scale[1:2], offsets=sj.offsets[1:2])
    res = solve_ik(*args, **kw)
    assert float(res.rms[0, 10]) < 1e-6  # noise-free targets: the true pose fits them exactly
    # every converged frame fits to well under the stopping tolerance (mtol 20 µm)
    assert float(res.rms[res.converged].max()) < 1e-5

    names = [c.name for c in sj.compiled.model.coordinates]
    orig = api.initial_guess

    def arm_over_head(*a, **k):  # corrupt frame 90's first start only (not the zero-pose start)
        q, x = orig(*a, **k)
        if k.get("chains", True) and q.shape[0] == 21:
            q = q.clone()
            for n, deg in (
                ("shoulder_flexion_l", 170),
                ("shoulder_adduction_l", -20),
                ("elbow_flexion_l", 100),
            ):
                q[10, names.index(n)] = math.radians(deg)
        return q, x

    monkeypatch.setattr(api, "initial_guess", arm_over_head)
    plain = solve_ik(*args, **kw, options=IKOptions(robust=False, rescue=False, flips=False))
    assert float(plain.rms[0, 10]) > 5e-3  # the local minimum
    # the flip stage alone finds it too: the arm jumps by > jump_deg into and out of frame 90
    flipped = solve_ik(*args, **kw, options=IKOptions(robust=False, rescue=False))
    assert float(flipped.rms[0, 10]) < 1e-6
    assert torch.nonzero(flipped.flip[0]).flatten().tolist() == [10]
    assert int(flipped.flip[0, 10]) == api.FLIP_FIXED
    # the rescue alone, and the robust stage alone (a marker > 100 mm off: re-solved from the
    # robust start), and all stages together
    rescued = solve_ik(*args, **kw, options=IKOptions(robust=False, flips=False))
    assert float(rescued.rms[0, 10]) < 1e-6
    assert bool(rescued.init_disagreement[0, 10]) and int(rescued.init_disagreement.sum()) == 1
    for opts in (IKOptions(rescue=False, flips=False), IKOptions()):
        assert float(solve_ik(*args, **kw, options=opts).rms[0, 10]) < 1e-6


def test_upper_arm_with_one_marker_starts_from_both_joint_centres():
    """Only the lateral elbow marker on each upper arm (a common clinical set): the humerus
    cluster cannot be fitted alone, and the shoulder centre (placed by the thorax) adds just
    a second point.  The elbow centre placed by the forearm cluster is the third, so the
    shoulder starts close to the truth instead of at its default (82 deg off in adduction),
    and Gauss-Newton needs a third of the iterations (20 before this start)."""
    from pipeline.ik.init import initial_guess
    from pipeline.ik.structure import ik_structure

    o = dataclasses.replace(BASE, noise_mm=0.0, dropout=0.0)
    sj = make_subjects("full_body", 2, 8, options=o)
    tr, cm = sj.motions[0], sj.compiled
    m = cm.model
    names = [mk.name for mk in m.markers]
    drop = [
        k
        for k, mk in enumerate(m.markers)
        if mk.segment.startswith("humerus") and mk.name not in ("R.Elbow", "L.Elbow")
    ]
    assert {names[k] for k in drop} >= {"R.Elbow.Medial", "L.Elbow.Medial"}
    mask = tr.mask.clone()
    mask[..., drop] = False
    S, F, M = mask.shape
    w = mask.to(F64)
    y = torch.where(mask.unsqueeze(-1), tr.clean, torch.zeros((), dtype=F64))
    q0, _ = initial_guess(
        cm,
        ik_structure(cm),
        y.reshape(S * F, M, 3),
        w.reshape(S * F, M),
        sj.scale,
        sj.offsets,
        subject_index=torch.arange(S).repeat_interleave(F),
    )
    q = tr.q.reshape(S * F, -1)
    co = [c.name for c in m.coordinates]
    for side in "rl":
        for n, tol in (("shoulder_adduction", 2.0), ("shoulder_flexion", 5.0), ("elbow_flexion", 20.0)):
            i = co.index(f"{n}_{side}")
            assert math.degrees(float((q0[:, i] - q[:, i]).abs().max())) < tol, n
    res = solve_ik(cm, tr.clean, mask, scale=sj.scale, offsets=sj.offsets)
    assert bool(res.converged.all()) and float(res.rms.max()) < 1e-6
    assert float(res.iterations.float().mean()) < 10
