"""The project's exception hierarchy.

Every error names what it is about (file, line, marker, segment) and how to fix
it, so that an overnight archive run can log one line per failed session and
carry on.  Catch :class:`PipelineError` to catch everything the pipeline raises
on purpose; anything else escaping is a bug.

    PipelineError
    ├── UnreadableTrialError   a trial file cannot be read (missing, corrupt, truncated, wrong format)
    ├── MarkerSetError         marker names/keywords: duplicates, bad importVariables.txt, missing critical markers
    ├── ConfigError            TOML configs, personal.dat, session.toml: unknown keys, bad values
    ├── SessionError           a session folder: no/ambiguous static trial, no trials
    ├── ModelError             model files (.toml, .jnt, .osim): syntax, unknown names, cycles
    ├── SolverError            IK / static fit cannot proceed (e.g. too few markers everywhere)
    └── OutputError            an output cannot be written: disk full, read-only folder, permissions
"""

from __future__ import annotations

from os import PathLike

__all__ = [
    "PipelineError",
    "UnreadableTrialError",
    "MarkerSetError",
    "ConfigError",
    "SessionError",
    "ModelError",
    "SolverError",
    "OutputError",
]


class PipelineError(Exception):
    """Base class: a message plus optional context (path, line, marker) and a fix.

    ``str(err)`` renders as ``path:line: message [marker 'X'] -- fix: ...`` so the
    one line that reaches a log is enough to act on.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | PathLike[str] | None = None,
        line: int | None = None,
        marker: str | None = None,
        fix: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.marker = marker
        self.fix = fix
        super().__init__(self.__str__())

    def __str__(self) -> str:  # noqa: D105 - documented in the class docstring
        where = ""
        if self.path is not None:
            where = self.path if self.line is None else f"{self.path}:{self.line}"
            where += ": "
        text = where + self.message
        if self.marker is not None:
            text += f" [marker {self.marker!r}]"
        if self.fix:
            text += f" -- fix: {self.fix}"
        return text

    def __reduce__(self):  # keep context across multiprocessing pickling
        return (
            _rebuild,
            (type(self), self.message, self.path, self.line, self.marker, self.fix),
        )


def _rebuild(cls, message, path, line, marker, fix):
    return cls(message, path=path, line=line, marker=marker, fix=fix)


class UnreadableTrialError(PipelineError):
    """A trial file (TRC, TRB, C3D) is missing, empty, truncated, corrupt or of an unknown format."""


class MarkerSetError(PipelineError):
    """Marker names or keywords are unusable: duplicates, bad mappings, missing critical markers."""


class ConfigError(PipelineError):
    """A configuration file (TOML, personal.dat, session.toml) has an unknown key or a bad value."""


class SessionError(PipelineError):
    """A session folder cannot be assembled (no static trial, several candidates, no trials)."""


class ModelError(PipelineError):
    """A kinematic model file or definition is invalid."""


class SolverError(PipelineError):
    """A fit or inverse-kinematics problem cannot be solved as posed."""


class OutputError(PipelineError):
    """An output file or folder cannot be written (disk full, read-only, permissions, name)."""
