"""Binomial confidence intervals for per-checkpoint recoverability and the paper's threshold status.

The paper (Sec. III-B, eq. 2) summarizes each checkpoint by the two-sided Wilson interval with
z = 1.95996 and calls a checkpoint *below* τ when U < τ, *above* when L ≥ τ and *unresolved* otherwise.
The Wilson interval is a pointwise summary: it does not keep 95 % coverage under the adaptive ladder
(see :func:`kintsugi_stats.sequences.adaptive_coverage_simulation`); ``method="beta_binomial"`` gives
the time-uniform alternative.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy import stats as _scipy_stats

WILSON_Z = 1.95996
"""The paper's Wilson critical value (two-sided 95 %)."""

STATUS_BELOW = "below"
STATUS_ABOVE = "above"
STATUS_UNRESOLVED = "unresolved"
STATUSES = (STATUS_BELOW, STATUS_ABOVE, STATUS_UNRESOLVED)

# Methods handed to statsmodels.stats.proportion.proportion_confint unchanged.
STATSMODELS_METHODS = ("normal", "agresti_coull", "beta", "jeffreys", "binom_test")
INTERVAL_METHODS = ("wilson", *STATSMODELS_METHODS, "beta_binomial")


class Interval(NamedTuple):
    """Lower and upper interval endpoints (probabilities in [0, 1]); floats for scalar input."""

    lower: np.ndarray | float
    upper: np.ndarray | float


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


def _as_output(arr: np.ndarray, scalar: bool):
    return float(arr) if scalar else arr


def _is_scalar(*values) -> bool:
    return all(np.ndim(v) == 0 for v in values)


def wilson_interval(successes: ArrayLike, trials: ArrayLike, z: float = WILSON_Z) -> Interval:
    """Two-sided Wilson score interval (paper eq. 2).

    Parameters
    ----------
    successes, trials : array_like of int
        Successful continuations x and continuations n (n ≥ 1), broadcastable.
    z : float
        Normal critical value; the paper's 1.95996 gives a nominal 95 % interval.

    Returns
    -------
    Interval
        ``(lower, upper)`` probabilities, clipped to [0, 1]; floats when both inputs are scalars,
        otherwise arrays of the broadcast shape. Exactly 0 at x = 0 and 1 at x = n.

    Examples
    --------
    >>> round(wilson_interval(0, 30).upper, 5)
    0.11351
    """
    if not z > 0:
        raise ValueError(f"z must be positive, got {z!r}")
    x, n = validate_counts(successes, trials)
    p_hat = x / n
    z2 = z * z
    denominator = 1.0 + z2 / n
    centre = (p_hat + z2 / (2 * n)) / denominator
    half_width = z * np.sqrt(p_hat * (1 - p_hat) / n + z2 / (4 * n * n)) / denominator
    lower = np.where(x == 0, 0.0, np.clip(centre - half_width, 0.0, 1.0))
    upper = np.where(x == n, 1.0, np.clip(centre + half_width, 0.0, 1.0))
    scalar = _is_scalar(successes, trials)
    return Interval(_as_output(lower, scalar), _as_output(upper, scalar))


