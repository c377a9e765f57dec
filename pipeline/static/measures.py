"""Joint centres of every subject: choose each joint's method per subject, evaluate on every
static frame, average.

Method choice (spec section 5; tensors over subjects, a Python loop over joints only):

=========  ====================================================================
hip        ``[static] hip_method``: bell (spec 5.1), davis (needs leg length; a
           subject without one gets bell and a warning), harrington
knee       ``[static] knee_method``: "simm" (default): medial (midpoint) > diameter
           (personal ``knee_diameter``) > ratio (10 % of ASIS - lateral knee);
           "pig" (Plug-in-Gait): pig_kad (Knee Alignment Device) > pig_wand (chord
           with the thigh wand), both need the knee width; else the simm chain, warned
ankle      ``[static] ankle_method``: "simm": medial > diameter (``ankle_diameter``) >
           ratio (10 % of lateral knee - lateral ankle); "pig": pig_medial (medial
           malleolus, KADMed) > pig_kad (chord in the KAD plane turned by the tibial
           torsion) > pig_wand (chord with the tibia wand), all need the ankle width;
           else the simm chain, warned
shoulder   trunk (pelvis centre and both shoulder markers, spec 5.4) > arm frame
           from the epicondyles > from radius/ulna > from the lateral/medial wrist
           markers (arm models without trunk markers; ``docs/algorithms.md``)
elbow      medial > axis (14 % of shoulder - lateral elbow along side * V1 x V2)
wrist      radius_ulna > lat_med > axis (15 % of lateral elbow - lateral wrist) >
           radius_axis (only the radius marker: 15 % posterior of it; not in the
           spec, warned)
=========  ====================================================================

Joints are evaluated in :data:`JOINTS` order (hips, knees, ankles, then the arms); a rule
may use the per-frame centres of the joints before it (the Plug-in-Gait chords use the
hip resp. knee centre).  A centre is computed on every usable static frame in which all
markers of its method are valid, then averaged; ``spread`` is the RMS distance of the frame
centres from the average.  When no single frame has them all, the centre of
the averaged markers is used (``from_average``, warned).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import torch

from ..core.reduce import ordered_sum
from . import joint_centers as jc
from .observed import Point, StaticObservations
from .options import LIMB_METHODS

__all__ = [
    "JOINTS",
    "METHODS",
    "METHOD_CODES",
    "HipMethod",
    "KneeMethod",
    "AnkleMethod",
    "ShoulderMethod",
    "ElbowMethod",
    "WristMethod",
    "JointCentres",
    "PersonalTable",
    "PERSONAL_FIELDS",
    "LIMB_METHODS",
    "compute_joint_centres",
]

JOINTS: tuple[tuple[str, str], ...] = tuple((j, s) for j in ("hip", "knee", "ankle") for s in "rl") + tuple(
    (j, s) for s in "rl" for j in ("shoulder", "elbow", "wrist")
)


# Method codes per joint (``JointCentres.method``, ``ScaledSubjects.jc_method``): the value is
# the code stored in the tensors, the lower-case name what reports and files write.  For the
# joints chosen by marker availability the first usable method of a preference list wins
# (the enum order, or ``_KNEE_ORDER`` / ``_ANKLE_ORDER`` for the knee and ankle families).
class HipMethod(IntEnum):
    BELL = 0
    DAVIS = 1
    HARRINGTON = 2


class KneeMethod(IntEnum):
    MEDIAL = 0
    DIAMETER = 1
    RATIO = 2
    PIG_KAD = 3
    PIG_WAND = 4


class AnkleMethod(IntEnum):
    MEDIAL = 0
    DIAMETER = 1
    RATIO = 2
    PIG_MEDIAL = 3
    PIG_KAD = 4
    PIG_WAND = 5


class ShoulderMethod(IntEnum):
    """How the trunk axes of the shoulder rule (spec 5.4) are found."""

    TRUNK = 0
    ARM_EPICONDYLES = 1
    ARM_RADIUS_ULNA = 2
    ARM_WRIST = 3


class ElbowMethod(IntEnum):
    MEDIAL = 0
    AXIS = 1


class WristMethod(IntEnum):
    RADIUS_ULNA = 0
    LAT_MED = 1
    AXIS = 2
    RADIUS_AXIS = 3


#: joint -> its method codes
METHOD_CODES: dict[str, type[IntEnum]] = {
    "hip": HipMethod,
    "knee": KneeMethod,
    "ankle": AnkleMethod,
    "shoulder": ShoulderMethod,
    "elbow": ElbowMethod,
    "wrist": WristMethod,
}
#: joint -> method names, indexed by code
METHODS: dict[str, tuple[str, ...]] = {j: tuple(m.name.lower() for m in E) for j, E in METHOD_CODES.items()}
#: code of "no method has its markers"
NO_METHOD = -1
_SIMM_KNEE = (KneeMethod.MEDIAL, KneeMethod.DIAMETER, KneeMethod.RATIO)
_SIMM_ANKLE = (AnkleMethod.MEDIAL, AnkleMethod.DIAMETER, AnkleMethod.RATIO)
#: preference order per family (the simm chain follows the Plug-in-Gait methods as fallback)
_KNEE_ORDER = {"simm": _SIMM_KNEE, "pig": (KneeMethod.PIG_KAD, KneeMethod.PIG_WAND, *_SIMM_KNEE)}
_ANKLE_ORDER = {
    "simm": _SIMM_ANKLE,
    "pig": (AnkleMethod.PIG_MEDIAL, AnkleMethod.PIG_KAD, AnkleMethod.PIG_WAND, *_SIMM_ANKLE),
}

_ASIS_TROCHANTER = (0.1288, -0.04856)  # Plug-in-Gait: ATD = 0.1288 LL - 48.56 mm

#: the personal values the joint-centre rules read (``PersonalTable.build``)
PERSONAL_FIELDS: tuple[str, ...] = tuple(
    f"{b}_{s}"
    for b in (
        "leg_length",
        "knee_diameter",
        "ankle_diameter",
        "asis_trochanter_distance",
        "thigh_rotation",
        "shank_rotation",
        "tibial_torsion",
        "hip_lateral",
        "hip_inferior",
        "hip_posterior",
        "shoulder_lateral",
        "shoulder_inferior",
        "shoulder_anterior",
    )
    for s in "rl"
) + ("inter_asis_distance", "marker_diameter")
#: spec 5.2/5.3 method 3: the centre lies this fraction of (ASIS - lateral knee) resp.
#: (lateral knee - lateral ankle) medial of the lateral marker
_RATIO_FRACTION = 0.1
#: spec 5.5 / 5.6 fallbacks: elbow 14 % of shoulder - lateral elbow, wrist 15 % of lateral
#: elbow - lateral wrist, along side * (V1 x V2)
_ELBOW_AXIS_FRACTION = 0.14
_WRIST_AXIS_FRACTION = 0.15
#: not in the spec (warned): only the radius marker -> 15 % of the forearm length posterior
_RADIUS_AXIS_FRACTION = 0.15


@dataclass(frozen=True)
class PersonalTable:
    """Personal values as tensors: ``values[name] (S,)``, ``given[name] (S,)`` bool and
    ``sources[name]`` ``(S,)`` where each value came from (``Personal.source``, None if absent).

    Percentage fields are filled with their defaults where not given (``Personal.value``).
    """

    values: dict[str, torch.Tensor]
    given: dict[str, torch.Tensor]
    sources: dict[str, tuple[str | None, ...]] | None = None

    @staticmethod
    def build(personals, names=PERSONAL_FIELDS, dtype=torch.float64) -> PersonalTable:
        vals, given, src = {}, {}, {}
        for n in names:
            v = [p.value(n) for p in personals]
            vals[n] = torch.tensor([0.0 if x is None else x for x in v], dtype=dtype)
            given[n] = torch.tensor([getattr(p, n) is not None for p in personals])
            src[n] = tuple(p.source(n) for p in personals)
        return PersonalTable(vals, given, src)

    def value(self, name: str) -> torch.Tensor:
        """``(S,)`` the value (0 for fields this table does not hold)."""
        if name in self.values:
            return self.values[name]
        S = next(iter(self.values.values())).shape[0] if self.values else 0
        return torch.zeros(S, dtype=torch.float64)

    def has(self, name: str) -> torch.Tensor:
        """``(S,)`` bool given (False for fields this table does not hold)."""
        if name in self.given:
            return self.given[name]
        S = next(iter(self.given.values())).shape[0] if self.given else 0
        return torch.zeros(S, dtype=torch.bool)

    def source(self, name: str, s: int) -> str | None:
        return None if self.sources is None or name not in self.sources else self.sources[name][s]


@dataclass(frozen=True, eq=False)
class JointCentres:
    """Joint centres in the frame of the observations (the session's model frame: after the
    vertical rotation, ``pipeline.io.lab_frame``).

    joints ``(J,)`` (joint, side) pairs = :data:`JOINTS`; xyz ``(S, J, 3)`` m;
    valid ``(S, J)``; method ``(S, J)`` long index into ``METHODS[joint]`` (-1 if
    invalid); spread ``(S, J)`` m RMS; frames ``(S, J)`` frames used;
    from_average ``(S, J)``; per subject ``warnings`` and ``errors`` (texts) and ``inputs``:
    ``{"hip_r": {"method": "davis", "leg_length": {"value", "unit", "source"}, ...}, ...}``,
    the subject values each Davis / Plug-in-Gait centre used and where they came from.
    """

    joints: tuple[tuple[str, str], ...]
    xyz: torch.Tensor
    valid: torch.Tensor
    method: torch.Tensor
    spread: torch.Tensor
    frames: torch.Tensor
    from_average: torch.Tensor
    warnings: tuple[tuple[str, ...], ...]
    errors: tuple[str | None, ...]
    inputs: tuple[dict, ...] = ()

    def index(self, joint: str, side: str) -> int:
        return self.joints.index((joint, side))

    def get(self, joint: str, side: str) -> tuple[torch.Tensor, torch.Tensor]:
        """``(S, 3)`` centre and ``(S,)`` valid."""
        j = self.index(joint, side)
        return self.xyz[:, j], self.valid[:, j]

    def method_name(self, s: int, j: int) -> str | None:
        m = int(self.method[s, j])
        return None if m < 0 else METHODS[self.joints[j][0]][m]


@dataclass(frozen=True)
class _Cand:
    xyz: torch.Tensor  # (S, F+1, 3)
    valid: torch.Tensor  # (S, F+1)
    ok: torch.Tensor  # (S,) usable for this subject


def _all(*pts: Point) -> torch.Tensor:
    v = pts[0].valid
    for p in pts[1:]:
        v = v & p.valid
    return v


def _pick(cands: list[_Cand], code: torch.Tensor):
    """Select candidate ``code[s]`` per subject -> xyz (S, F+1, 3), valid (S, F+1)."""
    xyz = torch.stack([c.xyz for c in cands])  # (n, S, F+1, 3)
    val = torch.stack([c.valid for c in cands])  # (n, S, F+1)
    i = code.clamp_min(0)
    s = torch.arange(code.shape[0])
    return xyz[i, s], val[i, s] & (code >= 0).unsqueeze(1)


def _first(cands: list[_Cand]) -> torch.Tensor:
    """``(S,)`` index of the first usable candidate, -1 if none."""
    code = torch.full(cands[0].ok.shape, -1, dtype=torch.long)
    for i in reversed(range(len(cands))):
        code = torch.where(cands[i].ok, torch.tensor(i), code)
    return code


def _col(x):  # (S,) -> (S, 1) to broadcast over frames
    return x.unsqueeze(1)


@dataclass(frozen=True)
class _Side:
    """One body side: ``name`` "r"/"l", ``sign`` +1/-1, marker prefixes ``own`` and ``other``."""

    name: str
    sign: int
    own: str
    other: str

    @staticmethod
    def of(side: str) -> _Side:
        return _Side(side, 1, "R", "L") if side == "r" else _Side(side, -1, "L", "R")


@dataclass(frozen=True)
class _Pelvis:
    """Pelvis points shared by the hip and trunk rules: ASIS ``(S, F+1, 3)``, the posterior
    point (sacral marker, else the PSIS midpoint), its validity, ``valid (S, F+1)``,
    ``ok (S,)`` (the markers are present), ``centre`` mid-ASIS."""

    ra: Point
    la: Point
    post: torch.Tensor
    valid: torch.Tensor
    ok: torch.Tensor
    centre: torch.Tensor

    @staticmethod
    def of(P) -> _Pelvis:
        ra, la, sac, rps, lps = P("RASIS"), P("LASIS"), P("VSacral"), P("RPSIS"), P("LPSIS")
        psis_mid = jc.midpoint(rps.xyz, lps.xyz)
        use_sac = sac.present
        post = torch.where(_col(_col(use_sac)), sac.xyz, psis_mid)
        post_valid = torch.where(_col(use_sac), sac.valid, rps.valid & lps.valid)
        return _Pelvis(
            ra=ra,
            la=la,
            post=post,
            valid=ra.valid & la.valid & post_valid,
            ok=ra.present & la.present & (use_sac | (rps.present & lps.present)),
            centre=jc.midpoint(ra.xyz, la.xyz),
        )


@dataclass(frozen=True)
class _ArmFrame:
    """Trunk axes for one arm (spec 5.4 or an arm frame), ``(S, F+1, 3)`` each, their
    validity, the method code ``(S,)`` (-1: none) and the arm markers the rules reuse."""

    ant: torch.Tensor
    inf: torch.Tensor
    lat_rl: torch.Tensor
    valid: torch.Tensor
    code: torch.Tensor
    shoulder: Point
    elbow: Point
    elbow_med: Point
    wrist_lat: Point
    wrist_med: Point
    wrist_front: Point
    wrist_back: Point


class _Notes:
    """Per-subject warnings (in order) and the first error text of each subject."""

    def __init__(self, S: int) -> None:
        self.warnings: list[list[str]] = [[] for _ in range(S)]
        self.errors: list[str | None] = [None] * S

    def warn(self, mask: torch.Tensor, text: str) -> None:
        for s in torch.nonzero(mask).flatten().tolist():
            self.warnings[s].append(text)

    def fail(self, mask: torch.Tensor, text: str) -> None:
        for s in torch.nonzero(mask).flatten().tolist():
            if self.errors[s] is None:
                self.errors[s] = text


class _Inputs:
    """Per subject, per joint the subject values a centre used: ``{"hip_r": {"method": ...,
    name: {"value", "unit", "source"}}}`` (JSON-ready)."""

    def __init__(self, S: int) -> None:
        self.by_subject: list[dict[str, dict]] = [{} for _ in range(S)]

    def add(self, mask, key: str, method_of, name: str, values, unit: str, source) -> None:
        """For subjects in ``mask (S,)``: ``values (S,)`` (SI; angles in rad, written in deg)
        with ``source(s) -> str``; ``method_of(s)`` names the joint's method."""
        for s in torch.nonzero(mask).flatten().tolist():
            v = float(values[s])
            if unit == "deg":
                v = math.degrees(v)
            entry = self.by_subject[s].setdefault(key, {"method": method_of(s)})
            entry[name] = {"value": v, "unit": unit, "source": source(s)}


