"""OpenSim ``ExpressionBasedFunction``: Lepton expressions of one variable, batched in torch.

OpenSim 4.6 evaluates the ``<expression>`` of an ExpressionBasedFunction with Lepton
(Eastman, SimTK; ``Lepton/src/Parser.cpp``).  This module follows that grammar:

* tokens: numbers (``1``, ``.5``, ``2.5e-3``), names, ``+ - * / ^``, ``( ) ,``;
  white space is skipped;
* precedence ``+ -`` 0, ``* /`` 1, unary ``-`` 2, ``^`` 3; ``^`` is right-associative,
  the others left-associative; a unary minus negates the operand parsed at precedence 2,
  so ``-x^2 = -(x^2)`` and ``2^-x`` is allowed;
* ``expr; a = expr2; b = expr3``: named subexpressions after ``;`` (parsed from the last
  one back, each may use the ones after it);
* functions ``sqrt exp log sin cos sec csc tan cot asin acos atan sinh cosh tanh erf erfc
  step delta square cube recip min max abs`` -- the set OpenSim 4.6's Lepton knows (it
  rejects ``floor``, ``ceil``, ``select``, ``atan2``: "unknown function"; so do we) -- with
  Lepton's definitions (``step(x) = x >= 0``, ``delta(x) = x == 0``, ``min``/``max`` as
  ``std::min``/``std::max``).  Names other than the variable and the subexpressions are
  errors, as in OpenSim ("Variable 'pi' is not defined").

:func:`parse` gives a tree of tuples; :func:`evaluate` its value and derivative (forward
mode: every node returns ``(v, dv/dx)``), ``x (...)`` -> two tensors of the same shape.
"""

from __future__ import annotations

import math
import re

import torch

__all__ = ["parse", "evaluate", "FUNCTIONS"]

_ARITY = {
    "sqrt": 1,
    "exp": 1,
    "log": 1,
    "sin": 1,
    "cos": 1,
    "sec": 1,
    "csc": 1,
    "tan": 1,
    "cot": 1,
    "asin": 1,
    "acos": 1,
    "atan": 1,
    "sinh": 1,
    "cosh": 1,
    "tanh": 1,
    "erf": 1,
    "erfc": 1,
    "step": 1,
    "delta": 1,
    "square": 1,
    "cube": 1,
    "recip": 1,
    "min": 2,
    "max": 2,
    "abs": 1,
}
FUNCTIONS = tuple(sorted(_ARITY))
_PREC = {"+": 0, "-": 0, "*": 1, "/": 1, "^": 3}
_NUMBER = re.compile(r"(?:\d+\.?\d*|\.\d*)(?:[eE][+-]?\d*)?")
_NAME_END = set("+-*/^,)( \t\r\n")


def _tokens(text: str) -> list[tuple[str, str]]:
    """Lepton's tokenizer: ('num'|'op'|'var'|'fn'|'('|')'|',', text)."""
    out, i = [], 0
    while i < len(text):
        c = text[i]
        if c.isspace():
            i += 1
        elif c in "(),":
            out.append((c, c))
            i += 1
        elif c in _PREC:
            out.append(("op", c))
            i += 1
        elif c == "." or c.isdigit():
            m = _NUMBER.match(text, i)
            assert m is not None  # a digit or '.' starts a number
            out.append(("num", m.group(0)))
            i = m.end()
        else:
            j = i
            while j < len(text) and text[j] not in _NAME_END:
                j += 1
            if j < len(text) and text[j] == "(":
                out.append(("fn", text[i:j]))
                j += 1  # the "(" belongs to the function token
            else:
                out.append(("var", text[i:j]))
            i = j
    return out


class _Parser:
    def __init__(self, tokens, variable: str, subs: dict, text: str) -> None:
        self.t, self.pos, self.var, self.subs, self.text = tokens, 0, variable, subs, text

    def fail(self, why: str) -> ValueError:
        return ValueError(f"expression {self.text!r}: {why}")

    def parse(self, prec: int):
        if self.pos == len(self.t):
            raise self.fail("unexpected end of expression")
        kind, tx = self.t[self.pos]
        node: tuple  # the parse tree: ("num", v), ("var",), ("fn", name, *args), (op, left, right), ...
        if kind == "num":
            try:
                node = ("num", float(tx))
            except ValueError:
                raise self.fail(f"bad number {tx!r}") from None
            self.pos += 1
        elif kind == "var":
            if tx in self.subs:
                node = self.subs[tx]
            elif tx == self.var:
                node = ("var",)
            else:
                raise self.fail(f"unknown variable {tx!r} (the function's variable is {self.var!r})")
            self.pos += 1
        elif kind == "(":
            self.pos += 1
            node = self.parse(0)
            if self.pos == len(self.t) or self.t[self.pos][0] != ")":
                raise self.fail("unbalanced parentheses")
            self.pos += 1
        elif kind == "fn":
            if tx not in _ARITY:
                raise self.fail(f"unknown function {tx!r} (Lepton has {', '.join(FUNCTIONS)})")
            self.pos += 1
            args = [self.parse(0)]
            while self.pos < len(self.t) and self.t[self.pos][0] == ",":
                self.pos += 1
                args.append(self.parse(0))
            if self.pos == len(self.t) or self.t[self.pos][0] != ")":
                raise self.fail("unbalanced parentheses")
            self.pos += 1
            if len(args) != _ARITY[tx]:
                raise self.fail(f"{tx}() takes {_ARITY[tx]} argument(s), got {len(args)}")
            node = ("fn", tx, *args)
        elif kind == "op" and tx == "-":
            self.pos += 1
            node = ("neg", self.parse(2))
        else:
            raise self.fail(f"unexpected token {tx!r}")
        while self.pos < len(self.t) and self.t[self.pos][0] == "op":
            op = self.t[self.pos][1]
            if _PREC[op] < prec:
                return node
            self.pos += 1
            right = self.parse(_PREC[op] if op == "^" else _PREC[op] + 1)
            node = (op, node, right)
        return node


