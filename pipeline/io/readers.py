"""``read_trial(path)``: one TRC, TRB or C3D file -> :class:`~pipeline.io.trial.Trial`.

The extension picks the reader (``.trc``, ``.trb``, ``.c3d``, any case), but
the first bytes decide whether the file really is that format: a C3D renamed
to ``.trc`` or an OpenSim ``.mot`` passed as a trial is refused with an error
that says what the file looks like and how to fix it, instead of failing deep
inside a parser.  The helpers the format modules share (:func:`read_bytes`,
:func:`finish_trial`, ...) live in :mod:`.reader_base`, below them.
"""

from __future__ import annotations

from pathlib import Path

from ..core.errors import UnreadableTrialError
from ..core.vocabulary import Vocabulary
from .c3d import read_c3d
from .reader_base import read_bytes
from .trb import read_trb
from .trc import read_trc
from .trial import Trial

__all__ = ["read_trial", "sniff", "TRIAL_EXTENSIONS"]

#: extension -> format name
TRIAL_EXTENSIONS = {".trc": "trc", ".trb": "trb", ".c3d": "c3d"}

_TRB_MAGIC = b"\x00\x00\x00\x00\xff\xff\xff\xff"
_SNIFF_BYTES = 4096


def read_trial(
    path: str | Path, *, vocabulary: Vocabulary | None = None, subject: str | None = None
) -> Trial:
    """Read one marker trial; positions ``(F, M, 3)`` in metres, NaN where missing.

    ``vocabulary`` (default :func:`pipeline.core.vocabulary.default_vocabulary`) maps
    marker names to canonical keywords (``Trial.keywords``).  ``subject`` selects
    one subject of a multi-subject C3D (Vicon label prefixes); for TRC/TRB it must
    match the file's subject if the file names one.  Raises
    :class:`UnreadableTrialError` for a missing or empty file, a file that is
    not the format its extension says, or one that holds no marker samples;
    what a lenient reader can repair (duplicate labels, header variants, unit
    spellings, a truncated data section, ...) is read and reported in
    ``Trial.warnings`` and ``Trial.findings``.
    """
    p = Path(path)
    ext = p.suffix.lower()
    head = read_bytes(p, limit=_SNIFF_BYTES)
    found = sniff(head)
    want = TRIAL_EXTENSIONS.get(ext)
    if want is None:
        hint = (
            f"its content looks like {_DESCRIPTION[found]}: rename it to .{found}"
            if found in TRIAL_EXTENSIONS.values()
            else "trials must be .trc, .trb or .c3d files"
        )
        raise UnreadableTrialError(
            f"unknown trial file extension {p.suffix or '(none)'!r}; content looks like "
            f"{_DESCRIPTION.get(found, found)}",
            path=p,
            fix=hint,
        )
    if found != want:
        if found in TRIAL_EXTENSIONS.values():
            fix = f"the content is {_DESCRIPTION[found]}: rename the file to {p.stem}.{found}"
        else:
            fix = f"export the trial as {_DESCRIPTION[want]} (or pick the right file)"
        raise UnreadableTrialError(
            f"file named .{want} but its content looks like {_DESCRIPTION.get(found, found)}", path=p, fix=fix
        )
    if want == "trc":
        trial = read_trc(p, vocabulary=vocabulary)
    elif want == "trb":
        trial = read_trb(p, vocabulary=vocabulary)
    else:
        return read_c3d(p, vocabulary=vocabulary, subject=subject)
    if subject is not None and trial.subject not in (None, subject):
        raise UnreadableTrialError(
            f"file belongs to subject {trial.subject!r}, not {subject!r}",
            path=p,
            fix="check session.toml's subject or the file",
        )
    return trial


_DESCRIPTION = {
    "trc": "a TRC text trajectory file",
    "trb": "a Motion Analysis TRB binary file",
    "c3d": "a C3D file",
    "mot": "an OpenSim/SIMM motion or storage file (.mot/.sto), not marker trajectories",
    "xml": "an XML document (an OpenSim .osim model or setup file?)",
    "jnt": "a SIMM joint file (.jnt), not marker trajectories",
    "zip": "a ZIP/gzip archive (unpack it first)",
    "utf16": "UTF-16 text (save it as UTF-8 or ASCII)",
    "text": "text that is not a TRC file (no 'PathFileType' first line)",
    "binary": "unrecognised binary data",
}


def sniff(head: bytes) -> str:
    """Name the format of a file from its first bytes.

    Returns ``"trc"``, ``"trb"``, ``"c3d"`` or a non-trial kind (``"mot"``,
    ``"xml"``, ``"jnt"``, ``"zip"``, ``"utf16"``, ``"text"``, ``"binary"``).
    """
    if head.startswith(_TRB_MAGIC):
        return "trb"
    # C3D: byte 1 is the key 0x50, byte 0 the (1-based) parameter block number;
    # a real header has NUL bytes (high bytes of small counts), text never does
    if (
        len(head) >= 2
        and head[1] == 0x50
        and 1 <= head[0] <= 127
        and (b"\x00" in head[:512] or len(head) < 8)
    ):
        return "c3d"
    if head[:2] in (b"PK", b"\x1f\x8b"):
        return "zip"
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return "utf16"
    if b"\x00" in head:
        return "binary"
    text = head.decode("latin-1").lstrip("\ufeff\xef\xbb\xbf \t\r\n")
    low = text.lower()
    if low.startswith("pathfiletype"):
        return "trc"
    if low.startswith("<?xml") or low.startswith("<"):
        return "xml"
    if "endheader" in low:
        return "mot"
    if "beginsegment" in low or "beginjoint" in low or "begingencoord" in low:
        return "jnt"
    return "text"
