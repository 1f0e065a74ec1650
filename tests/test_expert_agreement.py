"""Agreement of two experts: per-state metrics, per-episode frontiers and re-selected recovery starts.

Independent references: scipy.stats.spearmanr (rank correlation), statsmodels' cohens_kappa on the 2 × 2
table and the closed form κ = (p_o − p_e) / (1 − p_e), statsmodels' Wilson interval (proportion_confint),
hand-placed recovery depths, and the simulator-side selection itself
(``kintsugi_sim.recovery.select.select_recovery_starts``, which imports no simulator) run on other
campaigns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr
from statsmodels.stats.inter_rater import cohens_kappa
from statsmodels.stats.proportion import proportion_confint

from kintsugi_stats import Resampling
from kintsugi_stats.curves import curve_table
from kintsugi_stats.expert_agreement import (
    AGREEMENT_METRICS,
    episode_frontier_agreement,
    paired_curves,
    reselect_recovery_starts,
    starts_change_summary,
    state_agreement,
)

DATA = Path(__file__).resolve().parents[1] / "data"
TAU = 0.2


def _curves(successes, trials, episodes, checkpoints, expert="x", step=10):
    """A curves table of ``episodes × checkpoints`` states from flat count arrays (episode-major)."""
    n = episodes * checkpoints
    successes, trials = np.broadcast_to(successes, n), np.broadcast_to(trials, n)
    episode = np.repeat([f"e{k:02d}" for k in range(episodes)], checkpoints)
    index = np.tile(np.arange(checkpoints), episodes)
    return pd.DataFrame({
        "campaign_id": "c", "expert_id": expert, "source_episode_id": episode, "checkpoint_index": index,
        "checkpoint_step": index * step, "state_id": [f"{e}-{i}" for e, i in zip(episode, index)],
        "successes": np.asarray(successes, dtype=np.int64), "trials": np.asarray(trials, dtype=np.int64),
    })


def _wilson_below(x, n, tau=TAU):
    # Independent certified status: statsmodels' Wilson upper bound below tau.
    return np.array([proportion_confint(int(a), int(b), alpha=0.05, method="wilson")[1] < tau
                     for a, b in zip(x, n)])


def _kappa_closed_form(x: np.ndarray, y: np.ndarray) -> float:
    p_o = np.mean(x == y)
    p_e = x.mean() * y.mean() + (1 - x.mean()) * (1 - y.mean())
    return (p_o - p_e) / (1 - p_e)


@pytest.fixture(scope="module")
def two_experts():
    rng = np.random.default_rng(5)
    episodes, checkpoints = 12, 6
    trials_a = rng.choice([5, 15, 30], size=episodes * checkpoints)
    trials_b = rng.choice([5, 15, 30], size=episodes * checkpoints)
    p = rng.uniform(0, 1, size=episodes * checkpoints)
    succ_a = rng.binomial(trials_a, p)
    succ_b = rng.binomial(trials_b, np.clip(p + rng.normal(0, 0.3, p.size), 0, 1))
    return (_curves(succ_a, trials_a, episodes, checkpoints, "a"),
            _curves(succ_b, trials_b, episodes, checkpoints, "b"))


def test_point_estimates_match_scipy_statsmodels_and_the_closed_form(two_experts):
    curves_a, curves_b = two_experts
    result = state_agreement(curves_a, curves_b, tau=TAU, resampling=Resampling(n_resamples=200, rng=0))
    p_a = (curves_a["successes"] / curves_a["trials"]).to_numpy()
    p_b = (curves_b["successes"] / curves_b["trials"]).to_numpy()
    assert result.estimate("spearman") == pytest.approx(spearmanr(p_a, p_b).statistic, abs=1e-12)
    above_a, above_b = p_a >= TAU, p_b >= TAU
    table = pd.crosstab(above_a, above_b).to_numpy()
    assert result.estimate("kappa") == pytest.approx(cohens_kappa(table).kappa, abs=1e-12)
    assert result.estimate("kappa") == pytest.approx(_kappa_closed_form(above_a, above_b), abs=1e-12)
    assert result.estimate("agreement") == pytest.approx(np.mean(above_a == above_b))
    below_a = _wilson_below(curves_a["successes"], curves_a["trials"])
    below_b = _wilson_below(curves_b["successes"], curves_b["trials"])
    assert below_a.any() and below_b.any() and not below_a.all()
    certified = pd.crosstab(below_a, below_b).to_numpy()
    assert result.estimate("kappa_certified") == pytest.approx(cohens_kappa(certified).kappa, abs=1e-12)
    assert result.estimate("agreement_certified") == pytest.approx(np.mean(below_a == below_b))
    assert result.estimate("mad") == pytest.approx(np.mean(np.abs(p_a - p_b)))
    labels = result.labels.set_index(["split", "a", "b"])["states"]
    assert labels[("certified", "below", "below")] == int(np.sum(below_a & below_b))
    assert labels[("p_hat", "below tau", "at or above tau")] == int(np.sum(~above_a & above_b))
    assert list(result.table["metric"]) == list(AGREEMENT_METRICS)
    assert result.n_states == 72 and result.n_episodes == 12
    assert (result.table["lower"] <= result.table["estimate"]).all()
    assert (result.table["estimate"] <= result.table["upper"]).all()


def test_one_checkpoint_per_episode_makes_the_episode_bootstrap_the_state_bootstrap():
    rng = np.random.default_rng(2)
    n = 40
    x_a, x_b = rng.integers(0, 6, n), rng.integers(0, 6, n)
    curves_a, curves_b = _curves(x_a, 5, n, 1, "a"), _curves(x_b, 5, n, 1, "b")
    by_episode = state_agreement(curves_a, curves_b, unit="episode",
                                 resampling=Resampling(n_resamples=500, rng=9)).table
    by_state = state_agreement(curves_a, curves_b, unit="state", resampling=Resampling(n_resamples=500, rng=9)).table
    pd.testing.assert_frame_equal(by_episode.drop(columns="unit"), by_state.drop(columns="unit"))


def test_episode_bootstrap_is_wider_than_the_state_bootstrap_when_episodes_cluster():
    # Within each episode the second expert either copies the first expert's curve or reverses it, so the
    # agreement varies between episodes, not between states: treating 400 states as independent is too
    # narrow, resampling 20 episodes is not.
    rng = np.random.default_rng(11)
    episodes, checkpoints = 20, 20
    x_a = rng.integers(0, 31, episodes * checkpoints)
    flip = np.repeat(rng.random(episodes) < 0.5, checkpoints)
    x_b = np.where(flip, 30 - x_a, x_a)
    curves_a = _curves(x_a, 30, episodes, checkpoints, "a")
    curves_b = _curves(x_b, 30, episodes, checkpoints, "b")
    wide = state_agreement(curves_a, curves_b, unit="episode",
                           resampling=Resampling(n_resamples=1000, rng=1)).table.set_index("metric")
    narrow = state_agreement(curves_a, curves_b, unit="state",
                             resampling=Resampling(n_resamples=1000, rng=1)).table.set_index("metric")
    for metric in ("spearman", "kappa", "mad"):
        width = lambda t: t.at[metric, "upper"] - t.at[metric, "lower"]  # noqa: E731, B023
        assert width(wide) > 2 * width(narrow), metric


def test_constant_expert_is_named_and_bad_pairs_are_refused(two_experts):
    curves_a, _ = two_experts
    zero = curves_a.assign(successes=0, trials=30)
    result = state_agreement(curves_a, zero, resampling=Resampling(n_resamples=50, rng=0))
    table = result.table.set_index("metric")
    assert table.at["kappa", "estimate"] == pytest.approx(0.0, abs=1e-12)
    assert "by construction" in table.at["kappa", "note"]
    assert "undefined" in table.at["spearman", "note"]
    other = curves_a.assign(state_id=curves_a["state_id"] + "x")
    with pytest.raises(ValueError, match="not the same snapshot"):
        paired_curves(curves_a, other)
    with pytest.raises(ValueError, match="unit"):
        state_agreement(curves_a, curves_a, unit="trial")


# ------------------------------------------------------------------------------ frontiers


def test_episode_frontiers_and_below_stretch_starts_against_hand_built_curves():
    above, below = 30, 0  # 30/30: L = 0.886 ≥ τ; 0/30: U = 0.1135 < τ (Wilson)
    a = np.array([[above] * 3 + [below] * 5,    # e00: below from index 3 (step 30)
                  [above] * 4 + [below] * 4,    # e01: below from index 4 (step 40)
                  [above] * 6 + [below] * 2])   # e02: below from index 6 (step 60)
    b = np.array([[above] * 5 + [below] * 3,    # e00: below from index 5 (step 50): shift +20
                  [below] * 8,                  # e01: all below: stretch starts at step 0
                  [above] * 8])                 # e02: no terminal below stretch
    curves_a, curves_b = _curves(a.ravel(), 30, 3, 8, "a"), _curves(b.ravel(), 30, 3, 8, "b")
    out = episode_frontier_agreement(curves_a, curves_b, names=("a", "b")).set_index("source_episode_id")
    assert list(out["frontier_status_b"]) == ["localized", "all_below", "none"]
    assert out.at["e00", "frontier_shift_steps"] == 20 and not out.at["e00", "same_frontier"]
    np.testing.assert_array_equal(out["below_start_step_a"], [30, 40, 60])
    np.testing.assert_array_equal(out["below_start_step_b"].to_numpy()[:2], [50, 0])
    assert np.isnan(out.at["e02", "below_start_step_b"])
    np.testing.assert_array_equal(out["below_start_shift_steps"].to_numpy()[:2], [20, -40])
    assert np.isnan(out.at["e01", "frontier_shift_steps"])  # different statuses: no frontier shift
    same = episode_frontier_agreement(curves_a, curves_a)
    assert same["same_frontier"].all() and (same["below_start_shift_steps"] == 0).all()


# ------------------------------------------------------------------------------ recovery starts


@pytest.fixture(scope="module")
def corpus():
    needed = [DATA / "recovery" / "recovery_starts.parquet", DATA / "branch_outcomes_corpus.parquet",
              DATA / "source_corpus" / "snapshots.parquet"]
    if not all(p.is_file() for p in needed):
        pytest.skip("shipped corpus tables absent")
    from kintsugi_stats.tables import read_table

    starts = pd.read_parquet(DATA / "recovery" / "recovery_starts.parquet")
    outcomes = read_table(DATA / "branch_outcomes_corpus.parquet", "branch_outcomes")
    snapshots = pd.read_parquet(DATA / "source_corpus" / "snapshots.parquet",
                                columns=["state_id", "episode_id", "checkpoint_index", "checkpoint_step"])
    episodes = read_table(DATA / "source_corpus" / "source_episodes.parquet", "episodes")
    return starts, outcomes, snapshots, episodes


_COMPARED = ["variant", "source_episode_id", "state_id", "checkpoint_index", "start_step", "t_f", "source_tag",
             "start_kind"]


def test_the_reference_campaign_reselects_the_shipped_starts_unchanged(corpus):
    starts, outcomes, snapshots, episodes = corpus
    result = reselect_recovery_starts(starts, curve_table(outcomes), snapshots, episodes)
    got = result.starts_b.set_index("start_id")[_COMPARED].sort_index()
    want = starts.set_index("start_id")[_COMPARED].sort_index()
    pd.testing.assert_frame_equal(got, want, check_dtype=False)
    summary = starts_change_summary(result)
    assert (summary["not_selected"] == 0).all() and (summary["moved"] == 0).all()
    assert list(summary["starts"]) == [381, 381, 381, 384] and result.episodes["same_window"].all()


def _simulator_side_selection(outcomes, corpus_dir=DATA / "source_corpus"):
    from kintsugi_sim.recovery.select import load_source_corpus, select_recovery_starts

    episodes, traces, snapshots = load_source_corpus(corpus_dir)
    return select_recovery_starts(outcomes, episodes, traces, snapshots).starts


def _flipped(outcomes: pd.DataFrame) -> pd.DataFrame:
    """A second 'expert': in every third episode all trials at checkpoints 6–8 and from 15 on fail and those
    at 9–14 succeed — an island inside an earlier window that the selection must follow."""
    out = outcomes.copy()
    episodes = sorted(out["source_episode_id"].unique())[::3]
    mine = out["source_episode_id"].isin(episodes)
    index = out["checkpoint_index"]
    out.loc[mine & (index.between(6, 8) | (index >= 15)), "success"] = False
    out.loc[mine & index.between(9, 14), "success"] = True
    out["expert_id"] = "flipped"
    return out


@pytest.mark.parametrize("alternative", ["fixed_clock", "flipped"])
def test_reselection_equals_the_simulator_side_selection_on_another_campaign(corpus, alternative):
    starts, outcomes, snapshots, episodes = corpus
    if alternative == "fixed_clock":
        path = DATA / "branch_outcomes_corpus_clock_fixed.parquet"
        if not path.is_file():
            pytest.skip("fixed-clock campaign absent")
        other = pd.read_parquet(path)
    else:
        other = _flipped(outcomes)
    want = _simulator_side_selection(other).set_index("start_id")[_COMPARED].sort_index()
    result = reselect_recovery_starts(starts, curve_table(other), snapshots, episodes)
    got = result.starts_b.set_index("start_id")[_COMPARED].sort_index()
    pd.testing.assert_frame_equal(got, want, check_dtype=False)
    summary = starts_change_summary(result)
    assert summary["not_selected"].sum() > 0  # the alternative moves windows, so some starts change
    if alternative == "flipped":
        assert (want["start_kind"] == "island").sum() > (starts["start_kind"] == "island").sum()


def test_a_moved_frontier_moves_the_targeted_starts_as_placed_by_hand(corpus):
    starts, outcomes, snapshots, episodes = corpus
    episode = "teacher-s42-disturbed-seed104-nominal-r000-s10"
    reference = starts[(starts["source_episode_id"] == episode) & (starts["variant"] == "V3")]
    assert set(reference["t_dev"]) == {86} and set(reference["t_f"]) == {160}
    curve = curve_table(outcomes[outcomes["source_episode_id"] == episode])
    # Second expert: everything from step 130 on is 0/30 (certified below), everything before 30/30.
    curve = curve.assign(trials=30, successes=np.where(curve["checkpoint_step"] >= 130, 0, 30))
    result = reselect_recovery_starts(starts, curve, snapshots, episodes)
    # By hand: t = 86 + d (t_f − 86) snapped to the nearest checkpoint (every 10 steps) in [86, t_f]:
    # t_f = 160: 97.1 → 100, 123 → 120, 148.9 → 150;  t_f = 130: 92.6 → 90, 108 → 110, 123.4 → 120.
    assert list(reference.sort_values("start_id")["start_step"]) == [100, 120, 150]
    new = result.starts_b[result.starts_b["variant"] == "V3"].sort_values("start_id")
    assert list(new["start_step"]) == [90, 110, 120] and set(new["t_f"]) == {130}
    row = starts_change_summary(result).set_index("variant").loc["V3"]
    assert (row["starts"], row["not_selected"], row["moved"], row["episodes_changed"]) == (3, 2, 3, 1)


def test_change_summary_counts_and_wilson_intervals_match_statsmodels(corpus):
    starts, outcomes, snapshots, episodes = corpus
    result = reselect_recovery_starts(starts, curve_table(_flipped(outcomes)), snapshots, episodes)
    summary = starts_change_summary(result).set_index("variant")
    comparison = result.comparison
    for variant, row in summary.iterrows():
        sub = comparison[comparison["variant"] == variant]
        changed = (~sub["selected_b"]).groupby(sub["source_episode_id"]).any()
        assert row["episodes_changed"] == changed.sum() and row["episodes"] == len(changed)
        lower, upper = proportion_confint(int(changed.sum()), len(changed), alpha=0.05, method="wilson")
        assert row["lower"] == pytest.approx(lower, abs=1e-6) and row["upper"] == pytest.approx(upper, abs=1e-6)
        assert row["not_selected"] <= row["moved"] + (sub["variant"] == "V4").sum()
    with pytest.raises(ValueError, match="pass tau"):
        starts_change_summary(comparison)


def test_reselection_refuses_tables_that_do_not_fit(corpus):
    starts, outcomes, snapshots, episodes = corpus
    curves = curve_table(outcomes)
    with pytest.raises(ValueError, match="share no source_episode_id"):
        reselect_recovery_starts(starts, curves.assign(source_episode_id="other-" + curves["source_episode_id"]),
                                 snapshots, episodes)
    moved = starts.assign(start_step=starts["start_step"] + 1)
    with pytest.raises(ValueError, match="not that checkpoint"):
        reselect_recovery_starts(moved, curves, snapshots, episodes)
    with pytest.raises(KeyError, match="missing column"):
        reselect_recovery_starts(starts.drop(columns="target_depth"), curves, snapshots, episodes)
