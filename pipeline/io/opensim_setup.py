"""OpenSim tool setup files, read with the line-aware XML of :mod:`pipeline.core.xml_lines`.

Setup files (notes/FORMATS.md §5.6; OpenSim ``InverseKinematicsTool``,
``IKTaskSet``, ``IKMarkerTask``, ``IKCoordinateTask``, ``ScaleTool``):

* :func:`read_ik_setup` -> :class:`IKSetup`.  The root tag may be spelled
  ``InverseKinemtaticsTool`` (as in opensim-core's IK test).  The task set is
  inline or ``<IKTaskSet file="..."/>``.  Task ``apply`` defaults to true and
  ``weight`` to **0** (OpenSim's defaults); ``constraint_weight`` defaults to
  infinity and ``accuracy`` to 1e-5.
* :func:`read_scale_setup` -> :class:`ScaleSetup` (GenericModelMaker,
  ModelScaler with its MeasurementSet inline or ``file=``, manual ScaleSet,
  MarkerPlacer with its IKTaskSet).
* :func:`read_setup` dispatches on the root tag.

File names are resolved relative to the setup file's folder (OpenSim runs a tool
from there); empty names and ``Unassigned`` become None.  ``ScaleSetup.height`` is
converted from OpenSim's millimetres to metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import ConfigError
from ..core.xml_lines import El, XmlReader, parse_xml

__all__ = [
    "El",
    "parse_xml",
    "XmlReader",
    "IKMarkerTask",
    "IKCoordinateTask",
    "IKTaskSet",
    "IKSetup",
    "Measurement",
    "ManualScale",
    "ScaleSetup",
    "read_ik_tasks",
    "read_ik_setup",
    "read_scale_setup",
    "read_setup",
]


# --------------------------------------------------------------------- setup files
@dataclass(frozen=True)
class IKMarkerTask:
    """Weight of one marker in IK (OpenSim default weight 0, apply true)."""

    name: str
    apply: bool = True
    weight: float = 0.0


@dataclass(frozen=True)
class IKCoordinateTask:
    """A coordinate target: ``value_type`` default_value | manual_value | from_file.

    ``value`` is as written (radians or metres; used for ``manual_value``).
    """

    name: str
    apply: bool = True
    weight: float = 0.0
    value_type: str = "default_value"
    value: float = 0.0


@dataclass(frozen=True)
class IKTaskSet:
    """Marker and coordinate tasks in file order; ``source`` is the file they came from."""

    name: str
    markers: tuple[IKMarkerTask, ...] = ()
    coordinates: tuple[IKCoordinateTask, ...] = ()
    source: Path | None = None

    def marker_weights(self) -> dict[str, float]:
        """``{marker: weight}`` of the applied marker tasks (OpenSim keeps only these)."""
        return {t.name: t.weight for t in self.markers if t.apply}


@dataclass(frozen=True)
class IKSetup:
    """An InverseKinematicsTool setup; file fields are absolute paths or None."""

    name: str
    path: Path
    model_file: Path | None
    marker_file: Path | None
    tasks: IKTaskSet
    time_range: tuple[float, float] | None = None
    accuracy: float = 1e-5
    constraint_weight: float = math.inf
    coordinate_file: Path | None = None
    output_motion_file: Path | None = None
    report_errors: bool = True
    report_marker_locations: bool = False
    document_version: int | None = None


@dataclass(frozen=True)
class Measurement:
    """A ScaleTool measurement: marker pairs whose mean distance scales ``bodies``.

    ``bodies`` is ``((body, axes), ...)`` with axes such as ``"XYZ"``.
    """

    name: str
    apply: bool
    marker_pairs: tuple[tuple[str, str], ...]
    bodies: tuple[tuple[str, str], ...]


@dataclass(frozen=True)
class ManualScale:
    """A manual scale entry: ``scales (3,)`` for ``segment``."""

    segment: str
    scales: tuple[float, ...]  # x, y, z
    apply: bool = True


@dataclass(frozen=True)
class ScaleSetup:
    """A ScaleTool setup (mass kg, height **m**; None when not given); files absolute or None."""

    name: str
    path: Path
    mass: float | None
    height: float | None
    model_file: Path | None
    marker_set_file: Path | None
    scaling_order: tuple[str, ...]
    measurements: tuple[Measurement, ...]
    manual_scales: tuple[ManualScale, ...]
    scale_apply: bool
    scale_marker_file: Path | None
    scale_time_range: tuple[float, float] | None
    preserve_mass_distribution: bool
    placer_apply: bool
    placer_tasks: IKTaskSet
    placer_marker_file: Path | None
    placer_time_range: tuple[float, float] | None
    placer_coordinate_file: Path | None = None
    max_marker_movement: float = -1.0
    output_model_file: Path | None = None
    document_version: int | None = None


_IK_TAGS = ("InverseKinematicsTool", "InverseKinemtaticsTool")


class _Setup(XmlReader):
    def __init__(self, path: Path) -> None:
        super().__init__(path, ConfigError)
        self.base = path.resolve().parent

    def file(self, el: El | None, tag: str, base: Path | None = None) -> Path | None:
        t = "" if el is None else self.text(el, tag, "")
        if not t or t == "Unassigned":
            return None
        return ((base or self.base) / t).resolve()

    def time_range(self, el: El | None) -> tuple[float, float] | None:
        c = None if el is None else el.find("time_range")
        if c is None or not c.text:
            return None
        a, b = self.floats(c, 2, finite=False)
        if a > b:
            raise self.fail(c, f"time_range {a} > {b}", "give start then end")
        return a, b

    def tasks(self, el: El | None, owner: str) -> IKTaskSet:
        if el is None:
            return IKTaskSet(owner)
        source = None
        if "file" in el.attrib:
            source = (self.base / el.attrib["file"]).resolve()
            sub = _Setup(source)
            root = parse_xml(source, ConfigError)
            inner = root if root.tag == "IKTaskSet" else root.find("IKTaskSet")
            if inner is None:
                raise sub.fail(root, "no <IKTaskSet> in the task file")
            return _with_source(sub.tasks(inner, owner), source)
        objs = el.find("objects")
        markers, coords = [], []
        for t in objs.children if objs is not None else []:
            name = t.attrib.get("name", "")
            apply, weight = self.flag(t, "apply", True), self.number(t, "weight", 0.0)
            if weight < 0:
                raise self.fail(t, f"task {name!r} has a negative weight", marker=name)
            if t.tag == "IKMarkerTask":
                markers.append(IKMarkerTask(name, apply, weight))
            elif t.tag == "IKCoordinateTask":
                vt = self.text(t, "value_type", "default_value")
                if vt not in ("default_value", "manual_value", "from_file"):
                    raise self.fail(
                        t,
                        f"coordinate task {name!r}: unknown value_type {vt!r}",
                        "use default_value, manual_value or from_file",
                    )
                coords.append(IKCoordinateTask(name, apply, weight, vt, self.number(t, "value", 0.0)))
            else:
                raise self.fail(
                    t, f"unknown task <{t.tag}> in the IKTaskSet", "use IKMarkerTask or IKCoordinateTask"
                )
        return IKTaskSet(el.attrib.get("name", owner), tuple(markers), tuple(coords), source)


def _with_source(ts: IKTaskSet, source: Path) -> IKTaskSet:
    return IKTaskSet(ts.name, ts.markers, ts.coordinates, source)


def _tool(path: str | Path, tags: tuple[str, ...]) -> tuple[_Setup, El, int | None]:
    p = Path(path)
    rd = _Setup(p)
    root = parse_xml(p, ConfigError)
    tool = root if root.tag in tags else next((c for c in root.children if c.tag in tags), None)
    if tool is None:
        raise rd.fail(
            root,
            f"not a {tags[0]} setup file (root <{root.tag}>)",
            f"give a setup file whose tool element is <{tags[0]}>",
        )
    v = root.attrib.get("Version")
    return rd, tool, int(v) if v and v.isdigit() else None


def read_ik_tasks(path: str | Path) -> IKTaskSet:
    """A stand-alone IKTaskSet file (``<IKTaskSet>`` root or inside OpenSimDocument)."""
    rd, el, _ = _tool(path, ("IKTaskSet",))
    return _with_source(rd.tasks(el, Path(path).stem), Path(path).resolve())


def read_ik_setup(path: str | Path) -> IKSetup:
    """Parse an InverseKinematicsTool setup (see the module docstring)."""
    rd, t, version = _tool(path, _IK_TAGS)
    cw = t.find("constraint_weight")
    inputs = rd.file(t, "input_directory")
    return IKSetup(
        name=t.attrib.get("name", ""),
        path=Path(path).resolve(),
        model_file=rd.file(t, "model_file", inputs),
        marker_file=rd.file(t, "marker_file", inputs),
        tasks=rd.tasks(t.find("IKTaskSet"), t.attrib.get("name", "")),
        time_range=rd.time_range(t),
        accuracy=rd.number(t, "accuracy", 1e-5),
        constraint_weight=math.inf if cw is None else rd.floats(cw, 1, finite=False)[0],
        coordinate_file=rd.file(t, "coordinate_file", inputs),
        output_motion_file=rd.file(t, "output_motion_file", rd.file(t, "results_directory")),
        report_errors=rd.flag(t, "report_errors", True),
        report_marker_locations=rd.flag(t, "report_marker_locations", False),
        document_version=version,
    )


def _objects(el: El | None, tag: str) -> list[El]:
    """The ``tag`` children of ``el``'s ``<objects>`` (none when either is missing)."""
    objs = None if el is None else el.find("objects")
    return [] if objs is None else objs.findall(tag)


