"""State-cluster and hierarchical (training seed x state) bootstrap of success rates.

Both bootstraps are fully vectorized: the table is first reduced to per-cluster (or per-cell)
success sums and attempt counts. The state bootstrap draws an index matrix (resamples x states)
and sums gathered rows; the hierarchical bootstrap turns index draws into count matrices so a
resampled rate is a matrix product. Neither loops over resamples in Python (only over blocks of
2 000 resamples, to bound memory).

The helpers :func:`resolve_rng`, :func:`require_columns` and :func:`binary_outcome` are shared by
the other analysis modules (agreement, comparisons, efficiency).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from scipy.special import ndtr, ndtri

__all__ = [
    "BootstrapResult",
    "state_bootstrap_ci",
    "hierarchical_bootstrap",
    "resolve_rng",
]

RngLike = int | np.random.SeedSequence | np.random.Generator | None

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


# --------------------------------------------------------------------------- shared helpers


def resolve_rng(rng: RngLike) -> tuple[np.random.Generator, int | None]:
    """Turn ``rng`` into a Generator and the seed to record.

    Parameters
    ----------
    rng : int, numpy.random.SeedSequence, numpy.random.Generator or None
        ``None`` draws fresh OS entropy, which is returned so the run can be repeated.

    Returns
    -------
    generator : numpy.random.Generator
    seed : int or None
        SeedSequence entropy, or ``None`` for a caller-supplied Generator.
    """
    if isinstance(rng, np.random.Generator):
        return rng, None
    if rng is None:
        seed_sequence = np.random.SeedSequence()
    elif isinstance(rng, np.random.SeedSequence):
        seed_sequence = rng
    elif isinstance(rng, (int, np.integer)) and not isinstance(rng, bool) and rng >= 0:
        seed_sequence = np.random.SeedSequence(int(rng))
    else:
        raise TypeError(
            f"rng must be a non-negative int, a numpy SeedSequence, a numpy Generator or None; got {rng!r}"
        )
    return np.random.default_rng(seed_sequence), int(seed_sequence.entropy)


def require_columns(table: pd.DataFrame, columns: Sequence[str], table_name: str = "table") -> None:
    """Raise ``KeyError`` naming every column of ``columns`` missing from ``table``."""
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"{table_name} must be a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise KeyError(
            f"{table_name} is missing column(s) {missing}; it has {list(table.columns)}"
        )


def binary_outcome(table: pd.DataFrame, column: str, table_name: str = "table") -> np.ndarray:
    """Return ``table[column]`` as a float array of 0/1, or raise naming bad rows.

    Accepts bool columns and numeric columns holding only 0 and 1. NaN/None, other values and
    strings raise ``ValueError`` listing up to five offending row labels.
    """
    require_columns(table, [column], table_name)
    values = table[column]
    if values.isna().any():
        rows = list(values.index[values.isna()][:5])
        raise ValueError(f"{table_name} column {column!r} has missing outcomes at rows {rows}")
    if pd.api.types.is_bool_dtype(values):
        return values.to_numpy(dtype=float)
    if not pd.api.types.is_numeric_dtype(values):
        raise ValueError(
            f"{table_name} column {column!r} must be bool or 0/1 numeric, got dtype {values.dtype}"
        )
    as_float = values.to_numpy(dtype=float)
    bad = ~np.isin(as_float, (0.0, 1.0))
    if bad.any():
        rows = list(values.index[bad][:5])
        raise ValueError(
            f"{table_name} column {column!r} must hold only 0/1; rows {rows} have "
            f"{list(as_float[bad][:5])}"
        )
    return as_float


def check_confidence(confidence: float) -> float:
    if not (isinstance(confidence, (int, float)) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must lie strictly between 0 and 1, got {confidence!r}")
    return float(confidence)


def check_resamples(n_resamples: int) -> int:
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) or n_resamples < 1:
        raise ValueError(f"n_resamples must be a positive integer, got {n_resamples!r}")
    return int(n_resamples)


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
    if table[cluster].isna().any():
        rows = list(table.index[table[cluster].isna()][:5])
        raise ValueError(f"{table_name} column {cluster!r} has missing cluster ids at rows {rows}")
    y = binary_outcome(table, outcome, table_name)
    codes, labels = pd.factorize(table[cluster], sort=True)
    successes = np.bincount(codes, weights=y, minlength=len(labels))
    attempts = np.bincount(codes, minlength=len(labels)).astype(float)
    return np.asarray(labels), successes, attempts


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


def weighted_rates(
    successes: np.ndarray,
    attempts: np.ndarray,
    outer_weights: np.ndarray,
    inner_weights: np.ndarray,
    statistic: Literal["seed_mean", "pooled"],
) -> np.ndarray:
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
    ndarray, shape (r,)
        NaN where a resample has no attempts.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        if statistic == "pooled":
            numerator = ((outer_weights @ successes) * inner_weights).sum(axis=1)
            denominator = ((outer_weights @ attempts) * inner_weights).sum(axis=1)
            return numerator / denominator
        if statistic == "seed_mean":
            per_outer = (inner_weights @ successes.T) / (inner_weights @ attempts.T)  # (r, s)
            present = np.isfinite(per_outer)
            weights = np.where(present, outer_weights, 0.0)
            return (np.where(present, per_outer, 0.0) * weights).sum(axis=1) / weights.sum(axis=1)
    raise ValueError(f"statistic must be 'seed_mean' or 'pooled', got {statistic!r}")


def percentile_bounds(draws: np.ndarray, confidence: float) -> tuple[float, float]:
    """Equal-tailed percentile interval of the finite bootstrap draws."""
    finite = draws[np.isfinite(draws)]
    if finite.size == 0:
        return float("nan"), float("nan")
    alpha = 1.0 - confidence
    lower, upper = np.quantile(finite, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lower), float(upper)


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


def state_bootstrap_ci(
    table: pd.DataFrame,
    cluster: str = "state_id",
    outcome: str = "success",
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    rng: RngLike = None,
    method: Literal["percentile", "bca"] = "percentile",
) -> BootstrapResult:
    """Cluster bootstrap CI of the pooled success rate, keeping each state's attempts together.

    Each resample draws ``k`` states with replacement (``k`` = number of distinct states) and
    pools all attempts of the drawn states: rate = sum of successes / sum of attempts.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per attempt (e.g. branch outcomes or eval outcomes).
    cluster : str
        Column identifying the resampled unit (the frozen state).
    outcome : str
        Bool or 0/1 column.
    n_resamples : int
        Number of bootstrap resamples.
    confidence : float
        Two-sided level.
    rng : int, SeedSequence, Generator or None
        Seed; recorded in the result.
    method : {"percentile", "bca"}
        Percentile interval, or BCa with a leave-one-state-out jackknife acceleration.

    Returns
    -------
    BootstrapResult
    """
    confidence = check_confidence(confidence)
    n_resamples = check_resamples(n_resamples)
    if method not in ("percentile", "bca"):
        raise ValueError(f"method must be 'percentile' or 'bca', got {method!r}")
    generator, seed = resolve_rng(rng)
    _, successes, attempts = cluster_sums(table, cluster, outcome)
    n_clusters = successes.size
    estimate = successes.sum() / attempts.sum()
    draws = np.empty(n_resamples)
    for start in range(0, n_resamples, _BLOCK_ROWS):  # blocks bound memory; each is vectorized
        rows = min(_BLOCK_ROWS, n_resamples - start)
        index = generator.integers(0, n_clusters, size=(rows, n_clusters))
        draws[start : start + rows] = successes[index].sum(axis=1) / attempts[index].sum(axis=1)
    if method == "percentile":
        lower, upper = percentile_bounds(draws, confidence)
    else:
        if n_clusters < 2:
            raise ValueError("BCa needs at least two clusters for the jackknife")
        jackknife = (successes.sum() - successes) / (attempts.sum() - attempts)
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
    )


def hierarchical_bootstrap(
    table: pd.DataFrame,
    outer: str = "training_seed",
    inner: str = "start_id",
    outcome: str = "success",
    statistic: Literal["seed_mean", "pooled"] = "seed_mean",
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    rng: RngLike = None,
) -> BootstrapResult:
    """Bootstrap for crossed designs: outer units (training seeds) x inner units (states).

    Outer and inner units are resampled independently with replacement (a two-way / "pigeonhole"
    bootstrap), so each resample reuses the drawn states for every drawn seed, which keeps the
    state pairing between seeds. All attempts of a (seed, state) cell stay together.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per attempt.
    outer, inner : str
        Columns of the crossed factors.
    outcome : str
        Bool or 0/1 column.
    statistic : {"seed_mean", "pooled"}
        ``"seed_mean"`` (default) averages the per-seed success rates, so each trained policy
        weighs the same; ``"pooled"`` pools all attempts.
    n_resamples, confidence, rng
        As in :func:`state_bootstrap_ci`.

    Returns
    -------
    BootstrapResult
        ``n_outer`` = number of seeds, ``n_clusters`` = number of states; percentile interval.
    """
    confidence = check_confidence(confidence)
    n_resamples = check_resamples(n_resamples)
    if statistic not in ("seed_mean", "pooled"):
        raise ValueError(f"statistic must be 'seed_mean' or 'pooled', got {statistic!r}")
    generator, seed = resolve_rng(rng)
    _, _, successes, attempts = cell_sums(table, outer, inner, outcome)
    n_outer, n_inner = successes.shape
    estimate = weighted_rates(
        successes, attempts, np.ones((1, n_outer)), np.ones((1, n_inner)), statistic
    )[0]
    outer_weights = resample_counts(generator, n_outer, n_resamples)
    inner_weights = resample_counts(generator, n_inner, n_resamples)
    draws = weighted_rates(successes, attempts, outer_weights, inner_weights, statistic)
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
    )
