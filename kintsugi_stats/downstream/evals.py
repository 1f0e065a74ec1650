"""Downstream eval tables: the Table IV columns, variants and eval kinds, and the loader.

The campaign (``kintsugi_sim.downstream``) writes one eval table per policy and eval kind; this module reads
every one present as one dataset keyed by its columns (``protocol, track, variant, matching, training_seed,
budget``: every table holds one value of each), checks that key against the file's name and labels the rows
with their Table IV column.

Tables read (named by :mod:`kintsugi_stats.layout`)
---------------------------------------------------
``downstream/eval/<run_id>__<kind>.parquet``
    ``eval_outcomes`` rows of one policy and one eval kind; ``run_id`` is
    ``{variant}_{matching}_b{budget:g}_s{seed}`` (``V0_none_b0_s{seed}`` for the nominal-only policy) and
    ``kind`` one of :data:`EVAL_KINDS`.
``vla/v0_s{seed}_eval_{clean,disturbed}_nominal.parquet``
    V0's Protocol B rows (evaluated with the V0 policies, outside the campaign; no ``budget`` column, V0's
    is 0), used for V0's B columns.

Table IV columns (:data:`TABLE_IV_COLUMNS`)
-------------------------------------------
``A_difficulty`` / ``A_frames``: Protocol A (frozen recovery states), difficulty / frame-budget matching at
the main budget 1.0, V0 in both; ``B_disturbed`` / ``B_clean``: Protocol B, the main difficulty runs and V0;
``G``: Protocol G, the main difficulty runs and V0.  Runs at other budgets are outside the Table IV view
(``column`` is null); they feed the data-efficiency curves (:func:`kintsugi_stats.downstream.budget_curves`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.layout import PARQUET, CampaignLayout, DataLayout, eval_table_fields, run_id
from kintsugi_stats.protocol import TRAINING_SEEDS
from kintsugi_stats.tables import validate_table
from kintsugi_stats.validation import reject_diverged, require_columns

__all__ = ["TABLE_IV_COLUMNS", "VARIANTS", "EVAL_KINDS", "EVAL_KEY", "V0_SEEDS", "parse_eval_name",
           "load_downstream_evals", "load_eval_folder"]

#: Table IV columns, in the paper's order.
TABLE_IV_COLUMNS = ("A_difficulty", "A_frames", "B_disturbed", "B_clean", "G")
#: Policies: V0 nominal only; V1 random perturbation, V2 uniform window, V3 targeted, V4 island-aware (ours).
VARIANTS = ("V0", "V1", "V2", "V3", "V4")
#: Eval kinds of the campaign: protocol and track.
EVAL_KINDS = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean"), "B_disturbed": ("B", "disturbed"),
              "G_recovery": ("G", "recovery")}
#: Columns that key an eval table: each table holds one value of each (``budget`` is absent from V0's
#: Protocol B tables, whose budget is 0).
EVAL_KEY = ("protocol", "track", "variant", "matching", "training_seed", "budget")
#: Training seeds of the shipped V0 policies.
V0_SEEDS = TRAINING_SEEDS

_KIND_OF = {pair: kind for kind, pair in EVAL_KINDS.items()}
_EXTRA_COLUMNS = ["run_id", "kind", "source_file", "column"]


def parse_eval_name(name: str) -> dict:
    """Run and eval kind of an eval file name ``<run_id>__<kind>.parquet``.

    The loaders key the tables by their columns; the name is read back only to say which column of a
    table disagrees with it.

    Returns
    -------
    dict
        ``run_id, variant, matching, budget, training_seed, kind``.

    Raises
    ------
    ValueError
        The name does not follow the pattern, or the kind is not one of :data:`EVAL_KINDS`.
    """
    fields = eval_table_fields(name)
    if fields["kind"] not in EVAL_KINDS:
        raise ValueError(f"eval file {name!r}: unknown eval kind {fields['kind']!r}; known: {sorted(EVAL_KINDS)}")
    return fields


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


def _single(table: pd.DataFrame, column: str, path: Path):
    values = pd.unique(table[column])
    if len(values) != 1:
        raise ValueError(f"{path}: column {column!r} holds {sorted(map(str, values))}; an eval table holds the rows "
                         f"of one policy and one eval kind")
    return values[0]


def _table_key(table: pd.DataFrame, path: Path) -> dict:
    """The eval key of one table's rows (:data:`EVAL_KEY`), with its ``run_id`` and ``kind``."""
    try:
        validate_table(table, "eval_outcomes")
        reject_diverged(table, path.name)
    except ValueError as error:
        raise type(error)(f"{error}\n(while reading {path})") from None
    key = {column: _single(table, column, path) for column in EVAL_KEY[:-1]}
    key["training_seed"] = int(key["training_seed"])
    if "budget" in table.columns:
        key["budget"] = float(_single(table.assign(budget=table["budget"].astype(float)), "budget", path))
    elif key["variant"] == "V0":
        key["budget"] = 0.0
    else:
        raise ValueError(f"{path}: no column 'budget' (only V0's tables may leave it out: V0's budget is 0)")
    kind = _KIND_OF.get((key["protocol"], key["track"]))
    if kind is None:
        raise ValueError(f"{path}: columns 'protocol', 'track' hold {key['protocol']!r}, {key['track']!r}: no eval "
                         f"kind; known: {sorted(EVAL_KINDS)}")
    return {**key, "kind": kind, "run_id": run_id(key["variant"], key["matching"], key["budget"], key["training_seed"])}


