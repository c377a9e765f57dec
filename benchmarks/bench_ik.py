"""IK speed and accuracy per core: our batched solver vs OpenSim's InverseKinematicsTool and biorbd.

    python -m benchmarks.bench_ik [--quick] [--no-scaling] [--cases a,b,...]

Cases (all tools on the same model and frames):

* ``gait2392_walk1``: scaled subject01 model, walk1 0.5-2.5 s, the weights and coordinate
  tasks of subject01_Setup_IK.xml.
* ``gait2392_decoupled``: the same model with the knee couplings frozen at the default pose
  and subtalar/mtp locked (what biorbd can represent), uniform weights -- also vs biorbd.
* ``rajagopal_walk`` / ``rajagopal_run``: Rajagopal 2016 scaled by OpenSim's own ScaleTool
  with the shipped setups (:mod:`benchmarks.rajagopal`), the trials and weights of
  ``ik_setup_{walk,run}.xml`` (full body with arms; couplers as coupled coordinates).
* ``full_body``: our full-body model with arms and hands (configs/models/full_body.toml,
  written as .osim for OpenSim), a smooth synthetic gait-like motion with 1 mm noise -- also
  vs biorbd.
* ``scaling``: our solver alone at 1e3 ... 1e6 frames and 1-100 subjects, peak RSS measured
  in a fresh subprocess per size.

Per case and tool one JSON line with ``case, tool, threads, frames, fps, marker_rms_mm,
iterations``.  OpenSim's IK and biorbd's are single-threaded: they run once (threads 1) and
their 2-core figure is two independent processes, i.e. twice the single-process rate
(``threads: 2``, ``"method": "2 x 1-process fps"``).  Ours runs at 1 and at 2 torch threads
on the real frames tiled with 1 mm noise (speed) and on the real frames themselves (marker
RMS, iterations per frame from a cold start on every frame, and the RMS after 2, 4 and 8
iterations: ``rms_after_mm``).  ``fps`` is wall-clock; ``cpu_fps`` frames per second of
process CPU time (every tool here runs in this process), the figure to compare while the
machine is loaded.  The final line holds the ratios of this run::

    {"ratios_per_core": {case: ours float32 at 1 thread fps / opensim fps},
     "ratios_vs_biorbd_per_core": {case: ... / biorbd fps}, "ratios_per_core_float64": ...,
     "ratios_2cores": ..., "ratios_per_core_cpu": ..., "rms_mm_minus_opensim": ...,
     "iterations": {case:dtype: mean LM iterations per frame}, "rms_after_mm": ...}
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import io
import json
import logging
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from . import find_shared

ROOT = Path(__file__).resolve().parents[1]


SHARED = find_shared() / "data"
OS = SHARED / "opensim"
MODEL_2392 = OS / "reference/gait2392_pipeline/OutputReference/subject01_simbody.osim"
SETUP_2392 = OS / "gait2392/subject01_Setup_IK.xml"
TRC_2392 = OS / "gait2392/subject01_walk1.trc"

DTYPES = ("float32", "float64")
THREADS = (1, 2)
#: iteration budgets of the convergence profile (RMS after k LM iterations)
PROFILE_ITERATIONS = (2, 4, 8)


@dataclass(frozen=True)
class Sizes:
    """Frames and repeats: ``make bench`` (full) or ``make bench-quick``."""

    repeats: int  # timed repetitions per tool and case, best kept (the machine drifts ~30 %)
    peer_repeats: int
    tiled: dict  # case -> frames ours solves for speed
    full_body_opensim_frames: int


FULL = Sizes(
    repeats=2,
    peer_repeats=2,
    tiled={
        "gait2392_walk1": 50_000,
        "gait2392_decoupled": 50_000,
        "rajagopal_walk": 30_000,
        "rajagopal_run": 30_000,
        "full_body": 20_000,
    },
    full_body_opensim_frames=300,
)
QUICK = Sizes(
    repeats=1,
    peer_repeats=1,
    tiled={
        "gait2392_walk1": 10_000,
        "gait2392_decoupled": 10_000,
        "rajagopal_walk": 6_000,
        "rajagopal_run": 6_000,
        "full_body": 4_000,
    },
    full_body_opensim_frames=100,
)


def tune_malloc() -> None:
    """glibc: keep large blocks instead of returning them to the OS (IK_SPEED.md)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-4, 0)  # M_MMAP_MAX
        libc.mallopt(-1, 2**30)  # M_TRIM_THRESHOLD
    except OSError:  # pragma: no cover - non-glibc
        pass


