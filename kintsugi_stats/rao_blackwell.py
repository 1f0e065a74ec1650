"""Rao–Blackwellised first-stage estimate of each state's recoverability under an adaptive ladder.

Why
---
Under the ladder (e.g. 5 → 15 → 30 trials) a state's later trials depend on its early outcomes, so the
rate on all its trials is biased; the rate on its first ``n₁`` trials (the first stage, run for every state)
is unbiased but throws the later trials away. Conditioning the first-stage rate on a sufficient statistic
keeps it unbiased and can only lower its variance (Rao–Blackwell). For multistage binomial designs this
is the estimator of Jung & Kim (2004, *Statistics in Medicine* 23: 881–896) and of Simon's two-stage
design literature; here it is computed by exact enumeration for any ladder.

Derivation
----------
Let the looks be at cumulative totals ``n₁ < n₂ < … < n_L`` with stage sizes ``m_i = n_i − n_{i−1}``
(``n₀ = 0``), trials i.i.d. Bernoulli(p), and ``S_i`` the successes among the first ``n_i`` trials. At
each look the state's *own* status is ``R_i = 1[status(S_i, n_i) ≠ "unresolved"]`` (Wilson at τ for the
paper's ladder). The rules of :func:`kintsugi_stats.ladder.plan_next_stage` ``"per_slot"``, ``"batch"``
and ``"anytime"`` let a state go on after look i iff ``R_i = 0`` or an external event ``F_i`` forces it
(``"batch"``: another state of its batch is unresolved); ``F_i`` depends only on other states' trials,
which are independent of this state's trials. The state stops at look ``J``.

Write ``r = (R_1, …, R_{J−1})`` for the observed pattern of own statuses before the stop. For one
outcome path with increments ``d_i = S_i − S_{i−1}``,

    P(path, F-side) = p^{S_J} (1 − p)^{n_J − S_J} × 1[R_i(path) = r_i, i < J] × P(F-side | r, J),

because every admissible sequence of ``n_J`` outcomes has the same Bernoulli probability and the other
states' part depends on this state only through ``(r, J)``. Summing over the orderings inside each stage
and conditioning on ``T = (J, S_J, r)`` the parameter p cancels (T is sufficient), and

    P(S_1 = s_1, …, S_{J−1} = s_{J−1} | T) ∝ Π_{i ≤ J} C(m_i, s_i − s_{i−1}) × Π_{i < J} 1[R(s_i, n_i) = r_i],

i.e. the multivariate hypergeometric law of "which of the n_J trials were the successes", truncated to the
paths whose own statuses match the observed ones. (Without the truncation S_1 | S_J would be
Hypergeometric(n_J, S_J, n₁); the truncation is the conditioning on *where the ladder stopped*.) The
estimator is

    p̃ = E[S_1 | T] / n₁,

computed by a forward recursion over the looks: ``W_1(s) = C(n₁, s)``, ``A_1(s) = s C(n₁, s)``; zero the
entries whose status at look i does not match ``r_i``; convolve both with ``C(m_{i+1}, ·)``; then
``p̃ = A_J(S_J) / (n₁ W_J(S_J))``. By the tower property ``E[p̃] = E[S_1] / n₁ = p`` exactly, for every p
and every forcing process, and ``Var p̃ ≤ Var(S_1 / n₁)``. A state that stopped at the first look has
``p̃ = S_1 / n₁``. Under ``"per_slot"`` every pattern is all-unresolved, so T reduces to
``(J, S_J)``: ``p̃ = E[k₁ / n₁ | stopping stage, total successes]``.

Limits: the rule must decide a state's continuation from its own data only through its status at the
looks — true of ``"per_slot"``, ``"batch"`` and ``"anytime"`` (status from the counts at the look), not of
``"frontier"``, which also leaves states unmeasured. A table whose early stops are unresolved under the
assumed design raises (:func:`ladder_paths`), since it was not produced by that ladder.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd
from scipy.special import comb

from kintsugi_stats.intervals import threshold_status
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU
from kintsugi_stats.validation import (
    binary_outcome,
    check_alpha,
    check_ladder_budgets,
    check_tau,
    require_columns,
    require_no_missing,
)

__all__ = [
    "LadderDesign",
    "conditional_first_stage",
    "first_stage_lookup",
    "infer_ladder_budgets",
    "ladder_paths",
]

#: Status methods a ladder can use (the looks' status must be a function of the counts at the look).
LADDER_STATUS_METHODS = ("wilson", "beta_binomial")


@dataclass(frozen=True)
class LadderDesign:
    """The looks and the status rule of an adaptive ladder.

    Attributes
    ----------
    budgets : tuple of int
        Cumulative trial totals at the looks, strictly increasing (paper: 5, 15, 30).
    tau : float
        Threshold of the status rule, in (0, 1).
    method : {"wilson", "beta_binomial"}
        Interval behind the status (:func:`kintsugi_stats.intervals.threshold_status`).
    alpha : float
        Miscoverage level of the status interval.
    """

    budgets: tuple[int, ...] = LADDER_BUDGETS
    tau: float = TAU
    method: str = "wilson"
    alpha: float = 0.05

    def __post_init__(self):
        object.__setattr__(self, "budgets", check_ladder_budgets(self.budgets))
        object.__setattr__(self, "tau", check_tau(self.tau))
        object.__setattr__(self, "alpha", check_alpha(self.alpha))
        if self.method not in LADDER_STATUS_METHODS:
            raise ValueError(f"LadderDesign.method must be one of {LADDER_STATUS_METHODS}, got {self.method!r}")

    @property
    def label(self) -> str:
        """E.g. ``"ladder 5/15/30, wilson at tau = 0.2"``."""
        return f"ladder {'/'.join(map(str, self.budgets))}, {self.method} at tau = {self.tau:g}"

    def resolved(self, successes: np.ndarray, trials: int) -> np.ndarray:
        """Own status at a look is not "unresolved": bool array over ``successes`` (ints in 0..trials)."""
        status = threshold_status(np.asarray(successes), np.full(np.shape(successes), trials), self.tau,
                                  method=self.method, alpha=self.alpha)
        return np.asarray(status) != "unresolved"


@lru_cache(maxsize=256)
def _resolved_mask(design: LadderDesign, look: int) -> np.ndarray:
    n = design.budgets[look]
    return design.resolved(np.arange(n + 1), n)


@lru_cache(maxsize=1024)
def _conditional_row(design: LadderDesign, stage: int, pattern: str) -> tuple[np.ndarray, np.ndarray]:
    """``(W_J, A_J)`` over S_J = 0..n_J for stopping stage ``stage`` (1-based) and own-status ``pattern``."""
    budgets = design.budgets
    n1 = budgets[0]
    support = np.arange(n1 + 1, dtype=float)
    weights = comb(n1, support, exact=False)
    moments = support * weights
    for look in range(stage - 1):
        keep = _resolved_mask(design, look) == (pattern[look] == "r")
        weights, moments = np.where(keep, weights, 0.0), np.where(keep, moments, 0.0)
        size = budgets[look + 1] - budgets[look]
        kernel = comb(size, np.arange(size + 1, dtype=float), exact=False)
        weights, moments = np.convolve(weights, kernel), np.convolve(moments, kernel)
    return weights, moments


def _check_pattern(design: LadderDesign, stage: int, pattern: str) -> None:
    if not 1 <= stage <= len(design.budgets):
        raise ValueError(f"stage must lie in 1..{len(design.budgets)} for {design.label}, got {stage!r}")
    if len(pattern) != stage - 1 or set(pattern) - {"u", "r"}:
        raise ValueError(
            f"pattern must give the own status ('u' unresolved, 'r' resolved) at each of the {stage - 1} looks "
            f"before stage {stage}, got {pattern!r}"
        )


def conditional_first_stage(design: LadderDesign, stage: int, successes: int, pattern: str | None = None) -> float:
    """``E[S_1 | J = stage, S_J = successes, own statuses = pattern] / n₁`` (module docstring).

    Parameters
    ----------
    design : LadderDesign
    stage : int
        Look at which the state stopped, 1-based (its total trials are ``design.budgets[stage − 1]``).
    successes : int
        Successes among all its trials.
    pattern : str, optional
        Own status at each earlier look, ``"u"`` (unresolved) or ``"r"`` (resolved, went on because the
        rule forced it); default all ``"u"`` (the per-state ladder).

    Returns
    -------
    float
        The Rao–Blackwellised first-stage rate, in [0, 1].

    Raises
    ------
    ValueError
        A stage, pattern or count the design cannot produce (no admissible path).
    """
    pattern = "u" * (stage - 1) if pattern is None else pattern
    _check_pattern(design, stage, pattern)
    total = design.budgets[stage - 1]
    if not 0 <= successes <= total:
        raise ValueError(f"successes must lie in 0..{total} at stage {stage}, got {successes!r}")
    weights, moments = _conditional_row(design, stage, pattern)
    if not weights[successes] > 0:
        raise ValueError(
            f"{design.label}: no outcome path reaches stage {stage} with {successes} successes and own statuses "
            f"{pattern!r}; the counts were not produced by this ladder"
        )
    return float(moments[successes] / (design.budgets[0] * weights[successes]))


def first_stage_lookup(design: LadderDesign, patterns: str = "per_slot") -> pd.DataFrame:
    """Every achievable (stage, pattern, successes) of a ladder with its Rao–Blackwellised estimate.

    Parameters
    ----------
    design : LadderDesign
    patterns : {"per_slot", "all"}
        ``"per_slot"``: all-unresolved patterns only (states go on only while unresolved); ``"all"``: every
        pattern of own statuses (forced continuations too; ``2^(L−1) − 1`` patterns, use for short ladders).

    Returns
    -------
    pandas.DataFrame
        ``stage, trials, pattern, successes, paths`` (number of outcome orderings consistent with them, up to
        the common factor) ``, estimate`` (p̃), ``naive`` (successes / trials), one row per admissible
        combination, sorted.
    """
    if patterns not in ("per_slot", "all"):
        raise ValueError(f"patterns must be 'per_slot' or 'all', got {patterns!r}")
    rows = []
    for stage in range(1, len(design.budgets) + 1):
        if patterns == "per_slot" or stage == 1:
            chosen = ["u" * (stage - 1)]
        else:
            chosen = ["".join("ur"[(code >> bit) & 1] for bit in range(stage - 1)) for code in range(2 ** (stage - 1))]
        total = design.budgets[stage - 1]
        stops = np.ones(total + 1, bool) if stage == len(design.budgets) else _resolved_mask(design, stage - 1)
        for pattern in chosen:
            weights, moments = _conditional_row(design, stage, pattern)
            for successes in np.flatnonzero((weights > 0) & stops):
                rows.append({"stage": stage, "trials": total, "pattern": pattern, "successes": int(successes),
                             "paths": float(weights[successes]),
                             "estimate": float(moments[successes] / (design.budgets[0] * weights[successes])),
                             "naive": successes / total})
    return pd.DataFrame(rows).sort_values(["stage", "pattern", "successes"], ignore_index=True)


def infer_ladder_budgets(
    table: pd.DataFrame, state: str = "state_id", trial_col: str = "trial_index", stage_col: str = "ladder_stage"
) -> tuple[int, ...]:
    """The ladder's cumulative budgets from a table's recorded stages.

    Stage ``s`` ends at the number of a state's trials with ``stage_col ≤ s``; every state that reached
    stage ``s`` must give the same number.

    Raises
    ------
    ValueError
        Missing stages, a stage that ends at different totals for different states, a state whose stages
        are not 1, 2, … in trial order, or a stage column with non-integer values.
    """
    require_columns(table, [state, trial_col, stage_col], "table")
    require_no_missing(table, [state, trial_col, stage_col], "table")
    stages = table[stage_col].to_numpy()
    if not np.issubdtype(np.asarray(stages).dtype, np.number) or np.any(stages != np.round(stages)) or np.any(stages < 1):
        raise ValueError(f"table column {stage_col!r} must hold ladder stages 1, 2, ..., got {pd.unique(stages)[:5]}")
    ordered = table.sort_values([state, trial_col], kind="stable")
    stage = ordered[stage_col].astype(int)
    position = ordered.groupby(state, sort=False).cumcount() + 1
    frame = pd.DataFrame({"state": ordered[state].to_numpy(), "stage": stage.to_numpy(), "position": position.to_numpy()})
    backwards = frame.groupby("state", sort=False)["stage"].apply(lambda s: bool((np.diff(s.to_numpy()) < 0).any()))
    if backwards.any():
        raise ValueError(f"table: states {list(backwards.index[backwards][:5])} have {stage_col!r} decreasing in "
                         f"{trial_col!r} order; a ladder's stages follow its trials")
    gaps = frame.groupby("state", sort=False)["stage"].apply(
        lambda s: set(s) != set(range(1, int(s.max()) + 1)))
    if gaps.any():
        raise ValueError(f"table: states {list(gaps.index[gaps][:5])} skip a {stage_col!r} value; a ladder state runs "
                         "stages 1, 2, ... in turn (a frontier-rule table numbers planning rounds, and leaves states "
                         "unmeasured: choose estimand='state_mean' there)")
    ends = frame.groupby(["state", "stage"], sort=False)["position"].max().reset_index()
    per_stage = ends.groupby("stage")["position"].agg(["min", "max"])
    uneven = per_stage[per_stage["min"] != per_stage["max"]]
    if len(uneven):
        stage_no = int(uneven.index[0])
        raise ValueError(
            f"table: ladder stage {stage_no} ends at {int(uneven.iloc[0]['min'])} trials for some states and "
            f"{int(uneven.iloc[0]['max'])} for others; not a ladder with fixed budgets (pass budgets explicitly, or "
            "choose estimand='state_mean')"
        )
    return check_ladder_budgets(tuple(int(v) for v in per_stage["max"]), f"budgets inferred from {stage_col!r}")


def ladder_paths(
    table: pd.DataFrame,
    design: LadderDesign,
    state: str = "state_id",
    trial_col: str = "trial_index",
    outcome: str = "success",
) -> pd.DataFrame:
    """Per state: its stopping stage, own statuses at the earlier looks, and the Rao–Blackwellised rate.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per trial (branch outcomes), trials of a state ordered by ``trial_col``.
    design : LadderDesign
        The ladder that produced the table.
    state, trial_col, outcome : str
        Columns.

    Returns
    -------
    pandas.DataFrame
        Indexed by state (sorted): ``trials, successes, stage, pattern, first_stage_successes, estimate``
        (p̃), ``first_stage`` (first-stage rate) and ``naive`` (successes / trials).

    Raises
    ------
    ValueError
        A state whose trial count is not one of the budgets, or that stopped before the last budget while
        its own status was unresolved (the table was not produced by ``design``: another τ, method or
        budgets).
    """
    require_columns(table, [state, trial_col, outcome], "table")
    require_no_missing(table, [state, trial_col], "table")
    if len(table) == 0:
        raise ValueError("table is empty; no ladder paths")
    ordered = table.sort_values([state, trial_col], kind="stable")
    y = binary_outcome(ordered, outcome, "table").astype(np.int64)
    codes, labels = pd.factorize(ordered[state], sort=True)
    counts = np.bincount(codes, minlength=len(labels))
    budgets = np.asarray(design.budgets)
    off = ~np.isin(counts, budgets)
    if off.any():
        raise ValueError(
            f"{design.label}: states {list(labels[off][:5])} have {counts[off][:5].tolist()} trials, not one of the "
            f"budgets {design.budgets}"
        )
    position = ordered.groupby(state, sort=False).cumcount().to_numpy()
    cumulative = np.zeros((len(labels), len(budgets)), dtype=np.int64)
    for look, total in enumerate(budgets):
        inside = position < total
        cumulative[:, look] = np.bincount(codes[inside], weights=y[inside], minlength=len(labels)).astype(np.int64)
    stage = np.searchsorted(budgets, counts) + 1
    resolved = np.column_stack([_resolved_mask(design, look)[cumulative[:, look]] for look in range(len(budgets))])
    early = stage < len(budgets)
    unresolved_stop = early & ~resolved[np.arange(len(labels)), stage - 1]
    if unresolved_stop.any():
        bad = np.flatnonzero(unresolved_stop)[:5]
        shown = [f"{labels[i]!r} ({cumulative[i, stage[i] - 1]}/{counts[i]})" for i in bad]
        raise ValueError(
            f"states {shown} stopped before the last budget while unresolved under {design.label}; the table was "
            "not produced by this ladder (pass its tau / budgets / method, or choose estimand='first_stage')"
        )
    patterns = ["".join("r" if resolved[i, look] else "u" for look in range(stage[i] - 1)) for i in range(len(labels))]
    successes = cumulative[np.arange(len(labels)), stage - 1]
    estimate = np.array([conditional_first_stage(design, int(j), int(s), p)
                         for j, s, p in zip(stage, successes, patterns)])
    return pd.DataFrame({
        "trials": counts, "successes": successes, "stage": stage, "pattern": patterns,
        "first_stage_successes": cumulative[:, 0], "estimate": estimate,
        "first_stage": cumulative[:, 0] / budgets[0], "naive": successes / counts,
    }, index=pd.Index(labels, name=state))
