"""Gymnasium and rsl-rl fronts."""

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")
pytest.importorskip("gymnasium", reason="the Gymnasium front needs the 'sim' extra")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from kintsugi_sim.wrappers import LiftGymEnv  # noqa: E402


def test_gymnasium_wrapper_passes_check_env():
    env = LiftGymEnv()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    obs2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (45,) and isinstance(reward, float) and info["termination"] in ("none", "success")


def test_rsl_rl_vec_env_steps_and_autoresets():
    torch = pytest.importorskip("torch")
    from rsl_rl.env import VecEnv

    from kintsugi_sim.wrappers import RslRlVecEnv

    env = RslRlVecEnv(num_envs=3, seed=0)
    assert isinstance(env, VecEnv)
    obs = env.get_observations()
    assert set(obs.keys()) == {"policy", "critic"} and obs["policy"].shape == (3, 45)
    assert obs["policy"].dtype == torch.float32
    total_dones = 0
    for _ in range(255):
        obs, rewards, dones, extras = env.step(torch.zeros(3, 7))
        total_dones += int(dones.sum())
    assert rewards.shape == (3,) and extras["time_outs"].shape == (3,)
    assert total_dones == 3  # each slot timed out once at step 250 and was reset
    assert int(env.episode_length_buf.max()) == 5
    assert "/reward/reaching" in extras["log"] and rewards.abs().max() < 1.0
