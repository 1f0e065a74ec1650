"""Tests for kintsugi_stats.efficiency (budget to reach q, R_q)."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import BudgetNotReachedWarning, budget_to_reach, efficiency_ratio
from kintsugi_stats.efficiency import _reach_rows

# Curves built so linear interpolation reproduces the paper's Table (data efficiency):
# demonstrations q = 34 %: uniform 1.333, targeted 0.925; frames q = 37 %: uniform 1.333, targeted 0.884.
BUDGETS = [0.25, 0.5, 0.85, 1.0, 1.333, 1.667]
DEMOS_UNIFORM = [0.20, 0.25, 0.29, 0.31, 0.34, 0.36]
DEMOS_TARGETED = [0.22, 0.27, 0.31, 0.37, 0.39, 0.40]  # 0.85 + 0.15 * (0.03 / 0.06) = 0.925
FRAMES_UNIFORM = [0.22, 0.27, 0.32, 0.34, 0.37, 0.38]
FRAMES_TARGETED = [0.25, 0.30, 0.353, 0.428, 0.44, 0.45]  # 0.85 + 0.15 * (0.017 / 0.075) = 0.884


def test_paper_r_q_arithmetic():
    demos = efficiency_ratio(BUDGETS, DEMOS_UNIFORM, BUDGETS, DEMOS_TARGETED, q=0.34)
    assert demos.budget_uniform == pytest.approx(1.333)
    assert demos.budget_targeted == pytest.approx(0.925)
    assert round(demos.ratio, 2) == 1.44  # paper: 1.333 / 0.925 = 1.44
    assert round(100 * demos.savings, 1) == 30.6  # paper Sec. V-E: "30.6 % fewer demonstrations"
    frames = efficiency_ratio(BUDGETS, FRAMES_UNIFORM, BUDGETS, FRAMES_TARGETED, q=0.37)
    assert frames.budget_targeted == pytest.approx(0.884)
    assert round(frames.ratio, 2) == 1.51  # paper: 1.333 / 0.884 = 1.51
    assert round(100 * frames.savings, 1) == 33.7  # paper: "33.7 % fewer synchronized frame records"
    assert np.isnan(demos.lower) and demos.n_resamples == 0


def test_budget_to_reach_interpolation_cases():
    budgets = [1.0, 2.0, 4.0]
    assert budget_to_reach(budgets, [0.1, 0.3, 0.5], 0.2) == pytest.approx(1.5)  # midpoint, by hand
    assert budget_to_reach(budgets, [0.1, 0.3, 0.5], 0.3) == pytest.approx(2.0)  # reached exactly at a point
    assert budget_to_reach(budgets, [0.4, 0.3, 0.5], 0.35) == pytest.approx(1.0)  # first point already ≥ q
    # Non-monotone curve: the infimum is the first crossing, 1 + (0.3-0.1)/(0.5-0.1) = 1.5.
    assert budget_to_reach(budgets, [0.1, 0.5, 0.2], 0.3) == pytest.approx(1.5)
    # Flat segment at the level: inf is the left end of the plateau.
    assert budget_to_reach(budgets, [0.1, 0.3, 0.3], 0.3) == pytest.approx(2.0)


def test_unreached_level_warns_or_raises():
    with pytest.warns(BudgetNotReachedWarning, match="never reaches q = 0.9"):
        assert np.isnan(budget_to_reach([1, 2], [0.1, 0.2], 0.9))
    with pytest.raises(ValueError, match="never reaches q = 0.9"):
        budget_to_reach([1, 2], [0.1, 0.2], 0.9, on_unreached="raise")


@pytest.mark.parametrize(
    ("budgets", "success", "message"),
    [
        ([1, 3, 2], [0.1, 0.2, 0.3], r"strictly increasing; budgets\[1\] = 3.0"),
        ([1, 1, 2], [0.1, 0.2, 0.3], "strictly increasing"),
        ([1, 2], [0.1, 0.2, 0.3], "equal length"),
        ([1, 2, np.nan], [0.1, 0.2, 0.3], "budgets has non-finite"),
        ([1, 2, 3], [0.1, np.inf, 0.3], "success has non-finite"),
    ],
)
def test_invalid_curves_raise(budgets, success, message):
    with pytest.raises(ValueError, match=message):
        budget_to_reach(budgets, success, 0.2)


def test_vectorized_rows_equal_scalar_loop():
    rng = np.random.default_rng(0)
    budgets = np.array([0.5, 1.0, 1.5, 2.0])
    curves = rng.uniform(0, 0.6, size=(300, 4))
    vector = _reach_rows(budgets, curves, 0.35)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BudgetNotReachedWarning)
        scalar = np.array([budget_to_reach(budgets, row, 0.35) for row in curves])
    np.testing.assert_array_equal(np.isnan(vector), np.isnan(scalar))
    np.testing.assert_allclose(vector[~np.isnan(vector)], scalar[~np.isnan(scalar)])


def outcome_tables(rates, n_states=80, attempts=5, seed=0):
    """One eval table per budget with per-state success counts giving exactly the given rate."""
    rng = np.random.default_rng(seed)
    tables = []
    for rate in rates:
        total = int(round(rate * n_states * attempts))
        success = np.zeros(n_states * attempts, dtype=bool)
        success[rng.choice(success.size, total, replace=False)] = True
        tables.append(pd.DataFrame({"start_id": np.repeat(np.arange(n_states), attempts), "success": success}))
    return tables


def test_bootstrap_ci_from_per_budget_tables():
    budgets = [0.5, 1.0, 1.5, 2.0]
    uniform_rates = [0.20, 0.25, 0.30, 0.40]
    targeted_rates = [0.25, 0.35, 0.40, 0.45]
    tables_u = outcome_tables(uniform_rates, seed=1)
    tables_t = outcome_tables(targeted_rates, seed=2)
    result = efficiency_ratio(budgets, uniform_rates, budgets, targeted_rates, q=0.30,
                              outcomes_uniform=tables_u, outcomes_targeted=tables_t, n_resamples=1_000, rng=3)
    # Point: B_u = 1.5, B_t = 0.5 + 0.5 * (0.05/0.10) = 0.75, R = 2 (hand interpolation).
    assert result.ratio == pytest.approx(2.0)
    assert result.lower < result.ratio < result.upper
    assert result.n_resamples == 1_000 and result.seed == 3 and 0 <= result.unreached_fraction < 0.05
    again = efficiency_ratio(budgets, None, budgets, None, q=0.30, outcomes_uniform=tables_u,
                             outcomes_targeted=tables_t, n_resamples=1_000, rng=3)
    assert (again.lower, again.upper) == (result.lower, result.upper)  # seeded; success taken from tables


def test_identical_arms_give_ratio_ci_around_one():
    budgets = [1.0, 2.0, 3.0]
    tables = outcome_tables([0.2, 0.4, 0.6], seed=4)
    result = efficiency_ratio(budgets, None, budgets, None, q=0.4, outcomes_uniform=tables,
                              outcomes_targeted=outcome_tables([0.2, 0.4, 0.6], seed=5), n_resamples=1_000, rng=6)
    assert result.ratio == pytest.approx(1.0)
    assert result.lower < 1.0 < result.upper


def test_table_errors():
    budgets = [1.0, 2.0]
    tables = outcome_tables([0.2, 0.4])
    with pytest.raises(ValueError, match="one per budget"):
        efficiency_ratio(budgets, None, budgets, None, 0.3, outcomes_uniform=tables[:1], outcomes_targeted=tables, rng=0)
    with pytest.raises(ValueError, match="disagrees"):
        efficiency_ratio(budgets, [20, 40], budgets, None, 0.3, outcomes_uniform=tables, outcomes_targeted=tables, rng=0)
    with pytest.raises(ValueError, match="both curves"):
        efficiency_ratio(budgets, [0.2, 0.4], budgets, [0.2, 0.4], 0.3, outcomes_uniform=tables)
    with pytest.raises(KeyError, match="start_id"):
        efficiency_ratio(budgets, None, budgets, None, 0.3, outcomes_uniform=[t.rename(columns={"start_id": "s"}) for t in tables],
                         outcomes_targeted=tables, rng=0)
