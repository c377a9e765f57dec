"""Gait-like and static coordinate trajectories (pure numpy; radians and metres out).

**Walking.**  Each joint angle is a periodic cubic spline through keyframes
``(% gait cycle, degrees)`` of the *right* side, 0 % = right initial contact;
the left side uses the same table half a cycle later (the built-in models
mirror left onto right, so equal values mean the same anatomical motion).
The keyframes are approximate values at the gait events of the typical
adult curves in Winter (2009, ch. 4 and appendix) and Perry & Burnfield
(2010) for the sagittal hip/knee/ankle; Kadaba et al. (1990) for pelvis
tilt/obliquity/rotation and hip ab/adduction and rotation (ranges of a few
degrees); arm swing of about +-15 deg at the shoulder, in antiphase with the
ipsilateral hip, and 15-30 deg elbow flexion (order of the values reviewed
by Meyns, Bruijn & Duysens 2013).  They are *not* digitised data: they give
smooth, realistic ranges and timing, which is what IK and QC tests need.
The trunk counter-rotates (lumbar rotation -1.5 x pelvis rotation, lumbar
bending -0.8 x pelvic obliquity) and the neck keeps the head facing forward.

The tables' hip flexion is measured against a pelvis frame tilted about 10 deg
anteriorly (Plug-in-Gait and Winter's data), the model's pelvis frame is level:
``HIP_FLEXION_OFFSET_DEG`` (-9 deg) is added so that the thighs swing symmetrically
about the vertical (+21 / -18 deg) and both feet touch the floor at 0 % and 50 %.

**Gait events (ground truth).**  0 % is right initial contact by construction of
the tables; right foot off at 60 % (the kinematic toe-off of these curves under the
floor rule, and Winter's 60 %); the left side half a cycle later (:data:`EVENT_PHASES`).
:func:`true_events` gives every event of a trial from its start phase and cadence;
``truth.json`` lists them per trial.

Per subject (:func:`gait_style`) each curve is varied as
``c'(p) = m + (1 + a) (c(p) - m) + d`` (``m`` the curve's mean over a stride,
``a ~ N(0, amplitude_cv^2)``, ``d ~ N(0, offset_deg^2)``, not for the pelvis)
and clipped 0.5 deg inside the coordinate's range; the subject also gets a
preferred speed and cadence, which each trial jitters by ``trial_cv``.  Progression: ``pelvis_tx = x0 + v t``
plus a +-6 mm speed fluctuation at twice the stride frequency; lateral sway
``pelvis_tz`` +-20 mm at the stride frequency (towards the stance leg).  The
height ``pelvis_ty`` is set per frame by a **floor rule**: the soft minimum
(``-tau log sum exp(-y/tau)``, ``tau`` = 5 mm) of the heel and toe markers' heights
equals its value in the standing default pose, which produces the vertical
excursion of the pelvis (about 5 cm, lowest in double support) from the leg
angles themselves.
Feet may slide a little: the curves are kinematic, not dynamically consistent.

**Static.**  The default pose (T-pose, docs/model.md) with a random heading,
plus sway of the whole body: pelvis position +-3 mm and angles +-0.5 deg, each
a sum of two sinusoids of random phase at 0.1-0.6 Hz.

References: Winter DA (2009) *Biomechanics and Motor Control of Human
Movement*, 4th ed., Wiley.  Perry J, Burnfield JM (2010) *Gait Analysis:
Normal and Pathological Function*, 2nd ed., Slack.  Kadaba MP, Ramakrishnan
HK, Wootten ME (1990) Measurement of lower extremity kinematics during level
walking. *J Orthop Res* 8(3):383-392.  Meyns P, Bruijn SM, Duysens J (2013)
The how and why of arm swing during human walking. *Gait Posture* 38(4):555-562.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.spec import Model

__all__ = [
    "GaitOptions",
    "StaticOptions",
    "GaitStyle",
    "KEYFRAMES",
    "HAND_POSE",
    "periodic_spline",
    "gait_style",
    "gait_angles",
    "gait_coordinates",
    "static_coordinates",
    "floor_markers",
    "soft_min",
    "EVENT_PHASES",
    "HIP_FLEXION_OFFSET_DEG",
    "true_events",
]

# (% gait cycle from right initial contact, degrees); right side, left = +50 %
KEYFRAMES: dict[str, tuple[tuple[float, float], ...]] = {
    "pelvis_tilt": ((0, 0.0), (12, 1.5), (35, -1.0), (50, 0.0), (62, 1.5), (85, -1.0)),
    "pelvis_list": ((0, 0.0), (15, -4.0), (35, -1.0), (50, 0.0), (65, 4.0), (85, 1.0)),
    "pelvis_rotation": ((0, 5.0), (25, 0.0), (50, -5.0), (75, 0.0)),
    "hip_flexion": ((0, 30.0), (12, 28.0), (30, 12.0), (52, -9.0), (62, 2.0), (75, 22.0), (87, 33.0)),
    "hip_adduction": ((0, 2.0), (15, 8.0), (40, 3.0), (55, -2.0), (65, -7.0), (85, -2.0)),
    "hip_rotation": ((0, 3.0), (20, 5.0), (50, -3.0), (70, -5.0), (90, 2.0)),
    "knee_flexion": (
        (0, 5.0),
        (15, 18.0),
        (38, 4.0),
        (50, 8.0),
        (62, 40.0),
        (73, 62.0),
        (85, 35.0),
        (95, 8.0),
    ),
    "knee_varus": ((0, 0.0), (20, 1.5), (50, 0.0), (73, -2.0)),
    "ankle_angle": (
        (0, 0.0),
        (7, -6.0),
        (30, 5.0),
        (45, 10.0),
        (55, 2.0),
        (62, -17.0),
        (72, -8.0),
        (85, 0.0),
    ),
    "subtalar_angle": ((0, 3.0), (12, -4.0), (40, -2.0), (55, 2.0), (65, 5.0), (85, 2.0)),
    "lumbar_flexion": ((0, 2.0), (25, 3.0), (50, 2.0), (75, 3.0)),
    "neck_flexion": ((0, 0.0), (25, 1.0), (50, 0.0), (75, 1.0)),
    "shoulder_adduction": ((0, -8.0), (50, -10.0)),
    "shoulder_flexion": ((0, -12.0), (25, 2.0), (50, 16.0), (75, 2.0)),
    "shoulder_rotation": ((0, 5.0), (50, 7.0)),
    "elbow_flexion": ((0, 15.0), (25, 20.0), (50, 32.0), (75, 22.0)),
    "forearm_pronation": ((0, 70.0), (50, 74.0)),
    "wrist_flexion": ((0, 0.0), (50, 5.0)),
    "wrist_deviation": ((0, 5.0), (50, 6.0)),
}
#: relaxed hand during walking (deg, constant): fingers slightly flexed
HAND_POSE = {
    "mcp_flexion": 20.0,
    "pip_flexion": 25.0,
    "dip_flexion": 10.0,
    "mcp_lateral": 0.0,
    "cmc1_abduction": 15.0,
    "cmc1_flexion": 10.0,
    "mcp1_flexion": 10.0,
    "ip1_flexion": 10.0,
}
#: added to the tables' hip flexion (deg): their pelvis frame is tilted ~10 deg anteriorly
HIP_FLEXION_OFFSET_DEG = -9.0
#: (side, kind) -> phase of the stride (0 = right initial contact) at which the event happens
EVENT_PHASES: dict[tuple[str, str], float] = {
    ("right", "foot_strike"): 0.0,
    ("left", "foot_off"): 0.10,
    ("left", "foot_strike"): 0.5,
    ("right", "foot_off"): 0.60,
}
_TAU = 0.005  # m, soft-minimum temperature of the floor rule
_FLOOR_KEYWORDS = ("RHeel", "RToe", "LHeel", "LToe")


@dataclass(frozen=True)
class GaitOptions:
    """Walking: speed (m/s), cadence (steps/min), their CVs between subjects and trials,
    per-subject curve variation (relative amplitude, offset in degrees), start ranges (m)."""

    speed: float = 1.3
    cadence: float = 110.0
    speed_cv: float = 0.08
    cadence_cv: float = 0.05
    trial_cv: float = 0.02
    amplitude_cv: float = 0.10
    offset_deg: float = 2.0
    start_x: tuple[float, float] = (-1.6, -1.0)  # pelvis_tx at t = 0 (m)
    start_z: tuple[float, float] = (-0.2, 0.2)

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.cadence > 0):
            raise ValueError("speed and cadence must be > 0")
        if min(self.speed_cv, self.cadence_cv, self.trial_cv, self.amplitude_cv, self.offset_deg) < 0:
            raise ValueError("variations must be >= 0")


@dataclass(frozen=True)
class StaticOptions:
    """Static trial: heading range (deg), sway amplitudes (m, deg) and frequencies (Hz)."""

    heading_deg: float = 15.0
    sway_m: float = 0.003
    sway_deg: float = 0.5
    sway_hz: tuple[float, float] = (0.1, 0.6)


def periodic_spline(knots: np.ndarray, values: np.ndarray, x: np.ndarray) -> np.ndarray:
    """C2 periodic cubic spline with period 1 through ``(knots, values)``, evaluated at ``x``.

    ``knots (n,)`` strictly increasing in ``[0, 1)``; ``x`` any shape (wrapped into [0, 1)).
    Second derivatives ``M`` solve the cyclic system
    ``h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (d_i - d_{i-1})``.
    """
    k = np.asarray(knots, dtype=float)
    v = np.asarray(values, dtype=float)
    n = k.size
    if n == 1:
        return np.full(np.shape(x), v[0])
    h = np.diff(np.append(k, k[0] + 1.0))  # (n,) interval i: k_i -> k_{i+1}
    d = (np.roll(v, -1) - v) / h  # slopes
    A = np.zeros((n, n))
    for r in range(n):
        A[r, (r - 1) % n] += h[r - 1]
        A[r, r] += 2.0 * (h[r - 1] + h[r])
        A[r, (r + 1) % n] += h[r]
    M = np.linalg.solve(A, 6.0 * (d - np.roll(d, 1)))
    xw = np.mod(np.asarray(x, dtype=float), 1.0)
    i = np.searchsorted(k, xw, side="right") - 1  # -1 -> the wrap interval n-1
    i = np.where(i < 0, n - 1, i)
    u = np.where(xw < k[i], xw + 1.0, xw) - k[i]
    hi, Mi, Mj = h[i], M[i], M[(i + 1) % n]
    vi, vj = v[i], v[(i + 1) % n]
    return (
        (Mi * (hi - u) ** 3 + Mj * u**3) / (6 * hi)
        + (vi / hi - Mi * hi / 6) * (hi - u)
        + (vj / hi - Mj * hi / 6) * u
    )


def _curve(name: str, phase: np.ndarray) -> np.ndarray:
    kf = np.array(KEYFRAMES[name], dtype=float)
    return periodic_spline(kf[:, 0] / 100.0, kf[:, 1], phase)


def _sided(model: Model, base: str) -> list[tuple[str, float]]:
    """Coordinates ``base_r`` / ``base_l`` that exist, with their phase shift."""
    out = []
    for suffix, shift in (("_r", 0.0), ("_l", 0.5)):
        if base + suffix in model.coordinate_index:
            out.append((base + suffix, shift))
    return out


def _hand_coords(model: Model) -> dict[str, float]:
    """Relaxed-hand coordinate values (rad) for the finger coordinates the model has."""
    out = {}
    for c in model.coordinates:
        for key, deg in HAND_POSE.items():
            if key in ("mcp_flexion", "pip_flexion", "dip_flexion", "mcp_lateral"):
                joint, what = key.split("_")
                hit = any(c.name == f"{joint}{n}_{what}_{s}" for n in (2, 3, 4, 5) for s in "rl")
            else:
                hit = c.name in (f"{key}_r", f"{key}_l")
            if hit:
                out[c.name] = math.radians(deg)
    return out


@dataclass(frozen=True)
class GaitStyle:
    """One subject's way of walking: ``amplitude``/``offset_deg`` per KEYFRAMES row and side
    (``(2,)`` each: right, left), preferred speed (m/s) and cadence (steps/min)."""

    amplitude: dict
    offset_deg: dict
    speed: float
    cadence: float


def gait_style(rng: np.random.Generator, options: GaitOptions = GaitOptions()) -> GaitStyle:
    """Draw a subject's :class:`GaitStyle` (every KEYFRAMES row, whatever the model has)."""
    amp, off = {}, {}
    for base in KEYFRAMES:
        amp[base] = rng.normal(0.0, options.amplitude_cv, size=2)
        off[base] = rng.normal(0.0, options.offset_deg, size=2)
    speed = options.speed * (1.0 + rng.normal(0.0, options.speed_cv))
    cadence = options.cadence * (1.0 + rng.normal(0.0, options.cadence_cv))
    return GaitStyle(amp, off, float(speed), float(cadence))


