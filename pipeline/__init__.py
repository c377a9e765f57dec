"""mocap-pipeline: batch marker motion capture -> scaled models, joint angles, QC.

Public API (imported lazily so ``import pipeline`` stays fast)::

    read_trial(path) -> Trial                 pipeline.io
    load_sessions(paths) -> SessionBatch      pipeline.io.batch
    load_model(path) -> Model                 pipeline.model
    fk(model, q, scale=None, offsets=None)    pipeline.model.kinematics
    process_static(batch, model) -> ScaledSubjects   pipeline.static
    solve_ik(...) -> IKResult                 pipeline.ik
    solve_motions(scaled, batch) -> [IKResult]   pipeline.ik (every motion trial of a batch)
    open_run(DIR) -> RunData                  pipeline.io.dataset (a finished run's tables, Parquet)

and the error hierarchy (pipeline.core.errors).  Subpackages, bottom to top: core, io,
model, ik, static, report, archive, cli (docs/architecture.md); synth makes test data.
"""

from __future__ import annotations

from .core.lazy import lazy_exports

__version__ = "0.1.0"

_LAZY = {
    "PipelineError": "pipeline.core.errors",
    "UnreadableTrialError": "pipeline.core.errors",
    "MarkerSetError": "pipeline.core.errors",
    "ConfigError": "pipeline.core.errors",
    "SessionError": "pipeline.core.errors",
    "ModelError": "pipeline.core.errors",
    "SolverError": "pipeline.core.errors",
    "OutputError": "pipeline.core.errors",
    "Trial": "pipeline.io.trial",
    "read_trial": "pipeline.io.readers",
    "write_trc": "pipeline.io.trc",
    "load_sessions": "pipeline.io.batch",
    "SessionBatch": "pipeline.io.batch",
    "load_model": "pipeline.model.loaders",
    "Model": "pipeline.model.spec",
    "compile_model": "pipeline.model.compile",
    "fk": "pipeline.model.kinematics",
    "marker_jacobian": "pipeline.model.kinematics",
    "process_static": "pipeline.static",
    "solve_ik": "pipeline.ik",
    "solve_motions": "pipeline.ik",
    "open_run": "pipeline.io.dataset",
    "RunData": "pipeline.io.dataset",
}
__all__ = list(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
