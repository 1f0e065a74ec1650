"""Every table that crosses a file has a spec: the shipped files validate, and bad frames are refused.

* the inventory: every parquet table under ``data/`` (trial stores, ``data/downstream/work/``, ``data/vla/`` and
  LeRobot dataset folders left out) belongs to exactly one spec;
* the shipped files of each spec validate with :func:`read_table`, and the files of the specs that describe one
  writer's output hold exactly the spec's columns, in the spec's order;
* for each spec added with these files, a hand-made valid frame passes, and a wrong kind, an out-of-range value, a
  duplicate key and a missing column each raise a :class:`TableValidationError` naming the column and the value;
  the row checks refuse the rows they describe;
* allowed values copied from the simulator package equal the constants of the code that writes the tables.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from kintsugi_stats import table_specs
from kintsugi_stats.tables import SPECS, TableValidationError, read_table, required_columns, validate_table

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"

#: Shipped files of each table (glob patterns relative to the repository root; ``data/downstream/**`` covers the
#: shipped campaign and the design's stage campaigns under recipe/ and sequential/).
SHIPPED = {
    "recovery_starts": ("data/recovery/recovery_starts.parquet", "data/recovery/pilot_*_starts.parquet"),
    "recovery_start_episodes": ("data/recovery/recovery_starts_episodes.parquet",),
    "acquisition": ("data/downstream/**/recovery/*_acquisition.parquet", "data/recovery/*_acquisition.parquet"),
    "protocol_a_frozen": ("data/recovery/protocol_a_frozen.parquet", "data/recovery/protocol_a_validation.parquet"),
    "frozen_pool": ("data/recovery/protocol_a_*_pool.parquet",),
    "protocol_g_conditions": ("data/protocol_g/conditions.parquet", "data/protocol_g/*/conditions.parquet"),
    "protocol_g_pool": ("data/protocol_g/pool.parquet", "data/protocol_g/*/pool.parquet"),
    "protocol_g_pool_bins": ("data/protocol_g/pool_bins.parquet", "data/protocol_g/*/pool_bins.parquet"),
    "protocol_g_pool_snapshots": ("data/protocol_g/pool_snapshots.parquet", "data/protocol_g/*/pool_snapshots.parquet"),
    "protocol_g_frozen": ("data/protocol_g/frozen_set.parquet", "data/protocol_g/*/frozen_set.parquet"),
    "unit_log": ("data/downstream/**/units.parquet",),
    "leakage_audit": ("data/downstream/leakage_audit.parquet",),
    "teacher_agreement": ("data/teacher_agreement.parquet",),
    # tables whose specs came first (their writers already go through write_table)
    "episodes": ("data/source_episodes.parquet", "data/source_corpus/source_episodes.parquet",
                 "data/nominal_episodes.parquet", "data/teacher_nominal_episodes.parquet",
                 "data/downstream/**/training_sources.parquet", "data/protocol_g/pool_episodes.parquet",
                 "data/protocol_g/*/pool_episodes.parquet"),
    "traces": ("data/source_traces.parquet", "data/source_corpus/source_traces.parquet"),
    "snapshots": ("data/snapshots.parquet", "data/source_corpus/snapshots.parquet",
                  "data/recovery/protocol_a_*_snapshots.parquet"),
    "branch_outcomes": ("data/branch_outcomes*.parquet", "data/teacher_audit.parquet",
                        "data/protocol_g/calibration_outcomes.parquet",
                        "data/protocol_g/*/calibration_outcomes.parquet"),
    "branch_campaigns": ("data/branch_campaigns*.parquet",),
    "eval_outcomes": ("data/downstream/**/eval/*.parquet", "data/downstream/superseded_g_v1/*.parquet",
                      "data/protocol_g/teacher_eval.parquet", "data/protocol_g/*/teacher_eval.parquet"),
    "demo_manifest": ("data/downstream/**/recovery/*_demo_manifest.parquet",),
    "training_manifest": ("data/downstream/**/training_manifest.parquet",),
    "coverage": ("data/coverage.parquet",),
}
NEW_SPECS = ("recovery_starts", "recovery_start_episodes", "acquisition", "protocol_a_frozen", "frozen_pool",
             "protocol_g_conditions", "protocol_g_pool", "protocol_g_pool_bins", "protocol_g_pool_snapshots",
             "protocol_g_frozen", "unit_log", "leakage_audit", "teacher_agreement")


def _files(name: str) -> list[Path]:
    """Shipped files of one table; the downstream campaigns' scratch datasets (downstream/work) are not shipped."""
    work = DATA / "downstream" / "work"
    return sorted({p for pattern in SHIPPED[name] for p in REPO.glob(pattern) if work not in p.parents})


