"""Canonical nominal evaluation: reset batches × envs, first complete episode per slot → episodes table.

Paper Sec. IV: seven reset batches of 32 environments = 224 episodes, 250-step timeout, only the first
complete episode in each slot counts (the core env never autoresets, so there are no later episodes).
Reset seeds are derived from ``(seed, batch, slot)`` with :class:`numpy.random.SeedSequence` and written to
the ``seed`` column; expert continuation seeds are derived the same way from a separate stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from tqdm import tqdm

from kintsugi_sim.experts.base import Expert
from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.task.conditions import Condition

EPISODE_COLUMNS = ("episode_id", "policy_id", "reset_id", "slot", "seed", "condition_id", "success",
                   "length_steps", "termination", "t_dev")
_RESET_STREAM, _EXPERT_STREAM = 0, 1


@dataclass(frozen=True)
class NominalResult:
    """Outcome of a nominal evaluation.

    Attributes
    ----------
    episodes : pandas.DataFrame
        One row per counted episode, columns :data:`EPISODE_COLUMNS` (docs/method.md §3; ``t_dev`` is null:
        deviation times are computed downstream by ``kintsugi_stats.selection``).
    successes, episodes_total : int
        k and n of the k/n success count.
    """

    episodes: pd.DataFrame
    successes: int
    episodes_total: int

    @property
    def success_rate(self) -> float:
        """k / n."""
        return self.successes / self.episodes_total


def batch_seeds(seed: int, batch: int, num_envs: int, stream: int = _RESET_STREAM) -> np.ndarray:
    """Per-slot seeds (int64, shape (num_envs,)) of reset batch ``batch`` under the evaluation ``seed``."""
    return np.random.SeedSequence(int(seed), spawn_key=(stream, int(batch))).generate_state(
        num_envs, np.uint32).astype(np.int64)


def run_nominal_evaluation(batches: int = 7, num_envs: int = 32, seed: int = 2026, noise_std: float = 0.1,
                           condition: Condition | None = None, expert: Expert | None = None,
                           progress: bool = False, noise_correlation: float = 0.0) -> NominalResult:
    """Run the canonical nominal evaluation of an expert (default: :class:`ScriptedExpert`).

    Parameters
    ----------
    batches, num_envs : int
        Reset batches and slots per batch (7 × 32 = 224 in the paper).
    seed : int
        Evaluation seed; reset and expert seeds derive from it (recorded in the table).
    noise_std : float
        Continuation noise of the default scripted expert (ignored when ``expert`` is given).
    condition : Condition, optional
        Default nominal.
    expert : Expert, optional
        Any object with the :class:`~kintsugi_sim.experts.base.Expert` interface for ``num_envs`` slots.
    progress : bool
        Show a tqdm bar over batches.
    noise_correlation : float
        AR(1) coefficient of that noise (0 = i.i.d.; ignored when ``expert`` is given).
    """
    from kintsugi_sim.task.env import make_env

    if batches < 1 or num_envs < 1:
        raise ValueError(f"batches and num_envs must be >= 1, got batches={batches}, num_envs={num_envs}")
    env = make_env(num_envs, seed=seed, condition=condition)
    expert = expert or ScriptedExpert(num_envs, noise_std=noise_std, noise_correlation=noise_correlation, seed=seed)
    rows = []
    slots = np.arange(num_envs)
    for batch in tqdm(range(batches), disable=not progress, desc="nominal batches"):
        reset_seeds = batch_seeds(seed, batch, num_envs)
        obs = env.reset(seeds=reset_seeds)
        expert.reset(slots, batch_seeds(seed, batch, num_envs, _EXPERT_STREAM))
        while (active := env.active_slots()).size:
            obs = env.step(expert.act(obs), slots=active).obs
        for slot in slots:
            rows.append({
                "episode_id": f"nominal-{env.condition.condition_id}-s{seed}-b{batch}-e{slot}",
                "policy_id": expert.expert_id, "reset_id": batch, "slot": int(slot),
                "seed": int(reset_seeds[slot]), "condition_id": env.condition.condition_id,
                "success": bool(env.termination[slot] == "success"),
                "length_steps": int(env.episode_step[slot]), "termination": str(env.termination[slot]),
                "t_dev": np.nan,
            })
    frame = pd.DataFrame(rows, columns=list(EPISODE_COLUMNS)).astype(
        {"reset_id": "int64", "slot": "int64", "seed": "int64", "length_steps": "int64", "t_dev": "float64"})
    return NominalResult(frame, int(frame["success"].sum()), len(frame))
