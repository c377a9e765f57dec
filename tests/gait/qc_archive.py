"""A synthetic "Plug-in-Gait lab" archive with planted marker-placement faults (clinical QC tests).

Every subject uses the sample archive's second layout (Vicon-style names, C3D, personal.dat
with knee and ankle widths, no medial knee/ankle markers) and wears Plug-in-Gait's thigh and
tibia wands (the model's ``RTHI`` / ``RTIB``, in the knee's frontal plane) instead of the
spec's R.Thigh / R.Shank: with ``[static] knee_method = "pig"`` the wand defines the knee
flexion axis, as in a Plug-in-Gait lab.  Faults (``FAULTS``):

* ``thigh_rotated`` -- the right thigh wand rotated 15 deg about the femur's long axis, in
  every trial (static included: nothing can calibrate it);
* ``static_moving`` -- the subject walks 6 cm forward, smoothly, during the static;
* ``asis_off`` -- the right ASIS marker 3 cm lateral of its landmark, in every trial.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch

from pipeline.synth import ARCHIVE_OPTIONS, ARCHIVE_PLANS, make_subjects, write_session
from pipeline.synth.faults import misplace_marker

OPTIONS = dataclasses.replace(
    ARCHIVE_OPTIONS, static_frames=80, motion_frames=250, motions=1
)  # gaps <= 25 frames
PIG_LAB = ARCHIVE_PLANS[1]  # short names, C3D, personal.dat, no medial knee/ankle markers
MARKERS = "clinical+RTHI+LTHI+RTIB+LTIB"
REMOVE = PIG_LAB.remove + "+RThigh+LThigh+RShank+LShank"
#: the model's RTHI offset (femur frame), rotated about the femur's long axis (+Y)
_THIGH = np.array([0.0, -0.30, 0.08])
PIG_CONFIG = '[static]\nknee_method = "pig"\nankle_method = "pig"\n'


def _rotated_about_y(offset, deg: float) -> tuple[float, float, float]:
    a = math.radians(deg)
    x, _, z = offset
    return (x * math.cos(a) + z * math.sin(a) - x, 0.0, -x * math.sin(a) + z * math.cos(a) - z)


FAULTS = {
    "thigh_rotated": ("RTHI", _rotated_about_y(_THIGH, 15.0)),
    "asis_off": ("R.ASIS", (0.0, 0.0, 0.03)),  # pelvis frame: +Z is lateral on the right
}


def _moving_static(subj, s: int, metres: float = 0.06):
    """Subject ``s`` drifts ``metres`` forward (+X, smoothstep) during the static trial."""
    st = subj.trials[0]
    F = st.positions.shape[1]
    u = torch.linspace(0.0, 1.0, F, dtype=st.positions.dtype)
    drift = metres * (3 * u**2 - 2 * u**3)
    pos = st.positions.clone()
    pos[s, :, :, 0] += drift[:, None] * st.mask[s]
    return dataclasses.replace(subj, trials=(dataclasses.replace(st, positions=pos),) + subj.trials[1:])


def write_pig_lab(root: Path, n: int = 8, *, seed: int = 31, faults: dict | None = None) -> list[Path]:
    """``n`` sessions under ``root``; ``faults = {subject index: fault name}`` (module docstring)."""
    subj = make_subjects("full_body", n, seed, options=OPTIONS, markers=MARKERS, remove=REMOVE)
    for s, fault in (faults or {}).items():
        if fault == "static_moving":
            subj = _moving_static(subj, s)
        else:
            marker, delta = FAULTS[fault]
            subj = misplace_marker(subj, s, marker, delta)
    root.mkdir(parents=True, exist_ok=True)
    folders = [write_session(root / subj.names[s], subj, s, PIG_LAB.layout) for s in range(n)]
    (root / "pig.toml").write_text(PIG_CONFIG, encoding="utf-8")
    return folders