@dataclass(frozen=True)
class _Context:
    """What the per-joint rules read: ``P(keyword) -> Point``, the pelvis, the arm frames
    per side, personal values, the mean leg length ``(S,)`` and whether one is given, the
    marker radius ``(S,)``, the method settings, the per-frame results of the joints done so
    far (``done[(joint, side)] = (xyz, valid, code)``) and the KAD / knee-axis points the
    ankle rules reuse (``extra``)."""

    P: Callable[[str], Point]
    S: int
    pelvis: _Pelvis
    arms: dict[str, _ArmFrame]
    personal: PersonalTable
    leg_length: torch.Tensor
    has_leg_length: torch.Tensor
    hip_method: str
    marker_radius: torch.Tensor
    notes: _Notes
    knee_method: str = "simm"
    ankle_method: str = "simm"
    marker_radius_source: tuple[str, ...] = ()
    done: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    inputs: _Inputs = field(default_factory=lambda: _Inputs(0))

    def leg_length_source(self, s: int) -> str:
        given = [
            str(self.personal.source(f"leg_length_{x}", s))
            for x in "rl"
            if bool(self.personal.has(f"leg_length_{x}")[s])
        ]
        return " and ".join(given) + (" (mean)" if len(given) == 2 else "")


def _arm_frame(P, pelvis: _Pelvis, side: _Side, S: int) -> _ArmFrame:
    """The first usable of: trunk axes (both ASIS and shoulders), the arm frame from the
    epicondyles, from radius/ulna, from the lateral/medial wrist markers."""
    X, O, sg = side.own, side.other, side.sign
    sh, el, so = P(f"{X}Shoulder"), P(f"{X}ElbowLat"), P(f"{O}Shoulder")
    emed = P(f"{X}ElbowMed")
    wl, wm, wf, wb = (P(f"{X}Wrist{k}") for k in ("Lat", "Med", "Front", "Back"))
    fr_r, fr_l = (sh, so) if side.name == "r" else (so, sh)
    ra, la = pelvis.ra, pelvis.la
    axes = [
        jc.trunk_axes(pelvis.centre, fr_r.xyz, fr_l.xyz),
        jc.arm_axes(sh.xyz, el.xyz, sg, inferior=emed.xyz - el.xyz),
        jc.arm_axes(sh.xyz, el.xyz, sg, anterior=wf.xyz - wb.xyz),
        jc.arm_axes(sh.xyz, el.xyz, sg, inferior=wm.xyz - wl.xyz),
    ]
    avalid = [
        ra.valid & la.valid & sh.valid & so.valid,
        _all(sh, el, emed),
        _all(sh, el, wf, wb),
        _all(sh, el, wl, wm),
    ]
    aok = [
        ra.present & la.present & sh.present & so.present,
        sh.present & el.present & emed.present,
        sh.present & el.present & wf.present & wb.present,
        sh.present & el.present & wl.present & wm.present,
    ]
    fcode = torch.full((S,), NO_METHOD, dtype=torch.long)
    for i in reversed(range(len(axes))):
        fcode = torch.where(aok[i], torch.tensor(i), fcode)
    stack = [torch.stack([a[k] for a in axes]) for k in range(3)]  # (4, S, F+1, 3)
    sidx, pick = torch.arange(S), fcode.clamp_min(0)
    ant, inf, latrl = (t[pick, sidx] for t in stack)
    fvalid = torch.stack(avalid)[pick, sidx] & _col(fcode >= 0)
    return _ArmFrame(ant, inf, latrl, fvalid, fcode, sh, el, emed, wl, wm, wf, wb)


