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
import struct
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
from .events import Event, classify_event, frame_of_time
from .reader_base import ReadNotes, check_cells, duplicates, finish_trial, read_bytes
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
    Repeated labels keep every column (``RKNE``, ``RKNE#2``).  Gait events
    (``EVENT`` group, else the header's 4-character events) go to
    ``Trial.events`` (:func:`_read_events`).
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
    rate = _rate(rate, path)
    first_frame = _first_frame(prm, layout, notes)
    events = _read_events(prm, path, layout, rate, first_frame, xyz.shape[0], main, notes)
    return finish_trial(
        path=path,
        fmt="c3d",
        names=names,
        positions=xyz[:, keep] * factor,
        rate=rate,
        first_frame=first_frame,
        units=units,
        vocabulary=vocabulary,
        subject=main,
        warnings=notes,
        metadata=meta,
        events=events,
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


# =========================================================================== events
#: C3D header: word 150 = 12345 when the header holds 4-character events (c3d.org)
_HEADER_EVENT_KEY = 12345
_MAX_HEADER_EVENTS = 18


def _group_events(prm, notes: ReadNotes) -> list[tuple] | None:
    """``(label, context, icon, description, subject, time)`` per EVENT-group event; None if unusable.

    EVENT:TIMES holds (minutes, seconds) pairs (``time = 60 m + s``): ezc3d gives a
    ``(2, N)`` array, the project decoder the values in file order (m0, s0, m1, ...),
    and Vicon sometimes declares it 1-D with 2N values -- all read alike.
    """
    times_p = _param(prm, "EVENT", "TIMES")
    labels = _strings(prm, "EVENT", "LABELS")
    if times_p is None:
        if labels:
            notes.append(f"EVENT group has {len(labels)} label(s) but no TIMES; its events were not read")
        return None
    try:
        raw = np.asarray(times_p["value"], dtype=np.float64)
    except (TypeError, ValueError):
        notes.append("EVENT:TIMES is not numeric; the file's events were not read")
        return None
    used = _first(prm, "EVENT", "USED", np.nan)
    if raw.ndim == 2 and raw.shape[0] == 2:
        minutes, seconds = raw[0], raw[1]
    else:
        flat = raw.ravel()
        n_used = int(used) if np.isfinite(used) and used >= 0 else None
        if n_used is not None and flat.size == n_used and flat.size != 2 * n_used:
            notes.append("EVENT:TIMES holds one value per event (seconds), not (minutes, seconds) pairs")
            minutes, seconds = np.zeros_like(flat), flat
        else:
            minutes, seconds = flat[0::2], flat[1::2]
            if flat.size % 2:
                notes.append("EVENT:TIMES has an odd number of values; the last one was ignored")
                minutes = minutes[: seconds.size]
    n = min(minutes.size, seconds.size)
    if np.isfinite(used) and 0 <= used < n:
        n = int(used)
    elif np.isfinite(used) and used > n:
        notes.append(f"EVENT:USED says {int(used)} events, EVENT:TIMES holds {n}; {n} read")
    if n == 0:
        return None
    contexts = _strings(prm, "EVENT", "CONTEXTS")
    descriptions = _strings(prm, "EVENT", "DESCRIPTIONS")
    subjects = _strings(prm, "EVENT", "SUBJECTS")
    icon_p = _param(prm, "EVENT", "ICON_IDS")
    try:
        icons = np.asarray(icon_p["value"], dtype=np.float64).ravel() if icon_p is not None else np.zeros(0)
    except (TypeError, ValueError):
        icons = np.zeros(0)

    def at(lst, i, default=""):
        return lst[i] if i < len(lst) else default

    out = []
    for i in range(n):
        icon = int(icons[i]) if i < icons.size and np.isfinite(icons[i]) else None
        out.append(
            (
                at(labels, i),
                at(contexts, i),
                icon,
                at(descriptions, i),
                at(subjects, i),
                60.0 * minutes[i] + seconds[i],
            )
        )
    return out


def _header_events(path: Path, layout: C3DLayout) -> list[tuple]:
    """The header's events (words 150-234, c3d.org): up to 18 times (s) with 4-character labels."""
    head = read_bytes(path, limit=512)
    order = ">" if layout.processor == "mips" else "<"
    key, n = struct.unpack_from(order + "2H", head, 298)
    if key != _HEADER_EVENT_KEY or n == 0:
        return []
    n = min(int(n), _MAX_HEADER_EVENTS)
    times = decode_floats(head[304 : 304 + 4 * _MAX_HEADER_EVENTS], layout.processor)[:n]
    out = []
    for i in range(n):
        label = head[396 + 4 * i : 400 + 4 * i].decode("latin-1").strip(" \x00")
        if label or times[i] > 0:
            out.append((label, "", None, "", "", float(times[i])))
    return out


def _read_events(
    prm, path: Path, layout: C3DLayout, rate: float, first_frame: int, n_frames: int, subject, notes
):
    """``Trial.events`` of a C3D: the EVENT group's, else the header's (both decoders alike).

    Times are on the trial clock (frame = round(t rate) + 1, as Vicon and BTK
    write them).  A file whose event times all fall outside the recording but
    inside it when counted from the first frame is read as relative (warning).
    Events of another subject of the file are left out; events outside the
    recorded frames are kept (and said).
    """
    raw = _group_events(prm, notes)
    where = "EVENT group"
    if not raw:
        raw = _header_events(path, layout)
        where = "header"
    if not raw:
        return ()
    kept = [r for r in raw if not (subject and r[4] and r[4] != subject)]
    if len(kept) < len(raw):
        notes.append(f"{len(raw) - len(kept)} event(s) of other subjects than {subject!r} left out")
    times = np.array([r[5] for r in kept], dtype=np.float64)
    last = first_frame + n_frames - 1
    frames = np.array([frame_of_time(t, rate) for t in times], dtype=np.int64)
    inside = (frames >= first_frame) & (frames <= last)
    if kept and first_frame > 1 and not inside.any():
        shifted = np.array([frame_of_time(t + (first_frame - 1) / rate, rate) for t in times])
        if ((shifted >= first_frame) & (shifted <= last)).all():
            notes.append(
                f"{where} event times lie before the first frame ({first_frame}) but fit the recording "
                "when counted from its start: read as relative to the first frame"
            )
            times = times + (first_frame - 1) / rate
            frames, inside = shifted, np.ones(len(kept), dtype=bool)
    if not inside.all():
        notes.append(
            f"{int((~inside).sum())} of {len(kept)} event(s) lie outside the recorded frames "
            f"{first_frame}-{last}; kept in Trial.events, not used for gait cycles"
        )
    events = []
    for (label, context, icon, desc, subj, _), t, fr in zip(kept, times, frames):
        side, kind, conflict = classify_event(label, context, icon, desc)
        if conflict:
            notes.append(conflict)
        events.append(Event(side, kind, float(t), int(fr), label, "file", subj or subject, desc))
    events.sort(key=lambda e: (e.time, e.side, e.kind))
    return tuple(events)


# =========================================================================== writer
def write_c3d(path: str | Path, trial: Trial, *, units: str = "mm") -> Path:
    """Write ``trial``'s markers as a float C3D with ezc3d (residual -1 where missing).

    Coordinates in ``units``; POINT:RATE = ``trial.rate``; the header's first
    frame = ``trial.first_frame``; SUBJECTS:NAMES = ``trial.subject`` if set;
    ``trial.events`` as a Vicon-style EVENT group (CONTEXTS Right/Left/General,
    TIMES as (minutes, seconds) pairs, ICON_IDS 1/2/0).  Returns the path.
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
    if trial.events:
        _write_events(c, trial.events)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.c3d")
    c.write(str(tmp))
    os.replace(tmp, path)
    return path


_KIND_LABEL = {"foot_strike": "Foot Strike", "foot_off": "Foot Off", "event": "Event"}
_KIND_ICON = {"foot_strike": 1, "foot_off": 2, "event": 0}


def _write_events(c, events) -> None:
    """The EVENT group as Vicon Nexus writes it (ezc3d object ``c``)."""
    t = np.array([e.time for e in events], dtype=np.float64)
    minutes = np.floor(t / 60.0)
    c.add_parameter("EVENT", "USED", len(events))
    c.add_parameter("EVENT", "CONTEXTS", [e.side.capitalize() for e in events])
    c.add_parameter("EVENT", "LABELS", [e.label or _KIND_LABEL[e.kind] for e in events])
    c.add_parameter("EVENT", "DESCRIPTIONS", [e.description for e in events])
    c.add_parameter("EVENT", "SUBJECTS", [e.subject or "" for e in events])
    c.add_parameter("EVENT", "TIMES", np.stack([minutes, t - 60.0 * minutes]))
    c.add_parameter("EVENT", "ICON_IDS", [_KIND_ICON[e.kind] for e in events])
    c.add_parameter("EVENT", "GENERIC_FLAGS", [0] * len(events))
