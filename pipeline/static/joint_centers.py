"""Joint-centre formulas (spec section 5 and the hip regressions), batched and pure.

Every function takes points ``(..., 3)`` in metres (any leading batch shape,
e.g. ``(S, F, 3)``) and scalars broadcastable to ``(...)``; it returns
``(..., 3)``.  Lab frame in, lab frame out: nothing assumes which lab axis is
vertical.  ``side`` is +1 for the right and -1 for the left limb.

Sign conventions (checked in ``tests/static/test_joint_centers.py``; frame of
the built-in models: X anterior, Y superior, Z to the subject's right):

* Bell hip: ``inf = u((ASIS_R - ASIS_L) x post)`` points inferior for both
  hips (Z x -X = -Y); ``lat`` is each side's own ASIS direction.
* trunk: ``lat_RL = u(S_R - S_L)`` points right, ``ant = u((mid(S) - O) x lat_RL)``
  anterior (Y x Z = X), ``inf = u(ant x lat_RL)`` inferior (X x Z = -Y).
* elbow/wrist fallbacks: ``V1 x V2`` with ``V1 = ant`` and ``V2`` along the limb
  (proximal -> distal marker).  For the right arm in the T-pose V2 = +Z and
  ``X x Z = -Y``: down, i.e. from the lateral epicondyle / dorsal wrist marker
  towards the medial one (abduction turns the lateral side up).  For the left
  arm V2 = -Z and ``X x -Z = +Y`` points *up*, away from the joint, so the left
  side uses ``V2 x V1`` (= ``side * (V1 x V2)``).  With the arms hanging (thumbs
  forward) the same products point medially (X x -Y = -Z for the right).
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "unit",
    "midpoint",
    "distance",
    "pelvis_frame",
    "hip_bell",
    "hip_davis",
    "hip_harrington",
    "toward",
    "trunk_axes",
    "arm_axes",
    "shoulder_centre",
    "limb_axis_offset",
    "signed_angle",
    "chord",
    "kad_knee_point",
    "DAVIS_THETA",
    "DAVIS_BETA",
]

#: Davis et al. (1991) angles as Plug-in-Gait uses them: theta 0.5 rad, beta 0.314 rad (the
#: paper: 28.4 deg, 18 deg; 0.25 deg apart, ~0.3 mm at the hip -- Vicon's own hips agree to
#: 0.01 mm with these, 0.34 mm with the paper's)
DAVIS_THETA = 0.5
DAVIS_BETA = 0.314


def unit(v: torch.Tensor) -> torch.Tensor:
    """``v / |v|`` (zero vectors stay zero)."""
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def midpoint(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return 0.5 * (a + b)


def distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(...)`` Euclidean distance."""
    return (a - b).norm(dim=-1)


def _col(x) -> torch.Tensor:
    """A scalar per point, ``(...)`` -> ``(..., 1)`` for broadcasting against vectors."""
    return torch.as_tensor(x).unsqueeze(-1)


def pelvis_frame(asis_r, asis_l, posterior):
    """Pelvis axes: origin mid-ASIS, ``z`` to R.ASIS, ``x`` anterior (the mid-ASIS minus
    the posterior point, made orthogonal to z), ``y = z x x`` superior.

    Returns ``origin, x, y, z``, each ``(..., 3)``.
    """
    origin = midpoint(asis_r, asis_l)
    z = unit(asis_r - asis_l)
    a = origin - posterior
    x = unit(a - (a * z).sum(-1, keepdim=True) * z)
    y = torch.linalg.cross(z, x)
    return origin, x, y, z


def hip_bell(asis_r, asis_l, posterior, lateral, inferior, post, side: int):
    """Bell et al. (1990) / spec 5.1: ``O + W (lateral l + inferior i + post p)``.

    ``O`` mid-ASIS, ``W = |R.ASIS - L.ASIS|``, ``p = u(posterior - O)`` (sacral marker
    or PSIS midpoint), ``l = u(ASIS_side - O)``, ``i = u((R.ASIS - L.ASIS) x p)``;
    ``lateral, inferior, post`` are fractions ``(...)`` (defaults 0.32, 0.34, 0.22).
    """
    o = midpoint(asis_r, asis_l)
    w = distance(asis_r, asis_l)
    p = unit(posterior - o)
    lat = unit((asis_r if side > 0 else asis_l) - o)
    inf = unit(torch.linalg.cross(asis_r - asis_l, p))
    return o + _col(w) * (_col(lateral) * lat + _col(inferior) * inf + _col(post) * p)