def emit(rec: dict) -> dict:
    print(json.dumps(rec), flush=True)
    return rec


def rms_mm(model, q, Y, mask, w) -> float:
    """Mean over frames of the unweighted marker RMS over weighted, observed markers (mm)."""
    from pipeline.model.kinematics import fk

    x = fk(model, torch.as_tensor(q, dtype=torch.float64), segments=False).markers.numpy()
    obs = np.asarray(mask) & (np.asarray(w) > 0)
    e = np.where(obs, np.linalg.norm(x - np.asarray(Y), axis=-1), 0.0)
    return float(np.mean(np.sqrt((e**2).sum(1) / np.maximum(obs.sum(1), 1))) * 1e3)


class Timer:
    """Wall-clock and process-CPU seconds of a block."""

    def __enter__(self):
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.cpu = time.process_time() - self.c0


@dataclass(frozen=True)
class Case:
    """One benchmark case: our model and targets, and what the peers need.

    ``Y (F, M, 3)``, ``mask (F, M)``, ``w (M,)`` marker weights (0 = not used), ``tasks``
    coordinate tasks; OpenSim: ``osim`` model file, ``trc``, ``t_range``, ``renamed`` (our
    marker name -> the name written into the .osim), ``accuracy``; ``biorbd``: also run biorbd.
    """

    name: str
    model: object
    Y: torch.Tensor
    mask: torch.Tensor
    w: torch.Tensor
    tasks: tuple
    osim: Path
    trc: Path
    t_range: tuple[float, float]
    renamed: dict = field(default_factory=dict)
    accuracy: float = 1e-5
    biorbd: bool = False
    note: str = ""


# ------------------------------------------------------------------- OpenSim
def _opensim_ik(case: Case, tmp: Path):
    """Run OpenSim's IK tool (model pre-loaded, so only the solve is timed) -> (Timer, q (F, C))."""
    import opensim

    from pipeline.io.mot import read_motion

    opensim.Logger.setLevelString("error")
    rn = case.renamed
    names = [rn.get(m.name, m.name) for m in case.model.markers]
    cwd = os.getcwd()
    os.chdir(tmp)
    try:
        model = opensim.Model(str(case.osim))
        model.initSystem()
        tool = opensim.InverseKinematicsTool()
        tool.setModel(model)
        ts = tool.getIKTaskSet()
        for name, wv in zip(names, case.w.tolist()):
            t = opensim.IKMarkerTask()
            t.setName(name)
            t.setWeight(float(wv))
            t.setApply(bool(wv > 0))
            ts.cloneAndAppend(t)
        for task in case.tasks:
            t = opensim.IKCoordinateTask()
            t.setName(rn.get(task.name, task.name))
            t.setWeight(float(task.weight))
            t.setValueType(opensim.IKCoordinateTask.DefaultValue)
            ts.cloneAndAppend(t)
        tool.setMarkerDataFileName(str(case.trc))
        tool.setStartTime(case.t_range[0])
        tool.setEndTime(case.t_range[1])
        tool.set_accuracy(case.accuracy)
        tool.set_constraint_weight(float("inf"))
        out = tmp / "os_ik.mot"
        tool.setOutputMotionFileName(str(out))
        tool.set_report_errors(False)
        with Timer() as tm:
            ok = tool.run()
        if not ok:
            raise RuntimeError(f"OpenSim IK failed ({case.name})")
    finally:
        os.chdir(cwd)
    return tm, read_motion(out)


