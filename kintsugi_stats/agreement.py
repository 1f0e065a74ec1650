"""Teacher agreement: how similarly two experts rank and classify the same states.

For two experts measured on the same states (per-state recovery estimates p̂ in [0, 1]) this module
reports Spearman's ρ, binary agreement at a threshold τ (both ≥ τ or both < τ), Cohen's κ of that
binary split and the mean absolute difference of p̂, each with a bootstrap CI over states.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np
import pandas as pd
from scipy.stats import rankdata

from kintsugi_stats.bootstrap import percentile_bounds
from kintsugi_stats.protocol import TAU
from kintsugi_stats.resampling import Resampling, resolve_resampling
from kintsugi_stats.validation import (
    binary_outcome,
    check_tau,
    require_columns,
)

__all__ = [
    "AgreementResult",
    "teacher_agreement",
    "per_state_expert_rates",
    "expert_recovery_totals",
    "pairwise_teacher_agreement",
    "DegenerateAgreementWarning",
]

class DegenerateAgreementWarning(UserWarning):
    """A metric is undefined or fixed by construction because one expert's split or ranking is constant."""

_METRICS = ("spearman", "agreement", "kappa", "mad")


@dataclass(frozen=True)
class AgreementResult:
    """Agreement between two experts on shared states.

    Attributes
    ----------
    spearman, agreement, kappa, mad : float
        Point estimates: Spearman rank correlation of p̂; fraction of states on the same side of
        τ; Cohen's κ of that binary split; mean |p̂_a − p̂_b| (probability units).
    table : pandas.DataFrame
        Tidy: one row per metric with columns ``metric, estimate, lower, upper, note``; ``note`` says
        when a metric is undefined or fixed by construction (constant rater), else is empty.
    tau : float
    n_states : int
    n_resamples : int
    confidence : float
    seed : int or None
        SeedSequence entropy of the bootstrap (``None`` if a Generator was passed).
    """

    spearman: float
    agreement: float
    kappa: float
    mad: float
    table: pd.DataFrame
    tau: float
    n_states: int
    n_resamples: int
    confidence: float
    seed: int | None


