"""Tests for kintsugi_stats.agreement (teacher agreement)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.inter_rater import cohens_kappa

from kintsugi_stats import (
    Resampling,
    expert_recovery_totals,
    pairwise_teacher_agreement,
    per_state_expert_rates,
    teacher_agreement,
)


def correlated_teachers(n_states=256, seed=0):
    """Two experts' p̂ from 5 attempts each on shared states with correlated true rates."""
    rng = np.random.default_rng(seed)
    latent = rng.normal(size=n_states)
    p_true_a = stats.norm.cdf(latent)
    p_true_b = stats.norm.cdf(0.7 * latent + 0.7 * rng.normal(size=n_states))
    return rng.binomial(5, p_true_a) / 5, rng.binomial(5, p_true_b) / 5


def test_point_estimates_match_independent_references():
    p_a, p_b = correlated_teachers()
    result = teacher_agreement(p_a, p_b, tau=0.2, resampling=Resampling(n_resamples=500, rng=1))
    # Spearman with ties, reference scipy.stats.spearmanr.
    assert result.spearman == pytest.approx(stats.spearmanr(p_a, p_b).statistic, abs=1e-12)
    assert result.mad == pytest.approx(np.mean(np.abs(p_a - p_b)))
    above_a, above_b = p_a >= 0.2, p_b >= 0.2
    assert result.agreement == pytest.approx(np.mean(above_a == above_b))
    # Cohen's kappa reference: statsmodels.stats.inter_rater.cohens_kappa on the 2x2 table.
    table = pd.crosstab(above_a, above_b).to_numpy()
    assert result.kappa == pytest.approx(cohens_kappa(table).kappa, abs=1e-12)
    assert list(result.table["metric"]) == ["spearman", "agreement", "kappa", "mad"]
    assert (result.table["lower"] <= result.table["estimate"]).all()
    assert (result.table["estimate"] <= result.table["upper"]).all()


def test_kappa_on_a_hand_computed_two_by_two():
    # 10 states: both above 4, a-only 2, b-only 1, both below 3.
    # p_o = 7/10; p_a(above) = 6/10, p_b(above) = 5/10; p_e = 0.6*0.5 + 0.4*0.5 = 0.5;
    # kappa = (0.7 - 0.5) / (1 - 0.5) = 0.4 (hand computation).
    p_a = np.array([0.6] * 4 + [0.4] * 2 + [0.0] * 1 + [0.0] * 3)
    p_b = np.array([0.8] * 4 + [0.0] * 2 + [0.2] * 1 + [0.0] * 3)
    result = teacher_agreement(p_a, p_b, tau=0.2, resampling=Resampling(n_resamples=200, rng=0))
    assert result.agreement == pytest.approx(0.7)
    assert result.kappa == pytest.approx(0.4)
    # τ is inclusive: p̂ = 0.2 counts as "above" (paper: both ≥ τ or both < τ).
    assert result.mad == pytest.approx((4 * 0.2 + 2 * 0.4 + 0.2) / 10)


def test_bootstrap_ci_covers_and_tracks_the_sampling_sd():
    p_a, p_b = correlated_teachers(seed=4)
    result = teacher_agreement(p_a, p_b, resampling=Resampling(n_resamples=2_000, rng=5))
    table = result.table.set_index("metric")
    # Analytic SE of a mean of |d| over 256 iid states: sd(|d|)/sqrt(n); the percentile CI of a
    # mean is about ±1.96 SE (normal approximation).
    se_mad = np.std(np.abs(p_a - p_b), ddof=1) / np.sqrt(p_a.size)
    assert table.loc["mad", "upper"] - table.loc["mad", "lower"] == pytest.approx(2 * 1.96 * se_mad, rel=0.12)
    # Fisher-z approximation for Spearman's SE: sqrt(1.06/(n-3)) on the z scale (Fieller et al. 1957).
    z_half = 1.96 * np.sqrt(1.06 / (p_a.size - 3))
    approx = np.tanh(np.arctanh(result.spearman) + np.array([-z_half, z_half]))
    assert table.loc["spearman", "lower"] == pytest.approx(approx[0], abs=0.05)
    assert table.loc["spearman", "upper"] == pytest.approx(approx[1], abs=0.05)


def test_seeded_and_reproducible():
    p_a, p_b = correlated_teachers(seed=2)
    first = teacher_agreement(p_a, p_b, resampling=Resampling(n_resamples=300, rng=42))
    second = teacher_agreement(p_a, p_b, resampling=Resampling(n_resamples=300, rng=42))
    pd.testing.assert_frame_equal(first.table, second.table)
    assert first.seed == 42


@pytest.mark.parametrize(
    ("p_a", "p_b", "message"),
    [
        ([0.1, 1.2, 0.3], [0.1, 0.2, 0.3], "p_a"),
        ([0.1, 0.2, 0.3], [0.1, np.nan, 0.3], "p_b"),
        ([0.1, 0.2, 0.3], [0.1, 0.2], "shared state"),
        ([0.1], [0.2], "at least two"),
    ],
)
def test_bad_inputs_raise(p_a, p_b, message):
    with pytest.raises(ValueError, match=message):
        teacher_agreement(p_a, p_b, resampling=Resampling(n_resamples=10, rng=0))
    with pytest.raises(ValueError, match="tau"):
        teacher_agreement([0.1, 0.2], [0.3, 0.4], tau=2.0, resampling=Resampling(rng=0))


