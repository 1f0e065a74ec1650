"""Per-checkpoint recoverability curves: terminal frontier, crossings, separated rises, islands.

Definitions follow the paper (Sec. III-C) and docs/method.md §2, for checkpoints i = 0..m of one source episode
with Wilson bounds [L_i, U_i]:

* terminal frontier: j* = min{j : U_i < τ for every i = j..m}. ``"localized"`` when j* > 0 (the frontier
  lies in (t_{j*−1}, t_{j*}]); ``"all_below"`` when j* = 0; ``"none"`` when the terminal checkpoint is
  unresolved or above (no such j);
* threshold crossings: changes of 1[p̂_i ≥ τ] between consecutive checkpoints;
* separated rise (the operational non-monotonicity flag): some i with L_{i+1} > U_i;
* recovery island: a maximal contiguous run of p̂ ≥ τ that starts after an earlier checkpoint with p̂ < τ.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from kintsugi_stats.intervals import WILSON_Z, proportion_interval, status_from_bounds, wilson_interval
from kintsugi_stats.protocol import TAU, TAUS
from kintsugi_stats.tables import TableValidationError, validate_table
from kintsugi_stats.validation import reject_diverged

CURVE_KEY = ("campaign_id", "expert_id", "source_episode_id")
CHECKPOINT_KEY = (*CURVE_KEY, "checkpoint_index")
FRONTIER_STATUSES = ("localized", "all_below", "none")


@dataclass(frozen=True)
class CurveSummary:
    """Structure of one recoverability curve.

    Attributes
    ----------
    frontier_status : {"localized", "all_below", "none"}
        See the module docstring.
    frontier_index : int or None
        j* when localized, else None.
    suffix_start_index : int or None
        j* whenever the terminal below-τ suffix exists (localized: j* > 0; all_below: 0), else None.
    frontier_bracket : tuple of (int, int) or None
        (t_{j*−1}, t_{j*}] in control steps when localized.
    frontier_step : int or None
        t_{j*} when localized (the frontier t_f used for recovery depth).
    frontier_position : float or None
        t_{j*} / episode length (the source episode's ``length_steps`` when given, otherwise the last
        checkpoint step), when localized.
    none_reason : {"terminal_unresolved", "terminal_above"} or None
        Why there is no stable frontier.
    crossings : int
        Number of changes of 1[p̂ ≥ τ] along the curve.
    separated_rise : bool
        Some adjacent pair has L_{i+1} > U_i.
    rise_indices : tuple of int
        The i + 1 of every separated rise.
    islands : list of (int, int)
        (first_step, last_step) of each recovery island, in order.
    last_drop_step : int or None
        Step of the last checkpoint i with p̂_i < τ ≤ p̂_{i−1} (a downward crossing); the fallback
        boundary for selection when there is no frontier.
    n_checkpoints : int
    tau : float
    """

    frontier_status: str
    frontier_index: int | None
    suffix_start_index: int | None
    frontier_bracket: tuple[int, int] | None
    frontier_step: int | None
    frontier_position: float | None
    none_reason: str | None
    crossings: int
    separated_rise: bool
    rise_indices: tuple[int, ...]
    islands: list[tuple[int, int]] = field(default_factory=list)
    last_drop_step: int | None = None
    n_checkpoints: int = 0
    tau: float = TAU

    @property
    def non_monotone(self) -> bool:
        """The paper's operational non-monotonicity flag (identical to ``separated_rise``)."""
        return self.separated_rise

    @property
    def has_island(self) -> bool:
        return len(self.islands) > 0