def _disagreement(key: dict, said: dict, path: Path) -> ValueError:
    """The error for a table whose key differs from what its file name says (``said``: the name's fields)."""
    if said.get("kind") in EVAL_KINDS:
        said = {**said, **dict(zip(("protocol", "track"), EVAL_KINDS[said["kind"]]))}
    for column in EVAL_KEY[:-1]:
        if column in said and str(key[column]) != str(said[column]):
            return ValueError(f"{path}: column {column!r} holds {[str(key[column])]}; the file name says "
                              f"{said[column]!r}")
    if "budget" in said and not np.isclose(key["budget"], said["budget"]):
        return ValueError(f"{path}: column 'budget' holds {[key['budget']]}; the file name says {said['budget']:g}")
    return ValueError(f"{path}: its rows (run {key['run_id']}, eval kind {key['kind']}) belong in a file named "
                      f"otherwise")


def _read_evals(paths: Sequence[Path], check: Callable[[dict, Path], None]) -> list:
    """``(table, key, path)`` of every table; ``check`` raises when a key is not the one its file is named for."""
    parts = []
    for path in paths:
        table = pd.read_parquet(path)
        key = _table_key(table, path)
        check(key, path)
        parts.append((table, key, path))
    return parts


def _read_eval_folder(eval_dir: Path) -> list:
    layout = CampaignLayout(eval_dir.parent)

    def check(key: dict, path: Path) -> None:
        if layout.eval_table(key["run_id"], key["kind"]).name != path.name:
            raise _disagreement(key, parse_eval_name(path.name), path)

    return _read_evals(sorted(eval_dir.glob(f"*{PARQUET}")) if eval_dir.is_dir() else [], check)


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
        (one of :data:`TABLE_IV_COLUMNS` or null), the campaign's tables in file-name order, then V0's B
        tables in file-name order. V0's protocol A rows appear twice, once under ``A_difficulty`` and once
        under ``A_frames`` (the paper lists V0 in both); select by ``column`` (or drop duplicates on the eval
        key) before pooling. V0's B rows come from ``vla/v0_s{seed}_eval_{track}_nominal.parquet`` (seeds
        :data:`V0_SEEDS`) unless ``downstream/eval`` holds that run and kind.

    Raises
    ------
    ValueError
        A table that fails the ``eval_outcomes`` schema, whose rows hold more than one value of a key column
        (:data:`EVAL_KEY`), or whose key is not the one its file name says (named with the file and column).
    """
    data = DataLayout(Path(data_dir))
    parts = _read_eval_folder(data.downstream.evals)
    seen = {(key["run_id"], key["kind"]) for _, key, _ in parts}
    expected = {}  # V0's B tables: path → the key the layout names it for
    for seed in V0_SEEDS:
        for kind, (protocol, track) in EVAL_KINDS.items():
            path = data.v0_eval(seed, track)
            if protocol == "B" and path.is_file() and (run_id("V0", "none", 0.0, seed), kind) not in seen:
                expected[path] = {"protocol": protocol, "track": track, "variant": "V0", "matching": "none",
                                  "training_seed": seed, "budget": 0.0}

    def check(key: dict, path: Path) -> None:
        said = expected[path]
        if any(str(key[c]) != str(said[c]) for c in EVAL_KEY[:-1]) or not np.isclose(key["budget"], said["budget"]):
            raise _disagreement(key, said, path)

    parts += _read_evals(sorted(expected, key=lambda path: path.name), check)
    return _labelled(parts, main_budget)


def load_eval_folder(eval_dir: str | Path, main_budget: float = 1.0) -> pd.DataFrame:
    """The eval tables of one campaign's ``eval/`` folder, labelled like :func:`load_downstream_evals`.

    Parameters
    ----------
    eval_dir : path-like
        A folder of ``<run_id>__<kind>.parquet`` tables (e.g. ``downstream/sequential/eval``,
        :attr:`kintsugi_stats.layout.CampaignLayout.evals`); a missing folder gives an empty table.
    main_budget : float
        Budget of the main comparison.

    Returns
    -------
    pandas.DataFrame
        As :func:`load_downstream_evals`, without V0's tables from ``vla/``.
    """
    return _labelled(_read_eval_folder(Path(eval_dir)), main_budget)


def _labelled(parts: list, main_budget: float) -> pd.DataFrame:
    frames = []
    for table, key, path in parts:
        table = table.copy()
        table["budget"] = float(key["budget"])
        table["run_id"], table["kind"], table["source_file"] = key["run_id"], key["kind"], path.name
        labels = _column_label(key["variant"], key["matching"], key["budget"], key["kind"], main_budget) or [None]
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
