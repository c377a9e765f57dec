"""The solver's per-frame batch (``FrameBatch.take``), batched == looped through it, and the
status enum's round trip from the solver through ``IKResult`` into the tables and files."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.frames import FrameBatch
from pipeline.ik.init import initial_guess
from pipeline.ik.solver import LMOptions, solve_frames
from pipeline.ik.status import SOLVER_OUTCOMES, STATUS_DTYPE, Status, is_solved
from pipeline.ik.structure import ik_structure
from pipeline.io.ik_files import write_ik_outputs
from pipeline.model.compile import compile_model
from pipeline.model.kinematics import fk
from pipeline.model.loaders import load_model
from pipeline.report.tables import IK_SUMMARY_COLUMNS, ik_summary_table
from tests.ik.test_ik_core import random_poses

TOY = Path(__file__).with_name("toy6.toml")
F64 = torch.float64


@pytest.fixture(scope="module")
def toy():
    return load_model(TOY)


def _batch(B: int, seed: int, optional: tuple[bool, bool, bool]) -> FrameBatch:
    g = torch.Generator().manual_seed(seed)
    M, C, N, K = 5, 4, 3, 6
    has_scale, has_offsets, has_drivers = optional
    return FrameBatch(
        targets=torch.randn(B, M, 3, generator=g, dtype=F64),
        weights=torch.rand(B, M, generator=g, dtype=F64),
        free=torch.rand(B, C, generator=g) > 0.5,
        task_ref=torch.randn(B, C, generator=g, dtype=F64),
        subject=torch.randint(0, 3, (B,), generator=g),
        scale=torch.rand(B, N, 3, generator=g, dtype=F64) if has_scale else None,
        offsets=torch.randn(B, M, 3, generator=g, dtype=F64) if has_offsets else None,
        drivers=torch.randint(0, C, (B, K), generator=g) if has_drivers else None,
    )


def _same(a: FrameBatch, b: FrameBatch) -> bool:
    for f in dataclasses.fields(FrameBatch):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if (x is None) != (y is None):
            return False
        if x is not None and not (x.dtype == y.dtype and torch.equal(x, y)):
            return False
    return True


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 12).flatmap(
        lambda B: st.tuples(
            st.just(B),
            st.lists(st.integers(0, B - 1), min_size=0, max_size=15),
            st.integers(0, 2**16),
            st.tuples(st.booleans(), st.booleans(), st.booleans()),
            st.lists(st.booleans(), min_size=B, max_size=B),
        )
    ),
    st.data(),
)
def test_take_of_take_is_take_of_composed_index(case, data):
    B, i, seed, optional, keep = case
    b = _batch(B, seed, optional)
    i = torch.tensor(i, dtype=torch.long)
    j = torch.tensor(
        data.draw(st.lists(st.integers(0, i.numel() - 1), max_size=10)) if i.numel() else [], dtype=torch.long
    )
    once = b.take(i)
    assert once.n_frames == i.numel()
    assert _same(once.take(j), b.take(i[j]))
    # a bool mask selects the same frames as its indices; None fields stay None
    mask = torch.tensor(keep)
    assert _same(b.take(mask), b.take(torch.nonzero(mask).flatten()))
    # replace swaps one field (e.g. reweighted markers) and keeps the others
    w = torch.zeros_like(b.weights)
    r = b.replace(weights=w)
    assert r.weights is w and r.targets is b.targets and b.weights is not w


def test_frame_batch_rejects_fields_of_other_lengths():
    b = _batch(4, 0, (True, False, True))
    with pytest.raises(ValueError, match="weights has 3 rows, targets 4"):
        b.replace(weights=b.weights[:3])
    with pytest.raises(ValueError, match="scale"):
        b.replace(scale=b.scale[:2])


def _toy_frames(toy, n: int, seed: int):
    cm = compile_model(toy)
    q = random_poses(toy, n, seed, big=False)
    g = torch.Generator().manual_seed(seed)
    y = fk(toy, q).markers + 0.002 * torch.randn(n, len(toy.markers), 3, generator=g, dtype=F64)
    w = (torch.rand(n, len(toy.markers), generator=g) > 0.2).to(F64)
    w[:5, 2:] = 0  # too few markers
    y = y * (w > 0).unsqueeze(-1)
    C = cm.n_coords
    fb = FrameBatch(
        targets=y,
        weights=w,
        free=(~cm.coord_locked).expand(n, -1).clone(),
        task_ref=torch.zeros(n, C, dtype=F64),
        subject=torch.zeros(n, dtype=torch.long),
    )
    q0, _ = initial_guess(cm, ik_structure(cm), y, w)
    return cm, fb, q0


def test_solver_batched_equals_looped_through_take(toy):
    """One batch == the same frames solved in pieces (``take``) and in reverse order."""
    cm, fb, q0 = _toy_frames(toy, 120, 21)
    opt = LMOptions(max_iterations=60, xtol=1e-5, ftol=1e-8, mtol=2e-5)
    whole = solve_frames(cm, fb, q0, options=opt)
    assert set(whole.status.tolist()) >= {Status.CONVERGED, Status.TOO_FEW_MARKERS}
    for part in (torch.arange(0, 120, 7), torch.arange(119, -1, -1), torch.tensor([3, 4, 50, 51, 52])):
        one = solve_frames(cm, fb.take(part), q0[part], options=opt)
        assert torch.equal(one.status, whole.status[part])
        assert torch.equal(one.iterations, whole.iterations[part])
        ok = torch.isfinite(one.cost)
        assert torch.equal(ok, torch.isfinite(whole.cost[part]))
        assert torch.allclose(one.q, whole.q[part], atol=1e-9, rtol=0)
        assert torch.allclose(one.cost[ok], whole.cost[part][ok], atol=1e-12, rtol=1e-9)
        assert torch.equal(one.observable, whole.observable[part])


def test_solver_stops_at_lambda_max_with_stalled(toy):
    """A frame whose damping passes ``lambda_max`` (no step lowers the cost any more) leaves
    the batch as STALLED -- its own status, not MAX_ITERATIONS (issue 10, bug b)."""
    cm, fb, q0 = _toy_frames(toy, 30, 22)
    opt = LMOptions(max_iterations=60, xtol=1e-300, ftol=1e-300, mtol=1e-300, gtol=0.0, lambda_max=1e-6)
    out = solve_frames(cm, fb, q0, options=opt)
    solved = out.status != Status.TOO_FEW_MARKERS
    assert bool((out.status[solved] == Status.STALLED).all())
    assert int(out.iterations[solved].max()) < 60  # stopped by the damping, not the limit
    assert bool(torch.isfinite(out.q[solved]).all())


def _all_statuses(toy):
    """Two subjects, the second shorter (padding) and noise-free (converges within the
    limit); the first noisy (stops at it), some of its frames with too few markers."""
    q = random_poses(toy, 60, 23, big=False)
    g = torch.Generator().manual_seed(23)
    y = fk(toy, q).markers.reshape(2, 30, -1, 3)
    y[0] = y[0] + 0.004 * torch.randn(y[0].shape, generator=g, dtype=F64)
    mask = torch.ones(2, 30, len(toy.markers), dtype=torch.bool)
    mask[0, :4, 2:] = False
    frames = torch.tensor([30, 22])
    opts = IKOptions(max_iterations=2, rescue=False, robust=False)  # no stage re-solves a frame
    return solve_ik(toy, y, mask, frames=frames, options=opts)


def test_status_codes_round_trip_through_result_tables_and_files(toy, tmp_path):
    r = _all_statuses(toy)
    assert r.status.dtype == STATUS_DTYPE
    # every code occurs but STALLED (tests/ik/test_ik_bugs.py round-trips that one)
    assert {Status(int(v)) for v in r.status.flatten()} == set(Status) - {Status.STALLED}
    assert bool((r.status[1, 22:] == Status.PADDING).all())
    # tensor -> labels -> enum
    for s in range(2):
        n = int(r.frames[s])
        labels = r.to_frame(s)["status"].tolist()
        assert [Status[label.upper()] for label in labels] == [Status(int(v)) for v in r.status[s, :n]]
        assert set(labels) <= {code.label for code in SOLVER_OUTCOMES}
    # summary and the ik_summary table: one count column per outcome, named by its label
    summ = r.summary()
    for code in SOLVER_OUTCOMES:
        assert summ[code.label] == r.count(code) == int((r.status == code).sum())
        assert code.label in IK_SUMMARY_COLUMNS
    assert summ["frames"] == int(r.frames.sum())
    table = ik_summary_table([r], 1, ["walk"])
    assert int(table.loc[0, "max_iterations"]) == int((r.status[1] == Status.MAX_ITERATIONS).sum())
    # the per-frame CSV writes the labels; reading them back gives the codes
    write_ik_outputs(r, toy, tmp_path, ["a", "b"])
    for s, stem in enumerate(("a", "b")):
        n = int(r.frames[s])
        back = pd.read_csv(tmp_path / f"{stem}_ik_frames.csv")["status"]
        codes = torch.tensor([Status[v.upper()] for v in back], dtype=STATUS_DTYPE)
        assert torch.equal(codes, r.status[s, :n])
    # solved = converged or stopped at the limit: exactly the frames with coordinates
    has_q = torch.isfinite(r.coordinates).all(-1)
    assert torch.equal(r.solved, has_q) and torch.equal(is_solved(r.status), has_q)


def test_status_enum_values_are_the_file_contract():
    """The codes and labels are what results and files hold: changing them changes outputs."""
    assert [(s.name, int(s), s.label) for s in Status] == [
        ("CONVERGED", 0, "converged"),
        ("MAX_ITERATIONS", 1, "max_iterations"),
        ("TOO_FEW_MARKERS", 2, "too_few_markers"),
        ("STALLED", 3, "stalled"),
        ("PADDING", -1, "padding"),
    ]
    assert Status.NOT_ATTEMPTED is Status.PADDING
    t = torch.full((3,), Status.TOO_FEW_MARKERS, dtype=STATUS_DTYPE)
    assert bool((t == Status.TOO_FEW_MARKERS).all()) and Status(int(t[0])) is Status.TOO_FEW_MARKERS
