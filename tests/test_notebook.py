"""The notebook tour runs top to bottom (code cells executed in one namespace)."""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_tour_notebook_runs(monkeypatch):
    monkeypatch.chdir(ROOT)
    nb = json.loads((ROOT / "notebooks/tour.ipynb").read_text())
    ns: dict = {}
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), "tour.ipynb", "exec"), ns)  # noqa: S102
    assert ns["scaled"].ok.all()
    assert ns["r"].summary()["converged"] > 0
    assert tuple(ns["out"].jacobian.shape[-2:]) == (3, len(ns["model"].coordinates))
