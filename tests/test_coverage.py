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
    ladder_estimand_coverage,
    mc_standard_error,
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
