"""Run configuration: every setting is declared once, as a field of its options dataclass.

An options dataclass subclasses :class:`Options` and names its config section; each
field is one key of that section::

    @dataclass(frozen=True)
    class QCOptions(Options, section="qc", doc="dataset QC thresholds"):
        z_threshold: float = setting(3.5, "flag a marker whose robust z-score exceeds this", gt=0)
        spread: Literal["mad", "iqr"] = setting("mad", "robust spread estimator")

The field's annotation gives the TOML type (``str``, ``int``, ``float``, ``bool``,
``Path``; ``Literal[...]`` for a closed set of strings; ``tuple[X, ...]`` for a list;
``Mapping[str, X]`` for a table; ``X | None`` for a key that may stay unset), and
:func:`setting` the default, the help text and the bounds.  Everything else is derived:

* validation of TOML files (:func:`load_config`: unknown sections and keys are errors
  with close matches; errors name the file and, where the text shows it, the line),
* validation of Python construction (``QCOptions(z_threshold=-1)`` raises
  :class:`~pipeline.core.errors.ConfigError` too),
* ``configs/default.toml`` and the tables of ``docs/configuration.md``
  (``python -m pipeline.core.config --write``; a test checks that both are current).

A plain field (``x: int = 3``) is a setting as well (type from the annotation, no
bounds); the test suite asks for a help text.  Path settings are resolved against
the folder of the file that set them (``""`` = unset).  The modules that declare
sections are named in :data:`SECTION_PROVIDERS` and imported on first use (by name,
like :mod:`pipeline.core.lazy`: this bottom layer imports nothing above it).

Shipped data (``configs/`` at the top of the repository) is package data
``pipeline/configs`` in a wheel and the checkout's folder otherwise: :data:`CONFIGS_DIR`.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import importlib
import importlib.resources
import math
import re
import sys
import textwrap
import tomllib
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import (
    Any,
    ClassVar,
    Literal,
    Self,
    TypeVar,
    Union,
    get_args,
    get_origin,
    get_type_hints,
    overload,
)

from .atomic import atomic_write_text
from .errors import ConfigError

__all__ = [
    "Options",
    "setting",
    "Setting",
    "Section",
    "Config",
    "registered_sections",
    "load_config",
    "config_from_dict",
    "default_toml",
    "docs_tables",
    "CONFIGS_DIR",
    "DEFAULT_CONFIG",
    "DEFAULTS_ORIGIN",
    "SECTION_PROVIDERS",
]


def _configs_dir() -> Path:
    # a wheel carries configs/ as package data pipeline/configs (pyproject.toml, package-dir);
    # an editable install or a plain checkout reads the top-level folder itself
    shipped = importlib.resources.files("pipeline").joinpath("configs")
    if isinstance(shipped, Path) and shipped.is_dir():
        return shipped
    return Path(__file__).resolve().parents[2] / "configs"


#: the shipped ``configs/`` folder (markers.toml, models/, default.toml)
CONFIGS_DIR = _configs_dir()
#: generated listing of every setting with its default (not read at run time)
DEFAULT_CONFIG = CONFIGS_DIR / "default.toml"
#: ``Config.origins`` value of a key that no file set
DEFAULTS_ORIGIN = "<defaults>"
#: modules whose options dataclasses are config sections, in pipeline order (file and docs order)
SECTION_PROVIDERS: tuple[str, ...] = (
    "pipeline.io.options",
    "pipeline.static.options",
    "pipeline.ik.options",
    "pipeline.gait.options",
    "pipeline.archive.options",
    "pipeline.report.options",
)
_GENERATOR = "python -m pipeline.core.config --write"
_META = "pipeline.setting"
_SCALARS = {str: "str", int: "int", float: "float", bool: "bool", Path: "path"}


# --------------------------------------------------------------------------- declaring


@dataclass(frozen=True)
class _Declared:
    """What :func:`setting` records on a field (the rest comes from the annotation)."""

    help: str = ""
    choices: tuple[Any, ...] | None = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    check: Callable[[Any], str | None] | None = None
    nonempty: bool = False
    unique: bool = False
    unset: str = ""
    affects_outputs: bool = True


_T = TypeVar("_T")


@overload
def setting(
    default: _T,
    help: str,
    *,
    choices: Sequence[Any] | None = ...,
    ge: float | None = ...,
    gt: float | None = ...,
    le: float | None = ...,
    lt: float | None = ...,
    check: Callable[[Any], str | None] | None = ...,
    nonempty: bool = ...,
    unique: bool = ...,
    unset: str = ...,
    affects_outputs: bool = ...,
) -> _T: ...


@overload
def setting(
    *,
    factory: Callable[[], _T],
    help: str,
    choices: Sequence[Any] | None = ...,
    ge: float | None = ...,
    gt: float | None = ...,
    le: float | None = ...,
    lt: float | None = ...,
    check: Callable[[Any], str | None] | None = ...,
    nonempty: bool = ...,
    unique: bool = ...,
    unset: str = ...,
    affects_outputs: bool = ...,
) -> _T: ...


def setting(
    default: Any = dataclasses.MISSING,
    help: str = "",
    *,
    factory: Callable[[], Any] | None = None,
    choices: Sequence[Any] | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    check: Callable[[Any], str | None] | None = None,
    nonempty: bool = False,
    unique: bool = False,
    unset: str = "",
    affects_outputs: bool = True,
) -> Any:
    """A dataclass field that is also a config key.

    ``default`` (or ``factory`` for a mutable default) and ``help`` (one line, shown in
    ``default.toml``, the docs and error messages).  Bounds ``ge gt le lt`` apply to
    numbers and to each element of a list or table; ``choices`` restricts values (or
    elements) when the annotation is not a ``Literal``; ``nonempty``/``unique`` apply to
    lists; ``check(value)`` returns an error message or None.  ``unset`` says what an
    optional (``X | None``) setting means when not set.  ``affects_outputs=False`` marks
    a key that cannot change any output file (left out of the archive's fingerprints).
    """
    meta = {
        _META: _Declared(
            help=help,
            choices=None if choices is None else tuple(choices),
            ge=ge,
            gt=gt,
            le=le,
            lt=lt,
            check=check,
            nonempty=nonempty,
            unique=unique,
            unset=unset,
            affects_outputs=affects_outputs,
        )
    }
    if factory is not None:
        if default is not dataclasses.MISSING:
            raise TypeError("setting(): give default or factory, not both")
        return field(default_factory=factory, metadata=meta)
    if default is dataclasses.MISSING:
        raise TypeError("setting(): a config setting needs a default")
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------- the schema


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


@dataclass(frozen=True)
class Setting:
    """Schema of one config key, derived from an options-dataclass field.

    ``kind`` is one of ``str int float bool path list table``; ``item`` is the element
    kind of a list or table.  ``parse`` validates a TOML (or Python) value.
    """

    section: str
    name: str
    kind: str
    item: str | None
    optional: bool
    default: Any
    help: str = ""
    choices: tuple[Any, ...] | None = None
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    check: Callable[[Any], str | None] | None = None
    nonempty: bool = False
    unique: bool = False
    unset: str = ""
    affects_outputs: bool = True

    @property
    def where(self) -> str:
        return f"[{self.section}].{self.name}"

    @property
    def type_text(self) -> str:
        """``"list of str"``, ``"float or unset"``, ... (docs)."""
        text = {"list": f"list of {self.item}", "table": f"table of {self.item}"}.get(self.kind, self.kind)
        return text + (" or unset" if self.optional and self.kind != "path" else "")

    def bounds_text(self) -> str:
        """``"in (0, 1]"``, ``">= 1"``, ... or ``""``."""
        lo = ("(", self.gt) if self.gt is not None else ("[", self.ge) if self.ge is not None else None
        hi = (")", self.lt) if self.lt is not None else ("]", self.le) if self.le is not None else None
        if lo and hi:
            return f"in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
        if lo:
            return f"{'>' if lo[0] == '(' else '>='} {_num(lo[1])}"
        if hi:
            return f"{'<' if hi[0] == ')' else '<='} {_num(hi[1])}"
        return ""

    def allowed_text(self) -> str:
        """Choices, bounds and list rules in words (docs, ``default.toml``)."""
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(_toml_value(c) for c in self.choices))
        if self.bounds_text():
            parts.append(self.bounds_text())
        if self.nonempty:
            parts.append("not empty")
        if self.unique:
            parts.append("no repeats")
        return "; ".join(parts)

    def _error(self, msg: str, source: str | None, line: int | None) -> ConfigError:
        return ConfigError(f"{self.where}: {msg}", path=source, line=line, fix=self.help or None)

    def _scalar(self, kind: str, x: Any, bad: Callable[[str], ConfigError]) -> Any:
        if kind == "str":
            if not isinstance(x, str):
                raise bad(f"expected a string, got {x!r}")
        elif kind == "bool":
            if not isinstance(x, bool):
                raise bad(f"expected true or false, got {x!r}")
        else:  # int, float
            if (
                isinstance(x, bool)
                or not isinstance(x, (int, float))
                or (kind == "int" and not isinstance(x, int))
            ):
                raise bad(f"expected {'an integer' if kind == 'int' else 'a number'}, got {x!r}")
            if isinstance(x, float) and not math.isfinite(x):
                raise bad("expected a finite number")
            x = x if kind == "int" else float(x)
            b = self.bounds_text()
            if b and not (
                (self.gt is None or x > self.gt)
                and (self.ge is None or x >= self.ge)
                and (self.lt is None or x < self.lt)
                and (self.le is None or x <= self.le)
            ):
                raise bad(f"must be {b}, not {_num(x)}")
        if self.choices is not None and x not in self.choices:
            raise bad(f"{x!r} not allowed; choose from {list(self.choices)}")
        return x

    def parse(
        self, value: Any, *, source: str | None = None, line: int | None = None, base: Path | None = None
    ) -> Any:
        """The validated, normalised value (lists -> tuples, paths -> ``Path``, ints -> floats).

        ``value`` comes from TOML or from Python (tuples and ``Path`` accepted too);
        relative paths are resolved against ``base`` when given.
        """

        def bad(msg: str) -> ConfigError:
            return self._error(msg, source, line)

        if value is None:
            if self.optional:
                return None
            raise bad("must be set")
        if self.kind == "path":
            if not isinstance(value, (str, Path)):
                raise bad(f"expected a path (string), got {value!r}")
            if str(value) == "":
                if self.optional:
                    return None
                raise bad("must not be empty")
            p = Path(value).expanduser()
            out: Any = p if p.is_absolute() or base is None else (base / p).resolve()
        elif self.kind == "list":
            if not isinstance(value, (list, tuple)):
                raise bad(f"expected a list, got {value!r}")
            assert self.item is not None
            out = tuple(self._scalar(self.item, x, bad) for x in value)
            if self.nonempty and not out:
                raise bad("must be a non-empty list")
            if self.unique and len(set(out)) != len(out):
                raise bad(f"lists an entry twice: {[x for i, x in enumerate(out) if x in out[:i]]}")
        elif self.kind == "table":
            if not isinstance(value, Mapping):
                raise bad(f"expected a table (name = value), got {value!r}")
            assert self.item is not None
            table: dict[str, Any] = {}
            for k, x in value.items():
                if not isinstance(k, str):
                    raise bad(f"table keys are names, got {k!r}")

                def bad_entry(msg: str, k: str = k) -> ConfigError:
                    return bad(f"{k!r}: {msg}")

                table[k] = self._scalar(self.item, x, bad_entry)
            out = table
        else:
            out = self._scalar(self.kind, value, bad)
        if self.check is not None:
            msg = self.check(out)
            if msg:
                raise bad(msg)
        return out


def _resolve_type(tp: Any, where: str) -> tuple[str, str | None, bool, tuple[Any, ...] | None]:
    """``(kind, item, optional, choices)`` of a field annotation."""
    optional = False
    if get_origin(tp) in (Union, types.UnionType):
        members = [a for a in get_args(tp) if a is not type(None)]
        if len(members) != 1 or len(get_args(tp)) != 2:
            raise TypeError(f"{where}: a setting's type is X or X | None, not {tp}")
        optional, tp = True, members[0]

    def scalar(t: Any) -> tuple[str, tuple[Any, ...] | None]:
        if get_origin(t) is Literal:
            vals = get_args(t)
            kinds = {_SCALARS.get(type(v)) for v in vals}
            if len(kinds) != 1 or None in kinds or "path" in kinds:
                raise TypeError(f"{where}: Literal choices must share one type (str, int, float)")
            return kinds.pop() or "str", tuple(vals)
        if t in _SCALARS:
            return _SCALARS[t], None
        raise TypeError(f"{where}: unsupported setting type {t!r}")

    origin = get_origin(tp)
    if origin is tuple:
        args = get_args(tp)
        if len(args) != 2 or args[1] is not Ellipsis:
            raise TypeError(f"{where}: lists are declared tuple[X, ...], not {tp}")
        item, choices = scalar(args[0])
        if item == "path":
            raise TypeError(f"{where}: lists of paths are not supported")
        return "list", item, optional, choices
    if origin in (Mapping, dict) or (isinstance(origin, type) and issubclass(origin, Mapping)):
        key, val = get_args(tp)
        if key is not str:
            raise TypeError(f"{where}: tables are declared Mapping[str, X]")
        item, choices = scalar(val)
        return "table", item, optional, choices
    kind, choices = scalar(tp)
    return kind, None, optional, choices


@dataclass(frozen=True)
class Section:
    """One config section: its options class and its keys in declaration order."""

    name: str
    options: type[Options]
    keys: Mapping[str, Setting]
    doc: str = ""
    moved: Mapping[str, str] = field(default_factory=dict)  # old key -> "section.key"


_CLASSES: dict[str, type[Options]] = {}
_RESOLVED: dict[type, Section] = {}


def _section_of(cls: type[Options]) -> Section:
    sec = _RESOLVED.get(cls)
    if sec is not None:
        return sec
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls.__qualname__}: an Options subclass must be a @dataclass(frozen=True)")
    name = cls._section_name
    hints = get_type_hints(cls)
    keys: dict[str, Setting] = {}
    for f in dataclasses.fields(cls):
        where = f"[{name}].{f.name} ({cls.__qualname__})"
        decl = f.metadata.get(_META, _Declared())
        kind, item, optional, lit = _resolve_type(hints[f.name], where)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            raise TypeError(f"{where}: a setting needs a default")
        if lit is not None and decl.choices is not None:
            raise TypeError(f"{where}: give choices by Literal[...] or choices=, not both")
        s = Setting(
            name,
            f.name,
            kind,
            item,
            optional or (kind == "path" and default is None),
            None,
            **{g.name: getattr(decl, g.name) for g in dataclasses.fields(decl) if g.name != "choices"},
            choices=lit if lit is not None else decl.choices,
        )
        try:
            s = dataclasses.replace(s, default=s.parse(default))
        except ConfigError as e:
            raise TypeError(f"{where}: the declared default is invalid: {e.message}") from None
        keys[f.name] = s
    for old, new in cls._section_moved.items():
        if old in keys or "." not in new:
            raise TypeError(
                f"{cls.__qualname__}: moved={{{old!r}: {new!r}}} must map a gone key to 'section.key'"
            )
    sec = Section(
        name, cls, MappingProxyType(keys), cls._section_doc, MappingProxyType(dict(cls._section_moved))
    )
    _RESOLVED[cls] = sec
    return sec


class Options:
    """Base of the frozen options dataclasses that are config sections.

    ``class XOptions(Options, section="x", doc="...", moved={"old": "y.new"})``; the
    fields are the keys (see :func:`setting`).  Construction validates and normalises
    every field; :meth:`from_dict` and :meth:`from_config` build from TOML values.
    """

    _section_name: ClassVar[str]
    _section_doc: ClassVar[str] = ""
    _section_moved: ClassVar[Mapping[str, str]] = {}

    def __init_subclass__(
        cls, *, section: str, doc: str = "", moved: Mapping[str, str] | None = None, **kwargs: Any
    ) -> None:
        super().__init_subclass__(**kwargs)
        if not re.fullmatch(r"[a-z][a-z0-9_]*", section):
            raise ValueError(f"config section name {section!r}: lower case letters, digits, _")
        old = _CLASSES.get(section)
        if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
            raise ValueError(
                f"config section [{section}] declared twice: {old.__module__}.{old.__qualname__} "
                f"and {cls.__module__}.{cls.__qualname__}"
            )
        cls._section_name, cls._section_doc, cls._section_moved = section, doc, dict(moved or {})
        own = cls.__dict__.get("__post_init__")
        if own is not None:  # a class's own checks run after the declared ones, never instead

            def __post_init__(self: Options) -> None:
                Options.__post_init__(self)
                own(self)

            cls.__post_init__ = __post_init__  # type: ignore[method-assign]
        _CLASSES[section] = cls

    def __post_init__(self) -> None:
        for s in _section_of(type(self)).keys.values():
            v = getattr(self, s.name)
            nv = s.parse(v)
            if nv is not v:
                object.__setattr__(self, s.name, nv)  # frozen: normalise once, here

    @classmethod
    def section(cls) -> Section:
        """This class's config section (keys, docs)."""
        return _section_of(cls)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, source: str | None = None) -> Self:
        """From a ``[section]`` table (TOML values); unknown keys raise :class:`ConfigError`."""
        base = Path(source).parent if source and not source.startswith("<") else None
        return cls(**_parse_table(_section_of(cls), d, source, {}, base))

    @classmethod
    def from_config(cls, config: Config) -> Self:
        """This class's section of a validated :class:`Config`."""
        return cls(**config[_section_of(cls).name])


