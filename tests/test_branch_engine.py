"""The adaptive restore-and-branch engine on a tiny deterministic fake env (no MuJoCo).

Checks: ladder stage counts against an independent Wilson computation (statsmodels) and an independent
beta-binomial mixture (scipy), refinement only where the rule says, seeds from the schedule and never
reused, single-trial replay, resume after an in-process stop and after a real SIGKILL, duplicate and
missing trials detected, 1 worker vs 2 processes vs Ray identical.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.special import betaln
from statsmodels.stats.proportion import proportion_confint

from kintsugi_sim.campaign import BRANCH_OUTCOME_COLUMNS, measure_recoverability, replay_trial
from kintsugi_sim.campaign_config import CampaignConfig
from kintsugi_sim.executors import LocalPoolExecutor
from kintsugi_sim.seeds import branch_seeds
from kintsugi_sim.store import StoreIntegrityError

from test_branch_fakes import FakeSnapshot, StopAfter, fake_env_factory, fake_expert_factory, fake_states

TAU = 0.2
BUDGETS = (5, 15, 30)


_RUNTIME = ("store_dir", "executor", "progress", "campaign_id")


def config(**kw) -> CampaignConfig:
    kw.setdefault("num_envs", 3)
    return CampaignConfig(budgets=BUDGETS, tau=TAU, expert="external", **kw)


def run(states, **kw):
    """The campaign on the fakes; ``kw`` holds CampaignConfig fields and the engine's runtime arguments."""
    runtime = {k: kw.pop(k) for k in _RUNTIME if k in kw}
    runtime.setdefault("progress", False)
    return measure_recoverability(states, config(**kw), fake_expert_factory, env_factory=fake_env_factory,
                                  snapshot_loader=FakeSnapshot.from_bytes, **runtime)


def run_stopped(states, units, **kw):
    from kintsugi_sim.executors import SerialExecutor

    with pytest.raises(KeyboardInterrupt):
        run(states, executor=StopAfter(SerialExecutor(), units), **kw)


@pytest.fixture(scope="module")
def states():
    return fake_states()


@pytest.fixture(scope="module")
def batch_campaign(states):
    return run(states, campaign_seed=3)


def _wilson_status(x, n, tau=TAU):
    # Independent reference: statsmodels' Wilson interval (z = 1.959964; the paper uses 1.95996).
    lo, hi = proportion_confint(x, n, alpha=0.05, method="wilson")
    return "below" if hi < tau else ("above" if lo >= tau else "unresolved")


def _bb_status(x, n, tau=TAU, alpha=0.05):
    # Independent reference: Beta(1,1)-binomial mixture martingale M(tau) = B(x+1, n-x+1) / (tau^x (1-tau)^(n-x))
    # (Robbins' mixture; the confidence sequence is {p : M(p) < 1/alpha}).
    log_m = betaln(x + 1, n - x + 1) - (x * np.log(tau) + (n - x) * np.log1p(-tau))
    if log_m < np.log(1 / alpha):
        return "unresolved"
    return "below" if x / n < tau else "above"


def _expected_totals(outcomes: pd.DataFrame, states: pd.DataFrame, rule: str) -> pd.Series:
    """Walk the ladder with the table's own prefix outcomes and an independent status rule."""
    status_fn = _bb_status if rule == "anytime" else _wilson_status
    totals = pd.Series(BUDGETS[0], index=states["state_id"])
    for budget, next_budget in zip(BUDGETS, BUDGETS[1:]):
        at_level = totals[totals == budget].index
        prefix = outcomes[outcomes["state_id"].isin(at_level) & (outcomes["trial_index"] < budget)]
        x = prefix.groupby("state_id")["success"].sum()
        status = pd.Series({s: status_fn(int(x[s]), budget) for s in at_level})
        unresolved = status == "unresolved"
        if rule == "batch":
            key = states.set_index("state_id").loc[at_level, ["reset_id", "checkpoint_index"]]
            batch_needs = unresolved.groupby([key["reset_id"], key["checkpoint_index"]]).transform("any")
            unresolved = batch_needs
        totals[unresolved[unresolved].index] = next_budget
    return totals


@pytest.mark.parametrize("rule", ["batch", "per_slot", "anytime"])
def test_ladder_stage_counts_follow_the_rule(states, batch_campaign, rule):
    result = batch_campaign if rule == "batch" else run(states, campaign_seed=3, rule=rule)
    out = result.outcomes
    got = out.groupby("state_id")["trial_index"].agg(["size", "max"])
    expected = _expected_totals(out, states, rule)
    assert (got["size"] == expected.loc[got.index]).all()
    assert (got["max"] == got["size"] - 1).all()  # indices contiguous from 0
    # Every stage was actually exercised, so the check above is not vacuous.
    assert set(got["size"]) == {5, 15, 30}
    # ladder_stage column: trials 0-4 stage 1, 5-14 stage 2, 15-29 stage 3.
    stage = np.searchsorted(np.array(BUDGETS), out["trial_index"].to_numpy(), side="right") + 1
    assert np.array_equal(out["ladder_stage"].to_numpy(), stage)


