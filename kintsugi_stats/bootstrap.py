"""State-cluster and hierarchical (training seed x state) bootstrap of success rates.

Both bootstraps are fully vectorized: the table is first reduced to per-cluster (or per-cell)
success sums and attempt counts. The state bootstrap draws an index matrix (resamples x states)
and sums gathered rows; the hierarchical bootstrap turns index draws into count matrices so a
resampled rate is a matrix product. Neither loops over resamples in Python (only over blocks of
2 000 resamples, to bound memory).

Every interval names its *unit* (the column whose values are resampled: states, source episodes, ...)
and its *estimand*:

* ``"rao_blackwell"`` — the equal-weight state mean of each state's Rao–Blackwellised first-stage rate,
  ``E[k₁/n₁ | where the ladder stopped, total successes]`` (:mod:`kintsugi_stats.rao_blackwell`, derivation
  there). **Default of** :func:`state_bootstrap_ci` **on a ladder table** — one whose ``ladder_stage``
  column is present, fully recorded and holds at least two stages. As unbiased as the first stage (its
  conditional expectation) and narrower, because it also uses the later trials; it needs the ladder's
  budgets (inferred from the recorded stages) and status rule (τ, default 0.2, Wilson). Measured in
  ``data/coverage.parquet`` (``ladder_estimand_coverage``).
* ``"first_stage"`` — the equal-weight state mean of each state's first ``first_trials`` trials (in
  ``trial_col`` order). Unbiased under the ladder: the first stage is run for every state whatever its
  data, whereas a state's later trials depend on its early outcomes, so its stopped p̂ is biased (states
  that look good early stop early and keep a high p̂, while unresolved states near τ get more trials).
  Measured in ``data/coverage.parquet`` beside the Rao–Blackwellised estimate, the state mean of all
  trials and the pooled rate.
* ``"state_mean"`` — the equal-weight mean over states of each state's success rate on all its trials.
  Default on every table that is not a ladder. When such a table's states have different numbers of
  trials it warns (:class:`UnequalTrialsWarning`) and says why it did not switch: without recorded stages
  the counts are not known to come from an adaptive rule.
* ``"pooled"`` — all successes / all attempts (attempt-weighted). Equal to ``"state_mean"`` when every
  state has the same number of attempts; under the ladder it over-weights the states that got more trials.

Resample the highest independent unit: attempts of a state share the state, checkpoints of a source
episode share the episode, so e.g. ``cluster="source_episode_id", state="state_id"`` keeps whole episodes
together and still averages per state.

Shared input checks live in :mod:`kintsugi_stats.validation`.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from scipy.special import ndtr, ndtri

from kintsugi_stats.protocol import TAU
from kintsugi_stats.rao_blackwell import LadderDesign, infer_ladder_budgets, ladder_paths
from kintsugi_stats.resampling import Resampling, resolve_resampling
from kintsugi_stats.validation import (
    DEFAULT_RESAMPLES,
    STATE_COLUMNS,
    binary_outcome,
    check_choice,
    check_positive_int,
    check_resamples,
    require_columns,
    require_no_missing,
    resolve_rng,
    resolve_state_column,
)

__all__ = [
    "BootstrapResult",
    "DroppedDrawsWarning",
    "UnequalTrialsWarning",
    "ESTIMANDS",
    "check_percentile_resamples",
    "default_estimand",
    "require_unique_attempts",
    "state_bootstrap_ci",
    "hierarchical_bootstrap",
    "resolve_rng",
]

#: Estimands of :func:`state_bootstrap_ci`.
ESTIMANDS = ("state_mean", "pooled", "first_stage", "rao_blackwell")

#: Columns that, where present, tell apart attempts of one state besides its trial / attempt index
#: (the keys of the branch-outcome and eval-outcome schemas, and the eval tables' training budget).
ATTEMPT_IDENTITY_COLUMNS = ("campaign_id", "expert_id", "protocol", "track", "variant", "matching", "budget",
                            "training_seed")
#: Columns numbering the attempts of one state (branch outcomes, eval outcomes).
ATTEMPT_INDEX_COLUMNS = ("trial_index", "attempt_index")


class DroppedDrawsWarning(UserWarning):
    """Some bootstrap resamples (or a resample's seeds) had no attempts and were left out of the interval."""


class UnequalTrialsWarning(UserWarning):
    """States got different numbers of trials, but the table records no ladder: the estimand did not switch."""


def check_percentile_resamples(n_resamples, confidence: float, name: str = "n_resamples") -> int:
    """Resamples enough for a percentile interval: at least one draw beyond each bound.

    A two-sided level ``confidence`` puts ``(1 − confidence) / 2`` of the draws in each tail, so fewer than
    ``ceil(2 / (1 − confidence))`` resamples (40 at 95 %) leave a tail empty: the bounds are then just the
    extreme draws, and with 1 or 2 resamples they need not even contain the estimate.
    """
    n_resamples = check_resamples(n_resamples)
    needed = int(np.ceil(2.0 / (1.0 - confidence) - 1e-9))
    if n_resamples < needed:
        raise ValueError(
            f"{name}={n_resamples} is too few for a {100 * confidence:g} % percentile interval: it needs at least "
            f"{needed} resamples (one draw beyond each bound); the package default is {DEFAULT_RESAMPLES}"
        )
    return n_resamples


def require_unique_attempts(
    table: pd.DataFrame, state: str, group_columns: Sequence[str] = (), table_name: str = "table"
) -> None:
    """Raise ``ValueError`` when an attempt appears twice (it would be counted twice).

    An attempt is named by ``group_columns``, the :data:`ATTEMPT_IDENTITY_COLUMNS` present, ``state`` and the
    :data:`ATTEMPT_INDEX_COLUMNS` present. Without an attempt-index column attempts cannot be told apart
    and nothing is checked.
    """
    index = [c for c in ATTEMPT_INDEX_COLUMNS if c in table.columns]
    if not index or len(table) == 0:
        return
    identity = [c for c in ATTEMPT_IDENTITY_COLUMNS if c in table.columns]
    key = list(dict.fromkeys([*group_columns, *identity, state, *index]))
    repeated = table.duplicated(key, keep=False)
    if repeated.any():
        first = table.loc[repeated, key].iloc[0].tolist()
        raise ValueError(
            f"{table_name}: {int(repeated.sum())} rows repeat an attempt ({', '.join(key)}), e.g. {first}; each "
            "attempt must appear once (drop the duplicates, or select one table, e.g. one Table IV 'column')"
        )

#: Resample rows generated per block; bounds memory at about block x clusters x 8 bytes.
_BLOCK_ROWS = 2_000


@dataclass(frozen=True)
class BootstrapResult:
    """A bootstrap confidence interval of a success rate.

    Attributes
    ----------
    estimate : float
        Statistic on the original table (a probability in [0, 1]).
    lower, upper : float
        Two-sided confidence bounds (probability units).
    confidence : float
        Two-sided confidence level, e.g. 0.95.
    n_clusters : int
        Number of resampled units (states; for the hierarchical bootstrap, outer x inner
        units are given by ``n_outer`` and ``n_inner`` and ``n_clusters`` is ``n_inner``).
    n_resamples : int
        Number of bootstrap resamples.
    method : str
        ``"percentile"`` or ``"bca"``.
    seed : int or None
        Entropy of the :class:`numpy.random.SeedSequence` used; ``None`` when the caller passed
        a ready :class:`numpy.random.Generator` (its state is then the caller's to record).
    standard_error : float
        Standard deviation of the bootstrap distribution.
    n_outer : int or None
        Hierarchical bootstrap only: number of outer units (training seeds).
    estimand : str
        ``"first_stage"``, ``"state_mean"`` or ``"pooled"`` (see the module docstring) — the one used,
        also when :func:`state_bootstrap_ci` chose it by default; for the hierarchical bootstrap its
        ``statistic`` (``"seed_mean"`` or ``"pooled"``).
    unit : str
        What was resampled: the cluster column (e.g. ``"state_id"``, ``"source_episode_id"``), or
        ``"training_seed x start_id"`` for the hierarchical bootstrap.
    n_states : int or None
        Number of distinct states behind the estimate (``state_bootstrap_ci`` only).
    trials_vary : bool or None
        ``state_bootstrap_ci`` only: states of the input table had different numbers of attempts (pooled ≠
        state mean; with a trial-index column this makes ``"first_stage"`` the default).
    n_dropped_draws : int
        Resamples left out because their statistic was undefined (no attempts).
    first_trials : int or None
        ``"first_stage"`` and ``"rao_blackwell"``: the first-stage size the estimate is about (the first
        ``first_trials`` trials of each state).
    ladder : str or None
        ``"rao_blackwell"`` only: the ladder design conditioned on, e.g. ``"ladder 5/15/30, wilson at tau = 0.2"``.
    """

    estimate: float
    lower: float
    upper: float
    confidence: float
    n_clusters: int
    n_resamples: int
    method: str
    seed: int | None
    standard_error: float
    n_outer: int | None = None
    estimand: str = "pooled"
    unit: str = ""
    n_states: int | None = None
    trials_vary: bool | None = None
    n_dropped_draws: int = 0
    first_trials: int | None = None
    ladder: str | None = None

    @property
    def estimand_label(self) -> str:
        """The estimand with its first-stage size, e.g. ``"first_stage (first 5 trials of every state)"``."""
        if self.estimand == "first_stage" and self.first_trials is not None:
            return f"first_stage (first {self.first_trials} trials of every state)"
        if self.estimand == "rao_blackwell" and self.first_trials is not None:
            return (f"rao_blackwell (first {self.first_trials} trials' rate given where the ladder stopped; "
                    f"{self.ladder})")
        return self.estimand

    @property
    def label(self) -> str:
        """Short description for tables, e.g. ``"95 % percentile bootstrap over state_id, state_mean"``."""
        return (
            f"{100 * self.confidence:g} % {self.method} bootstrap over {self.unit or 'clusters'}, "
            f"{self.estimand_label}"
        )


# --------------------------------------------------------------------------- shared helpers


def resample_counts(rng: np.random.Generator, n_units: int, n_resamples: int) -> np.ndarray:
    """Bootstrap resampling counts, shape ``(n_resamples, n_units)``, float.

    Row ``r`` says how often each unit appears in resample ``r`` (each row sums to ``n_units``):
    ``n_units`` indices are drawn with replacement and counted, so a resampled sum is a matrix
    product ``counts @ values``.
    """
    blocks = []
    for start in range(0, n_resamples, _BLOCK_ROWS):
        rows = min(_BLOCK_ROWS, n_resamples - start)
        draws = rng.integers(0, n_units, size=(rows, n_units))
        flat = (np.arange(rows)[:, None] * n_units + draws).ravel()
        blocks.append(np.bincount(flat, minlength=rows * n_units).reshape(rows, n_units))
    return np.concatenate(blocks, axis=0).astype(float)


def cluster_sums(
    table: pd.DataFrame, cluster: str, outcome: str, table_name: str = "table"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-cluster success sums and attempt counts.

    Returns
    -------
    labels : ndarray, shape (k,)
        Sorted cluster labels.
    successes, attempts : ndarray of float, shape (k,)
    """
    require_columns(table, [cluster, outcome], table_name)
    if len(table) == 0:
        raise ValueError(f"{table_name} is empty; nothing to bootstrap")
    require_no_missing(table, [cluster], table_name)
    y = binary_outcome(table, outcome, table_name)
    codes, labels = pd.factorize(table[cluster], sort=True)
    successes = np.bincount(codes, weights=y, minlength=len(labels))
    attempts = np.bincount(codes, minlength=len(labels)).astype(float)
    return np.asarray(labels), successes, attempts


@dataclass(frozen=True)
class ClusterTerms:
    """Numerator and denominator of a ratio estimand, summed per resampling unit.

    The estimate over a resample is ``(w @ numerator) / (w @ denominator)`` for resampling counts ``w``.
    ``"pooled"``: numerator = successes, denominator = attempts. ``"state_mean"``: numerator = sum of the
    unit's per-state rates, denominator = its number of states.
    """

    labels: np.ndarray
    numerator: np.ndarray
    denominator: np.ndarray
    n_states: int
    trials_vary: bool


def cluster_terms(
    table: pd.DataFrame, cluster: str, state: str, outcome: str, estimand: str, table_name: str = "table",
    state_rates: pd.Series | None = None,
) -> ClusterTerms:
    """Per-cluster terms of ``estimand`` (``"state_mean"`` or ``"pooled"``); states must nest in clusters.

    ``state_rates`` (indexed by state) replaces each state's rate in ``"state_mean"`` (e.g. its
    Rao–Blackwellised first-stage rate).

    Raises
    ------
    ValueError
        A state appears under two clusters (the resampled unit would split it), missing ids or outcomes.
    """
    check_choice(estimand, ("state_mean", "pooled"), "estimand")
    require_columns(table, [cluster, state, outcome], table_name)
    if len(table) == 0:
        raise ValueError(f"{table_name} is empty; nothing to bootstrap")
    require_no_missing(table, [cluster, state], table_name)
    y = binary_outcome(table, outcome, table_name)
    frame = pd.DataFrame({"cluster": table[cluster].to_numpy(), "state": table[state].to_numpy(), "y": y})
    per_state = frame.groupby("state", sort=True).agg(
        cluster=("cluster", "first"), n_clusters=("cluster", "nunique"), successes=("y", "sum"), attempts=("y", "size")
    )
    split = per_state.index[per_state["n_clusters"] > 1]
    if len(split):
        raise ValueError(
            f"{table_name}: states {list(split[:5])} appear under several {cluster!r} values; a state's attempts "
            f"must stay in one resampled unit"
        )
    per_state["rate"] = per_state["successes"] / per_state["attempts"]
    if state_rates is not None:
        per_state["rate"] = state_rates.reindex(per_state.index).to_numpy(dtype=float)
    per_state["one"] = 1.0
    numerator, denominator = ("rate", "one") if estimand == "state_mean" else ("successes", "attempts")
    grouped = per_state.groupby("cluster", sort=True)[[numerator, denominator]].sum()
    return ClusterTerms(
        labels=grouped.index.to_numpy(),
        numerator=grouped[numerator].to_numpy(dtype=float),
        denominator=grouped[denominator].to_numpy(dtype=float),
        n_states=int(len(per_state)),
        trials_vary=bool(per_state["attempts"].nunique() > 1),
    )


def cell_sums(
    table: pd.DataFrame,
    outer: str,
    inner: str,
    outcome: str,
    inner_labels: Sequence | None = None,
    table_name: str = "table",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Success sums and attempt counts per (outer, inner) cell.

    Parameters
    ----------
    inner_labels : sequence, optional
        Fix the inner (state) axis, e.g. to share it between two arms; rows whose inner label is
        not listed raise ``ValueError``.

    Returns
    -------
    outer_labels : ndarray, shape (s,)
    inner_labels : ndarray, shape (k,)
    successes, attempts : ndarray of float, shape (s, k)
    """
    require_columns(table, [outer, inner, outcome], table_name)
    if len(table) == 0:
        raise ValueError(f"{table_name} is empty; nothing to bootstrap")
    for column in (outer, inner):
        if table[column].isna().any():
            rows = list(table.index[table[column].isna()][:5])
            raise ValueError(f"{table_name} column {column!r} has missing ids at rows {rows}")
    y = binary_outcome(table, outcome, table_name)
    outer_codes, outer_labels = pd.factorize(table[outer], sort=True)
    if inner_labels is None:
        inner_codes, inner_index = pd.factorize(table[inner], sort=True)
    else:
        inner_index = pd.Index(inner_labels)
        inner_codes = inner_index.get_indexer(table[inner])
        if (inner_codes < 0).any():
            unknown = list(pd.unique(table[inner][inner_codes < 0])[:5])
            raise ValueError(f"{table_name} column {inner!r} has ids {unknown} outside the shared set")
    n_outer, n_inner = len(outer_labels), len(inner_index)
    flat = outer_codes * n_inner + inner_codes
    successes = np.bincount(flat, weights=y, minlength=n_outer * n_inner).reshape(n_outer, n_inner)
    attempts = np.bincount(flat, minlength=n_outer * n_inner).astype(float).reshape(n_outer, n_inner)
    return np.asarray(outer_labels), np.asarray(inner_index), successes, attempts


@dataclass(frozen=True)
class WeightedRates:
    """Resampled rates and how many outer units each resample had to leave out.

    Attributes
    ----------
    rates : ndarray, shape (r,)
        The statistic per resample; NaN where no outer unit had attempts.
    dropped_outer : ndarray of int, shape (r,)
        ``"seed_mean"``: drawn outer units (counted with multiplicity) without any attempt on the drawn
        inner units, left out of that resample's mean. Always 0 for ``"pooled"``.
    """

    rates: np.ndarray
    dropped_outer: np.ndarray


def weighted_rates(
    successes: np.ndarray,
    attempts: np.ndarray,
    outer_weights: np.ndarray,
    inner_weights: np.ndarray,
    statistic: Literal["seed_mean", "pooled"],
) -> WeightedRates:
    """Success-rate statistic for each pair of weight rows.

    Parameters
    ----------
    successes, attempts : ndarray, shape (s, k)
        Cell sums (outer x inner).
    outer_weights : ndarray, shape (r, s)
    inner_weights : ndarray, shape (r, k)
    statistic : {"seed_mean", "pooled"}
        ``"seed_mean"``: weighted mean over outer units of each unit's success rate on the
        weighted inner units (every trained policy counts equally). ``"pooled"``: all attempts
        pooled, ``sum w v x / sum w v n``.

    Returns
    -------
    WeightedRates
        Callers report ``dropped_outer`` (nothing is dropped silently).
    """
    check_choice(statistic, ("seed_mean", "pooled"), "statistic")
    with np.errstate(invalid="ignore", divide="ignore"):
        if statistic == "pooled":
            numerator = ((outer_weights @ successes) * inner_weights).sum(axis=1)
            denominator = ((outer_weights @ attempts) * inner_weights).sum(axis=1)
            return WeightedRates(numerator / denominator, np.zeros(numerator.shape[0], dtype=int))
        per_outer = (inner_weights @ successes.T) / (inner_weights @ attempts.T)  # (r, s)
        present = np.isfinite(per_outer)
        weights = np.where(present, outer_weights, 0.0)
        rates = (np.where(present, per_outer, 0.0) * weights).sum(axis=1) / weights.sum(axis=1)
        dropped = np.rint(np.where(present, 0.0, outer_weights).sum(axis=1)).astype(int)
        return WeightedRates(rates, dropped)


def percentile_bounds(draws: np.ndarray, confidence: float) -> tuple[float, float]:
    """Equal-tailed percentile interval of the finite bootstrap draws (callers report the dropped ones)."""
    finite = draws[np.isfinite(draws)]
    if finite.size == 0:
        return float("nan"), float("nan")
    alpha = 1.0 - confidence
    lower, upper = np.quantile(finite, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lower), float(upper)


def warn_dropped(n_dropped_draws: int, n_resamples: int, what: str, stacklevel: int = 3) -> None:
    """Issue a :class:`DroppedDrawsWarning` when ``n_dropped_draws`` resamples were left out."""
    if n_dropped_draws > 0:
        warnings.warn(
            f"{what}: {n_dropped_draws} of {n_resamples} resamples had no attempts and were left out of the "
            "interval",
            DroppedDrawsWarning,
            stacklevel=stacklevel,
        )


def _bca_bounds(
    draws: np.ndarray, estimate: float, jackknife: np.ndarray, confidence: float
) -> tuple[float, float]:
    """Bias-corrected and accelerated bounds (Efron 1987), as in ``scipy.stats.bootstrap``."""
    alpha = 1.0 - confidence
    # Percentile of the estimate among the draws, ties counted half (scipy's convention).
    score = ((draws < estimate).sum() + (draws <= estimate).sum()) / (2.0 * draws.size)
    z0 = ndtri(score)
    centred = jackknife.mean() - jackknife
    denominator = 6.0 * (centred**2).sum() ** 1.5
    acceleration = (centred**3).sum() / denominator if denominator > 0 else 0.0
    z_levels = ndtri(np.array([alpha / 2.0, 1.0 - alpha / 2.0]))
    adjusted = ndtr(z0 + (z0 + z_levels) / (1.0 - acceleration * (z0 + z_levels)))
    if not np.all(np.isfinite(adjusted)):
        return float("nan"), float("nan")
    lower, upper = np.quantile(draws, adjusted)
    return float(lower), float(upper)


# --------------------------------------------------------------------------- public API


def _state_column_for(table: pd.DataFrame, cluster: str, state: str | None) -> str:
    if state is not None:
        require_columns(table, [state], "table")
        return state
    if cluster in STATE_COLUMNS:
        return cluster
    return resolve_state_column(table, None)


def _trials_per_state(table: pd.DataFrame, state: str) -> pd.Series:
    require_no_missing(table, [state], "table")
    return table.groupby(state, sort=True).size()


def is_ladder_table(table: pd.DataFrame, trial_col: str = "trial_index", stage_col: str = "ladder_stage") -> bool:
    """The table records an adaptive ladder: ``trial_col`` and ``stage_col`` present, every stage recorded,
    and at least two distinct stages."""
    return bool(
        len(table) and trial_col in table.columns and stage_col in table.columns
        and table[stage_col].notna().all() and table[stage_col].nunique() > 1
    )


def default_estimand(
    table: pd.DataFrame, state: str, trial_col: str = "trial_index", stage_col: str = "ladder_stage"
) -> str:
    """The estimand :func:`state_bootstrap_ci` uses when none is given.

    ``"rao_blackwell"`` on a ladder table (:func:`is_ladder_table`: its stages are recorded), under which the
    stopped rates are biased; otherwise ``"state_mean"`` — also when trial counts differ for another reason
    (``state_bootstrap_ci`` then warns with :class:`UnequalTrialsWarning`).
    """
    return "rao_blackwell" if is_ladder_table(table, trial_col, stage_col) else "state_mean"


def _unequal_trials_reason(table: pd.DataFrame, counts: pd.Series, trial_col: str, stage_col: str) -> str:
    if stage_col not in table.columns:
        why = f"the table has no {stage_col!r} column"
    elif table[stage_col].isna().any():
        why = f"its {stage_col!r} column has missing values"
    elif trial_col not in table.columns:
        why = f"the table has no {trial_col!r} column to order the trials"
    else:
        why = f"its {stage_col!r} column records a single stage"
    return (
        f"states have different numbers of trials ({int(counts.min())} to {int(counts.max())}), but {why}, so the "
        "table is not known to be an adaptive ladder; using estimand='state_mean' (each state's rate on all its "
        "trials, states weighted equally). If the counts come from a ladder, pass estimand='rao_blackwell' with "
        "its budgets and tau, or estimand='first_stage'"
    )


def _first_stage_rows(
    table: pd.DataFrame, state: str, trial_col: str, first_trials: int | None
) -> tuple[pd.DataFrame, int]:
    """The first ``first_trials`` rows of every state in ``trial_col`` order, and ``first_trials``.

    ``first_trials=None`` takes the smallest number of trials any state got: under a ladder whose first
    budget some state stopped at, that is the first budget. Every state must have ``first_trials`` trials.
    """
    require_columns(table, [state, trial_col], "table")
    require_no_missing(table, [state, trial_col], "table")
    counts = _trials_per_state(table, state)
    if first_trials is None:
        if counts.empty:
            raise ValueError("table is empty; nothing to bootstrap")
        first_trials = int(counts.min())
    first_trials = check_positive_int(first_trials, "first_trials")
    short = counts.index[counts < first_trials]
    if len(short):
        raise ValueError(
            f"estimand='first_stage' needs {first_trials} trials of every state; states {list(short[:5])} have "
            f"{counts[short][:5].tolist()}"
        )
    rank = table.groupby(state, sort=False)[trial_col].rank(method="first")
    return table[rank.to_numpy() <= first_trials], first_trials


def state_bootstrap_ci(
    table: pd.DataFrame,
    cluster: str | None = None,
    outcome: str = "success",
    resampling: Resampling | None = None,
    estimand: Literal["first_stage", "state_mean", "pooled"] | None = None,
    state: str | None = None,
    first_trials: int | None = None,
    trial_col: str = "trial_index",
    stage_col: str = "ladder_stage",
    budgets: Sequence[int] | None = None,
    tau: float = TAU,
    status_method: str = "wilson",
) -> BootstrapResult:
    """Cluster bootstrap CI of a success rate, keeping all attempts of a resampled unit together.

    Each resample draws ``k`` units of ``cluster`` with replacement (``k`` = number of distinct units)
    and recomputes the estimand from every attempt of the drawn units.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per attempt (e.g. branch outcomes or eval outcomes).
    cluster : str, optional
        Column of the resampled (independent) unit. Default: the state column — ``state_id`` in branch
        outcomes, ``start_id`` in eval outcomes (:func:`kintsugi_stats.validation.resolve_state_column`).
        Pass ``"source_episode_id"`` when checkpoints of one source episode are not independent.
    outcome : str
        Bool or 0/1 column.
    resampling : Resampling, optional
        Bootstrap settings (default ``Resampling()``): ``n_resamples`` — at least ``ceil(2 / (1 − confidence))``
        (40 at 95 %, :func:`check_percentile_resamples`); ``confidence`` — the two-sided level; ``rng`` — the
        seed, recorded in the result; ``method`` — ``"percentile"``, or ``"bca"`` with a leave-one-unit-out
        jackknife acceleration.
    estimand : {"rao_blackwell", "first_stage", "state_mean", "pooled"}, optional
        The state mean of each state's Rao–Blackwellised first-stage rate, of its first ``first_trials``
        trials' rate, of its rate on all trials, or successes / attempts (module docstring). Default
        (:func:`default_estimand`): ``"rao_blackwell"`` on a ladder table (``stage_col`` present, recorded,
        at least two stages) — under an adaptive ladder the stopped rates are biased (measured in
        ``data/coverage.parquet``) — else ``"state_mean"``, with an :class:`UnequalTrialsWarning` when the
        states' trial counts differ. The result's ``estimand`` says which was used.
    state : str, optional
        Column naming the states averaged by ``"state_mean"``; default ``cluster`` when it is a state
        column, else the table's state column. States must nest in clusters.
    first_trials : int, optional
        ``"first_stage"`` only: trials per state run unconditionally (the ladder's first budget, e.g. 5).
        Default: the smallest number of trials any state got (the first budget when some state stopped
        there); recorded in the result.
    trial_col : str
        Column ordering a state's trials (branch outcomes: ``trial_index``); needed by ``"first_stage"`` and
        ``"rao_blackwell"``.
    stage_col : str
        Column of the ladder stage of each trial (branch outcomes: ``ladder_stage``); when present and
        recorded the table is a ladder (default estimand ``"rao_blackwell"``, budgets inferred from it).
    budgets : sequence of int, optional
        ``"rao_blackwell"`` only: the ladder's cumulative budgets (e.g. ``(5, 15, 30)``); default inferred
        from ``stage_col`` (:func:`kintsugi_stats.rao_blackwell.infer_ladder_budgets`).
    tau, status_method : float, str
        ``"rao_blackwell"`` only: the threshold and status interval (``"wilson"`` or ``"beta_binomial"``) the
        ladder decided with (the campaign's ``tau``; default 0.2 and Wilson, the defaults of
        :func:`kintsugi_stats.ladder.plan_next_stage`). A state that stopped early while unresolved under
        them raises ``ValueError``.

    Returns
    -------
    BootstrapResult
        With ``unit`` = ``cluster``, ``estimand`` (the one used) and, for ``"first_stage"`` and
        ``"rao_blackwell"``, ``first_trials`` (and ``ladder``) set.

    Warns
    -----
    UnequalTrialsWarning
        Default estimand on a table that is not a ladder whose states have different numbers of trials.

    Raises
    ------
    ValueError
        Unknown estimand, ``first_trials`` with another estimand, a state with fewer than ``first_trials``
        trials, a ladder table whose stages or stops do not fit the ladder, an attempt that appears twice,
        too few resamples, states split across clusters, missing ids or non-binary outcomes.
    """
    resampling = resolve_resampling(resampling)
    confidence, method = resampling.confidence, resampling.method
    n_resamples = check_percentile_resamples(resampling.n_resamples, confidence, "resampling.n_resamples")
    if estimand is not None:
        check_choice(estimand, ESTIMANDS, "estimand")
    generator, seed = resampling.generator_and_seed()
    cluster = resolve_state_column(table, cluster)
    state = _state_column_for(table, cluster, state)
    if len(table) == 0:
        raise ValueError("table is empty; nothing to bootstrap")
    require_unique_attempts(table, state)
    chosen = "given" if estimand is not None else "default"
    counts = _trials_per_state(table, state)
    trials_vary = bool(counts.nunique() > 1)  # of the input, before any cut
    if estimand is None:
        estimand = default_estimand(table, state, trial_col, stage_col)
        if estimand == "state_mean" and trials_vary:
            warnings.warn(_unequal_trials_reason(table, counts, trial_col, stage_col), UnequalTrialsWarning,
                          stacklevel=2)
    state_rates, ladder_label = None, None
    if estimand == "first_stage":
        table, first_trials = _first_stage_rows(table, state, trial_col, first_trials)
    elif first_trials is not None:
        why = "" if chosen == "given" else " (the default here, since the table records no ladder stages)"
        raise ValueError(f"first_trials applies to estimand='first_stage' only, got estimand={estimand!r}{why}")
    if estimand == "rao_blackwell":
        require_columns(table, [trial_col], "table")
        if budgets is None:
            if stage_col not in table.columns:
                raise ValueError(f"estimand='rao_blackwell' needs the ladder's budgets: pass budgets=, or give the "
                                 f"table its {stage_col!r} column")
            budgets = infer_ladder_budgets(table, state, trial_col, stage_col)
        design = LadderDesign(tuple(budgets), tau, status_method)
        paths = ladder_paths(table, design, state, trial_col, outcome)
        state_rates, ladder_label, first_trials = paths["estimate"], design.label, design.budgets[0]
    terms = cluster_terms(table, cluster, state, outcome, "pooled" if estimand == "pooled" else "state_mean",
                          state_rates=state_rates)
    numerator, denominator = terms.numerator, terms.denominator
    n_clusters = numerator.size
    estimate = numerator.sum() / denominator.sum()
    draws = np.empty(n_resamples)
    for start in range(0, n_resamples, _BLOCK_ROWS):  # blocks bound memory; each is vectorized
        rows = min(_BLOCK_ROWS, n_resamples - start)
        index = generator.integers(0, n_clusters, size=(rows, n_clusters))
        draws[start : start + rows] = numerator[index].sum(axis=1) / denominator[index].sum(axis=1)
    if method == "percentile":
        lower, upper = percentile_bounds(draws, confidence)
    else:
        if n_clusters < 2:
            raise ValueError(f"BCa needs at least two {cluster!r} units for the jackknife, got {n_clusters}")
        jackknife = (numerator.sum() - numerator) / (denominator.sum() - denominator)
        lower, upper = _bca_bounds(draws, estimate, jackknife, confidence)
    return BootstrapResult(
        estimate=float(estimate),
        lower=lower,
        upper=upper,
        confidence=confidence,
        n_clusters=int(n_clusters),
        n_resamples=n_resamples,
        method=method,
        seed=seed,
        standard_error=float(np.std(draws, ddof=1)) if n_resamples > 1 else float("nan"),
        estimand=estimand,
        unit=cluster,
        n_states=terms.n_states,
        trials_vary=trials_vary,
        first_trials=first_trials if estimand in ("first_stage", "rao_blackwell") else None,
        ladder=ladder_label,
    )


def hierarchical_bootstrap(
    table: pd.DataFrame,
    outer: str = "training_seed",
    inner: str | None = None,
    outcome: str = "success",
    statistic: Literal["seed_mean", "pooled"] = "seed_mean",
    resampling: Resampling | None = None,
) -> BootstrapResult:
    """Bootstrap for crossed designs: outer units (training seeds) x inner units (states).

    Outer and inner units are resampled independently with replacement (a two-way / "pigeonhole"
    bootstrap), so each resample reuses the drawn states for every drawn seed, which keeps the
    state pairing between seeds. All attempts of a (seed, state) cell stay together.

    Assumptions and limits: the percentile interval is a large-sample approximation in *both* factors.
    With 2–3 seeds it is too narrow (resampling s seeds shrinks their variance by (s − 1)/s and the
    percentile ignores the t-quantile), and resampling both factors counts the binomial noise twice; see
    ``data/coverage.parquet``. For comparisons with few seeds use
    :func:`kintsugi_stats.comparisons.paired_difference`, whose primary interval is a seed-level t.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per attempt.
    outer, inner : str
        Columns of the crossed factors; ``inner`` defaults to the table's state column.
    outcome : str
        Bool or 0/1 column.
    statistic : {"seed_mean", "pooled"}
        ``"seed_mean"`` (default) averages the per-seed success rates, so each trained policy
        weighs the same; ``"pooled"`` pools all attempts.
    resampling : Resampling, optional
        As in :func:`state_bootstrap_ci` (default ``Resampling()``); percentile intervals only.

    Returns
    -------
    BootstrapResult
        ``n_outer`` = number of seeds, ``n_clusters`` = number of states; percentile interval. Resamples
        with no attempts are left out with a :class:`DroppedDrawsWarning` and counted in
        ``n_dropped_draws``.

    Raises
    ------
    ValueError
        Fewer than two outer or two inner units (one seed: no seed variance to resample — the interval would
        be a state bootstrap mislabelled as hierarchical; one state: every resample is the same table), an
        attempt that appears twice, too few resamples, ``resampling.method="bca"``, missing ids or non-binary
        outcomes.
    """
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "hierarchical_bootstrap")
    confidence = resampling.confidence
    n_resamples = check_percentile_resamples(resampling.n_resamples, confidence, "resampling.n_resamples")
    check_choice(statistic, ("seed_mean", "pooled"), "statistic")
    generator, seed = resampling.generator_and_seed()
    inner = resolve_state_column(table, inner)
    _, _, successes, attempts = cell_sums(table, outer, inner, outcome)
    n_outer, n_inner = successes.shape
    for units, column, what in ((n_outer, outer, "outer"), (n_inner, inner, "inner")):
        if units < 2:
            raise ValueError(
                f"hierarchical_bootstrap needs at least 2 {what} units in column {column!r}, got {units}; with one "
                f"there is no variation between {column!r} values to resample"
                + (" (for one training seed use state_bootstrap_ci)" if what == "outer" else "")
            )
    require_unique_attempts(table, inner, (outer,))
    estimate = weighted_rates(
        successes, attempts, np.ones((1, n_outer)), np.ones((1, n_inner)), statistic
    ).rates[0]
    outer_weights = resample_counts(generator, n_outer, n_resamples)
    inner_weights = resample_counts(generator, n_inner, n_resamples)
    resampled = weighted_rates(successes, attempts, outer_weights, inner_weights, statistic)
    draws = resampled.rates
    n_dropped = int((~np.isfinite(draws)).sum())
    warn_dropped(n_dropped, n_resamples, "hierarchical_bootstrap")
    partial = int((resampled.dropped_outer > 0).sum())
    if partial:
        warnings.warn(
            f"hierarchical_bootstrap: in {partial} of {n_resamples} resamples some drawn {outer!r} units had "
            f"no attempts on the drawn {inner!r} units and were left out of that resample's mean",
            DroppedDrawsWarning,
            stacklevel=2,
        )
    lower, upper = percentile_bounds(draws, confidence)
    return BootstrapResult(
        estimate=float(estimate),
        lower=lower,
        upper=upper,
        confidence=confidence,
        n_clusters=int(n_inner),
        n_resamples=n_resamples,
        method="percentile",
        seed=seed,
        standard_error=float(np.nanstd(draws, ddof=1)) if n_resamples > 1 else float("nan"),
        n_outer=int(n_outer),
        estimand=statistic,
        unit=f"{outer} x {inner}",
        n_dropped_draws=n_dropped,
    )
