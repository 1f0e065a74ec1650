"""Table schemas and validated parquet I/O."""

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import TABLE_NAMES, TableValidationError, read_table, validate_table, write_table
from kintsugi_stats.tables import required_columns


def valid_tables() -> dict[str, pd.DataFrame]:
    return {
        "episodes": pd.DataFrame({
            "episode_id": ["e0", "e1"], "policy_id": ["pi0", "pi0"], "reset_id": [0, 0], "slot": [0, 1],
            "seed": [11, 12], "condition_id": ["nominal"] * 2, "success": [False, True],
            "length_steps": [250, 180], "termination": ["timeout", "success"], "t_dev": [42.0, np.nan],
        }),
        "traces": pd.DataFrame({
            "episode_id": ["e0"] * 3, "step": [0, 1, 2], "cube_height": [0.02, 0.02, 0.03],
            "cube_goal_dist": [0.3, 0.3, 0.29], "ee_cube_dist": [0.1, 0.09, 0.08],
            "grasped": [False, False, True], "progress": [0.0, 0.05, 0.1],
        }),
        "snapshots": pd.DataFrame({
            "state_id": ["h0", "h1"], "episode_id": ["e0", "e0"], "checkpoint_index": [0, 1],
            "checkpoint_step": [0, 20], "slot": [0, 0], "bytes": [b"\x00\x01", b"\x02"],
        }),
        "branch_outcomes": pd.DataFrame({
            "campaign_id": ["c"] * 3, "expert_id": ["x"] * 3, "state_id": ["h0", "h0", "h1"],
            "source_episode_id": ["e0"] * 3, "source_policy": ["pi0"] * 3, "reset_id": [0] * 3,
            "slot": [0] * 3, "checkpoint_index": [0, 0, 1], "checkpoint_step": [0, 0, 20],
            "trial_index": [0, 1, 0], "branch_seed": [100, 101, 200], "ladder_stage": [1, 1, 1],
            "horizon": [240] * 3, "success": [True, False, False], "steps_to_success": [37.0, np.nan, np.nan],
            "termination": ["success", "timeout", "dropped"], "condition_id": ["nominal"] * 3,
            "warmup_success": [False] * 3, "wall_time_s": [0.5, 0.6, 0.7], "notes": ["extra", "ok", "ok"],
        }),
        "curves": pd.DataFrame({
            "campaign_id": ["c"] * 2, "expert_id": ["x"] * 2, "source_episode_id": ["e0"] * 2,
            "checkpoint_index": [0, 1], "checkpoint_step": [0, 20], "state_id": ["h0", "h1"],
            "successes": [1, 0], "trials": [2, 1], "p_hat": [0.5, 0.0], "lower": [0.09, 0.0],
            "upper": [0.91, 0.79], "status": ["unresolved", "unresolved"],
        }),
        "demo_manifest": pd.DataFrame({
            "demo_id": ["d0", "d1"], "variant": ["V1", "V3"], "source_episode_id": ["e0", "e0"],
            "start_state_id": ["h0", "h1"], "start_step": [0, 20], "depth": [0.15, np.nan],
            "source_tag": ["frontier", "episode_end"], "difficulty_bin": ["hard", None],
            "n_frames": [120, 80], "sim_steps": [600, 400], "seed": [1, 2], "split": ["train", "train"],
        }),
        "eval_outcomes": pd.DataFrame({
            "protocol": ["A", "G"], "track": ["difficulty", "clutter"], "variant": ["V0", "V3"],
            "matching": ["difficulty", "frames"], "training_seed": [0, 1], "start_id": ["s0", "s0"],
            "attempt_index": [0, 0], "eval_seed": [5, 6], "condition_id": ["nominal", "high_friction"],
            "success": [True, False], "steps": [130, 250], "termination": ["success", "timeout"],
        }),
        "branch_campaigns": pd.DataFrame({
            "campaign_id": ["c-1", "c-1"], "expert_id": ["scripted", "scripted"], "ladder_stage": [1, 2],
            "budget": [5, 15], "states": [10, 3], "trials": [50, 30], "batch_launches": [4, 2],
            "policy_steps": [9000, 5000], "work_units": [2, 1], "runs": [1, 2], "trials_timed": [50, 20],
            "wall_time_s": [12.5, 7.0],
            "workers": [2, 2], "executor": ["LocalPoolExecutor"] * 2, "rule": ["batch"] * 2, "tau": [0.2, 0.2],
            "clock": ["remaining_budget"] * 2,
        }),
    }


@pytest.mark.parametrize("name", TABLE_NAMES)
def test_valid_tables_round_trip(name, tmp_path):
    df = valid_tables()[name]
    assert validate_table(df, name) is df
    path = write_table(df, tmp_path / "sub" / f"{name}.parquet", name)
    back = read_table(path, name)
    pd.testing.assert_frame_equal(back, df, check_dtype=False)
    assert set(required_columns(name)) <= set(back.columns)


