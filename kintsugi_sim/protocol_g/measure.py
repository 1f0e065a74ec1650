"""Protocol G measurements through the restore-and-branch engine: calibration, evaluation, nominal starts.

* **Calibration** — 15 continuations of the teacher from every candidate (one ladder stage of 15 trials,
  campaign seed :data:`~kintsugi_sim.protocol_g.schedule.CALIBRATION_SEED`), resumable through the
  engine's trial store; its per-state counts feed :func:`kintsugi_stats.frozen_set.select_frozen_set`.
* **Evaluation** — 5 fresh attempts per frozen state under the evaluation campaign seed
  (:data:`~kintsugi_sim.protocol_g.schedule.EVALUATION_SEED`), so no attempt reuses a calibration seed.
  Each attempt follows the engine's protocol: verified restore, 5 warm-up steps with clock compensation
  (a success there is recorded with ``warmup_success`` and zero recovery time), at most
  min(240, 250 − episode step) policy steps, first terminal event only.
* **Nominal starts** — 4 fresh episodes per condition from reset (no restore), 250-step budget.

Both evaluations become ``eval_outcomes`` rows (docs/method.md §3; protocol ``"G"``) with the extra columns
``warmup_success``, ``recovery_time_s`` (policy steps × 0.02 s on success, NaN otherwise) and ``bin``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.branching import RunnerStats
from kintsugi_sim.campaign import STATE_COLUMNS, BranchCampaign, measure_recoverability
from kintsugi_sim.campaign_config import CampaignConfig
from kintsugi_sim.protocol_g.pool import PROFILE_INDEX
from kintsugi_sim.protocol_g.schedule import CALIBRATION_SEED, EVALUATION_SEED, nominal_reset_seeds
from kintsugi_sim.seeds import perturbation_seed
from kintsugi_sim.task.conditions import Condition
from kintsugi_sim.task.env import make_env
from kintsugi_sim.task.scene import CONTROL_PERIOD_S
from kintsugi_stats.protocol import PROTOCOL_G_ATTEMPTS, PROTOCOL_G_CALIBRATION_TRIALS
from kintsugi_stats.validation import reject_diverged

NOMINAL_EPISODES = 4
EVAL_TRACK_RECOVERY, EVAL_TRACK_NOMINAL = "recovery", "nominal_start"


@dataclass
class CalibrationRun:
    """Result of :func:`calibrate`.

    Attributes
    ----------
    outcomes : pandas.DataFrame
        Branch-outcome rows of the waves finished so far (all of them when ``complete``).
    complete : bool
        Every wave finished.
    waves_done : int
        Waves finished.
    stats : RunnerStats
        Work done in this call (trials, policy steps, wall time in seconds).
    resumed_trials : int
        Trials found already finished in the stores.
    """

    outcomes: pd.DataFrame
    complete: bool
    waves_done: int
    stats: RunnerStats
    resumed_trials: int


def wave_of(state_ids: Sequence[str], waves: int) -> np.ndarray:
    """Wave index of each state: SHA-256 of the state ID modulo ``waves`` (int64 array)."""
    return np.array([int(hashlib.sha256(s.encode()).hexdigest()[:12], 16) % int(waves) for s in state_ids],
                    dtype=np.int64)


def calibrate(states: pd.DataFrame, teacher_factory: Callable[[int], Any], *,
              trials: int = PROTOCOL_G_CALIBRATION_TRIALS, campaign_seed: int = CALIBRATION_SEED,
              store_dir: str | Path | None = None, executor=None,
              num_envs: int = 8, waves: int = 1, max_waves: int | None = None,
              progress: bool = True) -> CalibrationRun:
    """Run ``trials`` calibration continuations from every candidate, wave by wave (resumable).

    The candidates are split into ``waves`` hash-drawn subsets (each spanning every condition), measured
    one after the other, each with its own trial store ``store_dir/wave-<k>``.  A branch seed depends only
    on (campaign seed, state ID, trial index) and every wave records the same ``campaign_id``, so the
    concatenated rows equal those of a single campaign; a stop loses at most the unfinished unit, and
    the finished waves already cover a uniform share of every condition.

    Parameters
    ----------
    states : pandas.DataFrame
        Candidates with :data:`~kintsugi_sim.campaign.STATE_COLUMNS` (``snapshot_bytes`` included).
    teacher_factory : callable
        Picklable ``num_envs -> Expert``.
    trials : int
        Continuations per candidate (paper: 15).
    campaign_seed : int
        Root of the calibration branch seeds.
    store_dir : path, optional
        Folder of the wave stores (resumption); temporary when None.
    executor, num_envs, progress
        Passed to :func:`kintsugi_sim.campaign.measure_recoverability`.
    waves : int
        Number of hash-drawn subsets.
    max_waves : int, optional
        Stop after this many waves have been *visited* in this call (finished ones are only read).
    """
    if waves < 1:
        raise ValueError(f"waves must be >= 1, got {waves}")
    config = single_stage_config(trials, campaign_seed, num_envs)
    table = states[[*STATE_COLUMNS]].assign(eligible=True)
    index = wave_of(table["state_id"].tolist(), waves)
    frames, stats, resumed, done = [], RunnerStats(), 0, 0
    for k in range(waves):
        if max_waves is not None and k >= max_waves:
            break
        wave = table[index == k]
        if wave.empty:
            done += 1
            continue
        store = None if store_dir is None else Path(store_dir) / f"wave-{k:02d}"
        if progress:
            print(f"calibration wave {k + 1}/{waves}: {len(wave)} candidates x {trials} trials", flush=True)
        result = measure_recoverability(wave, config, teacher_factory,
                                        campaign_id=f"protocol-g-calibration-{campaign_seed}", store_dir=store,
                                        executor=executor, progress=progress)
        frames.append(result.outcomes)
        for name in ("trials", "policy_steps", "slot_steps", "wall_time_s"):
            setattr(stats, name, getattr(stats, name) + getattr(result.stats, name))
        resumed += result.resumed_trials
        done += 1
    outcomes = (pd.concat(frames, ignore_index=True).sort_values(["state_id", "trial_index"], kind="stable")
                .reset_index(drop=True) if frames else pd.DataFrame())
    return CalibrationRun(outcomes=outcomes, complete=done == waves, waves_done=done, stats=stats,
                          resumed_trials=resumed)


def single_stage_config(trials: int, campaign_seed: int, num_envs: int) -> CampaignConfig:
    """Campaign settings of one ladder stage of ``trials`` continuations per state with an external expert.

    The paper's continuation protocol: horizon 240 within the remaining native budget, 5 warm-up steps.
    One work unit holds ``num_envs`` states' trials.
    """
    return CampaignConfig(budgets=(int(trials),), expert="external", campaign_seed=int(campaign_seed),
                          num_envs=int(num_envs), unit_trials=int(num_envs) * int(trials))


def evaluate_frozen(frozen: pd.DataFrame, teacher_factory: Callable[[int], Any], *,
                    attempts: int = PROTOCOL_G_ATTEMPTS, campaign_seed: int = EVALUATION_SEED,
                    store_dir: str | Path | None = None, executor=None, num_envs: int = 8,
                    progress: bool = True) -> BranchCampaign:
    """Run ``attempts`` fresh continuations from every frozen state under the evaluation seed schedule."""
    if campaign_seed == CALIBRATION_SEED:
        raise ValueError(f"evaluation campaign_seed {campaign_seed} equals the calibration seed; the "
                         "evaluation schedule must be separate")
    config = single_stage_config(attempts, campaign_seed, num_envs)
    return measure_recoverability(
        frozen[[*STATE_COLUMNS]].assign(eligible=True), config, teacher_factory,
        campaign_id=f"protocol-g-evaluation-{campaign_seed}", store_dir=store_dir, executor=executor,
        progress=progress)


def calibration_counts(outcomes: pd.DataFrame) -> pd.DataFrame:
    """Per-state calibration counts: state_id, condition_id, successes, trials (sorted by state_id).

    Raises :class:`~kintsugi_stats.validation.DivergedSimulationError` if a continuation diverged.
    """
    missing = [c for c in ("state_id", "condition_id", "success") if c not in outcomes.columns]
    if missing:
        raise ValueError(f"calibration outcomes lack column(s) {missing}")
    reject_diverged(outcomes, "calibration outcomes")
    grouped = outcomes.groupby(["state_id", "condition_id"], sort=True)["success"]
    return grouped.agg(successes="sum", trials="size").reset_index().astype({"successes": "int64",
                                                                             "trials": "int64"})


def recovery_eval_rows(outcomes: pd.DataFrame, frozen: pd.DataFrame, variant: str, training_seed: int
                       ) -> pd.DataFrame:
    """``eval_outcomes`` rows (track ``"recovery"``) from the evaluation campaign's branch outcomes.

    ``frozen`` supplies each state's difficulty ``bin``; ``steps`` is the policy steps used (0 for a
    warm-up success).
    """
    bins = frozen.set_index("state_id")["bin"]
    unknown = ~outcomes["state_id"].isin(bins.index)
    if unknown.any():
        raise ValueError(f"evaluation outcomes hold state_id(s) outside the frozen set: "
                         f"{outcomes.loc[unknown, 'state_id'].unique()[:3].tolist()}")
    steps = outcomes["policy_steps"].astype("int64")
    success = outcomes["success"].astype(bool)
    return pd.DataFrame({
        "protocol": "G", "track": EVAL_TRACK_RECOVERY, "variant": variant, "matching": "none",
        "training_seed": int(training_seed), "start_id": outcomes["state_id"].astype(str),
        "attempt_index": outcomes["trial_index"].astype("int64"), "eval_seed": outcomes["branch_seed"].astype("int64"),
        "condition_id": outcomes["condition_id"].astype(str), "success": success, "steps": steps,
        "termination": outcomes["termination"].astype(str),
        "warmup_success": outcomes["warmup_success"].astype(bool),
        "recovery_time_s": np.where(success, steps * CONTROL_PERIOD_S, np.nan),
        "bin": bins.loc[outcomes["state_id"]].to_numpy(),
    })


def nominal_start_rows(conditions: Sequence[Condition], teacher_factory: Callable[[int], Any], variant: str,
                       training_seed: int, *, episodes: int = NOMINAL_EPISODES, root_seed: int = EVALUATION_SEED,
                       env_factory: Callable[[int, Condition], Any] | None = None) -> pd.DataFrame:
    """Run ``episodes`` nominal-start teacher episodes per condition; ``eval_outcomes`` rows (track ``"nominal_start"``).

    Reset seeds come from :func:`~kintsugi_sim.protocol_g.schedule.nominal_reset_seeds`; the teacher's noise
    of each episode is seeded with ``perturbation_seed(root_seed, reset_seed)``.
    """
    if env_factory is None:
        def env_factory(n: int, cond: Condition) -> Any:
            return make_env(n, seed=0, condition=cond)

    frames = []
    for condition in conditions:
        seeds = nominal_reset_seeds(root_seed, int(condition.clutter_seed), PROFILE_INDEX[condition.profile.name],
                                    episodes)
        env, teacher = env_factory(episodes, condition), teacher_factory(episodes)
        obs = env.reset(seeds=seeds)
        teacher.reset(np.arange(episodes), np.array([perturbation_seed(root_seed, int(s)) for s in seeds],
                                                    dtype=np.int64))
        while (active := env.active_slots()).size:
            obs = env.step(teacher.act(obs), slots=active).obs
        success = env.termination.astype(str) == "success"
        steps = env.episode_step.astype("int64")
        frames.append(pd.DataFrame({
            "protocol": "G", "track": EVAL_TRACK_NOMINAL, "variant": variant, "matching": "none",
            "training_seed": int(training_seed),
            "start_id": [f"{condition.condition_id}/nominal-{k}" for k in range(episodes)],
            "attempt_index": np.zeros(episodes, dtype="int64"), "eval_seed": seeds,
            "condition_id": condition.condition_id, "success": success, "steps": steps,
            "termination": env.termination.astype(str), "warmup_success": False,
            "recovery_time_s": np.where(success, steps * CONTROL_PERIOD_S, np.nan), "bin": "nominal",
        }))
    return pd.concat(frames, ignore_index=True)
