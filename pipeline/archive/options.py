"""``RunOptions``: the archive runner's settings (run-config section ``[run]``).

Run-level keys only; the IK settings are ``[ik]`` (:class:`~pipeline.ik.options.IKOptions`).
Keys that change results (model, formats, reports) enter every session's
fingerprint; keys declared ``affects_outputs=False`` do not (:data:`SPEED_KEYS`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..core.config import Options, setting

__all__ = ["RunOptions", "SPEED_KEYS", "FORMATS"]

FORMATS = ("mot", "sto", "simm")


def _not_blank(v: str) -> str | None:
    return None if v.strip() else "must not be empty"


@dataclass(frozen=True)
class RunOptions(
    Options,
    section="run",
    doc="Archive runner (`mocap run`)",
    moved={"ik_dtype": "ik.dtype", "warm_start": "ik.warm_start", "ik_max_iterations": "ik.max_iterations"},
):
    """Settings of :func:`pipeline.archive.run_archive` (the ``[run]`` keys)."""

    model: str = setting(
        "full_body",
        "built-in model name (full_body, ...) or model file (.toml, .jnt, .osim)",
        check=_not_blank,
    )
    batch_size: int = setting(
        8, "subjects per tensor batch (load -> static -> IK -> write)", ge=1, affects_outputs=False
    )
    jobs: int = setting(
        1,
        "worker processes: 1 = this process; N > 1 = a dask.distributed LocalCluster of N single-threaded "
        "worker processes (the `cluster` extra), each running whole batches with `threads` torch threads",
        ge=1,
        affects_outputs=False,
    )
    scheduler: str = setting(
        "",
        'address of an existing dask.distributed scheduler (e.g. "tcp://10.0.0.5:8786") whose workers run '
        'the batches (they read the inputs and write DIR by path: a shared file system); "" = `jobs` decides',
        affects_outputs=False,
    )
    threads: int = setting(
        1,
        "torch intra-op threads per process, 0 = torch's default; 1 is fastest for these small tensor "
        'operations on a loaded machine (benchmarks/RESULTS.md "Archive")',
        ge=0,
        affects_outputs=False,
    )
    formats: tuple[str, ...] = setting(
        ("mot",),
        'joint-angle files per motion trial: "mot" (OpenSim), "sto" (OpenSim v3), "simm" (SIMM .mot)',
        choices=FORMATS,
        nonempty=True,
        unique=True,
    )
    ik_reports: bool = setting(
        True,
        "per-frame (<trial>_ik_frames.csv) and per-marker (<trial>_marker_errors.csv) IK reports "
        "(the QC's IK residuals need them)",
    )
    fingerprint: Literal["stat", "sha256"] = setting(
        "stat",
        'resume: "stat" = paths, sizes, mtimes of the inputs; "sha256" = also their content (survives '
        "copies that change mtimes)",
        affects_outputs=False,
    )
    progress_seconds: float = setting(
        10.0, "log a progress line at most this often (s)", ge=0.0, affects_outputs=False
    )


#: [run] keys that cannot change any output file (left out of the fingerprints)
SPEED_KEYS = frozenset(k for k, s in RunOptions.section().keys.items() if not s.affects_outputs)
