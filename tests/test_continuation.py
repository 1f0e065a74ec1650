"""The restoration protocol (kintsugi_sim.task.continuation) against a hand-written one-slot loop.

The reference loop below is the protocol as docs/method.md states it — restore, warm-up, clock, then the
expert until the env's first terminal event or the horizon — written out for one slot of a one-slot env.
:class:`Continuations` must give the same ending for every continuation while it runs several at once in
other slots (refilled as they finish, padded on an env that steps all slots).  On the real env: hold steps
do not move the ending, a warm-up success ends before the first policy step under either clock, a state
without native budget is reported (refused by the branch runner), and the branch runner and the recovery
recorder — two callers of the protocol — give the same continuation from the same start and seed.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from kintsugi_sim.branching import ContinuationRunner, TrialSpec
from kintsugi_sim.task.continuation import (
    HORIZON_CODE,
    NO_BUDGET,
    ContinuationProtocol,
    ContinuationResult,
    Continuations,
    ExpertActor,
)

from test_branch_fakes import FakeExpert, FakeLiftEnv, FakeSnapshot


def reference_continuation(env, expert, snapshot, seed, *, horizon, warmup_steps, clock):
    """``(termination, policy_steps, warmup_success)`` of one continuation in slot 0 of a one-slot env."""
    env.restore(0, snapshot, verify=True)
    if warmup_steps and bool(np.asarray(env.warm_up([0], warmup_steps))[0]):
        return "success", 0, True
    if clock == "fixed":
        env.rewind_clock(0, horizon)
    limit = min(horizon, env.max_episode_steps - int(env.episode_step[0]))
    if limit < 1:
        return NO_BUDGET, 0, False
    expert.reset(np.array([0]), np.array([seed], dtype=np.int64))
    obs, steps = env.privileged_obs(), 0
    slot_step = not isinstance(env, FakeLiftEnv)  # the fake steps all its slots
    while True:
        result = env.step(expert.act(obs), slots=[0]) if slot_step else env.step(expert.act(obs))
        obs, steps = result.obs, steps + 1
        if result.terminated[0] or result.truncated[0]:
            code = str(result.termination[0])
            return (HORIZON_CODE if clock == "fixed" and code == "timeout" else code), steps, False
        if steps >= limit:
            return HORIZON_CODE, steps, False


FAKE_SNAPSHOTS = [FakeSnapshot(0.99, 0.01, 100),   # solved during warm-up
                  FakeSnapshot(0.3, 0.0, 245),      # 5 steps of native budget left
                  FakeSnapshot(0.0, -0.006, 10),    # horizon 240 = remaining budget: the timeout wins
                  FakeSnapshot(0.2, -0.004, 0),     # drifts down: drops or times out
                  FakeSnapshot(0.6, 0.0, 250)]      # no native budget left


@pytest.mark.parametrize("clock", ["remaining_budget", "fixed"])
@pytest.mark.parametrize("warmup_steps", [0, 5])
def test_fake_env_continuations_match_the_one_slot_loop(clock, warmup_steps):
    horizon = 240
    jobs = [(snap, 100 + 7 * j + i) for j, snap in enumerate(FAKE_SNAPSHOTS) for i in range(3)]
    expected = [reference_continuation(FakeLiftEnv(1), FakeExpert(1), snap, seed, horizon=horizon,
                                       warmup_steps=warmup_steps, clock=clock) for snap, seed in jobs]
    # Three slots, refilled as continuations end; FakeLiftEnv.step has no slots=, so idle slots are padding.
    env = FakeLiftEnv(3)
    continuations = Continuations(env, ExpertActor(FakeExpert(3)), ContinuationProtocol(horizon, warmup_steps, clock))
    pending, got, owner = list(range(len(jobs))), {}, {}

    def fill(slot):
        while pending:
            k = pending.pop(0)
            (ended,) = continuations.restore([slot], [jobs[k][0]], [jobs[k][1]])
            if ended is None:
                owner[slot] = k
                return
            got[k] = ended

    for slot in range(3):
        fill(slot)
    while continuations.live.size:
        for ended in continuations.step():
            got[owner.pop(ended.slot)] = ended
            fill(ended.slot)
    assert [(got[k].termination, got[k].policy_steps, got[k].warmup_success) for k in range(len(jobs))] == expected
    codes = {e[0] for e in expected}
    assert "success" in codes and ("timeout" in codes) == (clock == "remaining_budget")
    if clock == "remaining_budget":
        # The snapshot at step 10 gets limit 240 = its remaining budget: the env's timeout, not the horizon.
        at_ten = [got[k] for k, (snap, _) in enumerate(jobs) if snap.episode_step == 10]
        assert {e.limit for e in at_ten} == {240} and "timeout" in {e.termination for e in at_ten}
        assert {got[k].termination for k, (snap, _) in enumerate(jobs) if snap.episode_step == 250} == {NO_BUDGET}
    assert any(e.warmup_success for e in got.values()) == (warmup_steps > 0)


def test_bad_protocols_and_envs_are_named():
    with pytest.raises(ValueError, match="horizon"):
        ContinuationProtocol(horizon=0)
    with pytest.raises(ValueError, match="warmup_steps"):
        ContinuationProtocol(warmup_steps=-1)
    with pytest.raises(ValueError, match="clock"):
        ContinuationProtocol(clock="wall")
    with pytest.raises(ValueError, match="hold_steps"):
        ContinuationProtocol(hold_steps=1.5)
    with pytest.raises(ValueError, match="exceeds the env's native budget"):
        Continuations(FakeLiftEnv(1), ExpertActor(FakeExpert(1)), ContinuationProtocol(horizon=251, clock="fixed"))
    with pytest.raises(ValueError, match="continue_after_success"):
        Continuations(FakeLiftEnv(1), ExpertActor(FakeExpert(1)), ContinuationProtocol(hold_steps=3))
    continuations = Continuations(FakeLiftEnv(2), ExpertActor(FakeExpert(2)))
    continuations.restore([0], [FakeSnapshot(0.2, 0.0, 0)], [1])
    with pytest.raises(RuntimeError, match=r"slots \[0\] still run"):
        continuations.restore([0], [FakeSnapshot(0.2, 0.0, 0)], [2])
    with pytest.raises(ValueError, match="2 slots, 1 snapshots"):
        continuations.restore([1, 0], [FakeSnapshot(0.2, 0.0, 0)], [2, 3])


# ---------------------------------------------------------------------------------------------- real env


@pytest.fixture(scope="module")
def episode():
    """One noise-free scripted source episode (success after ~120 steps), snapshots every 10 steps."""
    pytest.importorskip("mujoco")
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts
    from kintsugi_sim.task.snapshot import Snapshot

    rollouts = run_source_rollouts(functools.partial(ScriptedExpert, noise_std=0.0),
                                   RolloutSettings(1, 1, campaign_seed=3, keep="all"))
    snaps = rollouts.snapshots.sort_values("checkpoint_step")
    return [Snapshot.from_bytes(b) for b in snaps["bytes"]]


def _success_snapshot():
    """The state at the scripted expert's first success: its warm-up solves the task again."""
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    env = make_env(1, seed=0)
    env.reset(seeds=[123])
    expert, obs = ScriptedExpert(1, noise_std=0.0), env.privileged_obs()
    while True:
        result = env.step(expert.act(obs))
        obs = result.obs
        if result.terminated[0] or result.truncated[0]:
            break
    assert result.termination[0] == "success"
    snap = env.snapshot(0)
    env.close()
    return snap


