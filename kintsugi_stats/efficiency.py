"""Data efficiency: budget needed to reach a success level, and the ratio R_q (paper Eq. 4).

``B_v(q) = inf{B : S_v(B) ≥ q}`` on the piecewise-linear interpolation of the measured
success-vs-budget points, and ``R_q = B_uniform(q) / B_targeted(q)``; ``R_q > 1`` means the
targeted selector needs less data. Budgets are in any unit (demonstrations, frames, normalized);
``q`` is in the units of the success values.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from kintsugi_stats.bootstrap import (
    RngLike,
    check_confidence,
    check_resamples,
    cluster_sums,
    percentile_bounds,
    resample_counts,
    resolve_rng,
)

__all__ = ["BudgetNotReachedWarning", "EfficiencyRatio", "budget_to_reach", "efficiency_ratio"]


class BudgetNotReachedWarning(UserWarning):
    """The success curve never reaches the requested level within the measured budgets."""


@dataclass(frozen=True)
class EfficiencyRatio:
    """Budgets to reach ``q`` and their ratio.

    Attributes
    ----------
    q : float
        Success level (units of the success values).
    budget_uniform, budget_targeted : float
        ``B_uniform(q)``, ``B_targeted(q)`` (budget units); NaN if not reached.
    ratio : float
        ``R_q = budget_uniform / budget_targeted``.
    lower, upper : float
        Bootstrap percentile CI of ``R_q`` (NaN when no outcome tables were given).
    confidence : float or None
    n_resamples : int
        0 without bootstrap.
    unreached_fraction : float
        Share of bootstrap resamples in which either curve never reached ``q``; those resamples
        are left out, so the CI is conditional on reaching ``q``.
    seed : int or None
    """

    q: float
    budget_uniform: float
    budget_targeted: float
    ratio: float
    lower: float = float("nan")
    upper: float = float("nan")
    confidence: float | None = None
    n_resamples: int = 0
    unreached_fraction: float = float("nan")
    seed: int | None = None

    @property
    def savings(self) -> float:
        """Fraction of the uniform budget the targeted selector saves, ``1 − 1/R_q``."""
        return 1.0 - self.budget_targeted / self.budget_uniform


def _curve(budgets, success, name: str) -> tuple[np.ndarray, np.ndarray]:
    budgets = np.asarray(budgets, dtype=float)
    success = np.asarray(success, dtype=float)
    if budgets.ndim != 1 or success.ndim != 1 or budgets.size != success.size:
        raise ValueError(
            f"{name}: budgets and success must be 1-D of equal length, got shapes "
            f"{budgets.shape} and {success.shape}"
        )
    if budgets.size == 0:
        raise ValueError(f"{name}: empty curve")
    for label, values in (("budgets", budgets), ("success", success)):
        bad = ~np.isfinite(values)
        if bad.any():
            raise ValueError(f"{name}: {label} has non-finite values at positions {np.flatnonzero(bad).tolist()}")
    steps = np.diff(budgets)
    if (steps <= 0).any():
        where = int(np.flatnonzero(steps <= 0)[0])
        raise ValueError(
            f"{name}: budgets must be strictly increasing; budgets[{where}] = {budgets[where]} "
            f"is followed by {budgets[where + 1]}"
        )
    return budgets, success


def _reach_rows(budgets: np.ndarray, success: np.ndarray, q: float) -> np.ndarray:
    """Vectorized B(q) for every row of ``success`` (shape (r, m)); NaN where never reached."""
    reached = success >= q
    first = np.argmax(reached, axis=1)
    result = np.full(success.shape[0], np.nan)
    any_reached = reached.any(axis=1)
    at_start = any_reached & (first == 0)
    result[at_start] = budgets[0]
    inner = any_reached & (first > 0)
    rows = np.flatnonzero(inner)
    right = first[rows]
    s_left, s_right = success[rows, right - 1], success[rows, right]
    b_left, b_right = budgets[right - 1], budgets[right]
    # s_left < q <= s_right here, so the slope is positive and the division is safe.
    result[rows] = b_left + (q - s_left) * (b_right - b_left) / (s_right - s_left)
    return result


def budget_to_reach(
    budgets: Sequence[float],
    success: Sequence[float],
    q: float,
    on_unreached: Literal["nan", "raise"] = "nan",
) -> float:
    """Smallest budget at which the linearly interpolated success curve reaches ``q``.

    Parameters
    ----------
    budgets : array_like, shape (m,)
        Strictly increasing budgets (any unit).
    success : array_like, shape (m,)
        Success at each budget (same units as ``q``); need not be monotone: the first crossing
        counts, as ``inf{B : S(B) ≥ q}`` demands.
    q : float
        Success level to reach.
    on_unreached : {"nan", "raise"}
        If no measured point reaches ``q``: return NaN with a
        :class:`BudgetNotReachedWarning`, or raise ``ValueError``.

    Returns
    -------
    float
        ``budgets[0]`` if the first point already reaches ``q``.
    """
    if on_unreached not in ("nan", "raise"):
        raise ValueError(f"on_unreached must be 'nan' or 'raise', got {on_unreached!r}")
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    budgets, success = _curve(budgets, success, "budget_to_reach")
    value = float(_reach_rows(budgets, success[None, :], float(q))[0])
    if np.isnan(value):
        message = f"success never reaches q = {q} (maximum {success.max()} at budget {budgets[success.argmax()]})"
        if on_unreached == "raise":
            raise ValueError(message)
        warnings.warn(message, BudgetNotReachedWarning, stacklevel=2)
    return value


def _bootstrap_curves(
    tables: Sequence[pd.DataFrame],
    cluster: str,
    outcome: str,
    n_resamples: int,
    generator: np.random.Generator,
    name: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Point success per budget and resampled success, shape (n_resamples, m).

    States are resampled within each budget's table independently (the tables come from
    different trained policies).
    """
    point, draws = [], []
    for position, table in enumerate(tables):
        _, successes, attempts = cluster_sums(table, cluster, outcome, f"{name}[{position}]")
        point.append(successes.sum() / attempts.sum())
        counts = resample_counts(generator, successes.size, n_resamples)
        draws.append((counts @ successes) / (counts @ attempts))
    return np.asarray(point), np.column_stack(draws)