def _in_lerobot_dataset(path: Path) -> bool:
    return any((parent / "meta" / "info.json").is_file() for parent in path.parents if DATA in parent.parents)


def _inventory() -> list[Path]:
    """Every parquet table the product reads from or writes to ``data/`` (module docstring)."""
    skipped = (DATA / "downstream" / "work", DATA / "vla")
    return sorted(
        p for p in DATA.rglob("*.parquet")
        if not any(part.endswith(".store") for part in p.relative_to(DATA).parts)
        and not any(s == p or s in p.parents for s in skipped) and not _in_lerobot_dataset(p)
    )


def _shipped(names) -> list:
    return [pytest.param(name, path, id=f"{name}:{path.relative_to(REPO)}") for name in names for path in _files(name)]


# --------------------------------------------------------------------------------------- inventory

def test_every_shipped_table_has_exactly_one_spec():
    owners: dict[Path, list[str]] = {}
    for name in SHIPPED:
        assert name in SPECS, name
        for path in _files(name):
            owners.setdefault(path, []).append(name)
    inventory = _inventory()
    assert len(inventory) > 100
    unowned = [str(p.relative_to(REPO)) for p in inventory if p not in owners]
    twice = {str(p.relative_to(REPO)): names for p, names in owners.items() if len(names) > 1}
    assert not unowned, f"tables under data/ without a spec: {unowned}"
    assert not twice, twice
    assert set(NEW_SPECS) <= set(SPECS) and all(_files(name) for name in NEW_SPECS)


@pytest.mark.parametrize(("name", "path"), _shipped(NEW_SPECS))
def test_shipped_files_of_the_new_specs_validate_with_exactly_the_spec_columns(name, path):
    table = read_table(path, name)
    assert len(table) > 0
    assert pq.read_schema(path).names == list(SPECS[name].columns), "the writer and the spec disagree on the columns"


@pytest.mark.slow
@pytest.mark.parametrize(("name", "path"), _shipped([n for n in SHIPPED if n not in NEW_SPECS]))
def test_shipped_files_of_the_earlier_specs_validate(name, path):
    assert len(read_table(path, name)) > 0


def test_allowed_values_match_the_writing_code():
    from kintsugi_stats.downstream.plan import STAGES
    from kintsugi_stats.frozen_set import BELOW_BIN, BINS
    from kintsugi_stats.selection import SOURCE_TAGS

    assert table_specs.SOURCE_TAGS == SOURCE_TAGS
    assert table_specs.CAMPAIGN_STAGES == STAGES
    assert SPECS["frozen_pool"].columns["bin"].isin == (*(b for b, _, _ in BINS), BELOW_BIN)
    select = pytest.importorskip("kintsugi_sim.recovery.select")
    leakage = pytest.importorskip("kintsugi_sim.audit.leakage")
    assert table_specs.RECOVERY_VARIANTS == select.VARIANTS
    assert table_specs.UNMEASURED_BIN == select.UNMEASURED_BIN
    for variant, kind in select._KIND.items():
        assert table_specs.START_KINDS[variant] == (kind,)
    assert table_specs.LEAKAGE_KEY_KINDS == leakage.KEY_KINDS


@pytest.mark.parametrize(("module", "constant", "name"), [
    ("kintsugi_sim.recovery.select", "STARTS_COLUMNS", "recovery_starts"),
    ("kintsugi_sim.recovery.select", "EPISODE_COLUMNS", "recovery_start_episodes"),
    ("kintsugi_sim.recovery.record", "ACQUISITION_COLUMNS", "acquisition"),
    ("kintsugi_sim.recovery.protocol_a", "FROZEN_COLUMNS", "protocol_a_frozen"),
    ("kintsugi_sim.downstream.campaign", "LOG_COLUMNS", "unit_log"),
])
def test_column_lists_of_the_writers_are_the_spec(module, constant, name):
    try:
        columns = getattr(importlib.import_module(module), constant)
    except ImportError as err:
        pytest.skip(f"{module} needs the simulator extras ({err})")
    except AttributeError:
        pytest.skip(f"{module}.{constant} is gone (the writer reads the spec's columns)")
    assert tuple(columns) == required_columns(name)


# ------------------------------------------------------------------------------- hand-made frames

