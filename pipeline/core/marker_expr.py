"""Keyword expressions: ``&``, ``|`` and parentheses over marker keywords.

Used by ``Coordinate.requires`` and the component terms of the vocabulary
(:mod:`pipeline.core.vocabulary`).  ``&`` binds tighter:
``"RF2M1 & (RF2M2 | RF2M3)"``.  They are monotone (no negation), so "what is
missing" has a well-defined answer: the minimal sets of keywords whose
presence would make the expression true.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from functools import lru_cache

from .errors import MarkerSetError

__all__ = [
    "parse_expression",
    "expression_keywords",
    "evaluate_expression",
    "expression_alternatives",
    "evaluate_expression_mask",
]

_MAX_ALTERNATIVES = 32  # cap on reported ways to satisfy one term (keeps reports short)


# Parsed form: ("kw", name) | ("and", (e, ...)) | ("or", (e, ...)).  Python's own
# parser does the work: "&" binds tighter than "|" there too; anything but names,
# "&", "|" and parentheses is rejected.
@lru_cache(maxsize=4096)
def parse_expression(text: str) -> tuple:
    """Parse ``"A & (B | C)"`` into a tree; raises MarkerSetError on bad syntax."""

    def conv(n: ast.AST) -> tuple:
        if isinstance(n, ast.Name):
            return ("kw", n.id)
        if isinstance(n, ast.BinOp) and isinstance(n.op, (ast.BitAnd, ast.BitOr)):
            op = "and" if isinstance(n.op, ast.BitAnd) else "or"
            parts: list[tuple] = []
            for side in (conv(n.left), conv(n.right)):
                parts.extend(side[1] if side[0] == op else (side,))
            return (op, tuple(parts))
        raise MarkerSetError(
            f"bad keyword expression {text!r}: {ast.unparse(n)!r} is not a keyword, '&' or '|'",
            fix="use keywords, '&', '|' and parentheses",
        )

    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError:
        raise MarkerSetError(
            f"bad keyword expression {text!r}", fix="use keywords, '&', '|' and parentheses"
        ) from None
    return conv(tree.body)


def _tree(expr: str | tuple) -> tuple:
    return parse_expression(expr) if isinstance(expr, str) else expr


def _fold(tree: tuple, leaf, both, either):
    if tree[0] == "kw":
        return leaf(tree[1])
    parts = [_fold(t, leaf, both, either) for t in tree[1]]
    out = parts[0]
    for p in parts[1:]:
        out = both(out, p) if tree[0] == "and" else either(out, p)
    return out


def expression_keywords(expr: str | tuple) -> tuple[str, ...]:
    """Keywords named in an expression, in order of first appearance."""

    def cat(a, b):
        return a + [k for k in b if k not in a]

    return tuple(_fold(_tree(expr), lambda k: [k], cat, cat))


def evaluate_expression(expr: str | tuple, present: Iterable[str]) -> bool:
    """True when the expression holds for the set of present (canonical) keywords."""
    have = present if isinstance(present, (set, frozenset)) else set(present)
    return bool(_fold(_tree(expr), have.__contains__, lambda a, b: a and b, lambda a, b: a or b))


def expression_alternatives(expr: str | tuple, present: Iterable[str]) -> tuple[tuple[str, ...], ...]:
    """Minimal sets of keywords that, added to ``present``, make ``expr`` true.

    ``((),)`` means the expression already holds.  Smallest sets first, keywords
    in the order the expression names them.
    """
    have, tree = set(present), _tree(expr)
    order = {k: i for i, k in enumerate(expression_keywords(tree))}

    def minimal(sets: Iterable[frozenset]) -> list[frozenset]:
        keep: list[frozenset] = []
        for s in sorted(set(sets), key=lambda s: (len(s), sorted(order[k] for k in s))):
            if not any(k <= s for k in keep):
                keep.append(s)
        return keep[:_MAX_ALTERNATIVES]

    def alt(e: tuple) -> list[frozenset]:
        if e[0] == "kw":
            return [frozenset()] if e[1] in have else [frozenset([e[1]])]
        if e[0] == "or":
            return minimal(a for s in e[1] for a in alt(s))
        acc: list[frozenset] = [frozenset()]
        for s in e[1]:
            acc = minimal(a | b for a in acc for b in alt(s))
        return acc

    return tuple(tuple(sorted(s, key=order.__getitem__)) for s in alt(tree))


def evaluate_expression_mask(expr: str | tuple, present, index: Mapping[str, int]):
    """Vectorised evaluation: ``present (..., K)`` bool (numpy or torch) -> ``(...)`` bool.

    ``index`` maps keyword -> column (e.g. ``SessionBatch.keywords``); a keyword
    with no column counts as absent everywhere.
    """
    false = present.sum(-1) < 0  # an all-False array of the right type and shape
    return _fold(
        _tree(expr),
        lambda k: present[..., index[k]] if k in index else false,
        lambda a, b: a & b,
        lambda a, b: a | b,
    )
