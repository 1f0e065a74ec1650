"""Score a ladder rule without new simulation by replaying a recorded branch outcome table.

Trial i of a state has the same seed — hence the same outcome — in every ladder rule, so a rule that only
ever asks for a prefix of the trial indices a table recorded can be walked on that table: each round, the
counts are the first n recorded outcomes of each state.  :func:`replay_ladder` does that walk and
:func:`compare_with_full_ladder` compares the result with the full table (the full ladder) on the same
states: trials, below / not-below decisions and terminal frontiers.

A rule that was really run (``kintsugi sim branch --rule frontier``) is scored the same way:
:func:`ladder_run_from_outcomes` turns its outcome table into the same :class:`LadderReplay`, and
:func:`compare_trials` checks that every trial it ran has the outcome the full ladder's table records for
the same (state, trial index) — the premise that lets a replay stand in for a run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_stats.curves import analyze_curve
from kintsugi_stats.intervals import proportion_interval, threshold_status
from kintsugi_stats.ladder import (
    DEFAULT_CURVE_KEY,
    DEFAULT_LOOKAHEAD,
    frontier_decisions,
    frontier_from_decisions,
    plan_next_stage,
)
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU

__all__ = ["LadderReplay", "TrialAgreement", "replay_ladder", "ladder_run_from_outcomes", "compare_trials",
           "compare_with_full_ladder", "full_ladder_frontiers"]

_NEEDED = ("state_id", "reset_id", "slot", "checkpoint_index", "trial_index", "success")
_STATE_COLUMNS = ("state_id", "reset_id", "slot", "checkpoint_index")
_PLAN_COLUMNS = ("state_id", "reset_id", "slot", "checkpoint_index", "current_trials", "target_trials", "round")
#: Columns :func:`compare_trials` checks by default: the seed and everything a trial's outcome records.
TRIAL_COMPARE_COLUMNS = ("branch_seed", "success", "steps_to_success", "termination", "policy_steps")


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
    states = rows.drop_duplicates("state_id")[["state_id", "reset_id", "slot", "checkpoint_index"]]
    return states.reset_index(drop=True), _success_sequences(rows)


def _success_sequences(rows: pd.DataFrame) -> dict[str, np.ndarray]:
    """state_id → outcomes in trial order; refuses trial indices other than 0..n−1 once each."""
    rows = rows.sort_values(["state_id", "trial_index"], kind="stable")
    sequences = {}
    for state_id, group in rows.groupby("state_id", sort=True):
        indices = group["trial_index"].to_numpy(dtype=np.int64)
        if not np.array_equal(indices, np.arange(len(indices))):
            raise ValueError(f"state {state_id!r}: trial_index values must be 0..n-1 once each to replay, "
                             f"got {indices[:10].tolist()}{'...' if len(indices) > 10 else ''}")
        sequences[state_id] = group["success"].to_numpy(dtype=bool)
    return sequences


def replay_ladder(
    branch_outcomes: pd.DataFrame,
    rule: str,
    budgets: Sequence[int] = LADDER_BUDGETS,
    tau: float = TAU,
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

    final = _with_decisions(counts_now().drop(columns="eligible"), rule, budgets, tau, method, alpha=alpha,
                            curve_key=curve_key, lookahead=lookahead)
    plans_frame = pd.concat(plans, ignore_index=True) if plans else pd.DataFrame(columns=list(_PLAN_COLUMNS))
    return LadderReplay(rule, final, len(per_round), tuple(per_round), plans_frame)


def _with_decisions(final: pd.DataFrame, rule: str, budgets: Sequence[int], tau: float, method: str | None, *,
                    alpha: float, curve_key: Sequence[str], lookahead: int) -> pd.DataFrame:
    """Add ``status`` and the below / not-below ``decision`` a finished ladder gives each state."""
    resolved_method = method or ("beta_binomial" if rule == "anytime" else "wilson")
    if rule == "frontier":
        decided = frontier_decisions(final.assign(eligible=True), budgets, tau, resolved_method, alpha=alpha,
                                     curve_key=curve_key, lookahead=lookahead)
        return final.merge(decided[["state_id", "status", "decision"]], on="state_id", how="left")
    final = final.copy()
    final["status"] = np.asarray(threshold_status(final["successes"], final["trials"], tau,
                                                  method=resolved_method, alpha=alpha))
    final["decision"] = np.where(final["status"] == "below", "below", "not_below")
    return final


def ladder_run_from_outcomes(
    outcomes: pd.DataFrame,
    states: pd.DataFrame,
    rule: str,
    budgets: Sequence[int] = LADDER_BUDGETS,
    tau: float = TAU,
    method: str | None = None,
    *,
    lookahead: int = DEFAULT_LOOKAHEAD,
    curve_key: Sequence[str] = DEFAULT_CURVE_KEY,
    alpha: float = 0.05,
) -> LadderReplay:
    """The :class:`LadderReplay` of a campaign that really ran ``rule``, read from its outcome table.

    Parameters
    ----------
    outcomes : DataFrame
        The campaign's branch outcome table: ``state_id, trial_index, success, ladder_stage`` (for the
        frontier rule ``ladder_stage`` is the planning round); every measured state's trial indices must
        be 0..n−1.
    states : DataFrame
        Every eligible state of the campaign, measured or not (``state_id, reset_id, slot,
        checkpoint_index`` plus the ``curve_key`` columns), one row each: the frontier rule leaves states
        it does not need without a row in ``outcomes``, and their count of 0 trials is part of its result.
    rule, budgets, tau, method, lookahead, curve_key, alpha
        The campaign's ladder settings, as :func:`replay_ladder`.

    Returns
    -------
    LadderReplay
        ``counts`` with the final decisions, ``rounds`` and ``trials_per_round`` from ``ladder_stage``,
        ``plans`` with one row per (state, round) that launched trials (``current_trials`` = the round's
        first trial index, ``target_trials`` = its last + 1).

    Raises
    ------
    ValueError
        Missing columns, a repeated ``state_id`` in ``states``, an outcome row whose ``state_id`` is not
        in ``states``, gaps in a state's trial indices, or (frontier rule) a walk the table leaves
        unfinished.
    """
    for name, frame, needed in (("outcomes", outcomes, ("state_id", "trial_index", "success", "ladder_stage")),
                                ("states", states, (*_STATE_COLUMNS, *curve_key))):
        missing = [c for c in dict.fromkeys(needed) if c not in frame.columns]
        if missing:
            raise ValueError(f"{name} table is missing column(s) {missing}")
    repeated = states["state_id"].duplicated()
    if repeated.any():
        raise ValueError(f"states has state_id {states.loc[repeated, 'state_id'].iloc[0]!r} more than once")
    unknown = ~outcomes["state_id"].isin(states["state_id"])
    if unknown.any():
        raise ValueError(f"outcomes has state_id {outcomes.loc[unknown, 'state_id'].iloc[0]!r}, which is not in "
                         f"states ({int(unknown.sum())} row(s))")
    sequences = _success_sequences(outcomes)
    final = states.loc[:, list(dict.fromkeys((*_STATE_COLUMNS, *curve_key)))].reset_index(drop=True)
    final["successes"] = np.array([int(sequences[s].sum()) if s in sequences else 0 for s in final["state_id"]],
                                  dtype=np.int64)
    final["trials"] = np.array([len(sequences.get(s, ())) for s in final["state_id"]], dtype=np.int64)
    final = _with_decisions(final, rule, budgets, tau, method, alpha=alpha, curve_key=curve_key,
                            lookahead=lookahead)
    if rule == "frontier":
        frontier_from_decisions(final, curve_key)  # raises if the walk is unfinished
    grouped = (outcomes.groupby(["state_id", "ladder_stage"], sort=True)["trial_index"]
               .agg(current_trials="min", last="max").reset_index())
    plans = grouped.merge(final[list(_STATE_COLUMNS)], on="state_id").assign(
        target_trials=lambda f: f["last"] + 1).rename(columns={"ladder_stage": "round"})
    plans = plans.loc[:, list(_PLAN_COLUMNS)].sort_values(["round", "state_id"], kind="stable").reset_index(drop=True)
    per_round = outcomes.groupby("ladder_stage", sort=True).size()
    return LadderReplay(rule, final, int(len(per_round)), tuple(int(n) for n in per_round), plans)


@dataclass(frozen=True)
class TrialAgreement:
    """Trials of one table checked against the same (state, trial index) rows of another.

    Attributes
    ----------
    measured : int
        Trials (rows) of the measured table.
    found : int
        Of those, trials whose (``state_id``, ``trial_index``) the reference table records.
    missing : int
        ``measured − found``: trials the reference never ran.
    mismatches : dict of str to int
        Per compared column, found trials whose value differs (missing values equal each other).
    differing : DataFrame
        The found trials that differ in some column: ``state_id``, ``trial_index`` and, per compared
        column ``c``, ``c`` (measured) and ``c_reference``.
    """

    measured: int
    found: int
    missing: int
    mismatches: dict[str, int]
    differing: pd.DataFrame

    @property
    def identical(self) -> bool:
        """Every measured trial is in the reference with equal values in every compared column."""
        return self.missing == 0 and not self.differing.shape[0]


def compare_trials(measured: pd.DataFrame, reference: pd.DataFrame,
                   columns: Sequence[str] = TRIAL_COMPARE_COLUMNS) -> TrialAgreement:
    """Check each trial of ``measured`` against the row of ``reference`` with the same state and trial index.

    Parameters
    ----------
    measured, reference : DataFrame
        Branch outcome tables with ``state_id``, ``trial_index`` and ``columns``, (state, trial index)
        unique in each; e.g. a frontier-rule run and the full ladder's table of the same campaign
        settings, where trial i of a state has the same seed in both.
    columns : sequence of str
        Columns that must be equal (floats exactly: the same seeds on the same machine give the same
        physics).

    Returns
    -------
    TrialAgreement

    Raises
    ------
    ValueError
        A missing column, or a (``state_id``, ``trial_index``) pair repeated in either table.
    """
    key = ["state_id", "trial_index"]
    columns = list(dict.fromkeys(columns))
    for name, frame in (("measured", measured), ("reference", reference)):
        missing = [c for c in (*key, *columns) if c not in frame.columns]
        if missing:
            raise ValueError(f"{name} table is missing column(s) {missing}")
        repeated = frame.duplicated(key)
        if repeated.any():
            first = frame.loc[repeated].iloc[0]
            raise ValueError(f"{name} table has (state_id, trial_index) = ({first['state_id']!r}, "
                             f"{int(first['trial_index'])}) more than once")
    both = measured[[*key, *columns]].merge(reference[[*key, *columns]], on=key, how="inner",
                                            suffixes=("", "_reference"))
    differs = pd.DataFrame({c: ~((both[c] == both[f"{c}_reference"])
                                 | (both[c].isna() & both[f"{c}_reference"].isna())) for c in columns},
                           index=both.index)
    any_differs = differs.any(axis=1) if columns else pd.Series(False, index=both.index)
    return TrialAgreement(measured=int(len(measured)), found=int(len(both)),
                          missing=int(len(measured) - len(both)),
                          mismatches={c: int(differs[c].sum()) for c in columns},
                          differing=both.loc[any_differs].reset_index(drop=True))


def full_ladder_frontiers(counts: pd.DataFrame, tau: float = TAU, method: str = "wilson",
                          curve_key: Sequence[str] = DEFAULT_CURVE_KEY, alpha: float = 0.05) -> pd.DataFrame:
    """Terminal frontier of every curve of a fully measured count table (via :func:`analyze_curve`).

    ``counts`` needs the curve key, ``checkpoint_index``, ``successes`` and ``trials`` ≥ 1 everywhere;
    returns the curve key, ``frontier_status`` and ``frontier_checkpoint`` (−1 unless localized).
    """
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


def compare_with_full_ladder(replay: LadderReplay, branch_outcomes: pd.DataFrame, tau: float = TAU,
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
