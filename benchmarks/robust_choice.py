"""The measurement behind the robust IK defaults (docs/ik.md "Outlier-robust solve").

For every variant of the robust stage (IRLS loss x residual scale, and no IRLS at all) on
two trials -- gait2392 subject01 walk1 (the scaled reference model, every marker weight 1)
and a synthetic full_body trial (0.5 mm noise, 1 % dropouts) -- this solves

* the clean trial: the largest difference from the plain least-squares solve (deg, the
  observable rotations) and the samples rejected there (false alarms);
* the planted-fault scenarios of ``tests/ik/test_ik_robust.py`` (several gross errors at
  once: displaced 0.3-1.5 m in all or some frames, frozen, at the origin, collapsed onto
  another marker): the largest difference from the solve without the planted samples, the
  planted samples missed and the clean samples rejected.

One JSON line per (trial, variant, scenario); run on a quiet machine for the times::

    .venv/bin/python -m benchmarks.robust_choice [--shared DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch

from pipeline.ik import IKOptions, solve_ik
from pipeline.ik.problem import targets_from_trial
from pipeline.io.readers import read_trial
from pipeline.model.loaders import load_model
from pipeline.synth import SynthOptions, make_subjects
from tests.conftest import DATA
from tests.ik.test_ik_robust import GAIT2392_FAULTS, PLAIN, SYNTHETIC_FAULTS, _err_deg, _plant

VARIANTS = {
    "geman_mcclure/median": {},
    "cauchy/median": {"robust_loss": "cauchy"},
    "none/median": {"robust_loss": "none"},
    "geman_mcclure/mad": {"robust_scale": "mad"},
}


def _cases(shared: Path):
    base = shared / "opensim"
    model = load_model(base / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim")
    Y, mask, _, _ = targets_from_trial(model, read_trial(base / "gait2392/subject01_walk1.trc"))
    yield "gait2392_walk1", model, Y, mask, {}, GAIT2392_FAULTS[:2]
    o = SynthOptions(static_frames=10, motion_frames=100, motions=1, gaps=0.0, noise_mm=0.5, dropout=0.01)
    sj = make_subjects("full_body", 1, 7, options=o)
    tr = sj.motions[0]
    kw = {"scale": sj.scale[0], "offsets": sj.offsets[0], "active": sj.active[0]}
    yield "synthetic_full_body", sj.compiled, tr.positions[0], tr.mask[0], kw, SYNTHETIC_FAULTS


def _cols(m, clean):
    rot = torch.tensor(
        [c.kind == "rotational" and c.component not in ("right_hand", "left_hand") for c in m.coordinates]
    )
    seen = ~clean.unobservable[0].any(0) & torch.isfinite(clean.coordinates[0]).all(0)
    return torch.nonzero(rot & seen).flatten()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=DATA, help="the shared data folder (as the tests find it)")
    args = ap.parse_args(argv)
    for name, model, Y, mask, kw, scenarios in _cases(args.shared):
        m = model.model if hasattr(model, "model") else model
        names = [mk.name for mk in m.markers]
        clean = solve_ik(model, Y, mask, options=PLAIN, **kw)
        cols = _cols(m, clean)
        refs = []
        for faults in scenarios:
            Yp, mp, planted = _plant(Y, mask, faults, names)
            ref = solve_ik(model, Y, mask & ~planted, options=PLAIN, **kw)
            refs.append((Yp, mp, planted, ref))
        for vname, over in VARIANTS.items():
            opts = dataclasses.replace(IKOptions(), **over)
            t0 = time.perf_counter()
            r = solve_ik(model, Y, mask, options=opts, **kw)
            row = {
                "trial": name,
                "variant": vname,
                "scenario": "clean",
                "deg": round(_err_deg(r.coordinates[0], clean.coordinates[0], cols), 4),
                "false_rejected": int((r.rejected[0] != 0).sum()),
                "seconds": round(time.perf_counter() - t0, 2),
            }
            print(json.dumps(row), flush=True)
            for k, (Yp, mp, planted, ref) in enumerate(refs):
                t0 = time.perf_counter()
                r = solve_ik(model, Yp, mp, options=opts, **kw)
                rej = r.rejected[0] != 0
                row = {
                    "trial": name,
                    "variant": vname,
                    "scenario": f"faults{k + 1}",
                    "deg": round(_err_deg(r.coordinates[0], ref.coordinates[0], cols), 4),
                    "missed": int((planted & ~rej).sum()),
                    "false_rejected": int((rej & ~planted).sum()),
                    "rms_mm": round(float(r.rms[0].nanmean()) * 1e3, 2),
                    "iterations": round(float(r.iterations[0].float().mean()), 2),
                    "seconds": round(time.perf_counter() - t0, 2),
                }
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
