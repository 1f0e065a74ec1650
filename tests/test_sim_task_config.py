"""Task config: named observation slices, TaskConfig validation, terms called from their modules."""

import dataclasses

import numpy as np
import pytest

from kintsugi_sim.task.config import DEFAULT_TASK, OBS, ObservationLayout, TaskConfig


def test_layout_tiles_the_privileged_vector_in_the_documented_order():
    blocks = OBS.as_dict()
    assert list(blocks) == ["arm_q", "finger_q", "arm_qd", "finger_qd", "cube_pos", "cube_quat", "cube_vel",
                            "ee_pos", "ee_quat", "goal_pos", "prev_act"]
    covered = np.concatenate([np.arange(45)[sl] for sl in blocks.values()])
    np.testing.assert_array_equal(covered, np.arange(45))
    assert OBS.dim == 45 and OBS.gripper_action == 44
    assert (OBS.cube_pos.start, OBS.goal_pos.start, OBS.ee_pos.start) == (18, 35, 28)
    # Speeds: joint velocities 9..17 and cube velocity 25..27, never the cube pose 18..24.
    np.testing.assert_array_equal(OBS.speeds, np.r_[9:18, 25:28])


def test_layout_with_a_gap_or_overlap_is_rejected():
    with pytest.raises(ValueError, match="finger_q"):
        ObservationLayout(finger_q=slice(8, 9))


@pytest.mark.parametrize("field, value, match", [
    ("max_episode_steps", 0, "max_episode_steps"),
    ("delta_pos_scale_m", -0.03, "delta_pos_scale_m"),
    ("drop_height_m", 0.05, "drop_height_m"),
    ("goal_z_range", (0.5, 0.25), "goal_z_range"),
    ("unstable_speed", float("nan"), "unstable_speed"),
])
def test_task_config_rejects_bad_values_naming_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        TaskConfig(**{field: value})


def test_task_config_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_TASK.max_episode_steps = 10  # type: ignore[misc]


def _obs_rows(n: int) -> np.ndarray:
    obs = np.zeros((n, OBS.dim))
    obs[:, OBS.goal_pos] = [0.5, 0.0, 0.3]
    obs[:, OBS.cube_pos] = [0.5, 0.0, 0.3]
    return obs


def test_termination_terms_from_observation_rows():
    pytest.importorskip("mujoco", reason="the terms module imports the scene: pip install -e '.[sim]'")
    from kintsugi_sim.task.terminations import is_unstable, termination_terms

    obs = _obs_rows(4)
    obs[1, OBS.cube_pos] = [0.5, 0.0, -0.2]          # fell off: dropped
    obs[2, OBS.cube_vel] = [0.0, 60.0, 0.0]          # 60 m/s: diverged
    obs[3, OBS.cube_pos] = [0.5, 0.2, 0.02]          # on the table, away from the goal
    terms = termination_terms(obs, episode_step=np.array([3, 3, 3, 250]))
    assert terms.codes.tolist() == ["success", "cube_dropped", "unstable", "timeout"]
    warm = termination_terms(obs, episode_step=np.array([3, 3, 3, 250]), check_timeout=False)
    assert not warm.timed_out.any()
    # A cube 60 m away is not a speed: only velocity entries count as divergence.
    far = _obs_rows(1)
    far[0, OBS.cube_pos] = [60.0, 0.0, 0.3]
    assert not is_unstable(far)[0]
    far[0, OBS.arm_qd.start] = np.inf
    assert is_unstable(far)[0]
    strict = TaskConfig(success_max_goal_dist_m=0.001)
    near = _obs_rows(1)
    near[0, OBS.cube_pos] = [0.5, 0.01, 0.3]
    assert termination_terms(near, np.array([0])).success[0]
    assert not termination_terms(near, np.array([0]), task=strict).success[0]


def test_reward_terms_from_obs_match_the_explicit_call():
    pytest.importorskip("mujoco", reason="the terms module imports the scene: pip install -e '.[sim]'")
    from kintsugi_sim.task.rewards import reward_terms, reward_terms_from_obs

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(5, OBS.dim))
    act, prev = rng.uniform(-1, 1, size=(2, 5, 7))
    got = reward_terms_from_obs(obs, act, prev)
    want = reward_terms(obs[:, 28:31], obs[:, 18:21], obs[:, 35:38], act, prev, obs[:, 9:18])
    for name, value in want.items():
        np.testing.assert_allclose(got[name], value, rtol=1e-12, atol=1e-300)


def test_env_runs_the_task_config_of_its_class():
    pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")
    from kintsugi_sim.task.env import LiftEnv, make_env

    class ShortEnv(LiftEnv):
        task = dataclasses.replace(DEFAULT_TASK, max_episode_steps=4)
        max_episode_steps = 4

    env = ShortEnv(2, seed=1)
    hold = np.zeros((2, 7))
    hold[:, 6] = 1.0
    for _ in range(4):
        result = env.step(hold, env.active_slots())
    assert result.truncated.all() and env.termination.tolist() == ["timeout", "timeout"]
    plain = make_env(1, seed=1)
    c = plain.index.cube_qpos
    np.testing.assert_array_equal(plain.privileged_obs()[0, OBS.cube_pose], plain.datas[0].qpos[c:c + 7])