def registered_sections() -> Mapping[str, Section]:
    """Every declared section, in :data:`SECTION_PROVIDERS` order (then any others)."""
    for mod in SECTION_PROVIDERS:
        importlib.import_module(mod)
    rank = {m: i for i, m in enumerate(SECTION_PROVIDERS)}
    order = sorted(_CLASSES.items(), key=lambda kv: (rank.get(kv[1].__module__, len(rank)), kv[0]))
    return MappingProxyType({name: _section_of(cls) for name, cls in order})


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Config:
    """Validated configuration: ``config["session"]["static_patterns"]``.

    Every declared key is present (unset optional keys are None).  ``origins`` maps
    ``(section, key)`` to the file that set the value (:data:`DEFAULTS_ORIGIN` for
    defaults); path keys are absolute (or None when unset).
    """

    sections: Mapping[str, Mapping[str, Any]]
    sources: tuple[str, ...] = ()
    origins: Mapping[tuple[str, str], str] = field(default_factory=dict)

    def __getitem__(self, section: str) -> Mapping[str, Any]:
        try:
            return self.sections[section]
        except KeyError:
            raise KeyError(f"no config section [{section}]; known: {sorted(self.sections)}") from None

    def with_values(self, section: str, **values: Any) -> Config:
        """A copy with some keys of one section replaced (validated like a file;
        relative paths resolve against the current directory)."""
        return config_from_dict({section: values}, source="<with_values>", base=self)