def parse(text: str, variable: str = "x"):
    """Parse a Lepton expression of ``variable``; ValueError names the problem."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("empty expression")
    parts = text.split(";")
    primary, defs = parts[0], [p for p in reversed(parts[1:]) if p.strip()]
    subs: dict = {}
    for d in defs:
        if "=" not in d or not d.split("=", 1)[0].strip():
            raise ValueError(f"expression {text!r}: subexpression {d.strip()!r} does not specify a name")
        name, body = (s.strip() for s in d.split("=", 1))
        p = _Parser(_tokens(body), variable, subs, text)
        subs[name] = p.parse(0)
        if p.pos != len(p.t):
            raise p.fail(f"unexpected text at end of subexpression: {p.t[p.pos][1]!r}")
    p = _Parser(_tokens(primary), variable, subs, text)
    node = p.parse(0)
    if p.pos != len(p.t):
        raise p.fail(f"unexpected text at end of expression: {p.t[p.pos][1]!r}")
    return node


def evaluate(node, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Value and derivative of a parsed expression at ``x (...)``."""
    kind = node[0]
    if kind == "num":
        return torch.full_like(x, node[1]), torch.zeros_like(x)
    if kind == "var":
        return x, torch.ones_like(x)
    if kind == "neg":
        v, d = evaluate(node[1], x)
        return -v, -d
    if kind in _PREC:
        a, da = evaluate(node[1], x)
        if kind == "^" and node[2][0] == "num":  # constant exponent (Lepton: PowerConstant)
            e = node[2][1]
            v = torch.pow(a, e)
            return v, (e * torch.pow(a, e - 1.0) * da) if e != 0.0 else torch.zeros_like(x)
        b, db = evaluate(node[2], x)
        if kind == "+":
            return a + b, da + db
        if kind == "-":
            return a - b, da - db
        if kind == "*":
            return a * b, da * b + a * db
        if kind == "/":
            return a / b, (da * b - a * db) / (b * b)
        v = torch.pow(a, b)
        return v, v * (db * torch.log(a) + b * da / a)
    name, args = node[1], [evaluate(a, x) for a in node[2:]]
    (a, da), *rest = args
    zero = torch.zeros_like(x)
    if name == "sqrt":
        v = torch.sqrt(a)
        return v, da / (2.0 * v)
    if name == "exp":
        v = torch.exp(a)
        return v, v * da
    if name == "log":
        return torch.log(a), da / a
    if name == "sin":
        return torch.sin(a), torch.cos(a) * da
    if name == "cos":
        return torch.cos(a), -torch.sin(a) * da
    if name == "sec":
        c = torch.cos(a)
        return 1.0 / c, torch.sin(a) / (c * c) * da
    if name == "csc":
        s = torch.sin(a)
        return 1.0 / s, -torch.cos(a) / (s * s) * da
    if name == "tan":
        t = torch.tan(a)
        return t, (1.0 + t * t) * da
    if name == "cot":
        t = torch.tan(a)
        return 1.0 / t, -(1.0 + 1.0 / (t * t)) * da
    if name == "asin":
        return torch.asin(a), da / torch.sqrt(1.0 - a * a)
    if name == "acos":
        return torch.acos(a), -da / torch.sqrt(1.0 - a * a)
    if name == "atan":
        return torch.atan(a), da / (1.0 + a * a)
    if name == "sinh":
        return torch.sinh(a), torch.cosh(a) * da
    if name == "cosh":
        return torch.cosh(a), torch.sinh(a) * da
    if name == "tanh":
        t = torch.tanh(a)
        return t, (1.0 - t * t) * da
    if name == "erf":
        return torch.erf(a), 2.0 / math.sqrt(math.pi) * torch.exp(-a * a) * da
    if name == "erfc":
        return torch.erfc(a), -2.0 / math.sqrt(math.pi) * torch.exp(-a * a) * da
    if name == "step":
        return (a >= 0).to(x.dtype), zero
    if name == "delta":
        return (a == 0).to(x.dtype), zero
    if name == "square":
        return a * a, 2.0 * a * da
    if name == "cube":
        return a * a * a, 3.0 * a * a * da
    if name == "recip":
        return 1.0 / a, -da / (a * a)
    if name == "abs":
        return torch.abs(a), torch.where(a >= 0, da, -da)
    if name in ("min", "max"):
        (b, db) = rest[0]
        take_b = (b < a) if name == "min" else (a < b)  # std::min / std::max
        return torch.where(take_b, b, a), torch.where(take_b, db, da)
    raise ValueError(f"unknown function {name!r}")  # pragma: no cover - parse() checks names
