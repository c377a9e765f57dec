"""``importVariables.txt``: map custom marker names to SIMM keywords (spec section 3.1).

Format (our reading of the spec; SIMM User Guide section 5.4.1 is not available)::

    # comment line            (also "// comment"; "/* ... */" blocks may span lines)
    my_sacral<TAB>marker<TAB>VSacral
    R Knee Out<TAB>marker<TAB>RKneeLat      names may contain spaces, hence the TABs

* One record per line: ``name``, ``type``, ``value`` separated by TABs (runs of
  TABs count as one separator; fields are stripped).  A line without a TAB is an
  error: the name could contain spaces, so a space cannot end it.
* Record type ``marker`` (case-insensitive): ``value`` is a keyword of
  ``configs/markers.toml`` or a synonym (case-insensitive).  Other record types
  (SIMM also maps analog channels etc.) are ignored with a warning.
* ``#`` and ``//`` start a comment only at the start of a line (after blanks), so
  a marker name may contain them; ``/* */`` is removed anywhere.
* Errors (``MarkerSetError`` with file and line): a line without a TAB, a
  ``marker`` record without exactly three fields, an unknown keyword, one name
  mapped to two keywords, two names claiming one keyword.  Repeating the same
  mapping only warns.
* Lookup (:func:`find_import_variables`): the session folder first, then the
  configured resources folder (``[session] resources``); the file name matches
  case-insensitively (files come from Windows).
"""

from __future__ import annotations

import difflib
import logging
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import MarkerSetError, SessionError
from ..core.vocabulary import Vocabulary, default_vocabulary, normalize_name

__all__ = [
    "FILE_NAME",
    "ImportVariables",
    "parse_import_variables",
    "read_import_variables",
    "find_import_variables",
    "find_file",
]

FILE_NAME = "importVariables.txt"
_LOG = logging.getLogger(__name__)
_BLOCK = re.compile(r"/\*.*?\*/", re.S)
_MAX_BYTES = 10_000_000  # a mapping file is a few kB; refuse anything absurd


