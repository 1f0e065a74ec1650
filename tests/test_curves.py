"""Curves: frontier cases, crossings, separated rises, islands, curve table and structure summary."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from statsmodels.stats.proportion import proportion_confint
from typer.testing import CliRunner

from kintsugi_stats import analyze_curve, curve_table, structure_summary, summarize_curves
from kintsugi_stats.intervals import WILSON_Z
from kintsugi_stats.tables import TableValidationError, write_table

STEPS = [0, 20, 40, 60, 80]
N = 30  # trials per checkpoint in the hand-made curves
# Wilson bounds at n = 30 that decide the cases below (statsmodels proportion_confint, z = 1.95996):
# U(0/30) = 0.1135 < 0.2; U(3/30) = 0.256 ≥ 0.2 > p̂; L(10/30) = 0.192 < 0.2; L(15/30) = 0.331;
# L(20/30) = 0.488 ≥ 0.2.


def curve(successes, steps=None, **kwargs):
    steps = steps if steps is not None else STEPS[: len(successes)]
    return analyze_curve(steps, successes, [N] * len(successes), **kwargs)


def test_reference_bounds_used_in_this_file():
    alpha = 2 * (1 - stats.norm.cdf(WILSON_Z))
    assert proportion_confint(0, 30, alpha=alpha, method="wilson")[1] < 0.2
    assert proportion_confint(3, 30, alpha=alpha, method="wilson")[1] > 0.2
    assert proportion_confint(10, 30, alpha=alpha, method="wilson")[0] < 0.2
    assert proportion_confint(20, 30, alpha=alpha, method="wilson")[0] > 0.2


def test_localized_frontier():
    s = curve([20, 15, 10, 0, 0], episode_length=100)
    assert s.frontier_status == "localized"
    assert s.frontier_index == 3 and s.suffix_start_index == 3
    assert s.frontier_bracket == (40, 60) and s.frontier_step == 60
    assert s.frontier_position == pytest.approx(0.6)  # 60 / episode length 100
    assert curve([20, 15, 10, 0, 0]).frontier_position == pytest.approx(60 / 80)  # default: last step
    assert s.crossings == 1 and not s.separated_rise and s.islands == [] and s.none_reason is None


def test_all_below():
    s = curve([0, 0, 0])
    assert s.frontier_status == "all_below"
    assert s.suffix_start_index == 0 and s.frontier_index is None and s.frontier_bracket is None
    assert s.frontier_position is None and s.crossings == 0


def test_none_because_terminal_unresolved():
    s = curve([10, 0, 3])  # 3/30: p̂ = 0.1 < τ but U = 0.256 ≥ τ
    assert s.frontier_status == "none" and s.none_reason == "terminal_unresolved"
    assert s.frontier_index is None and s.suffix_start_index is None and s.frontier_bracket is None


def test_none_because_terminal_above():
    s = curve([0, 0, 20])
    assert s.frontier_status == "none" and s.none_reason == "terminal_above"
    assert s.islands == [(40, 40)] and s.separated_rise and s.rise_indices == (2,)


def test_islands_rises_and_crossings():
    steps = [0, 10, 20, 30, 40, 50, 60, 70]
    s = curve([20, 0, 15, 15, 0, 12, 0, 0], steps=steps)
    # 1[p̂ ≥ 0.2] = 1,0,1,1,0,1,0,0 → five changes; runs after the first drop: indices 2–3 and 5.
    assert s.crossings == 5
    assert s.islands == [(20, 30), (50, 50)]
    # L(15/30) = 0.331 > U(0/30) = 0.1135 and L(12/30) = 0.246 > 0.1135: rises into indices 2 and 5
    assert s.rise_indices == (2, 5) and s.non_monotone
    assert s.frontier_status == "localized" and s.frontier_bracket == (50, 60)
    assert s.last_drop_step == 60


def test_island_and_separated_rise_use_different_criteria():
    # Island without a separated rise: 0/5 → 1/5 (p̂ = τ) but L(1/5) = 0.036 < U(0/5) = 0.434.
    s = analyze_curve([0, 20], [0, 1], [5, 5], tau=0.2)
    assert s.islands == [(20, 20)] and not s.separated_rise
    # Separated rise without an island: at τ = 0.5, 0/30 → 12/30 stays below τ in p̂.
    s = analyze_curve([0, 20], [0, 12], [30, 30], tau=0.5)
    assert s.islands == [] and s.separated_rise
    # A run at the start is not an island (no earlier drop).
    assert curve([20, 20, 0]).islands == []


def test_analyze_curve_validates():
    with pytest.raises(ValueError, match="strictly increasing, got 20 then 20"):
        analyze_curve([0, 20, 20], [0, 0, 0], [5, 5, 5])
    with pytest.raises(ValueError, match="same length"):
        analyze_curve([0, 20], [0], [5, 5])
    with pytest.raises(ValueError, match="successes must not exceed trials"):
        analyze_curve([0, 20], [0, 6], [5, 5])


def branch_outcomes(curves_successes, trials=N, episode_prefix="ep", steps=STEPS):
    """A valid branch outcomes table from {episode: successes per checkpoint} (first trials succeed)."""
    rows = []
    for e, successes in enumerate(curves_successes):
        for i, x in enumerate(successes):
            for t in range(trials):
                rows.append({
                    "campaign_id": "c1", "expert_id": "scripted", "state_id": f"{episode_prefix}{e}-{i}",
                    "source_episode_id": f"{episode_prefix}{e}", "source_policy": "pi0", "reset_id": e,
                    "slot": 0, "checkpoint_index": i, "checkpoint_step": steps[i], "trial_index": t,
                    "branch_seed": 1000 * i + t, "ladder_stage": 1 if t < 5 else (2 if t < 15 else 3),
                    "horizon": 240, "success": t < x, "steps_to_success": 50.0 if t < x else np.nan,
                    "termination": "success" if t < x else "timeout", "condition_id": "nominal",
                })
    return pd.DataFrame(rows)


def test_curve_table_aggregates_and_matches_statsmodels():
    table = branch_outcomes([[20, 15, 10, 0, 0]]).sample(frac=1.0, random_state=0)  # order must not matter
    curves = curve_table(table, tau=0.2)
    assert curves["checkpoint_index"].tolist() == [0, 1, 2, 3, 4]
    assert curves["successes"].tolist() == [20, 15, 10, 0, 0] and (curves["trials"] == 30).all()
    assert curves["state_id"].tolist() == [f"ep0-{i}" for i in range(5)]
    alpha = 2 * (1 - stats.norm.cdf(WILSON_Z))
    ref_lower, ref_upper = proportion_confint(curves["successes"], curves["trials"], alpha=alpha, method="wilson")
    np.testing.assert_allclose(curves["lower"], ref_lower, atol=1e-12)
    np.testing.assert_allclose(curves["upper"], ref_upper, atol=1e-12)
    assert curves["status"].tolist() == ["above", "above", "unresolved", "below", "below"]
    from kintsugi_stats.tables import validate_table

    validate_table(curves, "curves")  # the output satisfies its own schema


def test_curve_table_rejects_conflicts_and_duplicates():
    table = branch_outcomes([[1, 2]])
    bad_step = table.copy()
    bad_step.loc[0, "checkpoint_step"] = 5
    with pytest.raises(TableValidationError, match="column 'checkpoint_step' takes 2 values"):
        curve_table(bad_step)
    duplicated = pd.concat([table, table.iloc[[3]]], ignore_index=True)
    with pytest.raises(TableValidationError, match=r"duplicate key \['campaign_id', 'expert_id', 'state_id', 'trial_index'\]"):
        curve_table(duplicated)


def _random_history(n_episodes=127, seed=2026):
    """Seeded random curves (3–5 checkpoints, 30 trials each) with varied shapes: drops, rises, islands."""
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(n_episodes):
        m = int(rng.integers(3, 6))
        p = np.clip(np.cumsum(rng.normal(-0.12, 0.25, m)) + rng.uniform(0.3, 0.9), 0.0, 1.0)
        episodes.append(rng.binomial(N, p).tolist())
    return episodes


def _reference_summary(successes, tau, length=100):
    """Plain-loop reading of docs/method.md §2 / paper Sec. III with statsmodels' Wilson bounds (independent code)."""
    alpha = 2 * (1 - stats.norm.cdf(WILSON_Z))
    bounds = [proportion_confint(x, N, alpha=alpha, method="wilson") for x in successes]
    below = [upper < tau for _, upper in bounds]
    j_star = None
    for j in range(len(successes)):
        if all(below[j:]):
            j_star = j
            break
    localized = j_star is not None and j_star > 0
    above = [x / N >= tau for x in successes]
    crossings = sum(above[i] != above[i + 1] for i in range(len(above) - 1))
    rise = any(bounds[i + 1][0] > bounds[i][1] for i in range(len(bounds) - 1))
    island = any(above[i] and not all(above[:i]) for i in range(len(above)))
    position = STEPS[j_star] / length if localized else None
    return localized, island, rise, crossings, position


