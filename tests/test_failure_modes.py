"""Failure modes from finger-cube contacts and cube height, on planted cases at both cube scales."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.conditions import NOMINAL, condition_by_id  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.failure_modes import (  # noqa: E402
    FAILURE_MODES,
    LIFT_M,
    NEAR_GOAL_M,
    FailureTracker,
    classify_failure,
    finger_contacts,
)

SCALES = [pytest.param(NOMINAL, id="scale-1.00"),
          pytest.param(condition_by_id("G-20261706-heavy_object"), id="scale-1.23-heavy")]


def _summary(**overrides):
    base = dict(success=False, termination="timeout", ever_touched=True, ever_grasped=True, max_lift_m=0.1,
                final_lift_m=0.1, final_grasped=True, final_goal_dist_m=0.3)
    return {**base, **overrides}


@pytest.mark.parametrize("expected, overrides", [
    ("success", dict(success=True, ever_touched=False)),
    ("unstable", dict(termination="unstable", ever_touched=False)),
    ("never_reached_cube", dict(ever_touched=False, ever_grasped=False)),
    ("missed_grasp", dict(ever_grasped=False)),
    ("slipped", dict(max_lift_m=LIFT_M - 1e-3, final_lift_m=0.0)),
    ("dropped", dict(final_lift_m=0.0, final_grasped=False)),
    ("timeout_near_goal", dict(final_goal_dist_m=NEAR_GOAL_M - 1e-3)),
    ("timeout_carrying", dict()),
])
def test_each_mode_from_its_summary(expected, overrides):
    assert classify_failure(**_summary(**overrides)) == expected
    assert expected in FAILURE_MODES


def test_a_failure_with_nothing_observed_is_an_error():
    with pytest.raises(ValueError, match="no observation"):
        classify_failure(**_summary(max_lift_m=-np.inf, final_lift_m=np.nan))


def _hold(env, steps: int, gripper: float, tracker: FailureTracker) -> None:
    action = np.zeros((env.num_envs, 7))
    action[:, 6] = gripper
    for _ in range(steps):
        env.step(action)
        tracker.observe(env, [0])


@pytest.mark.parametrize("condition", SCALES)
def test_an_untouched_cube_is_never_reached(condition):
    env = make_env(1, seed=0, condition=condition)
    env.reset(seeds=[4])
    tracker = FailureTracker.empty(1)
    tracker.observe(env, [0])
    distances = [env.task_state(0).cube_goal_dist]
    for _ in range(5):
        _hold(env, 1, 1.0, tracker)
        distances.append(env.task_state(0).cube_goal_dist)
    assert tracker.classify(0, False, "timeout") == "never_reached_cube"
    assert tracker.min_goal_dist_m[0] == min(distances) and tracker.final_goal_dist_m[0] == distances[-1]


@pytest.mark.parametrize("condition", SCALES)
def test_a_cube_touching_one_finger_is_a_missed_grasp(condition):
    env = make_env(1, seed=0, condition=condition)
    env.reset(seeds=[4])
    model, data, idx = env.models[0], env.datas[0], env.index
    # Plant the cube so that it overlaps the left finger only (the open fingers are 8 cm apart).
    finger = data.xpos[idx.finger_bodies[0]].copy()
    data.qpos[idx.cube_qpos:idx.cube_qpos + 3] = finger
    mujoco.mj_forward(model, data)
    env._refresh(0)
    assert finger_contacts(env, 0) == (True, False)
    tracker = FailureTracker.empty(1)
    tracker.observe(env, [0])
    assert tracker.classify(0, False, "timeout") == "missed_grasp"


def _scripted_until(env, expert, tracker, predicate, max_steps: int = 250) -> None:
    obs = env.privileged_obs()
    for _ in range(max_steps):
        if predicate():
            return
        obs = env.step(expert.act(obs)).obs
        tracker.observe(env, [0])
        assert not env.done[0], env.termination[0]
    raise AssertionError("the scripted expert did not reach the planted phase")


@pytest.mark.parametrize("condition", SCALES)
def test_grasp_lift_and_drop_are_told_apart_by_contacts_and_height(condition):
    env = make_env(1, seed=0, condition=condition)
    env.reset(seeds=[4])
    expert = ScriptedExpert(1)
    expert.reset(np.array([0]), np.array([0]))
    tracker = FailureTracker.empty(1)
    tracker.observe(env, [0])
    _scripted_until(env, expert, tracker, lambda: bool(tracker.ever_grasped[0]))
    # Both fingers on the cube, not lifted yet: a grasp that never lifted is "slipped", not "never reached"
    # (the retired 3 cm TCP-to-centre test failed on the 1.23x cube, whose half edge is 2.95 cm).
    assert tracker.classify(0, False, "timeout") == "slipped"
    _scripted_until(env, expert, tracker, lambda: tracker.max_lift_m[0] >= LIFT_M + 0.01)
    assert tracker.classify(0, False, "timeout") in ("timeout_carrying", "timeout_near_goal")
    _hold(env, 25, 1.0, tracker)  # open the gripper: the cube falls back to the table
    assert tracker.final_lift_m[0] < LIFT_M and not tracker.final_grasped[0]
    assert tracker.classify(0, False, "timeout") == "dropped"
    assert tracker.classify(0, True, "success") == "success"

