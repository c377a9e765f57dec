"""Shared fixtures: where the third-party data lives, temp dirs for OpenSim."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _find_shared() -> Path:
    """``$MOCAP_SHARED``, else the first ``shared/`` with a ``data/`` folder next to the
    repository or one of its parents (CI may clone into a deeper folder)."""
    if os.environ.get("MOCAP_SHARED"):
        return Path(os.environ["MOCAP_SHARED"]).resolve()
    for base in ROOT.parents:
        if (base / "shared" / "data").is_dir():
            return (base / "shared").resolve()
    return (ROOT.parent / "shared").resolve()


SHARED = _find_shared()
DATA = SHARED / "data"
REFERENCE = SHARED / "reference"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (read-only third-party files; never copied into the repo)."""
    if not DATA.is_dir():
        pytest.fail(f"shared test data not found at {DATA}; set MOCAP_SHARED")
    return DATA


@pytest.fixture(scope="session")
def shared_reference() -> Path:
    if not REFERENCE.is_dir():
        pytest.fail(f"shared reference folder not found at {REFERENCE}; set MOCAP_SHARED")
    return REFERENCE


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> Path:
    """``make demo`` into a temp folder: the Makefile's ``mocap run`` on ``data_samples/``.

    The sample archive's S06 fails on purpose (data_samples/README.md), so the exit status is 1.
    """
    from pipeline.cli import main as cli_main

    line = next(ln for ln in (ROOT / "Makefile").read_text().splitlines() if "mocap run data_samples" in ln)
    args = line.split("mocap run", 1)[1].split(";")[0].split()
    out = tmp_path_factory.mktemp("demo") / "out"
    args[args.index("--out") + 1] = str(out)
    args[args.index("data_samples")] = str(ROOT / "data_samples")
    assert cli_main(["run", *args]) == 1
    return out
