"""Regression tests of two IK bugs found in the refactor (issue 10, section 5).

(a) ``_residuals`` ran forward kinematics without the fallback drivers: with a coordinate
    coupled to another (full_body ``mcp1_flexion_r`` inactive, driven by
    ``cmc1_flexion_r``) the reported residual was centimetres while the fit was exact, and
    the written angles carried the coupled coordinate's default instead of its driven value.
(b) a frame stopped by ``lambda_max`` (no step lowers the cost any more) was reported as
    ``max_iterations``; it has its own status, ``stalled``.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from pipeline.ik import IKOptions, Status, solve_ik
from pipeline.io.ik_files import write_ik_outputs
from pipeline.io.mot import read_motion
from pipeline.model.compile import compile_model
from pipeline.model.kinematics import fk
from pipeline.model.loaders import load_model
from pipeline.report.tables import ik_summary_table
from tests.ik.test_ik_core import TOY, random_poses

F64 = torch.float64


@pytest.fixture(scope="module")
def toy():
    return load_model(TOY)


@pytest.fixture(scope="module")
def coupled():
    """full_body with ``mcp1_flexion_r`` and ``ip1_flexion_r`` inactive (their steps driven by
    ``cmc1_flexion_r``), noise-free markers of 6 poses with the thumb flexed."""
    model = load_model("full_body")
    cm = compile_model(model)
    names = [c.name for c in model.coordinates]
    active = ~cm.coord_locked.clone()
    for n in ("mcp1_flexion_r", "ip1_flexion_r"):
        active[names.index(n)] = False
    g = torch.Generator().manual_seed(10)
    q = cm.default_q(6).to(F64)
    free = torch.nonzero(active).flatten()
    lo, hi = cm.coord_min[free], cm.coord_max[free]
    span = torch.clamp(hi - lo, max=math.radians(40))
    mid = torch.clamp(torch.zeros_like(lo), lo + span / 2, hi - span / 2)
    q[:, free] = mid + (torch.rand(6, free.numel(), generator=g, dtype=F64) - 0.5) * span * 0.5
    root = [names.index(n) for n in ("pelvis_tx", "pelvis_ty", "pelvis_tz")]
    q[:, root] = torch.tensor([0.3, 0.95, -0.2], dtype=F64)
    q[:, names.index("cmc1_flexion_r")] = torch.linspace(0.2, 0.6, 6, dtype=F64)
    y = fk(cm, q, active=active.unsqueeze(0).expand(6, -1)).markers
    return model, cm, names, active, q, y


def test_residuals_use_the_fallback_drivers(coupled):
    model, cm, names, active, q, y = coupled
    r = solve_ik(cm, y, active=active.unsqueeze(0))
    assert bool(r.converged.all())
    # the fit is exact, and so is every residual reported
    assert float(r.rms.max()) < 1e-6
    assert float(torch.nan_to_num(r.residuals).max()) < 1e-5


def test_coupled_coordinate_carries_its_driven_value(coupled, tmp_path):
    model, cm, names, active, q, y = coupled
    r = solve_ik(cm, y, active=active.unsqueeze(0))
    cmc, mcp, ip = (names.index(n) for n in ("cmc1_flexion_r", "mcp1_flexion_r", "ip1_flexion_r"))
    qr = r.coordinates[0]
    assert torch.allclose(qr[:, mcp], qr[:, cmc], atol=0) and torch.allclose(qr[:, ip], qr[:, cmc], atol=0)
    assert torch.allclose(qr[:, cmc], q[:, cmc], atol=1e-6)
    # with the driven values written, plain forward kinematics of the written angles is the pose
    assert float((fk(cm, qr).markers - y).norm(dim=-1).max()) < 1e-5
    write_ik_outputs(r, model, tmp_path, ["t"], reports=False)
    mot = read_motion(tmp_path / "t.mot")
    col = {n: i for i, n in enumerate(mot.names)}
    assert torch.allclose(
        torch.as_tensor(mot.values[:, col["mcp1_flexion_r"]]),
        torch.as_tensor(mot.values[:, col["cmc1_flexion_r"]]),
        atol=1e-5,
    )
    assert abs(float(mot.values[-1, col["mcp1_flexion_r"]]) - math.degrees(0.6)) < 1e-3


def test_stalled_frames_are_solved_and_counted(toy, monkeypatch):
    """Stalled frames (see ``test_solver_stops_at_lambda_max_with_stalled`` for the solver)
    have coordinates, their own summary column and a warning of their own."""
    q = random_poses(toy, 20, 5, big=False)
    y = fk(toy, q).markers
    y = y + 0.002 * torch.randn(y.shape, generator=torch.Generator().manual_seed(5), dtype=F64)
    lm = IKOptions.lm
    monkeypatch.setattr(IKOptions, "lm", lambda self: dataclasses.replace(lm(self), lambda_max=1e-6))
    r = solve_ik(toy, y, options=IKOptions(xtol=1e-300, ftol=1e-300, mtol=1e-300, rescue=False, robust=False))
    n = r.count(Status.STALLED)
    assert n > 0 and r.summary()["stalled"] == n
    assert bool(r.solved[r.status == Status.STALLED].all())
    assert any("stalled" in w for w in r.warnings)
    assert r.to_frame(0)["status"].tolist().count("stalled") == n
    assert int(ik_summary_table([r], 0, ["walk"]).loc[0, "stalled"]) == n
