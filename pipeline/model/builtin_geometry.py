"""Geometry of the built-in Mocap Models: anthropometric design numbers and the body parts.

Every point is authored for the right side in one *reference pose* (standing,
anatomical position, all frames parallel to ground, pelvis origin at mid-ASIS);
segment origins are proximal joint centres.  Joint centres satisfy the spec's
static-trial rules on the model's own markers at the default pose
(:func:`hip_centre`, :func:`shoulder_centre`).  :mod:`.builtin` mirrors the
right side, assembles and writes the models.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence

import numpy as np

from ..core.rotations import rotation_matrix_np
from .spec import Coordinate, Frame, Joint, Linear, Marker, Segment, Spline, Transform

# ------------------------------------------------------------------ design numbers (m, deg)
STATURE = 1.741  # de Leva (1996) male reference subject
THIGH, SHANK = 0.4222, 0.4340  # hip JC - knee JC, knee JC - ankle JC (de Leva 1996)
UPPER_ARM, FOREARM, HAND = 0.2817, 0.2689, 0.1879  # SJC-EJC, EJC-WJC, WJC-middle fingertip
ANKLE_HEIGHT = 0.068  # 0.039 x stature (Drillis & Contini 1966, via Winter 2009)
ASIS_WIDTH, SACRAL_DEPTH, PSIS_WIDTH = 0.245, 0.160, 0.090  # marker distances
KNEE_WIDTH, ANKLE_WIDTH, ELBOW_WIDTH = 0.115, 0.080, 0.080  # lateral-medial marker distances
WRIST_WIDTH, WRIST_DEPTH = 0.070, 0.048  # radius-ulna, dorsal-palmar
BELL = (0.32, 0.34, 0.22)  # lateral, inferior, posterior x inter-ASIS (Bell et al. 1990)
SHOULDER_RULE = (-0.025, 0.125, -0.0125)  # lateral, inferior, anterior x shoulder-elbow (spec 5.4)
ANKLE_AXIS_DEG = (6.0, 8.0)  # lateral end posterior / inferior (Inman 1976)
SUBTALAR_AXIS_DEG = (42.0, 23.0)  # elevation, medial deviation from the foot axis (Inman 1976)
# finger links as fractions of hand length (Buchholz, Armstrong & Goldstein 1992)
FINGERS = {
    2: ("index", (0.265, 0.143, 0.097)),
    3: ("middle", (0.277, 0.170, 0.108)),
    4: ("ring", (0.259, 0.165, 0.107)),
    5: ("little", (0.206, 0.117, 0.093)),
}
THUMB = (0.251, 0.196, 0.158)  # metacarpal, proximal, distal
WEIGHTS = {"pelvis": 3.0, "femur": 2.0, "tibia": 2.0, "talus": 2.0, "foot": 2.0, "toes": 2.0}

X, Y, Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
NZ = (0.0, 0.0, -1.0)
PELVIS_HEIGHT = ANKLE_HEIGHT + SHANK + THIGH + BELL[1] * ASIS_WIDTH  # mid-ASIS above the floor
P0 = np.array([0.0, PELVIS_HEIGHT, 0.0])
_MIRROR = np.diag([1.0, 1.0, -1.0])  # reflection in the sagittal plane (right <-> left)


def _r9(v: Iterable[float]) -> tuple[float, ...]:
    """Round to 1 nm / 1e-9 units: tidy files, far below any physical tolerance."""
    return tuple(round(float(x), 9) + 0.0 for x in v)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def rot(axis, coord: str, fn=None, fallbacks: Sequence[str] = ()) -> Transform:
    return Transform("rotation", _r9(axis), fn or Linear(), coord, tuple(fallbacks))


def tra(axis, coord: str, fn=None) -> Transform:
    return Transform("translation", _r9(axis), fn or Linear(), coord)


class _Parts:
    """Segments, joints, coordinates and markers, authored in reference-pose coordinates."""

    def __init__(self, base: _Parts | None = None) -> None:
        self.segments: list[Segment] = []
        self.joints: list[Joint] = []
        self.coords: list[Coordinate] = []
        self.markers: list[Marker] = []
        # reference-pose origin and orientation of every segment known so far
        self.origin: dict[str, np.ndarray] = dict(base.origin) if base else {"ground": np.zeros(3)}
        self.frame: dict[str, np.ndarray] = dict(base.frame) if base else {"ground": np.eye(3)}
        self.comp: dict[str, str | None] = dict(base.comp) if base else {}

    def body(self, name, parent, joint, at, steps=(), *, group, comp, rot=None, free=False):
        """Add segment ``name`` with origin ``at`` (reference pose) hanging from ``parent``."""
        at = np.asarray(at, dtype=float)
        R = np.eye(3) if rot is None else rot
        Rp, op = self.frame[parent], self.origin[parent]
        pf = Frame() if free else Frame(_r9(Rp.T @ (at - op)), tuple(map(tuple, Rp.T @ R)))
        self.segments.append(Segment(name, group, comp))
        self.joints.append(Joint(joint, parent, name, tuple(steps), pf))
        self.origin[name], self.frame[name], self.comp[name] = at, R, comp

    def coord(self, name, default, lo, hi, comp, *, kind="rotational", **kw) -> str:
        f = 1.0 if kind == "translational" else math.pi / 180.0
        self.coords.append(Coordinate(name, kind, default * f, (lo * f, hi * f), component=comp, **kw))
        return name

    def marker(self, name, seg, at, kw=None, *, fixed=False) -> None:
        """Marker at ``at`` (reference pose); keyword default: the name without dots/spaces."""
        kw = kw or re.sub(r"[.\s]", "", name)
        off = self.frame[seg].T @ (np.asarray(at, dtype=float) - self.origin[seg])
        weight = WEIGHTS.get(seg.rsplit("_", 1)[0], 1.0)
        self.markers.append(Marker(name, seg, _r9(off), weight, fixed, kw, self.comp[seg]))

    def extend(self, other: _Parts) -> None:
        for a in ("segments", "joints", "coords", "markers"):
            getattr(self, a).extend(getattr(other, a))


# --------------------------------------------------------------------- body parts
def _pelvis(b: _Parts) -> None:
    c = "pelvis"
    tr = [
        b.coord(f"pelvis_t{a}", d, -10, 10, c, kind="translational", clamped=False) for a, d in zip("xyz", P0)
    ]
    rt = [b.coord(f"pelvis_{n}", 0, -180, 180, c, clamped=False) for n in ("tilt", "list", "rotation")]
    b.body(
        "pelvis",
        "ground",
        "ground_pelvis",
        P0,
        [tra(X, tr[0]), tra(Y, tr[1]), tra(Z, tr[2]), rot(NZ, rt[0]), rot(X, rt[1]), rot(Y, rt[2])],
        group="PELVIS",
        comp=c,
        free=True,
    )
    for s, side in ((1, "R"), (-1, "L")):
        b.marker(f"{side}.ASIS", "pelvis", P0 + (0, 0, s * ASIS_WIDTH / 2), f"{side}ASIS")
        b.marker(f"{side}.PSIS", "pelvis", P0 + (-SACRAL_DEPTH, 0, s * PSIS_WIDTH / 2), f"{side}PSIS")
    b.marker("V.Sacral", "pelvis", P0 + (-SACRAL_DEPTH, 0, 0), "VSacral")


def hip_centre() -> np.ndarray:
    """Right hip JC in the reference pose: Bell et al. (1990) from the model's pelvis markers."""
    lat, inf, post = BELL
    return P0 + ASIS_WIDTH * np.array([-post, -inf, lat])


