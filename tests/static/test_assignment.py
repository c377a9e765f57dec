"""The mapping assistant's dense helpers: optimal assignment (against brute force) and the
proper-rotation similarity fit."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.static.assignment import linear_assignment, similarity_transform


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    st.integers(1, 5).flatmap(
        lambda n: st.tuples(
            st.just(n),
            st.integers(n, 7),
            st.integers(0, 2**31 - 1),
            st.booleans(),
        )
    )
)
def test_assignment_is_optimal(args):
    n, m, seed, ties = args
    rng = np.random.default_rng(seed)
    cost = rng.integers(0, 4, size=(n, m)).astype(float) if ties else rng.normal(size=(n, m))
    rows, cols = linear_assignment(cost)
    best = min(sum(cost[i, p[i]] for i in range(n)) for p in itertools.permutations(range(m), n))
    assert rows.tolist() == list(range(n)) and len(set(cols.tolist())) == n
    assert cost[rows, cols].sum() == pytest.approx(best, abs=1e-9)
    # the transposed problem: every column gets a row
    r2, c2 = linear_assignment(cost.T)
    assert cost.T[r2, c2].sum() == pytest.approx(best, abs=1e-9) and len(set(r2.tolist())) == n


def test_assignment_bad_input():
    with pytest.raises(ValueError, match="finite"):
        linear_assignment(np.array([[1.0, np.inf]]))
    with pytest.raises(ValueError, match="2-D"):
        linear_assignment(np.zeros(3))


def _rotation(rng) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_similarity_recovers_scale_rotation_translation():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(12, 3))
    R = _rotation(rng)
    y = 1.7 * x @ R.T + np.array([0.3, -2.0, 5.0])
    s, R2, t = similarity_transform(x, y)
    assert s == pytest.approx(1.7) and np.allclose(R2, R) and np.allclose(t, [0.3, -2.0, 5.0])
    s1, _, _ = similarity_transform(x, y, scale=False)
    assert s1 == 1.0


def test_similarity_never_mirrors():
    """A mirror image (left and right swapped) is not reachable: det R = +1 always."""
    rng = np.random.default_rng(5)
    x = rng.normal(size=(20, 3))
    y = x * np.array([1.0, 1.0, -1.0])
    _, R, _ = similarity_transform(x, y)
    assert np.linalg.det(R) == pytest.approx(1.0)
    s, R, t = similarity_transform(x, y)
    assert np.linalg.norm(s * x @ R.T + t - y) > 1.0  # the mirror cannot be fitted
