"""Campaign progress: the planned units, which of them are done, and their wall time per stage.

Tables read
-----------
``downstream/units.parquet``
    The campaign's unit log (``unit_id, stage, status, wall_time_s, detail, ...``).
``downstream/campaign.json``
    The campaign settings that decide which units exist (:func:`~kintsugi_stats.downstream.plan.plan_units`
    of :func:`~kintsugi_stats.downstream.config.load_config`; the :class:`DownstreamConfig` defaults when
    absent).
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.downstream.plan import STAGES, plan_units
from kintsugi_stats.validation import require_columns, require_no_missing

__all__ = ["campaign_times", "planned_units", "unit_progress", "campaign_projection", "read_unit_log",
           "detail_field"]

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


#: Columns of :func:`planned_units`: the unit and the run fields a stage's units have.
_PLANNED_COLUMNS = ["unit_id", "stage", "run_id", "variant", "matching", "budget", "training_seed", "kind", "main"]


def planned_units(config: DownstreamConfig | None = None) -> pd.DataFrame:
    """Every unit the campaign plans (:func:`~kintsugi_stats.downstream.plan.plan_units`), as a table.

    Parameters
    ----------
    config : DownstreamConfig, optional
        The campaign settings (``load_config("data/downstream/campaign.json")``); default: the
        :class:`DownstreamConfig` defaults.

    Returns
    -------
    pandas.DataFrame
        ``unit_id, stage, run_id, variant, matching, budget, training_seed, kind, main`` (null where a
        stage has no such field), in stage order.
    """
    units = plan_units(DownstreamConfig() if config is None else config)
    blank = {"run_id": None, "variant": None, "matching": None, "budget": np.nan, "training_seed": np.nan,
             "kind": None, "main": None}
    rows = [{**blank, **{k: v for k, v in u.params.items() if k in blank}, "unit_id": u.unit_id, "stage": u.stage}
            for u in units]
    return pd.DataFrame(rows, columns=_PLANNED_COLUMNS)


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


def campaign_projection(progress: pd.DataFrame, workers: int = 2) -> pd.DataFrame:
    """The whole campaign's compute, projected from the units measured so far.

    Each unit runs on one core, so a unit group's mean logged wall time times its planned units is its
    core time; the groups are the stages, with evaluations split by kind (a Protocol B track is shorter
    than a Protocol A or G run).

    Parameters
    ----------
    progress : pandas.DataFrame
        :func:`unit_progress` output (``stage, kind, done, wall_time_s``).
    workers : int
        Cores the campaign runs on; the wall-time bound is core time / workers (perfect packing, which the
        campaign's as-soon-as-ready scheduling approaches).

    Returns
    -------
    pandas.DataFrame
        One row per group in stage order: ``group, planned, done, timed`` (units with a logged wall time),
        ``mean_wall_time_s`` (NaN when none is timed), ``projected_core_s`` (mean × planned) and
        ``remaining_core_s`` (mean × units not done), then a ``total`` row that sums the measured groups and
        names the unmeasured ones in ``unmeasured`` (their time is not in the total, which is then a lower
        bound), with ``projected_wall_s`` and ``remaining_wall_s`` = core seconds / ``workers``.

    Raises
    ------
    ValueError
        ``workers`` below 1, or missing ``progress`` columns (named).
    """
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    require_columns(progress, ["stage", "kind", "done", "wall_time_s"], "unit progress")
    group = np.where(progress["stage"] == "eval", "eval " + progress["kind"].astype(str), progress["stage"])
    stage_rank = progress["stage"].map({name: k for k, name in enumerate(STAGES)}).to_numpy()
    frame = progress.assign(group=group).iloc[np.argsort(stage_rank, kind="stable")]  # groups in stage order
    rows = []
    for name, part in frame.groupby("group", sort=False):
        timed = part["wall_time_s"].dropna()
        mean = float(timed.mean()) if len(timed) else np.nan
        planned, done = int(len(part)), int(part["done"].sum())
        rows.append({"group": name, "planned": planned, "done": done, "timed": int(len(timed)),
                     "mean_wall_time_s": mean, "projected_core_s": mean * planned,
                     "remaining_core_s": mean * (planned - done)})
    out = pd.DataFrame(rows, columns=["group", "planned", "done", "timed", "mean_wall_time_s", "projected_core_s",
                                      "remaining_core_s"])
    measured = out[out["timed"] > 0]
    total = {"group": "total", "planned": int(out["planned"].sum()), "done": int(out["done"].sum()),
             "timed": int(out["timed"].sum()), "mean_wall_time_s": np.nan,
             "projected_core_s": float(measured["projected_core_s"].sum()),
             "remaining_core_s": float(measured["remaining_core_s"].sum()),
             "unmeasured": ", ".join(out.loc[out["timed"] == 0, "group"])}
    out = pd.concat([out.assign(unmeasured=""), pd.DataFrame([total])], ignore_index=True)
    out["projected_wall_s"] = out["projected_core_s"] / int(workers)
    out["remaining_wall_s"] = out["remaining_core_s"] / int(workers)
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