def _knee_functions():
    """Femoral rollback / approach and screw-home as splines of knee flexion (docs/model.md)."""
    th = np.array([0, 10, 20, 30, 45, 60, 75, 90, 105, 120, 140], dtype=float)
    roll = 0.012 * (th / 120) ** 1.5  # femur centre posterior on the tibia (m)
    drop = -0.002 * (th / 120) ** 2  # femur centre height change over the plateau (m)
    screw = np.round(15.0 * (1 - np.exp(-th / 30)), 4)  # tibial internal rotation (deg)
    t = np.radians(th)
    tx = roll * np.cos(t) - drop * np.sin(t)  # = -R_flex(theta) @ (-roll, drop): keeps the centre
    ty = -roll * np.sin(t) - drop * np.cos(t)
    x = tuple(np.radians(th))
    return (Spline(x, _r9(tx)), Spline(x, _r9(ty)), Spline(x, tuple(np.radians(screw).tolist())))


def _leg(b: _Parts) -> None:
    """Right leg (pelvis -> femur -> tibia -> talus -> foot -> toes) with its markers."""
    c = "lower_body"
    H = hip_centre()
    K = H - (0, THIGH, 0)
    A = K - (0, SHANK, 0)
    hip = [
        b.coord(f"hip_{n}_r", 0, lo, hi, c)
        for n, lo, hi in (("flexion", -30, 140), ("adduction", -50, 30), ("rotation", -45, 45))
    ]
    b.body(
        "femur_r", "pelvis", "hip_r", H, [rot(a, q) for a, q in zip((Z, X, Y), hip)], group="R_THIGH", comp=c
    )
    kf = b.coord("knee_flexion_r", 0, -10, 140, c)
    kv = b.coord("knee_varus_r", 0, -20, 20, c)
    ftx, fty, fscrew = _knee_functions()
    b.body(
        "tibia_r",
        "femur_r",
        "knee_r",
        K,
        [tra(X, kf, ftx), tra(Y, kf, fty), rot(NZ, kf), rot(X, kv), rot(Y, kf, fscrew)],
        group="R_SHANK",
        comp=c,
    )
    a_t, a_f = (math.radians(v) for v in ANKLE_AXIS_DEG)
    u_ankle = _unit((-math.tan(a_t), -math.tan(a_f), 1.0))
    b.body(
        "talus_r",
        "tibia_r",
        "ankle_r",
        A,
        [rot(u_ankle, b.coord("ankle_angle_r", 0, -50, 30, c))],
        group="R_FOOT",
        comp=c,
    )
    el, md = (math.radians(v) for v in SUBTALAR_AXIS_DEG)
    u_sub = (math.cos(el) * math.cos(md), math.sin(el), -math.cos(el) * math.sin(md))
    b.body(
        "foot_r",
        "talus_r",
        "subtalar_r",
        A + (-0.008, -0.028, 0.002),
        [rot(u_sub, b.coord("subtalar_angle_r", 0, -25, 35, c))],
        group="R_FOOT",
        comp=c,
    )
    floor = -ANKLE_HEIGHT
    mt1, mt5 = A + (0.131, floor + 0.018, -0.030), A + (0.100, floor + 0.015, 0.040)
    b.body(
        "toes_r",
        "foot_r",
        "mtp_r",
        (mt1 + mt5) / 2,
        [rot(mt5 - mt1, b.coord("mtp_angle_r", 0, -30, 70, c, locked=True))],
        group="R_FOOT",
        comp=c,
    )
    b.marker("R.Trochanter", "pelvis", H + (-0.005, 0.0, 0.085), "RGreaterTroc")
    b.marker("R.Knee", "femur_r", K + (0, 0, KNEE_WIDTH / 2), "RKneeLat")
    b.marker("R.Knee.Medial", "femur_r", K - (0, 0, KNEE_WIDTH / 2), "RKneeMed")
    for name, at in (
        ("R.Thigh", (0.010, -0.250, 0.085)),
        ("R.Thigh.Upper", (0.0, -0.180, 0.090)),
        ("R.Thigh.Front", (0.040, -0.230, 0.085)),
        ("R.Thigh.Rear", (-0.040, -0.230, 0.085)),
        ("RTHI", (0.0, -0.300, 0.080)),
    ):
        b.marker(name, "femur_r", H + at)
    b.marker("R.Ankle", "tibia_r", A + ANKLE_WIDTH / 2 * u_ankle, "RAnkleLat")
    b.marker("R.Ankle.Medial", "tibia_r", A - ANKLE_WIDTH / 2 * u_ankle, "RAnkleMed")
    for name, at in (
        ("R.Shank", (0.0, -0.220, 0.060)),
        ("R.Shank.Upper", (0.0, -0.150, 0.065)),
        ("R.Shank.Front", (0.035, -0.200, 0.060)),
        ("R.Shank.Rear", (-0.035, -0.200, 0.060)),
        ("RTIB", (0.0, -0.290, 0.055)),
    ):
        b.marker(name, "tibia_r", K + at)
    # heel and toe markers at the same height above the sole (spec 3.2)
    for name, at in (
        ("R.Heel", (-0.065, 0.035, 0.0)),
        ("R.Toe", (0.136, 0.035, -0.010)),
        ("R.MedFoot", (0.090, 0.035, -0.035)),
        ("R.LatFoot", (0.070, 0.025, 0.045)),
    ):
        b.marker(name, "foot_r", A + (0, floor, 0) + at)