def efficiency_ratio(
    budgets_uniform: Sequence[float],
    success_uniform: Sequence[float] | None,
    budgets_targeted: Sequence[float],
    success_targeted: Sequence[float] | None,
    q: float,
    outcomes_uniform: Sequence[pd.DataFrame] | None = None,
    outcomes_targeted: Sequence[pd.DataFrame] | None = None,
    cluster: str = "start_id",
    outcome: str = "success",
    n_resamples: int = 2_000,
    confidence: float = 0.95,
    rng: RngLike = None,
) -> EfficiencyRatio:
    """``R_q = B_uniform(q) / B_targeted(q)``, with an optional state-bootstrap CI.

    Parameters
    ----------
    budgets_uniform, budgets_targeted : array_like
        Strictly increasing budgets of each curve.
    success_uniform, success_targeted : array_like or None
        Success at each budget (units of ``q``). ``None`` computes it from the outcome tables;
        when both are given they must agree (probability units) to 1e-9.
    q : float
        Success level.
    outcomes_uniform, outcomes_targeted : sequence of pandas.DataFrame, optional
        One eval-outcome table per budget. Given both, each bootstrap resample redraws states
        with replacement within every budget's table, recomputes both curves and R_q.
    cluster, outcome : str
        Columns of the outcome tables.
    n_resamples, confidence, rng
        Bootstrap settings.

    Returns
    -------
    EfficiencyRatio
        Point budgets are NaN (with a :class:`BudgetNotReachedWarning`) if a curve never
        reaches ``q``.
    """
    have_tables = outcomes_uniform is not None or outcomes_targeted is not None
    if have_tables and (outcomes_uniform is None or outcomes_targeted is None):
        raise ValueError("give outcome tables for both curves (outcomes_uniform and outcomes_targeted) or neither")
    if not have_tables and (success_uniform is None or success_targeted is None):
        raise ValueError("success_uniform and success_targeted are required without outcome tables")
    if not have_tables:
        b_uniform = budget_to_reach(budgets_uniform, success_uniform, q)
        b_targeted = budget_to_reach(budgets_targeted, success_targeted, q)
        return EfficiencyRatio(q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=b_uniform / b_targeted)

    confidence = check_confidence(confidence)
    n_resamples = check_resamples(n_resamples)
    generator, seed = resolve_rng(rng)
    curves = {}
    for name, budgets, success, tables in (
        ("uniform", budgets_uniform, success_uniform, outcomes_uniform),
        ("targeted", budgets_targeted, success_targeted, outcomes_targeted),
    ):
        budgets_array = np.asarray(budgets, dtype=float)
        if len(tables) != budgets_array.size:
            raise ValueError(
                f"outcomes_{name} has {len(tables)} tables for {budgets_array.size} budgets; need one per budget"
            )
        point, draws = _bootstrap_curves(tables, cluster, outcome, n_resamples, generator, f"outcomes_{name}")
        if success is not None:
            given = np.asarray(success, dtype=float)
            mismatch = np.flatnonzero(np.abs(given - point) > 1e-9) if given.shape == point.shape else [0]
            if len(mismatch):
                raise ValueError(
                    f"success_{name} {given.tolist()} disagrees with the rates of outcomes_{name} "
                    f"{point.tolist()} (first at position {int(mismatch[0])})"
                )
        budgets_array, _ = _curve(budgets_array, point, name)
        curves[name] = (budgets_array, point, draws)
    b_uniform = budget_to_reach(curves["uniform"][0], curves["uniform"][1], q)
    b_targeted = budget_to_reach(curves["targeted"][0], curves["targeted"][1], q)
    ratios = _reach_rows(curves["uniform"][0], curves["uniform"][2], float(q)) / _reach_rows(
        curves["targeted"][0], curves["targeted"][2], float(q)
    )
    unreached = float(np.mean(~np.isfinite(ratios)))
    if unreached > 0:
        warnings.warn(
            f"{unreached:.1%} of bootstrap resamples never reach q = {q}; the CI is conditional on reaching it",
            BudgetNotReachedWarning,
            stacklevel=2,
        )
    lower, upper = percentile_bounds(ratios, confidence)
    return EfficiencyRatio(
        q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=b_uniform / b_targeted,
        lower=lower, upper=upper, confidence=confidence, n_resamples=n_resamples,
        unreached_fraction=unreached, seed=seed,
    )