def _best(timers):
    return min(t.wall for t in timers), min(t.cpu for t in timers)


def _peer_lines(case: Case, tool: str, frames: int, wall: float, cpu: float, rms: float, **extra):
    """The single-process line and the 2-core line (two independent processes)."""
    # iterations: neither peer reports them (the key is kept so every line has the same fields)
    base = {"case": case.name, "tool": tool, "frames": frames, "marker_rms_mm": rms, "iterations": None}
    base.update(extra)
    one = emit({**base, "threads": 1, "seconds": wall, "fps": frames / wall, "cpu_fps": frames / cpu})
    two = emit(
        {
            **base,
            "threads": 2,
            "method": "2 x 1-process fps",
            "fps": 2 * frames / wall,
            "cpu_fps": 2 * frames / cpu,
        }
    )
    return [one, two]


def opensim_case(case: Case, sizes: Sizes, tmp: Path):
    timers, mot = [], None
    for _ in range(sizes.peer_repeats):
        tm, mot = _opensim_ik(case, tmp)
        timers.append(tm)
    if case.renamed:
        back = {v: k for k, v in case.renamed.items()}
        mot = dataclasses.replace(mot, names=tuple(back.get(n, n) for n in mot.names))
    q = mot.coordinate_values(case.model)
    F = int(q.shape[0])
    wall, cpu = _best(timers)
    # the frames OpenSim solved are the case's frames (same time range)
    rms = rms_mm(case.model, q, case.Y[:F].numpy(), case.mask[:F].numpy(), case.w.numpy())
    return _peer_lines(
        case, "opensim", F, wall, cpu, rms, markers=int((case.w > 0).sum()), accuracy=case.accuracy
    )


# -------------------------------------------------------------------- biorbd
def biorbd_case(case: Case, sizes: Sizes):
    try:
        import biorbd
    except ImportError:
        return [
            emit(
                {
                    "case": case.name,
                    "tool": "biorbd",
                    "skipped": "biorbd not installed (pip install '.[bench]')",
                }
            )
        ]
    from .biomod import to_biomod

    model = case.model
    text, q_names = to_biomod(model)
    with tempfile.NamedTemporaryFile("w", suffix=".bioMod", delete=False) as f:
        f.write(text)
    bm = biorbd.Model(f.name)
    Yn = np.where(case.mask.numpy()[..., None], case.Y.numpy(), np.nan)
    timers = []
    for _ in range(sizes.peer_repeats):
        ik = biorbd.InverseKinematics(bm, np.ascontiguousarray(Yn.transpose(2, 1, 0)))
        with Timer() as tm, contextlib.redirect_stdout(io.StringIO()):  # it prints every 100 frames
            qb = ik.solve("lm")
        timers.append(tm)
    os.unlink(f.name)
    q = np.tile(np.array([c.default for c in model.coordinates]), (Yn.shape[0], 1))
    for i, n in enumerate(q_names):
        q[:, model.coordinate_index[n]] = qb[i]
    rms = rms_mm(model, q, np.nan_to_num(Yn), np.isfinite(Yn).all(-1), np.ones(len(model.markers)))
    wall, cpu = _best(timers)
    return _peer_lines(case, "biorbd", int(Yn.shape[0]), wall, cpu, rms, coordinates=len(q_names))