def test_structure_summary_matches_a_reference_loop_on_random_curves():
    episodes = _random_history()
    curves = curve_table(branch_outcomes(episodes))
    lengths = {f"ep{e}": 100 for e in range(len(episodes))}
    for tau in (0.2, 0.5):
        summary = structure_summary(curves, taus=(tau,), episode_lengths=lengths).iloc[0]
        reference = [_reference_summary(x, tau) for x in episodes]
        localized = sum(r[0] for r in reference)
        islands = sum(r[1] for r in reference)
        rises = sum(r[2] for r in reference)
        assert 10 < localized < 117 and 10 < islands < 117  # the random history exercises every case
        assert summary["n_episodes"] == 127
        assert summary["frontier_count"] == localized
        assert summary["frontier_pct"] == pytest.approx(100 * localized / 127)
        assert summary["island_count"] == islands and summary["non_monotone_count"] == rises
        assert summary["mean_crossings"] == pytest.approx(np.mean([r[3] for r in reference]))
        positions = [r[4] for r in reference if r[4] is not None]
        assert summary["frontier_position_median"] == pytest.approx(np.median(positions))
        assert summary["frontier_position_p5"] == pytest.approx(np.quantile(positions, 0.05))


def test_paper_structure_percentages_are_its_counts_over_127():
    from kintsugi_stats.paper import HISTORICAL_STRUCTURE as paper

    # Arithmetic on the paper's own counts (Sec. V-B): 77/127 = 60.6 %, 90/127 = 70.9 %, 96/127 = 75.6 %.
    assert round(100 * paper["frontier_count"] / paper["episodes"], 1) == paper["frontier_pct"]
    assert round(100 * paper["island_count"] / paper["episodes"], 1) == paper["island_pct"]
    assert round(100 * 96 / paper["episodes"], 1) == paper["non_monotone_pct"]


