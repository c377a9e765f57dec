"""Token reading of SIMM joint files: the raw records of :mod:`.jnt`.

After the acpp emulation (:mod:`.jnt_preprocess`) the file is read token by
token like SIMM's ``read_model_file`` (notes/SIMM_JNT.md §2): segments
(markers, ``gait_scale``, ``mass``), joints, gencoords and function blocks are
kept; display objects (materials, views, world/motion/constraint objects,
wrap/contact/deform blocks, poses) are skipped.  Only the grammar is checked
here; names (forward references) are resolved when :mod:`.jnt` builds the
model.  Every error names the original file line.

Internal to :mod:`pipeline.model.jnt`, which builds the model from these records.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from ..core.errors import ModelError
from .jnt_preprocess import TokenCursor

_ROUNDOFF = 2e-13  # SIMM's ROUNDOFF_ERROR (EQUAL_WITHIN_ERROR)
_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_FLOAT = re.compile(_NUM + r"\Z")
_POINT = re.compile(r"\s*\(\s*(" + _NUM + r")\s*,?\s*(" + _NUM + r")\s*\)")
_REFEQ = re.compile(r"\s*f(\d+)\s*\(\s*([^\s()]+)\s*\)\Z")
_FUNCTION_TAGS = {
    "beginfunction": ("spline", "endfunction"),
    "beginnaturalcubicspline": ("spline", "endnaturalcubicspline"),
    "beginlinearfunction": ("linear", "endlinearfunction"),
    "beginstepfunction": ("step", "endstepfunction"),
    "begingcvspline": ("gcv", "endgcvspline"),
}
_SKIP_BLOCKS = {
    "beginworldobject": ("endworldobject",),
    "beginmotionobject": ("endmotionobject",),
    "begincontact": ("endcontact",),
    "beginwrapobject": ("endwrapobject",),
    "begindeformity": ("enddeformity",),
    "beginmaterial": ("endmaterial",),
    "beginconstraintobject": ("endconstraintobject",),
    "beginview": ("endview", "endcamera"),
    "begincamera": ("endview", "endcamera"),
    "beginpose": ("endpose",),
}
_SKIP_LINE = {
    "read_script_file",
    "write_script_file",
    "crosshair_visibility",
    "muscle_point_visibility",
    "shadow_visibility",
}
# top-level keyword -> (metadata key, reader): "w" word, "n" number, "i" int, "l" rest of line,
# "b" yes/no, "2"/"3" that many numbers, "" nothing
_TOP = {
    "name": ("name", "l"),
    "bone_path": ("bone_path", "l"),
    "muscle_file": ("muscle_file", "l"),
    "motion_file": (None, "l"),
    "force_units": ("force_units", "w"),
    "length_units": ("length_units", "w"),
    "translation_units": ("length_units", "w"),
    "HTR_translation_units": (None, "w"),
    "MV_gear": ("motion_speed", "n"),
    "motion_speed": ("motion_speed", "n"),
    "solver_accuracy": ("solver.accuracy", "n"),
    "solver_max_iterations": ("solver.max_iterations", "i"),
    "solver_method": ("solver.method", "w"),
    "solver_joint_limits": ("solver.joint_limits", "b"),
    "solver_orient_body": ("solver.orient_body", "b"),
    "solver_fg_contact": ("solver.fg_contact", "b"),
    "gravity": ("gravity", "w"),
    "window_position": (None, "2"),
    "window_size": (None, "2"),
    "background_color": (None, "3"),
    "rotation_axes_color": (None, "3"),
    "segment_axes_color": (None, "3"),
    "vertex_label_color": (None, "3"),
    "crosshairs_color": (None, "3"),
    "marker_visibility": ("marker_visibility", "w"),
    "marker_radius": ("marker_radius", "n"),
    "masscenter_visibility": (None, "w"),
    "inertia_visibility": (None, "w"),
    "inverse_kinematics_solver": (None, "w"),
    "IK_solver": (None, "w"),
    "constraint_tolerance": (None, "n"),
    "loop_tolerance": (None, "n"),
    "loop_weight": (None, "n"),
    "no_trackball": (None, ""),
}
_GRAVITY = {
    "x",
    "X",
    "+x",
    "+X",
    "-x",
    "-X",
    "y",
    "Y",
    "+y",
    "+Y",
    "-y",
    "-Y",
    "z",
    "Z",
    "+z",
    "+Z",
    "-z",
    "-Z",
    "none",
    "zero",
}
_YES, _NO = {"yes", "YES", "on", "true", "TRUE"}, {"no", "NO", "off", "false", "FALSE"}
# segment keyword -> reader spec: "n"*k numbers, "w" words, "l" rest of line, "" nothing
_SEG_SKIP = {
    "shadow": "wn",
    "shadowcolor": "nnn",
    "scale": "nnn",
    "masscenter": "nnn",
    "lengthstart": "nnn",
    "lengthend": "nnn",
    "htr_o": "nnn",
    "htr_x": "nnn",
    "htr_y": "nnn",
    "material": "w",
    "drawmode": "w",
    "show_masscenter": "w",
    "show_inertia": "w",
    "mocap_scale_to_segment": "w",
    "pts_file": "w",
    "inertia": "n" * 9,
    "axes": "n",
    "axes_length": "n",
    "show_axes": "",
    "bone": "wl",
    "mocap_adjustment_xform": "nnnn",
}
_GC_SKIP = {
    "tolerance": "n",
    "keys": "l",
    "active": "w",
    "visible": "w",
    "mocap_value": "ww",
    "mocap_adjust": "n",
    "pd_stiffness": "n",
    "PD_stiffness": "n",
}
_DOFS = ("r1", "r2", "r3", "tx", "ty", "tz")  # SIMM's dof array order


@dataclass
class _Fn:
    kind: str
    x: tuple[float, ...]
    y: tuple[float, ...]
    line: int


@dataclass
class _Dof:
    line: int
    value: float = 0.0
    fnum: int | None = None
    gencoord: str | None = None


@dataclass
class _Jnt:
    name: str
    line: int
    parent: str | None = None
    child: str | None = None
    order: tuple[str, ...] = ("t", "r1", "r2", "r3")
    axes: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    dofs: dict[str, _Dof] = field(default_factory=dict)


@dataclass
class _Gc:
    name: str
    line: int
    range: tuple[float, float] | None = None
    default: float | None = None
    clamped: bool = True
    locked: bool = False


@dataclass
class _Seg:
    name: str
    line: int
    markers: list[tuple[str, tuple[float, float, float], float, bool, int]] = field(default_factory=list)
    gait: tuple[str, tuple[float, float, float], int] | None = None
    mass: float | None = None


class _Parser:
    """One pass over the token stream, filling the raw records below."""

    def __init__(self, cursor: TokenCursor, path: str) -> None:
        self.c, self.path = cursor, path
        self.segments: dict[str, _Seg] = {}
        self.joints: dict[str, _Jnt] = {}
        self.gencoords: dict[str, _Gc] = {}
        self.functions: dict[int, _Fn] = {}
        self.restraints: list[tuple[int, int]] = []  # (function number, line)
        self.meta: dict[str, object] = {}
        self.warnings: list[str] = []

    def fail(self, msg: str, fix: str | None = None, line: int | None = None) -> ModelError:
        return ModelError(msg, path=self.path, line=self.c.line if line is None else line, fix=fix)

    def word(self, what: str) -> str:
        start = self.c.line
        tok = self.c.word()
        if tok is None:
            raise self.fail(f"file ends while reading {what}", line=start)
        return tok

    def num(self, what: str) -> float:
        tok = self.word(what)
        if not _FLOAT.match(tok):
            raise self.fail(f"bad number {tok!r} for {what}", "write a plain decimal number")
        return float(tok)

    def yes_no(self, what: str) -> bool:
        tok = self.word(what)
        if tok not in _YES | _NO:
            raise self.fail(f"{what} must be yes or no, not {tok!r}")
        return tok in _YES

    def read(self, spec: str, what: str) -> list:
        out: list = []
        for ch in spec:
            out.append(
                self.num(what)
                if ch == "n"
                else self.word(what)
                if ch == "w"
                else self.c.rest_of_line().strip()
            )
        return out

    def skip_to(self, ends: tuple[str, ...], what: str) -> None:
        start = self.c.line
        while (tok := self.c.word()) not in ends:
            if tok is None:
                raise self.fail(f"{what} starting here has no {ends[0]}", line=start)

    # --------------------------------------------------------------- top level
    def parse(self) -> None:
        while (tok := self.c.word()) is not None:
            if tok.startswith("#") or tok in _SKIP_LINE:
                self.c.rest_of_line()
            elif tok in _SKIP_BLOCKS:
                self.skip_to(_SKIP_BLOCKS[tok], tok)
            elif tok == "beginsegment":
                self.segment()
            elif tok == "beginjoint":
                self.joint()
            elif tok == "begingencoord":
                self.gencoord()
            elif tok in _FUNCTION_TAGS:
                self.function(*_FUNCTION_TAGS[tok], tok)
            elif tok in _TOP:
                self.top_keyword(tok)
            else:
                raise self.fail(
                    f"unknown keyword {tok!r} at the top level",
                    "check the spelling, or a missing end... of the block above",
                )

    def top_keyword(self, tok: str) -> None:
        key, spec = _TOP[tok]
        line = self.c.line
        if spec == "i":
            value: object = self.num(tok)
            if value != int(value):  # type: ignore[call-overload]
                raise self.fail(f"{tok} must be an integer")
            value = int(value)  # type: ignore[call-overload]
        elif spec == "b":
            value = self.yes_no(tok)
        elif spec in ("2", "3"):
            value = self.read("n" * int(spec), tok)
        else:
            value = self.read(spec, tok)[0] if spec else None
        if tok == "solver_method" and value not in ("LM", "lm", "GN", "gn"):
            raise self.fail(f"solver_method must be LM or GN, not {value!r}", line=line)
        if tok == "gravity" and value not in _GRAVITY:
            raise self.fail(f"bad gravity axis {value!r}", "use X, -X, Y, -Y, Z, -Z, zero or none")
        if key and key.startswith("solver."):
            self.meta.setdefault("solver", {})[key[7:]] = value  # type: ignore[index]
        elif key:
            self.meta[key] = value

    # ------------------------------------------------------------------ blocks
    def new(self, table: dict, what: str):
        name = self.word(f"the {what} name")
        if name in table:
            raise self.fail(
                f"{what} {name!r} is defined twice (first at line {table[name].line})",
                f"rename or remove one {what}",
            )
        return name, self.c.line

    def segment(self) -> None:
        seg = _Seg(*self.new(self.segments, "segment"))
        self.segments[seg.name] = seg
        while (tok := self.word(f"segment {seg.name!r} (no endsegment)")) != "endsegment":
            if tok in _SEG_SKIP:
                self.read(_SEG_SKIP[tok], f"{tok} in segment {seg.name!r}")
            elif tok in ("beginfiles", "begingroups"):
                self.skip_to(("endfiles" if tok == "beginfiles" else "endgroups",), tok)
            elif tok == "marker":
                self.marker(seg)
            elif tok == "mass":
                seg.mass = self.num(f"mass of segment {seg.name!r}")
            elif tok == "gait_scale":
                ref, line = self.word("gait_scale"), self.c.line
                size = tuple(self.read("nnn", f"gait_scale of segment {seg.name!r}"))
                if min(size) <= 0:
                    raise self.fail(f"gait_scale {ref} sizes must be > 0, got {size}")
                seg.gait = (ref, size, line)
            elif tok == "force_matte":
                self.word("force_matte name")
                self.c.until_tab()
                self.c.rest_of_line()
            elif tok == "mocap_segment":
                _, method = self.read("ww", "mocap_segment")
                if method == "scale_chain":
                    self.read("ww", "mocap_segment scale_chain")
            elif tok in ("begindeform", "deform"):
                raise self.fail(
                    f"deform blocks (segment {seg.name!r}) are not supported",
                    "remove the deformation from the model",
                )
            else:
                raise self.fail(
                    f"unknown keyword {tok!r} in segment {seg.name!r}",
                    "check the spelling or a missing endsegment",
                )

    def marker(self, seg: _Seg) -> None:
        line = self.c.line
        name = self.c.until_tab()
        if name is None or not name.strip():
            raise self.fail(
                f"marker on segment {seg.name!r} needs a name followed by a TAB",
                "write: marker NAME<TAB>x y z weight [fixed]",
            )
        name, fields = name.strip(), self.c.rest_of_line().split()
        nums = []
        for tok in fields[:4]:
            if not _FLOAT.match(tok):
                raise self.fail(f"marker {name!r}: bad number {tok!r}", line=line)
            nums.append(float(tok))
        if len(nums) < 4:
            raise self.fail(
                f"marker {name!r} needs x y z and a weight, got {fields}",
                line=line,
                fix="SIMM requires a weight (e.g. 1.0) after the offset",
            )
        flags = fields[4:]
        bad = [
            f
            for f in flags
            if f not in ("fixed", "FIXED", "visible", "VISIBLE", "invisible", "INVISIBLE", "hidden", "HIDDEN")
        ]
        if bad or len(flags) > 2:
            raise self.fail(
                f"marker {name!r}: unexpected {flags}",
                line=line,
                fix="after the weight only 'fixed' and visible/hidden are allowed",
            )
        seg.markers.append(
            (
                name,
                tuple(nums[:3]),
                nums[3],  # type: ignore[arg-type]
                any(f in ("fixed", "FIXED") for f in flags),
                line,
            )
        )

    def joint(self) -> None:
        jnt = _Jnt(*self.new(self.joints, "joint"))
        self.joints[jnt.name] = jnt
        while (tok := self.word(f"joint {jnt.name!r} (no endjoint)")) != "endjoint":
            where = f"{tok} of joint {jnt.name!r}"
            if tok == "segments":
                jnt.parent, jnt.child = self.read("ww", where)
            elif tok == "order":
                order = tuple(self.read("wwww", where))
                if sorted(order) != ["r1", "r2", "r3", "t"]:
                    raise self.fail(
                        f"joint {jnt.name!r}: order must be a permutation of "
                        f"t r1 r2 r3, got {' '.join(order)}"
                    )
                jnt.order = order
            elif tok in ("axis1", "axis2", "axis3"):
                v = self.read("nnn", where)
                n = math.sqrt(sum(a * a for a in v))
                if n <= _ROUNDOFF:
                    raise self.fail(f"joint {jnt.name!r}: {tok} has zero length")
                jnt.axes[int(tok[-1])] = (v[0] / n, v[1] / n, v[2] / n)
            elif tok in _DOFS:
                jnt.dofs[tok] = self.refeq(where)
            elif tok == "pretransform":
                m = self.read("n" * 16, where)
                if m != [float(i % 5 == 0) for i in range(16)]:
                    raise self.fail(f"joint {jnt.name!r}: a non-identity pretransform is not supported")
            elif tok == "show":
                self.read("wn", where)
            elif tok in ("type", "mocap_segment"):
                self.word(where)
            elif tok != "loopjoint":
                raise self.fail(
                    f"unknown keyword {tok!r} in joint {jnt.name!r}",
                    "check the spelling or a missing endjoint",
                )
        missing = [d for d in ("tx", "ty", "tz", "r1", "r2", "r3") if d not in jnt.dofs]
        if missing or jnt.parent is None:
            raise self.fail(
                f"joint {jnt.name!r} is incomplete: missing "
                f"{' '.join(missing + ([] if jnt.parent else ['segments']))}",
                "SIMM needs segments and all six of tx ty tz r1 r2 r3",
                jnt.line,
            )

    def refeq(self, where: str) -> _Dof:
        kind, line = self.word(where), self.c.line
        if kind == "constant":
            return _Dof(line, value=self.num(where))
        if kind == "function":
            text = self.c.until(")")
            m = _REFEQ.match(text or "")
            if not m:
                raise self.fail(f"{where}: expected 'function fN(gencoord)', got {text!r}", line=line)
            return _Dof(line, fnum=int(m.group(1)), gencoord=m.group(2))
        raise self.fail(f"{where}: expected 'constant' or 'function', got {kind!r}")

    def gencoord(self) -> None:
        gc = _Gc(*self.new(self.gencoords, "gencoord"))
        self.gencoords[gc.name] = gc
        while (tok := self.word(f"gencoord {gc.name!r} (no endgencoord)")) != "endgencoord":
            where = f"{tok} of gencoord {gc.name!r}"
            if tok == "range":
                a, b = self.read("nn", where)
                gc.range = (min(a, b), max(a, b))
            elif tok == "default_value":
                gc.default = self.num(where)
            elif tok == "clamped":
                gc.clamped = self.yes_no(where)
            elif tok == "unclamped":
                gc.clamped = False
            elif tok == "locked":
                gc.locked = self.yes_no(where)
            elif tok in ("restraint", "minrestraint", "maxrestraint"):
                ref = self.word(where)
                if not re.fullmatch(r"f\d+", ref):
                    raise self.fail(f"{where}: expected a function name fN, got {ref!r}")
                self.restraints.append((int(ref[1:]), self.c.line))
            elif tok == "begingroups":
                self.skip_to(("endgroups",), tok)
            elif tok == "wrap":
                self.warnings.append(
                    f"line {self.c.line}: gencoord {gc.name!r} wraps in SIMM; "
                    "the model treats it as an ordinary range"
                )
            elif tok in _GC_SKIP:
                self.read(_GC_SKIP[tok], where)
            else:
                raise self.fail(
                    f"unknown keyword {tok!r} in gencoord {gc.name!r}",
                    "check the spelling or a missing endgencoord",
                )
        if gc.range is None:
            raise self.fail(f"gencoord {gc.name!r} has no range", "add: range min max", gc.line)

    def function(self, kind: str, end: str, tag: str) -> None:
        name, line = self.word(f"{tag} name"), self.c.line
        if not re.fullmatch(r"f\d+", name):
            raise self.fail(f"function name must be f<number>, not {name!r}")
        parts: list[tuple[str, int]] = []
        while (tok := self.word(f"function {name} (no {end})")) != end:
            parts.append((tok, self.c.line))
        text = " ".join(t for t, _ in parts)
        starts = [0]
        for t, _ in parts:
            starts.append(starts[-1] + len(t) + 1)
        xs, ys, pos = [], [], 0
        while pos < len(text):
            m = _POINT.match(text, pos)
            if not m:
                k = max(i for i in range(len(parts)) if starts[i] <= pos)
                raise self.fail(
                    f"function {name}: bad point near {text[pos : pos + 30]!r}",
                    "points are written (x, y)",
                    parts[k][1],
                )
            xs.append(float(m.group(1)))
            ys.append(float(m.group(2)))
            pos = m.end()
            while pos < len(text) and text[pos] == " ":
                pos += 1
        if len(xs) < 2:
            raise self.fail(f"function {name} needs at least 2 points", line=line)
        if kind in ("spline", "linear") and any(b <= a for a, b in zip(xs, xs[1:])):
            raise self.fail(f"function {name}: x values must increase", line=line)
        num = int(name[1:])
        if num in self.functions:
            self.warnings.append(
                f"line {line}: function {name} redefined (first at line "
                f"{self.functions[num].line}); the new one is used"
            )
        self.functions[num] = _Fn(kind, tuple(xs), tuple(ys), line)