def _measurements(rd: _Setup, el: El | None) -> tuple[Measurement, ...]:
    if el is None:
        return ()
    if "file" in el.attrib:
        src = (rd.base / el.attrib["file"]).resolve()
        sub, root = _Setup(src), parse_xml(src, ConfigError)
        inner = root if root.tag == "MeasurementSet" else root.find("MeasurementSet")
        if inner is None:
            raise sub.fail(root, "no <MeasurementSet> in the file")
        return _measurements(sub, inner)
    out = []
    objs = el.find("objects")
    for m in objs.findall("Measurement") if objs is not None else []:
        pairs, bodies = [], []
        for mp in _objects(m.find("MarkerPairSet"), "MarkerPair"):
            names = rd.text(mp, "markers").split()
            if len(names) != 2:
                raise rd.fail(
                    mp, f"measurement {m.attrib.get('name')!r}: a marker pair needs 2 names, found {names}"
                )
            pairs.append((names[0], names[1]))
        for b in _objects(m.find("BodyScaleSet"), "BodyScale"):
            bodies.append((b.attrib.get("name", ""), "".join(rd.text(b, "axes", "X Y Z").split())))
        out.append(
            Measurement(m.attrib.get("name", ""), rd.flag(m, "apply", True), tuple(pairs), tuple(bodies))
        )
    return tuple(out)


