"""Group-sequential testing of the paired seed-label difference: boundaries, conditional power, the decision.

Boundaries (two-sided, symmetric, on the z scale of a statistic with independent increments) are computed
by the recursive numerical integration of Armitage, McPherson & Rowe (1969) as laid out by Jennison &
Turnbull (2000, ch. 19), for

* ``"obrien_fleming"`` — the Lan–DeMets (1983) O'Brien–Fleming-type spending function, α/2 on each side
  (:func:`obrien_fleming_spending`); it approximates O'Brien–Fleming boundaries and allows looks at any
  information fractions;
* ``"obrien_fleming_classic"`` — O'Brien & Fleming (1979): c_k = C √(K / k) at K equally spaced looks;
* ``"pocock"`` — Pocock (1977): one constant c at K equally spaced looks.

The paired t on n_k labels at look k is referred to the boundary through its nominal p-value: reject when
the two-sided p of t_{n_k − 1} is below the boundary's nominal two-sided p, 2 (1 − Φ(c_k)) — the
"significance level" approach for a t statistic with unknown variance (Jennison & Turnbull 2000).
Futility is non-binding (the efficacy boundaries ignore it, so the level holds whether or not it is
followed): stop when the conditional power under the design's planning effect falls below a threshold.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize, stats

from kintsugi_stats.validation import check_alpha, check_choice

__all__ = [
    "SPENDING",
    "obrien_fleming_spending",
    "GroupSequentialBoundaries",
    "group_sequential_boundaries",
    "conditional_power",
    "SequentialDecision",
    "sequential_decision",
]

#: Boundary families of :func:`group_sequential_boundaries`.
SPENDING = ("obrien_fleming", "obrien_fleming_classic", "pocock")

_GRID = 401  # points of the integration grid per look (odd: Simpson's rule)


def obrien_fleming_spending(t, alpha: float = 0.05):
    """Lan–DeMets O'Brien–Fleming-type spending: two-sided α spent by information fraction t.

    Each side spends the one-sided function at α/2, f(t; α/2) = 2 − 2 Φ(z_{1−α/4} / √t), the convention
    of gsDesign's ``sfLDOF`` and rpact's ``asOF``; the total is twice that.

    Parameters
    ----------
    t : float or array in [0, 1]
    alpha : float
        Two-sided level.

    Returns
    -------
    float or numpy.ndarray
        2 f(t; α/2): 0 at t = 0, α at t = 1.
    """
    alpha = check_alpha(alpha)
    t = np.asarray(t, dtype=float)
    if np.any((t < 0) | (t > 1)):
        raise ValueError(f"information fractions must lie in [0, 1], got {t!r}")
    with np.errstate(divide="ignore"):
        one_sided = np.where(t > 0, 2.0 - 2.0 * stats.norm.cdf(stats.norm.ppf(1 - alpha / 4) / np.sqrt(t)), 0.0)
    value = 2.0 * one_sided
    return float(value) if value.ndim == 0 else value


def _simpson_weights(n: int, h: float) -> np.ndarray:
    w = np.ones(n)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    return w * h / 3.0


class _Recursion:
    """Sub-density of the score S_k = Z_k √t_k on the continuation region, look by look."""

    def __init__(self):
        self.grid = None  # S values
        self.density = None  # sub-density at grid
        self.t_prev = 0.0

    def exit_probability(self, c: float, t: float) -> float:
        """P(|Z_k| ≥ c and no earlier exit) for a look at information fraction t."""
        bound = c * np.sqrt(t)
        if self.grid is None:
            return float(2.0 * stats.norm.sf(c))
        sd = np.sqrt(t - self.t_prev)
        tail = stats.norm.sf((bound - self.grid) / sd) + stats.norm.cdf((-bound - self.grid) / sd)
        return float(np.sum(self.weights * self.density * tail))

    def advance(self, c: float, t: float) -> float:
        """Move to the look at t with boundary c; returns the probability of continuing."""
        bound = c * np.sqrt(t)
        grid = np.linspace(-bound, bound, _GRID)
        if self.grid is None:
            density = stats.norm.pdf(grid, scale=np.sqrt(t))
        else:
            sd = np.sqrt(t - self.t_prev)
            kernel = stats.norm.pdf((grid[:, None] - self.grid[None, :]) / sd) / sd
            density = kernel @ (self.weights * self.density)
        self.grid, self.density, self.t_prev = grid, density, t
        self.weights = _simpson_weights(_GRID, grid[1] - grid[0])
        return float(np.sum(self.weights * density))


@dataclass(frozen=True)
class GroupSequentialBoundaries:
    """Two-sided symmetric group-sequential boundaries.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per look: ``look`` (1 …), ``information_fraction``, ``z`` (reject when |Z| ≥ z),
        ``nominal_p`` (two-sided, 2 (1 − Φ(z))), ``alpha_spent`` (cumulative probability of a rejection
        by this look under the null), ``alpha_increment``.
    alpha : float
    spending : str
    """

    table: pd.DataFrame
    alpha: float
    spending: str

    @property
    def z(self) -> np.ndarray:
        """Boundaries on the z scale, one per look."""
        return self.table["z"].to_numpy()

    def t_critical(self, n_labels: Sequence[int]) -> np.ndarray:
        """Critical |t| of a paired t on ``n_labels`` labels at each look (nominal-p matching).

        Parameters
        ----------
        n_labels : sequence of int
            Labels analysed at each look (≥ 2), as many as looks.

        Returns
        -------
        numpy.ndarray
            t_{n_k − 1} quantile at 1 − nominal_p_k / 2.
        """
        n = np.asarray(list(n_labels), dtype=float)
        if n.shape != (len(self.table),) or np.any(n < 2):
            raise ValueError(f"n_labels must give ≥ 2 labels for each of the {len(self.table)} looks, got "
                             f"{list(n_labels)}")
        return stats.t.isf(self.table["nominal_p"].to_numpy() / 2.0, n - 1.0)


def group_sequential_boundaries(n_looks: int | None = None, information_fractions: Sequence[float] | None = None,
                                alpha: float = 0.05, spending: str = "obrien_fleming") -> GroupSequentialBoundaries:
    """Two-sided boundaries of a group-sequential test with K looks.

    Parameters
    ----------
    n_looks : int, optional
        K equally spaced looks (information fractions k / K).
    information_fractions : sequence of float, optional
        Increasing fractions in (0, 1], the last 1 (``"obrien_fleming"`` only; otherwise equally spaced).
    alpha : float
        Two-sided level.
    spending : {"obrien_fleming", "obrien_fleming_classic", "pocock"}

    Returns
    -------
    GroupSequentialBoundaries
    """
    alpha = check_alpha(alpha)
    spending = check_choice(spending, SPENDING, "spending")
    if (n_looks is None) == (information_fractions is None):
        raise ValueError("give exactly one of n_looks and information_fractions")
    if information_fractions is None:
        if int(n_looks) < 1:
            raise ValueError(f"n_looks must be ≥ 1, got {n_looks!r}")
        t = np.arange(1, int(n_looks) + 1) / int(n_looks)
    else:
        t = np.asarray(list(information_fractions), dtype=float)
        if t.size < 1 or np.any(np.diff(t) <= 0) or t[0] <= 0 or not np.isclose(t[-1], 1.0):
            raise ValueError(f"information_fractions must increase within (0, 1] and end at 1, got {t.tolist()}")
        if spending != "obrien_fleming" and not np.allclose(t, np.arange(1, t.size + 1) / t.size):
            raise ValueError(f"spending {spending!r} needs equally spaced looks; use 'obrien_fleming'")
    K = t.size
    if spending == "obrien_fleming":
        z, spent = _spending_boundaries(t, alpha)
    else:
        shape = np.sqrt(K / np.arange(1, K + 1)) if spending == "obrien_fleming_classic" else np.ones(K)
        total = lambda C: _exit_probabilities(C * shape, t)[-1] - alpha  # noqa: E731
        C = optimize.brentq(total, 0.5, 10.0, xtol=1e-10)
        z = C * shape
        spent = _exit_probabilities(z, t)
    table = pd.DataFrame({"look": np.arange(1, K + 1), "information_fraction": t, "z": z,
                          "nominal_p": 2.0 * stats.norm.sf(z), "alpha_spent": spent,
                          "alpha_increment": np.diff(np.concatenate([[0.0], spent]))})
    return GroupSequentialBoundaries(table=table, alpha=alpha, spending=spending)


def _spending_boundaries(t: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    target = obrien_fleming_spending(t, alpha)
    recursion, z, spent, cumulative = _Recursion(), [], [], 0.0
    for k, tk in enumerate(t):
        increment = target[k] - (target[k - 1] if k else 0.0)
        if increment <= 1e-15:
            c = 40.0
        else:
            c = optimize.brentq(lambda c: recursion.exit_probability(c, tk) - increment, 0.01, 40.0, xtol=1e-10)  # noqa: B023
        cumulative += recursion.exit_probability(c, tk)
        recursion.advance(c, tk)
        z.append(c)
        spent.append(cumulative)
    return np.array(z), np.array(spent)


def _exit_probabilities(z: np.ndarray, t: np.ndarray) -> np.ndarray:
    recursion, spent, cumulative = _Recursion(), [], 0.0
    for c, tk in zip(z, t):
        cumulative += recursion.exit_probability(c, tk)
        recursion.advance(c, tk)
        spent.append(cumulative)
    return np.array(spent)


def conditional_power(z: float, information_fraction: float, drift: float, final_z: float) -> float:
    """Probability that the final statistic exceeds ``final_z`` given the interim Z and a drift.

    Brownian-motion (B-value) form: with B(t) = Z √t and B(1) − B(t) ~ N(θ (1 − t), 1 − t),
    CP = 1 − Φ((c − Z √t − θ (1 − t)) / √(1 − t)) (Lachin 2005, Statistics in Medicine 24:2747).

    Parameters
    ----------
    z : float
        Interim Z (positive when b − a > 0).
    information_fraction : float in (0, 1)
    drift : float
        θ = E[Z at full information]: effect / SE of the final estimate.
    final_z : float
        Boundary of the final look.

    Returns
    -------
    float
    """
    t = float(information_fraction)
    if not 0.0 < t < 1.0:
        raise ValueError(f"information_fraction must lie in (0, 1), got {information_fraction!r}")
    return float(stats.norm.sf((final_z - z * np.sqrt(t) - drift * (1.0 - t)) / np.sqrt(1.0 - t)))


@dataclass(frozen=True)
class SequentialDecision:
    """What the stopping rule says after the looks done so far.

    Attributes
    ----------
    decision : str
        ``"continue"``, ``"stop_efficacy"`` (|t| crossed the boundary; the sign of ``difference`` says which
        variant), ``"stop_futility"`` (conditional power under the planning effect below the threshold),
        ``"final_not_significant"`` (last look, boundary not crossed) or ``"too_few_labels"``.
    looks : pandas.DataFrame
        One row per look reached: ``look, n_labels, difference, sd, t, df, p_value, t_critical,
        nominal_p, crossed, conditional_power``.
    stopped_at : int or None
        Look at which the rule stopped.
    """

    decision: str
    looks: pd.DataFrame
    stopped_at: int | None


def sequential_decision(differences: Sequence[float], block_size: int, max_labels: int,
                        boundaries: GroupSequentialBoundaries, planning_effect: float,
                        futility_conditional_power: float = 0.1, futility_from_look: int = 2) -> SequentialDecision:
    """Apply the group-sequential paired t to label differences in the order the labels were run.

    Parameters
    ----------
    differences : sequence of float
        Per-label paired differences b − a (probability units), in the design's label order; only complete
        blocks are looked at.
    block_size : int
        Labels per look.
    max_labels : int
        Labels at the last look (``block_size`` × number of looks).
    boundaries : GroupSequentialBoundaries
        With ``max_labels / block_size`` looks.
    planning_effect : float
        Effect the futility rule's conditional power assumes (probability units, > 0).
    futility_conditional_power : float
        Stop for futility when the conditional power is below this (non-binding).
    futility_from_look : int
        First look at which futility is assessed.

    Returns
    -------
    SequentialDecision
    """
    d = np.asarray(list(differences), dtype=float)
    if not np.all(np.isfinite(d)):
        raise ValueError("differences must be finite")
    K = len(boundaries.table)
    if int(block_size) * K != int(max_labels):
        raise ValueError(f"max_labels ({max_labels}) must equal block_size ({block_size}) × looks ({K})")
    if d.size > int(max_labels):
        raise ValueError(f"{d.size} differences exceed max_labels {max_labels}")
    looks = min(d.size // int(block_size), K)
    n_looks = [int(block_size) * (k + 1) for k in range(K)]
    t_crit = boundaries.t_critical(n_looks)
    rows, decision, stopped = [], "too_few_labels" if looks == 0 else "continue", None
    for k in range(looks):
        n = n_looks[k]
        x = d[:n]
        mean, sd = float(x.mean()), float(x.std(ddof=1))
        t_value = mean / (sd / np.sqrt(n)) if sd > 0 else (np.inf * np.sign(mean) if mean else 0.0)
        p = float(2.0 * stats.t.sf(abs(t_value), n - 1))
        crossed = bool(abs(t_value) >= t_crit[k])
        cp = np.nan
        if k + 1 < K and sd > 0:
            drift = float(planning_effect) / (sd / np.sqrt(int(max_labels)))
            z_now = float(np.sign(t_value) * stats.norm.isf(p / 2.0)) if p > 0 else float(np.sign(t_value) * 40)
            cp = conditional_power(z_now, n / int(max_labels), drift, float(boundaries.z[-1]))
        rows.append({"look": k + 1, "n_labels": n, "difference": mean, "sd": sd, "t": float(t_value), "df": n - 1,
                     "p_value": p, "t_critical": float(t_crit[k]), "nominal_p": float(boundaries.table["nominal_p"].iloc[k]),
                     "crossed": crossed, "conditional_power": cp})
        if crossed:
            decision, stopped = "stop_efficacy", k + 1
            break
        if k + 1 >= int(futility_from_look) and k + 1 < K and cp < float(futility_conditional_power):
            decision, stopped = "stop_futility", k + 1
            break
        if k + 1 == K:
            decision, stopped = "final_not_significant", k + 1
    return SequentialDecision(decision=decision, looks=pd.DataFrame(rows), stopped_at=stopped)