def _history():
    return branch_outcomes(_random_history())


def test_structure_summary_rows_per_tau_and_lengths_lookup():
    curves = curve_table(branch_outcomes([[20, 15, 10, 0, 0], [0, 0, 0]]))
    summary = structure_summary(curves, taus=(0.1, 0.2, 0.5))
    assert summary["tau"].tolist() == [0.1, 0.2, 0.5]
    # τ = 0.1: U(0/30) = 0.1135 ≥ 0.1 so nothing is below → no frontier anywhere (the paper's 0 at τ = 0.1)
    assert summary["frontier_count"].tolist()[0] == 0
    assert summary.loc[1, "frontier_count"] == 1 and summary.loc[1, "all_below_count"] == 1
    with pytest.raises(ValueError, match="no entry for source_episode_id 'ep1'"):
        summarize_curves(curves, episode_lengths={"ep0": 100})
    episodes = pd.DataFrame({"episode_id": ["ep0", "ep1"], "length_steps": [250, 250]})
    per_curve = summarize_curves(curves, tau=0.2, episode_lengths=episodes)
    assert per_curve.loc[0, "frontier_position"] == pytest.approx(60 / 250)


def test_cli_structure_prints_summary(tmp_path):
    from kintsugi_sim.cli import app

    path = write_table(_history(), tmp_path / "branch_outcomes.parquet", "branch_outcomes")
    result = CliRunner().invoke(app, ["stats", "structure", str(path), "--tau", "0.2"])
    assert result.exit_code == 0, result.output
    expected = sum(_reference_summary(x, 0.2)[0] for x in _random_history())
    assert "frontier_count" in result.output and str(expected) in result.output
    assert "batch_launches" in result.output
    broken = tmp_path / "broken.parquet"
    _history().drop(columns="success").to_parquet(broken)
    result = CliRunner().invoke(app, ["stats", "structure", str(broken)])
    assert result.exit_code == 2 and "missing required column(s) ['success']" in result.output


