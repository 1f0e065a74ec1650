"""Score a ladder rule without new simulation by replaying a recorded branch outcome table.

Trial i of a state has the same seed — hence the same outcome — in every ladder rule, so a rule that only
ever asks for a prefix of the trial indices a table recorded can be walked on that table: each round, the
counts are the first n recorded outcomes of each state.  :func:`replay_ladder` does that walk and
:func:`compare_with_full_ladder` compares the result with the full table (the full ladder) on the same
states: trials, below / not-below decisions and terminal frontiers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_stats.curves import analyze_curve
from kintsugi_stats.intervals import threshold_status
from kintsugi_stats.ladder import (DEFAULT_CURVE_KEY, DEFAULT_LOOKAHEAD, frontier_decisions, frontier_from_decisions,
                                   plan_next_stage)

__all__ = ["LadderReplay", "replay_ladder", "compare_with_full_ladder", "full_ladder_frontiers"]

_NEEDED = ("state_id", "reset_id", "slot", "checkpoint_index", "trial_index", "success")


@dataclass(frozen=True)
class LadderReplay:
    """A ladder rule walked on recorded outcomes.

    Attributes
    ----------
    rule : str
    counts : DataFrame
        Final per-state ``state_id, reset_id, slot, checkpoint_index, successes, trials, status,
        decision``; ``decision`` is the below / not-below call (``"not_needed"`` for states the frontier
        rule left out; other rules decide every state).
    rounds : int
        Planning rounds that launched trials (batch ladder: its stages).
    trials_per_round : tuple of int
    plans : DataFrame
        Every planned state of every round: ``round`` (1-based), ``state_id``, ``reset_id``, ``slot``,
        ``checkpoint_index``, ``current_trials``, ``target_trials``.
    """

    rule: str
    counts: pd.DataFrame
    rounds: int
    trials_per_round: tuple[int, ...]
    plans: pd.DataFrame

    def launches(self, batch_key: Sequence[str] = ("reset_id", "checkpoint_index")) -> int:
        """Batch launches: distinct (saved batch, round) restores, the paper's unit of launch cost."""
        return int(len(self.plans[[*batch_key, "round"]].drop_duplicates())) if len(self.plans) else 0

    @property
    def trials(self) -> int:
        """Total continuations the rule launched."""
        return int(self.counts["trials"].sum())


def _outcome_matrix(branch_outcomes: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, np.ndarray]]:
    missing = [c for c in _NEEDED if c not in branch_outcomes.columns]
    if missing:
        raise ValueError(f"branch outcomes table is missing column(s) {missing}")
    rows = branch_outcomes.sort_values(["state_id", "trial_index"], kind="stable")
    sequences = {}
    for state_id, group in rows.groupby("state_id", sort=True):
        indices = group["trial_index"].to_numpy(dtype=np.int64)
        if not np.array_equal(indices, np.arange(len(indices))):
            raise ValueError(f"state {state_id!r}: trial_index values must be 0..n-1 once each to replay, "
                             f"got {indices[:10].tolist()}{'...' if len(indices) > 10 else ''}")
        sequences[state_id] = group["success"].to_numpy(dtype=bool)
    states = rows.drop_duplicates("state_id")[["state_id", "reset_id", "slot", "checkpoint_index"]]
    return states.reset_index(drop=True), sequences


