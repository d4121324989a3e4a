"""The verify table and the ``--explain`` records, sized for a terminal or a log (rich).

The table keeps what a reader scans on screen: each row's id, its statement (cut with … to
fit), the residual, the tolerance and the verdict. Which model a row is about goes to one line
above the table (the about most rows share); the other rows, if any, name theirs in a short
``about`` column (``model``, ``hidden``, ``tiny``, ``worlds``, ``example``, joined by +)
explained by a legend below the table.
The full statement, the about, the method (what the row compares) and the detail values are
printed by ``--explain ID`` and kept in the ``--json`` report.

Width: :func:`survival_em.core.display.terminal_width` (the terminal's, else ``COLUMNS``,
else 100). Styles (colour) only when the stream is a terminal and ``NO_COLOR`` is unset;
plain text otherwise, with no trailing blanks, so that logs and tests read it line by line.
"""

from __future__ import annotations

import io
import json
import math
import os
import sys
import textwrap

from survival_em.core.display import terminal_width
from survival_em.verify.checks import CheckResult

__all__ = ["verdict", "format_table", "print_table", "format_explain", "print_explain",
           "wrap", "about_codes"]

#: The short ``about`` column's codes, for the parts of an about joined by " + ".
_CODES = {"tiny random models": "tiny", "built-in worlds": "worlds", "built-in example": "example"}
_HIDDEN = " (hidden state)"
_STYLES = {"pass": "green", "FAIL": "bold red", "finding": "yellow", "skipped": "dim"}


def verdict(r: CheckResult) -> str:
    """``pass``, ``FAIL``, ``finding`` (a measured fact: never fails) or ``skipped``."""
    if r.detail and r.detail.get("skipped"):
        return "skipped"
    return "finding" if r.finding else ("pass" if r.passed else "FAIL")


def _residual(r: CheckResult, v: str) -> str:
    return "-" if v == "skipped" else f"{r.residual:.2e}"


def _tolerance(r: CheckResult, v: str) -> str:
    return "-" if r.finding or v == "skipped" or math.isinf(r.tolerance) else f"{r.tolerance:.0e}"


def _code(part: str) -> str:
    if part in _CODES:
        return _CODES[part]
    return "hidden" if part.endswith(_HIDDEN) else "model"


def about_codes(results: list[CheckResult]) -> tuple[str, list[str], list[str]]:
    """(the most common about, each row's short about, the legend's ``code = name`` entries).

    A row about the most common model (or models) gets "" (the line above the table names
    it); the others get their codes: ``model`` for the model under study, ``hidden`` for the
    MDP rows planned on a POMDP's hidden state, ``tiny``, ``worlds``, ``example``. When two
    different names would share a code, those rows keep their full about.
    """
    counts: dict[str, int] = {}
    for r in results:
        counts[r.about] = counts.get(r.about, 0) + 1
    common = max(counts, key=counts.get) if counts else ""
    names: dict[str, set[str]] = {}
    for r in results:
        if r.about != common:
            for part in filter(None, r.about.split(" + ")):
                names.setdefault(_code(part), set()).add(part)
    if any(len(v) > 1 for v in names.values()):
        return common, ["" if r.about == common else r.about for r in results], []
    codes = ["" if r.about == common else "+".join(_code(p) for p in r.about.split(" + ") if p)
             for r in results]
    legend = []
    order = ("model", "hidden", "tiny", "worlds", "example")
    for code, (part,) in sorted(((c, tuple(v)) for c, v in names.items()), key=lambda x: order.index(x[0])):
        if code == "hidden":
            part = f"{part.removesuffix(_HIDDEN)}'s hidden-state MDP (its MDP rows plan on the state)"
        elif code == "example":
            part = "a hand-built example"
        legend.append(f"{code} = {part}")
    return common, codes, legend


def wrap(text: str, width: int, indent: str = "  ") -> str:
    """``text`` wrapped to ``width`` columns, continuation lines indented by ``indent``."""
    return textwrap.fill(text, width=width, subsequent_indent=indent, break_on_hyphens=False)


def _console(stream, width: int, plain: bool):
    from rich.console import Console

    if plain:
        return Console(file=stream, width=width, color_system=None, force_terminal=False,
                       no_color=True, highlight=False, emoji=False, markup=False, soft_wrap=False)
    return Console(file=stream, width=width, force_terminal=None,
                   no_color=bool(os.environ.get("NO_COLOR")) or None, highlight=False, emoji=False,
                   markup=False, soft_wrap=False)


