"""The measurement ladder: which states get more continuations next (paper Alg. 1).

A pure function of the current per-state counts; the branching engine calls it between stages, runs the
planned trials with fresh seeds, and calls it again until it returns an empty plan.

Rules ``"batch"`` (the paper's), ``"per_slot"`` and ``"anytime"`` measure every checkpoint; ``"frontier"``
(:func:`frontier_decisions`) measures only what the terminal frontier needs, walking each curve backwards
from its last checkpoint, and leaves the rest unmeasured (so structure statistics, which need every
checkpoint, stay on the full ladder).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from kintsugi_stats.intervals import threshold_status
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU
from kintsugi_stats.validation import check_int_at_least, check_ladder_budgets

LADDER_RULES = ("batch", "per_slot", "anytime", "frontier")
DEFAULT_BATCH_KEY = ("reset_id", "checkpoint_index")
#: Columns identifying one source episode's curve among the states (a failed episode = reset batch × slot).
DEFAULT_CURVE_KEY = ("reset_id", "slot")
#: Per-state outcomes of :func:`frontier_decisions`.
FRONTIER_DECISIONS = ("below", "not_below", "refine", "waiting", "not_needed")
DEFAULT_LOOKAHEAD = 2
COUNT_COLUMNS = ("state_id", "reset_id", "checkpoint_index", "slot", "eligible", "successes", "trials")
PLAN_COLUMNS = (
    "state_id", "reset_id", "checkpoint_index", "slot", "status",
    "current_trials", "target_trials", "new_trials", "stage",
)
UNMEASURED = "unmeasured"


def _check_budgets(budgets: Sequence[int]) -> tuple[int, ...]:
    return check_ladder_budgets(budgets)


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
    budgets: Sequence[int] = LADDER_BUDGETS,
    tau: float = TAU,
    method: str | None = None,
    rule: str = "batch",
    batch_key: Sequence[str] = DEFAULT_BATCH_KEY,
    *,
    alpha: float = 0.05,
    curve_key: Sequence[str] = DEFAULT_CURVE_KEY,
    lookahead: int = DEFAULT_LOOKAHEAD,
) -> pd.DataFrame:
    """Plan the next ladder stage (for ``rule="frontier"``: the next round) from per-state counts.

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
    rule : {"batch", "per_slot", "anytime", "frontier"}
        ``"batch"`` (paper): stage 1 runs every eligible state to ``budgets[0]``; later, a whole batch —
        all its eligible states — goes to the next budget if any of its eligible states is unresolved.
        ``"per_slot"``: only unresolved states go on. ``"anytime"``: per-slot with the time-uniform
        beta-binomial sequence, which stays valid however often it is looked at, so ``budgets`` may be
        as fine as every trial; a state stops as soon as its sequence excludes τ. ``"frontier"``: the
        states :func:`frontier_decisions` marks ``"refine"`` go one budget up; one call plans one
        *round*, and a round may move different states to different ladder positions (``stage``).
    batch_key : sequence of str
        Columns identifying a saved batched snapshot (default: reset and checkpoint, across slots).
    alpha : float
        Level for non-Wilson methods.
    curve_key, lookahead
        ``rule="frontier"`` only (see :func:`frontier_decisions`).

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

    if rule == "frontier":
        decisions = frontier_decisions(counts, budgets, tau, method=method, alpha=alpha, curve_key=curve_key,
                                       lookahead=lookahead)
        refine = set(decisions.loc[decisions["decision"] == "refine", "state_id"])
        selected = eligible["state_id"].isin(refine).to_numpy(dtype=bool)
    elif rule == "batch":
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


def _cannot_become_below(successes: np.ndarray, trials: np.ndarray, budgets: tuple[int, ...], tau: float,
                         method: str, alpha: float) -> np.ndarray:
    """True where no later ladder total can give status "below", even if every further trial fails.

    With x successes in n trials, the fewest successes at a later total b is x (all b − n new trials fail);
    upper bounds grow with x, so "below" is reachable at b only if (x, b) itself is below.
    """
    out = np.ones(len(trials), dtype=bool)
    for budget in budgets:
        later = trials <= budget
        if later.any():
            reach = np.asarray(threshold_status(successes[later], np.full(later.sum(), budget), tau, method=method,
                                                alpha=alpha)) == "below"
            out[np.flatnonzero(later)[reach]] = False
    return out & (trials > 0)


