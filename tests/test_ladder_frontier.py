"""Frontier-directed ladder rule and ladder replay on recorded outcomes."""

import numpy as np
import pandas as pd
import pytest
from statsmodels.stats.proportion import proportion_confint

from kintsugi_stats import plan_next_stage
from kintsugi_stats.ladder import frontier_decisions, frontier_from_decisions
from kintsugi_stats.ladder_replay import (
    compare_trials,
    compare_with_full_ladder,
    full_ladder_frontiers,
    ladder_run_from_outcomes,
    replay_ladder,
)


def curve_counts(pairs, reset_id=0, slot=0):
    """One curve: checkpoint i has pairs[i] = (successes, trials)."""
    return pd.DataFrame({
        "state_id": [f"r{reset_id}s{slot}c{i}" for i in range(len(pairs))],
        "reset_id": reset_id, "checkpoint_index": list(range(len(pairs))), "slot": slot, "eligible": True,
        "successes": [x for x, _ in pairs], "trials": [n for _, n in pairs],
    })


def test_wilson_bounds_behind_the_decisions():
    # statsmodels' Wilson interval (independent of kintsugi_stats): 2/30 can never be below τ = 0.2,
    # 1/30 can, and 0/15 cannot yet (so at τ = 0.2 "below" needs the last budget of 5 → 15 → 30).
    assert proportion_confint(2, 30, alpha=0.05, method="wilson")[1] > 0.2
    assert proportion_confint(1, 30, alpha=0.05, method="wilson")[1] < 0.2
    assert proportion_confint(0, 15, alpha=0.05, method="wilson")[1] > 0.2


def test_decisions_walk_back_from_the_terminal_checkpoint():
    # checkpoint: 0 (5/5 above), 1 (2/5 unresolved but cannot become below), 2 and 3 (0/30 below)
    decisions = frontier_decisions(curve_counts([(5, 5), (2, 5), (0, 30), (0, 30)]))
    assert decisions["decision"].tolist() == ["not_needed", "not_below", "below", "below"]
    frontier = frontier_from_decisions(decisions)
    assert frontier[["frontier_status", "frontier_checkpoint"]].iloc[0].tolist() == ["localized", 2]
    # 1/15 can still become below at 30 (1/30), so it is refined, not settled
    open_one = frontier_decisions(curve_counts([(5, 5), (1, 15), (0, 30)]))
    assert open_one["decision"].tolist() == ["not_below", "refine", "below"]


def test_lookahead_bounds_the_states_refined_per_curve():
    counts = curve_counts([(0, 0)] * 6)
    for lookahead in (1, 2, 4):
        decisions = frontier_decisions(counts, lookahead=lookahead)["decision"].tolist()
        assert decisions == ["waiting"] * (6 - lookahead) + ["refine"] * lookahead
    plan = plan_next_stage(counts, rule="frontier", lookahead=2)
    assert plan["checkpoint_index"].tolist() == [4, 5] and (plan["target_trials"] == 5).all()
    with pytest.raises(ValueError, match="lookahead must be an integer >= 1"):
        frontier_decisions(counts, lookahead=0)


def test_terminal_not_below_means_no_frontier_and_nothing_else_needed():
    decisions = frontier_decisions(curve_counts([(0, 0), (1, 5), (4, 5)]))
    assert decisions["decision"].tolist() == ["not_needed", "not_needed", "not_below"]
    assert frontier_from_decisions(decisions)["frontier_status"].iloc[0] == "none"
    all_below = frontier_decisions(curve_counts([(0, 30), (1, 30)]))
    assert frontier_from_decisions(all_below)["frontier_status"].iloc[0] == "all_below"
    with pytest.raises(ValueError, match="frontier walk not finished"):
        frontier_from_decisions(frontier_decisions(curve_counts([(0, 5), (0, 30)])))


def test_one_round_moves_states_to_different_ladder_positions():
    counts = pd.concat([curve_counts([(0, 0), (0, 15)], slot=0), curve_counts([(0, 0), (0, 5)], slot=1)])
    plan = plan_next_stage(counts, rule="frontier", lookahead=1)
    assert sorted(plan["stage"].tolist()) == [2, 3]


