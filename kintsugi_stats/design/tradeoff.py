"""What a seed design costs: measured unit costs and the states × labels × attempts trade-off per core-hour.

Tables read
-----------
``downstream/units.parquet``
    The campaign's unit log: ``unit_id, stage, status, wall_time_s, detail`` (JSON with ``attempts`` for
    an eval unit).  Every unit runs single-threaded on one core (the campaign's ``threads`` setting), so a
    unit's wall time is its cost in core-seconds.

The paired mean difference over S labels, J states and K attempts has variance
``2 (σ²_va + σ²_vac / J + σ²_e / (J K)) / S`` (plus ``2 σ²_vc / J`` when the claim is about states in
general rather than the frozen set); a label pair costs two trainings and two evaluations of J × K
attempts.  :func:`design_tradeoff` spends a core-hour budget on each (J, K) and reports what it buys.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats.design.components import COMPONENTS, VarianceComponents
from kintsugi_stats.design.power import paired_power
from kintsugi_stats.downstream.progress import detail_field
from kintsugi_stats.validation import check_alpha, require_columns

__all__ = ["UnitCosts", "unit_costs", "design_tradeoff"]


@dataclass(frozen=True)
class UnitCosts:
    """Measured costs of the campaign's units (core-seconds; one core per unit).

    Attributes
    ----------
    train_s : float
        Mean core-seconds of one training unit (decode + optimizer steps + save).
    eval_s_per_attempt : dict str → float
        Mean core-seconds per attempt of each eval kind (``A_recovery``, ``B_clean``, ...): the unit's wall
        time over its attempts.
    table : pandas.DataFrame
        ``stage, kind, units, mean_s, median_s, mean_s_per_attempt`` per stage (and eval kind).
    """

    train_s: float
    eval_s_per_attempt: dict
    table: pd.DataFrame


def unit_costs(units_log: pd.DataFrame) -> UnitCosts:
    """Mean cost of a training unit and of one eval attempt per kind, from the unit log.

    Parameters
    ----------
    units_log : pandas.DataFrame
        ``downstream/units.parquet``; the last ``done`` row of each unit counts.

    Returns
    -------
    UnitCosts

    Raises
    ------
    ValueError
        No finished training or eval unit, or an eval unit whose ``detail`` lacks ``attempts``.
    """
    require_columns(units_log, ["unit_id", "stage", "status", "wall_time_s", "detail"], "units log")
    done = units_log[units_log["status"] == "done"].drop_duplicates("unit_id", keep="last")
    train = done[done["stage"] == "train"]
    evals = done[done["stage"] == "eval"].copy()
    if train.empty or evals.empty:
        raise ValueError(f"units log: needs finished 'train' and 'eval' units; it has {len(train)} and "
                         f"{len(evals)}")
    evals["kind"] = evals["unit_id"].str.partition("__")[2]
    evals["attempts"] = detail_field(evals, "attempts").astype(float)
    bad = evals["attempts"].isna() | (evals["attempts"] <= 0)
    if bad.any():
        raise ValueError(f"units log: eval unit(s) {evals.loc[bad, 'unit_id'].tolist()[:3]} have no positive "
                         "'attempts' in their detail")
    evals["per_attempt"] = evals["wall_time_s"] / evals["attempts"]
    rows = [{"stage": "train", "kind": "", "units": len(train), "mean_s": float(train["wall_time_s"].mean()),
             "median_s": float(train["wall_time_s"].median()), "mean_s_per_attempt": np.nan}]
    per_attempt = {}
    for kind, group in evals.groupby("kind", sort=True):
        per_attempt[kind] = float(group["per_attempt"].mean())
        rows.append({"stage": "eval", "kind": kind, "units": len(group), "mean_s": float(group["wall_time_s"].mean()),
                     "median_s": float(group["wall_time_s"].median()), "mean_s_per_attempt": per_attempt[kind]})
    return UnitCosts(train_s=float(train["wall_time_s"].mean()), eval_s_per_attempt=per_attempt,
                     table=pd.DataFrame(rows))


def design_tradeoff(components: VarianceComponents, costs: UnitCosts, budget_core_hours: float,
                    n_states: Sequence[int], n_attempts: Sequence[int], effect: float, alpha: float = 0.05,
                    eval_kind: str = "A_recovery") -> pd.DataFrame:
    """Spend a core-hour budget on label pairs for each (states, attempts) design; what does it buy?

    Parameters
    ----------
    components : VarianceComponents
        Probability-scale components of the protocol (:func:`~kintsugi_stats.design.variance_components`).
        A design with more states than evaluated extrapolates the per-state terms (states must come from
        the same population; the frozen set would have to grow).
    costs : UnitCosts
    budget_core_hours : float
        Core-hours for trainings and evaluations of both arms.
    n_states, n_attempts : sequence of int
        Grid of states per evaluation and attempts per state.
    effect : float
        Difference the power column refers to (probability units).
    alpha : float
        Two-sided level of the paired t.
    eval_kind : str
        Eval kind whose per-attempt cost is charged.

    Returns
    -------
    pandas.DataFrame
        One row per (n_states, n_attempts): ``core_s_per_pair`` (2 trainings + 2 evaluations),
        ``n_pairs`` (affordable, ⌊budget / cost⌋), ``sd_difference`` (one label's paired difference),
        ``se`` (of the mean difference, frozen states), ``se_states_random`` (adding 2 σ²_vc / J for a claim
        about states in general), ``half_width`` (t_{1−α/2, n−1} · se), ``power`` (paired t at ``effect``;
        NaN under 2 pairs) and ``information_per_core_hour`` (1 / (se² · budget)).
    """
    alpha = check_alpha(alpha)
    if eval_kind not in costs.eval_s_per_attempt:
        raise ValueError(f"eval_kind {eval_kind!r} has no measured cost; known: {sorted(costs.eval_s_per_attempt)}")
    budget_s = float(budget_core_hours) * 3600.0
    if not budget_s > 0:
        raise ValueError(f"budget_core_hours must be positive, got {budget_core_hours!r}")

    v = {name: components.variance(name) for name in COMPONENTS}
    per_attempt = costs.eval_s_per_attempt[eval_kind]
    rows = []
    for J in n_states:
        for K in n_attempts:
            J, K = int(J), int(K)
            if J < 1 or K < 1:
                raise ValueError(f"n_states and n_attempts must be ≥ 1, got {J} and {K}")
            run = v["variant_label"] + v["variant_label_state"] / J + v["attempt"] / (J * K)
            sd_d = float(np.sqrt(2.0 * run))
            cost = 2.0 * (costs.train_s + J * K * per_attempt)
            n = int(budget_s // cost)
            se = sd_d / np.sqrt(n) if n >= 1 else np.nan
            se_states = float(np.sqrt(se ** 2 + 2.0 * v["variant_state"] / J)) if n >= 1 else np.nan
            ok = n >= 2 and sd_d > 0
            rows.append({"n_states": J, "n_attempts": K, "core_s_per_pair": cost, "n_pairs": n,
                         "sd_difference": sd_d, "se": float(se), "se_states_random": se_states,
                         "half_width": float(stats.t.ppf(1 - alpha / 2, n - 1) * se) if n >= 2 else np.nan,
                         "power": paired_power(effect, sd_d, n, alpha) if ok else np.nan,
                         "information_per_core_hour": (float(1.0 / (se ** 2 * budget_core_hours)) if n >= 1 and se > 0
                                                       else (np.inf if n >= 1 else np.nan))})
    return pd.DataFrame(rows)
