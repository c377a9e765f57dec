"""Session folders: one static trial, motion trials, optional mapping/measurement files.

A session folder holds TRC/TRB/C3D trials plus, optionally, ``importVariables.txt``,
``personal.dat``, one ``*.vsk`` and ``session.toml``::

    static = "S01_cal.c3d"             # the static trial (else found by [session] static_patterns)
    motions = ["walk*.c3d"]            # file names or glob patterns (default: every other trial)
    exclude = ["*_old.trc"]            # glob patterns never used as trials
    subject = "S01"                    # default: the folder name
    personal = "../S01_personal.dat"   # default: personal.dat in the folder
    vsk = "S01.vsk"                    # default: the one *.vsk in the folder
    import_variables = "map.txt"       # default: session folder, then [session] resources
    units = "mm"                       # default: [session] units (auto, trust, mm, cm, m, in)

:func:`discover_session` only lists files and parses ``session.toml``;
:func:`load_session` reads everything; :func:`pipeline.io.batch.load_sessions`
builds the torch :class:`~pipeline.io.batch.SessionBatch` for many subjects.

What cannot stop a session is recorded as a :class:`SessionFinding` (the QC's flags):

- an unreadable **motion** trial is left out (``trial_failed``, error, with the
  reader's reason and fix); only an unreadable static trial fails the session;
- a trial the reader found truncated (reader finding ``truncated``) is used with the
  frames present (``trial_truncated``: error when more than 1 % of the declared frames
  are missing, else warning);
- a trial whose declared length unit gives an impossible body size is read in the unit
  that fits (``units_corrected``, error; :mod:`.body_size`, ``[session] units``).
"""

from __future__ import annotations

import fnmatch
import logging
import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import Config, load_config
from ..core.errors import ConfigError, PipelineError, SessionError
from ..core.vocabulary import Vocabulary, check_unique_keywords, vocabulary_for
from .body_size import UNIT_CHOICES, check_units
from .import_variables import FILE_NAME as IMPORT_VARIABLES
from .import_variables import find_file, read_import_variables
from .lab_frame import LabFrame, align_vertical
from .personal import Personal, merge_personal, personal_from_processing, personal_from_vsk, read_personal
from .readers import read_trial
from .trial import Trial

__all__ = ["Session", "LoadedSession", "SessionFinding", "discover_session", "load_session", "SESSION_FILE"]

_LOG = logging.getLogger(__name__)
SESSION_FILE = "session.toml"
PERSONAL_FILE = "personal.dat"
_SESSION_KEYS = {
    "static": str,
    "motions": list,
    "exclude": list,
    "subject": str,
    "personal": str,
    "vsk": str,
    "import_variables": str,
    "units": str,
}
_EXAMPLE = {str: '"..."', list: '["walk*.c3d"]'}
#: a truncated trial missing more than this fraction of its declared frames is an error flag
TRUNCATED_ERROR_FRACTION = 0.01


@dataclass(frozen=True)
class Session:
    """What a session folder contains (paths only; nothing heavy is read)."""

    folder: Path
    subject: str
    static: Path
    motions: tuple[Path, ...]
    import_variables: Path | None = None
    personal: Path | None = None
    vsk: Path | None = None
    settings: Path | None = None  # session.toml
    warnings: tuple[str, ...] = ()
    units: str | None = None  # session.toml's units, overriding [session] units


@dataclass(frozen=True)
class SessionFinding:
    """Something the QC must flag about one trial of a session that still ran.

    ``code``: ``trial_failed`` | ``trial_truncated`` | ``units_corrected``; ``severity``:
    ``error`` | ``warning``; ``file``: the trial's file name; ``details``: the numbers.
    """

    code: str
    severity: str
    file: str
    message: str
    fix: str | None = None
    details: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "code": self.code,
            "severity": self.severity,
            "file": self.file,
            "message": self.message,
            "fix": self.fix,
            "details": dict(self.details),
        }


