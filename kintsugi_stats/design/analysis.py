"""The registered analyses of a design: the recipe stage, the primary look and the secondary family.

Everything here reads eval rows (``eval_outcomes`` tables with ``variant, training_seed, start_id,
attempt_index, success`` and, for a campaign run under a design, ``design_hash``) and applies exactly what
the design file says; nothing is chosen after the data.

* :func:`label_rates` — one success rate per (variant, seed label) on the rows given;
* :func:`label_differences` — paired differences b − a per label, in the design's label order, on starts
  both arms share;
* :func:`recipe_stage` — the recipe stage's per-label validation rates and its decision
  (:func:`~kintsugi_stats.design.registration.recipe_decision`);
* :func:`primary_analysis` — the group-sequential paired t of the primary contrast at the looks reached, the
  repeated confidence interval at the last look, and whether the rows may be called primary;
* :func:`secondary_family` — the secondary tests at the primary's stopping look, Holm-adjusted
  (``statsmodels.stats.multitest.multipletests``).

Repeated confidence interval
----------------------------
After a group-sequential test the fixed-sample t interval does not keep its level; the repeated
confidence interval (Jennison & Turnbull, *Group Sequential Methods*, 2000, ch. 9) at look k,
``mean ± c_k · sd / √n_k`` with ``c_k`` the look's critical t, covers the true difference at every look
simultaneously with probability ≥ 1 − α.  Both are reported; the repeated one is the registered interval.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats.comparisons import non_inferiority, paired_difference
from kintsugi_stats.design.registration import PrimaryStatus, RecipeDecision, primary_status, recipe_decision
from kintsugi_stats.design.sequential import SequentialDecision, group_sequential_boundaries, sequential_decision
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.validation import require_columns

__all__ = ["label_rates", "label_differences", "RecipeStage", "recipe_stage", "PrimaryAnalysis",
           "primary_analysis", "secondary_family"]

_PAIR_KEY = ("start_id", "attempt_index")


def label_rates(evals: pd.DataFrame, variant: str) -> pd.Series:
    """Success rate of each seed label of one variant.

    Parameters
    ----------
    evals : pandas.DataFrame
        Eval rows of one protocol and track (``variant, training_seed, success``).
    variant : str

    Returns
    -------
    pandas.Series
        Rate (probability) indexed by ``training_seed``, sorted by label.

    Raises
    ------
    ValueError
        The variant has no rows.
    """
    require_columns(evals, ["variant", "training_seed", "success"], "eval rows")
    rows = evals[evals["variant"] == variant]
    if rows.empty:
        raise ValueError(f"eval rows: no rows of variant {variant!r} (variants present: "
                         f"{sorted(map(str, evals['variant'].unique()))})")
    return rows.groupby("training_seed")["success"].mean().astype(float).sort_index()


def label_differences(evals: pd.DataFrame, a: str, b: str, labels: Sequence[int]) -> pd.DataFrame:
    """Paired differences b − a per seed label, in the order of ``labels``, on shared starts.

    Only the labels evaluated in both arms count, and only the leading run of such labels in the design's
    order: a look needs its block complete, so a later label finished before an earlier one waits.

    Parameters
    ----------
    evals : pandas.DataFrame
        Eval rows of one protocol and track with ``variant, training_seed, start_id, attempt_index,
        success``.
    a, b : str
        Variants; the difference is b − a.
    labels : sequence of int
        The design's campaign labels in run order.

    Returns
    -------
    pandas.DataFrame
        ``label, rate_a, rate_b, difference, n_states`` (probability units), one row per label of the leading
        complete run.

    Raises
    ------
    ValueError
        A label whose two arms were evaluated on different starts (named).
    """
    require_columns(evals, ["variant", "training_seed", *_PAIR_KEY, "success"], "eval rows")
    rows = []
    for label in labels:
        arm_a = evals[(evals["variant"] == a) & (evals["training_seed"] == label)]
        arm_b = evals[(evals["variant"] == b) & (evals["training_seed"] == label)]
        if arm_a.empty or arm_b.empty:
            break
        keys_a = set(map(tuple, arm_a[list(_PAIR_KEY)].to_numpy()))
        keys_b = set(map(tuple, arm_b[list(_PAIR_KEY)].to_numpy()))
        if keys_a != keys_b:
            raise ValueError(f"label {label}: {a} and {b} were evaluated on different starts "
                             f"({len(keys_a ^ keys_b)} (start_id, attempt_index) keys in one arm only)")
        rate_a, rate_b = float(arm_a["success"].mean()), float(arm_b["success"].mean())
        rows.append({"label": int(label), "rate_a": rate_a, "rate_b": rate_b, "difference": rate_b - rate_a,
                     "n_states": int(arm_a["start_id"].nunique())})
    return pd.DataFrame(rows, columns=["label", "rate_a", "rate_b", "difference", "n_states"])


@dataclass(frozen=True)
class RecipeStage:
    """The recipe stage: per-label validation rates under both recipes and the registered decision.

    Attributes
    ----------
    rates : pandas.DataFrame
        ``label, baseline, candidate, difference`` (probability units).
    decision : RecipeDecision
    """

    rates: pd.DataFrame
    decision: RecipeDecision


def recipe_stage(baseline: pd.DataFrame, candidate: pd.DataFrame, design: Mapping) -> RecipeStage:
    """Apply ``design["recipe"]["decision_rule"]`` to the two recipes' validation eval rows.

    Parameters
    ----------
    baseline, candidate : pandas.DataFrame
        Eval rows of ``design["recipe"]["variant"]`` on the validation start set, one table per recipe, on
        the labels ``design["labels"]["recipe"]``.
    design : mapping
        The validated design.

    Returns
    -------
    RecipeStage

    Raises
    ------
    ValueError
        Rows of a label outside the recipe labels, or the two recipes evaluated on different starts.
    """
    variant = design["recipe"]["variant"]
    allowed = set(design["labels"]["recipe"])
    for name, table in (("baseline", baseline), ("candidate", candidate)):
        extra = sorted(set(table["training_seed"].astype(int)) - allowed)
        if extra:
            raise ValueError(f"recipe stage: the {name} rows hold label(s) {extra} outside labels.recipe")
    keys = [set(map(tuple, t[list(_PAIR_KEY)].drop_duplicates().to_numpy())) for t in (baseline, candidate)]
    if keys[0] != keys[1]:
        raise ValueError("recipe stage: the baseline and candidate were evaluated on different starts")
    base, cand = label_rates(baseline, variant), label_rates(candidate, variant)
    rule = design["recipe"]["decision_rule"]
    decision = recipe_decision(base.to_dict(), cand.to_dict(), float(rule["sd_ratio_max"]),
                               float(rule["mean_difference_min"]), min_labels=len(allowed))
    shared = sorted(set(base.index) & set(cand.index))
    rates = pd.DataFrame({"label": shared, "baseline": base.loc[shared].to_numpy(),
                          "candidate": cand.loc[shared].to_numpy()})
    rates["difference"] = rates["candidate"] - rates["baseline"]
    return RecipeStage(rates=rates, decision=decision)


@dataclass(frozen=True)
class PrimaryAnalysis:
    """The primary contrast at the looks reached.

    Attributes
    ----------
    differences : pandas.DataFrame
        :func:`label_differences` of the primary contrast.
    sequential : SequentialDecision
        The stopping rule's decision and its looks table.
    status : PrimaryStatus
        Whether the rows may be called the primary result (design hash, complete labels, start set).
    difference, sd : float
        Mean and SD (ddof 1) of the label differences at the last look reached (probability units).
    n_labels : int
        Labels at the last look reached (0 before the first complete block).
    repeated_ci : tuple of float
        Repeated confidence interval at the last look (the registered interval; module docstring).
    fixed_ci : tuple of float
        The fixed-sample paired t interval on the same labels (for comparison only).
    p_value : float
        Two-sided paired t p-value at the last look (compare with the look's nominal p, not with α).
    """

    differences: pd.DataFrame
    sequential: SequentialDecision
    status: PrimaryStatus
    difference: float
    sd: float
    n_labels: int
    repeated_ci: tuple
    fixed_ci: tuple
    p_value: float


def _design_boundaries(design: Mapping):
    seq = design["sequential"]
    looks = int(seq["max_labels"]) // int(seq["block_size"])
    return group_sequential_boundaries(n_looks=looks, alpha=float(seq["alpha"]), spending=seq["spending"])


def _primary_rows(evals: pd.DataFrame, design: Mapping) -> pd.DataFrame:
    p = design["primary"]
    require_columns(evals, ["protocol", "matching", "budget", "variant", "training_seed"], "eval rows")
    return evals[(evals["protocol"] == p["protocol"]) & (evals["matching"] == p["matching"])
                 & np.isclose(evals["budget"].astype(float), float(p["budget"]))
                 & evals["variant"].isin([p["a"], p["b"]])]


def primary_analysis(evals: pd.DataFrame, design: Mapping, expected_hash: str,
                     test_start_digest: str | None = None) -> PrimaryAnalysis:
    """The registered primary analysis on the eval rows finished so far.

    Parameters
    ----------
    evals : pandas.DataFrame
        Eval rows of the campaign (any protocols; the primary's are selected by the design).
    design : mapping
        The validated design.
    expected_hash : str
        :func:`~kintsugi_stats.design.registration.design_hash` of the final design.
    test_start_digest : str, optional
        Digest of the registered test start set (checked by
        :func:`~kintsugi_stats.design.registration.primary_status`).

    Returns
    -------
    PrimaryAnalysis
    """
    p, seq = design["primary"], design["sequential"]
    rows = _primary_rows(evals, design)
    differences = label_differences(rows, p["a"], p["b"], design["labels"]["campaign"])
    boundaries = _design_boundaries(design)
    futility = seq["futility"]
    decision = sequential_decision(differences["difference"].to_numpy(), int(seq["block_size"]),
                                   int(seq["max_labels"]), boundaries, float(p["planning_effect"]),
                                   futility_conditional_power=float(futility["threshold"]),
                                   futility_from_look=int(futility["from_look"]))
    status = primary_status(rows, design, expected_hash, test_start_digest)
    nan2 = (float("nan"), float("nan"))
    if decision.looks.empty:
        return PrimaryAnalysis(differences, decision, status, float("nan"), float("nan"), 0, nan2, nan2, float("nan"))
    last = decision.looks.iloc[-1]
    n, mean, sd = int(last["n_labels"]), float(last["difference"]), float(last["sd"])
    se = sd / np.sqrt(n)
    critical = float(last["t_critical"])
    fixed = float(stats.t.isf(float(p["alpha"]) / 2.0, n - 1))
    return PrimaryAnalysis(differences=differences, sequential=decision, status=status, difference=mean, sd=sd,
                           n_labels=n, repeated_ci=(mean - critical * se, mean + critical * se),
                           fixed_ci=(mean - fixed * se, mean + fixed * se), p_value=float(last["p_value"]))


def secondary_family(evals: pd.DataFrame, design: Mapping, labels: Sequence[int],
                     reference_evals: pd.DataFrame | None = None) -> pd.DataFrame:
    """The design's secondary tests on ``labels`` (the primary's labels at its stopping look), Holm-adjusted.

    Parameters
    ----------
    evals : pandas.DataFrame
        Campaign eval rows with a ``column`` (Table IV column: ``B_clean``, ``B_disturbed``, ``G``, …).
    design : mapping
        The validated design.
    labels : sequence of int
        Seed labels to use for the campaign arms.
    reference_evals : pandas.DataFrame, optional
        Rows of a reference arm that is not trained per label (the non-inferiority test's V0), with the same
        ``column`` labels; appended to ``evals``.

    Returns
    -------
    pandas.DataFrame
        One row per family member: ``name, a, b, column, analysis, n_labels, difference, lower, upper,
        p_value, p_holm, reject`` (probability units; for non-inferiority ``lower`` is the one-sided bound,
        ``upper`` NaN and the p-value one-sided).
    """
    from statsmodels.stats.multitest import multipletests

    require_columns(evals, ["column", "variant", "training_seed", *_PAIR_KEY, "success"], "eval rows")
    secondary = design["secondary"]
    rows = []
    for test in secondary["family"]:
        cell = evals[(evals["column"] == test["column"]) & evals["variant"].isin([test["a"], test["b"]])]
        campaign = cell[cell["training_seed"].isin(list(labels))]
        if test["analysis"] == "non_inferiority_welch":
            if reference_evals is None:
                raise ValueError(f"secondary {test['name']!r}: non-inferiority against {test['a']} needs "
                                 f"reference_evals")
            reference = reference_evals[(reference_evals["column"] == test["column"])
                                        & (reference_evals["variant"] == test["a"])]
            table = pd.concat([campaign[campaign["variant"] == test["b"]], reference], ignore_index=True)
            result = non_inferiority(table, test["a"], test["b"], float(test["margin"]),
                                     confidence=1.0 - float(secondary["alpha"]), method="t", pair_on=_PAIR_KEY,
                                     pairing="unpaired", strata=("column",))
            rows.append({"name": test["name"], "a": test["a"], "b": test["b"], "column": test["column"],
                         "analysis": test["analysis"], "n_labels": int(campaign["training_seed"].nunique()),
                         "difference": result.difference, "lower": result.lower_bound, "upper": float("nan"),
                         "p_value": result.p_value})
        else:
            result = paired_difference(campaign, test["a"], test["b"], pair_on=_PAIR_KEY, pairing="label",
                                       resampling=Resampling(confidence=1.0 - float(secondary["alpha"])),
                                       secondary=(), strata=("column",))
            rows.append({"name": test["name"], "a": test["a"], "b": test["b"], "column": test["column"],
                         "analysis": test["analysis"], "n_labels": int(result.n_seeds_b), "difference": result.difference,
                         "lower": result.lower, "upper": result.upper, "p_value": result.p_value})
    table = pd.DataFrame(rows)
    if secondary["correction"] != "holm":
        raise ValueError(f"design: secondary.correction {secondary['correction']!r} is not implemented (holm)")
    reject, adjusted, _, _ = multipletests(table["p_value"].to_numpy(), alpha=float(secondary["alpha"]), method="holm")
    table["p_holm"], table["reject"] = adjusted, reject
    return table
