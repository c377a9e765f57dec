"""Line-aware XML for OpenSim documents: :func:`parse_xml`, :class:`El`, :class:`XmlReader`.

ElementTree keeps no line numbers, so expat builds :class:`El` nodes that
remember theirs, and :class:`XmlReader` gives every later error a file and a
line.  Used by the tool setup files (:mod:`pipeline.io.opensim_setup`) and the model
loader :mod:`pipeline.model.osim`.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.parsers import expat

from .errors import PipelineError

__all__ = ["El", "parse_xml", "XmlReader"]


class El:
    """A parsed XML element that remembers its source line (ElementTree does not)."""

    __slots__ = ("tag", "attrib", "children", "text", "line", "_buf")

    def __init__(self, tag: str, attrib: dict[str, str], line: int) -> None:
        self.tag, self.attrib, self.line = tag, attrib, line
        self.children: list[El] = []
        self.text = ""
        self._buf: list[str] = []

    def find(self, tag: str) -> El | None:
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag: str) -> list[El]:
        return [c for c in self.children if c.tag == tag]


def parse_xml(path: str | Path, error: type[PipelineError]) -> El:
    """Parse an XML file into :class:`El` nodes; failures raise ``error`` with the line."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise error(f"cannot read file: {e.strerror}", path=path) from None
    parser = expat.ParserCreate()
    stack: list[El] = []
    top: list[El] = []

    def start(tag, attrib):
        el = El(tag, attrib, parser.CurrentLineNumber)
        (stack[-1].children if stack else top).append(el)
        stack.append(el)

    def end(tag):
        el = stack.pop()
        el.text, el._buf = "".join(el._buf).strip(), []

    parser.StartElementHandler, parser.EndElementHandler = start, end

    def text(d: str) -> None:
        if stack:
            stack[-1]._buf.append(d)

    parser.CharacterDataHandler = text
    try:
        parser.Parse(data, True)
    except expat.ExpatError as e:
        raise error(
            f"invalid XML: {expat.ErrorString(e.code)}",
            path=path,
            line=e.lineno,
            fix="repair the file (e.g. open/close tags) or re-export it",
        ) from None
    return top[0]


class XmlReader:
    """Typed access to element text; every failure names the file and line."""

    def __init__(self, path: str | Path, error: type[PipelineError]) -> None:
        self.path, self.error = str(path), error
        self.warnings: list[str] = []

    def fail(
        self, el: El | None, msg: str, fix: str | None = None, marker: str | None = None
    ) -> PipelineError:
        return self.error(msg, path=self.path, line=None if el is None else el.line, fix=fix, marker=marker)

    def warn(self, msg: str) -> None:
        self.warnings.append(msg)

    def child(self, el: El, tag: str) -> El:
        c = el.find(tag)
        if c is None:
            raise self.fail(el, f"<{el.tag}> has no <{tag}>", f"add the <{tag}> element")
        return c

    def text(self, el: El, tag: str, default: str | None = None) -> str:
        c = el.find(tag)
        if c is None:
            if default is None:
                raise self.fail(el, f"<{el.tag}> has no <{tag}>", f"add the <{tag}> element")
            return default
        return c.text

    def floats(self, el: El, n: int | None = None, finite: bool = True) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in el.text.split())
        except ValueError:
            raise self.fail(el, f"<{el.tag}>: not a number list: {el.text[:60]!r}") from None
        if n is not None and len(vals) != n:
            raise self.fail(el, f"<{el.tag}>: expected {n} numbers, found {len(vals)}")
        if finite and not all(math.isfinite(v) for v in vals):
            raise self.fail(el, f"<{el.tag}>: non-finite number in {el.text[:60]!r}")
        return vals

    def number(self, el: El, tag: str, default: float) -> float:
        c = el.find(tag)
        return default if c is None else self.floats(c, 1)[0]

    def vec3(self, el: El, tag: str, default: tuple[float, float, float]) -> tuple[float, ...]:
        c = el.find(tag)
        return default if c is None else self.floats(c, 3)

    def flag(self, el: El, tag: str, default: bool) -> bool:
        c = el.find(tag)
        if c is None:
            return default
        v = c.text.lower()
        if v not in ("true", "false", "1", "0"):
            raise self.fail(c, f"<{tag}> must be true or false, not {c.text!r}")
        return v in ("true", "1")
