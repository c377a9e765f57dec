"""``IKResult``: what inverse kinematics returns for S subjects x F frames."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from .events import trial_events
from .status import SOLVER_OUTCOMES, Status, is_solved, status_labels

__all__ = ["IKResult"]

#: ``IKResult.flip`` codes as the per-frame CSV writes them
_FLIP_LABELS = {0: "", 1: "fixed", 2: "kept"}
#: the summary lists coordinates resting on a bound in at least this fraction of the frames
_MOST = 0.5


def _swap_counts(swapped: torch.Tensor, real: torch.Tensor) -> dict[tuple[int, int], int]:
    """``{(a, b): frames}`` of the label swaps found (a < b) over the real frames."""
    out: dict[tuple[int, int], int] = {}
    sw = swapped.long()
    for f_s, f_f, m in torch.nonzero(sw >= 0).tolist():
        b = int(sw[f_s, f_f, m])
        if b > m and bool(real[f_s, f_f]):
            out[(m, b)] = out.get((m, b), 0) + 1
    return out


@dataclass(frozen=True, eq=False)
class IKResult:
    """Inverse-kinematics output (an output boundary: NaN marks what has no value).

    Attributes (S subjects, F frames -- padded to the longest trial, C coordinates, M markers)
    ----------
    coordinates : ``(S, F, C)`` radians / metres; NaN for padding frames and frames
        that could not be solved (see ``status``).
    residuals : ``(S, F, M)`` distance model marker -> observed marker (m); NaN where
        the marker was not observed (or has weight 0).  Rejected markers keep theirs.
    rms, max_error : ``(S, F)`` over the observed markers that were not rejected (m),
        unweighted.
    cost : ``(S, F)`` final objective (weighted, normalised).
    iterations : ``(S, F)`` int32; ``status`` ``(S, F)`` int8, codes of
        :class:`~pipeline.ik.status.Status` (CONVERGED, MAX_ITERATIONS, TOO_FEW_MARKERS,
        STALLED; PADDING after a shorter trial).
    converged : ``(S, F)`` bool; solved ``(S, F)`` bool (converged or stopped at the
        iteration limit: has coordinates).
    unobservable : ``(S, F, C)`` bool: coordinate moved no observed marker in that
        frame and was held (at its start value) -- never silently frozen.
    init_disagreement : ``(S, F)`` bool: cold (Kabsch) and warm (previous frame)
        starts ended > ``disagreement_deg`` apart (only with ``warm_start``).
    rejected : ``(S, F, M)`` int8 :class:`~pipeline.ik.robust.Reject` code: why the sample
        was left out of that frame's solution (0 = used; residual beyond the frame's outlier
        threshold, frozen, at the lab origin, duplicate of another marker; docs/ik.md).
    swapped : ``(S, F, M)`` int16: the marker whose label marker m's was found exchanged
        with in that frame (-1: none); source ``(S, F, M)`` int16: the model marker whose
        observed data marker m was fitted to (itself, unless ``fix_swaps`` exchanged them).
    flip : ``(S, F)`` int8: 1 the frame was re-solved from a neighbour to remove a jump of
        its joint angles, 2 a jump above ``flip_deg`` stays (0 none); wrapped ``(S, F, C)``
        bool: coordinate moved by whole turns for continuity (same pose).
    at_bound : ``(S, F, C)`` int8: -1 / +1 an observable clamped coordinate rests on its
        lower / upper bound in that frame (0 not).
    events(s): what the robust stages found in row s (:mod:`pipeline.ik.events`).
    frames : ``(S,)`` real frame counts; time : ``(S, F)`` seconds (NaN padding).
    coordinate_names, marker_names, subject_names, rotational (C,) bool.
    """

    coordinates: torch.Tensor
    residuals: torch.Tensor
    rms: torch.Tensor
    max_error: torch.Tensor
    cost: torch.Tensor
    iterations: torch.Tensor
    status: torch.Tensor
    unobservable: torch.Tensor
    init_disagreement: torch.Tensor
    rejected: torch.Tensor
    swapped: torch.Tensor
    source: torch.Tensor
    flip: torch.Tensor
    wrapped: torch.Tensor
    at_bound: torch.Tensor
    frames: torch.Tensor
    time: torch.Tensor
    coordinate_names: tuple[str, ...]
    marker_names: tuple[str, ...]
    subject_names: tuple[str, ...]
    rotational: tuple[bool, ...]
    warnings: tuple[str, ...] = ()

    @property
    def converged(self) -> torch.Tensor:
        return self.status == Status.CONVERGED

    @property
    def solved(self) -> torch.Tensor:
        return is_solved(self.status)

    def count(self, status: Status) -> int:
        """Number of frames (all subjects) with ``status``."""
        return int((self.status == status).sum())

    def summary(self) -> dict:
        """Counts and error statistics over all real frames."""
        real = self.status != Status.PADDING
        st = {code.label: self.count(code) for code in SOLVER_OUTCOMES}
        rms = self.rms[real & torch.isfinite(self.rms)]
        rej = (self.rejected != 0) & real.unsqueeze(-1)
        seen = torch.isfinite(self.residuals) & real.unsqueeze(-1)
        n_rej, n_seen = rej.sum((0, 1)), seen.sum((0, 1)).clamp_min(1)
        swapped = (self.swapped >= 0) & real.unsqueeze(-1)
        solved = self.solved & real
        bound = ((self.at_bound != 0) & solved.unsqueeze(-1)).sum((0, 1)) / solved.sum().clamp_min(1)
        return {
            "frames": int(real.sum()),
            **st,
            "unobservable_coordinate_frames": int(self.unobservable.sum()),
            "init_disagreements": int(self.init_disagreement.sum()),
            "marker_rms_mm_mean": float(rms.mean() * 1e3) if rms.numel() else math.nan,
            "marker_rms_mm_max": float(rms.max() * 1e3) if rms.numel() else math.nan,
            "iterations_mean": float(self.iterations[real].float().mean()) if real.any() else math.nan,
            "rejected_samples": int(rej.sum()),
            "frames_with_rejections": int(rej.any(-1).sum()),
            "rejected_markers": "; ".join(
                f"{self.marker_names[m]} {100.0 * float(n_rej[m] / n_seen[m]):.1f} %"
                for m in torch.argsort(-n_rej.to(torch.float64), stable=True).tolist()
                if int(n_rej[m])
            ),
            "label_swap_frames": int(swapped.any(-1).sum()),
            "label_swaps": "; ".join(
                f"{self.marker_names[a]}<->{self.marker_names[b]} {k}"
                for (a, b), k in sorted(_swap_counts(self.swapped, real).items())
            ),
            "flip_frames": int(((self.flip != 0) & real).sum()),
            "coordinates_at_bound": "; ".join(
                f"{self.coordinate_names[c]} {100.0 * float(bound[c]):.0f} %"
                for c in torch.nonzero(bound >= _MOST).flatten().tolist()
            ),
        }

    def events(self, subject: int | str = 0) -> list:
        """The :class:`~pipeline.ik.events.IKEvent` s of one subject row."""
        s = self.subject_names.index(subject) if isinstance(subject, str) else int(subject)
        return trial_events(self, s)

    def select_markers(self, index, names=None) -> IKResult:
        """The result restricted to (and ordered as) the markers ``index (M',)`` (e.g. one
        subject's own markers, :meth:`pipeline.static.ScaledSubjects.own_marker_index`),
        optionally renamed to ``names`` (one per kept marker).  RMS and costs are
        unchanged (the dropped markers had no weight for that subject); the per-marker
        robust arrays (rejected, swapped, source) are restricted too, their marker indices
        renumbered (-1 where the partner was dropped)."""
        k = torch.as_tensor(np.asarray(index, dtype=np.int64))
        kept = tuple(self.marker_names[i] for i in k.tolist())
        new_of = torch.full((len(self.marker_names) + 1,), -1, dtype=torch.long)
        new_of[k] = torch.arange(k.numel())

        def renumber(t: torch.Tensor) -> torch.Tensor:
            sel = t[..., k].long()
            return torch.where(sel >= 0, new_of[sel.clamp_min(0)], sel).to(t.dtype)

        return dataclasses.replace(
            self,
            residuals=self.residuals[..., k],
            rejected=self.rejected[..., k],
            swapped=renumber(self.swapped),
            source=renumber(self.source),
            marker_names=tuple(names) if names is not None else kept,
        )

    def to_frame(self, subject: int | str = 0, *, degrees: bool = True):
        """pandas DataFrame for one subject: time, coordinates (deg for rotations), rms/max (mm),
        iterations, status, and one ``unobservable`` list column."""
        s = self.subject_names.index(subject) if isinstance(subject, str) else int(subject)
        n = int(self.frames[s])
        q = self.coordinates[s, :n].detach().cpu().numpy().copy()
        if degrees:
            rot = np.asarray(self.rotational, dtype=bool)
            q[:, rot] = np.degrees(q[:, rot])
        df = pd.DataFrame(q, columns=list(self.coordinate_names))
        df.insert(0, "time", self.time[s, :n].cpu().numpy())
        df["marker_rms_mm"] = self.rms[s, :n].cpu().numpy() * 1e3
        df["marker_max_mm"] = self.max_error[s, :n].cpu().numpy() * 1e3
        df["iterations"] = self.iterations[s, :n].cpu().numpy()
        df["status"] = status_labels(self.status[s, :n])
        un = self.unobservable[s, :n].cpu().numpy()
        names = np.asarray(self.coordinate_names)
        df["unobservable"] = [";".join(names[row]) for row in un]
        if bool(self.init_disagreement.any()):
            df["init_disagreement"] = self.init_disagreement[s, :n].cpu().numpy()
        mk = np.asarray(self.marker_names)
        rej = self.rejected[s, :n].cpu().numpy() != 0
        df["rejected"] = rej.sum(1)
        df["rejected_markers"] = [";".join(mk[row]) for row in rej]
        sw = self.swapped[s, :n].long().cpu().numpy()
        df["label_swap"] = [
            ";".join(f"{mk[a]}<->{mk[b]}" for a, b in enumerate(row.tolist()) if b > a) for row in sw
        ]
        df["flip"] = [_FLIP_LABELS[int(v)] for v in self.flip[s, :n].tolist()]
        ab = self.at_bound[s, :n].cpu().numpy() != 0
        df["at_bound"] = [";".join(names[row]) for row in ab]
        return df

    def marker_frame(self, subject: int | str = 0):
        """pandas DataFrame of per-marker residuals (mm) for one subject, frames x markers."""
        s = self.subject_names.index(subject) if isinstance(subject, str) else int(subject)
        n = int(self.frames[s])
        return pd.DataFrame(self.residuals[s, :n].cpu().numpy() * 1e3, columns=list(self.marker_names))
