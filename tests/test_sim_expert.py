"""Scripted expert: short nominal run, start from arbitrary restored states, seeded continuation noise."""

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.episodes import EPISODE_COLUMNS, run_nominal_evaluation  # noqa: E402
from kintsugi_sim.experts.base import Expert  # noqa: E402
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.conditions import protocol_g_conditions  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402


def test_reduced_nominal_evaluation_succeeds_and_writes_episodes_table():
    result = run_nominal_evaluation(batches=2, num_envs=8, seed=2026)
    frame = result.episodes
    assert list(frame.columns) == list(EPISODE_COLUMNS)
    assert len(frame) == 16 and frame["episode_id"].is_unique
    assert result.successes >= 15  # full 224-episode run: see README (>= 99 % required)
    assert (frame.loc[frame.success, "termination"] == "success").all()
    assert frame["length_steps"].between(1, 250).all()
    from kintsugi_stats.tables import validate_table
    validate_table(frame, "episodes")
    again = run_nominal_evaluation(batches=2, num_envs=8, seed=2026)
    pd.testing.assert_frame_equal(frame, again.episodes)  # same seeds -> identical table


def test_expert_implements_the_interface():
    assert isinstance(ScriptedExpert(2), Expert)
    with pytest.raises(ValueError, match="obs has shape"):
        ScriptedExpert(2).act(np.zeros((3, 45)))


def test_expert_recovers_from_arbitrary_perturbed_mid_episode_states():
    """Random actions (incl. random gripper) for 20-60 steps, then restore and hand over to the expert."""
    n = 8
    env = make_env(n, seed=11)
    rng = np.random.default_rng(123)
    env.reset(seeds=np.arange(n) + 500)
    snaps = []
    for slot in range(n):
        for _ in range(20 + 5 * slot):
            act = np.zeros((n, 7))
            act[slot] = rng.uniform(-1, 1, 7)
            env.step(act, slots=[slot])
        snaps.append(env.snapshot(slot))
    # Also a state where the cube is already held: run the expert until grasped, snapshot, then go on.
    expert = ScriptedExpert(n, noise_std=0.1, seed=1)
    env2 = make_env(1, seed=0)
    e1 = ScriptedExpert(1)
    obs = env2.reset(seeds=[77])
    while not env2.task_state(0).grasped:
        obs = env2.step(e1.act(obs)).obs
    grasped_snapshot = env2.snapshot(0)
    for slot in range(n):
        env.restore(slot, snaps[slot])
    obs = env.privileged_obs()
    while (active := env.active_slots()).size:
        obs = env.step(expert.act(obs), slots=active).obs
    assert (env.termination == "success").sum() >= n - 1
    env2.restore(0, grasped_snapshot)
    obs = env2.privileged_obs()
    for _ in range(250 - grasped_snapshot.episode_step):
        result = env2.step(e1.act(obs))
        obs = result.obs
        if result.terminated[0] or result.truncated[0]:
            break
    assert env2.termination[0] == "success"


def test_continuation_noise_is_seeded_per_slot():
    env = make_env(1, seed=0)
    obs = env.privileged_obs()
    a, b = ScriptedExpert(1, noise_std=0.2), ScriptedExpert(1, noise_std=0.2)
    a.reset([0], [5])
    b.reset([0], [5])
    np.testing.assert_array_equal(a.act(obs), b.act(obs))
    b.reset([0], [6])
    assert not np.array_equal(a.act(obs), b.act(obs))
    quiet = ScriptedExpert(1, noise_std=0.0)
    assert np.array_equal(quiet.act(obs), quiet.act(obs))


def test_branches_from_one_state_differ_with_branch_seed():
    env = make_env(2, seed=0)
    expert = ScriptedExpert(2, noise_std=0.3)
    obs = env.reset(seeds=[9, 9])
    expert.reset([0, 1], [100, 101])
    for _ in range(40):
        obs = env.step(expert.act(obs)).obs
    assert not np.array_equal(obs[0], obs[1])


def test_expert_handles_protocol_g_target_scale_and_heavy_profile():
    cond = protocol_g_conditions()[1]  # clutter 20261706, heavy object, scale 1.23
    env = make_env(6, seed=4, condition=cond)
    expert = ScriptedExpert(6, noise_std=0.1, seed=2)
    obs = env.reset(seeds=np.arange(6) + 40)
    while (active := env.active_slots()).size:
        obs = env.step(expert.act(obs), slots=active).obs
    assert (env.termination == "success").sum() >= 5


def _noise_draws(expert: ScriptedExpert, steps: int) -> np.ndarray:
    """(steps, N, 6) continuation-noise draws in units of the standard normal."""
    return np.stack([expert._next_noise() for _ in range(steps)])


def test_correlated_noise_is_stationary_ar1_with_the_requested_rho():
    rho, steps = 0.8, 4000
    expert = ScriptedExpert(2, noise_std=0.3, noise_correlation=rho)
    expert.reset(np.array([0, 1]), np.array([11, 12]))
    e = _noise_draws(expert, steps)[:, 0, :]
    # AR(1) e_t = ρ e_{t-1} + √(1−ρ²) ξ_t with e_0 = ξ_0 is stationary with unit variance and lag-1
    # autocorrelation ρ (closed form); 4000 steps × 6 channels give a standard error of about 0.01.
    assert abs(e.std() - 1.0) < 0.05
    lag1 = np.mean([np.corrcoef(e[:-1, c], e[1:, c])[0, 1] for c in range(6)])
    assert abs(lag1 - rho) < 0.03
    assert "rho=0.8" in expert.expert_id


def test_zero_correlation_keeps_the_iid_noise_sequence_and_reset_restarts_the_chain():
    white = ScriptedExpert(1, noise_std=0.3)
    white.reset(np.array([0]), np.array([5]))
    iid = _noise_draws(white, 300)
    assert abs(np.corrcoef(iid[:-1, 0, 0], iid[1:, 0, 0])[0, 1]) < 0.15
    corr = ScriptedExpert(1, noise_std=0.3, noise_correlation=0.9)
    corr.reset(np.array([0]), np.array([5]))
    first = _noise_draws(corr, 50)
    corr.reset(np.array([0]), np.array([5]))
    np.testing.assert_array_equal(_noise_draws(corr, 50), first)  # same branch seed → same noise
    np.testing.assert_array_equal(first[0], iid[0])  # the chain starts at the same standard-normal draw
    with pytest.raises(ValueError, match="noise_correlation"):
        ScriptedExpert(1, noise_correlation=1.0)