def synthetic_campaign(rng, episodes=30, checkpoints=12):
    """Recorded outcomes: 30 pre-drawn trials per state from curves with drops, rises and islands."""
    rows = []
    for episode in range(episodes):
        frontier = rng.integers(0, checkpoints + 1)
        p = np.where(np.arange(checkpoints) < frontier, rng.uniform(0.05, 0.9, checkpoints),
                     rng.uniform(0.0, 0.04, checkpoints))
        # islands and dips before the frontier; sometimes a terminal checkpoint that is not below
        p[rng.random(checkpoints) < 0.2] *= 0.2
        if rng.random() < 0.15:
            p[-1] = rng.uniform(0.1, 0.5)
        for checkpoint in range(checkpoints):
            outcomes = rng.random(30) < p[checkpoint]
            for trial, success in enumerate(outcomes):
                rows.append({"state_id": f"e{episode}c{checkpoint}", "reset_id": episode // 4, "slot": episode % 4,
                             "checkpoint_index": checkpoint, "trial_index": trial, "success": bool(success)})
    return pd.DataFrame(rows)


def full_ladder_table(pool, rule, tau, budgets=(5, 15, 30)):
    """The rows a full ladder of ``rule`` would record on the pre-drawn pool (its used trial prefixes)."""
    used = replay_ladder(pool, rule, budgets, tau).counts.set_index("state_id")["trials"]
    return pool[pool["trial_index"] < pool["state_id"].map(used)].reset_index(drop=True)


@pytest.mark.parametrize("lookahead", [1, 3])
def test_frontier_rule_agrees_with_batch_ladder_at_tau_02_with_fewer_trials(lookahead):
    rng = np.random.default_rng(20261214)
    full = full_ladder_table(synthetic_campaign(rng), "batch", 0.2)
    replay = replay_ladder(full, "frontier", tau=0.2, lookahead=lookahead)
    result = compare_with_full_ladder(replay, full, tau=0.2)
    assert result["episodes"] == 30 and result["frontiers_agree"] == 30
    assert result["decided_states"] > 0 and result["decisions_agree"] == result["decided_states"]
    assert result["trials"] < result["full_trials"]
    # the frontiers of both sides span the three kinds, so the agreement is not vacuous
    kinds = full_ladder_frontiers(replay_ladder(full, "batch", tau=0.2).counts)["frontier_status"]
    assert set(kinds) >= {"localized", "none"}


def test_frontier_rule_agrees_with_per_slot_ladder_where_below_comes_early():
    # τ = 0.5: 0/5 is already below (statsmodels Wilson U = 0.434), so compare with the per-slot ladder.
    assert proportion_confint(0, 5, alpha=0.05, method="wilson")[1] < 0.5
    rng = np.random.default_rng(7)
    full = full_ladder_table(synthetic_campaign(rng), "per_slot", 0.5)
    result = compare_with_full_ladder(replay_ladder(full, "frontier", tau=0.5), full, tau=0.5)
    assert result["frontiers_agree"] == result["episodes"] == 30
    assert result["decisions_agree"] == result["decided_states"]


def test_replay_refuses_a_rule_the_table_cannot_score():
    rng = np.random.default_rng(3)
    pool = synthetic_campaign(rng, episodes=4, checkpoints=4)
    five_only = pool[pool["trial_index"] < 5]
    with pytest.raises(ValueError, match="records only 5"):
        replay_ladder(five_only, "batch", tau=0.2)
    gap = pool[pool["trial_index"] != 2]
    with pytest.raises(ValueError, match="trial_index values must be 0..n-1"):
        replay_ladder(gap, "batch", tau=0.2)


def test_batch_replay_reproduces_the_table_it_came_from():
    rng = np.random.default_rng(11)
    full = full_ladder_table(synthetic_campaign(rng, episodes=8), "batch", 0.2)
    replay = replay_ladder(full, "batch", tau=0.2)
    assert replay.trials == len(full) and replay.rounds <= 3
    assert compare_with_full_ladder(replay, full)["status_agree"] == replay.counts.shape[0]


