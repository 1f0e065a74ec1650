"""Monte-Carlo coverage of the package's intervals and tests under stated generative models.

Each function simulates data from a model whose truth is known, runs the package's own estimator on every
replicate and returns a tidy frame of measured coverage (or false-rejection rate / power) with its
Monte-Carlo standard error ``sqrt(r (1 − r) / n_replicates)``. ``benchmarks/bench_coverage.py`` runs them
at full size and ships the table as ``data/coverage.parquet``; the tests run them reduced.

* :func:`adaptive_coverage_simulation` — Wilson peeked at the 5/15/30 ladder versus the two confidence
  sequences (one state, Bernoulli trials).
* :func:`comparison_error_rates` — :func:`~kintsugi_stats.comparisons.paired_difference` (Welch t on
  seed-level rates, and the secondary hierarchical bootstrap and GEE) and ``non_inferiority`` with 3
  independently trained seeds per arm; :func:`paired_label_error_rates` — the paired t when seeds are
  paired by label.
* :func:`ladder_estimand_coverage` — :func:`~kintsugi_stats.bootstrap.state_bootstrap_ci` under the
  adaptive ladder, per estimand (Rao–Blackwellised first stage, first stage, state mean, pooled): coverage,
  bias and mean width; :func:`resampling_unit_coverage` — the
  unit of resampling on clustered data.
* :func:`efficiency_ratio_coverage` — the R_q intervals of :func:`~kintsugi_stats.efficiency.efficiency_ratio`
  (shared starts, a seed random effect): coverage, the share of unbounded seed-aware intervals and the
  coverage of the bounded ones, and the share of replications whose point R_q is censored.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from kintsugi_stats.bootstrap import state_bootstrap_ci
from kintsugi_stats.comparisons import non_inferiority, paired_difference, precision_floor
from kintsugi_stats.efficiency import SEED_T_METHOD, efficiency_ratio
from kintsugi_stats.intervals import WILSON_Z, wilson_interval
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.sequences import hedged_log_capital, log_mixture_martingale
from kintsugi_stats.tables import required_columns
from kintsugi_stats.validation import (
    check_alpha,
    check_budget_axis,
    check_ladder_budgets,
    check_positive_int,
    check_tau,
)

__all__ = [
    "COVERAGE_COLUMNS",
    "adaptive_coverage_simulation",
    "mc_standard_error",
    "simulate_eval_outcomes",
    "comparison_error_rates",
    "paired_label_error_rates",
    "efficiency_ratio_coverage",
    "ladder_estimand_coverage",
    "precision_floor_error_rates",
    "resampling_unit_coverage",
    "wilson_ladder_coverage",
    "coverage_table",
]


def mc_standard_error(rate: ArrayLike, n_replicates: ArrayLike) -> np.ndarray:
    """Monte-Carlo standard error of a simulated proportion: ``sqrt(r (1 − r) / n)``."""
    rate = np.asarray(rate, dtype=float)
    return np.sqrt(rate * (1.0 - rate) / np.asarray(n_replicates, dtype=float))


def adaptive_coverage_simulation(
    p_values: ArrayLike = (0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7, 0.9),
    n_replicates: int = 4000,
    budgets: tuple[int, ...] = LADDER_BUDGETS,
    tau: float = TAU,
    alpha: float = 0.05,
    z: float = WILSON_Z,
    seed: int = 20260101,
    truncation: float = 0.5,
) -> pd.DataFrame:
    """Coverage of Wilson intervals and confidence sequences under adaptive stopping.

    For each true p, simulate ``n_replicates`` independent states with ``budgets[-1]`` Bernoulli(p)
    continuations each, and stop each state by a threshold rule on τ:

    * ``"wilson_ladder"``: the paper's ladder — look at the Wilson interval after ``budgets[0]``,
      ``budgets[1]``, ... trials and stop at the first look where the status is not "unresolved";
    * ``"beta_binomial_cs"`` / ``"betting_cs"``: the anytime ladder — look after *every* trial and stop
      as soon as the sequence (running intersection) excludes τ.

    Parameters
    ----------
    p_values : array_like of float
        True recoverabilities in (0, 1).
    n_replicates : int
        Simulated states per p.
    budgets : tuple of int
        The Wilson ladder's looks (total trials); the last is every method's maximum.
    tau, alpha, z : float
        Threshold, CS miscoverage level, Wilson critical value.
    seed : int
        Seed of the :class:`numpy.random.SeedSequence`; one child stream per p.
    truncation : float
        Bet truncation of the betting CS.

    Returns
    -------
    DataFrame
        One row per (p, method): ``p``, ``method``, ``coverage_at_stop`` (the bound reported when the
        state stops contains p), ``uniform_coverage`` (every bound looked at, up to the last budget,
        contains p), ``mean_trials`` (trials used at stopping), ``n_replicates``, ``seed``.

    Notes
    -----
    A sequence bound excludes p exactly when the sequence's test martingale at p has crossed 1/α, so
    coverage of the sequences is evaluated at p itself (no grid): M_n(p) for the mixture,
    K_t(p) from :func:`hedged_log_capital` for betting. Stopping uses the same martingales at τ.
    """
    p_values = np.atleast_1d(np.asarray(p_values, dtype=float))
    if np.any((p_values <= 0) | (p_values >= 1)):
        raise ValueError("p_values must lie strictly inside (0, 1)")
    budgets = check_ladder_budgets(budgets)
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    tau, alpha = check_tau(tau), check_alpha(alpha)
    n_max = budgets[-1]
    log_threshold = np.log(1 / alpha)
    looks = np.asarray(budgets) - 1
    streams = np.random.SeedSequence(seed).spawn(len(p_values))
    rows = []
    for p, stream in zip(p_values, streams):
        rng = np.random.default_rng(stream)
        x = (rng.random((n_replicates, n_max)) < p).astype(np.int64)
        k = np.cumsum(x, axis=1)
        n = np.broadcast_to(np.arange(1, n_max + 1), k.shape)

        # Wilson ladder: bounds at the looks only.
        lo, up = wilson_interval(k[:, looks], n[:, looks], z=z)
        resolved = (up < tau) | (lo >= tau)
        resolved[:, -1] = True
        stop = np.argmax(resolved, axis=1)
        covered = (lo <= p) & (p <= up)
        rows.append(
            _coverage_row(p, "wilson_ladder", covered[np.arange(n_replicates), stop], covered.all(axis=1),
                          np.asarray(budgets)[stop])
        )

        # Sequences: excluded-at-time-t indicators at p and at τ, every trial a look.
        bb_excl_p = log_mixture_martingale(k, n, p) >= log_threshold
        bb_excl_tau = log_mixture_martingale(k, n, tau) >= log_threshold
        capital = hedged_log_capital(x, np.array([p, tau]), alpha=alpha, truncation=truncation)
        for method, excl_p, excl_tau in (
            ("beta_binomial_cs", bb_excl_p, bb_excl_tau),
            ("betting_cs", capital[..., 0] >= log_threshold, capital[..., 1] >= log_threshold),
        ):
            ever_excl_p = np.logical_or.accumulate(excl_p, axis=1)  # running intersection
            stop_flags = excl_tau.copy()
            stop_flags[:, -1] = True
            stop = np.argmax(stop_flags, axis=1)
            rows.append(
                _coverage_row(p, method, ~ever_excl_p[np.arange(n_replicates), stop], ~ever_excl_p[:, -1],
                              stop + 1)
            )
    out = pd.DataFrame(rows)
    out["n_replicates"] = n_replicates
    out["seed"] = seed
    return out


def _coverage_row(p: float, method: str, covered_at_stop, covered_always, trials_used) -> dict:
    return {
        "p": float(p),
        "method": method,
        "coverage_at_stop": float(np.mean(covered_at_stop)),
        "uniform_coverage": float(np.mean(covered_always)),
        "mean_trials": float(np.mean(trials_used)),
    }


# --------------------------------------------------------------------------- shared table layout

#: Columns of a coverage table (schema ``coverage`` in :mod:`kintsugi_stats.table_specs`).
COVERAGE_COLUMNS = required_columns("coverage")
#: Metrics: error rates should be ≤ nominal, coverage ≥ nominal; power is reported without a verdict.
ERROR_METRICS = ("false_rejection_rate", "false_claim_rate")


def _verdict(metric: str, rate: float, nominal: float, mc_se: float) -> str:
    """``"holds"`` / ``"fails"`` within 2 Monte-Carlo SE of the nominal level; ``""`` for power and bias."""
    slack = 2.0 * max(mc_se, 1e-12)
    if metric in ERROR_METRICS:
        return "holds" if rate <= nominal + slack else "fails"
    if metric.startswith("coverage"):
        return "holds" if rate >= nominal - slack else "fails"
    return ""


def _row(check, function, method, role, model, setting, metric, nominal, hits, seed) -> dict:
    hits = np.asarray(hits, dtype=float)
    hits = hits[np.isfinite(hits)]
    rate = float(hits.mean()) if hits.size else float("nan")
    mc_se = float(mc_standard_error(rate, hits.size)) if hits.size else float("nan")
    return {
        "check": check, "function": function, "method": method, "role": role, "model": model, "setting": setting,
        "metric": metric, "nominal": float(nominal), "rate": rate, "mc_se": mc_se, "n_replicates": int(hits.size),
        "verdict": _verdict(metric, rate, nominal, mc_se), "seed": int(seed),
    }


# --------------------------------------------------------------------------- comparisons with few seeds

COMPARISON_MODEL = (
    "per replicate: {n_states} shared starts with p_j ~ U(0.3, 0.6); arm b adds the true difference; each "
    "training seed adds u ~ N(0, sigma_seed^2) on the rate scale; {attempts} Bernoulli attempts per start "
    "and seed; {n_seeds} seeds per arm, trained independently"
)


def simulate_eval_outcomes(
    rng: np.random.Generator,
    true_difference: float,
    sigma_seed: float,
    n_seeds: int = 3,
    n_states: int = 90,
    attempts: int = 5,
    pair_correlation: float = 0.0,
) -> pd.DataFrame:
    """One eval-outcome table of arms ``"a"`` and ``"b"`` under :data:`COMPARISON_MODEL`.

    Rates are clipped to [0, 1]; with p_j in [0.3, 0.6], |difference| ≤ 0.15 and sigma_seed ≤ 0.1 a rate
    leaves [0, 1] only beyond 3 SD, so the true difference of the expected seed-mean rates equals
    ``true_difference`` to within 0.1 pp.

    Parameters
    ----------
    pair_correlation : float
        Correlation ρ in [0, 1) of the seed effects of seed ``s`` in arm a and seed ``s`` in arm b (seeds
        paired by label, :data:`PAIRED_MODEL`): ``u = sqrt(1 − ρ) e_arm,s + sqrt(ρ) w_s``, each of ``e`` and
        ``w`` ~ N(0, sigma_seed²), so every u keeps variance sigma_seed². 0 (default) draws exactly the
        independent seeds of :data:`COMPARISON_MODEL`.

    Returns
    -------
    pandas.DataFrame
        Columns ``variant, training_seed, start_id, attempt_index, success``; one row per attempt.
    """
    state_p = rng.uniform(0.3, 0.6, n_states)
    shift = np.array([0.0, true_difference])[:, None, None]
    seed_effect = rng.normal(0.0, sigma_seed, (2, n_seeds))[:, :, None]
    if not 0.0 <= pair_correlation < 1.0:
        raise ValueError(f"pair_correlation must lie in [0, 1), got {pair_correlation!r}")
    if pair_correlation > 0.0:  # drawn after the independent part, so rho = 0 keeps the old stream
        shared = rng.normal(0.0, sigma_seed, n_seeds)[None, :, None]
        seed_effect = np.sqrt(1.0 - pair_correlation) * seed_effect + np.sqrt(pair_correlation) * shared
    p = np.clip(state_p[None, None, :] + shift + seed_effect, 0.0, 1.0)  # (arm, seed, state)
    success = rng.random((2, n_seeds, n_states, attempts)) < p[..., None]
    arm, seed, state, attempt = np.meshgrid(
        np.arange(2), np.arange(n_seeds), np.arange(n_states), np.arange(attempts), indexing="ij"
    )
    return pd.DataFrame({
        "variant": np.array(["a", "b"])[arm.ravel()],
        "training_seed": seed.ravel(),
        "start_id": state.ravel(),
        "attempt_index": attempt.ravel(),
        "success": success.ravel(),
    })


def comparison_error_rates(
    sigma_seeds: ArrayLike = (0.05, 0.10),
    n_seeds: int = 3,
    n_states: int = 90,
    attempts: int = 5,
    power_difference: float = 0.15,
    margin: float = 0.05,
    alpha: float = 0.05,
    n_replicates: int = 400,
    n_replicates_secondary: int = 60,
    n_resamples: int = 1_000,
    secondary: tuple[str, ...] = ("hierarchical_bootstrap", "gee"),
    seed: int = 20260110,
) -> pd.DataFrame:
    """False-rejection rate, coverage and power of :func:`paired_difference` / :func:`non_inferiority`.

    For each ``sigma_seed``: under the null (difference 0) the rate at which the two-sided (1 − α) interval
    excludes 0 (≤ α if the level holds) and its coverage of 0; at ``power_difference`` the rejection rate
    (power); at a true difference of −``margin`` (the non-inferiority null's boundary) the rate of claiming
    non-inferiority (≤ α if the level holds). The primary seed-level t runs on ``n_replicates`` tables,
    each secondary method on the first ``n_replicates_secondary`` of them.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`.
    """
    alpha = check_alpha(alpha)
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    n_secondary = min(int(n_replicates_secondary), n_replicates)
    model = COMPARISON_MODEL.format(n_states=n_states, attempts=attempts, n_seeds=n_seeds)
    confidence = 1.0 - alpha
    rows = []
    streams = np.random.SeedSequence(seed).spawn(len(np.atleast_1d(sigma_seeds)))
    for sigma, stream in zip(np.atleast_1d(sigma_seeds).astype(float), streams):
        null_rng, power_rng, ni_rng = (np.random.default_rng(s) for s in stream.spawn(3))
        setting = f"sigma_seed={sigma:.2f}, seeds/arm={n_seeds}"
        hits = {"primary_reject": [], "primary_cover": [], "power": []}
        for name in secondary:
            hits[f"{name}_reject"], hits[f"{name}_cover"], hits[f"{name}_power"] = [], [], []
        for replicate in range(n_replicates):
            use_secondary = secondary if replicate < n_secondary else ()
            for kind, rng, delta in (("null", null_rng, 0.0), ("power", power_rng, power_difference)):
                table = simulate_eval_outcomes(rng, delta, sigma, n_seeds, n_states, attempts)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = paired_difference(
                        table, "a", "b", secondary=use_secondary, strata=(),
                        resampling=Resampling(n_resamples=n_resamples, confidence=confidence, rng=rng.integers(2**32)),
                    )
                excludes_zero = not (result.lower <= 0.0 <= result.upper)
                if kind == "null":
                    hits["primary_reject"].append(excludes_zero)
                    hits["primary_cover"].append(not excludes_zero)
                else:
                    hits["power"].append(excludes_zero)
                for name in use_secondary:
                    low, high = result.secondary_interval(name)
                    sec_excludes = not (low <= 0.0 <= high) if np.isfinite(low) else np.nan
                    if kind == "null":
                        hits[f"{name}_reject"].append(sec_excludes)
                        hits[f"{name}_cover"].append(np.nan if np.isnan(sec_excludes) else 1.0 - sec_excludes)
                    else:
                        hits[f"{name}_power"].append(sec_excludes)
        check = "paired_difference: two-sided test of no difference"
        rows.append(_row(check, "paired_difference", "welch_t", "primary", model, f"{setting}, difference=0",
                         "false_rejection_rate", alpha, hits["primary_reject"], seed))
        rows.append(_row(check, "paired_difference", "welch_t", "primary", model, f"{setting}, difference=0",
                         "coverage", confidence, hits["primary_cover"], seed))
        rows.append(_row(check, "paired_difference", "welch_t", "primary", model,
                         f"{setting}, difference={power_difference:.2f}", "power", np.nan, hits["power"], seed))
        for name in secondary:
            rows.append(_row(check, "paired_difference", name, "secondary", model, f"{setting}, difference=0",
                             "false_rejection_rate", alpha, hits[f"{name}_reject"], seed))
            rows.append(_row(check, "paired_difference", name, "secondary", model, f"{setting}, difference=0",
                             "coverage", confidence, hits[f"{name}_cover"], seed))
            rows.append(_row(check, "paired_difference", name, "secondary", model,
                             f"{setting}, difference={power_difference:.2f}", "power", np.nan,
                             hits[f"{name}_power"], seed))

        claims = {"t": []}
        ni_methods = {"hierarchical_bootstrap": "bootstrap", "gee": "gee"}
        for name in secondary:
            claims[ni_methods[name]] = []
        for replicate in range(n_replicates):
            table = simulate_eval_outcomes(ni_rng, -margin, sigma, n_seeds, n_states, attempts)
            methods = claims if replicate < n_secondary else {"t": None}
            for method in methods:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    outcome = non_inferiority(
                        table, "a", "b", margin=margin, confidence=confidence, method=method, strata=(),
                        resampling=Resampling(n_resamples=n_resamples, confidence=confidence,
                                              rng=int(ni_rng.integers(2**32))),
                    )
                claims[method].append(outcome.non_inferior)
        check = f"non_inferiority: one-sided test at margin {margin:.2f}"
        setting_ni = f"{setting}, difference=-{margin:.2f} (null boundary)"
        rows.append(_row(check, "non_inferiority", "welch_t", "primary", model, setting_ni, "false_claim_rate",
                         alpha, claims["t"], seed))
        for name in secondary:
            rows.append(_row(check, "non_inferiority", name, "secondary", model, setting_ni, "false_claim_rate",
                             alpha, claims[ni_methods[name]], seed))
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


FLOOR_MODEL = (
    "per replicate: {n_states} shared starts with p_j ~ U(0.3, 0.6); arm b adds the true difference plus a "
    "per-start term delta_j ~ N(0, variant_state_sd^2) (the variant x state variation; the difference over "
    "states in general is the true difference, over the frozen starts it is that plus mean_j delta_j); each "
    "training seed adds u ~ N(0, sigma_seed^2) on the rate scale; {attempts} Bernoulli attempts per start and "
    "seed; {n_seeds} seeds per arm, trained independently"
)


def _simulate_state_effects(rng, true_difference, sigma_seed, variant_state_sd, n_seeds, n_states, attempts):
    """One eval table of arms a and b under :data:`FLOOR_MODEL`; columns as :func:`simulate_eval_outcomes`."""
    state_p = rng.uniform(0.3, 0.6, n_states)
    delta = rng.normal(0.0, variant_state_sd, n_states) if variant_state_sd > 0 else np.zeros(n_states)
    shift = np.stack([np.zeros(n_states), true_difference + delta])[:, None, :]
    seed_effect = rng.normal(0.0, sigma_seed, (2, n_seeds))[:, :, None] if sigma_seed > 0 else np.zeros((2, n_seeds, 1))
    p = np.clip(state_p[None, None, :] + shift + seed_effect, 0.0, 1.0)
    success = rng.random((2, n_seeds, n_states, attempts)) < p[..., None]
    arm, seed, state, attempt = np.meshgrid(np.arange(2), np.arange(n_seeds), np.arange(n_states),
                                            np.arange(attempts), indexing="ij")
    return pd.DataFrame({"variant": np.array(["a", "b"])[arm.ravel()], "training_seed": seed.ravel(),
                         "start_id": state.ravel(), "attempt_index": attempt.ravel(), "success": success.ravel()})


def precision_floor_error_rates(
    settings: tuple[tuple[float, float], ...] = ((0.0, 0.0), (0.02, 0.0), (0.0, 0.20)),
    n_seeds: int = 3,
    n_states: int = 90,
    attempts: int = 5,
    power_difference: float = 0.10,
    alpha: float = 0.05,
    n_replicates: int = 300,
    seed: int = 20260115,
) -> pd.DataFrame:
    """False rejections and power of Welch's t with the empirical, the floored and the population SE.

    :func:`~kintsugi_stats.comparisons.precision_floor` under :data:`FLOOR_MODEL`, for each
    ``(sigma_seed, variant_state_sd)`` in ``settings``. Null: the true difference over states in general is
    0, and the rate at which each interval excludes 0 is counted — for the frozen-set intervals (empirical
    and floored SE) that is a false claim *about states in general* whenever ``variant_state_sd > 0``; the
    population interval adds the variant × state term. Power: the same at ``power_difference`` (no
    variant × state term).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`; metrics ``false_rejection_rate`` and ``power``.
    """
    alpha = check_alpha(alpha)
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    confidence = 1.0 - alpha
    model = FLOOR_MODEL.format(n_states=n_states, attempts=attempts, n_seeds=n_seeds)
    check = "paired_difference with precision floors: two-sided test of no difference over states in general"
    methods = (("welch_t", "primary", ""), ("welch_t, floored SE (binomial + seed x state)", "secondary", "_floored"),
               ("welch_t, population SE (floored + variant x state)", "secondary", "_population"))
    rows = []
    streams = np.random.SeedSequence(seed).spawn(len(settings))
    for (sigma, spread), stream in zip(settings, streams):
        null_rng, power_rng = (np.random.default_rng(s) for s in stream.spawn(2))
        setting = f"sigma_seed={sigma:.2f}, variant_state_sd={spread:.2f}, seeds/arm={n_seeds}"
        hits = {(name, kind): [] for name, _, _ in methods for kind in ("null", "power")}
        for _ in range(n_replicates):
            for kind, rng, delta, vs in (("null", null_rng, 0.0, spread), ("power", power_rng, power_difference, 0.0)):
                table = _simulate_state_effects(rng, delta, sigma, vs, n_seeds, n_states, attempts)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    floor = precision_floor(table, "a", "b", pair_on=("start_id", "attempt_index"),
                                            confidence=confidence, strata=())
                for name, _, bounds in methods:
                    lower, upper = (getattr(floor, f"{end}{bounds}") for end in ("lower", "upper"))
                    hits[(name, kind)].append(not (lower <= 0.0 <= upper))
        for name, role, _ in methods:
            rows.append(_row(check, "precision_floor", name, role, model, f"{setting}, difference=0",
                             "false_rejection_rate", alpha, hits[(name, "null")], seed))
            rows.append(_row(check, "precision_floor", name, role, model,
                             f"{setting}, difference={power_difference:.2f}", "power", np.nan,
                             hits[(name, "power")], seed))
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


PAIRED_MODEL = (
    "per replicate: {n_states} shared starts with p_j ~ U(0.3, 0.6); arm b adds the true difference; training "
    "seed s of arm a and seed s of arm b are paired by label and share part of their effect: u_arm,s = "
    "sqrt(1 - rho) e_arm,s + sqrt(rho) w_s, e and w ~ N(0, sigma_seed^2), rho = {rho:g}, on the rate scale; "
    "{attempts} Bernoulli attempts per start and seed; {n_seeds} seed pairs"
)


def paired_label_error_rates(
    sigma_seeds: ArrayLike = (0.05, 0.10),
    pair_correlation: float = 0.5,
    n_seeds: int = 3,
    n_states: int = 90,
    attempts: int = 5,
    power_difference: float = 0.15,
    alpha: float = 0.05,
    n_replicates: int = 400,
    seed: int = 20260113,
) -> pd.DataFrame:
    """False-rejection rate, coverage and power of :func:`paired_difference` with ``pairing="label"``.

    Seeds are paired by label (:data:`PAIRED_MODEL`); the primary interval is then the paired t on the
    per-pair differences of seed-level rates, ``n_pairs − 1`` degrees of freedom. Under the null
    (difference 0): the rate at which the two-sided (1 − α) interval excludes 0 (≤ α if the level holds)
    and its coverage of 0; at ``power_difference``: the rejection rate. Welch's t on the same tables
    (ignoring the pairing) is reported as a secondary row for comparison: with positively correlated pairs
    it is conservative and less powerful.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`.
    """
    alpha = check_alpha(alpha)
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    confidence = 1.0 - alpha
    model = PAIRED_MODEL.format(n_states=n_states, attempts=attempts, n_seeds=n_seeds, rho=pair_correlation)
    check = "paired_difference (seeds paired by label): two-sided test of no difference"
    rows = []
    streams = np.random.SeedSequence(seed).spawn(len(np.atleast_1d(sigma_seeds)))
    for sigma, stream in zip(np.atleast_1d(sigma_seeds).astype(float), streams):
        null_rng, power_rng = (np.random.default_rng(s) for s in stream.spawn(2))
        setting = f"sigma_seed={sigma:.2f}, rho={pair_correlation:g}, seed pairs={n_seeds}"
        hits = {(method, kind): [] for method in ("paired_t", "welch_t") for kind in ("null", "power")}
        for _ in range(n_replicates):
            for kind, rng, delta in (("null", null_rng, 0.0), ("power", power_rng, power_difference)):
                table = simulate_eval_outcomes(rng, delta, sigma, n_seeds, n_states, attempts,
                                               pair_correlation=pair_correlation)
                for pairing, method in (("label", "paired_t"), ("unpaired", "welch_t")):
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        result = paired_difference(table, "a", "b", pairing=pairing, secondary=(), strata=(),
                                                   resampling=Resampling(confidence=confidence))
                    hits[(method, kind)].append(not (result.lower <= 0.0 <= result.upper))
        for method, role in (("paired_t", "primary"), ("welch_t", "secondary")):
            null = np.asarray(hits[(method, "null")], dtype=float)
            rows += [
                _row(check, "paired_difference", method, role, model, f"{setting}, difference=0",
                     "false_rejection_rate", alpha, null, seed),
                _row(check, "paired_difference", method, role, model, f"{setting}, difference=0", "coverage",
                     confidence, 1.0 - null, seed),
                _row(check, "paired_difference", method, role, model,
                     f"{setting}, difference={power_difference:.2f}", "power", np.nan, hits[(method, "power")], seed),
            ]
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


# --------------------------------------------------------------------------- data efficiency R_q

EFFICIENCY_MODEL = (
    "per replicate: {n_starts} evaluation starts shared by every budget and both curves; for curve v at budget "
    "B, trained policy (seed) s and start j: logit p = logit(m_v(B)) + d_j + u_v,B,s, d_j ~ N(0, {start_sd:g}^2) "
    "(shared), u ~ N(0, sigma_seed^2) on the logit scale (each budget's policies trained separately); "
    "{n_seeds} seeds per budget, {attempts} attempts per start and policy; budgets {budgets}, m_uniform = "
    "{m_uniform}, m_targeted = {m_targeted}; q = {q:g}; truth: R_q of the population-mean curves "
    "E[expit(logit m + N(0, start_sd^2 + sigma_seed^2))] (Gauss-Hermite)"
)


def efficiency_ratio_coverage(
    sigma_seeds: ArrayLike = (0.0, 0.25, 0.5),
    budgets: tuple[float, ...] = (0.25, 0.5, 1.0, 1.5),
    median_uniform: tuple[float, ...] = (0.12, 0.22, 0.31, 0.42),
    median_targeted: tuple[float, ...] = (0.18, 0.32, 0.40, 0.46),
    q: float = 0.34,
    n_starts: int = 90,
    n_seeds: int = 3,
    attempts: int = 5,
    start_sd: float = 0.5,
    n_replicates: int = 300,
    n_resamples: int = 1_000,
    confidence: float = 0.95,
    seed: int = 20260114,
) -> pd.DataFrame:
    """Coverage of the true R_q by the :func:`efficiency_ratio` bootstrap CI, and the share of censoring.

    Simulates :data:`EFFICIENCY_MODEL` (one eval-outcome table per curve and budget, starts shared) and runs
    ``efficiency_ratio`` with outcome tables (start weights shared by all budgets and both curves, seeds
    resampled within each budget). The truth is ``R_q`` of the population-mean success curves, each point
    ``E[expit(logit m_v(B) + Z)]`` with ``Z ~ N(0, start_sd² + sigma_seed²)`` (80-point Gauss–Hermite), on the
    same piecewise-linear interpolation as the estimator.

    Rows per ``sigma_seed``: ``coverage`` (share of replications whose CI contains the true R_q; an
    unbounded interval — lower bound 0 or upper bound +inf — contains it trivially and counts here),
    for the seed-aware interval ``unbounded_share`` (share of replications whose interval is unbounded) and
    ``coverage_bounded`` (coverage among the bounded ones only), and ``censored_share`` (share of
    replications whose point R_q is censored — either curve left-censored or never reaching q — and so
    reported as NaN).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`.
    """
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    budgets_array = check_budget_axis(budgets, "budgets")
    medians = {"uniform": np.asarray(median_uniform, float), "targeted": np.asarray(median_targeted, float)}
    for name, values in medians.items():
        if values.shape != budgets_array.shape or np.any((values <= 0) | (values >= 1)):
            raise ValueError(f"median_{name} must give one rate strictly inside (0, 1) per budget, got {values.tolist()}")
    logit = {name: np.log(v / (1.0 - v)) for name, v in medians.items()}
    model = EFFICIENCY_MODEL.format(
        n_starts=n_starts, start_sd=start_sd, n_seeds=n_seeds, attempts=attempts,
        budgets="/".join(f"{b:g}" for b in budgets_array), m_uniform="/".join(f"{v:g}" for v in medians["uniform"]),
        m_targeted="/".join(f"{v:g}" for v in medians["targeted"]), q=q,
    )
    check = f"efficiency_ratio: bootstrap CI of R_q at q = {q:g}"
    seed_check = f"efficiency_ratio: seed-aware CI of R_q at q = {q:g}"
    rows, seed_rows = [], []
    seed_labels = np.repeat(np.arange(n_seeds), n_starts * attempts)
    start_labels = np.tile(np.repeat(np.arange(n_starts), attempts), n_seeds)
    streams = np.random.SeedSequence(seed).spawn(len(np.atleast_1d(sigma_seeds)))
    for sigma, stream in zip(np.atleast_1d(sigma_seeds).astype(float), streams):
        rng = np.random.default_rng(stream)
        total_sd = float(np.hypot(start_sd, sigma))
        truth_curves = {name: np.array([_population_mean_logit_normal(mu, total_sd) for mu in logit[name]])
                        for name in logit}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            truth = efficiency_ratio(budgets_array, truth_curves["uniform"], budgets_array, truth_curves["targeted"],
                                     q).ratio
        if not np.isfinite(truth):
            raise ValueError(f"the population-mean curves do not both cross q = {q} inside the budgets")
        covered, covered_seed, censored, unbounded, covered_bounded = [], [], [], [], []
        for _ in range(n_replicates):
            start_effect = rng.normal(0.0, start_sd, n_starts)
            tables = {}
            for name in ("uniform", "targeted"):
                tables[name] = []
                for mu in logit[name]:
                    seed_effect = rng.normal(0.0, sigma, n_seeds) if sigma > 0 else np.zeros(n_seeds)
                    p = 1.0 / (1.0 + np.exp(-(mu + start_effect[None, :] + seed_effect[:, None])))  # (seed, start)
                    success = rng.random((n_seeds, n_starts, attempts)) < p[..., None]
                    tables[name].append(pd.DataFrame({
                        "training_seed": seed_labels, "start_id": start_labels, "success": success.ravel(),
                    }))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = efficiency_ratio(
                    budgets_array, None, budgets_array, None, q, outcomes_uniform=tables["uniform"],
                    outcomes_targeted=tables["targeted"], cluster="start_id",
                    resampling=Resampling(n_resamples=n_resamples, confidence=confidence, rng=int(rng.integers(2**32))),
                )
            censored.append(not np.isfinite(result.ratio))
            low, high = result.bootstrap_lower, result.bootstrap_upper
            covered.append(low <= truth <= high if np.isfinite(low) else np.nan)
            covered_seed.append(result.lower <= truth <= result.upper if np.isfinite(result.lower) else np.nan)
            is_unbounded = bool(result.lower <= 0.0 or not np.isfinite(result.upper))
            unbounded.append(is_unbounded)
            covered_bounded.append(np.nan if is_unbounded else bool(result.lower <= truth <= result.upper))
        setting = f"sigma_seed={sigma:g} (logit), seeds/budget={n_seeds}, starts={n_starts}, true R_q={truth:.3f}"
        rows += [
            _row(check, "efficiency_ratio", "percentile, starts shared x seeds within budget", "secondary", model,
                 setting, "coverage", confidence, covered, seed),
            _row(check, "efficiency_ratio", "percentile, starts shared x seeds within budget", "secondary", model,
                 setting, "censored_share", np.nan, censored, seed),
        ]
        seed_rows += [
            _row(seed_check, "efficiency_ratio", SEED_T_METHOD, "primary", model, setting, "coverage", confidence,
                 covered_seed, seed),
            _row(seed_check, "efficiency_ratio", SEED_T_METHOD, "primary", model, setting, "unbounded_share",
                 np.nan, unbounded, seed),
            _row(seed_check, "efficiency_ratio", SEED_T_METHOD, "primary", model, setting, "coverage_bounded",
                 confidence, covered_bounded, seed),
        ]
    rows += seed_rows
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


# --------------------------------------------------------------------------- bootstrap estimand and unit

LADDER_MODEL = (
    "per replicate: {n_states} states with p_j ~ Beta({a:g}, {b:g}) (mean {mean:.3f}); each state measured "
    "by the per-state Wilson ladder {budgets} at tau = {tau:g} (more trials while unresolved); target: the "
    "population mean recoverability"
)


def ladder_estimand_coverage(
    n_replicates: int = 300,
    n_states: int = 90,
    budgets: tuple[int, ...] = LADDER_BUDGETS,
    tau: float = TAU,
    prior: tuple[float, float] = (1.0, 3.0),
    n_resamples: int = 1_000,
    confidence: float = 0.95,
    seed: int = 20260111,
) -> pd.DataFrame:
    """Coverage, bias and width of :func:`state_bootstrap_ci` under the adaptive ladder, per estimand.

    States near τ stay unresolved and get 15 or 30 trials, so the pooled (attempt-weighted) rate is biased
    towards them; states that look good early stop early with a high p̂, so the equal-weight mean of the
    stopped p̂ is biased upwards; the first-stage state mean (first ``budgets[0]`` trials of every state)
    is unbiased, and so is its Rao–Blackwellisation given where each state stopped
    (:mod:`kintsugi_stats.rao_blackwell`), which also uses the later trials and is
    :func:`state_bootstrap_ci`'s default on a ladder table. Each estimand is asked for by name here so all
    four appear in the table; the Rao–Blackwellised bootstrap draws from a stream of its own, so the other
    estimands' rows do not depend on whether it runs.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`; metrics ``coverage``, ``mean_estimate`` (rate = average estimate,
        nominal = the true mean) and ``mean_width`` (rate = average interval width, probability units).
    """
    budgets = check_ladder_budgets(budgets)
    tau = check_tau(tau)
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    a, b = prior
    truth = a / (a + b)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    rb_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    looks = np.asarray(budgets)
    names = ("state_mean", "pooled", "first_stage", "rao_blackwell")
    hits = {name: [] for name in names}
    estimates = {name: [] for name in names}
    widths = {name: [] for name in names}
    for _ in range(n_replicates):
        p = rng.beta(a, b, n_states)
        outcomes = rng.random((n_states, looks[-1])) < p[:, None]
        k = np.cumsum(outcomes, axis=1)[:, looks - 1]
        lower, upper = wilson_interval(k, np.broadcast_to(looks, k.shape))
        resolved = (upper < tau) | (lower >= tau)
        resolved[:, -1] = True
        used = looks[np.argmax(resolved, axis=1)]
        mask = np.arange(looks[-1])[None, :] < used[:, None]
        state, trial = np.nonzero(mask)
        table = pd.DataFrame({"state_id": state, "trial_index": trial, "success": outcomes[mask]})
        for estimand in names:
            first = budgets[0] if estimand == "first_stage" else None
            ladder = {"budgets": budgets, "tau": tau} if estimand == "rao_blackwell" else {}
            stream = rb_rng if estimand == "rao_blackwell" else rng
            result = state_bootstrap_ci(table, "state_id",
                                        resampling=Resampling(n_resamples=n_resamples, confidence=confidence,
                                                              rng=int(stream.integers(2**32))),
                                        estimand=estimand, first_trials=first,
                                        **ladder)
            hits[estimand].append(result.lower <= truth <= result.upper)
            estimates[estimand].append(result.estimate)
            widths[estimand].append(result.upper - result.lower)
    model = LADDER_MODEL.format(n_states=n_states, a=a, b=b, mean=truth, budgets="/".join(map(str, budgets)), tau=tau)
    rows = []
    check = "state_bootstrap_ci under the adaptive ladder"
    for estimand in names:
        role = "primary" if estimand == "rao_blackwell" else "secondary"
        method = f"percentile, estimand={estimand}"
        rows.append(_row(check, "state_bootstrap_ci", method, role, model, "unit=state_id", "coverage", confidence,
                         hits[estimand], seed))
        for metric, nominal, values in (("mean_estimate", truth, estimates[estimand]),
                                        ("mean_width", np.nan, widths[estimand])):
            rows.append(_mean_row(check, "state_bootstrap_ci", method, role, model, "unit=state_id", metric, nominal,
                                  values, seed))
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


def _mean_row(check, function, method, role, model, setting, metric, nominal, values, seed) -> dict:
    """A row whose rate is the average of ``values`` (an estimate, a width) and mc_se their SD / sqrt(n)."""
    values = np.asarray(values, dtype=float)
    row = _row(check, function, method, role, model, setting, metric, nominal, values, seed)
    row["mc_se"] = float(np.std(values, ddof=1) / np.sqrt(values.size)) if values.size > 1 else float("nan")
    return row


UNIT_MODELS = {
    "campaign": (
        "per replicate: {n_episodes} source episodes x {n_checkpoints} checkpoints x {attempts} trials; "
        "logit p = {mu:g} + b_episode + c_checkpoint, b ~ N(0, {episode_sd:g}^2), c ~ N(0, {checkpoint_sd:g}^2); "
        "target: the population mean recoverability"
    ),
    "audit": (
        "per replicate: {n_states} states x {attempts} attempts, p_j ~ Beta({a:g}, {b:g}); target: the population "
        "mean recovery rate"
    ),
}


def _population_mean_logit_normal(mu: float, sd: float) -> float:
    """E[expit(mu + sd Z)], Z standard normal, by 80-point Gauss–Hermite quadrature."""
    nodes, weights = np.polynomial.hermite_e.hermegauss(80)
    return float(np.sum(weights / (1.0 + np.exp(-(mu + sd * nodes)))) / np.sqrt(2.0 * np.pi))


def resampling_unit_coverage(
    n_replicates: int = 300,
    n_episodes: int = 42,
    n_checkpoints: int = 25,
    attempts: int = 5,
    mu: float = -0.5,
    episode_sd: float = 1.0,
    checkpoint_sd: float = 0.5,
    n_audit_states: int = 256,
    audit_prior: tuple[float, float] = (0.5, 0.5),
    n_resamples: int = 1_000,
    confidence: float = 0.95,
    seed: int = 20260112,
) -> pd.DataFrame:
    """Coverage of intervals that resample different units, on clustered data.

    * campaign model (report page 04): checkpoints of one source episode share the episode effect.
      Compared: Wilson on all continuations, state bootstrap (checkpoints independent), episode bootstrap.
    * audit model (report page 05): 5 attempts of a state share its p. Compared: Wilson on all attempts,
      state bootstrap.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`, metric ``coverage``.
    """
    n_replicates = check_positive_int(n_replicates, "n_replicates")
    z = float(np.sqrt(2.0) * __import__("scipy.special", fromlist=["erfinv"]).erfinv(confidence))
    campaign_truth = _population_mean_logit_normal(mu, float(np.hypot(episode_sd, checkpoint_sd)))
    a, b = audit_prior
    audit_truth = a / (a + b)
    campaign_stream, audit_stream = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(campaign_stream)
    hits = {"wilson_all_continuations": [], "state_id": [], "source_episode_id": []}
    n_states = n_episodes * n_checkpoints
    episode = np.repeat(np.arange(n_episodes), n_checkpoints)
    for _ in range(n_replicates):
        logit = mu + rng.normal(0, episode_sd, n_episodes)[episode] + rng.normal(0, checkpoint_sd, n_states)
        p = 1.0 / (1.0 + np.exp(-logit))
        successes = rng.random((n_states, attempts)) < p[:, None]
        table = pd.DataFrame({
            "source_episode_id": np.repeat(episode, attempts), "state_id": np.repeat(np.arange(n_states), attempts),
            "success": successes.ravel(),
        })
        lower, upper = wilson_interval(int(successes.sum()), successes.size, z=z)
        hits["wilson_all_continuations"].append(lower <= campaign_truth <= upper)
        for unit in ("state_id", "source_episode_id"):
            result = state_bootstrap_ci(table, unit, state="state_id",
                                        resampling=Resampling(n_resamples=n_resamples, confidence=confidence,
                                                              rng=int(rng.integers(2**32))))
            hits[unit].append(result.lower <= campaign_truth <= result.upper)
    model = UNIT_MODELS["campaign"].format(n_episodes=n_episodes, n_checkpoints=n_checkpoints, attempts=attempts,
                                           mu=mu, episode_sd=episode_sd, checkpoint_sd=checkpoint_sd)
    check = "recoverability rate over a campaign: unit of resampling"
    rows = [
        _row(check, "wilson_interval", "wilson on continuations", "secondary", model, "unit=continuation",
             "coverage", confidence, hits["wilson_all_continuations"], seed),
        _row(check, "state_bootstrap_ci", "percentile, estimand=state_mean", "secondary", model, "unit=state_id",
             "coverage", confidence, hits["state_id"], seed),
        _row(check, "state_bootstrap_ci", "percentile, estimand=state_mean", "primary", model,
             "unit=source_episode_id", "coverage", confidence, hits["source_episode_id"], seed),
    ]

    rng = np.random.default_rng(audit_stream)
    audit_hits = {"wilson": [], "state_id": []}
    for _ in range(n_replicates):
        p = rng.beta(a, b, n_audit_states)
        successes = rng.random((n_audit_states, attempts)) < p[:, None]
        table = pd.DataFrame({"state_id": np.repeat(np.arange(n_audit_states), attempts), "success": successes.ravel()})
        lower, upper = wilson_interval(int(successes.sum()), successes.size, z=z)
        audit_hits["wilson"].append(lower <= audit_truth <= upper)
        result = state_bootstrap_ci(table, "state_id", resampling=Resampling(
            n_resamples=n_resamples, confidence=confidence, rng=int(rng.integers(2**32))))
        audit_hits["state_id"].append(result.lower <= audit_truth <= result.upper)
    model = UNIT_MODELS["audit"].format(n_states=n_audit_states, attempts=attempts, a=a, b=b)
    check = "teacher-audit recovery rate: unit of resampling"
    rows += [
        _row(check, "wilson_interval", "wilson on attempts", "secondary", model, "unit=attempt", "coverage",
             confidence, audit_hits["wilson"], seed),
        _row(check, "state_bootstrap_ci", "percentile, estimand=state_mean", "primary", model, "unit=state_id",
             "coverage", confidence, audit_hits["state_id"], seed),
    ]
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


def wilson_ladder_coverage(
    p_values: ArrayLike = (0.1, 0.2, 0.3),
    n_replicates: int = 2_000,
    seed: int = 20260101,
) -> pd.DataFrame:
    """:func:`adaptive_coverage_simulation` in the coverage-table layout (metric ``coverage_at_stop``)."""
    simulated = adaptive_coverage_simulation(p_values=p_values, n_replicates=n_replicates, seed=seed)
    model = "one state, Bernoulli(p) continuations; stop at the first look whose bound excludes tau = 0.2"
    functions = {"wilson_ladder": "wilson_interval", "beta_binomial_cs": "beta_binomial_cs", "betting_cs": "betting_cs"}
    rows = []
    for record in simulated.itertuples(index=False):
        row = _row("checkpoint interval under the 5/15/30 ladder", functions[record.method], record.method,
                   "secondary" if record.method == "wilson_ladder" else "primary", model, f"p={record.p:g}",
                   "coverage_at_stop", 0.95, np.zeros(1), seed)
        row["rate"] = float(record.coverage_at_stop)
        row["mc_se"] = float(mc_standard_error(record.coverage_at_stop, n_replicates))
        row["n_replicates"] = int(n_replicates)
        row["verdict"] = _verdict("coverage_at_stop", row["rate"], 0.95, row["mc_se"])
        rows.append(row)
    return pd.DataFrame(rows, columns=list(COVERAGE_COLUMNS))


def coverage_table(
    scale: float = 1.0, seed: int = 20260110, progress: bool = False, timings: dict | None = None
) -> pd.DataFrame:
    """Every coverage check the reports rely on, in one tidy frame (``data/coverage.parquet``).

    Parameters
    ----------
    scale : float
        Multiplies every replicate count (1.0: the shipped table; the tests use ~0.05).
    seed : int
        Root seed; each check gets its own child seed (recorded in the ``seed`` column).
    progress : bool
        Show a tqdm bar over the checks.
    timings : dict, optional
        Filled with ``{check function name: {"cpu_s": ..., "wall_s": ...}}`` (process CPU time and wall
        time of each check), for the benchmark's record.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COVERAGE_COLUMNS`.
    """
    from tqdm.auto import tqdm  # tqdm.auto picks its front end when imported (see tests/test_module_imports.py)

    def count(n: int) -> int:
        return max(2, int(round(n * scale)))

    # Children 0-3 are those of the first table (SeedSequence children are fixed by their index), so adding
    # checks at the end leaves the earlier rows unchanged.
    children = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(7)]
    checks = [
        ("comparison_error_rates",
         lambda: comparison_error_rates(n_replicates=count(400), n_replicates_secondary=count(200), seed=children[0])),
        ("ladder_estimand_coverage", lambda: ladder_estimand_coverage(n_replicates=count(1_000), seed=children[1])),
        ("resampling_unit_coverage", lambda: resampling_unit_coverage(n_replicates=count(500), seed=children[2])),
        ("wilson_ladder_coverage", lambda: wilson_ladder_coverage(n_replicates=count(2_000), seed=children[3])),
        ("paired_label_error_rates", lambda: paired_label_error_rates(n_replicates=count(400), seed=children[4])),
        ("efficiency_ratio_coverage", lambda: efficiency_ratio_coverage(n_replicates=count(400), seed=children[5])),
        ("precision_floor_error_rates", lambda: precision_floor_error_rates(n_replicates=count(300), seed=children[6])),
    ]
    frames = []
    for name, check in tqdm(checks, desc="coverage checks", disable=not progress):
        cpu, wall = time.process_time(), time.perf_counter()
        frames.append(check())
        if timings is not None:
            timings[name] = {"cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - wall}
    return pd.concat(frames, ignore_index=True)
