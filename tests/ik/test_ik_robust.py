"""Robust IK (issue 10): planted gross errors, label swaps, flips on synthetic and real trials.

Every planted fault must leave the coordinates within 0.5 deg of the *clean solve without the
planted marker in the planted frames* (the best any solver can do with the information left:
on gait2392, whose 3-marker pelvis and 3-marker thighs have 20 mm residuals, leaving out one
marker alone moves the pelvis by up to 11 deg) and the planted marker must be reported --
rejected in its frames, and in the trial's events.  Clean trials give no event but wraps and
coordinates at a bound, and the same coordinates as the plain least-squares solve.  Flips
planted in a real trial: tests/ik/test_rescue_jumps.py; in a synthetic one:
tests/ik/test_ik_synthetic.py (the arm over the head).
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.problem import targets_from_trial
from pipeline.ik.robust import (
    Reject,
    RobustRule,
    frame_threshold,
    mirror_name,
    reject,
    robust_kabsch,
    sample_faults,
    swap_pairs,
)
from pipeline.io.readers import read_trial
from pipeline.model.loaders import load_model
from pipeline.synth import SynthOptions, make_subjects
from tests.opensim_util import copy_into, working_dir

F64 = torch.float64
#: a plain least-squares solve: no robust stage, no flip stage (the solver as before issue 10)
PLAIN = IKOptions(robust=False, flips=False)
TOL_DEG = 0.5


# ------------------------------------------------------------------------- pure functions


def test_sample_faults_frozen_origin_duplicate():
    g = torch.Generator().manual_seed(0)
    y = torch.randn(30, 6, 3, generator=g, dtype=F64)
    mask = torch.ones(30, 6, dtype=torch.bool)
    y[5:15, 1] = y[4, 1]  # frozen from frame 4 on: frames 5-14 are stale
    y[20:23, 0] = y[19, 0]  # repeated for 3 frames only: a plausible real pause, not flagged
    y[3, 2] = 0.0  # at the lab origin
    y[8, 3] = y[8, 4]  # two labels, one position
    code = sample_faults(y, mask)
    assert torch.nonzero(code[:, 1] == Reject.FROZEN).flatten().tolist() == list(range(5, 15))
    assert int(code[3, 2]) == Reject.ORIGIN
    assert int(code[8, 3]) == int(code[8, 4]) == Reject.DUPLICATE
    assert int((code != 0).sum()) == 10 + 1 + 2
    # a still subject (every marker repeats) and a repeated frame flag nothing
    still = y[:1].expand(30, -1, -1).clone()
    assert not bool(sample_faults(still, mask).any())
    rep = y.clone()
    rep[10:17] = rep[9]
    assert not bool((sample_faults(rep, mask) == Reject.FROZEN)[10:17].any())
    # missing samples are never faults
    assert not bool(
        sample_faults(torch.zeros(30, 6, 3, dtype=F64), torch.zeros(30, 6, dtype=torch.bool)).any()
    )


def test_robust_kabsch_leaves_out_the_far_marker():
    g = torch.Generator().manual_seed(1)
    P = torch.randn(4, 5, 3, generator=g, dtype=F64) * 0.1
    R = torch.linalg.qr(torch.randn(4, 3, 3, generator=g, dtype=F64)).Q
    R = R * torch.linalg.det(R).sign().view(-1, 1, 1)
    t = torch.randn(4, 3, generator=g, dtype=F64)
    Y = (R.unsqueeze(1) @ P.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(1)
    Y[0, 2] += torch.tensor([0.5, 0.0, 0.0], dtype=F64)  # frame 0: one marker 0.5 m off
    Y[1, 1] += 0.4  # frame 1: another
    Y[1, 3] -= 0.3  # ... and a second one (two left out of five)
    w = torch.ones(4, 5, dtype=F64)
    R2, t2, ok, dropped = robust_kabsch(P, Y, w, 0.05)
    assert bool(ok.all())
    assert dropped[0].tolist() == [False, False, True, False, False]
    assert dropped[1].tolist() == [False, True, False, True, False]
    assert not bool(dropped[2:].any())
    assert torch.allclose(R2, R, atol=1e-9) and torch.allclose(t2, t, atol=1e-9)
    # three markers, one far off: no subset to tell -> not ok (the caller falls back)
    _, _, ok3, _ = robust_kabsch(P[:1, :3], Y[:1, [0, 1, 2]], w[:1, :3], 0.05)
    assert not bool(ok3.any())


def test_reject_keeps_enough_markers_and_the_largest_first():
    r = torch.tensor([[0.01, 0.5, 0.02, 0.9, 0.01, 0.3]], dtype=F64)
    used = torch.ones_like(r, dtype=torch.bool)
    tau = torch.tensor([0.2], dtype=F64)
    assert reject(r, used, tau, 3).tolist() == [[False, True, False, True, False, True]]
    assert reject(r, used, tau, 4).tolist() == [[False, True, False, True, False, False]]
    rule = RobustRule(k=6.0, floor=0.005, minimum=0.1)
    assert float(frame_threshold(r, used, rule)) == pytest.approx(max(6 * 0.02, 0.1))  # lower median


def test_mirror_names_and_swap_pairs():
    cases = {
        "RASI": "LASI",
        "L.ASIS": "R.ASIS",
        "RTH1": "LTH1",
        "r_knee": "l_knee",
        "Right_Knee": "Left_Knee",
        "knee_r": "knee_l",
        "R Heel": "L Heel",
        "V.Sacral": None,
        "CLAV": None,
        "Rknee": None,
    }
    assert {n: mirror_name(n) for n in cases} == cases
    names = ["RASI", "LASI", "RTH1", "RTH2", "LTH1", "CLAV"]
    segs = [1, 1, 2, 2, 3, 4]
    assert swap_pairs(names, segs).tolist() == [[0, 1], [2, 3], [2, 4]]


# ------------------------------------------------------------------------- planted faults


#: a unit direction (0.6^2 + 0.48^2 + 0.64^2 = 1) for displaced markers
_DIR = (0.6, -0.48, 0.64)


def _plant(Y, mask, faults, names):
    """``(Y, mask, planted)``: ``faults`` = ``[(marker, kind, arg, frames)]`` applied to copies;
    ``planted (F, M)`` bool the corrupted samples.  Kinds: ``disp`` (``arg`` metres along
    _DIR), ``frozen`` (at its first observed position), ``origin``, ``collapsed`` (at the
    position of marker ``arg``); ``frames`` (a, b) or None for every frame."""
    Y, mask = Y.clone(), mask.clone()
    F = Y.shape[0]
    planted = torch.zeros(F, len(names), dtype=torch.bool)
    for marker, kind, arg, frames in faults:
        i = names.index(marker)
        fr = torch.zeros(F, dtype=torch.bool)
        fr[slice(None) if frames is None else slice(*frames)] = True
        if kind == "disp":
            Y[fr, i] += arg * torch.tensor(_DIR, dtype=Y.dtype)
        elif kind == "frozen":
            f0 = int(torch.nonzero(mask[:, i])[0])
            Y[:, i] = Y[f0, i]
            mask[:, i] = True
            fr[: f0 + 1] = False
        elif kind == "origin":
            Y[fr, i] = 0.0
            mask[fr, i] = True
        elif kind == "collapsed":
            j = names.index(arg)
            Y[fr, i] = Y[fr, j]
            mask[fr, i] = mask[fr, j]
        planted[:, i] = fr & mask[:, i]
    return Y, mask, planted


def _err_deg(a: torch.Tensor, b: torch.Tensor, cols) -> float:
    d = a[:, cols] - b[:, cols]
    d = torch.remainder(d + math.pi, 2 * math.pi) - math.pi
    return math.degrees(float(torch.nan_to_num(d.abs(), nan=0.0).max()))


class _Case:
    """One trial: a model, targets, and the coordinates compared (rotations observable in the
    clean solve)."""

    def __init__(self, model, Y, mask, **kw):
        self.model, self.Y, self.mask, self.kw = model, Y, mask, kw
        self.m = model.model if hasattr(model, "model") else model
        self.names = [mk.name for mk in self.m.markers]
        self.clean = solve_ik(model, Y, mask, options=PLAIN, **kw)
        # rotations, not of the fingers (with their 1-10 cm levers, the noise leaves them to
        # the stopping tolerance: two solves stop degrees apart)
        rot = torch.tensor(
            [
                c.kind == "rotational" and c.component not in ("right_hand", "left_hand")
                for c in self.m.coordinates
            ]
        )
        seen = ~self.clean.unobservable[0].any(0)
        self.cols = torch.nonzero(rot & seen & torch.isfinite(self.clean.coordinates[0]).all(0)).flatten()

    def check(self, faults):
        """Solve with ``faults`` planted: ``(error vs the solve without the planted samples
        (deg), the result, planted (F, M))``, with every planted marker asserted found."""
        Y, mask, planted = _plant(self.Y, self.mask, faults, self.names)
        r = solve_ik(self.model, Y, mask, **self.kw)
        ref = solve_ik(self.model, self.Y, self.mask & ~planted, options=PLAIN, **self.kw)
        err = _err_deg(r.coordinates[0], ref.coordinates[0], self.cols)
        rejected = r.rejected[0] != 0
        events = {e.names[0]: e for e in r.events(0) if e.kind == "marker_outlier"}
        dup_partners = {self.names.index(arg) for _, kind, arg, _ in faults if kind == "collapsed"}
        for marker, kind, _, _ in faults:
            i = self.names.index(marker)
            assert bool(rejected[planted[:, i], i].all()), (
                f"{marker} ({kind}) not rejected in every planted frame"
            )
            assert not bool(rejected[~planted[:, i], i].any()) or i in dup_partners, (
                f"{marker} rejected elsewhere"
            )
            assert marker in events and events[marker].frames == int(planted[:, i].sum())
        others = rejected & ~planted
        others[:, list(dup_partners)] = False  # the copy that is right is given back
        assert not bool(others.any()), f"other markers rejected: {torch.nonzero(others).tolist()[:5]}"
        return err, r, planted


@pytest.fixture(scope="module")
def synthetic():
    o = SynthOptions(static_frames=10, motion_frames=100, motions=1, gaps=0.0, noise_mm=0.5, dropout=0.01)
    sj = make_subjects("full_body", 1, 7, options=o)
    tr = sj.motions[0]
    return _Case(
        sj.compiled,
        tr.positions[0],
        tr.mask[0],
        scale=sj.scale[0],
        offsets=sj.offsets[0],
        active=sj.active[0],
    )


@pytest.fixture(scope="module")
def gait2392(shared_data):
    base = shared_data / "opensim"
    model = load_model(base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim")
    Y, mask, _, _ = targets_from_trial(model, read_trial(base / "gait2392/subject01_walk1.trc"))
    return _Case(model, Y, mask)


#: several faults at once, on different segments (one pelvis marker each: the gait2392 pelvis has 3)
SYNTHETIC_FAULTS = [
    [
        ("R.ASIS", "disp", 0.3, None),
        ("L.Heel", "frozen", None, None),
        ("R.Elbow", "origin", None, None),
        ("L.Knee", "collapsed", "L.Ankle", None),
    ],
    [
        ("L.ASIS", "disp", 1.5, (30, 60)),
        ("R.Heel", "disp", 0.6, None),
        ("L.Thigh", "origin", None, (10, 90)),
        ("Head.Top", "collapsed", "C7", None),
    ],
]
GAIT2392_FAULTS = [
    [
        ("R.ASIS", "disp", 0.3, None),
        ("L.Heel", "frozen", None, None),
        ("R.Toe.Tip", "origin", None, None),
        ("L.Thigh.Front", "collapsed", "L.Shank.Upper", None),
    ],
    [
        ("L.ASIS", "disp", 1.5, (40, 90)),
        ("R.Heel", "collapsed", "R.Thigh.Upper", None),
        ("L.Thigh.Rear", "disp", 0.6, None),
        ("Top.Head", "frozen", None, None),
    ],
    [("V.Sacral", "origin", None, None), ("R.Shank.Front", "disp", 1.0, (0, 50))],
    [("R.ASIS", "frozen", None, None)],  # the pelvis barely moves (treadmill): 1-6 cm off
]


@pytest.mark.parametrize("faults", SYNTHETIC_FAULTS, ids=["combo1", "combo2"])
def test_synthetic_planted_faults(synthetic, faults):
    err, r, _ = synthetic.check(faults)
    assert err < TOL_DEG, f"{err:.3f} deg from the solve without the planted samples"


@pytest.mark.parametrize("faults", GAIT2392_FAULTS, ids=["combo1", "combo2", "combo3", "frozen_pelvis"])
def test_gait2392_planted_faults(gait2392, faults):
    """The real walk1 trial on the scaled subject01 model (the default solve: every marker
    weight 1; the walk barely moves the pelvis: a frozen R.ASIS is only 1-6 cm off, found by
    the exact repeat of its position)."""
    err, r, _ = gait2392.check(faults)
    assert err < TOL_DEG, f"{err:.3f} deg from the solve without the planted samples"


def test_clean_trials_same_as_plain_solve_and_no_flag(synthetic, gait2392):
    for case in (synthetic, gait2392):
        r = solve_ik(case.model, case.Y, case.mask, **case.kw)
        assert _err_deg(r.coordinates[0], case.clean.coordinates[0], case.cols) <= 0.05
        assert not bool((r.rejected != 0).any()) and not bool((r.swapped >= 0).any())
        assert not bool((r.flip != 0).any())
        assert {e.kind for e in r.events(0)} <= {"wrap", "coordinate_at_bound"}


# ------------------------------------------------------------------------- label swaps


def _swap(Y, mask, i, j, frames):
    Y, mask = Y.clone(), mask.clone()
    Y[frames, i], Y[frames, j] = Y[frames, j].clone(), Y[frames, i].clone()
    mask[frames, i], mask[frames, j] = mask[frames, j].clone(), mask[frames, i].clone()
    return Y, mask


@pytest.mark.parametrize(
    "case, a, b, frames, fix",
    [
        ("gait2392", "R.ASIS", "L.ASIS", None, True),  # left/right, the whole trial
        ("gait2392", "R.Thigh.Front", "R.Thigh.Rear", (30, 80), True),  # one segment, mid-trial
        ("gait2392", "R.Heel", "L.Heel", (60, 151), False),  # found, both left out
        ("synthetic", "R.ASIS", "L.ASIS", (30, 70), True),  # with dropouts of either
        ("synthetic", "R.Thigh", "R.Knee", None, False),
    ],
)
def test_label_swap_found_with_its_frames(request, case, a, b, frames, fix):
    c = request.getfixturevalue(case)
    i, j = c.names.index(a), c.names.index(b)
    F = c.Y.shape[0]
    fr = torch.zeros(F, dtype=torch.bool)
    fr[slice(None) if frames is None else slice(*frames)] = True
    Y, mask = _swap(c.Y, c.mask, i, j, fr)
    r = solve_ik(c.model, Y, mask, options=IKOptions(fix_swaps=fix), **c.kw)
    found = r.swapped[0, :, i] == j
    # frames where one of the two is missing count: its data is under the other label
    assert torch.equal(found, fr & (mask[:, i] | mask[:, j]))
    assert not bool((r.swapped[0] >= 0).any(-1)[~fr].any())
    ev = [e for e in r.events(0) if e.kind == "label_swap"]
    lo, hi = (0, F - 1) if frames is None else (frames[0], frames[1] - 1)
    assert [(e.names, e.first, e.last, e.fixed) for e in ev] == [((a, b) if i < j else (b, a), lo, hi, fix)]
    if fix:  # fitted with the labels exchanged: the clean solution
        assert _err_deg(r.coordinates[0], c.clean.coordinates[0], c.cols) < TOL_DEG
        assert bool((r.source[0, found, i] == j).all()) and bool((r.source[0, ~fr, i] == i).all())
    else:  # both left out of those frames
        seen = mask[fr][:, [i, j]]  # a missing sample is not rejected: there is none
        assert bool(((r.rejected[0, fr][:, [i, j]] != 0) | ~seen).all())
        ref = solve_ik(
            c.model,
            c.Y,
            c.mask & ~(fr.unsqueeze(1) & torch.isin(torch.arange(len(c.names)), torch.tensor([i, j]))),
            options=PLAIN,
            **c.kw,
        )
        assert _err_deg(r.coordinates[0], ref.coordinates[0], c.cols) < TOL_DEG


# ------------------------------------------------------------------------- flips and wraps


def test_wrap_around_is_unwrapped(synthetic):
    """The trial turned by 180 deg about the vertical: pelvis rotation hovers around +-180 deg
    and the solver's values wrap; the written angles are continuous, the pose unchanged."""
    c = synthetic
    Rz = torch.tensor([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]], dtype=F64)  # 180 deg about +Y (up)
    Y = torch.where(c.mask.unsqueeze(-1), c.Y @ Rz.T, c.Y)
    plain = solve_ik(c.model, Y, c.mask, options=PLAIN, **c.kw)
    r = solve_ik(c.model, Y, c.mask, **c.kw)
    k = [x.name for x in c.m.coordinates].index("pelvis_rotation")
    jumps_plain = plain.coordinates[0, 1:, k] - plain.coordinates[0, :-1, k]
    jumps = r.coordinates[0, 1:, k] - r.coordinates[0, :-1, k]
    assert float(jumps_plain.abs().max()) > math.pi  # the plain solve wraps
    assert float(jumps.abs().max()) < math.radians(10)
    assert _err_deg(r.coordinates[0], plain.coordinates[0], c.cols) < 0.01  # the same pose
    assert bool(r.wrapped[0, :, k].any()) and not bool((r.flip != 0).any())
    assert [e.names for e in r.events(0) if e.kind == "wrap"] == [("pelvis_rotation",)]