def test_replay_plans_account_for_every_trial_and_launch():
    rng = np.random.default_rng(5)
    full = full_ladder_table(synthetic_campaign(rng, episodes=8), "batch", 0.2)
    full["ladder_stage"] = 1 + np.searchsorted([5, 15], full["trial_index"], side="right")
    full["policy_steps"] = 10
    replay = replay_ladder(full, "frontier", tau=0.2, lookahead=2)
    plans = replay.plans
    assert int((plans["target_trials"] - plans["current_trials"]).sum()) == replay.trials
    assert not plans.duplicated(["round", "state_id"]).any()
    assert plans["round"].max() == replay.rounds == len(replay.trials_per_round)
    assert replay.launches() == len(plans[["reset_id", "checkpoint_index", "round"]].drop_duplicates())
    result = compare_with_full_ladder(replay, full)
    # batch launches of the full ladder: distinct (reset, checkpoint, stage) of the recorded rows
    assert result["full_launches"] == len(full[["reset_id", "checkpoint_index", "ladder_stage"]].drop_duplicates())
    assert result["policy_steps"] == 10 * replay.trials and result["full_policy_steps"] == 10 * len(full)


def test_repeated_checkpoint_in_a_curve_is_refused():
    counts = pd.concat([curve_counts([(0, 0)]), curve_counts([(0, 0)]).assign(state_id="other")])
    with pytest.raises(ValueError, match="curve reset_id=0, slot=0 has checkpoint_index 0 more than once"):
        frontier_decisions(counts)


def run_table(checkpoint_trials):
    """A frontier campaign's rows for one curve: checkpoint → list of (round, successes in that round, trials)."""
    rows = []
    for checkpoint, rounds in checkpoint_trials.items():
        trial = 0
        for round_, successes, trials in rounds:
            for k in range(trials):
                rows.append({"state_id": f"r0s0c{checkpoint}", "trial_index": trial, "success": k < successes,
                             "ladder_stage": round_, "branch_seed": 1000 * checkpoint + trial,
                             "steps_to_success": 7.0 if k < successes else np.nan,
                             "termination": "success" if k < successes else "timeout", "policy_steps": 40})
                trial += 1
    return pd.DataFrame(rows)


def test_run_table_becomes_the_ladder_run_it_records():
    # lookahead 2: round 1 measures both checkpoints (5 trials); 5/5 settles checkpoint 0 as not-below,
    # 0/5 at checkpoint 1 is refined to 15 (round 2) and 30 (round 3); checkpoint 2 is never measured.
    states = curve_counts([(0, 0)] * 3)[["state_id", "reset_id", "slot", "checkpoint_index"]]
    outcomes = run_table({1: [(1, 5, 5)], 2: [(1, 0, 5), (2, 0, 10), (3, 0, 15)]})
    run = ladder_run_from_outcomes(outcomes, states, "frontier", tau=0.2, lookahead=2)
    assert run.counts["trials"].tolist() == [0, 5, 30]
    assert run.counts["decision"].tolist() == ["not_needed", "not_below", "below"]
    assert run.rounds == 3 and run.trials_per_round == (10, 10, 15) and run.trials == 35
    assert run.plans[["round", "state_id", "current_trials", "target_trials"]].values.tolist() == [
        [1, "r0s0c1", 0, 5], [1, "r0s0c2", 0, 5], [2, "r0s0c2", 5, 15], [3, "r0s0c2", 15, 30]]
    assert run.launches() == 4  # (checkpoint, round): (1, 1), (2, 1), (2, 2), (2, 3)
    frontier = frontier_from_decisions(run.counts)
    assert frontier[["frontier_status", "frontier_checkpoint"]].iloc[0].tolist() == ["localized", 2]
    # the full ladder on the same states: checkpoint 0 (4/30) and 1 (30/30) not below, 2 (0/30) below
    full = run_table({0: [(1, 4, 30)], 1: [(1, 30, 30)], 2: [(1, 0, 30)]}).assign(
        reset_id=0, slot=0, checkpoint_index=lambda f: f["state_id"].str[-1].astype(int))
    result = compare_with_full_ladder(run, full, tau=0.2)
    assert (result["trials"], result["full_trials"], result["frontiers_agree"], result["decisions_agree"],
            result["decided_states"]) == (35, 90, 1, 2, 2)


