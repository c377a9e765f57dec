"""Clinical measures of marker placement, per session (the dataset QC flags them: report/qc_checks.py).

    clinical_measures(batch, s, scaled, gait) -> DataFrame
        measure, side, trial, value, unit, extra (JSON-ready dict), method

**Knee crosstalk** (Baker et al. 1999; Jensen et al. 2016 -- ``knee_crosstalk``): over the
swing phase (foot off -> next strike) of every used cycle of a side, knee varus/valgus
is regressed on knee flexion: ``r^2`` (Pearson), the slope (deg/deg) and the varus range
the flexion explains (``|slope| x`` flexion range).  A knee flexion axis rotated by
``d`` about the femur turns ``sin d`` of every degree of flexion into varus/valgus, so a
misaligned axis gives ``r^2`` near 1 with a slope near ``tan d``.  Computed for:

* ``method = "markers"`` -- knee angles of a conventional gait model straight from the
  markers: hip centre from the pelvis markers (the static's hip centre in the pelvis
  marker frame), knee centre by Plug-in-Gait's chord (lateral knee marker, hip centre,
  thigh wand; or the knee marker midpoint with a medial marker), femur and tibia frames
  from those centres and the lateral markers.  The wand's rotation about the femur is
  calibrated on the static -- the static's own knee centre defines the flexion axis --
  so a thigh marker placed anywhere is harmless **unless** nothing in the static could
  calibrate it (``knee_method = pig_wand``: the wand defines the axis) or it moved after
  the static: exactly the misplacements that corrupt conventional-model kinematics;
* ``method = "ik"`` -- the model's own knee flexion and varus coordinates, when it has both.

**Static pose and stillness** (the seed's requirements for the static trial):
``static_marker_sd`` (largest RMS standard deviation of a marker over the static frames
used, mm -- the subject moved), ``pelvis_obliquity`` (ASIS line to the horizontal, deg),
``heel_height_difference`` / ``toe_height_difference`` (right minus left, mm: standing on
a step or tiptoe), ``knee_line_angle`` / ``ankle_line_angle`` (lateral knee / ankle
markers' line against the ASIS line in the horizontal plane, deg; only where a non-medial
knee / ankle method uses that line -- spec 5.2/5.3: "the legs should be parallel"),
``elbow_flexion`` (deg; only where the elbow or wrist centre comes from an axis rule --
spec 5.5/5.6: "arms to the side with the thumbs pointing forward").

**Joint-centre method disagreement** (``hip_method_spread``, mm): the largest distance
between the Bell, Davis and Harrington hip centres of a side, from the static pelvis
markers.  The three rules weigh pelvis width and depth differently; a misplaced ASIS or
PSIS marker moves them apart.

**Anthropometry**: ``leg_length`` (hip to ankle centre, m) and its right/left
``leg_length_asymmetry`` (fraction of the mean); ``stature_ratio`` (the stature the scale
factors imply -- the scaled model's height in its default pose -- over the entered
height); ``bmi`` (kg/m^2) when mass and height are known.

Baker R, Finney L, Orr J (1999) A new approach to determine the hip rotations profile
from clinical gait analysis data. *Hum Mov Sci* 18:655-667.  Jensen E, Lugade V, Crenshaw J,
Miller E, Kaufman K (2016) A principal component analysis approach to correcting the knee
flexion axis during gait. *J Biomech* 49(9):1698-1704.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from ..model.compile import compile_model
from ..model.kinematics import fk
from ..static.joint_centers import chord, hip_bell, hip_davis, hip_harrington, pelvis_frame, signed_angle
from .markers import SIDES, VERTICAL, nanmean

__all__ = [
    "clinical_measures",
    "conventional_knee_angles",
    "knee_angles_from_centres",
    "static_reference",
    "crosstalk",
    "MEASURE_COLUMNS",
    "StaticRef",
]

MEASURE_COLUMNS = ["measure", "side", "trial", "value", "unit", "method", "detail"]
_P = {"right": "R", "left": "L"}
_SIGN = {"right": 1, "left": -1}
#: Plug-in-Gait's ASIS-trochanter regression (m) from leg length, and Bell's default fractions
_ATD = (0.1288, -0.04856)
_BELL = (0.32, 0.34, 0.22)
_MARKER_RADIUS = 0.007


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def _col(positions: np.ndarray, keywords, kw: str) -> np.ndarray | None:
    try:
        k = list(keywords).index(kw)
    except ValueError:
        return None
    x = positions[:, k]
    return x if np.isfinite(x).all(axis=1).any() else None


def _mean(x: np.ndarray | None) -> np.ndarray | None:
    return None if x is None else nanmean(x, axis=0)


def _posterior(get):
    sac = get("VSacral")
    if sac is not None:
        return sac
    r, l = get("RPSIS"), get("LPSIS")
    return None if r is None or l is None else 0.5 * (r + l)


def _wand(get, p: str, segment: str):
    """The thigh / shank wand marker: Plug-in-Gait's THI / TIB, else the spec's R.Thigh / R.Shank."""
    names = (f"{p}THI", f"{p}Thigh") if segment == "thigh" else (f"{p}TIB", f"{p}Shank")
    return next((x for x in map(get, names) if x is not None), None)


@dataclass(frozen=True)
class StaticRef:
    """What the static calibrates for the conventional knee angles of one side: the hip centre
    in the pelvis marker frame ``(3,)``, knee / ankle chord offsets (m), the wand rotations
    ``beta_knee`` / ``beta_ankle`` (rad) that put the static's own centres on the chords."""

    hip_local: np.ndarray
    knee_offset: float
    ankle_offset: float
    beta_knee: float
    beta_ankle: float