def _trunk(b: _Parts) -> None:
    """Lumbar spine (2 joints), thorax, neck (2 joints), head, with midline markers."""
    up, hd = "upper_body", "head"
    lum = [
        b.coord(f"lumbar_{n}", 0, lo, hi, up)
        for n, lo, hi in (("flexion", -40, 90), ("bending", -45, 45), ("rotation", -45, 45))
    ]
    neck = [
        b.coord(f"neck_{n}", 0, lo, hi, hd)
        for n, lo, hi in (("flexion", -60, 70), ("bending", -45, 45), ("rotation", -80, 80))
    ]

    def share(coords, fractions):
        return [rot(ax, cd, Linear(f)) for ax, cd, f in zip((NZ, X, Y), coords, fractions)]

    b.body(
        "lumbar",
        "pelvis",
        "lumbar_lower",
        P0 + (-0.085, 0.005, 0),
        share(lum, (0.5, 0.5, 0.5)),
        group="TORSO",
        comp=up,
    )
    b.body(
        "thorax",
        "lumbar",
        "lumbar_upper",
        P0 + (-0.075, 0.1825, 0),
        share(lum, (0.5, 0.5, 0.5)),
        group="TORSO",
        comp=up,
    )
    b.body(
        "cerv7",
        "thorax",
        "neck_lower",
        (-0.085, 1.500, 0),
        share(neck, (0.6, 0.7, 0.4)),
        group="TORSO",
        comp=hd,
    )
    b.body(
        "head", "cerv7", "neck_upper", (-0.030, 1.600, 0), share(neck, (0.4, 0.3, 0.6)), group="HEAD", comp=hd
    )
    for name, at in (
        ("Offset", (-0.160, 1.400, -0.060)),
        ("Sternum", (0.040, 1.370, 0)),
        ("T10", (-0.165, 1.300, 0)),
        ("CLAV", (0.012, 1.456, 0)),  # jugular notch
        ("STRN", (0.060, 1.290, 0)),
        ("RBAK", (-0.160, 1.370, 0.080)),
    ):
        b.marker(name, "thorax", at)
    for name in ("C7", "C7 Spinous Process"):
        b.marker(name, "cerv7", (-0.140, 1.5275, 0))
    head = {
        "Head.Rear": (-0.140, 1.680, 0),
        "Head.Top": (-0.0325, 1.752, 0),
        "Head.Front": (0.075, 1.680, 0),
        "R.Ear": (-0.035, 1.655, 0.085),
        "L.Ear": (-0.035, 1.655, -0.085),
        "RBHD": (-0.120, 1.690, 0.060),
        "RFHD": (0.055, 1.690, 0.055),
        "LBHD": (-0.120, 1.690, -0.060),
        "LFHD": (0.055, 1.690, -0.055),
        "HEDO": (-0.030, 1.745, 0.025),
        "HEDP": (-0.120, 1.715, 0),
        "HEDA": (0.050, 1.720, 0),
        "HEDL": (-0.030, 1.700, -0.080),
    }
    temples = {
        "RBHD": "HeadBackRight",
        "RFHD": "HeadFrontRight",
        "LBHD": "HeadBackLeft",
        "LFHD": "HeadFrontLeft",
    }
    for name, at in head.items():
        b.marker(name, "head", at, temples.get(name))


