"""Source rollouts on the real LiftEnv: tables, checkpoints, determinism, and genuine failure mechanics."""

from __future__ import annotations

import functools

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("mujoco")

from kintsugi_sim.experts.degraded import DegradedExpert, degraded_expert_factory, draw_schedule  # noqa: E402
from kintsugi_sim.rollout_settings import RolloutSettings  # noqa: E402
from kintsugi_sim.rollouts import run_source_rollouts  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.task.observations import PRIVILEGED_LAYOUT  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot  # noqa: E402
from kintsugi_stats.tables import validate_table  # noqa: E402

K = 50
MIX = {"missed_grasp": 0.4, "stall": 0.3, "drop": 0.3}


@pytest.fixture(scope="module")
def rollouts():
    factory = functools.partial(degraded_expert_factory, mode_probabilities=MIX)
    return run_source_rollouts(factory, RolloutSettings(num_batches=1, num_envs=4, campaign_seed=5,
                                                        checkpoint_every=K))


def test_tables_follow_the_schemas(rollouts):
    validate_table(rollouts.episodes, "episodes")
    validate_table(rollouts.traces, "traces")
    validate_table(rollouts.snapshots, "snapshots")
    ep = rollouts.episodes
    assert len(ep) == 4 and ep["episode_id"].is_unique
    # IDs say what produced the episode: the degraded scripted expert, campaign seed 5, reset batch 0.
    assert ep["episode_id"].tolist() == [f"degraded-scripted-seed5-nominal-r000-s{s:02d}" for s in range(4)]
    # One trace row per control step 0..length of every episode.
    per_episode = rollouts.traces.groupby("episode_id")["step"].agg(["min", "max", "size"])
    lengths = ep.set_index("episode_id")["length_steps"]
    assert (per_episode["min"] == 0).all()
    assert (per_episode["max"] == lengths.loc[per_episode.index]).all()
    assert (per_episode["size"] == lengths.loc[per_episode.index] + 1).all()


def test_checkpoints_only_of_failed_episodes_every_k_steps(rollouts):
    ep = rollouts.episodes.set_index("episode_id")
    snaps = rollouts.snapshots
    failed = ep.index[~ep["success"]]
    assert len(failed) >= 2, "the degraded mix should fail most episodes"
    assert set(snaps["episode_id"]) == set(failed)
    for episode_id, group in snaps.groupby("episode_id"):
        length = int(ep.loc[episode_id, "length_steps"])
        # steps 0, k, 2k, ... strictly before the terminal step
        assert group["checkpoint_step"].tolist() == list(range(0, length, K))
        assert group["checkpoint_index"].tolist() == list(range(len(group)))
    for _, row in snaps.iterrows():
        snap = Snapshot.from_bytes(row["bytes"])
        assert snap.state_id == row["state_id"]
        assert snap.episode_step == row["checkpoint_step"] and snap.slot == row["slot"]


def test_same_seed_identical_tables_other_seed_differs(rollouts):
    factory = functools.partial(degraded_expert_factory, mode_probabilities=MIX)
    again = run_source_rollouts(factory, RolloutSettings(num_batches=1, num_envs=4, campaign_seed=5,
                                                        checkpoint_every=K))
    pd.testing.assert_frame_equal(again.episodes, rollouts.episodes)
    pd.testing.assert_frame_equal(again.traces, rollouts.traces)
    pd.testing.assert_frame_equal(again.snapshots, rollouts.snapshots)
    other = run_source_rollouts(factory, RolloutSettings(num_batches=1, num_envs=4, campaign_seed=6,
                                                          checkpoint_every=K, keep="none"))
    assert not set(other.episodes["seed"]) & set(rollouts.episodes["seed"])


def _run_mode(mode: str, n: int = 4, steps: int = 250, seed: int = 11):
    env = make_env(n, seed=0)
    policy = DegradedExpert(n, mode_probabilities={mode: 1.0})
    policy.reset(np.arange(n), np.arange(n) + seed)
    obs = env.reset(seeds=np.arange(n) + 300)
    history = [obs.copy()]
    for _ in range(steps):
        live = np.flatnonzero(~env.done)
        if live.size == 0:
            break
        obs = env.step(policy.act(obs), slots=live).obs
        history.append(obs.copy())
    return env, policy, np.stack(history)  # (T+1, N, 45); rows after a slot ends repeat its last state