def _frame(asis_r, asis_l, posterior):
    o, x, y, z = pelvis_frame(_t(asis_r), _t(asis_l), _t(posterior))
    return o.numpy(), np.stack([x.numpy(), y.numpy(), z.numpy()], axis=-1)  # columns x, y, z


def static_reference(static_mean: dict, centres: dict, side: str) -> StaticRef | None:
    """:class:`StaticRef` from the static's mean marker positions (keyword -> (3,)) and the
    static stage's joint centres (``(joint, side)`` -> (3,)), model frame; None if incomplete."""
    g = static_mean.get
    p = _P[side]
    hip, knee, ankle = (
        centres.get(("hip", side[0])),
        centres.get(("knee", side[0])),
        centres.get(("ankle", side[0])),
    )
    ra, la, post = g("RASIS"), g("LASIS"), _posterior(g)
    kne, ank = g(f"{p}KneeLat"), g(f"{p}AnkleLat")
    if hip is None or knee is None or ankle is None or ra is None or la is None or post is None:
        return None
    if kne is None or ank is None:
        return None
    o, R = _frame(ra, la, post)
    local = R.T @ (hip - o)
    beta_k = _beta(kne, knee, hip, _wand(g, p, "thigh"))
    beta_a = _beta(ank, ankle, knee, _wand(g, p, "shank"))
    return StaticRef(
        local, float(np.linalg.norm(kne - knee)), float(np.linalg.norm(ank - ankle)), beta_k, beta_a
    )


def _beta(marker, centre, proximal, wand) -> float:
    """Rotation about the bone axis from the wand's chord centre to the static's centre (rad)."""
    if wand is None:
        return 0.0
    h = float(np.linalg.norm(marker - centre))
    c0 = chord(h, _t(marker), _t(proximal), _t(wand)).numpy()
    return float(signed_angle(_t(c0 - marker), _t(centre - marker), _t(proximal - marker)))