SC_JOINT = np.array([-0.005, 1.445, 0.025])  # right sternoclavicular joint (reference pose)
AC_JOINT = np.array([-0.055, 1.440, 0.180])  # right acromioclavicular joint
SHOULDER_MARKER = AC_JOINT + (0, 0.018, 0)  # "directly above the AC joint" (spec 3.3)
# body-fixed X (adduction), Z (flexion), Y (internal rotation): the T-pose (adduction -90)
# is regular; the gimbal lock of this order is at flexion +-90 (arm straight forward)
SHOULDER = (("adduction", X, -90.0, -180, 45), ("flexion", Z, 0.0, -90, 180), ("rotation", Y, 0.0, -90, 90))
PRONATION_DEFAULT = 90.0  # thumbs forward (spec 5.5/5.6)


def shoulder_centre() -> np.ndarray:
    """Right glenohumeral centre: the spec 5.4 rule applied to the model's default pose.

    GH = S + L (p_lat lat + p_inf inf + p_ant ant) with L = |S - lateral elbow
    marker|, trunk axes from the shoulder markers and the mid-ASIS point
    (docs/model.md).  L depends on GH (the elbow hangs from it), so it is the
    fixed point of ``L = |L d + R e|`` (|d| ~ 0.13, converges geometrically).
    """
    S, S_l = SHOULDER_MARKER, _MIRROR @ SHOULDER_MARKER
    lat_rl = _unit(S - S_l)
    ant = _unit(np.cross((S + S_l) / 2 - P0, lat_rl))
    inf = _unit(np.cross(ant, lat_rl))
    p_lat, p_inf, p_ant = SHOULDER_RULE
    d = p_lat * lat_rl + p_inf * inf + p_ant * ant
    R = np.eye(3)
    for _, axis, v, _, _ in SHOULDER:
        R = R @ rotation_matrix_np(_unit(axis), math.radians(v))
    e = R @ np.array([0.0, -UPPER_ARM, ELBOW_WIDTH / 2])  # lateral epicondyle marker from GH
    L = float(np.linalg.norm(e))
    for _ in range(200):
        L_new = float(np.linalg.norm(L * d + e))
        if abs(L_new - L) < 1e-15:
            break
        L = L_new
    return S + L * d