def _parse_table(
    sec: Section,
    table: Mapping[str, Any],
    source: str | None,
    lines: Mapping[tuple[str, ...], int],
    base: Path | None,
) -> dict[str, Any]:
    out = {}
    for k, v in table.items():
        line = lines.get((sec.name, k), lines.get((sec.name,)))
        if k not in sec.keys:
            if k in sec.moved:
                new_sec, new_key = sec.moved[k].split(".", 1)
                raise ConfigError(
                    f"[{sec.name}] {k} has moved to [{new_sec}] {new_key}",
                    path=source,
                    line=line,
                    fix=f"write `{new_key} = {_toml_value(v)}` under [{new_sec}]",
                )
            near = difflib.get_close_matches(k, list(sec.keys), n=2)
            raise ConfigError(
                f"unknown key {k!r} in [{sec.name}]",
                path=source,
                line=line,
                fix=f"did you mean {near}?" if near else f"allowed: {sorted(sec.keys)}",
            )
        out[k] = sec.keys[k].parse(v, source=source, line=line, base=base)
    return out


def _merge(
    base: Config | None,
    data: Mapping[str, Any],
    source: str | None,
    lines: Mapping[tuple[str, ...], int] | None = None,
) -> Config:
    sections = registered_sections()
    lines = lines or {}
    out = {s: dict(v) for s, v in (base.sections.items() if base else ())}
    origins = dict(base.origins) if base else {}
    if not isinstance(data, Mapping):
        raise ConfigError("a config file is a TOML table", path=source)
    folder = Path(source).parent if source and not source.startswith("<") else Path.cwd()
    for sname, table in data.items():
        if sname not in sections:
            near = difflib.get_close_matches(sname, list(sections), n=2)
            raise ConfigError(
                f"unknown section [{sname}]",
                path=source,
                line=lines.get((sname,)),
                fix=f"did you mean {near}?" if near else f"known: {sorted(sections)}",
            )
        if not isinstance(table, Mapping):
            raise ConfigError(f"[{sname}] must be a table", path=source, line=lines.get((sname,)))
        values = _parse_table(sections[sname], table, source, lines, folder)
        out.setdefault(sname, {}).update(values)
        origins.update({(sname, k): source or "<dict>" for k in values})
    return Config(
        MappingProxyType({s: MappingProxyType(v) for s, v in out.items()}),
        (base.sources if base else ()) + ((source,) if source else ()),
        MappingProxyType(origins),
    )