def replay_ladder(
    branch_outcomes: pd.DataFrame,
    rule: str,
    budgets: Sequence[int] = (5, 15, 30),
    tau: float = 0.2,
    method: str | None = None,
    *,
    lookahead: int = DEFAULT_LOOKAHEAD,
    curve_key: Sequence[str] = DEFAULT_CURVE_KEY,
    alpha: float = 0.05,
    max_rounds: int = 10_000,
) -> LadderReplay:
    """Walk ``rule`` (a :func:`~kintsugi_stats.ladder.plan_next_stage` rule) on recorded outcomes.

    Parameters
    ----------
    branch_outcomes : DataFrame
        Branch outcome table with ``state_id, reset_id, slot, checkpoint_index, trial_index, success``;
        every state's trial indices must be 0..n−1.  All its states are treated as eligible.
    rule, budgets, tau, method, lookahead, curve_key, alpha
        As :func:`~kintsugi_stats.ladder.plan_next_stage`.
    max_rounds : int
        Safety bound on planning rounds.

    Returns
    -------
    LadderReplay

    Raises
    ------
    ValueError
        Missing columns, gaps in trial indices, or a rule that asks for a trial the table does not hold
        (names the state and the counts) — the table cannot score that rule.
    """
    states, sequences = _outcome_matrix(branch_outcomes)
    recorded = np.array([len(sequences[s]) for s in states["state_id"]], dtype=np.int64)
    trials = np.zeros(len(states), dtype=np.int64)
    per_round, plans = [], []
    position = {s: i for i, s in enumerate(states["state_id"])}

    def counts_now() -> pd.DataFrame:
        frame = states.copy()
        frame["eligible"] = True
        frame["successes"] = np.array([int(sequences[s][:n].sum()) for s, n in zip(states["state_id"], trials)],
                                      dtype=np.int64)
        frame["trials"] = trials.copy()
        return frame

    for _ in range(max_rounds):
        plan = plan_next_stage(counts_now(), budgets=budgets, tau=tau, method=method, rule=rule, alpha=alpha,
                               curve_key=curve_key, lookahead=lookahead)
        if plan.empty:
            break
        rows = plan["state_id"].map(position).to_numpy()
        short = plan["target_trials"].to_numpy() > recorded[rows]
        if short.any():
            first = plan[short].iloc[0]
            raise ValueError(f"rule {rule!r} asks for {int(first['target_trials'])} trials of state "
                             f"{first['state_id']!r} but the table records only {int(recorded[rows[short][0]])}: "
                             f"it cannot be scored on this table")
        trials[rows] = plan["target_trials"].to_numpy()
        per_round.append(int(plan["new_trials"].sum()))
        plans.append(plan[["state_id", "reset_id", "slot", "checkpoint_index", "current_trials", "target_trials"]]
                     .assign(round=len(per_round)))
    else:
        raise ValueError(f"rule {rule!r} did not finish within {max_rounds} rounds")

    final = counts_now().drop(columns="eligible")
    resolved_method = method or ("beta_binomial" if rule == "anytime" else "wilson")
    if rule == "frontier":
        decided = frontier_decisions(final.assign(eligible=True), budgets, tau, resolved_method, alpha=alpha,
                                     curve_key=curve_key, lookahead=lookahead)
        final = final.merge(decided[["state_id", "status", "decision"]], on="state_id", how="left")
    else:
        final["status"] = np.asarray(threshold_status(final["successes"], final["trials"], tau,
                                                      method=resolved_method, alpha=alpha))
        final["decision"] = np.where(final["status"] == "below", "below", "not_below")
    plans_frame = (pd.concat(plans, ignore_index=True) if plans else
                   pd.DataFrame(columns=["state_id", "reset_id", "slot", "checkpoint_index", "current_trials",
                                         "target_trials", "round"]))
    return LadderReplay(rule, final, len(per_round), tuple(per_round), plans_frame)


