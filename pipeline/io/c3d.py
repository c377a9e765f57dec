"""C3D: :func:`read_c3d`, :func:`write_c3d` and the :func:`check_c3d_structure` guard.

Every C3D first goes through the Python structure pass
:func:`~pipeline.io.c3d_guard.check_c3d_structure` (re-exported here with
:class:`C3DLayout`).  A well-formed Intel or DEC file is then read by ezc3d
(the design's C3D library); every other file -- big-endian SGI/MIPS, a
non-standard parameter section, a parameter of the wrong type (``OFFSET``
stored as floats), a frame count the data do not hold, no POINT:USED -- and
every file ezc3d refuses is decoded by the project's own numpy decoder
(:mod:`.c3d_decode`, BTK's lenient rules), with a finding that says so
(``big_endian_converted``, ``bad_formatting_fallback``, ``truncated``).
ezc3d's ``ignore_bad_formatting=True`` is not used as the fallback: it
segfaults on c3d.org's sample18 and reads a file without POINT:USED as 0
points (silently), and a crash would end an overnight batch.  Marker
semantics (labels, subjects, model outputs stored as points, invalid
samples): ``docs/formats.md`` (C3D).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..core.errors import MarkerSetError, UnreadableTrialError
from ..core.vocabulary import Vocabulary
from .c3d_decode import decode_points, parameters_dict

# the guard's names stay importable from here (re-exported)
from .c3d_guard import (  # noqa: F401
    _FIX,
    _MAX_RATE,
    C3DLayout,
    _continuations,
    check_c3d_structure,
    decode_floats,
    values_of,
)
from .reader_base import ReadNotes, check_cells, duplicates, finish_trial
from .trial import Trial
from .units import infer_unit_from_magnitude, metres_per_unit, parse_length_unit, unknown_unit

__all__ = ["read_c3d", "write_c3d", "check_c3d_structure", "C3DLayout"]

#: POINT parameters listing model outputs stored as points -> their type
POINT_TYPE_LISTS = {
    "ANGLES": "angle",
    "FORCES": "force",
    "MOMENTS": "moment",
    "POWERS": "power",
    "SCALARS": "scalar",
    "REACTIONS": "reaction",
}
#: Plug-in-Gait "bone" points: segment + Origin/Anterior/Lateral/Proximal
_BONE = re.compile(r"^(HED|PEL|TRX|[LR](?:CL|FE|FO|HN|HU|RA|TI|TO))([OALP])$")
_GENERIC_LABEL = re.compile(r"^(?:[A-Za-z]{1,3}[_ ]?)?\d{1,5}$")  # M001, V_12, 7
#: a Vicon subject prefix in a label: "Subject:Marker"
_PREFIX = re.compile(r"^([^:]+):(?=.)")
_CORTEX_MISSING = 9999999.0
_NO_EZC3D = "ezc3d cannot be loaded"


# =========================================================================== reader
def read_c3d(path: str | Path, *, vocabulary: Vocabulary | None = None, subject: str | None = None) -> Trial:
    """Read the markers of a C3D file: positions ``(F, M, 3)`` metres, NaN = invalid.

    Invalid samples: residual < 0, exact (0, 0, 0), Cortex's 9999999.  Model
    outputs stored as points (POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/
    REACTIONS, Plug-in-Gait bones ``<SEG>O/A/L/P``, ``CentreOfMass*``) are not
    markers: they go to ``metadata["derived_points"]`` (name -> ``(F, 3)``;
    bones and centre of mass in metres, the others raw) with their type in
    ``metadata["derived_point_types"]``.  ``Subject:`` prefixes listed in
    SUBJECTS:LABEL_PREFIXES are stripped (and a single common ``X:`` prefix
    when the file uses prefixes without listing them: finding
    ``prefix_stripped``).  With several subjects and ``subject=None``,
    ``Trial.subject`` is the one with most markers; the other subjects'
    markers keep their prefixed label, and ``metadata["subjects"]`` gives
    each marker's subject.  ``subject="X"`` keeps only subject X's points.
    Repeated labels keep every column (``RKNE``, ``RKNE#2``).
    """
    path = Path(path)
    layout = check_c3d_structure(path)
    notes = ReadNotes()
    if layout.points == 0 or layout.frames == 0:
        raise UnreadableTrialError(
            _no_points(layout), path=path, fix="pass the C3D with the marker trajectories"
        )
    check_cells(path, layout.frames, layout.points, os.path.getsize(path))
    refused = None
    if layout.ezc3d_safe:
        try:
            prm, xyz, invalid, rate = _via_ezc3d(path, layout)
        except UnreadableTrialError as e:
            refused = e.message
    if not layout.ezc3d_safe or refused is not None:
        prm = parameters_dict(layout)
        xyz, invalid = decode_points(path, layout)
        rate = layout.rate
        _decoder_findings(layout, refused, notes)
    for m in layout.mismatches:
        notes.find("header_mismatch", m)
    if layout.header_float != layout.float_storage:
        notes.append(
            "header scale and POINT:SCALE disagree on float vs integer storage; "
            + (
                "POINT:SCALE was followed (as ezc3d does)"
                if layout.ezc3d_safe and refused is None
                else "the storage that fits the data was used"
            )
        )
    decoder = "ezc3d" if layout.ezc3d_safe and refused is None else "project"
    return _trial(path, layout, prm, xyz, invalid, rate, notes, vocabulary, subject, decoder)


def _no_points(layout: C3DLayout) -> str:
    if layout.points == 0 and layout.analogs:
        return (
            f"analog-only C3D: no 3D points (POINT:USED 0), {layout.analogs} analog channel(s) "
            f"over {layout.frames} frames"
        )
    if layout.points == 0:
        return "C3D file holds no point data (0 points)"
    return f"C3D file holds no frames ({layout.points} points declared, 0 frames of data)"


def _open_ezc3d(path: Path):
    try:
        import ezc3d  # optional: without it every C3D goes to the project's decoder
    except ImportError as e:
        raise UnreadableTrialError(f"{_NO_EZC3D} ({e})", path=path, fix=_FIX) from None
    try:
        return ezc3d.c3d(str(path))
    except (RuntimeError, ValueError, OSError, IndexError, TypeError, MemoryError, OverflowError) as e:
        raise UnreadableTrialError(f"ezc3d cannot read it: {e}", path=path, fix=_FIX) from None


def _via_ezc3d(path: Path, layout: C3DLayout):
    """Parameters, ``(F, N, 3)`` xyz (NaN invalid), ``(F, N)`` invalid and the rate, read by ezc3d."""
    c = _open_ezc3d(path)
    pts = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, N, F)
    if pts.shape[1] != layout.points or pts.shape[2] != layout.frames:
        raise UnreadableTrialError(
            f"ezc3d read {pts.shape[1]} points x {pts.shape[2]} frames, the structure says "
            f"{layout.points} x {layout.frames}",
            path=path,
            fix=_FIX,
        )
    xyz = pts[:3].transpose(2, 1, 0).copy()  # (F, N, 3)
    res = np.asarray(c["data"]["meta_points"]["residuals"], dtype=np.float64)[0].T
    invalid = (res < 0) | ~np.isfinite(xyz).all(axis=2)
    # ezc3d can misparse a section it accepts (a parameter name with a space, no
    # ANALOG:RATE): its frames then drift.  Three frames decoded here must agree.
    spot = np.unique([0, layout.frames // 2, layout.frames - 1])
    own, own_invalid = decode_points(path, layout, spot)
    if not (
        np.array_equal(own_invalid, invalid[spot])
        and np.array_equal(own[~own_invalid], xyz[spot][~own_invalid])
    ):
        raise UnreadableTrialError(
            "ezc3d read the file but its frames disagree with the file's layout "
            f"({layout.frame_bytes} bytes per frame)",
            path=path,
            fix=_FIX,
        )
    rate = float(c["header"]["points"]["frame_rate"])
    return c["parameters"], xyz, invalid, rate


def _decoder_findings(layout: C3DLayout, refused: str | None, notes: ReadNotes) -> None:
    """Say why the project's decoder read the file and what it repaired."""
    if layout.processor == "mips":
        notes.find(
            "big_endian_converted",
            "big-endian (SGI/MIPS) C3D: numbers converted from big-endian by the project's decoder "
            "(ezc3d does not read MIPS files)",
            processor="mips",
        )
    structural = [p for p in layout.problems if not p.startswith("truncated C3D")]
    if refused is not None and refused.startswith(_NO_EZC3D):  # the environment, not the file
        notes.append(f"{refused}: read by the project's decoder")
        refused = None
    if refused is not None or structural:
        why = []
        if refused is not None:
            why.append(refused)
        why += structural
        notes.find(
            "bad_formatting_fallback",
            "non-standard C3D read by the project's lenient decoder instead of ezc3d: " + "; ".join(why),
            problems=tuple(why),
            ezc3d_error=refused,
        )
    if layout.truncated:
        notes.find(
            "truncated",
            f"truncated C3D: {layout.declared_frames} frames declared, the data hold {layout.frames} "
            f"complete frames; those {layout.frames} were read",
            declared_frames=layout.declared_frames,
            frames=layout.frames,
        )


def _trial(path, layout, prm, xyz, invalid, rate, notes, vocabulary, subject, decoder) -> Trial:
    """Marker semantics shared by both decoders: labels, subjects, model outputs, units."""
    n = xyz.shape[1]
    invalid = invalid | ~np.isfinite(xyz).all(axis=2)
    zero = (xyz == 0).all(axis=2) & ~invalid
    cortex = (np.abs(xyz.mean(axis=2) - _CORTEX_MISSING) < 1.0) & ~invalid
    labels, kinds, subjects = _classify(prm, n, notes)
    marker = kinds == "marker"
    positional = marker | (kinds == "bone") | (kinds == "centre_of_mass")
    for mask, what in ((zero, "exact (0, 0, 0)"), (cortex, "Cortex 9999999")):
        k = int((mask & positional[None, :]).sum())
        if k:
            notes.append(f"{k} sample(s) at {what} treated as missing")
        invalid |= mask & positional[None, :]
    xyz[invalid] = np.nan

    keep, names, main = _select(labels, subjects, marker, subject, path, notes)
    if not names:
        raise UnreadableTrialError(
            "C3D file has no marker points (only model outputs"
            + (f" for subject {subject!r})" if subject else ")"),
            path=path,
            fix="pass the C3D with the marker trajectories",
        )
    units, factor = _units(prm, xyz[:, keep], path, notes)
    derived, types = {}, {}
    dkeep, dnames, _ = _select(labels, subjects, ~marker, subject, path, ReadNotes(), main=main)
    for i, name in zip(np.flatnonzero(dkeep), dnames):
        types[name] = kinds[i]
        derived[name] = xyz[:, i] * (factor if positional[i] else 1.0)
    meta = {
        "derived_points": derived,
        "derived_point_types": types,
        "subjects": tuple(subjects[i] for i in np.flatnonzero(keep)),
        "labels": tuple(labels[i] for i in np.flatnonzero(keep)),
        "processing": _processing(prm),
        "subjects_group": _group(prm, "SUBJECTS"),
        "manufacturer": _group(prm, "MANUFACTURER"),
        "point_scale": _first(prm, "POINT", "SCALE", -1.0),
        "analog_channels": layout.analogs,
        "processor": layout.processor,
        "decoder": decoder,
    }
    return finish_trial(
        path=path,
        fmt="c3d",
        names=names,
        positions=xyz[:, keep] * factor,
        rate=_rate(rate, path),
        first_frame=_first_frame(prm, layout, notes),
        units=units,
        vocabulary=vocabulary,
        subject=main,
        warnings=notes,
        metadata=meta,
    )


def _units(prm, xyz: np.ndarray, path: Path, notes: ReadNotes) -> tuple[str, float]:
    """POINT:UNITS in any spelling (``mm``, ``MM``, ``millimeters``, truncated ``mete``); else inferred."""
    text = (_strings(prm, "POINT", "UNITS") or [""])[0].strip()
    if not text:
        unit = infer_unit_from_magnitude(xyz)
        notes.find(
            "units_inferred",
            f"no POINT:UNITS; inferred {unit!r} from the coordinate magnitudes",
            unit=unit,
            reason="missing",
        )
        return unit, metres_per_unit(unit)
    hit = parse_length_unit(text)
    if hit is None:
        raise unknown_unit(text, path=path)
    symbol, factor, standard = hit
    if not standard:
        notes.find("units_spelling", f"POINT:UNITS {text!r} read as {symbol!r}", raw=text, unit=symbol)
    return symbol, factor


def _param(prm, group: str, name: str):
    """``prm[group][name]`` with C3D's case-insensitive names (``Company`` = ``COMPANY``)."""
    g = prm.get(group)
    if g is None:
        g = next((v for k, v in prm.items() if k.upper() == group), None)
        if g is None:
            return None
    p = g.get(name)
    if p is None:
        p = next((v for k, v in g.items() if k.upper() == name and k != "__METADATA__"), None)
    return p


def _strings(prm, group: str, name: str) -> list[str]:
    """A CHAR parameter with its continuations (LABELS, LABELS2, ...), stripped."""
    out, i, key = [], 2, name
    while (p := _param(prm, group, key)) is not None:
        v = p["value"]
        out += [s.strip() for s in v] if isinstance(v, list) else []
        key, i = f"{name}{i}", i + 1
    return out


def _first(prm, group: str, name: str, default: float) -> float:
    p = _param(prm, group, name)
    if p is None:
        return default
    try:
        v = np.asarray(p["value"], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        return default
    return float(v[0]) if v.size and np.isfinite(v[0]) else default


def _group(prm, group: str) -> dict:
    out = {}
    g: dict = prm.get(group) or next((v for k, v in prm.items() if k.upper() == group), {})
    for k, v in g.items():
        if k != "__METADATA__":
            val = v["value"]
            out[k] = val.tolist() if isinstance(val, np.ndarray) else list(val)
    return out


def _processing(prm) -> dict[str, float]:
    """PROCESSING scalars (Vicon subject measurements) as stored: name -> float."""
    out = {}
    for k, v in prm["PROCESSING"].items() if "PROCESSING" in prm else ():
        if k != "__METADATA__" and v["type"] in (1, 2, 4) and np.size(v["value"]) == 1:
            out[k] = float(np.asarray(v["value"]).ravel()[0])
    return out


def _classify(prm, n: int, notes: ReadNotes):
    """Labels, kind and subject of each of the ``n`` points (before selection)."""
    labels = _strings(prm, "POINT", "LABELS")[:n]
    if len(labels) < n:
        first = len(labels)
        notes.find(
            "labels_generated",
            f"POINT:LABELS names {first} of {n} points; the rest are called 'unlabeled_<i>'",
            count=n - first,
            names=tuple(f"unlabeled_{i + 1}" for i in range(first, n)),
        )
        labels += [f"unlabeled_{i + 1}" for i in range(first, n)]
    empty = [i for i, lab in enumerate(labels) if not lab]
    if empty:
        notes.find(
            "labels_generated",
            f"{len(empty)} point(s) with an empty label called 'unlabeled_<i>'",
            count=len(empty),
            names=tuple(f"unlabeled_{i + 1}" for i in empty),
        )
    labels = [lab or f"unlabeled_{i + 1}" for i, lab in enumerate(labels)]
    company = " ".join(_strings(prm, "MANUFACTURER", "COMPANY")).lower()
    if "motion analysis" in company:  # EVaRT/Cortex keep the real name in DESCRIPTIONS
        descs = _strings(prm, "POINT", "DESCRIPTIONS")[:n]
        swapped = 0
        if len(descs) == n and all(descs) and len(set(descs)) == n:
            # BTK: Cortex/EVaRT labels ARE the descriptions (LABELS holds 4-letter short names)
            swapped = sum(d != lab for d, lab in zip(descs, labels))
            labels = list(descs)
        else:
            for i, d in enumerate(descs):
                if d and d != labels[i] and (_GENERIC_LABEL.match(labels[i]) or d.startswith(labels[i])):
                    labels[i], swapped = d, swapped + 1
        if swapped:
            notes.append(
                f"{swapped} POINT:LABELS replaced by POINT:DESCRIPTIONS (Motion Analysis file: Cortex and "
                "EVaRT keep the marker names there)"
            )
    prefixes = _strings(prm, "SUBJECTS", "LABEL_PREFIXES")
    snames = _strings(prm, "SUBJECTS", "NAMES")
    owner = {
        p: (snames[k] if k < len(snames) and snames[k] else p.rstrip(":"))
        for k, p in enumerate(prefixes)
        if p
    }
    if not owner:
        owner = _undeclared_prefixes(prm, labels, snames, notes)
    subjects: list[str | None] = []
    bare = []
    for lab in labels:
        p = next(
            (p for p in sorted(owner, key=len, reverse=True) if lab.startswith(p) and len(lab) > len(p)), None
        )
        subjects.append(owner[p] if p else (snames[0] if len(snames) == 1 and snames[0] else None))
        bare.append(lab[len(p) :] if p else lab)
    typed = {}
    lists = dict(POINT_TYPE_LISTS)
    tg = _strings(prm, "POINT", "TYPE_GROUPS")
    for lst, prefix in zip(tg[::2], tg[1::2]):
        lists.setdefault(lst, prefix.lower())
    for lst, kind in lists.items():
        for lab in _strings(prm, "POINT", lst):
            typed[lab] = kind
    present = set(zip(subjects, bare))
    kinds = []
    for lab, b, s in zip(labels, bare, subjects):
        m = _BONE.match(b)
        if lab in typed or b in typed:
            kinds.append(typed.get(lab, typed.get(b)))
        elif m and all((s, m.group(1) + c) in present for c in "OALP"):
            kinds.append("bone")
        elif b.startswith("CentreOfMass"):
            kinds.append("centre_of_mass")
        else:
            kinds.append("marker")
    return bare, np.array(kinds, dtype=object), subjects


def _select(bare, subjects, which, subject, path, notes, main=None):
    """Points to keep among ``which`` and their names; the trial's subject."""
    idx = np.flatnonzero(which)
    present = [s for s in dict.fromkeys(subjects[i] for i in idx) if s is not None]
    if subject is not None:
        if main is None and subject not in present:
            raise MarkerSetError(
                f"no subject {subject!r} in the file (subjects: {present})",
                path=path,
                fix=f"pass one of {present}",
            )
        main = subject
        idx = np.array([i for i in idx if subjects[i] == subject], dtype=np.int64)
    elif main is None:
        counts = {s: sum(subjects[i] == s for i in idx) for s in present}
        main = max(present, key=lambda s: counts[s]) if present else None
        if len(present) > 1:
            notes.append(
                f"{len(present)} subjects in the file "
                f"({', '.join(f'{s}: {counts[s]}' for s in present)} markers); "
                f"trial subject {main!r}, other subjects' markers keep their "
                "prefixed labels"
            )
    labels = {i: lab for i, lab in enumerate(bare)}
    names = [labels[i] if subjects[i] in (main, None) else f"{subjects[i]}:{labels[i]}" for i in idx.tolist()]
    keep = np.zeros(len(bare), dtype=bool)
    keep[idx] = True
    return keep, names, main


def _undeclared_prefixes(prm, labels: list[str], snames: list[str], notes: ReadNotes) -> dict:
    """``{"X:": subject}`` for ``X:`` label prefixes a file uses without SUBJECTS:LABEL_PREFIXES.

    With SUBJECTS:USES_PREFIXES = 1 (or no SUBJECTS group) a common ``X:``
    prefix on the labels is a Vicon subject prefix: stripped (finding
    ``prefix_stripped``), the subject named from SUBJECTS:NAMES when it has
    one name, else ``X``.  With USES_PREFIXES = 0 the labels are kept and a
    warning says they carry a prefix.
    """
    found = [m.group(1) for lab in labels if (m := _PREFIX.match(lab))]
    if not found or len(found) * 2 < len(labels):
        return {}
    distinct = list(dict.fromkeys(found))
    uses = _first(prm, "SUBJECTS", "USES_PREFIXES", 1.0)
    listed = ", ".join(f"'{p}:'" for p in distinct)
    if uses == 0:
        notes.append(
            f"labels carry the prefix {listed} although SUBJECTS:USES_PREFIXES = 0; kept as written "
            "(map the prefixed names, or strip the prefix in the capture software)"
        )
        return {}
    owner = {
        f"{p}:": (snames[0] if len(distinct) == 1 and len(snames) == 1 and snames[0] else p) for p in distinct
    }
    notes.find(
        "prefix_stripped",
        f"label prefix {listed} stripped from {len(found)} of {len(labels)} labels "
        "(SUBJECTS:USES_PREFIXES without SUBJECTS:LABEL_PREFIXES)",
        prefixes=tuple(f"{p}:" for p in distinct),
        count=len(found),
    )
    return owner


def _rate(rate: float, path: Path) -> float:
    if not (np.isfinite(rate) and rate > 0):
        raise UnreadableTrialError(
            f"C3D frame rate is {rate}", path=path, fix="set POINT:RATE to the capture rate"
        )
    return float(str(np.float32(rate)))  # the decimal the writer meant, not float32 noise


def _first_frame(prm, layout: C3DLayout, notes: ReadNotes) -> int:
    """Header word 4, unless TRIAL:ACTUAL_START_FIELD (two u16, low first) says otherwise."""
    first = layout.first_frame
    try:
        field = np.ravel(_param(prm, "TRIAL", "ACTUAL_START_FIELD")["value"])[:2]
        lo, hi = (int(v) & 0xFFFF for v in field)
    except (KeyError, ValueError, TypeError):
        return first
    actual = lo + (hi << 16)
    if actual >= 1 and actual != first:
        notes.append(
            f"header first frame {first} differs from TRIAL:ACTUAL_START_FIELD {actual}; using {actual}"
        )
        return actual
    return first


# =========================================================================== writer
def write_c3d(path: str | Path, trial: Trial, *, units: str = "mm") -> Path:
    """Write ``trial``'s markers as a float C3D with ezc3d (residual -1 where missing).

    Coordinates in ``units``; POINT:RATE = ``trial.rate``; the header's first
    frame = ``trial.first_frame``; SUBJECTS:NAMES = ``trial.subject`` if set.
    Returns the path.
    """
    import ezc3d  # optional dependency (tests/test_layers.py): only the writer needs it

    path = Path(path)
    factor = metres_per_unit(units, path=path)
    if trial.n_frames == 0 or trial.n_markers == 0:
        raise UnreadableTrialError(
            "cannot write a C3D without frames or markers", path=path, fix="pass a trial with data"
        )
    dup = duplicates(trial.names)
    if dup or not all(trial.names):
        raise MarkerSetError(
            f"marker names must be unique and non-empty (duplicates {dup})",
            path=path,
            fix="rename the markers before writing",
        )
    ok = trial.mask.T  # (M, F)
    pts = np.zeros((4, trial.n_markers, trial.n_frames))
    pts[:3] = np.where(ok[None], trial.positions.transpose(2, 1, 0) / factor, 0.0)
    pts[3] = 1.0
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([trial.rate])
    c["parameters"]["POINT"]["LABELS"]["value"] = list(trial.names)
    c["data"]["points"] = pts
    c["data"]["meta_points"]["residuals"] = np.where(ok, 0.0, -1.0)[None]
    c["header"]["points"]["first_frame"] = int(trial.first_frame) - 1  # ezc3d is 0-based
    c.add_parameter("POINT", "UNITS", [units])
    if trial.subject:
        c.add_parameter("SUBJECTS", "NAMES", [trial.subject])
        c.add_parameter("SUBJECTS", "USED", 1)
        c.add_parameter("SUBJECTS", "USES_PREFIXES", 0)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.c3d")
    c.write(str(tmp))
    os.replace(tmp, path)
    return path
