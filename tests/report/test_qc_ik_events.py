"""QC flags of the robust IK (issue 10): planted faults -> solve -> ``<stem>_ik_events.csv``
-> ``ik_event_check``; a clean trial gives no flag.

Each QC check of ``ik_event_check`` is driven by a planted fault in a synthetic full-body
trial written and read back through the files the dataset QC reads: a marker displaced by
0.8 m (``marker_outlier`` with the message a person needs), a left/right label swap over a
stretch of frames (``label_swap`` with the pair and the frames), knee ranges narrowed so
the knees rest on a bound (``coordinate_at_bound``).
"""

from __future__ import annotations

import dataclasses
import math

import pandas as pd
import pytest
import torch

from pipeline.ik import solve_ik
from pipeline.io.ik_files import write_ik_outputs
from pipeline.report.options import QCOptions
from pipeline.report.qc_checks import ik_event_check
from pipeline.synth import SynthOptions, make_subjects


@pytest.fixture(scope="module")
def trial():
    o = SynthOptions(static_frames=10, motion_frames=60, motions=1, gaps=0.0, noise_mm=0.5, dropout=0.0)
    sj = make_subjects("full_body", 1, 11, options=o)
    tr = sj.motions[0]
    kw = {"scale": sj.scale[0], "offsets": sj.offsets[0], "active": sj.active[0]}
    return sj.compiled, tr.positions[0].clone(), tr.mask[0].clone(), kw


def _flags(tmp_path, model, Y, mask, kw, stem="walk03"):
    r = solve_ik(model, Y, mask, **kw)
    m = model.model if hasattr(model, "model") else model
    write_ik_outputs(r, m, tmp_path, [stem])
    ev = pd.read_csv(tmp_path / f"{stem}_ik_events.csv").assign(session="S01", subject="P01", trial=stem)
    table, flags = ik_event_check(ev, QCOptions())
    return r, table, flags


def test_clean_trial_no_flag(tmp_path, trial):
    model, Y, mask, kw = trial
    _, table, flags = _flags(tmp_path, model, Y, mask, kw)
    assert flags.empty, flags["message"].tolist()
    assert not table["flagged"].any() if len(table) else True


def test_displaced_marker_flagged_with_its_message(tmp_path, trial):
    model, Y, mask, kw = trial
    names = [mk.name for mk in model.model.markers]
    i = names.index("R.Thigh")
    Y = Y.clone()
    Y[5:, i] += torch.tensor([0.0, 0.8, 0.0], dtype=Y.dtype)  # from frame 6 on, 0.8 m up
    _, _, flags = _flags(tmp_path, model, Y, mask, kw)
    assert flags["check"].tolist() == ["marker_outlier"]
    f = flags.iloc[0]
    assert f["marker"] == "R.Thigh" and f["severity"] == "warning"
    msg = f["message"]
    assert "R.Thigh rejected in 92 % of the frames of walk03" in msg  # 55 of 60
    assert "mislabelled, moved or fell off" in msg and "check the labelling from frame 6" in msg


def test_label_swap_flagged_with_pair_and_frames(tmp_path, trial):
    model, Y, mask, kw = trial
    names = [mk.name for mk in model.model.markers]
    i, j = names.index("R.Heel"), names.index("L.Heel")
    Y = Y.clone()
    Y[20:40, i], Y[20:40, j] = Y[20:40, j].clone(), Y[20:40, i].clone()
    _, _, flags = _flags(tmp_path, model, Y, mask, kw)
    assert flags["check"].tolist() == ["label_swap"]
    f = flags.iloc[0]
    assert set(f["marker"].split("<->")) == {"R.Heel", "L.Heel"}
    assert "frames 21-40" in f["message"] and "[ik] fix_swaps" in f["message"]


def test_coordinate_at_bound_flagged(tmp_path, trial):
    model, Y, mask, kw = trial
    m = model.model
    coords = tuple(
        dataclasses.replace(c, range=(0.0, math.radians(5)), clamped=True)
        if c.name.startswith("knee_flexion")
        else c
        for c in m.coordinates
    )
    narrowed = dataclasses.replace(m, coordinates=coords)
    _, _, flags = _flags(tmp_path, narrowed, Y, mask, kw)
    at = flags[flags["check"] == "coordinate_at_bound"]
    assert {"knee_flexion_r", "knee_flexion_l"} <= set(at["segment"])
    assert all("bound" in m_ and "check the scaling" in m_ for m_ in at["message"])
