"""Teacher training: imitation warm start, PPO fine-tuning with rsl-rl-lib's ``OnPolicyRunner``, selection.

:func:`train_teacher` is what ``kintsugi teacher train`` calls.  It logs one line per imitation round and
per PPO iteration (iteration, mean episode return, success rate of the episodes finished in that
iteration, learning rate, action std, steps/s) through the ``log`` callable, and writes the checkpoint
``teacher_s<seed>.pt`` plus ``teacher_s<seed>_history.csv`` (both phases, one row per round / iteration).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from kintsugi_sim.experts.ppo import ActorSpec, build_actor, save_checkpoint
from kintsugi_sim.teachers.config import TeacherConfig
from kintsugi_sim.teachers.evaluate import evaluate_actor
from kintsugi_sim.teachers.imitation import imitate
from kintsugi_sim.teachers.vecenv import default_success_bonus, make_teacher_vec_env
from kintsugi_stats.layout import TeacherFiles
from kintsugi_stats.validation import check_int_at_least

_STREAM_PPO_ENV, _STREAM_TORCH = 11, 12


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`train_teacher`.

    Attributes
    ----------
    checkpoint : pathlib.Path
        The written teacher checkpoint.
    history : pandas.DataFrame
        ``phase`` ("imitation" / "ppo"), ``iteration`` and the logged metrics, one row per round / iteration.
    validation : dict
        Validation success counts ``{"imitation": (k, n), "ppo": (k, n)}`` (phases that ran and were validated).
    selected : str
        Which actor was written: "imitation" or "ppo".
    wall_time_s : float
        Total training wall time (s), validation included.
    """

    checkpoint: Path
    history: pd.DataFrame
    validation: dict
    selected: str
    wall_time_s: float


def _derived_seed(seed: int, stream: int) -> int:
    return int(np.random.SeedSequence(int(seed), spawn_key=(stream,)).generate_state(1, np.uint32)[0])


def rsl_rl_train_cfg(config: TeacherConfig) -> dict:
    """The rsl-rl-lib ``OnPolicyRunner`` train config of ``config`` (PPO, MLP actor and critic)."""
    ppo, spec = config.ppo, config.actor
    actor_cfg = ActorSpec(**{**spec.__dict__, "init_std": ppo.init_std}).model_cfg()
    critic_cfg = {k: v for k, v in actor_cfg.items() if k != "distribution_cfg"}
    return {
        "num_steps_per_env": ppo.num_steps_per_env,
        "save_interval": 10**9,  # checkpoints are written by train_teacher, not by the runner
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {
            "class_name": "PPO", "learning_rate": ppo.learning_rate, "schedule": ppo.schedule,
            "desired_kl": ppo.desired_kl, "gamma": ppo.gamma, "lam": ppo.lam, "clip_param": ppo.clip_param,
            "entropy_coef": ppo.entropy_coef, "value_loss_coef": ppo.value_loss_coef,
            "max_grad_norm": ppo.max_grad_norm, "num_learning_epochs": ppo.num_learning_epochs,
            "num_mini_batches": ppo.num_mini_batches,
        },
        "actor": actor_cfg,
        "critic": critic_cfg,
    }


def _validate(actor, config: TeacherConfig, label: str, log) -> tuple[int, int]:
    started = time.perf_counter()
    result = evaluate_actor(actor, batches=config.validation_batches, num_envs=config.validation_envs,
                            seed=config.validation_seed, noise_std=config.eval_noise_std, teacher_id=label)
    log(f"[validation] {label}: {result.successes}/{result.episodes_total} "
        f"(seed {config.validation_seed}, {time.perf_counter() - started:.1f} s)")
    return result.successes, result.episodes_total


