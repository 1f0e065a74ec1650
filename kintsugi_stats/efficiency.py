"""Data efficiency: budget needed to reach a success level, and the ratio R_q (paper Eq. 4).

``B_v(q) = inf{B : S_v(B) ≥ q}`` on the piecewise-linear interpolation of the measured
success-vs-budget points, and ``R_q = B_uniform(q) / B_targeted(q)``; ``R_q > 1`` means the
targeted selector needs less data. Budgets are in any unit (demonstrations, frames, normalized);
``q`` is in the units of the success values.

``B(q)`` is only identified when the curve crosses ``q`` inside the measured budgets. If the first
measured point already reaches ``q`` the crossing lies somewhere below the smallest budget: the value is
*left-censored* and reported as NaN with a :class:`BudgetCensoredWarning` (status ``"left_censored"``),
never as ``budgets[0]``. If no point reaches ``q`` it is *right-censored* (status ``"not_reached"``,
:class:`BudgetNotReachedWarning`).

The bootstrap CI of ``R_q`` resamples the independent units of the design: the evaluation starts, which
are shared by every budget and both curves (one set of start weights per resample, applied everywhere),
and the training seeds, resampled within each (curve, budget) because each budget's policies are trained
separately. With 2–3 seeds per budget the seed resampling under-states seed variance (see
:func:`kintsugi_stats.bootstrap.hierarchical_bootstrap`); treat the interval as a lower bound on the
uncertainty. Measured in ``data/coverage.parquet`` (:func:`kintsugi_stats.coverage.efficiency_ratio_coverage`:
90 shared starts × 5 attempts, 3 seeds per budget, a logit-scale seed effect of SD σ): a 95 % interval
covers the true R_q in 99.5 % of replications at σ = 0 (conservative), 91 % at σ = 0.25 and 86 % at
σ = 0.5 (about 0.05 and 0.10 on the rate scale); the point R_q was censored in 0 %, 0.5 % and 7 % of them.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from kintsugi_stats.bootstrap import cell_sums, percentile_bounds, resample_counts, weighted_rates
from kintsugi_stats.validation import (
    DEFAULT_RESAMPLES,
    RngLike,
    check_budget_axis,
    check_choice,
    check_confidence,
    check_resamples,
    require_columns,
    resolve_rng,
)

__all__ = [
    "BudgetNotReachedWarning",
    "BudgetCensoredWarning",
    "EfficiencyRatio",
    "REACH_STATUSES",
    "budget_to_reach",
    "reach_status",
    "efficiency_ratio",
]

#: Status of a budget-to-reach: crossing inside the budgets, before the first one, or never.
REACH_STATUSES = ("reached", "left_censored", "not_reached")


class BudgetNotReachedWarning(UserWarning):
    """The success curve never reaches the requested level within the measured budgets."""


class BudgetCensoredWarning(UserWarning):
    """The success curve already reaches the level at the smallest budget: B(q) is left-censored."""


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
        ``R_q = budget_uniform / budget_targeted``; NaN when either budget is censored.
    lower, upper : float
        Bootstrap percentile CI of ``R_q`` (NaN when no outcome tables were given).
    confidence : float or None
    n_resamples : int
        0 without bootstrap.
    unreached_fraction : float
        Share of bootstrap resamples in which either curve never reached ``q``.
    censored_fraction : float
        Share of bootstrap resamples in which either curve reached ``q`` already at its first budget.
        Resamples of both kinds are left out, so the CI is conditional on a crossing inside the budgets.
    seed : int or None
    status_uniform, status_targeted : str
        One of :data:`REACH_STATUSES` for each point curve.
    unit : str
        What the bootstrap resampled (empty without bootstrap).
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
    censored_fraction: float = float("nan")
    status_uniform: str = "reached"
    status_targeted: str = "reached"
    unit: str = ""

    @property
    def savings(self) -> float:
        """Fraction of the uniform budget the targeted selector saves, ``1 − 1/R_q``."""
        return 1.0 - self.budget_targeted / self.budget_uniform


def _curve(budgets, success, name: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        budgets = check_budget_axis(budgets, "budgets")
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
    success = np.asarray(success, dtype=float)
    if success.ndim != 1 or budgets.size != success.size:
        raise ValueError(
            f"{name}: budgets and success must be 1-D of equal length, got shapes {budgets.shape} and {success.shape}"
        )
    bad = ~np.isfinite(success)
    if bad.any():
        raise ValueError(f"{name}: success has non-finite values at positions {np.flatnonzero(bad).tolist()}")
    return budgets, success


def _reach_rows(budgets: np.ndarray, success: np.ndarray, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized B(q) and its status code for every row of ``success`` (shape (r, m)).

    Returns budgets (NaN unless reached inside the budgets) and codes indexing :data:`REACH_STATUSES`.
    """
    reached = success >= q
    first = np.argmax(reached, axis=1)
    any_reached = reached.any(axis=1)
    result = np.full(success.shape[0], np.nan)
    codes = np.full(success.shape[0], REACH_STATUSES.index("not_reached"))
    codes[any_reached & (first == 0)] = REACH_STATUSES.index("left_censored")
    inner = any_reached & (first > 0)
    codes[inner] = REACH_STATUSES.index("reached")
    rows = np.flatnonzero(inner)
    right = first[rows]
    s_left, s_right = success[rows, right - 1], success[rows, right]
    b_left, b_right = budgets[right - 1], budgets[right]
    # s_left < q <= s_right here, so the slope is positive and the division is safe.
    result[rows] = b_left + (q - s_left) * (b_right - b_left) / (s_right - s_left)
    return result, codes