def _check_curve_inputs(steps, successes, trials):
    steps = np.asarray(steps)
    successes = np.asarray(successes)
    trials = np.asarray(trials)
    if steps.ndim != 1 or steps.size == 0:
        raise ValueError(f"steps must be a non-empty 1-D array, got shape {steps.shape}")
    if successes.shape != steps.shape or trials.shape != steps.shape:
        raise ValueError(
            f"steps, successes and trials must have the same length, got {steps.shape}, "
            f"{successes.shape}, {trials.shape}"
        )
    if not np.issubdtype(steps.dtype, np.number) or np.any(steps != np.round(steps)):
        raise ValueError("steps must be integer control steps")
    if np.any(np.diff(steps) <= 0):
        bad = int(np.flatnonzero(np.diff(steps) <= 0)[0])
        raise ValueError(f"steps must be strictly increasing, got {steps[bad]} then {steps[bad + 1]}")
    return steps.astype(np.int64), successes, trials


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each maximal run of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def analyze_curve(
    steps: ArrayLike,
    successes: ArrayLike,
    trials: ArrayLike,
    tau: float = TAU,
    z: float = WILSON_Z,
    episode_length: int | None = None,
    *,
    lower: ArrayLike | None = None,
    upper: ArrayLike | None = None,
) -> CurveSummary:
    """Frontier, crossings, separated rises and islands of one curve.

    Parameters
    ----------
    steps : array_like of int, shape (m + 1,)
        Checkpoint control steps t_i, strictly increasing.
    successes, trials : array_like of int, shape (m + 1,)
        Counts per checkpoint (trials ≥ 1).
    tau : float
        Threshold.
    z : float
        Wilson critical value (ignored when ``lower`` and ``upper`` are given).
    episode_length : int or None
        Source episode length in control steps, for ``frontier_position``; defaults to the last step.
    lower, upper : array_like of float, optional
        Precomputed bounds (e.g. a confidence sequence) to use instead of Wilson.

    Returns
    -------
    CurveSummary
    """
    steps, successes, trials = _check_curve_inputs(steps, successes, trials)
    if (lower is None) != (upper is None):
        raise ValueError("give both lower and upper, or neither")
    if lower is None:
        lower, upper = wilson_interval(successes, trials, z=z)
    lower = np.asarray(lower, dtype=float).reshape(steps.shape)
    upper = np.asarray(upper, dtype=float).reshape(steps.shape)
    p_hat = successes / trials
    status = status_from_bounds(lower, upper, tau)
    if episode_length is not None and episode_length <= 0:
        raise ValueError(f"episode_length must be positive, got {episode_length!r}")

    below = status == "below"
    not_below = np.flatnonzero(~below)
    if not below[-1]:
        suffix_start = None
    else:
        suffix_start = int(not_below[-1]) + 1 if not_below.size else 0
    frontier_index = bracket = frontier_step = position = none_reason = None
    if suffix_start is None:
        frontier_status = "none"
        none_reason = "terminal_above" if status[-1] == "above" else "terminal_unresolved"
    elif suffix_start == 0:
        frontier_status = "all_below"
    else:
        frontier_status = "localized"
        frontier_index = suffix_start
        frontier_step = int(steps[suffix_start])
        bracket = (int(steps[suffix_start - 1]), frontier_step)
        length = episode_length if episode_length is not None else int(steps[-1])
        position = frontier_step / length

    at_or_above = p_hat >= tau
    crossings = int(np.count_nonzero(np.diff(at_or_above.astype(np.int8))))
    rises = tuple(int(i) + 1 for i in np.flatnonzero(lower[1:] > upper[:-1]))
    first_below = np.flatnonzero(~at_or_above)
    islands = []
    if first_below.size:
        islands = [
            (int(steps[a]), int(steps[b])) for a, b in _runs(at_or_above) if a > first_below[0]
        ]
    drops = np.flatnonzero(at_or_above[:-1] & ~at_or_above[1:]) + 1
    last_drop = int(steps[drops[-1]]) if drops.size else None
    return CurveSummary(
        frontier_status=frontier_status,
        frontier_index=frontier_index,
        suffix_start_index=suffix_start,
        frontier_bracket=bracket,
        frontier_step=frontier_step,
        frontier_position=position,
        none_reason=none_reason,
        crossings=crossings,
        separated_rise=bool(rises),
        rise_indices=rises,
        islands=islands,
        last_drop_step=last_drop,
        n_checkpoints=int(steps.size),
        tau=float(tau),
    )


CURVE_INPUT_COLUMNS = (*CHECKPOINT_KEY, "checkpoint_step", "state_id", "trial_index", "success")


