"""Archives built at test time: synthetic sessions (pipeline.synth) plus symlinks to shared files."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from pipeline.cli import main as cli_main
from tests.archive.synth_archive import write_test_archive

#: subject index 2 (S03) wears R.Thigh 40 mm anterior of where the generator puts it
MISPLACED = {2: {"R.Thigh": (0.04, 0.0, 0.0)}}


@pytest.fixture(scope="session")
def big_archive(tmp_path_factory) -> Path:
    """7 synthetic sessions (the sample archive's 4 layouts, cycling) and two broken folders.

    - S03: R.Thigh misplaced (MISPLACED);
    - S06 (C3D): its motion trial is a copy cut inside its header -> fails to load
      (a copy cut in the data keeps its complete frames, with a ``truncated`` finding);
    - S01: a second motion trial ``markers.trc`` (same data as S01_walk01.trc) whose
      output names would collide with markers.csv;
    - ``nostatic/``: a motion trial only -> cannot be assembled.
    """
    root = tmp_path_factory.mktemp("big") / "archive"
    write_test_archive(root, 7, misplace=MISPLACED)
    c3d = root / "S06" / "S06_walk01.c3d"
    data = c3d.read_bytes()
    c3d.write_bytes(data[:300])
    shutil.copyfile(root / "S01" / "S01_walk01.trc", root / "S01" / "markers.trc")
    (root / "nostatic").mkdir()
    os.symlink(root / "S02" / "S02_walk01.c3d", root / "nostatic" / "walk.c3d")
    return root


@pytest.fixture(scope="session")
def big_run(big_archive, tmp_path_factory):
    """``mocap run`` of big_archive with mot + sto outputs: ``(archive, out, exit_code)``."""
    out = tmp_path_factory.mktemp("big_out") / "out"
    code = cli_main(["run", str(big_archive), "--out", str(out), "--format", "mot,sto"])
    return big_archive, out, code


@pytest.fixture()
def small_archive(tmp_path) -> Path:
    """2 clean synthetic sessions (TRC, model names): for resume / interrupt tests."""
    from pipeline.synth import ARCHIVE_PLANS

    root = tmp_path / "archive"
    write_test_archive(root, 2, seed=11, plans=ARCHIVE_PLANS[:1])
    return root


@pytest.fixture(scope="session")
def tiny_pool(tmp_path_factory) -> Path:
    """4 clean synthetic sessions S01-S04 (the four sample layouts: TRC, C3D, mapped TRC,
    C3D static + TRC motion), written once; tests copy them with :func:`copy_session`.
    With seed 14, S04 has fallback drivers (a part not loaded), the others do not."""
    from pipeline.synth import ARCHIVE_PLANS

    root = tmp_path_factory.mktemp("pool") / "pool"
    write_test_archive(root, 4, seed=14, plans=ARCHIVE_PLANS)
    return root


def copy_session(pool: Path, name: str, dest: Path) -> Path:
    """A copy of pool session ``name`` as folder ``dest`` (parents created); truth files dropped."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(pool / name, dest, ignore=shutil.ignore_patterns("truth.*"))
    return dest
