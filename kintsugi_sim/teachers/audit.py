"""Teacher-dependence audit: several experts attempt the same saved off-nominal states, then agreement.

Paper (teacher acceptance table and teacher-agreement figure): three PPO teachers each attempt the same
256 saved off-nominal states 5 times; recoveries per teacher, and per pair Spearman ρ of the per-state
p̂, binary agreement at τ = 0.2, Cohen's κ and mean absolute difference, with CIs
(:func:`kintsugi_stats.pairwise_teacher_agreement`).  Kintsugi adds the scripted expert as a fourth expert.

Off-nominal states (:func:`collect_off_nominal_states`) are snapshots of failed source rollouts of the
degraded scripted expert (:class:`~kintsugi_sim.experts.degraded.DegradedExpert`), taken every
``checkpoint_every`` control steps, at most ``max_per_episode`` per episode, chosen by a seeded draw.
Every expert runs through the restore-and-branch engine (:func:`kintsugi_sim.campaign.measure_recoverability`)
with one ladder stage of ``attempts`` trials and the same campaign seed, so trial ``i`` of a state has
the same branch seed for every expert.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from kintsugi_sim.campaign import STATE_COLUMNS, branch_states, measure_recoverability
from kintsugi_sim.campaign_config import CampaignConfig
from kintsugi_sim.experts.degraded import DegradedExpert
from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.seeds import perturbation_seed, reset_seeds
from kintsugi_stats.agreement import pairwise_teacher_agreement
from kintsugi_stats.protocol import AUDIT_ATTEMPTS, EPISODE_STEPS, HORIZON, TAU
from kintsugi_stats.resampling import Resampling

PAPER_AUDIT_STATES = 256


@dataclass(frozen=True)
class AuditResult:
    """Outcome of :func:`run_teacher_audit`.

    Attributes
    ----------
    outcomes : pandas.DataFrame
        Branch-outcome rows of every expert (docs/method.md §3 columns) plus ``teacher`` (the audit label).
    totals : pandas.DataFrame
        ``teacher, successes, trials, rate``: recoveries per expert.
    agreement : pandas.DataFrame
        Tidy per-pair metrics: ``expert_a, expert_b, n_states, metric, estimate, lower, upper, seed``
        (metrics ``spearman, agreement, kappa, mad``; experts named by their ``teacher`` label).
    """

    outcomes: pd.DataFrame
    totals: pd.DataFrame
    agreement: pd.DataFrame


def collect_off_nominal_states(n_states: int = PAPER_AUDIT_STATES, seed: int = 0, num_envs: int = 32,
                               checkpoint_every: int = 20, max_per_episode: int = 4,
                               max_batches: int = 50, progress: bool = False) -> pd.DataFrame:
    """Snapshots of failed degraded-expert rollouts as a states table for the branch engine.

    Parameters
    ----------
    n_states : int
        States to return.
    seed : int
        Campaign seed of the source rollouts (reset and perturbation seeds by :mod:`kintsugi_sim.seeds`)
        and of the state draw.
    num_envs : int
        Slots per source batch.
    checkpoint_every : int
        Snapshot period in control steps (snapshots at steps k, 2k, ... below the horizon H, so each keeps at least
        10 steps of native budget).
    max_per_episode : int
        At most this many states per failed episode (drawn at random among its snapshots).
    max_batches : int
        Give up (``RuntimeError``) if this many source batches do not yield ``n_states`` states.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`kintsugi_sim.campaign.STATE_COLUMNS` plus ``eligible`` (all True), sorted by state_id.
    """
    from kintsugi_sim.task.env import make_env

    if n_states < 1 or checkpoint_every < 1 or max_per_episode < 1:
        raise ValueError(f"n_states, checkpoint_every and max_per_episode must be >= 1, got "
                         f"{n_states}, {checkpoint_every}, {max_per_episode}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(97,)))
    env = make_env(num_envs, seed=int(seed))
    expert = DegradedExpert(num_envs, noise_std=0.3)
    slots = np.arange(num_envs)
    rows: list[dict[str, Any]] = []
    bar = tqdm(total=n_states, desc="off-nominal states", disable=not progress)
    for batch in range(max_batches):
        seeds = reset_seeds(int(seed), batch, num_envs)
        obs = env.reset(seeds=seeds)
        expert.reset(slots, np.array([perturbation_seed(int(seed), int(s)) for s in seeds], dtype=np.int64))
        captured: dict[int, list] = {int(s): [] for s in slots}
        while (active := env.active_slots()).size:
            obs = env.step(expert.act(obs), slots=active).obs
            for slot in active:
                step = int(env.episode_step[slot])
                if not env.done[slot] and step % checkpoint_every == 0 and step < HORIZON:
                    captured[int(slot)].append(env.snapshot(int(slot)))
        for slot in slots:
            if env.termination[slot] == "success" or not captured[int(slot)]:
                continue
            snaps = captured[int(slot)]
            keep = np.sort(rng.choice(len(snaps), size=min(max_per_episode, len(snaps)), replace=False))
            episode_id = f"audit-source-s{seed}-b{batch}-e{slot}"
            for index in keep:
                snap = snaps[int(index)]
                rows.append({"state_id": snap.state_id, "source_episode_id": episode_id,
                             "source_policy": expert.expert_id, "reset_id": batch, "slot": int(slot),
                             "checkpoint_index": int(snap.episode_step // checkpoint_every),
                             "checkpoint_step": int(snap.episode_step), "condition_id": snap.condition_id,
                             "snapshot_bytes": snap.to_bytes(), "eligible": True})
        bar.update(min(len(rows), n_states) - bar.n)
        if len(rows) >= n_states:
            break
    else:
        raise RuntimeError(f"only {len(rows)} off-nominal states after {max_batches} source batches; "
                           f"need {n_states}")
    bar.close()
    frame = pd.DataFrame(rows).drop_duplicates("state_id")
    chosen = np.sort(rng.choice(len(frame), size=min(n_states, len(frame)), replace=False))
    frame = frame.iloc[chosen].sort_values("state_id").reset_index(drop=True)
    return frame[[*STATE_COLUMNS, "eligible"]]


def states_from_source_tables(snapshots: pd.DataFrame, episodes: pd.DataFrame, n_states: int = PAPER_AUDIT_STATES,
                              seed: int = 0, min_step: int = 1) -> pd.DataFrame:
    """Draw audit states from saved source rollouts (``kintsugi_sim.rollouts`` snapshots + episodes tables).

    Keeps snapshots of failed episodes (``eligible``) taken at ``checkpoint_step >= min_step`` (the reset
    state at step 0 is nominal, not off-nominal) and below the 250-step budget, then draws ``n_states`` of
    them without replacement by a generator seeded from ``seed`` (after sorting by ``state_id``, so the
    draw does not depend on row order).  The snapshot column may be named ``bytes`` (snapshots table,
    docs/method.md §3) or ``snapshot_bytes``.

    Raises
    ------
    ValueError
        If fewer than ``n_states`` states qualify (the message gives the count).
    """
    if "bytes" not in snapshots.columns and "snapshot_bytes" in snapshots.columns:
        snapshots = snapshots.rename(columns={"snapshot_bytes": "bytes"})
    states = branch_states(snapshots, episodes)
    step = states["checkpoint_step"]
    keep = states["eligible"] & (step >= min_step) & (step < EPISODE_STEPS)
    pool = states[keep].sort_values("state_id").reset_index(drop=True)
    if len(pool) < n_states:
        raise ValueError(f"only {len(pool)} eligible states with checkpoint_step >= {min_step} in the source "
                         f"tables; need n_states={n_states}")
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(98,)))
    chosen = np.sort(rng.choice(len(pool), size=int(n_states), replace=False))
    return pool.iloc[chosen].reset_index(drop=True)


def scripted_expert_factory(num_envs: int, noise_std: float = 0.1):
    """Picklable factory of the scripted expert (for :func:`run_teacher_audit`)."""
    return ScriptedExpert(num_envs, noise_std=noise_std)


def audit_experts(checkpoints: Mapping[str, str | Path], noise_std: float = 0.1,
                  include_scripted: bool = True) -> dict[str, Callable[[int], Any]]:
    """Expert factories for the audit: one per labelled teacher checkpoint, plus ``"scripted"``."""
    from kintsugi_sim.experts.ppo import ppo_expert_factory

    experts: dict[str, Callable[[int], Any]] = {}
    for label, path in checkpoints.items():
        if not Path(path).is_file():
            raise FileNotFoundError(f"teacher {label!r}: checkpoint {path} does not exist")
        experts[str(label)] = functools.partial(ppo_expert_factory, checkpoint=str(path), noise_std=noise_std)
    if include_scripted:
        experts["scripted"] = functools.partial(scripted_expert_factory, noise_std=noise_std)
    return experts


def run_teacher_audit(states: pd.DataFrame, experts: Mapping[str, Callable[[int], Any]],
                      attempts: int = AUDIT_ATTEMPTS, tau: float = TAU, campaign_seed: int = 0,
                      horizon: int = HORIZON, num_envs: int = 8, executor=None, n_resamples: int = 2_000,
                      progress: bool = False) -> AuditResult:
    """Every expert attempts every state ``attempts`` times; recoveries and pairwise agreement.

    Parameters
    ----------
    states : pandas.DataFrame
        States table (:func:`collect_off_nominal_states` or :func:`kintsugi_sim.campaign.branch_states`).
    experts : mapping of label → picklable ``num_envs -> Expert`` factory
        At least two.
    attempts : int
        Continuations per state and expert (paper: 5).
    tau : float
        Threshold of the binary agreement (paper: 0.2).
    campaign_seed : int
        Seed of the branch seeds (shared by all experts) and of the agreement bootstrap.
    horizon, num_envs, executor
        Passed to :func:`kintsugi_sim.campaign.measure_recoverability`.
    n_resamples : int
        Bootstrap resamples of the agreement CIs (over states).
    """
    if len(experts) < 2:
        raise ValueError(f"the audit needs at least two experts, got {list(experts)}")
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    states = states.assign(eligible=True)
    config = CampaignConfig(budgets=(int(attempts),), tau=tau, horizon=horizon, campaign_seed=int(campaign_seed),
                            num_envs=num_envs, expert="external")
    frames = []
    for label, factory in experts.items():
        campaign = measure_recoverability(states, config, factory, campaign_id=f"teacher-audit-{label}",
                                          executor=executor, progress=progress)
        frames.append(campaign.outcomes.assign(teacher=str(label)))
    outcomes = pd.concat(frames, ignore_index=True)
    expected = len(states) * int(attempts)
    counts = outcomes.groupby("teacher").size()
    short = counts[counts != expected]
    if not short.empty:
        raise RuntimeError(f"audit: expected {expected} trials per expert, got {short.to_dict()}")
    grouped = outcomes.groupby("teacher", sort=False)["success"]
    totals = pd.DataFrame({"successes": grouped.sum().astype(int), "trials": grouped.size()}).reset_index()
    totals["rate"] = totals["successes"] / totals["trials"]
    agreement = pairwise_teacher_agreement(outcomes, tau=tau, expert_col="teacher",
                                           resampling=Resampling(n_resamples=n_resamples, rng=int(campaign_seed)))
    return AuditResult(outcomes, totals, agreement)
