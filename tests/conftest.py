"""Shared fixtures: where the third-party data lives, temp dirs for OpenSim."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MOCAP_SHARED", ROOT.parent / "shared")).resolve()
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
