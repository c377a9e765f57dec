"""TRC (Motion Analysis text trajectories): :func:`read_trc` and :func:`write_trc`.

Layout, quirks and the variants accepted (with the reader that accepts each
first): ``docs/formats.md`` (TRC section).  The reader is as lenient as
OpenSim's ``TRCFileAdapter``/``MarkerData`` and BTK's ``TRCFileIO`` together,
and never silently wrong:

* header values separated by repeated TABs or spaces (``100.0\t\t100.0``,
  ``PathFileType  4``), missing header values, PathFileType 3 (5 values);
* unit spellings ``mm``, ``millimeters``, ``m``, ``meters``, ``cm``, ... in any
  case; no unit -> inferred from the coordinate magnitudes (finding
  ``units_inferred``);
* no marker names at all (real-time exports with ``NumMarkers 0``) -> points
  named ``Unlabel#k`` as BTK does (``labels_generated``); repeated names ->
  every column kept (``duplicate_labels``);
* fewer data rows than NumFrames -> the rows present are read (``truncated``);
  cells beyond the last marker are ignored (``extra_columns``); data rows with
  a decimal comma are read (``header_mismatch`` is not used for that: the
  warning says so).

The data rows trust the data over the header counts, keep the file's Time
column, and turn every spelling of a missing sample (empty cells, ``NaN``/
``nan``/``NAN``, space-padded ``   NaN``) into NaN.  The whole data block is
parsed by the pandas C tokenizer in one call; only when that fails (text in a
number cell) does a per-cell pass run, to report the line and marker.  Memory
stays within a small multiple of the file size whatever one row holds: rows
are clipped to the named columns before parsing, and the table is bounded by
:data:`MAX_CELLS_PER_BYTE`.
"""

from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..core.errors import MarkerSetError, UnreadableTrialError
from ..core.vocabulary import Vocabulary
from .reader_base import ReadNotes, duplicates, finish_trial, read_bytes
from .trial import Trial
from .units import infer_unit_from_magnitude, metres_per_unit, parse_length_unit, unknown_unit

__all__ = ["read_trc", "write_trc"]

_XYZ_LABEL = re.compile(r"^[XYZ]\d+$", re.IGNORECASE)
_SPACES = re.compile(r"[ ]+")
_FIX_EXPORT = "re-export the trial as TRC (PathFileType 4) from the capture software"
#: at most this many parsed cells (Frame#, Time, X, Y, Z ...) per byte of file: a
#: TRC that writes its empty cells uses >= 1 byte per cell (real files 5-12 bytes);
#: the slack allows rows that omit trailing empty cells (real-time exports: ~3 bytes).
#: Bounds the float64 table to 32 bytes per byte of file.
MAX_CELLS_PER_BYTE = 4
#: more markers than any capture system tracks: a runaway row or names line (C3D's POINT:USED is a u16)
MAX_MARKERS = 10_000
#: wider tables are parsed by numpy's loadtxt: pandas spends ~2 kB per column
_PANDAS_MAX_COLUMNS = 1000
#: the generated name of point k (1-based) when a TRC names no markers (BTK's rule)
UNLABELED = "Unlabel#{}"
_NA = ["", "nan", "-nan", "+nan"]


