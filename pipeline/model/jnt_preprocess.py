"""SIMM's ``acpp`` preprocessor for joint files, and a token cursor over its output.

SIMM runs every ``.jnt`` through ``acpp`` (GNU cccp in ANSI mode plus
MusculoGraphics' ``{expr}`` arithmetic) before reading it (notes/SIMM_JNT.md
§1).  This module emulates the subset the files use and a little more:

* translation phases: ``\\``-newline splicing, then ``/* */`` comments become one
  space (a comment may span lines; ``//`` is *not* a comment, as in acpp);
* ``#define NAME body`` (object-like only), ``#undef``, ``#ifdef``, ``#ifndef``,
  ``#if``, ``#elif``, ``#else``, ``#endif``; directives may be indented and carry
  trailing comments; ``#pragma``/``#ident``/``#sccs``/``#line`` are accepted and
  ignored; ``#error`` raises; ``#include`` and function-like macros are refused;
  unknown directives pass through as text (SIMM's reader skips ``#`` lines);
* ``#if`` expressions in C integer arithmetic (:mod:`.jnt_expr`; ``defined X``, ``defined(X)``,
  ``! ~ - +``, ``* / %``, ``+ -``, ``<< >>``, relations, ``== !=``, ``& ^ |``,
  ``&& ||``, ``?:``); identifiers left after macro expansion are 0;
* macro expansion in ordinary text, keeping every other character (tabs end
  marker names);
* ``{expr}`` (``+ - * /``, unary signs, parentheses, nested braces) replaced by
  its value printed ``%f``, innermost braces first, each rounded to 6 decimals;
* ``defines={"NAME": value}`` act like ``-DNAME=value``: they only survive where
  the file guards its own definition with ``#ifndef``.

Deviations (docs/jnt.md): a macro that expands to itself, division by zero and
a stray ``}`` are errors (acpp leaves the name, divides by 1, copies the brace);
quotes are ordinary characters.  Every output line keeps the number of the
original line it came from, so later errors name the file line.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from ..core.errors import ModelError
from .jnt_expr import ExprError as _ExprError
from .jnt_expr import evaluate_braces, evaluate_if

__all__ = ["Preprocessed", "TokenCursor", "preprocess", "preprocess_file"]

_LEX = re.compile(r"\\\n|\n|/\*")
_DIRECTIVE = re.compile(r"#[ \t\f\v]*([A-Za-z_]\w*)?(.*)\Z", re.S)
_NAME = re.compile(r"[A-Za-z_]\w*\Z")
_WORD = re.compile(r"\.?\d(?:[eE][+-]|[\w.])*|[A-Za-z_]\w*")
_DEFINED = re.compile(r"\bdefined\b\s*(?:\(\s*([A-Za-z_]\w*)\s*\)|([A-Za-z_]\w*))?")
_INNER_BRACE = re.compile(r"\{([^{}]*)\}")
_CONDITIONALS = {"if", "ifdef", "ifndef", "elif", "else", "endif"}
_IGNORED = {"pragma", "ident", "sccs", "line"}
_MAX_DEPTH = 200


@dataclass(frozen=True)
class Preprocessed:
    """acpp output: ``lines[i]`` came from line ``line_numbers[i]`` (1-based) of ``path``.

    ``symbols`` maps every name a conditional tested to its final macro body
    (None = undefined); ``macros`` is the final macro table.
    """

    lines: tuple[str, ...]
    line_numbers: tuple[int, ...]
    macros: Mapping[str, str]
    symbols: Mapping[str, str | None]
    warnings: tuple[str, ...] = ()
    path: str | None = None

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def cursor(self) -> TokenCursor:
        return TokenCursor(self)


class TokenCursor:
    """Whitespace-delimited reading of preprocessed text, as SIMM's ``fscanf`` does.

    ``line`` is the original file line of the last token read (for errors).
    """

    _SPACE = re.compile(r"[ \t\r\f\v]*")
    _TOKEN = re.compile(r"[^ \t\r\f\v]+")

    def __init__(self, pre: Preprocessed) -> None:
        self._lines, self._nums = pre.lines, pre.line_numbers
        self._li, self._col = 0, 0
        self.line = pre.line_numbers[0] if pre.line_numbers else 1

    def word(self) -> str | None:
        """Next token, crossing lines; None at end of input."""
        while self._li < len(self._lines):
            text = self._lines[self._li]
            space = self._SPACE.match(text, self._col)
            assert space is not None  # [ ...]* matches everywhere
            self._col = space.end()
            if self._col < len(text):
                m = self._TOKEN.match(text, self._col)
                assert m is not None  # a non-space character starts a token
                self._col = m.end()
                self.line = self._nums[self._li]
                return m.group()
            self._li, self._col = self._li + 1, 0
        return None

    def rest_of_line(self) -> str:
        """The remainder of the current line (unstripped); moves to the next line."""
        if self._li >= len(self._lines):
            return ""
        rest = self._lines[self._li][self._col :]
        self._li, self._col = self._li + 1, 0
        return rest

    def until_tab(self) -> str | None:
        """Text up to the next TAB on this line (TAB consumed); None if the line has none."""
        if self._li >= len(self._lines):
            return None
        text = self._lines[self._li]
        k = text.find("\t", self._col)
        if k < 0:
            return None
        out, self._col = text[self._col : k], k + 1
        return out

    def until(self, ch: str) -> str | None:
        """Text through the next ``ch`` (inclusive), crossing lines; None at end of input."""
        parts = []
        while self._li < len(self._lines):
            text = self._lines[self._li]
            k = text.find(ch, self._col)
            if k >= 0:
                parts.append(text[self._col : k + 1])
                self._col = k + 1
                return " ".join(parts)
            parts.append(text[self._col :])
            self._li, self._col = self._li + 1, 0
        return None


@dataclass
class _Cond:
    kind: str
    line: int
    parent: bool  # enclosing group active
    active: bool  # this branch active
    taken: bool  # some branch already taken
    else_seen: bool = False


def preprocess_file(path: str | PathLike[str], defines: Mapping[str, object] | None = None) -> Preprocessed:
    """Read ``path`` and :func:`preprocess` it (UTF-8, else Latin-1 with a warning)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ModelError(
            f"cannot read joint file: {e.strerror}", path=p, fix="check the path and permissions"
        ) from None
    try:
        text, note = raw.decode("utf-8"), None
    except UnicodeDecodeError:
        text, note = raw.decode("latin-1"), "file is not UTF-8; read as Latin-1"
    out = preprocess(text, path=str(p), defines=defines)
    if note:
        out = Preprocessed(
            out.lines, out.line_numbers, out.macros, out.symbols, (note, *out.warnings), out.path
        )
    return out