def gait_angles(model: Model, phase: np.ndarray, style: GaitStyle) -> np.ndarray:
    """``(F, C)`` coordinates (rad; translations at their defaults) for stride phases ``phase (F,)``."""
    q = np.tile([c.default for c in model.coordinates], (phase.size, 1))
    ix = model.coordinate_index
    cycle = np.linspace(0.0, 1.0, 400, endpoint=False)
    deg = {}
    for base in KEYFRAMES:
        names = [(base, 0.0)] if base in ix else _sided(model, base)
        for k, (name, shift) in enumerate(names):
            c = _curve(base, phase + shift)
            m = float(_curve(base, cycle).mean())  # the curve's mean over a stride
            a, d = style.amplitude[base][k], style.offset_deg[base][k]
            deg[name] = m + (1.0 + a) * (c - m) + (0.0 if name.startswith("pelvis") else d)
            if base == "hip_flexion":
                deg[name] = deg[name] + HIP_FLEXION_OFFSET_DEG
    # trunk and head follow the pelvis (counter-rotation, head kept level and forward)
    if "pelvis_rotation" in deg and "lumbar_rotation" in ix:
        deg["lumbar_rotation"] = -1.5 * deg["pelvis_rotation"]
    if "pelvis_list" in deg and "lumbar_bending" in ix:
        deg["lumbar_bending"] = -0.8 * deg["pelvis_list"]
    if "neck_rotation" in ix:
        deg["neck_rotation"] = -0.9 * (deg.get("pelvis_rotation", 0) + deg.get("lumbar_rotation", 0))
    if "neck_bending" in ix:
        deg["neck_bending"] = -0.9 * (deg.get("pelvis_list", 0) + deg.get("lumbar_bending", 0))
    for name, v in deg.items():
        q[:, ix[name]] = np.radians(v)
    for name, v in _hand_coords(model).items():
        q[:, ix[name]] = v
    return _clip(model, q)