H = [f"{c}" * 64 for c in "abcdef"]  # state IDs: 64-digit hex strings


def _recovery_starts() -> pd.DataFrame:
    return pd.DataFrame({
        "variant": ["V1", "V3", "V4"], "start_id": ["V1-e0-k00", "V3-e0-k00", "V4-e0-k03"],
        "source_episode_id": ["e0"] * 3, "state_id": H[:3], "checkpoint_index": [6, 10, 20],
        "start_step": [60, 100, 200], "depth": [0.0, 40 / 190, 140 / 190], "target_depth": [0.02, 0.15, np.nan],
        "start_kind": ["random_perturbation", "targeted", "island"], "t_dev": [60] * 3, "t_f": [250] * 3,
        "source_tag": ["episode_end"] * 3, "difficulty": [0.4, 0.9, np.nan],
        "difficulty_bin": ["hard", "easy", "unmeasured"], "perturbation_seed": [123456789, -1, -1],
        "condition_id": ["nominal"] * 3, "tau": [0.2] * 3,
    })


def _recovery_start_episodes() -> pd.DataFrame:
    return pd.DataFrame({
        "source_episode_id": ["e0", "e1"], "length_steps": [250, 250], "n_checkpoints": [25, 25],
        "measured_checkpoints": [25, 25], "t_dev": [60.0, 250.0], "detector": ["plateau", "plateau"],
        "frontier_status": ["localized", "none"], "t_f": [250.0, np.nan], "source_tag": ["episode_end", ""],
        "selected": [True, False], "skip_reason": ["", "t_dev at the episode end"],
    })


def _acquisition() -> pd.DataFrame:
    return pd.DataFrame({
        "variant": ["V3"] * 3, "start_id": ["s0", "s0", "s1"], "source_episode_id": ["e0"] * 3,
        "parent_state_id": [H[0], H[0], H[1]], "state_id": [H[0], H[0], H[1]], "start_step": [100, 100, 120],
        "attempt": [0, 1, 0], "seed": [11, 12, 13], "success": [False, True, True],
        "termination": ["timeout", "success", "success"], "policy_steps": [150, 80, 60], "sim_steps": [150, 100, 80],
        "n_frames": [150, 100, 80], "hold_frames": [0, 20, 20], "wall_time_s": [1.2, 0.9, 0.7],
        "kept": [False, True, True],
    })


def _protocol_a_frozen() -> pd.DataFrame:
    return pd.DataFrame({
        "state_id": H[:2], "source_episode_id": ["e0", "e1"], "source_policy": ["pi0", "pi1"],
        "checkpoint_index": [8, 10], "checkpoint_step": [80, 100], "t_dev": [60, 50], "t_f": [250, 120],
        "depth": [20 / 190, 50 / 70], "source_tag": ["episode_end", "frontier"], "successes": [3, 28],
        "trials": [5, 30], "p_hat": [0.6, 28 / 30], "bin": ["medium", "easy"], "order_key": ["1f" * 32, "2e" * 32],
        "cell_rank": [0, 0], "round": [0, 0], "selection_index": [0, 0],
    })


def _frozen_pool() -> pd.DataFrame:
    return pd.DataFrame({
        "state_id": H[:3], "condition_id": ["c0", "c0", "c1"], "successes": [3, 0, 5], "trials": [5, 5, 5],
        "p_hat": [0.6, 0.0, 1.0], "bin": ["medium", "below", "easy"], "order_key": ["aa", "bb", "cc"],
        "cell_rank": [0, 0, 0], "selected": [True, False, True],
    })


def _protocol_g_conditions() -> pd.DataFrame:
    return pd.DataFrame({
        "condition_id": ["G-1-high_friction", "G-1-heavy_object"], "round_robin_order": [0, 1],
        "clutter_seed": [20261706, 20261706], "profile": ["high_friction", "heavy_object"],
        "static_friction_low": [1.25, 0.7], "static_friction_high": [1.35, 0.9],
        "dynamic_friction_low": [1.05, 0.55], "dynamic_friction_high": [1.15, 0.75],
        "mass_scale_low": [1.0, 1.55], "mass_scale_high": [1.2, 1.7], "target_family": ["cube", "cube"],
        "distractor_family": ["cube", "cylinder"], "target_scale": [1.23, 1.23], "num_distractors": [4, 4],
        "distractors": ["[[0.33, 0.27, -0.45]]", "[[0.44, 0.23, -0.24]]"],
    })


