"""Downstream eval tables: the Table IV columns, variants and eval kinds, and the loader.

The campaign (``kintsugi_sim.downstream``) writes one eval table per policy and eval kind; this module reads
every one present, checks it against its file name and labels its rows with their Table IV column.

Tables read
-----------
``downstream/eval/<run_id>__<kind>.parquet``
    ``eval_outcomes`` rows of one policy and one eval kind; ``run_id`` is
    ``{variant}_{matching}_b{budget:g}_s{seed}`` (``V0_none_b0_s{seed}`` for the nominal-only policy) and
    ``kind`` one of :data:`EVAL_KINDS`.
``vla/v0_s{seed}_eval_{clean,disturbed}_nominal.parquet``
    V0's Protocol B rows (evaluated with the V0 policies, outside the campaign), used for V0's B columns.

Table IV columns (:data:`TABLE_IV_COLUMNS`)
-------------------------------------------
``A_difficulty`` / ``A_frames``: Protocol A (frozen recovery states), difficulty / frame-budget matching at
the main budget 1.0, V0 in both; ``B_disturbed`` / ``B_clean``: Protocol B, the main difficulty runs and V0;
``G``: Protocol G, the main difficulty runs and V0.  Runs at other budgets are outside the Table IV view
(``column`` is null); they feed the data-efficiency curves (:func:`kintsugi_stats.downstream.budget_curves`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.tables import validate_table
from kintsugi_stats.validation import reject_diverged, require_columns

__all__ = ["TABLE_IV_COLUMNS", "VARIANTS", "EVAL_KINDS", "parse_eval_name", "load_downstream_evals", "load_eval_folder"]

#: Table IV columns, in the paper's order.
TABLE_IV_COLUMNS = ("A_difficulty", "A_frames", "B_disturbed", "B_clean", "G")
#: Policies: V0 nominal only; V1 random perturbation, V2 uniform window, V3 targeted, V4 island-aware (ours).
VARIANTS = ("V0", "V1", "V2", "V3", "V4")
#: Eval kinds of the campaign: protocol and track.
EVAL_KINDS = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean"), "B_disturbed": ("B", "disturbed"),
              "G_recovery": ("G", "recovery")}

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
        reject_diverged(table, path.name)
    except ValueError as error:
        raise type(error)(f"{error}\n(while reading {path})") from None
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
    parts = _read_eval_files(data_dir / "downstream" / "eval")
    seen = {(info["run_id"], info["kind"]) for _, info, _ in parts}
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
    return _labelled(parts, main_budget)


def load_eval_folder(eval_dir: str | Path, main_budget: float = 1.0) -> pd.DataFrame:
    """The eval tables of one campaign's ``eval/`` folder, labelled like :func:`load_downstream_evals`.

    Parameters
    ----------
    eval_dir : path-like
        A folder of ``<run_id>__<kind>.parquet`` tables (e.g. ``downstream/sequential/eval``); a missing
        folder gives an empty table.
    main_budget : float
        Budget of the main comparison.

    Returns
    -------
    pandas.DataFrame
        As :func:`load_downstream_evals`, without V0's tables from ``vla/``.
    """
    return _labelled(_read_eval_files(Path(eval_dir)), main_budget)


def _read_eval_files(eval_dir: Path) -> list:
    parts = []
    for path in sorted(eval_dir.glob("*.parquet")) if eval_dir.is_dir() else []:
        info = parse_eval_name(path.name)
        parts.append((_check_file(pd.read_parquet(path), info, path), info, path))
    return parts


def _labelled(parts: list, main_budget: float) -> pd.DataFrame:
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