def test_coordinate_resting_on_a_bound_is_reported(gait2392):
    """Knee ranges narrowed to 0-5 deg: the knees rest on a bound in most frames."""
    c = gait2392
    coords = tuple(
        dataclasses.replace(x, range=(0.0, math.radians(5)), clamped=True)
        if x.name.startswith("knee_angle")
        else x
        for x in c.m.coordinates
    )
    model = dataclasses.replace(c.m, coordinates=coords)
    r = solve_ik(model, c.Y, c.mask)
    ev = {e.names[0]: e for e in r.events(0) if e.kind == "coordinate_at_bound"}
    assert {"knee_angle_r", "knee_angle_l"} <= set(ev)
    # gait2392's knee angle is negative in flexion: the flexed knees rest on the lower bound
    assert ev["knee_angle_r"].fraction > 0.5 and "lower bound (0.0 deg)" in ev["knee_angle_r"].detail
    assert "knee_angle_r" in r.summary()["coordinates_at_bound"]


# ------------------------------------------------------------------------- Rajagopal run


@pytest.fixture(scope="module")
def rajagopal_run(shared_data, tmp_path_factory):
    """OpenSim's scaled Rajagopal model from its own ScaleTool run with the shipped
    ``scale_setup_run.xml`` (in a temp dir), and the run trial (every 3rd frame of 0.23-5.32 s)."""
    import opensim

    src = shared_data / "opensim/rajagopal"
    tmp = tmp_path_factory.mktemp("raj_scale")
    for f in ("Rajagopal2016.osim", "scale_setup_run.xml", "static_run.trc"):
        copy_into(src / f, tmp)
    with working_dir(tmp):
        tool = opensim.ScaleTool(str(tmp / "scale_setup_run.xml"))
        tool.getGenericModelMaker().setModelFileName("Rajagopal2016.osim")
        tool.getModelScaler().setMarkerFileName("static_run.trc")
        tool.getModelScaler().setOutputModelFileName("")
        tool.getMarkerPlacer().setMarkerFileName("static_run.trc")
        tool.getMarkerPlacer().setOutputModelFileName("scaled_run.osim")
        tool.getMarkerPlacer().setOutputMotionFileName("scale_run.mot")
        assert tool.run()
    model = load_model(tmp / "scaled_run.osim")
    Y, mask, _, _ = targets_from_trial(
        model, read_trial(src / "motion_capture_run.trc"), time_range=(0.23, 5.32)
    )
    return _Case(model, Y[::3].clone(), mask[::3].clone())


