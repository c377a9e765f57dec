"""What the robust IK stages found in a trial, as rows a person (and the QC) can read.

:func:`trial_events` turns the per-frame tensors of one :class:`~pipeline.ik.IKResult` row
into :class:`IKEvent` s -- one per marker that was rejected in some frame, per label swap
(pair and stretch of frames), per stretch of frames whose joint angles jumped (flips), per
coordinate unwrapped by whole turns, per coordinate resting on a bound.  They are written
to ``<stem>_ik_events.csv`` (:mod:`pipeline.io.ik_files`), summarised in the IK summary and
turned into QC flags by :mod:`pipeline.report.qc_checks` (``marker_outlier``,
``label_swap``, ``ik_flip``, ``coordinate_at_bound``): nothing the robust solve did is only
a log line.  Frame numbers are 1-based positions in the solved frames of the trial.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..io.ik_files import EVENT_COLUMNS
from .robust import Reject

__all__ = ["IKEvent", "EVENT_KINDS", "EVENT_COLUMNS", "trial_events", "runs"]

EVENT_KINDS = ("marker_outlier", "label_swap", "flip", "wrap", "coordinate_at_bound")
#: detected stretches of one label swap separated by at most this many frames are one swap
_SWAP_GAP = 2
#: flip codes of ``IKResult.flip`` (pipeline.ik.api FLIP_FIXED / FLIP_KEPT)
_FLIP_FIXED, _FLIP_KEPT = 1, 2

_REASON = {
    Reject.RESIDUAL: "far from the model",
    Reject.FROZEN: "frozen at one position",
    Reject.ORIGIN: "at the lab origin (0, 0, 0)",
    Reject.DUPLICATE: "at the same position as another marker",
}


@dataclass(frozen=True)
class IKEvent:
    """One finding of the robust IK stages in one trial.

    kind: one of :data:`EVENT_KINDS`; names: the markers (outlier: one, swap: the pair) or
    coordinates concerned; first, last: 0-based frame indices (first and last frame
    affected); frames: frames affected; fraction: of the frames the marker was seen in
    (outliers) or of the solved frames (the others); fixed: the outputs carry the fix (a
    swap re-solved with the labels exchanged, a flip re-solved, a coordinate unwrapped);
    detail: what was found, in words; message: what a person should check.
    """

    trial: str
    kind: str
    names: tuple[str, ...]
    first: int
    last: int
    first_time: float
    last_time: float
    frames: int
    fraction: float
    fixed: bool
    detail: str
    message: str

    def row(self) -> dict:
        """The ``<stem>_ik_events.csv`` row (1-based frame numbers)."""
        return {
            "trial": self.trial,
            "kind": self.kind,
            "names": ";".join(self.names),
            "first_frame": self.first + 1,
            "last_frame": self.last + 1,
            "first_time_s": self.first_time,
            "last_time_s": self.last_time,
            "frames": self.frames,
            "fraction": self.fraction,
            "fixed": self.fixed,
            "detail": self.detail,
            "message": self.message,
        }


def runs(flag: np.ndarray, gap: int = 0) -> list[tuple[int, int]]:
    """``[(first, last), ...]`` of the stretches where ``flag (F,)`` is True, stretches
    separated by at most ``gap`` False frames merged."""
    idx = np.flatnonzero(flag)
    if not idx.size:
        return []
    out = []
    start = prev = int(idx[0])
    for i in idx[1:].tolist():
        if i - prev > gap + 1:
            out.append((start, prev))
            start = i
        prev = i
    out.append((start, prev))
    return out


def _frames_text(a: int, b: int) -> str:
    return f"frame {a + 1}" if a == b else f"frames {a + 1}-{b + 1}"


def trial_events(result, s: int) -> list[IKEvent]:
    """Every :class:`IKEvent` of row ``s`` of ``result`` (an :class:`~pipeline.ik.IKResult`)."""
    n = int(result.frames[s])
    trial = result.subject_names[s]
    if n == 0:
        return []
    t = result.time[s, :n].double().cpu().numpy()
    markers, coords = result.marker_names, result.coordinate_names
    solved = result.solved[s, :n].cpu().numpy()
    n_solved = max(int(solved.sum()), 1)
    out: list[IKEvent] = []

    def ev(kind, names, a, b, frames, fraction, fixed, detail, message):
        out.append(
            IKEvent(
                trial,
                kind,
                tuple(names),
                a,
                b,
                float(t[a]),
                float(t[b]),
                frames,
                fraction,
                fixed,
                detail,
                message,
            )
        )

    # markers rejected in some frames
    rej = result.rejected[s, :n].cpu().numpy()
    seen = np.isfinite(result.residuals[s, :n].double().cpu().numpy())
    res_mm = result.residuals[s, :n].double().cpu().numpy() * 1e3
    for m in np.flatnonzero((rej != 0).any(0)).tolist():
        frames = np.flatnonzero(rej[:, m] != 0)
        k = int(frames.size)
        n_seen = max(int(seen[:, m].sum()), k)
        codes, counts = np.unique(rej[frames, m], return_counts=True)
        parts = []
        for c, cnt in sorted(zip(codes.tolist(), counts.tolist()), key=lambda x: -x[1]):
            why = _REASON[Reject(c)]
            if c == Reject.RESIDUAL:
                d = res_mm[frames, m][rej[frames, m] == c]
                why += f" (median {np.nanmedian(d):.0f} mm)" if np.isfinite(d).any() else ""
            parts.append(f"{why}: {cnt} frame(s)")
        a, b = int(frames[0]), int(frames[-1])
        pct = 100.0 * k / n_seen
        ev(
            "marker_outlier",
            [markers[m]],
            a,
            b,
            k,
            k / n_seen,
            False,
            "; ".join(parts),
            f"{markers[m]} rejected in {pct:.0f} % of the {n_seen} frames it was seen in "
            f"({_frames_text(a, b)}; {'; '.join(parts)}): mislabelled, moved or fell off -- "
            f"check its labelling from frame {a + 1} (t = {t[a]:.3f} s)",
        )
    # label swaps
    sw = result.swapped[s, :n].long().cpu().numpy()
    src = result.source[s, :n].long().cpu().numpy()
    ident = np.arange(len(markers))
    pairs = sorted({(min(m, int(sw[f, m])), max(m, int(sw[f, m]))) for f, m in zip(*np.nonzero(sw >= 0))})
    for a_m, b_m in pairs:
        hit = sw[:, a_m] == b_m
        for a, b in runs(hit, _SWAP_GAP):
            k = int(hit[a : b + 1].sum())
            fixed = bool((src[a : b + 1][hit[a : b + 1], a_m] != ident[a_m]).all())
            pair = f"{markers[a_m]} and {markers[b_m]}"
            ev(
                "label_swap",
                [markers[a_m], markers[b_m]],
                a,
                b,
                k,
                k / n_solved,
                fixed,
                f"labels {pair} exchanged",
                f"labels {pair} exchanged in {_frames_text(a, b)} (t = {t[a]:.3f}-{t[b]:.3f} s, "
                f"{k} frame(s)) -- "
                + (
                    "the outputs fit them the other way round (fix_swaps); correct the labels in "
                    "the capture software"
                    if fixed
                    else "both left out of those frames; correct the labels (or set [ik] fix_swaps = true)"
                ),
            )
    # flips
    fl = result.flip[s, :n].cpu().numpy()
    for a, b in runs(fl != 0, 1):
        seg = fl[a : b + 1]
        fixed = not bool((seg == _FLIP_KEPT).any())
        k = int((seg != 0).sum())
        ev(
            "flip",
            [],
            a,
            b,
            k,
            k / n_solved,
            fixed,
            "re-solved from the neighbouring frames" if fixed else "joint angles jump between frames",
            (
                f"the solution flipped in {_frames_text(a, b)} (t = {t[a]:.3f} s) and was re-solved from "
                "the neighbouring frames"
                if fixed
                else f"joint angles jump between frames in {_frames_text(a, b)} (t = {t[a]:.3f} s): "
                "check the markers there (swapped or misplaced labels, a segment with too few markers)"
            ),
        )
    # coordinates unwrapped by whole turns
    wr = result.wrapped[s, :n].cpu().numpy()
    for c in np.flatnonzero(wr.any(0)).tolist():
        frames = np.flatnonzero(wr[:, c])
        a, b = int(frames[0]), int(frames[-1])
        ev(
            "wrap",
            [coords[c]],
            a,
            b,
            int(frames.size),
            frames.size / n_solved,
            True,
            "moved by whole turns for continuity (same pose)",
            f"{coords[c]} moved by whole turns in {frames.size} frame(s) so the angle is continuous",
        )
    # coordinates resting on a bound
    ab = result.at_bound[s, :n].cpu().numpy()
    q = result.coordinates[s, :n].double().cpu().numpy()
    for c in np.flatnonzero((ab != 0).any(0)).tolist():
        frames = np.flatnonzero(ab[:, c] != 0)
        side = "lower" if int(np.sign(ab[frames, c].sum())) < 0 else "upper"
        v = float(np.median(q[frames, c]))
        rot = bool(result.rotational[c])
        val = f"{math.degrees(v):.1f} deg" if rot else f"{v:.4f} m"
        k = int(frames.size)
        a, b = int(frames[0]), int(frames[-1])
        ev(
            "coordinate_at_bound",
            [coords[c]],
            a,
            b,
            k,
            k / n_solved,
            False,
            f"at its {side} bound ({val})",
            f"{coords[c]} rests on its {side} bound ({val}) in {100.0 * k / n_solved:.0f} % of the "
            "frames: the model (scaling, marker offsets, the coordinate's range) may not match the "
            "subject or the markers",
        )
    return out