def _centre(h, marker, proximal, wand, medial, beta):
    """Joint centre per frame: the medial/lateral midpoint, else the chord on the wand turned by
    the static's calibration ``beta`` about the marker-proximal axis."""
    if medial is not None and np.isfinite(medial).all(axis=1).mean() > 0.5:
        return 0.5 * (marker + medial)
    if wand is None:
        return None
    c = chord(h, _t(marker), _t(proximal), _t(wand)).numpy()
    if beta == 0.0:
        return c
    axis = proximal - marker
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    v = c - marker
    cb, sb = math.cos(beta), math.sin(beta)
    # Rodrigues about the marker-proximal axis (the chord circle's axis)
    return marker + v * cb + np.cross(axis, v) * sb + axis * (axis * v).sum(1, keepdims=True) * (1 - cb)


def conventional_knee_angles(positions: np.ndarray, keywords, side: str, ref: StaticRef):
    """``(flexion, varus)`` ``(F,)`` deg of a conventional gait model from the markers (module
    docstring); NaN where a marker is missing; None without thigh/knee/shank/ankle markers."""

    def get(k):
        return _col(positions, keywords, k)

    p = _P[side]
    ra, la, post = get("RASIS"), get("LASIS"), _posterior(get)
    kne, ank = get(f"{p}KneeLat"), get(f"{p}AnkleLat")
    if any(v is None for v in (ra, la, post, kne, ank)):
        return None
    o, R = _frame(ra, la, post)
    hjc = o + np.einsum("fij,j->fi", R, ref.hip_local)
    kjc = _centre(ref.knee_offset, kne, hjc, _wand(get, p, "thigh"), get(f"{p}KneeMed"), ref.beta_knee)
    if kjc is None:
        return None
    ajc = _centre(ref.ankle_offset, ank, kjc, _wand(get, p, "shank"), get(f"{p}AnkleMed"), ref.beta_ankle)
    if ajc is None:
        return None
    return knee_angles_from_centres(hjc, kjc, ajc, kne, ank, side)


def knee_angles_from_centres(hjc, kjc, ajc, knee_marker, ankle_marker, side: str):
    """``(flexion, varus)`` ``(F,)`` deg between a femur frame (origin the knee centre, long axis
    to the hip centre, lateral towards the lateral knee marker) and a tibia frame (long axis
    ankle -> knee centre, lateral towards the lateral ankle marker), Plug-in-Gait's convention:
    flexion about the femur's lateral axis, varus/valgus out of its sagittal plane.  All
    inputs ``(F, 3)``; reproduces Vicon's KneeAngles from its own centres (tests)."""
    sgn = _SIGN[side]

    def axes(top, bottom, lateral_marker):
        y = top - bottom
        y = y / np.linalg.norm(y, axis=1, keepdims=True)
        lat = lateral_marker - bottom
        lat = lat - (lat * y).sum(1, keepdims=True) * y
        z = sgn * lat / np.linalg.norm(lat, axis=1, keepdims=True)  # to the subject's right
        x = np.cross(y, z)
        return x, y, z

    fx, fy, fz = axes(hjc, kjc, knee_marker)
    _, ty, _ = axes(kjc, ajc, ankle_marker)
    a, b, c = (ty * fx).sum(1), (ty * fy).sum(1), (ty * fz).sum(1)
    with np.errstate(invalid="ignore"):
        flexion = np.degrees(np.arctan2(a, b))
        varus = np.degrees(np.arcsin(np.clip(sgn * c, -1.0, 1.0)))
    return flexion, varus


def crosstalk(flexion: np.ndarray, varus: np.ndarray) -> dict:
    """``r2``, ``slope`` (deg/deg), ``explained_deg`` (|slope| x flexion range) and samples of
    varus regressed on flexion over the finite samples of ``(n,)`` arrays."""
    ok = np.isfinite(flexion) & np.isfinite(varus)
    x, y = flexion[ok], varus[ok]
    if x.size < 5 or np.ptp(x) < 5.0:
        return {"r2": math.nan, "slope": math.nan, "explained_deg": math.nan, "samples": int(x.size)}
    xc, yc = x - x.mean(), y - y.mean()
    sxx, syy, sxy = (xc * xc).sum(), (yc * yc).sum(), (xc * yc).sum()
    slope = sxy / sxx
    r2 = sxy * sxy / (sxx * syy) if syy > 0 else 0.0
    return {
        "r2": float(r2),
        "slope": float(slope),
        "explained_deg": float(abs(slope) * np.ptp(x)),
        "samples": int(x.size),
    }


