"""The Python structure pass run before any C3D decoding: :func:`check_c3d_structure`.

It walks the header and the whole parameter section in Python, for every
processor type (Intel, DEC/VAX, SGI/MIPS big-endian), and decides two things:

* **the layout** -- points, frames, storage, rate, byte stride -- as the
  lenient readers (BTK) compute it: a parameter record whose next-pointer
  disagrees with its length, a description length written unsigned, a
  parameter of an unexpected type, a parameter section running into the
  data, a frame count the data do not hold, a processor byte that lies about
  the byte order ... are repaired and listed in ``C3DLayout.problems``;
* **whether ezc3d may see the file** (``C3DLayout.ezc3d_safe``).  ezc3d is
  C++: a hostile header can make it loop for ever, allocate gigabytes or read
  out of bounds (an empty POINT:USED, a negative description length, a CHAR
  parameter without dimensions, a 255^7-element parameter, ANALOG:SCALE
  shorter than ANALOG:USED, ...), and it refuses big-endian files and
  non-standard sections.  Such files are decoded by :mod:`.c3d_decode`.

Only a file with nothing to read raises here: not a C3D, a header or
parameter section outside the file, an unreadable first parameter record, no
complete frame.  The reader is :mod:`.c3d`.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import UnreadableTrialError
from .reader_base import read_bytes

__all__ = ["check_c3d_structure", "C3DLayout", "decode_floats", "PROCESSORS"]

_FIX = "re-export the trial as C3D from the capture software"
_MAX_RATE = 1e7  # Hz; anything above is a corrupt float
#: parameter-section processor byte -> processor (83 + type, c3d.org; BTK also accepts 1-3)
PROCESSORS = {84: "intel", 85: "dec", 86: "mips", 1: "intel", 2: "dec", 3: "mips"}
#: parameters ezc3d 1.7 reads as INT and refuses otherwise ("X parameter is not an INT")
_EZC3D_INT = {("POINT", "USED"), ("POINT", "FRAMES"), ("ANALOG", "USED"), ("ANALOG", "OFFSET")}
_EZC3D_FLOAT = {("POINT", "SCALE"), ("POINT", "RATE"), ("ANALOG", "RATE"), ("ANALOG", "SCALE")}


@dataclass(frozen=True)
class C3DLayout:
    """What :func:`check_c3d_structure` found.

    ``first_frame`` is 1-based (header word 4); ``frames`` and ``points`` are
    what will be read (``frames`` <= ``declared_frames`` when the data are
    cut short); ``data_offset`` is the byte where frames start and
    ``frame_bytes`` the stride of one frame; ``float_storage`` follows
    POINT:SCALE (as ezc3d does) unless only the header's sign fits the file,
    ``header_float`` is the header's scale word; ``point_scales`` ``(points,)``
    the scale of each point (ezc3d's rule: POINT:SCALE, SCALE2, ..., the first
    entry for points beyond the list); ``parameters`` maps ``(GROUP, NAME)``
    to ``(type, dims, raw value bytes, byte offset of the values)``;
    ``problems`` lists every repair of the file's structure (empty for a
    well-formed file), ``mismatches`` the header/parameter disagreements
    resolved as ezc3d resolves them; ``ezc3d_safe`` says whether ezc3d 1.7 reads the file
    exactly as laid out here without risk.
    """

    processor: str
    points: int
    frames: int
    first_frame: int
    rate: float
    analogs: int
    analog_per_frame: int
    float_storage: bool
    header_float: bool
    data_offset: int
    parameters: dict
    groups: frozenset
    declared_frames: int = 0
    frame_bytes: int = 0
    point_scales: tuple = ()
    problems: tuple = ()
    mismatches: tuple = ()
    truncated: bool = False
    ezc3d_safe: bool = True
    unsafe_reasons: tuple = ()

    @property
    def byte_order(self) -> str:
        """numpy byte-order prefix of the file's integers and IEEE floats."""
        return ">" if self.processor == "mips" else "<"