def _arm(b: _Parts, parent: str, comp: str, free: bool) -> None:
    """Right shoulder girdle, arm, forearm, hand and fingers hanging from ``parent``."""
    hc = "right_hand"
    base = []
    if free:  # stand-alone arm: the clavicle floats (6 DOF) where the full body has it
        tr = [
            b.coord(f"arm_t{a}_r", d, -10, 10, comp, kind="translational", clamped=False)
            for a, d in zip("xyz", SC_JOINT)
        ]
        rt = [b.coord(f"arm_r{a}_r", 0, -180, 180, comp, clamped=False) for a in "zxy"]
        base = [tra(X, tr[0]), tra(Y, tr[1]), tra(Z, tr[2]), rot(Z, rt[0]), rot(X, rt[1]), rot(Y, rt[2])]
    group = "R_UPPER_ARM" if free else "TORSO"
    b.body(
        "clavicle_r",
        parent,
        "arm_base_r" if free else "sternoclavicular_r",
        SC_JOINT,
        base,
        group=group,
        comp=comp,
        free=free,
    )
    b.body("scapula_r", "clavicle_r", "acromioclavicular_r", AC_JOINT, group=group, comp=comp)
    G = shoulder_centre()
    b.body(
        "humerus_r",
        "scapula_r",
        "shoulder_r",
        G,
        [rot(ax, b.coord(f"shoulder_{n}_r", d, lo, hi, comp)) for n, ax, d, lo, hi in SHOULDER],
        group="R_UPPER_ARM",
        comp=comp,
    )
    E = G - (0, UPPER_ARM, 0)
    b.body(
        "ulna_r",
        "humerus_r",
        "elbow_r",
        E,
        [rot(Z, b.coord("elbow_flexion_r", 0, -10, 150, comp))],
        group="R_LOWER_ARM",
        comp=comp,
    )
    W = E - (0, FOREARM, 0)
    radial_head, ulnar_head = E + (0, -0.012, 0.018), W + (0, 0, -0.018)
    pro = b.coord("forearm_pronation_r", PRONATION_DEFAULT, -10, 170, comp)
    b.body(
        "radius_r",
        "ulna_r",
        "radioulnar_r",
        radial_head,
        [rot(radial_head - ulnar_head, pro)],
        group="R_LOWER_ARM",
        comp=comp,
    )
    b.body(
        "hand_r",
        "radius_r",
        "wrist_r",
        W,
        [
            rot(Z, b.coord("wrist_flexion_r", 0, -70, 80, hc)),
            rot(X, b.coord("wrist_deviation_r", 0, -25, 35, hc)),
        ],
        group="R_HAND",
        comp=hc,
    )
    b.marker("R.Shoulder", "clavicle_r", SHOULDER_MARKER)
    b.marker("R.Clavicle", "clavicle_r", (-0.025, 1.462, 0.100))
    acromialis, inferior = (-0.090, 1.455, 0.190), (-0.125, 1.270, 0.095)
    for name, at in (
        ("R.Scapula", (-0.140, 1.350, 0.125)),
        ("R.Scapula.Top", acromialis),
        ("R.Scapula.Bottom", inferior),
        ("R.Angulus Acromialis", acromialis),
        ("R.Trigonum Spinae", (-0.140, 1.395, 0.085)),
        ("R.Angulus Inferior", inferior),
    ):
        b.marker(name, "scapula_r", at)
    b.marker("R.Elbow", "humerus_r", E + (0, 0, ELBOW_WIDTH / 2), "RElbowLat")
    b.marker("R.Elbow.Medial", "humerus_r", E - (0, 0, ELBOW_WIDTH / 2), "RElbowMed")
    b.marker("R.Bicep", "humerus_r", G + (0.048, -0.150, 0.005))
    b.marker("R.Biceps.Lateral", "humerus_r", G + (0.030, -0.150, 0.040))
    b.marker("R.Forearm", "ulna_r", E + (-0.010, -0.120, -0.035))
    # reference pose = anatomical position: palm forward, dorsum -X, radial side +Z
    for name, kw, off in (
        ("R.Wrist", "RWristLat", (-WRIST_DEPTH / 2, 0, 0)),
        ("R.Wrist.Medial", "RWristMed", (WRIST_DEPTH / 2, 0, 0)),
        ("R.Radius", "RWristFront", (0, 0, WRIST_WIDTH / 2)),
        ("R.Ulna", "RWristBack", (0, 0, -WRIST_WIDTH / 2)),
    ):
        b.marker(name, "radius_r", W + off, kw)
    _hand(b, W, hc)


