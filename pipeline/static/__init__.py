"""The static stage: components -> joint centres -> scale factors -> static fit -> marker offsets.

``process_static(batch, model, options=StaticOptions(), personal=None) -> ScaledSubjects``
(:mod:`pipeline.static.api`).  Equations and citations: ``docs/algorithms.md``.
``propose_for_trial(trial, model)`` / ``propose_mapping(names, positions, present, model)``
-> ``MappingProposal``: the mapping assistant (:mod:`pipeline.static.mapping`,
``docs/markers.md`` section 8).
"""

from __future__ import annotations

from ..core.lazy import lazy_exports

__all__ = [
    "process_static",
    "ScaledSubjects",
    "StaticOptions",
    "propose_mapping",
    "propose_for_trial",
    "MappingProposal",
]

_LAZY = {
    "process_static": ".api",
    "ScaledSubjects": ".result",
    "StaticOptions": ".options",
    "propose_mapping": ".mapping",
    "propose_for_trial": ".mapping",
    "MappingProposal": ".mapping",
}


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
