"""Write synthetic subjects as session folders with a ground-truth file (the I/O side of synth).

A session folder (``docs/markers.md`` section 5) per subject::

    S01_static.trc | .c3d        static trial (default pose + sway)
    S01_walk01.trc | .c3d ...    motion trials
    importVariables.txt          only for the "lab" naming style
    personal.dat                 only when the layout asks for it
    truth.json                   ground truth (format below); truth.npz: coordinates per frame

``truth.json`` (``format = "mocap-pipeline synthetic truth"``, version 1; metres,
radians, seconds): generator settings, stature and mass, ``scale_groups``
``{group: [x, y, z]}``, ``segment_scale`` ``{segment: [x, y, z]}``,
``marker_offsets`` ``{segment: {marker: [x, y, z]}}`` (true offsets in the scaled
segment frame, every model marker), ``markers`` (model name, file name or null
when in no file, keyword, segment, placed, fixed), ``reference_pose``
``{coordinate: value}`` (sway-free static pose), ``joint_centers`` ``{joint:
{"segment": child, "position": [x, y, z]}}`` in the lab at that pose,
``active_coordinates``, ``coordinates`` (the column order of the arrays) and
``trials`` (file, kind, format, rate, frames, first frame, gaps as 1-based
frame runs, placed markers ``omitted`` from that file, the trial's parameters,
its ground-truth gait ``events`` (side, kind, time s, 1-based frame;
:func:`pipeline.synth.gait.true_events`), whether the file carries them
(``events_in_file``: C3D motions of a layout with ``events``), and ``q``: the key of
its ``(F, C)`` float32 coordinates in ``truth.npz``).  :func:`read_truth` reads both back.

Everything is deterministic: TRC and C3D writers embed no dates, JSON keys
keep insertion order, and the ``.npz`` is written with fixed zip timestamps.
"""

from __future__ import annotations

import dataclasses
import io
import json
import re
import shutil
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.atomic import atomic_write_bytes, atomic_write_text
from ..core.errors import ConfigError, SessionError
from ..core.vocabulary import default_vocabulary
from ..io.c3d import write_c3d
from ..io.trc import write_trc
from ..io.trial import Trial
from ..model.kinematics import fk
from .faults import cut_file, misplace_marker
from .naming import STYLES, file_names, import_variables_text
from .subjects import SyntheticSubjects, SynthOptions, make_subjects

__all__ = [
    "SessionLayout",
    "ArchivePlan",
    "ARCHIVE_PLANS",
    "SAMPLE_PLANS",
    "PLAN_SETS",
    "ARCHIVE_OPTIONS",
    "write_session",
    "write_archive",
    "read_truth",
    "TRUTH_JSON",
    "TRUTH_NPZ",
]

TRUTH_JSON, TRUTH_NPZ = "truth.json", "truth.npz"
TRUTH_FORMAT = "mocap-pipeline synthetic truth"
_FORMATS = ("trc", "c3d")
# Plug-in-Gait "bone" point names: the C3D reader treats a complete O/A/L/P set as model
# output, not markers (notes FORMATS.md 3.4), so such markers are not written to C3D.
_BONE = re.compile(r"^(HED|PEL|TRX|[LR](?:CL|FE|FO|HN|HU|RA|TI|TO))[OALP]$")


@dataclass(frozen=True)
class SessionLayout:
    """How one subject's files look: naming style, file formats, a personal.dat or not."""

    style: str = "model"
    static_format: str = "trc"
    motion_format: str = "trc"
    personal: bool = False
    precision: int = 2  # TRC decimals in mm (2 = 10 um, 1/50 of the default noise)
    events: bool = False  # C3D motion trials carry the true gait events (Vicon-style EVENT group)

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ValueError(f"style must be one of {STYLES}, not {self.style!r}")
        if self.static_format not in _FORMATS or self.motion_format not in _FORMATS:
            raise ValueError(f"formats must be in {_FORMATS}")


@dataclass(frozen=True)
class ArchivePlan:
    """One archive subject: its file layout and which markers it wears (naming.py specs).

    Planted faults (:mod:`.faults`): ``misplace`` = ``((model marker, (dx, dy, dz) m in its
    segment frame), ...)`` moved in every trial; ``cut`` = ``(trial name, bytes kept)``: that
    trial's file is cut short after writing (an interrupted copy).  Both are recorded in
    ``truth.json`` (``faults``).
    """

    layout: SessionLayout
    markers: str = "clinical"
    remove: str | None = None
    misplace: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    cut: tuple[str, int] | None = None

    def faults(self) -> dict:
        """The ``faults`` record of ``truth.json`` (empty: none planted)."""
        out: dict = {}
        if self.misplace:
            out["misplaced"] = [{"marker": m, "delta": list(d), "frame": "segment"} for m, d in self.misplace]
        if self.cut is not None:
            out["cut"] = {"trial": self.cut[0], "bytes_kept": self.cut[1]}
        return out


