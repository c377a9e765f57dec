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

:func:`discover_session` only lists files and parses ``session.toml``;
:func:`load_session` reads everything; :func:`pipeline.io.batch.load_sessions`
builds the torch :class:`~pipeline.io.batch.SessionBatch` for many subjects.
"""

from __future__ import annotations

import fnmatch
import logging
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.config import Config, load_config
from ..core.errors import ConfigError, SessionError
from ..core.vocabulary import Vocabulary, check_unique_keywords, vocabulary_for
from .import_variables import FILE_NAME as IMPORT_VARIABLES
from .import_variables import find_file, read_import_variables
from .lab_frame import LabFrame, align_vertical
from .personal import Personal, merge_personal, personal_from_processing, personal_from_vsk, read_personal
from .readers import read_trial
from .trial import Trial

__all__ = ["Session", "LoadedSession", "discover_session", "load_session", "SESSION_FILE"]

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
}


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

    @property
    def lab_rotation(self) -> np.ndarray:
        """``(3, 3)`` lab -> model frame (``lab_frame.rotation``)."""
        return self.lab_frame.rotation


def _read_settings(path: Path) -> dict:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", path=path) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"invalid TOML: {e}", path=path) from None
    for k, v in data.items():
        if k not in _SESSION_KEYS:
            raise ConfigError(f"unknown key {k!r}", path=path, fix=f"allowed keys: {sorted(_SESSION_KEYS)}")
        want = _SESSION_KEYS[k]
        if not isinstance(v, want) or (want is list and not all(isinstance(x, str) for x in v)):
            raise ConfigError(f"{k} must be {'a list of strings' if want is list else 'a string'}", path=path)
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
    static = _read(s.static, vocab)
    motions = tuple(_read(p, vocab) for p in s.motions)
    for t in (static,) + motions:
        warnings += [f"{t.path.name}: {w}" for w in t.warnings]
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
    return LoadedSession(s, vocab, static, motions, personal, tuple(warnings), frame)
