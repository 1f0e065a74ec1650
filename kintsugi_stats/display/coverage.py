"""Labels of the coverage figures: one panel per check of ``coverage.parquet``, one bar per row.

A check's rows differ in a few parts of their ``setting`` (``"n_seeds=3, sd_seed=0.05, …"``) and
sometimes in the method; :func:`panel_labels` moves what every row of a panel shares into its title, so
that each bar's label names only what sets it apart.
"""

from __future__ import annotations

import textwrap

import pandas as pd

from kintsugi_stats.validation import require_columns

__all__ = ["LABEL_WIDTH", "SETTING_SEPARATOR", "TITLE_WIDTH", "panel_labels"]

#: How a ``setting`` string separates its parts.
SETTING_SEPARATOR = ", "
#: Characters per line of a bar label and of a panel title (they are wrapped, never cut).
LABEL_WIDTH = 46
TITLE_WIDTH = 80


def _wrap(text: str, width: int) -> str:
    return textwrap.fill(text, width, break_on_hyphens=False)


def panel_labels(rows: pd.DataFrame) -> tuple[str, list[str]]:
    """A panel's title (its check, plus what all its rows share) and one short label per row.

    Parameters
    ----------
    rows : DataFrame
        The rows of one check of a coverage table (``coverage`` spec), with ``check`` (the same on every
        row), ``method`` and ``setting`` (parts joined by :data:`SETTING_SEPARATOR`).

    Returns
    -------
    title : str
        ``check — method — shared setting parts``: the method when every row has the same one, the parts
        when more than one row shares them; wrapped at :data:`TITLE_WIDTH` characters.
    labels : list of str
        Per row, in order: the setting parts not in the title (all of them for a single row), prefixed
        by ``method · `` when the methods differ; wrapped at :data:`LABEL_WIDTH` characters.

    Raises
    ------
    KeyError
        ``check``, ``method`` or ``setting`` is missing (named).
    ValueError
        No rows, or rows of more than one check.
    """
    require_columns(rows, ["check", "method", "setting"], "coverage rows")
    if rows.empty:
        raise ValueError("coverage rows is empty: a panel needs at least one row")
    if rows["check"].nunique() != 1:
        raise ValueError(f"coverage rows hold {rows['check'].nunique()} checks; a panel shows one")
    parts = [setting.split(SETTING_SEPARATOR) for setting in rows["setting"]]
    shared = [p for p in parts[0] if all(p in other for other in parts)]
    title_bits = [rows["check"].iloc[0]]
    same_method = rows["method"].nunique() == 1
    if same_method:
        title_bits.append(rows["method"].iloc[0])
    if shared and len(rows) > 1:
        title_bits.append(SETTING_SEPARATOR.join(shared))
    labels = []
    for method, setting_parts in zip(rows["method"], parts):
        rest = SETTING_SEPARATOR.join(p for p in setting_parts if p not in shared or len(rows) == 1)
        label = rest if same_method else (f"{method} · {rest}" if rest else method)
        labels.append(_wrap(label, LABEL_WIDTH))
    return _wrap(" — ".join(title_bits), TITLE_WIDTH), labels