_DEFAULTS: dict[tuple[tuple[str, int], ...], Config] = {}


def _defaults() -> Config:
    """Every declared key at its declared default (cached per set of sections)."""
    sections = registered_sections()
    key = tuple((n, id(s.options)) for n, s in sections.items())
    cfg = _DEFAULTS.get(key)
    if cfg is None:
        values = {n: {k: s.default for k, s in sec.keys.items()} for n, sec in sections.items()}
        cfg = Config(
            MappingProxyType({n: MappingProxyType(v) for n, v in values.items()}),
            (),
            MappingProxyType({(n, k): DEFAULTS_ORIGIN for n, v in values.items() for k in v}),
        )
        _DEFAULTS[key] = cfg
    return cfg


def config_from_dict(
    data: Mapping[str, Any], *, source: str | None = None, base: Config | None = None
) -> Config:
    """Validate ``data`` (``{section: {key: value}}``) and lay it over ``base`` (default: the defaults)."""
    return _merge(base if base is not None else load_config(), data, source)


_TOML_LINE = re.compile(r"at line (\d+)")


def _read(path: Path) -> tuple[Mapping[str, Any], dict[tuple[str, ...], int]]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read config: {e.strerror}", path=path) from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"invalid TOML: not UTF-8 text ({e.reason})", path=path) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = _TOML_LINE.search(str(e))
        raise ConfigError(f"invalid TOML: {e}", path=path, line=int(m.group(1)) if m else None) from None
    return data, key_lines(text)


