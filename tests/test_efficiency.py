"""Tests for kintsugi_stats.efficiency (budget to reach q, R_q)."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import (
    BudgetCensoredWarning,
    BudgetNotReachedWarning,
    Resampling,
    budget_to_reach,
    efficiency_ratio,
)
from kintsugi_stats.efficiency import (
    BOOTSTRAP_FALLBACK_METHOD,
    SEED_T_METHOD,
    SeedIntervalFallbackWarning,
    _crossed_covariance,
    _reach_rows,
    reach_status,
)
from kintsugi_stats.paper import EFFICIENCY_RQ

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
    paper = EFFICIENCY_RQ.set_index("axis")
    assert round(demos.ratio, 2) == paper.loc["demonstrations", "r_q"]  # paper: 1.333 / 0.925 = 1.44
    assert round(100 * demos.savings, 1) == 30.6  # paper Sec. V-E: "30.6 % fewer demonstrations"
    frames = efficiency_ratio(BUDGETS, FRAMES_UNIFORM, BUDGETS, FRAMES_TARGETED, q=0.37)
    assert frames.budget_targeted == pytest.approx(0.884)
    assert round(frames.ratio, 2) == paper.loc["frames", "r_q"]  # paper: 1.333 / 0.884 = 1.51
    assert round(100 * frames.savings, 1) == 33.7  # paper: "33.7 % fewer synchronized frame records"
    assert np.isnan(demos.lower) and demos.n_resamples == 0


def test_budget_to_reach_interpolation_cases():
    budgets = [1.0, 2.0, 4.0]
    assert budget_to_reach(budgets, [0.1, 0.3, 0.5], 0.2) == pytest.approx(1.5)  # midpoint, by hand
    assert budget_to_reach(budgets, [0.1, 0.3, 0.5], 0.3) == pytest.approx(2.0)  # reached exactly at a point
    # Non-monotone curve: the infimum is the first crossing, 1 + (0.3-0.1)/(0.5-0.1) = 1.5.
    assert budget_to_reach(budgets, [0.1, 0.5, 0.2], 0.3) == pytest.approx(1.5)
    # Flat segment at the level: inf is the left end of the plateau.
    assert budget_to_reach(budgets, [0.1, 0.3, 0.3], 0.3) == pytest.approx(2.0)


def test_left_censored_level_is_reported_as_censored_not_as_a_budget():
    # The first point already reaches q: B(q) lies somewhere at or below budgets[0], so it is unknown.
    with pytest.warns(BudgetCensoredWarning, match="left-censored"):
        assert np.isnan(budget_to_reach([1.0, 2.0, 4.0], [0.4, 0.3, 0.5], 0.35))
    with pytest.raises(ValueError, match="left-censored"):
        budget_to_reach([1.0, 2.0, 4.0], [0.4, 0.3, 0.5], 0.35, on_unreached="raise")
    assert reach_status([1.0, 2.0], [0.4, 0.5], 0.35) == "left_censored"
    assert reach_status([1.0, 2.0], [0.1, 0.5], 0.35) == "reached"
    assert reach_status([1.0, 2.0], [0.1, 0.2], 0.35) == "not_reached"
    with pytest.warns(BudgetCensoredWarning):
        result = efficiency_ratio([1.0, 2.0], [0.4, 0.5], [1.0, 2.0], [0.1, 0.5], q=0.35)
    assert result.status_uniform == "left_censored" and result.status_targeted == "reached"
    assert np.isnan(result.ratio)


def test_zero_or_negative_budget_raises_instead_of_dividing_by_zero():
    with pytest.raises(ValueError, match=r"must be finite and > 0; .*budgets\[0\] = 0.0"):
        efficiency_ratio([0.0, 1.0], [0.1, 0.5], [0.0, 1.0], [0.3, 0.5], q=0.3)
    with pytest.raises(ValueError, match="must be finite and > 0"):
        budget_to_reach([-1.0, 1.0], [0.1, 0.5], 0.3)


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
        ([1, 2, np.nan], [0.1, 0.2, 0.3], r"budgets must be finite and > 0; .*budgets\[2\] = nan"),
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
    vector, _ = _reach_rows(budgets, curves, 0.35)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        scalar = np.array([budget_to_reach(budgets, row, 0.35) for row in curves])
    np.testing.assert_array_equal(np.isnan(vector), np.isnan(scalar))
    np.testing.assert_allclose(vector[~np.isnan(vector)], scalar[~np.isnan(scalar)])


def outcome_tables(rates, n_states=80, attempts=5, seed=0, n_seeds=2):
    """One eval table per budget; every training seed's successes give exactly the given rate."""
    rng = np.random.default_rng(seed)
    tables = []
    for rate in rates:
        frames = []
        for training_seed in range(n_seeds):
            total = int(round(rate * n_states * attempts))
            success = np.zeros(n_states * attempts, dtype=bool)
            success[rng.choice(success.size, total, replace=False)] = True
            frames.append(pd.DataFrame({"training_seed": training_seed,
                                        "start_id": np.repeat(np.arange(n_states), attempts), "success": success}))
        tables.append(pd.concat(frames, ignore_index=True))
    return tables