#: the sample archive: naming styles, formats and joint-centre paths vary by subject
ARCHIVE_PLANS = (
    ArchivePlan(SessionLayout("model", "trc", "trc")),
    ArchivePlan(
        SessionLayout("short", "c3d", "c3d", personal=True, events=True),
        remove="no_medial_knee+no_medial_ankle",
    ),  # spec 5.2/5.3 method 2 (diameters); gait events in the C3D motions
    ArchivePlan(SessionLayout("lab", "trc", "trc"), remove="no_sacral"),  # PSIS pelvis, mapping
    ArchivePlan(
        SessionLayout("keyword", "c3d", "trc"), markers="clinical+right_hand", remove="no_medial_elbow"
    ),
)
#: the committed data_samples/ archive (``make samples``): the four layouts, then a session
#: with a misplaced marker (R.Thigh 40 mm anterior: a QC flag) and a broken session (its
#: static, a C3D, cut inside its header: fails at load, with the fix; a broken *motion* trial
#: would only fail that trial, issue 14 item 7)
SAMPLE_PLANS = (
    *ARCHIVE_PLANS,
    ArchivePlan(SessionLayout("model", "trc", "trc"), misplace=(("R.Thigh", (0.04, 0.0, 0.0)),)),
    ArchivePlan(
        SessionLayout("short", "c3d", "c3d", personal=True),
        remove="no_medial_knee+no_medial_ankle",
        cut=("static", 300),
    ),
)
#: plan sets by name (``python -m pipeline.synth --plan NAME``)
PLAN_SETS = {"layouts": ARCHIVE_PLANS, "samples": SAMPLE_PLANS}
#: short trials for a small archive: 0.8 s static, 2 x 1.2 s walking (> 1 stride) at 100 Hz
ARCHIVE_OPTIONS = SynthOptions(static_frames=80, motion_frames=120, motions=2)