def frontier_decisions(
    counts: pd.DataFrame,
    budgets: Sequence[int] = LADDER_BUDGETS,
    tau: float = TAU,
    method: str = "wilson",
    *,
    alpha: float = 0.05,
    curve_key: Sequence[str] = DEFAULT_CURVE_KEY,
    lookahead: int = DEFAULT_LOOKAHEAD,
) -> pd.DataFrame:
    """What the terminal frontier still needs from each state (the ``"frontier"`` ladder rule).

    The frontier j* = min{j : U_i < τ for i = j..m} depends only on the trailing run of "below"
    checkpoints and on the latest checkpoint that is not below; nothing earlier can move it.  So each curve
    is walked backwards from its last checkpoint, every state on the ladder ``budgets`` as usual:

    * ``"below"``: status below at its current count;
    * ``"not_below"``: status above, or no later ladder total can make it below even if every further
      trial fails (at τ = 0.2 on 5 → 15 → 30: two successes), or unresolved at the last budget.  The latest
      such checkpoint brackets the frontier; **every earlier checkpoint is** ``"not_needed"``;
    * otherwise the state is open: the ``lookahead`` latest open states after the bracket are ``"refine"``
      (they get their next budget), further open ones ``"waiting"``.

    ``lookahead`` = 1 is the strict backwards walk (fewest trials, most rounds); larger values measure
    earlier checkpoints speculatively, in parallel with later ones, trading trials for rounds.  The walk is
    finished when no state is ``"refine"``; a state's decision then equals the below / not-below status the
    per-slot ladder gives it on the same trials.  At τ = 0.2 on 5 → 15 → 30 it also equals the batch
    ladder's, which refines resolved states further: "below" needs all 30 trials there (0/15 has
    U = 0.204), and any count that stopped a state as not-below (≥ 2 successes) keeps 30 trials above the
    below line.  Elsewhere measure the agreement (:func:`kintsugi_stats.ladder_replay.compare_with_full_ladder`).

    Parameters
    ----------
    counts : DataFrame
        As :func:`plan_next_stage` (plus the ``curve_key`` columns).
    budgets, tau, method, alpha
        As :func:`plan_next_stage`; ``method`` is the status interval.
    curve_key : sequence of str
        Columns identifying one source episode's curve (default reset batch and slot).
    lookahead : int
        Open states refined at once per curve (≥ 1).

    Returns
    -------
    DataFrame
        One row per eligible state: ``state_id``, the curve key, ``checkpoint_index``, ``successes``,
        ``trials``, ``status`` (``"unmeasured"`` at 0 trials) and ``decision`` (:data:`FRONTIER_DECISIONS`),
        sorted by curve and checkpoint.

    Raises
    ------
    ValueError
        As :func:`plan_next_stage`; also a missing curve-key column, ``lookahead`` < 1, or a curve with a
        repeated ``checkpoint_index``.
    """
    budgets = _check_budgets(budgets)
    curve_key = tuple(curve_key)
    _check_counts(counts, budgets, curve_key)
    check_int_at_least(lookahead, "lookahead", 1)
    eligible = counts[counts["eligible"]].sort_values([*curve_key, "checkpoint_index"], kind="stable")
    repeated = eligible.duplicated([*curve_key, "checkpoint_index"], keep=False)
    if repeated.any():
        first = eligible.loc[repeated].iloc[0]
        raise ValueError(f"curve {', '.join(f'{k}={first[k]}' for k in curve_key)} has checkpoint_index "
                         f"{int(first['checkpoint_index'])} more than once")
    successes = eligible["successes"].to_numpy(dtype=np.int64)
    trials = eligible["trials"].to_numpy(dtype=np.int64)
    status = np.full(len(eligible), UNMEASURED, dtype=object)
    measured = trials > 0
    if measured.any():
        status[measured] = threshold_status(successes[measured], trials[measured], tau, method=method, alpha=alpha)
    settled_not_below = measured & (
        (status == "above") | ((trials == budgets[-1]) & (status != "below"))
        | _cannot_become_below(successes, trials, budgets, tau, method, alpha))
    settled = np.where(status == "below", "below", np.where(settled_not_below, "not_below", "open"))
    decision = np.empty(len(eligible), dtype=object)
    curve_ids = eligible.groupby(list(curve_key), sort=False).ngroup().to_numpy()
    for curve in np.unique(curve_ids):
        rows = np.flatnonzero(curve_ids == curve)[::-1]  # last checkpoint first
        in_flight, bracketed = 0, False
        for row in rows:
            if bracketed:
                decision[row] = "not_needed"
            elif settled[row] == "open":
                decision[row] = "refine" if in_flight < lookahead else "waiting"
                in_flight += 1
            else:
                decision[row] = settled[row]
                bracketed = settled[row] == "not_below"
    out = eligible.loc[:, ["state_id", *curve_key, "checkpoint_index", "successes", "trials"]].copy()
    out["status"] = status.astype(str)
    out["decision"] = decision.astype(str)
    return out.reset_index(drop=True)


def frontier_from_decisions(decisions: pd.DataFrame, curve_key: Sequence[str] = DEFAULT_CURVE_KEY) -> pd.DataFrame:
    """Terminal frontier of each curve from finished :func:`frontier_decisions`.

    Returns
    -------
    DataFrame
        One row per curve: the curve key, ``frontier_status`` (``"localized"``, ``"all_below"`` or
        ``"none"``, as :func:`kintsugi_stats.curves.analyze_curve`) and ``frontier_checkpoint`` (the
        ``checkpoint_index`` of j* when localized, else -1).

    Raises
    ------
    ValueError
        If some state is still ``"refine"`` or ``"waiting"`` (the walk is not finished).
    """
    curve_key = list(curve_key)
    unfinished = decisions["decision"].isin(("refine", "waiting"))
    if unfinished.any():
        raise ValueError(f"frontier walk not finished: state_id(s) "
                         f"{decisions.loc[unfinished, 'state_id'].head(5).tolist()} are still "
                         f"{sorted(decisions.loc[unfinished, 'decision'].unique())}")
    rows = []
    for key, curve in decisions.sort_values([*curve_key, "checkpoint_index"]).groupby(curve_key, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        not_below = curve.loc[curve["decision"] == "not_below", "checkpoint_index"].to_numpy()
        last = int(curve["checkpoint_index"].iloc[-1])
        if not_below.size == 0:
            status, frontier = "all_below", -1
        elif int(not_below.max()) == last:
            status, frontier = "none", -1
        else:
            later = curve["checkpoint_index"].to_numpy()
            status, frontier = "localized", int(later[later > not_below.max()].min())
        rows.append({**dict(zip(curve_key, key)), "frontier_status": status, "frontier_checkpoint": frontier})
    return pd.DataFrame(rows, columns=[*curve_key, "frontier_status", "frontier_checkpoint"])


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
