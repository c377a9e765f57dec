"""Gait events of a trial: :class:`Event` (frozen) and the label rules that classify them.

An event is a side (``right`` / ``left`` / ``general``), a kind (``foot_strike``,
``foot_off`` or a generic ``event``), a time in seconds on the trial's own clock
(:meth:`pipeline.io.trial.Trial.times`: ``(frame - 1) / rate``) and the 1-based
frame number in the recording (``round(time * rate) + 1``, so frame ``first_frame``
is index 0 of the trial's arrays), the label as written, and where it came from:
``source = "file"`` for events read from the file (C3D ``EVENT`` group or header
events) and ``"detected:<method>"`` for events found from the kinematics
(:mod:`pipeline.gait.events`).

:func:`classify_event` turns what files write into side and kind.  Labels are
matched after upper-casing and dropping everything but letters and digits:

=============  ==================================================================
foot strike    FOOT STRIKE, FOOT CONTACT, HEEL STRIKE, HEEL CONTACT, INITIAL CONTACT,
               TOUCH DOWN, FS, HS, IC, FC, HC, TD, ON, STRIKE, CONTACT
foot off       FOOT OFF, TOE OFF, FOOT LIFT, LIFT OFF, FO, TO, OFF, LIFTOFF
side prefix    RIGHT / LEFT / R / L (``RHS``, ``Left Foot Off``, ``R_FS``) or suffix
               (``HS_R``, ``FootStrikeLeft``)
=============  ==================================================================

Vicon and the c3d.org samples write ``Foot Strike`` / ``Foot Off`` / ``Event`` with
the side in ``EVENT:CONTEXTS`` (``Right`` / ``Left`` / ``General``) and an icon
(``EVENT:ICON_IDS`` 1 = foot strike, 2 = foot off, 0 = general); old files keep
4-character labels in the header (``RHS``, ``LTO``, ``RIC``, ``STRT``).  The
context decides the side when it is Right or Left, then the label; the label
decides the kind, then the icon, then the description ("... strikes the ground",
"... leaves the ground").  Anything else is a generic ``event`` that keeps its
label (``STRT``, ``STOP``, ``EOF``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["Event", "EVENT_KINDS", "EVENT_SIDES", "EVENT_SOURCES", "classify_event", "frame_of_time"]

EVENT_KINDS = ("foot_strike", "foot_off", "event")
EVENT_SIDES = ("right", "left", "general")
#: where an event came from: the file, or a detection method (pipeline.gait.events)
EVENT_SOURCES = ("file", "detected:zeni", "detected:velocity")

_STRIKE = (
    "FOOTSTRIKE",
    "FOOTCONTACT",
    "HEELSTRIKE",
    "HEELCONTACT",
    "INITIALCONTACT",
    "TOUCHDOWN",
    "STRIKE",
    "CONTACT",
    "FS",
    "HS",
    "IC",
    "FC",
    "HC",
    "TD",
    "ON",
)
_OFF = ("FOOTOFF", "TOEOFF", "FOOTLIFT", "LIFTOFF", "TOELIFT", "OFF", "FO", "TO")
_KIND_OF = {**{k: "foot_strike" for k in _STRIKE}, **{k: "foot_off" for k in _OFF}}
_SIDE_WORDS = (("RIGHT", "right"), ("LEFT", "left"), ("R", "right"), ("L", "left"))
_ICON_KIND = {1: "foot_strike", 2: "foot_off"}
_NON_ALNUM = re.compile(r"[^A-Z0-9]")


@dataclass(frozen=True)
class Event:
    """One gait event (module docstring): side, kind, time (s), 1-based frame, label, source."""

    side: str
    kind: str
    time: float
    frame: int
    label: str = ""
    source: str = "file"
    subject: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if self.side not in EVENT_SIDES:
            raise ValueError(f"event side must be one of {EVENT_SIDES}, not {self.side!r}")
        if self.kind not in EVENT_KINDS:
            raise ValueError(f"event kind must be one of {EVENT_KINDS}, not {self.kind!r}")
        if self.source not in EVENT_SOURCES:
            raise ValueError(f"event source must be one of {EVENT_SOURCES}, not {self.source!r}")

    @property
    def detected(self) -> bool:
        """True for an event found from the kinematics, False for one read from the file."""
        return self.source != "file"

    def index(self, first_frame: int) -> int:
        """0-based index of the event's frame in a trial whose first frame is ``first_frame``."""
        return int(self.frame) - int(first_frame)


def frame_of_time(time: float, rate: float) -> int:
    """1-based frame number of ``time`` (s) on a trial clock where frame 1 is at 0 s."""
    return int(round(float(time) * float(rate))) + 1


def _label_kind_side(label: str) -> tuple[str | None, str | None]:
    """``(kind, side)`` read from a label alone (None where it says nothing)."""
    key = _NON_ALNUM.sub("", label.upper())
    if not key:
        return None, None
    if key in _KIND_OF:
        return _KIND_OF[key], None
    for word, side in _SIDE_WORDS:
        if key.startswith(word) and key[len(word) :] in _KIND_OF:
            return _KIND_OF[key[len(word) :]], side
        if key.endswith(word) and key[: -len(word)] in _KIND_OF:
            return _KIND_OF[key[: -len(word)]], side
    for word, side in _SIDE_WORDS[:2]:  # "Right" / "Left" alone, or with an unknown rest
        if key.startswith(word) or key.endswith(word):
            return None, side
    return None, None


def _description_kind(description: str) -> str | None:
    d = description.lower()
    if re.search(r"\b(strikes?|contacts?|touch(es)? down)\b", d):
        return "foot_strike"
    if re.search(r"\b(leaves?|ceases?|lifts? off|toe off|foot off)\b", d):
        return "foot_off"
    return None


def classify_event(
    label: str, context: str = "", icon_id: int | None = None, description: str = ""
) -> tuple[str, str, str | None]:
    """``(side, kind, conflict)`` of an event as a file writes it (see the module docstring).

    ``conflict`` is a sentence when the context and the label disagree on the side
    (the context wins), else None.
    """
    kind, label_side = _label_kind_side(label)
    ctx = context.strip().lower()
    ctx_side = {"right": "right", "left": "left", "r": "right", "l": "left"}.get(ctx)
    conflict = None
    if ctx_side is not None and label_side is not None and ctx_side != label_side:
        conflict = f"event {label!r}: context {context!r} and the label disagree on the side; context kept"
    side = ctx_side or label_side or "general"
    if kind is None and icon_id is not None:
        kind = _ICON_KIND.get(int(icon_id))
    if kind is None and description:
        kind = _description_kind(description)
    return side, kind or "event", conflict