def test_real_env_continuations_match_the_one_slot_loop(episode):
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    picks = [episode[-1], episode[len(episode) // 2], episode[0]]   # near success, midway, at the reset
    horizon, seeds = 40, (11, 12)
    jobs = [(snap, seed) for snap in picks for seed in seeds]
    one = make_env(1, seed=0)
    expected = [reference_continuation(one, ScriptedExpert(1, noise_std=0.3), snap, seed, horizon=horizon,
                                       warmup_steps=5, clock="remaining_budget") for snap, seed in jobs]
    one.close()
    env = make_env(2, seed=0)
    runner = ContinuationRunner(env, ScriptedExpert(2, noise_std=0.3), horizon=horizon)
    payloads = {snap.state_id: snap.to_bytes() for snap in picks}
    rows = runner.run([TrialSpec(snap.state_id, k, seed) for k, (snap, seed) in enumerate(jobs)], payloads)
    env.close()
    assert [(r.termination, r.policy_steps, r.warmup_success) for r in rows] == expected
    assert {"success", HORIZON_CODE} <= {e[0] for e in expected}
    assert runner.stats.policy_steps == sum(r.policy_steps for r in rows)


def test_hold_steps_keep_the_ending_and_count_apart(episode):
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    env = make_env(1, seed=0)
    endings = {}
    for hold in (0, 6):
        protocol = ContinuationProtocol(horizon=60, warmup_steps=0, hold_steps=hold)
        continuations = Continuations(env, ExpertActor(ScriptedExpert(1, noise_std=0.0)), protocol)
        assert continuations.restore([0], [episode[-1]], [5]) == [None]
        (endings[hold],) = continuations.run()
        assert continuations.stats.policy_steps == endings[hold].policy_steps + endings[hold].hold_steps
    env.close()
    assert endings[0].termination == endings[6].termination == "success"
    assert endings[0].policy_steps == endings[6].policy_steps and endings[0].hold_steps == 0
    assert 1 <= endings[6].hold_steps <= 6


@pytest.mark.parametrize("clock", ["remaining_budget", "fixed"])
def test_warmup_success_ends_before_the_first_policy_step(clock):
    pytest.importorskip("mujoco")
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    snap = _success_snapshot()
    env = make_env(1, seed=0)
    runner = ContinuationRunner(env, ScriptedExpert(1, noise_std=0.3), clock=clock)
    (row,) = runner.run([TrialSpec(snap.state_id, 0, 7)], {snap.state_id: snap.to_bytes()})
    env.close()
    assert (row.success, row.warmup_success, row.policy_steps, row.steps_to_success) == (True, True, 0, 0.0)
    assert row.horizon == (240 if clock == "fixed" else min(240, 250 - snap.episode_step))


def test_a_state_without_native_budget_is_reported_and_refused(episode):
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.task.env import make_env

    spent = dataclasses.replace(episode[0], episode_step=250, state_id="")
    env = make_env(1, seed=0)
    continuations = Continuations(env, ExpertActor(ScriptedExpert(1)))
    (ended,) = continuations.restore([0], [spent], [1])
    assert (ended.termination, ended.policy_steps, ended.limit, ended.success) == (NO_BUDGET, 0, 0, False)
    runner = ContinuationRunner(env, ScriptedExpert(1))
    with pytest.raises(ValueError, match="no native budget left"):
        runner.run([TrialSpec(spent.state_id, 0, 1)], {spent.state_id: spent.to_bytes()})
    env.close()


def test_branch_runner_and_recovery_recorder_run_the_same_continuation(episode, tmp_path):
    """Without warm-up, the recorder's attempt is the branch runner's trial from the same start and seed."""
    pytest.importorskip("lerobot")
    import pandas as pd

    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.recovery.record import RecordConfig, attempt_seed, record_recovery_demos
    from kintsugi_sim.recovery.select import STARTS_COLUMNS
    from kintsugi_sim.task.env import make_env

    picks = (episode[-2], episode[len(episode) // 2])
    rows = [dict(variant="V3", start_id=f"s{k}", source_episode_id="e0", state_id=snap.state_id, checkpoint_index=k,
                 start_step=snap.episode_step, depth=0.5, target_depth=0.5, start_kind="targeted", t_dev=0, t_f=130,
                 source_tag="frontier", difficulty=0.5, difficulty_bin="medium", perturbation_seed=-1,
                 condition_id="nominal", tau=0.2) for k, snap in enumerate(picks)]
    starts = pd.DataFrame(rows, columns=list(STARTS_COLUMNS))
    snapshots = pd.DataFrame({"state_id": [s.state_id for s in picks], "bytes": [s.to_bytes() for s in picks]})
    config = RecordConfig(attempts=1, seed=5, image_size=16, hold_steps=3, horizon=30, expert="scripted")
    noisy = functools.partial(ScriptedExpert, noise_std=0.3)
    acquisition = record_recovery_demos(starts, snapshots, tmp_path / "ds", noisy,
                                        functools.partial(ScriptedExpert, noise_std=0.0), config=config).acquisition
    env = make_env(1, seed=0)
    runner = ContinuationRunner(env, noisy(1), horizon=30, warmup_steps=0)
    trials = [TrialSpec(s.state_id, 0, attempt_seed(5, f"s{k}", 0)) for k, s in enumerate(picks)]
    branched = runner.run(trials, {s.state_id: s.to_bytes() for s in picks})
    env.close()
    assert acquisition["termination"].tolist() == [r.termination for r in branched]
    assert acquisition["policy_steps"].tolist() == [r.policy_steps for r in branched]
    assert acquisition["success"].tolist() == [r.success for r in branched]
    kept = acquisition[acquisition["kept"]]
    assert len(kept) >= 1 and (kept["sim_steps"] > kept["policy_steps"]).all()  # hold steps come on top


def test_a_diverged_continuation_is_a_failure_even_with_the_cube_in_the_goal(monkeypatch):
    """``unstable`` takes precedence over the success predicate (terminations.classify): the branch row of a
    continuation whose simulation diverged while the cube sat in the goal keeps the code ``unstable``, so
    every estimator's divergence guard refuses it, instead of passing as a success."""
    env = FakeLiftEnv(1)
    runner = ContinuationRunner(env, FakeExpert(1), horizon=30, snapshot_loader=FakeSnapshot.from_bytes)
    diverged = ContinuationResult(slot=0, termination="unstable", solved=True, warmup_success=False,
                                  policy_steps=12, hold_steps=0, limit=30)
    monkeypatch.setattr(runner.continuations, "restore", lambda slots, snapshots, seeds: [diverged])
    start = FakeSnapshot(x=0.0, drift=0.0, episode_step=10)
    (row,) = runner.run([TrialSpec(start.state_id, 0, 1)], {start.state_id: start.to_bytes()})
    assert (row.success, row.termination, row.policy_steps) == (False, "unstable", 12)
    assert np.isnan(row.steps_to_success)
