"""PPO teacher: PPOExpert interface, checkpoints, training VecEnv, tiny training runs, CLI."""

from dataclasses import replace

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("rsl_rl")
pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.experts.base import Expert  # noqa: E402
from kintsugi_sim.experts.ppo import ActorSpec, PPOExpert, build_actor, load_checkpoint, save_checkpoint  # noqa: E402
from kintsugi_sim.task.config import OBS  # noqa: E402
from kintsugi_sim.task.env import make_env  # noqa: E402
from kintsugi_sim.teachers.config import ImitationConfig, PPOConfig, TeacherConfig, config_by_name, smoke_config  # noqa: E402
from kintsugi_sim.teachers.vecenv import default_success_bonus, make_teacher_vec_env  # noqa: E402

SMALL_SPEC = ActorSpec(hidden_dims=(32, 16))


def _tiny_config(**ppo_overrides) -> TeacherConfig:
    """A few-second run: 1 BC round of 4 episodes, 2 PPO iterations of 4 envs x 8 steps."""
    return TeacherConfig(
        name="test-tiny", actor=SMALL_SPEC,
        imitation=ImitationConfig(rounds=1, episodes_per_round=4, num_envs=4, epochs_per_round=15, batch_size=128),
        ppo=PPOConfig(iterations=2, critic_warmup_iterations=1, num_envs=4, num_steps_per_env=8, num_mini_batches=2,
                      num_learning_epochs=2, **ppo_overrides),
        validation_batches=0,
    )


def _random_actor(seed: int, spec: ActorSpec = SMALL_SPEC):
    torch.manual_seed(seed)
    actor = build_actor(spec)
    with torch.no_grad():  # a non-trivial normalizer, so the reference forward below exercises it
        actor.obs_normalizer._mean.normal_(0.0, 0.1)
        actor.obs_normalizer._std.uniform_(0.5, 2.0)
    return actor


def _obs(num_envs: int, seed: int = 3) -> np.ndarray:
    return make_env(num_envs, seed=seed).privileged_obs()


def test_ppo_expert_acts_with_the_expert_interface_shapes_and_range():
    expert = PPOExpert(5, _random_actor(0), noise_std=0.3, seed=1)
    assert isinstance(expert, Expert)
    actions = expert.act(_obs(5))
    assert actions.shape == (5, 7) and actions.dtype == np.float64
    assert np.all(np.abs(actions) <= 1.0)
    assert set(np.unique(actions[:, 6])) <= {-1.0, 1.0}  # binary gripper


def test_mean_action_matches_an_independent_forward_pass():
    actor = _random_actor(4)
    obs = _obs(3)
    state = actor.state_dict()
    # Reference: normalizer (x - mean) / (std + eps) then Linear/ELU layers, from the raw state dict.
    x = (torch.as_tensor(obs, dtype=torch.float32) - state["obs_normalizer._mean"]) / (
        state["obs_normalizer._std"] + actor.obs_normalizer.eps)
    linear = sorted({k.rsplit(".", 1)[0] for k in state if k.startswith("mlp.")}, key=lambda k: int(k.split(".")[1]))
    for i, name in enumerate(linear):
        x = x @ state[f"{name}.weight"].T + state[f"{name}.bias"]
        if i < len(linear) - 1:
            x = torch.nn.functional.elu(x)
    expert = PPOExpert(3, actor)
    np.testing.assert_allclose(expert.mean_action(obs), x.numpy(), rtol=1e-5, atol=1e-6)
    deterministic = np.clip(x.numpy().astype(np.float64), -1, 1)
    deterministic[:, 6] = np.where(x.numpy()[:, 6] >= 0, 1.0, -1.0)
    np.testing.assert_allclose(expert.act(obs), deterministic, rtol=1e-5, atol=1e-6)


def test_continuation_noise_is_seeded_per_slot():
    actor, obs = _random_actor(1), _obs(4)
    a, b = PPOExpert(4, actor, noise_std=0.2), PPOExpert(4, actor, noise_std=0.2)
    slots = np.arange(4)
    a.reset(slots, np.array([10, 11, 12, 13]))
    b.reset(slots, np.array([10, 11, 12, 13]))
    first_a, first_b = a.act(obs), b.act(obs)
    np.testing.assert_array_equal(first_a, first_b)
    # Reseeding only slot 2 changes only slot 2's noise; the other slots keep their streams.
    a.reset(np.array([2]), np.array([99]))
    b.reset(np.array([2]), np.array([12]))
    second_a, second_b = a.act(obs), b.act(obs)
    np.testing.assert_array_equal(np.delete(second_a, 2, 0), np.delete(second_b, 2, 0))
    assert not np.array_equal(second_a[2, :6], second_b[2, :6])
    # The noise is the documented N(0, noise_std) on the motion channels only: compare with numpy directly.
    c = PPOExpert(1, actor, noise_std=0.05)
    c.reset(np.array([0]), np.array([123]))
    mean = c.mean_action(obs[:1])[0]
    expected = np.clip(mean[:6] + np.random.default_rng(123).normal(0.0, 0.05, 6), -1, 1)
    np.testing.assert_allclose(c.act(obs[:1])[0, :6], expected)