def audit_table(totals=(630, 701, 689), experts=("42", "1234", "2026"), n_states=256, attempts=5, seed=0):
    """Branch outcomes with fixed recovery totals per expert over 256 states x 5 attempts."""
    rng = np.random.default_rng(seed)
    frames = []
    for expert, total in zip(experts, totals):
        success = np.zeros(n_states * attempts, dtype=bool)
        success[rng.choice(success.size, total, replace=False)] = True
        frames.append(
            pd.DataFrame(
                {
                    "expert_id": expert,
                    "state_id": np.repeat([f"st{j:03d}" for j in range(n_states)], attempts),
                    "trial_index": np.tile(np.arange(attempts), n_states),
                    "success": success,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def test_audit_totals_reproduce_paper_percentages():
    totals = expert_recovery_totals(audit_table()).set_index("expert_id")
    # Paper Table (teacher acceptance): 630/1280 = 49.2 %, 701/1280 = 54.8 %, 689/1280 = 53.8 %.
    assert totals.loc["42", ["successes", "trials"]].tolist() == [630, 1280]
    assert round(100 * totals.loc["42", "rate"], 1) == 49.2
    assert round(100 * totals.loc["1234", "rate"], 1) == 54.8
    assert round(100 * totals.loc["2026", "rate"], 1) == 53.8


def test_pairwise_agreement_builds_all_pairs_on_shared_states():
    table = audit_table()
    table = table[~((table["expert_id"] == "2026") & (table["state_id"] == "st000"))]  # one state missing
    rates = per_state_expert_rates(table)
    assert rates.shape == (256, 3) and np.isnan(rates.loc["st000", "2026"])
    pairs = pairwise_teacher_agreement(table, resampling=Resampling(n_resamples=200, rng=7))
    assert set(map(tuple, pairs[["expert_a", "expert_b"]].drop_duplicates().to_numpy())) == {
        ("1234", "2026"), ("1234", "42"), ("2026", "42")
    }
    n_states = pairs.drop_duplicates(["expert_a", "expert_b"]).set_index(["expert_a", "expert_b"])["n_states"]
    assert n_states[("1234", "42")] == 256 and n_states[("1234", "2026")] == 255
    row = pairs[(pairs["expert_a"] == "1234") & (pairs["expert_b"] == "42") & (pairs["metric"] == "spearman")]
    expected = stats.spearmanr(rates["1234"], rates["42"]).statistic  # scipy reference
    assert row["estimate"].item() == pytest.approx(expected)
    assert (pairs["seed"] == 7).all()
    with pytest.raises(ValueError, match="at least two experts"):
        pairwise_teacher_agreement(table[table["expert_id"] == "42"], resampling=Resampling(rng=0))


def test_paper_reference_values_live_in_paper_module():
    from kintsugi_stats import paper

    # One source of truth: kintsugi_stats.paper (paper Sec. V-C, Table III).
    assert paper.TEACHER_AGREEMENT["spearman"].tolist() == [0.693, 0.210, 0.103]


def test_audit_totals_match_paper_module_counts():
    from kintsugi_stats.paper import TEACHER_AUDIT

    totals = expert_recovery_totals(audit_table()).set_index("expert_id")
    reference = TEACHER_AUDIT.set_index("teacher")
    for teacher in ("42", "1234", "2026"):
        assert totals.loc[teacher, "successes"] == reference.loc[teacher, "recoveries"]
        assert totals.loc[teacher, "trials"] == reference.loc[teacher, "attempts"]


def test_constant_rater_kappa_warns_and_is_noted():
    from kintsugi_stats.agreement import DegenerateAgreementWarning

    p_a = np.full(10, 0.9)  # expert a: every state above tau
    p_b = np.linspace(0.0, 0.9, 10)
    with pytest.warns(DegenerateAgreementWarning, match="0 by construction"):
        result = teacher_agreement(p_a, p_b, tau=0.2, resampling=Resampling(n_resamples=200, rng=0))
    # Chance agreement = rate_b when rater a is constant, so kappa = (rate_b − rate_b)/(1 − rate_b) = 0.
    assert result.kappa == pytest.approx(0.0)
    notes = result.table.set_index("metric")["note"]
    assert "0 by construction" in notes["kappa"] and "undefined" in notes["spearman"] and notes["mad"] == ""
    with pytest.warns(DegenerateAgreementWarning, match="both experts put every state on one side"):
        both = teacher_agreement(p_a, np.full(10, 0.5), tau=0.2, resampling=Resampling(n_resamples=200, rng=0))
    assert np.isnan(both.kappa)
    for tau in (0.0, 1.0, np.float64(1.2)):
        with pytest.raises(ValueError, match="tau must lie strictly between 0 and 1"):
            teacher_agreement(p_a, p_b, tau=tau, resampling=Resampling(rng=0))