def curve_table(
    branch_outcomes: pd.DataFrame, tau: float = TAU, method: str = "wilson", *, z: float = WILSON_Z,
    alpha: float = 0.05,
) -> pd.DataFrame:
    """Aggregate a branch outcomes table to one row per checkpoint (the curves table).

    Parameters
    ----------
    branch_outcomes : DataFrame
        docs/method.md §3 branch outcomes; needs at least ``campaign_id, expert_id, source_episode_id,
        checkpoint_index, checkpoint_step, state_id, trial_index, success`` (validated with the
        branch-outcomes schema on those columns, including the trial key's uniqueness).
    tau : float
        Threshold for ``status``.
    method : str
        ``"wilson"`` (paper, critical value ``z``) or another
        :func:`~kintsugi_stats.intervals.proportion_interval` method at level ``alpha``.

    Returns
    -------
    DataFrame
        Columns ``campaign_id, expert_id, source_episode_id, checkpoint_index, checkpoint_step,
        state_id, successes, trials, p_hat, lower, upper, status``, sorted by curve and checkpoint.

    Raises
    ------
    TableValidationError
        Malformed input, or a checkpoint whose rows disagree on ``checkpoint_step`` or ``state_id``.
    """
    validate_table(branch_outcomes, "branch_outcomes", columns=CURVE_INPUT_COLUMNS)
    reject_diverged(branch_outcomes, "branch_outcomes")
    grouped = branch_outcomes.groupby(list(CHECKPOINT_KEY), sort=True)
    for column in ("checkpoint_step", "state_id"):
        n_values = grouped[column].nunique()
        conflicting = n_values[n_values > 1]
        if len(conflicting):
            raise TableValidationError(
                f"table 'branch_outcomes': column '{column}' takes {int(conflicting.iloc[0])} values within "
                f"checkpoint {dict(zip(CHECKPOINT_KEY, conflicting.index[0]))}"
            )
    curves = grouped.agg(
        checkpoint_step=("checkpoint_step", "first"),
        state_id=("state_id", "first"),
        successes=("success", "sum"),
        trials=("success", "size"),
    ).reset_index()
    curves["successes"] = curves["successes"].astype(np.int64)
    curves["trials"] = curves["trials"].astype(np.int64)
    curves["p_hat"] = curves["successes"] / curves["trials"]
    if method == "wilson":
        lower, upper = wilson_interval(curves["successes"].to_numpy(), curves["trials"].to_numpy(), z=z)
    else:
        lower, upper = proportion_interval(
            curves["successes"].to_numpy(), curves["trials"].to_numpy(), method=method, alpha=alpha
        )
    curves["lower"] = np.asarray(lower, dtype=float)
    curves["upper"] = np.asarray(upper, dtype=float)
    curves["status"] = status_from_bounds(curves["lower"], curves["upper"], tau)
    return curves


def _episode_length_lookup(episode_lengths) -> Mapping | None:
    if episode_lengths is None:
        return None
    if isinstance(episode_lengths, pd.DataFrame):
        return dict(zip(episode_lengths["episode_id"], episode_lengths["length_steps"]))
    return dict(episode_lengths)