def hip_davis(
    asis_r, asis_l, posterior, leg_length, asis_trochanter, marker_radius, side: int, inter_asis=None
):
    """Davis et al. (1991) as in Plug-in-Gait, in the :func:`pelvis_frame`:

    ``C = 0.115 LL - 0.0153``, ``aa = W / 2`` (``W`` = ``inter_asis`` ``(...)`` when given --
    Plug-in-Gait's entered InterAsisDistance -- else the measured ``|R.ASIS - L.ASIS|``),
    ``x = C cos(th) sin(b) - (ATD + r) cos(b)``,
    ``y = -C cos(th) cos(b) - (ATD + r) sin(b)``,
    ``z = side (aa - C sin(th))``  (th = 0.5 rad, b = 0.314 rad as in Plug-in-Gait; metres).

    ``leg_length`` the mean leg length, ``asis_trochanter`` (ATD) this side's
    ASIS-trochanter distance, ``marker_radius`` r, all ``(...)``.
    """
    o, x, y, z = pelvis_frame(asis_r, asis_l, posterior)
    c = 0.115 * torch.as_tensor(leg_length) - 0.0153
    aa = 0.5 * (distance(asis_r, asis_l) if inter_asis is None else torch.as_tensor(inter_asis))
    t = torch.as_tensor(asis_trochanter) + marker_radius
    ct, st, cb, sb = math.cos(DAVIS_THETA), math.sin(DAVIS_THETA), math.cos(DAVIS_BETA), math.sin(DAVIS_BETA)
    px = c * ct * sb - t * cb
    py = -c * ct * cb - t * sb
    pz = side * (aa - c * st)
    return o + _col(px) * x + _col(py) * y + _col(pz) * z


def hip_harrington(asis_r, asis_l, posterior, side: int):
    """Harrington et al. (2007), pelvis width PW and depth PD only (mm in the paper):

    ``x = -0.24 PD - 9.9``, ``y = -0.30 PW - 10.9``, ``z = side (0.33 PW + 7.3)``
    in the :func:`pelvis_frame`; PW = inter-ASIS distance, PD = mid-ASIS to the
    posterior point (PSIS midpoint or sacral marker).
    """
    o, x, y, z = pelvis_frame(asis_r, asis_l, posterior)
    pw = distance(asis_r, asis_l) * 1000.0
    pd = distance(o, posterior) * 1000.0
    px = (-0.24 * pd - 9.9) / 1000.0
    py = (-0.30 * pw - 10.9) / 1000.0
    pz = side * (0.33 * pw + 7.3) / 1000.0
    return o + _col(px) * x + _col(py) * y + _col(pz) * z


def toward(lateral, other, r):
    """``lateral + r u(other - lateral)``: spec 5.2/5.3 methods 2 and 3 (knee, ankle)."""
    return lateral + _col(r) * unit(other - lateral)


def trunk_axes(pelvis_centre, shoulder_r, shoulder_l):
    """Spec 5.4 trunk axes ``ant, inf, lat_RL`` (each ``(..., 3)``), see the module docstring."""
    lat = unit(shoulder_r - shoulder_l)
    ant = unit(torch.linalg.cross(midpoint(shoulder_r, shoulder_l) - pelvis_centre, lat))
    inf = unit(torch.linalg.cross(ant, lat))
    return ant, inf, lat


def arm_axes(shoulder, elbow, side: int, *, inferior=None, anterior=None):
    """Trunk axes for an arm without trunk markers (arm models), from the T-pose.

    The upper arm points laterally (``lat_RL ~ side u(E - S)``); one more
    direction comes from the arm's own markers: ``inferior`` (e.g. medial minus
    lateral epicondyle) or ``anterior`` (radius minus ulna marker).  The arm
    direction is made orthogonal to it.  Returns ``ant, inf, lat_RL``.
    """
    a = side * unit(elbow - shoulder)
    if inferior is not None:
        inf = unit(inferior)
        lat = unit(a - (a * inf).sum(-1, keepdim=True) * inf)
        ant = unit(torch.linalg.cross(lat, inf))
    else:
        ant = unit(anterior)
        lat = unit(a - (a * ant).sum(-1, keepdim=True) * ant)
        inf = unit(torch.linalg.cross(ant, lat))
    return ant, inf, lat


def shoulder_centre(shoulder, elbow, ant, inf, lat_rl, side: int, lateral, inferior, anterior):
    """Spec 5.4: ``S + L (lateral lat_side + inferior inf + anterior ant)``, ``L = |S - E|``,
    ``lat_side = side lat_RL``; fractions ``(...)`` (defaults -0.025, 0.125, -0.0125)."""
    L = _col(distance(shoulder, elbow))
    return shoulder + L * (_col(lateral) * side * lat_rl + _col(inferior) * inf + _col(anterior) * ant)


def limb_axis_offset(distal, proximal, ant, side: int, fraction: float):
    """Spec 5.5/5.6 fallbacks: ``distal + fraction |distal - proximal| u(side (ant x (distal - proximal)))``.

    Elbow: distal = lateral elbow, proximal = shoulder marker, 14 %; wrist:
    distal = lateral wrist, proximal = lateral elbow, 15 %.
    """
    v2 = distal - proximal
    v = unit(side * torch.linalg.cross(ant, v2))
    return distal + fraction * _col(v2.norm(dim=-1)) * v


