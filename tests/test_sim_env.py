"""Batched env: reset seeds, success predicate, termination, action checks, warm-up clocks."""

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.task.config import OBS  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.terminations import TERMINATION_CODES, is_dropped, is_success  # noqa: E402


@pytest.fixture(scope="module")
def env():
    return make_env(3, seed=7)


def test_same_reset_seed_same_episode_in_any_slot(env):
    obs = env.reset(seeds=[11, 12, 11])
    np.testing.assert_array_equal(obs[0], obs[2])
    assert not np.array_equal(obs[0], obs[1])
    obs2 = env.reset(seeds=[12, 11, 12])
    np.testing.assert_array_equal(obs2[1], obs[0])
    assert env.reset_seeds.tolist() == [12, 11, 12]


def test_reset_ranges(env):
    obs = env.reset(seeds=np.arange(3))
    for seed in range(0, 60, 3):
        obs = env.reset(seeds=[seed, seed + 1, seed + 2])
        cube, goal = obs[:, OBS.cube_pos], obs[:, OBS.goal_pos]
        assert np.all(np.abs(cube[:, 0] - 0.5) <= 0.1) and np.all(np.abs(cube[:, 1]) <= 0.25)
        assert np.all((goal[:, 0] >= 0.4) & (goal[:, 0] <= 0.6) & (np.abs(goal[:, 1]) <= 0.25))
        assert np.all((goal[:, 2] >= 0.25) & (goal[:, 2] <= 0.5))


def test_success_predicate_on_constructed_states():
    goal = np.array([[0.5, 0.0, 0.3]] * 5)
    cube = np.array([
        [0.5, 0.0, 0.3],  # at goal -> success
        [0.5, 0.049, 0.3],  # 4.9 cm from goal -> success
        [0.5, 0.051, 0.3],  # 5.1 cm -> no
        [0.5, 0.0, 0.0601],  # goal low... far from this goal -> no
        [0.5, 0.0, 0.3],
    ])
    goal[3] = [0.5, 0.0, 0.07]  # cube 0.0601 high, 1 cm from goal -> success
    goal[4] = [0.5, 0.0, 0.03]
    cube[4] = [0.5, 0.0, 0.059]  # within 5 cm of a low goal but below 6 cm -> no
    assert is_success(cube, goal).tolist() == [True, True, False, True, False]
    assert is_dropped(np.array([[0.5, 0, 0.02], [0.5, 0, -0.06], [1.5, 0, -0.01]])).tolist() == [False, True, True]


def test_success_is_detected_by_step_when_cube_is_placed_at_goal():
    env = make_env(2, seed=1)
    env.reset(seeds=[3, 4])
    data, idx = env.datas[0], env.index
    goal = data.mocap_pos[idx.goal_mocap].copy()
    data.qpos[idx.cube_qpos:idx.cube_qpos + 3] = goal  # cube teleported into the goal, mid-air
    data.qvel[:] = 0
    env._refresh(0)
    hold = np.zeros((2, 7))
    hold[:, 6] = 1
    result = env.step(hold)
    assert result.success.tolist() == [True, False]
    assert result.terminated.tolist() == [True, False] and result.termination[0] == "success"
    with pytest.raises(RuntimeError, match=r"slots \[0\] already finished"):
        env.step(hold)
    env.step(hold, slots=[1])  # the running slot can still be stepped alone


def test_continue_after_success_only_for_successful_slots():
    env = make_env(2, seed=1)
    env.reset(seeds=[3, 4])
    data, idx = env.datas[0], env.index
    data.qpos[idx.cube_qpos:idx.cube_qpos + 3] = data.mocap_pos[idx.goal_mocap]
    data.qvel[:] = 0
    env._refresh(0)
    hold = np.zeros((2, 7))
    hold[:, 6] = 1
    env.step(hold)
    with pytest.raises(RuntimeError, match=r"slots \[1\] did not end in success"):
        env.continue_after_success([1])
    step_before = int(env.episode_step[0])
    env.continue_after_success([0])
    assert not env.done[0] and env.termination[0] == "none"
    result = env.step(hold)  # both slots step again; the clock of slot 0 keeps running
    assert result.info["stepped"].tolist() == [True, True]
    assert env.episode_step[0] == step_before + 1


def test_timeout_after_250_steps():
    env = make_env(1, seed=2)
    hold = np.zeros((1, 7))
    hold[:, 6] = 1
    for _ in range(249):
        result = env.step(hold)
        assert not (result.terminated[0] or result.truncated[0])
    result = env.step(hold)
    assert result.truncated[0] and not result.terminated[0] and result.termination[0] == "timeout"
    assert env.episode_step[0] == 250
    assert set(TERMINATION_CODES) >= {"none", "success", "timeout", "cube_dropped"}


def test_bad_actions_raise_naming_the_problem(env):
    env.reset(seeds=[1, 2, 3])
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, 7)))
    bad = np.zeros((3, 7))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"slots \[1\].*NaN"):
        env.step(bad)
    with pytest.raises(IndexError, match="out of range"):
        env.reset(seeds=[1], slots=[5])


def test_delta_action_moves_tcp_in_commanded_direction():
    env = make_env(1, seed=0)
    start = env.privileged_obs()[0, OBS.ee_pos].copy()
    act = np.zeros((1, 7))
    act[0, 1] = 1.0
    act[0, 6] = 1.0
    for _ in range(10):
        obs = env.step(act).obs
    moved = obs[0, OBS.ee_pos] - start
    assert moved[1] > 0.03 and abs(moved[0]) < 0.01 and abs(moved[2]) < 0.01


def test_warm_up_does_not_consume_the_clocks():
    env = make_env(2, seed=0)
    hold = np.zeros((2, 7))
    hold[:, 6] = 1
    for _ in range(30):
        env.step(hold)
    snap = env.snapshot(0)
    env.restore(1, snap)
    solved = env.warm_up([1], n_steps=5)
    assert solved.tolist() == [False]
    assert env.episode_step[1] == snap.episode_step and env.command_steps_left[1] == snap.command_steps_left
    assert env.datas[1].time == pytest.approx(snap.physics_state[0] + 5 * 0.02)  # physics did run
    # Warm-up at the very end of the budget cannot time out.
    env.episode_step[1] = 249
    env.warm_up([1], n_steps=5)
    assert not env.done[1] and env.episode_step[1] == 249


def test_task_state_columns(env):
    env.reset(seeds=[5, 6, 7])
    rows = env.trace_rows()
    assert set(rows) >= {"cube_height", "cube_goal_dist", "ee_cube_dist", "grasped", "progress"}
    assert np.all((rows["progress"] >= 0) & (rows["progress"] <= 1))
    state = env.task_state(0)
    assert state.cube_height == pytest.approx(0.024, abs=1e-3) and not state.grasped
    assert env.vla_state().shape == (3, 8) and env.vla_state()[0, 7] == 1.0
