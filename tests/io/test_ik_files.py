"""The fast all-float CSV writer of the per-marker error tables equals pandas' to_csv."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.io.ik_files import _numeric_csv


def test_numeric_csv_is_byte_identical_to_pandas(tmp_path):
    rng = np.random.default_rng(3)
    a = rng.normal(0, 50, (57, 6))
    a[rng.random(a.shape) < 0.2] = np.nan
    a[0, 0], a[1, 1] = 0.0, -0.00004  # zero and a value that rounds to -0.0000
    cols = ["time", "R.Knee", "Head Top", 'odd,"name"', "nan", "x"]
    _numeric_csv(tmp_path / "fast.csv", cols, a, "%.4f")
    pd.DataFrame(a, columns=cols).to_csv(tmp_path / "pandas.csv", index=False, float_format="%.4f")
    assert (tmp_path / "fast.csv").read_bytes() == (tmp_path / "pandas.csv").read_bytes()
    back = pd.read_csv(tmp_path / "fast.csv")
    assert list(back.columns) == cols
    assert np.array_equal(np.isnan(back.to_numpy()), np.isnan(a))