def _clip(model: Model, q: np.ndarray) -> np.ndarray:
    """Keep clamped coordinates 0.5 deg inside their range (IK must be able to reach the truth)."""
    margin = math.radians(0.5)
    for j, c in enumerate(model.coordinates):
        if c.clamped and c.kind == "rotational" and not c.locked:
            q[:, j] = np.clip(q[:, j], c.range[0] + margin, c.range[1] - margin)
    return q


def floor_markers(model: Model) -> list[int]:
    """Model marker indices the floor rule uses (heels and toes, by keyword)."""
    return [i for i, m in enumerate(model.markers) if m.keyword in _FLOOR_KEYWORDS]


def soft_min(y: np.ndarray) -> np.ndarray:
    """``-tau log sum exp(-y / tau)`` over the last axis (stable)."""
    lo = y.min(axis=-1, keepdims=True)
    return (lo - _TAU * np.log(np.exp(-(y - lo) / _TAU).sum(axis=-1, keepdims=True)))[..., 0]


def gait_coordinates(
    model: Model,
    n_frames: int,
    rate: float,
    rng: np.random.Generator,
    style: GaitStyle,
    options: GaitOptions = GaitOptions(),
) -> tuple[np.ndarray, dict]:
    """``(F, C)`` walking coordinates except the floor-rule height, and the trial's parameters.

    The subject's ``style`` fixes the curves; ``rng`` draws this trial's start phase and
    position and a ``trial_cv`` jitter of speed and cadence.  ``pelvis_ty`` is left at its
    default (:mod:`pipeline.synth.subjects` applies the floor rule after scaling: it needs
    FK).  Returns ``(q, info)``, info = speed (m/s), cadence (steps/min), start phase.
    """
    v = style.speed * (1.0 + rng.normal(0.0, options.trial_cv))
    cad = style.cadence * (1.0 + rng.normal(0.0, options.trial_cv))
    f = cad / 120.0  # strides per second
    phi0 = float(rng.uniform())
    x0 = float(rng.uniform(*options.start_x))
    z0 = float(rng.uniform(*options.start_z))
    t = np.arange(n_frames) / float(rate)
    phase = phi0 + f * t
    q = gait_angles(model, phase, style)
    ix = model.coordinate_index
    if "pelvis_tx" in ix:
        q[:, ix["pelvis_tx"]] = x0 + v * t + 0.006 * np.sin(4 * np.pi * phase)
    if "pelvis_tz" in ix:
        q[:, ix["pelvis_tz"]] = z0 + 0.020 * np.sin(2 * np.pi * phase)
    return q, {"speed": float(v), "cadence": float(cad), "start_phase": phi0}


