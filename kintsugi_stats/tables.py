"""Schemas of the tables that connect Kintsugi's layers (docs/method.md §3), and validated parquet I/O.

Each table has one :class:`TableSpec`: typed columns (kind, nullability, range / allowed values), row-wise
consistency checks (e.g. successes ≤ trials) and unique keys. The column checks run through pandera
(lazily, so every failure is collected); :class:`TableValidationError` reports them all, each naming the
table, the column(s), the check and the offending row index labels.

Kinds: ``"str"`` (Python/pandas strings), ``"int"`` (integral numbers — an integer dtype, or floats
holding whole numbers), ``"float"`` (finite real numbers, integers accepted), ``"bool"`` (True/False
only: 0/1 and NaN are rejected), ``"bytes"``.

Extra columns are allowed in every table and are not validated, except the declared *optional* columns,
which are validated when present. Optional columns:

* branch_outcomes: ``warmup_success`` (bool: the 5 warm-up steps after restore kept the state valid),
  ``wall_time_s`` (float ≥ 0: wall-clock seconds of the continuation), ``executor`` (str),
  ``policy_steps`` (int ≥ 0: expert actions applied in the continuation);
* snapshots: ``path`` (str) and ``bytes`` (bytes) — at least one of the two must be present;
* episodes: ``t_dev`` may be null until deviation times are computed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pandera.pandas as pa

from kintsugi_stats.atomic_io import atomic_replace

TABLE_NAMES = (
    "episodes", "traces", "snapshots", "branch_outcomes", "curves", "demo_manifest", "eval_outcomes",
    "branch_campaigns",
)
MAX_ROWS_IN_MESSAGE = 10


class TableValidationError(ValueError):
    """A table does not match its schema; the message names table, column(s) and row index labels."""


@dataclass(frozen=True)
class ColumnSpec:
    """One column: kind, nullability, optional range [ge, le] and allowed values."""

    kind: str
    nullable: bool = False
    ge: float | None = None
    le: float | None = None
    isin: tuple | None = None
    required: bool = True


@dataclass(frozen=True)
class RowCheck:
    """A row-wise condition over several columns; ``test(df)`` returns True for valid rows."""

    name: str
    columns: tuple[str, ...]
    test: Callable[[pd.DataFrame], pd.Series]


@dataclass(frozen=True)
class TableSpec:
    """Schema of one table."""

    name: str
    columns: dict[str, ColumnSpec]
    unique: tuple[tuple[str, ...], ...] = ()
    row_checks: tuple[RowCheck, ...] = ()
    one_of: tuple[tuple[str, ...], ...] = ()  # at least one column of each group must exist
    description: str = ""
    key: tuple[str, ...] = ()


def _is_str(s: pd.Series) -> pd.Series:
    if pd.api.types.is_string_dtype(s) and not pd.api.types.is_object_dtype(s):
        return pd.Series(True, index=s.index)
    return s.map(lambda v: isinstance(v, str))


def _is_bool(s: pd.Series) -> pd.Series:
    if pd.api.types.is_bool_dtype(s):
        return pd.Series(True, index=s.index)
    return s.map(lambda v: isinstance(v, (bool, np.bool_)))


def _is_int(s: pd.Series) -> pd.Series:
    if pd.api.types.is_bool_dtype(s):
        return pd.Series(False, index=s.index)
    if pd.api.types.is_integer_dtype(s):
        return pd.Series(True, index=s.index)
    if pd.api.types.is_float_dtype(s):
        return np.isfinite(s) & (s == np.round(s))
    return s.map(lambda v: isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)))


def _is_float(s: pd.Series) -> pd.Series:
    if pd.api.types.is_bool_dtype(s):
        return pd.Series(False, index=s.index)
    if pd.api.types.is_numeric_dtype(s):
        return pd.Series(np.isfinite(s.to_numpy(dtype=float)), index=s.index)
    return s.map(
        lambda v: isinstance(v, (int, float, np.integer, np.floating))
        and not isinstance(v, (bool, np.bool_)) and np.isfinite(v)
    )


def _is_bytes(s: pd.Series) -> pd.Series:
    return s.map(lambda v: isinstance(v, (bytes, bytearray, memoryview)))


_KIND_CHECKS = {"str": _is_str, "bool": _is_bool, "int": _is_int, "float": _is_float, "bytes": _is_bytes}


def _pandera_column(name: str, spec: ColumnSpec) -> pa.Column:
    if spec.kind not in _KIND_CHECKS:
        raise ValueError(f"unknown column kind {spec.kind!r} for column {name!r}")
    checks = [pa.Check(_KIND_CHECKS[spec.kind], name=f"is_{spec.kind}")]
    if spec.ge is not None:
        checks.append(pa.Check(lambda s, lo=spec.ge: s.astype(float) >= lo, name=f">= {spec.ge:g}"))
    if spec.le is not None:
        checks.append(pa.Check(lambda s, hi=spec.le: s.astype(float) <= hi, name=f"<= {spec.le:g}"))
    if spec.isin is not None:
        checks.append(pa.Check.isin(list(spec.isin)))
    return pa.Column(None, checks=checks, nullable=spec.nullable, required=False, name=name)


# ---------------------------------------------------------------------------------------------- specs

ID = ColumnSpec("str")
COUNT = ColumnSpec("int", ge=0)
PROBABILITY = ColumnSpec("float", ge=0.0, le=1.0)
_TOL = 1e-9


def _le(a: str, b: str) -> RowCheck:
    return RowCheck(f"{a} <= {b}", (a, b), lambda df: df[a].isna() | df[b].isna() | (df[a] <= df[b] + _TOL))


BRANCH_OUTCOME_KEY = ("campaign_id", "expert_id", "state_id", "trial_index")
CURVE_KEY = ("campaign_id", "expert_id", "source_episode_id", "checkpoint_index")
EVAL_KEY = ("protocol", "track", "variant", "matching", "training_seed", "start_id", "attempt_index")

SPECS: dict[str, TableSpec] = {
    "episodes": TableSpec(
        "episodes",
        {
            "episode_id": ID, "policy_id": ID, "reset_id": COUNT, "slot": COUNT, "seed": COUNT,
            "condition_id": ID, "success": ColumnSpec("bool"), "length_steps": ColumnSpec("int", ge=1),
            "termination": ID, "t_dev": ColumnSpec("float", nullable=True, ge=0),
        },
        unique=(("episode_id",),),
        row_checks=(_le("t_dev", "length_steps"),),
        description="one row per source rollout",
    ),
    "traces": TableSpec(
        "traces",
        {
            "episode_id": ID, "step": COUNT, "cube_height": ColumnSpec("float"),
            "cube_goal_dist": ColumnSpec("float", ge=0), "ee_cube_dist": ColumnSpec("float", ge=0),
            "grasped": ColumnSpec("bool"), "progress": PROBABILITY,
        },
        unique=(("episode_id", "step"),),
        description="per-step task signals of each source rollout",
    ),
    "snapshots": TableSpec(
        "snapshots",
        {
            "state_id": ID, "episode_id": ID, "checkpoint_index": COUNT, "checkpoint_step": COUNT,
            "slot": COUNT, "path": ColumnSpec("str", required=False),
            "bytes": ColumnSpec("bytes", required=False),
        },
        unique=(("state_id",), ("episode_id", "checkpoint_index")),
        one_of=(("path", "bytes"),),
        description="saved simulator states (state_id is a content hash)",
    ),
    "branch_outcomes": TableSpec(
        "branch_outcomes",
        {
            "campaign_id": ID, "expert_id": ID, "state_id": ID, "source_episode_id": ID, "source_policy": ID,
            "reset_id": COUNT, "slot": COUNT, "checkpoint_index": COUNT, "checkpoint_step": COUNT,
            "trial_index": COUNT, "branch_seed": COUNT, "ladder_stage": ColumnSpec("int", ge=1),
            "horizon": ColumnSpec("int", ge=1), "success": ColumnSpec("bool"),
            "steps_to_success": ColumnSpec("float", nullable=True, ge=0), "termination": ID,
            "condition_id": ID,
            "warmup_success": ColumnSpec("bool", required=False),
            "wall_time_s": ColumnSpec("float", ge=0, required=False),
            "executor": ColumnSpec("str", required=False),
            "policy_steps": ColumnSpec("int", ge=0, required=False),
        },
        unique=(BRANCH_OUTCOME_KEY, ("campaign_id", "expert_id", "state_id", "branch_seed")),
        row_checks=(_le("steps_to_success", "horizon"),),
        description="one row per restore-and-branch continuation",
        key=BRANCH_OUTCOME_KEY,
    ),
    "curves": TableSpec(
        "curves",
        {
            "campaign_id": ID, "expert_id": ID, "source_episode_id": ID, "checkpoint_index": COUNT,
            "checkpoint_step": COUNT, "state_id": ID, "successes": COUNT, "trials": ColumnSpec("int", ge=1),
            "p_hat": PROBABILITY, "lower": PROBABILITY, "upper": PROBABILITY,
            "status": ColumnSpec("str", isin=("below", "above", "unresolved")),
        },
        unique=(CURVE_KEY,),
        row_checks=(
            _le("successes", "trials"), _le("lower", "p_hat"), _le("p_hat", "upper"),
            RowCheck("p_hat == successes / trials", ("p_hat", "successes", "trials"),
                     lambda df: (df["p_hat"] - df["successes"] / df["trials"]).abs() <= _TOL),
        ),
        description="derived, one row per checkpoint",
        key=CURVE_KEY,
    ),
    "branch_campaigns": TableSpec(
        "branch_campaigns",
        {
            "campaign_id": ID, "expert_id": ID, "ladder_stage": ColumnSpec("int", ge=1),
            "budget": ColumnSpec("int", ge=1), "states": COUNT, "trials": COUNT, "batch_launches": COUNT,
            "policy_steps": COUNT, "work_units": COUNT, "runs": COUNT, "trials_timed": COUNT,
            "wall_time_s": ColumnSpec("float", ge=0), "workers": COUNT, "executor": ColumnSpec("str"),
            "rule": ColumnSpec("str", isin=("batch", "per_slot", "anytime", "frontier")),
            "tau": ColumnSpec("float", ge=0, le=1),
            "clock": ColumnSpec("str", isin=("remaining_budget", "fixed")),
        },
        unique=(("campaign_id", "expert_id", "ladder_stage"),),
        row_checks=(_le("batch_launches", "trials"), _le("states", "trials"), _le("trials_timed", "trials")),
        description="one row per ladder stage of a branch campaign: work done, launches, wall time (s)",
        key=("campaign_id", "expert_id", "ladder_stage"),
    ),
    "demo_manifest": TableSpec(
        "demo_manifest",
        {
            "demo_id": ID, "variant": ID, "source_episode_id": ID, "start_state_id": ID, "start_step": COUNT,
            "depth": ColumnSpec("float", nullable=True, ge=0, le=1), "source_tag": ID,
            "difficulty_bin": ColumnSpec("str", nullable=True), "n_frames": ColumnSpec("int", ge=1),
            "sim_steps": COUNT, "seed": COUNT, "split": ID,
        },
        unique=(("demo_id",),),
        description="one row per exported recovery demonstration",
    ),
    "eval_outcomes": TableSpec(
        "eval_outcomes",
        {
            "protocol": ColumnSpec("str", isin=("A", "B", "G")), "track": ID, "variant": ID, "matching": ID,
            "training_seed": COUNT, "start_id": ID, "attempt_index": COUNT, "eval_seed": COUNT,
            "condition_id": ID, "success": ColumnSpec("bool"), "steps": COUNT, "termination": ID,
            "budget": ColumnSpec("float", ge=0, required=False),
            "design_hash": ColumnSpec("str", required=False),
        },
        unique=(EVAL_KEY,),
        description="one row per policy evaluation attempt; the optional budget is the training run's normalized "
                    "recovery-data budget (kintsugi_stats.training_manifest): validate a table one budget at a time; the optional "
                    "design_hash is the SHA-256 of the design file the unit ran under (kintsugi_stats.design)",
        key=EVAL_KEY,
    ),
    "coverage": TableSpec(
        "coverage",
        {
            "check": ID, "function": ID, "method": ID, "role": ColumnSpec("str", isin=("primary", "secondary")),
            "model": ID, "setting": ID,
            "metric": ColumnSpec("str", isin=("false_rejection_rate", "false_claim_rate", "coverage",
                                              "coverage_at_stop", "coverage_bounded", "power", "mean_estimate",
                                              "mean_width", "censored_share", "unbounded_share")),
            "nominal": ColumnSpec("float", nullable=True, ge=0.0, le=1.0), "rate": PROBABILITY,
            "mc_se": ColumnSpec("float", ge=0.0), "n_replicates": ColumnSpec("int", ge=1),
            "verdict": ColumnSpec("str", isin=("holds", "fails", "")), "seed": COUNT,
        },
        unique=(("check", "function", "method", "setting", "metric"),),
        description="measured coverage / error rates of the package's intervals and tests (bench_coverage.py)",
    ),
    "training_manifest": TableSpec(
        "training_manifest",
        {
            "matching": ColumnSpec("str", isin=("difficulty", "frame_budget")), "budget": ColumnSpec("float", ge=0),
            "variant": ID, "training_seed": COUNT, "demo_id": ID, "source_episode_id": ID, "start_state_id": ID, "seed": COUNT,
            "difficulty_bin": ID, "n_frames": ColumnSpec("int", ge=1), "sim_steps": COUNT,
            "selection_rank": COUNT, "run_demos": ColumnSpec("int", ge=1), "run_frames": ColumnSpec("int", ge=1),
            "run_sim_steps": COUNT, "nominal_frames": COUNT, "training_frames": ColumnSpec("int", ge=1),
            "optimizer_steps": ColumnSpec("int", ge=1), "batch_size": ColumnSpec("int", ge=1),
            "optimizer_exposure": ColumnSpec("float", ge=0),
            "frame_allowance": ColumnSpec("float", nullable=True, ge=1),
        },
        unique=(("matching", "budget", "variant", "training_seed", "demo_id"),),
        row_checks=(
            _le("n_frames", "run_frames"), _le("run_frames", "training_frames"),
            _le("run_frames", "frame_allowance"),
            RowCheck("training_frames == run_frames + nominal_frames",
                     ("training_frames", "run_frames", "nominal_frames"),
                     lambda df: df["training_frames"] == df["run_frames"] + df["nominal_frames"]),
            RowCheck("optimizer_exposure == optimizer_steps * batch_size / training_frames",
                     ("optimizer_exposure", "optimizer_steps", "batch_size", "training_frames"),
                     lambda df: (df["optimizer_exposure"] - df["optimizer_steps"] * df["batch_size"]
                                 / df["training_frames"]).abs() <= 1e-9 * df["optimizer_exposure"].abs().clip(lower=1)),
        ),
        description="one row per recovery demonstration a training run (matching, budget, variant, training_seed) uses, "
                    "with the run's demos, recovery frames (run_frames), shared nominal frames, optimizer steps, "
                    "batch size and optimizer exposure = steps × batch_size / training_frames; seed is the demo's "
                    "own recorded seed; frame_allowance is null under difficulty matching "
                    "(kintsugi_stats.training_manifest)",
        key=("matching", "budget", "variant", "training_seed", "demo_id"),
    ),
}


def table_spec(name: str) -> TableSpec:
    """The :class:`TableSpec` of a table by name (one of :data:`TABLE_NAMES`)."""
    if name not in SPECS:
        raise ValueError(f"unknown table {name!r}; known tables are {TABLE_NAMES}")
    return SPECS[name]


def required_columns(name: str) -> tuple[str, ...]:
    """Columns every instance of the table must have."""
    return tuple(c for c, spec in table_spec(name).columns.items() if spec.required)


def _rows(index: Sequence) -> str:
    labels = list(dict.fromkeys(index))
    shown = ", ".join(str(v) for v in labels[:MAX_ROWS_IN_MESSAGE])
    more = f", … ({len(labels)} rows)" if len(labels) > MAX_ROWS_IN_MESSAGE else ""
    return f"[{shown}{more}]"


def _failure_lines(table: str, failures: pd.DataFrame) -> list[str]:
    lines = []
    for (column, check), group in failures.groupby(["column", "check"], sort=False, dropna=False):
        values = list(dict.fromkeys(repr(v) for v in group["failure_case"]))[:3]
        lines.append(
            f"table {table!r}: column {column!r} failed {check!r} at rows {_rows(group['index'])} "
            f"(values {', '.join(values)})"
        )
    return lines


def validate_table(df: pd.DataFrame, name: str, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """Validate a table against its schema.

    Parameters
    ----------
    df : DataFrame
        The table; extra columns are allowed.
    name : str
        Table name, one of :data:`TABLE_NAMES`.
    columns : sequence of str, optional
        Validate only these columns (required ones must exist) and only the row checks and unique keys
        made of them — for functions that consume part of a table.

    Returns
    -------
    DataFrame
        ``df`` itself, unchanged.

    Raises
    ------
    TableValidationError
        Listing every failure: missing columns, wrong kinds, nulls / NaN where not allowed, out-of-range
        or disallowed values, failed row checks and duplicate keys, each with the offending row index
        labels.
    """
    spec = table_spec(name)
    if not isinstance(df, pd.DataFrame):
        raise TableValidationError(f"table {name!r}: expected a pandas DataFrame, got {type(df).__name__}")
    if columns is None:
        selected = dict(spec.columns)
    else:
        unknown = [c for c in columns if c not in spec.columns]
        if unknown:
            raise ValueError(f"table {name!r} has no column(s) {unknown} in its schema")
        selected = {c: spec.columns[c] for c in columns}
    missing = [c for c, col in selected.items() if col.required and c not in df.columns]
    if missing:
        raise TableValidationError(
            f"table {name!r}: missing required column(s) {missing}; present columns are {list(df.columns)}"
        )
    lines = []
    if columns is None:
        for group in spec.one_of:
            if not any(c in df.columns for c in group):
                lines.append(f"table {name!r}: needs at least one of the columns {list(group)}")
    if df.columns.duplicated().any():
        lines.append(f"table {name!r}: duplicate column names {list(df.columns[df.columns.duplicated()])}")
        raise TableValidationError("\n".join(lines))

    present = {c: s for c, s in selected.items() if c in df.columns}
    schema = pa.DataFrameSchema({c: _pandera_column(c, s) for c, s in present.items()}, strict=False)
    bad_columns: set[str] = set()
    try:
        schema.validate(df, lazy=True)
    except pa.errors.SchemaErrors as err:
        lines += _failure_lines(name, err.failure_cases)
        bad_columns = set(err.failure_cases["column"].dropna())

    for check in spec.row_checks:
        if not all(c in present for c in check.columns) or bad_columns & set(check.columns):
            continue  # a column-level failure already explains these rows
        ok = check.test(df).fillna(True).astype(bool)
        if not ok.all():
            lines.append(
                f"table {name!r}: columns {list(check.columns)} failed {check.name!r} at rows "
                f"{_rows(df.index[~ok.to_numpy()])}"
            )
    for key in spec.unique:
        if not all(c in present for c in key) or bad_columns & set(key):
            continue
        duplicated = df.duplicated(subset=list(key), keep=False)
        if duplicated.any():
            lines.append(
                f"table {name!r}: duplicate key {list(key)} at rows {_rows(df.index[duplicated.to_numpy()])}"
            )
    if lines:
        raise TableValidationError("\n".join(lines))
    return df


def read_table(path: str | Path, name: str) -> pd.DataFrame:
    """Read a parquet table (pyarrow) and validate it.

    Parameters
    ----------
    path : str or Path
        Parquet file (or dataset directory).
    name : str
        Table name, one of :data:`TABLE_NAMES`.

    Returns
    -------
    DataFrame
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"table {name!r}: no file at {path}")
    df = pd.read_parquet(path, engine="pyarrow")
    try:
        return validate_table(df, name)
    except TableValidationError as err:
        raise TableValidationError(f"{err}\n(while reading {path})") from None


def write_table(df: pd.DataFrame, path: str | Path, name: str) -> Path:
    """Validate a table and write it as parquet (pyarrow, no index); parent folders are created.

    The write is crash-safe (:func:`kintsugi_stats.atomic_io.atomic_replace`): a crash or error midway
    leaves the previous file intact.

    Returns
    -------
    Path
        The written file.
    """
    validate_table(df, name)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_replace(path) as tmp:
        df.to_parquet(tmp, engine="pyarrow", index=False)
    return path