def preprocess(
    text: str, *, path: str | None = None, defines: Mapping[str, object] | None = None
) -> Preprocessed:
    """Run the acpp emulation over ``text``; see the module docstring for the language."""
    return _Run(path, defines).run(text.replace("\r\n", "\n"))


def _logical_lines(text: str, path: str | None) -> list[tuple[str, int]]:
    """Splice ``\\``-newlines and blank out comments; keep each line's first file line."""
    out: list[tuple[str, int]] = []
    buf: list[str] = []
    line = start = 1
    pos = 0
    while True:
        m = _LEX.search(text, pos)
        if m is None:
            buf.append(text[pos:])
            break
        buf.append(text[pos : m.start()])
        tok = m.group()
        if tok == "\\\n":
            line += 1
        elif tok == "\n":
            out.append(("".join(buf), start))
            buf, line = [], line + 1
            start = line
        else:
            end = text.find("*/", m.end())
            if end < 0:
                raise ModelError(
                    "unterminated /* comment", path=path, line=line, fix="close the comment with */"
                )
            newlines = text.count("\n", m.end(), end)
            buf.append(" ")
            line += newlines
            # a comment inside a directive continues the directive (cccp);
            # elsewhere its newlines stay, so the text after it is on a later line
            if newlines and not "".join(buf).lstrip().startswith("#"):
                out.append(("".join(buf), start))
                buf, start = [], line
            pos = end + 2
            continue
        pos = m.end()
    if "".join(buf):
        out.append(("".join(buf), start))
    return out


