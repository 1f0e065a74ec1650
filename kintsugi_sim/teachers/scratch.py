"""An independently trained teacher: rsl-rl PPO from scratch (no imitation warm start), resumable.

The shipped teachers (:mod:`kintsugi_sim.teachers.train`) are all distilled from the scripted expert, so
they agree with it and with each other far more than the paper's independently trained teachers do.  This
module trains a teacher from random weights with rsl-rl-lib's ``OnPolicyRunner`` and Isaac Lab's lift PPO
hyper-parameters (:func:`scratch_config`), on the same training env (lift reward + terminal success bonus,
binary gripper; :mod:`kintsugi_sim.teachers.vecenv`).

**Resumption.**  Everything lives in one run directory:

* ``scratch_state.pt`` — the full training state (actor, critic, optimizer, learning rate of the adaptive
  schedule, torch RNG state, next iteration, seed and configuration), written atomically every
  ``save_every`` iterations and at the end;
* ``learning_curve.csv`` — one row per finished iteration (rewritten together with the state, so the
  two always agree);
* ``teacher_scratch_s<seed>.pt`` — the current actor as a teacher checkpoint that
  :class:`~kintsugi_sim.experts.ppo.PPOExpert` loads.

Calling :func:`train_from_scratch` again with the same seed and configuration and a larger ``iterations``
continues at the stored iteration; iterations after the last save of an interrupted run are redone.  The
training env is rebuilt on resumption with reset seeds derived from ``(seed, start iteration)``, so a run
is a pure function of its seed and of the iterations at which it was resumed (not bit-identical to an
uninterrupted run, whose env would have continued its episodes).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.experts.ppo import ActorSpec, save_checkpoint
from kintsugi_sim.teachers.config import ImitationConfig, PPOConfig, TeacherConfig
from kintsugi_sim.teachers.evaluate import evaluate_actor
from kintsugi_sim.teachers.train import _versions, rsl_rl_train_cfg
from kintsugi_sim.teachers.vecenv import default_success_bonus, make_teacher_vec_env
from kintsugi_stats.layout import ScratchRun
from kintsugi_stats.validation import check_int_at_least

__all__ = ["ScratchResult", "scratch_config", "scratch_smoke_config", "train_from_scratch",
           "STATE_FILE", "CURVE_FILE", "CURVE_COLUMNS"]

STATE_FILE = ScratchRun(Path(), 0).state.name
CURVE_FILE = ScratchRun(Path(), 0).curve.name
#: Columns of the learning curve; ``eval_success`` is NaN except on evaluation iterations.
CURVE_COLUMNS = ("iteration", "env_steps", "episodes", "mean_return", "mean_length", "success_rate",
                 "learning_rate", "action_std", "steps_per_s", "wall_time_s", "eval_successes", "eval_episodes",
                 "eval_success")
_STREAM_ENV, _STREAM_TORCH = 21, 22


def scratch_config() -> TeacherConfig:
    """Isaac Lab's ``Isaac-Lift-Cube-Franka-v0`` rsl-rl PPO recipe, from random weights.

    lr 1e-4 (adaptive, KL 0.01), entropy 0.006, initial std 1.0, γ = 0.98, λ = 0.95, 24 steps per env,
    5 epochs × 4 mini-batches, MLP [256, 128, 64] ELU.  Isaac Lab uses 4096 envs; a 2-core CPU affords 64.
    Unlike Isaac Lab's lift, observations are normalized empirically (the shipped teachers' ActorSpec).
    ``ppo.iterations`` is the default target; the CLI usually overrides it.  Validation uses 2 × 32
    episodes at seed 7 000 001 (not the canonical 2026) with the canonical noise 0.1.
    """
    return TeacherConfig(
        name="scratch",
        actor=ActorSpec(init_std=1.0),
        imitation=ImitationConfig(rounds=0),
        ppo=PPOConfig(iterations=3000, critic_warmup_iterations=0, num_envs=64, num_steps_per_env=24,
                      learning_rate=1e-4, schedule="adaptive", desired_kl=0.01, init_std=1.0,
                      entropy_coef=0.006, num_learning_epochs=5, num_mini_batches=4),
    )


def scratch_smoke_config() -> TeacherConfig:
    """A seconds-long variant of :func:`scratch_config` for tests (4 envs, 8 steps per iteration)."""
    base = scratch_config()
    return replace(base, name="scratch-smoke", ppo=replace(base.ppo, iterations=3, num_envs=4, num_steps_per_env=8,
                                                           num_mini_batches=2, num_learning_epochs=1),
                   validation_batches=1, validation_envs=4)


@dataclass(frozen=True)
class ScratchResult:
    """Outcome of :func:`train_from_scratch`.

    Attributes
    ----------
    run_dir : pathlib.Path
    checkpoint : pathlib.Path
        Teacher checkpoint of the current actor (``teacher_scratch_s<seed>.pt``).
    curve : pandas.DataFrame
        The whole learning curve so far (:data:`CURVE_COLUMNS`), all runs of this directory.
    start_iteration, end_iteration : int
        Iterations run by this call are ``start_iteration .. end_iteration - 1``.
    wall_time_s : float
        Wall time of this call (s).
    """

    run_dir: Path
    checkpoint: Path
    curve: pd.DataFrame
    start_iteration: int
    end_iteration: int
    wall_time_s: float


def _derived_seed(seed: int, *key: int) -> int:
    return int(np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)).generate_state(1, np.uint32)[0])


def _atomic_torch_save(payload: dict, path: Path) -> None:
    import torch

    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def _atomic_csv(frame: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    frame.to_csv(tmp, index=False)
    os.replace(tmp, path)


def _load_state(path: Path, seed: int, config: TeacherConfig) -> dict:
    import torch

    state = torch.load(path, map_location="cpu", weights_only=True)
    if int(state["seed"]) != seed:
        raise ValueError(f"{path}: run directory holds seed {state['seed']}, not seed {seed}; use another --out")
    stored, wanted = state["config"], _comparable(config)
    changed = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
    if changed:
        raise ValueError(f"{path}: configuration differs from the stored run in field(s) {changed}; "
                         f"use another --out or the same configuration")
    return state


def _comparable(config: TeacherConfig) -> dict:
    """Flat dict of the settings that must not change across resumption (``ppo.iterations`` may)."""
    flat = {}
    for section, values in config.to_dict().items():
        if isinstance(values, dict):
            flat.update({f"{section}.{k}": (list(v) if isinstance(v, tuple) else v) for k, v in values.items()})
        else:
            flat[section] = values
    flat.pop("ppo.iterations")
    flat.pop("name")
    return flat


def train_from_scratch(seed: int, run_dir: str | Path, config: TeacherConfig | None = None,
                       iterations: int | None = None, *, save_every: int = 10, eval_every: int = 50,
                       max_wall_time_s: float | None = None, log: Callable[[str], None] = print) -> ScratchResult:
    """Train (or continue training) a PPO teacher from random weights up to ``iterations`` iterations.

    Parameters
    ----------
    seed : int
        Training seed (non-negative); torch initialisation and env resets derive from it.
    run_dir : path
        Run directory (files in the module docstring); an existing run is continued.
    config : TeacherConfig, optional
        :func:`scratch_config` by default.  ``imitation.rounds`` must be 0.
    iterations : int, optional
        Total iterations the run should reach (default ``config.ppo.iterations``).  If the stored run is
        already there, nothing is trained.
    save_every : int
        Iterations between saves of the state and the curve (≥ 1).
    eval_every : int
        Iterations between validation evaluations (``config.validation_batches × validation_envs``
        episodes at ``config.eval_noise_std``, deterministic mean plus that noise); 0 disables them.  The
        last iteration of the call is always evaluated when evaluations are enabled.
    max_wall_time_s : float, optional
        Training wall-time budget of the whole run in seconds, summed over resumptions (the issue's 3 h of
        2-core compute is 10 800).  The call stops after the first iteration that reaches it, evaluates and
        saves; a run already past it trains nothing.
    log : callable
        Receives one line per iteration.

    Returns
    -------
    ScratchResult

    Raises
    ------
    ValueError
        Bad seed / counts, an imitation warm start in ``config``, or a run directory trained with another
        seed or configuration (names the differing fields).
    """
    import torch
    from rsl_rl.runners import OnPolicyRunner

    config = config or scratch_config()
    seed = check_int_at_least(seed, "seed", 0)
    if config.imitation.rounds != 0:
        raise ValueError(f"a from-scratch teacher has no imitation warm start; got imitation.rounds="
                         f"{config.imitation.rounds}")
    target = int(config.ppo.iterations if iterations is None else iterations)
    if target < 1 or save_every < 1 or eval_every < 0:
        raise ValueError(f"need iterations >= 1, save_every >= 1, eval_every >= 0; got {target}, {save_every}, "
                         f"{eval_every}")
    if max_wall_time_s is not None and not max_wall_time_s > 0:
        raise ValueError(f"max_wall_time_s must be > 0 seconds, got {max_wall_time_s!r}")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    files = ScratchRun(run_dir, seed)
    state_path, curve_path, checkpoint_path = files.state, files.curve, files.checkpoint
    started = time.perf_counter()
    ppo = config.ppo
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(int(config.torch_threads))
    try:
        state = _load_state(state_path, seed, config) if state_path.is_file() else None
        start = int(state["next_iteration"]) if state else 0
        prior_wall = float(state["wall_time_s"]) if state else 0.0
        curve = pd.read_csv(curve_path) if (state and curve_path.is_file()) else pd.DataFrame(columns=CURVE_COLUMNS)
        curve = curve[curve["iteration"] < start]
        if state is None:
            torch.manual_seed(_derived_seed(seed, _STREAM_TORCH))
        bonus = default_success_bonus(ppo.gamma) if ppo.success_bonus is None else float(ppo.success_bonus)
        env = make_teacher_vec_env(ppo.num_envs, _derived_seed(seed, _STREAM_ENV, start), bonus)
        runner = OnPolicyRunner(env, rsl_rl_train_cfg(config), log_dir=None, device="cpu")
        if state is not None:
            runner.alg.load(state, None, strict=True)
            torch.set_rng_state(state["torch_rng_state"])
            log(f"[scratch] resuming {run_dir} at iteration {start} (target {target})")
        else:
            log(f"[scratch] new run in {run_dir}, seed {seed}, target {target} iterations")
        learner = runner.alg.get_policy()
        steps_per_iteration = ppo.num_envs * ppo.num_steps_per_env
        rows = curve.to_dict("records")
        if max_wall_time_s is not None and prior_wall >= max_wall_time_s:
            log(f"[scratch] {run_dir} has used {prior_wall:.0f} s of its {max_wall_time_s:.0f} s budget; "
                f"nothing to train")
            target = start

        def save(next_iteration: int) -> None:
            payload = {**runner.alg.save(), "next_iteration": int(next_iteration), "seed": seed,
                       "config": _comparable(config), "torch_rng_state": torch.get_rng_state(),
                       "wall_time_s": prior_wall + time.perf_counter() - started}
            _atomic_torch_save(payload, state_path)
            _atomic_csv(pd.DataFrame(rows, columns=list(CURVE_COLUMNS)), curve_path)
            record = {"seed": seed, "config": config.to_dict(), "selected": "ppo-from-scratch",
                      "iterations": int(next_iteration), "validation": {}, "versions": _versions(),
                      "train_wall_time_s": payload["wall_time_s"]}
            last_eval = [r for r in rows if r["eval_episodes"] == r["eval_episodes"] and r["eval_episodes"] > 0]
            if last_eval:
                record["validation"] = {"ppo": [int(last_eval[-1]["eval_successes"]),
                                                int(last_eval[-1]["eval_episodes"])]}
            save_checkpoint(checkpoint_path.with_name(checkpoint_path.name + ".tmp"), learner, record,
                            config.actor, iteration=next_iteration)
            os.replace(checkpoint_path.with_name(checkpoint_path.name + ".tmp"), checkpoint_path)

        for iteration in range(start, target):
            tick = time.perf_counter()
            runner.learn(1)
            elapsed = time.perf_counter() - tick
            stats = env.pop_episode_stats()
            out_of_budget = (max_wall_time_s is not None
                             and prior_wall + time.perf_counter() - started >= max_wall_time_s)
            last = iteration + 1 == target or out_of_budget
            row = {"iteration": iteration, "env_steps": (iteration + 1) * steps_per_iteration,
                   "episodes": stats.episodes, "mean_return": stats.mean_return, "mean_length": stats.mean_length,
                   "success_rate": stats.success_rate, "learning_rate": float(runner.alg.learning_rate),
                   "action_std": float(learner.distribution.std_param.detach().mean()),
                   "steps_per_s": steps_per_iteration / elapsed,
                   "wall_time_s": prior_wall + time.perf_counter() - started,
                   "eval_successes": np.nan, "eval_episodes": np.nan, "eval_success": np.nan}
            if eval_every and config.validation_batches > 0 and (
                    (iteration + 1) % eval_every == 0 or last):
                learner.eval()
                result = evaluate_actor(learner, batches=config.validation_batches,
                                        num_envs=config.validation_envs, seed=config.validation_seed,
                                        noise_std=config.eval_noise_std, teacher_id=f"scratch-s{seed}-it{iteration}")
                runner.alg.train_mode()
                row.update(eval_successes=result.successes, eval_episodes=result.episodes_total,
                           eval_success=result.success_rate)
            rows.append(row)
            evaluated = "" if np.isnan(row["eval_success"]) else \
                f" validation {row['eval_successes']:.0f}/{row['eval_episodes']:.0f}"
            log(f"[scratch] it {iteration + 1}/{target} episodes {stats.episodes} return {stats.mean_return:.2f} "
                f"success {stats.success_rate:.3f} std {row['action_std']:.3f} "
                f"{row['steps_per_s']:.0f} steps/s{evaluated}")
            if (iteration + 1) % save_every == 0 or last:
                save(iteration + 1)
            if out_of_budget:
                log(f"[scratch] wall-time budget {max_wall_time_s:.0f} s reached after iteration {iteration + 1}")
                target = iteration + 1
                break
        end = max(start, target)
        if not checkpoint_path.is_file():
            save(end)
    finally:
        torch.set_num_threads(previous_threads)
    return ScratchResult(run_dir, checkpoint_path, pd.DataFrame(rows, columns=list(CURVE_COLUMNS)), start, end,
                         time.perf_counter() - started)
