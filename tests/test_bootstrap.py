"""Tests for kintsugi_stats.bootstrap (state-cluster and hierarchical bootstrap)."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats import Resampling, hierarchical_bootstrap, state_bootstrap_ci
from kintsugi_stats.paper import PROTOCOL_G_BINS, PROTOCOL_G_TEACHER


def _table_from_counts(counts) -> pd.DataFrame:
    rows = [
        {"state_id": f"g{state:03d}", "attempt_index": attempt, "success": attempt < k}
        for state, k in enumerate(counts)
        for attempt in range(5)
    ]
    return pd.DataFrame(rows)


def _spread_counts(total: int, n_states: int, rng: np.random.Generator) -> np.ndarray:
    """Per-state successes out of 5 summing exactly to ``total``: a random allocation of the successes."""
    slots = rng.permutation(np.repeat(np.arange(n_states), 5))[:total]
    return np.bincount(slots, minlength=n_states)


def protocol_g_table(seed: int = 0) -> pd.DataFrame:
    """90-state x 5-attempt table with the paper's Protocol G bin totals (paper Sec. V-D).

    The bin totals (hard 60/150, medium 103/150, easy 147/150, 30 states each) come from
    ``kintsugi_stats.paper.PROTOCOL_G_BINS``; the successes of a bin are allocated to its states'
    attempt slots uniformly at random (the paper does not report per-state counts), so the totals hold
    by construction, not by rejection sampling.
    """
    rng = np.random.default_rng(seed)
    counts = np.concatenate([_spread_counts(int(k), 30, rng) for k in PROTOCOL_G_BINS["successes"]])
    return _table_from_counts(counts)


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


def _closed_form_se(counts) -> float:
    """Exact SE of the state-bootstrap mean for equal attempts: sqrt(population variance of r_j / k)."""
    rates = np.asarray(counts) / 5.0
    return float(np.sqrt(rates.var(ddof=0) / rates.size))


def test_protocol_g_interval_brackets_the_papers_width():
    # Independent bracket for the paper's state-bootstrap interval (62.22–75.33 %, 310/450): among all
    # per-state counts consistent with the bin totals, the least dispersed allocation gives the narrowest
    # state-level interval and the most dispersed (states at 0/5 or 5/5) the widest. The paper's width must
    # lie between them, and our bootstrap of each allocation must match its closed-form SE.
    least = [2] * 30 + [4] * 13 + [3] * 17 + [5] * 27 + [4] * 3  # 60, 103, 147 successes
    most = [5] * 12 + [0] * 18 + [5] * 20 + [3] + [0] * 9 + [5] * 29 + [2]
    assert sum(least[:30]) == sum(most[:30]) == 60 and sum(least) == sum(most) == PROTOCOL_G_TEACHER["successes"]
    widths = []
    for counts in (least, most):
        result = state_bootstrap_ci(_table_from_counts(counts), resampling=Resampling(n_resamples=20_000, rng=2026))
        assert result.estimate == pytest.approx(310 / 450)
        assert result.standard_error == pytest.approx(_closed_form_se(counts), rel=0.03)
        widths.append(100 * (result.upper - result.lower))
    paper_width = PROTOCOL_G_TEACHER["ci_high_pct"] - PROTOCOL_G_TEACHER["ci_low_pct"]
    assert widths[0] < paper_width < widths[1]
    # A random allocation lands inside the bracket too, and the point estimate is the paper's 68.89 %.
    result = state_bootstrap_ci(protocol_g_table(), resampling=Resampling(rng=2026))
    assert round(100 * result.estimate, 2) == PROTOCOL_G_TEACHER["pct"]
    assert widths[0] - 0.5 < 100 * (result.upper - result.lower) < widths[1] + 0.5
    assert result.n_clusters == 90 and result.n_resamples == 10_000 and result.seed == 2026
    assert result.unit == "state_id" and result.estimand == "state_mean" and result.trials_vary is False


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
        result = state_bootstrap_ci(table, resampling=Resampling(n_resamples=10_000, rng=12, method=ours))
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
    result = state_bootstrap_ci(table, resampling=Resampling(n_resamples=20_000, rng=7))
    assert result.standard_error == pytest.approx(exact_se, rel=0.02)


def test_state_bootstrap_keeps_attempts_of_a_state_together():
    # States that are all-success or all-failure: resampled attempts-level bootstrap would give a
    # much narrower interval than the cluster one; the cluster SE equals the state-level SE.
    table = pd.DataFrame({"state_id": np.repeat(np.arange(20), 10), "success": np.repeat(np.arange(20) % 2 == 0, 10)})
    result = state_bootstrap_ci(table, resampling=Resampling(n_resamples=20_000, rng=1))
    assert result.standard_error == pytest.approx(np.sqrt(0.25 / 20), rel=0.03)  # closed form p(1-p)/k
    assert result.standard_error > 2.5 * np.sqrt(0.25 / 200)  # attempts-as-iid SE is sqrt(10) smaller


def test_same_seed_same_interval_and_different_seed_differs():
    table = protocol_g_table()
    first = state_bootstrap_ci(table, resampling=Resampling(n_resamples=2_000, rng=np.random.SeedSequence(99)))
    again = state_bootstrap_ci(table, resampling=Resampling(n_resamples=2_000, rng=99))
    other = state_bootstrap_ci(table, resampling=Resampling(n_resamples=2_000, rng=100))
    assert (first.lower, first.upper) == (again.lower, again.upper)
    assert (first.lower, first.upper, first.standard_error) != (other.lower, other.upper, other.standard_error)
    assert first.seed == 99
    assert state_bootstrap_ci(table,
                              resampling=Resampling(n_resamples=50, rng=None)).seed is not None  # fresh entropy recorded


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
        state_bootstrap_ci(mutate(protocol_g_table()), resampling=Resampling(n_resamples=50, rng=0))


def test_bad_settings_raise():
    table = protocol_g_table()
    with pytest.raises(ValueError, match="confidence"):
        state_bootstrap_ci(table, resampling=Resampling(confidence=95, rng=0))
    with pytest.raises(ValueError, match="n_resamples"):
        state_bootstrap_ci(table, resampling=Resampling(n_resamples=0, rng=0))
    with pytest.raises(ValueError, match="method"):
        state_bootstrap_ci(table, resampling=Resampling(rng=0, method="basic"))
    with pytest.raises(TypeError, match="rng"):
        state_bootstrap_ci(table, resampling=Resampling(rng=-1))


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
        result = hierarchical_bootstrap(table, statistic=statistic, resampling=Resampling(n_resamples=20_000, rng=3))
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
    result = hierarchical_bootstrap(table, resampling=Resampling(n_resamples=10_000, rng=9))
    assert result.lower == pytest.approx(reference[0], abs=0.02)
    assert result.upper == pytest.approx(reference[1], abs=0.02)
    assert result.standard_error == pytest.approx(np.std(draws, ddof=1), rel=0.05)


def test_hierarchical_seed_mean_weights_each_seed_equally():
    # Seed 1 has 1 attempt per state (all success), seed 2 has 4 (all failure): seed mean 0.5,
    # pooled 1/5 = 0.2 (hand computation).
    rows = [{"training_seed": 1, "start_id": j, "success": 1} for j in range(10)]
    rows += [{"training_seed": 2, "start_id": j, "success": 0} for j in range(10) for _ in range(4)]
    table = pd.DataFrame(rows)
    assert hierarchical_bootstrap(table, resampling=Resampling(n_resamples=50, rng=0)).estimate == pytest.approx(0.5)
    assert hierarchical_bootstrap(table, statistic="pooled",
                                  resampling=Resampling(n_resamples=50, rng=0)).estimate == pytest.approx(0.2)
    with pytest.raises(ValueError, match="statistic"):
        hierarchical_bootstrap(table, statistic="median", resampling=Resampling(rng=0))
    with pytest.raises(KeyError, match="training_seed"):
        hierarchical_bootstrap(table.drop(columns="training_seed"), resampling=Resampling(rng=0))


def _ladder_table() -> pd.DataFrame:
    # Three states with 5, 15 and 30 trials (hand-made): 4/5, 6/15, 3/30.
    rows = []
    for state, (k, n) in enumerate(((4, 5), (6, 15), (3, 30))):
        rows += [{"state_id": f"s{state}", "source_episode_id": "e0" if state < 2 else "e1", "trial_index": t,
                  "success": t < k} for t in range(n)]
    return pd.DataFrame(rows)


def test_estimands_under_unequal_trials_against_hand_computation():
    table = _ladder_table()
    state_mean = state_bootstrap_ci(table, resampling=Resampling(n_resamples=200, rng=0), estimand="state_mean")
    pooled = state_bootstrap_ci(table, resampling=Resampling(n_resamples=200, rng=0), estimand="pooled")
    first = state_bootstrap_ci(table,
                               resampling=Resampling(n_resamples=200, rng=0), estimand="first_stage", first_trials=5)
    assert state_mean.estimand == "state_mean" and state_mean.trials_vary is True
    assert state_mean.estimate == pytest.approx((0.8 + 0.4 + 0.1) / 3)  # equal weight per state
    assert pooled.estimate == pytest.approx(13 / 50)  # attempt-weighted
    # First 5 trials of each state in trial_index order: 4/5, 5/5, 3/5.
    assert first.estimate == pytest.approx((0.8 + 1.0 + 0.6) / 3) and first.estimand == "first_stage"
    assert first.first_trials == 5 and first.trials_vary is True and state_mean.first_trials is None
    assert "state_id" in state_mean.label and "state_mean" in state_mean.label
    assert "first 5 trials of every state" in first.label
    # Without first_trials the first stage is the smallest trial count of any state (here 5).
    inferred = state_bootstrap_ci(table, resampling=Resampling(n_resamples=200, rng=0), estimand="first_stage")
    assert inferred.first_trials == 5 and inferred.estimate == first.estimate
    with pytest.raises(ValueError, match=r"needs 10 trials of every state; states \['s0'\]"):
        state_bootstrap_ci(table, estimand="first_stage", first_trials=10, resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match="first_trials applies to estimand='first_stage' only"):
        state_bootstrap_ci(table, estimand="state_mean", first_trials=5, resampling=Resampling(rng=0))
    with pytest.raises(ValueError, match="estimand must be one of"):
        state_bootstrap_ci(table, estimand="median", resampling=Resampling(rng=0))


def _simulated_ladder(n_states=60, seed=0, budgets=(5, 15, 30), tau=0.2, p=None) -> pd.DataFrame:
    """Branch-outcome-like table of the per-state Wilson ladder, with its ladder_stage column."""
    from kintsugi_stats.intervals import wilson_interval

    rng = np.random.default_rng(seed)
    p = rng.beta(1.0, 3.0, n_states) if p is None else np.full(n_states, p)
    looks = np.asarray(budgets)
    outcomes = rng.random((n_states, looks[-1])) < p[:, None]
    k = np.cumsum(outcomes, axis=1)[:, looks - 1]
    lower, upper = wilson_interval(k, np.broadcast_to(looks, k.shape))
    resolved = (upper < tau) | (lower >= tau)
    resolved[:, -1] = True
    used = looks[np.argmax(resolved, axis=1)]
    rows = []
    for state in range(n_states):
        for trial in range(used[state]):
            stage = int(np.searchsorted(looks, trial, side="right")) + 1
            rows.append({"campaign_id": "c", "expert_id": "e", "state_id": f"s{state:03d}",
                         "source_episode_id": f"e{state // 4}", "trial_index": trial, "ladder_stage": stage,
                         "success": bool(outcomes[state, trial])})
    return pd.DataFrame(rows)


def test_default_estimand_is_rao_blackwell_on_a_ladder_table_and_state_mean_otherwise():
    from kintsugi_stats.bootstrap import UnequalTrialsWarning
    from kintsugi_stats.rao_blackwell import LadderDesign, ladder_paths

    table = _simulated_ladder()
    assert table.groupby("state_id").size().nunique() > 1  # an adaptive ladder: 5, 15 and 30 trials
    default = state_bootstrap_ci(table, resampling=Resampling(n_resamples=300, rng=1))
    named = state_bootstrap_ci(table,
                               resampling=Resampling(n_resamples=300, rng=1), estimand="rao_blackwell", budgets=(5, 15, 30), tau=0.2)
    assert default.estimand == "rao_blackwell" and default.first_trials == 5
    assert default.ladder == "ladder 5/15/30, wilson at tau = 0.2" and "given where the ladder stopped" in default.label
    assert (default.estimate, default.lower, default.upper) == (named.estimate, named.lower, named.upper)
    # The estimate is the state mean of the per-state conditional expectations (independent per-state path).
    paths = ladder_paths(table, LadderDesign((5, 15, 30), 0.2))
    assert default.estimate == pytest.approx(paths["estimate"].mean())
    # Episode clustering with per-state averaging: still decided per state.
    assert state_bootstrap_ci(table, cluster="source_episode_id", state="state_id",
                              resampling=Resampling(n_resamples=50, rng=1)).estimand == "rao_blackwell"
    # No ladder_stage column: not known to be a ladder, so no switch, and a warning says why.
    with pytest.warns(UnequalTrialsWarning, match="no 'ladder_stage' column"):
        no_stage = state_bootstrap_ci(table.drop(columns="ladder_stage"), resampling=Resampling(n_resamples=50, rng=1))
    assert no_stage.estimand == "state_mean" and no_stage.trials_vary is True and no_stage.first_trials is None
    assert no_stage.estimate == pytest.approx(table.groupby("state_id")["success"].mean().mean())
    with pytest.warns(UnequalTrialsWarning, match="missing values"):
        state_bootstrap_ci(table.assign(ladder_stage=table["ladder_stage"].where(table.index > 0)),
                           resampling=Resampling(n_resamples=50, rng=1))
    # The audit's case: a non-ladder table with one state cut to 3 trials keeps every trial of the others.
    cut = protocol_g_table()
    cut = cut[(cut["state_id"] != "g000") | (cut["attempt_index"] < 3)]
    with pytest.warns(UnequalTrialsWarning, match=r"3 to 5"):
        kept = state_bootstrap_ci(cut, resampling=Resampling(n_resamples=200, rng=1))
    assert kept.estimand == "state_mean"
    assert kept.estimate == pytest.approx(cut.groupby("state_id")["success"].mean().mean())
    # Equal trial counts and one recorded stage: no warning, the state mean.
    equal = table[table["trial_index"] < 5]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert state_bootstrap_ci(equal, resampling=Resampling(n_resamples=50, rng=1)).estimand == "state_mean"
    with pytest.raises(ValueError, match="the default here"):
        state_bootstrap_ci(equal, first_trials=5, resampling=Resampling(n_resamples=50, rng=1))


def test_rao_blackwell_estimand_checks_the_ladder():
    table = _simulated_ladder(seed=3)
    # A state that stopped at 15 trials while unresolved cannot come from this ladder at tau = 0.2.
    with pytest.raises(ValueError, match="stopped before the last budget while unresolved"):
        state_bootstrap_ci(table, resampling=Resampling(n_resamples=50, rng=0), tau=0.6)
    # Stages that end at different totals are not a ladder with fixed budgets.
    longer = table.groupby("state_id").size()
    moved = longer.index[longer >= 15][0]  # a state that reached stage 2; its 5th trial relabelled stage 2
    shifted = table.copy()
    shifted.loc[(shifted["state_id"] == moved) & (shifted["trial_index"] == 4), "ladder_stage"] = 2
    with pytest.raises(ValueError, match="ladder stage 1 ends at 4 trials for some states and 5 for others"):
        state_bootstrap_ci(shifted, resampling=Resampling(n_resamples=50, rng=0))
    with pytest.raises(ValueError, match="not one of the budgets"):
        state_bootstrap_ci(table,
                           resampling=Resampling(n_resamples=50, rng=0), estimand="rao_blackwell", budgets=(5, 10, 30))
    with pytest.raises(ValueError, match="needs the ladder's budgets"):
        state_bootstrap_ci(table.drop(columns="ladder_stage"),
                           resampling=Resampling(n_resamples=50, rng=0), estimand="rao_blackwell")


def test_duplicated_attempts_and_too_few_resamples_raise():
    table = protocol_g_table()
    doubled = pd.concat([table, table.iloc[[7]]], ignore_index=True)
    with pytest.raises(ValueError, match=r"repeat an attempt \(state_id, attempt_index\)"):
        state_bootstrap_ci(doubled, resampling=Resampling(n_resamples=200, rng=0))
    ladder = _simulated_ladder()
    with pytest.raises(ValueError, match=r"repeat an attempt \(campaign_id, expert_id, state_id, trial_index\)"):
        state_bootstrap_ci(pd.concat([ladder, ladder.iloc[[0]]]), resampling=Resampling(n_resamples=200, rng=0))
    # The audit's case: 1 resample gave [0.43, 0.43] around 0.37; a 95 % percentile needs 40 (2 / 0.05).
    for n in (1, 2, 39):
        with pytest.raises(ValueError, match="too few for a 95 % percentile interval: it needs at least 40"):
            state_bootstrap_ci(table, resampling=Resampling(n_resamples=n, rng=0))
    with pytest.raises(ValueError, match="at least 200"):
        state_bootstrap_ci(table, resampling=Resampling(n_resamples=100, confidence=0.99, rng=0))
    assert state_bootstrap_ci(table, resampling=Resampling(n_resamples=40, rng=0)).n_resamples == 40


def test_hierarchical_bootstrap_needs_two_seeds_and_two_states():
    table = crossed_table(n_seeds=3, n_states=5)
    with pytest.raises(ValueError, match="at least 2 outer units in column 'training_seed', got 1"):
        hierarchical_bootstrap(table[table["training_seed"] == 100], resampling=Resampling(n_resamples=100, rng=0))
    with pytest.raises(ValueError, match="at least 2 inner units in column 'start_id', got 1"):
        hierarchical_bootstrap(table[table["start_id"] == "s0"], resampling=Resampling(n_resamples=100, rng=0))
    with pytest.raises(ValueError, match="repeat an attempt"):
        hierarchical_bootstrap(pd.concat([table, table.iloc[[3]]]), resampling=Resampling(n_resamples=100, rng=0))
    with pytest.raises(ValueError, match="too few"):
        hierarchical_bootstrap(table, resampling=Resampling(n_resamples=2, rng=0))


def test_episode_unit_keeps_episodes_together_and_labels_the_unit():
    # 6 episodes of 4 checkpoints: within an episode every checkpoint has the same rate, so resampling
    # checkpoints as if independent understates the SE by sqrt(4) against the episode bootstrap, whose
    # exact SE is sqrt(population variance of the episode means / 6) (closed form, equal sizes).
    episode_rate = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    rows = [{"source_episode_id": e, "state_id": f"e{e}c{c}", "success": a < 5 * episode_rate[e]}
            for e in range(6) for c in range(4) for a in range(5)]
    table = pd.DataFrame(rows)
    by_episode = state_bootstrap_ci(table, cluster="source_episode_id",
                                    resampling=Resampling(n_resamples=20_000, rng=4))
    by_state = state_bootstrap_ci(table, resampling=Resampling(n_resamples=20_000, rng=4))
    assert by_episode.unit == "source_episode_id" and by_episode.n_clusters == 6 and by_episode.n_states == 24
    assert by_state.unit == "state_id" and by_state.n_clusters == 24
    assert by_episode.standard_error == pytest.approx(np.sqrt(episode_rate.var() / 6), rel=0.03)
    assert by_episode.standard_error == pytest.approx(2 * by_state.standard_error, rel=0.05)
    broken = table.assign(source_episode_id=np.where(table.index % 2 == 0, 0, 1))
    with pytest.raises(ValueError, match="appear under several 'source_episode_id' values"):
        state_bootstrap_ci(broken, cluster="source_episode_id", resampling=Resampling(rng=0))


def test_state_column_default_is_resolved_from_the_table():
    eval_like = protocol_g_table().rename(columns={"state_id": "start_id"})
    assert state_bootstrap_ci(eval_like, resampling=Resampling(n_resamples=50, rng=0)).unit == "start_id"
    with pytest.raises(ValueError, match="has both"):
        state_bootstrap_ci(eval_like.assign(state_id=eval_like["start_id"]),
                           resampling=Resampling(n_resamples=50, rng=0))
    with pytest.raises(KeyError, match="neither state column"):
        state_bootstrap_ci(eval_like.drop(columns="start_id"), resampling=Resampling(n_resamples=50, rng=0))


def test_hierarchical_bootstrap_reports_dropped_seeds_and_draws():
    from kintsugi_stats.bootstrap import DroppedDrawsWarning

    # Seed 2 was evaluated on one start only: resamples that do not draw it leave seed 2 out; with
    # P(start s0 not drawn among 3) = (2/3)^3 = 0.296 such resamples are common (closed form).
    rows = [{"training_seed": 1, "start_id": f"s{j}", "success": j % 2} for j in range(3) for _ in range(2)]
    rows += [{"training_seed": 2, "start_id": "s0", "success": 1}]
    with pytest.warns(DroppedDrawsWarning) as caught:
        result = hierarchical_bootstrap(pd.DataFrame(rows), resampling=Resampling(n_resamples=4_000, rng=1))
    messages = " ".join(str(w.message) for w in caught)
    assert "no attempts on the drawn 'start_id' units" in messages and "left out of the interval" in messages
    assert result.unit == "training_seed x start_id" and result.estimand == "seed_mean"
    # A draw is undefined when both drawn seeds are seed 2 (1/4) and s0 is not drawn ((2/3)^3).
    expected = 0.25 * (2 / 3) ** 3
    assert abs(result.n_dropped_draws / 4_000 - expected) < 4 * np.sqrt(expected * (1 - expected) / 4_000)
