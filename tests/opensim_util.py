"""OpenSim as a test oracle: always on copies, always from a temporary directory.

OpenSim writes ``opensim.log`` into its working directory and may write next to a
model, so every helper here copies its inputs into ``tmpdir`` and runs there.
Imported by tests as ``from tests.opensim_util import ...``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import opensim

__all__ = ["working_dir", "copy_into", "OsimOracle", "run_opensim_ik", "rajagopal_scaled_models"]

opensim.Logger.setLevelString("error")


@contextlib.contextmanager
def working_dir(path: str | Path) -> Iterator[Path]:
    """chdir to ``path`` for the block (OpenSim's log lands there), then back."""
    old = os.getcwd()
    os.chdir(path)
    try:
        yield Path(path)
    finally:
        os.chdir(old)


def copy_into(src: str | Path, tmpdir: str | Path, name: str | None = None) -> Path:
    """Copy ``src`` into ``tmpdir`` (geometry files are not needed) and return the copy."""
    dst = Path(tmpdir) / (name or Path(src).name)
    if not (dst.exists() and dst.resolve() == Path(src).resolve()):
        shutil.copyfile(src, dst)
    return dst


class OsimOracle:
    """An OpenSim model loaded once from a copy in ``tmpdir``; poses set by name.

    Coordinates are unlocked and unclamped in the oracle's state, so positions
    are pure forward kinematics of the values given.

    ``marker_names`` / ``body_names`` follow OpenSim's set order.
    """

    def __init__(self, model_path: str | Path, tmpdir: str | Path) -> None:
        self.tmpdir = Path(tmpdir)
        copy = copy_into(model_path, self.tmpdir)
        with working_dir(self.tmpdir):
            self.model = opensim.Model(str(copy))
            self.state = self.model.initSystem()
        cs = self.model.getCoordinateSet()
        self.coordinate_names = tuple(cs.get(i).getName() for i in range(cs.getSize()))
        for i in range(cs.getSize()):  # an FK oracle: any value, as given
            cs.get(i).setLocked(self.state, False)
            cs.get(i).setClamped(self.state, False)
        ms = self.model.getMarkerSet()
        self.marker_names = tuple(ms.get(i).getName() for i in range(ms.getSize()))
        bs = self.model.getBodySet()
        self.body_names = tuple(bs.get(i).getName() for i in range(bs.getSize()))

    def pose(self, values: dict[str, float]) -> np.ndarray:
        """``(C,)`` values in ``coordinate_names`` order from ``values`` by name.

        Coordinates not given must be dependents of CoordinateCouplerConstraints;
        they are computed with OpenSim's own coupler function (times its scale).
        """
        q = dict(values)
        cons = self.model.getConstraintSet()
        for i in range(cons.getSize()):
            c = opensim.CoordinateCouplerConstraint.safeDownCast(cons.get(i))
            if c is None:
                continue
            ind = c.getIndependentCoordinateNames()
            x = opensim.Vector(ind.getSize(), 0.0)
            for k in range(ind.getSize()):
                x.set(k, q[ind.get(k)])
            scale = opensim.PropertyHelper.getValueDouble(c.getPropertyByName("scale_factor"))
            q[c.getDependentCoordinateName()] = scale * c.getFunction().calcValue(x)
        return np.array([q[n] for n in self.coordinate_names])

    def _set(self, names: Sequence[str], q: np.ndarray) -> None:
        cs = self.model.getCoordinateSet()
        for n, v in zip(names, q):
            # enforce_constraints=False: set raw values (no clamping, no assembly)
            cs.get(n).setValue(self.state, float(v), False)
        self.model.realizePosition(self.state)

    def markers(self, names: Sequence[str], q: np.ndarray) -> np.ndarray:
        """Marker positions in ground ``(B, M, 3)`` for ``q (B, C)`` given per coordinate name."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        ms = self.model.getMarkerSet()
        out = np.empty((q.shape[0], ms.getSize(), 3))
        for b in range(q.shape[0]):
            self._set(names, q[b])
            for k in range(ms.getSize()):
                out[b, k] = ms.get(k).getLocationInGround(self.state).to_numpy()
        return out

    def bodies(self, names: Sequence[str], q: np.ndarray) -> np.ndarray:
        """Body poses ``(B, Nbody, 4, 4)`` (ground <- body) in OpenSim's body-set order."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        bs = self.model.getBodySet()
        out = np.zeros((q.shape[0], bs.getSize(), 4, 4))
        for b in range(q.shape[0]):
            self._set(names, q[b])
            for k in range(bs.getSize()):
                X = bs.get(k).getTransformInGround(self.state)
                R = X.R()
                out[b, k, :3, :3] = [[R.get(i, j) for j in range(3)] for i in range(3)]
                out[b, k, :3, 3] = X.p().to_numpy()
                out[b, k, 3, 3] = 1.0
        return out


def run_opensim_ik(
    model_path: str | Path,
    trc_path: str | Path,
    setup_xml: str | Path,
    time_range: tuple[float, float],
    tmpdir: str | Path,
) -> tuple[np.ndarray, tuple[str, ...], np.ndarray]:
    """Run OpenSim's InverseKinematicsTool on copies; return ``(time (F,), names, q_deg (F, C))``.

    The setup's task set (inline or ``file=``), weights, accuracy and constraint
    weight are used as written; model, marker file, time range and output are
    replaced by the arguments.  Rotational columns are in degrees, translations in
    metres (the IK tool's output convention).
    """
    from pipeline.io.mot import read_motion
    from pipeline.io.opensim_setup import read_ik_setup

    tmp = Path(tmpdir)
    setup = read_ik_setup(setup_xml)
    setup_copy = copy_into(setup_xml, tmp)
    if setup.tasks.source is not None:
        copy_into(setup.tasks.source, tmp)
    model = copy_into(model_path, tmp)
    trc = copy_into(trc_path, tmp)
    out = tmp / "opensim_ik.mot"
    with working_dir(tmp):
        tool = opensim.InverseKinematicsTool(str(setup_copy))
        tool.set_model_file(str(model))
        tool.setMarkerDataFileName(str(trc))
        tool.setStartTime(float(time_range[0]))
        tool.setEndTime(float(time_range[1]))
        tool.setResultsDir(str(tmp))
        tool.setOutputMotionFileName(str(out))
        tool.set_report_errors(False)
        tool.set_report_marker_locations(False)
        if not tool.run():
            raise RuntimeError(f"OpenSim IK failed for {model_path} / {trc_path}")
    mot = read_motion(out)
    return mot.time, mot.names, mot.values


def rajagopal_scaled_models(rajagopal: str | Path, tmpdir: str | Path) -> dict[str, Path]:
    """OpenSim's ScaleTool on the shipped Rajagopal scale setups, in a copy of the pipeline's
    folder layout under ``tmpdir`` (``generic_unscaled.osim``, ``Scale/``, ``ExpData/``).

    run: ``scale_setup_run.xml`` as shipped (measurements + marker placement on
    ``static_run.trc``).  walk: upstream runs ``scale_setup_walk_scaleOnly.xml`` (not
    shipped) and then ``scale_setup_walk.xml`` (marker placement on ``static_walk_2.trc``,
    which reads the scale-only model): the scale-only step is rebuilt from the shipped
    setup -- the generic model with ``markerset_walk_preScale.xml``, scaled by the shipped
    ``scaleSet_applied_walk.xml`` (that step's own output), no marker placement.
    Returns ``{"walk": Path, "run": Path}`` of the scaled models (``Scale/subject_scaled_*.osim``).
    """
    src, tmp = Path(rajagopal), Path(tmpdir)
    (tmp / "Scale").mkdir(parents=True, exist_ok=True)
    (tmp / "ExpData").mkdir(exist_ok=True)
    copy_into(src / "Rajagopal2016.osim", tmp, "generic_unscaled.osim")
    for f in ("static_run.trc", "static_walk_2.trc"):
        copy_into(src / f, tmp / "ExpData")
    for f in (
        "scale_setup_run.xml",
        "scale_setup_walk.xml",
        "markerset_walk_preScale.xml",
        "scaleSet_applied_walk.xml",
    ):
        copy_into(src / f, tmp / "Scale")
    scale = tmp / "Scale"
    out = {"walk": scale / "subject_scaled_walk.osim", "run": scale / "subject_scaled_run.osim"}
    with working_dir(scale):
        if not opensim.ScaleTool("scale_setup_run.xml").run():
            raise RuntimeError("OpenSim ScaleTool failed on scale_setup_run.xml")
        tool = opensim.ScaleTool("scale_setup_walk.xml")
        gm = tool.getGenericModelMaker()
        gm.setModelFileName("../generic_unscaled.osim")
        gm.setMarkerSetFileName("markerset_walk_preScale.xml")
        ms = tool.getModelScaler()
        ms.setApply(True)
        order = opensim.ArrayStr()
        order.append("manualScale")
        ms.setScalingOrder(order)
        ms.setScaleSetFile("scaleSet_applied_walk.xml")
        ms.setPreserveMassDist(True)
        ms.setOutputModelFileName(out["walk"].name)
        tool.getMarkerPlacer().setApply(False)
        tool.run()  # returns False without a marker placement step; the model is written
        if not out["walk"].is_file():
            raise RuntimeError("OpenSim ScaleTool wrote no scale-only walk model")
        if not opensim.ScaleTool("scale_setup_walk.xml").run():
            raise RuntimeError("OpenSim ScaleTool failed on scale_setup_walk.xml")
    return out