@dataclass(frozen=True, eq=False)
class LoadedSession:
    """A session with every file read: trials in metres, merged personal data."""

    session: Session
    vocabulary: Vocabulary
    static: Trial
    motions: tuple[Trial, ...]
    personal: Personal
    warnings: tuple[str, ...] = ()
    lab_frame: LabFrame = field(default_factory=LabFrame)  # the vertical rotation (lab -> model)
    findings: tuple[SessionFinding, ...] = ()

    @property
    def lab_rotation(self) -> np.ndarray:
        """``(3, 3)`` lab -> model frame (``lab_frame.rotation``)."""
        return self.lab_frame.rotation


_TOML_AT = re.compile(r"\(at line (\d+), column (\d+)\)")
_TOML_FIX = (
    'fix the TOML syntax there: strings need quotes (static = "S01_static.trc"), lists '
    'brackets (motions = ["walk*.c3d"]), one key = value per line'
)


def _key_line(text: str, key: str) -> int | None:
    """1-based line where ``key`` is assigned at the top level of a TOML text."""
    pat = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=")
    return next((n for n, line in enumerate(text.splitlines(), 1) if pat.match(line)), None)


def _read_settings(path: Path) -> dict:
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", path=path) from None
    except UnicodeDecodeError as e:
        raise ConfigError(
            f"not UTF-8 text (byte {e.start})",
            path=path,
            line=path.read_bytes()[: e.start].count(b"\n") + 1,
            fix="save session.toml as UTF-8",
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = _TOML_AT.search(str(e))
        msg = _TOML_AT.sub("", str(e)).strip()
        where = f", column {m.group(2)}" if m else ""
        raise ConfigError(
            f"invalid TOML: {msg}{where}", path=path, line=int(m.group(1)) if m else None, fix=_TOML_FIX
        ) from None
    for k, v in data.items():
        if k not in _SESSION_KEYS:
            raise ConfigError(
                f"unknown key {k!r}",
                path=path,
                line=_key_line(text, k),
                fix=f"allowed keys: {sorted(_SESSION_KEYS)}",
            )
        want = _SESSION_KEYS[k]
        if not isinstance(v, want) or (want is list and not all(isinstance(x, str) for x in v)):
            raise ConfigError(
                f"{k} must be {'a list of strings' if want is list else 'a string'}",
                path=path,
                line=_key_line(text, k),
                fix=f"e.g. {k} = {_EXAMPLE[want]}",
            )
    if "units" in data and data["units"] not in UNIT_CHOICES:
        raise ConfigError(
            f"units must be one of {list(UNIT_CHOICES)}, not {data['units']!r}",
            path=path,
            line=_key_line(text, "units"),
            fix='e.g. units = "mm"',
        )
    return data


def _pick(
    folder: Path, value: str | None, default: Path | None, what: str, settings: Path | None
) -> Path | None:
    if value is None:
        return default
    p = Path(os.path.abspath(folder / value))  # normalise '..' but keep symlinks as given
    if not p.is_file():
        raise SessionError(
            f"{what} {value!r} named in {SESSION_FILE} does not exist",
            path=settings,
            fix=f"fix the '{what}' entry",
        )
    return p


def _config(config: Config | str | Path | None) -> Config:
    return config if isinstance(config, Config) else load_config(config)


def discover_session(folder: str | Path, config: Config | str | Path | None = None) -> Session:
    """Find the static trial, motion trials and side files of one session folder.

    Raises SessionError when the folder has no trial, no or several static
    candidates (listing them and how to choose), or a named file is missing.
    """
    cfg = _config(config)["session"]
    root = Path(os.path.abspath(folder))
    if not root.is_dir():
        raise SessionError("not a folder", path=root, fix="pass the session folder")
    settings_path = find_file(root, SESSION_FILE)
    st = _read_settings(settings_path) if settings_path else {}
    exts = {e.casefold() for e in cfg["extensions"]}
    exclude = st.get("exclude", [])
    trials = sorted(
        (
            p
            for p in root.iterdir()
            if p.suffix.casefold() in exts
            and p.is_file()
            and not any(fnmatch.fnmatch(p.name.casefold(), x.casefold()) for x in exclude)
        ),
        key=lambda p: p.name,
    )
    if not trials:
        raise SessionError(
            f"no trial files ({', '.join(sorted(exts))})",
            path=root,
            fix="put the static and motion trials in the folder or check [session] extensions",
        )
    warnings: list[str] = []
    if "static" in st:
        static = _pick(root, st["static"], None, "static", settings_path)
        assert static is not None
        if static.suffix.casefold() not in exts:
            raise SessionError(
                f"static {st['static']!r} is not a trial file ({', '.join(sorted(exts))})",
                path=settings_path,
                fix="name the static .trc/.trb/.c3d file",
            )
    else:
        pats = [x.casefold() for x in cfg["static_patterns"]]
        cands = [p for p in trials if any(x in p.stem.casefold() for x in pats)]
        if len(cands) != 1:
            what = "no static trial" if not cands else "several static-trial candidates"
            raise SessionError(
                f"{what} among {[p.name for p in (cands or trials)]} "
                f"(file stems containing any of {list(cfg['static_patterns'])})",
                path=root,
                fix=f'write static = "<file>" in {root / SESSION_FILE}, or rename the files',
            )
        static = cands[0]
    if "motions" in st:
        motions = [
            p
            for p in trials
            if p != static and any(fnmatch.fnmatch(p.name.casefold(), x.casefold()) for x in st["motions"])
        ]
        for pat in st["motions"]:
            if not any(fnmatch.fnmatch(p.name.casefold(), pat.casefold()) for p in trials):
                raise SessionError(
                    f"motions entry {pat!r} matches no trial",
                    path=settings_path,
                    fix=f"trials in the folder: {[p.name for p in trials]}",
                )
    else:
        motions = [p for p in trials if p != static]
    if not motions:
        warnings.append(f"{root}: no motion trials (static only)")
    vsks = sorted(p for p in root.iterdir() if p.suffix.casefold() == ".vsk" and p.is_file())
    if len(vsks) > 1 and "vsk" not in st:
        raise SessionError(
            f"several VSK files {[p.name for p in vsks]}",
            path=root,
            fix=f'write vsk = "<file>" in {root / SESSION_FILE}',
        )
    iv_default = find_file(root, IMPORT_VARIABLES)
    if iv_default is None and cfg["resources"] is not None:
        iv_default = find_file(Path(cfg["resources"]), IMPORT_VARIABLES)
    for w in warnings:
        _LOG.warning(w)
    return Session(
        folder=root,
        subject=st.get("subject", root.name),
        static=static,
        motions=tuple(motions),
        import_variables=_pick(
            root, st.get("import_variables"), iv_default, "import_variables", settings_path
        ),
        personal=_pick(root, st.get("personal"), find_file(root, PERSONAL_FILE), "personal", settings_path),
        vsk=_pick(root, st.get("vsk"), vsks[0] if vsks else None, "vsk", settings_path),
        settings=settings_path,
        warnings=tuple(warnings),
        units=st.get("units"),
    )


def _read(path: Path, vocab: Vocabulary) -> Trial:
    trial = read_trial(path, vocabulary=vocab)
    # Recompute with *this* session's vocabulary so keywords never depend on the reader.
    keywords = vocab.keywords_for(trial.names)
    check_unique_keywords(trial.names, keywords, path=path)
    return trial if keywords == trial.keywords else trial.replace(keywords=keywords)


def load_session(
    session: Session | str | Path,
    config: Config | str | Path | None = None,
    *,
    vocabulary: Vocabulary | None = None,
) -> LoadedSession:
    """Read every file of a session: trials (metres), importVariables, personal data.

    ``config`` is a :class:`Config`, a path to a run-config TOML, or None (defaults).
    """
    cfg = _config(config)
    s = session if isinstance(session, Session) else discover_session(session, cfg)
    vocab = vocabulary or vocabulary_for(cfg["session"].get("vocabulary"))
    warnings = list(s.warnings)
    if s.import_variables is not None:
        iv = read_import_variables(s.import_variables, vocabulary=vocab)
        vocab = vocab.with_mappings(iv)
        warnings += iv.warnings
    static = _read(s.static, vocab)  # an unreadable static fails the session
    motions, findings = _read_motions(s.motions, vocab, warnings)
    static, motions, fixed, unit_warnings = check_units(
        static,
        motions,
        s.units or cfg["session"].get("units", "auto"),
        fix_where=f"in {s.folder / SESSION_FILE}",
    )
    findings += [_units_finding(f) for f in fixed]
    warnings += unit_warnings
    for t in (static,) + motions:
        warnings += [f"{t.path.name}: {w}" for w in t.warnings]
        findings += _reader_findings(t)
    # names that stand for a nearby landmark (toe tip for the 2nd metatarsal head, ...)
    warnings += [f"{static.path.name}: {w}" for w in vocab.approximations(static.names)]
    static, motions, frame = align_vertical(static, motions, cfg["session"].get("vertical", "auto"), warnings)
    found: dict[str, Personal] = {}
    if s.personal is not None:
        found["personal.dat"] = read_personal(s.personal)
    if s.vsk is not None:
        found["vsk"] = personal_from_vsk(s.vsk)
    processing = static.metadata.get("processing") if static.format == "c3d" else None
    if processing:
        found["c3d"] = personal_from_processing(processing, path=static.path)
    personal = merge_personal([found[k] for k in cfg["session"]["personal_precedence"] if k in found])
    warnings += personal.warnings
    return LoadedSession(s, vocab, static, motions, personal, tuple(warnings), frame, tuple(findings))


def _read_motions(paths, vocab: Vocabulary, warnings: list[str]) -> tuple[tuple[Trial, ...], list]:
    """The readable motion trials; each unreadable one becomes a ``trial_failed`` finding."""
    motions, findings = [], []
    for p in paths:
        try:
            motions.append(_read(p, vocab))
        except PipelineError as e:  # one bad motion trial: the session goes on without it
            _LOG.error("%s: motion trial left out: %s", p, e)
            warnings.append(f"{p.name}: unreadable, left out: {e.message}")
            findings.append(
                SessionFinding(
                    "trial_failed",
                    "error",
                    p.name,
                    e.message,
                    e.fix,
                    {"type": type(e).__name__, "path": str(p), "line": e.line, "marker": e.marker},
                )
            )
    return tuple(motions), findings


def _units_finding(f) -> SessionFinding:
    return SessionFinding(
        "units_corrected",
        "error",
        f.file,
        f"declared in {f.declared!r} but read as {f.unit!r}: {f.evidence}",
        f'fix the unit in the file, or set units = "{f.unit}" in {SESSION_FILE}',
        {"declared": f.declared, "unit": f.unit, "factor": f.factor},
    )


def _reader_findings(t: Trial) -> list[SessionFinding]:
    """QC findings from the reader's machine-readable findings (``Trial.findings``)."""
    out = []
    for f in t.findings:
        if f.code != "truncated":
            continue
        d = dict(f.details)
        declared, frames = d.get("declared_frames"), d.get("frames", t.n_frames)
        lost = None if declared is None else (declared - frames) / max(declared, 1)
        severity = "warning" if lost is not None and lost <= TRUNCATED_ERROR_FRACTION else "error"
        out.append(
            SessionFinding(
                "trial_truncated",
                severity,
                t.path.name,
                f.message,
                "re-export the trial from the capture software (the frames present were used)",
                {**d, "frames_used": t.n_frames},
            )
        )
    return out
