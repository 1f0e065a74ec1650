"""The frontier-directed ladder rule in the branch engine (fake env, no MuJoCo).

On a small synthetic campaign it must reach the batch ladder's terminal frontiers and below / not-below
decisions with fewer trials, using only trials whose seeds and outcomes the batch campaign also has, and
resume like the other rules.
"""

from __future__ import annotations

import pandas as pd
import pytest

from kintsugi_sim.campaign import measure_recoverability
from kintsugi_sim.campaign_config import CampaignConfig
from kintsugi_sim.executors import SerialExecutor
from kintsugi_stats.ladder import frontier_decisions, frontier_from_decisions
from kintsugi_stats.ladder_replay import compare_with_full_ladder, full_ladder_frontiers, replay_ladder
from kintsugi_stats.tables import validate_table

from test_branch_fakes import FakeSnapshot, StopAfter, fake_env_factory, fake_expert_factory, fake_states

KEY = ["state_id", "trial_index"]


def run(states, rule, **runtime):
    config = CampaignConfig(budgets=(5, 15, 30), tau=0.2, expert="external", rule=rule, num_envs=3,
                            campaign_seed=3)
    runtime.setdefault("progress", False)
    return measure_recoverability(states, config, fake_expert_factory, env_factory=fake_env_factory,
                                  snapshot_loader=FakeSnapshot.from_bytes, **runtime)


@pytest.fixture(scope="module")
def states():
    return fake_states(n_episodes=6, n_checkpoints=8)


@pytest.fixture(scope="module")
def campaigns(states):
    return run(states, "batch"), run(states, "frontier")


def _counts(states, outcomes):
    agg = outcomes.groupby("state_id").agg(successes=("success", "sum"), trials=("success", "size"))
    counts = states[["state_id", "reset_id", "slot", "checkpoint_index", "eligible"]].merge(
        agg, left_on="state_id", right_index=True, how="left")
    counts[["successes", "trials"]] = counts[["successes", "trials"]].fillna(0).astype("int64")
    return counts


def test_frontier_campaign_uses_a_subset_of_the_batch_trials(campaigns):
    batch, frontier = campaigns
    assert 0 < len(frontier.outcomes) < len(batch.outcomes)
    same = frontier.outcomes[KEY + ["branch_seed", "success", "policy_steps"]].merge(
        batch.outcomes[KEY + ["branch_seed", "success", "policy_steps"]], on=KEY, suffixes=("", "_batch"))
    assert len(same) == len(frontier.outcomes)  # every frontier trial is one the batch ladder ran too
    for column in ("branch_seed", "success", "policy_steps"):
        assert (same[column] == same[f"{column}_batch"]).all()
    # ladder_stage holds the round: more rounds than ladder stages, each planned from earlier rounds only
    assert frontier.outcomes["ladder_stage"].max() > 3
    assert frontier.manifest["rule"] == "frontier"


def test_frontier_campaign_reaches_the_batch_frontiers_and_decisions(states, campaigns):
    batch, frontier = campaigns
    decisions = frontier_decisions(_counts(states, frontier.outcomes))
    assert not decisions["decision"].isin(["refine", "waiting"]).any()  # the walk finished
    own = frontier_from_decisions(decisions).sort_values(["reset_id", "slot"]).reset_index(drop=True)
    full = full_ladder_frontiers(_counts(states, batch.outcomes)).sort_values(["reset_id", "slot"])
    pd.testing.assert_frame_equal(own, full.reset_index(drop=True))
    assert set(full["frontier_status"]) & {"localized", "all_below"}, "no frontier to agree on"
    # the same answer from replaying the batch table without simulation
    replay = compare_with_full_ladder(replay_ladder(batch.outcomes, "frontier", tau=0.2), batch.outcomes)
    assert replay["trials"] == len(frontier.outcomes)
    assert replay["frontiers_agree"] == replay["episodes"] == 6
    assert replay["decisions_agree"] == replay["decided_states"] > 0


def test_frontier_campaign_record_is_a_valid_table(campaigns):
    _, frontier = campaigns
    validate_table(frontier.stages, "branch_campaigns")
    assert frontier.stages["ladder_stage"].tolist() == sorted(frontier.outcomes["ladder_stage"].unique())
    assert (frontier.stages["rule"] == "frontier").all()


def test_frontier_campaign_resumes_to_identical_rows(tmp_path, states, campaigns):
    _, frontier = campaigns
    with pytest.raises(KeyboardInterrupt):
        run(states, "frontier", store_dir=tmp_path, executor=StopAfter(SerialExecutor(), 4))
    resumed = run(states, "frontier", store_dir=tmp_path)
    assert resumed.resumed_trials > 0
    cols = [c for c in frontier.outcomes.columns if c != "campaign_id"]
    pd.testing.assert_frame_equal(resumed.outcomes[cols], frontier.outcomes[cols])
