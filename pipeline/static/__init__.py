"""The static stage: components -> joint centres -> scale factors -> static fit -> marker offsets.

``process_static(batch, model, options=StaticOptions(), personal=None) -> ScaledSubjects``
(:mod:`pipeline.static.api`).  Equations and citations: ``docs/algorithms.md``.
Imports are lazy so that ``pipeline.config`` can import :mod:`.options` cheaply.
"""

from __future__ import annotations

import importlib

__all__ = ["process_static", "ScaledSubjects", "StaticOptions"]

_LAZY = {"process_static": ".api", "ScaledSubjects": ".result", "StaticOptions": ".options"}


def __getattr__(name: str):
    try:
        mod = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'pipeline.static' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