def load_config(path: str | Path | None = None) -> Config:
    """The declared defaults overlaid with the TOML file ``path`` (if given), validated."""
    base = _defaults()
    if path is None:
        return base
    data, lines = _read(Path(path))
    return _merge(base, data, str(path), lines)


_BARE = r"[A-Za-z0-9_-]+"
_KEY = rf"(?:{_BARE}|\"[^\"]*\"|'[^']*')"
_DOTTED = rf"{_KEY}(?:\s*\.\s*{_KEY})*"
_HEADER_RE = re.compile(rf"\s*\[\s*({_DOTTED})\s*\]\s*(?:#.*)?$")
_ASSIGN_RE = re.compile(rf"\s*({_DOTTED})\s*=")


def _split_key(dotted: str) -> tuple[str, ...]:
    return tuple(p.strip().strip("\"'") for p in re.findall(rf"\s*{_KEY}\s*", dotted))


def key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Line (1-based) where each table and key of a TOML text is first written.

    ``{("ik",): 3, ("ik", "dtype"): 4, ...}``; keys inside multi-line strings or
    arrays are not confused with keys (a light scan: it only serves error messages).
    """
    out: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    depth, in_string = 0, None
    for n, raw in enumerate(text.splitlines(), 1):
        if in_string is None and depth == 0:
            m = _HEADER_RE.match(raw)
            if m and not raw.lstrip().startswith("[["):
                table = _split_key(m.group(1))
                out.setdefault(table, n)
                continue
            m = _ASSIGN_RE.match(raw)
            if m:
                out.setdefault(table + _split_key(m.group(1)), n)
        i = 0
        while i < len(raw):  # track multi-line strings and open arrays
            c = raw[i]
            if in_string is not None:
                if raw.startswith(in_string, i):
                    i += len(in_string)
                    in_string = None
                    continue
                if c == "\\" and in_string[0] == '"':
                    i += 1
            elif raw.startswith('"""', i) or raw.startswith("'''", i):
                in_string = raw[i : i + 3]
                i += 3
                continue
            elif c in "\"'":
                end = raw.find(c, i + 1)
                while c == '"' and end > 0 and raw[end - 1] == "\\":
                    end = raw.find(c, end + 1)
                i = len(raw) if end < 0 else end + 1
                continue
            elif c == "#":
                break
            elif c in "[{":
                depth += 1
            elif c in "]}":
                depth = max(0, depth - 1)
            i += 1
    return out


