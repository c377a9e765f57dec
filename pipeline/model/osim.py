"""OpenSim model files (``.osim``) -> :class:`~pipeline.model.spec.Model`.

Two layouts are read (notes/FORMATS.md §5; docs/osim.md):

* **4.0** (document version >= 40000): ``<Ground>``, ``<BodySet>``, ``<JointSet>``; a
  joint's ``socket_parent_frame``/``socket_child_frame`` name a
  ``PhysicalOffsetFrame`` in the joint's own ``<frames>`` (names are local to the
  joint) or any frame path (``/bodyset/femur_r``); chains of offset frames are
  composed.
* **2.x/3.x** (20302, 20303, 30000): every ``<Body>`` embeds its parent joint with
  ``parent_body``, ``location_in_parent``/``orientation_in_parent`` (parent-side
  frame) and ``location``/``orientation`` (child-side frame).

Frame orientations are body-fixed X-Y-Z Euler angles (:meth:`Frame.from_xyz_euler`).
CoordinateCouplerConstraints of one independent coordinate are read as coupled
coordinates (:func:`_apply_couplers`); other constraints are listed in one warning.
Joints, functions, coordinates and markers are read element by element in
:mod:`.osim_elements` (a CustomJoint's SpatialTransform becomes the step sequence
``[t1, t2, t3, r1, r2, r3]``); OpenSim files are in radians and metres already,
so values are taken as they are.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.errors import ModelError, PipelineError
from ..core.xml_lines import El, XmlReader, parse_xml
from .functions import compose as compose_functions
from .osim_elements import Coupler, _check_reverse, _constraints, _coordinate, _markers, _transforms
from .spec import (
    Composed,
    Constant,
    Coordinate,
    Frame,
    Function,
    Joint,
    Linear,
    Marker,
    Model,
    Segment,
    Transform,
    check_model,
    order_joints,
    scale_function,
)

__all__ = ["load_osim", "load_marker_set", "attach_marker_set", "compose"]

log = logging.getLogger(__name__)


def compose(a: Frame, b: Frame) -> Frame:
    """``a * b``: the frame ``b`` (given in ``a``) expressed in ``a``'s outer frame."""
    if a.is_identity:
        return b
    if b.is_identity:
        return a
    ra, rb = np.array(a.rotation), np.array(b.rotation)
    t = ra @ np.array(b.translation) + np.array(a.translation)
    r = ra @ rb
    return Frame(tuple(float(v) for v in t), tuple(tuple(float(v) for v in row) for row in r))


# ----------------------------------------------------------------------- entry points
def load_osim(path: str | Path, *, marker_set: str | Path | None = None) -> Model:
    """Read an OpenSim model; ``marker_set`` attaches a separate MarkerSet XML file.

    Raises :class:`ModelError` (with file and line) for bad XML, unsupported
    joints/functions, reverse joints, unknown bodies/coordinates/frames.
    """
    p = Path(path)
    rd = XmlReader(p, ModelError)
    root = parse_xml(p, ModelError)
    if root.tag != "OpenSimDocument" or root.find("Model") is None:
        raise rd.fail(
            root,
            f"not an OpenSim model: root element <{root.tag}>",
            "expected <OpenSimDocument Version=...><Model>",
        )
    version = _version(rd, root)
    mel = root.find("Model")
    assert mel is not None  # checked above
    try:
        if version >= 40000:
            parts = _Layout40(rd, mel).read()
        elif version >= 20000:
            parts = _Layout2x(rd, mel).read()
        else:
            raise rd.fail(
                root,
                f"OpenSim document version {version} is not supported",
                "open and re-save the model with OpenSim >= 2.0",
            )
        model = _assemble(rd, mel, version, *parts)
    except ValueError as e:  # dataclass invariants (ranges, knots) not caught earlier
        raise ModelError(str(e), path=p) from None
    if marker_set is not None:
        model = attach_marker_set(model, marker_set)
    return model


def load_marker_set(path: str | Path) -> tuple[Marker, ...]:
    """Markers of an OpenSim MarkerSet file (``<body>`` or ``socket_parent_frame``).

    Only body paths (``/bodyset/X``, ``/ground``) can be resolved without a model.
    """
    p = Path(path)
    rd = XmlReader(p, ModelError)
    root = parse_xml(p, ModelError)
    ms = root if root.tag == "MarkerSet" else root.find("MarkerSet")
    if ms is None:
        raise rd.fail(root, "no <MarkerSet> in the file", "give an OpenSim MarkerSet XML file")

    def body_path(text: str, el: El) -> tuple[str, Frame]:
        parts = [s for s in text.split("/") if s not in ("", "..", ".")]
        if len(parts) == 2 and parts[0] == "bodyset":
            return parts[1], Frame()
        if len(parts) == 1:
            return parts[0], Frame()
        raise rd.fail(
            el, f"cannot resolve frame {text!r} without the model", "attach markers to bodies (/bodyset/NAME)"
        )

    return tuple(_markers(rd, ms, body_path))


