"""The project's own C3D point decoder (numpy), for every file ezc3d cannot or must not read.

:func:`decode_points` reads the 3D point block of the frames laid out by
:func:`~pipeline.io.c3d_guard.check_c3d_structure`, for Intel, DEC (VAX
F-floats converted exactly, :func:`~pipeline.io.c3d_guard.decode_floats`) and
SGI/MIPS big-endian files, float or integer storage, with ezc3d 1.7's
conventions so that both decoders give identical trials
(``tests/io/test_c3d_wild.py`` checks it on every shared file ezc3d reads):

* float storage: X, Y, Z as stored; the sample is invalid when the 4th word's
  sign bit is set (ezc3d reads the residual as the signed 16-bit half that
  holds it: the high word for Intel/MIPS, the first word for DEC);
* integer storage: ``int16 * POINT:SCALE``; invalid when the 4th word < 0.

:func:`parameters_dict` gives the parsed parameters in the shape of ezc3d's
``c3d["parameters"]`` (CHAR -> list of str, numbers -> 1-D float/int array in
file order), so the reader's marker semantics run unchanged on either source.
Everything is bounded by the file size checked in the guard.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .c3d_guard import C3DLayout, decode_floats, values_of

__all__ = ["decode_points", "parameters_dict"]

#: byte (within a 16-byte float sample) holding the sign bit of the 4th word
_SIGN_BYTE = {"intel": 15, "mips": 12, "dec": 13}


def decode_points(
    path: Path, layout: C3DLayout, frames: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz, invalid)``: ``(F, N, 3)`` float64 in the file's unit (NaN where invalid), ``(F, N)`` bool.

    ``frames`` (0-based indices) decodes only those frames (a spot check).
    """
    n, stride = layout.points, layout.frame_bytes
    f = layout.frames if frames is None else len(frames)
    if f == 0 or n == 0:
        return np.zeros((f, n, 3)), np.ones((f, n), dtype=bool)
    if frames is None:
        raw = np.fromfile(path, dtype=np.uint8, count=f * stride, offset=layout.data_offset)
    else:
        with open(path, "rb") as fh:
            parts = []
            for k in frames:
                fh.seek(layout.data_offset + int(k) * stride)
                parts.append(fh.read(stride))
        raw = np.frombuffer(b"".join(parts), dtype=np.uint8)
    raw = raw.reshape(f, stride)
    scales = np.asarray(layout.point_scales, dtype=np.float64)
    is_float = scales < 0
    width = np.where(is_float, 16, 8)
    start = np.concatenate([[0], np.cumsum(width)[:-1]])
    xyz = np.empty((f, n, 3))
    invalid = np.empty((f, n), dtype=bool)
    # runs of points with the same storage are decoded together (usually one run)
    edges = np.flatnonzero(np.diff(is_float.astype(np.int8))) + 1
    for lo, hi in zip(np.concatenate([[0], edges]), np.concatenate([edges, [n]])):
        a, b = int(start[lo]), int(start[hi - 1] + width[hi - 1])
        block = np.ascontiguousarray(raw[:, a:b])
        if is_float[lo]:
            _floats(block, f, hi - lo, layout.processor, xyz[:, lo:hi], invalid[:, lo:hi])
        else:
            _ints(block, f, hi - lo, layout.byte_order, scales[lo:hi], xyz[:, lo:hi], invalid[:, lo:hi])
    xyz[invalid] = np.nan
    return xyz, invalid


def _floats(block, f, n, processor, xyz_out, invalid_out) -> None:
    samples = block.reshape(f, n, 16)
    invalid_out[...] = (samples[:, :, _SIGN_BYTE[processor]] & 0x80) != 0
    coords = np.ascontiguousarray(samples[:, :, :12]).reshape(-1)
    with np.errstate(invalid="ignore", over="ignore"):
        xyz_out[...] = decode_floats(coords, processor).reshape(f, n, 3)


def _ints(block, f, n, order, scales, xyz_out, invalid_out) -> None:
    words = block.view(order + "i2").reshape(f, n, 4)
    invalid_out[...] = words[:, :, 3] < 0
    xyz_out[...] = words[:, :, :3].astype(np.float64) * scales[None, :, None]


def parameters_dict(layout: C3DLayout) -> dict:
    """``{GROUP: {NAME: {"type": t, "value": v}}}`` like ezc3d's, from the guard's parse."""
    out: dict = {}
    for (group, name), entry in layout.parameters.items():
        ptype, dims, data, _at = entry
        value: list[str] | np.ndarray
        if ptype == -1:
            value = _chars(data, dims)
        elif ptype in (1, 2):
            value = values_of(entry, layout.processor).astype(np.int64)
        else:
            value = values_of(entry, layout.processor)
        out.setdefault(group, {})[name] = {"type": ptype, "value": value}
    return out


def _text(b: bytes) -> str:
    try:
        s = b.decode("utf-8")
    except UnicodeDecodeError:
        s = b.decode("latin-1")
    return s.rstrip(" \x00")


def _chars(data: bytes, dims: tuple) -> list[str]:
    """A CHAR parameter as ezc3d gives it: one string per column of the first dimension."""
    if not dims:
        return [_text(data)]
    width = dims[0]
    rows = int(np.prod(dims[1:], dtype=np.int64)) if len(dims) > 1 else 1
    if width == 0:
        return [""] * rows if len(dims) > 1 else []
    return [_text(data[i * width : (i + 1) * width]) for i in range(rows)]