# ---------------------------------------------------------------------- ours
def convergence(case: Case, dtype: str) -> dict:
    """On the real frames, every frame from its cold start: marker RMS and iterations per frame
    of the default solve, and the RMS after k LM iterations (no rescue pass)."""
    from pipeline.ik import IKOptions, solve_ik

    kw = dict(weights=case.w, coordinate_tasks=case.tasks)
    r = solve_ik(case.model, case.Y, case.mask, options=IKOptions(dtype=dtype), **kw)
    s = r.summary()
    after = {}
    ik_log = logging.getLogger("pipeline.ik.api")
    level = ik_log.level
    ik_log.setLevel(logging.ERROR)  # "N frame(s) stopped at max_iterations=k" is the point here
    try:
        runs = [
            solve_ik(
                case.model,
                case.Y,
                case.mask,
                options=IKOptions(dtype=dtype, max_iterations=k, rescue=False),
                **kw,
            )
            for k in PROFILE_ITERATIONS
        ]
    finally:
        ik_log.setLevel(level)
    for k, rk in zip(PROFILE_ITERATIONS, runs):
        q = rk.coordinates[0].double()
        after[str(k)] = round(rms_mm(case.model, q, case.Y, case.mask, case.w), 3)
    q = r.coordinates[0].double()
    return {
        "marker_rms_mm": rms_mm(case.model, q, case.Y, case.mask, case.w),
        "iterations": s["iterations_mean"],
        "converged": s["converged"],
        "rms_after_mm": after,
        "real_frames": int(case.Y.shape[0]),
    }


def tiled(case: Case, n_frames: int, noise: float = 1e-3, seed: int = 0):
    """The real frames repeated to ``n_frames`` with ``noise`` (m) Gaussian noise."""
    Yt, Mt = case.Y, case.mask
    reps = n_frames // Yt.shape[0] + 1
    g = torch.Generator().manual_seed(seed)
    Yt = Yt.repeat(reps, 1, 1)[:n_frames]
    Yt = Yt + noise * torch.randn(Yt.shape, generator=g, dtype=Yt.dtype)
    return Yt, Mt.repeat(reps, 1)[:n_frames]


def ours_case(case: Case, sizes: Sizes):
    from pipeline.ik import IKOptions, solve_ik

    out = []
    Yt, Mt = tiled(case, sizes.tiled[case.name])
    kw = dict(weights=case.w, coordinate_tasks=case.tasks)
    for dt in DTYPES:
        conv = convergence(case, dt)
        opts = IKOptions(dtype=dt)
        for threads in THREADS:
            torch.set_num_threads(threads)
            solve_ik(case.model, Yt[:256], Mt[:256], options=opts, **kw)  # warm-up
            timers = []
            for _ in range(sizes.repeats):
                with Timer() as tm:
                    r = solve_ik(case.model, Yt, Mt, options=opts, **kw)
                timers.append(tm)
            wall, cpu = _best(timers)
            F = int(Yt.shape[0])
            out.append(
                emit(
                    {
                        "case": case.name,
                        "tool": f"ours_{dt}",
                        "threads": threads,
                        "frames": F,
                        "seconds": wall,
                        "fps": F / wall,
                        "cpu_fps": F / cpu,
                        **conv,
                        "tiled_iterations": r.summary()["iterations_mean"],
                        "coordinates": len(case.model.coordinates),
                        "markers": int((case.w > 0).sum()),
                    }
                )
            )
    torch.set_num_threads(1)
    return out


def run_case(case: Case, sizes: Sizes, tmp: Path) -> list[dict]:
    recs = opensim_case(case, sizes, tmp)
    if case.biorbd:
        recs += biorbd_case(case, sizes)
    return recs + ours_case(case, sizes)


# --------------------------------------------------------------------- cases
def gait2392_cases(tmp: Path) -> list[Case]:
    from pipeline.ik.problem import targets_from_trial, weights_from_opensim_setup
    from pipeline.io.opensim_setup import read_ik_setup
    from pipeline.io.readers import read_trial
    from pipeline.model.loaders import load_model
    from pipeline.model.osim_writer import write_osim

    from .biomod import decouple

    model = load_model(MODEL_2392)
    setup = read_ik_setup(SETUP_2392)
    w, tasks = weights_from_opensim_setup(model, setup)
    Y, mask, _, _ = targets_from_trial(model, read_trial(TRC_2392), time_range=setup.time_range)
    walk1 = Case(
        "gait2392_walk1", model, Y, mask, w, tasks, MODEL_2392, TRC_2392, setup.time_range, accuracy=1e-5
    )
    base = dataclasses.replace(
        model,
        coordinates=tuple(
            dataclasses.replace(c, locked=c.locked or c.name.startswith(("subtalar", "mtp")))
            for c in model.coordinates
        ),
    )
    dm = decouple(base)
    wd = torch.tensor(
        [1.0 if bool(mask[:, i].any()) else 0.0 for i in range(len(dm.markers))], dtype=torch.float64
    )
    res = write_osim(dm, tmp / "decoupled.osim")
    dec = Case(
        "gait2392_decoupled",
        dm,
        Y,
        mask,
        wd,
        (),
        res.path,
        TRC_2392,
        setup.time_range,
        res.renamed,
        biorbd=True,
    )
    return [walk1, dec]


