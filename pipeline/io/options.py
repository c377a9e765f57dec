"""``SessionOptions``: how session folders are read (run-config section ``[session]``).

:mod:`pipeline.io.session` reads these keys from the validated
:class:`~pipeline.core.config.Config` (``config["session"]["extensions"]``); this
module is where they are declared (see :mod:`pipeline.core.config`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from ..core.config import Options, setting
from .body_size import UNIT_CHOICES
from .lab_frame import VERTICAL_CHOICES

__all__ = ["SessionOptions", "PERSONAL_SOURCES"]

#: where subject measurements can come from (``personal_precedence``)
PERSONAL_SOURCES = ("personal.dat", "vsk", "c3d")


def _no_blank(v: tuple[str, ...]) -> str | None:
    return None if all(x.strip() for x in v) else "must not contain empty strings"


def _extensions(v: tuple[str, ...]) -> str | None:
    return (
        None if all(x.startswith(".") and len(x) > 1 for x in v) else "must be a list like ['.trc', '.c3d']"
    )


@dataclass(frozen=True)
class SessionOptions(Options, section="session", doc="How session folders are read"):
    """Settings of session discovery and loading (``[session]``)."""

    static_patterns: tuple[str, ...] = setting(
        ("static", "cal", "stand", "tpose"),
        "the static trial is the one trial whose file stem contains one of these (case-insensitive "
        'substring); session.toml `static = "..."` overrides',
        nonempty=True,
        check=_no_blank,
    )
    extensions: tuple[str, ...] = setting(
        (".trc", ".trb", ".c3d"), "trial file extensions (case-insensitive)", nonempty=True, check=_extensions
    )
    resources: Path | None = setting(
        None,
        "folder searched for importVariables.txt after the session folder (relative to the config "
        'file that sets it; "" = none)',
    )
    vocabulary: Path | None = setting(
        None,
        "user marker vocabulary (TOML in the configs/markers.toml format) that extends or overrides the "
        'built-in names (relative to the config file that sets it; "" = built-in only; docs/markers.md '
        "section 1.5)",
    )
    personal_precedence: tuple[str, ...] = setting(
        PERSONAL_SOURCES,
        "where subject measurements come from, highest precedence first",
        choices=PERSONAL_SOURCES,
        unique=True,
    )
    keep_unknown_markers: bool = setting(
        True, "keep markers without a keyword in the batch (by normalised name, flagged)"
    )
    dtype: Literal["float64", "float32"] = setting("float64", "dtype of the batch tensors")
    vertical: str = setting(
        "auto",
        'lab up axis: "auto" (from the static trial\'s markers), "none", or "+x" ... "-z"; trials are '
        "rotated so that up is the models' +Y (pipeline/io/lab_frame.py)",
        choices=VERTICAL_CHOICES,
    )
    units: str = setting(
        "auto",
        'length units of the trials: "auto" (body sizes checked against human ranges; a trial whose '
        "declared unit is impossible and one other unit fits is read in that unit, with an error-level "
        'QC flag units_corrected), "trust" (the files\' units; an impossible one fails the session naming '
        'the unit to set), or "mm"/"cm"/"m"/"in" (every trial is in that unit whatever it declares); '
        "session.toml `units` overrides (pipeline/io/body_size.py)",
        choices=UNIT_CHOICES,
    )
