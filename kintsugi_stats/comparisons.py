"""Policy comparisons on eval-outcome tables: per-seed rates, paired differences, non-inferiority.

An eval-outcome table (docs/method.md §3) has one row per evaluation attempt with columns ``protocol,
track, variant, matching, training_seed, start_id, attempt_index, eval_seed, condition_id, success,
steps, termination``. Each variant is trained several times (``training_seed``); all variants are
evaluated from the same frozen starts (``start_id``), so differences are paired by start.

**The unit of replication is the training seed.** Two sources of uncertainty enter a difference: which
policies training happened to produce (seeds) and which starts were drawn (states). Because both arms
are evaluated on the *same* starts, the state effects are common to every seed and cancel in the
difference; what remains is seed-to-seed variation plus binomial noise, both of which are in the spread
of the seed-level rates. The primary interval and test therefore work on one number per trained policy —
its success rate on the shared starts — with a t distribution of the right degrees of freedom:

* ``pairing="unpaired"`` (default): Welch's t on the two arms' seed-level rates (each arm's policies are
  trained independently), Welch–Satterthwaite degrees of freedom;
* ``pairing="label"``: a paired t when seed ``s`` of arm a and seed ``s`` of arm b share something that
  makes them correlated (same initialisation, same data order), ``n_pairs − 1`` degrees of freedom.

It needs at least two seeds per arm and holds its level with 2–3 seeds (measured in
``data/coverage.parquet``: ``kintsugi_stats.coverage.comparison_error_rates`` for Welch,
``paired_label_error_rates`` for the paired t, with 3 seed pairs sharing half their seed variance). When
every seed-level rate is identical (e.g. all at 100 %) the seed-level SD is 0 and t is undefined; the
interval then falls back to an Agresti–Caffo normal interval on the pooled counts, with a
:class:`DegenerateVarianceWarning`.

Secondary outputs, labelled as such and *not* valid with few seeds:

* ``"hierarchical_bootstrap"`` — seeds resampled within each arm, states jointly; assumes many seeds
  (resampling 3 seeds shrinks their variance by 2/3, percentile quantiles are normal-like) and counts
  binomial noise twice through the state resampling; with 3 seeds it rejects a true null too often once
  the seed-to-seed SD is large;
* ``"gee"`` — identity-link binomial GEE clustered by start, pooling all seeds; assumes the seeds are
  exchangeable replicates of one policy, i.e. no seed-to-seed variation, and with any seed variation it
  rejects a true null far more often than α.

The measured false-rejection rates, coverage and power of all three under the stated model are in
``data/coverage.parquet`` (report page 08).

Precision floors (:func:`precision_floor`): with 3 seeds the seed-level SD can fall below what the binomial
and seed × state variation alone put into every seed's rate; the floored SE says so and raises the SE to
that floor, and a population SE adds the variant × state term for claims about states in general rather
than the frozen starts.

All rates and differences are in probability units; ``*_pp`` properties give percentage points.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats.bootstrap import (
    cell_sums,
    check_percentile_resamples,
    percentile_bounds,
    require_unique_attempts,
    resample_counts,
    warn_dropped,
    weighted_rates,
)
from kintsugi_stats.resampling import Resampling, resolve_resampling
from kintsugi_stats.validation import (
    STATE_COLUMNS,
    binary_outcome,
    check_choice,
    check_confidence,
    check_margin,
    require_columns,
    require_no_missing,
)

__all__ = [
    "DegenerateVarianceWarning",
    "SeedRates",
    "PairedDifference",
    "NonInferiorityResult",
    "PrecisionFloor",
    "per_seed_rates",
    "paired_difference",
    "non_inferiority",
    "precision_floor",
    "PRIMARY_METHODS",
    "SECONDARY_METHODS",
]

#: Columns that define *which* evaluation a row belongs to; rows from different values are never
#: pooled silently.
STRATUM_COLUMNS = ("protocol", "track", "matching")
#: The ``eval_outcomes`` columns every comparison reads (:mod:`kintsugi_stats.table_specs`): the arm, the
#: trained policy within it, the frozen start and the binary outcome.
VARIANT, SEED, STATE, OUTCOME = "variant", "training_seed", "start_id", "success"

#: Methods that can produce the primary interval (``PairedDifference.method``).
PRIMARY_METHODS = ("welch_t", "paired_t", "agresti_caffo_normal")
#: Secondary outputs of :func:`paired_difference`, with the assumption each one makes.
SECONDARY_METHODS = {
    "hierarchical_bootstrap": "many training seeds per arm (percentile bootstrap over seeds and states)",
    "gee": "no seed-to-seed variation (identity-link binomial GEE clustered by start, seeds pooled)",
}
PAIRINGS = ("unpaired", "label")


class DegenerateVarianceWarning(UserWarning):
    """All seed-level rates are identical: the t interval is undefined and a binomial fallback is used."""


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
    """Difference ``rate(b) − rate(a)`` on shared starts, seed-level inference.

    Attributes
    ----------
    a, b : str
        Variants compared; the difference is b minus a.
    rate_a, rate_b, difference : float
        Mean over an arm's training seeds of each seed's success rate on the shared starts (every
        trained policy weighs the same), and their difference (probability units).
    lower, upper : float
        Primary two-sided interval of the difference at level ``confidence``, produced by ``method``.
    method : str
        ``"welch_t"``, ``"paired_t"`` or ``"agresti_caffo_normal"`` (fallback when every seed-level rate
        is identical).
    se, df, p_value : float
        Standard error of the difference, degrees of freedom of the t (``inf`` for the normal fallback)
        and the two-sided p-value of H0: difference = 0.
    sd_seed_a, sd_seed_b : float
        Sample SDs (ddof = 1) of the seed-level rates of each arm (probability units).
    seed_rates : pandas.DataFrame
        ``variant, training_seed, successes, attempts, n_states, rate``: the seed-level rates used.
    secondary : pandas.DataFrame
        One row per secondary method that was run: ``method, difference, lower, upper, se, assumption``.
        Not valid with few seeds (see the module docstring).
    n_states, n_seeds_a, n_seeds_b, n_rows_a, n_rows_b, n_rows_dropped : int
        Shared starts, seeds per arm, attempts per arm after pairing, attempts dropped because
        their pairing key was not present in both arms.
    pairing, pair_on, confidence, n_resamples, seed
        Settings used (``seed`` = SeedSequence entropy of the bootstrap, ``None`` for a passed Generator
        or when no bootstrap ran).
    draws : numpy.ndarray, shape (n_resamples,)
        Hierarchical bootstrap draws of the difference (empty when it was not run).
    """

    a: str
    b: str
    rate_a: float
    rate_b: float
    difference: float
    lower: float
    upper: float
    method: str
    se: float
    df: float
    p_value: float
    sd_seed_a: float
    sd_seed_b: float
    seed_rates: pd.DataFrame
    secondary: pd.DataFrame
    n_states: int
    n_seeds_a: int
    n_seeds_b: int
    n_rows_a: int
    n_rows_b: int
    n_rows_dropped: int
    pairing: str
    pair_on: tuple[str, ...]
    confidence: float
    n_resamples: int
    seed: int | None
    draws: np.ndarray

    @property
    def difference_pp(self) -> float:
        """Difference in percentage points."""
        return 100.0 * self.difference

    def secondary_interval(self, method: str) -> tuple[float, float]:
        """``(lower, upper)`` of a secondary method that was run (``KeyError`` otherwise)."""
        rows = self.secondary[self.secondary["method"] == method]
        if rows.empty:
            raise KeyError(f"secondary method {method!r} was not run; ran {self.secondary['method'].tolist()}")
        return float(rows["lower"].iloc[0]), float(rows["upper"].iloc[0])

    def to_frame(self) -> pd.DataFrame:
        """Tidy frame in percentage points: the primary row first, then the secondary rows.

        Columns ``a, b, role, method, difference_pp, lower_pp, upper_pp, se_pp, df, confidence, n_states,
        n_seeds_a, n_seeds_b, sd_seed_a_pp, sd_seed_b_pp, assumption``.
        """
        rows = [{
            "role": "primary", "method": self.method, "difference": self.difference, "lower": self.lower,
            "upper": self.upper, "se": self.se, "df": self.df,
            "assumption": "training seeds are the independent replicates (seed-level rates on shared starts)",
        }]
        for row in self.secondary.itertuples(index=False):
            rows.append({
                "role": "secondary", "method": row.method, "difference": row.difference, "lower": row.lower,
                "upper": row.upper, "se": row.se, "df": np.nan, "assumption": row.assumption,
            })
        frame = pd.DataFrame(rows)
        for column in ("difference", "lower", "upper", "se"):
            frame[f"{column}_pp"] = 100.0 * frame.pop(column)
        frame.insert(0, "b", self.b)
        frame.insert(0, "a", self.a)
        frame["confidence"] = self.confidence
        frame["n_states"] = self.n_states
        frame["n_seeds_a"], frame["n_seeds_b"] = self.n_seeds_a, self.n_seeds_b
        frame["sd_seed_a_pp"], frame["sd_seed_b_pp"] = 100.0 * self.sd_seed_a, 100.0 * self.sd_seed_b
        order = ["a", "b", "role", "method", "difference_pp", "lower_pp", "upper_pp", "se_pp", "df", "confidence",
                 "n_states", "n_seeds_a", "n_seeds_b", "sd_seed_a_pp", "sd_seed_b_pp", "assumption"]
        return frame[order]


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
        ``"t"``: ``P(T_df ≥ (difference + margin) / se)`` (normal for the fallback). Bootstrap: share of
        draws ≤ −margin (resolution 1 / n_resamples). GEE: ``1 − Φ((difference + margin) / se)``.
    method : str
        Which method produced the bound: ``"welch_t"``, ``"paired_t"``, ``"agresti_caffo_normal"``
        (primary) or ``"hierarchical_bootstrap"`` / ``"gee"`` (secondary, not valid with few seeds).
    se, df : float
        Standard error and degrees of freedom behind the bound (NaN for the bootstrap).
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
    se: float = float("nan")
    df: float = float("nan")

    @property
    def lower_bound_pp(self) -> float:
        """Lower bound in percentage points."""
        return 100.0 * self.lower_bound


def _strata_present(table: pd.DataFrame, strata: Sequence[str]) -> list[str]:
    return [column for column in strata if column in table.columns]


def per_seed_rates(table: pd.DataFrame, strata: Sequence[str] = STRATUM_COLUMNS) -> SeedRates:
    """Success rate per variant x training seed, and per-variant mean and between-seed SD.

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes, one row per attempt: ``variant``, ``training_seed``, ``success`` (and ``start_id``,
        ``attempt_index`` when present, to refuse an attempt counted twice).
    strata : sequence of str
        Columns kept as separate groups when present (protocol, track, matching by default).

    Returns
    -------
    SeedRates

    Raises
    ------
    ValueError
        An empty table, missing ids, non-binary outcomes, or an attempt that appears twice (same strata,
        variant, seed, start and ``attempt_index``: it would be counted twice).
    """
    require_columns(table, [VARIANT, SEED, OUTCOME], "eval outcomes")
    if len(table) == 0:
        raise ValueError("eval outcomes is empty; no per-seed rates to compute")
    keys = _strata_present(table, strata) + [VARIANT, SEED]
    require_no_missing(table, keys, "eval outcomes")
    state_present = [c for c in STATE_COLUMNS if c in table.columns]
    if state_present:
        require_unique_attempts(table, state_present[0], keys, "eval outcomes")
    frame = table[keys].copy()
    frame["_y"] = binary_outcome(table, OUTCOME, "eval outcomes")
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
    pair_on: Sequence[str],
    strata: Sequence[str],
) -> tuple[pd.DataFrame, pd.DataFrame, int]:
    """Rows of arms a and b restricted to pairing keys present in both arms."""
    if a == b:
        raise ValueError(f"variants a and b must differ, both are {a!r}")
    both = table[table[VARIANT].isin([a, b])]
    for name in (a, b):
        if not (both[VARIANT] == name).any():
            raise ValueError(
                f"variant {name!r} not found in column {VARIANT!r}; present: "
                f"{sorted(map(str, table[VARIANT].unique()))}"
            )
    for column in _strata_present(table, strata):
        values = both[column].unique()
        if len(values) > 1:
            raise ValueError(
                f"eval outcomes mix {column!r} values {sorted(map(str, values))}; filter to one "
                f"{column} before comparing variants"
            )
    keys_a = pd.MultiIndex.from_frame(both.loc[both[VARIANT] == a, list(pair_on)])
    keys_b = pd.MultiIndex.from_frame(both.loc[both[VARIANT] == b, list(pair_on)])
    shared = keys_a.intersection(keys_b)
    if len(shared) == 0:
        raise ValueError(f"variants {a!r} and {b!r} share no {list(pair_on)} keys; nothing to pair")
    in_shared = pd.MultiIndex.from_frame(both[list(pair_on)]).isin(shared)
    kept = both[in_shared]
    return kept[kept[VARIANT] == a], kept[kept[VARIANT] == b], int((~in_shared).sum())


def _require_unique_pairs(table, a, b, pair_on, strata) -> None:
    """An attempt of arm a or b (strata, variant, seed, pairing key, attempt index) must appear once."""
    rows = table[table[VARIANT].isin([a, b])]
    index = [c for c in ("attempt_index", "trial_index") if c in rows.columns]
    if not index:  # attempts of one start cannot be told apart
        return
    key = list(dict.fromkeys([*_strata_present(rows, strata), VARIANT, SEED, *pair_on, *index]))
    repeated = rows.duplicated(key, keep=False)
    if repeated.any():
        first = rows.loc[repeated, key].iloc[0].tolist()
        raise ValueError(
            f"eval outcomes: {int(repeated.sum())} rows repeat an attempt ({', '.join(key)}), e.g. {first}; each "
            "attempt must appear once (drop the duplicates, or select one table, e.g. one Table IV 'column')"
        )


def _gee_risk_difference(
    rows_a: pd.DataFrame,
    rows_b: pd.DataFrame,
    cov_struct: str,
    confidence: float,
) -> tuple[float, float, float, float]:
    """Identity-link binomial GEE of success on arm, clustered by start.

    With an identity link the arm coefficient *is* the risk difference, so its robust (sandwich)
    SE gives the CI directly; no back-transformation is needed.
    """
    import statsmodels.api as sm
    from statsmodels.tools.sm_exceptions import DomainWarning

    y = np.concatenate([binary_outcome(rows_a, OUTCOME), binary_outcome(rows_b, OUTCOME)])
    arm_b = np.concatenate([np.zeros(len(rows_a)), np.ones(len(rows_b))])
    if y[arm_b == 0].mean() in (0.0, 1.0) or y[arm_b == 1].mean() in (0.0, 1.0):
        warnings.warn(
            "GEE risk difference undefined: an arm has success rate 0 or 1 (binomial variance 0)",
            RuntimeWarning,
            stacklevel=4,
        )
        return (float("nan"),) * 4
    groups = pd.factorize(pd.concat([rows_a[STATE], rows_b[STATE]]), sort=True)[0]
    order = np.argsort(groups, kind="stable")
    structures = {"exchangeable": sm.cov_struct.Exchangeable, "independence": sm.cov_struct.Independence}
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
    z = stats.norm.ppf(0.5 + confidence / 2.0)
    return estimate, se, estimate - z * se, estimate + z * se


def _seed_level_rates(rows: pd.DataFrame, variant: str, states: np.ndarray) -> pd.DataFrame:
    """One row per training seed: its equal-weight mean over the shared states of per-state rates."""
    seeds, _, successes, attempts = cell_sums(rows, SEED, STATE, OUTCOME, states, "eval outcomes")
    with np.errstate(invalid="ignore", divide="ignore"):
        cell_rate = successes / attempts
    measured = attempts > 0
    n_states = measured.sum(axis=1)
    incomplete = np.flatnonzero(n_states < states.size)
    if incomplete.size:
        warnings.warn(
            f"variant {variant!r}: training seeds {seeds[incomplete].tolist()} lack attempts on "
            f"{(states.size - n_states[incomplete]).tolist()} of the {states.size} shared starts; their rate "
            "averages the starts they were evaluated on",
            RuntimeWarning,
            stacklevel=4,
        )
    rate = np.where(measured, cell_rate, 0.0).sum(axis=1) / n_states
    return pd.DataFrame({
        "variant": variant, "training_seed": seeds, "successes": successes.sum(axis=1).astype(int),
        "attempts": attempts.sum(axis=1).astype(int), "n_states": n_states, "rate": rate,
    })


@dataclass(frozen=True)
class _SeedLevelTest:
    difference: float
    se: float
    df: float
    lower: float
    upper: float
    p_value: float
    method: str


def _agresti_caffo(rates_a: pd.DataFrame, rates_b: pd.DataFrame, difference: float, confidence: float) -> _SeedLevelTest:
    """Normal interval with Agresti–Caffo (add one success and one failure per arm) binomial SE."""
    variance = 0.0
    for rates in (rates_a, rates_b):
        total = rates["attempts"].sum()
        adjusted = (rates["successes"].sum() + 1.0) / (total + 2.0)
        variance += adjusted * (1.0 - adjusted) / (total + 2.0)
    se = float(np.sqrt(variance))
    z = stats.norm.ppf(0.5 + confidence / 2.0)
    p_value = float(2.0 * stats.norm.sf(abs(difference) / se))
    return _SeedLevelTest(difference, se, float("inf"), difference - z * se, difference + z * se, p_value,
                          "agresti_caffo_normal")


def _seed_level_test(rates_a: pd.DataFrame, rates_b: pd.DataFrame, pairing: str, confidence: float,
                     a: str, b: str) -> _SeedLevelTest:
    """Welch or paired t on the seed-level rates (falls back to Agresti–Caffo when the SE is 0)."""
    if pairing == "label":
        labels_a, labels_b = set(rates_a["training_seed"]), set(rates_b["training_seed"])
        if labels_a != labels_b:
            raise ValueError(
                f"pairing='label' needs the same training_seed labels in both arms; only in {a!r}: "
                f"{sorted(labels_a - labels_b)}, only in {b!r}: {sorted(labels_b - labels_a)}"
            )
        x_a = rates_a.set_index("training_seed")["rate"]
        x_b = rates_b.set_index("training_seed")["rate"].reindex(x_a.index)
        x_a, x_b = x_a.to_numpy(), x_b.to_numpy()
    else:
        x_a, x_b = rates_a["rate"].to_numpy(), rates_b["rate"].to_numpy()
    for name, values in ((a, x_a), (b, x_b)):
        if values.size < 2:
            raise ValueError(
                f"variant {name!r} has {values.size} training seed(s) on the shared starts; a seed-level interval "
                "needs at least 2 per arm (the training seed is the unit of replication)"
            )
    difference = float(x_b.mean() - x_a.mean())
    if pairing == "label":
        se = float(np.std(x_b - x_a, ddof=1) / np.sqrt(x_a.size))
    else:
        se = float(np.sqrt(np.var(x_a, ddof=1) / x_a.size + np.var(x_b, ddof=1) / x_b.size))
    if not se > 1e-12:
        warnings.warn(
            f"{a!r} vs {b!r}: the seed-level rates have zero spread (e.g. every policy at 0 % or 100 %), so "
            "the t interval is undefined; using an Agresti–Caffo normal interval on the pooled counts",
            DegenerateVarianceWarning,
            stacklevel=4,
        )
        return _agresti_caffo(rates_a, rates_b, difference, confidence)
    with warnings.catch_warnings():
        # One constant arm (e.g. every seed at 100 %) makes scipy warn about precision; se > 0 here.
        warnings.filterwarnings("ignore", "Precision loss", RuntimeWarning)
        if pairing == "label":
            test, method = stats.ttest_rel(x_b, x_a), "paired_t"
        else:
            test, method = stats.ttest_ind(x_b, x_a, equal_var=False), "welch_t"
    interval = test.confidence_interval(confidence)
    return _SeedLevelTest(difference, se, float(test.df), float(interval.low), float(interval.high),
                          float(test.pvalue), method)


def _hierarchical_draws(rows_a, rows_b, states, n_resamples, generator):
    """Draws of the seed-mean difference: states resampled jointly, seeds independently within each arm."""
    _, _, successes_a, attempts_a = cell_sums(rows_a, SEED, STATE, OUTCOME, states, "eval outcomes")
    _, _, successes_b, attempts_b = cell_sums(rows_b, SEED, STATE, OUTCOME, states, "eval outcomes")
    state_weights = resample_counts(generator, states.size, n_resamples)
    seed_weights_a = resample_counts(generator, successes_a.shape[0], n_resamples)
    seed_weights_b = resample_counts(generator, successes_b.shape[0], n_resamples)
    arm_b = weighted_rates(successes_b, attempts_b, seed_weights_b, state_weights, "seed_mean")
    arm_a = weighted_rates(successes_a, attempts_a, seed_weights_a, state_weights, "seed_mean")
    draws = arm_b.rates - arm_a.rates
    n_dropped = int((~np.isfinite(draws)).sum())
    warn_dropped(n_dropped, n_resamples, "paired_difference hierarchical bootstrap", stacklevel=5)
    partial = int(((arm_a.dropped_outer + arm_b.dropped_outer) > 0).sum())
    if partial:
        warnings.warn(
            f"paired_difference hierarchical bootstrap: in {partial} of {n_resamples} resamples a drawn seed had "
            "no attempts on the drawn starts and was left out of that resample's mean",
            RuntimeWarning,
            stacklevel=5,
        )
    return draws


def paired_difference(
    table: pd.DataFrame,
    a: str,
    b: str,
    pair_on: Sequence[str] = (STATE,),
    pairing: Literal["unpaired", "label"] = "unpaired",
    secondary: Sequence[str] = ("hierarchical_bootstrap", "gee"),
    resampling: Resampling | None = None,
    cov_struct: Literal["exchangeable", "independence"] = "exchangeable",
    strata: Sequence[str] = STRATUM_COLUMNS,
) -> PairedDifference:
    """Difference in success rate, variant b minus variant a, on shared starts.

    Primary interval: a t interval on the seed-level rates (see the module docstring) — Welch for
    independently trained arms, paired t when ``pairing="label"``.

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes of (at least) variants a and b, one protocol/track/matching, ≥ 2 training seeds
        per arm: columns ``variant``, ``training_seed``, ``start_id`` (the frozen start), ``success`` and
        the ``pair_on`` key.
    a, b : str
        Variant labels in ``variant``.
    pair_on : sequence of str
        Pairing key; must contain ``start_id``. Only rows whose key occurs in both arms are
        used, e.g. ``("start_id", "attempt_index")`` to pair attempts as well as starts.
    pairing : {"unpaired", "label"}
        ``"unpaired"``: Welch's t (arms trained independently). ``"label"``: paired t over training seeds
        with the same ``training_seed`` label in both arms.
    secondary : sequence of {"hierarchical_bootstrap", "gee"}
        Secondary outputs to compute as well (empty for the primary only). Not valid with few seeds.
    resampling : Resampling, optional
        Default ``Resampling()``. ``confidence``: two-sided level of *every* interval, the primary t
        included; ``n_resamples`` and ``rng``: resamples and seed (recorded as ``seed``) of the secondary
        hierarchical bootstrap, a percentile interval (``method="bca"`` is refused).
    cov_struct : {"exchangeable", "independence"}
        Working correlation of the secondary GEE.
    strata : sequence of str
        Columns that must hold a single value within the compared rows.

    Returns
    -------
    PairedDifference

    Raises
    ------
    ValueError
        Unknown variant, a == b, mixed strata, no shared starts, fewer than 2 seeds in an arm, unmatched
        seed labels with ``pairing="label"``, an unknown secondary method, an attempt that appears twice
        (same variant, seed and pairing key), too few resamples for the secondary bootstrap,
        ``resampling.method="bca"``.
    """
    require_columns(table, list(dict.fromkeys([VARIANT, SEED, STATE, OUTCOME, *pair_on])), "eval outcomes")
    pair_on = tuple(pair_on)
    if STATE not in pair_on:
        raise ValueError(f"pair_on {list(pair_on)} must include the state column {STATE!r}")
    check_choice(pairing, PAIRINGS, "pairing")
    secondary = tuple(secondary)
    for method in secondary:
        check_choice(method, tuple(SECONDARY_METHODS), "secondary method")
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "paired_difference")
    confidence, n_resamples = resampling.confidence, resampling.n_resamples
    if "hierarchical_bootstrap" in secondary:
        check_percentile_resamples(n_resamples, confidence, "resampling.n_resamples")
    check_choice(cov_struct, ("exchangeable", "independence"), "cov_struct")
    require_no_missing(table, [VARIANT, SEED, STATE], "eval outcomes")
    _require_unique_pairs(table, a, b, pair_on, strata)
    rows_a, rows_b, n_dropped = _paired_rows(table, a, b, pair_on, strata)
    states = np.sort(pd.unique(pd.concat([rows_a[STATE], rows_b[STATE]])))
    rates_a = _seed_level_rates(rows_a, a, states)
    rates_b = _seed_level_rates(rows_b, b, states)
    primary = _seed_level_test(rates_a, rates_b, pairing, confidence, a, b)

    secondary_rows, draws, seed = [], np.empty(0), None
    if "hierarchical_bootstrap" in secondary:
        generator, seed = resampling.generator_and_seed()
        draws = _hierarchical_draws(rows_a, rows_b, states, n_resamples, generator)
        lower, upper = percentile_bounds(draws, confidence)
        secondary_rows.append({"method": "hierarchical_bootstrap", "difference": primary.difference, "lower": lower,
                               "upper": upper, "se": float(np.nanstd(draws, ddof=1))})
    if "gee" in secondary:
        estimate, se, lower, upper = _gee_risk_difference(rows_a, rows_b, cov_struct, confidence)
        secondary_rows.append({"method": "gee", "difference": estimate, "lower": lower, "upper": upper, "se": se})
    secondary_frame = pd.DataFrame(secondary_rows, columns=["method", "difference", "lower", "upper", "se"])
    secondary_frame["assumption"] = secondary_frame["method"].map(SECONDARY_METHODS)
    return PairedDifference(
        a=a, b=b, rate_a=float(rates_a["rate"].mean()), rate_b=float(rates_b["rate"].mean()),
        difference=primary.difference, lower=primary.lower, upper=primary.upper, method=primary.method,
        se=primary.se, df=primary.df, p_value=primary.p_value,
        sd_seed_a=float(rates_a["rate"].std(ddof=1)), sd_seed_b=float(rates_b["rate"].std(ddof=1)),
        seed_rates=pd.concat([rates_a, rates_b], ignore_index=True), secondary=secondary_frame,
        n_states=int(states.size), n_seeds_a=len(rates_a), n_seeds_b=len(rates_b),
        n_rows_a=len(rows_a), n_rows_b=len(rows_b), n_rows_dropped=n_dropped,
        pairing=pairing, pair_on=pair_on, confidence=confidence, n_resamples=n_resamples, seed=seed, draws=draws,
    )


def non_inferiority(
    table: pd.DataFrame,
    a: str,
    b: str,
    margin: float,
    confidence: float = 0.95,
    method: Literal["t", "bootstrap", "gee"] = "t",
    **paired_kwargs,
) -> NonInferiorityResult:
    """One-sided non-inferiority test of variant b against reference a: is b − a > −margin?

    Parameters
    ----------
    table : pandas.DataFrame
        Eval outcomes (e.g. Protocol B clean track), ≥ 2 training seeds per arm.
    a : str
        Reference variant (e.g. the nominal-only policy V0).
    b : str
        Tested variant (e.g. V3).
    margin : float
        Largest acceptable loss, in probability units, strictly between 0 and 1 (0.05 = 5 pp); Python
        or NumPy number.
    confidence : float
        One-sided level of the lower bound (0.95 → t quantile at 0.95).
    method : {"t", "bootstrap", "gee"}
        ``"t"`` (primary): the seed-level t of :func:`paired_difference` — ``difference − t_{conf, df} · se``
        (the Agresti–Caffo normal fallback when every seed-level rate is identical, e.g. all at 100 %).
        ``"bootstrap"`` / ``"gee"``: the secondary hierarchical bootstrap or GEE, which do not hold their
        level with few seeds (the GEE claims non-inferiority far more often than α; ``data/coverage.parquet``).
    **paired_kwargs
        Passed to :func:`paired_difference` (``pair_on``, ``pairing``, ``resampling``, ...). A given
        ``resampling`` (``n_resamples`` and ``rng`` of the bootstrap) must have ``confidence`` equal to
        ``confidence``; without one, ``Resampling(confidence=confidence)`` is used.

    Returns
    -------
    NonInferiorityResult
        ``method`` names what produced the bound.
    """
    margin = check_margin(margin)
    check_choice(method, ("t", "bootstrap", "gee"), "method")
    confidence = check_confidence(confidence)
    resampling = paired_kwargs.pop("resampling", None)
    if resampling is None:
        resampling = Resampling(confidence=confidence)
    elif resolve_resampling(resampling).confidence != confidence:
        raise ValueError(f"non_inferiority: resampling.confidence={resampling.confidence!r} differs from "
                         f"confidence={confidence!r}, the one-sided level of the bound; give both the same level")
    secondary = {"t": (), "bootstrap": ("hierarchical_bootstrap",), "gee": ("gee",)}[method]
    result = paired_difference(table, a, b, secondary=secondary, resampling=resampling, **paired_kwargs)
    if method == "t":
        difference, se, df = result.difference, result.se, result.df
        quantile = stats.norm.ppf(confidence) if np.isinf(df) else stats.t.ppf(confidence, df)
        lower_bound = difference - quantile * se
        statistic = (difference + margin) / se
        p_value = float(stats.norm.sf(statistic) if np.isinf(df) else stats.t.sf(statistic, df))
        used = result.method
    elif method == "gee":
        row = result.secondary.iloc[0]
        difference, se, df = float(row["difference"]), float(row["se"]), float("inf")
        lower_bound = difference - stats.norm.ppf(confidence) * se
        p_value = float(stats.norm.sf((difference + margin) / se))
        used = "gee"
    else:
        difference, se, df = result.difference, float("nan"), float("nan")
        finite = result.draws[np.isfinite(result.draws)]
        lower_bound = float(np.quantile(finite, 1.0 - confidence))
        p_value = float(np.mean(finite <= -margin))
        used = "hierarchical_bootstrap"
    return NonInferiorityResult(
        a=a, b=b, difference=float(difference), lower_bound=float(lower_bound), margin=margin,
        non_inferior=bool(lower_bound > -margin), p_value=p_value, method=used,
        confidence=confidence, seed=result.seed, se=float(se), df=float(df),
    )


# --------------------------------------------------------------------------- precision floors


@dataclass(frozen=True)
class PrecisionFloor:
    """The seed-level SE of a difference b − a beside the floor the data imply for it.

    With few seeds the sample SD of the seed-level rates (2 df with 3 seeds) can fall well below what the
    binomial noise and the seed × state variation alone put into every seed's rate; those two parts are
    estimated on many degrees of freedom, from the (seed, state) cells. A seed-level rate averages ``k``
    cells ``y_sj = μ + a_s + b_j + (ab)_sj + e_sj``; across seeds (states shared) its variance is
    ``σ²_seed + (σ²_seed×state + σ²_binomial) / k``, and the interaction mean square ``MS_int`` of the
    seeds × states layout (``(s − 1)(k − 1)`` df) estimates ``σ²_seed×state + σ²_binomial``. So
    ``MS_int / k`` is the smallest variance a seed-level rate can have: the *floor*. Flooring each variance
    at it is the usual truncation of a negative variance-component estimate (σ̂²_seed < 0) at zero.

    The variant × state term: the comparison is about the frozen starts. For a claim about states in
    general, the state-to-state spread of the true difference, ``σ²_Δ``, adds ``σ²_Δ / k``; it is estimated
    from the per-state differences of the seed means, minus the seed × state part they carry.

    Attributes
    ----------
    a, b : str
        Variants; the difference is b minus a.
    pairing : str
        ``"unpaired"`` (each arm floored separately, variances added) or ``"label"`` (the floor of the per-label
        differences ``y^b_sj − y^a_sj``).
    difference : float
        ``paired_difference(...).difference`` (probability units).
    se_empirical : float
        The primary SE of :func:`paired_difference` (from the seed-level rates).
    lower, upper : float
        The primary interval of :func:`paired_difference` (``se_empirical`` on ``df``).
    se_binomial : float
        SE the binomial noise of the attempts alone would give (within-cell variances; NaN when every cell
        has one attempt).
    se_floor : float
        SE the seed × state variation (binomial included) alone gives: ``sqrt(Σ_arm MS_int,arm / (k s_arm))``
        (unpaired) or ``sqrt(MS_int,diff / (k s))`` (label).
    se_floored : float
        ``sqrt(Σ_arm max(sd²_arm, MS_int,arm / k) / s_arm)`` (unpaired) or ``sqrt(max(sd²_diff, MS_int,diff / k) / s)``.
    floor_binds : bool
        Some empirical seed-level variance is below its floor (``se_floored > se_empirical``).
    se_population : float
        ``sqrt(se_floored² + σ̂²_Δ / k)``: for a claim about states in general, not the frozen set.
    sd_variant_state : float
        ``σ̂_Δ``, SD over states of the true per-state difference (truncated at 0).
    df : float
        Degrees of freedom of the primary t.
    df_floored, df_population : float
        Welch–Satterthwaite degrees of freedom of the floored and population SE: a variance left at its
        empirical value counts ``n_seeds − 1`` df, one raised to its floor ``(n_seeds − 1)(k − 1)`` (the df
        of ``MS_int``), the variant × state term ``k − 1``.
    lower_floored, upper_floored, lower_population, upper_population : float
        ``difference ± t_{(1+conf)/2, df_floored} × se_floored`` and likewise with ``df_population`` and
        ``se_population``.
    sd_seed : dict
        Empirical SD of the seed-level rates per arm (``"a"``, ``"b"``; ``"difference"`` for label pairing).
    sd_floor : dict
        ``sqrt(MS_int / k)`` per arm (or of the differences): the floor of those SDs.
    n_states, n_seeds_a, n_seeds_b : int
        States evaluated by every seed of both arms (the cells behind the floor), and seeds per arm.
    confidence : float
    """

    a: str
    b: str
    pairing: str
    difference: float
    se_empirical: float
    lower: float
    upper: float
    se_binomial: float
    se_floor: float
    se_floored: float
    floor_binds: bool
    se_population: float
    sd_variant_state: float
    df: float
    df_floored: float
    df_population: float
    lower_floored: float
    upper_floored: float
    lower_population: float
    upper_population: float
    sd_seed: dict
    sd_floor: dict
    n_states: int
    n_seeds_a: int
    n_seeds_b: int
    confidence: float

    def to_frame(self) -> pd.DataFrame:
        """One row in percentage points: ``a, b, pairing, difference_pp, se_empirical_pp, lower_pp, upper_pp,
        se_binomial_pp, se_floor_pp, se_floored_pp, floor_binds, se_population_pp, sd_variant_state_pp, df, lower_floored_pp,
        upper_floored_pp, lower_population_pp, upper_population_pp, sd_seed_*_pp, sd_floor_*_pp, n_states,
        n_seeds_a, n_seeds_b, confidence``."""
        row = {"a": self.a, "b": self.b, "pairing": self.pairing}
        for name in ("difference", "se_empirical", "lower", "upper", "se_binomial", "se_floor", "se_floored"):
            row[f"{name}_pp"] = 100.0 * getattr(self, name)
        row["floor_binds"] = self.floor_binds
        row["se_population_pp"] = 100.0 * self.se_population
        row["sd_variant_state_pp"] = 100.0 * self.sd_variant_state
        row["df"], row["df_floored"], row["df_population"] = self.df, self.df_floored, self.df_population
        for name in ("lower_floored", "upper_floored", "lower_population", "upper_population"):
            row[f"{name}_pp"] = 100.0 * getattr(self, name)
        for arm, value in self.sd_seed.items():
            row[f"sd_seed_{arm}_pp"] = 100.0 * value
        for arm, value in self.sd_floor.items():
            row[f"sd_floor_{arm}_pp"] = 100.0 * value
        row.update(n_states=self.n_states, n_seeds_a=self.n_seeds_a, n_seeds_b=self.n_seeds_b,
                   confidence=self.confidence)
        return pd.DataFrame([row])


def _interaction_mean_square(cells: np.ndarray) -> float:
    """``MS_int`` of a complete seeds × states layout (s, k): residual sum of squares / ((s − 1)(k − 1))."""
    n_seeds, n_states = cells.shape
    residual = cells - cells.mean(axis=1, keepdims=True) - cells.mean(axis=0, keepdims=True) + cells.mean()
    return float((residual**2).sum() / ((n_seeds - 1) * (n_states - 1)))


def _binomial_variance(successes: np.ndarray, attempts: np.ndarray) -> float:
    """Mean over seeds of the binomial variance of a seed's state-mean rate, ``Σ_j s²_sj / m_sj / k²``.

    ``s²_sj = m p̂ (1 − p̂) / (m − 1)`` is the unbiased within-cell variance; NaN when a cell has one attempt.
    """
    if (attempts < 2).any():
        return float("nan")
    rate = successes / attempts
    within = attempts * rate * (1.0 - rate) / (attempts - 1.0)
    return float((within / attempts).sum(axis=1).mean() / attempts.shape[1] ** 2)


def _satterthwaite(parts: Sequence[tuple[float, float]]) -> float:
    """Welch–Satterthwaite df of a sum of variance estimates ``(variance, df)``; inf when the sum is 0."""
    total = sum(v for v, _ in parts)
    denominator = sum(v * v / d for v, d in parts if v > 0)
    return float(total * total / denominator) if denominator > 0 else float("inf")


def precision_floor(
    table: pd.DataFrame,
    a: str,
    b: str,
    pair_on: Sequence[str] = (STATE,),
    pairing: Literal["unpaired", "label"] = "unpaired",
    confidence: float = 0.95,
    strata: Sequence[str] = STRATUM_COLUMNS,
) -> PrecisionFloor:
    """Floored SE of the seed-level difference b − a, and whether the empirical SE is below the floor.

    Parameters are those of :func:`paired_difference` (whose primary result this extends); see
    :class:`PrecisionFloor` for what is computed and why.

    Returns
    -------
    PrecisionFloor

    Raises
    ------
    ValueError
        As :func:`paired_difference`, and when fewer than two states are evaluated by every seed of both arms
        (no seed × state variation to estimate).
    """
    confidence = check_confidence(confidence)
    primary = paired_difference(table, a, b, pair_on=pair_on, pairing=pairing,
                                resampling=Resampling(confidence=confidence), secondary=(), strata=strata)
    rows_a, rows_b, _ = _paired_rows(table, a, b, tuple(pair_on), strata)
    states = np.sort(pd.unique(pd.concat([rows_a[STATE], rows_b[STATE]])))
    seeds_a, _, x_a, n_a = cell_sums(rows_a, SEED, STATE, OUTCOME, states, "eval outcomes")
    seeds_b, _, x_b, n_b = cell_sums(rows_b, SEED, STATE, OUTCOME, states, "eval outcomes")
    complete = (n_a > 0).all(axis=0) & (n_b > 0).all(axis=0)
    if complete.sum() < 2:
        raise ValueError(f"{a!r} vs {b!r}: {int(complete.sum())} start(s) evaluated by every seed of both arms; the "
                         "seed x state floor needs at least 2")
    x_a, n_a, x_b, n_b = x_a[:, complete], n_a[:, complete], x_b[:, complete], n_b[:, complete]
    y_a, y_b = x_a / n_a, x_b / n_b
    k = int(complete.sum())
    binomial = {"a": _binomial_variance(x_a, n_a), "b": _binomial_variance(x_b, n_b)}
    if pairing == "label":
        order_b = pd.Index(seeds_b).get_indexer(seeds_a)
        cells = y_b[order_b] - y_a
        floor_var = _interaction_mean_square(cells) / k
        seed_rates = primary.seed_rates.pivot(index=SEED, columns=VARIANT, values="rate")
        diffs = (seed_rates[b] - seed_rates[a]).to_numpy()
        empirical_var = float(np.var(diffs, ddof=1))
        n_seeds = diffs.size
        se_floor = np.sqrt(floor_var / n_seeds)
        se_floored = np.sqrt(max(empirical_var, floor_var) / n_seeds)
        parts = [(se_floored**2, (n_seeds - 1) * (k - 1) if empirical_var < floor_var else n_seeds - 1)]
        se_binomial = np.sqrt((binomial["a"] + binomial["b"]) / n_seeds)
        binds = empirical_var < floor_var
        state_ms = n_seeds * float(np.var(cells.mean(axis=0), ddof=1))
        variant_state_var = max(0.0, (state_ms - _interaction_mean_square(cells)) / n_seeds)
        sd_seed, sd_floor = {"difference": float(np.sqrt(empirical_var))}, {"difference": float(np.sqrt(floor_var))}
    else:
        sd_seed, sd_floor, floored, floors, binds = {}, {}, 0.0, 0.0, False
        se_binomial_sq, parts = 0.0, []
        per_state = []
        for arm, cells, variant in (("a", y_a, a), ("b", y_b, b)):
            rates = primary.seed_rates.loc[primary.seed_rates["variant"] == variant, "rate"].to_numpy()
            empirical_var = float(np.var(rates, ddof=1))
            ms_int = _interaction_mean_square(cells)
            floor_var = ms_int / k
            n_seeds = rates.size
            floored += max(empirical_var, floor_var) / n_seeds
            parts.append((max(empirical_var, floor_var) / n_seeds,
                          (n_seeds - 1) * (k - 1) if empirical_var < floor_var else n_seeds - 1))
            floors += floor_var / n_seeds
            se_binomial_sq += binomial[arm] / n_seeds
            binds = binds or empirical_var < floor_var
            sd_seed[arm], sd_floor[arm] = float(np.sqrt(empirical_var)), float(np.sqrt(floor_var))
            per_state.append((cells.mean(axis=0), ms_int / cells.shape[0]))
        se_floor, se_floored, se_binomial = np.sqrt(floors), np.sqrt(floored), np.sqrt(se_binomial_sq)
        state_difference = per_state[1][0] - per_state[0][0]
        variant_state_var = max(0.0, float(np.var(state_difference, ddof=1)) - per_state[0][1] - per_state[1][1])
    se_population = float(np.sqrt(se_floored**2 + variant_state_var / k))
    df, df_floored = primary.df, _satterthwaite(parts)
    df_population = _satterthwaite([*parts, (variant_state_var / k, k - 1)])
    if primary.method == "agresti_caffo_normal":  # zero seed spread: the primary is a normal interval
        df_floored = df_population = float("inf")

    def quantile(degrees: float) -> float:
        level = 0.5 + confidence / 2.0
        return float(stats.norm.ppf(level) if np.isinf(degrees) else stats.t.ppf(level, degrees))

    se_floored = max(se_floored, primary.se)
    difference = primary.difference
    return PrecisionFloor(
        a=a, b=b, pairing=pairing, difference=difference, se_empirical=primary.se, lower=primary.lower,
        upper=primary.upper, se_binomial=float(se_binomial),
        se_floor=float(se_floor), se_floored=float(se_floored), floor_binds=bool(binds),
        se_population=se_population, sd_variant_state=float(np.sqrt(variant_state_var)), df=df,
        df_floored=df_floored, df_population=df_population,
        lower_floored=float(difference - quantile(df_floored) * se_floored),
        upper_floored=float(difference + quantile(df_floored) * se_floored),
        lower_population=float(difference - quantile(df_population) * se_population),
        upper_population=float(difference + quantile(df_population) * se_population),
        sd_seed=sd_seed, sd_floor=sd_floor, n_states=k, n_seeds_a=len(seeds_a), n_seeds_b=len(seeds_b),
        confidence=confidence,
    )
