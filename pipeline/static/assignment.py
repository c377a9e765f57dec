"""Small dense geometry helpers for the mapping assistant: optimal assignment, similarity fit.

* :func:`linear_assignment` -- the rectangular linear assignment problem (minimum
  total cost, each row to a distinct column), by shortest augmenting paths with
  dual variables (Jonker & Volgenant 1987, "A shortest augmenting path algorithm
  for dense and sparse linear assignment problems", Computing 38:325-340; the
  rectangular form of Crouse 2016, IEEE TAES 52:1679-1696).  O(n^2 m) with the
  inner scans vectorised in numpy: a 130 x 260 problem takes a few milliseconds.
  scipy is not a dependency of the project, so it is written here.
* :func:`similarity_transform` -- the least-squares similarity ``y ~ s R x + t``
  with a *proper* rotation (Umeyama 1991, IEEE TPAMI 13:376-380).  The sign
  correction is what tells left from right: a mirror image is not reachable.
"""

from __future__ import annotations

import numpy as np

__all__ = ["linear_assignment", "similarity_transform"]


def linear_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns of a minimum-cost assignment of ``cost (n, m)``.

    Every row gets a column when ``n <= m`` (every column a row when ``n > m``);
    returns ``(rows, cols)`` sorted by row, like scipy's ``linear_sum_assignment``.
    Costs must be finite.
    """
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2:
        raise ValueError(f"cost must be 2-D, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("cost must be finite")
    if c.shape[0] > c.shape[1]:
        cols, rows = linear_assignment(c.T)
        order = np.argsort(rows)
        return rows[order], cols[order]
    n, m = c.shape
    u = np.zeros(n)
    v = np.zeros(m)
    col4row = np.full(n, -1, dtype=np.int64)
    row4col = np.full(m, -1, dtype=np.int64)
    for cur in range(n):
        shortest = np.full(m, np.inf)
        path = np.full(m, -1, dtype=np.int64)
        in_rows = np.zeros(n, dtype=bool)
        done = np.zeros(m, dtype=bool)
        i, min_val, sink = cur, 0.0, -1
        while sink < 0:
            in_rows[i] = True
            r = min_val + c[i] - u[i] - v
            better = ~done & (r < shortest)
            shortest[better] = r[better]
            path[better] = i
            cand = np.where(done, np.inf, shortest)
            low = cand.min()
            ties = np.flatnonzero(cand == low)
            free = ties[row4col[ties] < 0]  # prefer a free column: ends the search
            j = int(free[0] if free.size else ties[0])
            min_val = float(low)
            done[j] = True
            if row4col[j] < 0:
                sink = j
            else:
                i = int(row4col[j])
        # dual update keeps reduced costs >= 0 (optimality certificate)
        u[cur] += min_val
        others = in_rows.copy()
        others[cur] = False
        u[others] += min_val - shortest[col4row[others]]
        v[done] -= min_val - shortest[done]
        j = sink
        while True:  # augment along the path
            i = int(path[j])
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return np.arange(n), col4row.copy()


def similarity_transform(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None, *, scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` minimising ``sum w |y - (s R x + t)|^2`` over proper rotations R.

    ``x``, ``y`` ``(n, 3)``; ``weights (n,)`` >= 0 (default 1).  ``scale=False`` fixes s = 1.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=float)
    W = w.sum()
    if W <= 0:
        raise ValueError("weights sum to zero")
    mx = (w[:, None] * x).sum(0) / W
    my = (w[:, None] * y).sum(0) / W
    xc, yc = x - mx, y - my
    cov = (w[:, None] * yc).T @ xc / W
    U, S, Vt = np.linalg.svd(cov)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ np.diag(d) @ Vt
    var = (w * (xc**2).sum(1)).sum() / W
    s = float((S * d).sum() / var) if scale and var > 0 else 1.0
    t = my - s * R @ mx
    return s, R, t