def run_ppo(actor, config: TeacherConfig, seed: int, log: Callable[[str], None] = print, progress: bool = False):
    """PPO fine-tuning of ``actor`` (in place) with rsl-rl's ``OnPolicyRunner``.

    The runner's actor is initialized from ``actor`` (weights and normalizer; the normalizer is then frozen)
    and its std set to ``config.ppo.init_std``; the critic's normalizer starts from the actor's statistics.
    The first ``critic_warmup_iterations`` iterations update only the critic.  With ``progress`` a tqdm bar
    (iterations, ETA, last return / success / steps per second) replaces the per-iteration log line.

    Returns
    -------
    runner : rsl_rl.runners.OnPolicyRunner
    history : pandas.DataFrame
        One row per iteration: ``iteration, critic_only, episodes, mean_return, mean_length, success_rate,
        learning_rate, action_std, steps_per_s``.
    """
    import torch
    from rsl_rl.runners import OnPolicyRunner

    ppo = config.ppo
    bonus = default_success_bonus(ppo.gamma) if ppo.success_bonus is None else float(ppo.success_bonus)
    env = make_teacher_vec_env(ppo.num_envs, _derived_seed(seed, _STREAM_PPO_ENV), bonus)
    runner = OnPolicyRunner(env, rsl_rl_train_cfg(config), log_dir=None, device="cpu")
    learner = runner.alg.actor
    learner.load_state_dict(actor.state_dict())
    with torch.no_grad():
        learner.distribution.std_param.fill_(ppo.init_std)
        if hasattr(learner.obs_normalizer, "until"):
            learner.obs_normalizer.until = int(learner.obs_normalizer.count)  # keep the imitation normalizer
            critic_norm = runner.alg.critic.obs_normalizer
            for name in ("_mean", "_var", "_std", "count"):
                getattr(critic_norm, name).copy_(getattr(learner.obs_normalizer, name))
    rows = []
    steps_per_iteration = ppo.num_envs * ppo.num_steps_per_env
    bar = tqdm(total=ppo.iterations, desc=f"ppo s{seed}", unit="it", dynamic_ncols=True, disable=not progress)
    for iteration in range(ppo.iterations):
        critic_only = iteration < ppo.critic_warmup_iterations
        for param in learner.parameters():
            param.requires_grad_(not critic_only)
        started = time.perf_counter()
        runner.learn(1)
        elapsed = time.perf_counter() - started
        stats = env.pop_episode_stats()
        std = float(learner.distribution.std_param.detach().mean())
        rows.append({"iteration": iteration, "critic_only": critic_only, "episodes": stats.episodes,
                     "mean_return": stats.mean_return, "mean_length": stats.mean_length,
                     "success_rate": stats.success_rate, "learning_rate": float(runner.alg.learning_rate),
                     "action_std": std, "steps_per_s": steps_per_iteration / elapsed})
        if progress:
            bar.set_postfix(ret=f"{stats.mean_return:.2f}", success=f"{stats.success_rate:.3f}",
                            std=f"{std:.3f}", steps_per_s=f"{steps_per_iteration / elapsed:.0f}",
                            phase="critic" if critic_only else "ppo")
            bar.update(1)
        else:
            log(f"[ppo] it {iteration + 1}/{ppo.iterations}{' (critic only)' if critic_only else ''} "
                f"episodes {stats.episodes} return {stats.mean_return:.2f} success {stats.success_rate:.3f} "
                f"lr {runner.alg.learning_rate:.2e} std {std:.3f} {steps_per_iteration / elapsed:.0f} steps/s")
    bar.close()
    for param in learner.parameters():
        param.requires_grad_(True)
    learner.eval()
    actor.load_state_dict(learner.state_dict())
    actor.eval()
    return runner, pd.DataFrame(rows)


def train_teacher(seed: int, out_dir: str | Path, config: TeacherConfig,
                  log: Callable[[str], None] = print, progress: bool = False) -> TrainResult:
    """Train one teacher (imitation warm start, PPO fine-tuning, validation selection) and save it.

    Parameters
    ----------
    seed : int
        Training seed (non-negative); every random draw derives from it.
    out_dir : path
        Directory for ``teacher_s<seed>.pt`` and ``teacher_s<seed>_history.csv``.
    config : TeacherConfig
    log : callable
        Receives one progress line per imitation round, validation and PPO iteration.
    progress : bool
        Show the PPO iterations as a tqdm bar with ETA instead of one ``log`` line each.
    """
    import torch

    seed = check_int_at_least(seed, "seed", 0)
    started = time.perf_counter()
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(int(config.torch_threads))
    try:
        torch.manual_seed(_derived_seed(seed, _STREAM_TORCH))
        actor = build_actor(config.actor)
        histories, validation = [], {}
        if config.imitation.rounds > 0:
            imitation = imitate(actor, config.imitation, seed, log)
            histories.append(imitation.history.rename(columns={"round": "iteration"}).assign(phase="imitation"))
            if config.validation_batches > 0:
                validation["imitation"] = _validate(actor, config, f"s{seed}-imitation", log)
        selected = "imitation"
        critic = None
        if config.ppo.iterations > 0:
            imitation_state = {k: v.clone() for k, v in actor.state_dict().items()}
            runner, ppo_history = run_ppo(actor, config, seed, log, progress=progress)
            critic = runner.alg.critic
            histories.append(ppo_history.assign(phase="ppo"))
            selected = "ppo"
            if config.validation_batches > 0:
                validation["ppo"] = _validate(actor, config, f"s{seed}-ppo", log)
                if "imitation" in validation and validation["ppo"][0] < validation["imitation"][0]:
                    actor.load_state_dict(imitation_state)
                    selected = "imitation"
            log(f"[select] writing the {selected} actor (validation {validation})")
        wall = time.perf_counter() - started
        history = pd.concat(histories, ignore_index=True)
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        history_path = TeacherFiles(out_dir).history(seed)
        history.to_csv(history_path, index=False)
        record = {
            "seed": seed, "config": config.to_dict(), "selected": selected,
            "validation": {k: list(v) for k, v in validation.items()}, "train_wall_time_s": wall,
            "versions": _versions(),
        }
        path = save_checkpoint(TeacherFiles(out_dir).checkpoint(seed), actor, record, config.actor, critic=critic,
                               iteration=int(config.ppo.iterations))
        log(f"[done] seed {seed}: wrote {path} ({path.stat().st_size / 1024:.0f} KiB) in {wall:.1f} s")
    finally:
        torch.set_num_threads(previous_threads)
    return TrainResult(path, history, validation, selected, wall)


def _versions() -> dict[str, str]:
    return {pkg: version(pkg) for pkg in ("torch", "rsl-rl-lib", "mujoco", "numpy")}
