"""``load_model(path)``: pick the loader by file extension."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..core.config import CONFIGS_DIR
from ..core.errors import ModelError
from .jnt import load_jnt
from .osim import load_osim
from .spec import Model
from .toml import load_toml_model

__all__ = ["load_model", "MODELS_DIR", "builtin_model_path"]

MODELS_DIR = CONFIGS_DIR / "models"


def builtin_model_path(name: str) -> Path:
    """Path of a model shipped in ``configs/models`` (``"full_body"`` -> ``full_body.toml``)."""
    p = MODELS_DIR / (name if name.endswith(".toml") else name + ".toml")
    if not p.is_file():
        shipped = sorted(q.stem for q in MODELS_DIR.glob("*.toml"))
        raise ModelError(f"no built-in model {name!r}", path=p, fix=f"choose one of {shipped}")
    return p


def load_model(path: str | Path, **options: Any) -> Model:
    """Load a model from ``.toml`` (ours), ``.jnt`` (SIMM) or ``.osim`` (OpenSim).

    A bare name without a suffix (``"full_body"``) names a built-in model.
    ``options`` go to the loader (e.g. ``defines={"VARUS_VALGUS": 1}`` for .jnt).
    """
    p = Path(path)
    if not p.suffix and not p.exists():
        p = builtin_model_path(str(path))
    ext = p.suffix.lower()
    if not p.is_file():
        raise ModelError("model file not found", path=p, fix="check the path")
    if ext == ".toml":
        return load_toml_model(p, **options)
    if ext == ".jnt":
        return load_jnt(p, **options)
    if ext == ".osim":
        return load_osim(p, **options)
    raise ModelError(f"unknown model file type {ext!r}", path=p, fix="use a .toml, .jnt or .osim model")
