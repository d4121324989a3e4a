"""Short, readable text for the result NamedTuples (``print(result)``): tables, not array dumps.

Every result type keeps its fields and numbers; only its ``__repr__`` (and so ``str``) is the
table built here. The arrays are summarised (shape and range), never printed in full.
:func:`terminal_width` and :func:`fit` keep the command lines' output within the terminal;
:func:`legend_below` lays out the legend of the verify and Sarsa figures (matplotlib is
imported by their callers, never here).
"""

from __future__ import annotations

import math
import os
import shutil
import sys

import numpy as np

__all__ = ["cell", "table", "fields_table", "terminal_width", "fit", "legend_below", "DEFAULT_WIDTH",
           "MIN_WIDTH"]

#: Columns of output that goes to a file or a pipe (a log, CI, a test) unless ``COLUMNS`` says.
DEFAULT_WIDTH = 100
#: The narrowest width used: below it a table's statement column would say nothing.
MIN_WIDTH = 60


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed file
        return False


def terminal_width(stream=None) -> int:
    """Columns available to the text written on ``stream`` (stdout by default).

    ``COLUMNS`` when it is a positive integer (the shell's variable, also a way to ask for a
    width in a log); else the terminal's width (:func:`shutil.get_terminal_size`) when
    ``stream`` is a terminal; else :data:`DEFAULT_WIDTH`. Never below :data:`MIN_WIDTH`.
    """
    stream = sys.stdout if stream is None else stream
    columns = os.environ.get("COLUMNS", "").strip()
    if columns.isdigit() and int(columns) > 0:
        return max(MIN_WIDTH, int(columns))
    if _isatty(stream):
        return max(MIN_WIDTH, shutil.get_terminal_size((DEFAULT_WIDTH, 24)).columns)
    return DEFAULT_WIDTH


def fit(text: str, width: int) -> str:
    """``text`` cut to ``width`` characters, ending in … when cut (one line of a log)."""
    return text if len(text) <= width else text[:max(0, width - 1)] + "…"


def _number(x: float) -> str:
    if isinstance(x, bool | np.bool_):
        return str(bool(x))
    if isinstance(x, int | np.integer):
        return str(int(x))
    x = float(x)
    if math.isnan(x) or math.isinf(x):
        return str(x)
    return f"{x:.10g}"


def cell(value) -> str:
    """One value as a short string: numbers to 10 digits, arrays as shape and range."""
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    if isinstance(value, bool | int | float | np.number | np.bool_):
        return _number(value)
    if isinstance(value, np.ndarray):
        if value.size == 0:
            return f"array{value.shape} (empty)"
        if value.size <= 4 and value.ndim == 1:
            return "[" + ", ".join(_number(v) for v in value) + "]"
        if not np.issubdtype(value.dtype, np.number):
            return f"array{value.shape} {value.dtype}"
        finite = value[np.isfinite(value)] if np.issubdtype(value.dtype, np.floating) else value
        span = (f"{_number(finite.min())} … {_number(finite.max())}" if finite.size
                else "no finite entry")
        extra = "" if finite.size == value.size else f", {value.size - finite.size} non-finite"
        return f"array{value.shape} in [{span}]{extra}"
    if hasattr(value, "table") and hasattr(value, "over") and hasattr(value, "n_actions"):
        kind = "deterministic" if np.issubdtype(value.table.dtype, np.integer) else "stochastic"
        return f"{kind} policy over {value.over}s, table {value.table.shape}"
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return f"{type(value).__name__}(…)"
    if isinstance(value, list | tuple):
        return f"{type(value).__name__} of {len(value)}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "…"


def table(title: str, rows, header: tuple | None = None) -> str:
    """A plain-text table: ``title`` then aligned columns (``rows``: tuples of cells)."""
    rows = [tuple(cell(c) for c in row) for row in rows]
    if header is not None:
        rows = [tuple(header)] + rows
    if not rows:
        return title
    widths = [max(len(r[i]) for r in rows if i < len(r)) for i in range(max(map(len, rows)))]
    lines = [title]
    for k, row in enumerate(rows):
        lines.append("  " + "  ".join(c.ljust(widths[i]) if i == 0 else c.rjust(widths[i])
                                      for i, c in enumerate(row)).rstrip())
        if header is not None and k == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def fields_table(result, skip: tuple = (), title: str | None = None) -> str:
    """Every field of a NamedTuple, one row each (arrays summarised)."""
    name = title or type(result).__name__
    return table(name, [(f, getattr(result, f)) for f in result._fields if f not in skip])


def legend_below(fig, axes, ncol: int = 2) -> None:
    """One legend for ``axes``, under the figure, so that it covers no data (labels once each)."""
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=ncol,
               fontsize=8, frameon=False)
