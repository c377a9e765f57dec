"""Synthetic subjects with ground truth: in-memory tensors and session folders on disk.

    make_subjects(model="full_body", n=4, seed=0, options=SynthOptions(), markers=None,
                  remove=None) -> SyntheticSubjects
        .static (S, Fs, M, 3), .static_mask (S, Fs, M), .q_static (S, Fs, C)
        .motion (S, F, M, 3), .motion_mask (S, F, M), .q_motion (S, F, C)   (first motion)
        .trials[k].q / .clean / .positions / .mask / .joint_centers      (static first)
        .scale (S, Nseg, 3), .group_scale (S, G, 3), .offsets (S, M, 3), .placed (S, M),
        .active (S, C), .q_reference (S, C), .joint_centers (S, J, 3)
    write_session(folder, subjects, s, SessionLayout(...)) -> Path
    write_archive(folder, seed=..., n=4, plans=ARCHIVE_PLANS) -> [Path]
        (SAMPLE_PLANS: the data_samples/ archive, with a misplaced marker and a broken session)
    misplace_marker(subjects, s, marker, delta) / cut_file(path, n)   planted faults (.faults)
    read_truth(folder) -> (truth dict, arrays)

``python -m pipeline.synth --archive DIR --seed N [--subjects N] ...`` writes an
archive (``make samples``).  Modules: :mod:`.anthropometry` (body sizes),
:mod:`.gait` (coordinate trajectories), :mod:`.naming` (marker sets, names),
:mod:`.subjects` (generation, noise), :mod:`.files` (session folders, truth files),
:mod:`.faults` (planted faults).
How the data are made and their sources: ``data_samples/README.md``.
"""

from __future__ import annotations

from ..core.lazy import lazy_exports

_LAZY = {
    "make_subjects": ".subjects",
    "SyntheticSubjects": ".subjects",
    "SyntheticTrial": ".subjects",
    "SynthOptions": ".subjects",
    "ScaleOptions": ".anthropometry",
    "GaitOptions": ".gait",
    "StaticOptions": ".gait",
    "SessionLayout": ".files",
    "ArchivePlan": ".files",
    "ARCHIVE_PLANS": ".files",
    "SAMPLE_PLANS": ".files",
    "PLAN_SETS": ".files",
    "misplace_marker": ".faults",
    "cut_file": ".faults",
    "ARCHIVE_OPTIONS": ".files",
    "write_session": ".files",
    "write_archive": ".files",
    "read_truth": ".files",
    "file_names": ".naming",
    "resolve_markers": ".naming",
    "MARKER_SETS": ".naming",
    "REMOVALS": ".naming",
    "STYLES": ".naming",
}
__all__ = list(_LAZY)

__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