def check_c3d_structure(path: str | Path) -> C3DLayout:
    """Walk a C3D header and parameter section without ezc3d; the layout, or our error.

    Raises :class:`UnreadableTrialError` (with the path and the reason) only
    for a file that holds nothing readable; everything repairable is listed
    in ``problems`` and makes ``ezc3d_safe`` False.
    """
    path = Path(path)
    size = os.path.getsize(path) if path.is_file() else 0
    head = read_bytes(path, limit=512)
    if len(head) < 512:
        raise UnreadableTrialError(
            f"truncated C3D: {len(head)} bytes, shorter than the 512-byte header", path=path, fix=_FIX
        )
    block, key = head[0], head[1]
    if key != 0x50 or block == 0:
        raise UnreadableTrialError(
            "not a C3D file (header key 0x50 missing)", path=path, fix="pass a .c3d file"
        )
    poff = (block - 1) * 512
    if poff < 512 or poff + 4 > size:
        raise UnreadableTrialError(
            f"C3D parameter section (block {block}) lies outside the {size}-byte file", path=path, fix=_FIX
        )
    buf = read_bytes(path, limit=poff + 4)
    p_start, p_key, _n_blocks, proc = buf[poff : poff + 4]
    problems: list[str] = []
    if p_key == 0 and p_start == 0:  # Qualisys writes zeros here; ezc3d accepts it
        p_start, p_key = 1, 0x50
    if p_key != 0x50 or p_start == 0:
        problems.append(f"parameter section key is {p_key}, not 0x50 (ignored, as BTK does)")
        p_start = 1
    if proc not in PROCESSORS:
        raise UnreadableTrialError(
            f"C3D processor type {proc} is unknown (84 Intel, 85 DEC, 86 SGI/MIPS)", path=path, fix=_FIX
        )
    declared = PROCESSORS[proc]
    if proc < 84:
        problems.append(f"processor byte {proc} instead of {proc + 83}; read as {declared}")
    start = poff + 4 + p_start - 1

    def attempt(processor: str):
        words, h_scale, h_rate = _header_words(head, processor)
        data_offset = (words[8] - 1) * 512
        if words[8] <= block or data_offset > size:
            raise UnreadableTrialError(
                f"C3D data start block {words[8]} is outside the file or before the parameters "
                f"(block {block})",
                path=path,
                fix=_FIX,
            )
        section = read_bytes(path, limit=data_offset)
        parsed = _parse_parameters(section, start, data_offset, processor, path)
        return processor, words, h_scale, h_rate, data_offset, parsed

    # a lying processor byte: BTK warns "Wrong processor type. Trying to continue";
    # Intel and MIPS differ only in byte order, so the other one is tried when the
    # declared one does not parse cleanly, and kept only if it does
    other = {"intel": "mips", "mips": "intel"}.get(declared)
    try:
        result = attempt(declared)
        clean = not result[5][2]
    except UnreadableTrialError:
        if other is None:
            raise
        result, clean = None, False
    if not clean and other is not None:
        try:
            alt = attempt(other)
        except UnreadableTrialError:
            alt = None
        if alt is not None and alt[5][0] and (result is None or not alt[5][2]):
            problems.append(
                f"processor byte says {declared} but the file is "
                f"{'big' if other == 'mips' else 'little'}-endian; read as {other}"
            )
            result = alt
        elif result is None:
            attempt(declared)  # raises the declared order's error
    processor, words, h_scale, h_rate, data_offset, (params, groups, p_problems, strict) = result
    unsafe = [] if strict and not problems else ["non-standard parameter section"]
    problems += p_problems
    return _layout(
        params, groups, words, h_scale, h_rate, size, data_offset, processor, path, problems, unsafe
    )


def _header_words(head: bytes, processor: str):
    order = ">" if processor == "mips" else "<"
    words = struct.unpack_from(order + "12H", head, 0)
    h_scale, h_rate = decode_floats(head[12:16] + head[20:24], processor)
    return words, float(h_scale), float(h_rate)


