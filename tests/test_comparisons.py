"""Tests for kintsugi_stats.comparisons (per-seed rates, paired differences, non-inferiority)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from kintsugi_stats import non_inferiority, paired_difference, per_seed_rates


def eval_table(effects=None, n_seeds=3, n_states=40, attempts=5, seed=0, protocol="A"):
    """Eval outcomes of variants on shared starts; effect = shift of success probability."""
    effects = effects or {"V2": 0.0, "V3": 0.08}
    rng = np.random.default_rng(seed)
    state_p = rng.uniform(0.05, 0.75, n_states)
    rows = []
    for variant, effect in effects.items():
        for training_seed in range(n_seeds):
            offset = rng.normal(0, 0.03)
            for j, p in enumerate(state_p):
                for attempt in range(attempts):
                    rows.append(
                        {
                            "protocol": protocol, "track": "recovery", "variant": variant, "matching": "difficulty",
                            "training_seed": training_seed, "start_id": f"s{j:02d}", "attempt_index": attempt,
                            "eval_seed": 10_000 * j + attempt,
                            "success": bool(rng.random() < np.clip(p + effect + offset, 0, 1)),
                        }
                    )
    return pd.DataFrame(rows)


def test_per_seed_rates_against_hand_computation():
    table = eval_table()
    result = per_seed_rates(table)
    per_seed = result.per_seed.set_index(["variant", "training_seed"])
    manual = table.groupby(["variant", "training_seed"])["success"].mean()
    np.testing.assert_allclose(per_seed["rate"].to_numpy(), manual.to_numpy())
    assert (per_seed["attempts"] == 200).all()
    summary = result.summary.set_index("variant")
    for variant in ("V2", "V3"):
        rates = manual.loc[variant].to_numpy()
        assert summary.loc[variant, "mean_rate"] == pytest.approx(rates.mean())
        assert summary.loc[variant, "sd_between_seeds"] == pytest.approx(np.std(rates, ddof=1))
        assert summary.loc[variant, "se_mean"] == pytest.approx(np.std(rates, ddof=1) / np.sqrt(3))
        assert summary.loc[variant, "n_seeds"] == 3
    assert {"protocol", "track", "matching"} <= set(result.summary.columns)


def test_per_seed_rates_keeps_protocols_apart():
    table = pd.concat([eval_table(protocol="A", n_states=5), eval_table(protocol="G", n_states=5, seed=3)])
    assert len(per_seed_rates(table).summary) == 4  # 2 protocols x 2 variants


def test_gee_independence_matches_hand_sandwich():
    table = eval_table(seed=1)
    result = paired_difference(table, "V2", "V3", cov_struct="independence", n_resamples=500, rng=1)
    a, b = table[table.variant == "V2"], table[table.variant == "V3"]
    p_a, p_b = a.success.mean(), b.success.mean()
    # Independence GEE with an arm indicator: estimate = difference of pooled means; robust SE =
    # cluster sandwich  sqrt(sum_i (U_b,i − U_a,i)^2), U_v,i = sum_{rows of start i}(y − p_v)/n_v.
    u_a = (a.success - p_a).groupby(a.start_id).sum() / len(a)
    u_b = (b.success - p_b).groupby(b.start_id).sum() / len(b)
    hand_se = np.sqrt(((u_b - u_a) ** 2).sum())
    assert result.gee_difference == pytest.approx(p_b - p_a, abs=1e-9)
    assert result.gee_se == pytest.approx(hand_se, rel=1e-6)
    assert result.gee_lower == pytest.approx(p_b - p_a - norm.ppf(0.975) * hand_se, rel=1e-6)
    # Balanced design: seed-mean and pooled point estimates coincide with the raw difference.
    assert result.difference == pytest.approx(p_b - p_a)
    assert result.difference_pp == pytest.approx(100 * (p_b - p_a))


def test_gee_exchangeable_is_close_to_independence():
    table = eval_table(seed=2)
    exch = paired_difference(table, "V2", "V3", n_resamples=200, rng=2)
    indep = paired_difference(table, "V2", "V3", cov_struct="independence", n_resamples=200, rng=2)
    assert exch.cov_struct == "exchangeable"
    assert exch.gee_difference == pytest.approx(indep.gee_difference, abs=0.01)
    assert exch.gee_se == pytest.approx(indep.gee_se, rel=0.2)


def test_hierarchical_ci_widens_with_seed_spread_and_covers_truth():
    # Large between-seed spread for V3 inflates the bootstrap CI; the GEE (start clusters only)
    # does not see it.
    table = eval_table(seed=3)
    noisy = table.copy()
    v3 = noisy.variant == "V3"
    rng = np.random.default_rng(0)
    for training_seed, shift in zip(range(3), (-0.25, 0.0, 0.25)):
        rows = v3 & (noisy.training_seed == training_seed)
        noisy.loc[rows, "success"] = rng.random(rows.sum()) < np.clip(0.4 + shift, 0, 1)
    calm = paired_difference(table, "V2", "V3", n_resamples=4_000, rng=5)
    wild = paired_difference(noisy, "V2", "V3", n_resamples=4_000, rng=5)
    assert (wild.upper - wild.lower) > 1.5 * (calm.upper - calm.lower)
    assert calm.lower < calm.difference < calm.upper
    frame = calm.to_frame()
    assert frame["method"].tolist() == ["hierarchical_bootstrap", "gee"]
    assert frame.loc[0, "difference_pp"] == pytest.approx(100 * calm.difference)


def test_hierarchical_ci_matches_loop_reference():
    table = eval_table(n_seeds=3, n_states=15, attempts=2, seed=6)
    result = paired_difference(table, "V2", "V3", n_resamples=10_000, rng=6)
    rng = np.random.default_rng(60)
    states = np.unique(table.start_id)
    cell = {k: g.success.to_numpy(float) for k, g in table.groupby(["variant", "training_seed", "start_id"])}
    draws = []
    for _ in range(3_000):  # plain loop: shared states, seeds drawn separately per variant
        drawn_states = rng.choice(states, states.size)
        rates = {}
        for variant in ("V2", "V3"):
            seeds = rng.choice(3, 3)
            rates[variant] = np.mean([np.concatenate([cell[(variant, s, j)] for j in drawn_states]).mean() for s in seeds])
        draws.append(rates["V3"] - rates["V2"])
    assert result.lower == pytest.approx(np.quantile(draws, 0.025), abs=0.02)
    assert result.upper == pytest.approx(np.quantile(draws, 0.975), abs=0.02)


def test_pairing_drops_unshared_keys():
    table = eval_table(n_states=10, seed=7)
    extra = table[(table.variant == "V3") & (table.start_id == "s00")].assign(start_id="only_v3")
    reduced = table[~((table.variant == "V2") & (table.attempt_index == 4))]
    result = paired_difference(pd.concat([reduced, extra]), "V2", "V3", pair_on=("start_id", "attempt_index"), n_resamples=100, rng=0)
    assert result.n_states == 10
    assert result.n_rows_a == result.n_rows_b == 3 * 10 * 4
    assert result.n_rows_dropped == len(extra) + 3 * 10  # V3 attempt 4 rows lose their partner


def test_non_inferiority_gee_and_bootstrap():
    table = eval_table(effects={"V0": 0.0, "V3": -0.01}, seed=8, n_states=60)
    gee = non_inferiority(table, "V0", "V3", margin=0.05, method="gee", n_resamples=200, rng=1)
    reference = paired_difference(table, "V0", "V3", n_resamples=200, rng=1)
    # One-sided 95 % bound: d − z_{0.95} se, z_{0.95} = 1.6449 (normal quantile).
    assert gee.lower_bound == pytest.approx(reference.gee_difference - 1.6448536 * reference.gee_se, rel=1e-6)
    assert gee.non_inferior == (gee.lower_bound > -0.05)
    assert gee.p_value == pytest.approx(norm.sf((reference.gee_difference + 0.05) / reference.gee_se))
    boot = non_inferiority(table, "V0", "V3", margin=0.05, n_resamples=4_000, rng=2)
    assert boot.lower_bound == pytest.approx(np.quantile(paired_difference(table, "V0", "V3", n_resamples=4_000, rng=2).draws, 0.05))
    assert boot.lower_bound_pp == pytest.approx(100 * boot.lower_bound)
    # Same draws (same seed): the decision flips exactly where the margin passes −lower_bound.
    assert boot.lower_bound < 0  # true difference −1 pp, 60 states: the bound lies below zero
    wide = non_inferiority(table, "V0", "V3", margin=-boot.lower_bound + 0.005, n_resamples=4_000, rng=2)
    tight = non_inferiority(table, "V0", "V3", margin=-boot.lower_bound - 0.005, n_resamples=4_000, rng=2)
    assert wide.non_inferior and not tight.non_inferior


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda t: paired_difference(t, "V2", "V9", rng=0), ValueError, "V9"),
        (lambda t: paired_difference(t, "V2", "V2", rng=0), ValueError, "must differ"),
        (lambda t: paired_difference(t.drop(columns="start_id"), "V2", "V3", rng=0), KeyError, "start_id"),
        (lambda t: paired_difference(t, "V2", "V3", pair_on=("attempt_index",), rng=0), ValueError, "start_id"),
        (lambda t: non_inferiority(t, "V2", "V3", margin=5, rng=0), ValueError, "0.05"),
        (lambda t: non_inferiority(t, "V2", "V3", margin=0.05, method="z", rng=0), ValueError, "method"),
        (lambda t: per_seed_rates(t.assign(success=np.where(t.index == 2, np.nan, 1.0))), ValueError, "success"),
    ],
)
def test_bad_input_raises_naming_the_problem(call, error, message):
    with pytest.raises(error, match=message):
        call(eval_table(n_states=5))


def test_mixed_protocols_refuse_to_pool():
    table = pd.concat([eval_table(protocol="A", n_states=5), eval_table(protocol="B", n_states=5)])
    with pytest.raises(ValueError, match="protocol"):
        paired_difference(table, "V2", "V3", n_resamples=10, rng=0)


def test_gee_degenerate_arm_warns_and_returns_nan():
    table = eval_table(n_states=5)
    table.loc[table.variant == "V3", "success"] = True
    with pytest.warns(RuntimeWarning, match="rate 0 or 1"):
        result = paired_difference(table, "V2", "V3", n_resamples=50, rng=0)
    assert np.isnan(result.gee_difference) and np.isfinite(result.difference)