def full_ladder_frontiers(counts: pd.DataFrame, tau: float = 0.2, method: str = "wilson",
                          curve_key: Sequence[str] = DEFAULT_CURVE_KEY, alpha: float = 0.05) -> pd.DataFrame:
    """Terminal frontier of every curve of a fully measured count table (via :func:`analyze_curve`).

    ``counts`` needs the curve key, ``checkpoint_index``, ``successes`` and ``trials`` ≥ 1 everywhere;
    returns the curve key, ``frontier_status`` and ``frontier_checkpoint`` (−1 unless localized).
    """
    from kintsugi_stats.intervals import proportion_interval

    curve_key = list(curve_key)
    rows = []
    for key, curve in counts.sort_values([*curve_key, "checkpoint_index"]).groupby(curve_key, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        index = curve["checkpoint_index"].to_numpy()
        x, n = curve["successes"].to_numpy(), curve["trials"].to_numpy()
        lower = upper = None
        if method != "wilson":
            lower, upper = proportion_interval(x, n, method=method, alpha=alpha)
        summary = analyze_curve(index, x, n, tau, lower=lower, upper=upper)
        frontier = int(index[summary.frontier_index]) if summary.frontier_index is not None else -1
        rows.append({**dict(zip(curve_key, key)), "frontier_status": summary.frontier_status,
                     "frontier_checkpoint": frontier})
    return pd.DataFrame(rows, columns=[*curve_key, "frontier_status", "frontier_checkpoint"])


def compare_with_full_ladder(replay: LadderReplay, branch_outcomes: pd.DataFrame, tau: float = 0.2,
                             method: str = "wilson", curve_key: Sequence[str] = DEFAULT_CURVE_KEY) -> dict:
    """Trials, decisions and frontiers of a replayed rule against the full table on the same states.

    Parameters
    ----------
    replay : LadderReplay
        From :func:`replay_ladder` on ``branch_outcomes``.
    branch_outcomes : DataFrame
        The full ladder's table (every recorded trial counts).
    tau, method, curve_key
        Status rule of the full ladder.

    Returns
    -------
    dict
        ``rule``, ``trials``, ``full_trials``, ``trial_ratio`` (rule / full), ``rounds``, ``states``,
        ``decided_states`` (below or not-below), ``decisions_agree`` (decided states whose below /
        not-below call equals the full ladder's), ``status_agree`` (states whose three-way status equals
        the full ladder's), ``episodes``, ``frontiers_agree`` (same frontier status and checkpoint),
        ``launches`` and ``full_launches`` (distinct batch × round restores); with a ``policy_steps``
        column also ``policy_steps`` and ``full_policy_steps`` (control steps of the trials used).
    """
    curve_key = list(curve_key)
    full = (branch_outcomes.groupby("state_id")
            .agg(**{c: (c, "first") for c in [*curve_key, "checkpoint_index"]},
                 successes=("success", "sum"), trials=("success", "size")).reset_index())
    full["status"] = np.asarray(threshold_status(full["successes"], full["trials"], tau, method=method))
    merged = replay.counts.merge(full[["state_id", "status"]].rename(columns={"status": "full_status"}),
                                 on="state_id", how="left", validate="one_to_one")
    decided = merged["decision"].isin(("below", "not_below"))
    same_call = (merged["decision"] == "below") == (merged["full_status"] == "below")
    full_frontier = full_ladder_frontiers(full, tau, method, curve_key)
    if replay.rule == "frontier":
        own_frontier = frontier_from_decisions(replay.counts, curve_key)
    else:
        own_frontier = full_ladder_frontiers(replay.counts, tau, method if replay.rule != "anytime" else
                                             "beta_binomial", curve_key)
    both = full_frontier.merge(own_frontier, on=curve_key, suffixes=("_full", "_rule"), validate="one_to_one")
    agree = ((both["frontier_status_full"] == both["frontier_status_rule"])
             & (both["frontier_checkpoint_full"] == both["frontier_checkpoint_rule"]))
    full_trials = int(full["trials"].sum())
    extra = {"launches": replay.launches(),
             "full_launches": int(len(branch_outcomes.drop_duplicates(["reset_id", "checkpoint_index",
                                                                        "ladder_stage"])))
             if "ladder_stage" in branch_outcomes.columns else None}
    if "policy_steps" in branch_outcomes.columns:
        used = branch_outcomes["trial_index"] < branch_outcomes["state_id"].map(
            replay.counts.set_index("state_id")["trials"])
        extra["policy_steps"] = int(branch_outcomes.loc[used, "policy_steps"].sum())
        extra["full_policy_steps"] = int(branch_outcomes["policy_steps"].sum())
    return {
        "rule": replay.rule, "trials": replay.trials, "full_trials": full_trials,
        "trial_ratio": replay.trials / full_trials, "rounds": replay.rounds, "states": int(len(merged)),
        "decided_states": int(decided.sum()), "decisions_agree": int((decided & same_call).sum()),
        "status_agree": int((merged["status"] == merged["full_status"]).sum()),
        "episodes": int(len(both)), "frontiers_agree": int(agree.sum()), **extra,
    }