def summarize_curves(
    curves: pd.DataFrame,
    tau: float = TAU,
    z: float = WILSON_Z,
    episode_lengths: Mapping | pd.Series | pd.DataFrame | None = None,
) -> pd.DataFrame:
    """One :func:`analyze_curve` row per source episode of a curves table.

    Parameters
    ----------
    curves : DataFrame
        Output of :func:`curve_table` (needs the curve key, ``checkpoint_index``, ``checkpoint_step``,
        ``successes``, ``trials``). The stored ``lower``/``upper``/``status`` are ignored: bounds are
        recomputed with Wilson at ``z`` so any τ can be asked.
    tau, z : float
        Threshold and Wilson critical value.
    episode_lengths : mapping, Series or DataFrame, optional
        source_episode_id → length in control steps (a DataFrame must have ``episode_id`` and
        ``length_steps``, i.e. the episodes table), for ``frontier_position``. Without it the last
        checkpoint step is the denominator.

    Returns
    -------
    DataFrame
        Curve key columns plus the :class:`CurveSummary` fields, ``non_monotone`` and ``has_island``.
    """
    missing = [c for c in (*CHECKPOINT_KEY, "checkpoint_step", "successes", "trials") if c not in curves.columns]
    if missing:
        raise ValueError(f"curves table is missing column(s) {missing}")
    lengths = _episode_length_lookup(episode_lengths)
    rows = []
    for key, group in curves.sort_values(list(CHECKPOINT_KEY)).groupby(list(CURVE_KEY), sort=True):
        length = None
        if lengths is not None:
            episode_id = key[2]
            if episode_id not in lengths:
                raise ValueError(f"episode_lengths has no entry for source_episode_id {episode_id!r}")
            length = int(lengths[episode_id])
        summary = analyze_curve(
            group["checkpoint_step"].to_numpy(), group["successes"].to_numpy(), group["trials"].to_numpy(),
            tau=tau, z=z, episode_length=length,
        )
        row = dict(zip(CURVE_KEY, key))
        row.update(summary.__dict__)
        row["non_monotone"] = summary.non_monotone
        row["has_island"] = summary.has_island
        rows.append(row)
    return pd.DataFrame(rows)


