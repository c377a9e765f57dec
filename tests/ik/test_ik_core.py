"""IK building blocks and solver behaviour on a small 6-DOF-root leg model (tests/ik/toy6.toml)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from pipeline.core.rotations import davenport, kabsch, rotation_matrices
from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.init import initial_guess
from pipeline.ik.normal import normal_equations
from pipeline.ik.status import Status
from pipeline.ik.structure import ik_structure
from pipeline.model.compile import compile_model
from pipeline.model.kinematics import fk, marker_jacobian, pose
from pipeline.model.loaders import load_model
from tests.model.random_models import random_model

TOY = Path(__file__).with_name("toy6.toml")
F64 = torch.float64


@pytest.fixture(scope="module")
def toy():
    return load_model(TOY)


def random_poses(model, n, seed, big=True):
    g = torch.Generator().manual_seed(seed)
    q = torch.zeros(n, len(model.coordinates), dtype=F64)
    q[:, :3] = torch.rand(n, 3, generator=g, dtype=F64) * 4 - 2
    lim = torch.tensor([1.2, 1.2, 3.1] if big else [0.3, 0.2, 3.1], dtype=F64)
    q[:, 3:6] = (torch.rand(n, 3, generator=g, dtype=F64) * 2 - 1) * lim
    q[:, 6] = torch.rand(n, generator=g, dtype=F64) * 1.5 - 0.3
    q[:, 7] = torch.rand(n, generator=g, dtype=F64) * 0.6 - 0.3
    q[:, 8] = torch.rand(n, generator=g, dtype=F64) * 2.0
    return q


def test_kabsch_recovers_rigid_motion():
    g = torch.Generator().manual_seed(0)
    P = torch.randn(50, 6, 3, generator=g, dtype=F64)
    ax = torch.nn.functional.normalize(torch.randn(50, 3, generator=g, dtype=F64), dim=-1)
    R = rotation_matrices(ax, torch.rand(50, generator=g, dtype=F64) * 6 - 3)
    t = torch.randn(50, 3, generator=g, dtype=F64)
    Y = (R.unsqueeze(1) @ P.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(1)
    w = torch.rand(50, 6, generator=g, dtype=F64) + 0.1
    R2, t2, ok = kabsch(P, Y, w)
    assert ok.all()
    assert torch.allclose(R2, R, atol=1e-12) and torch.allclose(t2, t, atol=1e-12)
    # planar 3-marker clusters (a pelvis) and a symmetric cluster (repeated eigenvalues)
    P3 = P[:, :3].clone()
    P3[..., 2] = 0
    Y3 = (R.unsqueeze(1) @ P3.unsqueeze(-1)).squeeze(-1) + t.unsqueeze(1)
    R3, _, ok = kabsch(P3, Y3, torch.ones(50, 3, dtype=F64))
    assert ok.all() and torch.allclose(R3, R, atol=1e-9)
    sym = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=F64).expand(50, 4, 3) * 0.1
    Ys = (R.unsqueeze(1) @ sym.unsqueeze(-1)).squeeze(-1)
    Rs, _, ok = kabsch(sym, Ys, torch.ones(50, 4, dtype=F64))
    assert ok.all() and torch.allclose(Rs, R, atol=1e-9)
    # collinear and too-few point sets are reported, not trusted
    line = torch.linspace(0, 1, 4, dtype=F64).reshape(1, 4, 1) * torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    _, _, ok = kabsch(line, line, torch.ones(1, 4, dtype=F64))
    assert not ok.any()
    _, _, ok = kabsch(P[:1], Y[:1], torch.tensor([[1, 1, 0, 0, 0, 0.0]], dtype=F64))
    assert not ok.any()


@pytest.mark.parametrize("orthogonal", [True, False])
def test_davenport_angles_reproduce_rotation(orthogonal):
    g = torch.Generator().manual_seed(1)
    B = 200
    if orthogonal:
        n = torch.eye(3, dtype=F64)[[2, 0, 1]].expand(B, 3, 3)  # z, x, y as gait2392's pelvis
    else:
        n1 = torch.nn.functional.normalize(torch.randn(B, 3, generator=g, dtype=F64), dim=-1)
        a = torch.nn.functional.normalize(torch.randn(B, 3, generator=g, dtype=F64), dim=-1)
        n2 = torch.nn.functional.normalize(torch.linalg.cross(n1, a), dim=-1)
        n3 = torch.nn.functional.normalize(
            torch.linalg.cross(n2, torch.randn(B, 3, generator=g, dtype=F64)), dim=-1
        )
        n = torch.stack([n1, n2, n3], 1)
    ang = (torch.rand(B, 3, generator=g, dtype=F64) * 2 - 1) * torch.tensor([3.0, 1.4, 3.0], dtype=F64)
    M = (
        rotation_matrices(n[:, 0], ang[:, 0])
        @ rotation_matrices(n[:, 1], ang[:, 1])
        @ rotation_matrices(n[:, 2], ang[:, 2])
    )
    out = davenport(M, n[:, 0], n[:, 1], n[:, 2], torch.zeros(B, 3, dtype=F64))
    M2 = (
        rotation_matrices(n[:, 0], out[:, 0])
        @ rotation_matrices(n[:, 1], out[:, 1])
        @ rotation_matrices(n[:, 2], out[:, 2])
    )
    assert torch.allclose(M2, M, atol=1e-10)


@pytest.mark.parametrize("with_drivers", [True, False])
@pytest.mark.parametrize("seed", range(5))
def test_structured_normal_equations_equal_explicit_jacobian(seed, with_drivers):
    m = random_model(seed, n_segments=9, n_markers=15)
    cm, B, C = compile_model(m), 4, len(m.coordinates)
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(B, C, generator=g, dtype=F64) * 2 - 1
    sc = 0.8 + 0.4 * torch.rand(B, len(m.segments), 3, generator=g, dtype=F64)
    active = torch.rand(B, C, generator=g) < 0.6
    if not with_drivers:  # static drivers: the unit path of normal_equations
        active = torch.ones(B, C, dtype=torch.bool)
    drv = cm.drivers(active) if with_drivers else None
    ps = pose(cm, q, sc, None, drv, twists=True)
    y = ps.x + 0.05 * torch.randn(ps.x.shape, generator=g, dtype=F64)
    w = torch.rand(B, len(m.markers), generator=g, dtype=F64)
    w[:, 0] = 0
    w = w / w.sum(1, keepdim=True)
    H, grad, E = normal_equations(cm, ik_structure(cm), ps, y, w, drv)
    x, J = marker_jacobian(m, q, sc, active=active if with_drivers else None)
    Jf = J.reshape(B, -1, C)
    W = w.repeat_interleave(3, 1)
    assert torch.allclose(H, torch.einsum("bmc,bm,bmd->bcd", Jf, W, Jf), atol=1e-12)
    assert torch.allclose(grad, torch.einsum("bmc,bm,bm->bc", Jf, W, (x - y).reshape(B, -1)), atol=1e-14)
    assert torch.allclose(E, (w * ((x - y) ** 2).sum(-1)).sum(-1))


def test_initial_guess_places_root_cluster_exactly(toy):
    q = random_poses(toy, 500, 2)
    y = fk(toy, q).markers
    cm = compile_model(toy)
    st = ik_structure(cm)
    assert [toy.markers[i].name for i in st.root_markers] == ["RASI", "LASI", "SACR"]
    q0, ok = initial_guess(cm, st, y, torch.ones(500, len(toy.markers), dtype=F64))
    assert ok.all()
    x0 = fk(toy, q0).markers
    assert (x0[:, :3] - y[:, :3]).abs().max() < 1e-12


def test_noise_free_frames_are_recovered(toy):
    q = random_poses(toy, 2000, 3)
    y = fk(toy, q).markers
    r = solve_ik(toy, y)
    assert bool(r.converged.all())
    assert float(r.rms.max()) < 1e-6  # the last accepted step moved markers < mtol = 0.02 mm
    assert float((r.coordinates[0, :, 6:] - q[:, 6:]).abs().max()) < math.radians(1e-3)


def test_batched_equals_per_subject_and_order_invariant(toy):
    """Batching never changes a frame; nor does frame order, except through the one stage
    that reads the trial as a sequence (flips: continuity between frames), off here."""
    q = random_poses(toy, 300, 4, big=False)
    g = torch.Generator().manual_seed(4)
    scale = 1 + 0.1 * torch.randn(3, len(toy.segments), 3, generator=g, dtype=F64)
    y = fk(toy, q.repeat(3, 1), scale.repeat_interleave(300, 0)).markers.reshape(3, 300, -1, 3)
    y = y + 0.003 * torch.randn(y.shape, generator=g, dtype=F64)
    mask = torch.rand(3, 300, len(toy.markers), generator=g) > 0.15
    both = solve_ik(toy, y, mask, scale=scale)
    for s in range(3):
        one = solve_ik(toy, y[s], mask[s], scale=scale[s])
        ok = torch.isfinite(one.coordinates[0])
        assert torch.allclose(both.coordinates[s][ok], one.coordinates[0][ok], atol=1e-9)
    perm = torch.randperm(300, generator=g)
    seq = IKOptions(flips=False)
    shuffled = solve_ik(toy, y[0, perm], mask[0, perm], scale=scale[0], options=seq)
    a, b = (
        shuffled.coordinates[0],
        solve_ik(toy, y[0], mask[0], scale=scale[0], options=seq).coordinates[0, perm],
    )
    ok = torch.isfinite(a)
    assert torch.allclose(a[ok], b[ok], atol=1e-9)


def test_bounds_locks_unobservable_and_too_few_markers(toy, tmp_path):
    q = random_poses(toy, 40, 5, big=False)
    q[:, 7] = 0.45  # hip adduction near its +30 deg bound
    y = fk(toy, q).markers
    y[:, :, 2] += 0.004 * torch.sign(y[:, :, 2])  # push the targets outwards
    mask = torch.ones(40, len(toy.markers), dtype=torch.bool)
    mask[:10, 3:] = False  # leg markers missing: hip and knee unobservable
    mask[10:15] = False
    mask[10:15, :2] = True  # two markers only: frame cannot be solved
    r = solve_ik(toy, y, mask)
    c = {n: i for i, n in enumerate(r.coordinate_names)}
    lo, hi = math.radians(-30), math.radians(30)
    qq = r.coordinates[0]
    ok = torch.isfinite(qq[:, 0])
    assert bool(((qq[ok, c["hip_add"]] >= lo - 1e-12) & (qq[ok, c["hip_add"]] <= hi + 1e-12)).all())
    assert r.unobservable[0, :10][:, [c["hip_flex"], c["hip_add"], c["knee"]]].all()
    assert not r.unobservable[0, 15:].any()
    assert torch.isnan(qq[10:15]).all() and (r.status[0, 10:15] == Status.TOO_FEW_MARKERS).all()
    assert any("fewer than 3 observed markers" in w for w in r.warnings)
    df = r.to_frame(0)
    assert df.loc[0, "unobservable"] == "hip_flex;hip_add;knee"
    assert list(df["status"][10:15]) == ["too_few_markers"] * 5
    # a locked coordinate stays at its default
    import dataclasses

    locked = dataclasses.replace(
        toy,
        coordinates=tuple(
            dataclasses.replace(co, locked=True) if co.name == "knee" else co for co in toy.coordinates
        ),
    )
    r2 = solve_ik(locked, y, mask)
    assert bool((r2.coordinates[0, 15:, c["knee"]] == 0).all())


def test_float32_close_to_float64(toy):
    q = random_poses(toy, 400, 6, big=False)
    g = torch.Generator().manual_seed(6)
    y = fk(toy, q).markers + 0.002 * torch.randn(400, len(toy.markers), 3, generator=g, dtype=F64)
    r64 = solve_ik(toy, y)
    r32 = solve_ik(toy, y, options=IKOptions(dtype="float32"))
    assert r32.coordinates.dtype == torch.float32
    d = (r32.coordinates.double() - r64.coordinates).abs()[0, :, 3:]
    assert float(d.max()) < math.radians(0.05)


def test_warm_start_never_worse_and_flags_disagreement(toy):
    g = torch.Generator().manual_seed(7)
    # smooth trajectory: warm and cold starts agree everywhere
    t = torch.linspace(0, 1, 80, dtype=F64)
    q = torch.zeros(80, len(toy.coordinates), dtype=F64)
    q[:, 0] = t
    q[:, 5] = 0.3 * torch.sin(3 * t)
    q[:, 6] = 0.5 * torch.sin(6 * t) + 0.3
    q[:, 8] = 0.6 + 0.5 * torch.sin(6 * t)
    y = fk(toy, q).markers + 0.001 * torch.randn(80, len(toy.markers), 3, generator=g, dtype=F64)
    r = solve_ik(toy, y, options=IKOptions(warm_start=True))
    assert not r.init_disagreement.any()
    assert torch.allclose(r.coordinates, solve_ik(toy, y).coordinates, atol=1e-4)  # xtol 1e-5
    # random poses with dropout: the two starts sometimes end in different minima
    q = random_poses(toy, 400, 8)
    y = fk(toy, q).markers
    mask = torch.rand(400, len(toy.markers), generator=g) > 0.3
    cold = solve_ik(toy, y, mask, options=IKOptions(rescue=False))
    warm = solve_ik(toy, y, mask, options=IKOptions(warm_start=True, rescue=False))
    assert int(warm.init_disagreement.sum()) > 0
    ok = torch.isfinite(cold.cost) & torch.isfinite(warm.cost)
    assert bool((warm.cost[ok] <= cold.cost[ok] + 1e-12).all())
