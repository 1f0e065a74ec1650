"""The PPO teacher with the scripted expert's AR(1) continuation noise (the second branch expert).

Checks: the AR(1) process's marginal standard deviation and autocorrelation against the closed forms
(σ at every step, ρ^k at lag k), the teacher's noise is the scripted expert's noise (same code, same draws),
zero noise is the deterministic mean policy, ρ = 0 keeps the i.i.d. per-step sequence of earlier tables,
the expert_id names the checkpoint and the noise, and branch tables are identical whatever the slot,
batch size or work-unit size.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("rsl_rl")
pytest.importorskip("mujoco")

from kintsugi_sim.experts.noise import NOISE_BLOCK, AR1Noise  # noqa: E402
from kintsugi_sim.experts.ppo import (  # noqa: E402
    ActorSpec,
    PPOExpert,
    binarize_gripper,
    build_actor,
    ppo_expert_factory,
    save_checkpoint,
)
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL_SPEC = ActorSpec(hidden_dims=(32, 16), init_std=0.05)
S7 = ROOT / "data" / "teachers" / "scratch_s7" / "teacher_scratch_s7.pt"


def _actor(seed=0):
    torch.manual_seed(seed)
    actor = build_actor(SMALL_SPEC)
    with torch.no_grad():  # small output weights keep the mean far from the clip at ±1
        actor.mlp[-1].weight.mul_(0.05)
        actor.mlp[-1].bias.zero_()
    return actor


def _obs(num_envs, seed=3):
    return make_env(num_envs, seed=seed).privileged_obs()


# ------------------------------------------------------------------------------ the AR(1) process


def test_ar1_marginal_std_and_autocorrelation_match_the_closed_form():
    rho, steps = 0.8, 40_000
    noise = AR1Noise(2, dim=6, correlation=rho)
    noise.reset(np.array([0, 1]), np.array([21, 22]))
    e = np.stack([noise.draw() for _ in range(steps)])  # (steps, 2, 6)
    series = e.reshape(steps, -1).T  # 12 series of one slot-channel each
    # Stationary AR(1) e_t = ρ e_{t-1} + √(1−ρ²) ξ_t: Var e_t = 1 and corr(e_t, e_{t+k}) = ρ^k (closed form).
    # Standard errors (Bartlett): Var(s²) ≈ 2(1+ρ²)/((1−ρ²) n) → 0.021 per series, 0.006 over 12;
    # Var(r_k) ≈ (1+ρ²)(1−ρ^{2k})/(1−ρ²) / n − 2kρ^{2k}/n → ≤ 0.009 per series, ≤ 0.003 over 12.
    assert abs(series.var(axis=1).mean() - 1.0) < 0.025
    for k in (1, 2, 5, 10):
        lag = np.mean([np.corrcoef(s[:-k], s[k:])[0, 1] for s in series])
        assert abs(lag - rho**k) < 0.015, (k, lag, rho**k)
    # Channels and slots are independent chains.
    cross = np.corrcoef(series)[np.triu_indices(12, 1)]
    assert np.abs(cross).max() < 0.06


def test_ar1_is_stationary_from_its_first_draw():
    # Across many trial seeds the first draws e_0, e_1 and e_10 are each N(0, 1), with corr(e_0, e_k) = ρ^k.
    rho, trials = 0.8, 4_000
    noise = AR1Noise(trials, dim=1, correlation=rho)
    noise.reset(np.arange(trials), np.arange(trials) + 1000)
    e = np.stack([noise.draw()[:, 0] for _ in range(11)])  # (11 steps, trials)
    for t in (0, 1, 10):
        assert abs(e[t].std() - 1.0) < 0.05  # SE of a sample std with n = 4000: 0.011
    assert abs(np.corrcoef(e[0], e[1])[0, 1] - rho) < 0.03
    assert abs(np.corrcoef(e[0], e[10])[0, 1] - rho**10) < 0.05


def test_block_draws_equal_per_step_draws_and_a_reset_restarts_the_chain():
    noise = AR1Noise(1, dim=6, correlation=0.0)
    noise.reset(np.array([0]), np.array([5]))
    blocked = np.stack([noise.draw()[0] for _ in range(NOISE_BLOCK + 10)])  # crosses a block boundary
    rng = np.random.default_rng(5)
    np.testing.assert_array_equal(blocked, np.stack([rng.standard_normal(6) for _ in range(NOISE_BLOCK + 10)]))
    chained = AR1Noise(1, dim=6, correlation=0.9)
    chained.reset(np.array([0]), np.array([5]))
    first = np.stack([chained.draw() for _ in range(20)])
    chained.reset(np.array([0]), np.array([5]))
    np.testing.assert_array_equal(np.stack([chained.draw() for _ in range(20)]), first)
    np.testing.assert_array_equal(first[0, 0], blocked[0])  # the chain starts at the first white draw


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_bad_correlation_is_refused(bad):
    with pytest.raises(ValueError, match="noise_correlation"):
        AR1Noise(1, correlation=bad)
    with pytest.raises(ValueError, match="noise_correlation"):
        PPOExpert(1, _actor(), noise_std=0.3, noise_correlation=bad)
    with pytest.raises(ValueError, match="sample_policy"):
        PPOExpert(1, _actor(), sample_policy=True, noise_correlation=0.8)


# ------------------------------------------------------------------------------ the teacher with that noise


def test_teacher_noise_is_the_scripted_experts_noise_scaled_by_sigma():
    sigma, rho, steps = 0.05, 0.8, 40
    obs = _obs(3)
    teacher = PPOExpert(3, _actor(), noise_std=sigma, noise_correlation=rho)
    scripted = ScriptedExpert(3, noise_std=sigma, noise_correlation=rho)
    seeds = np.array([101, 7, 55])
    teacher.reset(np.arange(3), seeds)
    scripted.reset(np.arange(3), seeds)
    mean = teacher.mean_action(obs)
    assert np.abs(mean[:, :6]).max() < 1 - 5 * sigma, "the test actor's mean must stay away from the clip"
    for _ in range(steps):
        deviation = teacher.act(obs)[:, :6] - mean[:, :6]
        np.testing.assert_allclose(deviation, sigma * scripted._next_noise(), rtol=0, atol=1e-12)


def test_zero_noise_is_the_deterministic_mean_policy():
    obs = _obs(4)
    for rho in (0.0, 0.8):
        expert = PPOExpert(4, _actor(1), noise_std=0.0, noise_correlation=rho)
        expert.reset(np.arange(4), np.array([1, 2, 3, 4]))
        expected = np.clip(binarize_gripper(expert.mean_action(obs)), -1.0, 1.0)
        for _ in range(3):
            np.testing.assert_array_equal(expert.act(obs), expected)
        assert expert.expert_id == "ppo-v1(untrained,noise=0" + (",rho=0.8)" if rho else ")")


def test_iid_teacher_noise_keeps_the_per_step_normal_sequence_of_earlier_tables():
    # rho = 0 must reproduce the earlier i.i.d. convention rng.normal(0, sigma, 6) per step, so the shipped
    # teacher-audit tables (noise 0.1) stay reproducible.
    sigma, obs = 0.05, _obs(1)
    expert = PPOExpert(1, _actor(2), noise_std=sigma)
    expert.reset(np.array([0]), np.array([123]))
    mean = expert.mean_action(obs)[0, :6]
    rng = np.random.default_rng(123)
    for _ in range(NOISE_BLOCK + 3):
        np.testing.assert_array_equal(expert.act(obs)[0, :6], np.clip(mean + rng.normal(0.0, sigma, 6), -1, 1))
    assert expert.expert_id == "ppo-v1(untrained,noise=0.05)"


def test_expert_id_names_the_checkpoint_and_the_noise(tmp_path):
    path = save_checkpoint(tmp_path / "t.pt", _actor(3), {"seed": 5}, SMALL_SPEC)
    sha12 = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    expert = ppo_expert_factory(2, str(path), noise_std=0.3, noise_correlation=0.8)
    assert expert.expert_id == f"ppo-v1(s5-{sha12},noise=0.3,rho=0.8)"
    assert ppo_expert_factory(2, str(path), noise_std=0.3).expert_id == f"ppo-v1(s5-{sha12},noise=0.3)"
    if S7.is_file():
        s7 = PPOExpert.from_checkpoint(S7, 1, noise_std=0.3, noise_correlation=0.8)
        s7_sha = hashlib.sha256(S7.read_bytes()).hexdigest()[:12]
        assert s7.expert_id == f"ppo-v1(s7-{s7_sha},noise=0.3,rho=0.8)"


# ------------------------------------------------------------------------------ branch tables


@pytest.fixture(scope="module")
def teacher_checkpoint(tmp_path_factory) -> Path:
    return save_checkpoint(tmp_path_factory.mktemp("teacher") / "ar1.pt", _actor(4), {"seed": 4}, SMALL_SPEC)


@pytest.fixture(scope="module")
def states():
    """Three late checkpoints of one failed episode of the shipped corpus (short remaining budgets)."""
    corpus = ROOT / "data" / "source_corpus"
    if not (corpus / "snapshots.parquet").is_file():
        pytest.skip("shipped source corpus absent")
    from kintsugi_sim.campaign import branch_states

    snapshots = pd.read_parquet(corpus / "snapshots.parquet")
    episodes = pd.read_parquet(corpus / "source_episodes.parquet")
    table = branch_states(snapshots, episodes)
    episode = sorted(table.loc[table["eligible"], "source_episode_id"])[0]
    rows = table[(table["source_episode_id"] == episode) & (table["checkpoint_step"] >= 220)]
    return rows.sort_values("checkpoint_step").head(3).reset_index(drop=True)


def _campaign(states, checkpoint, num_envs, unit_trials):
    from kintsugi_sim.campaign import measure_recoverability
    from kintsugi_sim.campaign_config import CampaignConfig

    config = CampaignConfig(budgets=(3, 5), horizon=15, expert="external", num_envs=num_envs,
                            unit_trials=unit_trials, noise_std=0.3, noise_correlation=0.8)
    factory = functools.partial(ppo_expert_factory, checkpoint=str(checkpoint), noise_std=0.3,
                                noise_correlation=0.8)
    return measure_recoverability(states, config, factory, progress=False)


def test_branch_tables_are_identical_across_slots_batch_sizes_and_units(states, teacher_checkpoint):
    one = _campaign(states, teacher_checkpoint, num_envs=1, unit_trials=1).outcomes
    many = _campaign(states, teacher_checkpoint, num_envs=4, unit_trials=7).outcomes
    pd.testing.assert_frame_equal(one, many)
    assert one.groupby("state_id").size().min() >= 3  # every state got the first ladder stage
    expert_id = PPOExpert.from_checkpoint(teacher_checkpoint, 1, noise_std=0.3, noise_correlation=0.8).expert_id
    assert set(one["expert_id"]) == {expert_id} and "rho=0.8" in expert_id


def test_one_trial_replays_identically_in_any_slot(states, teacher_checkpoint):
    import dataclasses

    from kintsugi_sim.campaign import replay_trial

    factory = functools.partial(ppo_expert_factory, checkpoint=str(teacher_checkpoint), noise_std=0.3,
                                noise_correlation=0.8)
    blob = states["snapshot_bytes"].iloc[0]
    alone = replay_trial(blob, 4242, factory, horizon=15)
    in_slot_2 = replay_trial(blob, 4242, factory, horizon=15, slot=2, num_envs=3)
    np.testing.assert_equal(dataclasses.astuple(alone), dataclasses.astuple(in_slot_2))


def _trajectory(checkpoint, snapshot_bytes, seed, steps=20):
    from kintsugi_sim.task.snapshot import Snapshot

    env = make_env(1, seed=0)
    env.restore(0, Snapshot.from_bytes(snapshot_bytes))
    expert = ppo_expert_factory(1, str(checkpoint), noise_std=0.3, noise_correlation=0.8)
    expert.reset(np.array([0]), np.array([seed]))
    rows = []
    for _ in range(steps):
        env.step(expert.act(env.privileged_obs()))
        rows.append(env.privileged_obs()[0].copy())
    return np.stack(rows)


def test_different_trial_seeds_give_different_continuations(states, teacher_checkpoint):
    blob = states["snapshot_bytes"].iloc[0]
    first = _trajectory(teacher_checkpoint, blob, 11)
    np.testing.assert_array_equal(first, _trajectory(teacher_checkpoint, blob, 11))
    assert np.abs(_trajectory(teacher_checkpoint, blob, 12) - first).max() > 1e-3


# ------------------------------------------------------------------------------ the command line


def test_branch_cli_runs_the_teacher_with_ar1_noise(tmp_path, states, teacher_checkpoint):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    refused = runner.invoke(app, ["sim", "branch", "--teacher-noise", "ar1", "--out", str(tmp_path / "x.parquet")])
    assert refused.exit_code == 2 and "--teacher-noise ar1 needs --teacher" in refused.output
    episode = states["source_episode_id"].iloc[0]
    out = tmp_path / "branch_outcomes_s.parquet"
    result = runner.invoke(app, [
        "sim", "branch", "--data", str(ROOT / "data" / "source_corpus"), "--episodes", episode,
        "--teacher", str(teacher_checkpoint), "--teacher-noise", "ar1", "--noise-std", "0.25",
        "--noise-correlation", "0.7", "--budgets", "1", "--horizon", "3", "--workers", "1", "--executor", "serial",
        "--out", str(out)])
    assert result.exit_code == 0, result.output
    table = pd.read_parquet(out)
    sha12 = hashlib.sha256(teacher_checkpoint.read_bytes()).hexdigest()[:12]
    assert set(table["expert_id"]) == {f"ppo-v1(s4-{sha12},noise=0.25,rho=0.7)"}
    assert (tmp_path / "branch_campaigns_s.parquet").is_file()
