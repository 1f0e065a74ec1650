"""Input checks shared by every statistics module: counts, levels, thresholds, budgets, seeds, columns.

One place decides what a valid value is, so every function rejects the same bad input with the same
message:

* probabilities of a *level* — ``tau``, ``alpha``, ``confidence``, a non-inferiority ``margin`` — lie in
  the open interval (0, 1). A threshold τ of 0 or 1 puts every state on one side and is rejected
  everywhere (curves, ladder, agreement);
* NumPy scalars (``np.float64(0.05)``, ``np.int64(3)``) are accepted wherever a Python number is;
* bad input raises ``ValueError`` (``TypeError`` for a wrong kind of object, ``KeyError`` for a missing
  column) naming the argument or column and the offending value.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

__all__ = [
    "RngLike",
    "STATE_COLUMNS",
    "DEFAULT_RESAMPLES",
    "validate_counts",
    "check_unit_interval",
    "check_int_at_least",
    "check_tau",
    "check_alpha",
    "check_confidence",
    "check_margin",
    "check_resamples",
    "check_positive_int",
    "check_ladder_budgets",
    "check_budget_axis",
    "check_choice",
    "resolve_rng",
    "require_columns",
    "require_no_missing",
    "binary_outcome",
    "resolve_state_column",
    "DIVERGED_TERMINATION",
    "DivergedSimulationError",
    "reject_diverged",
]

RngLike = int | np.random.SeedSequence | np.random.Generator | None

#: Columns that name a frozen state: ``state_id`` in branch outcomes, ``start_id`` in eval outcomes.
STATE_COLUMNS = ("state_id", "start_id")

#: Bootstrap resamples used by default by every bootstrap in the package.
DEFAULT_RESAMPLES = 10_000


# --------------------------------------------------------------------------- numbers


def _is_real_scalar(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and np.ndim(value) == 0


def check_unit_interval(value, name: str, hint: str = "") -> float:
    """Return ``value`` as a float if it is a real number strictly inside (0, 1), else raise ``ValueError``."""
    if not (_is_real_scalar(value) and 0.0 < float(value) < 1.0):
        raise ValueError(f"{name} must lie strictly between 0 and 1, got {value!r}{hint}")
    return float(value)


def check_tau(tau) -> float:
    """Recoverability threshold τ in (0, 1) (the paper uses 0.1, 0.2, 0.5)."""
    return check_unit_interval(tau, "tau")


def check_alpha(alpha) -> float:
    """Miscoverage level α in (0, 1)."""
    return check_unit_interval(alpha, "alpha")


def check_confidence(confidence) -> float:
    """Confidence level in (0, 1), e.g. 0.95 (not 95)."""
    return check_unit_interval(confidence, "confidence")


def check_margin(margin) -> float:
    """Non-inferiority margin in probability units, in (0, 1)."""
    return check_unit_interval(margin, "margin", " in probability units (5 percentage points is 0.05)")


def check_int_at_least(value, name: str, minimum: int) -> int:
    """An integer (Python or NumPy, not a bool, not a float however integral) of at least ``minimum``.

    Returns it as a Python ``int``; the error names ``name`` and the bound.
    """
    if not _is_int_at_least(value, minimum):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive_int(value, name: str) -> int:
    """A positive integer: :func:`check_int_at_least` with ``minimum=1`` (the same rule and message)."""
    return check_int_at_least(value, name, 1)


def _is_int_at_least(value, minimum: int) -> bool:
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Integral) and value >= minimum


def check_resamples(n_resamples) -> int:
    """Number of bootstrap resamples, a positive integer."""
    return check_positive_int(n_resamples, "n_resamples")


def check_choice(value, choices: Sequence[str], name: str) -> str:
    """``value`` must be one of ``choices``."""
    if value not in tuple(choices):
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_ladder_budgets(budgets: Sequence[int], name: str = "budgets") -> tuple[int, ...]:
    """Cumulative trial totals of a measurement ladder: strictly increasing positive integers."""
    try:
        values = tuple(budgets)
    except TypeError:
        raise ValueError(f"{name} must be strictly increasing positive integers, got {budgets!r}") from None
    ok = bool(values) and all(
        _is_real_scalar(b) and float(b) == int(b) and int(b) >= 1 for b in values
    )
    if not ok or [int(b) for b in values] != sorted({int(b) for b in values}):
        raise ValueError(f"{name} must be strictly increasing positive integers, got {values!r}")
    return tuple(int(b) for b in values)


def check_budget_axis(budgets: ArrayLike, name: str = "budgets") -> np.ndarray:
    """Data budgets of a success curve: 1-D, finite, strictly positive and strictly increasing.

    Budgets are positive because ``R_q`` divides one budget by another.
    """
    values = np.asarray(budgets, dtype=float)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence, got shape {values.shape}")
    bad = ~np.isfinite(values) | (values <= 0)
    if bad.any():
        where = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must be finite and > 0; {name}[{where}] = {values[where]}")
    steps = np.diff(values)
    if (steps <= 0).any():
        where = int(np.flatnonzero(steps <= 0)[0])
        raise ValueError(
            f"{name} must be strictly increasing; {name}[{where}] = {values[where]} is followed by {values[where + 1]}"
        )
    return values


def validate_counts(successes: ArrayLike, trials: ArrayLike, *, allow_zero_trials: bool = False):
    """Check binomial counts and return them as broadcast ``int64`` arrays.

    Parameters
    ----------
    successes, trials : array_like of int
        Success counts x and trial counts n, broadcastable to one shape.
    allow_zero_trials : bool
        Accept n = 0 (used by callers that treat unmeasured states separately).

    Returns
    -------
    successes, trials : ndarray of int64
        Broadcast arrays of the common shape.

    Raises
    ------
    ValueError
        Naming the first offending value: non-finite, non-integer, negative, n = 0, or x > n.
    """
    x = np.asarray(successes)
    n = np.asarray(trials)
    for name, arr in (("successes", x), ("trials", n)):
        if arr.dtype == bool:
            raise ValueError(f"{name} must be integer counts, got a boolean array")
        if not np.issubdtype(arr.dtype, np.number):
            raise ValueError(f"{name} must be numeric counts, got dtype {arr.dtype}")
        bad = ~np.isfinite(arr) if np.issubdtype(arr.dtype, np.floating) else np.zeros(arr.shape, bool)
        if bad.any():
            raise ValueError(f"{name} must be finite, got {arr[bad].flat[0].item()!r}")
        non_integer = arr != np.round(arr)
        if np.any(non_integer):
            raise ValueError(f"{name} must be integers, got {arr[non_integer].flat[0].item()!r}")
        if np.any(arr < 0):
            raise ValueError(f"{name} must be non-negative, got {arr[arr < 0].flat[0].item()!r}")
    try:
        x, n = np.broadcast_arrays(x.astype(np.int64), n.astype(np.int64))
    except ValueError as err:
        raise ValueError(f"successes shape {x.shape} and trials shape {n.shape} do not broadcast") from err
    if not allow_zero_trials and np.any(n == 0):
        idx = np.flatnonzero(n.ravel() == 0)[0]
        raise ValueError(f"trials must be >= 1, got trials=0 (at flat position {idx})")
    too_many = x > n
    if np.any(too_many):
        idx = np.flatnonzero(too_many.ravel())[0]
        raise ValueError(
            f"successes must not exceed trials, got successes={x.ravel()[idx]} > trials={n.ravel()[idx]}"
        )
    return x, n


# --------------------------------------------------------------------------- randomness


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


# --------------------------------------------------------------------------- tables


def require_columns(table: pd.DataFrame, columns: Sequence[str], table_name: str = "table") -> None:
    """Raise ``KeyError`` naming every column of ``columns`` missing from ``table``."""
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"{table_name} must be a pandas DataFrame, got {type(table).__name__}")
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise KeyError(f"{table_name} is missing column(s) {missing}; it has {list(table.columns)}")


def require_no_missing(table: pd.DataFrame, columns: Sequence[str], table_name: str = "table") -> None:
    """Raise ``ValueError`` naming the first column of ``columns`` with missing values and its rows."""
    require_columns(table, columns, table_name)
    for column in columns:
        missing = table[column].isna()
        if missing.any():
            rows = list(table.index[missing][:5])
            raise ValueError(f"{table_name} column {column!r} has missing values at rows {rows}")


#: ``termination`` of a trial or attempt whose simulation diverged (``kintsugi_sim.task.terminations``).
DIVERGED_TERMINATION = "unstable"


class DivergedSimulationError(ValueError):
    """A table holds trials whose simulation diverged: they are neither successes nor failures."""


def reject_diverged(table: pd.DataFrame, table_name: str = "table", termination_col: str = "termination") -> None:
    """Raise :class:`DivergedSimulationError` if any row of ``table`` ended in a diverged simulation.

    A physics blow-up says nothing about the expert or the policy, so an estimate must never count it as
    a failure (or drop it silently: which trials diverge depends on the state).  Tables without a
    ``termination`` column pass.

    Raises
    ------
    DivergedSimulationError
        Naming how many rows diverged and up to three of their row labels.
    """
    if termination_col not in table.columns:
        return
    diverged = table[termination_col].astype(str) == DIVERGED_TERMINATION
    if diverged.any():
        rows = list(table.index[diverged][:3])
        raise DivergedSimulationError(
            f"{table_name}: {int(diverged.sum())} of {len(table)} rows have {termination_col} "
            f"{DIVERGED_TERMINATION!r} (a diverged simulation, e.g. rows {rows}); they are neither successes "
            "nor failures. Fix or re-run the physics; do not estimate from such a table")


def binary_outcome(table: pd.DataFrame, column: str, table_name: str = "table") -> np.ndarray:
    """Return ``table[column]`` as a float array of 0/1, or raise naming bad rows.

    Accepts bool columns and numeric columns holding only 0 and 1. NaN/None, other values and
    strings raise ``ValueError`` listing up to five offending row labels; rows whose ``termination`` is
    a diverged simulation raise :class:`DivergedSimulationError` (:func:`reject_diverged`).
    """
    require_columns(table, [column], table_name)
    reject_diverged(table, table_name)
    values = table[column]
    if values.isna().any():
        rows = list(values.index[values.isna()][:5])
        raise ValueError(f"{table_name} column {column!r} has missing outcomes at rows {rows}")
    if pd.api.types.is_bool_dtype(values):
        return values.to_numpy(dtype=float)
    if not pd.api.types.is_numeric_dtype(values):
        raise ValueError(f"{table_name} column {column!r} must be bool or 0/1 numeric, got dtype {values.dtype}")
    as_float = values.to_numpy(dtype=float)
    bad = ~np.isin(as_float, (0.0, 1.0))
    if bad.any():
        rows = list(values.index[bad][:5])
        raise ValueError(
            f"{table_name} column {column!r} must hold only 0/1; rows {rows} have {list(as_float[bad][:5])}"
        )
    return as_float


def resolve_state_column(table: pd.DataFrame, column: str | None, table_name: str = "table") -> str:
    """The column naming frozen states: ``column`` if given, else whichever of :data:`STATE_COLUMNS` exists.

    Branch outcomes call a state ``state_id``, eval outcomes ``start_id``; every function that resamples
    or pairs states uses this one rule, so none has its own default.

    Raises
    ------
    KeyError
        ``column`` is given and missing, or ``column`` is None and neither state column exists.
    ValueError
        ``column`` is None and both state columns exist (say which one is the unit).
    """
    if column is not None:
        require_columns(table, [column], table_name)
        return column
    require_columns(table, [], table_name)
    present = [c for c in STATE_COLUMNS if c in table.columns]
    if not present:
        raise KeyError(f"{table_name} has neither state column {list(STATE_COLUMNS)}; pass the column explicitly")
    if len(present) > 1:
        raise ValueError(f"{table_name} has both {present}; pass the state column explicitly")
    return present[0]