def attach_marker_set(model: Model, path: str | Path) -> Model:
    """Return ``model`` with the markers of a MarkerSet file (same names replaced).

    Like OpenSim's ``Model::updateMarkerSet``: existing markers keep their place
    and take the file's definition; new ones are appended.
    """
    new = load_marker_set(path)
    seg = set(model.segment_index)
    for m in new:
        if m.segment not in seg:
            raise ModelError(
                f"marker {m.name!r} is on body {m.segment!r}, which the model {model.name!r} does not have",
                path=path,
                marker=m.name,
                fix="use a marker set made for this model",
            )
    by_name = {m.name: m for m in new}
    kept = tuple(by_name.pop(m.name, m) for m in model.markers)
    added = tuple(m for m in new if m.name in by_name)
    meta = dict(model.metadata)
    meta["marker_set"] = str(path)
    return replace(model, markers=kept + added, metadata=meta)


# ---------------------------------------------------------------------------- shared
def _version(rd: XmlReader, root: El) -> int:
    v = root.attrib.get("Version", "")
    try:
        return int(v)
    except ValueError:
        raise rd.fail(
            root, f"bad OpenSimDocument Version {v!r}", 'the root element needs Version="40000" or similar'
        ) from None


def _assemble(rd, mel, version, segments, joints, coords, markers, line_of) -> Model:
    seg_names = {s.name for s in segments}
    for j in joints:
        for s in (j.parent, j.child):
            if s not in seg_names:
                raise ModelError(
                    f"joint {j.name!r} names unknown body {s!r}",
                    path=rd.path,
                    line=line_of.get(j.name),
                    fix="define the body in <BodySet>",
                )
    for m in markers:
        if m.segment not in seg_names:
            raise ModelError(
                f"marker {m.name!r} is on unknown body {m.segment!r}",
                path=rd.path,
                line=line_of.get("marker:" + m.name),
                marker=m.name,
                fix="attach it to a body of the model",
            )
    joints, coords, coupled = _apply_couplers(rd, mel, joints, coords)
    try:
        ordered = order_joints(joints, segments[0].name, source=rd.path)
        model = Model(
            mel.attrib.get("name", Path(rd.path).stem),
            tuple(segments),
            ordered,
            tuple(coords),
            tuple(markers),
            source=rd.path,
            metadata={
                "format": "osim",
                "document_version": version,
                "warnings": tuple(rd.warnings),
                **({"coupled_coordinates": coupled} if coupled else {}),
            },
        )
        check_model(model)
    except PipelineError:
        raise
    except ValueError as e:
        raise ModelError(str(e), path=rd.path, fix="names must be unique") from None
    for w in rd.warnings:
        log.warning("%s: %s", rd.path, w)
    return model


