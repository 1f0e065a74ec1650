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

The primary CI of ``R_q`` (``lower``, ``upper``) treats the training seed as the unit of replication. When
every outcome table (each budget of both curves) holds the same training-seed labels — seed ``s`` trained
at every budget — and the same evaluation starts, each (seed, start) cell of every curve point gets its
rate, and the covariance of the mean curves is the unbiased crossed two-way estimate
``(MSP_seed + MSP_start − MSP_seed×start) / (n_seeds n_starts)`` — seed variance, start sampling and the
attempts' binomial noise, each counted once. Only the *excess* seed part, ``(MSP_seed − MSP_seed×start) /
(n_seeds n_starts)`` (projected onto the positive semi-definite matrices), is estimated on ``n_seeds − 1``
degrees of freedom; the rest, ``MSP_start / (n_seeds n_starts)`` — start sampling plus the seed × start and
binomial noise every seed's curve carries — is estimated on ``n_starts − 1`` and ``(n_seeds − 1)(n_starts − 1)``
df. So the mean curves are drawn around the point curves as the excess seed part times a multivariate t on
``n_seeds − 1`` df plus the rest as a normal (a t scaling of every component would stretch parts known on
~180 df by the 2-df quantile); when the seed-level spread is below what the seed × start noise implies, the
excess is 0 and the floor remains. R_q is recomputed on every draw and the interval is the draws'
percentile interval. A delta-method t interval on ``log R_q`` was tried first and failed: it linearizes on
the segment where the *estimated* curve crosses ``q``, and when the true crossing lies on the neighbouring
segment (q near a measured point) it fell short of its nominal coverage even at σ = 0; the draws carry that
kink into the interval.
Censoring: the interval needs no seed's own curve to cross ``q`` (single seeds are never inverted), and it
is computed also when the point R_q is censored; a drawn curve that does not cross ``q`` inside the budgets
counts as R_q = +inf (targeted reaching q before its first budget, or uniform never) or 0 (the reverse),
so a bound may be unbounded (``censored_draws`` gives their share). When seeds are not labelled across
budgets (no seed column, one seed, or label sets that differ between tables) a
:class:`SeedIntervalFallbackWarning` is raised and the primary interval falls back to the shared-start
bootstrap, labelled as such in ``method``.

The shared-start bootstrap is kept as a labelled secondary output (``bootstrap_lower``,
``bootstrap_upper``, ``bootstrap_unit``): it resamples the evaluation starts, shared by every budget and
both curves (one set of start weights per resample, applied everywhere), and the training seeds within
each (curve, budget). With 2–3 seeds per budget the seed resampling under-states seed variance (see
:func:`kintsugi_stats.bootstrap.hierarchical_bootstrap`).

Measured in ``data/coverage.parquet`` (:func:`kintsugi_stats.coverage.efficiency_ratio_coverage`: 90 shared
starts × 5 attempts, 3 seeds per budget, a logit-scale seed effect of SD σ = 0 / 0.25 / 0.5): the coverage of
the seed-aware interval over every replication, the share of its intervals that are unbounded (which cover
trivially), and the coverage of the bounded ones, counted apart; the coverage of the shared-start bootstrap; and
how often the point R_q was censored.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd

from kintsugi_stats.bootstrap import (
    cell_sums,
    check_percentile_resamples,
    percentile_bounds,
    resample_counts,
    weighted_rates,
)
from kintsugi_stats.resampling import Resampling, resolve_resampling
from kintsugi_stats.validation import (
    check_budget_axis,
    check_choice,
    require_columns,
)