def rajagopal_cases(tmp: Path) -> list[Case]:
    from pipeline.ik.problem import targets_from_trial, weights_from_opensim_setup
    from pipeline.io.opensim_setup import read_ik_setup
    from pipeline.io.readers import read_trial
    from pipeline.model.osim import load_osim

    from .rajagopal import scaled_models

    out = []
    for which, rc in scaled_models(SHARED, tmp).items():
        model = load_osim(rc.model)
        setup = read_ik_setup(rc.ik_setup)
        w, tasks = weights_from_opensim_setup(model, setup)
        Y, mask, _, _ = targets_from_trial(model, read_trial(rc.trc), time_range=setup.time_range)
        out.append(
            Case(
                f"rajagopal_{which}",
                model,
                Y,
                mask,
                w,
                tasks,
                rc.model,
                rc.trc,
                setup.time_range,
                accuracy=setup.accuracy,
            )
        )
    return out


def smooth_motion(model, n: int, rate: float = 100.0, seed: int = 0) -> torch.Tensor:
    """A gait-like smooth motion ``q (n, C)``: walking along +x, periodic joint curves."""
    g = np.random.default_rng(seed)
    t = np.arange(n) / rate
    q = np.tile(np.array([c.default for c in model.coordinates]), (n, 1))
    ph = 2 * math.pi * 1.0 * t  # 1 Hz stride
    for i, c in enumerate(model.coordinates):
        if c.locked:
            continue
        if c.kind == "translational":
            q[:, i] += 1.2 * t if i == 0 else 0.01 * np.sin(2 * ph + g.uniform(0, 6))
            continue
        amp = math.radians(g.uniform(3, 25))
        q[:, i] += amp * np.sin(ph + g.uniform(0, 2 * math.pi))
        q[:, i] = np.clip(q[:, i], c.range[0], c.range[1])
    return torch.as_tensor(q)


def full_body_case(tmp: Path, sizes: Sizes) -> Case:
    from pipeline.io.trc import write_trc
    from pipeline.io.trial import Trial
    from pipeline.model.kinematics import fk
    from pipeline.model.loaders import load_model
    from pipeline.model.osim_writer import write_osim

    # fingers locked (gait labs rarely track them); the spine and neck consolidated into
    # one joint each and the knee couplings frozen (biomod.consolidate / decouple):
    # OpenSim's IK mis-solves the coupler constraints the distributed joints need in .osim
    # (lumbar off by up to 23 deg, 163 mm RMS, measured), and biorbd cannot express them.
    from .biomod import consolidate, decouple

    fb = consolidate(load_model(ROOT / "configs/models/full_body.toml"))
    model = decouple(
        dataclasses.replace(
            fb,
            coordinates=tuple(
                dataclasses.replace(
                    c,
                    locked=c.locked
                    or (c.component in ("right_hand", "left_hand") and not c.name.startswith("wrist")),
                )
                for c in fb.coordinates
            ),
        )
    )
    n = sizes.full_body_opensim_frames
    q = smooth_motion(model, n)
    x = fk(model, q, segments=False).markers
    g = torch.Generator().manual_seed(1)
    Y = x + 1e-3 * torch.randn(x.shape, generator=g, dtype=x.dtype)
    mask = torch.ones(Y.shape[:2], dtype=torch.bool)
    res = write_osim(model, tmp / "full_body.osim")
    names = tuple(res.renamed.get(m.name, m.name) for m in model.markers)
    trial = Trial(tmp / "full_body.trc", "trc", names, (None,) * len(names), Y.numpy(), 100.0)
    trc = write_trc(tmp / "full_body.trc", trial, units="mm")
    w = torch.ones(len(model.markers), dtype=torch.float64)  # biorbd's IK is unweighted
    return Case(
        "full_body", model, Y, mask, w, (), res.path, trc, (0.0, (n - 1) / 100.0), res.renamed, biorbd=True
    )


