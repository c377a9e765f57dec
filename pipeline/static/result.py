"""``ScaledSubjects``: what the static stage returns for S subjects (tensors + tables).

Subjects that could not be processed stay in the result (indices match the
batch) with ``ok[s] = False``, their error in ``errors[s]``, scale 1, model
offsets and the default pose; tables and writers refuse them.

Frames (``pipeline.io.lab_frame``): the tensors are in each subject's **model frame** (the
session after its vertical rotation, Y up), where the models live; every table column
named ``x, y, z`` or ``*_x, *_y, *_z`` without ``model_`` is in the **file's own lab
frame** (``lab = R^T model``, ``R = lab_frames[s].rotation``), the ``model_*`` columns in
the model frame.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from ..core.errors import PipelineError, SolverError
from ..io.lab_frame import LabFrame
from ..model.osim_writer import write_osim
from ..model.scaling import scaled_model
from ..model.spec import Model
from ..model.toml_writer import write_toml_model
from .attach import natural_key
from .measures import METHODS
from .scaling import SOURCES

__all__ = ["ScaledSubjects"]


@dataclass(frozen=True, eq=False)
class ScaledSubjects:
    """Static-stage output.  S subjects, Nseg segments, G scale groups, J joints, M model
    markers, C coordinates, n_comp = len(component_names).

    Attributes
    ----------
    subjects, paths : ``(S,)`` names and static-trial paths.
    model : the unscaled :class:`Model` everything refers to.
    ok : ``(S,)`` bool processed; ``errors[s]`` the :class:`PipelineError` otherwise.
    warnings, notes : per subject tuples of strings (notes: components not loaded, by design).
    component_names, components : ``(n_comp,)``, ``(S, n_comp)`` bool loaded parts.
    free : ``(S, C)`` bool free coordinates for IK (``solve_ik(active=...)``).
    static_pose : ``(S, C)`` fitted static pose (radians / metres).
    scale : ``(S, Nseg, 3)`` per-segment factors; groups, group_scale ``(S, G, 3)``,
        group_measured ``(S, G, 3)`` sizes in m, group_source ``(S, G)`` into
        ``scaling.SOURCES`` ("measured", "neighbour", "default"), group_neighbour ``(G,)``.
    joints : ``(J,)`` (joint, side); jc_model ``(S, J, 3)`` m in the model frame (:attr:`jc_lab`:
        the same in the file's lab frame); jc_segment ``(S, J, 3)``
        in the joint's parent segment (``jc_segment_names (J,)``, None when the model has no
        such joint) at the fitted pose; jc_valid ``(S, J)``; jc_method ``(S, J)`` index into
        ``METHODS[joint]``; jc_spread ``(S, J)`` m RMS over frames; jc_frames ``(S, J)``;
        jc_to_model ``(S, J)`` distance to the fitted model's joint origin (m).
    marker_names, marker_keywords, marker_segments, roles : ``(M,)``.
    offsets : ``(S, M, 3)`` marker offsets in the scaled segment frames.
    personalised : ``(S, M)`` offset measured from the static (else scaled model offset).
    residuals : ``(S, M)`` observed -> model marker (scaled model offset) at the fitted pose, m;
        observed ``(S, M)`` says where it means something (0 elsewhere).
    marker_active : ``(S, M)`` marker on a loaded part (IK weight 0 otherwise).
    fit_rms : ``(S,)`` static fit RMS over the critical markers (m).
    columns : ``(S, M)`` batch column feeding each marker (-1: none), for the batch whose
        marker list is ``column_keys`` (see :meth:`batch_columns`).
    subject_markers : ``(S, M)`` the marker is part of subject s's model: every marker of the
        loaded model, and the markers attached for s (``model`` holds the attached markers
        of all subjects of the batch, after the loaded model's; :mod:`pipeline.static.attach`).
    marker_spelling : ``(S, A)`` each subject's name of the A attached markers (None: not its).
    attachments : per subject the :class:`~pipeline.static.attach.Attachment` of every
        marker of its static the model does not know (attached or not, with the reason).
    lab_frames : ``(S,)`` :class:`~pipeline.io.lab_frame.LabFrame`, each subject's vertical
        rotation (lab -> model frame), the detected axis and the trial it came from.
    static_markers : ``(S, M, 3)`` the observed static position of each model marker (the
        average over the static frames; model frame; meaningful where ``observed``).
    fitted_markers : ``(S, M, 3)`` the model markers at the fitted static pose (final
        offsets; model frame).
    jc_inputs : ``(S,)`` dicts: per joint centre the subject values it used (Davis, Plug-in-
        Gait) and where each came from (``JointCentres.inputs``).
    """

    subjects: tuple[str, ...]
    paths: tuple[Path | None, ...]
    model: Model
    ok: torch.Tensor
    errors: tuple[PipelineError | None, ...]
    warnings: tuple[tuple[str, ...], ...]
    notes: tuple[tuple[str, ...], ...]
    component_names: tuple[str, ...]
    components: torch.Tensor
    free: torch.Tensor
    static_pose: torch.Tensor
    scale: torch.Tensor
    groups: tuple[str, ...]
    group_scale: torch.Tensor
    group_measured: torch.Tensor
    group_source: torch.Tensor
    group_neighbour: tuple[str | None, ...]
    joints: tuple[tuple[str, str], ...]
    jc_model: torch.Tensor
    jc_segment: torch.Tensor
    jc_segment_names: tuple[str | None, ...]
    jc_valid: torch.Tensor
    jc_method: torch.Tensor
    jc_spread: torch.Tensor
    jc_frames: torch.Tensor
    jc_to_model: torch.Tensor
    marker_names: tuple[str, ...]
    marker_keywords: tuple[str | None, ...]
    marker_segments: tuple[str, ...]
    roles: tuple[str, ...]
    offsets: torch.Tensor
    personalised: torch.Tensor
    residuals: torch.Tensor
    observed: torch.Tensor
    marker_active: torch.Tensor
    fit_rms: torch.Tensor
    options: Any = None
    columns: torch.Tensor | None = None
    column_keys: tuple[str, ...] = ()
    subject_markers: torch.Tensor | None = None
    marker_spelling: tuple[tuple[str | None, ...], ...] = ()
    attachments: tuple[tuple[Any, ...], ...] = ()
    lab_frames: tuple[LabFrame, ...] = ()
    static_markers: torch.Tensor | None = None
    fitted_markers: torch.Tensor | None = None
    jc_inputs: tuple[dict, ...] = ()

    # ------------------------------------------------------------------ frames
    def lab_frame(self, subject: int | str) -> LabFrame:
        s = self.subject_index(subject)
        return self.lab_frames[s] if self.lab_frames else LabFrame()

    @property
    def lab_rotation(self) -> torch.Tensor:
        """``(S, 3, 3)`` each subject's rotation lab -> model frame (``model = R lab``)."""
        dt = self.jc_model.dtype
        if not self.lab_frames:
            return torch.eye(3, dtype=dt).expand(self.n_subjects, 3, 3)
        return torch.stack([torch.as_tensor(f.rotation, dtype=dt) for f in self.lab_frames])

    def to_lab(self, xyz: torch.Tensor, subject: int | str | None = None) -> torch.Tensor:
        """Model-frame points -> the files' lab frames (``R^T model``): ``(S, ..., 3)`` for all
        subjects, or ``(..., 3)`` of one ``subject``."""
        R = self.lab_rotation.to(xyz.dtype)
        if subject is not None:
            return xyz @ R[self.subject_index(subject)]
        shape = xyz.shape
        return (xyz.reshape(shape[0], -1, 3) @ R).reshape(shape)

    @property
    def jc_lab(self) -> torch.Tensor:
        """``(S, J, 3)`` joint centres in each file's own lab frame (m)."""
        return self.to_lab(self.jc_model)

    # ------------------------------------------------------------------ access
    @property
    def n_subjects(self) -> int:
        return len(self.subjects)

    def subject_index(self, subject: int | str) -> int:
        if isinstance(subject, str):
            try:
                return self.subjects.index(subject)
            except ValueError:
                raise KeyError(f"no subject {subject!r}; subjects: {list(self.subjects)}") from None
        return int(subject)

    def _check(self, subject: int | str) -> int:
        s = self.subject_index(subject)
        if not bool(self.ok[s]):
            err = self.errors[s]
            raise SolverError(
                f"subject {self.subjects[s]!r} has no static result: {err}",
                path=self.paths[s],
                fix="fix the static trial (see the error) and rerun",
            )
        return s

    def batch_columns(self, batch) -> torch.Tensor:
        """``(S, M)`` batch column of each marker per subject (-1: none): the pairing the
        static stage made (attached markers included) when ``batch`` is the one it saw,
        else :meth:`SessionBatch.model_columns` by name."""
        if self.columns is not None and tuple(batch.keywords.names) == tuple(self.column_keys):
            return self.columns
        return batch.model_columns(self.model.markers)

    def own_markers(self, subject: int | str) -> np.ndarray:
        """``(M,)`` bool: the markers of this subject's model (see ``subject_markers``)."""
        s = self.subject_index(subject)
        if self.subject_markers is None:
            return np.ones(len(self.model.markers), dtype=bool)
        return self.subject_markers[s].numpy().astype(bool)

    def own_marker_index(self, subject: int | str) -> np.ndarray:
        """``(M_s,)`` indices into ``model.markers`` of the subject's model markers: the loaded
        model's, then its attached ones in the order of their names (the same whatever the
        batch mates: :func:`~pipeline.static.attach.natural_key`)."""
        s = self.subject_index(subject)
        own = self.own_markers(s)
        base = self.n_base_markers
        extra = [m for m in range(base, len(own)) if own[m]]
        extra.sort(key=lambda m: natural_key(self.marker_spelling[s][m - base] or self.model.markers[m].name))
        return np.array(list(range(base)) + extra, dtype=np.int64)

    def _own(self, s: int) -> tuple[Model, np.ndarray]:
        """Subject ``s``'s model (its own markers only, attached ones under its own
        spelling) and the indices of those markers in ``self.model.markers``."""
        idx = self.own_marker_index(s)
        n_base = self.n_base_markers
        if n_base == len(self.model.markers):
            return self.model, idx
        marks = []
        for m in idx.tolist():
            mk = self.model.markers[m]
            if m >= n_base:
                mk = dataclasses.replace(mk, name=self.marker_spelling[s][m - n_base] or mk.name)
            marks.append(mk)
        return dataclasses.replace(self.model, markers=tuple(marks)), idx

    @property
    def n_base_markers(self) -> int:
        """Markers of the loaded model (the attached ones follow them in ``model.markers``)."""
        return len(self.model.markers) - (len(self.marker_spelling[0]) if self.marker_spelling else 0)

    def _attachment_of(self, s: int) -> dict[str, Any]:
        return {a.name: a for a in (self.attachments[s] if self.attachments else ()) if a.attached}

    def method(self, subject: int | str, joint: str, side: str) -> str | None:
        """Method used for one joint centre (None when not computed)."""
        s, j = self.subject_index(subject), self.joints.index((joint, side))
        m = int(self.jc_method[s, j])
        return METHODS[joint][m] if m >= 0 and bool(self.jc_valid[s, j]) else None

    # ------------------------------------------------------------------ models
    def scaled_model(self, subject: int | str) -> Model:
        """The subject's scaled model (``scaled_model`` with personalised offsets); metadata
        records the subject, its free coordinates, components and the static pose."""
        s = self._check(subject)
        own, idx = self._own(s)
        m = scaled_model(
            own,
            self.scale[s].numpy(),
            self.offsets[s].numpy()[idx],
            name=f"{self.model.name}_{self.subjects[s]}",
        )
        meta = dict(m.metadata)
        names = [c.name for c in self.model.coordinates]
        meta["static_subject"] = self.subjects[s]
        meta["static_components"] = [
            c for c, on in zip(self.component_names, self.components[s].tolist()) if on
        ]
        meta["static_free_coordinates"] = [n for n, f in zip(names, self.free[s].tolist()) if f]
        meta["static_pose"] = {n: float(v) for n, v in zip(names, self.static_pose[s].tolist())}
        return dataclasses.replace(m, metadata=meta)

    def write_osim(self, subject: int | str, path: str | Path):
        """OpenSim 4.0 model of the subject (``pipeline.model.osim_writer.write_osim``):
        scale, personalised offsets, the subject's free coordinates (others locked)."""
        s = self._check(subject)
        own, idx = self._own(s)
        return write_osim(
            own,
            path,
            scale=self.scale[s].numpy(),
            offsets=self.offsets[s].numpy()[idx],
            active=self.free[s],
        )

    def write_toml(self, subject: int | str, path: str | Path) -> Path:
        """The scaled model as our TOML (``write_toml_model``)."""
        return write_toml_model(self.scaled_model(subject), path)

    # ------------------------------------------------------------------ tables
    def scale_factors(self, subject: int | str) -> pd.DataFrame:
        """One row per segment: ``segment, scale_group, sx, sy, sz, source``."""
        s = self._check(subject)
        gi = {g: i for i, g in enumerate(self.groups)}
        rows = []
        for k, seg in enumerate(self.model.segments):
            g = seg.scale_group if seg.scale_group in gi else None
            if g is None:
                src = "default"
            else:
                code = SOURCES[int(self.group_source[s, gi[g]])]
                src = f"neighbour {self.group_neighbour[gi[g]]}" if code == "neighbour" else code
            sx, sy, sz = self.scale[s, k].tolist()
            rows.append({"segment": seg.name, "scale_group": g, "sx": sx, "sy": sy, "sz": sz, "source": src})
        return pd.DataFrame(rows)

    def joint_centers(self, subject: int | str) -> pd.DataFrame:
        """One row per computed centre: ``joint, side, method, x, y, z`` (m, the file's own lab
        frame), ``model_x, model_y, model_z`` (m, the model frame: after the vertical rotation),
        ``spread`` (m RMS over frames), ``frames``, ``segment``, ``seg_x, seg_y, seg_z``
        (parent segment frame at the fitted pose), ``to_model`` (m to the fitted model's joint)."""
        s = self._check(subject)
        rows = []
        lab = self.jc_lab
        for j, (joint, side) in enumerate(self.joints):
            if not bool(self.jc_valid[s, j]):
                continue
            x, y, z = lab[s, j].tolist()
            mx, my, mz = self.jc_model[s, j].tolist()
            sx, sy, sz = self.jc_segment[s, j].tolist()
            has_seg = self.jc_segment_names[j] is not None
            rows.append(
                {
                    "joint": joint,
                    "side": side,
                    "method": METHODS[joint][int(self.jc_method[s, j])],
                    "x": x,
                    "y": y,
                    "z": z,
                    "model_x": mx,
                    "model_y": my,
                    "model_z": mz,
                    "spread": float(self.jc_spread[s, j]),
                    "frames": int(self.jc_frames[s, j]),
                    "segment": self.jc_segment_names[j],
                    "seg_x": sx if has_seg else np.nan,
                    "seg_y": sy if has_seg else np.nan,
                    "seg_z": sz if has_seg else np.nan,
                    "to_model": float(self.jc_to_model[s, j]) if has_seg else np.nan,
                }
            )
        return pd.DataFrame(
            rows,
            columns=[
                "joint",
                "side",
                "method",
                "x",
                "y",
                "z",
                "model_x",
                "model_y",
                "model_z",
                "spread",
                "frames",
                "segment",
                "seg_x",
                "seg_y",
                "seg_z",
                "to_model",
            ],
        )

    def markers(self, subject: int | str) -> pd.DataFrame:
        """One row per marker of the subject's model: ``keyword, name, segment, role,
        offset_x/y/z`` (m, in the scaled segment frame), ``static_residual`` (m, NaN if not in
        the static), ``personalised``, ``present``, ``static_x/y/z`` (the averaged static
        position, m, the file's lab frame; NaN if not in the static), ``fitted_x/y/z`` (the
        model marker at the fitted static pose, m, the file's lab frame); for markers
        attached by the static stage ``attached`` True and ``attach_how``,
        ``attach_distance`` (m to the segment's bone), ``attach_confidence``,
        ``attach_rigidity`` (m, NaN: not measured)."""
        s = self._check(subject)
        own, idx = self._own(s)
        off = self.offsets[s].numpy()[idx]
        obs = self.observed[s].numpy()
        res = np.where(obs, self.residuals[s].numpy(), np.nan)[idx]
        M = len(self.marker_names)
        nan = np.full((M, 3), np.nan)
        static = (
            np.where(obs[:, None], self.to_lab(self.static_markers[s], s).numpy(), np.nan)
            if self.static_markers is not None
            else nan
        )[idx]
        fitted = (self.to_lab(self.fitted_markers[s], s).numpy() if self.fitted_markers is not None else nan)[
            idx
        ]
        att = self._attachment_of(s)
        base = self.n_base_markers
        rec = [att.get(mk.name) if m >= base else None for mk, m in zip(own.markers, idx.tolist())]
        return pd.DataFrame(
            {
                "keyword": [self.marker_keywords[m] for m in idx],
                "name": [mk.name for mk in own.markers],
                "segment": [self.marker_segments[m] for m in idx],
                "role": [self.roles[m] for m in idx],
                "offset_x": off[:, 0],
                "offset_y": off[:, 1],
                "offset_z": off[:, 2],
                "static_residual": res,
                "personalised": self.personalised[s].numpy()[idx],
                "present": obs[idx],
                "static_x": static[:, 0],
                "static_y": static[:, 1],
                "static_z": static[:, 2],
                "fitted_x": fitted[:, 0],
                "fitted_y": fitted[:, 1],
                "fitted_z": fitted[:, 2],
                "attached": [a is not None for a in rec],
                "attach_how": [a.how if a is not None else "" for a in rec],
                "attach_distance": [a.distance if a is not None else np.nan for a in rec],
                "attach_confidence": [a.confidence if a is not None else np.nan for a in rec],
                "attach_rigidity": [a.rigidity if a is not None else np.nan for a in rec],
            }
        )

    def report(self, subject: int | str) -> dict:
        """A JSON-ready summary: components, methods, fit, warnings (or the error)."""
        s = self.subject_index(subject)
        out: dict[str, Any] = {
            "subject": self.subjects[s],
            "static": None if self.paths[s] is None else str(self.paths[s]),
            "model": self.model.name,
            "ok": bool(self.ok[s]),
            "lab_frame": self.lab_frame(s).to_dict(),
        }
        if not bool(self.ok[s]):
            out["error"] = str(self.errors[s])
            out["warnings"] = list(self.warnings[s])
            return out
        out["components"] = {
            c: bool(v)
            for c, v in zip(self.component_names, self.components[s].tolist())
            if c in self._model_components()
        }
        out["joint_centres"] = {
            f"{j}_{sd}": self.method(s, j, sd) for j, sd in self.joints if self.method(s, j, sd) is not None
        }
        out["joint_centre_inputs"] = dict(self.jc_inputs[s]) if self.jc_inputs else {}
        out["free_coordinates"] = int(self.free[s].sum())
        out["fit_rms_m"] = float(self.fit_rms[s])
        own, idx = self._own(s)
        pers = self.personalised[s].tolist()
        out["personalised_markers"] = [mk.name for mk, m in zip(own.markers, idx.tolist()) if pers[m]]
        recs = self.attachments[s] if self.attachments else ()
        out["attached_markers"] = [a.as_dict() for a in recs if a.attached]
        out["unattached_markers"] = [a.as_dict() for a in recs if not a.attached]
        out["notes"] = list(self.notes[s])
        out["warnings"] = list(self.warnings[s])
        return out

    def _model_components(self) -> set[str]:
        m = self.model
        comps = {x.component for x in m.segments} | {x.component for x in m.coordinates}
        return {c for c in comps if c is not None}