CUBE, EE, PREV = PRIVILEGED_LAYOUT["cube_pos"], PRIVILEGED_LAYOUT["ee_pos"], PRIVILEGED_LAYOUT["prev_act"]


def test_stall_freezes_the_arm_for_its_window():
    env, policy, hist = _run_mode("stall", steps=200)
    for s, sch in enumerate(policy.schedules):
        a, b = sch.onset_step + 3, min(sch.onset_step + sch.duration_steps, hist.shape[0] - 1)
        travel = np.linalg.norm(hist[b, s, EE] - hist[a, s, EE])
        assert travel < 0.01, f"slot {s}: EE moved {travel:.3f} m during the stall"
    assert (env.termination != "success").sum() >= 3  # long stalls leave no time to finish


def test_drop_releases_a_lifted_cube_which_falls():
    env, policy, hist = _run_mode("drop", steps=200)
    fell = 0
    for s in range(len(policy.schedules)):
        start = int(policy._drop_start[s])
        if start < 0 or env.episode_step[s] <= start + 25:
            continue  # never lifted after the onset, or the episode ended first (e.g. success)
        # hist[t + 1] holds the result of the action chosen at step t.
        assert (hist[start + 1:start + 11, s, PREV][:, -1] >= 0).all()  # gripper commanded open
        z = hist[start:start + 25, s, CUBE][:, 2]
        fell += (z[0] - z.min()) > 0.02
    assert fell >= 2


def test_knock_pushes_the_cube_without_grasping():
    _, policy, hist = _run_mode("knock", steps=150)
    moved = []
    for s, sch in enumerate(policy.schedules):
        a, b = sch.onset_step, sch.onset_step + sch.duration_steps
        moved.append(np.linalg.norm(hist[b, s, CUBE][:2] - hist[a, s, CUBE][:2]))
        assert hist[a:b, s, CUBE][:, 2].max() < hist[a, s, CUBE][2] + 0.03  # pushed, not lifted
    assert np.median(moved) > 0.05, f"cube displacements {np.round(moved, 3)} m"


def test_missed_grasp_never_lifts_the_cube_in_its_window():
    # Nominally the scripted expert lifts the cube at steps ~70-95 (see experts/degraded.py).
    _, policy, hist = _run_mode("missed_grasp", steps=120)
    off_target = 0
    for s, sch in enumerate(policy.schedules):
        window = hist[sch.onset_step:min(sch.onset_step + sch.duration_steps, hist.shape[0]), s]
        # never carried: the cube centre stays below the success height of 0.06 m (it may tip on an edge)
        assert window[:, CUBE][:, 2].max() < 0.06, f"slot {s} lifted the cube"
        closing = window[:, PREV][:, -1] < 0
        if not closing.any():
            off_target += 1  # stuck beside / on top of the cube, never reached grasp height
        else:
            dist_xy = np.linalg.norm(window[closing][:, EE][:, :2] - window[closing][:, CUBE][:, :2], axis=1)
            off_target += dist_xy.min() > 0.012
    assert off_target >= 3


def test_schedule_is_seeded_and_validated():
    a = draw_schedule(np.random.default_rng(3))
    assert a == draw_schedule(np.random.default_rng(3))
    with pytest.raises(ValueError, match="teleport"):
        draw_schedule(np.random.default_rng(0), {"teleport": 1.0})


def test_source_tags_and_bad_tags():
    from kintsugi_sim.rollouts import episode_id_for, source_tag_of

    class Anonymous:
        pass

    assert source_tag_of(Anonymous(), "ppo-v1(s42-abc,noise=0.1)") == "ppo-v1"
    assert source_tag_of(Anonymous(), "VLA V0 [seed 42]") == "vla-v0"
    with pytest.raises(ValueError, match="source_tag"):
        episode_id_for(0, "nominal", 1, 2, source_tag="Bad Tag")
