"""``DIR/dataset/``: the run's tables as Parquet, and :func:`open_run` to read them.

Layout (``docs/dataset.md``)::

    DIR/dataset/<table>/session=<name>/part-0.parquet   per-session tables (angles, marker_errors,
                                                        trials, scale_factors, joint_centers,
                                                        markers, missing_data, cycles, ...)
    DIR/dataset/<table>.parquet                         run-level tables (sessions, qc_flags, qc_*)

A per-session table is a Hive-partitioned Parquet dataset: its files do not hold the
``session`` column, the folder name does (``session=`` + the percent-encoded name), as
DuckDB, Polars, Spark and ``pyarrow.dataset`` expect.  Every column carries its unit as
field metadata (``unit``: ``deg``, ``m``, ``mm``, ``s``, ``Hz``, ``1`` for ratios and
counts, ``""`` for labels); the schema metadata ``mocap`` is JSON with the table name,
the format version, the units and the writing package version.

This module only reads (the writers are in :mod:`pipeline.report.dataset`):

    run = open_run(DIR)                          # lazy: nothing is read yet
    run.angles                                   # pandas DataFrame, every session
    run.where(sessions=["S01"], trials=["S01_walk01"]).marker_errors   # filters pushed to pyarrow
    run.table("angles", columns=["time", "knee_flexion_r"])
    run.units("angles")["knee_flexion_r"]        # 'deg'
    run.to_dask("angles")                        # dask DataFrame, one partition per session file

Filters by session select partition folders (nothing else is opened); filters by
trial become a pyarrow expression evaluated with the files' row-group statistics.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from urllib.parse import quote, unquote

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from ..core.errors import SessionError

__all__ = [
    "DATASET",
    "PART_FILE",
    "FORMAT_VERSION",
    "META_KEY",
    "SESSION_TABLES",
    "RUN_TABLES",
    "RunData",
    "open_run",
    "partition_dir",
    "partition_name",
    "session_of_partition",
    "schema_units",
]

DATASET = "dataset"
PART_FILE = "part-0.parquet"
FORMAT_VERSION = 1
META_KEY = b"mocap"
UNIT_KEY = b"unit"
_PREFIX = "session="
#: the per-session tables the pipeline writes (others, e.g. a gait stage's, may be present)
SESSION_TABLES = (
    "angles",
    "marker_errors",
    "trials",
    "scale_factors",
    "joint_centers",
    "markers",
    "missing_data",
    "cycles",
)
#: the run-level tables, rewritten (atomically) at the end of every run and by ``mocap qc``
RUN_TABLES = ("sessions", "qc_flags")
_PARTITIONING = ds.partitioning(pa.schema([("session", pa.string())]), flavor="hive")


#: characters percent-encoded in a partition folder name: the URI escape itself, path
#: separators, Hive's ``=`` and what Windows file systems refuse.  Letters of any script stay
#: as they are: fully percent-encoded, a 120-byte session name (core/filenames.py) would grow
#: to 360 bytes, beyond the 255 a folder name may have.
_ENCODED = frozenset('%/\\=:*?"<>|#')


def partition_name(session: str) -> str:
    """Folder name of a session's partition: ``session=`` + the name, with ``_ENCODED`` and
    control characters percent-encoded (pyarrow's Hive ``segment_encoding="uri"`` decodes it)."""
    return _PREFIX + "".join(
        quote(c, safe="") if c in _ENCODED or not c.isprintable() else c for c in session
    )


def session_of_partition(name: str) -> str | None:
    """The session of a partition folder name (None: not a partition folder)."""
    return unquote(name[len(_PREFIX) :]) if name.startswith(_PREFIX) else None


def partition_dir(out_dir: str | Path, table: str, session: str) -> Path:
    """``DIR/dataset/<table>/session=<name>``."""
    return Path(out_dir) / DATASET / table / partition_name(session)


def schema_units(schema: pa.Schema) -> dict[str, str]:
    """``{column: unit}`` from the fields' ``unit`` metadata (columns without it left out)."""
    out = {}
    for f in schema:
        if f.metadata and UNIT_KEY in f.metadata:
            out[f.name] = f.metadata[UNIT_KEY].decode("utf-8")
    return out


def _as_list(v: str | Iterable[str] | None) -> list[str] | None:
    if v is None:
        return None
    return [v] if isinstance(v, str) else [str(x) for x in v]


class RunData:
    """The tables of one run folder, read on demand (see the module docstring).

    Attribute access (``run.angles``) or :meth:`table` give pandas DataFrames; a view made
    by :meth:`where` reads only the selected sessions / trials.  DataFrames are cached per
    view; ``df.attrs["units"]`` holds the column units.
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        sessions: Sequence[str] | None = None,
        trials: Sequence[str] | None = None,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.root = self.out_dir / DATASET
        self.sessions_filter = None if sessions is None else tuple(sessions)
        self.trials_filter = None if trials is None else tuple(trials)
        self._cache: dict[str, pd.DataFrame] = {}
        self._schemas: dict[str, pa.Schema] = {}

    def __repr__(self) -> str:
        f = []
        if self.sessions_filter is not None:
            f.append(f"sessions={list(self.sessions_filter)!r}")
        if self.trials_filter is not None:
            f.append(f"trials={list(self.trials_filter)!r}")
        return f"RunData({str(self.out_dir)!r}{', ' if f else ''}{', '.join(f)}; tables {list(self.tables)})"

    # ------------------------------------------------------------------ what is there
    @property
    def tables(self) -> tuple[str, ...]:
        """Names of the tables present: per-session ones, then run-level ones."""
        if not self.root.is_dir():
            return ()
        per = sorted(p.name for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("."))
        run = sorted(p.stem for p in self.root.glob("*.parquet") if not p.name.startswith("."))
        return tuple(per + run)

    def is_session_table(self, name: str) -> bool:
        return (self.root / name).is_dir()

    def partitions(self, name: str) -> list[tuple[str, Path]]:
        """``[(session, file)]`` of a per-session table, sessions sorted, after the session filter."""
        folder = self.root / name
        if not folder.is_dir():
            return []
        want = None if self.sessions_filter is None else set(self.sessions_filter)
        out = []
        for p in sorted(folder.iterdir()):
            s = session_of_partition(p.name)
            if s is None or not p.is_dir() or (want is not None and s not in want):
                continue
            out += [(s, f) for f in sorted(p.glob("*.parquet")) if not f.name.startswith(".")]
        return out

    def where(
        self, *, sessions: str | Iterable[str] | None = None, trials: str | Iterable[str] | None = None
    ) -> RunData:
        """A view reading only these sessions / trials (combined with this view's filters)."""
        s, t = _as_list(sessions), _as_list(trials)
        if s is not None and self.sessions_filter is not None:
            s = [x for x in s if x in self.sessions_filter]
        if t is not None and self.trials_filter is not None:
            t = [x for x in t if x in self.trials_filter]
        return RunData(
            self.out_dir,
            sessions=s if s is not None else self.sessions_filter,
            trials=t if t is not None else self.trials_filter,
        )

    # ------------------------------------------------------------------ reading
    def _missing(self, name: str) -> AttributeError:
        return AttributeError(
            f"run {str(self.out_dir)!r} has no table {name!r}; tables: {', '.join(self.tables) or 'none'}"
        )

    def schema(self, name: str) -> pa.Schema:
        """The table's schema (the selected sessions' files unified, ``session`` first)."""
        key = f"schema:{name}"
        if key in self._schemas:
            return self._schemas[key]
        if self.is_session_table(name):
            files = [f for _, f in self.partitions(name)]
            if not files:
                return pa.schema([pa.field("session", pa.string())])
            merged = pa.unify_schemas([pq.read_schema(f) for f in files], promote_options="permissive")
            self._schemas[key] = pa.schema([pa.field("session", pa.string()), *merged])
            return self._schemas[key]
        path = self.root / f"{name}.parquet"
        if not path.is_file():
            raise self._missing(name)
        return pq.read_schema(path)

    def units(self, name: str) -> dict[str, str]:
        """``{column: unit}`` of a table (``session`` etc. have the unit ``""``)."""
        return schema_units(self.schema(name))

    def _filter(self, schema: pa.Schema, session_in_data: bool):
        expr = None
        if self.trials_filter is not None and "trial" in schema.names:
            expr = pc.field("trial").isin(list(self.trials_filter))
        if session_in_data and self.sessions_filter is not None and "session" in schema.names:
            e = pc.field("session").isin(list(self.sessions_filter))
            expr = e if expr is None else expr & e
        return expr

    def arrow(self, name: str, columns: Sequence[str] | None = None) -> pa.Table:
        """The table as a :class:`pyarrow.Table` (filters applied while reading)."""
        if self.is_session_table(name):
            schema = self.schema(name)
            parts = self.partitions(name)
            if not parts:
                return schema.empty_table()
            data = ds.dataset(
                [str(f) for _, f in parts],
                schema=schema,
                format="parquet",
                partitioning=_PARTITIONING,
                partition_base_dir=str(self.root / name),
            )
            cols = None if columns is None else list(dict.fromkeys(["session", *columns]))
            tab = data.to_table(columns=cols, filter=self._filter(schema, False))
            order = [c for c in schema.names if c in tab.column_names]
            return tab.select(order).replace_schema_metadata(_first_metadata(parts))
        path = self.root / f"{name}.parquet"
        if not path.is_file():
            raise self._missing(name)
        data = ds.dataset(str(path), format="parquet")
        return data.to_table(
            columns=None if columns is None else list(columns), filter=self._filter(data.schema, True)
        )

    def table(self, name: str, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """The table as a pandas DataFrame (``attrs["units"]``: column units)."""
        if columns is None and name in self._cache:
            return self._cache[name]
        tab = self.arrow(name, columns)
        df = tab.to_pandas()
        df.attrs["units"] = schema_units(tab.schema)
        if columns is None:
            self._cache[name] = df
        return df

    def session_table(self, name: str, session: str, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """One session's part of a per-session table (its files only; empty when it has none)."""
        files = sorted((self.root / name / partition_name(session)).glob("*.parquet"))
        if not files:
            return pd.DataFrame(columns=["session", *(columns or [])])
        tabs = [pq.read_table(f, columns=None if columns is None else list(columns)) for f in files]
        tab = tabs[0] if len(tabs) == 1 else pa.concat_tables(tabs, promote_options="permissive")
        if self.trials_filter is not None and "trial" in tab.column_names:
            tab = tab.filter(pc.field("trial").isin(list(self.trials_filter)))
        df = tab.to_pandas()
        df.insert(0, "session", session)
        df.attrs["units"] = schema_units(tab.schema)
        return df

    def __getattr__(self, name: str) -> pd.DataFrame:
        if name.startswith("_"):
            raise AttributeError(name)
        if name not in self.tables:
            raise self._missing(name)
        return self.table(name)

    def __dir__(self):
        return sorted(set(super().__dir__()) | set(self.tables))

    # ------------------------------------------------------------------ conveniences
    def flagged_sessions(self) -> pd.DataFrame:
        """Sessions with at least one QC flag or not done: ``sessions`` rows, most flags first."""
        s = self.sessions
        bad = s[(s["flags"].fillna(0) > 0) | (s["status"] != "done")]
        return bad.sort_values(["flags", "session"], ascending=[False, True], kind="stable").reset_index(
            drop=True
        )

    def to_dask(self, name: str | None = None, columns: Sequence[str] | None = None):
        """A dask DataFrame of one table (one partition per session file, filters applied),
        or ``{name: dask DataFrame}`` of every table when ``name`` is None.  Needs ``dask``."""
        try:
            import dask.dataframe as dd
        except ImportError:
            raise ImportError(
                "RunData.to_dask needs dask: pip install 'dask[dataframe]' (pandas access works without it)"
            ) from None
        if name is None:
            return {n: self.to_dask(n) for n in self.tables}
        schema = self.schema(name)
        if columns is not None:
            keep = (
                list(dict.fromkeys(["session", *columns])) if self.is_session_table(name) else list(columns)
            )
            schema = pa.schema([schema.field(c) for c in keep])
        meta = schema.empty_table().to_pandas()
        if not self.is_session_table(name):
            return dd.from_pandas(self.table(name, columns), npartitions=1)
        parts = self.partitions(name)
        if not parts:
            return dd.from_pandas(meta, npartitions=1)
        read = _PartReader(schema, self.trials_filter)
        return dd.from_map(read, parts, meta=meta, enforce_metadata=False)


class _PartReader:
    """Reads one session file into pandas (picklable, for dask workers)."""

    def __init__(self, schema: pa.Schema, trials: Sequence[str] | None) -> None:
        self.schema, self.trials = schema, None if trials is None else list(trials)

    def __call__(self, part: tuple[str, Path]) -> pd.DataFrame:
        session, path = part
        file_schema = pa.schema([f for f in self.schema if f.name != "session"])
        data = ds.dataset(str(path), format="parquet", schema=file_schema)
        flt = (
            pc.field("trial").isin(self.trials)
            if self.trials is not None and "trial" in file_schema.names
            else None
        )
        tab = data.to_table(filter=flt)
        tab = tab.add_column(
            0, pa.field("session", pa.string()), pa.array([session] * tab.num_rows, pa.string())
        )
        return tab.to_pandas()


def _first_metadata(parts: list[tuple[str, Path]]) -> dict:
    md = pq.read_schema(parts[0][1]).metadata or {}
    return {k: v for k, v in md.items() if k == META_KEY}


def table_metadata(name: str, units: dict[str, str], version: str) -> dict[bytes, bytes]:
    """The schema metadata every dataset file carries (``META_KEY``: JSON)."""
    return {
        META_KEY: json.dumps(
            {"table": name, "format_version": FORMAT_VERSION, "units": units, "mocap_pipeline": version},
            sort_keys=True,
        ).encode("utf-8")
    }


def open_run(
    out_dir: str | Path,
    *,
    sessions: str | Iterable[str] | None = None,
    trials: str | Iterable[str] | None = None,
) -> RunData:
    """The tables of the run in ``out_dir`` (``mocap run --out DIR``), read lazily.

    ``sessions`` / ``trials`` (a name or a list) restrict every table read through the
    returned object.  Raises :class:`~pipeline.core.errors.SessionError` when the folder
    has no ``dataset/`` (not a run folder, or written before the dataset existed).
    """
    out = Path(out_dir)
    if not (out / DATASET).is_dir():
        raise SessionError(
            "no dataset/ in this folder (not the output folder of `mocap run`, or written by an "
            "older version)",
            path=out,
            fix="pass the --out folder of `mocap run`; for an older run, `mocap qc DIR` builds the "
            "dataset from its files",
        )
    return RunData(out, sessions=_as_list(sessions), trials=_as_list(trials))
