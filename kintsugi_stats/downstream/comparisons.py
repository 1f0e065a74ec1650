"""Table IV and the comparisons between variants: per-cell rates, per-bin rates, differences, non-inferiority.

Inference
---------
The training seed is the unit of replication (:mod:`kintsugi_stats.comparisons`): a cell's interval is the t
interval on the seed-level rates (``n_seeds − 1`` df), a difference between two independently trained arms
is Welch's t on their seed-level rates (:func:`kintsugi_stats.comparisons.paired_difference`,
``pairing="unpaired"``, rows paired on ``start_id`` and ``attempt_index``).  Within a seed the frozen state
is the replication, not the attempt: a deterministic policy restarted from a bit-exactly restored state
mostly repeats itself (:func:`attempt_agreement`).

Every function takes :func:`kintsugi_stats.downstream.load_downstream_evals` output.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats.comparisons import non_inferiority, paired_difference, per_seed_rates, precision_floor
from kintsugi_stats.downstream.evals import TABLE_IV_COLUMNS, VARIANTS, _require_evals
from kintsugi_stats.paper import VARIANT_SUCCESS_PCT
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.validation import (
    binary_outcome,
    check_confidence,
    check_margin,
    require_columns,
    require_no_missing,
)

__all__ = ["COMPARISONS", "NON_INFERIORITY_MARGIN", "table_iv", "per_bin_rates", "paired_comparisons",
           "floored_comparisons", "clean_non_inferiority", "attempt_agreement"]

#: Differences reported (a, b): b − a.
COMPARISONS = (("V2", "V3"), ("V1", "V3"), ("V0", "V3"), ("V3", "V4"))
#: Non-inferiority margin of V3 against V0 on the clean track (probability units: 5 percentage points).
NON_INFERIORITY_MARGIN = 0.05


def _t_interval(mean: float, sd: float, n: int, confidence: float) -> tuple[float, float, float]:
    """t interval on n seed-level rates with sample SD ``sd``: (lower, upper, df), clipped to [0, 1]."""
    if n < 2 or not np.isfinite(sd):
        return float("nan"), float("nan"), float("nan")
    half = stats.t.ppf(0.5 + confidence / 2.0, n - 1) * sd / np.sqrt(n)
    return float(max(0.0, mean - half)), float(min(1.0, mean + half)), float(n - 1)


def table_iv(evals: pd.DataFrame, confidence: float = 0.95) -> pd.DataFrame:
    """Table IV: success per column and variant, with seed-level spread and a t interval valid with 3 seeds.

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output (rows with a null ``column`` are ignored).
    confidence : float
        Two-sided level of the interval.

    Returns
    -------
    pandas.DataFrame
        One row per column × variant of :data:`TABLE_IV_COLUMNS` × :data:`VARIANTS` (present or not):
        ``column, variant, n_seeds, seeds`` (comma-separated labels), ``mean_rate`` (mean of the per-seed
        success rates), ``sd_between_seeds`` (ddof 1), ``se`` (sd / √n), ``df`` (n − 1), ``lower, upper``
        (mean ± t_{(1+conf)/2, n−1} · se, clipped to [0, 1]; NaN with fewer than 2 seeds), ``successes,
        attempts, pooled_rate`` and ``paper_pct`` (:data:`kintsugi_stats.paper.VARIANT_SUCCESS_PCT`; NaN for V4).
        Rates in probability units.
    """
    confidence = check_confidence(confidence)
    _require_evals(evals)
    rows = evals[evals["column"].notna()]
    paper = VARIANT_SUCCESS_PCT.set_index("variant")
    out = []
    if len(rows):
        rates = per_seed_rates(rows, strata=("column",))
        per_seed = rates.per_seed
        summary = rates.summary.set_index(["column", "variant"])
    for column in TABLE_IV_COLUMNS:
        for variant in VARIANTS:
            row = {"column": column, "variant": variant, "n_seeds": 0, "seeds": "", "mean_rate": np.nan,
                   "sd_between_seeds": np.nan, "se": np.nan, "df": np.nan, "lower": np.nan, "upper": np.nan,
                   "successes": 0, "attempts": 0, "pooled_rate": np.nan}
            if len(rows) and (column, variant) in summary.index:
                s = summary.loc[(column, variant)]
                seeds = per_seed[(per_seed["column"] == column) & (per_seed["variant"] == variant)]
                n = int(s["n_seeds"])
                lower, upper, df = _t_interval(float(s["mean_rate"]), float(s["sd_between_seeds"]), n, confidence)
                row.update(n_seeds=n, seeds=", ".join(str(v) for v in sorted(seeds["training_seed"])),
                           mean_rate=float(s["mean_rate"]), sd_between_seeds=float(s["sd_between_seeds"]),
                           se=float(s["se_mean"]), df=df, lower=lower, upper=upper,
                           successes=int(seeds["successes"].sum()), attempts=int(s["attempts"]),
                           pooled_rate=float(s["pooled_rate"]))
            row["paper_pct"] = float(paper.loc[variant, column]) if variant in paper.index else np.nan
            out.append(row)
    return pd.DataFrame(out)


def per_bin_rates(evals: pd.DataFrame, columns: Sequence[str] = ("A_difficulty", "A_frames")) -> pd.DataFrame:
    """Protocol A success per difficulty bin: per column × variant × bin, seed-level mean and pooled k/n.

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output with the ``bin`` column of the protocol A rows.
    columns : sequence of str
        Table IV columns to split (protocol A ones).

    Returns
    -------
    pandas.DataFrame
        ``column, variant, bin, n_seeds, mean_rate, sd_between_seeds, successes, attempts, pooled_rate``
        (empty when no row of ``columns`` is present).
    """
    _require_evals(evals)
    rows = evals[evals["column"].isin(list(columns))]
    names = ["column", "variant", "bin", "n_seeds", "mean_rate", "sd_between_seeds", "successes", "attempts",
             "pooled_rate"]
    if rows.empty:
        return pd.DataFrame(columns=names)
    require_columns(rows, ["bin"], "downstream evals (protocol A rows)")
    require_no_missing(rows, ["bin"], "downstream evals (protocol A rows)")
    rates = per_seed_rates(rows, strata=("column", "bin"))
    successes = rates.per_seed.groupby(["column", "bin", "variant"])["successes"].sum().rename("successes")
    summary = rates.summary.merge(successes.reset_index(), on=["column", "bin", "variant"])
    order = {b: i for i, b in enumerate(("hard", "medium", "easy"))}
    summary = summary.assign(_c=summary["column"].map(list(columns).index),
                             _v=summary["variant"].map(lambda v: VARIANTS.index(v) if v in VARIANTS else 99),
                             _b=summary["bin"].map(lambda b: order.get(b, 99)))
    summary = summary.sort_values(["_c", "_v", "_b"]).reset_index(drop=True)
    return summary[names]


def _arm_status(rows: pd.DataFrame, variant: str) -> str:
    n = rows.loc[rows["variant"] == variant, "training_seed"].nunique()
    return "" if n >= 2 else f"{variant} has {n} training seed(s) here; a seed-level interval needs 2"


def paired_comparisons(
    evals: pd.DataFrame,
    comparisons: Sequence[tuple[str, str]] = COMPARISONS,
    columns: Sequence[str] = TABLE_IV_COLUMNS,
    confidence: float = 0.95,
    pair_on: Sequence[str] = ("start_id", "attempt_index"),
) -> pd.DataFrame:
    """Differences b − a per Table IV column: Welch's t on seed-level rates over paired rows.

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output.
    comparisons : sequence of (a, b)
        Default :data:`COMPARISONS`: V3−V2, V3−V1, V3−V0, V4−V3.
    columns : sequence of str
        Table IV columns compared.
    confidence : float
        Two-sided level.
    pair_on : sequence of str
        Rows are kept where this key occurs in both arms (every seed evaluates the same frozen starts and
        attempt indices, so state effects cancel); passed to
        :func:`kintsugi_stats.comparisons.paired_difference` with ``pairing="unpaired"`` (the arms are
        trained independently: Welch–Satterthwaite df) and no secondary methods.

    Returns
    -------
    pandas.DataFrame
        ``column, a, b, comparison, status`` (``"ok"`` or why the cell is empty: an arm with fewer than two
        seeds, or no shared starts), ``rate_a, rate_b, difference, lower, upper, se, df, p_value, method,
        n_states, n_seeds_a, n_seeds_b, n_rows_dropped`` (probability units).
    """
    confidence = check_confidence(confidence)
    out = []
    for row, rows in _comparison_cells(evals, comparisons, columns, pair_on, require_shared_keys=True):
        if row["status"] == "ok":
            a, b = row["a"], row["b"]
            result = paired_difference(rows, a, b, pair_on=pair_on, pairing="unpaired",
                                       resampling=Resampling(confidence=confidence), secondary=(), strata=("column",))
            row.update(rate_a=result.rate_a, rate_b=result.rate_b, difference=result.difference, lower=result.lower,
                       upper=result.upper, se=result.se, df=result.df, p_value=result.p_value, method=result.method,
                       n_states=result.n_states, n_seeds_a=result.n_seeds_a, n_seeds_b=result.n_seeds_b,
                       n_rows_dropped=result.n_rows_dropped)
        out.append(row)
    names = ["column", "a", "b", "comparison", "status", "rate_a", "rate_b", "difference", "lower", "upper", "se",
             "df", "p_value", "method", "n_states", "n_seeds_a", "n_seeds_b", "n_rows_dropped"]
    return pd.DataFrame(out, columns=names)


_FLOOR_COLUMNS = ["column", "a", "b", "comparison", "status", "difference", "se", "se_binomial", "se_floor",
                  "se_floored", "floor_binds", "lower", "upper", "lower_floored", "upper_floored", "se_population",
                  "lower_population", "upper_population", "sd_variant_state", "sd_seed_a", "sd_seed_b", "sd_floor_a",
                  "sd_floor_b", "df", "n_states"]


def floored_comparisons(
    evals: pd.DataFrame,
    comparisons: Sequence[tuple[str, str]] = COMPARISONS,
    columns: Sequence[str] = TABLE_IV_COLUMNS,
    confidence: float = 0.95,
    pair_on: Sequence[str] = ("start_id", "attempt_index"),
) -> pd.DataFrame:
    """The differences of :func:`paired_comparisons` with their precision floors.

    Per Table IV column and comparison, :func:`kintsugi_stats.comparisons.precision_floor` (Welch, rows paired
    on ``pair_on``): the empirical seed-level SE, the floor that the binomial and seed × state variation
    alone imply, the floored SE and interval (``floor_binds`` where the empirical SE is below the floor), and
    the SE and interval for a claim about states in general (the variant × state term added).

    Returns
    -------
    pandas.DataFrame
        :data:`_FLOOR_COLUMNS`, probability units; ``status`` is ``"ok"`` or why the row is empty (an arm with
        fewer than two seeds, no shared starts).
    """
    confidence = check_confidence(confidence)
    out = []
    for row, rows in _comparison_cells(evals, comparisons, columns, pair_on, require_shared_keys=False):
        if row["status"] != "ok":
            out.append(row)
            continue
        a, b = row["a"], row["b"]
        try:
            floor = precision_floor(rows, a, b, pair_on=pair_on, pairing="unpaired", confidence=confidence,
                                    strata=("column",))
        except ValueError as error:  # no shared starts / too few complete starts: say so in the row
            row["status"] = str(error)
            out.append(row)
            continue
        row.update(difference=floor.difference, se=floor.se_empirical, se_binomial=floor.se_binomial,
                   se_floor=floor.se_floor, se_floored=floor.se_floored, floor_binds=floor.floor_binds,
                   lower=floor.lower, upper=floor.upper,
                   lower_floored=floor.lower_floored, upper_floored=floor.upper_floored,
                   se_population=floor.se_population, lower_population=floor.lower_population,
                   upper_population=floor.upper_population, sd_variant_state=floor.sd_variant_state,
                   sd_seed_a=floor.sd_seed["a"], sd_seed_b=floor.sd_seed["b"], sd_floor_a=floor.sd_floor["a"],
                   sd_floor_b=floor.sd_floor["b"], df=floor.df, n_states=floor.n_states)
        out.append(row)
    return pd.DataFrame(out, columns=_FLOOR_COLUMNS)


def _comparison_cells(evals: pd.DataFrame, comparisons: Sequence[tuple[str, str]], columns: Sequence[str],
                      pair_on: Sequence[str], require_shared_keys: bool):
    """``(row, column_rows)`` per Table IV column and comparison ``(a, b)``, in order.

    ``row`` starts ``{column, a, b, comparison, status}``; ``status`` is ``"ok"`` or why the cell stays empty
    (an arm with fewer than two seeds; with ``require_shared_keys``, no shared ``pair_on`` keys).
    """
    _require_evals(evals, list(pair_on))
    for column in columns:
        if column not in TABLE_IV_COLUMNS:
            raise ValueError(f"columns: unknown Table IV column {column!r}; known: {list(TABLE_IV_COLUMNS)}")
        rows = evals[evals["column"] == column]
        for a, b in comparisons:
            row = {"column": column, "a": a, "b": b, "comparison": f"{b} − {a}", "status": "ok"}
            problems = [p for p in (_arm_status(rows, a), _arm_status(rows, b)) if p]
            if not problems and require_shared_keys:
                keys_a = pd.MultiIndex.from_frame(rows.loc[rows["variant"] == a, list(pair_on)])
                keys_b = pd.MultiIndex.from_frame(rows.loc[rows["variant"] == b, list(pair_on)])
                if len(keys_a.intersection(keys_b)) == 0:
                    problems = [f"{a} and {b} share no {list(pair_on)} keys"]
            if problems:
                row["status"] = "; ".join(problems)
            yield row, rows


def clean_non_inferiority(
    evals: pd.DataFrame,
    reference: str = "V0",
    tested: str = "V3",
    margin: float = NON_INFERIORITY_MARGIN,
    confidence: float = 0.95,
    column: str = "B_clean",
    pair_on: Sequence[str] = ("start_id", "attempt_index"),
) -> dict:
    """Is ``tested`` non-inferior to ``reference`` on the clean track (H1: b − a > −margin)?

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output.
    reference, tested : str
        Variants a and b.
    margin : float
        Non-inferiority margin in probability units (default 0.05 = 5 percentage points).
    confidence : float
        One-sided level of the lower bound.
    column : str
        Table IV column (default ``B_clean``).
    pair_on : sequence of str
        Pairing key (see :func:`paired_comparisons`).

    Returns
    -------
    dict
        ``reference, tested, column, margin, confidence, status`` and, when both arms have ≥ 2 seeds,
        ``difference, lower_bound, non_inferior, p_value, method, se, df`` of
        :func:`kintsugi_stats.comparisons.non_inferiority` (seed-level Welch t).
    """
    margin = check_margin(margin)
    confidence = check_confidence(confidence)
    _require_evals(evals, list(pair_on))
    if column not in TABLE_IV_COLUMNS:
        raise ValueError(f"column: unknown Table IV column {column!r}; known: {list(TABLE_IV_COLUMNS)}")
    rows = evals[evals["column"] == column]
    out = {"reference": reference, "tested": tested, "column": column, "margin": margin, "confidence": confidence,
           "status": "ok"}
    problems = [p for p in (_arm_status(rows, reference), _arm_status(rows, tested)) if p]
    if problems:
        out["status"] = "; ".join(problems)
        return out
    result = non_inferiority(rows, reference, tested, margin, confidence=confidence, method="t", pair_on=pair_on,
                             pairing="unpaired", strata=("column",))
    out.update(difference=result.difference, lower_bound=result.lower_bound, non_inferior=result.non_inferior,
               p_value=result.p_value, method=result.method, se=result.se, df=result.df)
    return out


_AGREEMENT_COLUMNS = ["column", "variant", "policies", "states", "pairs", "attempts_per_pair", "mixed_pairs",
                      "mixed_share", "pooled_attempt_rate", "state_rate"]


def attempt_agreement(evals: pd.DataFrame) -> pd.DataFrame:
    """How often the repeated attempts of one policy on one frozen state disagree, per Table IV cell.

    A policy is deterministic and the simulator restores a frozen state bit-exactly, so the attempts of one
    policy (training seed) from one state nearly always repeat the same outcome: within a policy the
    replication is the state, not the attempt.  This table shows how far that holds in the data.

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output, one row per attempt with ``column,
        variant, training_seed, start_id, attempt_index, success``; rows with a null ``column`` (runs
        outside Table IV) are ignored.

    Returns
    -------
    pandas.DataFrame
        One row per column × variant present, in :data:`TABLE_IV_COLUMNS` then :data:`VARIANTS` order
        (variants outside :data:`VARIANTS` last, by name): ``column, variant``, ``policies`` (distinct
        training seeds), ``states`` (distinct ``start_id``), ``pairs`` (policy × state pairs evaluated),
        ``attempts_per_pair`` (mean attempts per pair), ``mixed_pairs`` (pairs with 0 < successes <
        attempts), ``mixed_share`` (mixed_pairs / pairs), ``pooled_attempt_rate`` (successes / attempts
        over all rows of the cell) and ``state_rate`` (mean over pairs of the pair's success fraction;
        equal to the pooled rate when every pair has the same number of attempts).  Shares and rates in
        probability units; empty (with these columns) when no row has a Table IV column.

    Raises
    ------
    KeyError
        ``evals`` lacks one of the columns above.
    ValueError
        An unknown Table IV label in ``column``, missing values in ``training_seed`` / ``start_id`` /
        ``attempt_index``, a ``success`` that is not 0/1, or an attempt (column, variant, training_seed,
        start_id, attempt_index) that appears more than once.
    """
    key = ["column", "variant", "training_seed", "start_id"]
    _require_evals(evals, ["start_id", "attempt_index"])
    rows = evals[evals["column"].notna()]
    if rows.empty:
        return pd.DataFrame(columns=_AGREEMENT_COLUMNS)
    require_no_missing(rows, ["variant", "training_seed", "start_id", "attempt_index"], "downstream evals")
    repeated = rows.duplicated([*key, "attempt_index"], keep=False)
    if repeated.any():
        first = rows.loc[repeated, [*key, "attempt_index"]].iloc[0].tolist()
        raise ValueError(f"downstream evals: {int(repeated.sum())} rows repeat an attempt "
                         f"(column, variant, training_seed, start_id, attempt_index), e.g. {first}")
    frame = rows[key].copy()
    frame["_y"] = binary_outcome(rows, "success", "downstream evals")
    per_pair = frame.groupby(key, sort=False)["_y"].agg(successes="sum", attempts="size").reset_index()
    per_pair["fraction"] = per_pair["successes"] / per_pair["attempts"]
    per_pair["mixed"] = (per_pair["successes"] > 0) & (per_pair["successes"] < per_pair["attempts"])
    out = []
    for (column, variant), pairs in per_pair.groupby(["column", "variant"], sort=False):
        out.append({"column": column, "variant": variant, "policies": int(pairs["training_seed"].nunique()),
                    "states": int(pairs["start_id"].nunique()), "pairs": int(len(pairs)),
                    "attempts_per_pair": float(pairs["attempts"].mean()), "mixed_pairs": int(pairs["mixed"].sum()),
                    "mixed_share": float(pairs["mixed"].mean()),
                    "pooled_attempt_rate": float(pairs["successes"].sum() / pairs["attempts"].sum()),
                    "state_rate": float(pairs["fraction"].mean())})
    table = pd.DataFrame(out, columns=_AGREEMENT_COLUMNS)
    order = table.assign(_c=table["column"].map(TABLE_IV_COLUMNS.index),
                         _v=table["variant"].map(lambda v: VARIANTS.index(v) if v in VARIANTS else len(VARIANTS)))
    order = order.sort_values(["_c", "_v", "variant"], kind="stable")
    return order[_AGREEMENT_COLUMNS].reset_index(drop=True)
