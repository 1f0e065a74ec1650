"""Success rates as page cells, a column at a time: ``k/n`` and the rate with its interval.

The counts and rates come from :mod:`kintsugi_stats.success_rates`; these functions only write them the
pages' way (:func:`~kintsugi_stats.display.cells.count`, :func:`~kintsugi_stats.display.cells.percent_interval`).
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from kintsugi_stats.display.cells import count, percent_interval
from kintsugi_stats.validation import require_columns

__all__ = ["RATE_LABEL", "count_cells", "count_column", "rate_table"]

#: Header of the rate column of :func:`rate_table`.
RATE_LABEL = "success rate [Wilson 95 %]"


def count_column(counts: pd.DataFrame, successes: str = "successes", attempts: str = "attempts") -> pd.Series:
    """Each row's count out of its total as a ``k/n`` cell (``"41/64"``).

    Parameters
    ----------
    counts : DataFrame
        One row per group, with whole-number columns ``successes`` and ``attempts`` (any two counts: e.g.
        diverged trials out of all trials).
    successes, attempts : str
        Names of the two count columns.

    Returns
    -------
    Series of str
        With the index of ``counts``.

    Raises
    ------
    KeyError
        A count column is missing (named).
    """
    require_columns(counts, [successes, attempts], "counts")
    return pd.Series([count(k, n) for k, n in zip(counts[successes], counts[attempts])], index=counts.index,
                     dtype=object)


def rate_table(rates: pd.DataFrame, keys: Sequence[str], decimals: int = 1) -> pd.DataFrame:
    """The key columns, then successes as ``k/n`` and the success rate with its Wilson 95 % interval.

    Parameters
    ----------
    rates : DataFrame
        One row per group with ``successes`` and ``attempts`` (counts) and ``rate``, ``wilson_lower``,
        ``wilson_upper`` (fractions), e.g. the output of :func:`kintsugi_stats.success_rates.success_rates`
        or :func:`~kintsugi_stats.success_rates.wilson_rates`.
    keys : sequence of str
        Columns of ``rates`` shown first, unchanged.
    decimals : int
        Decimals of the percentages.

    Returns
    -------
    DataFrame
        Columns ``keys``, ``"successes"`` (``"41/64"``) and :data:`RATE_LABEL` (``"64.1 % [51.8, 74.8]"``),
        with the index of ``rates``.

    Raises
    ------
    KeyError
        A key, count or rate column is missing (named).
    """
    keys = list(keys)
    require_columns(rates, [*keys, "successes", "attempts", "rate", "wilson_lower", "wilson_upper"], "rates")
    return rates[keys].assign(**{
        "successes": count_column(rates),
        RATE_LABEL: [percent_interval(r, lo, hi, decimals) for r, lo, hi in
                     zip(rates["rate"], rates["wilson_lower"], rates["wilson_upper"])],
    })


def count_cells(outcomes: pd.DataFrame, by: str | Sequence[str], outcome: str = "success") -> pd.Series:
    """Successes out of attempts per group, as ``k/n`` cells (``"7/12"``).

    Parameters
    ----------
    outcomes : DataFrame
        One row per attempt, with the columns ``by`` and ``outcome`` (bool or 0/1).
    by : str or sequence of str
        Grouping columns (a MultiIndex when more than one, to ``unstack`` into a wide table).
    outcome : str
        The outcome column.

    Returns
    -------
    Series of str
        Indexed by the groups present (sorted).

    Raises
    ------
    KeyError
        A grouping or outcome column is missing (named).
    """
    keys = [by] if isinstance(by, str) else list(by)
    require_columns(outcomes, [*keys, outcome], "outcomes")
    return count_column(outcomes.groupby(keys)[outcome].agg(["sum", "count"]), "sum", "count")