def test_bootstrap_ci_from_per_budget_tables():
    budgets = [0.5, 1.0, 1.5, 2.0]
    uniform_rates = [0.20, 0.25, 0.30, 0.40]
    targeted_rates = [0.25, 0.35, 0.40, 0.45]
    tables_u = outcome_tables(uniform_rates, seed=1)
    tables_t = outcome_tables(targeted_rates, seed=2)
    result = efficiency_ratio(budgets, uniform_rates, budgets, targeted_rates, q=0.30,
                              outcomes_uniform=tables_u, outcomes_targeted=tables_t,
                              resampling=Resampling(n_resamples=1_000, rng=3))
    # Point: B_u = 1.5, B_t = 0.5 + 0.5 * (0.05/0.10) = 0.75, R = 2 (hand interpolation).
    assert result.ratio == pytest.approx(2.0)
    assert result.lower < result.ratio < result.upper
    assert result.n_resamples == 1_000 and result.seed == 3 and 0 <= result.unreached_fraction < 0.05
    again = efficiency_ratio(budgets, None, budgets, None, q=0.30, outcomes_uniform=tables_u,
                             outcomes_targeted=tables_t, resampling=Resampling(n_resamples=1_000, rng=3))
    assert (again.lower, again.upper) == (result.lower, result.upper)  # seeded; success taken from tables


def test_identical_arms_give_ratio_ci_around_one():
    budgets = [1.0, 2.0, 3.0]
    tables = outcome_tables([0.2, 0.4, 0.6], seed=4)
    result = efficiency_ratio(budgets, None, budgets, None, q=0.4, outcomes_uniform=tables,
                              outcomes_targeted=outcome_tables([0.2, 0.4, 0.6], seed=5),
                              resampling=Resampling(n_resamples=1_000, rng=6))
    assert result.ratio == pytest.approx(1.0)
    assert result.lower < 1.0 < result.upper


def test_table_errors():
    budgets = [1.0, 2.0]
    tables = outcome_tables([0.2, 0.4])
    with pytest.raises(ValueError, match="one per budget"):
        efficiency_ratio(budgets, None, budgets, None, 0.3, outcomes_uniform=tables[:1], outcomes_targeted=tables,
                         resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match="disagrees"):
        efficiency_ratio(budgets, [0.25, 0.45], budgets, None, 0.3, outcomes_uniform=tables, outcomes_targeted=tables,
                         resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match="look like percent"):
        efficiency_ratio(budgets, [20, 40], budgets, None, 0.3, outcomes_uniform=tables, outcomes_targeted=tables,
                         resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match=r"q = 34 looks like percent.*q = 0.34"):
        efficiency_ratio(budgets, None, budgets, None, 34, outcomes_uniform=tables, outcomes_targeted=tables,
                         resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match="too few"):
        efficiency_ratio(budgets, None, budgets, None, 0.3, outcomes_uniform=tables, outcomes_targeted=tables,
                         resampling=Resampling(n_resamples=3, rng=0))
    with pytest.raises(ValueError, match="both curves"):
        efficiency_ratio(budgets, [0.2, 0.4], budgets, [0.2, 0.4], 0.3, outcomes_uniform=tables)
    with pytest.raises(KeyError, match="start_id"):
        efficiency_ratio(budgets, None, budgets, None, 0.3, outcomes_uniform=[t.rename(columns={"start_id": "s"}) for t in tables],
                         outcomes_targeted=tables, resampling=Resampling(rng=0))