def true_events(info: dict, n_frames: int, rate: float) -> list[dict]:
    """Ground-truth gait events of a walking trial: ``[{side, kind, time, frame}, ...]`` by time.

    ``info`` is the trial's ``gait_coordinates`` info (start phase, cadence); an event of
    phase ``p`` (:data:`EVENT_PHASES`) happens at ``t = (k + p - phase0) / f`` for integer k,
    ``f`` = strides per second; times on the trial clock (frame 1 at 0 s), frames 1-based.
    """
    f = float(info["cadence"]) / 120.0
    phi0 = float(info["start_phase"])
    end = (n_frames - 1) / float(rate)
    out = []
    for (side, kind), p in EVENT_PHASES.items():
        k = math.ceil(phi0 - p)
        while (t := (k + p - phi0) / f) <= end:
            if t >= 0:
                out.append({"side": side, "kind": kind, "time": t, "frame": int(round(t * rate)) + 1})
            k += 1
    return sorted(out, key=lambda e: e["time"])


def _sway(rng: np.random.Generator, t: np.ndarray, amp: float, hz: tuple[float, float]) -> np.ndarray:
    out = np.zeros_like(t)
    for _ in range(2):
        out += 0.5 * amp * np.sin(2 * np.pi * (rng.uniform(*hz) * t + rng.uniform()))
    return out


