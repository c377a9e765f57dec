"""``StaticOptions``: the settings of the static stage (run-config section ``[static]``).

Lengths are metres, fractions are fractions (0.5 = 50 %).  Each field is declared
once, with its default, bounds and help (:mod:`pipeline.core.config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from ..core.config import Options, setting

__all__ = ["StaticOptions", "HIP_METHODS", "HipMethod", "LIMB_METHODS", "LimbMethod"]

HipMethod = Literal["bell", "davis", "harrington"]
HIP_METHODS: tuple[str, ...] = get_args(HipMethod)
#: knee / ankle method families: the spec's rules (SIMM) or Vicon Plug-in-Gait's chords
LimbMethod = Literal["simm", "pig"]
LIMB_METHODS: tuple[str, ...] = get_args(LimbMethod)


@dataclass(frozen=True)
class StaticOptions(
    Options,
    section="static",
    doc="Static trial: components, joint centres, scale factors, static fit, marker offsets",
):
    """Settings of :func:`pipeline.static.process_static` (the ``[static]`` keys)."""

    hip_method: HipMethod = setting(
        "bell",
        'hip joint centre: "bell" (spec 5.1, Bell et al. 1990; percentages from personal data), '
        '"davis" (Davis et al. 1991 as in Plug-in-Gait; needs leg_length, else Bell with a warning), '
        '"harrington" (Harrington et al. 2007, pelvis width and depth)',
    )
    knee_method: LimbMethod = setting(
        "simm",
        'knee joint centre: "simm" (spec 5.2: medial marker > personal diameter > 10 % rule) or "pig" '
        "(Vicon Plug-in-Gait: KAD or thigh-wand chord with the knee width and the marker radius; "
        'docs/algorithms.md); "pig" falls back to "simm" when its markers or width are missing, warned',
    )
    ankle_method: LimbMethod = setting(
        "simm",
        'ankle joint centre: "simm" (spec 5.3) or "pig" (Plug-in-Gait: medial malleolus, KAD plane '
        'with the tibial torsion, or tibia-wand chord, with the ankle width); "pig" falls back to '
        '"simm", warned',
    )
    min_present_fraction: float = setting(
        0.5,
        "a marker is present in the static trial when valid in at least this fraction of the usable frames",
        gt=0.0,
        le=1.0,
    )
    marker_radius: float = setting(
        0.007,
        "marker radius (m): Davis hip (added to the ASIS-trochanter distance) and Plug-in-Gait knee/ankle "
        "(added to half the joint width); a subject's MarkerDiameter (VSK, C3D PROCESSING, "
        "personal.dat) wins",
        ge=0.0,
    )
    critical_offsets: Literal["model", "measured"] = setting(
        "model",
        'critical markers keep the scaled model offsets ("model", SIMM) or get measured ones '
        '("measured", from the fitted static pose)',
    )
    on_error: Literal["exclude", "raise"] = setting(
        "exclude",
        'a subject whose static cannot be processed: "exclude" it (error kept on the result) or "raise"',
    )
    max_iterations: int = setting(100, "Levenberg-Marquardt iterations of the static fit", ge=1)
    pose_prior: float = setting(
        1e-5,
        "static fit: weight per rad^2 pulling the rotations below the root towards the default pose (0 = none)",
        ge=0.0,
    )
    max_spread: float = setting(
        0.01, "warn when a joint centre moves more than this over the static frames (m RMS)", gt=0.0
    )
    max_fit_rms: float = setting(0.02, "warn when the static fit's marker RMS exceeds this (m)", gt=0.0)
    attach_markers: bool = setting(
        True,
        "attach the static's markers the model does not know (clusters, a lab's own markers) to a "
        "segment and use them in IK (a departure from SIMM, docs/algorithms.md)",
    )
    attached_weight: float = setting(
        1.0,
        "IK weight of an attached marker, relative to the mean weight of its segment's model markers",
        ge=0.0,
    )
    attach_max_distance: float = setting(
        0.25,
        "a marker farther than this (m) from every segment's bone at the fitted static pose is not attached",
        gt=0.0,
    )
    attach_max_rigidity: float = setting(
        0.01,
        "a marker whose distances to a segment's markers spread more than this (m, robust SD over the "
        "motion trials) moves against that segment",
        gt=0.0,
    )
