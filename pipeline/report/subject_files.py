"""Write one subject's outputs: static results, scaled model, IK files, missing data.

    write_static_outputs(scaled, s, folder, name=..., input_warnings=...) -> [Path]
        scale_factors.csv, joint_centers.csv, markers.csv, <name>_scaled.osim,
        <name>_scaled.toml, static_report.json, static_report.txt
        (a subject whose static failed gets only the two reports, with the error)

Frames: positions in the CSVs are in the file's own lab frame (``x, y, z``,
``static_*``, ``fitted_*``); joint_centers.csv also has the model frame (``model_*``, after
the vertical rotation) and the parent segment frame (``seg_*``).  The rotation (axis,
matrix, trial) is ``lab_frame`` in static_report.json; the ``.mot`` files stay in the
model frame (``docs/reports.md``).
    write_subject_outputs(scaled, ik_results, batch, s, folder, ...) -> [Path]
        the static outputs, then per motion trial (``write_ik_outputs``) <trial>.mot
        (and .sto / _simm.mot), <trial>_ik_frames.csv, <trial>_marker_errors.csv,
        plus ik_summary.csv and missing_data.csv

Every file is written through :func:`pipeline.core.atomic.atomic_write` (temp name in
the same folder, fsync, rename), here and in ``write_ik_outputs`` (pipeline.io); a
session is several files, so ``mocap run`` also writes each session into a staging
folder and renames the folder.  ``mocap run`` and ``mocap static`` both use these
writers (one writer per file).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from ..core.atomic import atomic_write, atomic_write_text
from ..core.csv_safe import csv_safe
from ..io.ik_files import safe_stem, unique_stems, write_ik_outputs
from .gait_files import CLINICAL_FILE, GAIT_FILES, write_gait_outputs
from .rigidity import rigidity_table
from .tables import ik_summary_table, missing_data_from_batch, subject_rows

__all__ = [
    "write_static_outputs",
    "write_subject_outputs",
    "motion_stems",
    "static_report_text",
    "STATIC_FILES",
    "CSV_FLOAT",
]

#: fixed names of the per-subject static outputs (the scaled model adds <name>_scaled.osim/.toml)
STATIC_FILES = (
    "scale_factors.csv",
    "joint_centers.csv",
    "markers.csv",
    "static_report.json",
    "static_report.txt",
)
#: float format of every CSV we write (10 significant digits: far below any tolerance)
CSV_FLOAT = "%.10g"
_RESERVED = (
    "scale_factors",
    "joint_centers",
    "markers",
    "static_report",
    "ik_summary",
    "missing_data",
    "rigidity",
    "error",
    *(Path(f).stem for f in (*GAIT_FILES, CLINICAL_FILE)),
)


def _csv(df, path: Path) -> Path:
    return atomic_write(path, lambda p: csv_safe(df).to_csv(p, index=False, float_format=CSV_FLOAT))


def _mm(v) -> str:
    return "-" if v is None else f"{1000 * v:.1f} mm"


def static_report_text(rep: dict, input_warnings: Sequence[str] = ()) -> str:
    """Human-readable form of ``ScaledSubjects.report(s)``."""
    lines = [f"subject: {rep['subject']}", f"static:  {rep['static']}", f"model:   {rep['model']}"]
    lf = rep.get("lab_frame")
    if lf:
        R = lf["rotation_lab_to_model"]
        if lf.get("rotated"):
            lines.append(
                f"lab frame: vertical {lf['vertical_axis']} ({lf['source']}); model = R lab, "
                "R = [" + "; ".join(" ".join(f"{x:g}" for x in row) for row in R) + "]"
            )
        else:
            lines.append(f"lab frame: kept (model frame = lab frame; {lf['source']})")
    if not rep["ok"]:
        lines.append(f"ERROR: {rep['error']}")
    else:
        lines.append(
            "components: " + ", ".join(f"{c} {'yes' if v else 'no'}" for c, v in rep["components"].items())
        )
        lines.append("joint centres: " + ", ".join(f"{j} {m}" for j, m in rep["joint_centres"].items()))
        for joint, used in rep.get("joint_centre_inputs", {}).items():
            vals = ", ".join(
                f"{k} {v['value'] * (1000 if v['unit'] == 'm' else 1):.4g} "
                f"{'mm' if v['unit'] == 'm' else v['unit']} ({v['source']})"
                for k, v in used.items()
                if isinstance(v, dict)
            )
            lines.append(f"  {joint} {used.get('method')}: {vals}")
        lines.append(f"free coordinates: {rep['free_coordinates']}")
        lines.append(f"static fit RMS: {1000 * rep['fit_rms_m']:.2f} mm")
        lines.append(f"personalised markers: {len(rep['personalised_markers'])}")
        for a in rep.get("attached_markers", []):
            lines.append(
                f"attached: {a['name']} -> {a['segment']} ({a['how']}; {_mm(a['distance_m'])} from the bone, "
                f"rigidity {_mm(a['rigidity_m'])}, confidence {a['confidence']:.2f})"
            )
        for a in rep.get("unattached_markers", []):
            lines.append(f"not attached: {a['name']}: {a['reason']}")
        lines += [f"note: {n}" for n in rep["notes"]]
    lines += [f"warning: {w}" for w in rep.get("warnings", [])]
    lines += [f"input: {w}" for w in input_warnings]
    return "\n".join(lines) + "\n"


def write_static_outputs(
    scaled, s: int, folder: str | Path, *, name: str | None = None, input_warnings: Sequence[str] = ()
) -> list[Path]:
    """Static-stage files of subject ``s`` into ``folder`` (see the module docstring).

    ``name`` (default the subject name) prefixes the scaled-model files.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    name = safe_stem(name or scaled.subjects[s])
    rep = scaled.report(s)
    rep["input_warnings"] = list(input_warnings)
    written: list[Path] = []
    if bool(scaled.ok[s]):
        written.append(_csv(scaled.scale_factors(s), folder / "scale_factors.csv"))
        written.append(_csv(scaled.joint_centers(s), folder / "joint_centers.csv"))
        written.append(_csv(scaled.markers(s), folder / "markers.csv"))
        written.append(atomic_write(folder / f"{name}_scaled.osim", lambda p: scaled.write_osim(s, p)))
        written.append(atomic_write(folder / f"{name}_scaled.toml", lambda p: scaled.write_toml(s, p)))
    written.append(atomic_write_text(folder / "static_report.json", json.dumps(rep, indent=2) + "\n"))
    written.append(atomic_write_text(folder / "static_report.txt", static_report_text(rep, input_warnings)))
    return written


