"""Did a marker move between the static and a motion trial?  Rigid-distance consistency.

Spec §2: "once the static trial has been recorded, you must be careful not to
move any of the markers on the subject (except for removing them completely)" --
the static trial defines every marker's offset.  Markers on one rigid body of
the model (one segment, or segments welded to it by joints without free
coordinates, e.g. clavicle and thorax) keep their mutual distances up to skin
motion; a distance that changes by centimetres between the static and a motion
trial means a marker was moved, re-stuck or swapped.  Per subject, trial and
marker pair: the median distance over the static frames and over the trial's
frames (both markers valid), and the change.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch

__all__ = ["rigid_groups", "rigidity_table", "RIGIDITY_COLUMNS"]

RIGIDITY_COLUMNS = ["trial", "body", "marker_a", "marker_b", "static_mm", "trial_mm", "change_mm", "frames"]


def rigid_groups(model, free: torch.Tensor) -> list[int]:
    """Per segment: index of the rigid body it belongs to (segments joined by joints whose
    steps have no free coordinate share one body); ``free (C,)`` bool."""
    seg = model.segment_index
    coord = model.coordinate_index
    body = list(range(len(model.segments)))
    for j in model.joints:
        moving = any(t.coordinate is not None and bool(free[coord[t.coordinate]]) for t in j.transforms)
        if not moving:
            body[seg[j.child]] = body[seg[j.parent]]
    return body


def _median_distance(P: np.ndarray, M: np.ndarray, a: np.ndarray, b: np.ndarray):
    """``P (F, M, 3)``, ``M (F, M)``: median |P_a - P_b| per pair over frames with both valid."""
    d = np.linalg.norm(P[:, a] - P[:, b], axis=-1)
    ok = M[:, a] & M[:, b]
    d = np.where(ok, d, np.nan)
    with np.errstate(all="ignore"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(d, axis=0), ok.sum(0)


def rigidity_table(scaled, batch, s: int) -> pd.DataFrame:
    """Inter-marker distances within each rigid body, static vs each motion trial (mm)."""
    model = scaled.model
    cols = scaled.batch_columns(batch)[s].numpy()
    body = rigid_groups(model, scaled.free[s])
    seg = model.segment_index
    have = np.nonzero(cols >= 0)[0]
    st = batch.static.subject(s)
    if st is None or have.size < 2:
        return pd.DataFrame(columns=RIGIDITY_COLUMNS)
    Ps, Ms = st.positions[:, cols[have]], st.mask[:, cols[have]]
    mb = np.array([body[seg[model.markers[m].segment]] for m in have])
    ia, ib = np.triu_indices(have.size, 1)
    same = mb[ia] == mb[ib]
    ia, ib = ia[same], ib[same]
    if not ia.size:
        return pd.DataFrame(columns=RIGIDITY_COLUMNS)
    d_static, n_static = _median_distance(Ps, Ms, ia, ib)
    names = [model.markers[m].name for m in have]
    body_name = [model.segments[b].name for b in mb]
    rows = []
    for t, tb in enumerate(batch.motions):
        if not bool(tb.present[s]):
            continue
        tr = tb.subject(s)
        trial = Path(tb.paths[s]).stem if tb.paths[s] is not None else f"trial{t}"
        d_trial, n_trial = _median_distance(tr.positions[:, cols[have]], tr.mask[:, cols[have]], ia, ib)
        for k in range(ia.size):
            if n_static[k] == 0 or n_trial[k] == 0:
                continue
            rows.append(
                (
                    trial,
                    body_name[ia[k]],
                    names[ia[k]],
                    names[ib[k]],
                    1e3 * d_static[k],
                    1e3 * d_trial[k],
                    1e3 * (d_trial[k] - d_static[k]),
                    int(n_trial[k]),
                )
            )
    return pd.DataFrame(rows, columns=RIGIDITY_COLUMNS)