def decode_floats(raw: bytes | np.ndarray, processor: str) -> np.ndarray:
    """float32 values stored by ``processor`` (``intel``, ``mips``, ``dec``) as float64.

    DEC (VAX F-floating) is converted exactly: sign, 8-bit exponent with bias
    128 and a hidden leading 0.1 bit, in two little-endian 16-bit words with
    the high word first; value = (-1)^s * (2^23 + f) * 2^(e - 152).  Exponent 0
    is zero (s = 0) or the VAX "reserved operand" (s = 1, returned as NaN).
    """
    b = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes | bytearray) else raw
    if processor == "intel":
        return np.ascontiguousarray(b).view("<f4").astype(np.float64)
    if processor == "mips":
        return np.ascontiguousarray(b).view(">f4").astype(np.float64)
    w = np.ascontiguousarray(b).view("<u2").reshape(-1, 2).astype(np.int64)
    hi, lo = w[:, 0], w[:, 1]
    sign = np.where(hi & 0x8000, -1.0, 1.0)
    exp = (hi >> 7) & 0xFF
    frac = ((hi & 0x7F) << 16) | lo
    out = sign * np.ldexp((frac + (1 << 23)).astype(np.float64), (exp - 152).astype(np.int32))
    out[exp == 0] = np.where(sign[exp == 0] < 0, np.nan, 0.0)
    return out


def _parse_parameters(buf: bytes, pos: int, limit: int, processor: str, path: Path):
    """Walk the group/parameter records leniently.

    Returns ``({(GROUP, NAME): (type, dims, bytes, offset)}, group names,
    problems, strict)``: ``strict`` is True when every record ends exactly
    where its next-pointer says and nothing was repaired (what ezc3d
    requires).  The next-pointer is followed (it is authoritative, c3d.org);
    a record whose values overrun it or the section ends the walk there (the
    parameters before it are kept: BTK "parameters' extraction is stopped"),
    unless it is the very first record, which makes the section unreadable.
    """
    order = ">" if processor == "mips" else "<"
    u16 = struct.Struct(order + "H")
    groups: dict[int, str] = {}
    raw: list[tuple[int, str, int, tuple, bytes, int]] = []
    problems: list[str] = []
    strict = True
    limit = min(limit, len(buf))
    first = True

    def stop(msg: str):
        nonlocal strict
        strict = False
        if first:
            raise UnreadableTrialError(f"corrupt C3D parameter section: {msg}", path=path, fix=_FIX)
        problems.append(f"parameter section cut at byte {pos}: {msg}")

    while True:
        if pos >= limit:
            if pos > limit or not first:
                problems.append("parameter section has no end marker before the data")
                strict = False
            break
        if buf[pos] == 0:  # a zero name length ends the section
            break
        if pos + 4 > limit:
            stop(f"record at byte {pos} runs past the parameter section")
            break
        nchar, gid = struct.unpack_from("<bb", buf, pos)
        n = abs(nchar)
        q = pos + 2 + n
        if q + 2 > limit:
            stop(f"record at byte {pos} runs past the parameter section")
            break
        name = buf[pos + 2 : q].decode("latin-1")
        (offset,) = u16.unpack_from(buf, q)
        nxt = q + offset if offset else 0
        q += 2
        if gid == 0:
            stop(f"record {name!r} has group id 0")
            break
        if nxt and nxt <= pos:
            stop(f"record {name!r} points backwards (to byte {nxt})")
            break
        end_cap = nxt if nxt else limit  # the record must not overrun the next one
        if gid < 0:
            desc_at = q
        else:
            if q + 2 > min(end_cap, limit):
                stop(f"parameter {name!r} is cut short")
                break
            ptype, ndim = struct.unpack_from("<bb", buf, q)
            if ptype not in (-1, 1, 2, 4) or not 0 <= ndim <= 7:
                stop(f"parameter {name!r} has type {ptype} with {ndim} dimension(s)")
                break
            dims = tuple(buf[q + 2 : q + 2 + ndim])
            count = int(np.prod(dims, dtype=object)) if ndim else 1
            data_at = q + 2 + ndim
            desc_at = data_at + count * abs(ptype)
            if desc_at > min(end_cap, limit):
                where = "the data section" if desc_at > limit else f"the next record (byte {nxt})"
                stop(f"parameter {name!r} declares {count} values, more than fit before {where}")
                break
            if ptype == -1 and ndim == 0:
                problems.append(f"CHAR parameter {name!r} has no dimensions (read as one character)")
                strict = False
            raw.append((gid, name, ptype, dims, buf[data_at:desc_at], data_at))
        # description: one length byte then text, if the record leaves room for it
        end = desc_at
        if desc_at + 1 <= min(end_cap, limit):
            dlen = buf[desc_at]  # BTK reads it unsigned; a signed reading < 0 is non-standard
            end = desc_at + 1 + dlen
            if dlen > 127:
                strict = False
                problems.append(f"record {name!r}: description length {dlen} (> 127) read unsigned")
            if end > min(end_cap, limit):
                strict = False
                problems.append(f"record {name!r}: its description overruns the record; dropped")
                end = desc_at + 1
        elif nxt:
            strict = False
            problems.append(f"record {name!r} has no description byte before the next record")
        if gid < 0:
            groups[-gid] = name
        first = False
        if nxt == 0:
            break
        if nxt == end:
            pos = nxt
            continue
        strict = False
        # the pointer is authoritative (c3d.org), unless a record starts where this
        # one ends and none at the pointer: then the writer miscounted the pointer
        if _plausible(buf, nxt, limit):
            if nxt < end:
                problems.append(
                    f"record {name!r} ends at byte {end} but points to {nxt}; the pointer was followed"
                )
            pos = nxt
        elif _plausible(buf, end, limit):
            problems.append(
                f"record {name!r} points to byte {nxt} where no record starts; the record that follows "
                f"it at byte {end} was read"
            )
            pos = end
        elif nxt > limit:
            problems.append(f"record {name!r} points into the data section; parameters stop there")
            break
        else:
            problems.append(
                f"record {name!r} points to byte {nxt}, where no record starts; parameters stop there"
            )
            break
    # ezc3d: a group name resolves to its lowest id; a repeated parameter replaces the earlier
    first_id: dict[str, int] = {}
    for gid in sorted(groups):
        first_id.setdefault(groups[gid], gid)
    out: dict = {}
    for gid, name, ptype, dims, data, at in raw:
        gname = groups.get(gid)
        if gname is None:
            continue
        if first_id.get(gname, gid) == gid:
            out[(gname, name)] = (ptype, dims, data, at)
    # parameters of no group are dropped, as BTK and ezc3d do (c3d.org sample10 has 9)
    return out, frozenset(groups.values()), problems, strict