def _swing(trial, side: str) -> list[tuple[int, int]]:
    """Frame index ranges ``[off, end]`` of the swing phases of the used cycles of ``side``."""
    out = []
    for c in trial.cycles:
        if c.side == side and c.used(trial.options.max_turn_deg) and c.foot_off is not None:
            out.append((c.foot_off.index(trial.first_frame), c.end.index(trial.first_frame)))
    return out


def _knee_coordinates(names) -> tuple[str | None, str | None]:
    """Base names of the knee flexion and varus/valgus curve columns (None when absent)."""
    knee = [n for n in names if "knee" in n]
    flex = next((n for n in knee if "flex" in n or n.endswith("angle")), None)
    var = next((n for n in knee if any(w in n for w in ("varus", "valgus", "adduction", "abduction"))), None)
    return flex, var


def _row(measure, side, value, unit, trial="", method="", **detail):
    return {
        "measure": measure,
        "side": side,
        "trial": trial,
        "value": value,
        "unit": unit,
        "method": method,
        "detail": detail,
    }


def _crosstalk_rows(batch, s, gait, refs) -> list[dict]:
    rows = []
    labels = batch.keywords.names
    kws = [lab if k else None for lab, k in zip(labels, batch.is_keyword.tolist())]
    slots = [tb for tb in batch.motions if bool(tb.present[s])]
    for tb, trial in zip(slots, gait.trials):
        st = tb.subject(s)
        pos = st.nan_positions()
        flex_name, var_name = _knee_coordinates(trial.coordinates)
        for side in SIDES:
            swings = _swing(trial, side)
            if not swings:
                continue
            # the model's own angles (normalised curves over the swing percentages)
            if flex_name and var_name:
                fx, vr = [], []
                b_f, b_v = trial.coordinates.index(flex_name), trial.coordinates.index(var_name)
                for n, c in enumerate(trial.cycles):
                    if c.side != side or not c.used(trial.options.max_turn_deg) or c.foot_off is None:
                        continue
                    pct = np.linspace(0, 100, trial.curves.shape[1])
                    stance = 100 * (c.foot_off.time - c.start.time) / c.duration
                    sw = pct >= stance
                    fx.append(trial.curves[n, sw, b_f])
                    vr.append(trial.curves[n, sw, b_v])
                if fx:
                    x = crosstalk(np.concatenate(fx), np.concatenate(vr))
                    rows.append(
                        _row("knee_crosstalk", side, x["r2"], "r2", trial.trial, "ik", cycles=len(fx), **x)
                    )
            ref = refs.get(side)
            if ref is None:
                continue
            ang = conventional_knee_angles(pos, kws, side, ref)
            if ang is None:
                continue
            fl, va = ang
            idx = np.concatenate([np.arange(a, b + 1) for a, b in swings])
            x = crosstalk(fl[idx], va[idx])
            rows.append(
                _row("knee_crosstalk", side, x["r2"], "r2", trial.trial, "markers", cycles=len(swings), **x)
            )
    return rows


