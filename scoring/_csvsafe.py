"""CSV cells that a spreadsheet would run as a formula, made inert and read back unchanged.

OWASP's advice for CSV injection: a text cell starting with ``=``, ``+``, ``-``, ``@``, a tab or
a carriage return is written with a leading apostrophe, which spreadsheets show as text. To keep
our own export lossless, a cell that already starts with apostrophes before such a character
gets one more, and reading takes exactly one away: ``=1+1`` → ``'=1+1`` → ``=1+1``, and
``'=x`` → ``''=x`` → ``'=x``. Numeric columns are left alone (``-0.1`` is a number).
"""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

_TRIGGER = r"^'*[=+\-@\t\r]"
_QUOTED_RE = re.compile(r"'+[=+\-@\t\r]")


def neutralise_formulas(frame: pd.DataFrame) -> pd.DataFrame:
    """A copy of ``frame`` whose text cells cannot start a spreadsheet formula."""
    out = frame.copy()
    for column in _text_columns(out):
        values = out[column]
        hit = values.map(lambda v: isinstance(v, str)) & values.astype(str).str.contains(
            _TRIGGER, regex=True)
        out.loc[hit, column] = "'" + values[hit].astype(str)
    return out


def restore_formulas(values: np.ndarray) -> np.ndarray:
    """Undo :func:`neutralise_formulas` on a column of text read back from our own CSV
    (``values`` itself when no cell was quoted: only distinct values are looked at)."""
    codes, distinct = pd.factorize(values, use_na_sentinel=False)
    quoted = np.array([isinstance(v, str) and _QUOTED_RE.match(v) is not None for v in distinct],
                      dtype=bool)
    if not quoted.any():
        return values
    restored = np.array([v[1:] if q else v for v, q in zip(distinct, quoted, strict=True)],
                        dtype=object)
    return restored[codes]


def _text_columns(frame: pd.DataFrame) -> list:
    return [c for c in frame.columns
            if pd.api.types.is_object_dtype(frame[c]) or pd.api.types.is_string_dtype(frame[c])]