def _protocol_g_pool() -> pd.DataFrame:
    return pd.DataFrame({
        "state_id": H[:2], "source_episode_id": ["gpool-c-s00-e00"] * 2, "source_policy": ["ppo"] * 2,
        "reset_id": [0, 0], "slot": [0, 0], "checkpoint_index": [1, 1], "checkpoint_step": [20, 20],
        "condition_id": ["G-1-high_friction"] * 2, "eligible": [True, True], "candidate_kind": ["teacher", "perturbed"],
        "parent_state_id": ["", H[0]], "perturbation_index": [-1, 0], "dx_m": [0.0, 0.03], "dy_m": [0.0, -0.01],
        "dyaw_rad": [0.0, 0.4], "perturbation_draws": [0, 2], "episode_step": [20, 20],
        "static_friction": [1.3, 1.3], "dynamic_friction": [1.1, 1.1], "mass_multiplier": [1.1, 1.1],
        "clutter_seed": [20261706] * 2, "profile": ["high_friction"] * 2, "distractor_family": ["cube"] * 2,
    })


def _protocol_g_pool_bins() -> pd.DataFrame:
    return _protocol_g_pool().assign(successes=[3, 15], trials=[15, 15], p_hat=[0.2, 1.0], bin=["hard", "easy"],
                                     order_key=["aa", "bb"], cell_rank=[0, 0], selected=[True, False])


def _protocol_g_pool_snapshots() -> pd.DataFrame:
    return pd.DataFrame({"state_id": H[:2], "snapshot_bytes": [b"PK\x03\x04a", b"PK\x03\x04b"]})


def _protocol_g_frozen() -> pd.DataFrame:
    pool = _protocol_g_pool()
    frozen = pd.DataFrame({"state_id": H[:2], "calibration_successes": [3, 14], "calibration_trials": [15, 15],
                           "p_hat": [0.2, 14 / 15], "bin": ["hard", "easy"], "order_key": ["aa", "bb"],
                           "cell_rank": [0, 0], "round": [0, 0], "selection_index": [0, 0]})
    return frozen.merge(pool, on="state_id").assign(snapshot_bytes=[b"a", b"b"])


def _unit_log() -> pd.DataFrame:
    return pd.DataFrame({
        "unit_id": ["record/V2", "train/V2_difficulty_b1_s42"], "stage": ["record", "train"],
        "status": ["done", "skipped"], "wall_time_s": [1120.5, 0.0],
        "finished_utc": ["2026-12-17T19:19:08+00:00", "2026-12-17T19:20:00+00:00"], "host": ["vm", "vm"],
        "executor": ["LocalPoolExecutor(num_workers=2)"] * 2, "config": ["444ec680e42f2ccb"] * 2,
        "detail": ['{"attempts": 478}', "{}"],
    })


def _leakage_audit() -> pd.DataFrame:
    return pd.DataFrame({
        "manifest": ["data/recovery/recovery_starts.parquet"] * 2, "manifest_kind": ["snapshots"] * 2,
        "eval_set": ["data/protocol_g/frozen_set.parquet"] * 2, "eval_kind": ["frozen_set"] * 2,
        "key_kind": ["episode_id", "state_id"], "train_keys": [127, 749], "eval_keys": [71, 90],
        "overlapping_keys": [0, 0],
    })


def _teacher_agreement() -> pd.DataFrame:
    return pd.DataFrame({
        "expert_a": ["scripted", "scripted"], "expert_b": ["teacher_s42", "teacher_s42"], "n_states": [256, 256],
        "metric": ["spearman", "kappa"], "estimate": [0.61, np.nan], "lower": [0.52, np.nan],
        "upper": [0.69, np.nan], "note": ["", "undefined: both experts put every state on one side of tau = 0.2"],
        "seed": [0, 0],
    })


