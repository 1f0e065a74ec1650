"""Offscreen rendering of the scene and wrist cameras (needs MUJOCO_GL=egl or osmesa)."""

import os

import numpy as np
import pytest

pytestmark = pytest.mark.render


def test_scene_and_wrist_views_are_synchronized_images():
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("set MUJOCO_GL=egl or osmesa for offscreen rendering")
    pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")
    from kintsugi_sim.task.env import make_env

    env = make_env(2, seed=0, render_size=64)
    env.reset(seeds=[1, 2])
    before = env.render()
    assert before["scene"].shape == (2, 64, 64, 3) and before["wrist"].shape == (2, 64, 64, 3)
    assert before["scene"].dtype == np.uint8 and before["scene"].std() > 10  # not a blank frame
    assert not np.array_equal(before["scene"][0], before["scene"][1])  # different cube poses
    act = np.zeros((2, 7))
    act[:, 0] = 1.0
    act[:, 6] = 1.0
    for _ in range(10):
        env.step(act)
    after = env.render([0])
    # The wrist camera rides on the hand: moving the hand changes its view.
    assert np.abs(after["wrist"][0].astype(int) - before["wrist"][0]).mean() > 5
    obs_before = env.privileged_obs()
    env.render()
    np.testing.assert_array_equal(env.privileged_obs(), obs_before)  # rendering does not touch the state
    env.close()