def reach_status(budgets: Sequence[float], success: Sequence[float], q: float) -> str:
    """Whether the interpolated curve crosses ``q`` inside the budgets: one of :data:`REACH_STATUSES`."""
    budgets, success = _curve(budgets, success, "reach_status")
    return REACH_STATUSES[int(_reach_rows(budgets, success[None, :], float(q))[1][0])]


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
        Strictly increasing, strictly positive budgets (any unit).
    success : array_like, shape (m,)
        Success at each budget (same units as ``q``); need not be monotone: the first crossing
        counts, as ``inf{B : S(B) ≥ q}`` demands.
    q : float
        Success level to reach.
    on_unreached : {"nan", "raise"}
        If the crossing is not inside the budgets — no point reaches ``q`` (right-censored), or the first
        point already does (left-censored) — return NaN with a :class:`BudgetNotReachedWarning` /
        :class:`BudgetCensoredWarning`, or raise ``ValueError``.

    Returns
    -------
    float
        ``B(q)`` in budget units; NaN when censored (see :func:`reach_status`).
    """
    check_choice(on_unreached, ("nan", "raise"), "on_unreached")
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    budgets, success = _curve(budgets, success, "budget_to_reach")
    values, codes = _reach_rows(budgets, success[None, :], float(q))
    status = REACH_STATUSES[int(codes[0])]
    if status == "not_reached":
        message = f"success never reaches q = {q} (maximum {success.max()} at budget {budgets[success.argmax()]})"
        category = BudgetNotReachedWarning
    elif status == "left_censored":
        message = (
            f"success {success[0]} already reaches q = {q} at the smallest budget {budgets[0]}: B(q) lies "
            f"somewhere at or below {budgets[0]} (left-censored) and is reported as NaN"
        )
        category = BudgetCensoredWarning
    else:
        return float(values[0])
    if on_unreached == "raise":
        raise ValueError(message)
    warnings.warn(message, category, stacklevel=2)
    return float("nan")


def _resampled_curve(
    tables: Sequence[pd.DataFrame],
    states: np.ndarray,
    state_weights: np.ndarray,
    cluster: str,
    seed_col: str | None,
    outcome: str,
    generator: np.random.Generator,
    name: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Point success per budget (mean over training seeds) and resampled success, shape (n_resamples, m).

    Starts are reweighted with the shared ``state_weights``; seeds are resampled within each table.
    """
    point, draws = [], []
    n_resamples = state_weights.shape[0]
    for position, table in enumerate(tables):
        table_name = f"{name}[{position}]"
        frame = table if seed_col is not None else table.assign(_one_seed=0)
        outer = seed_col if seed_col is not None else "_one_seed"
        _, _, successes, attempts = cell_sums(frame, outer, cluster, outcome, states, table_name)
        n_seeds = successes.shape[0]
        point.append(weighted_rates(successes, attempts, np.ones((1, n_seeds)), np.ones((1, states.size)),
                                    "seed_mean").rates[0])
        seed_weights = resample_counts(generator, n_seeds, n_resamples) if n_seeds > 1 else np.ones((n_resamples, 1))
        draws.append(weighted_rates(successes, attempts, seed_weights, state_weights, "seed_mean").rates)
    return np.asarray(point), np.column_stack(draws)


