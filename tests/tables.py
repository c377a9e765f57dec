"""Comparing tables read back from different files (dataset vs CSV, rebuilt vs staged)."""

from __future__ import annotations

import numpy as np
import pandas as pd


def assert_same_table(a: pd.DataFrame, b: pd.DataFrame, *, rtol=1e-9, atol=0.0, what=""):
    """Column by column: numbers within tolerance (NaN = NaN), everything else as text."""
    assert list(a.columns) == list(b.columns), what
    assert len(a) == len(b), what
    for c in a.columns:
        x, y = a[c], b[c]
        if x.dtype.kind in "iuf" and y.dtype.kind in "iuf":
            np.testing.assert_allclose(
                x.to_numpy(float), y.to_numpy(float), rtol=rtol, atol=atol, err_msg=f"{what} {c}"
            )
        else:
            xs = [None if pd.isna(v) else str(v) for v in x]
            ys = [None if pd.isna(v) else str(v) for v in y]
            assert xs == ys, f"{what} {c}"
