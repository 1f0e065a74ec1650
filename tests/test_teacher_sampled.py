"""Teacher-sampled branch expert: continuations sample the PPO teacher's own Gaussian policy per trial seed."""

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("rsl_rl")

from kintsugi_sim.experts.ppo import ActorSpec, PPOExpert, build_actor, policy_std, ppo_expert_factory, save_checkpoint  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402

SMALL_SPEC = ActorSpec(hidden_dims=(32, 16), init_std=0.05)


def _actor(seed=0, std=None, spec=SMALL_SPEC):
    torch.manual_seed(seed)
    actor = build_actor(spec)
    if std is not None:
        with torch.no_grad():
            actor.distribution.std_param.copy_(torch.as_tensor(std, dtype=torch.float32))
    return actor


def _obs(num_envs, seed=3):
    return make_env(num_envs, seed=seed).privileged_obs()


def test_policy_std_reads_the_learned_standard_deviation():
    std = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07]
    np.testing.assert_allclose(policy_std(_actor(std=std)), std, rtol=1e-6)
    log_spec = ActorSpec(hidden_dims=(8,), init_std=0.25)
    log_actor = _actor(spec=log_spec)
    cfg = log_spec.model_cfg()["distribution_cfg"]
    assert cfg["std_type"] == "scalar"  # what the shipped teachers use; the helper reads either kind
    np.testing.assert_allclose(policy_std(log_actor), 0.25, rtol=1e-6)


def test_samples_follow_the_policy_gaussian_on_every_motion_channel():
    std = np.array([0.02, 0.03, 0.04, 0.05, 0.02, 0.03, 0.04])
    expert = PPOExpert(4, _actor(std=std), sample_policy=True)
    obs = _obs(4)
    mean = expert.mean_action(obs)
    assert np.all(np.abs(mean[:, :6]) < 1 - 6 * std[:6]), "choose an actor whose mean is far from the clip"
    expert.reset(np.arange(4), np.array([11, 12, 13, 14]))
    deviations = np.stack([expert.act(obs)[:, :6] - mean[:, :6] for _ in range(500)])  # (500, 4, 6)
    z = (deviations / std[:6]).reshape(-1, 6)
    # 2000 standard-normal draws per channel: sample std within 10 % of 1 (SE ≈ 1.6 %), mean near 0
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.1)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=0.1)


def test_same_trial_seed_same_actions_different_seed_different_actions():
    actor = _actor(std=[0.05] * 7)
    obs = _obs(3)
    a, b = PPOExpert(3, actor, sample_policy=True), PPOExpert(3, actor, sample_policy=True)
    a.reset(np.array([0, 1, 2]), np.array([7, 7, 8]))
    b.reset(np.array([2, 0, 1]), np.array([7, 7, 7]))  # seed 7 in other slots, slot order shuffled
    first, second = a.act(obs), b.act(obs)
    np.testing.assert_array_equal(first[0, :6] - a.mean_action(obs)[0, :6],
                                  second[2, :6] - b.mean_action(obs)[2, :6])  # same seed, any slot
    assert not np.allclose(first[2, :6] - a.mean_action(obs)[2, :6], first[1, :6] - a.mean_action(obs)[1, :6])


def test_expert_id_tells_sampled_from_noise_continuations():
    actor = _actor(std=[0.05] * 7)
    sampled = PPOExpert(1, actor, sample_policy=True, teacher_id="t")
    noisy = PPOExpert(1, actor, noise_std=0.05, teacher_id="t")
    assert "sample=policy" in sampled.expert_id and "std=[0.05," in sampled.expert_id
    assert sampled.expert_id != noisy.expert_id and "sample" not in noisy.expert_id
    with pytest.raises(ValueError, match="noise_std must be 0"):
        PPOExpert(1, actor, noise_std=0.1, sample_policy=True)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    # A teacher with a wide policy, so sampled continuations of one state visibly differ.
    path = tmp_path_factory.mktemp("teacher") / "wide.pt"
    save_checkpoint(path, _actor(5, std=[0.6] * 7), {"seed": 5}, SMALL_SPEC)
    return path


@pytest.fixture(scope="module")
def snapshot():
    env = make_env(1, seed=0)
    env.reset(seeds=[4])
    for _ in range(20):
        env.step(np.zeros((1, 7)))
    return env.snapshot(0)


def _trajectory(checkpoint, snapshot, seed, slot=0, num_envs=1, steps=25):
    """Observations of one sampled continuation from ``snapshot`` run in ``slot`` (as the branch runner does)."""
    env = make_env(num_envs, seed=0)
    for s in range(num_envs):
        env.restore(s, snapshot)
    expert = ppo_expert_factory(num_envs, str(checkpoint), sample_policy=True)
    expert.reset(np.arange(num_envs), np.array([seed + 1 + s if s != slot else seed for s in range(num_envs)]))
    rows = []
    for _ in range(steps):
        env.step(expert.act(env.privileged_obs()))
        rows.append(env.privileged_obs()[slot].copy())
    return np.stack(rows)


def test_continuations_repeat_per_seed_in_any_slot_and_differ_across_seeds(checkpoint, snapshot):
    first = _trajectory(checkpoint, snapshot, 101)
    np.testing.assert_array_equal(first, _trajectory(checkpoint, snapshot, 101, slot=1, num_envs=2))
    others = [_trajectory(checkpoint, snapshot, s) for s in (202, 303)]
    for other in others:
        assert np.abs(other - first).max() > 1e-3


def test_branch_engine_outcome_repeats_per_seed(checkpoint, snapshot):
    from kintsugi_sim.campaign import replay_trial

    factory = functools.partial(ppo_expert_factory, checkpoint=str(checkpoint), sample_policy=True)
    blob = snapshot.to_bytes()
    outcome = replay_trial(blob, 101, factory, horizon=20)
    np.testing.assert_equal(dataclasses.astuple(outcome),  # NaN steps_to_success compares equal here
                            dataclasses.astuple(replay_trial(blob, 101, factory, horizon=20, slot=1, num_envs=2)))
    assert outcome.policy_steps >= 1 and outcome.branch_seed == 101


def test_branch_cli_refuses_missing_teacher_and_unknown_episodes(tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["sim", "branch", "--teacher", str(tmp_path / "nope.pt"), "--out",
                                 str(tmp_path / "b.parquet")])
    assert result.exit_code == 2 and "--teacher checkpoint" in result.output and "Traceback" not in result.output
    data = Path(__file__).resolve().parents[1] / "data"
    if not (data / "snapshots.parquet").is_file():
        pytest.skip("shipped source tables absent")
    result = runner.invoke(app, ["sim", "branch", "--data", str(data), "--episodes", "no-such-episode",
                                 "--out", str(tmp_path / "b.parquet")])
    assert result.exit_code == 2 and "no-such-episode" in result.output and "Traceback" not in result.output