__all__ = [
    "BudgetNotReachedWarning",
    "BudgetCensoredWarning",
    "SeedIntervalFallbackWarning",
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


class SeedIntervalFallbackWarning(UserWarning):
    """Training seeds are not labelled across budgets: the R_q interval falls back to the shared-start bootstrap."""


#: ``EfficiencyRatio.method`` of the seed-aware primary interval.
SEED_T_METHOD = ("draws of the mean curves: excess seed covariance on a t with n_seeds - 1 df, start and seed x start "
                 "parts normal; percentile")
#: ``EfficiencyRatio.method`` when the primary interval falls back to the bootstrap.
BOOTSTRAP_FALLBACK_METHOD = "shared-start bootstrap percentile (fallback: seeds not labelled across budgets)"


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
        Primary CI of ``R_q``, produced by ``method`` (NaN without outcome tables); also given when the
        point ``R_q`` is censored, and possibly 0 / +inf (unbounded) when draws are censored.
    confidence : float or None
    n_resamples : int
        Resamples of the secondary bootstrap; 0 without bootstrap.
    unreached_fraction : float
        Share of bootstrap resamples in which either curve never reached ``q``.
    censored_fraction : float
        Share of bootstrap resamples in which either curve reached ``q`` already at its first budget.
        Resamples of both kinds are left out, so the CI is conditional on a crossing inside the budgets.
    seed : int or None
    status_uniform, status_targeted : str
        One of :data:`REACH_STATUSES` for each point curve.
    unit : str
        Unit of replication of the primary interval (empty without outcome tables).
    method : str
        What produced ``lower`` / ``upper``: :data:`SEED_T_METHOD` or :data:`BOOTSTRAP_FALLBACK_METHOD`
        (empty without outcome tables).
    df : float
        Degrees of freedom of the primary t interval (``n_seeds − 1``); NaN for the bootstrap fallback.
    n_seeds : int
        Training seeds shared by every table (0 when seeds are not labelled across budgets).
    censored_draws : float
        Share of the seed-aware interval's draws whose R_q was censored (counted at the end it implies).
    bootstrap_lower, bootstrap_upper : float
        Secondary output: the shared-start bootstrap percentile CI (NaN without outcome tables).
    bootstrap_unit : str
        What the bootstrap resampled.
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
    method: str = ""
    df: float = float("nan")
    n_seeds: int = 0
    censored_draws: float = float("nan")
    bootstrap_lower: float = float("nan")
    bootstrap_upper: float = float("nan")
    bootstrap_unit: str = ""

    @property
    def estimable(self) -> bool:
        """Whether ``R_q`` counts as estimated: see :attr:`verdict`."""
        return self.verdict == "estimated"

    @property
    def verdict(self) -> str:
        """``"estimated"`` or ``"not estimable: <reason>"``.

        ``R_q`` is reported as a finding only when the point ratio is finite (both point curves cross ``q``
        inside the budgets) and the primary interval is bounded on both sides (``0 < lower`` and
        ``upper < inf``); a censored point or an interval reaching 0 or infinity says the budget grid does
        not pin the ratio down, whatever the point value.
        """
        if not np.isfinite(self.ratio):
            uniform, targeted = (status.replace("_", "-") for status in (self.status_uniform, self.status_targeted))
            return f"not estimable: point R_q censored (uniform {uniform}, targeted {targeted})"
        if np.isnan(self.lower) or np.isnan(self.upper):
            return "not estimable: no primary interval (no outcome tables)"
        if self.lower <= 0 or np.isinf(self.upper):
            return "not estimable: the primary 95 % interval is unbounded"
        return "estimated"

    @property
    def savings(self) -> float:
        """Fraction of the uniform budget the targeted selector saves, ``1 − 1/R_q``."""
        return 1.0 - self.budget_targeted / self.budget_uniform


def _check_scale(success: np.ndarray, q: float, name: str) -> None:
    """Raise when ``success`` and ``q`` are on different scales (percent against a fraction)."""
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    top = float(np.max(success))
    if top > 1.0 and q <= 1.0:
        raise ValueError(
            f"{name}: success values reach {top:g}, so they look like percent, while q = {q:g} looks like a "
            "fraction; put both on one scale (e.g. q = 34 for percent success, or success / 100)"
        )
    if top <= 1.0 and q > 1.0:
        raise ValueError(
            f"{name}: q = {q:g} looks like percent, while every success value lies in [0, 1] (a fraction); put both "
            f"on one scale (q = {q / 100:g})"
        )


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
    """Whether the interpolated curve crosses ``q`` inside the budgets: one of :data:`REACH_STATUSES`.

    Raises ``ValueError`` when ``success`` and ``q`` are on different scales (percent against a fraction).
    """
    budgets, success = _curve(budgets, success, "reach_status")
    _check_scale(success, float(q), "reach_status")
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

    Raises
    ------
    ValueError
        Bad budgets or success values, a non-finite ``q``, or ``success`` and ``q`` on different scales
        (success values above 1, i.e. percent, with ``q ≤ 1``, or success in [0, 1] with ``q > 1``).
    """
    check_choice(on_unreached, ("nan", "raise"), "on_unreached")
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    budgets, success = _curve(budgets, success, "budget_to_reach")
    _check_scale(success, float(q), "budget_to_reach")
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


def _seed_start_cells(
    table: pd.DataFrame, seed_col: str, cluster: str, outcome: str, states: np.ndarray, name: str
) -> np.ndarray:
    """Linearized (seed, start) cell values whose start mean is each seed's success rate, shape (s, k).

    A seed's rate is ``r_s = Σ_j x_sj / N_s`` (all its attempts); its linearization in the start totals is
    ``y_sj = r_s + k (x_sj − r_s n_sj) / N_s`` (``k`` starts), so ``mean_j y_sj = r_s`` exactly and a start
    the seed never saw contributes ``r_s``. With equal attempts per start ``y_sj`` is the cell's rate.
    """
    _, _, successes, attempts = cell_sums(table, seed_col, cluster, outcome, states, name)
    totals = attempts.sum(axis=1, keepdims=True)
    rates = successes.sum(axis=1, keepdims=True) / totals
    return rates + states.size * (successes - rates * attempts) / totals


def _psd(matrix: np.ndarray) -> np.ndarray:
    """Projection of a symmetric matrix onto the positive semi-definite ones (negative eigenvalues to 0)."""
    values, vectors = np.linalg.eigh((matrix + matrix.T) / 2.0)
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


def _crossed_covariance(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of the grand means of seeds x starts tables (crossed effects), split by degrees of freedom.

    ``cells`` has shape (p, s, k): p curve points, s seeds, k starts. With the mean-square-and-product
    matrices of a two-way layout without replication, ``E[MSP_seed] = Σ_e + k Σ_seed``,
    ``E[MSP_start] = Σ_e + s Σ_start`` and ``E[MSP_int] = Σ_e``, so the covariance of the grand means,
    ``Σ_seed / s + Σ_start / k + Σ_e / (s k)``, is estimated without bias by
    ``(MSP_seed + MSP_start − MSP_int) / (s k)``. Returned as two parts (p, p):

    * the excess seed part ``(MSP_seed − MSP_int) / (s k)``, an estimate of ``Σ_seed / s`` on ``s − 1`` df,
      projected onto the positive semi-definite matrices (0 where the seed-level spread is below the
      seed × start noise: the floor);
    * the rest, ``MSP_start / (s k)`` = ``Σ_start / k + Σ_e / (s k)`` in expectation, estimated on
      ``k − 1`` and ``(s − 1)(k − 1)`` df.

    With one start the seed × start noise cannot be told from the seed variance: all of
    ``MSP_seed / (s k)`` is the seed part and the rest is 0.
    """
    n_points, n_seeds, n_starts = cells.shape
    grand = cells.mean(axis=(1, 2))
    seed_means, start_means = cells.mean(axis=2), cells.mean(axis=1)  # (p, s), (p, k)
    seed_centred = seed_means - grand[:, None]
    msp_seed = n_starts * seed_centred @ seed_centred.T / (n_seeds - 1)
    if n_starts == 1:
        return msp_seed / n_seeds, np.zeros((n_points, n_points))
    centred = start_means - grand[:, None]
    msp_start = n_seeds * centred @ centred.T / (n_starts - 1)
    residual = (cells - seed_means[:, :, None] - start_means[:, None, :] + grand[:, None, None]).reshape(n_points, -1)
    msp_int = residual @ residual.T / ((n_seeds - 1) * (n_starts - 1))
    scale = n_seeds * n_starts
    return _psd((msp_seed - msp_int) / scale), msp_start / scale


def _shared_seed_labels(
    all_tables: dict[str, list[pd.DataFrame]], seed_col: str | None
) -> tuple[np.ndarray | None, str]:
    """The training-seed labels shared by every table, or None and the reason the seed-aware CI cannot run."""
    if seed_col is None:
        return None, "seed_col=None: the tables carry no training-seed labels"
    labels = {}
    for name, tables in all_tables.items():
        for position, table in enumerate(tables):
            labels[f"outcomes_{name}[{position}]"] = tuple(np.sort(pd.unique(table[seed_col])).tolist())
    first_name, first = next(iter(labels.items()))
    for table_name, values in labels.items():
        if values != first:
            return None, (
                f"column {seed_col!r} holds seeds {list(values)} in {table_name} but {list(first)} in "
                f"{first_name}: seeds are not labelled across budgets"
            )
    if len(first) < 2:
        return None, f"column {seed_col!r} holds one training seed ({list(first)}); no seed variance to estimate"
    return np.asarray(first), ""


def _seed_t_interval(
    curves: dict, all_tables: dict, states: np.ndarray, seed_col: str, cluster: str, outcome: str,
    q: float, confidence: float, n_draws: int, generator: np.random.Generator,
) -> tuple[float, float, float, float]:
    """Seed-aware CI of R_q: excess seed part on a multivariate t (``n_seeds − 1`` df), the rest normal.

    Every draw is ``X̄ + f E^½ ξ + C^½ η`` with ξ, η standard normal and ``f = sqrt((s − 1) / χ²_{s−1})``
    (:func:`_crossed_covariance` gives the excess seed part ``E`` and the rest ``C``): the part estimated
    from s seeds carries the t on ``s − 1`` df, the parts estimated on many df keep their normal quantile.
    R_q is recomputed on each drawn pair of curves, which carries the kinks of the interpolation (the crossing moving to another
    segment) into the interval. A drawn curve that does not cross ``q`` inside the budgets puts R_q beyond
    every finite value on the side it implies (targeted reaching ``q`` before its first budget or uniform
    never reaching it: ``+inf``; the reverse: 0), so a bound can be infinite / 0 (unbounded).

    Returns ``lower, upper, censored share of the draws, df``.
    """
    names = ("uniform", "targeted")
    cells = np.stack([
        _seed_start_cells(table, seed_col, cluster, outcome, states, f"outcomes_{name}[{position}]")
        for name in names for position, table in enumerate(all_tables[name])
    ])
    seed_part, rest = _crossed_covariance(cells)
    n_seeds = cells.shape[1]
    df = n_seeds - 1
    point = np.concatenate([curves[name][1] for name in names])
    scale = np.sqrt(df / generator.chisquare(df, n_draws))[:, None]

    def noise(covariance: np.ndarray) -> np.ndarray:
        values, vectors = np.linalg.eigh(covariance)
        return (generator.standard_normal((n_draws, point.size)) * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T

    draws = point[None, :] + scale * noise(seed_part) + noise(rest)
    m_uniform = curves["uniform"][1].size
    reach_u, codes_u = _reach_rows(curves["uniform"][0], draws[:, :m_uniform], q)
    reach_t, codes_t = _reach_rows(curves["targeted"][0], draws[:, m_uniform:], q)
    ratios = reach_u / reach_t
    left, never = REACH_STATUSES.index("left_censored"), REACH_STATUSES.index("not_reached")
    high = (codes_t == left) | (codes_u == never)
    low = (codes_u == left) | (codes_t == never)
    ratios = np.where(high & ~low, np.inf, np.where(low & ~high, 0.0, ratios))
    both = high & low  # each curve censored towards the other side: R_q undetermined, counted at both ends
    ordered = np.sort(np.concatenate([ratios[~both], np.zeros(both.sum()), np.full(both.sum(), np.inf)]))
    tail = (1.0 - confidence) / 2.0
    n = ordered.size
    lower = float(ordered[int(np.floor(tail * (n - 1)))])
    upper = float(ordered[int(np.ceil((1.0 - tail) * (n - 1)))])
    return lower, upper, float(np.mean(high | low)), float(df)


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
    resampling: Resampling | None = None,
    seed_col: str | None = "training_seed",
) -> EfficiencyRatio:
    """``R_q = B_uniform(q) / B_targeted(q)``, with a seed-aware CI and a secondary bootstrap CI.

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
        One eval-outcome table per budget, all evaluated from the same starts. Given both: the primary CI
        is the seed-aware t interval (module docstring) when every table holds the same
        training-seed labels, else the bootstrap with a :class:`SeedIntervalFallbackWarning`; the
        secondary bootstrap draws one set of start weights per resample, used by every budget of both
        curves, and redraws the training seeds within every table, then recomputes both curves and R_q.
    cluster : str
        Start column of the outcome tables (eval outcomes: ``start_id``).
    outcome : str
        Success column.
    resampling : Resampling, optional
        Default ``Resampling()``. ``n_resamples`` and ``rng``: resamples of the secondary bootstrap, and
        draws of the seed-aware interval (taken from ``rng`` after the bootstrap's, so the bootstrap is the
        same with or without them); ``confidence``: level of both intervals. Percentile intervals only
        (``method="bca"`` is refused). Unused without outcome tables.
    seed_col : str or None
        Training-seed column; None when each table holds one trained policy (the primary interval then
        falls back to the bootstrap, with a warning).

    Returns
    -------
    EfficiencyRatio
        ``ratio`` is NaN when either budget is censored (a warning names which); ``method``, ``unit`` and
        ``df`` say what produced ``lower`` / ``upper``.

    Warns
    -----
    SeedIntervalFallbackWarning
        Seeds are not labelled across budgets, so the primary interval is the bootstrap, which does not
        hold its level once seeds vary (see the module docstring).

    Raises
    ------
    ValueError
        Tables for one curve only, missing success values, bad budgets, a non-finite ``q``, ``q`` and the
        success values on different scales (percent against a fraction: e.g. q = 52.2 with rates in [0, 1]),
        too few resamples for the bootstrap, ``resampling.method="bca"``.
    """
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "efficiency_ratio")
    have_tables = outcomes_uniform is not None or outcomes_targeted is not None
    if have_tables and (outcomes_uniform is None or outcomes_targeted is None):
        raise ValueError("give outcome tables for both curves (outcomes_uniform and outcomes_targeted) or neither")
    if not have_tables and (success_uniform is None or success_targeted is None):
        raise ValueError("success_uniform and success_targeted are required without outcome tables")
    if not np.isfinite(q):
        raise ValueError(f"q must be finite, got {q!r}")
    for name, success in (("success_uniform", success_uniform), ("success_targeted", success_targeted)):
        if success is not None:
            values = np.asarray(success, dtype=float)
            if values.size and np.isfinite(values).all():
                _check_scale(values, float(q), f"efficiency_ratio ({name})")
    if have_tables and q > 1.0:
        raise ValueError(f"efficiency_ratio: q = {q:g} looks like percent, while the outcome tables give success "
                         f"rates in [0, 1]; pass q as a fraction (q = {q / 100:g})")
    if not have_tables:
        b_uniform, status_uniform = _point_budget(budgets_uniform, success_uniform, q)
        b_targeted, status_targeted = _point_budget(budgets_targeted, success_targeted, q)
        return EfficiencyRatio(
            q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=b_uniform / b_targeted,
            status_uniform=status_uniform, status_targeted=status_targeted,
        )

    confidence = resampling.confidence
    n_resamples = check_percentile_resamples(resampling.n_resamples, confidence, "resampling.n_resamples")
    generator, seed = resampling.generator_and_seed()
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
                f"{share:.1%} of bootstrap resamples {what} q = {q}; the bootstrap CI is conditional on a crossing "
                "inside the budgets",
                category,
                stacklevel=2,
            )
    boot_lower, boot_upper = percentile_bounds(ratios, confidence)
    boot_unit = f"{cluster} (shared by all budgets)" + (f" x {seed_col} (within each budget)" if seed_col else "")
    seeds, reason = _shared_seed_labels(all_tables, seed_col)
    ratio = b_uniform / b_targeted
    draws_censored, df = float("nan"), float("nan")
    if seeds is None:
        warnings.warn(
            f"{reason}; the primary R_q interval falls back to the shared-start bootstrap, which under-states "
            "seed-to-seed variance",
            SeedIntervalFallbackWarning,
            stacklevel=2,
        )
        lower, upper, method, unit = boot_lower, boot_upper, BOOTSTRAP_FALLBACK_METHOD, boot_unit
    else:
        unit = f"{seed_col} (labels shared by every budget and both curves) x {cluster} (shared)"
        df = float(seeds.size - 1)
        lower, upper, draws_censored, df = _seed_t_interval(
            curves, all_tables, states, seed_col, cluster, outcome, float(q), confidence, n_resamples, generator,
        )
        method = SEED_T_METHOD
    return EfficiencyRatio(
        q=float(q), budget_uniform=b_uniform, budget_targeted=b_targeted, ratio=ratio,
        lower=lower, upper=upper, confidence=confidence, n_resamples=n_resamples,
        unreached_fraction=unreached, seed=seed, censored_fraction=censored_share,
        status_uniform=status_uniform, status_targeted=status_targeted, unit=unit, method=method, df=df,
        n_seeds=0 if seeds is None else int(seeds.size), censored_draws=draws_censored, bootstrap_lower=boot_lower,
        bootstrap_upper=boot_upper, bootstrap_unit=boot_unit,
    )