# digits: segments, joints, proximal coordinates (name, lo, hi, axis), distal (name, lo, hi),
# base position relative to the wrist JC (y of the fingers: see _hand) -- ranges in degrees
_DIGITS = {
    1: (
        ("metacarpal1_r", "thumb_2_r", "thumb_3_r"),
        ("cmc1_r", "mcp1_r", "ip1_r"),
        (("cmc1_abduction_r", -30, 50, X), ("cmc1_flexion_r", -20, 50, Z)),
        (("mcp1_flexion_r", -10, 60), ("ip1_flexion_r", -15, 80)),
        (0.012, -0.030, 0.022),
    ),
    **{
        n: (
            (f"{f}_1_r", f"{f}_2_r", f"{f}_3_r"),
            (f"mcp{n}_r", f"pip{n}_r", f"dip{n}_r"),
            ((f"mcp{n}_lateral_r", -20, 20, (-1.0, 0.0, 0.0)), (f"mcp{n}_flexion_r", -20, 90, Z)),
            ((f"pip{n}_flexion_r", -5, 110), (f"dip{n}_flexion_r", -5, 80)),
            (0.0, dy, z),
        )
        for (n, (f, _)), dy, z in zip(
            FINGERS.items(), (0.003, 0.0, 0.005, 0.013), (0.022, 0.0, -0.019, -0.036)
        )
    },
}


