"""Adaptive recoverability measurement (the paper's Algorithm 1) as a resumable, parallel campaign.

:func:`measure_recoverability` walks the budget ladder (5 → 15 → 30 by default).  Before stage ``s`` it
counts the trials of stages ``< s`` per state and asks ``kintsugi_stats.plan_next_stage`` which states get
how many new trials (batch rule by default; per-slot and anytime-valid rules as options).  New trials of a
state continue its trial indices, so their seeds from :mod:`kintsugi_sim.seeds` were never used.  Each
finished work unit is appended atomically to a :class:`~kintsugi_sim.store.TrialStore`; because every
stage is planned only from completed earlier stages and every trial is a pure function of
``(snapshot, branch_seed, expert settings)``, re-running an interrupted campaign with the same arguments
runs exactly the missing trials and ends with the same row set as an uninterrupted run.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.branching import (
    BranchUnit,
    BranchWorkerFactory,
    ContinuationRunner,
    RunnerStats,
    TrialOutcome,
    TrialSpec,
)
from kintsugi_sim.campaign_config import EXECUTION_FIELDS, PAPER_CAMPAIGN, CampaignConfig
from kintsugi_sim.executors import Executor, SerialExecutor
from kintsugi_sim.seeds import branch_seeds
from kintsugi_sim.store import EXECUTION_KEY, TRIAL_KEY, StoreIntegrityError, TrialStore
from kintsugi_sim.task.conditions import condition_by_id
from kintsugi_stats.ladder import ladder_cost, plan_next_stage
from kintsugi_stats.protocol import HORIZON, WARMUP_STEPS

#: Columns of the branch-outcome table in output order (docs/method.md §3 plus warm-up and elapsed steps).
BRANCH_OUTCOME_COLUMNS = (
    "campaign_id", "expert_id", "state_id", "source_episode_id", "source_policy", "reset_id", "slot",
    "checkpoint_index", "checkpoint_step", "trial_index", "branch_seed", "ladder_stage", "horizon",
    "success", "steps_to_success", "termination", "condition_id", "warmup_success", "policy_steps",
)

#: Columns a states table must provide (see :func:`branch_states`).
STATE_COLUMNS = (
    "state_id", "source_episode_id", "source_policy", "reset_id", "slot", "checkpoint_index",
    "checkpoint_step", "condition_id", "snapshot_bytes",
)

#: Columns of the per-stage campaign record (the ``branch_campaigns`` table).
CAMPAIGN_STAGE_COLUMNS = (
    "campaign_id", "expert_id", "ladder_stage", "budget", "states", "trials", "batch_launches", "policy_steps",
    "work_units", "runs", "trials_timed", "wall_time_s", "workers", "executor", "rule", "tau", "clock",
)
#: Seconds between the campaign record's timing slices (a killed run loses at most one slice of timing).
RECORD_EVERY_S = 30.0


@dataclass
class BranchCampaign:
    """Result of :func:`measure_recoverability`.

    Attributes
    ----------
    outcomes : pandas.DataFrame
        Branch-outcome table, one row per continuation, sorted by the trial key.
    plans : pandas.DataFrame
        The ladder plan of every stage that ran (``plan_next_stage`` output plus ``stage_run``).
    manifest : dict
        Campaign settings recorded in the store (seeds, budgets, τ, horizon, rule, expert).
    stats : RunnerStats
        Work done in *this* call (trials run now, policy steps, slot steps, wall time in seconds).
    resumed_trials : int
        Trials found already finished in the store when this call started.
    stages : pandas.DataFrame
        Per-stage campaign record (:func:`campaign_stage_table`, the ``branch_campaigns`` table).
    """

    outcomes: pd.DataFrame
    plans: pd.DataFrame
    manifest: dict
    stats: RunnerStats = field(default_factory=RunnerStats)
    resumed_trials: int = 0
    stages: pd.DataFrame = field(default_factory=pd.DataFrame)


def branch_states(snapshots: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Join the snapshots and episodes tables into the states table the engine branches from.

    Parameters
    ----------
    snapshots : pandas.DataFrame
        Snapshots table: state_id, episode_id, checkpoint_index, checkpoint_step, slot, bytes.
    episodes : pandas.DataFrame
        Episodes table: episode_id, policy_id, reset_id, condition_id, success, ...

    Returns
    -------
    pandas.DataFrame
        Columns :data:`STATE_COLUMNS` plus ``eligible`` (state of a failed episode).
    """
    _require(snapshots, ("state_id", "episode_id", "checkpoint_index", "checkpoint_step", "slot", "bytes"),
             "snapshots")
    _require(episodes, ("episode_id", "policy_id", "reset_id", "condition_id", "success"), "episodes")
    unknown = set(snapshots["episode_id"]) - set(episodes["episode_id"])
    if unknown:
        raise ValueError(f"snapshots reference episode_id(s) absent from episodes: {sorted(unknown)[:5]}")
    merged = snapshots.merge(
        episodes[["episode_id", "policy_id", "reset_id", "condition_id", "success"]],
        on="episode_id", how="left", validate="many_to_one",
    )
    merged = merged.rename(columns={"episode_id": "source_episode_id", "policy_id": "source_policy",
                                    "bytes": "snapshot_bytes"})
    merged["eligible"] = ~merged.pop("success").astype(bool)
    return merged[[*STATE_COLUMNS, "eligible"]]


