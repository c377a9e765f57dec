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


def test_explore_run_notebook_runs_on_the_demo(demo_run, monkeypatch):
    """notebooks/explore_run.ipynb top to bottom on `make demo`'s output."""
    monkeypatch.setenv("MOCAP_RUN", str(demo_run))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(ROOT / "notebooks")
    nb = json.loads((ROOT / "notebooks/explore_run.ipynb").read_text())
    assert all(not c.get("outputs") for c in nb["cells"] if c["cell_type"] == "code")  # committed clean
    ns: dict = {}
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            exec(compile("".join(cell["source"]), "explore_run.ipynb", "exec"), ns)  # noqa: S102
    import matplotlib.pyplot as plt

    assert list(ns["flagged"]["session"]) == ["S05", "S06"]  # the planted flag and failure
    assert ns["marker"] == "RThigh" and bool(ns["m"].set_index("session").loc["S05", "flagged"])
    assert ns["stack"].shape == (10, 101) and ns["shown"] == ["S01", "S02", "S03"]
    assert len(ns["worst"]) == 5 and ns["per_marker"].notna().all()
    plt.close("all")
