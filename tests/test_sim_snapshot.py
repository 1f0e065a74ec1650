"""Exact snapshot/restore: replay bit-exactness (incl. mid-grasp and cross-slot), verification, bytes."""

import dataclasses
import zipfile

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.conditions import protocol_g_conditions  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot, SnapshotMismatchError  # noqa: E402

N = 4


def _run(env, expert, steps, obs):
    actions, trajectory = [], []
    for _ in range(steps):
        active = env.active_slots()
        act = expert.act(obs)
        actions.append((act, active))
        obs = env.step(act, slots=active).obs
        trajectory.append(obs.copy())
    return actions, trajectory, obs


@pytest.mark.parametrize("condition", [None, protocol_g_conditions()[0]], ids=["nominal", "G"])
def test_replay_after_restore_is_bit_exact_for_many_states_and_other_slots(condition):
    env = make_env(N, seed=3, condition=condition)
    expert = ScriptedExpert(N, noise_std=0.3, seed=9)
    obs = env.reset(seeds=[21, 22, 23, 24])
    grasped_states = 0
    # Capture at several points of the episode, including mid-grasp contact states (steps 50-90).
    for capture_step in (5, 30, 25, 20):
        _, _, obs = _run(env, expert, capture_step, obs)
        active = env.active_slots()
        if active.size == 0:
            break
        snaps = {s: env.snapshot(s) for s in active}
        grasped_states += sum(env.task_state(s).grasped for s in active)
        actions, trajectory, obs_after = _run(env, expert, 15, env.privileged_obs())
        # Restore every slot's state into the next slot (cross-slot), replay the same actions.
        perm = {s: int(active[(i + 1) % len(active)]) for i, s in enumerate(active)}
        for src, dst in perm.items():
            env.restore(dst, snaps[src])
            assert env.restored_from[dst] == (snaps[src].state_id, src)
        max_diff = 0.0
        for (act, stepped), expected in zip(actions, trajectory):
            moved = np.array([perm[s] for s in stepped if s in perm])
            replay = np.zeros_like(act)
            for s in stepped:
                replay[perm[s]] = act[s]
            got = env.step(replay, slots=moved).obs
            for s in stepped:
                max_diff = max(max_diff, float(np.max(np.abs(got[perm[s]] - expected[s]))))
        assert max_diff == 0.0
        obs = env.privileged_obs()
    assert grasped_states >= 2  # mid-grasp contact states were among the restored ones


def test_state_id_is_content_hash_independent_of_slot():
    env = make_env(2, seed=0)
    env.reset(seeds=[5, 5])
    a, b = env.snapshot(0), env.snapshot(1)
    assert a.state_id == b.state_id and a.slot != b.slot
    env.reset(seeds=[5, 6])
    assert env.snapshot(1).state_id != a.state_id
    assert len(a.state_id) == 64 and int(a.state_id, 16) >= 0


def test_bytes_round_trip_and_restore_from_bytes():
    env = make_env(2, seed=0)
    hold = np.zeros((2, 7))
    hold[:, 6] = 1
    for _ in range(7):
        env.step(hold)
    snap = env.snapshot(0)
    copy = Snapshot.from_bytes(snap.to_bytes())
    assert copy.state_id == snap.state_id and copy.slot == 0 and copy.episode_step == 7
    np.testing.assert_array_equal(copy.physics_state, snap.physics_state)
    env.restore(1, copy)
    np.testing.assert_array_equal(env.privileged_obs()[1], env.privileged_obs()[0])


def test_corrupted_snapshot_is_rejected_with_a_clear_error():
    env = make_env(1, seed=0)
    snap = env.snapshot(0)
    state = snap.physics_state.copy()
    state[5] += 1e-3  # one joint angle off by 1 mrad
    tampered = dataclasses.replace(snap, physics_state=state)  # state_id kept: hash mismatch
    with pytest.raises(SnapshotMismatchError, match="state_id"):
        env.restore(0, tampered)
    blob = bytearray(snap.to_bytes())
    with pytest.raises(zipfile.BadZipFile):  # the .npz lost its zip directory
        Snapshot.from_bytes(bytes(blob[:-40]))
    # Re-hashed but inconsistent with its own recorded observation: the 2e-5 tolerance check fires.
    rehashed = dataclasses.replace(snap, physics_state=state, state_id="")
    with pytest.raises(SnapshotMismatchError, match=r"observation\.arm_q: max abs diff 0\.001"):
        env.restore(0, rehashed)
    within_tol = state.copy()
    within_tol[5] = snap.physics_state[5] + 1e-6
    env.restore(0, dataclasses.replace(snap, physics_state=within_tol, state_id=""))  # 1e-6 < 2e-5: accepted


def test_snapshot_from_another_condition_or_goal_change_is_rejected():
    nominal, clutter = make_env(1, seed=0), make_env(1, seed=0, condition=protocol_g_conditions()[0])
    with pytest.raises(SnapshotMismatchError, match="condition_id"):
        clutter.restore(0, nominal.snapshot(0))
    snap = nominal.snapshot(0)
    obs = snap.check_obs.copy()
    obs[36] = np.nextafter(obs[36], 1.0)  # goal y off by one ulp
    with pytest.raises(SnapshotMismatchError, match="goal_pos"):
        nominal.restore(0, dataclasses.replace(snap, check_obs=obs, state_id=""))


def test_restore_carries_per_episode_physics_into_another_slot():
    env = make_env(2, seed=0, condition=protocol_g_conditions()[1])
    env.reset(seeds=[1, 2])
    assert env.episode_physics[0, 2] != env.episode_physics[1, 2]
    env.restore(1, env.snapshot(0))
    np.testing.assert_array_equal(env.episode_physics[1], env.episode_physics[0])
    idx = env.index
    assert env.models[1].body_mass[idx.cube_body] == env.models[0].body_mass[idx.cube_body]
    np.testing.assert_array_equal(env.models[1].geom_friction[idx.cube_geom], env.models[0].geom_friction[idx.cube_geom])