def _require(frame: pd.DataFrame, columns: Sequence[str], name: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise ValueError(f"{name} table lacks column(s) {missing}")


def _validate_states(states: pd.DataFrame) -> pd.DataFrame:
    _require(states, STATE_COLUMNS, "states")
    states = states.copy()
    if "eligible" not in states.columns:
        states["eligible"] = True
    dup = states["state_id"].duplicated(keep=False)
    if dup.any():
        raise ValueError(f"state_id column has duplicates: {states.loc[dup, 'state_id'].unique()[:5].tolist()}")
    bad = states["snapshot_bytes"].map(lambda b: not isinstance(b, (bytes, bytearray)) or len(b) == 0)
    if bad.any():
        raise ValueError(f"snapshot_bytes column empty or not bytes for state_id(s) "
                         f"{states.loc[bad, 'state_id'].head(5).tolist()}")
    for col in ("reset_id", "slot", "checkpoint_index", "checkpoint_step"):
        if states[col].isna().any() or (states[col].astype("int64") < 0).any():
            raise ValueError(f"column {col} must hold non-negative integers")
    return states.sort_values("state_id").reset_index(drop=True)


def describe_callable(fn: Any) -> str:
    """Stable text describing a factory (module, name, partial arguments) for the manifest."""
    if isinstance(fn, functools.partial):
        args = ", ".join([*(repr(a) for a in fn.args),
                          *(f"{k}={v!r}" for k, v in sorted(fn.keywords.items()))])
        return f"{describe_callable(fn.func)}({args})"
    module = getattr(fn, "__module__", type(fn).__module__)
    name = getattr(fn, "__qualname__", type(fn).__qualname__)
    return f"{module}.{name}"


def default_env_factory(num_envs: int, condition_id: str | None) -> Any:
    """Build a :class:`kintsugi_sim.task.env.LiftEnv` for a condition ID (None or "nominal": default)."""
    from kintsugi_sim.task.env import make_env

    condition = None if condition_id in (None, "") else condition_by_id(str(condition_id))
    return make_env(num_envs=num_envs, seed=0, condition=condition)


def _default_planner() -> Callable[..., pd.DataFrame]:
    return plan_next_stage


def measure_recoverability(
    states: pd.DataFrame,
    config: CampaignConfig = PAPER_CAMPAIGN,
    expert_factory: Callable[[int], Any] | None = None,
    *,
    store_dir: str | Path | None = None,
    executor: Executor | None = None,
    progress: bool = True,
    env_factory: Callable[[int, str | None], Any] = default_env_factory,
    snapshot_loader: Callable[[bytes], Any] | None = None,
    campaign_id: str | None = None,
) -> BranchCampaign:
    """Measure expert-relative recoverability of every state by the adaptive budget ladder.

    Parameters
    ----------
    states : pandas.DataFrame
        One row per snapshot: columns :data:`STATE_COLUMNS` and optionally ``eligible`` (see
        :func:`branch_states`).
    config : CampaignConfig
        Budgets, τ, horizon, clock mode, warm-up, rule, expert and noise, campaign seed, slots per env.
    expert_factory : callable, optional
        Picklable ``num_envs -> Expert``; only with ``config.expert == "external"`` (then it is required).
        Default: ``config.expert_factory()`` (the scripted expert with the config's noise).
    store_dir : path, optional
        Trial store for resumption; a temporary directory (no resumption) when None.
    executor : Executor, optional
        Where units run; in-process when None.  An exception raised while iterating its results stops
        the campaign with every finished unit kept in the store (a rerun resumes).
    progress : bool
        Show a tqdm bar per stage (trials/s, policy steps/s).
    env_factory : callable
        Picklable ``(num_envs, condition_id) -> env`` run inside each worker.
    snapshot_loader : callable, optional
        ``bytes -> Snapshot``; default :meth:`kintsugi_sim.task.snapshot.Snapshot.from_bytes`.
    campaign_id : str, optional
        Defaults to a hash of the measurement settings and state IDs.

    Returns
    -------
    BranchCampaign
        Outcomes, plans, manifest, this call's work counters and the per-stage campaign record
        (``stages``: the ``branch_campaigns`` table rows, summed over every run that worked on the store).
    """
    if not isinstance(config, CampaignConfig):
        raise TypeError(f"config must be a CampaignConfig, got {type(config).__name__}")
    if config.expert == "external" and expert_factory is None:
        raise ValueError("CampaignConfig.expert='external' needs an expert_factory")
    if config.expert != "external" and expert_factory is not None:
        raise ValueError(f"expert_factory given but CampaignConfig.expert={config.expert!r} builds its own expert; "
                         f"use CampaignConfig(expert='external') so the manifest does not record the wrong expert")
    expert_factory = expert_factory or config.expert_factory()
    budgets, tau, rule, method = config.budgets, config.tau, config.rule, config.interval_method
    campaign_seed = config.campaign_seed
    states = _validate_states(states)
    planner = _default_planner()
    expert_id = str(expert_factory(1).expert_id)

    identity = {
        "budgets": list(budgets), "tau": tau, "horizon": config.horizon, "rule": rule,
        "method": method, "warmup_steps": config.warmup_steps, "campaign_seed": campaign_seed,
        "expert_id": expert_id, "expert": describe_callable(expert_factory),
        "env": describe_callable(env_factory),
        "states_digest": hashlib.sha256("\n".join(states["state_id"]).encode()).hexdigest(),
        "n_states": int(len(states)),
    }
    if config.clock != "remaining_budget":
        # Only non-primary clocks enter the hash, so ids of campaigns recorded before the clock option stay.
        identity["clock"] = config.clock
    if campaign_id is None:
        campaign_id = "c-" + hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]
    manifest = {**identity, "campaign_id": campaign_id, "config": config.measurement_dict(),
                EXECUTION_KEY: {k: getattr(config, k) for k in EXECUTION_FIELDS}}

    tmp_holder = None
    if store_dir is None:
        tmp_holder = tempfile.TemporaryDirectory(prefix="kintsugi-branch-")
        store_dir = tmp_holder.name
    store = TrialStore(store_dir, manifest)
    executor = executor or SerialExecutor()
    factory = BranchWorkerFactory(env_factory=env_factory, expert_factory=expert_factory,
                                  num_envs=config.num_envs, horizon=config.horizon,
                                  warmup_steps=config.warmup_steps, snapshot_loader=snapshot_loader,
                                  clock=config.clock)
    unit_trials = config.trials_per_unit
    meta = states.set_index("state_id")
    payloads = meta["snapshot_bytes"].to_dict()

    stored = _read(store)
    _check_stored(stored, campaign_id, expert_id, campaign_seed, meta)
    run_id = f"{os.getpid()}-{time.time_ns()}"  # tells this call's timing records from other runs' ones
    resumed = len(stored)
    totals = RunnerStats()
    plans = []
    # The frontier rule moves states through the ladder in rounds (each advances >= 1 state by one budget).
    last_round = len(budgets) * len(states) if rule == "frontier" else len(budgets)
    for stage_number in range(1, last_round + 1):
        stage_started = time.perf_counter()
        earlier = stored[stored["ladder_stage"] < stage_number]
        counts = state_counts(states, earlier)
        plan = planner(counts, budgets=budgets, tau=tau, method=method, rule=rule)
        plan = plan[plan["new_trials"] > 0].copy()
        if plan.empty:
            break
        if rule != "frontier" and (plan["stage"] != stage_number).any():
            raise StoreIntegrityError(
                f"ladder stage {stage_number} planned trials for ladder position(s) "
                f"{sorted(plan['stage'].unique())}: the stored counts are not on one ladder level"
            )
        plan["stage_run"] = stage_number
        plans.append(plan)
        expected = expand_plan(plan, campaign_seed, stage_number)
        this_stage = stored[stored["ladder_stage"] == stage_number]
        extra = _anti_join(this_stage, expected)
        if not extra.empty:
            raise StoreIntegrityError(
                f"store holds {len(extra)} stage-{stage_number} trial(s) the plan does not contain, "
                f"e.g. {extra[['state_id', 'trial_index']].head(5).to_dict('records')}"
            )
        todo = _anti_join(expected, this_stage)
        stage_stats = RunnerStats()
        if not todo.empty:
            units = make_units(todo, meta, payloads, unit_trials)
            bar = _progress_bar(len(todo), f"round {stage_number}" if rule == "frontier" else
                                f"stage {stage_number}/{len(budgets)}", progress)
            # Timing is recorded in slices of at most RECORD_EVERY_S, so a killed run loses at most one slice.
            window, window_units, window_started = RunnerStats(), 0, stage_started
            try:
                for _, (frame, stats) in executor.imap_unordered(factory, units):
                    store.append(_with_identity(frame, meta, campaign_id, expert_id))
                    _accumulate(stage_stats, stats)
                    _accumulate(window, stats)
                    window_units += 1
                    if time.perf_counter() - window_started >= RECORD_EVERY_S:
                        now = time.perf_counter()
                        store.append_record(_stage_record(stage_number, budgets, plan, window, window_units,
                                                          now - window_started, executor, run_id))
                        window, window_units, window_started = RunnerStats(), 0, now
                    if bar is not None:
                        bar.update(len(frame))
                        elapsed = max(bar.format_dict["elapsed"], 1e-9)
                        bar.set_postfix(policy_steps_per_s=f"{stage_stats.policy_steps / elapsed:.0f}")
            finally:
                if bar is not None:
                    bar.close()
                if window_units:  # keep the timing of finished work even if the run stops here
                    store.append_record(_stage_record(stage_number, budgets, plan, window, window_units,
                                                      time.perf_counter() - window_started, executor, run_id))
            _accumulate(totals, stage_stats)
            stored = _read(store)
        lost = _anti_join(expected, stored[stored["ladder_stage"] == stage_number])
        if not lost.empty:
            raise StoreIntegrityError(
                f"stage {stage_number}: {len(lost)} planned trial(s) missing after the run, e.g. "
                f"{lost[['state_id', 'trial_index']].head(5).to_dict('records')}"
            )
    expected_all = (pd.concat([expand_plan(p, campaign_seed, int(p["stage_run"].iloc[0]))
                               for p in plans], ignore_index=True) if plans else
                    pd.DataFrame(columns=["state_id", "trial_index"]))
    report = store.check(expected_all)
    if not report.ok:
        raise StoreIntegrityError(f"store {store.root}: {report.describe()}")
    outcomes = _finalize(_read(store))
    stages = campaign_stage_table(outcomes, store.records(), campaign_id, expert_id, config)
    if tmp_holder is not None:
        tmp_holder.cleanup()
    plans_frame = pd.concat(plans, ignore_index=True) if plans else pd.DataFrame()
    return BranchCampaign(outcomes=outcomes, plans=plans_frame, manifest=manifest, stats=totals,
                          resumed_trials=resumed, stages=stages)