def signed_angle(a, b, axis):
    """``(...)`` angle (rad, in (-pi, pi]) from ``a`` to ``b`` about ``axis`` (right hand), the
    three ``(..., 3)``; ``a`` and ``b`` are projected on the plane normal to ``axis`` first."""
    n = unit(axis)
    a = a - (a * n).sum(-1, keepdim=True) * n
    b = b - (b * n).sum(-1, keepdim=True) * n
    return torch.atan2((torch.linalg.cross(a, b) * n).sum(-1), (a * b).sum(-1))


#: iterations of the rotated chord (secant on the rotation angle; ~5 suffice on leg geometry)
_CHORD_ITERATIONS = 20


def chord(offset, joint_marker, proximal, reference, beta=None):
    """Plug-in-Gait's chord function (Vicon Clinical Manager; Kadaba et al. 1990, Davis et al.
    1991): the joint centre ``P`` with

    * ``|P - I| = offset`` (``I`` = ``joint_marker``, e.g. the lateral knee marker; ``offset``
      = half the joint width plus the marker radius),
    * a right angle ``I-P-J`` (``J`` = ``proximal``, the proximal joint centre: ``P`` is on the
      sphere with diameter ``IJ``),
    * ``P`` in the plane ``I, J, K`` on the other side of line ``IJ`` from ``K`` (``reference``,
      e.g. the thigh wand marker), when ``beta`` is None or 0;
    * with ``beta`` ``(...)`` rad: ``P`` on the same circle, turned about ``IJ`` until the
      angle from ``K`` to ``I`` about the bone axis ``u(J - P)``, both projected on the plane
      normal to it, equals ``beta`` (:func:`signed_angle`; Vicon's ThighRotation /
      ShankRotation / TibialTorsion offsets).

    All points ``(..., 3)``; returns ``(..., 3)``.  The circle has centre ``I + (h^2/d) u``
    and radius ``h sqrt(1 - h^2/d^2)`` (``h`` = offset, ``d = |J - I|``, ``u = u(J - I)``).
    """
    d_vec = proximal - joint_marker
    d = d_vec.norm(dim=-1).clamp_min(1e-9)
    u = d_vec / d.unsqueeze(-1)
    h = torch.as_tensor(offset, dtype=d.dtype)
    c = (h / d).clamp(max=1.0)
    k = reference - joint_marker
    e1 = -unit(k - (k * u).sum(-1, keepdim=True) * u)  # in the plane, away from K
    e2 = torch.linalg.cross(u, e1)
    centre = joint_marker + _col(h * c) * u
    rho = h * torch.sqrt((1.0 - c * c).clamp_min(0.0))

    def at(phi):
        return centre + _col(rho) * (_col(torch.cos(phi)) * e1 + _col(torch.sin(phi)) * e2)

    phi = torch.zeros_like(d)
    if beta is None:
        return at(phi)
    beta = torch.as_tensor(beta, dtype=d.dtype).expand_as(d)
    if not bool((beta != 0).any()):
        return at(phi)

    def g(phi):
        p = at(phi)
        return signed_angle(reference - p, joint_marker - p, proximal - p)

    # secant on f(phi) = g(phi) - beta, starting from phi = 0 and phi = beta (g' ~ 1)
    p0, f0 = phi, g(phi) - beta
    p1 = beta.clone()
    for _ in range(_CHORD_ITERATIONS):
        f1 = g(p1) - beta
        den = f1 - f0
        step = torch.where(den.abs() > 1e-15, f1 * (p1 - p0) / torch.where(den == 0, 1.0, den), 0.0)
        p0, f0, p1 = p1, f1, p1 - step
    return at(p1)


def kad_knee_point(kax, kd1, kd2, medial):
    """The lateral knee point of a Knee Alignment Device (Vicon Plug-in-Gait, KAD option):
    the device's three markers sit at the ends of three mutually perpendicular arms of
    equal length ``a`` from its vertex, which rests on the lateral femoral condyle.  The
    markers are ``a sqrt(2)`` apart, their centroid lies ``a / sqrt(3)`` from the vertex
    along the normal of their plane; the normal's sign is taken so that the vertex is on
    the ``medial`` side ``(..., 3)`` of the plane (any direction towards the body's midline:
    independent of the KD1/KD2 labelling).  Returns the vertex ``(..., 3)``; the knee flexion
    axis runs from it through ``kax``.
    """
    a = (distance(kax, kd1) + distance(kax, kd2) + distance(kd1, kd2)) / (3.0 * math.sqrt(2.0))
    n = unit(torch.linalg.cross(kd2 - kd1, kax - kd1))
    n = torch.where(((n * medial).sum(-1, keepdim=True) > 0), n, -n)
    centroid = (kax + kd1 + kd2) / 3.0
    return centroid + _col(a / math.sqrt(3.0)) * n
