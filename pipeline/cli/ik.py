"""``mocap ik MODEL_OR_SUBJECT TRIAL... --out DIR``: joint angles for motion trials."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch

from ..core.config import config_from_dict, load_config
from ..core.errors import ConfigError, SolverError
from ..ik.api import CoordinateTask, IKOptions, solve_ik
from ..ik.problem import targets_from_trial, weights_from_opensim_setup
from ..ik.status import Status
from ..io.ik_files import FORMATS, unique_stems, write_ik_outputs
from ..io.opensim_setup import read_ik_setup
from ..io.readers import read_trial
from ..model.loaders import load_model

HELP = "inverse kinematics of motion trials with a model (or a subject folder from `mocap static`)"

log = logging.getLogger(__name__)


def add_arguments(p) -> None:
    p.add_argument(
        "model",
        help="model file (.osim/.toml/.jnt), built-in model name, or a "
        "subject folder written by `mocap static`",
    )
    p.add_argument("trials", nargs="+", help="motion trials (TRC, TRB, C3D)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--setup", help="OpenSim IK setup XML: marker weights, coordinate tasks, time range")
    p.add_argument("--format", default="mot", help=f"comma list of {sorted(FORMATS)} (default mot)")
    p.add_argument(
        "--config", help="run configuration TOML; its [ik] section sets the solver (docs/configuration.md)"
    )
    p.add_argument("--dtype", choices=["float64", "float32"], help="IK precision (default [ik] dtype)")
    p.add_argument(
        "--warm-start",
        action="store_true",
        default=None,
        help="also start each frame from the previous one; flag disagreements (default [ik] warm_start)",
    )
    p.add_argument("--time-range", nargs=2, type=float, metavar=("T0", "T1"))
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _resolve_model(arg: str):
    p = Path(arg)
    if p.is_dir():
        cands = sorted(p.glob("*scaled*.toml")) or sorted(p.glob("*.toml")) or sorted(p.glob("*.osim"))
        if not cands:
            raise ConfigError(
                "subject folder holds no scaled model (.toml or .osim)",
                path=p,
                fix="run `mocap static` first, or pass a model file",
            )
        return load_model(cands[0]), cands[0]
    return load_model(arg), p


def _ik_options(args) -> IKOptions:
    """``[ik]`` of ``--config`` (or the defaults), then the command-line flags."""
    cfg = load_config(args.config)
    over = {k: v for k, v in (("dtype", args.dtype), ("warm_start", args.warm_start)) if v is not None}
    if over:
        cfg = config_from_dict({"ik": over}, source="<command line>", base=cfg)
    return IKOptions.from_config(cfg)


def run(args) -> int:
    opts = _ik_options(args)  # a bad config fails before any work
    model, model_path = _resolve_model(args.model)
    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    setup = None
    weights, time_range = None, args.time_range
    tasks: tuple[CoordinateTask, ...] = ()
    if args.setup:
        setup = read_ik_setup(args.setup)
        weights, tasks = weights_from_opensim_setup(model, setup)
        time_range = time_range or setup.time_range
    rows, names = [], []
    for path in args.trials:
        trial = read_trial(path)
        for w in trial.warnings:
            log.warning("%s: %s", path, w)
        Y, mask, t, match = targets_from_trial(model, trial, time_range=time_range)
        if match.unused:
            log.info(
                "%s: %d trial marker(s) not in the model: %s",
                path,
                len(match.unused),
                ", ".join(match.unused),
            )
        rows.append((Y, mask, t))
        names.append(Path(path).stem)
    S = len(rows)
    F = max(r[0].shape[0] for r in rows)
    M = len(model.markers)
    Yb = torch.zeros(S, F, M, 3, dtype=torch.float64)
    Mb = torch.zeros(S, F, M, dtype=torch.bool)
    Tb = torch.full((S, F), float("nan"), dtype=torch.float64)
    frames = torch.zeros(S, dtype=torch.long)
    for s, (Y, mask, t) in enumerate(rows):
        n = Y.shape[0]
        Yb[s, :n], Mb[s, :n], Tb[s, :n], frames[s] = Y, mask, t, n
    total = int(frames.sum())

    def progress(done, all_):
        log.info("ik: %d / %d frames", done, all_)

    result = solve_ik(
        model,
        Yb,
        Mb,
        weights=weights,
        coordinate_tasks=tasks,
        frames=frames,
        time=Tb,
        subject_names=names,
        options=opts,
        progress=progress,
    )
    if result.count(Status.TOO_FEW_MARKERS) == total:
        raise SolverError(
            "no frame could be solved (too few markers matched the model)",
            fix="check marker names against the model (`mocap inspect`, `mocap model`)",
        )
    out = Path(args.out)
    stems = unique_stems([(None, n) for n in names])
    written = write_ik_outputs(result, model, out, stems, formats=formats)
    summary = {
        "model": str(model_path),
        "trials": names,
        **result.summary(),
        "files": [str(p) for p in written],
        "warnings": list(result.warnings),
        "events": [{**e.row(), "trial": n} for s, n in enumerate(names) for e in result.events(s)],
    }
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(
            f"ik: {len(names)} trial(s), {summary['frames']} frames, {summary['converged']} "
            f"converged, {summary['too_few_markers']} unsolvable, mean marker RMS "
            f"{summary['marker_rms_mm_mean']:.2f} mm -> {out}"
        )
        for w in result.warnings:
            print(f"  warning: {w}")
        for ev in summary["events"]:
            if ev["kind"] != "wrap":
                print(f"  {ev['trial']}: {ev['kind']}: {ev['message']}")
    return 0
