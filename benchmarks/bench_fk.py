"""Forward kinematics (+ marker Jacobian) throughput vs OpenSim, same run.

    python -m benchmarks.bench_fk [--quick]

Models: scaled gait2392 subject01 (23 coordinates, 39 markers) and our full-body
model (82 coordinates, 130 markers).  Ours: ``fk(model, q)`` and
``marker_jacobian(model, q)`` at B = 1, 1e3, 1e5 (float64, 1 and 2 threads).
OpenSim (4.6 Python bindings, one pose at a time): set all coordinates,
``realizePosition``, read every marker's ground location; the Jacobian case adds
``SimbodyMatterSubsystem.calcStationJacobian`` for all markers.  One JSON line per
case; the last line holds ratios.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from .bench_ik import MODEL_2392, ROOT, emit, tune_malloc


def _rate(fn, n_per_call: int, budget: float) -> float:
    fn()
    t0 = time.perf_counter()
    calls = 0
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt > budget and calls >= 2:
            return calls * n_per_call / dt


def ours(name, model, B, jac, threads, budget):
    from pipeline.model.kinematics import fk, marker_jacobian

    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    q0 = torch.tensor([c.default for c in model.coordinates], dtype=torch.float64)
    q = q0 + 0.2 * torch.randn(B, len(q0), generator=g, dtype=torch.float64)
    fn = (lambda: marker_jacobian(model, q)) if jac else (lambda: fk(model, q, segments=False))
    rate = _rate(fn, B, budget)
    return emit(
        {
            "case": f"{name}_{'fk_jac' if jac else 'fk'}",
            "tool": f"ours_t{threads}",
            "batch": B,
            "coordinates": len(model.coordinates),
            "markers": len(model.markers),
            "evals_per_s": rate,
        }
    )


def opensim(name, osim: Path, jac: bool, budget: float):
    import opensim as osm

    osm.Logger.setLevelString("error")
    with tempfile.TemporaryDirectory() as d:
        cwd = os.getcwd()
        os.chdir(d)
        try:
            m = osm.Model(str(osim))
            s = m.initSystem()
        finally:
            os.chdir(cwd)
    cs = m.getCoordinateSet()
    coords = [cs.get(i) for i in range(cs.getSize())]
    ms = m.getMarkerSet()
    markers = [ms.get(i) for i in range(ms.getSize())]
    matter = m.getMatterSubsystem()
    rng = np.random.default_rng(0)
    vals = [c.getDefaultValue() for c in coords]

    def one():
        for c, v in zip(coords, vals):
            c.setValue(s, v + 0.2 * rng.standard_normal(), False)
        m.realizePosition(s)
        out = [mk.getLocationInGround(s) for mk in markers]
        if jac:
            J = osm.Matrix()
            for mk in markers:
                frame = mk.getParentFrame()
                matter.calcStationJacobian(s, frame.getMobilizedBodyIndex(), mk.get_location(), J)
        return out

    rate = _rate(one, 1, budget)
    return emit(
        {
            "case": f"{name}_{'fk_jac' if jac else 'fk'}",
            "tool": "opensim",
            "batch": 1,
            "coordinates": len(coords),
            "markers": len(markers),
            "evals_per_s": rate,
        }
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    tune_malloc()
    budget = 0.5 if a.quick else 2.0
    from pipeline.model.loaders import load_model
    from pipeline.model.osim_writer import write_osim

    recs = []
    with tempfile.TemporaryDirectory() as d:
        fb = load_model(ROOT / "configs/models/full_body.toml")
        fb_osim = write_osim(fb, Path(d) / "full_body.osim").path
        cases = [("gait2392", load_model(MODEL_2392), MODEL_2392), ("full_body", fb, fb_osim)]
        for name, model, osim in cases:
            for jac in (False, True):
                recs.append(opensim(name, osim, jac, budget))
                for B in (1, 1000, 100_000):
                    for threads in (1, 2):
                        # the explicit Jacobian at 1e5 poses: ~12 s a call on gait2392 (left out
                        # by --quick), 26 GB on full_body (never; the IK solver never forms it)
                        if B == 100_000 and jac and (a.quick or name == "full_body"):
                            continue
                        recs.append(ours(name, model, B, jac, threads, budget))
    ratios = {}
    for r in recs:
        if r["tool"].startswith("ours"):
            os_ = next(x for x in recs if x["case"] == r["case"] and x["tool"] == "opensim")
            ratios[f"{r['case']}:B{r['batch']}:{r['tool']}/opensim"] = round(
                r["evals_per_s"] / os_["evals_per_s"], 1
            )
    emit({"ratios": ratios})
    return 0


if __name__ == "__main__":
    sys.exit(main())
