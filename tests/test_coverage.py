"""Tests for kintsugi_stats.coverage: the simulations behind data/coverage.parquet, run reduced."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats.coverage import (
    COVERAGE_COLUMNS,
    _population_mean_logit_normal,
    _verdict,
    efficiency_ratio_coverage,
    ladder_estimand_coverage,
    mc_standard_error,
    paired_label_error_rates,
    precision_floor_error_rates,
    resampling_unit_coverage,
    wilson_ladder_coverage,
)
from kintsugi_stats.tables import validate_table


def test_mc_standard_error_is_the_binomial_sd_of_a_proportion():
    # scipy.stats.binom(n, r).std() / n is the SD of a simulated proportion (closed form sqrt(r(1 − r)/n)).
    assert mc_standard_error(0.05, 400) == pytest.approx(stats.binom(400, 0.05).std() / 400)
    assert _verdict("false_rejection_rate", 0.07, 0.05, 0.011) == "holds"  # 0.07 <= 0.05 + 0.022
    assert _verdict("false_rejection_rate", 0.08, 0.05, 0.011) == "fails"
    assert _verdict("coverage", 0.93, 0.95, 0.011) == "holds" and _verdict("coverage", 0.92, 0.95, 0.011) == "fails"
    assert _verdict("power", 0.6, np.nan, 0.02) == ""


def test_logit_normal_mean_against_scipy_integration():
    from scipy import integrate
    from scipy.special import expit

    reference = integrate.quad(lambda z: expit(-0.5 + 1.2 * z) * stats.norm.pdf(z), -12, 12)[0]
    assert _population_mean_logit_normal(-0.5, 1.2) == pytest.approx(reference, abs=1e-10)


def test_ladder_estimands_bias_and_first_stage_coverage():
    table = ladder_estimand_coverage(n_replicates=30, n_resamples=200, seed=3)
    validate_table(table, "coverage")
    rows = table.set_index(["method", "metric"])
    truth = 0.25  # mean of Beta(1, 3)
    for estimand, sign in (("pooled", -1), ("state_mean", +1)):
        row = rows.loc[(f"percentile, estimand={estimand}", "mean_estimate")]
        # Adaptive stopping biases both (pooled down, stopped state mean up), far beyond 4 MC SE.
        assert sign * (row["rate"] - truth) > 4 * row["mc_se"], estimand
    first = rows.loc[("percentile, estimand=first_stage", "mean_estimate")]
    assert abs(first["rate"] - truth) < 4 * first["mc_se"]  # the first stage is unbiased
    assert rows.loc[("percentile, estimand=first_stage", "coverage"), "rate"] >= 0.8
    assert rows.loc[("percentile, estimand=pooled", "coverage"), "rate"] < 0.6
    # The Rao–Blackwellised first stage (the default on ladder tables, so the primary row): unbiased too, and
    # narrower than the first stage on the same replicates (it uses the later trials as well).
    rb = rows.loc[("percentile, estimand=rao_blackwell", "mean_estimate")]
    assert abs(rb["rate"] - truth) < 4 * rb["mc_se"] and rb["role"] == "primary"
    assert rows.loc[("percentile, estimand=rao_blackwell", "coverage"), "rate"] >= 0.8
    width = {e: rows.loc[(f"percentile, estimand={e}", "mean_width"), "rate"] for e in ("rao_blackwell", "first_stage")}
    assert width["rao_blackwell"] < 0.97 * width["first_stage"]
    assert np.isnan(rows.loc[("percentile, estimand=rao_blackwell", "mean_width"), "nominal"])


def test_resampling_the_episode_beats_resampling_checkpoints_on_clustered_data():
    table = resampling_unit_coverage(n_replicates=40, n_audit_states=128, n_resamples=300, seed=4)
    validate_table(table, "coverage")
    rate = table.set_index(["check", "setting"])["rate"]
    campaign = "recoverability rate over a campaign: unit of resampling"
    assert rate[(campaign, "unit=source_episode_id")] - rate[(campaign, "unit=state_id")] > 0.3
    assert rate[(campaign, "unit=continuation")] < 0.6
    audit = "teacher-audit recovery rate: unit of resampling"
    assert rate[(audit, "unit=state_id")] > rate[(audit, "unit=attempt")]


def test_wilson_ladder_rows_are_seeded_and_follow_the_schema():
    first = wilson_ladder_coverage(p_values=(0.2,), n_replicates=300, seed=5)
    again = wilson_ladder_coverage(p_values=(0.2,), n_replicates=300, seed=5)
    other = wilson_ladder_coverage(p_values=(0.2,), n_replicates=300, seed=6)
    pd.testing.assert_frame_equal(first, again)
    assert not first["rate"].equals(other["rate"])
    assert list(first.columns) == list(COVERAGE_COLUMNS) and (first["seed"] == 5).all()
    validate_table(first, "coverage")


def test_bench_script_rejects_a_bad_scale(capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    try:
        import bench_coverage
    finally:
        sys.path.pop(0)
    assert bench_coverage.main(["--scale", "0"]) == 2
    assert "--scale must be > 0" in capsys.readouterr().err


def test_paired_by_label_t_holds_its_level_and_has_power():
    table = paired_label_error_rates(sigma_seeds=(0.05, 0.10), n_replicates=40, seed=7)
    validate_table(table, "coverage")
    rows = table.set_index(["method", "setting", "metric"])
    for sigma in ("0.05", "0.10"):
        setting = f"sigma_seed={sigma}, rho=0.5, seed pairs=3"
        null = rows.loc[("paired_t", f"{setting}, difference=0", "false_rejection_rate")]
        assert null["role"] == "primary" and null["n_replicates"] == 40
        assert null["rate"] <= 0.05 + 2 * mc_standard_error(0.05, 40)  # level: alpha + 2 MC SE at the nominal rate
        assert rows.loc[("paired_t", f"{setting}, difference=0", "coverage"), "rate"] == pytest.approx(1 - null["rate"])
        assert rows.loc[("paired_t", f"{setting}, difference=0.15", "power"), "rate"] > 0.1
    # sigma_seed 0.05: the differences' SD is ~0.06, so a paired t with 2 df finds 0.15 about half the time
    assert rows.loc[("paired_t", "sigma_seed=0.05, rho=0.5, seed pairs=3, difference=0.15", "power"), "rate"] > 0.3


def test_pair_correlation_zero_draws_the_independent_seed_tables():
    from kintsugi_stats.coverage import simulate_eval_outcomes

    plain = simulate_eval_outcomes(np.random.default_rng(3), 0.1, 0.05)
    explicit = simulate_eval_outcomes(np.random.default_rng(3), 0.1, 0.05, pair_correlation=0.0)
    pd.testing.assert_frame_equal(plain, explicit)
    with pytest.raises(ValueError, match="pair_correlation must lie in"):
        simulate_eval_outcomes(np.random.default_rng(3), 0.1, 0.05, pair_correlation=1.0)


def _true_rq_by_quadrature(budgets, median_u, median_t, q, total_sd):
    # Independent truth: scipy quad of E[expit(logit m + total_sd Z)] per budget, then the first crossing
    # of q on the straight lines between budgets (paper Eq. 4), written out here.
    from scipy import integrate
    from scipy.special import expit, logit

    def curve(medians):
        return [integrate.quad(lambda z: expit(logit(m) + total_sd * z) * stats.norm.pdf(z), -12, 12)[0]  # noqa: B023
                for m in medians]

    def reach(values):
        for i in range(1, len(budgets)):
            if values[i - 1] < q <= values[i]:
                return budgets[i - 1] + (q - values[i - 1]) * (budgets[i] - budgets[i - 1]) / (values[i] - values[i - 1])
        raise AssertionError("no crossing")

    return reach(curve(median_u)) / reach(curve(median_t))


def test_rq_bootstrap_coverage_rows_truth_and_censoring():
    budgets, median_u, median_t = (0.25, 0.5, 1.0, 1.5), (0.12, 0.22, 0.31, 0.42), (0.18, 0.32, 0.40, 0.46)
    table = efficiency_ratio_coverage(sigma_seeds=(0.0,), n_replicates=40, n_resamples=300, seed=8)
    validate_table(table, "coverage")
    rows = table[table["role"] == "secondary"].set_index("metric")
    truth = _true_rq_by_quadrature(budgets, median_u, median_t, 0.34, 0.5)
    assert f"true R_q={truth:.3f}" in rows.loc["coverage", "setting"]
    # Without seed variation the interval (starts shared, seeds within budget) covers at least its level.
    assert rows.loc["coverage", "rate"] >= 0.95 - 2 * mc_standard_error(0.95, 40)
    assert rows.loc["censored_share", "rate"] <= 0.1 and rows.loc["censored_share", "verdict"] == ""
    assert np.isnan(rows.loc["censored_share", "nominal"]) and rows.loc["coverage", "n_replicates"] == 40
    # q just above the targeted curve's first point (0.18 median, 0.19 in the population mean): the
    # targeted B(q) is left-censored in a large share of replications, and the table says so.
    near = efficiency_ratio_coverage(sigma_seeds=(0.25,), q=0.2, n_replicates=30, n_resamples=200, seed=9)
    share = near.set_index("metric").loc["censored_share", "rate"]
    assert 0.1 < share < 0.95, share


def test_rq_seed_aware_interval_holds_its_level_where_the_bootstrap_fails():
    # Logit seed SD 0.5 with 3 seeds per budget: the shared-start bootstrap covered 86 % in the full table;
    # the seed-aware t interval must hold 95 % - 2 MC SE on every replication (censored points included).
    from kintsugi_stats.efficiency import SEED_T_METHOD

    table = efficiency_ratio_coverage(sigma_seeds=(0.5,), n_replicates=60, n_resamples=300, seed=10)
    validate_table(table, "coverage")
    primary = table[table["role"] == "primary"].set_index("metric")
    assert len(primary) == 3 and (primary["method"] == SEED_T_METHOD).all()
    row = primary.loc["coverage"]
    assert row["n_replicates"] == 60
    # An unbounded interval covers trivially: counted apart, and the bounded ones' coverage on its own.
    unbounded, bounded = primary.loc["unbounded_share"], primary.loc["coverage_bounded"]
    assert bounded["n_replicates"] == round(60 * (1 - unbounded["rate"]))
    assert np.isnan(unbounded["nominal"]) and unbounded["verdict"] == ""
    assert row["rate"] >= 0.95 - 2 * mc_standard_error(0.95, 60)
    assert row["setting"] == table[table["role"] == "secondary"]["setting"].iloc[0]  # same replications


def test_precision_floor_rows_hold_the_level_for_claims_about_states_in_general():
    # Variant x state SD 0.20 on 90 states: the frozen-set intervals answer for the frozen starts, so about
    # states in general they claim a difference too often; the population SE (variant x state term added)
    # brings the rate back to the level.
    table = precision_floor_error_rates(settings=((0.0, 0.20),), n_replicates=80, seed=12)
    validate_table(table, "coverage")
    rows = table.set_index(["method", "metric"])
    population = rows.loc[("welch_t, population SE (floored + variant x state)", "false_rejection_rate")]
    frozen = rows.loc[("welch_t", "false_rejection_rate")]
    assert population["rate"] <= 0.05 + 2 * mc_standard_error(0.05, 80)
    assert frozen["rate"] > population["rate"]
    assert rows.loc[("welch_t, floored SE (binomial + seed x state)", "power"), "rate"] > 0.5
