"""Ladder planning: batch (paper), per-slot and anytime-valid rules."""

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import plan_next_stage
from kintsugi_stats.intervals import WILSON_Z
from kintsugi_stats.ladder import ladder_cost


def make_counts(successes, trials, eligible=None, batches=None):
    """States s0, s1, ...; batches given as reset_id per state (checkpoint_index 0)."""
    n = len(successes)
    batches = batches if batches is not None else [0] * n
    return pd.DataFrame({
        "state_id": [f"s{i}" for i in range(n)],
        "reset_id": batches,
        "checkpoint_index": [0] * n,
        "slot": list(range(n)),
        "eligible": eligible if eligible is not None else [True] * n,
        "successes": successes,
        "trials": trials,
    })


def test_stage_one_runs_every_eligible_state():
    counts = make_counts([0] * 4, [0] * 4, eligible=[True, True, False, True], batches=[0, 0, 1, 1])
    plan = plan_next_stage(counts)
    assert plan["state_id"].tolist() == ["s0", "s1", "s3"]
    assert (plan["target_trials"] == 5).all() and (plan["new_trials"] == 5).all()
    assert (plan["stage"] == 1).all() and (plan["status"] == "unmeasured").all()


def test_batch_rule_refines_whole_batch_per_slot_only_unresolved():
    # Batch 0: 2/5 is unresolved (L = 0.118 < 0.2 ≤ U), 5/5 above; batch 1: 3/5 and 4/5 both above
    # (Wilson L(3, 5) = 0.231 ≥ 0.2; statsmodels proportion_confint(3, 5, method="wilson") agrees).
    counts = make_counts([2, 5, 3, 4], [5] * 4, batches=[0, 0, 1, 1])
    batch = plan_next_stage(counts, rule="batch")
    per_slot = plan_next_stage(counts, rule="per_slot")
    assert batch["state_id"].tolist() == ["s0", "s1"]  # the whole batch 0, including the resolved 5/5
    assert per_slot["state_id"].tolist() == ["s0"]
    assert (batch["current_trials"] == 5).all() and (batch["target_trials"] == 15).all()
    assert (batch["new_trials"] == 10).all() and (batch["stage"] == 2).all()
    assert batch.set_index("state_id").loc["s1", "status"] == "above"


def test_zero_of_fifteen_is_unresolved_and_goes_to_thirty():
    # Wilson U(0, 15) = z²/(15 + z²) = 0.2039 > 0.2 (closed form), so 0/15 must be refined to 30.
    assert WILSON_Z**2 / (15 + WILSON_Z**2) > 0.2
    plan = plan_next_stage(make_counts([0], [15]))
    assert plan[["current_trials", "target_trials", "new_trials", "stage"]].iloc[0].tolist() == [15, 30, 15, 3]
    # at 30 the ladder is finished whatever the status
    assert plan_next_stage(make_counts([6], [30])).empty


def test_anytime_rule_uses_sequence_and_stops_early():
    budgets = (5, 10, 15, 20, 25, 30)
    # 0/30: mixture U = 1 − (0.05/31)^(1/30) = 0.193 < 0.2 → below: nothing left to run
    assert plan_next_stage(make_counts([0], [30]), budgets=budgets, rule="anytime").empty
    # 0/25: U = 1 − (0.05/26)^(1/25) = 0.2227 ≥ 0.2 → one more look at 30
    plan = plan_next_stage(make_counts([0], [25]), budgets=budgets, rule="anytime")
    assert plan["target_trials"].tolist() == [30]
    # 10/10 is above at once under the mixture (L = (0.05/11)^(1/10) = 0.58)
    assert plan_next_stage(make_counts([10], [10]), budgets=budgets, rule="anytime").empty
    with pytest.raises(ValueError, match="rule='anytime' needs the time-uniform method 'beta_binomial'"):
        plan_next_stage(make_counts([0], [5]), rule="anytime", method="wilson")


