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


# Templates for a 127-episode synthetic history (steps 0..80, episode length 100), built so that the
# τ = 0.2 counts equal the paper's: frontier 77, islands 90, separated rise 96 (DESIGN §5).
TEMPLATES = {
    # name: (successes, count, localized, island, rise, crossings)
    "localized_island_rise": ([20, 0, 15, 0, 0], 60),
    "localized_plain": ([20, 15, 10, 0, 0], 11),
    "none_island_rise": ([20, 0, 20], 30),
    "none_plain": ([20, 20, 20], 20),
    "localized_rise_only": ([10, 30, 0, 0], 6),
}


def _history():
    episodes = []
    for successes, count in TEMPLATES.values():
        episodes += [successes] * count
    return branch_outcomes(episodes)


def test_structure_summary_reproduces_paper_percentages():
    curves = curve_table(_history())
    lengths = {f"ep{e}": 100 for e in range(127)}
    summary = structure_summary(curves, taus=(0.2,), episode_lengths=lengths).iloc[0]
    assert summary["n_episodes"] == 127
    assert summary["frontier_count"] == 77 and round(summary["frontier_pct"], 1) == 60.6  # paper: 77 (60.6 %)
    assert summary["island_count"] == 90 and round(summary["island_pct"], 1) == 70.9  # paper: 90 (70.9 %)
    assert round(summary["non_monotone_pct"], 1) == 75.6  # paper: 75.6 % (96 / 127)
    # crossings by hand: 3, 1, 2, 0, 1 per template
    assert summary["mean_crossings"] == pytest.approx((60 * 3 + 11 * 1 + 30 * 2 + 0 + 6 * 1) / 127)
    positions = [0.6] * 71 + [0.4] * 6  # t_{j*} / 100 for the localized templates
    assert summary["frontier_position_median"] == pytest.approx(np.median(positions))
    assert summary["frontier_position_p5"] == pytest.approx(np.quantile(positions, 0.05))
    assert summary["frontier_position_p95"] == pytest.approx(np.quantile(positions, 0.95))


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
    assert "frontier_count" in result.output and "77" in result.output
    assert "batch_launches" in result.output
    broken = tmp_path / "broken.parquet"
    _history().drop(columns="success").to_parquet(broken)
    result = CliRunner().invoke(app, ["stats", "structure", str(broken)])
    assert result.exit_code == 1 and "missing required column(s) ['success']" in result.output
