"""Tests for kintsugi_stats.comparisons (per-seed rates, paired differences, non-inferiority)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from scipy.stats import norm

from kintsugi_stats import DegenerateVarianceWarning, Resampling, non_inferiority, paired_difference, per_seed_rates
from kintsugi_stats.coverage import comparison_error_rates, simulate_eval_outcomes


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


def _seed_rates(table, variant):
    return table[table.variant == variant].groupby("training_seed")["success"].mean().to_numpy()


def test_primary_is_welch_t_on_seed_rates_against_hand_formula():
    table = eval_table(seed=1)
    result = paired_difference(table, "V2", "V3", secondary=())
    r_a, r_b = _seed_rates(table, "V2"), _seed_rates(table, "V3")
    # Welch (1947): se² = s_a²/n_a + s_b²/n_b, df = se⁴ / Σ (s²/n)² / (n − 1); t quantile from scipy.
    v_a, v_b = r_a.var(ddof=1) / 3, r_b.var(ddof=1) / 3
    se = np.sqrt(v_a + v_b)
    df = (v_a + v_b) ** 2 / (v_a**2 / 2 + v_b**2 / 2)
    d = r_b.mean() - r_a.mean()
    half = stats.t.ppf(0.975, df) * se
    assert result.method == "welch_t" and result.df == pytest.approx(df) and result.se == pytest.approx(se)
    assert (result.lower, result.upper) == pytest.approx((d - half, d + half))
    assert result.p_value == pytest.approx(2 * stats.t.sf(abs(d) / se, df))
    assert result.sd_seed_a == pytest.approx(r_a.std(ddof=1)) and result.sd_seed_b == pytest.approx(r_b.std(ddof=1))
    assert result.secondary.empty and result.draws.size == 0
    frame = result.to_frame()
    assert frame["role"].tolist() == ["primary"] and frame.loc[0, "method"] == "welch_t"
    assert frame.loc[0, "difference_pp"] == pytest.approx(100 * d)


def test_paired_by_label_is_paired_t():
    table = eval_table(seed=2)
    result = paired_difference(table, "V2", "V3", pairing="label", secondary=())
    diffs = _seed_rates(table, "V3") - _seed_rates(table, "V2")  # seeds 0, 1, 2 paired by label
    se = diffs.std(ddof=1) / np.sqrt(3)
    half = stats.t.ppf(0.975, 2) * se
    assert result.method == "paired_t" and result.df == 2
    assert (result.lower, result.upper) == pytest.approx((diffs.mean() - half, diffs.mean() + half))
    relabelled = table.assign(training_seed=np.where(table.variant == "V3", table.training_seed + 10, table.training_seed))
    with pytest.raises(ValueError, match="same training_seed labels in both arms"):
        paired_difference(relabelled, "V2", "V3", pairing="label", secondary=())


def test_small_seed_comparison_holds_its_level_and_has_power():
    # Reduced version of benchmarks/bench_coverage.py: 3 seeds per arm, 90 shared starts x 5 attempts,
    # seed effect SD 0.05 (COMPARISON_MODEL). Level: false rejections <= alpha + 2 MC SE; power > 0 at 0.15.
    rates = comparison_error_rates(sigma_seeds=(0.05,), n_replicates=150, secondary=(), seed=7)
    by_metric = rates.set_index("metric")
    null = by_metric.loc["false_rejection_rate"]
    assert null["n_replicates"] == 150 and null["method"] == "welch_t"
    assert null["rate"] <= 0.05 + 2 * np.sqrt(0.05 * 0.95 / 150)
    assert by_metric.loc["power", "rate"] > 0.2
    claims = by_metric.loc["false_claim_rate"]
    assert claims["rate"] <= 0.05 + 2 * np.sqrt(0.05 * 0.95 / 150)
    assert (rates["verdict"].isin(["holds", ""])).all()


def test_gee_secondary_matches_hand_sandwich():
    table = eval_table(seed=1)
    result = paired_difference(table, "V2", "V3", cov_struct="independence", secondary=("gee",))
    a, b = table[table.variant == "V2"], table[table.variant == "V3"]
    p_a, p_b = a.success.mean(), b.success.mean()
    # Independence GEE with an arm indicator: estimate = difference of pooled means; robust SE =
    # cluster sandwich  sqrt(sum_i (U_b,i − U_a,i)^2), U_v,i = sum_{rows of start i}(y − p_v)/n_v.
    u_a = (a.success - p_a).groupby(a.start_id).sum() / len(a)
    u_b = (b.success - p_b).groupby(b.start_id).sum() / len(b)
    hand_se = np.sqrt(((u_b - u_a) ** 2).sum())
    gee = result.secondary.set_index("method").loc["gee"]
    assert gee["difference"] == pytest.approx(p_b - p_a, abs=1e-9)
    assert gee["se"] == pytest.approx(hand_se, rel=1e-6)
    assert gee["lower"] == pytest.approx(p_b - p_a - norm.ppf(0.975) * hand_se, rel=1e-6)
    assert "no seed-to-seed variation" in gee["assumption"]
    frame = result.to_frame()
    assert frame["role"].tolist() == ["primary", "secondary"] and frame.loc[1, "method"] == "gee"


def test_hierarchical_secondary_matches_loop_reference():
    table = eval_table(n_seeds=3, n_states=15, attempts=2, seed=6)
    result = paired_difference(table, "V2", "V3", secondary=("hierarchical_bootstrap",),
                               resampling=Resampling(n_resamples=10_000, rng=6))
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
    lower, upper = result.secondary_interval("hierarchical_bootstrap")
    assert lower == pytest.approx(np.quantile(draws, 0.025), abs=0.02)
    assert upper == pytest.approx(np.quantile(draws, 0.975), abs=0.02)
    assert result.seed == 6 and result.draws.size == 10_000
    with pytest.raises(KeyError, match="was not run"):
        result.secondary_interval("gee")


def test_pairing_drops_unshared_keys():
    table = eval_table(n_states=10, seed=7)
    extra = table[(table.variant == "V3") & (table.start_id == "s00")].assign(start_id="only_v3")
    reduced = table[~((table.variant == "V2") & (table.attempt_index == 4))]
    result = paired_difference(pd.concat([reduced, extra]), "V2", "V3", pair_on=("start_id", "attempt_index"), secondary=())
    assert result.n_states == 10
    assert result.n_rows_a == result.n_rows_b == 3 * 10 * 4
    assert result.n_rows_dropped == len(extra) + 3 * 10  # V3 attempt 4 rows lose their partner


def test_non_inferiority_t_bound_and_secondary_methods():
    table = eval_table(effects={"V0": 0.0, "V3": -0.01}, seed=8, n_states=60)
    primary = paired_difference(table, "V0", "V3", secondary=())
    result = non_inferiority(table, "V0", "V3", margin=np.float64(0.05))  # NumPy-scalar margin accepted
    # One-sided bound d − t_{0.95, df} se and p = P(T_df ≥ (d + margin)/se) (scipy t distribution).
    assert result.method == "welch_t" and result.df == pytest.approx(primary.df)
    assert result.lower_bound == pytest.approx(primary.difference - stats.t.ppf(0.95, primary.df) * primary.se)
    assert result.p_value == pytest.approx(stats.t.sf((primary.difference + 0.05) / primary.se, primary.df))
    assert result.non_inferior == (result.lower_bound > -0.05)
    assert result.lower_bound_pp == pytest.approx(100 * result.lower_bound)
    wide = non_inferiority(table, "V0", "V3", margin=-result.lower_bound + 0.005)
    tight = non_inferiority(table, "V0", "V3", margin=-result.lower_bound - 0.005)
    assert wide.non_inferior and not tight.non_inferior
    gee = non_inferiority(table, "V0", "V3", margin=0.05, method="gee")
    reference = paired_difference(table, "V0", "V3", secondary=("gee",)).secondary.iloc[0]
    assert gee.method == "gee"
    assert gee.lower_bound == pytest.approx(reference["difference"] - 1.6448536 * reference["se"], rel=1e-6)
    boot = non_inferiority(table, "V0", "V3", margin=0.05, method="bootstrap",
                           resampling=Resampling(n_resamples=2_000, rng=2))
    draws = paired_difference(table, "V0", "V3", secondary=("hierarchical_bootstrap",),
                              resampling=Resampling(n_resamples=2_000, rng=2)).draws
    assert boot.method == "hierarchical_bootstrap" and boot.lower_bound == pytest.approx(np.quantile(draws, 0.05))


def test_non_inferiority_at_0_and_100_percent_gives_a_decision_with_a_warning():
    table = eval_table(n_states=20)
    for value in (True, False):
        table["success"] = value
        with pytest.warns(DegenerateVarianceWarning, match="zero spread"):
            result = non_inferiority(table, "V2", "V3", margin=0.05)
        # Agresti–Caffo: p̃ = (x + 1)/(n + 2) per arm, se = sqrt(Σ p̃(1 − p̃)/(n + 2)); both arms identical.
        n = 3 * 20 * 5
        p_tilde = (n + 1) / (n + 2) if value else 1 / (n + 2)
        se = np.sqrt(2 * p_tilde * (1 - p_tilde) / (n + 2))
        assert result.method == "agresti_caffo_normal" and result.se == pytest.approx(se)
        assert result.lower_bound == pytest.approx(-norm.ppf(0.95) * se)
        assert result.non_inferior and np.isfinite(result.p_value)
        assert result.p_value == pytest.approx(norm.sf(0.05 / se))


def test_too_few_seeds_raise():
    table = eval_table(n_seeds=1, n_states=5)
    with pytest.raises(ValueError, match="at least 2 per arm"):
        paired_difference(table, "V2", "V3", secondary=())


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (lambda t: paired_difference(t, "V2", "V9"), ValueError, "V9"),
        (lambda t: paired_difference(t, "V2", "V2"), ValueError, "must differ"),
        (lambda t: paired_difference(t.drop(columns="start_id"), "V2", "V3"), KeyError, "start_id"),
        (lambda t: paired_difference(t, "V2", "V3", pair_on=("attempt_index",)), ValueError, "start_id"),
        (lambda t: paired_difference(t, "V2", "V3", pairing="seed"), ValueError, "pairing"),
        (lambda t: paired_difference(t, "V2", "V3", secondary=("mixed",)), ValueError, "secondary method"),
        (lambda t: non_inferiority(t, "V2", "V3", margin=5), ValueError, "0.05"),
        (lambda t: non_inferiority(t, "V2", "V3", margin=0.05, method="z"), ValueError, "method"),
        (lambda t: per_seed_rates(t.assign(success=np.where(t.index == 2, np.nan, 1.0))), ValueError, "success"),
    ],
)
def test_bad_input_raises_naming_the_problem(call, error, message):
    with pytest.raises(error, match=message):
        call(eval_table(n_states=5))


def test_mixed_protocols_refuse_to_pool():
    table = pd.concat([eval_table(protocol="A", n_states=5), eval_table(protocol="B", n_states=5)])
    with pytest.raises(ValueError, match="protocol"):
        paired_difference(table, "V2", "V3", secondary=())


def test_gee_degenerate_arm_warns_and_returns_nan():
    table = eval_table(n_states=5)
    table.loc[table.variant == "V3", "success"] = True
    with pytest.warns(RuntimeWarning, match="rate 0 or 1"):
        result = paired_difference(table, "V2", "V3", secondary=("gee",))
    assert np.isnan(result.secondary.iloc[0]["difference"]) and np.isfinite(result.difference)


def test_simulated_tables_follow_the_stated_model():
    table = simulate_eval_outcomes(np.random.default_rng(3), 0.15, 0.0, n_seeds=2, n_states=400, attempts=5)
    assert len(table) == 2 * 2 * 400 * 5
    rates = table.groupby("variant")["success"].mean()
    # No seed effect: arm b − arm a ≈ 0.15; binomial SE of the difference <= sqrt(2 · 0.25 / 4000) = 0.011.
    assert rates["b"] - rates["a"] == pytest.approx(0.15, abs=0.04)
    assert rates["a"] == pytest.approx(0.45, abs=0.04)  # E[U(0.3, 0.6)] = 0.45


def test_duplicated_attempts_empty_tables_and_missing_columns_raise_clearly():
    table = eval_table(n_states=5)
    doubled = pd.concat([table, table.iloc[[3]]], ignore_index=True)
    with pytest.raises(ValueError, match="repeat an attempt"):
        per_seed_rates(doubled)
    with pytest.raises(ValueError, match="repeat an attempt"):
        paired_difference(doubled, "V2", "V3", secondary=())
    # The same attempt index under another start, seed or protocol is a different attempt.
    assert len(per_seed_rates(table).per_seed) == 6
    with pytest.raises(ValueError, match="eval outcomes is empty"):
        per_seed_rates(table.iloc[:0])
    with pytest.raises(KeyError) as caught:
        paired_difference(table.drop(columns="start_id"), "V2", "V3", secondary=())
    assert str(caught.value).count("'start_id'") == 1  # named once, not once per argument that uses it
    # the comparisons read the eval_outcomes column names, nothing else: a renamed column is named, not guessed
    from kintsugi_stats.comparisons import STATE, precision_floor
    for column in ("variant", "training_seed", "success"):
        renamed = table.rename(columns={column: f"my_{column}"})
        for call, arguments in ((per_seed_rates, ()), (paired_difference, ("V2", "V3", (STATE,), "unpaired", ())),
                                (precision_floor, ("V2", "V3"))):
            with pytest.raises(KeyError, match=f"'{column}'"):
                call(renamed, *arguments)
    with pytest.raises(ValueError, match="too few"):
        paired_difference(table, "V2", "V3", secondary=("hierarchical_bootstrap",),
                          resampling=Resampling(n_resamples=5))


def _cell_table(cells: np.ndarray, variant: str) -> pd.DataFrame:
    """One attempt per (seed, start) with success = cells[s, j] (0/1)."""
    seeds, starts = np.meshgrid(np.arange(cells.shape[0]), np.arange(cells.shape[1]), indexing="ij")
    return pd.DataFrame({"variant": variant, "training_seed": seeds.ravel(), "start_id": starts.ravel(),
                         "attempt_index": 0, "success": cells.ravel().astype(bool)})


def test_precision_floor_against_a_two_way_anova_and_by_hand():
    # Independent reference: the residual mean square of the additive two-way OLS fit (statsmodels) is the
    # seeds x states interaction mean square MS_int; the floor of a seed-level SD is sqrt(MS_int / k).
    import statsmodels.formula.api as smf

    from kintsugi_stats.comparisons import precision_floor

    rng = np.random.default_rng(11)
    k = 60
    state_p = rng.uniform(0.2, 0.8, k)
    arms = {}
    for variant, shift in (("V3", 0.0), ("V4", 0.05)):
        # No seed effect at all: the seed-level spread is pure seed x state noise, often below the floor.
        arms[variant] = (rng.random((3, k)) < np.clip(state_p + shift, 0, 1)).astype(float)
    table = pd.concat([_cell_table(arms["V3"], "V3"), _cell_table(arms["V4"], "V4")], ignore_index=True)
    result = precision_floor(table, "V3", "V4", pair_on=("start_id", "attempt_index"))
    floored_sq, floor_sq = 0.0, 0.0
    for arm, variant in (("a", "V3"), ("b", "V4")):
        rows = table[table["variant"] == variant].assign(y=lambda f: f["success"].astype(float))
        ms_int = smf.ols("y ~ C(training_seed) + C(start_id)", data=rows).fit().mse_resid
        assert result.sd_floor[arm] == pytest.approx(np.sqrt(ms_int / k), rel=1e-10)
        seed_rates = arms[variant].mean(axis=1)
        assert result.sd_seed[arm] == pytest.approx(np.std(seed_rates, ddof=1))
        floored_sq += max(np.var(seed_rates, ddof=1), ms_int / k) / 3
        floor_sq += ms_int / k / 3
    assert result.se_floored == pytest.approx(np.sqrt(floored_sq))
    assert result.se_floor == pytest.approx(np.sqrt(floor_sq))
    assert result.se_empirical == pytest.approx(paired_difference(table, "V3", "V4", secondary=()).se)
    assert result.floor_binds == (result.se_floored > result.se_empirical + 1e-15)
    assert np.isnan(result.se_binomial)  # one attempt per cell: no within-cell variance
    assert result.lower_floored < result.difference < result.upper_floored
    assert result.se_population >= result.se_floored and result.n_states == k


def test_precision_floor_binds_when_seeds_agree_too_well_and_adds_the_variant_state_term():
    from kintsugi_stats.comparisons import precision_floor

    # V2's seeds solve different but equally many starts (20 of 40 each): its seed-level SD is 0 while its
    # seed x state variation is large, so its floor binds; V3's seeds solve 24, 24 and 25 starts.
    k = 40
    base = np.array([np.roll(np.arange(k) < 20, 10 * seed) for seed in range(3)], dtype=float)
    other = np.array([np.roll(np.arange(k) < n, 10 * seed + 5) for seed, n in enumerate((24, 24, 25))], dtype=float)
    table = pd.concat([_cell_table(base, "V2"), _cell_table(other, "V3")], ignore_index=True)
    result = precision_floor(table, "V2", "V3", pair_on=("start_id", "attempt_index"))
    assert result.sd_seed["a"] == 0.0 and result.floor_binds and result.se_floored > result.se_empirical
    expected = result.sd_floor["a"] ** 2 / 3 + max(result.sd_seed["b"], result.sd_floor["b"]) ** 2 / 3
    assert result.se_floored == pytest.approx(np.sqrt(expected))
    assert result.df_floored > result.df  # a floored variance is known on (s - 1)(k - 1) df, not s - 1
    frame = result.to_frame()
    assert bool(frame["floor_binds"].iloc[0]) and frame["se_floored_pp"].iloc[0] == pytest.approx(100 * result.se_floored)
    # Every seed of an arm solves the same starts (almost no seed x state term) but the arms solve different
    # starts: the per-state difference varies across states (variant x state), which only a claim about states
    # in general has to carry: its variance is that of the per-state differences of the seed means minus the
    # seed x state parts they carry (MS_int / s per arm).
    same_a = np.array([(np.arange(k) < 20) | ((np.arange(k) == 39 - seed) & (seed > 0)) for seed in range(3)], float)
    same_b = np.array([(np.arange(k) >= 10) & (np.arange(k) < 34 + seed) for seed in range(3)], float)
    general = pd.concat([_cell_table(same_a, "V2"), _cell_table(same_b, "V3")], ignore_index=True)
    spread = precision_floor(general, "V2", "V3", pair_on=("start_id", "attempt_index"))
    per_state = same_b.mean(axis=0) - same_a.mean(axis=0)
    ms_a, ms_b = spread.sd_floor["a"] ** 2 * k, spread.sd_floor["b"] ** 2 * k
    assert spread.sd_variant_state == pytest.approx(np.sqrt(np.var(per_state, ddof=1) - ms_a / 3 - ms_b / 3))
    assert spread.sd_variant_state > 0.5
    assert spread.se_population == pytest.approx(np.sqrt(spread.se_floored**2 + spread.sd_variant_state**2 / k))
    assert spread.upper_population - spread.lower_population > spread.upper_floored - spread.lower_floored
    with pytest.raises(ValueError, match="at least 2"):
        precision_floor(table[table["start_id"] == 0], "V2", "V3", pair_on=("start_id", "attempt_index"))


def test_precision_floor_label_pairing_uses_the_per_label_differences():
    import statsmodels.formula.api as smf

    from kintsugi_stats.comparisons import precision_floor

    table = eval_table(n_seeds=4, n_states=30, attempts=1, seed=5)
    result = precision_floor(table, "V2", "V3", pairing="label", pair_on=("start_id", "attempt_index"))
    wide = table.pivot_table(index=["training_seed", "start_id"], columns="variant", values="success", aggfunc="mean")
    diff = (wide["V3"] - wide["V2"]).rename("d").reset_index()
    ms_int = smf.ols("d ~ C(training_seed) + C(start_id)", data=diff).fit().mse_resid
    assert result.sd_floor["difference"] == pytest.approx(np.sqrt(ms_int / 30), rel=1e-10)
    seed_diffs = diff.groupby("training_seed")["d"].mean()
    assert result.sd_seed["difference"] == pytest.approx(seed_diffs.std(ddof=1))
    assert result.se_floored == pytest.approx(np.sqrt(max(seed_diffs.var(ddof=1), ms_int / 30) / 4))
