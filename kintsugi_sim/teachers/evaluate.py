"""Nominal evaluation of a teacher: the canonical 7 × 32 = 224-episode protocol of ``kintsugi sim nominal``."""

from __future__ import annotations

from pathlib import Path

from kintsugi_sim.episodes import NominalResult, run_nominal_evaluation
from kintsugi_sim.experts.ppo import PPOExpert
from kintsugi_sim.teachers.config import CANONICAL_EVAL_SEED


def evaluate_actor(actor, batches: int = 7, num_envs: int = 32, seed: int = CANONICAL_EVAL_SEED,
                   noise_std: float = 0.1, teacher_id: str = "in-training", condition=None,
                   progress: bool = False) -> NominalResult:
    """Nominal evaluation of an in-memory actor (first episode per slot, 250-step timeout).

    Parameters
    ----------
    actor : rsl_rl.models.MLPModel
    batches, num_envs : int
        Reset batches × slots (224 episodes canonically).
    seed : int
        Evaluation seed: reset and continuation-noise seeds derive from it (recorded in the table).
    noise_std : float
        Teacher continuation noise on the motion channels (action units).
    """
    expert = PPOExpert(num_envs, actor, noise_std=noise_std, seed=seed, teacher_id=teacher_id)
    return run_nominal_evaluation(batches=batches, num_envs=num_envs, seed=seed, condition=condition,
                                  expert=expert, progress=progress)


def evaluate_checkpoint(checkpoint: str | Path, batches: int = 7, num_envs: int = 32,
                        seed: int = CANONICAL_EVAL_SEED, noise_std: float = 0.1, condition=None,
                        progress: bool = False) -> NominalResult:
    """Nominal evaluation of a saved teacher (see :func:`evaluate_actor`); ``policy_id`` is the expert id."""
    expert = PPOExpert.from_checkpoint(checkpoint, num_envs, noise_std=noise_std, seed=seed)
    return run_nominal_evaluation(batches=batches, num_envs=num_envs, seed=seed, condition=condition,
                                  expert=expert, progress=progress)
