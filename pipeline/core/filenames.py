"""Names of the files and folders we create from names found in the data.

Session folders, trial stems and subject names come from other people's file
systems and capture software: any script, spaces, slashes, control characters,
leading dashes, 250-character nested folder names.  :func:`safe_stem` turns such a
name into one that is safe on every common file system and shell:

- Unicode NFC normalisation first (a name typed on macOS, NFD, and the same name
  typed on Windows, NFC, become one name);
- **letters, combining marks and digits of any script are kept** (``Pätiënt_日本語``
  stays readable, so two patients do not collapse into one ``P_ti_nt``), as are
  ``. _ + -``; every run of other characters (spaces, ``/``, ``\\``, ``:``, quotes,
  control and invisible format characters such as bidi overrides) becomes one ``_``;
- leading ``-``, ``+``, ``.`` and ``_`` are stripped (``-rf``, ``--force`` and
  ``.hidden`` would otherwise be options to shell tools or hidden files, and a name
  starting with ``-`` or ``+`` a formula in a spreadsheet), trailing ``.`` and ``_``
  too (Windows drops trailing dots);
- Windows device names (``CON``, ``NUL``, ``COM1`` ...) get a trailing ``_``;
- at most :data:`MAX_NAME_BYTES` bytes of UTF-8 (file systems limit a name to 255
  bytes; our suffixes -- ``_marker_errors.csv``, temp and staging suffixes -- need
  room): a longer name keeps its first bytes and ends in ``_`` plus 8 hex digits of
  the SHA-256 of the whole name, so it stays stable between runs and distinct.

``safe_stem(safe_stem(x)) == safe_stem(x)``: writers may sanitise a name again.

:func:`unique_stems` makes a list of such names unique ignoring case (``casefold``:
macOS and Windows file systems are case-insensitive) with ``_2``, ``_3`` ... suffixes,
still within the byte bound.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata
from collections.abc import Iterable

__all__ = ["MAX_NAME_BYTES", "safe_stem", "unique_stems", "bounded_name"]

#: bound of every name we derive from the data, in UTF-8 bytes (255 is the file-system limit)
MAX_NAME_BYTES = 120
_KEEP = frozenset("._+-")
_WINDOWS_DEVICES = re.compile(r"^(con|prn|aux|nul|com[0-9]|lpt[0-9])(\..*)?$", re.IGNORECASE)
_HASH_HEX = 8


def _kept(c: str) -> bool:
    return c in _KEEP or unicodedata.category(c)[0] in "LMN"


def bounded_name(name: str, max_bytes: int = MAX_NAME_BYTES) -> str:
    """``name`` if its UTF-8 form fits in ``max_bytes``, else its longest prefix that fits
    with ``_`` and 8 hex digits of its SHA-256 (stable, distinct for distinct names)."""
    raw = name.encode("utf-8")
    if len(raw) <= max_bytes:
        return name
    tag = "_" + hashlib.sha256(raw).hexdigest()[:_HASH_HEX]
    head = raw[: max(max_bytes - len(tag), 1)].decode("utf-8", errors="ignore").rstrip("._-")
    return (head or "n") + tag


def safe_stem(text: str, max_bytes: int = MAX_NAME_BYTES) -> str:
    """File-name-safe version of ``text`` (see the module docstring); never empty."""
    s = unicodedata.normalize("NFC", text).strip()
    out, bad = [], False
    for c in s:
        if _kept(c):
            out.append(c)
            bad = False
        elif not bad:
            out.append("_")
            bad = True
    s = "".join(out).lstrip("-+._").rstrip("._")
    if not s:
        return "unnamed"
    if _WINDOWS_DEVICES.match(s):
        s += "_"
    return bounded_name(s, max_bytes)


def unique_stems(
    pairs: Iterable[tuple[str | None, str]],
    taken: Iterable[str] = (),
    max_bytes: int = MAX_NAME_BYTES,
) -> list[str]:
    """``subject__trial`` stems (or ``trial`` when subject is None), safe, unique ignoring
    case among themselves and ``taken``, each at most ``max_bytes`` bytes."""
    used = {t.casefold() for t in taken}
    out = []
    for subject, trial in pairs:
        base = safe_stem(trial) if subject is None else f"{safe_stem(subject)}__{safe_stem(trial)}"
        base = bounded_name(base, max_bytes)
        stem, k = base, 1
        while stem.casefold() in used:
            k += 1
            stem = bounded_name(base, max_bytes - len(f"_{k}")) + f"_{k}"
        used.add(stem.casefold())
        out.append(stem)
    return out
