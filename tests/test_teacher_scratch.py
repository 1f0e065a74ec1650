"""From-scratch PPO teacher (kintsugi_sim.teachers.scratch): smoke training, resumption, refusal of a changed run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("rsl_rl")

from kintsugi_sim.experts.ppo import PPOExpert, load_checkpoint  # noqa: E402
from kintsugi_sim.teachers.scratch import (  # noqa: E402
    CURVE_COLUMNS,
    CURVE_FILE,
    STATE_FILE,
    scratch_config,
    scratch_smoke_config,
    train_from_scratch,
)


def _quiet(_line: str) -> None:
    pass


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("scratch")
    config = scratch_smoke_config()
    first = train_from_scratch(5, run_dir, config, iterations=2, save_every=1, eval_every=2, log=_quiet)
    first_curve = pd.read_csv(run_dir / CURVE_FILE)
    first_actor = {k: v.clone() for k, v in load_checkpoint(first.checkpoint).actor.state_dict().items()}
    second = train_from_scratch(5, run_dir, config, iterations=4, save_every=1, eval_every=2, log=_quiet)
    return run_dir, config, first, first_curve, first_actor, second


def test_resume_continues_iteration_count_and_curve(resumed_run):
    run_dir, _config, first, first_curve, _actor, second = resumed_run
    assert (first.start_iteration, first.end_iteration) == (0, 2)
    assert (second.start_iteration, second.end_iteration) == (2, 4)
    curve = pd.read_csv(run_dir / CURVE_FILE)
    assert tuple(curve.columns) == CURVE_COLUMNS
    assert curve["iteration"].tolist() == [0, 1, 2, 3]
    # The first run's rows survive the second run unchanged: the curve is continued, not restarted.
    pd.testing.assert_frame_equal(curve.iloc[:2].reset_index(drop=True), first_curve)
    assert curve["env_steps"].tolist() == [32, 64, 96, 128]  # 4 envs x 8 steps per iteration
    # Validation ran on iterations 2 and 4 only (eval_every=2), 1 batch x 4 episodes each.
    assert curve["eval_episodes"].fillna(0).tolist() == [0, 4, 0, 4]
    state = torch.load(run_dir / STATE_FILE, weights_only=True)
    assert state["next_iteration"] == 4 and state["seed"] == 5


def test_training_changes_the_actor_and_checkpoint_loads_as_expert(resumed_run):
    _run_dir, _config, _first, _curve, first_actor, second = resumed_run
    loaded = load_checkpoint(second.checkpoint)
    assert loaded.record["iterations"] == 4
    assert loaded.record["config"]["imitation"]["rounds"] == 0  # no warm start
    changed = [k for k, v in loaded.actor.state_dict().items() if k.startswith("mlp.")
               and not torch.equal(v, first_actor[k])]
    assert changed, "iterations 3-4 did not update the actor"
    expert = PPOExpert.from_checkpoint(second.checkpoint, 2)
    actions = expert.act(np.zeros((2, 45)))
    assert actions.shape == (2, 7) and np.all(np.abs(actions) <= 1)
    assert expert.expert_id.startswith("ppo-v1(s5-")


def test_rerun_at_target_trains_nothing(resumed_run):
    run_dir, config, *_ = resumed_run
    again = train_from_scratch(5, run_dir, config, iterations=4, save_every=1, eval_every=0, log=_quiet)
    assert (again.start_iteration, again.end_iteration) == (4, 4)
    assert len(pd.read_csv(run_dir / CURVE_FILE)) == 4


def test_refuses_other_seed_or_configuration(resumed_run):
    run_dir, config, *_ = resumed_run
    with pytest.raises(ValueError, match="seed 5, not seed 6"):
        train_from_scratch(6, run_dir, config, iterations=5, log=_quiet)
    changed = replace(config, ppo=replace(config.ppo, entropy_coef=0.0))
    with pytest.raises(ValueError, match=r"ppo\.entropy_coef"):
        train_from_scratch(5, run_dir, changed, iterations=5, log=_quiet)


def test_refuses_imitation_warm_start(tmp_path):
    config = scratch_config()
    warm = replace(config, imitation=replace(config.imitation, rounds=1))
    with pytest.raises(ValueError, match="imitation.rounds=1"):
        train_from_scratch(0, tmp_path, warm, iterations=1, log=_quiet)


def test_scratch_recipe_is_isaac_lab_lift():
    # Isaac Lab source/isaaclab_tasks/.../lift/config/franka/agents/rsl_rl_ppo_cfg.py (LiftCubePPORunnerCfg).
    ppo = scratch_config().ppo
    assert (ppo.learning_rate, ppo.entropy_coef, ppo.init_std, ppo.desired_kl) == (1e-4, 0.006, 1.0, 0.01)
    assert (ppo.gamma, ppo.lam, ppo.num_steps_per_env, ppo.num_learning_epochs, ppo.num_mini_batches) == (
        0.98, 0.95, 24, 5, 4)


def test_cli_train_scratch_runs_and_resumes(tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    args = ["teacher", "train-scratch", "--seed", "2", "--out", str(tmp_path), "--config", "scratch-smoke",
            "--eval-every", "0", "--save-every", "1"]
    first = runner.invoke(app, [*args, "--iterations", "1"])
    assert first.exit_code == 0, first.output
    assert "iterations 0 -> 1" in first.output and "no validation yet" in first.output
    second = runner.invoke(app, [*args, "--iterations", "2"])
    assert second.exit_code == 0 and "iterations 1 -> 2" in second.output
    assert pd.read_csv(tmp_path / CURVE_FILE)["iteration"].tolist() == [0, 1]
    bad = runner.invoke(app, ["teacher", "train-scratch", "--out", str(tmp_path), "--config", "nope"])
    assert bad.exit_code == 2 and "'nope'" in bad.output and "scratch-smoke" in bad.output


def test_wall_time_budget_stops_the_run_and_is_kept_across_resumptions(tmp_path):
    config = scratch_smoke_config()
    # A budget far below one iteration's wall time: the run stops after its first iteration, evaluated + saved.
    first = train_from_scratch(3, tmp_path, config, iterations=10, save_every=5, eval_every=50,
                               max_wall_time_s=1e-6, log=_quiet)
    assert (first.start_iteration, first.end_iteration) == (0, 1)
    curve = pd.read_csv(tmp_path / CURVE_FILE)
    assert curve["iteration"].tolist() == [0]
    assert curve["eval_episodes"].iloc[0] > 0  # the stopping iteration is validated
    assert torch.load(tmp_path / STATE_FILE, weights_only=False)["next_iteration"] == 1
    again = train_from_scratch(3, tmp_path, config, iterations=10, max_wall_time_s=1e-6, log=_quiet)
    assert (again.start_iteration, again.end_iteration) == (1, 1)
    assert pd.read_csv(tmp_path / CURVE_FILE)["iteration"].tolist() == [0]
    with pytest.raises(ValueError, match="max_wall_time_s"):
        train_from_scratch(3, tmp_path, config, iterations=10, max_wall_time_s=0.0, log=_quiet)
