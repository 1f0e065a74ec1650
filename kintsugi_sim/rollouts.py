"""Source rollouts with checkpoints → episodes, traces and snapshots tables (docs/method.md §3).

A source policy (by default the degraded scripted expert of :mod:`kintsugi_sim.experts.degraded`; any
object with ``act(obs) -> actions`` works, ``reset(slots, seeds)`` is called when present) runs over
``num_batches`` reset batches of ``num_envs`` slots (:class:`~kintsugi_sim.rollout_settings.RolloutSettings`).
Only the first episode of each slot counts (no autoreset).  Every ``checkpoint_every`` control steps — at
steps 0, k, 2k, … while the slot is still running — the slot's state is snapshotted; snapshots of
episodes that end in success are discarded, because only failed episodes are branched.

Seeds: slot ``s`` of batch ``r`` resets from ``reset_seeds(campaign_seed, r, num_envs)[s]`` and its
policy is seeded with ``perturbation_seed(campaign_seed, reset_seed)``; both go into the episodes table
(``seed`` is the reset seed; ``policy_seed`` the policy's), so the same arguments give identical tables.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.rollout_settings import RolloutSettings
from kintsugi_sim.seeds import perturbation_seed, reset_seeds
from kintsugi_stats.layout import SourceTables
from kintsugi_stats.selection import deviation_times
from kintsugi_stats.tables import write_table

_TAG_PATTERN = re.compile(r"[a-z0-9][a-z0-9-]*")

TRACE_COLUMNS = ("episode_id", "step", "cube_height", "cube_goal_dist", "ee_cube_dist", "grasped", "progress")


@dataclass
class SourceRollouts:
    """Tables of one source-rollout run.

    Attributes
    ----------
    episodes : pandas.DataFrame
        One row per episode: episode_id, policy_id, reset_id, slot, seed, condition_id, success,
        length_steps, termination, t_dev (control steps), policy_seed, failure_mode (when the policy
        reports one).
    traces : pandas.DataFrame
        One row per episode and control step (step 0 = after reset): :data:`TRACE_COLUMNS`.
    snapshots : pandas.DataFrame
        One row per checkpoint of a failed episode: state_id, episode_id, checkpoint_index,
        checkpoint_step, slot, bytes (serialized :class:`~kintsugi_sim.task.snapshot.Snapshot`).
    """

    episodes: pd.DataFrame
    traces: pd.DataFrame
    snapshots: pd.DataFrame


def episode_id_for(campaign_seed: int, condition_id: str, reset_id: int, slot: int,
                   source_tag: str = "source") -> str:
    """Stable episode ID naming what ran: source tag, campaign seed, condition, reset batch and slot.

    E.g. ``degraded-scripted-seed0-nominal-r003-s12`` for slot 12 of reset batch 3 of the degraded
    scripted expert's rollouts under campaign seed 0.
    """
    if not _TAG_PATTERN.fullmatch(source_tag):
        raise ValueError(f"source_tag must be lower-case letters, digits and '-', got {source_tag!r}")
    return f"{source_tag}-seed{campaign_seed}-{condition_id}-r{reset_id:03d}-s{slot:02d}"


def source_tag_of(policy: Any, policy_id: str) -> str:
    """Short tag of a source policy for episode IDs: its ``source_tag`` attribute, else its ID's head.

    ``"degraded-v1[scripted-v1(...)](...)"`` without an attribute gives ``"degraded-v1"``.
    """
    tag = getattr(policy, "source_tag", None)
    if tag is None:
        tag = re.split(r"[\[(]", policy_id, maxsplit=1)[0]
    tag = re.sub(r"[^a-z0-9-]+", "-", str(tag).lower()).strip("-")
    return tag or "source"


def run_source_rollouts(
    policy_factory: Callable[[int], Any],
    settings: RolloutSettings,
    *,
    condition: Any = None,
    policy_id: str | None = None,
    env_factory: Callable[[int], Any] | None = None,
    progress: bool = False,
    source_tag: str | None = None,
) -> SourceRollouts:
    """Run source rollouts and collect the episodes, traces and snapshots tables.

    Parameters
    ----------
    policy_factory : callable
        ``num_envs -> policy``; the policy needs ``act(obs (N, 45)) -> (N, 7)`` and optionally
        ``reset(slots, seeds)`` and ``expert_id``.
    settings : RolloutSettings
        Batches, slots per batch, campaign seed, snapshot period and which snapshots to keep.
    condition : Condition, optional
        Task condition (default nominal).
    policy_id : str, optional
        Recorded policy ID (default: the policy's ``expert_id``).
    env_factory : callable, optional
        ``num_envs -> env``; default ``make_env(num_envs, seed=campaign_seed, condition=condition)``.
    progress : bool
        Show a tqdm bar over batches.
    source_tag : str, optional
        Head of the episode IDs (default :func:`source_tag_of` the policy, e.g. ``"degraded-scripted"``).
    """
    num_envs, campaign_seed = settings.num_envs, settings.campaign_seed
    if env_factory is None:
        from kintsugi_sim.task.env import make_env

        def env_factory(n: int) -> Any:
            return make_env(n, seed=campaign_seed, condition=condition)

    env = env_factory(num_envs)
    policy = policy_factory(num_envs)
    policy_id = policy_id or str(getattr(policy, "expert_id", type(policy).__name__))
    source_tag = source_tag or source_tag_of(policy, policy_id)
    condition_id = env.condition.condition_id if hasattr(env, "condition") else "nominal"
    episodes, traces, snapshots = [], [], []
    batches = range(settings.num_batches)
    if progress:
        from tqdm.auto import tqdm

        batches = tqdm(batches, desc="source rollouts", unit="batch")
    for reset_id in batches:
        ep, tr, sn = _run_batch(env, policy, reset_id, campaign_seed, settings.checkpoint_every, condition_id,
                                policy_id, settings.keep, source_tag)
        episodes += ep
        traces.append(tr)
        snapshots += sn
    episodes = pd.DataFrame(episodes)
    traces = pd.concat(traces, ignore_index=True)
    snapshots = pd.DataFrame(snapshots, columns=["state_id", "episode_id", "checkpoint_index",
                                                 "checkpoint_step", "slot", "bytes"])
    episodes = _with_deviation_times(episodes, traces)
    return SourceRollouts(episodes=episodes, traces=traces, snapshots=snapshots)


def _run_batch(env, policy, reset_id, campaign_seed, k, condition_id, policy_id, keep, source_tag):
    n = env.num_envs
    seeds = reset_seeds(campaign_seed, reset_id, n)
    policy_seeds = np.array([perturbation_seed(campaign_seed, int(s)) for s in seeds], dtype=np.int64)
    obs = env.reset(seeds=seeds)
    slots = np.arange(n)
    if hasattr(policy, "reset"):
        policy.reset(slots, policy_seeds)
    ids = [episode_id_for(campaign_seed, condition_id, reset_id, s, source_tag) for s in range(n)]
    trace_rows = [_trace_frame(env, slots, ids)]
    checkpoints: dict[int, list] = {s: [] for s in range(n)}
    running = np.ones(n, dtype=bool)
    termination = np.full(n, "none", dtype=object)
    length = np.zeros(n, dtype=np.int64)
    while running.any():
        live = np.flatnonzero(running)
        for s in live:
            step = int(env.episode_step[s])
            if step % k == 0 and keep != "none":
                checkpoints[s].append((step // k, step, env.snapshot(int(s))))
        actions = np.asarray(policy.act(obs), dtype=np.float64)
        result = env.step(actions, slots=live)
        obs = result.obs
        trace_rows.append(_trace_frame(env, live, ids))
        ended = live[(np.asarray(result.terminated) | np.asarray(result.truncated))[live]]
        for s in ended:
            termination[s] = str(result.termination[s])
            length[s] = int(env.episode_step[s])
        running[ended] = False
    episodes, snapshots = [], []
    modes = getattr(policy, "schedules", None)
    for s in range(n):
        success = termination[s] == "success"
        row = dict(episode_id=ids[s], policy_id=policy_id, reset_id=int(reset_id), slot=int(s),
                   seed=int(seeds[s]), condition_id=condition_id, success=bool(success),
                   length_steps=int(length[s]), termination=termination[s], policy_seed=int(policy_seeds[s]))
        if modes is not None:
            row["failure_mode"] = str(modes[s].mode)
        episodes.append(row)
        if keep == "all" or (keep == "failed" and not success):
            for index, step, snap in checkpoints[s]:
                snapshots.append(dict(state_id=snap.state_id, episode_id=ids[s], checkpoint_index=int(index),
                                      checkpoint_step=int(step), slot=int(s), bytes=snap.to_bytes()))
    return episodes, pd.concat(trace_rows, ignore_index=True), snapshots


def _trace_frame(env, slots: np.ndarray, ids: list[str]) -> pd.DataFrame:
    rows = env.trace_rows(slots)
    frame = pd.DataFrame({"episode_id": [ids[s] for s in rows["slot"]], "step": rows["step"].astype(np.int64)})
    for name in TRACE_COLUMNS[2:]:
        frame[name] = rows[name]
    frame["grasped"] = frame["grasped"].astype(bool)
    return frame


def _with_deviation_times(episodes: pd.DataFrame, traces: pd.DataFrame) -> pd.DataFrame:
    dev = deviation_times(traces)[["episode_id", "t_dev"]]
    out = episodes.merge(dev, on="episode_id", how="left", validate="one_to_one")
    out["t_dev"] = out["t_dev"].astype(float)
    cols = ["episode_id", "policy_id", "reset_id", "slot", "seed", "condition_id", "success", "length_steps",
            "termination", "t_dev"]
    return out[cols + [c for c in out.columns if c not in cols]]


def write_source_rollouts(rollouts: SourceRollouts, out_dir) -> dict[str, Any]:
    """Write the three tables (validated) as ``source_episodes``, ``source_traces`` and ``snapshots``."""
    tables = SourceTables(Path(out_dir))
    return {
        "episodes": write_table(rollouts.episodes, tables.episodes, "episodes"),
        "traces": write_table(rollouts.traces, tables.traces, "traces"),
        "snapshots": write_table(rollouts.snapshots, tables.snapshots, "snapshots"),
    }
