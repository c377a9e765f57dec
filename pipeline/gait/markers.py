"""The marker tracks gait analysis needs, picked once per trial: :class:`GaitMarkers`.

By keyword (``configs/markers.toml``): heel ``RHeel``/``LHeel``; toe ``RToe``/``LToe``
(else the midpoint of ``RMedFoot`` and ``RLatFoot``); pelvis ``RASIS``, ``LASIS``,
``VSacral``, ``RPSIS``, ``LPSIS``.  Positions are in the session's model-aligned lab
frame (+Y up, :mod:`pipeline.io.lab_frame`), metres, NaN where missing.

Derived tracks:

* ``posterior`` -- the sacral marker, else the midpoint of the PSIS markers: the
  reference point of Zeni et al. (2008); else the centroid of whatever pelvis
  markers exist (``pelvis``);
* ``anterior`` -- the horizontal unit vector the subject faces, per frame: from the
  pelvis (ASIS midpoint minus the posterior point) when both exist, else from the feet
  (heel -> toe, both feet averaged), low-passed at 0.5 Hz so gait oscillations do not
  turn it; it follows turns at the end of a walkway.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .signals import fill_gaps, lowpass

__all__ = ["GaitMarkers", "gait_markers", "SIDES", "VERTICAL", "nanmean"]

SIDES = ("right", "left")
VERTICAL = 1  # +Y is up after the session's vertical rotation
_PREFIX = {"right": "R", "left": "L"}
_HEADING_HZ = 0.5


@dataclass(frozen=True, eq=False)
class GaitMarkers:
    """Per-trial tracks (F frames): ``heel[side]``, ``toe[side]`` ``(F, 3)`` or None; ``pelvis``,
    ``posterior``, ``anterior`` ``(F, 3)`` or None; ``rate`` (Hz), ``first_frame`` (1-based);
    ``anterior_source`` = "pelvis" | "feet" | None; ``sources`` = keyword(s) used per track."""

    heel: Mapping[str, np.ndarray | None]
    toe: Mapping[str, np.ndarray | None]
    pelvis: np.ndarray | None
    posterior: np.ndarray | None
    anterior: np.ndarray | None
    anterior_source: str | None
    rate: float
    first_frame: int
    n_frames: int
    sources: Mapping[str, str]

    def times(self) -> np.ndarray:
        """``(F,)`` seconds on the trial clock (frame 1 at 0 s)."""
        return (self.first_frame - 1 + np.arange(self.n_frames)) / float(self.rate)


def _mean(tracks: Sequence[np.ndarray]) -> np.ndarray | None:
    """Mean of ``(F, 3)`` tracks where all are present (NaN elsewhere); None without tracks."""
    if not tracks:
        return None
    return np.mean(np.stack(tracks), axis=0)  # NaN propagates: all must be present


def nanmean(x: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmean`` without the all-NaN-slice warning (such slices are NaN)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x, axis=axis)


def _unit_horizontal(v: np.ndarray, rate: float) -> np.ndarray | None:
    """``(F, 3)`` horizontal unit vectors of ``v`` smoothed at 0.5 Hz (NaN where unknown)."""
    h = np.array(v, dtype=np.float64, copy=True)
    h[:, VERTICAL] = 0.0
    h = fill_gaps(h, int(2 * rate))
    if rate > 2 * _HEADING_HZ:
        h = lowpass(h, _HEADING_HZ, rate)
    n = np.linalg.norm(h, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(n > 1e-6, h / n, np.nan)
    return u if np.isfinite(u).any() else None


def gait_markers(
    positions: np.ndarray, keywords: Sequence[str | None], rate: float, first_frame: int = 1
) -> GaitMarkers:
    """Pick the tracks from ``positions (F, K, 3)`` (NaN = missing) whose columns carry ``keywords``."""
    col = {k: i for i, k in enumerate(keywords) if k is not None}
    F = positions.shape[0]
    sources: dict[str, str] = {}

    def get(*kws: str) -> np.ndarray | None:
        if not all(k in col for k in kws):
            return None
        tr = [positions[:, col[k]] for k in kws]
        if not any(np.isfinite(t).all(axis=1).any() for t in tr):
            return None
        return _mean(tr)

    heel: dict[str, np.ndarray | None] = {}
    toe: dict[str, np.ndarray | None] = {}
    for side in SIDES:
        p = _PREFIX[side]
        heel[side] = get(f"{p}Heel")
        if heel[side] is not None:
            sources[f"heel_{side}"] = f"{p}Heel"
        toe[side] = get(f"{p}Toe")
        if toe[side] is not None:
            sources[f"toe_{side}"] = f"{p}Toe"
        else:
            toe[side] = get(f"{p}MedFoot", f"{p}LatFoot")
            if toe[side] is not None:
                sources[f"toe_{side}"] = f"{p}MedFoot+{p}LatFoot"
    posterior = get("VSacral")
    if posterior is not None:
        sources["posterior"] = "VSacral"
    else:
        posterior = get("RPSIS", "LPSIS")
        if posterior is not None:
            sources["posterior"] = "RPSIS+LPSIS"
    asis = get("RASIS", "LASIS")
    pel = [positions[:, col[k]] for k in ("RASIS", "LASIS", "VSacral", "RPSIS", "LPSIS") if k in col]
    pelvis = None
    if pel:
        pelvis = nanmean(np.stack(pel), axis=0)
        if not np.isfinite(pelvis).any():
            pelvis = None
    anterior, a_source = None, None
    if asis is not None and posterior is not None:
        anterior = _unit_horizontal(asis - posterior, rate)
        a_source = "pelvis" if anterior is not None else None
    if anterior is None:
        feet = [t - h for t, h in ((toe[s], heel[s]) for s in SIDES) if t is not None and h is not None]
        if feet:
            anterior = _unit_horizontal(nanmean(np.stack(feet), axis=0), rate)
            a_source = "feet" if anterior is not None else None
    return GaitMarkers(
        heel=heel,
        toe=toe,
        pelvis=pelvis,
        posterior=posterior if posterior is not None else pelvis,
        anterior=anterior,
        anterior_source=a_source,
        rate=float(rate),
        first_frame=int(first_frame),
        n_frames=int(F),
        sources=sources,
    )
