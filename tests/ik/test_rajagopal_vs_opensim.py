"""Our IK against OpenSim's on OpenSim's own scaled Rajagopal (2016) models (issue 9, section 5).

OpenSim 4.6's ScaleTool runs on the shipped scale setups (``tests/opensim_util.py``,
``rajagopal_scaled_models``: in a temporary copy of the pipeline's folders); then our IK
(``solve_ik`` with the marker weights of ``ik_setup_walk.xml`` / ``ik_setup_run.xml`` read by
``pipeline/io/opensim_setup.py``, default IKOptions, every frame from a cold start) and
OpenSim's InverseKinematicsTool with the same setups solve the same frames.  Both
solutions are scored with one function (weighted squared marker distances with our FK,
which equals OpenSim's on this model to 1e-12 m: tests/model/test_fk_vs_opensim.py).

Frames: the walk's whole setup range (0-2.37 s, 238 frames); the run's first 1.5 s of its
setup range (0.23-1.73 s, 151 frames, about three strides) to keep OpenSim's share of the
test near 30 s (the whole run, 510 frames, is measured in benchmarks/RESULTS.md).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.problem import targets_from_trial, weights_from_opensim_setup
from pipeline.io.opensim_setup import read_ik_setup
from pipeline.io.readers import read_trial
from pipeline.model.kinematics import fk
from pipeline.model.loaders import load_model
from tests.opensim_util import rajagopal_scaled_models, run_opensim_ik

TIME = {"walk": None, "run": (0.23, 1.73)}


@pytest.fixture(scope="module")
def scaled(shared_data, tmp_path_factory):
    return rajagopal_scaled_models(shared_data / "opensim/rajagopal", tmp_path_factory.mktemp("raj_scale"))


def weighted_cost(model, q, Y, mask, w, tasks):
    """``(F,)`` OpenSim's IK objective: sum of w_i |x_i(q) - y_i|^2 over observed markers plus
    the coordinate tasks' w_j (q_j - value_j)^2."""
    x = fk(model, q).markers
    d2 = ((x - Y) ** 2).sum(-1)
    c = (w * torch.where(mask, d2, torch.zeros_like(d2))).sum(-1)
    for t in tasks:
        i = model.coordinate_index[t.name]
        v = model.coordinates[i].default if t.value is None else t.value
        c = c + t.weight * (q[:, i] - v) ** 2
    return c


def marker_rms(model, q, Y, mask, w):
    x = fk(model, q).markers
    obs = mask & (w > 0)
    e = torch.where(obs, (x - Y).norm(dim=-1), torch.zeros(()))
    return torch.sqrt((e**2).sum(1) / obs.sum(1))


@pytest.fixture(scope="module", params=["walk", "run"])
def case(request, scaled, shared_data, tmp_path_factory):
    kind = request.param
    raj = shared_data / "opensim/rajagopal"
    setup_path = raj / f"ik_setup_{kind}.xml"
    setup = read_ik_setup(setup_path)
    span = TIME[kind] or setup.time_range
    model = load_model(scaled[kind])
    trial = read_trial(raj / f"motion_capture_{kind}.trc")
    w, tasks = weights_from_opensim_setup(model, setup)
    Y, mask, t, _ = targets_from_trial(model, trial, time_range=span)
    ours = solve_ik(model, Y, mask, weights=w, coordinate_tasks=tasks, options=IKOptions())
    t_os, names, q_os_file = run_opensim_ik(
        scaled[kind],
        raj / f"motion_capture_{kind}.trc",
        setup_path,
        span,
        tmp_path_factory.mktemp(f"osik_{kind}"),
    )
    assert len(t_os) == len(t) and np.allclose(t_os, t.numpy(), atol=1e-6)
    # OpenSim's solution in our coordinate order and units
    rot = np.array([c.kind == "rotational" for c in model.coordinates])
    q_os = np.zeros((len(t), len(model.coordinates)))
    for j, c in enumerate(model.coordinates):
        v = q_os_file[:, names.index(c.name) - (len(names) - q_os_file.shape[1])]
        q_os[:, j] = np.radians(v) if rot[j] else v
    return kind, model, Y, mask, w, tasks, ours, torch.tensor(q_os), rot


def test_our_cost_is_not_worse_than_opensims(case):
    kind, model, Y, mask, w, tasks, ours, q_os, rot = case
    q = ours.coordinates[0].double()
    c_ours = weighted_cost(model, q, Y, mask, w, tasks)
    c_os = weighted_cost(model, q_os, Y, mask, w, tasks)
    rel = (c_ours - c_os) / c_os
    rms_ours, rms_os = marker_rms(model, q, Y, mask, w), marker_rms(model, q_os, Y, mask, w)
    print(
        f"\n{kind}: {len(rel)} frames, cost ours/OpenSim - 1: max {float(rel.max()):+.4f}, "
        f"median {float(rel.median()):+.4f}; marker RMS ours {1e3 * float(rms_ours.mean()):.2f} mm, "
        f"OpenSim {1e3 * float(rms_os.mean()):.2f} mm; iterations {float(ours.iterations.float().mean()):.1f}"
    )
    assert bool(ours.converged.all())
    bad = torch.nonzero(rel > 0.01).flatten().tolist()
    assert not bad, f"frames where our cost exceeds OpenSim's by > 1 %: {bad} ({rel[bad].tolist()})"
    # marker RMS (over the weighted markers) at most OpenSim's + 0.5 mm, frame by frame
    assert float((rms_ours - rms_os).max()) < 5e-4


def test_coordinates_agree_where_opensim_is_not_worse(case):
    """Where OpenSim's solution costs no more than ours, ours is the same minimum: every
    rotational coordinate within 2 deg, every translation within 2 mm."""
    kind, model, Y, mask, w, tasks, ours, q_os, rot = case
    q = ours.coordinates[0].double()
    c_ours = weighted_cost(model, q, Y, mask, w, tasks)
    c_os = weighted_cost(model, q_os, Y, mask, w, tasks)
    same = c_os <= c_ours
    diff = (q - q_os).abs()
    lim = torch.where(torch.tensor(rot), torch.tensor(np.radians(2.0)), torch.tensor(0.002))
    off = (diff > lim) & same.unsqueeze(1)
    names = [c.name for c in model.coordinates]
    print(f"\n{kind}: OpenSim not worse on {int(same.sum())} of {len(same)} frames")
    where = {names[j]: int(off[:, j].sum()) for j in range(len(names)) if bool(off[:, j].any())}
    assert not where, f"coordinates off by > 2 deg / 2 mm where OpenSim is not worse (frames): {where}"
