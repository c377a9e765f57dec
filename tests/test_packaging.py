"""A normal (non-editable) ``pip install`` carries the top-level ``configs/`` folder.

The wheel ships it as package data ``pipeline/configs`` (pyproject.toml ``package-dir``);
``pipeline.core.config.CONFIGS_DIR`` finds it there, and in a checkout otherwise.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    code = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "pipeline").rglob("__init__.py")}
    data = {
        ".".join(("pipeline", *d.relative_to(ROOT).parts))
        for d in [ROOT / "configs", *(ROOT / "configs").rglob("*")]
        if d.is_dir()
    }
    assert listed == code | data, "update [tool.setuptools] packages in pyproject.toml"


_PROBE = """
import pathlib, sys, tomllib
import pipeline
from pipeline.core.config import CONFIGS_DIR, DEFAULT_CONFIG, load_config
from pipeline.core.vocabulary import default_vocabulary
from pipeline.model.loaders import load_model

here = pathlib.Path(pipeline.__file__).parent
assert here.is_relative_to(pathlib.Path(sys.prefix)), here  # the wheel, not the checkout
assert CONFIGS_DIR == here / "configs", CONFIGS_DIR
assert {s: dict(v) for s, v in load_config(DEFAULT_CONFIG).sections.items()} == {
    s: dict(v) for s, v in load_config().sections.items()
}
assert len(default_vocabulary().keywords) > 50
assert len(load_model("full_body").markers) > 100
print("ok", CONFIGS_DIR)
"""


@pytest.mark.slow
def test_wheel_install_carries_models_vocabulary_and_defaults(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    junk = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "pipeline", src / "pipeline", ignore=junk)
    shutil.copytree(ROOT / "configs", src / "configs", ignore=junk)

    def run(*cmd, **kw):
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, **kw)
        assert r.returncode == 0, f"{cmd}\n{r.stdout}\n{r.stderr}"
        return r.stdout

    run(
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "-q",
        "-w",
        "dist",
        str(src),
    )
    (wheel,) = (tmp_path / "dist").glob("mocap_pipeline-*.whl")
    venv = tmp_path / "venv"
    run(sys.executable, "-m", "venv", "--without-pip", str(venv))
    py = venv / "bin" / "python"
    # the new environment sees this one's dependencies (torch, numpy, ...) but not its pipeline:
    # a .pth line adds the directory without running the editable install's own .pth hook
    purelib = Path(run(str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip())
    outer = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (purelib / "_outer_env.pth").write_text("\n".join(sorted(outer)) + "\n")
    run(
        sys.executable,
        "-m",
        "pip",
        "--python",
        str(py),
        "install",
        "--no-deps",
        "--no-index",
        "-q",
        str(wheel),
    )

    out = run(str(venv / "bin" / "mocap"), "model", "full_body")
    assert "model 'full_body'" in out and str(purelib / "pipeline" / "configs" / "models") in out
    assert run(str(py), "-c", _PROBE).startswith("ok ")
