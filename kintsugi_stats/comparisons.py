"""Policy comparisons on eval-outcome tables: per-seed rates, paired differences, non-inferiority.

An eval-outcome table (DESIGN.md §3) has one row per evaluation attempt with columns ``protocol,
track, variant, matching, training_seed, start_id, attempt_index, eval_seed, condition_id, success,
steps, termination``. Each variant is trained several times (``training_seed``); all variants are
evaluated from the same frozen starts (``start_id``), so differences are paired by start.

Uncertainty of a difference has two sources: which policies training happened to produce (seeds)
and which starts were drawn (states). :func:`paired_difference` resamples both: seeds independently
within each variant (each variant's policies are trained separately) and states jointly for the two
variants (the pairing). It also reports a GEE estimate clustered by start.

All rates and differences are in probability units; ``*_pp`` properties give percentage points.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from scipy.stats import norm

from kintsugi_stats.bootstrap import (
    RngLike,
    check_confidence,
    check_resamples,
    binary_outcome,
    cell_sums,
    percentile_bounds,
    require_columns,
    resample_counts,
    resolve_rng,
    weighted_rates,
)

__all__ = [
    "SeedRates",
    "PairedDifference",
    "NonInferiorityResult",
    "per_seed_rates",
    "paired_difference",
    "non_inferiority",
]

#: Columns that define *which* evaluation a row belongs to; rows from different values are never
#: pooled silently.
STRATUM_COLUMNS = ("protocol", "track", "matching")


@dataclass(frozen=True)
class SeedRates:
    """Success rates per variant and training seed.

    Attributes
    ----------
    per_seed : pandas.DataFrame
        ``[strata...], variant, training_seed, successes, attempts, rate``.
    summary : pandas.DataFrame
        ``[strata...], variant, n_seeds, mean_rate, sd_between_seeds, se_mean, pooled_rate,
        attempts``. ``mean_rate`` averages the per-seed rates; ``sd_between_seeds`` is their
        sample SD (ddof = 1; NaN for one seed); ``se_mean = sd / sqrt(n_seeds)``.
    """

    per_seed: pd.DataFrame
    summary: pd.DataFrame


@dataclass(frozen=True)
class PairedDifference:
    """Difference ``rate(b) − rate(a)`` on shared starts.

    Attributes
    ----------
    a, b : str
        Variants compared; the difference is b minus a.
    rate_a, rate_b, difference : float
        Point estimates (probability units) of the chosen ``statistic``.
    lower, upper : float
        Hierarchical bootstrap percentile CI of the difference (seeds x states).
    gee_difference, gee_se, gee_lower, gee_upper : float
        Identity-link binomial GEE risk difference clustered by start, its robust (sandwich) SE
        and Wald CI. NaN when GEE is undefined (an arm with rate 0 or 1).
    n_states, n_seeds_a, n_seeds_b, n_rows_a, n_rows_b, n_rows_dropped : int
        Shared starts, seeds per arm, attempts per arm after pairing, attempts dropped because
        their pairing key was not present in both arms.
    statistic, cov_struct, pair_on, confidence, n_resamples, seed
        Settings used (``seed`` = SeedSequence entropy, ``None`` for a passed Generator).
    draws : numpy.ndarray, shape (n_resamples,)
        Bootstrap draws of the difference.
    """

    a: str
    b: str
    rate_a: float
    rate_b: float
    difference: float
    lower: float
    upper: float
    gee_difference: float
    gee_se: float
    gee_lower: float
    gee_upper: float
    n_states: int
    n_seeds_a: int
    n_seeds_b: int
    n_rows_a: int
    n_rows_b: int
    n_rows_dropped: int
    statistic: str
    cov_struct: str
    pair_on: tuple[str, ...]
    confidence: float
    n_resamples: int
    seed: int | None
    draws: np.ndarray

    @property
    def difference_pp(self) -> float:
        """Difference in percentage points."""
        return 100.0 * self.difference

    def to_frame(self) -> pd.DataFrame:
        """Tidy frame: one row per method (``hierarchical_bootstrap``, ``gee``), percentage points."""
        return pd.DataFrame(
            {
                "a": [self.a, self.a],
                "b": [self.b, self.b],
                "method": ["hierarchical_bootstrap", "gee"],
                "difference_pp": [100 * self.difference, 100 * self.gee_difference],
                "lower_pp": [100 * self.lower, 100 * self.gee_lower],
                "upper_pp": [100 * self.upper, 100 * self.gee_upper],
                "confidence": [self.confidence, self.confidence],
                "n_states": [self.n_states, self.n_states],
            }
        )


@dataclass(frozen=True)
class NonInferiorityResult:
    """One-sided test of H1: rate(b) − rate(a) > −margin.

    Attributes
    ----------
    difference : float
        Point estimate of b − a (probability units).
    lower_bound : float
        One-sided lower confidence bound at level ``confidence``.
    margin : float
        Non-inferiority margin (probability units, > 0).
    non_inferior : bool
        ``lower_bound > −margin``.
    p_value : float
        GEE: ``1 − Φ((difference + margin) / se)``. Bootstrap: share of draws ≤ −margin (a
        bootstrap p-value, resolution 1 / n_resamples).
    method : str
        ``"bootstrap"`` or ``"gee"``.
    """

    a: str
    b: str
    difference: float
    lower_bound: float
    margin: float
    non_inferior: bool
    p_value: float
    method: str
    confidence: float
    seed: int | None

    @property
    def lower_bound_pp(self) -> float:
        """Lower bound in percentage points."""
        return 100.0 * self.lower_bound


def _strata_present(table: pd.DataFrame, strata: Sequence[str]) -> list[str]:
    return [column for column in strata if column in table.columns]


def per_seed_rates(
    table: pd.DataFrame,
    variant_col: str = "variant",
    seed_col: str = "training_seed",
    outcome: str = "success",
    strata: Sequence[str] = STRATUM_COLUMNS,
) -> SeedRates:
    """Success rate per variant x training seed, and per-variant mean and between-seed SD.

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes, one row per attempt.
    variant_col, seed_col, outcome : str
        Column names.
    strata : sequence of str
        Columns kept as separate groups when present (protocol, track, matching by default).

    Returns
    -------
    SeedRates
    """
    require_columns(table, [variant_col, seed_col, outcome], "eval outcomes")
    keys = _strata_present(table, strata) + [variant_col, seed_col]
    for column in keys:
        if table[column].isna().any():
            rows = list(table.index[table[column].isna()][:5])
            raise ValueError(f"eval outcomes column {column!r} has missing values at rows {rows}")
    frame = table[keys].copy()
    frame["_y"] = binary_outcome(table, outcome, "eval outcomes")
    per_seed = (
        frame.groupby(keys, sort=True)["_y"].agg(successes="sum", attempts="size").reset_index()
    )
    per_seed["successes"] = per_seed["successes"].astype(int)
    per_seed["rate"] = per_seed["successes"] / per_seed["attempts"]
    group = keys[:-1]
    summary = (
        per_seed.groupby(group, sort=True)
        .agg(
            n_seeds=("rate", "size"),
            mean_rate=("rate", "mean"),
            sd_between_seeds=("rate", lambda r: r.std(ddof=1) if len(r) > 1 else np.nan),
            successes=("successes", "sum"),
            attempts=("attempts", "sum"),
        )
        .reset_index()
    )
    summary["se_mean"] = summary["sd_between_seeds"] / np.sqrt(summary["n_seeds"])
    summary["pooled_rate"] = summary["successes"] / summary["attempts"]
    summary = summary[group + ["n_seeds", "mean_rate", "sd_between_seeds", "se_mean", "pooled_rate", "attempts"]]
    return SeedRates(per_seed=per_seed, summary=summary)


def _paired_rows(
    table: pd.DataFrame,
    a: str,
    b: str,
    variant_col: str,
    pair_on: Sequence[str],
    strata: Sequence[str],
) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """Rows of arms a and b restricted to pairing keys present in both arms."""
    if a == b:
        raise ValueError(f"variants a and b must differ, both are {a!r}")
    both = table[table[variant_col].isin([a, b])]
    for name in (a, b):
        if not (both[variant_col] == name).any():
            raise ValueError(
                f"variant {name!r} not found in column {variant_col!r}; present: "
                f"{sorted(map(str, table[variant_col].unique()))}"
            )
    for column in _strata_present(table, strata):
        values = both[column].unique()
        if len(values) > 1:
            raise ValueError(
                f"eval outcomes mix {column!r} values {sorted(map(str, values))}; filter to one "
                f"{column} before comparing variants"
            )
    keys_a = pd.MultiIndex.from_frame(both.loc[both[variant_col] == a, list(pair_on)])
    keys_b = pd.MultiIndex.from_frame(both.loc[both[variant_col] == b, list(pair_on)])
    shared = keys_a.intersection(keys_b)
    if len(shared) == 0:
        raise ValueError(f"variants {a!r} and {b!r} share no {list(pair_on)} keys; nothing to pair")
    in_shared = pd.MultiIndex.from_frame(both[list(pair_on)]).isin(shared)
    kept = both[in_shared]
    return kept[kept[variant_col] == a], kept[kept[variant_col] == b], int((~in_shared).sum())


def _gee_risk_difference(
    rows_a: pd.DataFrame,
    rows_b: pd.DataFrame,
    state_col: str,
    outcome: str,
    cov_struct: str,
    confidence: float,
) -> tuple[float, float, float, float]:
    """Identity-link binomial GEE of success on arm, clustered by start.

    With an identity link the arm coefficient *is* the risk difference, so its robust (sandwich)
    SE gives the CI directly; no back-transformation is needed.
    """
    import statsmodels.api as sm
    from statsmodels.tools.sm_exceptions import DomainWarning

    y = np.concatenate([binary_outcome(rows_a, outcome), binary_outcome(rows_b, outcome)])
    arm_b = np.concatenate([np.zeros(len(rows_a)), np.ones(len(rows_b))])
    if y[arm_b == 0].mean() in (0.0, 1.0) or y[arm_b == 1].mean() in (0.0, 1.0):
        warnings.warn(
            "GEE risk difference undefined: an arm has success rate 0 or 1 (binomial variance 0)",
            RuntimeWarning,
            stacklevel=3,
        )
        return (float("nan"),) * 4
    groups = pd.factorize(pd.concat([rows_a[state_col], rows_b[state_col]]), sort=True)[0]
    order = np.argsort(groups, kind="stable")
    structures = {"exchangeable": sm.cov_struct.Exchangeable, "independence": sm.cov_struct.Independence}
    if cov_struct not in structures:
        raise ValueError(f"cov_struct must be one of {sorted(structures)}, got {cov_struct!r}")
    exog = np.column_stack([np.ones_like(arm_b), arm_b])[order]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DomainWarning)  # identity link is intended here
        model = sm.GEE(
            y[order],
            exog,
            groups=groups[order],
            family=sm.families.Binomial(link=sm.families.links.Identity()),
            cov_struct=structures[cov_struct](),
        )
        fit = model.fit()
    estimate = float(fit.params[1])
    se = float(fit.bse[1])
    z = norm.ppf(0.5 + confidence / 2.0)
    return estimate, se, estimate - z * se, estimate + z * se


def _paired_analysis(
    table, a, b, variant_col, seed_col, state_col, outcome, pair_on, statistic,
    n_resamples, confidence, cov_struct, rng, strata,
) -> PairedDifference:
    require_columns(table, [variant_col, seed_col, state_col, outcome, *pair_on], "eval outcomes")
    pair_on = tuple(pair_on)
    if state_col not in pair_on:
        raise ValueError(f"pair_on {list(pair_on)} must include the state column {state_col!r}")
    if statistic not in ("seed_mean", "pooled"):
        raise ValueError(f"statistic must be 'seed_mean' or 'pooled', got {statistic!r}")
    confidence = check_confidence(confidence)
    n_resamples = check_resamples(n_resamples)
    generator, seed = resolve_rng(rng)
    rows_a, rows_b, n_dropped = _paired_rows(table, a, b, variant_col, pair_on, strata)
    states = np.sort(pd.unique(pd.concat([rows_a[state_col], rows_b[state_col]])))
    _, _, successes_a, attempts_a = cell_sums(rows_a, seed_col, state_col, outcome, states, "eval outcomes")
    _, _, successes_b, attempts_b = cell_sums(rows_b, seed_col, state_col, outcome, states, "eval outcomes")
    n_states = states.size

    def rate(successes, attempts, outer_weights, inner_weights):
        return weighted_rates(successes, attempts, outer_weights, inner_weights, statistic)

    ones_states = np.ones((1, n_states))
    rate_a = rate(successes_a, attempts_a, np.ones((1, successes_a.shape[0])), ones_states)[0]
    rate_b = rate(successes_b, attempts_b, np.ones((1, successes_b.shape[0])), ones_states)[0]
    state_weights = resample_counts(generator, n_states, n_resamples)
    seed_weights_a = resample_counts(generator, successes_a.shape[0], n_resamples)
    seed_weights_b = resample_counts(generator, successes_b.shape[0], n_resamples)
    draws = rate(successes_b, attempts_b, seed_weights_b, state_weights) - rate(
        successes_a, attempts_a, seed_weights_a, state_weights
    )
    lower, upper = percentile_bounds(draws, confidence)
    gee = _gee_risk_difference(rows_a, rows_b, state_col, outcome, cov_struct, confidence)
    return PairedDifference(
        a=a, b=b, rate_a=float(rate_a), rate_b=float(rate_b), difference=float(rate_b - rate_a),
        lower=lower, upper=upper,
        gee_difference=gee[0], gee_se=gee[1], gee_lower=gee[2], gee_upper=gee[3],
        n_states=int(n_states), n_seeds_a=int(successes_a.shape[0]), n_seeds_b=int(successes_b.shape[0]),
        n_rows_a=len(rows_a), n_rows_b=len(rows_b), n_rows_dropped=n_dropped,
        statistic=statistic, cov_struct=cov_struct, pair_on=pair_on, confidence=confidence,
        n_resamples=n_resamples, seed=seed, draws=draws,
    )


def paired_difference(
    table: pd.DataFrame,
    a: str,
    b: str,
    variant_col: str = "variant",
    seed_col: str = "training_seed",
    state_col: str = "start_id",
    outcome: str = "success",
    pair_on: Sequence[str] = ("start_id",),
    statistic: Literal["seed_mean", "pooled"] = "seed_mean",
    n_resamples: int = 10_000,
    confidence: float = 0.95,
    cov_struct: Literal["exchangeable", "independence"] = "exchangeable",
    rng: RngLike = None,
    strata: Sequence[str] = STRATUM_COLUMNS,
) -> PairedDifference:
    """Difference in success rate, variant b minus variant a, on shared starts.

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes of (at least) variants a and b, one protocol/track/matching.
    a, b : str
        Variant labels in ``variant_col``.
    pair_on : sequence of str
        Pairing key; must contain ``state_col``. Only rows whose key occurs in both arms are
        used, e.g. ``("start_id", "attempt_index")`` or ``("start_id", "eval_seed")`` to pair
        attempts as well as starts.
    statistic : {"seed_mean", "pooled"}
        ``"seed_mean"``: mean over training seeds of the per-seed rate (each policy weighs the
        same). ``"pooled"``: all attempts pooled.
    n_resamples, confidence, rng
        Hierarchical bootstrap settings: states resampled jointly for both arms, training seeds
        resampled independently within each arm.
    cov_struct : {"exchangeable", "independence"}
        Working correlation of the GEE (clusters = starts, pooling attempts of all seeds; the
        GEE CI therefore reflects state clustering only, not seed-to-seed variation).
    strata : sequence of str
        Columns that must hold a single value within the compared rows.

    Returns
    -------
    PairedDifference
    """
    return _paired_analysis(
        table, a, b, variant_col, seed_col, state_col, outcome, pair_on, statistic,
        n_resamples, confidence, cov_struct, rng, strata,
    )


def non_inferiority(
    table: pd.DataFrame,
    a: str,
    b: str,
    margin: float,
    confidence: float = 0.95,
    method: Literal["bootstrap", "gee"] = "bootstrap",
    **paired_kwargs,
) -> NonInferiorityResult:
    """One-sided non-inferiority test of variant b against reference a: is b − a > −margin?

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes (e.g. Protocol B clean track).
    a : str
        Reference variant (e.g. the nominal-only policy V0).
    b : str
        Tested variant (e.g. V3).
    margin : float
        Largest acceptable loss, in probability units, strictly between 0 and 1 (0.05 = 5 pp).
    confidence : float
        One-sided level of the lower bound (0.95 → the 5th percentile / z = 1.645).
    method : {"bootstrap", "gee"}
        Lower bound from the hierarchical bootstrap draws or from the GEE robust SE.
    **paired_kwargs
        Passed to :func:`paired_difference` (``pair_on``, ``statistic``, ``n_resamples``, ``rng``, ...).

    Returns
    -------
    NonInferiorityResult
    """
    if not (isinstance(margin, (int, float)) and 0.0 < margin < 1.0):
        raise ValueError(
            f"margin must be in (0, 1) probability units, got {margin!r} (5 percentage points is 0.05)"
        )
    if method not in ("bootstrap", "gee"):
        raise ValueError(f"method must be 'bootstrap' or 'gee', got {method!r}")
    confidence = check_confidence(confidence)
    result = paired_difference(table, a, b, confidence=confidence, **paired_kwargs)
    if method == "gee":
        difference = result.gee_difference
        lower_bound = difference - norm.ppf(confidence) * result.gee_se
        p_value = float(norm.sf((difference + margin) / result.gee_se))
    else:
        difference = result.difference
        finite = result.draws[np.isfinite(result.draws)]
        lower_bound = float(np.quantile(finite, 1.0 - confidence))
        p_value = float(np.mean(finite <= -margin))
    return NonInferiorityResult(
        a=a, b=b, difference=float(difference), lower_bound=float(lower_bound), margin=float(margin),
        non_inferior=bool(lower_bound > -margin), p_value=p_value, method=method,
        confidence=confidence, seed=result.seed,
    )
