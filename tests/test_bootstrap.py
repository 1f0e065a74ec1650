"""Tests for kintsugi_stats.bootstrap (state-cluster and hierarchical bootstrap)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats import hierarchical_bootstrap, state_bootstrap_ci


def _bin_counts(total: int, p: float, n_states: int, rng: np.random.Generator) -> np.ndarray:
    """Per-state successes out of 5, Binomial(5, p), conditioned (by rejection) on the bin total."""
    while True:
        counts = rng.binomial(5, p, size=n_states)
        if counts.sum() == total:
            return counts


def protocol_g_table(seed: int = 0) -> pd.DataFrame:
    """Synthetic 90-state x 5-attempt table with the paper's Protocol G bin totals.

    Bin totals from DESIGN.md §5 / paper Sec. V-B: hard 60/150, medium 103/150, easy 147/150
    (30 states each). Within a bin every state shares the bin's rate, so the spread between states
    is binomial noise plus the between-bin spread; the paper does not report within-bin dispersion.
    """
    rng = np.random.default_rng(seed)
    counts = np.concatenate(
        [_bin_counts(60, 60 / 150, 30, rng), _bin_counts(103, 103 / 150, 30, rng), _bin_counts(147, 147 / 150, 30, rng)]
    )
    rows = [
        {"state_id": f"g{state:03d}", "attempt_index": attempt, "success": attempt < k}
        for state, k in enumerate(counts)
        for attempt in range(5)
    ]
    return pd.DataFrame(rows)


def crossed_table(n_seeds=4, n_states=30, attempts=3, seed=1) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    seed_effect = rng.normal(0, 0.08, n_seeds)
    state_p = rng.uniform(0.1, 0.9, n_states)
    rows = []
    for s in range(n_seeds):
        for j in range(n_states):
            p = np.clip(state_p[j] + seed_effect[s], 0, 1)
            for a in range(attempts):
                rows.append({"training_seed": 100 + s, "start_id": f"s{j}", "attempt_index": a, "success": rng.random() < p})
    return pd.DataFrame(rows)


def test_protocol_g_point_estimate_and_ci_width_match_paper():
    table = protocol_g_table()
    result = state_bootstrap_ci(table, rng=2026)
    # 310/450 = 68.89 % (paper Sec. V-B, DESIGN.md §5).
    assert table["success"].sum() == 310
    assert result.estimate == pytest.approx(310 / 450)
    assert round(100 * result.estimate, 2) == 68.89
    assert result.n_clusters == 90 and result.n_resamples == 10_000 and result.seed == 2026
    # Paper: state bootstrap 62.22–75.33 % (width 13.11 pp). Our synthetic table lacks the
    # unreported within-bin spread of true p, so it is a bit narrower (~12 pp); tolerance
    # ±2.5 pp on the width and ±2.5 pp on each endpoint.
    width_pp = 100 * (result.upper - result.lower)
    assert abs(width_pp - (75.33 - 62.22)) < 2.5
    assert abs(100 * result.lower - 62.22) < 2.5
    assert abs(100 * result.upper - 75.33) < 2.5


def test_state_bootstrap_agrees_with_scipy_on_cluster_level_statistic():
    table = protocol_g_table(seed=3)
    sums = table.groupby("state_id")["success"].agg(["sum", "size"])
    successes, attempts = sums["sum"].to_numpy(float), sums["size"].to_numpy(float)

    def pooled(x, n, axis=-1):
        return x.sum(axis=axis) / n.sum(axis=axis)

    for method, ours in (("percentile", "percentile"), ("BCa", "bca")):
        reference = stats.bootstrap(
            (successes, attempts), pooled, paired=True, vectorized=True, n_resamples=10_000,
            method=method, random_state=np.random.default_rng(11),
        )
        result = state_bootstrap_ci(table, n_resamples=10_000, rng=12, method=ours)
        # Independent seeds: Monte Carlo error of a 2.5 % quantile at 10 000 resamples is ~0.2 pp.
        assert result.lower == pytest.approx(reference.confidence_interval.low, abs=0.008)
        assert result.upper == pytest.approx(reference.confidence_interval.high, abs=0.008)
        assert result.standard_error == pytest.approx(reference.standard_error, rel=0.03)


def test_state_bootstrap_variance_matches_closed_form():
    # Equal attempts per state: the resampled rate is mean(v_j r_j)/k with multinomial v, whose
    # exact variance is (population variance of the r_j) / k.
    table = protocol_g_table(seed=5)
    rates = table.groupby("state_id")["success"].mean().to_numpy()
    exact_se = np.sqrt(rates.var(ddof=0) / rates.size)
    result = state_bootstrap_ci(table, n_resamples=20_000, rng=7)
    assert result.standard_error == pytest.approx(exact_se, rel=0.02)


def test_state_bootstrap_keeps_attempts_of_a_state_together():
    # States that are all-success or all-failure: resampled attempts-level bootstrap would give a
    # much narrower interval than the cluster one; the cluster SE equals the state-level SE.
    table = pd.DataFrame({"state_id": np.repeat(np.arange(20), 10), "success": np.repeat(np.arange(20) % 2 == 0, 10)})
    result = state_bootstrap_ci(table, n_resamples=20_000, rng=1)
    assert result.standard_error == pytest.approx(np.sqrt(0.25 / 20), rel=0.03)  # closed form p(1-p)/k
    assert result.standard_error > 2.5 * np.sqrt(0.25 / 200)  # attempts-as-iid SE is sqrt(10) smaller


def test_same_seed_same_interval_and_different_seed_differs():
    table = protocol_g_table()
    first = state_bootstrap_ci(table, n_resamples=2_000, rng=np.random.SeedSequence(99))
    again = state_bootstrap_ci(table, n_resamples=2_000, rng=99)
    other = state_bootstrap_ci(table, n_resamples=2_000, rng=100)
    assert (first.lower, first.upper) == (again.lower, again.upper)
    assert (first.lower, first.upper, first.standard_error) != (other.lower, other.upper, other.standard_error)
    assert first.seed == 99
    assert state_bootstrap_ci(table, n_resamples=10, rng=None).seed is not None  # fresh entropy recorded


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda t: t.drop(columns="state_id"), "state_id"),
        (lambda t: t.assign(success=t["success"].astype(float).where(t.index != 3)), "success"),
        (lambda t: t.assign(success=t["success"].astype(int) * 2), "0/1"),
        (lambda t: t.assign(success="yes"), "success"),
    ],
)
def test_bad_tables_raise_naming_the_column(mutate, message):
    with pytest.raises((KeyError, ValueError), match=message):
        state_bootstrap_ci(mutate(protocol_g_table()), n_resamples=10, rng=0)


def test_bad_settings_raise():
    table = protocol_g_table()
    with pytest.raises(ValueError, match="confidence"):
        state_bootstrap_ci(table, confidence=95, rng=0)
    with pytest.raises(ValueError, match="n_resamples"):
        state_bootstrap_ci(table, n_resamples=0, rng=0)
    with pytest.raises(ValueError, match="method"):
        state_bootstrap_ci(table, method="basic", rng=0)
    with pytest.raises(TypeError, match="rng"):
        state_bootstrap_ci(table, rng=-1)


def _two_way_exact_variance(cell_means: np.ndarray) -> float:
    """Exact variance of w'Yv/(s k) for independent multinomial w ~ M(s, 1/s), v ~ M(k, 1/k).

    E[w w'] = I + (1 − 1/s) 11', likewise for v; Var = tr(Y E[vv'] Y' E[ww'])/(sk)^2 − ȳ².
    """
    s, k = cell_means.shape
    second_w = np.eye(s) + (1 - 1 / s) * np.ones((s, s))
    second_v = np.eye(k) + (1 - 1 / k) * np.ones((k, k))
    second_moment = np.trace(cell_means @ second_v @ cell_means.T @ second_w) / (s * k) ** 2
    return second_moment - cell_means.mean() ** 2


def test_hierarchical_bootstrap_variance_matches_closed_form():
    table = crossed_table()
    cells = table.pivot_table(index="training_seed", columns="start_id", values="success", aggfunc="mean").to_numpy()
    exact_se = np.sqrt(_two_way_exact_variance(cells))
    for statistic in ("seed_mean", "pooled"):  # identical for a balanced, complete design
        result = hierarchical_bootstrap(table, statistic=statistic, n_resamples=20_000, rng=3)
        assert result.estimate == pytest.approx(table["success"].mean())
        assert result.standard_error == pytest.approx(exact_se, rel=0.02)
        assert result.n_outer == 4 and result.n_clusters == 30


def test_hierarchical_bootstrap_matches_python_loop_reference():
    table = crossed_table(n_seeds=3, n_states=12, attempts=2, seed=4)
    rng = np.random.default_rng(8)
    seeds, states = np.unique(table["training_seed"]), np.unique(table["start_id"])
    cell = {key: group["success"].to_numpy(float) for key, group in table.groupby(["training_seed", "start_id"])}
    draws = []
    for _ in range(4_000):  # plain loop: draw seeds, draw states, average per-seed rates
        drawn_seeds = rng.choice(seeds, seeds.size)
        drawn_states = rng.choice(states, states.size)
        per_seed = [np.concatenate([cell[(s, j)] for j in drawn_states]).mean() for s in drawn_seeds]
        draws.append(np.mean(per_seed))
    reference = np.quantile(draws, [0.025, 0.975])
    result = hierarchical_bootstrap(table, n_resamples=10_000, rng=9)
    assert result.lower == pytest.approx(reference[0], abs=0.02)
    assert result.upper == pytest.approx(reference[1], abs=0.02)
    assert result.standard_error == pytest.approx(np.std(draws, ddof=1), rel=0.05)


def test_hierarchical_seed_mean_weights_each_seed_equally():
    # Seed 1 has 1 attempt per state (all success), seed 2 has 4 (all failure): seed mean 0.5,
    # pooled 1/5 = 0.2 (hand computation).
    rows = [{"training_seed": 1, "start_id": j, "success": 1} for j in range(10)]
    rows += [{"training_seed": 2, "start_id": j, "success": 0} for j in range(10) for _ in range(4)]
    table = pd.DataFrame(rows)
    assert hierarchical_bootstrap(table, n_resamples=50, rng=0).estimate == pytest.approx(0.5)
    assert hierarchical_bootstrap(table, statistic="pooled", n_resamples=50, rng=0).estimate == pytest.approx(0.2)
    with pytest.raises(ValueError, match="statistic"):
        hierarchical_bootstrap(table, statistic="median", rng=0)
    with pytest.raises(KeyError, match="training_seed"):
        hierarchical_bootstrap(table.drop(columns="training_seed"), rng=0)