def _stage_record(stage: int, budgets: Sequence[int], plan: pd.DataFrame, stats: RunnerStats, units: int,
                  wall_time_s: float, executor: Executor, run_id: str) -> dict:
    """Work of one time slice of one run on one ladder stage (a store record; summed by :func:`campaign_stage_table`)."""
    return {
        "kind": "stage_run", "run_id": run_id, "ladder_stage": int(stage),
        "budget": int(plan["target_trials"].max()),
        "trials_run": int(stats.trials), "policy_steps": int(stats.policy_steps), "work_units": int(units),
        "wall_time_s": float(wall_time_s), "workers": int(executor.num_workers),
        "executor": type(executor).__name__, "finished_utc": pd.Timestamp.now("UTC").isoformat(),
    }


def campaign_stage_table(outcomes: pd.DataFrame, records: Sequence[dict], campaign_id: str, expert_id: str,
                         config: CampaignConfig) -> pd.DataFrame:
    """The ``branch_campaigns`` table: one row per ladder stage of a campaign.

    Parameters
    ----------
    outcomes : pandas.DataFrame
        The campaign's branch-outcome rows.
    records : sequence of dict
        ``stage_run`` records of every run that worked on the campaign's store (:meth:`TrialStore.records`).
    campaign_id, expert_id : str
        Identity of the campaign.
    config : CampaignConfig
        Its settings (clock mode, τ, rule).

    Returns
    -------
    pandas.DataFrame
        Columns: campaign_id, expert_id, ladder_stage, budget, states, trials, batch_launches (one
        (reset batch, checkpoint) restore per stage, ``kintsugi_stats.ladder_cost``), policy_steps,
        work_units, runs (processes that worked on the stage), trials_timed (trials whose time is in
        wall_time_s; fewer than ``trials`` only if a run was killed within a record slice), wall_time_s
        (summed over runs, seconds), workers (most used in one run),
        executor (class names, ``;``-joined), rule, tau, clock.
    """
    runs = pd.DataFrame([r for r in records if r.get("kind") == "stage_run"],
                        columns=["run_id", "ladder_stage", "budget", "trials_run", "policy_steps", "work_units",
                                 "wall_time_s", "workers", "executor"])
    if outcomes.empty:
        cost = pd.DataFrame(columns=["ladder_stage", "trials", "states", "batch_launches", "policy_steps"])
    else:
        cost = ladder_cost(outcomes)
        cost = cost[cost["ladder_stage"] != "total"].astype({"ladder_stage": "int64"})
    rows = []
    for row in cost.itertuples(index=False):
        stage = int(row.ladder_stage)
        mine = runs[runs["ladder_stage"] == stage]
        rows.append({
            "campaign_id": campaign_id, "expert_id": expert_id, "ladder_stage": stage,
            # frontier rule: ladder_stage is a round; its budget is the largest total a state reached in it
            "budget": (int(config.budgets[stage - 1]) if config.rule != "frontier" else
                       int(outcomes.loc[outcomes["ladder_stage"] == stage, "trial_index"].max()) + 1),
            "states": int(row.states), "trials": int(row.trials),
            "batch_launches": int(row.batch_launches), "policy_steps": int(row.policy_steps),
            "work_units": int(mine["work_units"].sum()), "runs": int(mine["run_id"].nunique() + mine["run_id"].isna().sum()),
            "trials_timed": int(mine["trials_run"].sum()),
            "wall_time_s": float(mine["wall_time_s"].sum()),
            "workers": int(mine["workers"].max()) if len(mine) else 0,
            "executor": ";".join(sorted(set(mine["executor"]))),
            "rule": config.rule, "tau": config.tau, "clock": config.clock,
        })
    return pd.DataFrame(rows, columns=list(CAMPAIGN_STAGE_COLUMNS))