class _Run:
    def __init__(self, path: str | None, defines: Mapping[str, object] | None) -> None:
        self.path = path
        self.macros: dict[str, str] = {}
        self.origin: dict[str, int] = {}  # name -> defining line, 0 = caller's defines
        self.symbols: dict[str, str | None] = {}
        self.used: set[str] = set()
        self.warnings: list[str] = []
        self.line = 0
        for name, value in (defines or {}).items():
            if not isinstance(name, str) or not _NAME.match(name):
                raise self.error(
                    f"define name {name!r} is not a C identifier", "use names like LOWER_EXTREMITY"
                )
            if isinstance(value, bool):
                value = int(value)
            if not isinstance(value, (int, float, str)):
                raise self.error(f"define {name}={value!r}: value must be int, float, bool or str")
            self.macros[name], self.origin[name] = str(value).strip(), 0
        self.user = set(self.macros)

    def error(self, msg: str, fix: str | None = None, line: int | None = None) -> ModelError:
        return ModelError(msg, path=self.path, line=(self.line or None) if line is None else line, fix=fix)

    # ------------------------------------------------------------------ driver
    def run(self, text: str) -> Preprocessed:
        stack: list[_Cond] = []
        lines, nums = [], []
        for raw, line_no in _logical_lines(text, self.path):
            self.line = line_no
            active = stack[-1].active if stack else True
            body = raw.lstrip()
            if body.startswith("#"):
                m = _DIRECTIVE.match(body)
                assert m is not None  # any line starting with '#' matches
                name, rest = m.group(1) or "", m.group(2)
                if name in _CONDITIONALS:
                    self.conditional(name, rest, stack, active)
                elif active and not self.directive(name, rest):
                    lines.append(raw)  # unknown directive: text, skipped by the reader
                    nums.append(self.line)
                continue
            if active:
                lines.append(self.braces(self.expand(raw)))
                nums.append(self.line)
        if stack:
            c = stack[-1]
            raise self.error(
                f"unterminated #{c.kind} (no matching #endif)", "add the missing #endif", line=c.line
            )
        for name in sorted(self.user - self.used - set(self.symbols)):
            self.warnings.append(f"define {name!r} is never tested or used by the file")
        symbols = {name: self.macros.get(name) for name in self.symbols}
        return Preprocessed(
            tuple(lines), tuple(nums), dict(self.macros), symbols, tuple(self.warnings), self.path
        )

    def conditional(self, kind: str, rest: str, stack: list[_Cond], active: bool) -> None:
        if kind in ("if", "ifdef", "ifndef"):
            val = active and self.test(kind, rest)
            stack.append(_Cond(kind, self.line, active, val, val))
            return
        if not stack:
            raise self.error(f"#{kind} without #if", "remove it or add the opening #if")
        top = stack[-1]
        if kind == "endif":
            stack.pop()
        elif top.else_seen:
            raise self.error(
                f"#{kind} after #else (the #if is at line {top.line})",
                "an #if group has at most one #else, and it comes last",
            )
        elif kind == "elif":
            top.active = top.parent and not top.taken and self.test("if", rest)
            top.taken = top.taken or top.active
        else:
            top.active, top.taken, top.else_seen = top.parent and not top.taken, True, True

    def test(self, kind: str, rest: str) -> bool:
        if kind == "if":
            return self.eval_if(rest) != 0
        words = rest.split()
        if not words or not _NAME.match(words[0]):
            raise self.error(f"#{kind} needs a macro name", f"write #{kind} NAME")
        self.symbols.setdefault(words[0], self.macros.get(words[0]))
        return (words[0] in self.macros) == (kind == "ifdef")

    def directive(self, name: str, rest: str) -> bool:
        """Handle a non-conditional directive in an active group; False = unknown."""
        if name == "define":
            m = re.match(r"[ \t\f\v]*([A-Za-z_]\w*)(\(?)(.*)\Z", rest, re.S)
            if not m:
                raise self.error("#define needs a macro name", "write #define NAME value")
            macro, paren, body = m.group(1), m.group(2), m.group(3).strip()
            if paren:
                raise self.error(
                    f"function-like macro {macro}(...) is not supported",
                    "use an object-like macro: #define NAME value",
                )
            old = self.macros.get(macro)
            if old is not None and old.split() != body.split():
                if self.origin[macro] == 0:
                    self.warnings.append(
                        f"define {macro}={old} from the caller is overridden by the file's "
                        f"unconditional #define at line {self.line} ({body!r}); only "
                        "#ifndef-guarded symbols can be set from outside"
                    )
                else:
                    self.warnings.append(
                        f"line {self.line}: macro {macro} redefined "
                        f"(was {old!r} from line {self.origin[macro]})"
                    )
            self.macros[macro], self.origin[macro] = body, self.line
        elif name == "undef":
            words = rest.split()
            if not words or not _NAME.match(words[0]):
                raise self.error("#undef needs a macro name", "write #undef NAME")
            self.macros.pop(words[0], None)
        elif name == "include":
            raise self.error("#include is not supported", "paste the included text into the file")
        elif name == "error":
            raise self.error(f"#error {rest.strip()}")
        elif name not in _IGNORED and (name or rest.strip()):
            return False
        return True

    # --------------------------------------------------------------- expansion
    def expand(self, text: str, active: tuple[str, ...] = ()) -> str:
        """Replace macro names (recursively), keeping all other characters."""
        parts, pos = [], 0
        for m in _WORD.finditer(text):
            word = m.group()
            body = self.macros.get(word)
            if body is None:
                continue
            if word in active:
                raise self.error(
                    f"macro {word} expands to itself ({' -> '.join(active + (word,))})",
                    "a macro must not refer to itself",
                )
            if len(active) >= _MAX_DEPTH:
                raise self.error(f"macro expansion deeper than {_MAX_DEPTH} levels")
            self.used.add(word)
            rep = self.expand(body, active + (word,))
            before, after = text[m.start() - 1 : m.start()], text[m.end() : m.end() + 1]
            if rep and _glues(before, rep[0]):
                rep = " " + rep
            if rep and _glues(rep[-1], after):
                rep += " "
            parts += [text[pos : m.start()], rep]
            pos = m.end()
        return "".join(parts) + text[pos:] if parts else text

    def braces(self, text: str) -> str:
        """Evaluate ``{expr}`` groups, innermost first, each printed ``%f``."""
        while "{" in text or "}" in text:
            m = _INNER_BRACE.search(text)
            if m is None:
                raise self.error(
                    "unbalanced '{' or '}' in {expr} arithmetic",
                    "every { needs a matching } on the same line",
                )
            text = text[: m.start()] + "%f" % self.eval_float(m.group(1)) + text[m.end() :]
        return text

    # ------------------------------------------------------------- expressions
    def eval_if(self, expr: str) -> int:
        def defined(m: re.Match) -> str:
            name = m.group(1) or m.group(2)
            if name is None:
                raise self.error("'defined' needs a macro name", "write defined(NAME)")
            self.symbols.setdefault(name, self.macros.get(name))
            return "1" if name in self.macros else "0"

        expr = _DEFINED.sub(defined, expr)
        for m in _WORD.finditer(expr):
            if not m.group()[0].isdigit() and m.group()[0] != ".":
                self.symbols.setdefault(m.group(), self.macros.get(m.group()))
        try:
            return evaluate_if(self.expand(expr))
        except _ExprError as e:
            raise self.error(
                f"bad #if expression {expr.strip()!r}: {e}",
                "use integers, macro names, defined(NAME) and C operators",
            ) from None

    def eval_float(self, expr: str) -> float:
        """``{expr}``: floating-point ``+ - * /`` with unary signs and parentheses."""
        try:
            return evaluate_braces(expr)
        except _ExprError as e:
            raise self.error(
                f"bad {{}} expression {{{expr.strip()}}}: {e}",
                "only numbers, + - * / and ( ) are allowed, and every name must be a defined macro",
            ) from None


def _glues(a: str, b: str) -> bool:
    """True if characters ``a`` and ``b`` side by side would merge into one C token."""
    return bool(a and b) and (a.isalnum() or a in "_.") and (b.isalnum() or b in "_.")
