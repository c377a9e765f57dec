"""Marker vocabulary: canonical keywords, their accepted names, and name matching.

PLACEHOLDER API (being completed under issue 2): ``normalize_name`` and
``default_vocabulary().keywords_for(names)`` are the stable entry points that
readers call.
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Sequence

__all__ = ["normalize_name", "Vocabulary", "default_vocabulary"]

_SPACE = re.compile(r"\s+")


def normalize_name(name: str) -> str:
    """Matching key of a marker name: case-folded, whitespace runs -> one space, stripped."""
    return _SPACE.sub(" ", name).strip().casefold()


class Vocabulary:
    def __init__(self, aliases: dict[str, str] | None = None) -> None:
        self._alias = {normalize_name(k): v for k, v in (aliases or {}).items()}

    def keyword(self, name: str) -> str | None:
        return self._alias.get(normalize_name(name))

    def keywords_for(self, names: Sequence[str]) -> tuple[str | None, ...]:
        return tuple(self.keyword(n) for n in names)


@lru_cache(maxsize=1)
def default_vocabulary() -> Vocabulary:
    return Vocabulary()