def static_coordinates(
    model: Model,
    n_frames: int,
    rate: float,
    rng: np.random.Generator,
    options: StaticOptions = StaticOptions(),
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Default pose + heading + sway: ``(q (F, C), q_ref (C,), info)``.

    ``q_ref`` is the sway-free pose (its joint centres go into the ground truth).
    ``pelvis_ty`` stays at its default (the floor rule is applied after scaling).
    """
    ix = model.coordinate_index
    q_ref = np.array([c.default for c in model.coordinates], dtype=float)
    heading = float(rng.uniform(-options.heading_deg, options.heading_deg))
    pos = rng.uniform(-0.3, 0.3, size=2)
    if "pelvis_rotation" in ix:
        q_ref[ix["pelvis_rotation"]] = math.radians(heading)
    if "pelvis_tx" in ix:
        q_ref[ix["pelvis_tx"]] = pos[0]
    if "pelvis_tz" in ix:
        q_ref[ix["pelvis_tz"]] = pos[1]
    t = np.arange(n_frames) / float(rate)
    q = np.tile(q_ref, (n_frames, 1))
    for name, amp in (
        ("pelvis_tx", options.sway_m),
        ("pelvis_tz", options.sway_m),
        ("pelvis_tilt", math.radians(options.sway_deg)),
        ("pelvis_list", math.radians(options.sway_deg)),
        ("pelvis_rotation", math.radians(options.sway_deg)),
    ):
        s = _sway(rng, t, amp, options.sway_hz)  # drawn even if absent: stable stream
        if name in ix:
            q[:, ix[name]] += s
    return q, q_ref, {"heading_deg": heading}