@dataclass(frozen=True)
class ImportVariables(Mapping[str, str]):
    """Parsed mappings: ``name -> canonical keyword`` (a Mapping, in file order).

    Pass it to :meth:`pipeline.core.vocabulary.Vocabulary.with_mappings`.
    """

    path: Path | None
    pairs: tuple[tuple[str, str], ...]
    lines: tuple[int, ...]
    warnings: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> str:
        for n, k in self.pairs:
            if n == name:
                return k
        raise KeyError(name)

    def __iter__(self) -> Iterator[str]:
        return (n for n, _ in self.pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    def line_of(self, name: str) -> int:
        """Line number (1-based) of the record that maps ``name``."""
        for (n, _), ln in zip(self.pairs, self.lines):
            if n == name:
                return ln
        raise KeyError(name)


def _strip_blocks(text: str, path) -> str:
    # Replace /* */ by the newlines it spans so line numbers stay right.
    out = _BLOCK.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    if "/*" in out:
        line = out[: out.index("/*")].count("\n") + 1
        raise MarkerSetError("unterminated '/*' comment", path=path, line=line, fix="close it with '*/'")
    return out


def parse_import_variables(
    text: str, *, path: str | Path | None = None, vocabulary: Vocabulary | None = None
) -> ImportVariables:
    """Parse the text of an importVariables file (see the module docstring)."""
    vocab = vocabulary or default_vocabulary()
    pairs: list[tuple[str, str]] = []
    lines: list[int] = []
    warnings: list[str] = []
    by_name: dict[str, tuple[str, int]] = {}  # normalised name -> (keyword, line)
    by_kw: dict[str, tuple[str, int]] = {}  # keyword -> (name, line)

    def warn(msg: str) -> None:
        warnings.append(msg)
        _LOG.warning(msg)

    for ln, raw in enumerate(_strip_blocks(text, path).split("\n"), start=1):
        line = raw.rstrip("\r")
        head = line.strip()
        if not head or head.startswith(("#", "//")):
            continue
        if "\t" not in line:
            raise MarkerSetError(
                f"no TAB in {head!r}",
                path=path,
                line=ln,
                fix="write name<TAB>marker<TAB>Keyword (names may contain spaces, "
                "so the fields must be separated by TABs)",
            )
        fields = [f.strip() for f in line.split("\t") if f.strip()]
        if len(fields) < 2:
            raise MarkerSetError(
                f"incomplete record {head!r}", path=path, line=ln, fix="write name<TAB>marker<TAB>Keyword"
            )
        name, kind = fields[0], fields[1].casefold()
        if kind != "marker":
            warn(f"{path}:{ln}: record type {fields[1]!r} ignored (only 'marker' records are used)")
            continue
        if len(fields) != 3:
            raise MarkerSetError(
                f"a marker record has 3 fields, found {len(fields)}: {fields}",
                path=path,
                line=ln,
                marker=name,
                fix="write name<TAB>marker<TAB>Keyword",
            )
        if not vocab.is_keyword(fields[2]):
            near = difflib.get_close_matches(fields[2], vocab.keywords, n=3)
            raise MarkerSetError(
                f"unknown keyword {fields[2]!r}",
                path=path,
                line=ln,
                marker=name,
                fix=(f"did you mean {near}? " if near else "")
                + "keywords are listed in configs/markers.toml / docs/markers.md",
            )
        kw = vocab.canonical(fields[2])
        key = normalize_name(name)
        if key in by_name:
            old_kw, old_ln = by_name[key]
            if old_kw != kw:
                raise MarkerSetError(
                    f"marker {name!r} mapped to {kw} here and to {old_kw} on line {old_ln}",
                    path=path,
                    line=ln,
                    marker=name,
                    fix="keep one of the two lines",
                )
            warn(f"{path}:{ln}: repeats the mapping of line {old_ln} ({name!r} -> {kw})")
            continue
        if kw in by_kw:
            old_name, old_ln = by_kw[kw]
            raise MarkerSetError(
                f"markers {old_name!r} (line {old_ln}) and {name!r} both claim keyword {kw}",
                path=path,
                line=ln,
                marker=name,
                fix="map each keyword from one marker name only",
            )
        builtin = vocab.keyword(name, approximate=True)
        if builtin is not None and builtin != kw:
            warn(f"{path}:{ln}: {name!r} is a built-in name of {builtin}; this file maps it to {kw}")
        by_name[key] = (kw, ln)
        by_kw[kw] = (name, ln)
        pairs.append((name, kw))
        lines.append(ln)
    return ImportVariables(None if path is None else Path(path), tuple(pairs), tuple(lines), tuple(warnings))


def read_import_variables(path: str | Path, *, vocabulary: Vocabulary | None = None) -> ImportVariables:
    """Read and parse one importVariables file; errors name the file and line."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > _MAX_BYTES:
            raise MarkerSetError(
                f"file is {size} bytes; an importVariables file is a few kB",
                path=p,
                fix="point to the right file",
            )
        data = p.read_bytes()
    except OSError as e:
        raise MarkerSetError(f"cannot read importVariables file: {e.strerror}", path=p) from None
    extra: tuple[str, ...] = ()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("cp1252", errors="replace")  # SIMM runs on Windows
        extra = (f"{p}: not UTF-8; decoded as Windows-1252",)
        _LOG.warning(extra[0])
    iv = parse_import_variables(text, path=p, vocabulary=vocabulary)
    return ImportVariables(iv.path, iv.pairs, iv.lines, extra + iv.warnings)


def find_file(folder: Path, name: str) -> Path | None:
    """``folder/name`` matched case-insensitively; None if absent.

    An exact match wins; several case-variants without an exact match are an error.
    """
    exact = folder / name
    if exact.is_file():
        return exact
    if not folder.is_dir():
        return None
    hits = sorted(p for p in folder.iterdir() if p.name.casefold() == name.casefold() and p.is_file())
    if len(hits) > 1:
        raise SessionError(
            f"several files named like {name!r}: {[h.name for h in hits]}",
            path=folder,
            fix="keep one of them",
        )
    return hits[0] if hits else None


def find_import_variables(folder: str | Path, resources: str | Path | None = None) -> Path | None:
    """The importVariables.txt that applies to a session folder, or None."""
    for d in (Path(folder), None if resources is None else Path(resources)):
        if d is not None:
            hit = find_file(d, FILE_NAME)
            if hit is not None:
                return hit
    return None
