"""Schema definitions of the tables that cross a file (docs/method.md §3); validated by :mod:`kintsugi_stats.tables`.

One :class:`TableSpec` per table: typed columns (:class:`ColumnSpec`: kind, nullability, range, allowed
values), row checks over several columns (:class:`RowCheck`) and unique keys.  :data:`SPECS` maps each table
name to its spec; ``docs/make_method_tables.py`` writes the §3 reference from it.

Allowed values that the simulator package defines (recovery variants, start kinds, campaign stages, leakage key
kinds) are written out here, since the statistics package never imports the simulator;
``tests/test_table_specs.py`` checks that they equal the constants of the code that writes the tables.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_stats.frozen_set import BELOW_BIN, BINS, difficulty_bin

#: The tables with a hand-made valid instance in tests/test_tables.py (every spec is in :data:`SPECS`).
TABLE_NAMES = (
    "episodes", "traces", "snapshots", "branch_outcomes", "curves", "demo_manifest", "eval_outcomes",
    "branch_campaigns",
)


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


ID = ColumnSpec("str")
COUNT = ColumnSpec("int", ge=0)
PROBABILITY = ColumnSpec("float", ge=0.0, le=1.0)
_TOL = 1e-9

#: Recovery-data variants (``kintsugi_sim.recovery.select.VARIANTS``).
RECOVERY_VARIANTS = ("V1", "V2", "V3", "V4")
#: ``start_kind`` of each variant's recovery starts (V4 mixes targeted and island starts).
START_KINDS = {"V1": ("random_perturbation",), "V2": ("uniform",), "V3": ("targeted",), "V4": ("targeted", "island")}
#: Window source tags (``kintsugi_stats.selection.SOURCE_TAGS``).
SOURCE_TAGS = ("frontier", "fallback_boundary", "episode_end")
#: ``difficulty_bin`` of a recovery start whose checkpoint the campaign did not measure.
UNMEASURED_BIN = "unmeasured"
DIFFICULTY_BINS = tuple(name for name, _, _ in BINS)
#: Stages of the downstream campaign, in order (``kintsugi_stats.downstream.plan.STAGES`` is this tuple).
CAMPAIGN_STAGES = ("nominal", "record", "match", "train", "eval")
#: Leakage-audit key kinds (``kintsugi_sim.audit.leakage.KEY_KINDS``).
LEAKAGE_KEY_KINDS = ("episode_id", "seed", "state_id", "snapshot_hash")
PROTOCOL_G_PROFILES = ("high_friction", "heavy_object")


def _le(a: str, b: str) -> RowCheck:
    return RowCheck(f"{a} <= {b}", (a, b), lambda df: df[a].isna() | df[b].isna() | (df[a] <= df[b] + _TOL))


def _ratio(p: str, successes: str, trials: str) -> RowCheck:
    return RowCheck(f"{p} == {successes} / {trials}", (p, successes, trials),
                    lambda df: (df[p] - df[successes] / df[trials]).abs() <= _TOL)


def _bin_matches(p: str, bin_column: str, unmeasured: str | None = None) -> RowCheck:
    """``bin_column`` is the difficulty bin of ``p`` (:func:`kintsugi_stats.frozen_set.difficulty_bin`)."""

    def test(df: pd.DataFrame) -> pd.Series:
        values = pd.to_numeric(df[p], errors="coerce").to_numpy(dtype=float)
        finite = np.isfinite(values) & (values >= 0) & (values <= 1)
        expected = np.full(len(df), unmeasured, dtype=object)
        expected[finite] = difficulty_bin(values[finite])
        return pd.Series(expected == df[bin_column].to_numpy(dtype=object), index=df.index)

    what = f"{bin_column} is the difficulty bin of {p}" + (f" ({unmeasured!r} where {p} is null)" if unmeasured else "")
    return RowCheck(what, (p, bin_column), test)


BRANCH_OUTCOME_KEY = ("campaign_id", "expert_id", "state_id", "trial_index")
CURVE_KEY = ("campaign_id", "expert_id", "source_episode_id", "checkpoint_index")
EVAL_KEY = ("protocol", "track", "variant", "matching", "training_seed", "start_id", "attempt_index")
ACQUISITION_KEY = ("start_id", "attempt")
LEAKAGE_KEY = ("manifest", "eval_set", "key_kind")
AGREEMENT_KEY = ("expert_a", "expert_b", "metric")

# ------------------------------------------------------------------------ shared column groups

#: Calibration counts and bins of every frozen-set candidate (``kintsugi_stats.frozen_set.select_frozen_set``'s
#: pool).
_FROZEN_POOL_COLUMNS = {
    "state_id": ID, "condition_id": ID, "successes": COUNT, "trials": ColumnSpec("int", ge=1), "p_hat": PROBABILITY,
    "bin": ColumnSpec("str", isin=(*DIFFICULTY_BINS, BELOW_BIN)), "order_key": ID, "cell_rank": COUNT,
    "selected": ColumnSpec("bool"),
}
_FROZEN_POOL_CHECKS = (
    _le("successes", "trials"), _ratio("p_hat", "successes", "trials"), _bin_matches("p_hat", "bin"),
    RowCheck("selected rows are not in the 'below' bin", ("selected", "bin"),
             lambda df: ~(df["selected"].astype(bool) & (df["bin"] == BELOW_BIN))),
)
#: The selection order of a frozen set: bin, hash order within a cell, round-robin round, position in the bin.
_SELECTION_COLUMNS = {
    "p_hat": PROBABILITY, "bin": ColumnSpec("str", isin=DIFFICULTY_BINS), "order_key": ID, "cell_rank": COUNT,
    "round": COUNT, "selection_index": COUNT,
}
#: One Protocol G candidate (``kintsugi_sim.protocol_g.pool``: the campaign's state columns, ``eligible`` and the
#: pool columns), without its snapshot bytes.
_G_POOL_COLUMNS = {
    "state_id": ID, "source_episode_id": ID, "source_policy": ID, "reset_id": COUNT, "slot": COUNT,
    "checkpoint_index": COUNT, "checkpoint_step": COUNT, "condition_id": ID, "eligible": ColumnSpec("bool"),
    "candidate_kind": ColumnSpec("str", isin=("teacher", "perturbed")), "parent_state_id": ID,
    "perturbation_index": ColumnSpec("int", ge=-1), "dx_m": ColumnSpec("float"), "dy_m": ColumnSpec("float"),
    "dyaw_rad": ColumnSpec("float"), "perturbation_draws": COUNT, "episode_step": COUNT,
    "static_friction": ColumnSpec("float", ge=0), "dynamic_friction": ColumnSpec("float", ge=0),
    "mass_multiplier": ColumnSpec("float", ge=0), "clutter_seed": COUNT,
    "profile": ColumnSpec("str", isin=PROTOCOL_G_PROFILES), "distractor_family": ID,
}


def _g_kind(df: pd.DataFrame) -> pd.Series:
    teacher = df["candidate_kind"] == "teacher"
    return ((teacher & (df["parent_state_id"] == "") & (df["perturbation_index"] == -1))
            | (~teacher & (df["parent_state_id"] != "") & (df["perturbation_index"] >= 0)))


_G_POOL_CHECKS = (
    RowCheck("teacher rows have no parent (parent_state_id '' and perturbation_index -1), perturbed rows have one",
             ("candidate_kind", "parent_state_id", "perturbation_index"), _g_kind),
    RowCheck("checkpoint_step == episode_step", ("checkpoint_step", "episode_step"),
             lambda df: df["checkpoint_step"] == df["episode_step"]),
)


def _start_kind_matches_variant(df: pd.DataFrame) -> pd.Series:
    return pd.Series([kind in START_KINDS.get(variant, ()) for variant, kind in zip(df["variant"], df["start_kind"])],
                     index=df.index, dtype=bool)


def _perturbation_seed_on_v1(df: pd.DataFrame) -> pd.Series:
    v1 = df["variant"] == "V1"
    return (v1 & (df["perturbation_seed"] >= 0)) | (~v1 & (df["perturbation_seed"] == -1))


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
            _ratio("p_hat", "successes", "trials"),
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
    "recovery_starts": TableSpec(
        "recovery_starts",
        {
            "variant": ColumnSpec("str", isin=RECOVERY_VARIANTS), "start_id": ID, "source_episode_id": ID,
            "state_id": ID, "checkpoint_index": COUNT, "start_step": COUNT, "depth": PROBABILITY,
            "target_depth": ColumnSpec("float", nullable=True, ge=0, le=1),
            "start_kind": ColumnSpec("str", isin=tuple(dict.fromkeys(k for ks in START_KINDS.values() for k in ks))),
            "t_dev": COUNT, "t_f": COUNT, "source_tag": ColumnSpec("str", isin=SOURCE_TAGS),
            "difficulty": ColumnSpec("float", nullable=True, ge=0, le=1),
            "difficulty_bin": ColumnSpec("str", isin=(*DIFFICULTY_BINS, BELOW_BIN, UNMEASURED_BIN)),
            "perturbation_seed": ColumnSpec("int", ge=-1), "condition_id": ID,
            "tau": ColumnSpec("float", ge=0, le=1),
        },
        unique=(("start_id",),),
        row_checks=(
            _le("t_dev", "start_step"), _le("start_step", "t_f"),
            RowCheck("state_id is not empty", ("state_id",), lambda df: df["state_id"] != ""),
            RowCheck("start_kind belongs to the variant (V1 random_perturbation, V2 uniform, V3 targeted, "
                     "V4 targeted / island)", ("variant", "start_kind"), _start_kind_matches_variant),
            RowCheck("target_depth is null exactly on island rows", ("target_depth", "start_kind"),
                     lambda df: df["target_depth"].isna() == (df["start_kind"] == "island")),
            RowCheck("perturbation_seed >= 0 on V1 rows, -1 on the others", ("variant", "perturbation_seed"),
                     _perturbation_seed_on_v1),
            _bin_matches("difficulty", "difficulty_bin", unmeasured=UNMEASURED_BIN),
        ),
        description="one row per recovery start of variants V1–V4 (kintsugi recovery select; "
                    "data/recovery/recovery_starts.parquet): its checkpoint, window [t_dev, t_f] and depth in it "
                    "(control steps), difficulty = the campaign's p̂ at the checkpoint and its bin",
        key=("start_id",),
    ),
    "recovery_start_episodes": TableSpec(
        "recovery_start_episodes",
        {
            "source_episode_id": ID, "length_steps": ColumnSpec("int", ge=1), "n_checkpoints": COUNT,
            "measured_checkpoints": COUNT, "t_dev": ColumnSpec("float", nullable=True, ge=0), "detector": ID,
            "frontier_status": ID, "t_f": ColumnSpec("float", nullable=True, ge=0),
            "source_tag": ColumnSpec("str", isin=(*SOURCE_TAGS, "")), "selected": ColumnSpec("bool"),
            "skip_reason": ID,
        },
        unique=(("source_episode_id",),),
        row_checks=(
            _le("t_dev", "t_f"), _le("t_f", "length_steps"),
            RowCheck("selected == (skip_reason == '')", ("selected", "skip_reason"),
                     lambda df: df["selected"].astype(bool) == (df["skip_reason"] == "")),
            RowCheck("selected rows have a source_tag", ("selected", "source_tag"),
                     lambda df: ~df["selected"].astype(bool) | (df["source_tag"] != "")),
        ),
        description="one row per failed source episode of a recovery selection: its window, whether it yielded "
                    "starts and, when not, why (data/recovery/recovery_starts_episodes.parquet)",
        key=("source_episode_id",),
    ),
    "acquisition": TableSpec(
        "acquisition",
        {
            "variant": ColumnSpec("str", isin=RECOVERY_VARIANTS), "start_id": ID, "source_episode_id": ID,
            "parent_state_id": ID, "state_id": ID, "start_step": COUNT, "attempt": COUNT,
            "seed": ColumnSpec("int", ge=-1), "success": ColumnSpec("bool"), "termination": ID,
            "policy_steps": COUNT, "sim_steps": COUNT, "n_frames": COUNT, "hold_frames": COUNT,
            "wall_time_s": ColumnSpec("float", ge=0), "kept": ColumnSpec("bool"),
        },
        unique=(ACQUISITION_KEY,),
        row_checks=(
            _le("policy_steps", "sim_steps"), _le("n_frames", "sim_steps"), _le("hold_frames", "n_frames"),
            RowCheck("success == (termination == 'success')", ("success", "termination"),
                     lambda df: df["success"].astype(bool) == (df["termination"] == "success")),
            RowCheck("kept only on a successful attempt", ("kept", "success"),
                     lambda df: ~df["kept"].astype(bool) | df["success"].astype(bool)),
            RowCheck("at most one kept attempt per start_id", ("start_id", "kept"),
                     lambda df: df.groupby("start_id", sort=False)["kept"].transform("sum") <= 1),
            RowCheck("seed >= 0 except on a no_valid_perturbation row (-1)", ("seed", "termination"),
                     lambda df: (df["seed"] >= 0) | (df["termination"] == "no_valid_perturbation")),
        ),
        description="one row per recording attempt of a recovery start (kintsugi_sim.recovery.record; "
                    "data/downstream/recovery/<V>_acquisition.parquet): steps in control steps, wall time in s, "
                    "kept = exported as a demonstration; seed is -1 when a V1 start found no valid perturbation",
        key=ACQUISITION_KEY,
    ),
    "protocol_a_frozen": TableSpec(
        "protocol_a_frozen",
        {
            "state_id": ID, "source_episode_id": ID, "source_policy": ID, "checkpoint_index": COUNT,
            "checkpoint_step": COUNT, "t_dev": COUNT, "t_f": COUNT, "depth": PROBABILITY,
            "source_tag": ColumnSpec("str", isin=SOURCE_TAGS), "successes": COUNT, "trials": ColumnSpec("int", ge=1),
            **_SELECTION_COLUMNS,
        },
        unique=(("state_id",), ("bin", "selection_index")),
        row_checks=(
            _le("t_dev", "checkpoint_step"), _le("checkpoint_step", "t_f"), _le("successes", "trials"),
            _ratio("p_hat", "successes", "trials"), _bin_matches("p_hat", "bin"),
        ),
        description="the frozen Protocol A states (kintsugi recovery protocol-a; data/recovery/protocol_a_frozen"
                    ".parquet and the validation set protocol_a_validation.parquet, written once with a SHA-256 "
                    "record): held-out checkpoints inside their episode's window, calibration counts, bin and "
                    "selection order",
        key=("state_id",),
    ),
    "frozen_pool": TableSpec(
        "frozen_pool",
        dict(_FROZEN_POOL_COLUMNS),
        unique=(("state_id",), ("condition_id", "bin", "cell_rank")),
        row_checks=_FROZEN_POOL_CHECKS,
        description="every candidate of a frozen-set selection with its calibration counts, bin ('below' is never "
                    "selected), SHA-256 order key, rank in its (condition, bin) cell and whether it was selected "
                    "(kintsugi_stats.frozen_set.select_frozen_set; data/recovery/protocol_a_*_pool.parquet)",
        key=("state_id",),
    ),
    "protocol_g_conditions": TableSpec(
        "protocol_g_conditions",
        {
            "condition_id": ID, "round_robin_order": COUNT, "clutter_seed": COUNT,
            "profile": ColumnSpec("str", isin=PROTOCOL_G_PROFILES),
            "static_friction_low": ColumnSpec("float", ge=0), "static_friction_high": ColumnSpec("float", ge=0),
            "dynamic_friction_low": ColumnSpec("float", ge=0), "dynamic_friction_high": ColumnSpec("float", ge=0),
            "mass_scale_low": ColumnSpec("float", ge=0), "mass_scale_high": ColumnSpec("float", ge=0),
            "target_family": ID, "distractor_family": ID, "target_scale": ColumnSpec("float", ge=0),
            "num_distractors": COUNT, "distractors": ID,
        },
        unique=(("condition_id",), ("round_robin_order",)),
        row_checks=(
            _le("static_friction_low", "static_friction_high"), _le("dynamic_friction_low", "dynamic_friction_high"),
            _le("mass_scale_low", "mass_scale_high"),
        ),
        description="one row per Protocol G condition (data/protocol_g/conditions.parquet): clutter seed, physics "
                    "profile ranges, object families, target scale, distractor layout (JSON list of x, y, yaw)",
        key=("condition_id",),
    ),
    "protocol_g_pool": TableSpec(
        "protocol_g_pool",
        dict(_G_POOL_COLUMNS),
        unique=(("state_id",),),
        row_checks=_G_POOL_CHECKS,
        description="one row per Protocol G candidate state, without its bytes (kintsugi_sim.protocol_g.pool; "
                    "data/protocol_g/pool.parquet): teacher states and their cube perturbations (dx_m, dy_m in m, "
                    "dyaw_rad in rad), drawn physics",
        key=("state_id",),
    ),
    "protocol_g_pool_bins": TableSpec(
        "protocol_g_pool_bins",
        {**_G_POOL_COLUMNS, **_FROZEN_POOL_COLUMNS},
        unique=(("state_id",), ("condition_id", "bin", "cell_rank")),
        row_checks=(*_G_POOL_CHECKS, *_FROZEN_POOL_CHECKS),
        description="the Protocol G pool with every candidate's calibration counts, bin and selected flag "
                    "(kintsugi protocol-g freeze; data/protocol_g/pool_bins.parquet)",
        key=("state_id",),
    ),
    "protocol_g_pool_snapshots": TableSpec(
        "protocol_g_pool_snapshots",
        {"state_id": ID, "snapshot_bytes": ColumnSpec("bytes")},
        unique=(("state_id",),),
        description="the snapshot bytes of every Protocol G candidate (data/protocol_g/pool_snapshots.parquet)",
        key=("state_id",),
    ),
    "protocol_g_frozen": TableSpec(
        "protocol_g_frozen",
        {
            "state_id": ID, "calibration_successes": COUNT, "calibration_trials": ColumnSpec("int", ge=1),
            **_SELECTION_COLUMNS, **{c: s for c, s in _G_POOL_COLUMNS.items() if c != "state_id"},
            "snapshot_bytes": ColumnSpec("bytes"),
        },
        unique=(("state_id",), ("bin", "selection_index")),
        row_checks=(
            _le("calibration_successes", "calibration_trials"),
            _ratio("p_hat", "calibration_successes", "calibration_trials"), _bin_matches("p_hat", "bin"),
            *_G_POOL_CHECKS,
        ),
        description="the frozen Protocol G states with snapshot bytes (kintsugi protocol-g freeze; "
                    "data/protocol_g/frozen_set.parquet, written once with a SHA-256 record): calibration counts, "
                    "bin, selection order and the candidate's pool columns",
        key=("state_id",),
    ),
    "unit_log": TableSpec(
        "unit_log",
        {
            "unit_id": ID, "stage": ColumnSpec("str", isin=CAMPAIGN_STAGES),
            "status": ColumnSpec("str", isin=("done", "skipped")), "wall_time_s": ColumnSpec("float", ge=0),
            "finished_utc": ID, "host": ID, "executor": ID, "config": ID, "detail": ID,
        },
        row_checks=(
            RowCheck("skipped rows have wall_time_s == 0", ("status", "wall_time_s"),
                     lambda df: (df["status"] != "skipped") | (df["wall_time_s"] == 0)),
        ),
        description="the downstream campaign's append-only unit log (kintsugi downstream run; "
                    "data/downstream/units.parquet): one row per finished unit run, so a unit may appear more than "
                    "once (the last done row counts); wall time in s, finished_utc an ISO-8601 time, config the "
                    "campaign digest, detail a JSON object",
    ),
    "leakage_audit": TableSpec(
        "leakage_audit",
        {
            "manifest": ID, "manifest_kind": ColumnSpec("str", isin=("demo_manifest", "episodes", "snapshots")),
            "eval_set": ID, "eval_kind": ColumnSpec("str", isin=("nominal", "snapshots", "frozen_set")),
            "key_kind": ColumnSpec("str", isin=LEAKAGE_KEY_KINDS), "train_keys": COUNT, "eval_keys": COUNT,
            "overlapping_keys": COUNT,
        },
        unique=(LEAKAGE_KEY,),
        row_checks=(_le("overlapping_keys", "train_keys"), _le("overlapping_keys", "eval_keys")),
        description="the leakage audit's summary (kintsugi audit leakage --out; data/downstream/leakage_audit"
                    ".parquet): distinct keys of each kind in a training input and an evaluation set, and how many "
                    "they share",
        key=LEAKAGE_KEY,
    ),
    "teacher_agreement": TableSpec(
        "teacher_agreement",
        {
            "expert_a": ID, "expert_b": ID, "n_states": ColumnSpec("int", ge=2),
            "metric": ColumnSpec("str", isin=("spearman", "agreement", "kappa", "mad")),
            "estimate": ColumnSpec("float", nullable=True, ge=-1, le=1),
            "lower": ColumnSpec("float", nullable=True, ge=-1, le=1),
            "upper": ColumnSpec("float", nullable=True, ge=-1, le=1), "note": ID,
            "seed": ColumnSpec("int", nullable=True, ge=0),
        },
        unique=(AGREEMENT_KEY,),
        row_checks=(
            _le("lower", "upper"),
            RowCheck("expert_a < expert_b (pairs in sorted order)", ("expert_a", "expert_b"),
                     lambda df: df["expert_a"].astype(str) < df["expert_b"].astype(str)),
        ),
        description="pairwise agreement of experts' per-state recovery estimates with percentile bootstrap bounds "
                    "(kintsugi_stats.agreement.pairwise_teacher_agreement; data/teacher_agreement.parquet); "
                    "estimate is null where the metric is undefined (named in note), seed the bootstrap root entropy",
        key=AGREEMENT_KEY,
    ),
}