# ------------------------------------------------------------------ helpers
def _jsonable(v):
    if dataclasses.is_dataclass(v):
        return {f.name: _jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


def _vec(a) -> list[float]:
    """Floats rounded to 1e-10 (0.1 nm, 1e-10 rad): far below any tolerance, shorter files."""
    return [round(float(x), 10) + 0.0 for x in np.asarray(a, dtype=float).ravel()]


def _dumps(obj, depth: int = 0) -> str:
    """JSON with the top two levels of containers one item per line, deeper ones inline."""
    pad = " " * (depth + 1)
    if depth < 2 and isinstance(obj, dict) and obj:
        items = [f"{pad}{json.dumps(k)}: {_dumps(v, depth + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * depth + "}"
    if depth < 2 and isinstance(obj, list) and obj and isinstance(obj[0], (dict, list)):
        return "[\n" + ",\n".join(pad + _dumps(v, depth + 1) for v in obj) + "\n" + " " * depth + "]"
    return json.dumps(obj)


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` without its wall-clock zip timestamps (byte-identical reruns)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            data = io.BytesIO()
            # column-major: a constant coordinate is one run of equal bytes, which deflates away
            np.lib.format.write_array(data, np.asfortranarray(arr), allow_pickle=False)
            zf.writestr(info, data.getvalue())
    atomic_write_bytes(path, buf.getvalue())


def _prepare(folder: Path) -> None:
    """Create ``folder``; an existing one is replaced only if synth generated it."""
    if folder.exists():
        if not (folder.is_dir() and (folder / TRUTH_JSON).is_file()):
            raise SessionError(
                "folder exists and was not written by pipeline.synth",
                path=folder,
                fix="choose a new folder or remove it first",
            )
        shutil.rmtree(folder)
    folder.mkdir(parents=True)


def _personal_text(subj: SyntheticSubjects, s: int) -> str:
    """personal.dat: stature, mass and the knee/ankle diameters the spec's method 2 needs.

    Diameter = 2 x distance lateral marker -> true joint centre at the reference pose
    (spec 5.2/5.3: the centre lies half a diameter from the lateral marker).
    """
    m = subj.model
    kw = {mk.keyword: i for i, mk in enumerate(m.markers)}
    lines = [
        f"# personal.dat for synthetic subject {subj.names[s]} (pipeline.synth)",
        f"height = {float(subj.stature[s]):.3f} m",
        f"mass = {float(subj.mass[s]):.1f} kg",
    ]
    r = fk(subj.compiled, subj.q_reference[s : s + 1], subj.scale[s : s + 1], subj.offsets[s : s + 1])
    x = r.markers[0].numpy()
    for key, marker, joint in (("knee_diameter", "KneeLat", "knee"), ("ankle_diameter", "AnkleLat", "ankle")):
        for side in "rl":
            k = kw.get(side.upper() + marker)
            jn = f"{joint}_{side}"
            if k is None or jn not in m.joint_index:
                continue
            jc = subj.joint_centers[s, m.joint_index[jn]].numpy()
            lines.append(f"{key}_{side} = {2e3 * np.linalg.norm(x[k] - jc):.1f} mm")
    return "\n".join(lines) + "\n"


def _truth(
    subjects: SyntheticSubjects,
    s: int,
    layout: SessionLayout,
    names,
    written: set,
    trials_meta: list,
    faults: dict | None = None,
) -> dict:
    """The ``truth.json`` content of subject ``s`` (module docstring)."""
    m = subjects.model
    vocab = default_vocabulary()
    placed = subjects.placed[s].tolist()
    offsets: dict[str, dict] = {}
    for i, mk in enumerate(m.markers):
        offsets.setdefault(mk.segment, {})[mk.name] = _vec(subjects.offsets[s, i])
    return {
        "format": TRUTH_FORMAT,
        "version": 1,
        "generator": "pipeline.synth",
        "seed": subjects.seed,
        "subject_index": s,
        "subject": subjects.names[s],
        "model": m.name,
        "units": {"length": "m", "angle": "rad", "time": "s"},
        "options": _jsonable(subjects.options),
        "layout": _jsonable(layout),
        "stature": float(subjects.stature[s]),
        "mass": float(subjects.mass[s]),
        "scale_groups": {g.name: _vec(subjects.group_scale[s, k]) for k, g in enumerate(m.scale_groups)},
        "segment_scale": {sg.name: _vec(subjects.scale[s, k]) for k, sg in enumerate(m.segments)},
        "marker_offsets": offsets,
        "markers": [
            {
                "model": mk.name,
                "file": names[i] if i in written else None,
                "keyword": mk.keyword or vocab.keyword(mk.name),
                "segment": mk.segment,
                "placed": placed[i],
                "fixed": mk.fixed,
            }
            for i, mk in enumerate(m.markers)
        ],
        "coordinates": [c.name for c in m.coordinates],
        "active_coordinates": [c.name for c, a in zip(m.coordinates, subjects.active[s].tolist()) if a],
        "reference_pose": {c.name: v for c, v in zip(m.coordinates, _vec(subjects.q_reference[s]))},
        "joint_centers": {
            j.name: {"segment": j.child, "position": _vec(subjects.joint_centers[s, k])}
            for k, j in enumerate(m.joints)
        },
        "trials": trials_meta,
        **({"faults": faults} if faults else {}),
    }


# ------------------------------------------------------------------ writers
def write_session(
    folder: str | Path,
    subjects: SyntheticSubjects,
    s: int = 0,
    layout: SessionLayout = SessionLayout(),
    *,
    faults: dict | None = None,
) -> Path:
    """Write subject ``s`` of ``subjects`` as a session folder (see the module docstring).

    Markers not placed on the subject are left out of the files; so are Plug-in-Gait
    bone names in C3D files.  ``faults``: the planted faults to record in ``truth.json``
    (:meth:`ArchivePlan.faults`).  Returns the folder.
    """
    folder = Path(folder)
    _prepare(folder)
    m = subjects.model
    vocab = default_vocabulary()
    names = file_names(m, layout.style, vocabulary=vocab)
    keywords = [mk.keyword or vocab.keyword(mk.name) for mk in m.markers]
    placed = subjects.placed[s].numpy()
    sub = subjects.names[s]
    written: dict[str, set[int]] = {}
    trials_meta = []
    arrays: dict[str, np.ndarray] = {}
    for tr in subjects.trials:
        fmt = layout.static_format if tr.kind == "static" else layout.motion_format
        cols = [int(i) for i in np.flatnonzero(placed)]
        if fmt == "c3d":
            present = {names[i] for i in cols}
            bones = {
                i
                for i in cols
                if (b := _BONE.match(names[i])) and all(b.group(1) + c in present for c in "OALP")
            }
            cols = [i for i in cols if i not in bones]
        written[tr.name] = set(cols)
        fname = f"{sub}_{tr.name}.{fmt}"
        pos = tr.nan_positions(s)[:, cols]
        trial = Trial(
            path=folder / fname,
            format=fmt,
            names=tuple(names[i] for i in cols),
            keywords=tuple(vocab.keyword(names[i]) for i in cols),
            positions=pos,
            rate=tr.rate,
            subject=sub,
            events=tr.events(s) if fmt == "c3d" and layout.events else (),
        )
        if fmt == "trc":
            write_trc(folder / fname, trial, units="mm", precision=layout.precision)
        else:
            write_c3d(folder / fname, trial, units="mm")
        key = f"{tr.name}_q"
        arrays[key] = tr.q[s].numpy().astype(np.float32)  # 1e-7 relative: ample, half the bytes
        trials_meta.append(
            {
                "file": fname,
                "name": tr.name,
                "kind": tr.kind,
                "format": fmt,
                "rate": tr.rate,
                "frames": tr.n_frames,
                "first_frame": 1,
                "q": key,
                "missing_samples": int((~tr.mask[s].numpy()[:, cols]).sum()),
                "omitted": [m.markers[i].name for i in np.flatnonzero(placed) if i not in written[tr.name]],
                "gaps": [
                    {"marker": m.markers[g[0]].name, "first_frame": g[1] + 1, "frames": g[2]}
                    for g in tr.gaps[s]
                ],
                "info": _jsonable(tr.info[s]),
                "events": [
                    {"side": e.side, "kind": e.kind, "time": round(e.time, 10), "frame": e.frame}
                    for e in tr.events(s)
                ],
                "events_in_file": bool(fmt == "c3d" and layout.events and tr.kind == "motion"),
            }
        )
    if layout.style == "lab":
        atomic_write_text(
            folder / "importVariables.txt",
            import_variables_text(
                [names[i] for i in np.flatnonzero(placed)], [keywords[i] for i in np.flatnonzero(placed)], sub
            ),
        )
    if layout.personal:
        atomic_write_text(folder / "personal.dat", _personal_text(subjects, s))
    truth = _truth(subjects, s, layout, names, set().union(*written.values()), trials_meta, faults)
    atomic_write_text(folder / TRUTH_JSON, _dumps(truth) + "\n")
    _write_npz(folder / TRUTH_NPZ, arrays)
    return folder


def write_archive(
    folder: str | Path,
    *,
    seed: int,
    n: int = 4,
    model="full_body",
    options: SynthOptions = ARCHIVE_OPTIONS,
    plans: Sequence[ArchivePlan] = ARCHIVE_PLANS,
) -> list[Path]:
    """Generate ``n`` subjects (plans cycle) and write one session folder each into ``folder``.

    The plans' faults are planted (:class:`ArchivePlan`).  Returns the session folders
    (``folder/S01`` ...).  Other files in ``folder`` are left alone.
    """
    if not plans:
        raise ValueError("need at least one ArchivePlan")
    pl = [plans[s % len(plans)] for s in range(n)]
    subj = make_subjects(
        model, n, seed, options=options, markers=[p.markers for p in pl], remove=[p.remove for p in pl]
    )
    for s, p in enumerate(pl):
        for marker, delta in p.misplace:
            subj = misplace_marker(subj, s, marker, delta)
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    folders = []
    for s, p in enumerate(pl):
        f = write_session(root / subj.names[s], subj, s, p.layout, faults=p.faults())
        if p.cut is not None:
            trial, keep = p.cut
            fmt = p.layout.static_format if trial == "static" else p.layout.motion_format
            cut_file(f / f"{subj.names[s]}_{trial}.{fmt}", keep)
        folders.append(f)
    return folders


def read_truth(folder: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """``(truth.json as dict, {key: array})`` of a synthetic session folder."""
    folder = Path(folder)
    path = folder / TRUTH_JSON
    try:
        truth = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(
            f"cannot read ground truth: {e.strerror}",
            path=path,
            fix="pass a folder written by pipeline.synth",
        ) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"invalid ground-truth JSON: {e}", path=path) from None
    if not isinstance(truth, dict) or truth.get("format") != TRUTH_FORMAT:
        raise ConfigError(
            "not a pipeline.synth ground-truth file",
            path=path,
            fix="regenerate it with python -m pipeline.synth",
        )
    if truth.get("version") != 1:
        raise ConfigError(f"unsupported ground-truth version {truth.get('version')!r}", path=path)
    npz = folder / TRUTH_NPZ
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise ConfigError(
            f"cannot read ground-truth arrays: {e}",
            path=npz,
            fix="regenerate it with python -m pipeline.synth",
        ) from None
    for t in truth.get("trials", []):
        a = arrays.get(t.get("q"))
        if a is None or a.shape != (t["frames"], len(truth["coordinates"])):
            raise ConfigError(f"trial {t.get('name')!r}: coordinates missing or of the wrong shape", path=npz)
    if not all(np.isfinite(a).all() for a in arrays.values() if a.dtype.kind == "f"):
        raise ConfigError("non-finite ground-truth coordinates", path=npz)
    return truth, arrays