def structure_summary(
    curves: pd.DataFrame,
    taus: Sequence[float] = TAUS,
    z: float = WILSON_Z,
    episode_lengths: Mapping | pd.Series | pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The paper's curve-structure aggregates (Sec. V), one row per τ.

    Parameters
    ----------
    curves : DataFrame
        A curves table (see :func:`summarize_curves`), typically of failed source episodes only.
    taus : sequence of float
        Thresholds.
    z : float
        Wilson critical value.
    episode_lengths : optional
        As in :func:`summarize_curves`, for the normalized frontier position.

    Returns
    -------
    DataFrame
        Columns ``tau, n_episodes, frontier_count, frontier_pct, all_below_count, none_count,
        non_monotone_count, non_monotone_pct, island_count, island_pct, frontier_position_median,
        frontier_position_p5, frontier_position_p95, mean_crossings``. Percentages are in percent of
        ``n_episodes``; ``frontier_*`` counts localized frontiers only; positions are over localized
        curves (NaN when there are none; p5/p95 by linear interpolation, numpy's default).
    """
    if isinstance(taus, (int, float)):
        taus = (float(taus),)
    rows = []
    for tau in taus:
        per_curve = summarize_curves(curves, tau=tau, z=z, episode_lengths=episode_lengths)
        n = len(per_curve)
        if n == 0:
            raise ValueError("curves table has no curves")
        localized = per_curve["frontier_status"] == "localized"
        positions = per_curve.loc[localized, "frontier_position"].astype(float).to_numpy()
        quantiles = np.quantile(positions, [0.5, 0.05, 0.95]) if positions.size else [np.nan] * 3
        rows.append({
            "tau": float(tau),
            "n_episodes": n,
            "frontier_count": int(localized.sum()),
            "frontier_pct": 100.0 * localized.sum() / n,
            "all_below_count": int((per_curve["frontier_status"] == "all_below").sum()),
            "none_count": int((per_curve["frontier_status"] == "none").sum()),
            "non_monotone_count": int(per_curve["non_monotone"].sum()),
            "non_monotone_pct": 100.0 * per_curve["non_monotone"].sum() / n,
            "island_count": int(per_curve["has_island"].sum()),
            "island_pct": 100.0 * per_curve["has_island"].sum() / n,
            "frontier_position_median": float(quantiles[0]),
            "frontier_position_p5": float(quantiles[1]),
            "frontier_position_p95": float(quantiles[2]),
            "mean_crossings": float(per_curve["crossings"].mean()),
        })
    return pd.DataFrame(rows)


PAIRED_INPUT_COLUMNS = ("source_episode_id", "checkpoint_index", "state_id", "successes", "trials")


def paired_threshold_shift(reference: pd.DataFrame, variant: pd.DataFrame, tau: float = TAU) -> pd.DataFrame:
    """Per source episode, how the threshold indicator 1[p̂ ≥ τ] of each checkpoint moves between two campaigns.

    Both campaigns branch from the same snapshots (e.g. the paper's remaining-budget clock and a fixed
    240-step horizon); checkpoints are paired on ``(source_episode_id, checkpoint_index)`` and must be the
    same state.  The share ``lifted / below_reference`` summed over episodes is the part of the reference
    curves' below-τ stretch that the variant's change (the clock) accounts for.

    Parameters
    ----------
    reference, variant : DataFrame
        Curves tables (:func:`curve_table`) with ``source_episode_id, checkpoint_index, state_id,
        successes, trials`` (trials ≥ 1), one campaign each (one row per episode and checkpoint).
    tau : float
        Threshold in (0, 1), on p̂ as for crossings and islands.

    Returns
    -------
    DataFrame
        One row per source episode present in both, sorted by id: ``source_episode_id``, ``checkpoints``
        (paired), ``below_reference`` and ``below_variant`` (checkpoints with p̂ < τ), ``lifted`` (p̂ < τ in
        the reference, ≥ τ in the variant), ``lowered`` (the reverse), ``mean_p_hat_reference`` and
        ``mean_p_hat_variant`` (checkpoints weighted equally).  Checkpoints of only one table are left out.

    Raises
    ------
    ValueError
        A missing column, τ outside (0, 1), trials < 1, an (episode, checkpoint) repeated within a table,
        a paired checkpoint whose ``state_id`` differs between the tables (names it), or no checkpoint in
        common.
    """
    if not 0.0 < float(tau) < 1.0:
        raise ValueError(f"tau must be in (0, 1), got {tau!r}")
    key = ["source_episode_id", "checkpoint_index"]
    for name, table in (("reference", reference), ("variant", variant)):
        missing = [c for c in PAIRED_INPUT_COLUMNS if c not in table.columns]
        if missing:
            raise ValueError(f"{name} curves table is missing column(s) {missing}")
        repeated = table.duplicated(key)
        if repeated.any():
            first = table.loc[repeated].iloc[0]
            raise ValueError(f"{name} curves table has source_episode_id {first['source_episode_id']!r} "
                             f"checkpoint_index {int(first['checkpoint_index'])} more than once (one campaign each)")
        empty = table["trials"] < 1
        if empty.any():
            raise ValueError(f"{name} curves table has trials < 1 at source_episode_id "
                             f"{table.loc[empty, 'source_episode_id'].iloc[0]!r}")
    pairs = reference[list(PAIRED_INPUT_COLUMNS)].merge(variant[list(PAIRED_INPUT_COLUMNS)], on=key,
                                                         suffixes=("_reference", "_variant"))
    if pairs.empty:
        raise ValueError("reference and variant curves have no (source_episode_id, checkpoint_index) in common")
    other_state = pairs["state_id_reference"] != pairs["state_id_variant"]
    if other_state.any():
        first = pairs.loc[other_state].iloc[0]
        raise ValueError(f"source_episode_id {first['source_episode_id']!r} checkpoint_index "
                         f"{int(first['checkpoint_index'])}: state_id {first['state_id_reference']!r} in reference, "
                         f"{first['state_id_variant']!r} in variant — not the same snapshot")
    p_reference = pairs["successes_reference"] / pairs["trials_reference"]
    p_variant = pairs["successes_variant"] / pairs["trials_variant"]
    below_reference, below_variant = p_reference < tau, p_variant < tau
    flags = pd.DataFrame({
        "source_episode_id": pairs["source_episode_id"], "checkpoints": 1,
        "below_reference": below_reference, "below_variant": below_variant,
        "lifted": below_reference & ~below_variant, "lowered": ~below_reference & below_variant,
        "mean_p_hat_reference": p_reference, "mean_p_hat_variant": p_variant,
    })
    counts = ["checkpoints", "below_reference", "below_variant", "lifted", "lowered"]
    out = flags.groupby("source_episode_id", sort=True).agg(
        **{c: (c, "sum") for c in counts}, mean_p_hat_reference=("mean_p_hat_reference", "mean"),
        mean_p_hat_variant=("mean_p_hat_variant", "mean")).reset_index()
    out[counts] = out[counts].astype(np.int64)
    return out


def variance_explained_by_step(curves: pd.DataFrame) -> float:
    """Share of the variance of checkpoint p̂ explained by the checkpoint step alone (η²).

    With the checkpoints of every curve grouped by ``checkpoint_step`` (checkpoints weighted equally),
    η² = 1 − SS_within / SS_total, where SS_within sums squared deviations of p̂ from its step's mean
    and SS_total from the overall mean — the R² of a one-way ANOVA of p̂ on the step as a factor. Near 1
    when every curve follows the same schedule in time (e.g. a remaining-budget clock), near 0 when the
    state, not the time, sets p̂.

    Parameters
    ----------
    curves : DataFrame
        A curves table (:func:`curve_table`) with ``checkpoint_step``, ``successes`` and ``trials``
        (trials ≥ 1), one row per checkpoint.

    Returns
    -------
    float
        η² in [0, 1]; NaN when p̂ does not vary (SS_total = 0).

    Raises
    ------
    ValueError
        A missing column, an empty table or trials < 1.
    """
    missing = [c for c in ("checkpoint_step", "successes", "trials") if c not in curves.columns]
    if missing:
        raise ValueError(f"curves table is missing column(s) {missing}")
    if curves.empty:
        raise ValueError("curves table has no checkpoints")
    trials = curves["trials"].to_numpy()
    if np.any(trials < 1):
        raise ValueError("curves table has trials < 1")
    p_hat = curves["successes"].to_numpy(dtype=float) / trials
    step_mean = pd.Series(p_hat).groupby(curves["checkpoint_step"].to_numpy()).transform("mean").to_numpy()
    total = float(np.sum((p_hat - p_hat.mean()) ** 2))
    if total == 0.0:
        return float("nan")
    return float(1.0 - np.sum((p_hat - step_mean) ** 2) / total)


def checkpoint_spread(curves: pd.DataFrame, tau: float = TAU) -> dict:
    """Checkpoint-level spread of a campaign: how many states are neither certain failures nor successes.

    Parameters
    ----------
    curves : DataFrame
        A curves table (:func:`curve_table`) with ``checkpoint_step``, ``successes`` and ``trials``
        (trials ≥ 1), one row per checkpoint.
    tau : float
        Threshold in (0, 1) for ``at_or_above_count`` (on p̂, as for crossings and islands).

    Returns
    -------
    dict
        ``checkpoints``; ``trials`` (summed); ``mean_p_hat`` (checkpoints weighted equally);
        ``interior_count`` and ``interior_pct`` (checkpoints with 0 < p̂ < 1: continuations of one
        state that differ in outcome); ``at_or_above_count`` and ``at_or_above_pct`` (p̂ ≥ τ);
        ``step_variance_explained`` (:func:`variance_explained_by_step`).  Percentages are of
        ``checkpoints``; no interval is attached (checkpoints of one episode are not independent).

    Raises
    ------
    ValueError
        τ outside (0, 1), or as :func:`variance_explained_by_step`.
    """
    if not 0.0 < float(tau) < 1.0:
        raise ValueError(f"tau must be in (0, 1), got {tau!r}")
    eta_squared = variance_explained_by_step(curves)
    p_hat = curves["successes"].to_numpy(dtype=float) / curves["trials"].to_numpy()
    n = int(p_hat.size)
    interior = int(np.count_nonzero((p_hat > 0) & (p_hat < 1)))
    above = int(np.count_nonzero(p_hat >= tau))
    return {
        "checkpoints": n,
        "trials": int(curves["trials"].sum()),
        "mean_p_hat": float(p_hat.mean()),
        "interior_count": interior,
        "interior_pct": 100.0 * interior / n,
        "at_or_above_count": above,
        "at_or_above_pct": 100.0 * above / n,
        "step_variance_explained": eta_squared,
    }


@dataclass(frozen=True)
class ClockStudy:
    """The same failed episodes branched under two continuation clocks, and the structure of each.

    Attributes
    ----------
    episode_ids : list
        The failed source episodes present in both campaigns, sorted.
    branches : dict of str to DataFrame
        Per clock name, the branch-outcome rows of those episodes (one row per trial).
    curves : dict of str to DataFrame
        Per clock name, their curves table (:func:`curve_table`).
    summary : DataFrame
        One row per clock (index ``clock``, in the order of the names): the :func:`structure_summary`
        columns at τ (``n_episodes, frontier_count, none_count, non_monotone_count, island_count,
        mean_crossings, frontier_position_median, frontier_position_p5, frontier_position_p95`` …), then
        ``checkpoints``, ``mean_p_hat`` (checkpoints weighted equally), ``at_or_above_pct`` (checkpoints
        with p̂ ≥ τ, %), ``interior_pct`` (0 < p̂ < 1, %), ``trials`` and ``trial_success_pct`` (trials
        pooled, %). Checkpoint and trial shares carry no interval: checkpoints of one episode, and trials
        of one state, are not independent.
    """

    episode_ids: list
    branches: dict
    curves: dict
    summary: pd.DataFrame


def clock_study(
    reference: pd.DataFrame,
    variant: pd.DataFrame,
    episode_ids,
    episode_lengths: Mapping | pd.Series | pd.DataFrame | None = None,
    tau: float = TAU,
    names: tuple[str, str] = ("reference", "variant"),
) -> ClockStudy:
    """Curve structure of the same failed episodes under two clocks (e.g. remaining budget vs fixed 240 steps).

    The variant campaign (typically run on a subset of the reference's episodes) fixes the episodes: those
    of ``episode_ids`` that it holds and the reference holds too; both campaigns are then cut to them.

    Parameters
    ----------
    reference, variant : DataFrame
        Branch-outcome tables (docs/method.md §3; :func:`curve_table` validates them), one campaign
        each, branched from the same snapshots.
    episode_ids : iterable
        The failed source episodes to study (``source_episode_id`` values).
    episode_lengths : optional
        As in :func:`summarize_curves`, for the normalized frontier position (t_f / episode length).
    tau : float
        Threshold in (0, 1) on p̂ and on the Wilson bounds.
    names : tuple of two str
        The clocks' names, keys of the result's dicts and index of its summary.

    Returns
    -------
    ClockStudy

    Raises
    ------
    ValueError
        τ outside (0, 1), two equal names, a table without ``source_episode_id`` or ``success``, or no
        episode of ``episode_ids`` in both tables.
    """
    if not 0.0 < float(tau) < 1.0:
        raise ValueError(f"tau must be in (0, 1), got {tau!r}")
    if len(names) != 2 or names[0] == names[1]:
        raise ValueError(f"names must be two different clock names, got {names!r}")
    for name, table in zip(names, (reference, variant)):
        missing = [c for c in ("source_episode_id", "success") if c not in table.columns]
        if missing:
            raise ValueError(f"{name} branch table is missing column(s) {missing}")
    ids = set(episode_ids)
    shared = sorted(set(variant["source_episode_id"]) & ids & set(reference["source_episode_id"]))
    if not shared:
        raise ValueError(f"no episode of episode_ids is in both the {names[0]} and the {names[1]} branch table")
    branches = {name: table[table["source_episode_id"].isin(shared)] for name, table in zip(names, (reference, variant))}
    curves = {name: curve_table(table, tau=tau) for name, table in branches.items()}
    rows = []
    for name, c in curves.items():
        s = structure_summary(c, taus=(tau,), episode_lengths=episode_lengths).iloc[0].drop("tau")
        p_hat = c["p_hat"]
        rows.append({"clock": name, **s.to_dict(),
                     "checkpoints": len(c),
                     "mean_p_hat": float(p_hat.mean()),
                     "at_or_above_pct": float(100 * (p_hat >= tau).mean()),
                     "interior_pct": float(100 * ((p_hat > 0) & (p_hat < 1)).mean()),
                     "trials": len(branches[name]),
                     "trial_success_pct": float(100 * branches[name]["success"].mean())})
    summary = pd.DataFrame(rows).set_index("clock")
    counts = ["n_episodes", "frontier_count", "all_below_count", "none_count", "non_monotone_count", "island_count",
              "checkpoints", "trials"]
    summary[counts] = summary[counts].astype(np.int64)
    return ClockStudy(episode_ids=shared, branches=branches, curves=curves, summary=summary)
