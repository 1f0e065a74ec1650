"""Closed-loop evaluation from frozen states that may live in different scene conditions.

A Protocol A state was saved in the nominal scene; a Protocol G state in one of eight clutter–physics
conditions, whose distractors and physics are part of the model the snapshot belongs to.  A snapshot must
be restored into an environment of its own condition, so :func:`evaluate_frozen_states` groups the states
by ``condition_id`` and runs :func:`~kintsugi_sim.policy.evaluate.evaluate_policy` once per condition
(an env built with that condition), then stacks the rows in the given condition order.  Rows, attempt
seeds and start IDs are those of ``evaluate_policy``; a table without ``condition_id`` is nominal.
:func:`evaluate_by_condition` is the loop itself, for a caller that evaluates each group its own way (the
``policy eval`` CLI runs a group in worker processes).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import pandas as pd

from kintsugi_sim.policy.eval_settings import EvalSettings
from kintsugi_sim.policy.evaluate import EvalResult, EvalStats, evaluate_policy, snapshot_starts
from kintsugi_sim.task.conditions import condition_by_id

__all__ = ["evaluate_by_condition", "evaluate_frozen_states", "frozen_state_groups"]

_BYTES_COLUMNS = ("bytes", "snapshot_bytes")


def frozen_state_groups(states: pd.DataFrame, condition_order: Sequence[str] | None = None
                        ) -> list[tuple[str, pd.DataFrame]]:
    """``(condition_id, states with a 'bytes' column)`` per condition, in ``condition_order``.

    Parameters
    ----------
    states : DataFrame
        ``state_id`` and the snapshot bytes (``bytes`` or a frozen set's ``snapshot_bytes``); optional
        ``condition_id`` (default ``"nominal"`` for every row).
    condition_order : sequence of str, optional
        Order of the groups (e.g. a Protocol G frozen set's recorded round-robin order); default: order of
        first appearance.  Every condition of ``states`` must be in it.

    Raises
    ------
    ValueError
        No bytes column, or a condition missing from ``condition_order`` (named).
    """
    column = next((c for c in _BYTES_COLUMNS if c in states.columns), None)
    if column is None or "state_id" not in states.columns:
        raise ValueError(f"frozen states need 'state_id' and snapshot bytes ('bytes' or 'snapshot_bytes'); "
                         f"columns are {list(states.columns)}")
    table = states.rename(columns={column: "bytes"}) if column != "bytes" else states
    if "condition_id" not in table.columns:
        table = table.assign(condition_id="nominal")
    present = list(pd.unique(table["condition_id"].astype(str)))
    order = present if condition_order is None else [str(c) for c in condition_order]
    missing = [c for c in present if c not in order]
    if missing:
        raise ValueError(f"condition_id value(s) {missing} are not in the condition order {order}")
    return [(c, table[table["condition_id"].astype(str) == c]) for c in order if c in present]


def evaluate_by_condition(evaluate_group: Callable[..., EvalResult], states: pd.DataFrame,
                          condition_order: Sequence[str] | None = None) -> EvalResult:
    """Run ``evaluate_group(condition, starts)`` once per condition of ``states`` and stack the results.

    Parameters
    ----------
    evaluate_group : callable
        ``(condition, starts) -> EvalResult``, with ``condition`` a
        :class:`~kintsugi_sim.task.conditions.Condition` and ``starts`` the group's
        :func:`~kintsugi_sim.policy.evaluate.snapshot_starts`.
    states, condition_order :
        See :func:`frozen_state_groups`.

    Returns
    -------
    EvalResult
        Rows of every condition, stacked in condition order; timings summed.
    """
    frames, stats = [], EvalStats()
    for condition_id, group in frozen_state_groups(states, condition_order):
        result = evaluate_group(condition_by_id(condition_id), snapshot_starts(group))
        frames.append(result.outcomes)
        stats.add(result.stats)
    return EvalResult(outcomes=pd.concat(frames, ignore_index=True), stats=stats)


def evaluate_frozen_states(policy, states: pd.DataFrame, settings: EvalSettings, *,
                           condition_order: Sequence[str] | None = None) -> EvalResult:
    """Evaluate ``policy`` from every frozen state in an env of the state's own condition.

    Parameters
    ----------
    policy : lerobot PreTrainedPolicy
    states : DataFrame
        See :func:`frozen_state_groups`.
    settings : EvalSettings
        How to evaluate; its ``condition`` must be unset (each group runs in its own condition).
    condition_order : sequence of str, optional
        See :func:`frozen_state_groups`.

    Returns
    -------
    EvalResult
        Unlabelled rows of every condition, stacked in condition order; timings summed.
    """
    if settings.condition is not None:
        raise ValueError("evaluate_frozen_states takes each state's condition from its condition_id column; "
                         "leave EvalSettings.condition unset")
    return evaluate_by_condition(
        lambda condition, starts: evaluate_policy(policy, starts, settings.for_condition(condition)),
        states, condition_order)