def test_bad_inputs_raise_clear_errors():
    actor = _random_actor(2)
    with pytest.raises(ValueError, match="noise_std"):
        PPOExpert(2, actor, noise_std=-0.1)
    expert = PPOExpert(2, actor)
    with pytest.raises(ValueError, match=r"shape \(3, 45\)"):
        expert.act(np.zeros((3, 45)))
    bad = np.zeros((2, 45))
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        expert.act(bad)
    with pytest.raises(ValueError, match="2 slots but 1 seeds"):
        expert.reset(np.array([0, 1]), np.array([5]))
    with pytest.raises(ValueError, match="unknown teacher config 'huge'"):
        config_by_name("huge")
    with pytest.raises(ValueError, match="validation_seed"):
        TeacherConfig(validation_seed=2026)


def test_checkpoint_round_trip_and_rejection(tmp_path):
    actor = _random_actor(5)
    path = save_checkpoint(tmp_path / "t.pt", actor, {"seed": 7, "note": "x"}, SMALL_SPEC)
    loaded = load_checkpoint(path)
    assert loaded.spec == SMALL_SPEC and loaded.record == {"seed": 7, "note": "x"}
    obs = _obs(3)
    np.testing.assert_array_equal(PPOExpert(3, actor).act(obs), PPOExpert.from_checkpoint(path, 3).act(obs))
    expert = PPOExpert.from_checkpoint(path, 3, noise_std=0.1)
    assert expert.expert_id == f"ppo-v1(s7-{loaded.sha256[:12]},noise=0.1)"
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"model": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="actor_state_dict"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(TypeError, match="not JSON-like"):
        save_checkpoint(tmp_path / "bad.pt", actor, {"obj": object()}, SMALL_SPEC)


def test_success_bonus_closed_form():
    # Isaac Lab lift weights (docs/method.md §4): (1 + 15 + 16 + 5) * 0.02 s per step, / (1 - 0.98) -> 37.
    assert default_success_bonus(0.98) == pytest.approx(37.0)
    assert default_success_bonus(0.0) == pytest.approx(0.74)
    with pytest.raises(ValueError, match="gamma"):
        default_success_bonus(1.0)


def test_teacher_vec_env_binarizes_gripper_pays_the_bonus_and_autoresets():
    from rsl_rl.env import VecEnv

    env = make_teacher_vec_env(3, seed=0, success_bonus=5.0)
    assert isinstance(env, VecEnv)
    obs = env.get_observations()
    assert obs["policy"].shape == (3, 45) and obs["critic"].dtype == torch.float32
    actions = torch.zeros(3, 7)
    actions[:, 6] = torch.tensor([0.3, -0.2, 0.0])
    _, rewards, dones, extras = env.step(actions)
    np.testing.assert_array_equal(env.env.prev_action[:, 6], [1.0, -1.0, 1.0])
    # A state that is already a success: the step's reward is the env reward plus the bonus, and it ends.
    core = env.env
    core.datas[0].qpos[core.index.cube_qpos:core.index.cube_qpos + 3] = core.datas[0].mocap_pos[core.index.goal_mocap]
    core.datas[0].qvel[:] = 0.0
    import mujoco

    mujoco.mj_forward(core.models[0], core.datas[0])
    core._refresh(0)
    before = core.privileged_obs()[0]
    _, rewards, dones, _ = env.step(torch.zeros(3, 7))
    assert int(dones[0]) == 1
    assert float(rewards[0]) > 5.0 and float(rewards[1]) < 1.0
    stats = env.pop_episode_stats()
    assert stats.episodes == 1 and stats.success_rate == 1.0
    assert env.pop_episode_stats().episodes == 0
    assert not np.allclose(core.privileged_obs()[0, OBS.cube_pos], before[OBS.cube_pos])  # slot 0 was reset