def read_trc(path: str | Path, *, vocabulary: Vocabulary | None = None) -> Trial:
    """Read a TRC file (PathFileType 3 or 4, TAB- or space-separated).

    Returns a :class:`Trial` with positions ``(F, M, 3)`` in metres, ``time``
    ``(F,)`` from the Time column, ``first_frame`` from the first Frame# cell
    and every disagreement between header and data in ``warnings`` (and, with
    a stable code, in ``findings``).
    """
    path = Path(path)
    raw = read_bytes(path)
    size = len(raw)
    notes = ReadNotes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
        notes.append("file is not UTF-8; decoded as Latin-1")
    del raw
    # split on CR/LF only: str.splitlines() would also break at \x1c-\x1e, \x85, ...
    lines = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n").split("\n")
    del text
    head = _parse_header(lines, path, notes)
    names, lead = head["names"], head["lead"]
    rows, linenos = [], []
    for i in range(head["data_start"], len(lines)):
        if lines[i].strip():
            rows.append(lines[i])
            linenos.append(i + 1)
    del lines
    if not rows:
        raise UnreadableTrialError(
            "TRC header but no data rows", path=path, line=head["data_start"] + 1, fix=_FIX_EXPORT
        )
    # a row without TABs is space-separated: rewrite it TAB-separated (no empty cells then)
    rows = [r if "\t" in r else _SPACES.sub("\t", r.strip()) for r in rows]
    counts = [r.count("\t") for r in rows]
    widest = max(counts) + 1
    m = _marker_count(names, head, widest, lead, path, notes, widest_line=linenos[int(np.argmax(counts))])
    ncols = lead + 3 * m
    if len(rows) * (ncols + 1) > max(1 << 20, MAX_CELLS_PER_BYTE * size):
        raise UnreadableTrialError(
            f"{len(rows)} data rows x {ncols} columns is far more than a {size}-byte file can hold "
            "(a corrupt header, a runaway row, or rows that omit most of their empty cells)",
            path=path,
            fix=_FIX_EXPORT,
        )
    extra_rows = _clip_rows(rows, counts, ncols)
    width = min(widest, ncols + 1)
    table, comma = _parse_fast(rows, width), False
    if table is None:
        table, comma = _parse_comma(rows, width), True
    if table is None:
        table, comma = _parse_slow(rows, linenos, ncols, names, lead, path), False
    if comma:
        notes.append("numbers use a decimal comma (1234,5); read as decimals")
    _row_warnings(counts, table, ncols, extra_rows, notes)
    n_frames = table.shape[0]
    if table.shape[1] < ncols:  # every row shorter than the marker columns
        table = np.concatenate([table, np.full((n_frames, ncols - table.shape[1]), np.nan)], axis=1)
    frames = table[:, 0].copy()
    time_col = table[:, 1].copy() if lead == 2 else None
    xyz = table[:, lead:ncols].copy().reshape(n_frames, m, 3)
    del table
    bad = ~np.isfinite(xyz) & ~np.isnan(xyz)
    if bad.any():
        notes.append(f"{int(bad.sum())} infinite coordinate(s) treated as missing")
        xyz[bad] = np.nan
    nan = np.isnan(xyz)
    partial = nan.any(axis=2) & ~nan.all(axis=2)
    if partial.any():
        notes.append(f"{int(partial.sum())} sample(s) had only some of X/Y/Z; treated as missing")
        xyz[partial] = np.nan

    units, factor = _units(head["header"].get("units", ""), xyz, path, notes)
    xyz *= factor

    first_frame = _first_frame(frames, notes)
    time = _time_column(time_col, notes)
    rate = _rate(head["header"], time, n_frames, path, notes)
    _count_warnings(head["declared"], n_frames, len(names), m, notes)
    meta = {
        "header": dict(head["header_raw"]),
        "path_file_type": head["file_type"],
        "source_name": head["source_name"],
        "frame_numbers": frames,
    }
    return finish_trial(
        path=path,
        fmt="trc",
        names=head["all_names"],
        positions=xyz,
        rate=rate,
        first_frame=first_frame,
        units=units,
        vocabulary=vocabulary,
        time=time,
        warnings=notes,
        metadata=meta,
    )


# --------------------------------------------------------------------------- header
def _cells(line: str) -> list[str]:
    """Stripped cells of a header line: TAB-separated if it has a TAB, else whitespace."""
    parts = line.split("\t") if "\t" in line else line.split()
    return [c.strip() for c in parts]


def _pair_header(keys_line: str, values_line: str, notes: ReadNotes) -> dict[str, str]:
    """Header key -> value text, for every way writers lay out lines 2 and 3.

    OpenSim's TRCFileAdapter drops the empty cells of both lines and pairs the
    rest in order, so values separated by repeated TABs (``100.0\t\t100.0``)
    line up; when the counts then differ, a value cell left empty under its
    key (``100\t\t5``) is a missing value (BTK pairs cells by position).
    """
    kcells, vcells = _cells(keys_line), _cells(values_line)
    keys = [k for k in kcells if k]
    values = [v for v in vcells if v]
    if len(values) == len(keys):
        return dict(zip(keys, values))
    if len(vcells) >= len(kcells) - 1 and len(values) < len(keys):
        # positional: the value under each key's cell (a trailing empty cell may be cut)
        out = {k: (vcells[i] if i < len(vcells) else "") for i, k in enumerate(kcells) if k}
    else:
        out = {k: (values[i] if i < len(values) else "") for i, k in enumerate(keys)}
    missing = [k for k, v in out.items() if not v]
    if missing:
        notes.find(
            "header_mismatch",
            f"TRC header line 3 has no value for {', '.join(missing)}",
            missing_values=missing,
        )
    if len(values) > len(keys):
        notes.find(
            "header_mismatch",
            f"TRC header line 3 has {len(values)} values for {len(keys)} keys; the extra values were ignored",
            keys=len(keys),
            values=len(values),
        )
    return {k: v for k, v in out.items() if v}