# --------------------------------------------------------------------------- generated files


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        r = repr(v)
        if "e" in r:  # 1e-05 -> 1e-5
            mant, exp = r.split("e")
            r = f"{mant}e{int(exp)}"
        return r
    if isinstance(v, (str, Path)):
        s = str(v).replace("\\", "\\\\").replace('"', '\\"')
        return f'"{s}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        if not v:
            return "{}"
        keys = (k if re.fullmatch(_BARE, k) else _toml_value(k) for k in v)
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in zip(keys, v.values())) + " }"
    raise TypeError(f"no TOML form for {v!r}")


def _comment(text: str, width: int = 88) -> list[str]:
    return textwrap.wrap(text, width, initial_indent="# ", subsequent_indent="# ", break_on_hyphens=False)


def default_toml() -> str:
    """``configs/default.toml``: every section and key with its default, help and bounds."""
    lines = [
        "# Every run setting with its default.  GENERATED from the options dataclasses",
        f"# (pipeline/*/options.py) by `{_GENERATOR}`; do not edit -",
        "# change the declaration instead.  A user config (`--config FILE`) sets single keys;",
        "# unknown sections and keys are errors.  Reference: docs/configuration.md.",
    ]
    for name, sec in registered_sections().items():
        cls = sec.options
        lines += ["", f"[{name}]".ljust(32) + f"# {cls.__qualname__}, {cls.__module__.replace('.', '/')}.py"]
        lines += _comment(sec.doc)
        for s in sec.keys.values():
            lines.append("")
            lines += _comment(s.help)
            notes = [f"allowed: {s.allowed_text()}"] if s.allowed_text() else []
            unset = s.default is None and s.kind != "path"
            if unset:
                notes.append(f"not set: {s.unset}" if s.unset else "not set by default")
            lines += _comment("; ".join(notes))
            if unset:
                lines.append(f"# {s.name} =")
            else:
                lines.append(f"{s.name} = {_toml_value('' if s.default is None else s.default)}")
    return "\n".join(lines) + "\n"


