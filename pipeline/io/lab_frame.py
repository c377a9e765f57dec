"""Lab vertical axis: rotate each session so that "up" is the models' +Y.

Labs differ: OpenSim/SIMM data are Y-up (SIMM's default ``GROUND_PLANE_XZ``),
Vicon Nexus writes Z-up.  The Mocap Models are Y-up with a root joint whose
rotation sequence (tilt, list, rotation) is singular at 90 deg of list, so Z-up
data would sit in gimbal lock.  Each session therefore gets one proper
rotation ``R`` (lab -> model-aligned frame) applied to all its trials.

``vertical = "auto"`` (default) finds up from the static trial: the mean of the
upper-body/pelvis markers minus the mean of the foot/ankle markers (by
keyword), snapped to the nearest lab axis; the C3D POINT:Y_SCREEN parameter
(e.g. ``+Z``) is used when the markers do not decide, and a disagreement
between the two is a warning.  ``"+x" ... "-z"`` force an axis, ``"none"``
keeps the lab frame.  The rotation keeps horizontal axes (a quarter turn about
a horizontal axis), so walking directions stay readable.

Two frames therefore exist, and every output says which it uses
(``docs/architecture.md``, "Frames"):

* the **lab frame** -- the file's own coordinates, what the lab's software shows; every
  position written as "lab" (joint centres, static and fitted marker positions) is in it;
* the **model frame** -- the session after the rotation (Y up), in which the models,
  the static fit and IK work; ``.mot`` pelvis translations are in it.

``model = R lab`` and ``lab = R^T model`` with the session's :class:`LabFrame`
(``rotation`` R), which also records the detected axis, how it was found and from which
trial (``static_report.json``, the manifest, report.html).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from .trial import Trial

__all__ = [
    "VERTICAL_CHOICES",
    "LabFrame",
    "rotation_to_y_up",
    "detect_vertical",
    "rotate_trial",
    "align_vertical",
]

#: lab axis -> rotation (as rows) mapping that axis onto +Y, right-handed
_ROT = {
    "+y": np.eye(3),
    "-y": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "+z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # (x, y, z) -> (x, z, -y)
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # (x, y, z) -> (x, -z, y)
    "+x": np.array([[0, -1.0, 0], [1, 0, 0], [0, 0, 1]]),  # (x, y, z) -> (-y, x, z)
    "-x": np.array([[0, 1.0, 0], [-1, 0, 0], [0, 0, 1]]),  # (x, y, z) -> (y, -x, z)
}
VERTICAL_CHOICES = ("auto", "none", *_ROT)

_UPPER = (
    "HeadTop",
    "HeadFront",
    "HeadRear",
    "RShoulder",
    "LShoulder",
    "RASIS",
    "LASIS",
    "VSacral",
    "RPSIS",
    "LPSIS",
)
_LOWER = ("RHeel", "LHeel", "RToe", "LToe", "RAnkleLat", "LAnkleLat", "RAnkleMed", "LAnkleMed")


@dataclass(frozen=True, eq=False)
class LabFrame:
    """The vertical rotation of one session: ``rotation`` ``(3, 3)`` R, lab -> model frame
    (``model = R lab``); ``axis`` the lab's up axis (``"+z"``; None when no axis was found
    and the frame was kept); ``source`` how it was chosen (``"markers"``, ``"c3d
    POINT:Y_SCREEN"``, ``"configuration"``, ``"none"`` = ``vertical = "none"``, or
    ``"undetected"``); ``trial`` the trial it was found from (the static); ``reason`` the
    explanation written in the warnings."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    axis: str | None = None
    source: str = "none"
    trial: Path | None = None
    reason: str = ""

    @property
    def rotated(self) -> bool:
        return not np.allclose(self.rotation, np.eye(3))

    def to_model(self, lab: np.ndarray) -> np.ndarray:
        """Lab-frame points ``(..., 3)`` -> model frame."""
        return np.asarray(lab) @ self.rotation.T

    def to_lab(self, model: np.ndarray) -> np.ndarray:
        """Model-frame points ``(..., 3)`` -> the file's lab frame."""
        return np.asarray(model) @ self.rotation

    def to_dict(self) -> dict:
        """JSON-ready record (static_report.json, the manifest)."""
        return {
            "vertical_axis": self.axis,
            "source": self.source,
            "from_trial": None if self.trial is None else str(self.trial),
            "rotation_lab_to_model": [[float(x) for x in row] for row in self.rotation],
            "rotated": self.rotated,
            "reason": self.reason,
            "convention": "model = R @ lab, lab = R.T @ model (column vectors, metres)",
        }


