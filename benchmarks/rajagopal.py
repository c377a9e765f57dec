"""OpenSim's own scaled Rajagopal 2016 models for the walking and running trials.

The shipped setups (``../shared/data/opensim/rajagopal``) are run through OpenSim's
``ScaleTool`` in a temporary folder laid out as the setups expect (``generic_unscaled.osim``
one level up, the trials in ``../ExpData``):

* **run**: ``scale_setup_run.xml`` is complete -- measurement-based and manual scaling of the
  generic model (its own marker set is the running trial's), then marker placement on
  ``static_run.trc``.
* **walk**: ``scale_setup_walk.xml`` only places markers: its generic model is
  ``subject_scaled_walk.osim``, the generic model with the walking marker set
  (``markerset_walk_preScale.xml``) scaled by the applied scale set shipped beside it
  (``scaleSet_applied_walk.xml``, written by the original scaling run); we build that file
  with OpenSim's ``Model.scale`` first, then run the setup (marker placement on
  ``static_walk_2.trc``).

The IK cases use ``ik_setup_{walk,run}.xml``: their marker weights and time ranges.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

RAJ_DIR_NAME = "opensim/rajagopal"


@dataclass(frozen=True)
class RajagopalCase:
    name: str  # "walk" / "run"
    model: Path  # OpenSim's scaled model (.osim)
    trc: Path  # the motion trial
    ik_setup: Path


def _run_in(folder: Path, fn):
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        return fn()
    finally:
        os.chdir(cwd)


def scaled_models(shared: Path, tmp: Path) -> dict[str, RajagopalCase]:
    """Scale the generic model for both trials with OpenSim (in ``tmp``) -> cases by name."""
    import opensim

    opensim.Logger.setLevelString("error")
    src = shared / RAJ_DIR_NAME
    root = tmp / "rajagopal"
    exp, scale = root / "ExpData", root / "Scale"
    exp.mkdir(parents=True, exist_ok=True)
    scale.mkdir(exist_ok=True)
    shutil.copyfile(src / "Rajagopal2016.osim", root / "generic_unscaled.osim")
    for f in ("static_run.trc", "static_walk_2.trc"):
        shutil.copyfile(src / f, exp / f)
    for f in ("scale_setup_run.xml", "scale_setup_walk.xml", "markerset_walk_preScale.xml"):
        shutil.copyfile(src / f, scale / f)
    shutil.copyfile(src / "scaleSet_applied_walk.xml", scale / "scaleSet_applied_walk.xml")

    def walk_generic():
        m = opensim.Model("../generic_unscaled.osim")
        m.updateMarkerSet(opensim.MarkerSet("markerset_walk_preScale.xml"))
        m.finalizeConnections()
        s = m.initSystem()
        if not m.scale(s, opensim.ScaleSet("scaleSet_applied_walk.xml"), True, -1.0):
            raise RuntimeError("OpenSim Model.scale failed (walk)")
        m.printToXML("subject_scaled_walk.osim")

    def scale_tool(setup: str):
        if not opensim.ScaleTool(setup).run():
            raise RuntimeError(f"OpenSim ScaleTool failed on {setup}")

    _run_in(scale, walk_generic)
    for which in ("walk", "run"):
        _run_in(scale, lambda w=which: scale_tool(f"scale_setup_{w}.xml"))
    out = {}
    for which in ("walk", "run"):
        model = scale / f"subject_scaled_{which}.osim"
        if not model.exists():
            raise RuntimeError(f"OpenSim's ScaleTool wrote no {model.name}")
        out[which] = RajagopalCase(
            which, model, src / f"motion_capture_{which}.trc", src / f"ik_setup_{which}.xml"
        )
    return out
