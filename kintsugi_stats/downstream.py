"""The downstream comparison (issue 13 items 7–9): Table IV, paired differences, acquisition cost, S_v(B).

Pure functions on the tables the downstream campaign (``kintsugi_sim.downstream``) writes under
``data/downstream/``; nothing here runs a simulator.  The campaign fills its tables unit by unit over days,
so every function accepts any subset of them and says which cells are still empty rather than failing.

Tables read
-----------
``downstream/eval/<run_id>__<kind>.parquet``
    ``eval_outcomes`` rows of one policy and one eval kind; ``run_id`` is
    ``{variant}_{matching}_b{budget:g}_s{seed}`` (``V0_none_b0_s{seed}`` for the nominal-only policy) and
    ``kind`` one of :data:`EVAL_KINDS`.
``vla/v0_s{seed}_eval_{clean,disturbed}_nominal.parquet``
    V0's Protocol B rows (issue 11), used for V0's B columns.
``downstream/training_manifest.parquet``
    One row per demo per run (``kintsugi_stats.training_manifest``): ``run_demos``, ``run_frames``.
``downstream/recovery/<V>_acquisition.parquet``
    One row per recording attempt (``success``, ``kept``, ``sim_steps``, ``n_frames``, ``wall_time_s``).
``branch_outcomes_corpus.parquet``
    The recoverability measurement (one row per continuation, ``policy_steps``) that V2, V3 and V4 select
    from and V1 does not need.
``downstream/units.parquet``
    The campaign's unit log.

Table IV columns (:data:`TABLE_IV_COLUMNS`)
-------------------------------------------
``A_difficulty`` / ``A_frames``: Protocol A (frozen recovery states), difficulty / frame-budget matching at
the main budget 1.0, V0 in both; ``B_disturbed`` / ``B_clean``: Protocol B, the main difficulty runs and V0;
``G``: Protocol G, the main difficulty runs and V0.  Runs at other budgets are outside the Table IV view
(``column`` is null); they feed the data-efficiency curves (:func:`budget_curves`).

Inference
---------
The training seed is the unit of replication (``kintsugi_stats.comparisons``): a cell's interval is the t
interval on the seed-level rates (``n_seeds − 1`` df), a difference between two independently trained arms
is Welch's t on their seed-level rates (:func:`kintsugi_stats.comparisons.paired_difference`,
``pairing="unpaired"``, rows paired on ``start_id`` and ``attempt_index``).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from kintsugi_stats.comparisons import non_inferiority, paired_difference, per_seed_rates
from kintsugi_stats.paper import VARIANT_SUCCESS_PCT
from kintsugi_stats.tables import validate_table
from kintsugi_stats.validation import check_confidence, check_margin, require_columns, require_no_missing

__all__ = [
    "TABLE_IV_COLUMNS",
    "VARIANTS",
    "EVAL_KINDS",
    "STAGES",
    "DEFAULT_CAMPAIGN",
    "COMPARISONS",
    "NON_INFERIORITY_MARGIN",
    "parse_eval_name",
    "load_downstream_evals",
    "table_iv",
    "per_bin_rates",
    "paired_comparisons",
    "clean_non_inferiority",
    "acquisition_cost",
    "measurement_steps",
    "BudgetCurves",
    "budget_curves",
    "overlap_level",
    "campaign_times",
    "planned_units",
    "unit_progress",
    "read_unit_log",
    "detail_field",
]

#: Table IV columns, in the paper's order.
TABLE_IV_COLUMNS = ("A_difficulty", "A_frames", "B_disturbed", "B_clean", "G")
#: Policies: V0 nominal only; V1 random perturbation, V2 uniform window, V3 targeted, V4 island-aware (ours).
VARIANTS = ("V0", "V1", "V2", "V3", "V4")
#: Eval kinds of the campaign: protocol and track.
EVAL_KINDS = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean"), "B_disturbed": ("B", "disturbed"),
              "G_recovery": ("G", "recovery")}
#: Stages of the campaign, in order (``kintsugi_sim.downstream.units.STAGES``).
STAGES = ("nominal", "record", "match", "train", "eval")
#: The campaign settings that decide which units exist (``data/downstream/campaign.json``, the defaults of
#: ``kintsugi_sim.downstream.config.DownstreamConfig``).
DEFAULT_CAMPAIGN = {
    "variants": ["V1", "V2", "V3", "V4"], "matchings": ["difficulty", "frame_budget"], "budgets": [0.5, 1.0, 1.5],
    "main_budget": 1.0, "budget_variants": ["V2", "V3"], "training_seeds": [42, 1234, 2026],
    "nominal_datasets": {"demos_v0": 0, "demos_v0_part2": 1},
    "evals_main": ["A_recovery", "B_clean", "B_disturbed", "G_recovery"], "evals_budget": ["A_recovery"],
    "evals_v0": ["A_recovery", "G_recovery"],
    "evals_main_matchings": {"B_clean": ["difficulty"], "B_disturbed": ["difficulty"], "G_recovery": ["difficulty"]},
}
#: Seeds of the three V0 policies (``kintsugi_sim.downstream.config.V0_POLICIES``).
V0_SEEDS = (42, 1234, 2026)
#: Differences reported (a, b): b − a.
COMPARISONS = (("V2", "V3"), ("V1", "V3"), ("V0", "V3"), ("V3", "V4"))
#: Non-inferiority margin of V3 against V0 on the clean track (probability units: 5 percentage points).
NON_INFERIORITY_MARGIN = 0.05
#: Variants that select from the recoverability measurement (V1 perturbs at random and needs none).
MEASURED_VARIANTS = ("V2", "V3", "V4")

_RUN_ID = re.compile(r"^(?P<variant>V\d+)_(?P<matching>difficulty|frame_budget|none)_b(?P<budget>\d+(?:\.\d+)?)"
                     r"_s(?P<seed>\d+)$")
_V0_B_FILE = re.compile(r"^v0_s(?P<seed>\d+)_eval_(?P<track>clean|disturbed)_nominal\.parquet$")
_EXTRA_COLUMNS = ["run_id", "kind", "source_file", "column"]


def parse_eval_name(name: str) -> dict:
    """Run and eval kind of an eval file name ``<run_id>__<kind>.parquet``.

    Returns
    -------
    dict
        ``run_id, variant, matching, budget, training_seed, kind``.

    Raises
    ------
    ValueError
        The name does not follow the pattern, or the kind is not one of :data:`EVAL_KINDS`.
    """
    stem = name[:-len(".parquet")] if name.endswith(".parquet") else name
    run, sep, kind = stem.partition("__")
    match = _RUN_ID.match(run)
    if not sep or match is None:
        raise ValueError(f"eval file {name!r}: expected '<variant>_<matching>_b<budget>_s<seed>__<kind>.parquet', "
                         "e.g. 'V3_difficulty_b1_s42__A_recovery.parquet'")
    if kind not in EVAL_KINDS:
        raise ValueError(f"eval file {name!r}: unknown eval kind {kind!r}; known: {sorted(EVAL_KINDS)}")
    return {"run_id": run, "variant": match["variant"], "matching": match["matching"],
            "budget": float(match["budget"]), "training_seed": int(match["seed"]), "kind": kind}


def _column_label(variant: str, matching: str, budget: float, kind: str, main_budget: float) -> list[str]:
    """Table IV columns an eval file's rows belong to (V0's protocol A rows belong to both A columns)."""
    if variant == "V0":
        return {"A_recovery": ["A_difficulty", "A_frames"], "B_clean": ["B_clean"], "B_disturbed": ["B_disturbed"],
                "G_recovery": ["G"]}[kind]
    if not np.isclose(budget, main_budget):
        return []
    if kind == "A_recovery":
        return {"difficulty": ["A_difficulty"], "frame_budget": ["A_frames"]}.get(matching, [])
    if matching != "difficulty":
        return []
    return {"B_clean": ["B_clean"], "B_disturbed": ["B_disturbed"], "G_recovery": ["G"]}[kind]


def _check_file(table: pd.DataFrame, info: dict, path: Path) -> pd.DataFrame:
    try:
        validate_table(table, "eval_outcomes")
    except ValueError as error:
        raise ValueError(f"{error}\n(while reading {path})") from None
    protocol, track = EVAL_KINDS[info["kind"]]
    expected = {"protocol": protocol, "track": track, "variant": info["variant"], "matching": info["matching"],
                "training_seed": info["training_seed"]}
    for column, value in expected.items():
        found = sorted(map(str, pd.unique(table[column])))
        if found != [str(value)]:
            raise ValueError(f"{path}: column {column!r} holds {found}; the file name says {value!r}")
    if "budget" in table.columns:
        budgets = pd.unique(table["budget"].astype(float))
        if len(budgets) != 1 or not np.isclose(budgets[0], info["budget"]):
            raise ValueError(f"{path}: column 'budget' holds {sorted(budgets.tolist())}; the file name says "
                             f"{info['budget']:g}")
    return table


def load_downstream_evals(data_dir: str | Path, main_budget: float = 1.0) -> pd.DataFrame:
    """Every downstream eval table, plus V0's Protocol B tables, labelled with their Table IV column.

    Parameters
    ----------
    data_dir : path-like
        The data folder (holding ``downstream/eval/`` and ``vla/``); missing folders give an empty table.
    main_budget : float
        Budget of the main comparison (Table IV); runs at other budgets get a null ``column``.

    Returns
    -------
    pandas.DataFrame
        The eval-outcome rows with ``budget`` (0 for V0), ``run_id``, ``kind``, ``source_file`` and ``column``
        (one of :data:`TABLE_IV_COLUMNS` or null). V0's protocol A rows appear twice, once under
        ``A_difficulty`` and once under ``A_frames`` (the paper lists V0 in both); select by ``column`` (or
        drop duplicates on the eval key) before pooling. V0's B rows come from
        ``vla/v0_s{seed}_eval_{track}_nominal.parquet`` unless ``downstream/eval`` holds that run and kind.

    Raises
    ------
    ValueError
        A file name that does not follow the pattern, a table that fails the ``eval_outcomes`` schema, or
        rows whose protocol / track / variant / matching / training_seed / budget contradict the file name
        (named with the file and column).
    """
    data_dir = Path(data_dir)
    parts = []
    seen = set()
    eval_dir = data_dir / "downstream" / "eval"
    files = sorted(eval_dir.glob("*.parquet")) if eval_dir.is_dir() else []
    for path in files:
        info = parse_eval_name(path.name)
        table = _check_file(pd.read_parquet(path), info, path)
        seen.add((info["run_id"], info["kind"]))
        parts.append((table, info, path))
    vla = data_dir / "vla"
    for path in sorted(vla.glob("v0_s*_eval_*_nominal.parquet")) if vla.is_dir() else []:
        match = _V0_B_FILE.match(path.name)
        if match is None:
            continue
        seed, kind = int(match["seed"]), f"B_{match['track']}"
        info = {"run_id": f"V0_none_b0_s{seed}", "variant": "V0", "matching": "none", "budget": 0.0,
                "training_seed": seed, "kind": kind}
        if (info["run_id"], kind) in seen:
            continue
        parts.append((_check_file(pd.read_parquet(path), info, path), info, path))
    frames = []
    for table, info, path in parts:
        table = table.copy()
        table["budget"] = float(info["budget"])
        table["run_id"], table["kind"], table["source_file"] = info["run_id"], info["kind"], path.name
        labels = _column_label(info["variant"], info["matching"], info["budget"], info["kind"], main_budget) or [None]
        for label in labels:
            frames.append(table.assign(column=label))
    if not frames:
        kinds = {"training_seed": "int64", "attempt_index": "int64", "eval_seed": "int64", "success": "bool",
                 "steps": "int64", "budget": "float64"}
        columns = ["protocol", "track", "variant", "matching", "training_seed", "start_id", "attempt_index",
                   "eval_seed", "condition_id", "success", "steps", "termination", "budget", *_EXTRA_COLUMNS]
        return pd.DataFrame({c: pd.Series(dtype=kinds.get(c, object)) for c in columns})
    evals = pd.concat(frames, ignore_index=True)
    evals["column"] = evals["column"].astype(object).where(evals["column"].notna(), None)
    return evals


def _require_evals(evals: pd.DataFrame, extra: Sequence[str] = ()) -> None:
    require_columns(evals, ["column", "variant", "training_seed", "success", *extra], "downstream evals")
    labels = set(evals["column"].dropna().unique()) - set(TABLE_IV_COLUMNS)
    if labels:
        raise ValueError(f"downstream evals: column 'column' holds unknown label(s) {sorted(labels)}; "
                         f"known: {list(TABLE_IV_COLUMNS)}")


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
        :func:`load_downstream_evals` output (rows with a null ``column`` are ignored).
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
        :func:`load_downstream_evals` output with the ``bin`` column of the protocol A rows.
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
        :func:`load_downstream_evals` output.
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
    _require_evals(evals, list(pair_on))
    out = []
    for column in columns:
        if column not in TABLE_IV_COLUMNS:
            raise ValueError(f"columns: unknown Table IV column {column!r}; known: {list(TABLE_IV_COLUMNS)}")
        rows = evals[evals["column"] == column]
        for a, b in comparisons:
            row = {"column": column, "a": a, "b": b, "comparison": f"{b} − {a}", "status": "ok"}
            problems = [p for p in (_arm_status(rows, a), _arm_status(rows, b)) if p]
            if not problems:
                keys_a = pd.MultiIndex.from_frame(rows.loc[rows["variant"] == a, list(pair_on)])
                keys_b = pd.MultiIndex.from_frame(rows.loc[rows["variant"] == b, list(pair_on)])
                if len(keys_a.intersection(keys_b)) == 0:
                    problems = [f"{a} and {b} share no {list(pair_on)} keys"]
            if problems:
                row["status"] = "; ".join(problems)
                out.append(row)
                continue
            result = paired_difference(rows, a, b, pair_on=pair_on, pairing="unpaired", confidence=confidence,
                                       secondary=(), strata=("column",))
            row.update(rate_a=result.rate_a, rate_b=result.rate_b, difference=result.difference, lower=result.lower,
                       upper=result.upper, se=result.se, df=result.df, p_value=result.p_value, method=result.method,
                       n_states=result.n_states, n_seeds_a=result.n_seeds_a, n_seeds_b=result.n_seeds_b,
                       n_rows_dropped=result.n_rows_dropped)
            out.append(row)
    names = ["column", "a", "b", "comparison", "status", "rate_a", "rate_b", "difference", "lower", "upper", "se",
             "df", "p_value", "method", "n_states", "n_seeds_a", "n_seeds_b", "n_rows_dropped"]
    return pd.DataFrame(out, columns=names)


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
        :func:`load_downstream_evals` output.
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


_ACQUISITION_COLUMNS = ["variant", "start_id", "success", "kept", "sim_steps", "n_frames", "wall_time_s"]


def measurement_steps(branch_outcomes: pd.DataFrame | None, steps_col: str = "policy_steps") -> dict:
    """Cost of the recoverability measurement: continuations and simulator steps of the branch campaign.

    Parameters
    ----------
    branch_outcomes : pandas.DataFrame or None
        One row per continuation (``branch_outcomes_corpus.parquet``); ``steps_col`` counts the control
        steps each one ran (``env.step`` calls, the unit of the acquisition table's ``sim_steps``).
    steps_col : str

    Returns
    -------
    dict
        ``trials, states, sim_steps`` (NaN without a table).
    """
    if branch_outcomes is None:
        return {"trials": np.nan, "states": np.nan, "sim_steps": np.nan}
    require_columns(branch_outcomes, ["state_id", steps_col], "branch outcomes")
    require_no_missing(branch_outcomes, [steps_col], "branch outcomes")
    steps = branch_outcomes[steps_col]
    if (steps < 0).any():
        raise ValueError(f"branch outcomes: column {steps_col!r} has negative values at rows "
                         f"{branch_outcomes.index[steps < 0][:10].tolist()}")
    return {"trials": int(len(branch_outcomes)), "states": int(branch_outcomes["state_id"].nunique()),
            "sim_steps": float(steps.sum())}


def acquisition_cost(
    acquisitions: Mapping[str, pd.DataFrame] | pd.DataFrame,
    branch_outcomes: pd.DataFrame | None = None,
    measured_variants: Sequence[str] = MEASURED_VARIANTS,
    steps_col: str = "policy_steps",
) -> pd.DataFrame:
    """What each variant's recovery data cost to acquire, per variant and per kept demonstration.

    Parameters
    ----------
    acquisitions : mapping variant → DataFrame, or one DataFrame
        Acquisition tables (``downstream/recovery/<V>_acquisition.parquet``), one row per recording
        attempt with ``variant, start_id, success, kept, sim_steps, n_frames, wall_time_s``.
    branch_outcomes : pandas.DataFrame, optional
        The branch campaign the selections read (:func:`measurement_steps`); its simulator steps are
        charged in full to every variant of ``measured_variants`` (each needs the whole measurement), and
        to no other.
    measured_variants : sequence of str
        Variants that need the measurement (V2, V3, V4; V1 perturbs at random).
    steps_col : str
        Step column of ``branch_outcomes``.

    Returns
    -------
    pandas.DataFrame
        One row per variant: ``starts, attempts, kept_demos, failed_attempts`` (continuations that did not
        succeed), ``sim_steps_attempts`` (all attempts), ``sim_steps_failed``, ``frames_kept``,
        ``wall_time_s``, ``sim_steps_per_demo, wall_time_per_demo_s, attempts_per_demo``,
        ``measurement_sim_steps`` (0 for a variant outside ``measured_variants``, NaN when the branch
        campaign is not given), ``total_sim_steps`` (measurement + attempts), ``total_sim_steps_per_demo``.
    """
    if isinstance(acquisitions, pd.DataFrame):
        tables = {"(table)": acquisitions}
    else:
        tables = dict(acquisitions)
    parts = []
    for name, table in tables.items():
        require_columns(table, _ACQUISITION_COLUMNS, f"acquisition table {name}")
        require_no_missing(table, _ACQUISITION_COLUMNS, f"acquisition table {name}")
        if not isinstance(acquisitions, pd.DataFrame):
            found = sorted(map(str, pd.unique(table["variant"])))
            if found and found != [str(name)]:
                raise ValueError(f"acquisition table {name}: column 'variant' holds {found}, expected [{name!r}]")
        parts.append(table[_ACQUISITION_COLUMNS])
    measured = measurement_steps(branch_outcomes, steps_col)
    names = ["variant", "starts", "attempts", "kept_demos", "failed_attempts", "sim_steps_attempts",
             "sim_steps_failed", "frames_kept", "wall_time_s", "sim_steps_per_demo", "wall_time_per_demo_s",
             "attempts_per_demo", "measurement_sim_steps", "total_sim_steps", "total_sim_steps_per_demo"]
    if not parts:
        return pd.DataFrame(columns=names)
    table = pd.concat(parts, ignore_index=True)
    for column in ("success", "kept"):
        if not pd.api.types.is_bool_dtype(table[column]):
            raise ValueError(f"acquisition tables: column {column!r} must be boolean, got {table[column].dtype}")
    out = []
    for variant, rows in table.groupby("variant", sort=True):
        failed = ~rows["success"].astype(bool)
        kept = rows["kept"].astype(bool)
        n_kept = int(kept.sum())
        steps = float(rows["sim_steps"].sum())
        measurement = (measured["sim_steps"] if variant in measured_variants else 0.0)
        per = (lambda value: value / n_kept if n_kept else np.nan)
        out.append({
            "variant": variant, "starts": int(rows["start_id"].nunique()), "attempts": int(len(rows)),
            "kept_demos": n_kept, "failed_attempts": int(failed.sum()), "sim_steps_attempts": steps,
            "sim_steps_failed": float(rows.loc[failed, "sim_steps"].sum()),
            "frames_kept": int(rows.loc[kept, "n_frames"].sum()), "wall_time_s": float(rows["wall_time_s"].sum()),
            "sim_steps_per_demo": per(steps), "wall_time_per_demo_s": per(float(rows["wall_time_s"].sum())),
            "attempts_per_demo": per(float(len(rows))), "measurement_sim_steps": measurement,
            "total_sim_steps": measurement + steps, "total_sim_steps_per_demo": per(measurement + steps),
        })
    return pd.DataFrame(out, columns=names)


@dataclass(frozen=True)
class BudgetCurves:
    """Protocol A success against three budget axes for the data-efficiency variants.

    Attributes
    ----------
    outcomes : pandas.DataFrame
        The protocol A eval rows of the curves' runs, with the run's axis values ``demonstrations``,
        ``frames`` and ``cost_sim_steps`` (see :func:`budget_curves`).
    runs : pandas.DataFrame
        One row per trained run evaluated: ``variant, budget, training_seed, run_demos, run_frames,
        successes, attempts, rate, demonstrations, frames, cost_sim_steps``.
    points : pandas.DataFrame
        One row per variant × budget: ``n_seeds, seeds, mean_rate`` (mean of the per-seed rates, as
        :func:`kintsugi_stats.efficiency_ratio` computes the curve), ``sd_between_seeds`` and the axis values
        (means over the point's runs).
    reference_frames : float
        Frames that count as 1.0 on the frames axis.
    measurement_sim_steps : float
        Measurement cost charged to every run (NaN when not given: the cost axis is then NaN).
    notes : tuple of str
        What is left out and why.
    """

    outcomes: pd.DataFrame
    runs: pd.DataFrame
    points: pd.DataFrame
    reference_frames: float
    measurement_sim_steps: float
    notes: tuple = field(default_factory=tuple)

    AXES = ("demonstrations", "frames", "cost_sim_steps")

    def curve(self, variant: str, axis: str) -> tuple[np.ndarray, list[pd.DataFrame]]:
        """Budgets on ``axis`` and one eval table per budget, for :func:`kintsugi_stats.efficiency_ratio`.

        Raises
        ------
        ValueError
            Unknown axis or variant, or an axis value missing (e.g. no cost without the measurement).
        """
        if axis not in self.AXES:
            raise ValueError(f"axis must be one of {list(self.AXES)}, got {axis!r}")
        points = self.points[self.points["variant"] == variant]
        if points.empty:
            raise ValueError(f"variant {variant!r} has no budget points; present: "
                             f"{sorted(self.points['variant'].unique())}")
        if points[axis].isna().any():
            raise ValueError(f"variant {variant!r}: axis {axis!r} is undefined at budget(s) "
                             f"{points.loc[points[axis].isna(), 'budget'].tolist()}")
        points = points.sort_values(axis)
        rows = self.outcomes[self.outcomes["variant"] == variant]
        tables = [rows[np.isclose(rows["budget"], b)].reset_index(drop=True) for b in points["budget"]]
        return points[axis].to_numpy(float), tables


def budget_curves(
    evals: pd.DataFrame,
    training_manifest: pd.DataFrame,
    acquisition: pd.DataFrame | None = None,
    measurement_sim_steps: float | None = None,
    variants: Sequence[str] = ("V2", "V3"),
    matching: str = "difficulty",
    reference_budget: float = 1.0,
    frames_reference: str = "shared",
) -> BudgetCurves:
    """S_v(B): the protocol A rows of the budget runs, with three budget axes per run.

    Axes of a run (variant v, budget b, training seed s):

    * ``demonstrations`` — the normalized demonstration budget ``b`` itself (the paper's axis);
    * ``frames`` — the run's recovery frames (``run_frames`` of the training manifest) divided by a
      reference: with ``frames_reference="shared"`` (default) the average over the curves' variants of
      their mean ``run_frames`` at ``reference_budget`` (one denominator for both curves, so R_q on this
      axis is the ratio of raw frames); with ``"own"`` each variant's own mean at ``reference_budget`` (every
      curve is 1.0 there; R_q then compares relative growth, not frames);
    * ``cost_sim_steps`` — simulator steps: ``measurement_sim_steps`` (the whole branch campaign, charged
      to every run of a measured variant) + the variant's acquisition steps per kept demo (all attempts,
      failed continuations included, :func:`acquisition_cost`) × ``run_demos``.

    A point's axis value is the mean over its runs (they normally agree: the selection does not depend on
    the training seed).

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`load_downstream_evals` output (all budgets).
    training_manifest : pandas.DataFrame
        ``matching, budget, variant, training_seed, run_demos, run_frames``.
    acquisition : pandas.DataFrame, optional
        :func:`acquisition_cost` output (``variant, sim_steps_per_demo``); without it the cost axis is NaN.
    measurement_sim_steps : float, optional
        Measurement charged to every run (:func:`measurement_steps`); without it the cost axis is NaN.
    variants : sequence of str
        The curves (V2 uniform window, V3 targeted).
    matching : str
        Matching of the budget runs.
    reference_budget : float
        Budget whose frames count as 1.0.
    frames_reference : {"shared", "own"}

    Returns
    -------
    BudgetCurves

    Raises
    ------
    ValueError
        A run with eval rows but no training-manifest rows (named), a run whose manifest rows disagree on
        ``run_demos`` / ``run_frames``, no run at ``reference_budget`` to normalize frames, an unknown
        ``frames_reference``.
    """
    if frames_reference not in ("shared", "own"):
        raise ValueError(f"frames_reference must be 'shared' or 'own', got {frames_reference!r}")
    require_columns(evals, ["protocol", "variant", "matching", "budget", "training_seed", "start_id", "success",
                            "run_id"], "downstream evals")
    require_columns(training_manifest, ["matching", "budget", "variant", "training_seed", "run_demos", "run_frames"],
                    "training manifest")
    rows = evals[(evals["protocol"] == "A") & evals["variant"].isin(list(variants)) & (evals["matching"] == matching)]
    rows = rows.drop_duplicates(["run_id", "start_id", "attempt_index"] if "attempt_index" in rows else None)
    rows = rows.drop(columns=["column"], errors="ignore").reset_index(drop=True)
    rows = rows.astype({"budget": float, "training_seed": "int64"})
    manifest = training_manifest[(training_manifest["matching"] == matching)
                                 & training_manifest["variant"].isin(list(variants))]
    key = ["variant", "budget", "training_seed"]
    per_run = manifest.groupby(key)[["run_demos", "run_frames"]].agg(["min", "max"])
    disagree = per_run[(per_run[("run_demos", "min")] != per_run[("run_demos", "max")])
                       | (per_run[("run_frames", "min")] != per_run[("run_frames", "max")])]
    if len(disagree):
        raise ValueError(f"training manifest: runs {list(disagree.index)[:5]} have rows that disagree on "
                         "'run_demos' / 'run_frames'")
    per_run = pd.DataFrame({"run_demos": per_run[("run_demos", "min")],
                            "run_frames": per_run[("run_frames", "min")]}).reset_index()
    per_run["budget"] = per_run["budget"].astype(float)
    counts = rows.assign(_y=rows["success"].astype(bool)).groupby(key)["_y"].agg(successes="sum", attempts="size")
    counts = counts.reset_index()
    counts["budget"] = counts["budget"].astype(float)
    runs = counts.merge(per_run, on=key, how="left")
    lacking = runs[runs["run_demos"].isna()]
    if len(lacking):
        named = [f"{r.variant} budget {r.budget:g} seed {r.training_seed}" for r in lacking.itertuples()]
        raise ValueError(f"training manifest (matching {matching!r}) has no rows for evaluated run(s) {named}")
    runs["rate"] = runs["successes"] / runs["attempts"]
    at_reference = per_run[np.isclose(per_run["budget"], reference_budget)]
    if at_reference.empty:
        raise ValueError(f"training manifest: no {list(variants)} run at reference_budget {reference_budget:g} "
                         f"(matching {matching!r}) to normalize the frames axis")
    notes = []
    if frames_reference == "shared":
        reference = float(at_reference.groupby("variant")["run_frames"].mean().mean())
        runs["frames"] = runs["run_frames"] / reference
        reference_frames = reference
    else:
        own = at_reference.groupby("variant")["run_frames"].mean()
        missing = sorted(set(runs["variant"]) - set(own.index))
        if missing:
            raise ValueError(f"training manifest: variant(s) {missing} have no run at reference_budget "
                             f"{reference_budget:g} to normalize their frames")
        runs["frames"] = runs["run_frames"] / runs["variant"].map(own)
        reference_frames = float("nan")
    runs["demonstrations"] = runs["budget"]
    if acquisition is not None:
        require_columns(acquisition, ["variant", "sim_steps_per_demo"], "acquisition cost")
        per_demo = acquisition.set_index("variant")["sim_steps_per_demo"]
    else:
        per_demo = pd.Series(dtype=float)
        notes.append("no acquisition tables: the total-cost axis is undefined")
    if measurement_sim_steps is None or not np.isfinite(measurement_sim_steps):
        notes.append("no recoverability measurement (branch campaign): the total-cost axis is undefined")
        measured = float("nan")
    else:
        measured = float(measurement_sim_steps)
    runs["cost_sim_steps"] = measured + runs["variant"].map(per_demo).astype(float) * runs["run_demos"]
    runs = runs.sort_values(key).reset_index(drop=True)
    axes = ["demonstrations", "frames", "cost_sim_steps"]
    points = (runs.groupby(["variant", "budget"])
              .agg(n_seeds=("rate", "size"), mean_rate=("rate", "mean"),
                   sd_between_seeds=("rate", lambda r: r.std(ddof=1) if len(r) > 1 else np.nan),
                   seeds=("training_seed", lambda s: ", ".join(str(v) for v in sorted(s))),
                   **{axis: (axis, "mean") for axis in axes})
              .reset_index())
    outcomes = rows.merge(runs[key + axes], on=key, how="left")
    for variant in variants:
        have = points.loc[points["variant"] == variant, "budget"].tolist()
        if len(have) < 2:
            notes.append(f"{variant}: evaluated at budget(s) {have}; a curve needs at least 2")
    return BudgetCurves(outcomes=outcomes, runs=runs, points=points, reference_frames=reference_frames,
                        measurement_sim_steps=measured, notes=tuple(notes))


def overlap_level(curves: BudgetCurves, variants: Sequence[str] = ("V2", "V3")) -> float:
    """A success level both curves reach: the midpoint of the overlap of their ranges of point rates.

    Chosen from the curves' ranges only (never from where R_q falls). NaN when the ranges do not overlap
    or a curve has fewer than 2 points.
    """
    lows, highs = [], []
    for variant in variants:
        rates = curves.points.loc[curves.points["variant"] == variant, "mean_rate"]
        if len(rates) < 2:
            return float("nan")
        lows.append(rates.min())
        highs.append(rates.max())
    low, high = max(lows), min(highs)
    return float((low + high) / 2.0) if low < high else float("nan")


_LOG_COLUMNS = ["unit_id", "stage", "status", "wall_time_s"]


def _done_log(units_log: pd.DataFrame) -> pd.DataFrame:
    require_columns(units_log, _LOG_COLUMNS, "units log")
    require_no_missing(units_log, ["unit_id", "stage", "status"], "units log")
    unknown = sorted(set(units_log["stage"]) - set(STAGES))
    if unknown:
        raise ValueError(f"units log: column 'stage' holds unknown value(s) {unknown}; known: {list(STAGES)}")
    done = units_log[units_log["status"] == "done"]
    return done.drop_duplicates("unit_id", keep="last")


def campaign_times(units_log: pd.DataFrame) -> pd.DataFrame:
    """Per stage: units done and their wall time (the last ``done`` row of each unit counts).

    Parameters
    ----------
    units_log : pandas.DataFrame
        ``downstream/units.parquet``: ``unit_id, stage, status, wall_time_s, ...``. ``skipped`` rows (a
        unit whose output already existed) are not timed.

    Returns
    -------
    pandas.DataFrame
        One row per stage of :data:`STAGES`: ``stage, units_done, total_wall_time_s, mean_wall_time_s``
        (NaN mean with no unit done), then a ``total`` row.
    """
    done = _done_log(units_log)
    times = pd.to_numeric(done["wall_time_s"], errors="coerce")
    if times.isna().any() or (times < 0).any():
        bad = done.loc[times.isna() | (times < 0), "unit_id"].tolist()[:5]
        raise ValueError(f"units log: column 'wall_time_s' is missing or negative for done unit(s) {bad}")
    done = done.assign(wall_time_s=times)
    rows = []
    for stage in STAGES:
        part = done.loc[done["stage"] == stage, "wall_time_s"]
        rows.append({"stage": stage, "units_done": int(len(part)), "total_wall_time_s": float(part.sum()),
                     "mean_wall_time_s": float(part.mean()) if len(part) else np.nan})
    total = done["wall_time_s"]
    rows.append({"stage": "total", "units_done": int(len(total)), "total_wall_time_s": float(total.sum()),
                 "mean_wall_time_s": float(total.mean()) if len(total) else np.nan})
    return pd.DataFrame(rows)


def _run_id(variant: str, matching: str, budget: float, seed: int) -> str:
    return f"{variant}_{matching}_b{budget:g}_s{int(seed)}"


def planned_units(campaign: Mapping | None = None, v0_seeds: Sequence[int] = V0_SEEDS) -> pd.DataFrame:
    """Every unit the campaign plans, as ``kintsugi_sim.downstream.units.plan_units`` does.

    Parameters
    ----------
    campaign : mapping, optional
        The campaign settings (``data/downstream/campaign.json``); keys absent take
        :data:`DEFAULT_CAMPAIGN`'s values, other keys are ignored.
    v0_seeds : sequence of int
        Seeds of the V0 policies evaluated beside the variants.

    Returns
    -------
    pandas.DataFrame
        ``unit_id, stage, run_id, variant, matching, budget, training_seed, kind, main`` (null where a
        stage has no such field), in stage order.
    """
    settings = {**DEFAULT_CAMPAIGN, **{k: v for k, v in dict(campaign or {}).items() if k in DEFAULT_CAMPAIGN}}
    for name in ("variants", "matchings", "budgets", "budget_variants", "training_seeds", "evals_main",
                 "evals_budget", "evals_v0"):
        if isinstance(settings[name], (str, bytes)) or not isinstance(settings[name], Iterable):
            raise ValueError(f"campaign: {name!r} must be a list, got {settings[name]!r}")
    for name in ("evals_main", "evals_budget", "evals_v0"):
        bad = [k for k in settings[name] if k not in EVAL_KINDS]
        if bad:
            raise ValueError(f"campaign: {name!r} has unknown eval kind(s) {bad}; known: {sorted(EVAL_KINDS)}")
    main_budget = float(settings["main_budget"])
    blank = {"run_id": None, "variant": None, "matching": None, "budget": np.nan, "training_seed": np.nan,
             "kind": None, "main": None}
    units = [{**blank, "unit_id": f"nominal/{name}", "stage": "nominal"} for name in settings["nominal_datasets"]]
    units += [{**blank, "unit_id": f"record/{v}", "stage": "record", "variant": v} for v in settings["variants"]]
    units.append({**blank, "unit_id": "match", "stage": "match"})
    runs = []
    for matching in settings["matchings"]:
        for budget in sorted(float(b) for b in settings["budgets"]):
            main = budget == main_budget
            if not main and matching != "difficulty":
                continue
            for variant in (settings["variants"] if main else settings["budget_variants"]):
                for seed in settings["training_seeds"]:
                    runs.append({"run_id": _run_id(variant, matching, budget, seed), "variant": variant,
                                 "matching": matching, "budget": budget, "training_seed": int(seed), "main": main})
    units += [{**blank, **r, "unit_id": f"train/{r['run_id']}", "stage": "train"} for r in runs]
    allowed_by_kind = {k: list(v) for k, v in dict(settings["evals_main_matchings"]).items()}
    for r in runs:
        for kind in (settings["evals_main"] if r["main"] else settings["evals_budget"]):
            allowed = allowed_by_kind.get(kind) if r["main"] else None
            if allowed is not None and r["matching"] not in allowed:
                continue
            units.append({**blank, **r, "unit_id": f"eval/{r['run_id']}__{kind}", "stage": "eval", "kind": kind})
    for seed in sorted(int(s) for s in v0_seeds):
        for kind in settings["evals_v0"]:
            rid = f"V0_none_b0_s{seed}"
            units.append({**blank, "unit_id": f"eval/{rid}__{kind}", "stage": "eval", "run_id": rid, "variant": "V0",
                          "matching": "none", "budget": 0.0, "training_seed": seed, "kind": kind, "main": True})
    return pd.DataFrame(units, columns=["unit_id", "stage", "run_id", "variant", "matching", "budget",
                                        "training_seed", "kind", "main"])


def unit_progress(planned: pd.DataFrame, units_log: pd.DataFrame, present_outputs: Iterable[str] = ()) -> pd.DataFrame:
    """Which planned units are done: logged ``done`` / ``skipped``, or their output is present.

    Parameters
    ----------
    planned : pandas.DataFrame
        :func:`planned_units` output.
    units_log : pandas.DataFrame
        ``downstream/units.parquet``.
    present_outputs : iterable of str
        Unit IDs whose output file exists (e.g. ``"eval/" + run_id + "__" + kind`` of every eval file
        present), counted as done even when the log lacks them (a unit run on another machine).

    Returns
    -------
    pandas.DataFrame
        ``planned`` with ``done`` (bool) and ``wall_time_s`` (logged, NaN otherwise).
    """
    require_columns(planned, ["unit_id", "stage"], "planned units")
    _done_log(units_log)  # checks columns and stages
    finished = units_log[units_log["status"].isin(["done", "skipped"])]
    times = _done_log(units_log).set_index("unit_id")["wall_time_s"].astype(float)
    done_ids = set(finished["unit_id"]) | set(present_outputs)
    out = planned.copy()
    out["done"] = out["unit_id"].isin(done_ids)
    out["wall_time_s"] = out["unit_id"].map(times).astype(float)
    return out


def read_unit_log(path: str | Path) -> pd.DataFrame:
    """Read ``downstream/units.parquet``; its ``detail`` column (JSON strings) is left as text."""
    log = pd.read_parquet(path)
    require_columns(log, _LOG_COLUMNS, f"units log {path}")
    return log


def detail_field(units_log: pd.DataFrame, name: str) -> pd.Series:
    """One field of the log's JSON ``detail`` column per row (NaN where absent or not JSON)."""
    require_columns(units_log, ["detail"], "units log")

    def one(text):
        try:
            return json.loads(text).get(name, np.nan) if isinstance(text, str) else np.nan
        except (ValueError, AttributeError):
            return np.nan

    return units_log["detail"].map(one)