def _plausible(buf: bytes, pos: int, limit: int) -> bool:
    """Whether a group/parameter record (or the section's end marker) can start at ``pos``."""
    if not 0 <= pos < limit:
        return False
    if buf[pos] == 0:
        return True
    if pos + 4 > limit:
        return False
    nchar, gid = struct.unpack_from("<bb", buf, pos)
    n = abs(nchar)
    name = buf[pos + 2 : pos + 2 + n]
    if gid == 0 or len(name) < n or not all(0x20 <= c < 0x7F for c in name):
        return False
    if gid < 0:
        return True
    q = pos + 4 + n
    if q + 2 > limit:
        return False
    ptype, ndim = struct.unpack_from("<bb", buf, q)
    return ptype in (-1, 1, 2, 4) and 0 <= ndim <= 7


def values_of(entry, processor: str) -> np.ndarray:
    """Numeric values of a parsed parameter as float64 (empty for CHAR)."""
    ptype, _dims, data, _at = entry
    if ptype == -1:
        return np.zeros(0)
    if ptype == 1:
        return np.frombuffer(data, dtype="i1").astype(np.float64)
    if ptype == 2:
        return np.frombuffer(data, dtype=(">i2" if processor == "mips" else "<i2")).astype(np.float64)
    return decode_floats(data, processor)