def motion_stems(batch, s: int, name: str) -> tuple[list[int], list[str], list[str]]:
    """``(slots, trials, stems)`` of subject ``s``'s motion trials: the motion slots it has, the
    trial names (file stems) and the unique output stems its files are named by."""
    slots = [t for t, tb in enumerate(batch.motions) if bool(tb.present[s])]
    trials = [Path(batch.motions[t].paths[s]).stem for t in slots]
    stems = unique_stems([(None, x) for x in trials], taken=_RESERVED + (f"{safe_stem(name)}_scaled",))
    return slots, trials, stems


def write_subject_outputs(
    scaled,
    ik_results: Sequence,
    batch,
    s: int,
    folder: str | Path,
    *,
    name: str | None = None,
    formats: Sequence[str] = ("mot",),
    reports: bool = True,
    gait=None,
    failed_trials: Sequence[tuple[str, str, str | None]] = (),
) -> list[Path]:
    """Static outputs, IK files per motion trial, ``ik_summary.csv`` and ``missing_data.csv``.

    ``ik_results[t]`` is the IKResult of motion slot t (rows = ``batch`` subjects); the
    subject must have a static result (``scaled.ok[s]``).  ``gait``: the subject's
    :class:`pipeline.gait.SubjectGait`, written by :mod:`.gait_files` (events, cycles,
    spatiotemporal parameters, mean curves).  ``failed_trials``: ``(file, reason, fix)`` of
    motion trials that could not be read (rows of ``ik_summary.csv`` with status ``failed``).
    """
    folder = Path(folder)
    name = safe_stem(name or scaled.subjects[s])
    written = write_static_outputs(scaled, s, folder, name=name, input_warnings=batch.warnings[s])
    slots, trials, stems = motion_stems(batch, s, name)
    own = scaled.own_marker_index(s)  # this subject's markers only (not its batch mates' attached ones)
    own_names = scaled.markers(s)["name"].tolist()
    for t, stem in zip(slots, stems):
        rows = subject_rows(ik_results[t], s).select_markers(own, own_names)
        written += write_ik_outputs(rows, scaled.model, folder, [stem], formats=formats, reports=reports)
    T = len(batch.motions)
    names: list[str | None] = [None] * T
    files: list[str | None] = [None] * T
    stem_of: list[str | None] = [None] * T
    for t, stem in zip(slots, stems):
        names[t] = Path(batch.motions[t].paths[s]).stem
        files[t] = Path(batch.motions[t].paths[s]).name
        stem_of[t] = stem
    summary = ik_summary_table(ik_results, s, names, files, stem_of, failed=failed_trials)
    written.append(_csv(summary, folder / "ik_summary.csv"))
    written.append(_csv(missing_data_from_batch(batch, s), folder / "missing_data.csv"))
    written.append(_csv(rigidity_table(scaled, batch, s), folder / "rigidity.csv"))
    if gait is not None:
        written += write_gait_outputs(gait, folder, dict(zip(trials, stems)))
    return written
