"""Run the downstream campaign through the executors, each unit as soon as its inputs exist; log every unit.

:func:`run_campaign` plans every unit (:func:`kintsugi_stats.downstream.plan.plan_units`), keeps the
requested stages and unit-ID patterns, drops the units that are done, and hands the executor
(:mod:`kintsugi_sim.executors`: local process pool by default, Ray by flag) every unit whose inputs exist;
after each finished unit it asks again, so an evaluation starts right after its policy's training while
other runs still train.  Every finished unit appends a row to ``out_dir/units.parquet`` (rewritten
atomically under a file lock, so two drivers on disjoint ``--only`` selections may run side by side), so a
campaign stopped at any point keeps its finished units, their measured wall times, and continues on the
next call.

A record unit whose dataset is gone (a fresh machine) but whose shipped tables exist is only re-run when a
training run that still needs its frames is planned: the recording is seeded, so it gives the same
demonstrations (checked against the shipped demo manifest).
"""

from __future__ import annotations

import fcntl
import fnmatch
import platform
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime

import pandas as pd

from kintsugi_sim.downstream.units import DownstreamWorker
from kintsugi_sim.executors import make_executor
from kintsugi_stats.atomic_io import atomic_replace
from kintsugi_stats.cache_dirs import mark_cache_dir
from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.downstream.plan import STAGES, Unit, plan_units, shipped_done, unit_done, unit_inputs

__all__ = ["LOG_COLUMNS", "pending_units", "run_campaign", "campaign_status"]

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
    """Whether every input ``unit`` declares (:func:`~kintsugi_stats.downstream.plan.unit_inputs`) exists; a
    blocked unit waits for a later call."""
    return all(path.exists() for path in unit_inputs(unit, config))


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
    path = config.layout.unit_log
    return pd.read_parquet(path) if path.exists() else pd.DataFrame(columns=list(LOG_COLUMNS))


def _append_log(config: DownstreamConfig, row: dict) -> None:
    """Append one row to the unit log.

    The read-modify-write holds an exclusive ``flock`` on a lock file beside the log, so that two drivers
    running disjoint ``--only`` selections side by side never lose each other's rows. The lock file is
    hidden (``.units.parquet.lock``): it is not data, and the report provenance skips hidden files.
    """
    path = config.layout.unit_log
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(config.layout.unit_log_lock, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        log = _read_log(config)
        log = pd.concat([log, pd.DataFrame([row], columns=list(LOG_COLUMNS))], ignore_index=True)
        with atomic_replace(path) as tmp:
            log.to_parquet(tmp, index=False)


def run_campaign(config: DownstreamConfig, *, stages: Sequence[str] | None = None, only: Sequence[str] | None = None,
                 executor: str = "local", workers: int | None = None, address: str | None = None,
                 echo: Callable[[str], None] = print) -> pd.DataFrame:
    """Run the pending units of the requested stages; returns the log rows written by this call.

    A unit starts as soon as its inputs exist and a worker is free (an evaluation right after its policy's
    training, while other runs still train), through :meth:`kintsugi_sim.executors.Executor.imap_ready`;
    the serial executor runs in waves of ready units instead.

    Parameters
    ----------
    config : DownstreamConfig
    stages : sequence of str, optional
        Stages to run (default all of :data:`~kintsugi_stats.downstream.plan.STAGES`).
    only : sequence of str, optional
        ``fnmatch`` patterns on unit IDs (e.g. ``"train/V3_*"``).
    executor, workers, address :
        :func:`kintsugi_sim.executors.make_executor` arguments (``serial`` runs in this process).
    echo : callable
        Receives one progress line per finished unit.
    """
    _selected([], stages, None)  # names an unknown stage before anything runs
    # the work dir's datasets are regenerable scratch, not shipped: the tag keeps them out of the report
    # provenance (and out of backups)
    mark_cache_dir(config.work, "the downstream campaign's regenerable datasets (kintsugi downstream run)")
    written = []
    factory = DownstreamWorker(config.to_dict())
    host = platform.node()
    started = time.perf_counter()
    handed_out: set[str] = set()

    def ready() -> list[Unit]:
        units = [u for u in pending_units(config, stages, only) if u.unit_id not in handed_out]
        handed_out.update(u.unit_id for u in units)
        if units:
            counts = ", ".join(f"{stage} {sum(u.stage == stage for u in units)}" for stage in STAGES
                               if any(u.stage == stage for u in units))
            echo(f"[downstream] ready: {counts}")
        return units

    with make_executor(executor, workers, address=address) as pool:
        echo(f"[downstream] {pool.describe()}: each unit starts once its inputs exist")
        for done, (unit, row) in enumerate(pool.imap_ready(factory, ready), start=1):
            row = {**row, "finished_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                   "host": host, "executor": pool.describe(), "config": config.digest()}
            _append_log(config, row)
            written.append(row)
            echo(f"[downstream] {done}/{len(handed_out)} {unit.unit_id}: {row['status']} in "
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
