"""The archive runner: discover sessions -> batches -> static + IK -> atomic outputs -> manifest.

    run_archive(roots, out, config=None, overrides=None, force=False, retry_failed=False)
        -> RunSummary                                   (pipeline/archive/runner.py)
    discover_archive(roots, config, out=None) -> [FoundSession]      (discover.py)
    Manifest.open(out) / read_records(path)                          (manifest.py)
    RunOptions                                     the [run] section (options.py)

``mocap run ROOT... --out DIR`` (command.py).  Design, file layout and the
resume rules: ``docs/archive.md``.  Imports are lazy so that
``pipeline.config`` can import :mod:`.options` cheaply.
"""

from __future__ import annotations

import importlib

__all__ = ["run_archive", "RunSummary", "discover_archive", "FoundSession", "Manifest", "RunOptions"]

_LAZY = {"run_archive": ".runner", "RunSummary": ".runner", "discover_archive": ".discover",
         "FoundSession": ".discover", "Manifest": ".manifest", "RunOptions": ".options"}


def __getattr__(name: str):
    try:
        mod = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'pipeline.archive' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(mod, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
