"""Tables for report pages: a DataFrame as HTML a reader can scan.

:func:`table` turns a DataFrame into a :class:`ReportTable`, which Jupyter (and so the report builder)
shows as HTML:

* no index column: a meaningful index (named, labelled, or a MultiIndex) becomes ordinary leading
  columns, an unnamed integer index (row numbers, sorted or not) is dropped;
* every row is shown (no pandas ``…`` truncation), or the rows are split into explicitly captioned
  pages (``page_rows``);
* floats get the same decimals down a column, integers stay whole, booleans read ``yes`` / ``no``;
* a missing cell (NaN, None, ``""``) is a dash with a footnote giving the reason, which the caller must
  supply (``missing=``): a table never shows ``nan`` and never leaves a blank unexplained;
* a table wider than :data:`WIDTH_BUDGET_CHARS` is transposed when that fits, otherwise split into
  column parts that each repeat the key columns.
"""

from __future__ import annotations

import html
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import pandas as pd
from pandas.api.types import is_bool_dtype, is_numeric_dtype

from kintsugi_stats.display.cells import DASH, fixed, is_missing

WIDTH_BUDGET_CHARS = 140
"""Width a table may take, in characters of its font, before it is transposed or split.

The report pages' content column is 1 100 px; table text is about 7.5 px a character.  A column's width
is counted as its longest unbreakable word (header or cell) plus :data:`COLUMN_PADDING_CHARS`, which is the
narrowest a browser can make it."""

COLUMN_PADDING_CHARS = 3
"""Cell padding of one column, in characters (8 px each side)."""

NOWRAP_MAX_CHARS = 24
"""Cells of at most this many characters stay on one line (``52.2 % [30.7, 73.8]`` never breaks)."""

TRANSPOSE_MAX_ROWS = 12
"""``wide="auto"`` transposes only tables of at most this many rows (they become the columns)."""

_SUPERSCRIPTS = "¹²³⁴⁵⁶⁷⁸⁹"


@dataclass(frozen=True)
class TablePart:
    """One displayed HTML table of a :class:`ReportTable`.

    Attributes
    ----------
    caption : str
        ``""`` for a table shown in one piece, else e.g. ``"rows 1–40 of 65"`` or ``"part 1 of 2"``.
    header : tuple of str
    rows : tuple of tuple of str
        Formatted cells, row by row.
    numeric : tuple of bool
        Per column: right-aligned (numbers) or left-aligned (text).
    """

    caption: str
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    numeric: tuple[bool, ...]


@dataclass(frozen=True)
class ReportTable:
    """A formatted table ready to show; Jupyter displays it through :meth:`_repr_html_`.

    Attributes
    ----------
    parts : tuple of TablePart
        The HTML tables shown one after the other (one unless wide or paged).
    footnotes : tuple of str
        Lines under the table: what each dash means, then the caller's notes.
    transposed : bool
        True when the table was transposed to fit the page.
    """

    parts: tuple[TablePart, ...]
    footnotes: tuple[str, ...] = ()
    transposed: bool = False
    classes: tuple[str, ...] = field(default=("kintsugi-table",))

    def to_html(self) -> str:
        """The table(s) and footnotes as one HTML fragment (every cell escaped)."""
        out = [f'<div class="{" ".join(self.classes)}">']
        for part in self.parts:
            if part.caption:
                out.append(f'<p class="kintsugi-table-caption"><small>{html.escape(part.caption)}</small></p>')
            out.append("<table>")
            out.append("<thead><tr>" + "".join(
                f'<th style="text-align: {"right" if num else "left"}">{html.escape(h)}</th>'
                for h, num in zip(part.header, part.numeric)) + "</tr></thead>")
            out.append("<tbody>")
            for row in part.rows:
                out.append("<tr>" + "".join(
                    f'<td style="text-align: {"right" if num else "left"}'
                    f'{"; white-space: nowrap" if len(cell) <= NOWRAP_MAX_CHARS else ""}">{html.escape(cell)}</td>'
                    for cell, num in zip(row, part.numeric)) + "</tr>")
            out.append("</tbody></table>")
        if self.footnotes:
            out.append('<p class="kintsugi-table-notes"><small>'
                       + "<br>".join(html.escape(line) for line in self.footnotes) + "</small></p>")
        out.append("</div>")
        return "\n".join(out)

    def _repr_html_(self) -> str:
        return self.to_html()

    def __repr__(self) -> str:  # text/plain beside the HTML: the cells, never a pandas repr
        lines = []
        for part in self.parts:
            if part.caption:
                lines.append(part.caption)
            lines.append(" | ".join(part.header))
            lines.extend(" | ".join(row) for row in part.rows)
        return "\n".join(lines + list(self.footnotes))

    def to_frame(self):
        """The formatted cells of every part, stacked (strings), as a DataFrame with a default index."""
        return pd.concat([pd.DataFrame(list(p.rows), columns=list(p.header)) for p in self.parts],
                         ignore_index=True)