# Per-joint rules: (context, joint, side, enable (S,)) -> xyz (S, F+1, 3), valid (S, F+1),
# method code (S,) (NO_METHOD where none applies); they add their own warnings/errors.


def _hip(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    pv, pe, S = ctx.personal.value, ctx.personal.has, ctx.S
    pel, sd = ctx.pelvis, side.name
    ra, la, post = pel.ra.xyz, pel.la.xyz, pel.post
    fl, fi, fp = (pv(f"hip_{k}_{sd}") for k in ("lateral", "inferior", "posterior"))
    bell = jc.hip_bell(ra, la, post, _col(fl), _col(fi), _col(fp), side.sign)
    # Plug-in-Gait: entered (non-zero) InterAsisDistance / AsisTrocanterDistance win over the
    # measured width and the ATD regression
    ll_side = torch.where(pe(f"leg_length_{sd}"), pv(f"leg_length_{sd}"), ctx.leg_length)
    atd_given = pe(f"asis_trochanter_distance_{sd}")
    atd = torch.where(
        atd_given,
        pv(f"asis_trochanter_distance_{sd}"),
        _ASIS_TROCHANTER[0] * ll_side + _ASIS_TROCHANTER[1],
    )
    iad_given = pe("inter_asis_distance")
    w_measured = jc.distance(ra, la)  # (S, F+1)
    w = torch.where(_col(iad_given), _col(pv("inter_asis_distance")), w_measured)
    davis = jc.hip_davis(
        ra, la, post, _col(ctx.leg_length), _col(atd), _col(ctx.marker_radius), side.sign, inter_asis=w
    )
    harr = jc.hip_harrington(ra, la, post, side.sign)
    want = HipMethod[ctx.hip_method.upper()]
    code = torch.full((S,), want, dtype=torch.long)
    if want == HipMethod.DAVIS:
        code = torch.where(ctx.has_leg_length, code, torch.tensor(HipMethod.BELL))
        if side.name == "r":  # one warning per subject
            ctx.notes.warn(
                enable & pel.ok & ~ctx.has_leg_length,
                "hip: Davis method needs leg_length (personal data); Bell's method used instead",
            )
    code = torch.where(pel.ok, code, torch.tensor(NO_METHOD))
    by_code = {HipMethod.BELL: bell, HipMethod.DAVIS: davis, HipMethod.HARRINGTON: harr}
    cands = [_Cand(by_code[m], pel.valid, pel.ok) for m in HipMethod]
    used = enable & (code == HipMethod.DAVIS)
    key, src = f"hip_{sd}", ctx.personal.source
    rec = ctx.inputs.add

    def method(s):
        return "davis"

    rec(used, key, method, "leg_length", ctx.leg_length, "m", ctx.leg_length_source)
    rec(
        used,
        key,
        method,
        "inter_asis_distance",
        torch.where(iad_given, pv("inter_asis_distance"), w_measured[:, -1]),
        "m",
        lambda s: src("inter_asis_distance", s) if bool(iad_given[s]) else "measured (static markers)",
    )
    rec(
        used,
        key,
        method,
        "asis_trochanter_distance",
        atd,
        "m",
        lambda s: (
            src(f"asis_trochanter_distance_{sd}", s)
            if bool(atd_given[s])
            else "regression 0.1288 leg_length - 48.56 mm (Plug-in-Gait)"
        ),
    )
    rec(used, key, method, "marker_radius", ctx.marker_radius, "m", lambda s: ctx.marker_radius_source[s])
    return (*_pick(cands, code), code)


def _simm_rules(ctx: _Context, joint: str, side: _Side) -> dict:
    """Spec 5.2 / 5.3 candidates: medial marker (midpoint), personal diameter, 10 % ratio."""
    P, X, O = ctx.P, side.own, side.other
    Kw = "Knee" if joint == "knee" else "Ankle"
    lat, med, other = P(f"{X}{Kw}Lat"), P(f"{X}{Kw}Med"), P(f"{O}{Kw}Lat")
    ref = P(f"{X}ASIS") if joint == "knee" else P(f"{X}KneeLat")
    diam_name = f"{joint}_diameter_{side.name}"
    r_d = 0.5 * ctx.personal.value(diam_name)
    r_r = _RATIO_FRACTION * jc.distance(ref.xyz, lat.xyz)
    codes = KneeMethod if joint == "knee" else AnkleMethod
    return {
        codes.MEDIAL: _Cand(jc.midpoint(lat.xyz, med.xyz), _all(lat, med), lat.present & med.present),
        codes.DIAMETER: _Cand(
            jc.toward(lat.xyz, other.xyz, _col(r_d)),
            _all(lat, other),
            lat.present & other.present & ctx.personal.has(diam_name),
        ),
        codes.RATIO: _Cand(
            jc.toward(lat.xyz, other.xyz, r_r),
            _all(lat, other, ref),
            lat.present & other.present & ref.present,
        ),
    }


def _pig_offset(ctx: _Context, joint: str, side: _Side) -> tuple[torch.Tensor, torch.Tensor]:
    """Plug-in-Gait's joint offset ``width / 2 + marker radius`` ``(S,)`` and whether the width
    (``knee_diameter`` / ``ankle_diameter``: KneeWidth / AnkleWidth) is given."""
    name = f"{joint}_diameter_{side.name}"
    return 0.5 * ctx.personal.value(name) + ctx.marker_radius, ctx.personal.has(name)


def _warn_pig_fallback(ctx, joint, side, enable, code, pig_codes, needs: str) -> None:
    is_pig = torch.zeros_like(code, dtype=torch.bool)
    for m in pig_codes:
        is_pig |= code == m
    ctx.notes.warn(
        enable & (code >= 0) & ~is_pig,
        f'{joint}_{side.name}: the Plug-in-Gait {joint} ({joint}_method = "pig") needs {needs}; '
        "the SIMM rule was used instead (see the joint-centre method)",
    )


def _knee(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    """simm: medial > diameter > ratio (spec 5.2); pig: KAD > thigh-wand chord, then simm."""
    P, X, O, sd = ctx.P, side.own, side.other, side.name
    rules = _simm_rules(ctx, joint, side)
    lat, thi = P(f"{X}KneeLat"), P(f"{X}THI")
    kax, kd1, kd2 = P(f"{X}KAX"), P(f"{X}KD1"), P(f"{X}KD2")
    own_asis, other_asis = P(f"{X}ASIS"), P(f"{O}ASIS")
    hip_xyz, hip_valid, hip_code = ctx.done[("hip", sd)]
    off, width = _pig_offset(ctx, "knee", side)
    beta = side.sign * ctx.personal.value(f"thigh_rotation_{sd}")
    kne_kad = jc.kad_knee_point(kax.xyz, kd1.xyz, kd2.xyz, other_asis.xyz - own_asis.xyz)
    kad_markers = kax.present & kd1.present & kd2.present
    rules[KneeMethod.PIG_KAD] = _Cand(
        jc.chord(_col(off), kne_kad, hip_xyz, kax.xyz),
        _all(kax, kd1, kd2, own_asis, other_asis) & hip_valid,
        kad_markers & own_asis.present & other_asis.present & width & (hip_code >= 0),
    )
    rules[KneeMethod.PIG_WAND] = _Cand(
        jc.chord(_col(off), lat.xyz, hip_xyz, thi.xyz, _col(beta)),
        _all(lat, thi) & hip_valid,
        lat.present & thi.present & width & (hip_code >= 0),
    )
    xyz, valid, code = _first_usable(rules, _KNEE_ORDER[ctx.knee_method])
    if ctx.knee_method == "pig":
        _warn_pig_fallback(
            ctx,
            "knee",
            side,
            enable,
            code,
            (KneeMethod.PIG_KAD, KneeMethod.PIG_WAND),
            f"the knee width (KneeWidth, personal knee_diameter_{sd}), the hip centre and "
            f"{X}THI (thigh wand) or the KAD markers {X}KAX, {X}KD1, {X}KD2",
        )
    ctx.notes.fail(
        enable & (code < 0) & kad_markers & ~lat.present,
        f"knee_{sd}: only the KAD markers {X}KAX, {X}KD1, {X}KD2 at the knee: "
        'set [static] knee_method = "pig" and give the knee width (KneeWidth)',
    )
    # what the ankle rules reuse: the KAD axis marker and a point lateral on the knee axis
    is_kad = code == KneeMethod.PIG_KAD
    ctx.extra[("kad", sd)] = (kax, is_kad)
    ctx.extra[("knee_lateral", sd)] = (
        torch.where(_col(_col(is_kad)), kax.xyz, lat.xyz),
        torch.where(_col(is_kad), kax.valid, lat.valid),
    )
    used = enable & ((code == KneeMethod.PIG_KAD) | (code == KneeMethod.PIG_WAND))
    names = METHODS["knee"]
    _record_pig(ctx, used, f"knee_{sd}", lambda s: names[int(code[s])], "knee", side, off)
    wand = enable & (code == KneeMethod.PIG_WAND)
    ctx.inputs.add(
        wand,
        f"knee_{sd}",
        lambda s: names[int(code[s])],
        "thigh_rotation",
        ctx.personal.value(f"thigh_rotation_{sd}"),
        "deg",
        lambda s: ctx.personal.source(f"thigh_rotation_{sd}", s) or "0 (not entered)",
    )
    return xyz, valid, code


def _record_pig(ctx: _Context, used, key: str, method_of, joint: str, side: _Side, off) -> None:
    name = f"{joint}_diameter_{side.name}"
    width = "knee_width" if joint == "knee" else "ankle_width"
    ctx.inputs.add(
        used, key, method_of, width, ctx.personal.value(name), "m", lambda s: ctx.personal.source(name, s)
    )
    ctx.inputs.add(
        used, key, method_of, "marker_radius", ctx.marker_radius, "m", lambda s: ctx.marker_radius_source[s]
    )
    ctx.inputs.add(used, key, method_of, "offset", off, "m", lambda s: f"{width} / 2 + marker_radius")


def _ankle(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    """simm: medial > diameter > ratio (spec 5.3); pig: medial malleolus > KAD plane turned
    by the tibial torsion > tibia-wand chord, then simm."""
    P, X, sd = ctx.P, side.own, side.name
    pv = ctx.personal.value
    rules = _simm_rules(ctx, joint, side)
    lat, med, tib = P(f"{X}AnkleLat"), P(f"{X}AnkleMed"), P(f"{X}TIB")
    knee_xyz, knee_valid, knee_code = ctx.done[("knee", sd)]
    kax, is_kad = ctx.extra[("kad", sd)]
    off, width = _pig_offset(ctx, "ankle", side)
    torsion = side.sign * pv(f"tibial_torsion_{sd}")
    shank = side.sign * pv(f"shank_rotation_{sd}")
    rules[AnkleMethod.PIG_MEDIAL] = _Cand(
        jc.toward(lat.xyz, med.xyz, _col(off)), _all(lat, med), lat.present & med.present & width
    )
    rules[AnkleMethod.PIG_KAD] = _Cand(
        jc.chord(_col(off), lat.xyz, knee_xyz, kax.xyz, _col(torsion)),
        _all(lat, kax) & knee_valid,
        lat.present & is_kad & width,
    )
    rules[AnkleMethod.PIG_WAND] = _Cand(
        jc.chord(_col(off), lat.xyz, knee_xyz, tib.xyz, _col(shank)),
        _all(lat, tib) & knee_valid,
        lat.present & tib.present & width & (knee_code >= 0),
    )
    xyz, valid, code = _first_usable(rules, _ANKLE_ORDER[ctx.ankle_method])
    if ctx.ankle_method == "pig":
        _warn_pig_fallback(
            ctx,
            "ankle",
            side,
            enable,
            code,
            (AnkleMethod.PIG_MEDIAL, AnkleMethod.PIG_KAD, AnkleMethod.PIG_WAND),
            f"the ankle width (AnkleWidth, personal ankle_diameter_{sd}), the knee centre and "
            f"{X}TIB (tibia wand), the KAD or the medial malleolus marker",
        )
    names = METHODS["ankle"]

    def method_of(s):
        return names[int(code[s])]

    pig = (code == AnkleMethod.PIG_MEDIAL) | (code == AnkleMethod.PIG_KAD) | (code == AnkleMethod.PIG_WAND)
    _record_pig(ctx, enable & pig, f"ankle_{sd}", method_of, "ankle", side, off)
    ctx.inputs.add(
        enable & (code == AnkleMethod.PIG_WAND),
        f"ankle_{sd}",
        method_of,
        "shank_rotation",
        pv(f"shank_rotation_{sd}"),
        "deg",
        lambda s: ctx.personal.source(f"shank_rotation_{sd}", s) or "0 (not entered)",
    )
    # tibial torsion: measured from the knee axis and the malleoli (medial marker), else the
    # entered value (it turns the KAD plane); in the chord's sign convention (side * angle)
    kl_xyz, kl_valid = ctx.extra[("knee_lateral", sd)]
    measured = jc.signed_angle(kl_xyz - knee_xyz, lat.xyz - xyz, knee_xyz - xyz) * side.sign  # (S, F+1)
    m_ok = valid & kl_valid & knee_valid
    n = m_ok[:, :-1].sum(1)
    tt_measured = torch.where(  # frame sum in frame order: independent of the batch's padding
        n > 0, ordered_sum(measured[:, :-1] * m_ok[:, :-1], 1) / n.clamp_min(1), measured[:, -1]
    )
    is_med = code == AnkleMethod.PIG_MEDIAL
    tt = torch.where(is_med, tt_measured, pv(f"tibial_torsion_{sd}"))
    # reported where it was used (KAD plane) or measured (medial malleolus with a knee axis)
    ctx.inputs.add(
        enable & ((code == AnkleMethod.PIG_KAD) | (is_med & (knee_code >= 0))),
        f"ankle_{sd}",
        method_of,
        "tibial_torsion",
        tt,
        "deg",
        lambda s: (
            "measured (knee axis vs. malleoli, about the shank)"
            if bool(is_med[s])
            else ctx.personal.source(f"tibial_torsion_{sd}", s) or "0 (not entered)"
        ),
    )
    return xyz, valid, code


def _shoulder(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    """Spec 5.4 with the side's trunk axes (:func:`_arm_frame`); the method is the frame's."""
    arm, X = ctx.arms[side.name], side.own
    sh, el = arm.shoulder, arm.elbow
    p = [ctx.personal.values[f"shoulder_{k}_{side.name}"] for k in ("lateral", "inferior", "anterior")]
    xyz = jc.shoulder_centre(sh.xyz, el.xyz, arm.ant, arm.inf, arm.lat_rl, side.sign, *(_col(v) for v in p))
    valid = arm.valid & sh.valid & el.valid
    markers = sh.present & el.present
    code = torch.where(markers, arm.code, torch.tensor(NO_METHOD))
    ctx.notes.fail(
        enable & markers & (arm.code < 0),
        f"{X}.Shoulder: the arm cannot be oriented without trunk markers "
        f"(R/L.ASIS, both shoulders) or one of {X}.Elbow.Medial, "
        f"{X}.Radius + {X}.Ulna, {X}.Wrist + {X}.Wrist.Medial",
    )
    return xyz, valid, code


def _elbow(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    """Medial epicondyle (midpoint) > 14 % axis offset from the lateral one (spec 5.5)."""
    arm = ctx.arms[side.name]
    el, emed, sh = arm.elbow, arm.elbow_med, arm.shoulder
    rules = {
        ElbowMethod.MEDIAL: _Cand(jc.midpoint(el.xyz, emed.xyz), _all(el, emed), el.present & emed.present),
        ElbowMethod.AXIS: _Cand(
            jc.limb_axis_offset(el.xyz, sh.xyz, arm.ant, side.sign, _ELBOW_AXIS_FRACTION),
            arm.valid & _all(el, sh),
            el.present & sh.present & (arm.code >= 0),
        ),
    }
    return _first_usable(rules, ElbowMethod)


def _wrist(ctx: _Context, joint: str, side: _Side, enable: torch.Tensor):
    """Radius/ulna > lateral/medial wrist (midpoints) > 15 % axis offset (spec 5.6) > radius
    marker only (warned)."""
    arm, X = ctx.arms[side.name], side.own
    wl, wm, wf, wb, el = arm.wrist_lat, arm.wrist_med, arm.wrist_front, arm.wrist_back, arm.elbow
    sh_ok = arm.code >= 0
    rules = {
        WristMethod.RADIUS_ULNA: _Cand(jc.midpoint(wf.xyz, wb.xyz), _all(wf, wb), wf.present & wb.present),
        WristMethod.LAT_MED: _Cand(jc.midpoint(wl.xyz, wm.xyz), _all(wl, wm), wl.present & wm.present),
        WristMethod.AXIS: _Cand(
            jc.limb_axis_offset(wl.xyz, el.xyz, arm.ant, side.sign, _WRIST_AXIS_FRACTION),
            arm.valid & _all(wl, el),
            wl.present & el.present & sh_ok,
        ),
        WristMethod.RADIUS_AXIS: _Cand(
            wf.xyz - _RADIUS_AXIS_FRACTION * jc.distance(wf.xyz, el.xyz).unsqueeze(-1) * arm.ant,
            arm.valid & _all(wf, el),
            wf.present & el.present & sh_ok,
        ),
    }
    xyz, valid, code = _first_usable(rules, WristMethod)
    ctx.notes.warn(
        enable & (code == WristMethod.RADIUS_AXIS),
        f"wrist_{side.name}: only {X}.Radius of the wrist markers: centre placed "
        "15 % of the forearm length posterior of it (not a spec method)",
    )
    return xyz, valid, code


def _first_usable(rules: dict, order: Sequence[IntEnum] | type[IntEnum]):
    """The first usable candidate per subject in the preference ``order`` (method codes);
    returns xyz ``(S, F+1, 3)``, valid ``(S, F+1)`` and the method code ``(S,)``."""
    order = list(order)
    cands = [rules[m] for m in order]
    pos = _first(cands)
    codes = torch.tensor([int(m) for m in order], dtype=torch.long)
    code = torch.where(pos >= 0, codes[pos.clamp_min(0)], torch.tensor(NO_METHOD))
    return (*_pick(cands, pos), code)


#: joint -> its rule (method choice and candidates)
_RULES: dict[str, Callable] = {
    "hip": _hip,
    "knee": _knee,
    "ankle": _ankle,
    "shoulder": _shoulder,
    "elbow": _elbow,
    "wrist": _wrist,
}


@dataclass(frozen=True)
class _Averaged:
    """One joint over subjects: centre ``(S, 3)``, valid, method, spread, frames, from_average."""

    xyz: torch.Tensor
    valid: torch.Tensor
    method: torch.Tensor
    spread: torch.Tensor
    frames: torch.Tensor
    from_average: torch.Tensor


def _average(name: str, xyz, valid, code, enable, F: int, notes: _Notes) -> _Averaged:
    """Average the per-frame centres of ``xyz (S, F+1, 3)`` over the valid static frames
    (the extra last "frame" -- the centre of the averaged markers -- where none is valid)."""
    dt = xyz.dtype
    valid = valid & _col(enable)
    fv = valid[:, :F]
    n = fv.sum(1)
    w = fv.to(dt).unsqueeze(-1)
    # frame sums in frame order: independent of the batch's padding (core/reduce.py)
    mean = ordered_sum(xyz[:, :F] * w, 1) / n.clamp_min(1).unsqueeze(-1).to(dt)
    d2 = ((xyz[:, :F] - mean.unsqueeze(1)) ** 2).sum(-1) * fv.to(dt)
    sp = torch.sqrt(ordered_sum(d2, 1) / n.clamp_min(1).to(dt))
    avg_ok = valid[:, F]
    use_avg = (n == 0) & avg_ok
    ok = (n > 0) | avg_ok
    notes.warn(
        use_avg,
        f"{name}: no static frame has all markers of its method; centre computed from the averaged markers",
    )
    notes.fail(enable & ~ok, f"{name}: no joint-centre method has its markers")
    return _Averaged(
        xyz=torch.where(use_avg.unsqueeze(-1), xyz[:, F], mean),
        valid=ok,
        method=torch.where(ok, code, torch.tensor(NO_METHOD)),
        spread=torch.where(n > 0, sp, torch.zeros_like(sp)),
        frames=n,
        from_average=use_avg,
    )


def _context(
    obs: StaticObservations,
    personal: PersonalTable,
    hip_method: str,
    marker_radius: float,
    knee_method: str = "simm",
    ankle_method: str = "simm",
):
    S = obs.n_subjects
    P = obs.point
    pelvis = _Pelvis.of(P)
    ll_r, ll_l = personal.value("leg_length_r"), personal.value("leg_length_l")
    g_r, g_l = personal.has("leg_length_r"), personal.has("leg_length_l")
    # a marker diameter from the subject (VSK / PROCESSING MarkerDiameter) wins over the setting
    has_md = personal.has("marker_diameter")
    md = personal.value("marker_diameter").to(obs.positions.dtype)
    radius = torch.where(has_md, 0.5 * md, torch.tensor(float(marker_radius), dtype=md.dtype))
    radius_src = tuple(
        f"{personal.source('marker_diameter', s)} (diameter / 2)"
        if bool(has_md[s])
        else "[static] marker_radius"
        for s in range(S)
    )
    return _Context(
        P=P,
        S=S,
        pelvis=pelvis,
        arms={side: _arm_frame(P, pelvis, _Side.of(side), S) for side in "rl"},
        personal=personal,
        leg_length=torch.where(g_r & g_l, 0.5 * (ll_r + ll_l), torch.where(g_r, ll_r, ll_l)),
        has_leg_length=g_r | g_l,
        hip_method=hip_method,
        marker_radius=radius.to(obs.positions.dtype),
        notes=_Notes(S),
        knee_method=knee_method,
        ankle_method=ankle_method,
        marker_radius_source=radius_src,
        done={},
        extra={},
        inputs=_Inputs(S),
    )


def compute_joint_centres(
    obs: StaticObservations,
    enabled: torch.Tensor,
    personal: PersonalTable,
    *,
    hip_method: str,
    marker_radius: float,
    subjects,
    knee_method: str = "simm",
    ankle_method: str = "simm",
) -> JointCentres:
    """All joint centres; ``enabled (S, J)`` says which joints a subject's components need.

    Per joint (a Python loop over :data:`JOINTS`, tensors over subjects): its rule in
    ``_RULES`` picks each subject's method and gives the per-frame centres (kept in the
    context for the rules after it); they are averaged over the static frames
    (:func:`_average`).  ``knee_method`` / ``ankle_method``: :data:`LIMB_METHODS`.
    """
    for name, v in (("knee_method", knee_method), ("ankle_method", ankle_method)):
        if v not in LIMB_METHODS:
            raise ValueError(f"{name} must be one of {LIMB_METHODS}, not {v!r}")
    F = obs.positions.shape[1]
    ctx = _context(obs, personal, hip_method, marker_radius, knee_method, ankle_method)
    joints = []
    for j, (joint, side) in enumerate(JOINTS):
        enable = enabled[:, j]
        xyz, valid, code = _RULES[joint](ctx, joint, _Side.of(side), enable)
        ctx.done[(joint, side)] = (xyz, valid, code)
        joints.append(_average(f"{joint}_{side}", xyz, valid, code, enable, F, ctx.notes))
    return JointCentres(
        JOINTS,
        torch.stack([a.xyz for a in joints], 1),
        torch.stack([a.valid for a in joints], 1),
        torch.stack([a.method for a in joints], 1),
        torch.stack([a.spread for a in joints], 1),
        torch.stack([a.frames for a in joints], 1),
        torch.stack([a.from_average for a in joints], 1),
        tuple(tuple(w) for w in ctx.notes.warnings),
        tuple(ctx.notes.errors),
        tuple(ctx.inputs.by_subject),
    )
