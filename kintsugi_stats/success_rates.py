"""Success rates of evaluation tables: per group with the Wilson interval, and the mean over training seeds.

Two views of one table of attempts (one row per attempt, a boolean or 0/1 outcome):

* :func:`success_rates` / :func:`wilson_rates` — successes, attempts and the rate of each group with the
  paper's Wilson 95 % interval, which treats the group's attempts as independent;
* :func:`mean_of_seed_rates` — per group (a variant), the mean over training seeds of each seed's own rate,
  the training seed being the unit of replication.

Rates are fractions in [0, 1].  None of these functions reads ``termination``: an attempt whose simulation
diverged (``"unstable"``) counts as a failure, which is how the superseded Protocol G tables are reported;
the estimators of :mod:`kintsugi_stats.comparisons` refuse such rows instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from kintsugi_stats.intervals import WILSON_Z, wilson_interval
from kintsugi_stats.validation import require_columns

__all__ = ["RATE_COLUMNS", "mean_of_seed_rates", "success_rates", "wilson_rates"]

#: Columns :func:`wilson_rates` adds: the rate and its Wilson bounds (fractions).
RATE_COLUMNS = ("rate", "wilson_lower", "wilson_upper")


def _keys(by: str | Sequence[str]) -> list[str]:
    keys = [by] if isinstance(by, str) else list(by)
    if not keys:
        raise ValueError("by must name at least one grouping column")
    return keys


def _require_binary(outcomes: pd.DataFrame, outcome: str) -> None:
    values = outcomes[outcome]
    if not (pd.api.types.is_bool_dtype(values) or values.isin((0, 1)).all()):
        raise ValueError(f"outcomes column {outcome!r} must hold only booleans or 0/1")


def wilson_rates(counts: pd.DataFrame, successes: str = "successes", attempts: str = "attempts",
                 z: float = WILSON_Z) -> pd.DataFrame:
    """A table of counts with each row's success rate and Wilson interval added.

    Parameters
    ----------
    counts : DataFrame
        One row per group, with integer columns ``successes`` and ``attempts`` (``0 <= successes <=
        attempts``, ``attempts >= 1``); other columns are kept.
    successes, attempts : str
        Names of the count columns.
    z : float
        Wilson critical value (default: the paper's 1.95996).

    Returns
    -------
    DataFrame
        A copy of ``counts`` (same index and row order) with :data:`RATE_COLUMNS` appended: ``rate`` =
        successes / attempts, ``wilson_lower`` and ``wilson_upper`` (fractions).

    Raises
    ------
    KeyError
        A count column is missing (named).
    ValueError
        Counts that are negative, not whole, above their attempts, or a group with no attempt.
    """
    require_columns(counts, [successes, attempts], "counts")
    k, n = counts[successes].to_numpy(), counts[attempts].to_numpy()
    band = wilson_interval(k, n, z=z)
    out = counts.copy()
    out["rate"] = out[successes] / out[attempts]
    out["wilson_lower"], out["wilson_upper"] = band.lower, band.upper
    return out


def success_rates(outcomes: pd.DataFrame, by: str | Sequence[str], outcome: str = "success",
                  z: float = WILSON_Z) -> pd.DataFrame:
    """Successes, attempts and the success rate with its Wilson interval, per group of attempts.

    Parameters
    ----------
    outcomes : DataFrame
        One row per attempt (e.g. an ``eval_outcomes`` table), with the columns ``by`` and ``outcome``
        (bool or 0/1).
    by : str or sequence of str
        Grouping columns; the result has one row per combination present, sorted by them.
    outcome : str
        The outcome column.
    z : float
        Wilson critical value.

    Returns
    -------
    DataFrame
        Columns ``by``, ``successes`` and ``attempts`` (int), then :data:`RATE_COLUMNS` (fractions), with
        a default integer index.

    Raises
    ------
    KeyError
        A grouping or outcome column is missing (named).
    ValueError
        No grouping column, or an outcome that is not 0/1.
    """
    keys = _keys(by)
    require_columns(outcomes, [*keys, outcome], "outcomes")
    _require_binary(outcomes, outcome)
    counts = outcomes.groupby(keys)[outcome].agg(successes="sum", attempts="size").reset_index()
    return wilson_rates(counts, z=z)


def mean_of_seed_rates(outcomes: pd.DataFrame, by: str | Sequence[str] = "variant",
                       seed: str = "training_seed", outcome: str = "success") -> pd.Series:
    """Per group, the mean over training seeds of each seed's success rate (every seed weighs the same).

    Parameters
    ----------
    outcomes : DataFrame
        One row per attempt, with the columns ``by``, ``seed`` and ``outcome`` (bool or 0/1).
    by : str or sequence of str
        Grouping columns (a variant, say); the mean is taken over the seeds within each group.
    seed, outcome : str
        The training-seed and outcome columns.

    Returns
    -------
    Series
        The mean of the per-seed rates (a fraction), indexed by ``by`` (sorted), named ``outcome``.

    Raises
    ------
    KeyError
        A grouping, seed or outcome column is missing (named).
    ValueError
        An outcome that is not 0/1.
    """
    keys = _keys(by)
    require_columns(outcomes, [*keys, seed, outcome], "outcomes")
    _require_binary(outcomes, outcome)
    per_seed = outcomes.groupby([*keys, seed])[outcome].mean()
    return per_seed.groupby(level=keys if len(keys) > 1 else keys[0]).mean()