def _as_probabilities(values, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional (one p̂ per state), got shape {array.shape}")
    bad = ~np.isfinite(array) | (array < 0) | (array > 1)
    if bad.any():
        index = np.flatnonzero(bad)[:5].tolist()
        raise ValueError(f"{name} must hold probabilities in [0, 1]; positions {index} hold {array[bad][:5].tolist()}")
    return array


def _metrics(p_a: np.ndarray, p_b: np.ndarray, tau: float) -> dict[str, np.ndarray]:
    """All four metrics for each row of ``p_a``/``p_b`` (shape (r, k)) at once."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rank_a = rankdata(p_a, axis=1)
        rank_b = rankdata(p_b, axis=1)
        centred_a = rank_a - rank_a.mean(axis=1, keepdims=True)
        centred_b = rank_b - rank_b.mean(axis=1, keepdims=True)
        spearman = (centred_a * centred_b).sum(axis=1) / np.sqrt(
            (centred_a**2).sum(axis=1) * (centred_b**2).sum(axis=1)
        )
        above_a = p_a >= tau
        above_b = p_b >= tau
        agreement = (above_a == above_b).mean(axis=1)
        rate_a = above_a.mean(axis=1)
        rate_b = above_b.mean(axis=1)
        chance = rate_a * rate_b + (1.0 - rate_a) * (1.0 - rate_b)
        kappa = np.where(chance < 1.0, (agreement - chance) / (1.0 - chance), np.nan)
        mad = np.abs(p_a - p_b).mean(axis=1)
    return {"spearman": spearman, "agreement": agreement, "kappa": kappa, "mad": mad}


def _degenerate_notes(p_a: np.ndarray, p_b: np.ndarray, tau: float) -> dict[str, str]:
    """Metric -> why it is undefined or fixed by construction, for constant raters."""
    notes = {}
    constant_split = [name for name, p in (("p_a", p_a), ("p_b", p_b)) if np.all(p >= tau) or np.all(p < tau)]
    if len(constant_split) == 2:
        notes["kappa"] = f"undefined: both experts put every state on one side of tau = {tau}"
    elif constant_split:
        notes["kappa"] = (
            f"0 by construction: {constant_split[0]} puts every state on one side of tau = {tau}, so its split "
            "carries no information"
        )
    constant_rank = [name for name, p in (("p_a", p_a), ("p_b", p_b)) if np.ptp(p) == 0]
    if constant_rank:
        verb = "are" if len(constant_rank) == 2 else "is"
        notes["spearman"] = f"undefined: {' and '.join(constant_rank)} {verb} constant across states"
    return notes


def teacher_agreement(
    p_a,
    p_b,
    tau: float = TAU,
    resampling: Resampling | None = None,
) -> AgreementResult:
    """Agreement between two experts' per-state recovery estimates, with bootstrap CIs.

    Parameters
    ----------
    p_a, p_b : array_like, shape (k,)
        Per-state p̂ of expert a and b, aligned by state (position ``i`` is the same state).
    tau : float
        Threshold of the binary split in (0, 1); a state is "recoverable" for an expert if p̂ ≥ τ.
    resampling : Resampling, optional
        Bootstrap over states (states drawn with replacement, pairs kept together): ``n_resamples``,
        the two-sided level ``confidence`` of the percentile CIs and ``rng`` (default ``Resampling()``).
        Percentile intervals only.

    Returns
    -------
    AgreementResult
        κ is NaN when both experts put every state on one side (chance agreement 1) and exactly 0 when
        one of them does (its split carries no information); Spearman is NaN when one expert's p̂ is
        constant. Each case issues a :class:`DegenerateAgreementWarning` and is named in the table's
        ``note`` column. Resamples where a metric is undefined are left out of that metric's CI.

    Raises
    ------
    ValueError
        Probabilities outside [0, 1], unaligned inputs, fewer than two shared states, a bad ``tau`` or
        ``resampling.method="bca"``.
    """
    p_a = _as_probabilities(p_a, "p_a")
    p_b = _as_probabilities(p_b, "p_b")
    if p_a.shape != p_b.shape:
        raise ValueError(f"p_a and p_b must have one value per shared state; got {p_a.size} and {p_b.size}")
    if p_a.size < 2:
        raise ValueError(f"need at least two shared states, got {p_a.size}")
    tau = check_tau(tau)
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "teacher_agreement")
    confidence, n_resamples = resampling.confidence, resampling.n_resamples
    generator, seed = resampling.generator_and_seed()

    point = {name: float(value[0]) for name, value in _metrics(p_a[None], p_b[None], tau).items()}
    k = p_a.size
    draws = {name: [] for name in _METRICS}
    block = max(1, 2_000_000 // k)
    for start in range(0, n_resamples, block):
        index = generator.integers(0, k, size=(min(block, n_resamples - start), k))
        for name, value in _metrics(p_a[index], p_b[index], tau).items():
            draws[name].append(value)
    notes = _degenerate_notes(p_a, p_b, tau)
    for metric, note in notes.items():
        warnings.warn(f"{metric}: {note}", DegenerateAgreementWarning, stacklevel=2)
    rows = []
    for name in _METRICS:
        lower, upper = percentile_bounds(np.concatenate(draws[name]), confidence)
        rows.append({"metric": name, "estimate": point[name], "lower": lower, "upper": upper,
                     "note": notes.get(name, "")})
    return AgreementResult(
        **point,
        table=pd.DataFrame(rows),
        tau=float(tau),
        n_states=int(k),
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
    )


def per_state_expert_rates(
    branch_outcomes: pd.DataFrame,
    expert_col: str = "expert_id",
    state_col: str = "state_id",
    outcome: str = "success",
) -> pd.DataFrame:
    """Per-state p̂ for each expert: a wide frame, index = state, one column per expert.

    A state an expert never measured is NaN in that expert's column.
    """
    require_columns(branch_outcomes, [expert_col, state_col, outcome], "branch outcomes")
    y = binary_outcome(branch_outcomes, outcome, "branch outcomes")
    frame = pd.DataFrame(
        {expert_col: branch_outcomes[expert_col].to_numpy(), state_col: branch_outcomes[state_col].to_numpy(), "y": y}
    )
    return frame.pivot_table(index=state_col, columns=expert_col, values="y", aggfunc="mean", sort=True)


def expert_recovery_totals(
    branch_outcomes: pd.DataFrame, expert_col: str = "expert_id", outcome: str = "success"
) -> pd.DataFrame:
    """Recoveries per expert: columns ``expert_id, successes, trials, rate`` (rate in [0, 1])."""
    require_columns(branch_outcomes, [expert_col, outcome], "branch outcomes")
    y = binary_outcome(branch_outcomes, outcome, "branch outcomes")
    grouped = pd.DataFrame({expert_col: branch_outcomes[expert_col].to_numpy(), "y": y}).groupby(expert_col, sort=True)["y"]
    totals = pd.DataFrame({"successes": grouped.sum().astype(int), "trials": grouped.size()})
    totals["rate"] = totals["successes"] / totals["trials"]
    return totals.reset_index()


def pairwise_teacher_agreement(
    branch_outcomes: pd.DataFrame,
    tau: float = TAU,
    expert_col: str = "expert_id",
    state_col: str = "state_id",
    outcome: str = "success",
    resampling: Resampling | None = None,
) -> pd.DataFrame:
    """:func:`teacher_agreement` for every pair of experts in a branch-outcomes table.

    Each pair is compared on the states both experts measured. Pairs follow the sorted expert
    ids; pair ``i`` bootstraps with the ``i``-th child SeedSequence spawned from ``resampling.rng`` (the
    root entropy is recorded in the ``seed`` column); a Generator ``rng`` is shared by all pairs in turn.
    ``resampling`` defaults to ``Resampling()``; percentile intervals only.

    Returns
    -------
    pandas.DataFrame
        Tidy: ``expert_a, expert_b, n_states, metric, estimate, lower, upper, note, seed``.
    """
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "pairwise_teacher_agreement")
    rates = per_state_expert_rates(branch_outcomes, expert_col, state_col, outcome)
    experts = list(rates.columns)
    if len(experts) < 2:
        raise ValueError(f"column {expert_col!r} needs at least two experts, found {experts}")
    rng = resampling.rng
    if isinstance(rng, np.random.Generator):
        children = [rng] * (len(experts) * (len(experts) - 1) // 2)
        root_seed = None
    else:
        root = rng if isinstance(rng, np.random.SeedSequence) else np.random.SeedSequence(rng)
        root_seed = int(root.entropy)
        children = root.spawn(len(experts) * (len(experts) - 1) // 2)
    frames = []
    for child, (a, b) in zip(children, combinations(experts, 2)):
        shared = rates[[a, b]].dropna()
        result = teacher_agreement(shared[a].to_numpy(), shared[b].to_numpy(), tau, replace(resampling, rng=child))
        frame = result.table.copy()
        frame.insert(0, "n_states", result.n_states)
        frame.insert(0, "expert_b", b)
        frame.insert(0, "expert_a", a)
        frame["seed"] = root_seed
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)