def _table(results: list[CheckResult], width: int, styled: bool):
    """(lines above, the rich Table, lines below) of the verify table at ``width``."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    common, codes, legend = about_codes(results)
    if not any(codes):  # every row about the same model: one line says which, no column
        codes = []
    above = [wrap(f"rows about {common}" + (", except where the about column says otherwise"
                                             if codes else ""), width)] if common else []
    below = [wrap("about: " + "; ".join(legend), width)] if legend else []
    verdicts = [verdict(r) for r in results]
    cells = [[r.id] + ([codes[k]] if codes else []) + [r.statement, _residual(r, v), _tolerance(r, v), v]
             for k, (r, v) in enumerate(zip(results, verdicts, strict=True))]
    header = ["id"] + (["about"] if codes else []) + ["check", "residual", "tol", "verdict"]
    check = header.index("check")
    fixed = [max([len(header[i])] + [len(c[i]) for c in cells]) for i in range(len(header))]
    # what the columns other than the statement need, and 3 columns between two (pad, rule, pad)
    room = width - sum(w for i, w in enumerate(fixed) if i != check) - 3 * (len(header) - 1)
    table = Table(box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, expand=False,
                  header_style="bold" if styled else None)
    for i, name in enumerate(header):
        if i == check:
            table.add_column(name, no_wrap=True, overflow="ellipsis", max_width=max(8, room))
        else:
            table.add_column(name, no_wrap=True, min_width=fixed[i],
                             justify="right" if name in ("residual", "tol") else "left")
    for row, v in zip(cells, verdicts, strict=True):
        style = _STYLES.get(v) if styled else None
        table.add_row(*(Text(c, style=style if i == len(row) - 1 or (v == "FAIL" and i > check)
                             else None) for i, c in enumerate(row)))
    return above, table, below


def _render_plain(renderable, width: int) -> str:
    buffer = io.StringIO()
    _console(buffer, width, plain=True).print(renderable)
    return "\n".join(line.rstrip() for line in buffer.getvalue().splitlines())


def format_table(results: list[CheckResult], width: int | None = None) -> str:
    """The verify table as plain text, at most ``width`` columns (default 100, or COLUMNS)."""
    width = terminal_width(io.StringIO()) if width is None else width
    above, table, below = _table(results, width, styled=False)
    return "\n".join(above + [_render_plain(table, width)] + below)


def print_table(results: list[CheckResult], stream=None, width: int | None = None) -> None:
    """Print the table on ``stream`` (stdout): styled on a terminal, else :func:`format_table`."""
    stream = sys.stdout if stream is None else stream
    width = terminal_width(stream) if width is None else width
    console = _console(stream, width, plain=False)
    if not console.is_terminal:
        print(format_table(results, width), file=stream)
        return
    above, table, below = _table(results, width, styled=True)
    for line in above:
        console.print(line)
    console.print(table)
    for line in below:
        console.print(line)


def _value(value, indent: str = "") -> str:
    """A detail value in full: floats to all digits (repr), a dict as one ``key = value`` line
    per entry (nested dicts indented below their key), anything else as JSON."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, dict):
        return "\n".join(f"{indent}{k}:\n{_value(v, indent + '  ')}" if isinstance(v, dict) and v
                         else f"{indent}{k} = {_value(v)}" for k, v in value.items())
    if isinstance(value, str):
        return value
    return json.dumps(value, ensure_ascii=False, allow_nan=True, default=str)


def _record(r: CheckResult):
    from rich.table import Table
    from rich.text import Text

    v = verdict(r)
    grid = Table.grid(padding=(0, 2))
    grid.add_column(no_wrap=True, style="bold")
    grid.add_column(overflow="fold")
    fields = [("statement", r.statement), ("about", r.about or "-"), ("kind", r.kind),
              ("method", r.method or "-"), ("residual", _value(r.residual)),
              ("tolerance", _value(r.tolerance)), ("verdict", v)]
    if r.detail:
        fields.append(("detail", _value(r.detail)))
    for key, text in fields:
        grid.add_row(Text(key), Text(text))
    return Text(f"{r.id}  {v}", style=_STYLES.get(v)), grid


def _explained(results: list[CheckResult], ids) -> tuple[list[CheckResult], list[str]]:
    if ids == "all":
        return list(results), []
    rows = [r for r in results if r.id in ids]
    return rows, sorted(set(ids) - {r.id for r in rows})


def format_explain(results: list[CheckResult], ids, width: int | None = None,
                   missing_hint=None) -> str:
    """The full record of each row whose id is in ``ids`` (or every row: ``"all"``), plain text.

    Each record: the id and verdict, then statement, about, kind, method, residual and
    tolerance (all digits) and the detail values, wrapped to ``width``. An id without a row
    in ``results`` gets one line saying so (``missing_hint(id)`` may add why).
    """
    width = terminal_width(io.StringIO()) if width is None else width
    rows, missing = _explained(results, ids)
    parts = []
    for r in rows:
        title, grid = _record(r)
        parts.append(_render_plain(title, width) + "\n" + _render_plain(grid, width))
    for rid in missing:
        hint = missing_hint(rid) if missing_hint is not None else ""
        parts.append(wrap(f"{rid}: no row with this id in this run{hint}", width))
    return "\n\n".join(parts)


def print_explain(results: list[CheckResult], ids, stream=None, width: int | None = None,
                  missing_hint=None) -> None:
    """Print :func:`format_explain` on ``stream`` (stdout), styled on a terminal."""
    stream = sys.stdout if stream is None else stream
    width = terminal_width(stream) if width is None else width
    console = _console(stream, width, plain=False)
    if not console.is_terminal:
        print(format_explain(results, ids, width, missing_hint), file=stream)
        return
    rows, missing = _explained(results, ids)
    for k, r in enumerate(rows):
        title, grid = _record(r)
        if k:
            console.print()
        console.print(title)
        console.print(grid)
    for rid in missing:
        hint = missing_hint(rid) if missing_hint is not None else ""
        console.print(wrap(f"{rid}: no row with this id in this run{hint}", width))