#: name → (valid frame, (column, bad-kind values, value named), (column, row, out-of-range value, check), missing)
CASES = {
    "recovery_starts": (_recovery_starts, ("checkpoint_index", ["6", 10, 20], "'6'"),
                        ("depth", 1, 1.5, "<= 1"), "tau"),
    "recovery_start_episodes": (_recovery_start_episodes, ("selected", ["yes", False], "'yes'"),
                                ("length_steps", 0, 0, ">= 1"), "skip_reason"),
    "acquisition": (_acquisition, ("kept", [0, True, True], "0"), ("wall_time_s", 2, -0.5, ">= 0"), "hold_frames"),
    "protocol_a_frozen": (_protocol_a_frozen, ("trials", [5.5, 30], "5.5"), ("p_hat", 0, 1.2, "<= 1"),
                          "selection_index"),
    "frozen_pool": (_frozen_pool, ("selected", ["True", False, True], "'True'"), ("successes", 1, -1, ">= 0"),
                    "order_key"),
    "protocol_g_conditions": (_protocol_g_conditions, ("num_distractors", [4.5, 4], "4.5"),
                              ("profile", 1, "low_gravity", "isin"), "distractors"),
    "protocol_g_pool": (_protocol_g_pool, ("dx_m", ["0.0", 0.03], "'0.0'"), ("perturbation_index", 1, -2, ">= -1"),
                        "episode_step"),
    "protocol_g_pool_bins": (_protocol_g_pool_bins, ("cell_rank", ["0", 0], "'0'"), ("bin", 0, "impossible", "isin"),
                             "selected"),
    "protocol_g_pool_snapshots": (_protocol_g_pool_snapshots, ("snapshot_bytes", ["PK", b"PK"], "'PK'"),
                                  ("snapshot_bytes", 1, None, "not_nullable"), "snapshot_bytes"),
    "protocol_g_frozen": (_protocol_g_frozen, ("eligible", [1, True], "1"), ("calibration_trials", 0, 0, ">= 1"),
                          "snapshot_bytes"),
    "unit_log": (_unit_log, ("wall_time_s", ["12", 0.0], "'12'"), ("stage", 0, "deploy", "isin"), "detail"),
    "leakage_audit": (_leakage_audit, ("train_keys", ["3", 749], "'3'"), ("overlapping_keys", 1, -1, ">= 0"),
                      "eval_kind"),
    "teacher_agreement": (_teacher_agreement, ("n_states", [256.5, 256], "256.5"), ("estimate", 0, 1.5, "<= 1"),
                          "note"),
}


def test_every_new_spec_has_a_case():
    assert set(CASES) == set(NEW_SPECS)


def _raises(frame: pd.DataFrame, name: str) -> str:
    with pytest.raises(TableValidationError) as err:
        validate_table(frame, name)
    return str(err.value)


@pytest.mark.parametrize("name", NEW_SPECS)
def test_hand_made_frame_is_valid_and_has_every_column(name):
    frame = CASES[name][0]()
    assert list(frame.columns) == list(SPECS[name].columns)
    assert validate_table(frame, name) is frame


@pytest.mark.parametrize("name", NEW_SPECS)
def test_wrong_kind_names_column_and_value(name):
    make, (column, values, shown), _, _ = CASES[name]
    frame = make()
    frame[column] = pd.Series(values, dtype=object)
    kind = SPECS[name].columns[column].kind
    assert f"table {name!r}: column {column!r} failed 'is_{kind}' at rows [0] (values {shown})" in _raises(frame, name)


@pytest.mark.parametrize("name", NEW_SPECS)
def test_out_of_range_value_names_column_and_value(name):
    make, _, (column, row, value, check), _ = CASES[name]
    frame = make()
    frame.at[row, column] = value
    message = _raises(frame, name)
    match = re.search(rf"column {column!r} failed (['\"])(.*?)\1 at rows \[{row}\] \(values ([^)]*)\)", message)
    assert match, message
    assert match.group(2).startswith(check)
    if value is not None:
        assert repr(value) in match.group(3) or str(value) in match.group(3), message


@pytest.mark.parametrize("name", [n for n in NEW_SPECS if SPECS[n].unique])
def test_duplicate_key_names_key_and_rows(name):
    frame = CASES[name][0]()
    key = list(SPECS[name].key or SPECS[name].unique[0])
    frame.loc[1, key] = frame.loc[0, key].to_numpy()
    assert f"table {name!r}: duplicate key {key} at rows [0, 1]" in _raises(frame, name)


@pytest.mark.parametrize("name", NEW_SPECS)
def test_missing_column_is_named(name):
    make, _, _, column = CASES[name]
    message = _raises(make().drop(columns=column), name)
    assert f"table {name!r}: missing required column(s) [{column!r}]" in message


def test_the_unit_log_is_append_only_so_a_unit_may_repeat():
    log = _unit_log()
    again = pd.concat([log, log.iloc[[0]]], ignore_index=True)
    assert validate_table(again, "unit_log") is again


# ------------------------------------------------------------------------------------ row checks

def _set(frame: pd.DataFrame, row: int, **values) -> pd.DataFrame:
    for column, value in values.items():
        frame.at[row, column] = value
    return frame


