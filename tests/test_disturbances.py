"""Protocol B's disturbed track: the schedule is seeded per episode, fires at its steps, and changes the state."""

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.disturbances import DisturbanceSchedule, DisturbedEnv  # noqa: E402
from kintsugi_sim.task.config import OBS  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402


def test_push_direction_depends_only_on_schedule_seed_and_episode():
    schedule = DisturbanceSchedule(push_speed_mps=0.8, seed=3)
    a, b = schedule.push_velocity(12345), schedule.push_velocity(12345)
    np.testing.assert_array_equal(a, b)
    assert np.linalg.norm(a) == pytest.approx(0.8)
    assert not np.allclose(a, schedule.push_velocity(12346))
    assert not np.allclose(a, DisturbanceSchedule(push_speed_mps=0.8, seed=4).push_velocity(12345))
    assert schedule.gripper_forced_open(np.array([89, 90, 99, 100])).tolist() == [False, True, True, False]
    assert DisturbanceSchedule(open_step=-1).gripper_forced_open(np.array([90])).tolist() == [False]


@pytest.mark.parametrize("field, value", [("push_step", -2), ("open_steps", 0), ("push_speed_mps", -1.0),
                                          ("seed", -1), ("push_speed_mps", float("nan"))])
def test_bad_schedule_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"DisturbanceSchedule.{field}"):
        DisturbanceSchedule(**{field: value})


def _hold(env, gripper: float) -> np.ndarray:
    actions = np.zeros((env.num_envs, 7))
    actions[:, 6] = gripper
    return actions


def test_push_and_forced_opening_fire_at_their_steps():
    schedule = DisturbanceSchedule(push_step=2, push_speed_mps=1.0, open_step=4, open_steps=3, seed=1)
    env = DisturbedEnv(make_env(2, seed=0), schedule)
    plain = make_env(2, seed=0)
    env.reset(seeds=[7, 8])
    plain.reset(seeds=[7, 8])
    gripper = []
    for _ in range(8):
        env.step(_hold(env, -1.0))  # the policy asks for a closed gripper throughout
        plain.step(_hold(plain, -1.0))
        gripper.append(env.prev_action[:, 6].copy())
    gripper = np.array(gripper)
    # Steps 4, 5, 6 of the clock (the 5th to 7th step) are forced open, whatever the policy asked.
    assert (gripper[4:7] == 1.0).all() and (gripper[[0, 1, 2, 3, 7]] == -1.0).all()
    moved = env.privileged_obs()[:, OBS.cube_pos][:, :2] - plain.privileged_obs()[:, OBS.cube_pos][:, :2]
    assert (np.linalg.norm(moved, axis=1) > 0.002).all()  # the push slid both cubes
    for slot, seed in enumerate([7, 8]):  # ... along the episode's own direction
        direction = schedule.push_velocity(seed)
        assert moved[slot] @ direction / np.linalg.norm(moved[slot]) / np.linalg.norm(direction) > 0.9
    kinds = [(slot, step, kind) for slot, _, step, kind in env.events]
    assert (0, 2, "cube_push") in kinds and (1, 2, "cube_push") in kinds
    assert sum(kind == "gripper_open" for *_, kind in kinds) == 6


def test_same_disturbance_in_any_slot():
    schedule = DisturbanceSchedule(push_step=1, open_step=-1)
    first, second = DisturbedEnv(make_env(2, seed=0), schedule), DisturbedEnv(make_env(2, seed=0), schedule)
    first.reset(seeds=[21, 22])
    second.reset(seeds=[22, 21])
    for _ in range(4):
        first.step(_hold(first, 1.0))
        second.step(_hold(second, 1.0))
    np.testing.assert_allclose(first.privileged_obs()[0], second.privileged_obs()[1], atol=1e-12)


def test_set_cube_velocity_rejects_bad_input():
    env = make_env(1, seed=0)
    env.reset(seeds=[3])
    with pytest.raises(ValueError, match="velocity_xy must be 2 finite numbers"):
        env.set_cube_velocity(0, [np.nan, 0.0])
    with pytest.raises(ValueError, match="velocity_xy must be 2 finite numbers"):
        env.set_cube_velocity(0, [1.0, 0.0, 0.0])


def test_disturbed_source_rollouts_keep_the_schedule_in_the_snapshots():
    """A teacher-free check: the degraded expert under the schedule yields episodes and restorable snapshots."""
    from kintsugi_sim.experts.degraded import degraded_expert_factory
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts
    from kintsugi_sim.task.snapshot import Snapshot

    schedule = DisturbanceSchedule(push_step=5, open_step=12, open_steps=4)
    envs = []

    def factory(n):
        envs.append(DisturbedEnv(make_env(n, seed=0), schedule))
        return envs[-1]

    result = run_source_rollouts(degraded_expert_factory, RolloutSettings(1, 2, campaign_seed=0, keep="all"),
                                 env_factory=factory,
                                 source_tag="degraded-disturbed")
    assert result.episodes["episode_id"].str.startswith("degraded-disturbed-seed0-").all()
    assert {kind for *_, kind in envs[0].events} == {"cube_push", "gripper_open"}
    plain = make_env(1, seed=0)
    snap = Snapshot.from_bytes(result.snapshots["bytes"].iloc[3])
    plain.restore(0, snap)  # restores exactly (verify=True) without the wrapper