def proportion_interval(
    successes: ArrayLike,
    trials: ArrayLike,
    method: str = "wilson",
    alpha: float = 0.05,
    *,
    prior_a: float = 1.0,
    prior_b: float = 1.0,
) -> Interval:
    """Binomial interval by name.

    Parameters
    ----------
    successes, trials : array_like of int
        Counts x and n (n ≥ 1), broadcastable.
    method : str
        ``"wilson"`` (this module, z = Φ⁻¹(1 − α/2)); ``"normal"``, ``"agresti_coull"``, ``"beta"``
        (Clopper–Pearson), ``"jeffreys"``, ``"binom_test"`` (delegated to statsmodels
        ``proportion_confint``); ``"beta_binomial"`` (the time-uniform mixture confidence sequence
        of :func:`kintsugi_stats.sequences.beta_binomial_cs` evaluated at n).
    alpha : float
        Miscoverage level in (0, 1).
    prior_a, prior_b : float
        Beta mixing prior, only for ``"beta_binomial"``.

    Returns
    -------
    Interval
        ``(lower, upper)``; floats for scalar input.
    """
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha!r}")
    if method not in INTERVAL_METHODS:
        raise ValueError(f"unknown interval method {method!r}; choose one of {INTERVAL_METHODS}")
    scalar = _is_scalar(successes, trials)
    if method == "wilson":
        z = float(_scipy_stats.norm.ppf(1 - alpha / 2))
        return wilson_interval(successes, trials, z=z)
    if method == "beta_binomial":
        from kintsugi_stats.sequences import beta_binomial_cs

        cs = beta_binomial_cs(successes, trials, alpha=alpha, a=prior_a, b=prior_b)
        return Interval(_as_output(np.asarray(cs.lower), scalar), _as_output(np.asarray(cs.upper), scalar))
    from statsmodels.stats.proportion import proportion_confint

    x, n = validate_counts(successes, trials)
    lower, upper = proportion_confint(x, n, alpha=alpha, method=method)
    lower = np.clip(np.asarray(lower, dtype=float), 0.0, 1.0)
    upper = np.clip(np.asarray(upper, dtype=float), 0.0, 1.0)
    return Interval(_as_output(lower, scalar), _as_output(upper, scalar))


def status_from_bounds(lower: ArrayLike, upper: ArrayLike, tau: float) -> np.ndarray:
    """Paper status of interval(s) relative to τ: below iff U < τ, above iff L ≥ τ, else unresolved.

    Returns
    -------
    ndarray of str
        Same shape as the broadcast bounds.
    """
    _check_tau(tau)
    lower, upper = np.broadcast_arrays(np.asarray(lower, float), np.asarray(upper, float))
    out = np.full(lower.shape, STATUS_UNRESOLVED, dtype=object)
    out[lower >= tau] = STATUS_ABOVE
    out[upper < tau] = STATUS_BELOW
    return out.astype(str)


def _check_tau(tau: float) -> None:
    if not (np.ndim(tau) == 0 and 0 < float(tau) < 1):
        raise ValueError(f"tau must be a threshold in (0, 1), got {tau!r}")


def threshold_status(
    successes: ArrayLike,
    trials: ArrayLike,
    tau: float,
    method: str = "wilson",
    *,
    z: float = WILSON_Z,
    alpha: float = 0.05,
    prior_a: float = 1.0,
    prior_b: float = 1.0,
) -> np.ndarray | str:
    """Threshold status of each checkpoint: ``"below"`` / ``"above"`` / ``"unresolved"``.

    Parameters
    ----------
    successes, trials : array_like of int
        Counts x and n (n ≥ 1), broadcastable.
    tau : float
        Recoverability threshold in (0, 1).
    method : str
        ``"wilson"`` uses the paper's interval with critical value ``z``; ``"beta_binomial"`` uses the
        time-uniform mixture sequence at level ``alpha`` (valid under the anytime ladder); any other
        :func:`proportion_interval` method is used at level ``alpha``.
    z : float
        Wilson critical value (only for ``"wilson"``).
    alpha : float
        Miscoverage level for the non-Wilson methods.
    prior_a, prior_b : float
        Beta mixing prior for ``"beta_binomial"``.

    Returns
    -------
    ndarray of str or str
        A string for scalar input, otherwise an array of the broadcast shape.
    """
    _check_tau(tau)
    if method == "wilson":
        lower, upper = wilson_interval(successes, trials, z=z)
    else:
        lower, upper = proportion_interval(
            successes, trials, method=method, alpha=alpha, prior_a=prior_a, prior_b=prior_b
        )
    status = status_from_bounds(lower, upper, tau)
    return str(status) if _is_scalar(successes, trials) else status