ROW_CASES = [
    ("recovery_starts", lambda f: _set(f, 1, start_step=50), "t_dev <= start_step", 1),
    ("recovery_starts", lambda f: _set(f, 0, perturbation_seed=-1), "perturbation_seed >= 0 on V1 rows", 0),
    ("recovery_starts", lambda f: _set(f, 1, start_kind="uniform"), "start_kind belongs to the variant", 1),
    ("recovery_starts", lambda f: _set(f, 0, difficulty_bin="easy"), "difficulty_bin is the difficulty bin", 0),
    ("recovery_starts", lambda f: _set(f, 2, target_depth=0.5), "target_depth is null exactly on island rows", 2),
    ("recovery_starts", lambda f: _set(f, 2, state_id=""), "state_id is not empty", 2),
    ("recovery_start_episodes", lambda f: _set(f, 1, selected=True), "selected == (skip_reason == '')", 1),
    ("acquisition", lambda f: _set(f, 0, kept=True), "kept only on a successful attempt", 0),
    ("acquisition", lambda f: _set(f, 2, policy_steps=90), "policy_steps <= sim_steps", 2),
    ("acquisition", lambda f: _set(f, 0, termination="success"), "success == (termination == 'success')", 0),
    ("acquisition", lambda f: _set(f, 0, seed=-1), "seed >= 0 except on a no_valid_perturbation row", 0),
    ("protocol_a_frozen", lambda f: _set(f, 1, checkpoint_step=130), "checkpoint_step <= t_f", 1),
    ("protocol_a_frozen", lambda f: _set(f, 0, p_hat=0.8, bin="easy"), "p_hat == successes / trials", 0),
    ("frozen_pool", lambda f: _set(f, 0, bin="hard"), "bin is the difficulty bin of p_hat", 0),
    ("frozen_pool", lambda f: _set(f, 1, selected=True), "selected rows are not in the 'below' bin", 1),
    ("protocol_g_conditions", lambda f: _set(f, 0, mass_scale_low=1.5), "mass_scale_low <= mass_scale_high", 0),
    ("protocol_g_pool", lambda f: _set(f, 0, parent_state_id=H[5]), "teacher rows have no parent", 0),
    ("protocol_g_pool", lambda f: _set(f, 1, episode_step=40), "checkpoint_step == episode_step", 1),
    ("protocol_g_frozen", lambda f: _set(f, 1, calibration_successes=15),
     "p_hat == calibration_successes / calibration_trials", 1),
    ("unit_log", lambda f: _set(f, 1, wall_time_s=3.0), "skipped rows have wall_time_s == 0", 1),
    ("leakage_audit", lambda f: _set(f, 0, overlapping_keys=128), "overlapping_keys <= train_keys", 0),
    ("teacher_agreement", lambda f: _set(f, 0, lower=0.8), "lower <= upper", 0),
    ("teacher_agreement", lambda f: _set(f, 1, expert_a="teacher_scratch_s7"), "expert_a < expert_b", 1),
]


@pytest.mark.parametrize(("name", "spoil", "check", "row"), ROW_CASES, ids=[f"{c[0]}:{c[2]}" for c in ROW_CASES])
def test_row_check_names_columns_and_rows(name, spoil, check, row):
    message = _raises(spoil(CASES[name][0]()), name)
    lines = [line for line in message.splitlines() if f"table {name!r}: columns [" in line and f"failed {check}" in
             line.replace("failed '", "failed ").replace('failed "', "failed ")]
    assert len(lines) == 1, message
    assert lines[0].endswith(f" at rows [{row}]"), lines[0]


def test_at_most_one_kept_attempt_per_start():
    frame = _acquisition()
    frame.loc[0, ["success", "termination", "kept", "hold_frames"]] = [True, "success", True, 20]
    message = _raises(frame, "acquisition")
    assert "columns ['start_id', 'kept'] failed 'at most one kept attempt per start_id' at rows [0, 1]" in message
    assert validate_table(frame[frame["start_id"] != "s0"], "acquisition") is not None


def test_a_v1_start_without_a_valid_perturbation_records_seed_minus_one():
    frame = _acquisition()
    frame.loc[2, ["variant", "seed", "success", "termination", "policy_steps", "sim_steps", "n_frames",
                  "hold_frames", "kept"]] = ["V1", -1, False, "no_valid_perturbation", 0, 0, 0, 0, False]
    frame["variant"] = "V1"
    assert validate_table(frame, "acquisition") is frame