def _point_budget(budgets, success, q: float) -> tuple[float, str]:
    """B(q) with its warning, and its status."""
    budgets, success = _curve(budgets, success, "efficiency_ratio")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status = reach_status(budgets, success, q)
    return budget_to_reach(budgets, success, q), status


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
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = 0.95,
    rng: RngLike = None,
    seed_col: str | None = "training_seed",
) -> EfficiencyRatio:
    """``R_q = B_uniform(q) / B_targeted(q)``, with an optional bootstrap CI.

    Parameters
    ----------
    budgets_uniform, budgets_targeted : array_like
        Strictly increasing, strictly positive budgets of each curve.
    success_uniform, success_targeted : array_like or None
        Success at each budget (units of ``q``). ``None`` computes it from the outcome tables (mean over
        training seeds of each seed's success rate); when both are given they must agree to 1e-9.
    q : float
        Success level.
    outcomes_uniform, outcomes_targeted : sequence of pandas.DataFrame, optional
        One eval-outcome table per budget, all evaluated from the same starts. Given both, each resample
        draws one set of start weights used by every budget of both curves and redraws the training
        seeds within every table, then recomputes both curves and R_q.
    cluster : str
        Start column of the outcome tables (eval outcomes: ``start_id``).
    outcome : str
        Success column.
    n_resamples, confidence, rng
        Bootstrap settings.
    seed_col : str or None
        Training-seed column; None when each table holds one trained policy.

    Returns
    -------
    EfficiencyRatio
        ``ratio`` is NaN when either budget is censored (a warning names which).
    """
    have_tables = outcomes_uniform is not None or outcomes_targeted is not None
    if have_tables and (outcomes_uniform is None or outcomes_targeted is None):
        raise ValueError("give outcome tables for both curves (outcomes_uniform and outcomes_targeted) or neither")
    if not have_tables and (success_uniform is None or success_targeted is None):
        raise ValueError("success_uniform and success_targeted are required without outcome tables")
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    if not have_tables:
        b_uniform, status_uniform = _point_budget(budgets_uniform, success_uniform, q)
        b_targeted, status_targeted = _point_budget(budgets_targeted, success_targeted, q)
        return EfficiencyRatio(
            q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=b_uniform / b_targeted,
            status_uniform=status_uniform, status_targeted=status_targeted,
        )

    confidence = check_confidence(confidence)
    n_resamples = check_resamples(n_resamples)
    generator, seed = resolve_rng(rng)
    all_tables = {"uniform": list(outcomes_uniform), "targeted": list(outcomes_targeted)}
    for name, tables in all_tables.items():
        for position, table in enumerate(tables):
            require_columns(table, [cluster, outcome] + ([seed_col] if seed_col else []), f"outcomes_{name}[{position}]")
    states = np.sort(pd.unique(pd.concat([t[cluster] for tables in all_tables.values() for t in tables])))
    state_weights = resample_counts(generator, states.size, n_resamples)  # shared: same starts everywhere
    curves = {}
    for name, budgets, success in (
        ("uniform", budgets_uniform, success_uniform),
        ("targeted", budgets_targeted, success_targeted),
    ):
        tables = all_tables[name]
        budgets_array = check_budget_axis(budgets, f"budgets_{name}")
        if len(tables) != budgets_array.size:
            raise ValueError(
                f"outcomes_{name} has {len(tables)} tables for {budgets_array.size} budgets; need one per budget"
            )
        point, draws = _resampled_curve(
            tables, states, state_weights, cluster, seed_col, outcome, generator, f"outcomes_{name}"
        )
        if success is not None:
            given = np.asarray(success, dtype=float)
            mismatch = np.flatnonzero(np.abs(given - point) > 1e-9) if given.shape == point.shape else [0]
            if len(mismatch):
                raise ValueError(
                    f"success_{name} {given.tolist()} disagrees with the rates of outcomes_{name} "
                    f"{point.tolist()} (first at position {int(mismatch[0])})"
                )
        curves[name] = (budgets_array, point, draws)
    b_uniform, status_uniform = _point_budget(curves["uniform"][0], curves["uniform"][1], q)
    b_targeted, status_targeted = _point_budget(curves["targeted"][0], curves["targeted"][1], q)
    reach_u, codes_u = _reach_rows(curves["uniform"][0], curves["uniform"][2], float(q))
    reach_t, codes_t = _reach_rows(curves["targeted"][0], curves["targeted"][2], float(q))
    ratios = reach_u / reach_t
    not_reached = REACH_STATUSES.index("not_reached")
    censored = REACH_STATUSES.index("left_censored")
    unreached = float(np.mean((codes_u == not_reached) | (codes_t == not_reached)))
    censored_share = float(np.mean((codes_u == censored) | (codes_t == censored)))
    for share, what, category in (
        (unreached, "never reach", BudgetNotReachedWarning),
        (censored_share, "already reach at the first budget (left-censored)", BudgetCensoredWarning),
    ):
        if share > 0:
            warnings.warn(
                f"{share:.1%} of bootstrap resamples {what} q = {q}; the CI is conditional on a crossing "
                "inside the budgets",
                category,
                stacklevel=2,
            )
    lower, upper = percentile_bounds(ratios, confidence)
    unit = f"{cluster} (shared by all budgets)" + (f" x {seed_col} (within each budget)" if seed_col else "")
    return EfficiencyRatio(
        q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=b_uniform / b_targeted,
        lower=lower, upper=upper, confidence=confidence, n_resamples=n_resamples,
        unreached_fraction=unreached, seed=seed, censored_fraction=censored_share,
        status_uniform=status_uniform, status_targeted=status_targeted, unit=unit,
    )
