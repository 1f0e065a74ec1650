"""Protocol G candidate pool: teacher rollouts in one shifted condition, snapshots, perturbations.

Per condition (paper Sec. IV-D): ``num_envs`` = 16 slots run the teacher for ``steps`` = 160 control steps;
a slot whose episode ends (success or failure) starts its next episode at once, as Isaac Lab's vectorized
envs reset, so every slot is busy for all 160 steps.  After every ``snapshot_every`` = 20 steps each
running slot is snapshotted (a freshly reset slot at episode step 0 is a nominal start and is skipped),
and each snapshot gets ``perturbations`` = 2 cube XY / yaw perturbations
(:func:`kintsugi_sim.protocol_g.perturb.perturb_cube`).  16 × 8 × 3 = 384 candidates per condition at
most; perturbations without a valid draw are missing (and counted).

Seeds: the condition's collection seed is ``condition_seed(root, clutter_seed, profile_index)``; episode
``j`` of slot ``s`` resets from ``reset_seeds(collection_seed, j, num_envs)[s]`` and seeds the teacher's
noise with ``perturbation_seed(collection_seed, reset_seed)`` (:mod:`kintsugi_sim.seeds`); perturbation
``k`` of state ``i`` draws from ``perturbation_rng(root, i, k)``.  Same arguments → identical tables.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.campaign import STATE_COLUMNS
from kintsugi_sim.protocol_g.perturb import perturb_cube
from kintsugi_sim.protocol_g.schedule import POOL_SEED, condition_seed, perturbation_rng
from kintsugi_sim.seeds import perturbation_seed, reset_seeds
from kintsugi_sim.task.conditions import HEAVY_OBJECT, HIGH_FRICTION, Condition
from kintsugi_sim.task.env import make_env
from kintsugi_stats.tables import required_columns

PROFILE_INDEX = {HIGH_FRICTION.name: 0, HEAVY_OBJECT.name: 1}

#: Columns of the pool table besides :data:`kintsugi_sim.campaign.STATE_COLUMNS` and ``eligible``, in the
#: order of the ``protocol_g_pool`` spec (:mod:`kintsugi_stats.table_specs`; ``snapshot_bytes`` is dropped from
#: the shipped copy).
POOL_COLUMNS = tuple(c for c in required_columns("protocol_g_pool") if c not in (*STATE_COLUMNS, "eligible"))


@dataclass
class CandidatePool:
    """Candidates of one or more conditions.

    Attributes
    ----------
    states : pandas.DataFrame
        One row per candidate: :data:`~kintsugi_sim.campaign.STATE_COLUMNS` (with ``snapshot_bytes``),
        ``eligible`` (True) and :data:`POOL_COLUMNS`.  ``candidate_kind`` is ``"teacher"`` (a state of the
        teacher rollout) or ``"perturbed"`` (with ``parent_state_id`` and the offsets dx_m, dy_m in m and
        dyaw_rad in rad).  ``checkpoint_index`` is the collection step / ``snapshot_every``;
        ``checkpoint_step`` the episode step of the state.
    episodes : pandas.DataFrame
        Episodes table of the teacher rollouts (docs/method.md §3) plus the drawn ``static_friction``,
        ``dynamic_friction`` and ``mass_multiplier``; episodes still running when collection ends have
        termination ``"collection_end"``.
    missing_perturbations : int
        Perturbations without a valid draw.
    """

    states: pd.DataFrame
    episodes: pd.DataFrame
    missing_perturbations: int = 0


def collect_candidates(condition: Condition, teacher_factory: Callable[[int], Any], *, num_envs: int = 16,
                       steps: int = 160, snapshot_every: int = 20, perturbations: int = 2,
                       root_seed: int = POOL_SEED, env_factory: Callable[[int, Condition], Any] | None = None,
                       ) -> CandidatePool:
    """Collect the candidate pool of one condition (see module docstring).

    Parameters
    ----------
    condition : Condition
        A Protocol G condition (its profile must be high friction or heavy object).
    teacher_factory : callable
        ``num_envs -> Expert`` (e.g. ``functools.partial(ppo_expert_factory, checkpoint=...)``).
    num_envs, steps, snapshot_every, perturbations : int
        16, 160, 20 and 2 in the paper.
    root_seed : int
        Root of the collection seeds (:data:`~kintsugi_sim.protocol_g.schedule.POOL_SEED`).
    env_factory : callable, optional
        ``(num_envs, condition) -> LiftEnv``; default :func:`kintsugi_sim.task.env.make_env`.

    Returns
    -------
    CandidatePool
    """
    if min(num_envs, steps, snapshot_every) < 1 or perturbations < 0:
        raise ValueError(f"need num_envs, steps, snapshot_every >= 1 and perturbations >= 0, got "
                         f"{num_envs}, {steps}, {snapshot_every}, {perturbations}")
    if condition.profile.name not in PROFILE_INDEX:
        raise ValueError(f"condition {condition.condition_id!r}: profile {condition.profile.name!r} is not a "
                         f"Protocol G profile {sorted(PROFILE_INDEX)}")
    if env_factory is None:
        def env_factory(n: int, cond: Condition) -> Any:
            return make_env(n, seed=0, condition=cond)

    profile_index = PROFILE_INDEX[condition.profile.name]
    seed = condition_seed(root_seed, int(condition.clutter_seed), profile_index)
    env, scratch = env_factory(num_envs, condition), env_factory(1, condition)
    teacher = teacher_factory(num_envs)
    source_policy = str(getattr(teacher, "expert_id", type(teacher).__name__))
    identity = {"clutter_seed": int(condition.clutter_seed), "profile": condition.profile.name,
                "distractor_family": condition.distractor_family}

    episode_round = np.zeros(num_envs, dtype=np.int64)
    episodes: list[dict] = []

    def episode_id(slot: int) -> str:
        return f"gpool-{condition.condition_id}-s{slot:02d}-e{int(episode_round[slot]):02d}"

    def start(slots: np.ndarray) -> None:
        for slot in slots:
            reset_seed = int(reset_seeds(seed, int(episode_round[slot]), num_envs)[slot])
            env.reset(seeds=[reset_seed], slots=[int(slot)])
            teacher.reset(np.array([slot]), np.array([perturbation_seed(seed, reset_seed)], dtype=np.int64))

    def finish(slot: int, termination: str) -> None:
        static, dynamic, mass = env.episode_physics[slot]
        episodes.append(dict(episode_id=episode_id(slot), policy_id=source_policy,
                             reset_id=int(episode_round[slot]), slot=int(slot), seed=int(env.reset_seeds[slot]),
                             condition_id=condition.condition_id, success=termination == "success",
                             length_steps=max(int(env.episode_step[slot]), 1), termination=termination,
                             t_dev=np.nan, static_friction=float(static), dynamic_friction=float(dynamic),
                             mass_multiplier=float(mass)))

    all_slots = np.arange(num_envs)
    start(all_slots)
    rows: list[dict] = []
    missing = 0
    for t in range(1, steps + 1):
        result = env.step(teacher.act(env.privileged_obs()))
        ended = all_slots[np.asarray(result.terminated) | np.asarray(result.truncated)]
        for slot in ended:
            finish(int(slot), str(result.termination[slot]))
            episode_round[slot] += 1
        start(ended)
        if t % snapshot_every:
            continue
        for slot in all_slots:
            if env.done[slot] or env.episode_step[slot] == 0:
                continue
            snap = env.snapshot(int(slot))
            base = _state_row(snap, episode_id(int(slot)), source_policy, int(episode_round[slot]), int(slot),
                              t // snapshot_every, env.episode_physics[slot], identity)
            rows.append({**base, "candidate_kind": "teacher", "parent_state_id": "", "perturbation_index": -1,
                         "dx_m": 0.0, "dy_m": 0.0, "dyaw_rad": 0.0, "perturbation_draws": 0})
            for k in range(perturbations):
                moved = perturb_cube(scratch, 0, snap, perturbation_rng(root_seed, snap.state_id, k))
                if moved is None:
                    missing += 1
                    continue
                rows.append({**base, "state_id": moved.snapshot.state_id, "snapshot_bytes": moved.snapshot.to_bytes(),
                             "candidate_kind": "perturbed", "parent_state_id": snap.state_id,
                             "perturbation_index": k, "dx_m": moved.dx_m, "dy_m": moved.dy_m,
                             "dyaw_rad": moved.dyaw_rad, "perturbation_draws": moved.draws})
    for slot in all_slots:
        finish(int(slot), "collection_end")
    states = pd.DataFrame(rows, columns=[*STATE_COLUMNS, "eligible", *POOL_COLUMNS])
    if states["state_id"].duplicated().any():
        raise RuntimeError(f"condition {condition.condition_id!r}: duplicate candidate state IDs")
    episodes_frame = pd.DataFrame(episodes).sort_values(["slot", "reset_id"]).reset_index(drop=True)
    return CandidatePool(states=states, episodes=episodes_frame, missing_perturbations=missing)


def _state_row(snap, episode_id: str, source_policy: str, reset_id: int, slot: int, checkpoint_index: int,
               physics: np.ndarray, identity: dict) -> dict:
    return {"state_id": snap.state_id, "source_episode_id": episode_id, "source_policy": source_policy,
            "reset_id": reset_id, "slot": slot, "checkpoint_index": int(checkpoint_index),
            "checkpoint_step": int(snap.episode_step), "condition_id": snap.condition_id,
            "snapshot_bytes": snap.to_bytes(), "eligible": True, "episode_step": int(snap.episode_step),
            "static_friction": float(physics[0]), "dynamic_friction": float(physics[1]),
            "mass_multiplier": float(physics[2]), **identity}


def merge_pools(pools: list[CandidatePool]) -> CandidatePool:
    """Concatenate the pools of several conditions (state IDs must stay unique)."""
    states = pd.concat([p.states for p in pools], ignore_index=True)
    dup = states["state_id"].duplicated(keep=False)
    if dup.any():
        raise ValueError(f"state_id column has duplicates across conditions: {states.loc[dup, 'state_id'].head(3).tolist()}")
    return CandidatePool(states=states, episodes=pd.concat([p.episodes for p in pools], ignore_index=True),
                         missing_perturbations=sum(p.missing_perturbations for p in pools))