def _parse_header(lines: list[str], path: Path, notes: ReadNotes) -> dict:
    if not lines or not lines[0].strip().lower().startswith("pathfiletype"):
        raise UnreadableTrialError(
            "not a TRC file: line 1 must start with 'PathFileType'", path=path, line=1, fix=_FIX_EXPORT
        )
    if len(lines) < 4 or not lines[2].strip():
        raise UnreadableTrialError(
            f"TRC header is cut short ({min(len(lines), 2)} header line(s) before the marker names; "
            "needs PathFileType, keys, values, names)",
            path=path,
            line=min(len(lines), 3),
            fix=_FIX_EXPORT,
        )
    first = lines[0].replace("\t", " ").split()
    file_type = first[1] if len(first) > 1 else ""
    if file_type not in ("3", "4"):
        notes.append(f"PathFileType {file_type!r} is neither 3 nor 4; read as 4")
    source_name = " ".join(first[3:])
    header_raw = _pair_header(lines[1], lines[2], notes)
    header = {k.lower(): v for k, v in header_raw.items()}
    keys = {k.lower() for k in _cells(lines[1]) if k}
    if not {"datarate", "numframes", "nummarkers", "units", "camerarate"} & keys:
        raise UnreadableTrialError(
            "TRC line 2 does not name the header fields (DataRate, CameraRate, NumFrames, "
            "NumMarkers, Units, ...)",
            path=path,
            line=2,
            fix=_FIX_EXPORT,
        )
    label_cells = _cells(lines[3])
    if not label_cells or label_cells[0].lower().replace(" ", "") not in ("frame#", "frame", "frames"):
        raise UnreadableTrialError(
            "TRC line 4 must start with 'Frame#' then 'Time' and the marker names",
            path=path,
            line=4,
            fix=_FIX_EXPORT,
        )
    lead = 2 if len(label_cells) > 1 and label_cells[1].lower() == "time" else 1
    if lead == 1:
        notes.append("no Time column; times derived from frame numbers and DataRate")
    # names sit in the X column of their triple, but some writers shift them by a
    # cell (std_walking2_markers.trc): take the non-empty cells in order
    names = [c for c in label_cells[lead:] if c]
    data_start = 4
    if len(lines) > 4:
        c = [x for x in _cells(lines[4]) if x]
        if c and _XYZ_LABEL.match(c[0]):
            data_start = 5
    declared = {key: _declared_count(header, key, path, notes) for key in ("numframes", "nummarkers")}
    return {
        "file_type": file_type,
        "source_name": source_name,
        "header": header,
        "header_raw": header_raw,
        "names": names,
        "all_names": names,
        "lead": lead,
        "data_start": data_start,
        "declared": declared,
    }


def _declared_count(header: dict, key: str, path: Path, notes: ReadNotes) -> int | None:
    """NumFrames/NumMarkers as an int; None if absent or not a number (warned).

    A number that is not a finite non-negative integer (``inf``, ``-3``,
    ``1e400``, ``2.5``) is a corrupt header: the project's error, not Python's.
    """
    text = header.get(key)
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        notes.append(f"header {key} {text!r} is not a number; ignored")
        return None
    if not (np.isfinite(value) and value >= 0 and value == int(value)):
        raise UnreadableTrialError(
            f"header {key} = {text!r} is not a count",
            path=path,
            line=3,
            fix=f"correct {key} on line 3 (the number of {key[3:]}) or re-export the trial",
        )
    return int(value)