def _md(text: str) -> str:
    return text.replace("|", "\\|")


def docs_tables() -> str:
    """The generated part of ``docs/configuration.md``: one table per section."""
    out = []
    for name, sec in registered_sections().items():
        cls = sec.options
        out += [
            f"### `[{name}]`",
            "",
            f"{sec.doc}. Declared by `{cls.__qualname__}` in `{cls.__module__.replace('.', '/')}.py`.",
            "",
            "| key | type | default | allowed | meaning |",
            "|---|---|---|---|---|",
        ]
        for s in sec.keys.values():
            if s.default is None and s.kind == "path":
                default = '`""` (unset)'
            elif s.default is None:
                default = f"unset ({s.unset})" if s.unset else "unset"
            else:
                default = f"`{_toml_value(s.default)}`"
            meaning = s.help + ("" if s.affects_outputs else " (not part of the resume fingerprint)")
            out.append(
                f"| `{s.name}` | {s.type_text} | {_md(default)} | {_md(s.allowed_text())} | {_md(meaning)} |"
            )
        if sec.moved:
            moved = ", ".join(
                f"`{k}` → `[{v.split('.')[0]}] {v.split('.', 1)[1]}`" for k, v in sec.moved.items()
            )
            out += ["", f"Moved keys (an error naming the new place): {moved}."]
        out.append("")
    return "\n".join(out)