def read_scale_setup(path: str | Path) -> ScaleSetup:
    """Parse a ScaleTool setup (see the module docstring)."""
    rd, t, version = _tool(path, ("ScaleTool",))
    gm, ms, mp = t.find("GenericModelMaker"), t.find("ModelScaler"), t.find("MarkerPlacer")
    manual = []
    for s in _objects(None if ms is None else ms.find("ScaleSet"), "Scale"):
        manual.append(
            ManualScale(
                rd.text(s, "segment"), rd.vec3(s, "scales", (1.0, 1.0, 1.0)), rd.flag(s, "apply", True)
            )
        )
    # OpenSim's defaults are -1 = "not given"; height is in mm (informational only)
    mass, height = rd.number(t, "mass", -1.0), rd.number(t, "height", -1.0)
    if not (mass > 0 or mass == -1.0):
        raise rd.fail(t.find("mass"), f"mass must be > 0 kg, not {mass}")
    return ScaleSetup(
        name=t.attrib.get("name", ""),
        path=Path(path).resolve(),
        mass=None if mass == -1.0 else mass,
        height=None if height <= 0 else height / 1000.0,
        model_file=rd.file(gm, "model_file"),
        marker_set_file=rd.file(gm, "marker_set_file"),
        scaling_order=tuple(rd.text(ms, "scaling_order", "").split()) if ms is not None else (),
        measurements=_measurements(rd, None if ms is None else ms.find("MeasurementSet")),
        manual_scales=tuple(manual),
        scale_apply=ms is not None and rd.flag(ms, "apply", True),
        scale_marker_file=rd.file(ms, "marker_file"),
        scale_time_range=rd.time_range(ms),
        preserve_mass_distribution=ms is not None and rd.flag(ms, "preserve_mass_distribution", False),
        placer_apply=mp is not None and rd.flag(mp, "apply", True),
        placer_tasks=rd.tasks(None if mp is None else mp.find("IKTaskSet"), "MarkerPlacer"),
        placer_marker_file=rd.file(mp, "marker_file"),
        placer_time_range=rd.time_range(mp),
        placer_coordinate_file=rd.file(mp, "coordinate_file"),
        max_marker_movement=-1.0 if mp is None else rd.number(mp, "max_marker_movement", -1.0),
        output_model_file=rd.file(mp, "output_model_file"),
        document_version=version,
    )


def read_setup(path: str | Path) -> IKSetup | ScaleSetup:
    """Read an IK or Scale setup file, whichever it is."""
    p = Path(path)
    root = parse_xml(p, ConfigError)
    tags = {root.tag, *(c.tag for c in root.children)}
    if tags & set(_IK_TAGS):
        return read_ik_setup(p)
    if "ScaleTool" in tags:
        return read_scale_setup(p)
    raise ConfigError(
        f"not an InverseKinematicsTool or ScaleTool setup (root <{root.tag}>)",
        path=p,
        line=root.line,
        fix="give an OpenSim IK or Scale setup file",
    )