def test_paired_threshold_shift_counts_checkpoints_that_cross_tau():
    from kintsugi_stats.curves import paired_threshold_shift

    # episode ep0 (30 trials each): reference 30, 3, 0 → variant 30, 15, 6 (6/30 = τ exactly: not below);
    # episode ep1: reference 15, 9 → variant 3, 9; the variant's extra checkpoint 2 of ep1 has no pair.
    reference = curve_table(branch_outcomes([[30, 3, 0], [15, 9]]))
    variant = curve_table(branch_outcomes([[30, 15, 6], [3, 9, 0]]).assign(campaign_id="c2"))
    shift = paired_threshold_shift(reference, variant, tau=0.2)
    assert shift["source_episode_id"].tolist() == ["ep0", "ep1"]
    assert shift[["checkpoints", "below_reference", "below_variant", "lifted", "lowered"]].values.tolist() == [
        [3, 2, 0, 2, 0], [2, 0, 1, 0, 1]]
    np.testing.assert_allclose(shift["mean_p_hat_reference"], [(1 + 0.1 + 0) / 3, (0.5 + 0.3) / 2])
    np.testing.assert_allclose(shift["mean_p_hat_variant"], [(1 + 0.5 + 0.2) / 3, (0.1 + 0.3) / 2])


def test_paired_threshold_shift_refuses_unpaired_or_ambiguous_curves():
    from kintsugi_stats.curves import paired_threshold_shift

    reference = curve_table(branch_outcomes([[30, 3]]))
    with pytest.raises(ValueError, match="checkpoint_index 1: state_id 'ep0-1' in reference, 'other' in variant"):
        paired_threshold_shift(reference, reference.assign(state_id=["ep0-0", "other"]))
    with pytest.raises(ValueError, match="variant curves table has source_episode_id 'ep0' checkpoint_index 0 more"):
        paired_threshold_shift(reference, pd.concat([reference, reference.assign(campaign_id="c2")]))
    with pytest.raises(ValueError, match="no .* in common"):
        paired_threshold_shift(reference, reference.assign(source_episode_id="elsewhere"))
    with pytest.raises(ValueError, match=r"reference curves table is missing column\(s\) \['state_id'\]"):
        paired_threshold_shift(reference.drop(columns="state_id"), reference)
    with pytest.raises(ValueError, match="tau must be in"):
        paired_threshold_shift(reference, reference, tau=1.0)


def test_variance_explained_by_step_matches_statsmodels_anova_r_squared():
    import statsmodels.formula.api as smf

    from kintsugi_stats.curves import variance_explained_by_step

    episodes = _random_history(n_episodes=40, seed=7)
    curves = curve_table(branch_outcomes(episodes))
    frame = pd.DataFrame({"p": curves["successes"] / curves["trials"], "step": curves["checkpoint_step"]})
    # independent value: R² of an OLS of p̂ on the step as a categorical factor
    reference = smf.ols("p ~ C(step)", data=frame).fit().rsquared
    assert variance_explained_by_step(curves) == pytest.approx(reference, abs=1e-12)


def test_variance_explained_by_step_extremes_and_validation():
    from kintsugi_stats.curves import variance_explained_by_step

    # two episodes on the same schedule in time: the step explains everything
    same = curve_table(branch_outcomes([[30, 15, 0], [30, 15, 0]]))
    assert variance_explained_by_step(same) == pytest.approx(1.0)
    # mirrored episodes: every step has mean 0.5, the step explains nothing
    mirrored = curve_table(branch_outcomes([[30, 0], [0, 30]]))
    assert variance_explained_by_step(mirrored) == pytest.approx(0.0)
    # p̂ = 0.2 everywhere: no variance to explain
    assert np.isnan(variance_explained_by_step(curve_table(branch_outcomes([[6, 6]]))))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['checkpoint_step'\]"):
        variance_explained_by_step(same.drop(columns="checkpoint_step"))
    with pytest.raises(ValueError, match="no checkpoints"):
        variance_explained_by_step(same.iloc[:0])
    with pytest.raises(ValueError, match="trials < 1"):
        variance_explained_by_step(same.assign(trials=0))


