"""Checks of a rerun rollout against the shipped table row it shows."""

from __future__ import annotations

import numpy as np
import pandas as pd

from kintsugi_sim.policy.media.spec import ClipSpec

__all__ = ["MediaMismatchError", "check_row", "one_row"]


class MediaMismatchError(RuntimeError):
    """A rerun rollout did not reproduce the shipped row (or checkpoint state) it was meant to show."""


def one_row(table: pd.DataFrame, where: str, **keys) -> pd.Series:
    """The one row of ``table`` whose columns equal ``keys``; ``where`` names the table in errors.

    Raises
    ------
    ValueError
        A key is not a column, or not exactly one row matches.
    """
    mask = np.ones(len(table), dtype=bool)
    for column, value in keys.items():
        if column not in table.columns:
            raise ValueError(f"{where}: no column {column!r}")
        mask &= (table[column] == value).to_numpy()
    rows = table[mask]
    if len(rows) != 1:
        raise ValueError(f"{where}: {len(rows)} rows with {keys}, expected exactly one")
    return rows.iloc[0]


def check_row(spec: ClipSpec, new: dict, shipped: pd.Series, columns) -> list[str]:
    """The ``columns`` checked: each must be equal in the rerun's row ``new`` and the ``shipped`` row.

    Raises
    ------
    MediaMismatchError
        Any column differs (all differing columns are named).
    """
    wrong = [f"{c}: rerun {new[c]!r}, shipped {shipped[c]!r}" for c in columns if not bool(new[c] == shipped[c])]
    if wrong:
        raise MediaMismatchError(f"clip {spec.clip_id}: the rerun of {spec.start_id} in {spec.table} does not "
                                 f"reproduce the shipped row ({'; '.join(wrong)}); nothing written for it")
    return list(columns)