def _accumulate(total: RunnerStats, part: RunnerStats) -> None:
    total.trials += part.trials
    total.policy_steps += part.policy_steps
    total.slot_steps += part.slot_steps
    total.wall_time_s += part.wall_time_s


def _progress_bar(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm  # tqdm.auto picks its front end when imported (see tests/test_module_imports.py)

    return tqdm(total=total, desc=desc, unit="trial", dynamic_ncols=True)


def state_counts(states: pd.DataFrame, rows: pd.DataFrame) -> pd.DataFrame:
    """Per-state counts (state_id, reset_id, checkpoint_index, slot, eligible, successes, trials)."""
    base = states[["state_id", "reset_id", "checkpoint_index", "slot", "eligible"]].copy()
    if len(rows):
        agg = rows.groupby("state_id").agg(successes=("success", "sum"), trials=("success", "size"))
        base = base.merge(agg, left_on="state_id", right_index=True, how="left")
    else:
        base["successes"] = 0
        base["trials"] = 0
    base[["successes", "trials"]] = base[["successes", "trials"]].fillna(0).astype("int64")
    return base.reset_index(drop=True)


def expand_plan(plan: pd.DataFrame, campaign_seed: int, stage_number: int) -> pd.DataFrame:
    """One row per planned trial: state_id, trial_index, branch_seed, ladder_stage."""
    frames = []
    for state_id, current, target in plan[["state_id", "current_trials", "target_trials"]].itertuples(
            index=False):
        idx = np.arange(int(current), int(target), dtype=np.int64)
        frames.append(pd.DataFrame({
            "state_id": state_id, "trial_index": idx,
            "branch_seed": branch_seeds(campaign_seed, state_id, idx),
            "ladder_stage": np.int64(stage_number),
        }))
    if not frames:
        return pd.DataFrame(columns=["state_id", "trial_index", "branch_seed", "ladder_stage"])
    return pd.concat(frames, ignore_index=True)


def _anti_join(left: pd.DataFrame, right: pd.DataFrame) -> pd.DataFrame:
    pair = ["state_id", "trial_index"]
    if right is None or len(right) == 0:
        return left.reset_index(drop=True)
    keys = pd.MultiIndex.from_frame(right[pair].astype({"state_id": str, "trial_index": "int64"}))
    mask = ~pd.MultiIndex.from_frame(left[pair].astype({"state_id": str, "trial_index": "int64"})).isin(keys)
    return left.loc[mask].reset_index(drop=True)


def make_units(todo: pd.DataFrame, meta: pd.DataFrame, payloads: dict, unit_trials: int) -> list[BranchUnit]:
    """Split planned trials (state_id, trial_index, branch_seed, ladder_stage) into work units.

    Units hold at most ``unit_trials`` trials of one condition, ordered by state so a unit needs few
    snapshots; ``meta`` is the states table indexed by state_id, ``payloads`` maps state_id to bytes.
    """
    todo = todo.assign(condition_id=meta.loc[todo["state_id"], "condition_id"].to_numpy())
    todo = todo.sort_values(["condition_id", "state_id", "trial_index"], kind="stable")
    units = []
    for condition_id, group in todo.groupby("condition_id", sort=True, dropna=False):
        specs = [TrialSpec(s, int(i), int(b), int(g)) for s, i, b, g in
                 group[["state_id", "trial_index", "branch_seed", "ladder_stage"]].itertuples(index=False)]
        for start in range(0, len(specs), unit_trials):
            chunk = tuple(specs[start:start + unit_trials])
            needed = {t.state_id for t in chunk}
            cond = None if pd.isna(condition_id) else str(condition_id)
            units.append(BranchUnit(cond, chunk, {s: payloads[s] for s in needed}))
    return units


def _with_identity(frame: pd.DataFrame, meta: pd.DataFrame, campaign_id: str, expert_id: str) -> pd.DataFrame:
    ident = meta.loc[frame["state_id"], ["source_episode_id", "source_policy", "reset_id", "slot",
                                         "checkpoint_index", "checkpoint_step", "condition_id"]]
    out = frame.copy()
    for col in ident.columns:
        out[col] = ident[col].to_numpy()
    out["campaign_id"] = campaign_id
    out["expert_id"] = expert_id
    return out[list(BRANCH_OUTCOME_COLUMNS)]


def _check_stored(stored: pd.DataFrame, campaign_id: str, expert_id: str, campaign_seed: int,
                  meta: pd.DataFrame) -> None:
    """Refuse stored rows that could not have come from this campaign's schedule."""
    if stored.empty:
        return
    wrong = stored[(stored["campaign_id"] != campaign_id) | (stored["expert_id"] != expert_id)]
    if not wrong.empty:
        raise StoreIntegrityError(f"store holds rows of another campaign/expert: "
                                  f"{wrong[list(TRIAL_KEY)].head(3).to_dict('records')}")
    unknown = ~stored["state_id"].isin(meta.index)
    if unknown.any():
        raise StoreIntegrityError(f"store holds unknown state_id(s) {stored.loc[unknown, 'state_id'].unique()[:5]}")
    for state_id, group in stored.groupby("state_id"):
        want = branch_seeds(campaign_seed, state_id, group["trial_index"].to_numpy())
        if not np.array_equal(want, group["branch_seed"].to_numpy(dtype=np.int64)):
            raise StoreIntegrityError(f"branch_seed column disagrees with the seed schedule for state {state_id}")


def _read(store: TrialStore) -> pd.DataFrame:
    rows = store.read()
    if rows.empty:
        return pd.DataFrame({c: pd.Series(dtype="int64" if c in ("trial_index", "ladder_stage") else object)
                             for c in BRANCH_OUTCOME_COLUMNS})
    return rows


def _finalize(rows: pd.DataFrame) -> pd.DataFrame:
    if rows.empty:
        return pd.DataFrame(columns=list(BRANCH_OUTCOME_COLUMNS))
    out = rows[list(BRANCH_OUTCOME_COLUMNS)].sort_values(list(TRIAL_KEY), kind="stable")
    return out.reset_index(drop=True)


def replay_trial(snapshot_bytes: bytes, branch_seed: int, expert_factory: Callable[[int], Any],
                 *, horizon: int = HORIZON, warmup_steps: int = WARMUP_STEPS, condition_id: str | None = None,
                 env_factory: Callable[[int, str | None], Any] = default_env_factory,
                 snapshot_loader: Callable[[bytes], Any] | None = None, slot: int = 0,
                 num_envs: int = 1, clock: str = "remaining_budget") -> TrialOutcome:
    """Replay one continuation alone from ``(snapshot, branch_seed)`` on a fresh environment.

    ``slot`` and ``num_envs`` choose where it runs; the outcome must not depend on them.  ``horizon``,
    ``warmup_steps`` and ``clock`` are the campaign's (:class:`CampaignConfig`).
    """
    env = env_factory(num_envs, condition_id)
    runner = ContinuationRunner(env, expert_factory(num_envs), horizon=horizon,
                                warmup_steps=warmup_steps, snapshot_loader=snapshot_loader, clock=clock)
    snap = runner._load(snapshot_bytes)
    state_id = getattr(snap, "state_id", "replay")
    runner._cache[state_id] = snap
    spec = TrialSpec(state_id, 0, int(branch_seed), 0)
    if slot == 0:
        return runner.run([spec], {state_id: snapshot_bytes})[0]
    # Occupy the lower slots with the same state so the trial lands in ``slot``.
    fillers = [TrialSpec(state_id, -1 - k, int(branch_seed) ^ 0x5DEECE66D, 0) for k in range(slot)]
    return runner.run([*fillers, spec], {state_id: snapshot_bytes})[-1]
