"""Motion files: OpenSim ``.mot``/``.sto`` and SIMM ``.mot`` -- read and write.

Read (notes/FORMATS.md §4; OpenSim ``Storage::parseHeaders`` and ``STOFileAdapter``):

* legacy OpenSim Storage (``version=1``; what the IK tool writes): ``name``,
  ``version``, ``nRows``, ``nColumns`` (time included), ``inDegrees=yes|no``, free
  text, ``endheader``; a TAB-separated label row starting with ``time``; rows of
  numbers;
* SIMM motion (no ``version`` line): ``name``, ``datacolumns``, ``datarows``,
  ``range t0 t1``, ``otherdata``, ... ``endheader``; no version means **degrees**
  (OpenSim's rule for version-0 ``.mot``); column names may repeat (two force
  plates write ``ground_force_vx`` twice) and are kept in order; lines may end in
  (many) TABs;
* new-style STO (``version=3``): ``key=value`` metadata (``inDegrees``,
  ``DataType`` -- only ``double`` is supported), ``endheader``.

Write: :func:`write_mot` (legacy OpenSim, version 1, what the IK tool writes, rows
``%16.8f`` joined by TABs), :func:`write_sto` (new-style version 3, the
``TimeSeriesTable`` format, numbers as the shortest exact decimal so a round trip
is lossless) and :func:`write_simm_mot` (SIMM layout, FORMATS.md §4.3, ``%f``).
All three load in ``opensim.Storage`` and ``opensim.TimeSeriesTable``.  :meth:`Motion.from_coordinates` builds a motion from
``q (F, C)`` in radians/metres, converting rotational columns to degrees.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from ..core.atomic import atomic_write_text
from ..core.errors import ModelError, UnreadableTrialError


class _Coordinates(Protocol):
    """What a motion needs of a model (io sits below pipeline.model, so no import of it):
    ``name`` and ``coordinates``, each with ``.name`` and ``.kind`` ("rotational" or not)."""

    name: str
    coordinates: Sequence[Any]


__all__ = ["Motion", "read_motion", "write_mot", "write_sto", "write_simm_mot"]

_ROWS = ("nrows", "nr", "datarows")
_COLS = ("ncolumns", "nc", "datacolumns")
_SIMM_KEYS = {
    "range",
    "wrap",
    "event",
    "event_color",
    "enforce_loops",
    "enforce_constraints",
    "calc_derivatives",
    "otherdata",
    "x_column",
    "cursor",
}


@dataclass(frozen=True, eq=False)
class Motion:
    """A table of time series as read from (or to be written to) a motion file.

    ``time (F,)`` seconds; ``names`` the N data column labels (time excluded;
    duplicates kept in file order); ``values (F, N)`` as stored in the file
    (degrees for rotational coordinates when ``in_degrees``); ``header`` the
    header entries (lower-cased keys, e.g. ``{"version": "1", "nrows": "211"}``);
    ``style`` is ``"opensim"`` (legacy v1), ``"sto"`` (v3) or ``"simm"`` (no
    version line); ``warnings`` what the reader noticed (row counts that disagree
    with the header, ...).
    """

    time: np.ndarray
    names: tuple[str, ...]
    values: np.ndarray
    in_degrees: bool
    name: str = "Coordinates"
    header: Mapping[str, str] = field(default_factory=dict)
    style: str = "opensim"
    path: Path | None = None
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        t, v = self.time, self.values
        if t.ndim != 1 or v.ndim != 2 or v.shape != (t.shape[0], len(self.names)):
            raise ValueError(
                f"time (F,) and values (F, {len(self.names)}) expected, got {t.shape} and {v.shape}"
            )

    @property
    def n_frames(self) -> int:
        return int(self.time.shape[0])

    def column(self, name: str) -> np.ndarray:
        """``(F,)`` values of the first column called ``name``, as stored."""
        try:
            return self.values[:, self.names.index(name)]
        except ValueError:
            raise KeyError(f"no column {name!r} in {self.path or 'motion'}") from None

    def to_frame(self) -> pd.DataFrame:
        """A pandas DataFrame indexed by ``time`` (duplicate column names kept)."""
        return pd.DataFrame(self.values, index=pd.Index(self.time, name="time"), columns=list(self.names))

    def coordinate_values(self, model: _Coordinates) -> np.ndarray:
        """``q (F, C)`` in ``model.coordinates`` order, radians and metres.

        Rotational columns are converted from degrees when ``in_degrees``.  A model
        coordinate missing from the file, or present twice, raises ModelError.
        """
        missing = [c.name for c in model.coordinates if c.name not in self.names]
        twice = [c.name for c in model.coordinates if self.names.count(c.name) > 1]
        if missing or twice:
            raise ModelError(
                f"motion {self.path or ''} does not match model {model.name!r}: "
                + (f"missing coordinates {missing}" if missing else "")
                + ("; " if missing and twice else "")
                + (f"duplicate columns {twice}" if twice else ""),
                path=self.path,
                fix="use a motion written for this model",
            )
        q = np.stack([self.column(c.name) for c in model.coordinates], axis=1).astype(np.float64)
        if self.in_degrees:
            rot = np.array([c.kind == "rotational" for c in model.coordinates])
            q[:, rot] *= math.pi / 180.0
        return q

    @staticmethod
    def from_coordinates(
        model: _Coordinates, time: Sequence[float], q: np.ndarray, *, name: str = "Coordinates"
    ) -> Motion:
        """Motion of ``q (F, C)`` (radians/metres, ``model.coordinates`` order) in degrees."""
        q = np.asarray(q, dtype=np.float64)
        t = np.asarray(time, dtype=np.float64)
        if q.ndim != 2 or q.shape != (t.shape[0], len(model.coordinates)):
            raise ValueError(f"q must be (F, {len(model.coordinates)}) with F = len(time), got {q.shape}")
        rot = np.array([c.kind == "rotational" for c in model.coordinates])
        v = q.copy()
        v[:, rot] *= 180.0 / math.pi
        return Motion(t, tuple(c.name for c in model.coordinates), v, True, name)


# ------------------------------------------------------------------------- reader
def read_motion(path: str | Path) -> Motion:
    """Read a ``.mot``/``.sto`` file of any of the three styles (module docstring).

    Raises :class:`UnreadableTrialError` naming the file and line for a missing
    ``endheader``, a row with the wrong number of values, a bad number, an
    unsupported ``DataType`` or no time column.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as e:
        raise UnreadableTrialError(f"cannot read motion file: {e.strerror}", path=p) from None

    def fail(msg: str, line: int | None = None, fix: str | None = None):
        return UnreadableTrialError(msg, path=p, line=line, fix=fix)

    header: dict[str, str] = {}
    name: str | None = None
    description: list[str] = []
    in_deg: bool | None = None
    end = None
    for i, raw in enumerate(lines):
        s = raw.strip()
        if s == "endheader":
            end = i
            break
        if not s:
            continue
        if "=" in s and not s.startswith("#"):
            key, value = (x.strip() for x in s.split("=", 1))
        else:
            key, value = (s.split(None, 1) + [""])[:2]
        hk = key.lower()
        if hk == "indegrees":
            in_deg = value.lower() in ("yes", "y", "true")
        elif s.startswith("Angles are in degrees"):
            in_deg = True if in_deg is None else in_deg
        elif s.startswith("Angles are in radians"):
            in_deg = False if in_deg is None else in_deg
        if hk in (
            "name",
            "version",
            "indegrees",
            "datatype",
            "opensimversion",
            *_ROWS,
            *_COLS,
            *_SIMM_KEYS,
        ) or ("=" in s and not s.startswith("#")):
            header[hk] = value
            if hk == "name":
                name = value
        elif name is None and not description and not s.startswith(("#", "/*")):
            name = s  # Storage: an unknown first line is the name
        else:
            description.append(s)
    if description:
        header["description"] = "\n".join(description)
    if end is None:
        raise fail(
            "no 'endheader' line: not an OpenSim/SIMM motion file",
            fix="the header must end with a line 'endheader'",
        )
    try:
        version = int(header.get("version", "0"))
    except ValueError:
        raise fail(f"bad version {header['version']!r}") from None
    dtype = header.get("datatype", "double")
    if dtype != "double":
        raise fail(
            f"DataType={dtype} is not supported (only double columns)",
            fix="write one scalar column per value",
        )
    style = "sto" if version >= 2 else ("opensim" if version == 1 else "simm")
    if in_deg is None:  # OpenSim: a version-0 .mot is in degrees, anything else radians
        in_deg = version == 0 and p.suffix.lower() == ".mot"

    k = end + 1
    while k < len(lines) and not lines[k].strip():
        k += 1
    if k >= len(lines):
        raise fail("no column labels after 'endheader'", line=end + 1)
    label_line = lines[k].rstrip("\r\n")
    splitter = "\t" if "\t" in label_line else None
    labels = [c.strip() for c in label_line.split(splitter)]
    while labels and not labels[-1]:
        labels.pop()
    if any(not c for c in labels):
        raise fail("empty column label", line=k + 1)
    rows = []
    for i in range(k + 1, len(lines)):
        cells = lines[i].split()
        if not cells:
            continue
        if len(cells) != len(labels):
            raise fail(
                f"row has {len(cells)} values, the label row has {len(labels)}",
                line=i + 1,
                fix="every row needs one value per column",
            )
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise fail(f"not a number: {bad!r}", line=i + 1) from None
    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(labels))
    warnings = []
    for keys, got, what in ((_ROWS, data.shape[0], "rows"), (_COLS, len(labels), "columns")):
        for kk in keys:
            if kk in header and header[kk].split()[0] != str(got):
                warnings.append(f"header says {kk}={header[kk]} but the file has {got} {what}")
    lower = [c.lower() for c in labels]
    if "time" in lower:
        ti = lower.index("time")
        time = data[:, ti]
        keep = [j for j in range(len(labels)) if j != ti]
    elif "range" in header:  # SIMM: no time column, time spans 'range'
        t0, t1 = (float(v) for v in header["range"].split()[:2])
        time = np.linspace(t0, t1, data.shape[0])
        keep = list(range(len(labels)))
        warnings.append("no time column: time built from the header 'range'")
    else:
        raise fail(
            "no 'time' column and no 'range' in the header", line=k + 1, fix="the first label must be 'time'"
        )
    if data.shape[0] and np.any(np.diff(time) < 0):
        warnings.append("time is not increasing")
    return Motion(
        time,
        tuple(labels[j] for j in keep),
        data[:, keep],
        bool(in_deg),
        name or p.stem,
        header,
        style,
        p,
        tuple(warnings),
    )


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------------ writers
def _check_names(motion: Motion, path: Path) -> None:
    for n in motion.names:
        if not n or re.search(r"\s", n) or n.lower() == "time":
            raise UnreadableTrialError(
                f"column name {n!r} cannot be written",
                path=path,
                fix="column names must be non-empty, without whitespace and not 'time'",
            )