def test_batch_rule_refines_whole_batches_and_per_slot_only_unresolved(states, batch_campaign):
    per_slot = run(states, campaign_seed=3, rule="per_slot").outcomes
    totals_batch = batch_campaign.outcomes.groupby("state_id").size()
    totals_slot = per_slot.groupby("state_id").size()
    # Same seeds: the first 5 trials of every state are identical between the rules ...
    first = lambda t: t[t["trial_index"] < 5].reset_index(drop=True)  # noqa: E731
    pd.testing.assert_frame_equal(first(batch_campaign.outcomes).drop(columns="campaign_id"),
                                  first(per_slot).drop(columns="campaign_id"))
    # ... and the batch rule never runs fewer trials on a state than the per-slot rule.
    assert (totals_batch >= totals_slot.loc[totals_batch.index]).all()
    assert totals_batch.sum() > totals_slot.sum()
    meta = states.set_index("state_id")
    in_batch = totals_batch.groupby([meta.loc[totals_batch.index, "reset_id"],
                                     meta.loc[totals_batch.index, "checkpoint_index"]]).nunique()
    assert (in_batch == 1).all()  # a batch's states stay in step


def test_rows_have_schedule_seeds_no_reuse_and_protocol_columns(states, batch_campaign):
    out = batch_campaign.outcomes
    assert list(out.columns) == list(BRANCH_OUTCOME_COLUMNS)
    assert out["branch_seed"].is_unique
    for state_id, group in out.groupby("state_id"):
        assert np.array_equal(group["branch_seed"].to_numpy(),
                              branch_seeds(3, state_id, group["trial_index"].to_numpy()))
    # horizon = min(H, remaining native budget); elapsed steps never exceed it.
    assert (out["horizon"] == np.minimum(240, 250 - out["checkpoint_step"])).all()
    assert (out["policy_steps"] <= out["horizon"]).all()
    assert (out["success"] == out["steps_to_success"].notna()).all()
    assert (out.loc[out["success"], "termination"] == "success").all()
    assert set(out["termination"]) <= {"success", "timeout", "cube_dropped", "horizon"}
    assert not out.duplicated(["campaign_id", "expert_id", "state_id", "trial_index"]).any()


def test_same_seed_same_table_other_seed_other_table(states, batch_campaign):
    again = run(states, campaign_seed=3)
    pd.testing.assert_frame_equal(again.outcomes, batch_campaign.outcomes)
    other = run(states, campaign_seed=4)
    assert not other.outcomes["branch_seed"].isin(batch_campaign.outcomes["branch_seed"]).any()


def test_single_trial_replays_alone_in_any_slot(batch_campaign, states):
    out = batch_campaign.outcomes
    payload = states.set_index("state_id")["snapshot_bytes"]
    rows = out.sample(8, random_state=0)
    for slot, (_, row) in zip([0, 2, 1, 0, 2, 1, 0, 2], rows.iterrows()):
        rep = replay_trial(payload[row["state_id"]], int(row["branch_seed"]), fake_expert_factory,
                           env_factory=fake_env_factory, snapshot_loader=FakeSnapshot.from_bytes,
                           slot=slot, num_envs=3)
        assert (rep.success, rep.termination, rep.policy_steps) == (
            row["success"], row["termination"], row["policy_steps"])
        assert np.array_equal(rep.steps_to_success, row["steps_to_success"], equal_nan=True)


def test_resume_after_stop_gives_identical_rows(tmp_path, states, batch_campaign):
    store = tmp_path / "store"
    run_stopped(states, 3, campaign_seed=3, store_dir=store, unit_trials=10)
    partial = len(list(store.glob("part-*.parquet")))
    assert partial == 3
    resumed = run(states, campaign_seed=3, store_dir=store, unit_trials=10)
    assert resumed.resumed_trials == 30  # three units of 10 trials were kept
    assert resumed.stats.trials == len(batch_campaign.outcomes) - 30
    # The campaign record keeps the stopped run's work: stage 1 was worked on by two runs.
    stage1 = resumed.stages.set_index("ladder_stage").loc[1]
    assert stage1["runs"] == 2 and stage1["work_units"] == math.ceil(stage1["trials"] / 10)
    assert stage1["trials_timed"] == stage1["trials"]
    pd.testing.assert_frame_equal(resumed.outcomes, batch_campaign.outcomes)
    # A third run finds everything done and runs nothing.
    third = run(states, campaign_seed=3, store_dir=store, unit_trials=10)
    assert third.stats.trials == 0
    pd.testing.assert_frame_equal(third.outcomes, batch_campaign.outcomes)


