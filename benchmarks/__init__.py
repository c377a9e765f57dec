"""Benchmarks (``make bench``, ``make bench-quick``): see ``benchmarks/__main__.py``."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def find_shared() -> Path:
    """``$MOCAP_SHARED``, else the first ``shared/`` with a ``data/`` folder next to the
    repository or one of its parents (as tests/conftest.py: a worktree may sit deeper)."""
    if os.environ.get("MOCAP_SHARED"):
        return Path(os.environ["MOCAP_SHARED"]).resolve()
    for base in ROOT.parents:
        if (base / "shared" / "data").is_dir():
            return (base / "shared").resolve()
    return (ROOT.parent / "shared").resolve()