def _apply_couplers(rd: XmlReader, mel: El, joints: list[Joint], coords: list[Coordinate]):
    """Read CoordinateCouplerConstraints of one independent coordinate as coupled coordinates.

    ``dependent = scale * f(independent)``: every step the dependent coordinate drives
    becomes ``step_function o (scale * f)`` of the independent one (chains of couplers
    compose), and the dependent leaves the coordinate list, so it is no IK unknown.
    Disabled constraints are ignored, as OpenSim does.  Couplers of several independent
    coordinates and every other constraint type are not enforced: one warning lists them.
    Returns ``(joints, coordinates, {dependent: {"independent": .., "constraint": ..}})``.
    """
    couplers, others = _constraints(rd, mel)
    names = {c.name for c in coords}

    def fail(cp: Coupler, msg: str, fix: str) -> ModelError:
        return ModelError(
            f"CoordinateCouplerConstraint {cp.name!r}: {msg}", path=rd.path, line=cp.line, fix=fix
        )

    drive: dict[str, tuple[str, Function, Coupler]] = {}
    several: list[Coupler] = []
    for cp in couplers:
        for n in (cp.dependent, *cp.independent):
            if n not in names:
                raise fail(cp, f"unknown coordinate {n!r}", "name coordinates defined by the model's joints")
        if not cp.enforced:
            log.info("%s: constraint %r is disabled in the file; ignored (as OpenSim does)", rd.path, cp.name)
            continue
        if len(cp.independent) != 1:
            several.append(cp)
            continue
        if cp.dependent == cp.independent[0]:
            raise fail(cp, f"{cp.dependent!r} depends on itself", "couple two different coordinates")
        if cp.dependent in drive:
            raise fail(
                cp,
                f"{cp.dependent!r} is already the dependent of {drive[cp.dependent][2].name!r}",
                "keep one coupler per dependent coordinate",
            )
        assert cp.function is not None  # read for one independent coordinate
        drive[cp.dependent] = (cp.independent[0], scale_function(cp.function, y=cp.scale), cp)
    for cp in several:  # a dependent we cannot drive stays free; it must not also be driven
        drive.pop(cp.dependent, None)

    resolved: dict[str, tuple[str, Function]] = {}

    def root(dep: str, seen: tuple[str, ...]) -> tuple[str, Function]:
        ind, g, cp = drive[dep]
        if ind not in drive:
            return ind, g
        if ind in seen:
            raise fail(cp, f"couplers form a cycle {' -> '.join((*seen, ind))}", "break the cycle")
        r_ind, r_g = root(ind, (*seen, ind))
        return r_ind, compose_functions(g, r_g)

    for dep in drive:
        resolved[dep] = root(dep, (dep,))
    new_joints = []
    for j in joints:
        steps = []
        for t in j.transforms:
            if t.coordinate in resolved:
                ind, g = resolved[t.coordinate]
                f = compose_functions(t.function, g)
                if t.kind == "translation" and isinstance(f, Linear) and f.is_identity:
                    # OpenSim scales the coupler of a translational dependent (Coordinate-
                    # CouplerConstraint::scale): keep the step a non-DOF so scaling agrees
                    f = Composed((Linear(), Linear()))
                t = Transform(t.kind, t.axis, f, None if isinstance(f, Constant) else ind, t.fallbacks)
            steps.append(t)
        new_joints.append(replace(j, transforms=tuple(steps)))
    items = [
        f"CoordinateCouplerConstraint {cp.name!r} (line {cp.line}) has {len(cp.independent)} independent "
        f"coordinates {list(cp.independent)}: {cp.dependent!r} is solved as a free coordinate"
        for cp in several
    ] + [f"{tag} {name!r} (line {line})" for tag, name, line in others]
    if items:
        rd.warn(
            f"{len(items)} constraint(s) not enforced -- the pipeline's kinematics is a tree, so the "
            "coordinates they would tie are solved as free coordinates: "
            + "; ".join(items)
            + (
                f" ({len(resolved)} coupler(s) of one coordinate are read as coupled coordinates)"
                if resolved
                else ""
            )
        )
    kept = [c for c in coords if c.name not in resolved]
    coupled = {
        dep: {"independent": ind, "constraint": drive[dep][2].name} for dep, (ind, _) in resolved.items()
    }
    return new_joints, kept, coupled


