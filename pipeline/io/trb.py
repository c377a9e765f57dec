"""TRB (Motion Analysis binary trajectories): :func:`read_trb`.

The format is undocumented; the layout implemented here is BTK's reverse
engineering (BTKCore ``Code/IO/btkTRBFileIO.cpp``) checked byte by byte on
the four shared files -- see ``docs/formats.md`` (TRB section):

* magic ``00 00 00 00 FF FF FF FF``; bytes 8-11 the data address in 4-byte
  words as two little-endian u16, **high word first**;
* header blocks ``u16 key, u16 size, size x 4 bytes`` up to the data address:
  0x0103 data rate (f32), 0x0104 camera rate, 0x0105 first time, 0x010C one
  marker (u16 index, u16 colour, NUL-terminated label), 0x010D one link;
* one block per frame: ``0, 0, 0x0600, frame number, length in words
  (including this 12-byte header), 0`` as u16, then ``(length*4-12)/24``
  records ``u16 marker index, u16 0, f32 X Y Z residual, u32 camera mask``.
  Only visible markers have a record; the others are missing (NaN).

No field gives the length unit: millimetres are assumed (as BTK does) and
the assumption is recorded in ``Trial.warnings``.  Every count read from the
file is checked against the file size before anything is allocated.  Repeated
labels keep every column (``R.Knee``, ``R.Knee#2``; finding ``duplicate_labels``).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..core.errors import UnreadableTrialError
from ..core.vocabulary import Vocabulary
from .reader_base import ReadNotes, check_cells, finish_trial, read_bytes
from .trial import Trial

__all__ = ["read_trb"]

MAGIC = b"\x00\x00\x00\x00\xff\xff\xff\xff"
KEY_RATE, KEY_CAMERA_RATE, KEY_FIRST_TIME = 0x0103, 0x0104, 0x0105
KEY_MARKER, KEY_LINK = 0x010C, 0x010D
FRAME_KEY = 0x0600
#: one marker record of a frame block
RECORD = np.dtype(
    [("index", "<u2"), ("pad", "<u2"), ("xyz", "<f4", (3,)), ("residual", "<f4"), ("mask", "<u4")]
)
_FIX = "re-export the trial from Cortex/EVaRT (the TRB file is damaged)"


def read_trb(path: str | Path, *, vocabulary: Vocabulary | None = None) -> Trial:
    """Read a TRB file: positions ``(F, M, 3)`` metres (mm assumed), NaN where not seen.

    ``metadata`` holds ``residuals`` ``(F, M)`` (NaN where missing),
    ``camera_masks`` ``(F, M)`` uint32 (0 where missing), ``camera_rate``,
    ``links`` (marker index pairs) and the raw header values.
    """
    path = Path(path)
    buf = read_bytes(path)
    size = len(buf)
    if not buf.startswith(MAGIC):
        raise UnreadableTrialError(
            "not a TRB file (missing the 00000000 FFFFFFFF magic)", path=path, fix=_FIX
        )
    if size < 12:
        raise UnreadableTrialError(f"truncated TRB: {size} bytes, no header", path=path, fix=_FIX)
    hi, lo = struct.unpack_from("<HH", buf, 8)
    data_at = (hi << 16 | lo) * 4
    if not 12 <= data_at <= size:
        raise UnreadableTrialError(
            f"TRB data address {data_at} lies outside the {size}-byte file (truncated or corrupt)",
            path=path,
            fix=_FIX,
        )
    warnings = ReadNotes(["TRB files carry no length unit; millimetres assumed (as BTK does)"])
    header, markers, links = _header_blocks(buf, data_at, path)
    rate = header.get(KEY_RATE)
    if rate is None or not np.isfinite(rate) or not 0 < rate < 1e6:
        raise UnreadableTrialError(
            f"TRB data rate (key 0x0103) is missing or invalid: {rate}", path=path, fix=_FIX
        )
    if not markers:
        raise UnreadableTrialError("TRB file has no marker labels (no 0x010C blocks)", path=path, fix=_FIX)
    indices = [i for i, _ in markers]
    names = [n for _, n in markers]
    if len(set(indices)) != len(indices):
        raise UnreadableTrialError("two TRB marker labels share one marker index", path=path, fix=_FIX)

    frame_no, offsets, counts, cut = _frame_blocks(buf, data_at, path)
    if cut is not None:
        warnings.find(
            "truncated",
            f"truncated TRB: {cut}; the {frame_no.size} complete frame block(s) before it were read",
            frames=int(frame_no.size),
            cut_at=cut,
        )
    records = _gather(buf, offsets, counts)
    rec_frame = np.repeat(frame_no, counts)

    # marker index (1-based, u16) -> column; unknown indices become extra points
    # named like BTK's "uname*<index>"
    column = np.full(65536, -1, dtype=np.int64)
    column[np.asarray(indices, dtype=np.int64)] = np.arange(len(indices))
    unknown = np.unique(records["index"][column[records["index"]] < 0])
    if unknown.size:
        column[unknown] = len(names) + np.arange(unknown.size)
        names += [f"uname*{int(i)}" for i in unknown]
        warnings.find(
            "labels_generated",
            f"{unknown.size} marker index(es) {unknown.tolist()[:10]} have no "
            "label in the header; kept as 'uname*<index>'",
            count=int(unknown.size),
            names=tuple(names[-unknown.size :]),
        )
    n_frames = int(frame_no.max()) if frame_no.size else 0
    if n_frames == 0:
        raise UnreadableTrialError("TRB file has no frames", path=path, fix=_FIX)
    m = len(names)
    check_cells(path, n_frames, m, size)
    present = np.zeros(n_frames, dtype=bool)
    present[frame_no - 1] = True
    if not present.all():
        warnings.append(
            f"{int((~present).sum())} frame number(s) have no frame block; all markers missing there"
        )
    # frames ascend and records ascend by marker within a frame in real files, so
    # duplicates are checked by sorting only when that order is broken
    if not np.all(np.diff(frame_no) > 0) and np.unique(frame_no).size != frame_no.size:
        warnings.append("some frame numbers occur in more than one block; the last one wins")

    f_idx = rec_frame - 1
    m_idx = column[records["index"]]
    pair = f_idx * m + m_idx
    if not np.all(np.diff(pair) > 0) and np.unique(pair).size != pair.size:
        warnings.append("a marker has more than one record in a frame; the last one wins")
    with np.errstate(invalid="ignore"):  # signalling NaNs in corrupt files
        xyz = records["xyz"].astype(np.float64)
    ok = np.isfinite(xyz).all(axis=1)
    if not ok.all():
        warnings.append(f"{int((~ok).sum())} record(s) with non-finite coordinates treated as missing")
    positions = np.full((n_frames, m, 3), np.nan)
    positions[f_idx[ok], m_idx[ok]] = xyz[ok] * 1e-3
    residuals = np.full((n_frames, m), np.nan)
    with np.errstate(invalid="ignore"):  # signalling NaNs in corrupt files
        residuals[f_idx[ok], m_idx[ok]] = records["residual"][ok]
    masks = np.zeros((n_frames, m), dtype=np.uint32)
    masks[f_idx[ok], m_idx[ok]] = records["mask"][ok]

    first_time = header.get(KEY_FIRST_TIME, 0.0)
    first_frame = 1
    if np.isfinite(first_time) and 0 <= first_time * rate < 1e7:
        first_frame = int(first_time * rate) + 1  # BTK's rule
    else:
        warnings.append(f"TRB first time {first_time!r} is invalid; first frame set to 1")
    meta = {
        "residuals": residuals,
        "camera_masks": masks,
        "camera_rate": header.get(KEY_CAMERA_RATE),
        "first_time": first_time,
        "links": tuple(links),
        "marker_indices": tuple(indices),
    }
    return finish_trial(
        path=path,
        fmt="trb",
        names=names,
        positions=positions,
        rate=rate,
        first_frame=first_frame,
        units="mm",
        vocabulary=vocabulary,
        warnings=warnings,
        metadata=meta,
    )


def _header_blocks(buf: bytes, data_at: int, path: Path):
    """Key/size blocks from byte 12 to the data address: scalars, markers, links."""
    header: dict[int, float] = {}
    markers: list[tuple[int, str]] = []
    links: list[tuple[int, int, int]] = []
    pos = 12
    while pos + 4 <= data_at:
        key, nwords = struct.unpack_from("<HH", buf, pos)
        end = pos + 4 + 4 * nwords
        if end > data_at:
            raise UnreadableTrialError(
                f"TRB header block 0x{key:04X} at byte {pos} runs past the data address {data_at}",
                path=path,
                fix=_FIX,
            )
        if key in (KEY_RATE, KEY_CAMERA_RATE, KEY_FIRST_TIME) and nwords >= 1:
            header[key] = float(struct.unpack_from("<f", buf, pos + 4)[0])
        elif key == KEY_MARKER:
            if nwords < 1:
                raise UnreadableTrialError(f"TRB marker block at byte {pos} is empty", path=path, fix=_FIX)
            index, _colour = struct.unpack_from("<HH", buf, pos + 4)
            label = buf[pos + 8 : end].split(b"\x00", 1)[0].decode("latin-1").strip()
            if index == 0 or not label:
                raise UnreadableTrialError(
                    f"TRB marker block at byte {pos} has index {index} and label {label!r}",
                    path=path,
                    fix=_FIX,
                )
            markers.append((index, label))
        elif key == KEY_LINK and nwords >= 2:
            links.append(struct.unpack_from("<HHH", buf, pos + 4))
        pos = end
    return header, markers, links


def _frame_blocks(buf: bytes, data_at: int, path: Path):
    """Walk the frame blocks: frame numbers, record offsets, record counts, where the file is cut.

    A last block cut short by the end of the file (a truncated copy) ends the
    walk: the complete blocks before it are kept and the cut is described
    (None when the file ends on a block boundary).  A file without one
    complete block raises.
    """
    size = len(buf)
    frame_no, offsets, counts = [], [], []
    pos = data_at
    cut = None
    unpack = struct.Struct("<6H").unpack_from
    while pos < size:
        if pos + 12 > size:
            cut = f"frame block at byte {pos} is cut short ({size - pos} of 12 header bytes)"
            break
        z0, z1, key, frame, nwords, _z = unpack(buf, pos)
        nbytes = 4 * nwords
        if z0 or z1 or key != FRAME_KEY or nbytes < 12 or (nbytes - 12) % 24:
            raise UnreadableTrialError(
                f"corrupt TRB frame block at byte {pos} (key 0x{key:04X}, length {nwords} words)",
                path=path,
                fix=_FIX,
            )
        if frame == 0:
            raise UnreadableTrialError(
                f"TRB frame block at byte {pos} has frame number 0", path=path, fix=_FIX
            )
        if pos + nbytes > size:
            cut = f"frame {frame} needs {nbytes} bytes at byte {pos}, the file ends at {size}"
            break
        frame_no.append(frame)
        offsets.append(pos + 12)
        counts.append((nbytes - 12) // 24)
        pos += nbytes
    if cut is not None and not frame_no:
        raise UnreadableTrialError(f"truncated TRB: {cut} (no complete frame)", path=path, fix=_FIX)
    return (
        np.asarray(frame_no, dtype=np.int64),
        np.asarray(offsets, dtype=np.int64),
        np.asarray(counts, dtype=np.int64),
        cut,
    )


def _gather(buf: bytes, offsets: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """All marker records of all frames as one structured array (one copy, no per-record loop)."""
    if counts.sum() == 0:
        return np.zeros(0, dtype=RECORD)
    joined = b"".join(buf[o : o + 24 * c] for o, c in zip(offsets.tolist(), counts.tolist()) if c)
    return np.frombuffer(joined, dtype=RECORD)