def test_bootstrap_shares_starts_across_budgets_and_curves():
    # The same tables (one seed each) for both curves: with one set of start weights per resample, shared by
    # every budget and both curves, the two resampled curves are identical, so every resample gives R_q = 1
    # exactly. Resampling starts independently per budget and curve would spread it around 1.
    budgets = [1.0, 2.0, 3.0]
    tables = outcome_tables([0.2, 0.4, 0.6], seed=4, n_seeds=1)
    with pytest.warns(SeedIntervalFallbackWarning, match="one training seed"):
        result = efficiency_ratio(budgets, None, budgets, None, q=0.3, outcomes_uniform=tables,
                                  outcomes_targeted=tables, resampling=Resampling(n_resamples=500, rng=1))
    assert result.ratio == pytest.approx(1.0)
    assert result.bootstrap_lower == pytest.approx(1.0) and result.bootstrap_upper == pytest.approx(1.0)
    assert "shared by all budgets" in result.bootstrap_unit


def test_bootstrap_resamples_training_seeds():
    # Every start has the same outcome pattern within a seed, seeds differ: state resampling cannot move
    # the curves, so all the CI width comes from resampling seeds; without a seed column it collapses.
    def tables(rates_per_seed):
        out = []
        for rates in rates_per_seed:
            out.append(pd.DataFrame([{"training_seed": s, "start_id": j, "attempt_index": a, "success": a < 10 * r}
                                     for s, r in enumerate(rates) for j in range(20) for a in range(10)]))
        return out

    budgets = [1.0, 2.0, 3.0]
    uniform = tables([(0.1, 0.3), (0.3, 0.5), (0.5, 0.7)])
    targeted = tables([(0.2, 0.4), (0.4, 0.6), (0.6, 0.8)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with_seeds = efficiency_ratio(budgets, None, budgets, None, q=0.45, outcomes_uniform=uniform,
                                      outcomes_targeted=targeted, resampling=Resampling(n_resamples=2_000, rng=2))
        pooled = efficiency_ratio(budgets, None, budgets, None, q=0.45, outcomes_uniform=uniform,
                                  outcomes_targeted=targeted,
                                  resampling=Resampling(n_resamples=2_000, rng=2), seed_col=None)
    # Point: S_u = 0.2/0.4/0.6 -> B_u = 2.25; S_t = 0.3/0.5/0.7 -> B_t = 1.75 (hand interpolation).
    assert with_seeds.ratio == pytest.approx(2.25 / 1.75)
    assert with_seeds.bootstrap_upper - with_seeds.bootstrap_lower > 0.1
    assert pooled.bootstrap_upper - pooled.bootstrap_lower == pytest.approx(0.0)
    assert "training_seed" in with_seeds.bootstrap_unit
    assert pooled.method == BOOTSTRAP_FALLBACK_METHOD and (pooled.lower, pooled.upper) == (pooled.bootstrap_lower,
                                                                                          pooled.bootstrap_upper)


def constant_start_tables(rates_per_seed, n_starts=12, attempts=10):
    """One table per budget; seed s succeeds in round(10 r) of the 10 attempts at *every* start."""
    return [pd.DataFrame([{"training_seed": s, "start_id": j, "attempt_index": a, "success": a < round(attempts * r)}
                          for s, r in enumerate(rates) for j in range(n_starts) for a in range(attempts)])
            for rates in rates_per_seed]


def test_seed_aware_interval_against_t_quantiles():
    # Hand-made 3-seed design: the uniform curve 0.2/0.4/0.6 for every seed (B_u(0.3) = 1.5); the targeted
    # curve 0.2 / r_s / 0.8 with r_s = 0.5, 0.6, 0.7 at budget 2, identical at every start, so the only
    # variance is seed-to-seed at that one point: no start part, and the seed mean 0.6 has se 0.1 / sqrt(3).
    # R_q = 1.5 / (1 + 0.1 / (s - 0.2)) is increasing in s (for s < 0.3 the crossing moves to [2, 3] and
    # B_t >= 2, still monotone), so the percentile bounds of the t draws are R_q at
    # s = 0.6 + se * t_{2, 0.025 / 0.975}; the quantiles are scipy.stats.t.ppf with df = n_seeds - 1 = 2.
    from scipy import stats

    budgets = [1.0, 2.0, 3.0]
    uniform = constant_start_tables([(0.2,) * 3, (0.4,) * 3, (0.6,) * 3])
    targeted = constant_start_tables([(0.2,) * 3, (0.5, 0.6, 0.7), (0.8,) * 3])
    result = efficiency_ratio(budgets, None, budgets, None, q=0.3, outcomes_uniform=uniform,
                              outcomes_targeted=targeted, resampling=Resampling(n_resamples=200_000, rng=5))
    se = np.std([0.5, 0.6, 0.7], ddof=1) / np.sqrt(3)

    def ratio_at(s):
        return 1.5 / (1.0 + 0.1 / (s - 0.2))

    assert result.ratio == pytest.approx(ratio_at(0.6))  # 1.5 / 1.25 = 1.2
    assert result.lower == pytest.approx(ratio_at(0.6 + se * stats.t.ppf(0.025, 2)), rel=0.02)
    assert result.upper == pytest.approx(ratio_at(0.6 + se * stats.t.ppf(0.975, 2)), rel=0.02)
    assert result.method == SEED_T_METHOD and result.df == 2 and result.n_seeds == 3
    assert "training_seed" in result.unit and result.censored_draws < 0.02
    # The bootstrap (secondary) resamples 3 seeds: its interval is much narrower than the t interval.
    assert result.bootstrap_upper - result.bootstrap_lower < 0.6 * (result.upper - result.lower)


def test_crossed_covariance_against_statsmodels_two_way_anova():
    # Independent mean squares: statsmodels' OLS two-way ANOVA without replication (seed + start, no
    # interaction term, so its residual mean square is MS_seed x start).
    import statsmodels.api as sm
    import statsmodels.formula.api as smf

    rng = np.random.default_rng(3)
    n_seeds, n_starts = 4, 9
    cells = rng.normal(size=(n_seeds, 1)) + rng.normal(size=(1, n_starts)) + rng.normal(size=(n_seeds, n_starts))
    frame = pd.DataFrame({"y": cells.ravel(), "seed": np.repeat(np.arange(n_seeds), n_starts).astype(str),
                          "start": np.tile(np.arange(n_starts), n_seeds).astype(str)})
    anova = sm.stats.anova_lm(smf.ols("y ~ C(seed) + C(start)", data=frame).fit())
    ms = anova["sum_sq"] / anova["df"]
    seed_part, rest = _crossed_covariance(cells[None])
    n = n_seeds * n_starts
    # Only the excess seed mean square carries the t on n_seeds - 1 df; the rest is MS_start / n.
    assert seed_part[0, 0] == pytest.approx(max(ms["C(seed)"] - ms["Residual"], 0.0) / n)
    assert rest[0, 0] == pytest.approx(ms["C(start)"] / n)
    # Their sum is the unbiased crossed estimate of the grand mean's variance whenever the excess is positive.
    assert ms["C(seed)"] > ms["Residual"]
    assert seed_part[0, 0] + rest[0, 0] == pytest.approx((ms["C(seed)"] + ms["C(start)"] - ms["Residual"]) / n)


def test_seed_labels_that_differ_between_budgets_fall_back_with_a_warning():
    budgets = [1.0, 2.0, 3.0]
    uniform = constant_start_tables([(0.2, 0.3), (0.4, 0.5), (0.6, 0.7)])
    targeted = constant_start_tables([(0.3, 0.4), (0.5, 0.6), (0.7, 0.8)])
    targeted[1] = targeted[1].assign(training_seed=targeted[1]["training_seed"] + 10)  # seeds 10, 11 at budget 2
    with pytest.warns(SeedIntervalFallbackWarning, match=r"seeds \[10, 11\] in outcomes_targeted\[1\]"):
        result = efficiency_ratio(budgets, None, budgets, None, q=0.45, outcomes_uniform=uniform,
                                  outcomes_targeted=targeted, resampling=Resampling(n_resamples=500, rng=2))
    assert result.method == BOOTSTRAP_FALLBACK_METHOD and np.isnan(result.df) and result.n_seeds == 0
    assert (result.lower, result.upper) == (result.bootstrap_lower, result.bootstrap_upper)
    with pytest.warns(SeedIntervalFallbackWarning, match="seed_col=None"):
        efficiency_ratio(budgets, None, budgets, None, q=0.45, outcomes_uniform=uniform, outcomes_targeted=targeted,
                         resampling=Resampling(n_resamples=100, rng=2), seed_col=None)


def test_seed_aware_interval_is_given_when_the_point_is_censored():
    # Targeted seed mean already 0.5 >= q at its first budget (left-censored point), one seed below q: the
    # point R_q is NaN but the draws still bound it from below, with an unbounded upper end.
    budgets = [1.0, 2.0, 3.0]
    uniform = constant_start_tables([(0.2, 0.2, 0.2), (0.4, 0.4, 0.4), (0.6, 0.6, 0.6)])
    targeted = constant_start_tables([(0.3, 0.6, 0.6), (0.6, 0.7, 0.7), (0.8, 0.8, 0.8)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        result = efficiency_ratio(budgets, None, budgets, None, q=0.45, outcomes_uniform=uniform,
                                  outcomes_targeted=targeted, resampling=Resampling(n_resamples=2_000, rng=4))
    assert result.status_targeted == "left_censored" and np.isnan(result.ratio)
    assert np.isfinite(result.lower) and result.upper == np.inf and result.censored_draws > 0.5


def test_success_in_percent_against_q_as_a_fraction_is_named():
    # The audit's cases: percent success with q as a fraction returned NaN with a "left-censored" warning;
    # q = 52.2 against fractions returned NaN.
    with pytest.raises(ValueError, match=r"success values reach 60, so they look like percent, while q = 0.3"):
        budget_to_reach([1.0, 2.0, 3.0], [20.0, 40.0, 60.0], 0.3)
    with pytest.raises(ValueError, match=r"q = 52.2 looks like percent.*\(q = 0.522\)"):
        efficiency_ratio([1.0, 2.0], [0.4, 0.6], [1.0, 2.0], [0.5, 0.7], q=52.2)
    with pytest.raises(ValueError, match="look like percent"):
        reach_status([1.0, 2.0], [30.0, 50.0], 0.4)
    # One scale throughout is fine, in percent as in fractions (same budget, by hand: 1.5).
    assert budget_to_reach([1.0, 2.0, 3.0], [20.0, 40.0, 60.0], 30.0) == pytest.approx(1.5)
    assert budget_to_reach([1.0, 2.0, 3.0], [0.2, 0.4, 0.6], 0.3) == pytest.approx(1.5)


def test_start_and_binomial_parts_keep_the_normal_quantile():
    # Every seed is identical (no seed variance at all) and the targeted point at budget 2 varies across
    # starts: r_j = 0.5 or 0.7 alternately, identical for every seed. The excess seed part is 0, so the
    # interval comes from the start part alone, MS_start / (s k) = var_j(r_j) / k, with the *normal* quantile
    # (it is estimated on k - 1 = 39 df); the t on n_seeds - 1 = 2 df would be 2.2 times wider.
    from scipy import stats

    budgets, n_starts = [1.0, 2.0, 3.0], 40

    def tables(rates_per_budget):
        return [pd.DataFrame([{"training_seed": s, "start_id": j, "attempt_index": a,
                               "success": a < round(10 * rates[j % len(rates)])}
                              for s in range(3) for j in range(n_starts) for a in range(10)])
                for rates in rates_per_budget]

    uniform = tables([(0.2,), (0.4,), (0.6,)])
    targeted = tables([(0.2,), (0.5, 0.7), (0.8,)])
    result = efficiency_ratio(budgets, None, budgets, None, q=0.3, outcomes_uniform=uniform,
                              outcomes_targeted=targeted, resampling=Resampling(n_resamples=200_000, rng=5))
    se = np.sqrt(np.var([0.5, 0.7] * (n_starts // 2), ddof=1) / n_starts)

    def ratio_at(s):  # as in test_seed_aware_interval_against_t_quantiles
        return 1.5 / (1.0 + 0.1 / (s - 0.2))

    assert result.ratio == pytest.approx(ratio_at(0.6))
    assert result.lower == pytest.approx(ratio_at(0.6 + se * stats.norm.ppf(0.025)), rel=0.01)
    assert result.upper == pytest.approx(ratio_at(0.6 + se * stats.norm.ppf(0.975)), rel=0.01)
    assert result.upper < ratio_at(0.6 + se * stats.t.ppf(0.975, 2)) - 0.01  # not the t_2 bound


def test_verdict_reports_r_q_only_when_point_and_interval_are_bounded():
    # Three cases built by hand on the constant-start design above.
    budgets = [1.0, 2.0, 3.0]
    # (a) The t-interval design of test_seed_aware_interval_against_t_quantiles: every seed's targeted
    #     curve crosses 0.3 inside [1, 2], so the draws stay bounded -> estimated.
    bounded = efficiency_ratio(budgets, None, budgets, None, q=0.3,
                               outcomes_uniform=constant_start_tables([(0.2,) * 3, (0.4,) * 3, (0.6,) * 3]),
                               outcomes_targeted=constant_start_tables([(0.2,) * 3, (0.5, 0.6, 0.7), (0.8,) * 3]),
                               resampling=Resampling(n_resamples=2_000, rng=5))
    assert 0 < bounded.lower < bounded.ratio < bounded.upper < np.inf
    assert bounded.verdict == "estimated" and bounded.estimable
    # (b) A left-censored point (test_seed_aware_interval_is_given_when_the_point_is_censored's design).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        censored = efficiency_ratio(
            budgets, None, budgets, None, q=0.45,
            outcomes_uniform=constant_start_tables([(0.2, 0.2, 0.2), (0.4, 0.4, 0.4), (0.6, 0.6, 0.6)]),
            outcomes_targeted=constant_start_tables([(0.3, 0.6, 0.6), (0.6, 0.7, 0.7), (0.8, 0.8, 0.8)]),
            resampling=Resampling(n_resamples=2_000, rng=4))
    assert censored.verdict == "not estimable: point R_q censored (uniform reached, targeted left-censored)"
    assert not censored.estimable
    # (c) A finite point whose seeds disagree so much that some draws never reach q: the upper bound is
    #     infinite. Targeted seeds at budget 3 are 0.1 / 0.5 / 0.9 (mean 0.5 >= q = 0.45; a draw below 0.45
    #     with the budget-2 point at 0.3 never crosses), so the point is finite and the interval unbounded.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        wide = efficiency_ratio(
            budgets, None, budgets, None, q=0.45,
            outcomes_uniform=constant_start_tables([(0.2,) * 3, (0.4,) * 3, (0.6,) * 3]),
            outcomes_targeted=constant_start_tables([(0.3,) * 3, (0.3,) * 3, (0.1, 0.5, 0.9)]),
            resampling=Resampling(n_resamples=2_000, rng=6))
    assert np.isfinite(wide.ratio) and (wide.lower == 0 or np.isinf(wide.upper))
    assert wide.verdict == "not estimable: the primary 95 % interval is unbounded"
    # Each end of the interval on its own, on results built directly (a finite point R_q = 1.2).
    from kintsugi_stats.efficiency import EfficiencyRatio

    for lower, upper in ((0.0, 2.0), (0.8, np.inf), (0.0, np.inf)):
        result = EfficiencyRatio(q=0.5, budget_uniform=1.2, budget_targeted=1.0, ratio=1.2, lower=lower, upper=upper)
        assert result.verdict == "not estimable: the primary 95 % interval is unbounded", (lower, upper)
    assert EfficiencyRatio(q=0.5, budget_uniform=1.2, budget_targeted=1.0, ratio=1.2, lower=0.8,
                           upper=2.0).estimable
    # Without outcome tables there is no interval to judge.
    assert efficiency_ratio(budgets, [0.2, 0.4, 0.6], budgets, [0.2, 0.6, 0.8], q=0.3).verdict == (
        "not estimable: no primary interval (no outcome tables)")
