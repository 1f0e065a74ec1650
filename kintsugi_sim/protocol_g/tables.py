"""Files of a Protocol G folder (``data/protocol_g``) and the steps that connect them.

=================================  ======================================================================
file                               content
=================================  ======================================================================
``conditions.parquet``             one row per condition: clutter seed, profile ranges, distractor
                                   family, target scale, distractor layout (JSON list of x, y, yaw)
``pool.parquet``                   one row per candidate (no snapshot bytes); after ``freeze`` the
                                   calibration counts, ``p_hat``, ``bin`` and ``selected`` live in
                                   ``pool_bins.parquet``
``pool_episodes.parquet``          episodes table of the collection rollouts (drawn physics included)
``pool_snapshots.parquet``         state_id + snapshot bytes of every candidate (shipped: physics is not
                                   bit-portable across machines, so a regenerated pool may get other IDs)
``calibration_outcomes.parquet``   branch_outcomes table of the 15 calibration continuations per candidate
``pool_bins.parquet``              calibration counts and bins of every candidate, ``selected`` flag
``frozen_set.parquet`` (+ hash)    the 90 frozen states with snapshot bytes, written once
``teacher_eval.parquet``           eval_outcomes rows: recovery attempts and nominal-start episodes
``work/``                          the resumable trial stores (not shipped; tagged with a ``CACHEDIR.TAG``)
=================================  ======================================================================
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.protocol_g.schedule import EVALUATION_SEED, check_disjoint_seeds
from kintsugi_sim.task.conditions import condition_by_id, protocol_g_conditions
from kintsugi_stats.bootstrap import state_bootstrap_ci
from kintsugi_stats.cache_dirs import mark_cache_dir
from kintsugi_stats.frozen_set import calibration_digest, read_frozen_set, select_frozen_set, write_frozen_set
from kintsugi_stats.layout import ProtocolGLayout
from kintsugi_stats.protocol import PROTOCOL_G_ATTEMPTS, STATES_PER_BIN
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.tables import read_table, validate_table, write_table

_NAMES = ProtocolGLayout(Path())  # the file names of any Protocol G folder
POOL_FILE, POOL_EPISODES_FILE = _NAMES.pool.name, _NAMES.pool_episodes.name
POOL_SNAPSHOTS_FILE = _NAMES.pool_snapshots.name
CALIBRATION_FILE, POOL_BINS_FILE = _NAMES.calibration.name, _NAMES.pool_bins.name
FROZEN_FILE, TEACHER_EVAL_FILE = _NAMES.frozen_set.name, _NAMES.teacher_eval.name


def work_dir(directory: str | Path) -> Path:
    """The trial-store folder ``<directory>/work``, created and tagged as a cache folder.

    The resumable trial stores in it are regenerable (seeded) and not shipped, so the tag
    (:mod:`kintsugi_stats.cache_dirs`) keeps them out of the report provenance.
    """
    work = ProtocolGLayout(Path(directory)).work
    mark_cache_dir(work, "Protocol G's resumable trial stores (kintsugi protocol-g calibrate / evaluate)")
    return work


def conditions_table() -> pd.DataFrame:
    """The 8 Protocol G conditions as a tidy table (one row per condition)."""
    rows = []
    for order, c in enumerate(protocol_g_conditions()):
        p = c.profile
        rows.append({
            "condition_id": c.condition_id, "round_robin_order": order, "clutter_seed": int(c.clutter_seed),
            "profile": p.name, "static_friction_low": p.static_friction[0], "static_friction_high": p.static_friction[1],
            "dynamic_friction_low": p.dynamic_friction[0], "dynamic_friction_high": p.dynamic_friction[1],
            "mass_scale_low": p.mass_multiplier[0], "mass_scale_high": p.mass_multiplier[1],
            "target_family": c.object_family, "distractor_family": c.distractor_family,
            "target_scale": c.target_scale, "num_distractors": c.num_distractors,
            "distractors": json.dumps(np.round(c.distractor_layout(), 6).tolist()),
        })
    return pd.DataFrame(rows)


def condition_order() -> list[str]:
    """Round-robin order of the frozen-set selection (the order of ``protocol_g_conditions()``)."""
    return [c.condition_id for c in protocol_g_conditions()]


def write_pool(pool, directory: str | Path) -> list[Path]:
    """Write the pool table (no bytes), the collection episodes and the snapshot bytes under ``directory``."""
    directory = Path(directory)
    work_dir(directory)
    states = pool.states
    paths = [directory / POOL_FILE, directory / POOL_SNAPSHOTS_FILE]
    write_table(states.drop(columns=["snapshot_bytes"]), paths[0], "protocol_g_pool")
    write_table(states[["state_id", "snapshot_bytes"]], paths[1], "protocol_g_pool_snapshots")
    paths.append(write_table(pool.episodes, directory / POOL_EPISODES_FILE, "episodes"))
    return paths


def read_pool_states(directory: str | Path) -> pd.DataFrame:
    """The pool table joined with its snapshot bytes (columns STATE_COLUMNS + pool columns)."""
    directory = Path(directory)
    for name in (POOL_FILE, POOL_SNAPSHOTS_FILE):
        if not (directory / name).is_file():
            raise FileNotFoundError(f"{directory / name} is missing; run `kintsugi protocol-g pool --dir {directory}`")
    pool = read_table(directory / POOL_FILE, "protocol_g_pool")
    blobs = read_table(directory / POOL_SNAPSHOTS_FILE, "protocol_g_pool_snapshots")
    merged = pool.merge(blobs, on="state_id", how="left", validate="one_to_one")
    if merged["snapshot_bytes"].isna().any():
        lost = merged.loc[merged["snapshot_bytes"].isna(), "state_id"].head(3).tolist()
        raise ValueError(f"{POOL_SNAPSHOTS_FILE} lacks snapshot bytes for state_id(s) {lost}")
    return merged


def freeze_from_tables(directory: str | Path, per_bin: int = STATES_PER_BIN, short_bins: str = "error"
                       ) -> tuple[pd.DataFrame, Path]:
    """Bin the pool by its calibration counts, select the frozen set and write it once.

    Writes ``pool_bins.parquet`` (every candidate's counts, bin and ``selected``) and the frozen set with
    snapshot bytes and identity columns (:func:`kintsugi_stats.frozen_set.write_frozen_set`, which refuses to
    overwrite an existing frozen set).
    """
    from kintsugi_sim.protocol_g.measure import calibration_counts

    directory = Path(directory)
    target = directory / FROZEN_FILE
    if target.exists():
        raise FileExistsError(f"frozen set {target} already exists; it is written once and never reselected")
    states = read_pool_states(directory)
    outcomes = read_table(directory / CALIBRATION_FILE, "branch_outcomes")
    counts = calibration_counts(outcomes)
    missing = sorted(set(states["state_id"]) - set(counts["state_id"]))
    if missing:
        raise ValueError(f"{len(missing)} pool candidates have no calibration trials (e.g. {missing[0]}); "
                         "finish `kintsugi protocol-g calibrate` first")
    order = condition_order()
    selection = select_frozen_set(counts, order, per_bin=per_bin, short_bins=short_bins)
    bins = states.drop(columns=["snapshot_bytes"]).merge(
        selection.pool[["state_id", "successes", "trials", "p_hat", "bin", "order_key", "cell_rank", "selected"]],
        on="state_id", how="left", validate="one_to_one")
    write_table(bins, directory / POOL_BINS_FILE, "protocol_g_pool_bins")
    frozen = selection.frozen.drop(columns=["condition_id"]).merge(states, on="state_id", how="left",
                                                                    validate="one_to_one")
    frozen = frozen.rename(columns={"successes": "calibration_successes", "trials": "calibration_trials"})
    validate_table(frozen, "protocol_g_frozen")
    provenance = {"calibration_digest": calibration_digest(counts), "per_bin": int(per_bin), "short_bins": short_bins,
                  "condition_order": order, "calibration_campaign_id": str(outcomes["campaign_id"].iloc[0]),
                  "calibration_trials_per_state": sorted(counts["trials"].unique().tolist())}
    path = write_frozen_set(frozen, target, provenance)
    return frozen, path


def evaluate_teacher_tables(directory: str | Path, teacher_factory, *, variant: str, training_seed: int,
                            attempts: int = PROTOCOL_G_ATTEMPTS, nominal_episodes: int = 4, executor=None,
                            num_envs: int = 8, n_resamples: int = 10_000) -> tuple[str, Path]:
    """Evaluate the teacher on the (hash-checked) frozen set and nominal starts; write ``teacher_eval.parquet``.

    Returns a printable summary (totals, per bin, state-bootstrap interval, mean recovery time) and the path.
    """
    from kintsugi_sim.protocol_g.measure import evaluate_frozen, nominal_start_rows, recovery_eval_rows

    directory = Path(directory)
    frozen, record = read_frozen_set(directory / FROZEN_FILE)
    check_disjoint_seeds(frozen["state_id"], int(max(record["calibration_trials_per_state"])), attempts)
    campaign = evaluate_frozen(frozen, teacher_factory, attempts=attempts, executor=executor, num_envs=num_envs,
                               store_dir=work_dir(directory) / "evaluation.store")
    recovery = recovery_eval_rows(campaign.outcomes, frozen, variant, training_seed)
    present = set(frozen["condition_id"])
    conditions = [condition_by_id(c) for c in record["condition_order"] if c in present]
    nominal = nominal_start_rows(conditions, teacher_factory, variant, training_seed, episodes=nominal_episodes)
    table = pd.concat([recovery, nominal], ignore_index=True)
    path = write_table(table, directory / TEACHER_EVAL_FILE, "eval_outcomes")
    return summarize_teacher_eval(table, n_resamples=n_resamples, seed=EVALUATION_SEED), path


def summarize_teacher_eval(table: pd.DataFrame, n_resamples: int = 10_000, seed: int = 0) -> str:
    """Printable summary of a teacher_eval table (recovery totals, per bin, bootstrap CI, recovery time)."""
    rec = table[table["track"] == "recovery"]
    nom = table[table["track"] == "nominal_start"]
    boot = state_bootstrap_ci(rec, cluster="start_id", outcome="success",
                              resampling=Resampling(n_resamples=n_resamples, rng=seed))
    per_bin = rec.groupby("bin")["success"].agg(["sum", "size"])
    bins = ", ".join(f"{b} {int(r['sum'])}/{int(r['size'])}" for b, r in per_bin.iterrows())
    success_time = rec.loc[rec["success"], "recovery_time_s"]
    return (f"recovery {int(rec['success'].sum())}/{len(rec)} ({100 * rec['success'].mean():.2f} %), state bootstrap "
            f"95 % CI {100 * boot.lower:.2f}–{100 * boot.upper:.2f} % ({n_resamples} resamples); {bins}; "
            f"warm-up successes {int(rec['warmup_success'].sum())}; mean recovery time {success_time.mean():.3f} s "
            f"over {len(success_time)} successes; nominal starts {int(nom['success'].sum())}/{len(nom)}")
