"""The built-in Mocap Models, generated from one Python description (docs/model.md).

``python -m pipeline.model.builtin --out configs/models`` writes ``full_body``,
``full_body_3d``, ``right_arm`` and ``left_arm`` (.toml) deterministically.  The
right side is authored in one reference pose in :mod:`.builtin_geometry` (design
numbers, body parts); the left side is the mirror image
(:func:`_mirror`), and ``reference_size`` is what :func:`reference_sizes` measures.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Sequence
from pathlib import Path
from typing import overload

import numpy as np
import torch

from .builtin_geometry import _MIRROR, _arm, _leg, _Parts, _pelvis, _r9, _trunk
from .kinematics import fk
from .loaders import MODELS_DIR
from .spec import (
    Coordinate,
    Frame,
    Joint,
    Marker,
    Model,
    ScaleGroup,
    Segment,
    Transform,
    check_model,
    order_joints,
)
from .toml_writer import write_toml_model

__all__ = ["build_models", "full_body", "arm_model", "reference_sizes", "write_models", "main"]


# ------------------------------------------------------------------------ mirroring
@overload
def _left(name: str) -> str: ...
@overload
def _left(name: None) -> None: ...
@overload
def _left(name: str | None) -> str | None: ...
def _left(name: str | None) -> str | None:
    """Right-side name -> left-side name (``femur_r``, ``R.Knee``, ``RTHI``, ``R_THIGH``, ...)."""
    if name is None or name.endswith("_r"):
        return name and name[:-2] + "_l"
    for a, b in (("R.", "L."), ("R_", "L_"), ("right_", "left_")):
        if name.startswith(a):
            return b + name[len(a) :]
    return "L" + name[1:] if re.match(r"R[A-Z0-9]", name) else name


def _mirror_frame(f: Frame) -> Frame:
    R = _MIRROR @ np.asarray(f.rotation) @ _MIRROR
    return Frame(_r9(_MIRROR @ f.translation), tuple(map(tuple, R + 0.0)))


def _mirror_step(t: Transform) -> Transform:
    ax = (-t.axis[0], -t.axis[1], t.axis[2]) if t.kind == "rotation" else (t.axis[0], t.axis[1], -t.axis[2])
    return Transform(t.kind, _r9(ax), t.function, _left(t.coordinate), tuple(map(_left, t.fallbacks)))


def _mirror(p: _Parts) -> _Parts:
    """The left-side copy of right-side parts (names, components, requires, geometry)."""
    q = _Parts()
    q.segments = [
        Segment(_left(s.name), _left(s.scale_group), _left(s.component), s.mass) for s in p.segments
    ]
    q.joints = [
        Joint(
            _left(j.name),
            _left(j.parent),
            _left(j.child),
            tuple(_mirror_step(t) for t in j.transforms),
            _mirror_frame(j.parent_frame),
            _mirror_frame(j.child_frame),
        )
        for j in p.joints
    ]

    def req(e: str | None) -> str | None:
        return None if e is None else re.sub(r"\w+", lambda m: _left(m[0]), e)

    q.coords = [
        Coordinate(
            _left(c.name),
            c.kind,
            c.default,
            c.range,
            c.clamped,
            c.locked,
            _left(c.component),
            req(c.requires),
        )
        for c in p.coords
    ]
    q.markers = [
        Marker(
            _left(m.name),
            _left(m.segment),
            _r9(_MIRROR @ m.offset),
            m.weight,
            m.fixed,
            _left(m.keyword),
            _left(m.component),
        )
        for m in p.markers
    ]
    return q


# ------------------------------------------------------------------ measurement
def reference_sizes(model: Model) -> dict[str, tuple[float, float, float]]:
    """What the scaling stage measures on ``model`` at its default pose, per scale group.

    Definitions: docs/model.md "Scale groups".  Hip and shoulder JCs are the femur /
    humerus origins (equal to the spec's marker rules by construction, as tested).
    """
    q = torch.tensor([[c.default for c in model.coordinates]], dtype=torch.float64)
    res = fk(model, q)
    assert res.positions is not None  # fk returns segment poses by default
    mk = {m.name: res.markers[0, i].numpy() for i, m in enumerate(model.markers)}
    seg = {s.name: res.positions[0, i].numpy() for i, s in enumerate(model.segments)}
    mid = lambda a, b: (mk[a] + mk[b]) / 2  # noqa: E731
    dist = lambda a, b: float(np.linalg.norm(a - b))  # noqa: E731
    out: dict[str, tuple[float, float, float]] = {}
    if "R.ASIS" in mk:
        m = mid("R.ASIS", "L.ASIS")
        out["PELVIS"] = (
            dist(mk["V.Sacral"], m),
            dist(m, (seg["femur_r"] + seg["femur_l"]) / 2),
            dist(mk["R.ASIS"], mk["L.ASIS"]),
        )
        if "R.Shoulder" in mk:
            w = dist(mk["R.Shoulder"], mk["L.Shoulder"])
            out["TORSO"] = (w, dist(mid("R.Shoulder", "L.Shoulder"), m), w)
    if "Head.Front" in mk:
        out["HEAD"] = (dist(mk["Head.Front"], mk["Head.Rear"]),) * 3
    for S in "RL":
        s = S.lower()
        if f"{S}.Knee" in mk:
            knee, ankle = mid(f"{S}.Knee", f"{S}.Knee.Medial"), mid(f"{S}.Ankle", f"{S}.Ankle.Medial")
            out[f"{S}_THIGH"] = (dist(seg[f"femur_{s}"], knee),) * 3
            out[f"{S}_SHANK"] = (dist(knee, ankle),) * 3
            out[f"{S}_FOOT"] = (dist(mk[f"{S}.Heel"], mk[f"{S}.Toe"]),) * 3
        if f"{S}.Elbow" in mk:
            elbow, wrist = mid(f"{S}.Elbow", f"{S}.Elbow.Medial"), mid(f"{S}.Radius", f"{S}.Ulna")
            out[f"{S}_UPPER_ARM"] = (dist(seg[f"humerus_{s}"], elbow),) * 3
            out[f"{S}_LOWER_ARM"] = (dist(elbow, wrist),) * 3
            out[f"{S}_HAND"] = (dist(wrist, mk[f"{S}.Finger3.M3"]),) * 3
    return out


# ------------------------------------------------------------------ assembly
GENERATOR = "python -m pipeline.model.builtin --out configs/models"
POSE = (
    "default pose: standing, pelvis level (ASIS and sacral markers in one horizontal plane), "
    "legs vertical, arms abducted 90 deg with the thumbs forward (forearm pronated 90 deg "
    "from the anatomical position), fingers straight"
)


def _assemble(name: str, description: str, parts: _Parts) -> Model:
    groups = list(dict.fromkeys(s.scale_group for s in parts.segments if s.scale_group))
    model = Model(
        name,
        (Segment("ground"), *parts.segments),
        order_joints(parts.joints, "ground"),
        tuple(parts.coords),
        tuple(parts.markers),
        tuple(ScaleGroup(g, (1.0, 1.0, 1.0)) for g in groups),
        metadata={"description": description, "generator": GENERATOR, "static_pose": POSE},
    )
    sizes = reference_sizes(model)
    model = Model(
        model.name,
        model.segments,
        model.joints,
        model.coordinates,
        model.markers,
        tuple(ScaleGroup(g, _r9(sizes[g])) for g in groups),
        metadata=model.metadata,
    )
    check_model(model)
    return model


def full_body(name: str = "full_body", description: str | None = None) -> Model:
    """The full-body model (SIMM ``mocap.jnt`` counterpart)."""
    b = _Parts()
    _pelvis(b)
    leg = _Parts(b)
    _leg(leg)
    b.extend(leg)
    b.extend(_mirror(leg))
    _trunk(b)
    arm = _Parts(b)
    _arm(arm, "thorax", "upper_body", free=False)
    b.extend(arm)
    b.extend(_mirror(arm))
    return _assemble(
        name,
        description
        or (
            "Full-body Mocap Model (counterpart of SIMM's mocap.jnt): 6-DOF pelvis, legs with rolling "
            "and screw-home knees, two-joint lumbar spine and neck, arms, five-finger hands whose "
            "joints are locked unless their markers are present. Average adult male (de Leva 1996), "
            "authored for mocap-pipeline; sources and conventions in docs/model.md."
        ),
        b,
    )


def arm_model(side: str = "right") -> Model:
    """A one-arm model (SIMM ``rightArm.jnt`` / ``leftArm.jnt``): floating clavicle, arm, hand."""
    b = _Parts()
    _arm(b, "ground", "right_arm", free=True)
    if side == "left":
        b = _mirror(b)
    elif side != "right":
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")
    section = "3.4" if side == "right" else "3.5"
    return _assemble(
        f"{side}_arm",
        (
            f"{side.capitalize()}-arm Mocap Model (counterpart of SIMM's {side}Arm.jnt, spec {section}): "
            "one arm without torso or pelvis markers - a 6-DOF floating clavicle carrying the shoulder "
            "marker, then shoulder, elbow, forearm, wrist and the five-finger hand, with the geometry "
            "of full_body; sources and conventions in docs/model.md."
        ),
        b,
    )


def build_models() -> dict[str, Model]:
    """All built-in models by file stem."""
    return {
        "full_body": full_body(),
        "full_body_3d": full_body(
            "full_body_3d",
            (
                "Counterpart of SIMM's mocap3D.jnt: the same kinematics, segments and markers as "
                "full_body. SIMM's mocap3D.jnt differs from mocap.jnt only by 3-D muscle surfaces "
                "(18 lower-extremity muscles), which mocap-pipeline does not model."
            ),
        ),
        "right_arm": arm_model("right"),
        "left_arm": arm_model("left"),
    }


def write_models(out: str | Path) -> list[Path]:
    """Write every built-in model as ``<out>/<name>.toml`` (angles in degrees)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [write_toml_model(m, out / f"{stem}.toml") for stem, m in build_models().items()]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.model.builtin", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(MODELS_DIR), help="output folder (default: configs/models)")
    args = ap.parse_args(argv)
    for p in write_models(args.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
