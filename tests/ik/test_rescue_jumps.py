"""The rescue pass repairs a stretch of frames whose solutions jumped into another basin.

A cold start can end in a different local minimum than the frames around it (OpenSim's
scaled Rajagopal model, walk: one arm held at two bounds for 13 frames at 10 % above
OpenSim's cost, tests/ik/test_rajagopal_vs_opensim.py).  Here a stretch of 16 frames of
gait2392 walk1 is moved to another pose (knee +70 deg, hip rotation +40 deg) and the
outlier rescue is switched off, so only the flip stage (ik/api.py ``_flip_pass``: the frames
at a jump from their neighbours, then fronts beyond every frame that left the other basin)
acts: the stretch is repaired from both ends, round by round, and reported.
"""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.ik import api
from pipeline.ik.problem import targets_from_trial, weights_from_opensim_setup
from pipeline.io.opensim_setup import read_ik_setup
from pipeline.io.readers import read_trial
from pipeline.model.loaders import load_model


def _problem(shared_data):
    base = shared_data / "opensim"
    model = load_model(base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim")
    setup = read_ik_setup(base / "gait2392/subject01_Setup_IK.xml")
    w, tasks = weights_from_opensim_setup(model, setup)
    Y, mask, _, _ = targets_from_trial(model, read_trial(base / "gait2392/subject01_walk1.trc"))
    opts = api.IKOptions(rescue_factor=1e9, rescue_margin=1e9)  # no outlier rescue
    p = api._prepare(
        model,
        Y.unsqueeze(0),
        mask.unsqueeze(0),
        scale=None,
        offsets=None,
        weights=w,
        active=None,
        coordinate_tasks=tasks,
        frames=None,
        options=opts,
    )
    return model, p


@pytest.mark.parametrize(
    "frames, change",
    [
        ((40, 56), {"knee_angle_r": ("add", -70.0), "hip_rotation_r": ("add", 40.0)}),
        ((70, 75), {"hip_rotation_r": ("add", 180.0), "hip_adduction_r": ("mul", -1.0)}),  # a 180 deg flip
    ],
    ids=["stretch", "flip180"],
)
def test_a_stretch_in_another_basin_is_repaired(shared_data, frames, change):
    model, p = _problem(shared_data)
    sol = api._cold_pass(p, None)
    good_q, good_cost = sol.q.clone(), sol.cost.clone()
    api._flip_pass(p, sol)  # a clean trial: nothing changes
    assert torch.equal(sol.q, good_q) and not bool(sol.flip.any())
    rows = torch.arange(*frames)
    q_bad = good_q[rows].clone()
    for name, (op, v) in change.items():
        i = model.coordinate_index[name]
        q_bad[:, i] = q_bad[:, i] + math.radians(v) if op == "add" else q_bad[:, i] * v
    fb = p.frame_batch(rows)
    at = api._solve(p, fb.replace(free=torch.zeros_like(fb.free)), q_bad)  # the cost at q_bad
    sol.q[rows], sol.cost[rows] = q_bad, at.cost
    assert bool((at.cost > good_cost[rows]).all())
    api._flip_pass(p, sol)
    assert torch.allclose(sol.q[rows], good_q[rows], atol=1e-3)
    assert bool((sol.cost[rows] <= good_cost[rows] * (1 + 1e-6)).all())
    # the repaired frames are reported; any other frame reported was moved (> jump_deg) to
    # a solution of lower cost than its cold-pass one (the fronts beyond the repaired stretch
    # found a better basin there: walk1 with the setup weights, frames 75-105 of flip180)
    fixed = sol.flip == api.FLIP_FIXED
    assert bool(fixed[rows].all())
    others = fixed.clone()
    others[rows] = False
    assert bool((sol.cost[others] < good_cost[others]).all())
    assert bool(((sol.q[others] - good_q[others]).abs().amax(-1) > math.radians(30)).all())