def _hand(b: _Parts, W: np.ndarray, c: str) -> None:
    """Thumb and four fingers, 3 joints each, locked unless their markers are present."""
    b.marker("R.Hand", "hand_r", W + (-0.022, -0.050, 0.008), "RHand", fixed=True)
    mcp3 = -HAND * (1 - sum(FINGERS[3][1]))  # middle fingertip at hand length from the WJC
    d = _unit((0.30, -0.80, 0.52))  # thumb frame: X palmar side, -Y distal, nail lateral
    n_ = _unit(np.array(Z) - d[2] * d)
    thumb_R = np.column_stack([-n_, -d, np.cross(-n_, -d)])
    for n, (segs, joints, prox, distal, base) in _DIGITS.items():
        k1, k2, k3 = kws = [f"RF{n}M1", f"RF{n}M2", {1: "RThumb", 3: "RMiddleFinger"}.get(n, f"RF{n}M3")]
        rules = (f"{k1} | {k2} | {k3}", f"{k1} & ({k2} | {k3})", f"{k2} & {k3}")  # SIMM 3.6
        R, links = (thumb_R, THUMB) if n == 1 else (np.eye(3), FINGERS[n][1])
        p = W + base + (0, 0 if n == 1 else mcp3, 0)
        names = [f"R.Thumb.M{m}" if n == 1 else f"R.Finger{n}.M{m}" for m in (1, 2, 3)]
        steps = [[rot(ax, b.coord(cn, 0, lo, hi, c, requires=rules[0])) for cn, lo, hi, ax in prox]]
        chain = [prox[1][0]]  # fallbacks: the free proximal flexions, nearest first
        for (cn, lo, hi), rule in zip(distal, rules[1:]):
            steps.append([rot(Z, b.coord(cn, 0, lo, hi, c, requires=rule), fallbacks=chain[::-1])])
            chain.append(cn)
        for k in range(3):
            b.body(
                segs[k], segs[k - 1] if k else "hand_r", joints[k], p, steps[k], group="R_HAND", comp=c, rot=R
            )
            length = HAND * links[k]
            # M1/M2 on the dorsum at mid-phalanx, M3 on the nail (60 % along the distal phalanx)
            depth = ((0.012 if n == 1 else 0.013), 0.011, 0.010)[k]
            b.marker(
                names[k], segs[k], p + R @ (-depth, -(0.6 if k == 2 else 0.5) * length, 0), kws[k], fixed=True
            )
            p = p + R @ (0, -length, 0)