def _run_ladder(p, rule, outcomes, budgets=(5, 15, 30), batches=None):
    """Drive plan_next_stage with pre-drawn outcomes (state i's j-th trial is outcomes[i, j])."""
    counts = make_counts([0] * len(p), [0] * len(p), batches=batches)
    stages = 0
    while True:
        plan = plan_next_stage(counts, budgets=budgets, rule=rule)
        if plan.empty:
            return counts, stages
        stages += 1
        assert plan["stage"].nunique() == 1  # a synchronized ladder plans one stage at a time
        for row in plan.itertuples():
            i = int(row.state_id[1:])
            counts.loc[i, "successes"] = int(outcomes[i, : row.target_trials].sum())
            counts.loc[i, "trials"] = row.target_trials


def test_full_ladder_batch_spends_at_least_per_slot_on_the_same_outcomes():
    rng = np.random.default_rng(2024)
    p = rng.uniform(0, 0.6, size=24)
    outcomes = (rng.random((24, 30)) < p[:, None]).astype(int)
    batches = np.repeat(np.arange(6), 4).tolist()
    batch_counts, batch_stages = _run_ladder(p, "batch", outcomes, batches=batches)
    slot_counts, slot_stages = _run_ladder(p, "per_slot", outcomes, batches=batches)
    assert batch_stages <= 3 and slot_stages <= 3
    assert set(batch_counts["trials"]) <= {5, 15, 30}
    assert np.all(batch_counts["trials"].to_numpy() >= slot_counts["trials"].to_numpy())
    # within a batch the batch rule keeps every eligible slot in step
    assert (batch_counts.groupby("reset_id")["trials"].nunique() == 1).all()
    # a per-slot state stops exactly when it is resolved or at 30 (re-check by the Wilson rule)
    from kintsugi_stats import threshold_status

    status = threshold_status(slot_counts["successes"], slot_counts["trials"], 0.2)
    stopped_early = slot_counts["trials"].to_numpy() < 30
    assert np.all(status[stopped_early] != "unresolved")


def test_ladder_errors():
    with pytest.raises(ValueError, match=r"duplicate state_id values \['s0'\] at rows \[0, 1\]"):
        plan_next_stage(make_counts([0, 0], [5, 5]).assign(state_id=["s0", "s0"]))
    with pytest.raises(ValueError, match=r"trials not on the ladder \(0, 5, 15, 30\): values \[7\] at rows \[1\]"):
        plan_next_stage(make_counts([0, 0], [5, 7]))
    with pytest.raises(ValueError, match=r"successes > trials at rows \[0\]"):
        plan_next_stage(make_counts([6], [5]))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['eligible'\]"):
        plan_next_stage(make_counts([0], [5]).drop(columns="eligible"))
    with pytest.raises(ValueError, match="has eligible states at 5 and 15 trials"):
        plan_next_stage(make_counts([0, 0], [5, 15]), rule="batch")
    with pytest.raises(ValueError, match="unknown ladder rule 'greedy'"):
        plan_next_stage(make_counts([0], [5]), rule="greedy")
    with pytest.raises(ValueError, match="strictly increasing"):
        plan_next_stage(make_counts([0], [5]), budgets=(15, 5))


def test_ladder_cost_counts_launches():
    outcomes = pd.DataFrame({
        "state_id": ["a"] * 5 + ["b"] * 5 + ["a"] * 10,
        "reset_id": [0] * 20,
        "checkpoint_index": [0] * 20,
        "ladder_stage": [1] * 10 + [2] * 10,
        "policy_steps": [100] * 20,
    })
    cost = ladder_cost(outcomes).set_index("ladder_stage")
    assert cost.loc["1", "trials"] == 10 and cost.loc["1", "batch_launches"] == 1
    assert cost.loc["total", "trials"] == 20 and cost.loc["total", "states"] == 2
    assert cost.loc["total", "batch_launches"] == 2
    assert cost.loc["total", "simulated_s"] == pytest.approx(20 * 100 * 0.02)