def test_rajagopal_run_clean_and_lua1(rajagopal_run):
    """LUA1 -- weight 0 in the shipped ik_setup_run.xml -- is no outlier with OpenSim's own
    scaled model (its marker placer moved the model marker onto the static trial's LUA1):
    the default solve keeps it.  Planted 1.15 m off (the mislabelling issue 10 met with
    another model), it is rejected in every frame and reported, with other faults at once."""
    c = rajagopal_run
    r = solve_ik(c.model, c.Y, c.mask)
    assert not bool((r.rejected != 0).any()) and not bool((r.swapped >= 0).any())
    assert not bool((r.flip != 0).any())
    assert _err_deg(r.coordinates[0], c.clean.coordinates[0], c.cols) <= 0.05
    res = r.residuals[0, :, c.names.index("LUA1")] * 1e3
    assert float(torch.nanmedian(res)) < 40
    err, r, planted = c.check(
        [
            ("LUA1", "disp", 1.15, None),
            ("RASI", "disp", 0.6, (40, 120)),
            ("RCAL", "origin", None, None),
            ("RTH1", "frozen", None, None),
            ("LTB1", "collapsed", "LTH1", None),  # shank marker onto a thigh marker
        ]
    )
    assert err < TOL_DEG, f"{err:.3f} deg from the solve without the planted samples"
    msg = next(e.message for e in r.events(0) if e.names == ("LUA1",))
    assert "100 %" in msg and "check its labelling from frame 1" in msg


@pytest.mark.xfail(
    reason="known limitation: two labels on one position where the two markers are neighbours "
    "(radius and ulna styloids, ~5 cm apart): the one given back is the one nearer the model, "
    "per frame, and in some frames that is the wrong label",
    strict=False,
)
def test_rajagopal_run_collapsed_neighbours(rajagopal_run):
    rajagopal_run.check([("LFAradius", "collapsed", "LFAulna", None)])


def test_rajagopal_run_swap(rajagopal_run):
    c = rajagopal_run
    i, j = c.names.index("RASI"), c.names.index("LASI")
    fr = torch.zeros(c.Y.shape[0], dtype=torch.bool)
    fr[40:100] = True
    Y, mask = _swap(c.Y, c.mask, i, j, fr)
    r = solve_ik(c.model, Y, mask)
    assert torch.equal(r.swapped[0, :, i] == j, fr)
    assert _err_deg(r.coordinates[0], c.clean.coordinates[0], c.cols) < TOL_DEG
