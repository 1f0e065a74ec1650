"""Run the downstream campaign stage by stage through the executors; log every unit; report progress.

:func:`run_campaign` plans every unit (:func:`kintsugi_sim.downstream.units.plan_units`), keeps the
requested stages and unit-ID patterns, drops the units that are done, and runs the rest of each stage
through an executor (:mod:`kintsugi_sim.executors`: local process pool by default, Ray by flag) before the
next stage starts.  Every finished unit appends a row to ``out_dir/units.parquet`` (rewritten atomically by
the parent process), so a campaign stopped at any point keeps its finished units, their measured wall
times, and continues on the next call.

A record unit whose dataset is gone (a fresh machine) but whose shipped tables exist is only re-run when a
training run that still needs its frames is planned: the recording is seeded, so it gives the same
demonstrations.
"""

from __future__ import annotations

import fcntl
import fnmatch
import platform
import time
from collections.abc import Callable, Sequence
from datetime import datetime, timezone

import pandas as pd

from kintsugi_sim.downstream.config import DownstreamConfig
from kintsugi_sim.downstream.units import (STAGES, DownstreamWorker, Unit, plan_units, shipped_done, unit_done)

__all__ = ["UNIT_LOG", "LOG_COLUMNS", "pending_units", "run_campaign", "campaign_status"]

UNIT_LOG = "units.parquet"
LOG_COLUMNS = ("unit_id", "stage", "status", "wall_time_s", "finished_utc", "host", "executor", "config", "detail")


def _selected(units: Sequence[Unit], stages: Sequence[str] | None, only: Sequence[str] | None) -> list[Unit]:
    if stages is not None:
        unknown = sorted(set(stages) - set(STAGES))
        if unknown:
            raise ValueError(f"unknown stage(s) {unknown}; stages are {list(STAGES)}")
        units = [u for u in units if u.stage in stages]
    if only:
        units = [u for u in units if any(fnmatch.fnmatchcase(u.unit_id, pattern) for pattern in only)]
    return list(units)


def _ready(unit: Unit, config: DownstreamConfig) -> bool:
    """Whether the inputs of ``unit`` from earlier stages exist (a blocked unit waits for a later call)."""
    from kintsugi_sim.downstream.units import RUN_FILE

    if unit.stage == "match":
        return all((config.out / "recovery" / f"{v}_demo_manifest.parquet").exists() for v in config.variants)
    if unit.stage == "train":
        return (config.out / "training_manifest.parquet").exists()
    if unit.stage == "eval" and unit.params["policy"] is None:
        return (config.out / "policies" / unit.params["run_id"] / RUN_FILE).exists()
    return True


def pending_units(config: DownstreamConfig, stages: Sequence[str] | None = None,
                  only: Sequence[str] | None = None) -> list[Unit]:
    """Units still to run whose inputs exist, in stage order (after the ``stages`` / ``only`` filters).

    A nominal or record unit is only pending while a training run still needs its dataset: on a new
    machine the datasets are gone, but the shipped tables of a record unit (and finished runs) remain.
    """
    units = plan_units(config)
    train_pending = {u.params["variant"] for u in units if u.stage == "train" and not unit_done(u, config)}
    keep = []
    for unit in _selected(units, stages, only):
        if unit_done(unit, config) or not _ready(unit, config):
            continue
        if unit.stage == "nominal" and not train_pending:
            continue
        if unit.stage == "record" and shipped_done(unit, config) and unit.params["variant"] not in train_pending:
            continue
        keep.append(unit)
    return keep


def _read_log(config: DownstreamConfig) -> pd.DataFrame:
    path = config.out / UNIT_LOG
    return pd.read_parquet(path) if path.exists() else pd.DataFrame(columns=list(LOG_COLUMNS))


def _append_log(config: DownstreamConfig, row: dict) -> None:
    """Append one row to the unit log.

    The read-modify-write holds an exclusive ``flock`` on a lock file beside the log, so that two drivers
    running disjoint ``--only`` selections side by side never lose each other's rows.
    """
    from kintsugi_stats.atomic_io import atomic_replace

    path = config.out / UNIT_LOG
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        log = _read_log(config)
        log = pd.concat([log, pd.DataFrame([row], columns=list(LOG_COLUMNS))], ignore_index=True)
        with atomic_replace(path) as tmp:
            log.to_parquet(tmp, index=False)


def run_campaign(config: DownstreamConfig, *, stages: Sequence[str] | None = None, only: Sequence[str] | None = None,
                 executor: str = "local", workers: int | None = None, address: str | None = None,
                 echo: Callable[[str], None] = print) -> pd.DataFrame:
    """Run the pending units of the requested stages; returns the log rows written by this call.

    Parameters
    ----------
    config : DownstreamConfig
    stages : sequence of str, optional
        Stages to run (default all, in :data:`~kintsugi_sim.downstream.units.STAGES` order).
    only : sequence of str, optional
        ``fnmatch`` patterns on unit IDs (e.g. ``"train/V3_*"``).
    executor, workers, address :
        :func:`kintsugi_sim.executors.make_executor` arguments (``serial`` runs in this process).
    echo : callable
        Receives one progress line per finished unit.
    """
    from kintsugi_sim.executors import make_executor

    _selected([], stages, None)  # names an unknown stage before anything runs
    written = []
    factory = DownstreamWorker(config.to_dict())
    host = platform.node()
    started = time.perf_counter()
    with make_executor(executor, workers, address=address) as pool:
        for stage in STAGES:
            if stages is not None and stage not in stages:
                continue
            units = pending_units(config, [stage], only)  # after the earlier stages of this call
            if not units:
                continue
            echo(f"[downstream] stage {stage}: {len(units)} unit(s) on {pool.describe()}")
            for done, (index, row) in enumerate(pool.imap_unordered(factory, units), start=1):
                row = {**row, "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                       "host": host, "executor": pool.describe(), "config": config.digest()}
                _append_log(config, row)
                written.append(row)
                echo(f"[downstream] {stage} {done}/{len(units)} {units[index].unit_id}: {row['status']} in "
                     f"{row['wall_time_s']:.0f} s (campaign {time.perf_counter() - started:.0f} s) {row['detail']}")
    if not written:
        echo("nothing to do: every selected unit is done or waits for an earlier stage")
    return pd.DataFrame(written, columns=list(LOG_COLUMNS))


def campaign_status(config: DownstreamConfig) -> pd.DataFrame:
    """Per stage: planned units, done (shipped outputs present), and the logged wall time (s) of done units."""
    units = plan_units(config)
    log = _read_log(config)
    done_log = log[log["status"] == "done"].drop_duplicates("unit_id", keep="last")
    times = dict(zip(done_log["unit_id"], done_log["wall_time_s"].astype(float)))
    rows = []
    for stage in STAGES:
        members = [u for u in units if u.stage == stage]
        finished = [u for u in members if shipped_done(u, config)]
        rows.append({"stage": stage, "planned": len(members), "done": len(finished),
                     "logged_wall_time_s": float(sum(times.get(u.unit_id, 0.0) for u in finished))})
    return pd.DataFrame(rows)