def note(markdown: str):
    """A sentence for the page, shown as a prose paragraph rather than preformatted ``print`` output.

    Printed lines are preformatted: a long one wraps wherever the page edge falls, mid-word.  A note
    wraps between words like the page's own text.

    Parameters
    ----------
    markdown : str
        Markdown text (code spans, emphasis); no ``$`` math.

    Returns
    -------
    IPython.display.Markdown
    """
    from IPython.display import Markdown

    return Markdown(markdown)


def _label(value) -> str:
    if isinstance(value, tuple):
        return " · ".join(str(v) for v in value if not is_missing(v) and str(v) != "")
    return "" if value is None else str(value)


def _is_numeric_column(series) -> bool:
    if is_bool_dtype(series.dtype):
        return False
    if is_numeric_dtype(series.dtype):
        return True
    values = [v for v in series if not is_missing(v)]
    return bool(values) and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in values)


def _format_value(value, decimals: int) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return fixed(value, decimals)
    if isinstance(value, (list, tuple, np.ndarray)):
        return ", ".join(str(v) for v in value)
    return str(value)


def _unbreakable(text: str) -> int:
    """Narrowest a cell can be, in characters: all of it when it stays on one line, else its longest word."""
    if len(text) <= NOWRAP_MAX_CHARS:
        return len(text)
    return max((len(word) for word in text.split()), default=1)


def _min_width(header: str, cells: Sequence[str]) -> int:
    longest_header_word = max((len(word) for word in header.split()), default=1)
    return max([longest_header_word, *(_unbreakable(c) for c in cells)]) + COLUMN_PADDING_CHARS


def _width(header: Sequence[str], rows: Sequence[Sequence[str]]) -> int:
    return sum(_min_width(h, [row[j] for row in rows]) for j, h in enumerate(header))


def _split_columns(header, rows, keys: int, budget: int) -> list[list[int]]:
    """Groups of column positions, each led by the key columns, each at most ``budget`` wide if possible."""
    widths = [_min_width(h, [row[j] for row in rows]) for j, h in enumerate(header)]
    key_width = sum(widths[:keys])
    groups: list[list[int]] = []
    current: list[int] = []
    for j in range(keys, len(header)):
        if current and key_width + sum(widths[i] for i in current) + widths[j] > budget:
            groups.append(current)
            current = []
        current.append(j)
    if current:
        groups.append(current)
    return [list(range(keys)) + g for g in groups]


