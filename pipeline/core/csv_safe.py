"""CSV cells that a spreadsheet will not run as formulas (CSV / formula injection).

Marker labels, trial and subject names come from other people's files; a label
such as ``=HYPERLINK("http://x/?"&A1)`` or ``=cmd|' /C calc'!A0`` written verbatim
into a CSV becomes a live formula when the table is opened in Excel, LibreOffice or
Google Sheets.  Following OWASP's "CSV Injection" guidance
(https://owasp.org/www-community/attacks/CSV_Injection), every **text** cell (and
column name) that begins with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return
gets a leading single quote, which spreadsheets show as text and never evaluate;
the CSV writer quotes cells holding the delimiter, quotes or line breaks.  Numbers
are not text: numeric columns are written as they are, and a text cell that is a
plain number (``-1.5``, ``-inf``) is left alone, so reading the tables back with
pandas gives the same values.  One deliberate exception to the letter of the rule:
a ``+`` or ``-`` followed only by letters, digits, ``.`` and ``_`` (an axis ``+z``,
``-y``) is left alone too -- without an operator, parenthesis, ``|`` or ``!`` a
cell can neither call a function nor reach DDE (``+cmd|' /C calc'!A0``,
``-2+3+cmd|...`` are quoted), and scripts reading our tables keep their values.  The change is idempotent (a quoted cell starts with
``'``) and visible: ``'=HYPERLINK(...)`` in the CSV is the label ``=HYPERLINK(...)``.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

import pandas as pd

__all__ = ["FORMULA_START", "neutralise", "csv_safe", "safe_header"]

#: first characters that make a spreadsheet cell a formula (OWASP)
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
_NUMBER = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)
#: a sign and a plain word: no operator, call or DDE possible (module docstring)
_SIGNED_WORD = re.compile(r"[+-][A-Za-z0-9._]*")


def neutralise(text: str) -> str:
    """``text`` with a leading ``'`` when it would start a formula (module docstring)."""
    if text and text[0] in FORMULA_START and not (_NUMBER.fullmatch(text) or _SIGNED_WORD.fullmatch(text)):
        return "'" + text
    return text


def _cell(v):
    return neutralise(v) if isinstance(v, str) else v


def safe_header(columns: Iterable) -> list:
    """Column names made safe the same way."""
    return [_cell(c) for c in columns]


def csv_safe(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its text cells and column names neutralised (a copy; numeric columns
    untouched).  Cheap when nothing needs a change: only text columns are scanned."""
    out = None
    for c in df.columns:
        col = df[c]
        if not (pd.api.types.is_object_dtype(col) or pd.api.types.is_string_dtype(col)):
            continue
        new = col.map(_cell)
        if not new.equals(col):
            out = df.copy() if out is None else out
            out[c] = new
    cols = safe_header(df.columns)
    if cols != list(df.columns):
        out = df.copy() if out is None else out
        out.columns = cols
    return df if out is None else out