@pytest.mark.parametrize("name", TABLE_NAMES)
def test_missing_column_is_named(name):
    df = valid_tables()[name]
    column = required_columns(name)[1]
    with pytest.raises(TableValidationError, match=rf"table '{name}': missing required column\(s\) \['{column}'\]"):
        validate_table(df.drop(columns=column), name)


def test_successes_greater_than_trials_names_columns_and_rows():
    curves = valid_tables()["curves"]
    curves.loc[1, ["successes", "p_hat", "upper"]] = [2, 2.0, 2.0]
    with pytest.raises(TableValidationError) as err:
        validate_table(curves, "curves")
    message = str(err.value)
    assert "table 'curves'" in message
    assert "columns ['successes', 'trials'] failed 'successes <= trials' at rows [1]" in message
    assert "column 'p_hat' failed '<= 1' at rows [1]" in message


def test_negative_counts_name_column_and_rows():
    outcomes = valid_tables()["branch_outcomes"]
    outcomes["trial_index"] = [0, -1, -2]
    with pytest.raises(TableValidationError, match=r"column 'trial_index' failed '>= 0' at rows \[1, 2\]"):
        validate_table(outcomes, "branch_outcomes")


def test_nan_outcome_names_column_and_rows():
    outcomes = valid_tables()["branch_outcomes"]
    outcomes["success"] = [True, np.nan, False]
    with pytest.raises(TableValidationError, match=r"column 'success' failed 'not_nullable' at rows \[1\]"):
        validate_table(outcomes, "branch_outcomes")
    outcomes["success"] = [1, 0, 0]  # 0/1 integers are not booleans
    with pytest.raises(TableValidationError, match=r"column 'success' failed 'is_bool' at rows \[0, 1, 2\]"):
        validate_table(outcomes, "branch_outcomes")


def test_duplicate_trial_key_names_key_and_rows():
    outcomes = valid_tables()["branch_outcomes"]
    outcomes.loc[1, "trial_index"] = 0
    with pytest.raises(TableValidationError) as err:
        validate_table(outcomes, "branch_outcomes")
    assert "duplicate key ['campaign_id', 'expert_id', 'state_id', 'trial_index'] at rows [0, 1]" in str(err.value)
    reused_seed = valid_tables()["branch_outcomes"]
    reused_seed.loc[1, "branch_seed"] = 100
    with pytest.raises(TableValidationError, match=r"duplicate key \[.*'branch_seed'\] at rows \[0, 1\]"):
        validate_table(reused_seed, "branch_outcomes")


def test_optional_columns_are_validated_when_present_and_extras_pass():
    outcomes = valid_tables()["branch_outcomes"]
    validate_table(outcomes.drop(columns=["warmup_success", "wall_time_s"]), "branch_outcomes")
    outcomes.loc[2, "wall_time_s"] = -1.0
    with pytest.raises(TableValidationError, match=r"column 'wall_time_s' failed '>= 0' at rows \[2\]"):
        validate_table(outcomes, "branch_outcomes")


def test_every_failure_is_reported_at_once():
    outcomes = valid_tables()["branch_outcomes"]
    outcomes.loc[0, "horizon"] = 0
    outcomes.loc[2, "state_id"] = None
    with pytest.raises(TableValidationError) as err:
        validate_table(outcomes, "branch_outcomes")
    lines = str(err.value).splitlines()
    assert any("column 'horizon' failed '>= 1' at rows [0]" in line for line in lines)
    assert any("column 'state_id' failed 'not_nullable' at rows [2]" in line for line in lines)


def test_snapshots_need_path_or_bytes_and_ids_are_strings():
    snapshots = valid_tables()["snapshots"]
    with pytest.raises(TableValidationError, match=r"needs at least one of the columns \['path', 'bytes'\]"):
        validate_table(snapshots.drop(columns="bytes"), "snapshots")
    validate_table(snapshots.drop(columns="bytes").assign(path=["a.npz", "b.npz"]), "snapshots")
    episodes = valid_tables()["episodes"]
    episodes["episode_id"] = [0, 1]
    with pytest.raises(TableValidationError, match=r"column 'episode_id' failed 'is_str' at rows \[0, 1\]"):
        validate_table(episodes, "episodes")


def test_read_and_write_validate(tmp_path):
    bad = valid_tables()["curves"]
    bad.loc[0, "status"] = "maybe"
    with pytest.raises(TableValidationError, match="column 'status' failed"):
        write_table(bad, tmp_path / "curves.parquet", "curves")
    assert not (tmp_path / "curves.parquet").exists()
    bad.to_parquet(tmp_path / "raw.parquet")  # bypassing write_table
    with pytest.raises(TableValidationError, match=r"at rows \[0\][\s\S]*while reading"):
        read_table(tmp_path / "raw.parquet", "curves")
    with pytest.raises(ValueError, match="unknown table 'curve'"):
        validate_table(bad, "curve")
    with pytest.raises(FileNotFoundError, match="no file at"):
        read_table(tmp_path / "absent.parquet", "curves")
