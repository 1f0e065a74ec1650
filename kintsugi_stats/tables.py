"""Schemas of the tables that connect Kintsugi's layers (docs/method.md §3), and validated parquet I/O.

Each table has one :class:`TableSpec` (defined in :mod:`kintsugi_stats.table_specs`, collected in
:data:`SPECS`): typed columns (kind, nullability, range / allowed values), row-wise consistency checks
(e.g. successes ≤ trials) and unique keys. The column checks run through pandera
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

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pandera.pandas as pa

from kintsugi_stats.atomic_io import atomic_replace
from kintsugi_stats.table_specs import SPECS, TABLE_NAMES, ColumnSpec, RowCheck, TableSpec

__all__ = ["SPECS", "TABLE_NAMES", "ColumnSpec", "RowCheck", "TableSpec", "TableValidationError", "read_table",
           "required_columns", "table_spec", "validate_table", "write_table"]

MAX_ROWS_IN_MESSAGE = 10


class TableValidationError(ValueError):
    """A table does not match its schema; the message names table, column(s) and row index labels."""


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


def table_spec(name: str) -> TableSpec:
    """The :class:`TableSpec` of a table by name (a key of :data:`SPECS`)."""
    if name not in SPECS:
        raise ValueError(f"unknown table {name!r}; known tables are {list(SPECS)}")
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
        Table name, a key of :data:`SPECS`.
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
        Table name, a key of :data:`SPECS`.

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