def test_resume_after_sigkill_gives_identical_rows(tmp_path, states, batch_campaign):
    store = tmp_path / "store"
    states_path = tmp_path / "states.pkl"
    states.to_pickle(states_path)
    script = textwrap.dedent(f"""
        import sys, pandas as pd
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import test_branch_fakes as f
        from kintsugi_sim.campaign import measure_recoverability
        from kintsugi_sim.campaign_config import CampaignConfig
        config = CampaignConfig(budgets=(5, 15, 30), tau=0.2, num_envs=3, unit_trials=4, campaign_seed=3,
                                expert="external")
        measure_recoverability(pd.read_pickle({str(states_path)!r}), config, f.fake_expert_factory,
                               env_factory=f.fake_env_factory, snapshot_loader=f.FakeSnapshot.from_bytes,
                               store_dir={str(store)!r}, progress=False)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script],
                            env={**os.environ, "FAKE_ENV_STEP_SLEEP_S": "0.0005"})
    # generous: on a loaded 2-core machine the child's imports alone can take a minute
    deadline = time.monotonic() + 600
    while (time.monotonic() < deadline and proc.poll() is None
           and len(list(store.glob("part-*.parquet"))) < 5):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(list(store.glob("part-*.parquet"))) >= 5, "the child never got going"
    resumed = run(states, campaign_seed=3, store_dir=store, unit_trials=4)
    assert 0 < resumed.resumed_trials < len(batch_campaign.outcomes), "kill did not land mid-campaign"
    assert resumed.stats.trials == len(batch_campaign.outcomes) - resumed.resumed_trials
    pd.testing.assert_frame_equal(resumed.outcomes, batch_campaign.outcomes)


def test_duplicate_trial_in_store_is_reported(tmp_path, states):
    store = tmp_path / "store"
    run_stopped(states, 3, campaign_seed=3, store_dir=store, unit_trials=10)
    part = sorted(store.glob("part-*.parquet"))[0]
    (store / "part-zzcopy.parquet").write_bytes(part.read_bytes())
    with pytest.raises(StoreIntegrityError, match="more than once"):
        run(states, campaign_seed=3, store_dir=store, unit_trials=10)


def test_missing_trials_are_rerun_and_tampered_seeds_refused(tmp_path, states, batch_campaign):
    store = tmp_path / "store"
    run(states, campaign_seed=3, store_dir=store, unit_trials=10)
    parts = sorted(store.glob("part-*.parquet"))
    for part in parts[::3]:
        part.unlink()  # lost trials
    again = run(states, campaign_seed=3, store_dir=store, unit_trials=10)
    assert again.stats.trials > 0
    pd.testing.assert_frame_equal(again.outcomes, batch_campaign.outcomes)
    # A row whose seed does not follow the schedule is refused.
    part = sorted(store.glob("part-*.parquet"))[0]
    frame = pd.read_parquet(part)
    frame.loc[0, "branch_seed"] += 1
    frame.to_parquet(part, index=False)
    with pytest.raises(StoreIntegrityError, match="seed schedule"):
        run(states, campaign_seed=3, store_dir=store)


def test_two_processes_give_the_identical_table(states, batch_campaign):
    with LocalPoolExecutor(num_workers=2) as pool:
        parallel = run(states, campaign_seed=3, executor=pool, unit_trials=5)
    pd.testing.assert_frame_equal(parallel.outcomes, batch_campaign.outcomes)


@pytest.mark.slow
def test_ray_local_gives_the_identical_table(states, batch_campaign):
    ray = pytest.importorskip("ray")
    from kintsugi_sim.executors import RayExecutor

    import test_branch_fakes

    ray.cloudpickle.register_pickle_by_value(test_branch_fakes)  # workers need not import tests/
    try:
        with RayExecutor(num_workers=2) as executor:
            result = run(states, campaign_seed=3, executor=executor, unit_trials=6)
    finally:
        ray.cloudpickle.unregister_pickle_by_value(test_branch_fakes)
    pd.testing.assert_frame_equal(result.outcomes, batch_campaign.outcomes)


def test_bad_inputs_raise_clear_errors(states):
    with pytest.raises(ValueError, match="snapshot_bytes"):
        run(states.drop(columns="snapshot_bytes"))
    with pytest.raises(ValueError, match="state_id"):
        run(pd.concat([states, states.iloc[:1]]))
    with pytest.raises(ValueError, match="budgets"):
        CampaignConfig(budgets=(15, 5))
    with pytest.raises(ValueError, match="rule"):
        run(states, rule="greedy")
    with pytest.raises(ValueError, match="tau"):
        CampaignConfig(tau=1.5)
    with pytest.raises(ValueError, match="external"):
        measure_recoverability(states, CampaignConfig(), fake_expert_factory, env_factory=fake_env_factory)


def test_campaign_record_matches_the_outcomes(batch_campaign):
    from kintsugi_stats.ladder import ladder_cost
    from kintsugi_stats.tables import validate_table

    stages = validate_table(batch_campaign.stages, "branch_campaigns")
    assert stages["ladder_stage"].tolist() == [1, 2, 3] and stages["budget"].tolist() == list(BUDGETS)
    assert stages["trials"].sum() == len(batch_campaign.outcomes)
    # Launches: one (reset batch, checkpoint) restore per stage, as kintsugi_stats.ladder_cost counts them.
    cost = ladder_cost(batch_campaign.outcomes).set_index("ladder_stage")
    assert stages["batch_launches"].tolist() == [int(cost.loc[str(k), "batch_launches"]) for k in (1, 2, 3)]
    assert (stages["runs"] == 1).all() and (stages["wall_time_s"] > 0).all()
    assert (stages["trials_timed"] == stages["trials"]).all()
    assert set(stages["executor"]) == {"SerialExecutor"} and (stages["workers"] == 1).all()
    assert (stages["clock"] == "remaining_budget").all()


def test_manifest_records_the_config_and_refuses_other_measurement_settings(tmp_path, states, batch_campaign):
    import json

    store = tmp_path / "store"
    run_stopped(states, 2, campaign_seed=3, store_dir=store, unit_trials=10)
    manifest = json.loads((store / "manifest.json").read_text())
    assert manifest["config"]["budgets"] == list(BUDGETS) and manifest["config"]["clock"] == "remaining_budget"
    assert manifest["execution"] == {"num_envs": 3, "unit_trials": 10}
    # Execution settings may change on resume (they cannot change an outcome) ...
    resumed = run(states, campaign_seed=3, store_dir=store, unit_trials=7, num_envs=2)
    pd.testing.assert_frame_equal(resumed.outcomes, batch_campaign.outcomes)
    # ... measurement settings may not.
    with pytest.raises(StoreIntegrityError, match="tau"):
        measure_recoverability(states, config(campaign_seed=3).replace(tau=0.3), fake_expert_factory,
                               env_factory=fake_env_factory, snapshot_loader=FakeSnapshot.from_bytes,
                               store_dir=store, progress=False)


def test_fixed_clock_ignores_the_episode_clock(states):
    late_states = states[states["checkpoint_step"] >= 120]
    fixed = run(late_states, campaign_seed=3, clock="fixed").outcomes
    assert (fixed["horizon"] == 240).all()
    assert "timeout" not in set(fixed["termination"])
    # Late checkpoints get the whole horizon: some continuations run past the native budget.
    assert (fixed["checkpoint_step"] + fixed["policy_steps"] > 250).any()
    primary = run(late_states, campaign_seed=3).outcomes
    assert fixed["campaign_id"].iloc[0] != primary["campaign_id"].iloc[0]
    # The same physical state at two clock readings: identical continuations under the fixed clock only.
    early, late = FakeSnapshot(0.3, 0.0, 0), FakeSnapshot(0.3, 0.0, 245)
    for seed in (11, 12, 13):
        kw = dict(env_factory=fake_env_factory, snapshot_loader=FakeSnapshot.from_bytes)
        a = replay_trial(early.to_bytes(), seed, fake_expert_factory, clock="fixed", **kw)
        b = replay_trial(late.to_bytes(), seed, fake_expert_factory, clock="fixed", **kw)
        assert (a.success, a.termination, a.policy_steps, a.horizon) == (
            b.success, b.termination, b.policy_steps, b.horizon)
        short = replay_trial(late.to_bytes(), seed, fake_expert_factory, **kw)
        assert short.horizon == 5 and short.policy_steps <= 5


def test_timing_is_recorded_in_slices(monkeypatch, states):
    import kintsugi_sim.campaign as campaign

    monkeypatch.setattr(campaign, "RECORD_EVERY_S", 0.0)  # one record per work unit
    result = run(states.iloc[:8], campaign_seed=3, unit_trials=10)
    stage1 = result.stages.set_index("ladder_stage").loc[1]
    assert stage1["runs"] == 1 and stage1["trials_timed"] == stage1["trials"] == 40
    assert stage1["work_units"] == 4