def _angle_h(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (deg, 0..90) between two lines in the horizontal plane."""
    a, b = a.copy(), b.copy()
    a[VERTICAL] = b[VERTICAL] = 0.0
    c = abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def _static_rows(batch, s, scaled, mean: dict, centres: dict) -> list[dict]:
    rows = []
    st = batch.static.subject(s)
    pos = st.nan_positions()
    labels = batch.keywords.names
    sds = []
    for k, (lab, isk) in enumerate(zip(labels, batch.is_keyword.tolist())):
        x = pos[:, k]
        ok = np.isfinite(x).all(axis=1)
        if isk and ok.sum() >= 3:
            sds.append((float(np.sqrt((x[ok].var(axis=0)).sum()) * 1000.0), lab))
    if sds:
        worst = max(sds)
        rows.append(
            _row(
                "static_marker_sd",
                "",
                worst[0],
                "mm",
                method="static",
                marker=worst[1],
                median_mm=float(np.median([v for v, _ in sds])),
                frames=int(pos.shape[0]),
            )
        )
    g = mean.get
    ra, la = g("RASIS"), g("LASIS")
    if ra is not None and la is not None:
        d = ra - la
        rows.append(
            _row(
                "pelvis_obliquity",
                "",
                float(np.degrees(np.arcsin(d[VERTICAL] / np.linalg.norm(d)))),
                "deg",
                method="static",
            )
        )
    for what, kw in (("heel", "Heel"), ("toe", "Toe")):
        r, l = g(f"R{kw}"), g(f"L{kw}")
        if r is not None and l is not None:
            rows.append(
                _row(
                    f"{what}_height_difference", "", float((r - l)[VERTICAL] * 1000.0), "mm", method="static"
                )
            )
    methods = {(j, sd): scaled.method(s, j, sd) for j, sd in scaled.joints}
    if ra is not None and la is not None:
        for joint, kw in (("knee", "KneeLat"), ("ankle", "AnkleLat")):
            uses_line = any(methods.get((joint, sd)) in ("diameter", "ratio") for sd in ("r", "l"))
            r, l = g(f"R{kw}"), g(f"L{kw}")
            if uses_line and r is not None and l is not None:
                rows.append(
                    _row(
                        f"{joint}_line_angle",
                        "",
                        _angle_h(r - l, ra - la),
                        "deg",
                        method="static",
                        joint_method="/".join(sorted({str(methods.get((joint, x))) for x in ("r", "l")})),
                    )
                )
    for side in SIDES:
        p = _P[side]
        sd = side[0]
        axis_rule = methods.get(("elbow", sd)) == "axis" or methods.get(("wrist", sd)) in (
            "axis",
            "radius_axis",
        )
        sh, el, wr = g(f"{p}Shoulder"), g(f"{p}ElbowLat"), g(f"{p}WristLat")
        if axis_rule and sh is not None and el is not None and wr is not None:
            u, v = sh - el, wr - el
            ang = float(
                np.degrees(np.arccos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1, 1)))
            )
            rows.append(_row("elbow_flexion", side, 180.0 - ang, "deg", method="static"))
    return rows


def _hip_rows(batch, s, mean: dict, static_options) -> list[dict]:
    g = mean.get
    ra, la, post = g("RASIS"), g("LASIS"), _posterior(g)
    if ra is None or la is None or post is None:
        return []
    per = batch.personal[s]
    rows = []
    ank = [g(f"{p}AnkleMed") if g(f"{p}AnkleMed") is not None else g(f"{p}AnkleLat") for p in "RL"]
    measured_ll = [float(np.linalg.norm(a - x)) for a, x in zip((ra, la), ank) if x is not None]
    radius = getattr(static_options, "marker_radius", _MARKER_RADIUS)
    for side, sign in (("right", 1), ("left", -1)):
        sd = side[0]
        ll = getattr(per, f"leg_length_{sd}", None) or (float(np.mean(measured_ll)) if measured_ll else None)
        fr = [getattr(per, f"hip_{k}_{sd}", None) for k in ("lateral", "inferior", "posterior")]
        fr = [v if v is not None else d for v, d in zip(fr, _BELL)]
        cands = {
            "bell": hip_bell(_t(ra), _t(la), _t(post), fr[0], fr[1], fr[2], sign).numpy(),
            "harrington": hip_harrington(_t(ra), _t(la), _t(post), sign).numpy(),
        }
        if ll is not None:
            atd = getattr(per, f"asis_trochanter_distance_{sd}", None) or (_ATD[0] * ll + _ATD[1])
            cands["davis"] = hip_davis(_t(ra), _t(la), _t(post), ll, atd, radius, sign).numpy()
        names = sorted(cands)
        dist = {
            f"{a}_{b}_mm": float(np.linalg.norm(cands[a] - cands[b]) * 1000)
            for i, a in enumerate(names)
            for b in names[i + 1 :]
        }
        rows.append(_row("hip_method_spread", side, max(dist.values()), "mm", method="+".join(names), **dist))
    return rows


def _anthropometry_rows(batch, s, scaled, centres: dict) -> list[dict]:
    rows = []
    legs = {}
    for side in SIDES:
        h, a = centres.get(("hip", side[0])), centres.get(("ankle", side[0]))
        if h is not None and a is not None:
            legs[side] = float(np.linalg.norm(h - a))
            rows.append(_row("leg_length", side, legs[side], "m", method="hip-ankle centres"))
    if len(legs) == 2:
        asym = (legs["right"] - legs["left"]) / (0.5 * (legs["right"] + legs["left"]))
        rows.append(_row("leg_length_asymmetry", "", float(asym), "fraction", method="hip-ankle centres"))
    per = batch.personal[s]
    if per.height:
        implied = _implied_stature(scaled, s)
        if implied is not None:
            rows.append(
                _row(
                    "stature_ratio",
                    "",
                    implied / per.height,
                    "ratio",
                    method="scaled model height",
                    implied_m=implied,
                    entered_m=per.height,
                )
            )
        if per.mass:
            rows.append(_row("bmi", "", per.mass / per.height**2, "kg/m2", method="personal data"))
    return rows


def _implied_stature(scaled, s: int) -> float | None:
    """Height of the subject's scaled model in its default pose: highest marker minus the lowest
    heel/toe marker (the markers sit on the skin: about the stature)."""
    m = scaled.model
    floor = [i for i, mk in enumerate(m.markers) if mk.keyword in ("RHeel", "LHeel", "RToe", "LToe")]
    head = [i for i, mk in enumerate(m.markers) if mk.keyword in ("HeadTop",)]
    if not floor or not head:
        return None
    cm = compile_model(m)
    q = torch.tensor([[c.default for c in m.coordinates]], dtype=torch.float64)
    r = fk(cm, q, scaled.scale[s : s + 1].to(torch.float64), scaled.offsets[s : s + 1].to(torch.float64))
    y = r.markers[0, :, VERTICAL].numpy()
    return float(y[head].max() - y[floor].min())


def clinical_measures(batch, s: int, scaled, gait, static_options=None) -> pd.DataFrame:
    """Every measure of the module docstring for subject ``s`` (rows; ``detail`` a dict)."""
    rows: list[dict] = []
    if scaled is None or not bool(scaled.ok[s]):
        return pd.DataFrame(rows, columns=MEASURE_COLUMNS)
    st = batch.static.subject(s)
    labels = batch.keywords.names
    mean = {}
    if st is not None:
        pos = st.nan_positions()
        for k, (lab, isk) in enumerate(zip(labels, batch.is_keyword.tolist())):
            if isk and np.isfinite(pos[:, k]).all(axis=1).any():
                mean[lab] = _mean(pos[:, k])
    centres = {}
    for j, (joint, sd) in enumerate(scaled.joints):
        if bool(scaled.jc_valid[s, j]):
            centres[(joint, sd)] = scaled.jc_model[s, j].numpy().astype(np.float64)
    if st is not None:
        rows += _static_rows(batch, s, scaled, mean, centres)
        rows += _hip_rows(batch, s, mean, static_options)
    rows += _anthropometry_rows(batch, s, scaled, centres)
    if gait is not None and st is not None:
        refs = {side: static_reference(mean, centres, side) for side in SIDES}
        rows += _crosstalk_rows(batch, s, gait, refs)
    return pd.DataFrame(rows, columns=MEASURE_COLUMNS)
