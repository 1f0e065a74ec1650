"""The engine on the real LiftEnv + ScriptedExpert: purity of trials across slots, workers and Ray."""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("mujoco")

from kintsugi_sim.campaign import branch_states, measure_recoverability, replay_trial  # noqa: E402
from kintsugi_sim.campaign_config import CampaignConfig  # noqa: E402
from kintsugi_sim.executors import LocalPoolExecutor  # noqa: E402
from kintsugi_sim.experts.degraded import degraded_expert_factory  # noqa: E402
from kintsugi_sim.rollout_settings import RolloutSettings  # noqa: E402
from kintsugi_sim.rollouts import run_source_rollouts  # noqa: E402
from kintsugi_stats.tables import validate_table  # noqa: E402

BUDGETS = (2, 4)
CONFIG = CampaignConfig(budgets=BUDGETS, tau=0.2, rule="per_slot", campaign_seed=1, noise_std=0.3,
                        noise_correlation=0.0, num_envs=3, unit_trials=5)
EXPERT = CONFIG.expert_factory()


@pytest.fixture(scope="module")
def states():
    source = run_source_rollouts(
        functools.partial(degraded_expert_factory, mode_probabilities={"drop": 0.5, "stall": 0.5}),
        RolloutSettings(num_batches=1, num_envs=3, campaign_seed=9, checkpoint_every=60),
    )
    table = branch_states(source.snapshots, source.episodes)
    assert len(table) >= 6 and table["eligible"].all()
    return table


@pytest.fixture(scope="module")
def serial(states):
    return measure_recoverability(states, CONFIG, progress=False)


def test_table_is_valid_and_protocol_respected(serial, states):
    out = serial.outcomes
    validate_table(out, "branch_outcomes")
    assert len(out) >= len(states) * BUDGETS[0]
    assert (out["horizon"] == np.minimum(240, 250 - out["checkpoint_step"])).all()
    assert (out["policy_steps"] <= out["horizon"]).all()
    assert set(out["termination"]) <= {"success", "timeout", "cube_dropped", "unstable", "horizon"}
    # Early checkpoints of these failed episodes are recoverable, the last ones (<= 70 steps left) are not
    # for the expert that needs ~120+ steps from scratch: the curve is not constant.
    rate = out.groupby("checkpoint_step")["success"].mean()
    assert rate.iloc[0] > rate.iloc[-1]


def test_single_trials_replay_alone_in_other_slots(serial, states):
    payload = states.set_index("state_id")["snapshot_bytes"]
    rows = serial.outcomes.sample(4, random_state=1)
    for slot, (_, row) in zip([2, 0, 1, 2], rows.iterrows()):
        rep = replay_trial(payload[row["state_id"]], int(row["branch_seed"]), EXPERT, slot=slot, num_envs=3)
        assert (rep.success, rep.termination, rep.policy_steps) == (
            row["success"], row["termination"], row["policy_steps"])
        assert np.array_equal(rep.steps_to_success, row["steps_to_success"], equal_nan=True)


def test_one_slot_env_gives_the_same_table(serial, states):
    single = measure_recoverability(states, CONFIG.replace(num_envs=1, unit_trials=7), progress=False)
    pd.testing.assert_frame_equal(single.outcomes, serial.outcomes)


def test_two_workers_give_the_same_table(serial, states):
    with LocalPoolExecutor(num_workers=2) as pool:
        parallel = measure_recoverability(states, CONFIG.replace(num_envs=2, unit_trials=3), executor=pool,
                                          progress=False)
    pd.testing.assert_frame_equal(parallel.outcomes, serial.outcomes)


@pytest.mark.slow
def test_ray_local_gives_the_same_table(serial, states):
    pytest.importorskip("ray")
    from kintsugi_sim.executors import RayExecutor

    with RayExecutor(num_workers=2) as executor:
        result = measure_recoverability(states, CONFIG.replace(num_envs=2, unit_trials=4), executor=executor,
                                        progress=False)
    pd.testing.assert_frame_equal(result.outcomes, serial.outcomes)


def test_fixed_clock_ignores_the_snapshot_clock(states):
    import dataclasses

    from kintsugi_sim.task.snapshot import Snapshot

    late = states.sort_values("checkpoint_step").iloc[-1]
    snap = Snapshot.from_bytes(late["snapshot_bytes"])
    assert snap.episode_step >= 120
    early = dataclasses.replace(snap, episode_step=10, state_id="")  # same physics, another clock reading
    for seed in (5, 6):
        a = replay_trial(snap.to_bytes(), seed, EXPERT, clock="fixed")
        b = replay_trial(early.to_bytes(), seed, EXPERT, clock="fixed")
        assert (a.success, a.termination, a.policy_steps, a.horizon) == (
            b.success, b.termination, b.policy_steps, b.horizon)
        assert a.horizon == 240
        primary = replay_trial(snap.to_bytes(), seed, EXPERT)
        assert primary.horizon == 250 - snap.episode_step and primary.policy_steps <= primary.horizon