def rotation_to_y_up(axis: str) -> np.ndarray:
    """``(3, 3)`` rotation taking lab axis ``axis`` (``"+z"`` ...) to +Y."""
    try:
        return _ROT[axis.lower()].copy()
    except KeyError:
        raise ConfigError(f"vertical axis must be one of {VERTICAL_CHOICES}, not {axis!r}") from None


def _screen_axis(trial: Trial) -> str | None:
    """C3D POINT:Y_SCREEN (the screen's up direction), e.g. ``"+Z"`` -> ``"+z"``."""
    v = trial.metadata.get("y_screen")
    if isinstance(v, str) and v.strip().lower() in _ROT:
        return v.strip().lower()
    return None


def detect_vertical(trial: Trial) -> tuple[str | None, str]:
    """(axis or None, explanation) for a static trial (see the module docstring)."""
    axis, _, why = _detect(trial)
    return axis, why


def _detect(trial: Trial) -> tuple[str | None, str, str]:
    """(axis or None, source, explanation)."""
    kw = list(trial.keywords)

    def centroid(group):
        cols = [i for i, k in enumerate(kw) if k in group]
        if not cols:
            return None
        with np.errstate(all="ignore"):
            pts = trial.positions[:, cols].reshape(-1, 3)
            pts = pts[np.isfinite(pts).all(1)]
        return pts.mean(0) if len(pts) else None

    hi, lo = centroid(_UPPER), centroid(_LOWER)
    screen = _screen_axis(trial)
    if hi is None or lo is None or np.linalg.norm(hi - lo) < 0.2:
        if screen is not None:
            return screen, "c3d POINT:Y_SCREEN", f"vertical {screen} from the C3D POINT:Y_SCREEN parameter"
        return None, "undetected", "no pelvis/upper-body and foot markers to find the vertical"
    up = hi - lo
    i = int(np.argmax(np.abs(up)))
    axis = ("+" if up[i] > 0 else "-") + "xyz"[i]
    tilt = math.degrees(math.acos(min(1.0, abs(up[i]) / np.linalg.norm(up))))
    why = f"vertical {axis} from the markers (body axis {tilt:.0f} deg from it)"
    if screen is not None and screen != axis:
        why += f"; C3D POINT:Y_SCREEN says {screen} -- markers win"
    return axis, "markers", why


def rotate_trial(trial: Trial, R: np.ndarray) -> Trial:
    """``trial`` with positions (and position-like derived points) rotated by ``R``."""
    if np.allclose(R, np.eye(3)):
        return trial
    meta = dict(trial.metadata)
    meta["lab_rotation"] = R
    derived = meta.get("derived_points")
    if derived:
        types = meta.get("derived_point_types", {})
        meta["derived_points"] = {
            n: (v @ R.T if types.get(n) in ("bone", "centre_of_mass") else v) for n, v in derived.items()
        }
    return trial.replace(positions=trial.positions @ R.T, metadata=meta)


def align_vertical(static: Trial, motions, choice: str, warnings: list[str]):
    """Rotate every trial of a session so the lab's up axis becomes +Y.

    ``choice`` is ``[session] vertical``.  Returns ``(static, motions, LabFrame)``; adds a
    warning when the trials are rotated or when no axis could be found.
    """
    if choice == "none":
        return static, motions, LabFrame(source="none", trial=static.path, reason="[session] vertical = none")
    if choice == "auto":
        axis, source, why = _detect(static)
        if axis is None:
            warnings.append(
                f"{static.path.name}: {why}; lab frame kept as is (set [session] vertical to be explicit)"
            )
            return static, motions, LabFrame(source=source, trial=static.path, reason=why)
    else:
        axis, source, why = choice, "configuration", f"vertical {choice} from the configuration"
    R = rotation_to_y_up(axis)
    if axis != "+y":
        warnings.append(f"{static.path.name}: {why}; trials rotated so that up is +Y")
    frame = LabFrame(rotation=R, axis=axis, source=source, trial=static.path, reason=why)
    return rotate_trial(static, R), tuple(rotate_trial(t, R) for t in motions), frame