def test_run_table_agrees_with_its_replay_on_a_synthetic_campaign():
    rng = np.random.default_rng(12)
    full = full_ladder_table(synthetic_campaign(rng, episodes=10), "batch", 0.2)
    replay = replay_ladder(full, "frontier", tau=0.2, lookahead=2)
    # the rows a real frontier campaign would write: each planned round's new trial indices, stage = round
    rows = []
    for plan in replay.plans.itertuples():
        rows += [(plan.state_id, trial, plan.round) for trial in range(plan.current_trials, plan.target_trials)]
    outcomes = (pd.DataFrame(rows, columns=["state_id", "trial_index", "ladder_stage"])
                .merge(full[["state_id", "trial_index", "success"]], on=["state_id", "trial_index"]))
    states = full.drop_duplicates("state_id")
    run = ladder_run_from_outcomes(outcomes, states, "frontier", tau=0.2, lookahead=2)
    merged = run.counts.merge(replay.counts, on="state_id", suffixes=("_run", "_replay"))
    assert len(merged) == states.shape[0] and (merged["trials_run"] == merged["trials_replay"]).all()
    assert (merged["decision_run"] == merged["decision_replay"]).all()
    assert run.trials_per_round == replay.trials_per_round and run.launches() == replay.launches()
    assert compare_with_full_ladder(run, full) == compare_with_full_ladder(replay, full)


def test_run_table_errors_name_the_problem():
    states = curve_counts([(0, 0)] * 3)[["state_id", "reset_id", "slot", "checkpoint_index"]]
    finished = run_table({1: [(1, 5, 5)], 2: [(1, 0, 5), (2, 0, 10), (3, 0, 15)]})
    with pytest.raises(ValueError, match="frontier walk not finished"):
        ladder_run_from_outcomes(finished[finished["ladder_stage"] < 3], states, "frontier")
    with pytest.raises(ValueError, match="'elsewhere', which is not in states"):
        ladder_run_from_outcomes(pd.concat([finished, finished.iloc[:1].assign(state_id="elsewhere")]), states,
                                 "frontier")
    with pytest.raises(ValueError, match="trial_index values must be 0..n-1"):
        ladder_run_from_outcomes(finished[finished["trial_index"] != 3], states, "frontier")
    with pytest.raises(ValueError, match=r"missing column\(s\) \['ladder_stage'\]"):
        ladder_run_from_outcomes(finished.drop(columns="ladder_stage"), states, "frontier")


def test_compare_trials_counts_each_differing_column():
    reference = run_table({0: [(1, 2, 5)], 1: [(1, 0, 5)]})
    same = compare_trials(reference.iloc[:6], reference)
    assert same.identical and (same.measured, same.found, same.missing) == (6, 6, 0)
    assert same.mismatches == {c: 0 for c in ("branch_seed", "success", "steps_to_success", "termination",
                                              "policy_steps")}  # NaN steps_to_success equal NaN
    changed = reference.copy()
    changed.loc[0, "success"] = False  # one outcome flipped, its steps_to_success left at 7.0
    changed.loc[7, "policy_steps"] = 41
    extra = pd.DataFrame([{**changed.iloc[0].to_dict(), "trial_index": 99}])
    result = compare_trials(pd.concat([changed, extra], ignore_index=True), reference)
    assert (result.measured, result.found, result.missing) == (11, 10, 1) and not result.identical
    assert result.mismatches["success"] == 1 and result.mismatches["policy_steps"] == 1
    assert result.mismatches["steps_to_success"] == 0 and result.mismatches["termination"] == 0
    assert result.differing[["state_id", "trial_index"]].values.tolist() == [["r0s0c0", 0], ["r0s0c1", 2]]
    assert result.differing.loc[1, "policy_steps_reference"] == 40


def test_compare_trials_refuses_repeated_trials_and_missing_columns():
    table = run_table({0: [(1, 2, 5)]})
    with pytest.raises(ValueError, match=r"measured table has \(state_id, trial_index\) = \('r0s0c0', 0\)"):
        compare_trials(pd.concat([table, table.iloc[:1]]), table)
    with pytest.raises(ValueError, match=r"reference table is missing column\(s\) \['termination'\]"):
        compare_trials(table, table.drop(columns="termination"))