_DOCS_BEGIN = f"<!-- generated by `{_GENERATOR}` from the options dataclasses: do not edit below -->"
_DOCS_END = "<!-- end of generated tables -->"


def _checkout() -> Path:
    return Path(__file__).resolve().parents[2]


def _generated(root: Path) -> dict[Path, str]:
    """``{file: wanted text}`` of the generated files in a checkout ``root``."""
    docs = root / "docs" / "configuration.md"
    old = (
        docs.read_text(encoding="utf-8")
        if docs.is_file()
        else f"# Configuration\n\n{_DOCS_BEGIN}\n{_DOCS_END}\n"
    )
    if _DOCS_BEGIN not in old or _DOCS_END not in old:
        raise ConfigError("the generated-tables markers are missing", path=docs, fix=f"restore {_DOCS_BEGIN}")
    head, rest = old.split(_DOCS_BEGIN, 1)
    tail = rest.split(_DOCS_END, 1)[1]
    return {
        root / "configs" / "default.toml": default_toml(),
        docs: f"{head}{_DOCS_BEGIN}\n\n{docs_tables()}\n{_DOCS_END}{tail}",
    }


def stale_files(root: Path | None = None) -> list[Path]:
    """Generated files of the checkout that differ from what the declarations give."""
    wanted = _generated(root or _checkout())
    return [p for p, text in wanted.items() if not p.is_file() or p.read_text(encoding="utf-8") != text]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m pipeline.core.config [--write | --check]``."""
    ap = argparse.ArgumentParser(
        prog="python -m pipeline.core.config",
        description="Print the default run configuration, or regenerate configs/default.toml and "
        "the tables of docs/configuration.md from the options dataclasses.",
    )
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="rewrite the generated files of this checkout")
    g.add_argument("--check", action="store_true", help="exit 1 if a generated file is out of date")
    a = ap.parse_args(argv)
    if not (a.write or a.check):
        sys.stdout.write(default_toml())
        return 0
    root = _checkout()
    if not (root / "pyproject.toml").is_file():
        print(f"{root}: not a source checkout (no pyproject.toml)", file=sys.stderr)
        return 2
    stale = stale_files(root)
    if a.check:
        for p in stale:
            print(f"{p}: out of date; run `{_GENERATOR}`", file=sys.stderr)
        return 1 if stale else 0
    for p, text in _generated(root).items():
        if p in stale:
            atomic_write_text(p, text)
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":  # run the registry's own module, not a second copy of it
    from pipeline.core import config as _config

    raise SystemExit(_config.main())