def _episode_return(actor, seeds=(11, 12, 13, 14), steps=80) -> float:
    """Undiscounted env reward of the deterministic policy over ``steps`` control steps from fixed resets."""
    env = make_env(len(seeds), seed=0)
    obs = env.reset(seeds=list(seeds))
    expert = PPOExpert(len(seeds), actor)
    total = 0.0
    for _ in range(steps):
        active = env.active_slots()
        if not active.size:
            break
        result = env.step(expert.act(obs), slots=active)
        total += float(result.reward.sum())
        obs = result.obs
    return total / len(seeds)


def test_tiny_training_run_completes_improves_reward_and_is_seed_deterministic(tmp_path):
    from kintsugi_sim.teachers.train import train_teacher

    config = _tiny_config()
    lines: list[str] = []
    first = train_teacher(3, tmp_path / "a", config, log=lines.append)
    second = train_teacher(3, tmp_path / "b", config, log=lambda _: None)
    assert first.checkpoint.name == "teacher_s3.pt" and first.checkpoint.stat().st_size < 1_000_000
    assert (tmp_path / "a" / "teacher_s3_history.csv").is_file()
    history = first.history
    assert list(history["phase"]) == ["imitation", "ppo", "ppo"]
    assert list(history.loc[history.phase == "ppo", "critic_only"]) == [True, False]
    assert any(line.startswith("[ppo] it 2/2") for line in lines)
    # Same seed, same weights (and hence the same actions).
    a, b = load_checkpoint(first.checkpoint), load_checkpoint(second.checkpoint)
    for key, value in a.actor.state_dict().items():
        torch.testing.assert_close(value, b.actor.state_dict()[key], rtol=0, atol=0)
    # Training improves the reward over the untrained actor with the same initialization seed.
    torch.manual_seed(0)
    untrained = build_actor(SMALL_SPEC)
    assert _episode_return(a.actor) > _episode_return(untrained) + 0.1
    assert a.record["seed"] == 3 and a.record["config"]["name"] == "test-tiny"


def test_ppo_phase_changes_the_actor_only_after_critic_warmup(tmp_path):
    from kintsugi_sim.teachers.train import run_ppo

    torch.manual_seed(0)
    actor = build_actor(SMALL_SPEC)
    start = {k: v.clone() for k, v in actor.state_dict().items()}
    warm_only = _tiny_config(learning_rate=1e-3)
    warm_only = replace(warm_only, ppo=replace(warm_only.ppo, iterations=1, critic_warmup_iterations=1))
    run_ppo(actor, warm_only, seed=1, log=lambda _: None)
    for key, value in actor.state_dict().items():
        if key != "distribution.std_param":  # set to ppo.init_std at the start of PPO
            torch.testing.assert_close(value, start[key], rtol=0, atol=0)
    runner, history = run_ppo(actor, _tiny_config(learning_rate=1e-3), seed=1, log=lambda _: None)
    changed = any(not torch.equal(v, start[k]) for k, v in actor.state_dict().items() if k.startswith("mlp."))
    assert changed and len(history) == 2 and np.isfinite(history["steps_per_s"]).all()


def test_smoke_config_is_small():
    cfg = smoke_config()
    assert cfg.imitation.rounds * cfg.imitation.episodes_per_round <= 16 and cfg.ppo.iterations <= 5


def test_cli_train_and_eval_smoke(tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_stats.tables import read_table

    runner = CliRunner()
    out = tmp_path / "teachers"
    result = runner.invoke(app, ["teacher", "train", "--seed", "5", "--out", str(out), "--config", "smoke",
                                 "--iterations", "1"])
    assert result.exit_code == 0, result.output
    # PPO iterations show as one tqdm bar (with ETA), not one line per iteration.
    assert "ppo s5" in result.output and "1/1" in result.output and "[ppo] it" not in result.output
    assert (out / "teacher_s5.pt").is_file()
    table = tmp_path / "episodes.parquet"
    result = runner.invoke(app, ["teacher", "eval", "--checkpoint", str(out / "teacher_s5.pt"), "--batches", "1",
                                 "--envs", "3", "--out", str(table)])
    assert result.exit_code == 0, result.output
    episodes = read_table(table, "episodes")
    assert len(episodes) == 3 and episodes["policy_id"].str.startswith("ppo-v1(s5-").all()
    k = int(episodes["success"].sum())
    assert f"nominal success {k}/3" in result.output
    result = runner.invoke(app, ["teacher", "eval", "--checkpoint", str(tmp_path / "nope.pt")])
    assert result.exit_code != 0 and "does not exist" in " ".join(result.output.replace("│", " ").split())