def _marker_count(names, head, widest: int, lead: int, path: Path, notes: ReadNotes, widest_line: int) -> int:
    """M: the named markers, plus unnamed ones the header declares and the rows hold.

    A TRC with no names at all (``NumMarkers 0`` real-time exports) gets one
    point per X/Y/Z triple of its widest row, named ``Unlabel#k`` (BTK).
    More than :data:`MAX_MARKERS` is a corrupt names line or a runaway row.
    """
    in_rows = max(0, (widest - lead) // 3)
    declared = head["declared"]["nummarkers"] or 0
    n = len(names)
    want = in_rows if n == 0 else max(n, min(declared, in_rows))
    if want > MAX_MARKERS:
        named = want == n
        raise UnreadableTrialError(
            f"{want} markers ({'named on line 4' if named else f'line {widest_line} holds {widest} cells'}) "
            f"is more than any marker set (at most {MAX_MARKERS}); the file is corrupt",
            path=path,
            line=4 if named else widest_line,
            fix=_FIX_EXPORT,
        )
    if want > n:
        taken = set(names)
        extra: list[str] = []
        k = n
        while len(extra) < want - n:
            k += 1
            if UNLABELED.format(k) not in taken:
                extra.append(UNLABELED.format(k))
        head["all_names"] = names + extra
        notes.find(
            "labels_generated",
            f"{want - n} point(s) without a name on line 4 named {extra[0]}..{extra[-1]}"
            + (" (the file names no markers)" if n == 0 else ""),
            count=want - n,
            names=tuple(extra),
        )
    if want == 0:
        raise UnreadableTrialError(
            "no marker names on line 4 and no marker columns in the data rows",
            path=path,
            line=4,
            fix=_FIX_EXPORT,
        )
    return want


# --------------------------------------------------------------------------- data
def _clip_rows(rows: list[str], counts: list[int], ncols: int) -> int:
    """Cut rows with more than ``ncols + 1`` cells (in place); how many carried values there.

    The cut keeps the first ``ncols`` cells and, if anything followed, a
    ``1`` flag cell, so a runaway row costs no more memory than a normal one.
    """
    extra = 0
    for i, c in enumerate(counts):
        if c > ncols:
            parts = rows[i].split("\t", ncols)
            rest = parts.pop()
            flag = rest.replace("\t", "").strip() != ""
            extra += flag
            rows[i] = "\t".join(parts) + ("\t1" if flag else "\t")
            counts[i] = ncols
    return extra


def _fold(block: str) -> str:
    # spaces carry no meaning in TAB-separated cells; lower-casing folds NaN spellings
    if " " in block:
        block = block.replace(" ", "")
    return block.lower()


def _read_table(block: str, width: int, decimal: str) -> np.ndarray:
    df = pd.read_csv(
        io.StringIO(block),
        sep="\t",
        header=None,
        names=range(width),
        dtype=np.float64,
        engine="c",
        quoting=csv.QUOTE_NONE,
        keep_default_na=False,
        na_values=_NA,
        skip_blank_lines=False,
        decimal=decimal,
    )
    return df.to_numpy(dtype=np.float64)


_EMPTY_CELL = re.compile(r"(?<![^\t\n])(?=\t|\n|$)")


def _parse_wide(rows: list[str], width: int) -> np.ndarray | None:
    """Like :func:`_parse_fast` for tables too wide for pandas: numpy's C loadtxt.

    Rows are padded to ``width`` cells and empty cells spelled ``nan`` first.
    """
    padded = [r + "\t" * (width - 1 - r.count("\t")) for r in rows]
    block = _EMPTY_CELL.sub("nan", _fold("\n".join(padded)))
    try:
        table = np.loadtxt(io.StringIO(block), delimiter="\t", dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return None
    return table if table.shape == (len(rows), width) else None


def _parse_fast(rows: list[str], width: int) -> np.ndarray | None:
    """All rows at once through pandas' C parser; None if any cell is not a number.

    Returns ``(F, width)``; rows shorter than ``width`` are padded with NaN.
    """
    if width > _PANDAS_MAX_COLUMNS:
        return _parse_wide(rows, width)
    try:
        table = _read_table(_fold("\n".join(rows)), width, ".")
    except (ValueError, pd.errors.ParserError):
        return None
    return table if table.shape[0] == len(rows) else None


def _parse_comma(rows: list[str], width: int) -> np.ndarray | None:
    """Rows written with a decimal comma (``1234,56``, European locales); None if not that."""
    block = "\n".join(rows)
    if "," not in block or "." in block:
        return None
    try:
        table = _read_table(_fold(block), width, ",")
    except (ValueError, pd.errors.ParserError):
        return None
    return table if table.shape[0] == len(rows) else None


def _parse_slow(rows, linenos, ncols, names, lead, path) -> np.ndarray:
    """Cell by cell, to name the line and marker of a cell that is not a number."""
    out = np.full((len(rows), ncols), np.nan)
    extra = np.zeros(len(rows), dtype=bool)
    for r, (row, lineno) in enumerate(zip(rows, linenos)):
        cells = row.split("\t")
        extra[r] = any(c.strip() for c in cells[ncols:])
        for j, cell in enumerate(cells[:ncols]):
            cell = cell.strip()
            if not cell:
                continue
            try:
                out[r, j] = float(cell)
            except ValueError:
                where = (
                    "the Frame# column"
                    if j == 0
                    else "the Time column"
                    if j < lead
                    else f"the {'XYZ'[(j - lead) % 3]} column"
                )
                k = (j - lead) // 3
                raise UnreadableTrialError(
                    f"cell {cell!r} in {where} (column {j + 1}) is not a number",
                    path=path,
                    line=lineno,
                    marker=names[k] if j >= lead and k < len(names) else None,
                    fix="fix or delete that cell; missing samples are empty cells or NaN",
                ) from None
    # an extra column flags rows that carried data beyond the named markers
    return np.concatenate([out, np.where(extra, 1.0, np.nan)[:, None]], axis=1)


def _row_warnings(counts, table, ncols, clipped: int, notes: ReadNotes) -> None:
    short = sum(1 for c in counts if c + 1 < ncols)
    if short:
        notes.append(
            f"{short} data row(s) have fewer cells than Frame#/Time + 3 x markers; "
            "the missing cells are treated as missing samples"
        )
    if table.shape[1] > ncols:
        n = int(np.isfinite(table[:, ncols:]).any(axis=1).sum())
        if n:
            notes.find(
                "extra_columns",
                f"{n} data row(s) have values beyond the last named marker; "
                "ignored (more data columns than marker names)",
                rows=n,
            )


def _units(text: str, xyz: np.ndarray, path: Path, notes: ReadNotes) -> tuple[str, float]:
    text = text.strip()
    if not text:
        unit = infer_unit_from_magnitude(xyz)
        notes.find(
            "units_inferred",
            f"no Units in the header; inferred {unit!r} from the coordinate magnitudes",
            unit=unit,
            reason="missing",
        )
        return unit, metres_per_unit(unit)
    hit = parse_length_unit(text)
    if hit is None:
        raise unknown_unit(text, path=path)
    symbol, factor, standard = hit
    if not standard:
        notes.find("units_spelling", f"Units {text!r} read as {symbol!r}", raw=text, unit=symbol)
    return symbol, factor


def _first_frame(frames: np.ndarray, notes: ReadNotes) -> int:
    if not np.isfinite(frames).all():
        notes.append("Frame# column has empty or non-numeric cells; first frame set to 1")
        return 1
    if frames.size > 1 and not np.all(np.diff(frames) == 1):
        notes.append("frame numbers are not consecutive; the Time column gives the timing")
    first = float(frames[0])
    if not (1 <= first < 2**31) or first != int(first):
        notes.append(f"first frame number {first:g} is not a positive integer; set to 1")
        return 1
    return int(first)


def _time_column(t: np.ndarray | None, notes: ReadNotes) -> np.ndarray | None:
    if t is None:
        return None
    if not np.isfinite(t).all():
        notes.append("Time column has empty or non-numeric cells; ignored")
        return None
    if t.size > 1 and not np.all(np.diff(t) > 0):
        notes.append("Time column is not strictly increasing")
    return t


def _header_rate(header: dict, key: str) -> float | None:
    try:
        rate = float(header.get(key, ""))
    except ValueError:
        return None
    return rate if np.isfinite(rate) and 0 < rate < 1e7 else None


def _rate(header: dict, time, n_frames: int, path: Path, notes: ReadNotes) -> float:
    """DataRate from the header unless the Time column contradicts it (then the column wins)."""
    text = header.get("datarate", "")
    header_rate = _header_rate(header, "datarate")
    col_rate = None
    if time is not None and n_frames > 1:
        dt = float(np.median(np.diff(time)))
        if dt > 0:
            col_rate = float(f"{1.0 / dt:.6g}")
    if header_rate is None:
        if col_rate is not None:
            notes.find(
                "header_mismatch",
                f"DataRate {text!r} unusable; {col_rate:g} Hz taken from the Time column",
                rate=col_rate,
            )
            return col_rate
        camera = _header_rate(header, "camerarate")
        if camera is None:
            raise UnreadableTrialError(
                f"no usable DataRate ({text!r}) and no Time column to derive it from",
                path=path,
                line=3,
                fix="write the frame rate in the DataRate field",
            )
        notes.find(
            "header_mismatch", f"DataRate {text!r} unusable; CameraRate {camera:g} Hz used", rate=camera
        )
        return camera
    if col_rate is not None:
        expected = time[0] + np.arange(n_frames) / header_rate
        # disagreement = the column drifts more than half a frame from DataRate
        if float(np.max(np.abs(time - expected))) > 0.5 / header_rate:
            notes.find(
                "header_mismatch",
                f"DataRate {header_rate:g} Hz disagrees with the Time column (median step "
                f"{1.0 / col_rate:g} s = {col_rate:g} Hz); using {col_rate:g} Hz and keeping "
                "the Time column",
                header_rate=header_rate,
                rate=col_rate,
            )
            return col_rate
    return header_rate


def _count_warnings(declared: dict, n_frames: int, n_names: int, n_markers: int, notes: ReadNotes) -> None:
    frames = declared.get("numframes")
    if frames is not None and frames > n_frames:
        notes.find(
            "truncated",
            f"header says frames = {frames} but the file has {n_frames} data rows "
            f"(truncated?); the {n_frames} rows present were read",
            declared_frames=frames,
            frames=n_frames,
        )
    elif frames is not None and frames != n_frames:
        notes.find(
            "header_mismatch",
            f"header says frames = {frames} but the file has {n_frames} data rows; using the file's {n_frames}",
            declared_frames=frames,
            frames=n_frames,
        )
    markers = declared.get("nummarkers")
    if markers is not None and markers != n_markers and not (markers == 0 and n_names == 0):
        notes.find(
            "header_mismatch",
            f"header says markers = {markers} but the file has {n_names} marker names; "
            f"using {n_markers} markers",
            declared_markers=markers,
            markers=n_markers,
        )


# --------------------------------------------------------------------------- writer
def write_trc(path: str | Path, trial: Trial, *, units: str = "mm", precision: int | None = None) -> Path:
    """Write ``trial`` as a TAB-separated PathFileType 4 TRC that OpenSim and BTK read.

    Coordinates are written in ``units`` with ``precision`` decimals (default:
    1 nm resolution, 6 decimals in mm); missing samples as ``NaN`` (OpenSim's
    TRCFileAdapter reads any non-number as NaN).  Frame numbers run from
    ``trial.first_frame``; times are ``trial.times()``.  Returns the path.
    """
    path = Path(path)
    factor = metres_per_unit(units, path=path)
    if precision is None:
        precision = max(0, 9 + int(round(np.log10(factor))))
    for n in trial.names:
        if not n or any(ch in n for ch in "\t\r\n"):
            raise MarkerSetError(
                f"marker name {n!r} cannot be written to a TRC",
                path=path,
                marker=n,
                fix="rename it (no TABs or line breaks, not empty)",
            )
    dup = duplicates(trial.names)
    if dup:
        raise MarkerSetError(
            f"duplicate marker name(s) {dup}",
            path=path,
            marker=dup[0],
            fix="make the marker names unique before writing",
        )
    f, m = trial.n_frames, trial.n_markers
    rate = f"{trial.rate:.10g}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{f}\t{m}\t{units}\t{rate}\t{trial.first_frame}\t{f}",
        "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in trial.names),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)),
        "",
    ]
    table = np.empty((f, 2 + 3 * m))
    table[:, 0] = trial.first_frame + np.arange(f)
    table[:, 1] = trial.times()
    table[:, 2:] = (trial.positions / factor).reshape(f, 3 * m)
    row = "%d\t%.6f" + f"\t%.{precision}f" * (3 * m) + "\n"
    body = "".join(row % tuple(r) for r in table.tolist()).replace("nan", "NaN")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n" + body)
    os.replace(tmp, path)
    return path
