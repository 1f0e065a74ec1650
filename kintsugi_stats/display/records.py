"""A nested record (a JSON document such as ``design.json``) as a two-column table of its leaves."""

from __future__ import annotations

import json

import pandas as pd

__all__ = ["FIELD_COLUMNS", "record_fields", "record_table"]

#: Columns of :func:`record_table`.
FIELD_COLUMNS = ("field", "value (JSON)")


def _is_container(value) -> bool:
    return isinstance(value, (dict, list, tuple))


def _json(value, path: str) -> str:
    try:
        return json.dumps(value, ensure_ascii=False)
    except TypeError as err:
        raise TypeError(f"record field {path or '(root)'!r} holds {type(value).__name__}, "
                        "which is not a JSON value") from err


def record_fields(value, path: str = "") -> list[tuple[str, str]]:
    """The leaves of a nested record as ``(dotted path, value as JSON)`` pairs, in document order.

    A dict's items are named ``parent.key``; a list (or tuple) that holds dicts or lists is walked with
    ``parent[k]``; a list of plain values is one leaf, its items as JSON joined by ``", "``
    (``[1, "a"]`` → ``'1, "a"'``).  An empty dict or list is a leaf of its own (``{}`` / ``[]``), so
    no field disappears from the table.

    Parameters
    ----------
    value : dict, list or JSON scalar
        The record, e.g. ``json.loads(text)``.
    path : str
        Path of ``value`` itself (``""`` at the root).

    Returns
    -------
    list of tuple of (str, str)

    Raises
    ------
    TypeError
        A dict key that is not a string, or a leaf that is not a JSON value (its path named).
    """
    if isinstance(value, dict):
        if not value:
            return [(path, "{}")]
        rows = []
        for key, item in value.items():
            if not isinstance(key, str):
                raise TypeError(f"record field {path or '(root)'!r} has a non-string key {key!r}")
            rows.extend(record_fields(item, f"{path}.{key}" if path else key))
        return rows
    if isinstance(value, (list, tuple)):
        if not value:
            return [(path, "[]")]
        if any(_is_container(item) for item in value):
            return [row for k, item in enumerate(value) for row in record_fields(item, f"{path}[{k}]")]
        return [(path, ", ".join(_json(item, f"{path}[{k}]") for k, item in enumerate(value)))]
    return [(path, _json(value, path))]


def record_table(record) -> pd.DataFrame:
    """:func:`record_fields` as a DataFrame with the columns :data:`FIELD_COLUMNS`, one row per leaf.

    Parameters
    ----------
    record : dict, list or JSON scalar

    Returns
    -------
    DataFrame
    """
    return pd.DataFrame(record_fields(record), columns=list(FIELD_COLUMNS))