# ----------------------------------------------------------------------- 4.0 layout
class _Layout40:
    def __init__(self, rd: XmlReader, mel: El) -> None:
        self.rd, self.mel = rd, mel
        g = mel.find("Ground")
        self.ground = g.attrib.get("name", "ground") if g is not None else "ground"
        self.bodies: dict[str, str] = {"/" + self.ground: self.ground}  # path -> body
        self.frames: dict[str, El] = {}  # path -> PhysicalOffsetFrame

    def _register_frames(self, owner: str, container: El | None) -> None:
        for f in container.findall("PhysicalOffsetFrame") if container is not None else []:
            self.frames[f"{owner}/{f.attrib.get('name', '')}"] = f

    def resolve(self, text: str, owner: str, el: El, depth: int = 0) -> tuple[str, Frame]:
        """Body and offset (body <- frame) of a frame path relative to ``owner``."""
        parts = ([] if text.startswith("/") else owner.strip("/").split("/")) + text.split("/")
        norm: list[str] = []
        for s in parts:
            if s == "..":
                if not norm:
                    raise self.rd.fail(el, f"frame path {text!r} leaves the model")
                norm.pop()
            elif s not in ("", "."):
                norm.append(s)
        path = "/" + "/".join(norm)
        if path in self.bodies:
            return self.bodies[path], Frame()
        f = self.frames.get(path)
        if f is None or depth > 32:
            raise self.rd.fail(
                el,
                f"unknown frame {text!r} (resolved to {path})",
                "name a body (/bodyset/NAME), /ground or an offset frame",
            )
        seg, outer = self.resolve(self.rd.text(f, "socket_parent"), path, f, depth + 1)
        own = Frame.from_xyz_euler(
            self.rd.vec3(f, "translation", (0.0, 0.0, 0.0)), self.rd.vec3(f, "orientation", (0.0, 0.0, 0.0))
        )
        return seg, compose(outer, own)

    def read(self):
        rd, mel = self.rd, self.mel
        segments = [Segment(self.ground)]
        self._register_frames("", mel.find("components"))
        bodies = rd.child(mel, "BodySet").find("objects")
        for b in bodies.findall("Body") if bodies is not None else []:
            name = b.attrib.get("name", "")
            self.bodies[f"/bodyset/{name}"] = name
            self._register_frames(f"/bodyset/{name}", b.find("components"))
            segments.append(Segment(name, mass=rd.number(b, "mass", 0.0)))
        jset = rd.child(mel, "JointSet").find("objects")
        jels = jset.children if jset is not None else []
        for jel in jels:
            jpath = f"/jointset/{jel.attrib.get('name', '')}"
            self._register_frames(jpath, jel.find("frames"))
        joints, coords, line_of = [], [], {}
        for jel in jels:
            name = jel.attrib.get("name", "")
            _check_reverse(rd, jel, name)
            jpath = f"/jointset/{name}"
            parent, pf = self.resolve(rd.text(jel, "socket_parent_frame"), jpath, jel)
            child, cf = self.resolve(rd.text(jel, "socket_child_frame"), jpath, jel)
            cel = jel.find("coordinates")
            cels = cel.findall("Coordinate") if cel is not None else []
            steps = _transforms(rd, jel, name, [c.attrib.get("name", "") for c in cels])
            coords += [_coordinate(rd, c, steps) for c in cels]
            joints.append(Joint(name, parent, child, tuple(steps), pf, cf))
            line_of[name] = jel.line
        markers = []
        ms = mel.find("MarkerSet")
        if ms is not None:
            for m in _markers(
                rd, ms, lambda t, el: self.resolve(t, "/markerset/" + el.attrib.get("name", ""), el)
            ):
                markers.append(m)
            objs = ms.find("objects")
            for m in objs.children if objs is not None else []:
                line_of["marker:" + m.attrib.get("name", "")] = m.line
        return segments, joints, coords, markers, line_of


# --------------------------------------------------------------------- 2.x/3.x layout
class _Layout2x:
    def __init__(self, rd: XmlReader, mel: El) -> None:
        self.rd, self.mel = rd, mel

    def read(self):
        rd = self.rd
        bodies = rd.child(rd.child(self.mel, "BodySet"), "objects").findall("Body")
        roots = [b for b in bodies if not ((je := b.find("Joint")) is not None and je.children)]
        if len(roots) != 1:
            raise rd.fail(
                self.mel.find("BodySet"),
                f"expected exactly one body without a joint (ground), found "
                f"{[b.attrib.get('name') for b in roots]}",
                "give every body except ground a <Joint>",
            )
        ground = roots[0]
        segments = [Segment(ground.attrib.get("name", "ground"))]
        joints, coords, line_of = [], [], {}
        for b in bodies:
            if b is ground:
                continue
            child = b.attrib.get("name", "")
            segments.append(Segment(child, mass=rd.number(b, "mass", 0.0)))
            joint_el = b.find("Joint")
            assert joint_el is not None  # only the root body has no joint
            jel = joint_el.children[0]
            name = jel.attrib.get("name", "")
            _check_reverse(rd, jel, name)
            cset = jel.find("CoordinateSet")
            objs = cset.find("objects") if cset is not None else None
            cels = objs.findall("Coordinate") if objs is not None else []
            steps = _transforms(rd, jel, name, [c.attrib.get("name", "") for c in cels])
            coords += [_coordinate(rd, c, steps) for c in cels]
            zero = (0.0, 0.0, 0.0)
            pf = Frame.from_xyz_euler(
                rd.vec3(jel, "location_in_parent", zero), rd.vec3(jel, "orientation_in_parent", zero)
            )
            cf = Frame.from_xyz_euler(rd.vec3(jel, "location", zero), rd.vec3(jel, "orientation", zero))
            joints.append(Joint(name, rd.text(jel, "parent_body"), child, tuple(steps), pf, cf))
            line_of[name] = jel.line
        markers = []
        ms = self.mel.find("MarkerSet")
        if ms is not None:
            markers = list(_markers(rd, ms, lambda t, el: (t, Frame())))
            objs = ms.find("objects")
            for m in objs.children if objs is not None else []:
                line_of["marker:" + m.attrib.get("name", "")] = m.line
        return segments, joints, coords, markers, line_of