def _layout(params, groups, w, h_scale, h_rate, size, data_offset, processor, path, problems, unsafe):
    """Points, frames, storage, rate and stride; every repair in ``problems``."""
    reasons = list(unsafe)
    info: list[str] = []  # header/parameter disagreements ezc3d resolves the same way

    def num(group: str, name: str):
        """First value of a numeric parameter; None (noted) if absent, empty, text or not finite."""
        p = params.get((group, name))
        if p is None:
            return None
        values = values_of(p, processor)
        if p[0] == -1 or len(values) == 0 or not np.isfinite(values[0]):
            problems.append(f"parameter {group}:{name} is empty, text or not a finite number; ignored")
            reasons.append(f"{group}:{name} unusable")
            return None
        return float(values[0])

    def count_of(v, what: str) -> int | None:
        # counts are signed 16-bit in the file but mean 0..65535 (BTK casts to uint16)
        if v is None:
            return None
        if v < 0:
            if v >= -32768 and v == int(v):
                problems.append(f"{what} = {int(v)} read as unsigned {int(v) + 65536}")
                reasons.append(f"{what} negative")
                return int(v) + 65536
            return None
        return int(v)

    for key in sorted(_EZC3D_INT | _EZC3D_FLOAT):
        p = params.get(key)
        if p is not None and ((key in _EZC3D_INT) != (p[0] in (1, 2)) or p[0] == -1):
            kind = {-1: "CHAR", 1: "BYTE", 2: "INT", 4: "FLOAT"}[p[0]]
            problems.append(f"{key[0]}:{key[1]} is stored as {kind} (ezc3d refuses it)")
            reasons.append("parameter type")
    used = count_of(num("POINT", "USED"), "POINT:USED")
    points = used if used is not None else w[1]
    if used is None and w[1]:
        problems.append(f"no usable POINT:USED; the header's {w[1]} points were used")
        reasons.append("POINT:USED missing (ezc3d would read 0 points)")
    elif used is not None and used != w[1]:
        info.append(f"header says {w[1]} points but POINT:USED {used}; POINT:USED was followed")
    a_used = count_of(num("ANALOG", "USED"), "ANALOG:USED")
    point_rate = num("POINT", "RATE")
    analog_rate = num("ANALOG", "RATE")
    for what, v in (("POINT:RATE", point_rate), ("ANALOG:RATE", analog_rate)):
        if v is not None and not 0 <= v <= _MAX_RATE:
            problems.append(f"C3D {what} = {v} Hz is not a frame rate; ignored")
            reasons.append(f"{what} out of range")
    if point_rate is not None and not 0 < point_rate <= _MAX_RATE:
        point_rate = None
    if analog_rate is not None and not 0 <= analog_rate <= _MAX_RATE:
        analog_rate = None
    h_rate_ok = bool(np.isfinite(h_rate) and 0 < h_rate <= _MAX_RATE)
    # ezc3d 1.7: the header's rate unless POINT:RATE says otherwise
    rate = point_rate if point_rate is not None else (h_rate if h_rate_ok else None)
    if point_rate is not None and h_rate_ok and int(point_rate * 1e4) == int(h_rate * 1e4):
        rate = h_rate
    if rate is None:
        if points:
            raise UnreadableTrialError(
                f"C3D has no usable frame rate (header {h_rate}, POINT:RATE missing or invalid)",
                path=path,
                fix="set POINT:RATE to the capture rate",
            )
        rate = 0.0
    if point_rate is not None and h_rate_ok and abs(point_rate - h_rate) > 1e-3 * point_rate:
        info.append(f"header rate {h_rate:g} Hz differs from POINT:RATE {point_rate:g} Hz; POINT:RATE used")

    # analog samples per frame, as ezc3d 1.7 computes it: header word 10 unless
    # ANALOG:RATE / POINT:RATE says otherwise (a SHADOW file keeps its ratio 1)
    ratio = w[9]
    if point_rate and int(point_rate) != 0 and int((analog_rate or 0.0) / point_rate) != ratio:
        if not (ratio == 1 and "SHADOW" in groups):
            ratio = int((analog_rate or 0.0) / point_rate)
    analogs = a_used if a_used is not None else (w[2] // w[9] if w[9] else 0)
    n_analogs = analogs if ratio else 0

    # storage: POINT:SCALE (ezc3d) unless only the header's sign fits the data
    listed = [
        values_of(params[k], processor)
        for k in _continuations(params, "POINT", "SCALE")
        if params[k][0] != -1
    ]
    scales = np.concatenate(listed) if listed else np.zeros(0)
    scales = scales[np.isfinite(scales)]
    if scales.size == 0:
        scales = np.array([h_scale if np.isfinite(h_scale) and h_scale != 0 else -1.0])
    idx = np.arange(points)
    per_point = np.where(idx < scales.size, scales[np.minimum(idx, scales.size - 1)], scales[0])
    point_float = per_point < 0
    header_float = bool(h_scale < 0) if np.isfinite(h_scale) else bool(point_float.all())

    first0 = w[3] - 1 if w[3] else 0
    last0 = w[4] - 1 if (w[4] and w[3]) else w[4]
    header_frames = last0 - first0 + 1 if (w[3] or w[4]) else 0
    frames_param = count_of(num("POINT", "FRAMES"), "POINT:FRAMES")
    # beyond 65535 frames: POINT:LONG_FRAMES (a float, Vicon) or TRIAL:ACTUAL_*_FIELD (BTK)
    long_frames = num("POINT", "LONG_FRAMES")
    long_frames = int(long_frames) if long_frames and 0 < long_frames < 2**31 else None
    actual = _actual_frames(params, processor)
    rotation = "ROTATION" in groups
    avail = max(size - data_offset, 0)

    def candidate(pf: np.ndarray, analog_samples: int, analog_bytes: int):
        return (int(pf.sum()) * 16 + int((~pf).sum()) * 8 + analog_samples * analog_bytes, pf)

    # the stride ezc3d uses (analogs sized by the header's scale word), then BTK's
    # (analog samples per frame from header word 3, sized like the points), then
    # the header's storage sign for every point
    hf = np.full(points, header_float)
    layouts = [
        candidate(point_float, n_analogs * ratio, 4 if header_float else 2),
        candidate(point_float, w[2], 4 if point_float.all() else 2),
        candidate(hf, w[2], 4 if header_float else 2),
        candidate(hf, n_analogs * ratio, 4 if header_float else 2),
    ]
    layouts = [c for k, c in enumerate(layouts) if c[0] and all(c[0] != d[0] for d in layouts[:k])]
    preferred_frames = frames_param if frames_param else header_frames
    if (points or n_analogs) and not any(
        c and c > 0 for c in (preferred_frames, header_frames, actual, long_frames)
    ):
        raise UnreadableTrialError(
            f"C3D frame count is impossible (first {w[3]}, last {w[4]}, POINT:FRAMES {frames_param})",
            path=path,
            fix=_FIX,
        )
    counts = [
        c
        for c in dict.fromkeys((preferred_frames, header_frames, frames_param, actual, long_frames))
        if c and c > 0
    ]
    if not (points or n_analogs or rotation):
        preferred_frames, counts = 0, []

    chosen, truncated = None, False
    if (points or n_analogs) and layouts:
        fits = [(f, c) for c in layouts for f in counts if f * c[0] <= avail]
        exact = [(f, c) for f, c in fits if avail - f * c[0] < 512]
        pref = (preferred_frames, layouts[0])
        if pref in exact:
            chosen = pref
        elif exact:
            chosen = exact[0]
        elif pref in fits:
            chosen = pref
        elif fits:
            chosen = max(fits, key=lambda fc: fc[0] * fc[1][0])
    if chosen is None:
        if not layouts:
            if preferred_frames and (points or n_analogs):
                raise UnreadableTrialError(
                    f"C3D declares {preferred_frames} frames but no samples per frame", path=path, fix=_FIX
                )
            chosen = (0, (0, point_float))
        else:
            frames_read = avail // layouts[0][0]
            chosen = (frames_read, layouts[0])
            if points and preferred_frames and frames_read < preferred_frames:
                if frames_read == 0:
                    raise UnreadableTrialError(
                        f"truncated C3D: {preferred_frames} frames x {points} points + {n_analogs} "
                        f"analog channels need {preferred_frames * layouts[0][0]} bytes after byte "
                        f"{data_offset}, the file has {avail} (not one complete frame)",
                        path=path,
                        fix=_FIX,
                    )
                problems.append(
                    f"truncated C3D: {preferred_frames} frames declared, the data hold "
                    f"{frames_read} complete frames"
                )
                reasons.append("truncated data")
                truncated = True
    else:
        if chosen[0] != preferred_frames:
            problems.append(
                f"POINT:FRAMES/header declare {preferred_frames} frames but the data hold {chosen[0]}; "
                f"{chosen[0]} read (header frames {w[3]}..{w[4]}, POINT:FRAMES {frames_param})"
            )
            reasons.append("frame count")
        if chosen[1] is not layouts[0]:
            problems.append(
                "frame stride taken from the header (analog words, storage sign), not the parameters"
            )
            reasons.append("stride")
    frames, (frame_bytes, pf) = chosen
    declared = preferred_frames
    if pf is not point_float and points and bool(pf.all()) != bool(point_float.all()):
        problems.append("point storage (float/integer) taken from the header scale, not POINT:SCALE")
    if points and not pf.all() and (per_point[~pf] == 0).any():
        raise UnreadableTrialError("C3D integer storage with POINT:SCALE 0", path=path, fix=_FIX)
    if frames and points == 0 and n_analogs == 0 and not rotation:
        frames = 0
    # ezc3d's own hazards (it sizes arrays from these before reading)
    if frames * max(ratio, 1) > 16 * size or frames > 16 * size:
        reasons.append("analog ratio x frames beyond the file")
    if n_analogs and frames and "SHADOW" not in groups:
        for base in ("SCALE", "OFFSET"):
            n = sum(len(params[k][2]) // abs(params[k][0]) for k in _continuations(params, "ANALOG", base))
            if n < n_analogs:
                reasons.append(f"ANALOG:{base} shorter than ANALOG:USED")
    if rotation and not _rotation_ok(params, processor, frames, rate, size):
        reasons.append("ROTATION group")
    if processor == "mips":
        reasons.append("big-endian")
    return C3DLayout(
        processor=processor,
        points=points,
        frames=int(frames),
        first_frame=max(int(w[3]), 1),
        rate=float(rate),
        analogs=n_analogs,
        analog_per_frame=ratio,
        float_storage=bool(pf.all()) if points else header_float,
        header_float=header_float,
        data_offset=data_offset,
        parameters=params,
        groups=groups,
        declared_frames=int(declared),
        frame_bytes=int(frame_bytes),
        point_scales=tuple(float(-abs(x) if f else abs(x)) for x, f in zip(per_point, pf)),
        truncated=truncated,
        problems=tuple(dict.fromkeys(problems)),
        mismatches=tuple(dict.fromkeys(info)),
        ezc3d_safe=not reasons,
        unsafe_reasons=tuple(dict.fromkeys(reasons)),
    )


def _actual_frames(params, processor) -> int | None:
    """TRIAL:ACTUAL_END_FIELD - ACTUAL_START_FIELD + 1 (two u16 each, low word first), if present."""
    try:
        s = values_of(params[("TRIAL", "ACTUAL_START_FIELD")], processor)[:2].astype(np.int64) & 0xFFFF
        e = values_of(params[("TRIAL", "ACTUAL_END_FIELD")], processor)[:2].astype(np.int64) & 0xFFFF
    except (KeyError, ValueError):
        return None
    if s.size < 2 or e.size < 2:
        return None
    first, last = int(s[0] + (s[1] << 16)), int(e[0] + (e[1] << 16))
    return last - first + 1 if last >= first >= 1 else None


def _continuations(params, group: str, base: str) -> list:
    """Keys of BASE, BASE2, BASE3, ... while they exist (ezc3d concatenates them)."""
    keys, i, name = [], 2, base
    while (group, name) in params:
        keys.append((group, name))
        name, i = f"{base}{i}", i + 1
    return keys


def _rotation_ok(params, processor, frames, rate, size) -> bool:
    """ezc3d reads ROTATION:USED/DATA_START/RATIO (or RATE) unchecked and sizes by them."""

    def first(name):
        p = params.get(("ROTATION", name))
        if p is None or p[0] == -1:
            return None
        v = values_of(p, processor)
        return float(v[0]) if v.size and np.isfinite(v[0]) else None

    used, start = first("USED"), first("DATA_START")
    if used is None or start is None:
        return False
    if first("RATIO") is not None:
        ratio = first("RATIO")
    elif first("RATE") is not None and rate > 0:
        ratio = first("RATE") / rate
    else:
        return False
    return bool(
        0 <= used
        and 0 <= ratio <= 1e4
        and frames * max(ratio, 1) <= 16 * size
        and frames * ratio * used * 68 <= size
    )
