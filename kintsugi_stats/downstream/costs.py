"""What the recovery data cost: the recoverability measurement and each variant's acquisition.

Tables read
-----------
``downstream/recovery/<V>_acquisition.parquet``
    One row per recording attempt (``success``, ``kept``, ``sim_steps``, ``n_frames``, ``wall_time_s``).
``branch_outcomes_corpus.parquet``
    The recoverability measurement (one row per continuation, ``policy_steps``) that V2, V3 and V4 select
    from and V1 does not need.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from kintsugi_stats.validation import require_columns, require_no_missing

__all__ = ["measurement_steps", "acquisition_cost"]

#: Variants that select from the recoverability measurement (V1 perturbs at random and needs none).
MEASURED_VARIANTS = ("V2", "V3", "V4")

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
        per = (lambda value: value / n_kept if n_kept else np.nan)  # noqa: E731, B023 - used in this iteration only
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