CASE_NAMES = ("gait2392_walk1", "gait2392_decoupled", "rajagopal_walk", "rajagopal_run", "full_body")


def build_cases(names, sizes: Sizes, tmp: Path) -> list[Case]:
    cases: list[Case] = []
    if {"gait2392_walk1", "gait2392_decoupled"} & set(names):
        cases += gait2392_cases(tmp)
    if {"rajagopal_walk", "rajagopal_run"} & set(names):
        cases += rajagopal_cases(tmp)
    if "full_body" in names:
        cases.append(full_body_case(tmp, sizes))
    return [c for c in cases if c.name in names]


def _vm_hwm_kib() -> int:
    """Peak resident set of this process (KiB) from /proc: ``ru_maxrss`` would include the
    parent's peak, since Linux keeps it across exec."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # pragma: no cover - not Linux


def scaling_child(frames: int, subjects: int, dtype: str) -> None:
    """Run in a fresh process: one solve of ``frames`` total frames; print JSON with peak RSS."""
    tune_malloc()
    torch.set_num_threads(2)
    from pipeline.ik import IKOptions, solve_ik
    from pipeline.ik.problem import targets_from_trial, weights_from_opensim_setup
    from pipeline.io.opensim_setup import read_ik_setup
    from pipeline.io.readers import read_trial
    from pipeline.model.loaders import load_model

    model = load_model(MODEL_2392)
    setup = read_ik_setup(SETUP_2392)
    w, tasks = weights_from_opensim_setup(model, setup)
    Y, mask, _, _ = targets_from_trial(model, read_trial(TRC_2392), time_range=setup.time_range)
    per = frames // subjects
    dt = torch.float32 if dtype == "float32" else torch.float64
    reps = per // Y.shape[0] + 1
    Yt = Y.to(dt).repeat(reps, 1, 1)[:per].unsqueeze(0).repeat(subjects, 1, 1, 1)
    Mt = mask.repeat(reps, 1)[:per].unsqueeze(0).repeat(subjects, 1, 1)
    # per-subject scale factors through the scaled code path, all 1: the data are the same
    # recording, so random factors would only make a worse-fitting problem (more iterations)
    scale = torch.ones(subjects, len(model.segments), 3, dtype=torch.float64)
    base_rss = _vm_hwm_kib()
    t0 = time.perf_counter()
    r = solve_ik(
        model, Yt, Mt, scale=scale, weights=w, coordinate_tasks=tasks, options=IKOptions(dtype=dtype)
    )
    sec = time.perf_counter() - t0
    peak = _vm_hwm_kib()
    print(
        json.dumps(
            {
                "case": f"scaling_{subjects}subj",
                "tool": f"ours_{dtype}",
                "frames": per * subjects,
                "subjects": subjects,
                "coordinates": len(model.coordinates),
                "markers": int((w > 0).sum()),
                "seconds": sec,
                "fps": per * subjects / sec,
                "marker_rms_mm": r.summary()["marker_rms_mm_mean"],
                "peak_rss_mib": peak / 1024,
                "input_rss_mib": base_rss / 1024,
            }
        ),
        flush=True,
    )


def scaling(quick: bool):
    sizes = [(1_000, 1), (10_000, 1), (100_000, 1)] + ([] if quick else [(1_000_000, 1)])
    sizes += [(10_000, 10), (10_000, 100)]
    out = []
    for frames, subjects in sizes:
        for dt in ("float32",) if frames >= 1_000_000 else ("float64", "float32"):
            p = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "benchmarks.bench_ik",
                    "--scaling-child",
                    str(frames),
                    str(subjects),
                    dt,
                ],
                capture_output=True,
                text=True,
                cwd=ROOT,
                env=dict(os.environ, PYTHONPATH=str(ROOT)),
            )
            line = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
            if p.returncode or not line:
                out.append(
                    emit(
                        {
                            "case": f"scaling_{subjects}subj",
                            "tool": f"ours_{dt}",
                            "frames": frames,
                            "error": p.stderr[-500:],
                        }
                    )
                )
            else:
                print(line[-1], flush=True)
                out.append(json.loads(line[-1]))
    return out


def ratios(records) -> dict:
    """The final line: speed ratios of this run (ours / peer) and marker RMS differences."""

    def find(case, tool, threads):
        return next(
            (r for r in records if (r.get("case"), r.get("tool"), r.get("threads")) == (case, tool, threads)),
            None,
        )

    out: dict[str, dict] = {
        "ratios_per_core": {},
        "ratios_vs_biorbd_per_core": {},
        "ratios_per_core_float64": {},
        "ratios_vs_biorbd_per_core_float64": {},
        "ratios_2cores": {},
        "ratios_per_core_cpu": {},
        "rms_mm_minus_opensim": {},
        "iterations": {},
        "rms_after_mm": {},
    }
    cases = dict.fromkeys(r["case"] for r in records if "case" in r and not r["case"].startswith("scaling"))
    for case in cases:
        for dt, suffix in (("float32", ""), ("float64", "_float64")):
            ours1, ours2 = find(case, f"ours_{dt}", 1), find(case, f"ours_{dt}", 2)
            for peer, key in (("opensim", "ratios_per_core"), ("biorbd", "ratios_vs_biorbd_per_core")):
                p1, p2 = find(case, peer, 1), find(case, peer, 2)
                if ours1 and p1 and "fps" in p1:
                    out[key + suffix][case] = round(ours1["fps"] / p1["fps"], 1)
                if dt == "float32" and ours2 and p2 and "fps" in p2:
                    out["ratios_2cores"][f"{case}:{peer}"] = round(ours2["fps"] / p2["fps"], 1)
                if dt == "float32" and ours1 and p1 and "cpu_fps" in p1:
                    out["ratios_per_core_cpu"][f"{case}:{peer}"] = round(ours1["cpu_fps"] / p1["cpu_fps"], 1)
            p1 = find(case, "opensim", 1)
            if ours1 and p1:
                out["rms_mm_minus_opensim"][f"{case}:{dt}"] = round(
                    ours1["marker_rms_mm"] - p1["marker_rms_mm"], 4
                )
            if ours1:
                out["iterations"][f"{case}:{dt}"] = round(ours1["iterations"], 2)
                out["rms_after_mm"][f"{case}:{dt}"] = ours1["rms_after_mm"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames and repeats (make bench-quick)")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--cases", default=",".join(CASE_NAMES), help="comma list of " + ", ".join(CASE_NAMES))
    ap.add_argument(
        "--scaling-child", nargs=3, metavar=("FRAMES", "SUBJECTS", "DTYPE"), help=argparse.SUPPRESS
    )
    a = ap.parse_args(argv)
    if a.scaling_child:
        scaling_child(int(a.scaling_child[0]), int(a.scaling_child[1]), a.scaling_child[2])
        return 0
    names = [n for n in a.cases.split(",") if n]
    unknown = sorted(set(names) - set(CASE_NAMES))
    if unknown:
        ap.error(f"unknown case(s) {unknown}; choose from {', '.join(CASE_NAMES)}")
    sizes = QUICK if a.quick else FULL
    tune_malloc()
    torch.set_num_threads(1)
    emit({"load": os.getloadavg()[0], "cpus": os.cpu_count(), "torch": torch.__version__, "quick": a.quick})
    records = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for case in build_cases(names, sizes, tmp):
            records += run_case(case, sizes, tmp)
    if not a.no_scaling:
        records += scaling(a.quick)
    emit(ratios(records))
    return 0


if __name__ == "__main__":
    sys.exit(main())