def test_checkpoint_spread_counts_interior_and_at_or_above_states():
    from kintsugi_stats.curves import checkpoint_spread

    # p̂ = 1, 0.5, 0.2, 0 and 0.1, 0: interior 0.5, 0.2, 0.1; at or above τ = 0.2: 1, 0.5, 0.2
    curves = curve_table(branch_outcomes([[30, 15, 6, 0], [3, 0]]))
    spread = checkpoint_spread(curves, tau=0.2)
    assert spread["checkpoints"] == 6 and spread["trials"] == 6 * N
    assert spread["interior_count"] == 3 and spread["interior_pct"] == pytest.approx(50.0)
    assert spread["at_or_above_count"] == 3 and spread["at_or_above_pct"] == pytest.approx(50.0)
    assert spread["mean_p_hat"] == pytest.approx((1 + 0.5 + 0.2 + 0 + 0.1 + 0) / 6)
    # steps 0, 20 carry (1, 0.1) and (0.5, 0); steps 40, 60 one checkpoint each
    p = np.array([1, 0.5, 0.2, 0, 0.1, 0])
    means = np.array([0.55, 0.25, 0.2, 0, 0.55, 0.25])
    assert spread["step_variance_explained"] == pytest.approx(1 - np.sum((p - means) ** 2) / np.sum((p - p.mean()) ** 2))
    with pytest.raises(ValueError, match="tau must be in"):
        checkpoint_spread(curves, tau=0.0)


def test_clock_study_cuts_both_clocks_to_shared_failed_episodes():
    from kintsugi_stats.curves import clock_study

    # reference (30 trials per checkpoint): ep0 1, 0.1, 0 (localized frontier: U(0/30) < 0.2 ≤ U(3/30)),
    # ep1 0.5, 0.3 (none), ep2 only here; variant: ep0 1, 0.5, 0.2 and ep1 0.1, 0.3 (both none), x0 not asked for
    reference = branch_outcomes([[30, 3, 0], [15, 9], [0, 0]])
    variant = pd.concat([branch_outcomes([[30, 15, 6], [3, 9]]),
                         branch_outcomes([[5]], episode_prefix="x")]).assign(campaign_id="c2")
    lengths = {"ep0": 100, "ep1": 50, "ep2": 50}
    study = clock_study(reference, variant, {"ep0", "ep1", "ep2", "ep7"}, episode_lengths=lengths, tau=0.2,
                        names=("remaining", "fixed"))
    assert study.episode_ids == ["ep0", "ep1"]
    assert list(study.curves) == list(study.branches) == ["remaining", "fixed"]
    assert set(study.branches["fixed"]["source_episode_id"]) == {"ep0", "ep1"}
    summary = study.summary
    assert summary.index.tolist() == ["remaining", "fixed"]
    assert summary[["n_episodes", "frontier_count", "none_count", "checkpoints", "trials"]].values.tolist() == [
        [2, 1, 1, 5, 150], [2, 0, 2, 5, 150]]
    # by hand: p̂ = (1, 0.1, 0, 0.5, 0.3) and (1, 0.5, 0.2, 0.1, 0.3); trials pooled 57/150 and 63/150
    np.testing.assert_allclose(summary["mean_p_hat"], [1.9 / 5, 2.1 / 5])
    np.testing.assert_allclose(summary["at_or_above_pct"], [60.0, 80.0])
    np.testing.assert_allclose(summary["interior_pct"], [60.0, 80.0])
    np.testing.assert_allclose(summary["trial_success_pct"], [100 * 57 / 150, 100 * 63 / 150])
    assert np.isnan(summary.loc["fixed", "frontier_position_median"])
    # the structure columns are structure_summary's on each clock's own curves
    expected = structure_summary(curve_table(reference[reference["source_episode_id"] != "ep2"]), taus=(0.2,),
                                 episode_lengths=lengths).iloc[0]
    for column in ("frontier_count", "non_monotone_count", "island_count", "mean_crossings",
                   "frontier_position_median", "frontier_position_p5", "frontier_position_p95"):
        assert summary.loc["remaining", column] == pytest.approx(expected[column])


def test_clock_study_refuses_bad_input():
    from kintsugi_stats.curves import clock_study

    reference, variant = branch_outcomes([[30, 3]]), branch_outcomes([[3, 0]], episode_prefix="x")
    with pytest.raises(ValueError, match="no episode of episode_ids is in both"):
        clock_study(reference, variant, {"ep0", "x0"})
    with pytest.raises(ValueError, match="tau must be in"):
        clock_study(reference, reference, {"ep0"}, tau=1.0)
    with pytest.raises(ValueError, match="two different clock names"):
        clock_study(reference, reference, {"ep0"}, names=("a", "a"))
    with pytest.raises(ValueError, match=r"variant branch table is missing column\(s\) \['success'\]"):
        clock_study(reference, reference.drop(columns="success"), {"ep0"})