def table(
    frame,
    *,
    decimals: int | Mapping[str, int] = 2,
    formats: Mapping[str, Callable[[object], str]] | None = None,
    missing: str | Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
    wide: Literal["auto", "transpose", "split", "keep"] = "auto",
    page_rows: int | None = None,
    key_columns: int | None = None,
    width_budget: int = WIDTH_BUDGET_CHARS,
) -> ReportTable:
    """Format a DataFrame for a report page.

    Parameters
    ----------
    frame : pandas.DataFrame
        Cells may be numbers, strings (already formatted, e.g. by :func:`~kintsugi_stats.display.percent_interval`),
        booleans, lists or missing values.
    decimals : int or mapping of column name to int
        Decimals of float cells, the same down each column (default 2; a mapping falls back to 2).
    formats : mapping of column name to callable, optional
        A formatter per column (e.g. :func:`~kintsugi_stats.display.integer`) applied to non-missing cells.
    missing : str or mapping of column name to str, optional
        Why cells are missing: one reason for every column, or one per column that has missing cells.
        Each missing cell shows :data:`~kintsugi_stats.display.DASH` (numbered ``—¹``, ``—²`` when there
        are several reasons) and the reason appears once as a footnote.
    notes : sequence of str
        Further footnotes (e.g. what ``†`` marks), shown after the dash footnotes.
    wide : {"auto", "transpose", "split", "keep"}
        What to do when the table is wider than ``width_budget``: ``"auto"`` transposes a table of at most
        :data:`TRANSPOSE_MAX_ROWS` rows when the transposed table fits, and otherwise splits the columns
        into parts that each repeat the key columns; ``"keep"`` leaves it as it is.
    page_rows : int, optional
        Show the rows in pages of this many, each captioned ``rows a–b of n``; default: all rows at once.
    key_columns : int, optional
        Leading columns that identify a row (repeated in every column part; repeats down the column are
        blanked except in the last key column).  Default: the index levels moved into columns, or 1.
    width_budget : int
        Characters the table may take (default :data:`WIDTH_BUDGET_CHARS`).

    Returns
    -------
    ReportTable

    Raises
    ------
    ValueError
        A column holds missing cells and ``missing`` gives no reason for it (the message names the
        column and the rows); ``page_rows`` < 1; a column named in ``decimals`` / ``formats`` /
        ``missing`` is not in the table; an unknown ``wide``.
    """
    if wide not in ("auto", "transpose", "split", "keep"):
        raise ValueError(f"wide must be 'auto', 'transpose', 'split' or 'keep', got {wide!r}")
    if page_rows is not None and page_rows < 1:
        raise ValueError(f"page_rows must be >= 1, got {page_rows}")
    df = frame.copy()
    index_levels = 0
    row_numbers = df.index.nlevels == 1 and df.index.name is None and pd.api.types.is_integer_dtype(df.index.dtype)
    if not row_numbers:  # a named index or a MultiIndex says what a row is; unnamed integers are row numbers
        index_levels = df.index.nlevels
        df.index = df.index.set_names([name if name is not None else "" for name in df.index.names])
        df = df.reset_index()
    df.columns = [_label(c) for c in df.columns]
    names = list(df.columns)
    keys = key_columns if key_columns is not None else max(index_levels, 1)
    keys = min(keys, len(names))

    per_column_decimals = decimals if isinstance(decimals, Mapping) else {}
    reasons_by_column = missing if isinstance(missing, Mapping) else {}
    for option, mapping in (("decimals", per_column_decimals), ("formats", formats or {}),
                            ("missing", reasons_by_column)):
        unknown = sorted(set(mapping) - set(names))
        if unknown:
            raise ValueError(f"{option} names column(s) {unknown} that the table does not have; columns: {names}")

    reasons: list[str] = []
    marker_of: dict[int, int] = {}  # row-major cell position -> reason number
    cells: list[list[str]] = [[""] * len(names) for _ in range(len(df))]
    numeric = [_is_numeric_column(df.iloc[:, j]) for j in range(len(names))]
    for j, name in enumerate(names):
        column_decimals = per_column_decimals.get(name, 2) if per_column_decimals else int(decimals)
        formatter = (formats or {}).get(name)
        blank_rows = []
        for i, value in enumerate(df.iloc[:, j].tolist()):
            if is_missing(value):
                blank_rows.append(i)
                continue
            cells[i][j] = formatter(value) if formatter is not None else _format_value(value, column_decimals)
        if not blank_rows:
            continue
        reason = missing if isinstance(missing, str) else reasons_by_column.get(name)
        if not reason:
            shown = ", ".join(str(r) for r in blank_rows[:5]) + (" …" if len(blank_rows) > 5 else "")
            raise ValueError(
                f"column {name!r} has {len(blank_rows)} missing cell(s) (rows {shown}); say why with "
                f"missing={{{name!r}: '…'}} (or fill them)")
        if reason not in reasons:
            reasons.append(reason)
        for i in blank_rows:
            marker_of[i * len(names) + j] = reasons.index(reason)

    def marker(number: int) -> str:
        return DASH if len(reasons) == 1 else DASH + _SUPERSCRIPTS[number % len(_SUPERSCRIPTS)]

    for position, number in marker_of.items():
        cells[position // len(names)][position % len(names)] = marker(number)
    original = [list(row) for row in cells]
    for i in range(1, len(cells)):  # blank repeats in the leading key columns, as pandas' sparse index
        for j in range(max(keys - 1, 0)):
            if original[i][: j + 1] == original[i - 1][: j + 1] and not original[i][j].startswith(DASH):
                cells[i][j] = ""

    header = names
    transposed = False
    if wide != "keep" and _width(header, cells) > width_budget:
        can_transpose = len(cells) <= TRANSPOSE_MAX_ROWS or wide == "transpose"
        first = [row[0] for row in cells]
        if can_transpose and len(set(first)) == len(first) and wide in ("auto", "transpose"):
            t_header = [names[0], *first]
            t_rows = [[names[j], *(row[j] for row in cells)] for j in range(1, len(names))]
            if _width(t_header, t_rows) <= width_budget or wide == "transpose":
                # a transposed column mixes the former columns: right-aligned only if they all were numbers
                numeric = [False] + [all(numeric[1:])] * (len(t_header) - 1)
                header, cells, keys, transposed = t_header, t_rows, 1, True

    groups = [list(range(len(header)))]
    if wide in ("auto", "split") and _width(header, cells) > width_budget:
        groups = _split_columns(header, cells, keys, width_budget)

    row_pages = [range(len(cells))]
    if page_rows is not None and len(cells) > page_rows:
        row_pages = [range(start, min(start + page_rows, len(cells))) for start in range(0, len(cells), page_rows)]

    parts = []
    for g, group in enumerate(groups):
        for rows in row_pages:
            caption = []
            if len(groups) > 1:
                caption.append(f"part {g + 1} of {len(groups)} (the table is split by columns to fit the page)")
            if len(row_pages) > 1:
                caption.append(f"rows {rows.start + 1}–{rows.stop} of {len(cells)}")
            parts.append(TablePart(
                caption="; ".join(caption),
                header=tuple(header[j] for j in group),
                rows=tuple(tuple(cells[i][j] for j in group) for i in rows),
                numeric=tuple(numeric[j] for j in group),
            ))
    footnotes = [f"{marker(k)} {reason}" for k, reason in enumerate(reasons)] + list(notes)
    return ReportTable(tuple(parts), tuple(footnotes), transposed)
