"""Diverged simulations in Protocol G tables: how many trials and attempts diverged, per group and profile.

A trial or attempt whose physics blew up ends with ``termination ==`` :data:`DIVERGED_TERMINATION`; the
estimators refuse such rows (:func:`kintsugi_stats.validation.reject_diverged`).  These counts describe
a table instead, e.g. to set the superseded Protocol G tables (whose heavy-object contacts diverged)
beside the current ones.  A Protocol G condition's physics profile is read from its id
(:func:`kintsugi_stats.condition_ids.condition_profiles`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from kintsugi_stats.condition_ids import condition_profiles
from kintsugi_stats.paper import PHYSICS_PROFILES
from kintsugi_stats.validation import DIVERGED_TERMINATION, require_columns

__all__ = ["PROFILES", "divergence_by_profile", "divergence_counts"]

#: The physics profiles of the Protocol G conditions, in the paper's order (Table I).
PROFILES = tuple(PHYSICS_PROFILES["profile"])


def divergence_counts(table: pd.DataFrame, by: str | Sequence[str] | None = None) -> pd.DataFrame:
    """Rows whose simulation diverged, and all rows, of a table with a ``termination`` column.

    Parameters
    ----------
    table : DataFrame
        Trials or attempts (calibration outcomes, eval outcomes), with ``termination`` and the columns
        ``by``.
    by : str, sequence of str or None
        Grouping columns; ``None`` counts the whole table (one row).

    Returns
    -------
    DataFrame
        ``diverged`` and ``rows`` (int) per group, indexed by ``by`` (sorted); a default index of one row
        when ``by`` is None.

    Raises
    ------
    KeyError
        ``termination`` or a grouping column is missing (named).
    """
    keys = [] if by is None else ([by] if isinstance(by, str) else list(by))
    require_columns(table, ["termination", *keys], "table")
    flags = table[keys].assign(diverged=(table["termination"].astype(str) == DIVERGED_TERMINATION).astype(int))
    if not keys:
        return pd.DataFrame({"diverged": [int(flags["diverged"].sum())], "rows": [len(flags)]})
    return flags.groupby(keys).agg(diverged=("diverged", "sum"), rows=("diverged", "size"))


def divergence_by_profile(calibration: pd.DataFrame, evaluation: pd.DataFrame,
                          profiles: Sequence[str] = PROFILES) -> pd.DataFrame:
    """Per physics profile: diverged calibration continuations, diverged teacher attempts, teacher recovery.

    Parameters
    ----------
    calibration : DataFrame
        Calibration continuations, with ``condition_id`` and ``termination``.
    evaluation : DataFrame
        Teacher evaluation attempts (``eval_outcomes``), with ``track``, ``condition_id``, ``termination``
        and ``success``; only the ``track == "recovery"`` rows count.
    profiles : sequence of str
        The profiles, in the order of the result's rows; a profile with no row gets zero counts.

    Returns
    -------
    DataFrame
        One row per profile: ``profile``, ``calibration_continuations``, ``calibration_diverged``,
        ``attempts``, ``attempts_diverged``, ``successes`` (int) and ``recovery_rate`` (successes /
        attempts, a fraction; NaN without attempts).  Diverged attempts count as failures.

    Raises
    ------
    KeyError
        A required column is missing (named).
    ValueError
        A ``condition_id`` not of the form ``G-<seed>-<profile>``.
    """
    require_columns(calibration, ["condition_id", "termination"], "calibration")
    require_columns(evaluation, ["track", "condition_id", "termination", "success"], "evaluation")
    recovery = evaluation[evaluation["track"] == "recovery"]
    cal_profile = condition_profiles(calibration["condition_id"])
    rec_profile = condition_profiles(recovery["condition_id"])
    rows = []
    for profile in profiles:
        cal = divergence_counts(calibration[cal_profile == profile]).iloc[0]
        rec = recovery[rec_profile == profile]
        attempts = divergence_counts(rec).iloc[0]
        successes = int(rec["success"].sum())
        rows.append({"profile": profile,
                     "calibration_continuations": int(cal["rows"]), "calibration_diverged": int(cal["diverged"]),
                     "attempts": int(attempts["rows"]), "attempts_diverged": int(attempts["diverged"]),
                     "successes": successes,
                     "recovery_rate": successes / len(rec) if len(rec) else np.nan})
    return pd.DataFrame(rows)
