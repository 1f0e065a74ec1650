"""The measurement ladder: which states get more continuations next (paper Alg. 1).

A pure function of the current per-state counts; the branching engine calls it between stages, runs the
planned trials with fresh seeds, and calls it again until it returns an empty plan.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from kintsugi_stats.intervals import threshold_status

LADDER_RULES = ("batch", "per_slot", "anytime")
DEFAULT_BATCH_KEY = ("reset_id", "checkpoint_index")
COUNT_COLUMNS = ("state_id", "reset_id", "checkpoint_index", "slot", "eligible", "successes", "trials")
PLAN_COLUMNS = (
    "state_id", "reset_id", "checkpoint_index", "slot", "status",
    "current_trials", "target_trials", "new_trials", "stage",
)
UNMEASURED = "unmeasured"


def _check_budgets(budgets: Sequence[int]) -> tuple[int, ...]:
    values = tuple(budgets)
    if not values or any(int(b) != b or b < 1 for b in values) or list(values) != sorted(set(values)):
        raise ValueError(f"budgets must be strictly increasing positive integers, got {values!r}")
    return tuple(int(b) for b in values)


def _check_counts(counts: pd.DataFrame, budgets: tuple[int, ...], batch_key: tuple[str, ...]) -> None:
    if not isinstance(counts, pd.DataFrame):
        raise TypeError(f"counts must be a pandas DataFrame, got {type(counts).__name__}")
    missing = [c for c in (*COUNT_COLUMNS, *batch_key) if c not in counts.columns]
    if missing:
        raise ValueError(f"counts is missing column(s) {missing}")
    duplicated = counts["state_id"].duplicated(keep=False)
    if duplicated.any():
        raise ValueError(
            f"counts has duplicate state_id values {sorted(counts.loc[duplicated, 'state_id'].unique().tolist())[:5]} "
            f"at rows {counts.index[duplicated].tolist()[:10]}"
        )
    if not pd.api.types.is_bool_dtype(counts["eligible"]):
        raise ValueError(f"column 'eligible' must be boolean, got dtype {counts['eligible'].dtype}")
    for column in ("successes", "trials"):
        values = counts[column]
        if not pd.api.types.is_integer_dtype(values) or pd.api.types.is_bool_dtype(values):
            raise ValueError(f"column {column!r} must hold integers, got dtype {values.dtype}")
        negative = values < 0
        if negative.any():
            raise ValueError(f"column {column!r} has negative values at rows {counts.index[negative].tolist()[:10]}")
    too_many = counts["successes"] > counts["trials"]
    if too_many.any():
        raise ValueError(f"successes > trials at rows {counts.index[too_many].tolist()[:10]}")
    off_ladder = ~counts["trials"].isin((0, *budgets))
    if off_ladder.any():
        raise ValueError(
            f"trials not on the ladder {(0, *budgets)}: values {sorted(counts.loc[off_ladder, 'trials'].unique().tolist())} "
            f"at rows {counts.index[off_ladder].tolist()[:10]}"
        )


def plan_next_stage(
    counts: pd.DataFrame,
    budgets: Sequence[int] = (5, 15, 30),
    tau: float = 0.2,
    method: str | None = None,
    rule: str = "batch",
    batch_key: Sequence[str] = DEFAULT_BATCH_KEY,
    *,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """Plan the next ladder stage from per-state counts.

    Parameters
    ----------
    counts : DataFrame
        One row per state with columns ``state_id``, ``reset_id``, ``checkpoint_index``, ``slot``,
        ``eligible`` (bool: the slot's source episode failed and the state may be branched),
        ``successes``, ``trials`` (0 or a ladder budget). Ineligible states are never planned.
    budgets : sequence of int
        Cumulative trial totals of the ladder, strictly increasing (paper: 5 → 15 → 30).
    tau : float
        Recoverability threshold of the status rule.
    method : str or None
        Interval used for the status: ``"wilson"`` (default for ``"batch"`` and ``"per_slot"``) or any
        :func:`~kintsugi_stats.intervals.threshold_status` method. ``"anytime"`` requires (and defaults
        to) ``"beta_binomial"``.
    rule : {"batch", "per_slot", "anytime"}
        ``"batch"`` (paper): stage 1 runs every eligible state to ``budgets[0]``; later, a whole batch —
        all its eligible states — goes to the next budget if any of its eligible states is unresolved.
        ``"per_slot"``: only unresolved states go on. ``"anytime"``: per-slot with the time-uniform
        beta-binomial sequence, which stays valid however often it is looked at, so ``budgets`` may be
        as fine as every trial; a state stops as soon as its sequence excludes τ.
    batch_key : sequence of str
        Columns identifying a saved batched snapshot (default: reset and checkpoint, across slots).
    alpha : float
        Level for non-Wilson methods.

    Returns
    -------
    DataFrame
        Columns ``state_id, reset_id, checkpoint_index, slot, status, current_trials, target_trials,
        new_trials, stage`` — one row per state that gets more trials (``status`` is the state's status
        before the stage, ``"unmeasured"`` at 0 trials; ``stage`` is the 1-based ladder position of
        ``target_trials``). Empty when the ladder is finished. Sorted by batch key, slot, state_id.

    Raises
    ------
    ValueError
        Unknown rule or method, bad budgets, missing columns, duplicate ``state_id``, non-integer,
        negative or off-ladder counts, successes > trials, or (rule ``"batch"``) a batch whose eligible
        states are at different trial counts.
    """
    if rule not in LADDER_RULES:
        raise ValueError(f"unknown ladder rule {rule!r}; choose one of {LADDER_RULES}")
    if method is None:
        method = "beta_binomial" if rule == "anytime" else "wilson"
    if rule == "anytime" and method != "beta_binomial":
        raise ValueError(f"rule='anytime' needs the time-uniform method 'beta_binomial', got method={method!r}")
    budgets = _check_budgets(budgets)
    batch_key = tuple(batch_key)
    _check_counts(counts, budgets, batch_key)

    eligible = counts[counts["eligible"]].copy()
    trials = eligible["trials"].to_numpy()
    status = np.full(len(eligible), UNMEASURED, dtype=object)
    measured = trials > 0
    if measured.any():
        status[measured] = threshold_status(
            eligible["successes"].to_numpy()[measured], trials[measured], tau, method=method, alpha=alpha
        )
    eligible["status"] = status.astype(str)
    ladder = np.asarray(budgets)
    # Next budget after the current total (index into budgets); len(budgets) when finished.
    next_position = np.searchsorted(ladder, trials, side="right")

    if rule == "batch":
        levels = eligible.groupby(list(batch_key), sort=False)["trials"].agg(["min", "max"])
        uneven = levels[levels["min"] != levels["max"]]
        if len(uneven):
            raise ValueError(
                f"rule='batch' keeps a batch's eligible states in step, but batch {batch_key}="
                f"{uneven.index[0]} has eligible states at {int(uneven.iloc[0]['min'])} and "
                f"{int(uneven.iloc[0]['max'])} trials"
            )
        needs = (eligible["status"].isin((UNMEASURED, "unresolved"))).groupby(
            [eligible[c] for c in batch_key], sort=False
        ).transform("any")
        selected = needs.to_numpy(dtype=bool)
    else:
        selected = eligible["status"].isin((UNMEASURED, "unresolved")).to_numpy(dtype=bool)
    selected = selected & (next_position < len(ladder))

    plan = eligible[selected].copy()
    position = next_position[selected]
    plan["current_trials"] = plan["trials"].astype(np.int64)
    plan["target_trials"] = ladder[position].astype(np.int64)
    plan["new_trials"] = plan["target_trials"] - plan["current_trials"]
    plan["stage"] = (position + 1).astype(np.int64)
    plan = plan.sort_values([*batch_key, "slot", "state_id"], kind="stable")
    return plan.loc[:, list(dict.fromkeys((*PLAN_COLUMNS[:4], *batch_key, *PLAN_COLUMNS[4:])))].reset_index(drop=True)


def ladder_cost(
    branch_outcomes: pd.DataFrame,
    batch_key: Sequence[str] = DEFAULT_BATCH_KEY,
    control_period_s: float = 0.02,
) -> pd.DataFrame:
    """Launches and branching time per ladder stage of a branch outcomes table.

    Parameters
    ----------
    branch_outcomes : DataFrame
        Needs ``state_id``, ``ladder_stage`` and the ``batch_key`` columns; ``policy_steps`` (control
        steps run by the expert) and ``wall_time_s`` are summed when present.
    batch_key : sequence of str
        Columns of a saved batched snapshot; a *batch launch* is one (batch, stage) restore.
    control_period_s : float
        Seconds per control step (50 Hz: 0.02 s), for ``simulated_s``.

    Returns
    -------
    DataFrame
        One row per ``ladder_stage`` plus a final ``"total"`` row: ``trials`` (continuations
        launched), ``states``, ``batch_launches``, and when available ``policy_steps``,
        ``simulated_s`` and ``wall_time_s``.
    """
    needed = ["state_id", "ladder_stage", *batch_key]
    missing = [c for c in needed if c not in branch_outcomes.columns]
    if missing:
        raise ValueError(f"branch outcomes table is missing column(s) {missing}")
    batch_key = list(batch_key)

    def summarize(rows: pd.DataFrame) -> dict:
        out = {
            "trials": len(rows),
            "states": rows["state_id"].nunique(),
            "batch_launches": len(rows[[*batch_key, "ladder_stage"]].drop_duplicates()),
        }
        if "policy_steps" in rows.columns:
            out["policy_steps"] = int(rows["policy_steps"].sum())
            out["simulated_s"] = out["policy_steps"] * control_period_s
        if "wall_time_s" in rows.columns:
            out["wall_time_s"] = float(rows["wall_time_s"].sum())
        return out

    rows = [{"ladder_stage": str(stage), **summarize(part)}
            for stage, part in branch_outcomes.groupby("ladder_stage", sort=True)]
    rows.append({"ladder_stage": "total", **summarize(branch_outcomes)})
    return pd.DataFrame(rows)