def _table(motion: Motion, fmt: str | None, sep: str, end: str) -> list[str]:
    """Rows of ``time, values``; ``fmt=None`` writes the shortest exact repr."""
    block = np.column_stack([motion.time, motion.values])
    if fmt is None:
        return [sep.join(map(repr, r)) + end for r in block.tolist()]
    row = sep.join([fmt] * block.shape[1]) + end
    return [row % tuple(r) for r in block.tolist()]


def write_mot(motion: Motion, path: str | Path) -> Path:
    """Legacy OpenSim Storage ``.mot`` (version 1), the IK tool's layout (FORMATS.md §4.1)."""
    p = Path(path)
    _check_names(motion, p)
    unit = "degrees" if motion.in_degrees else "radians"
    head = [
        motion.name,
        "version=1",
        f"nRows={motion.n_frames}",
        f"nColumns={len(motion.names) + 1}",
        f"inDegrees={'yes' if motion.in_degrees else 'no'}",
        "",
        "Units are S.I. units (second, meters, Newtons, ...)",
        f"Angles are in {unit}.",
        "",
        "endheader",
        "\t".join(("time", *motion.names)),
    ]
    atomic_write_text(p, "\n".join(head + _table(motion, "%16.8f", "\t", "")) + "\n")
    return p


def write_sto(motion: Motion, path: str | Path) -> Path:
    """New-style ``.sto`` (version 3, ``TimeSeriesTable``/``STOFileAdapter`` layout), exact."""
    p = Path(path)
    _check_names(motion, p)
    head = [
        motion.name,
        f"inDegrees={'yes' if motion.in_degrees else 'no'}",
        f"nColumns={len(motion.names) + 1}",
        f"nRows={motion.n_frames}",
        "DataType=double",
        "version=3",
        "OpenSimVersion=4.6",
        "endheader",
        "\t".join(("time", *motion.names)),
    ]
    atomic_write_text(p, "\n".join(head + _table(motion, None, "\t", "")) + "\n")
    return p


def write_simm_mot(motion: Motion, path: str | Path) -> Path:
    """SIMM motion layout (FORMATS.md §4.3): degrees, ``%lf`` values each followed by a TAB."""
    p = Path(path)
    _check_names(motion, p)
    if not motion.in_degrees:
        raise UnreadableTrialError(
            "SIMM motions are in degrees; this motion is in radians",
            path=p,
            fix="build it with Motion.from_coordinates",
        )
    t0, t1 = (float(motion.time[0]), float(motion.time[-1])) if motion.n_frames else (0.0, 0.0)
    head = [
        f"/* {p.name} */",
        f"name {motion.name}",
        f"datacolumns {len(motion.names) + 1}",
        f"datarows {motion.n_frames}",
        "otherdata 1",
        f"range {t0:f} {t1:f}",
        "endheader",
        "",
        "".join(f"{c}\t" for c in ("time", *motion.names)),
    ]
    atomic_write_text(p, "\n".join(head + _table(motion, "%f", "\t", "\t")) + "\n")
    return p
