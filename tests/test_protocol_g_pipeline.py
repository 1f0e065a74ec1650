"""Tiny Protocol G end to end on one condition: pool → calibrate → freeze → evaluate (real teacher, real engine)."""

import functools
import json
import os
import shutil

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")
pytest.importorskip("rsl_rl", reason="the PPO teacher needs the 'rl' extra: pip install -e '.[sim,rl]'")

from kintsugi_sim.experts.ppo import ppo_expert_factory  # noqa: E402
from kintsugi_sim.protocol_g import tables as T  # noqa: E402
from kintsugi_sim.protocol_g.measure import calibrate, calibration_counts, wave_of  # noqa: E402
from kintsugi_sim.protocol_g.pool import collect_candidates  # noqa: E402
from kintsugi_sim.protocol_g.schedule import CALIBRATION_SEED, EVALUATION_SEED  # noqa: E402
from kintsugi_sim.seeds import branch_seeds  # noqa: E402
from kintsugi_sim.task.conditions import condition_by_id  # noqa: E402
from kintsugi_stats.cache_dirs import is_cache_dir  # noqa: E402
from kintsugi_stats.frozen_set import FrozenSetIntegrityError, difficulty_bin  # noqa: E402
from kintsugi_stats.reporting.provenance import hash_data_files  # noqa: E402
from kintsugi_stats.tables import read_table, validate_table, write_table  # noqa: E402

TEACHER = functools.partial(ppo_expert_factory, checkpoint="data/teachers/teacher_s42.pt", noise_std=0.1)
CONDITION = "G-20261707-heavy_object"  # cylinder distractors, heavy target
CAL_TRIALS, EVAL_ATTEMPTS = 4, 2


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    directory = tmp_path_factory.mktemp("protocol_g")
    pool = collect_candidates(condition_by_id(CONDITION), TEACHER, num_envs=2, steps=40, snapshot_every=20,
                              perturbations=1)
    T.write_pool(pool, directory)
    run = calibrate(T.read_pool_states(directory), TEACHER, trials=CAL_TRIALS, num_envs=4, waves=2,
                    store_dir=T.work_dir(directory) / "calibration.store", progress=False)
    assert run.complete and run.waves_done == 2
    write_table(run.outcomes, directory / T.CALIBRATION_FILE, "branch_outcomes")
    return directory, pool


def test_pool_has_teacher_states_and_valid_perturbations(folder):
    _, pool = folder
    states = pool.states
    teacher = states[states["candidate_kind"] == "teacher"]
    assert len(teacher) == 2 * 2  # 2 envs x snapshots after steps 20 and 40
    assert set(teacher["checkpoint_index"]) == {1, 2}
    perturbed = states[states["candidate_kind"] == "perturbed"]
    assert len(perturbed) + pool.missing_perturbations == len(teacher)
    assert set(perturbed["parent_state_id"]) <= set(teacher["state_id"])
    assert states["state_id"].is_unique and (states["condition_id"] == CONDITION).all()
    assert ((states["mass_multiplier"] >= 1.55) & (states["mass_multiplier"] <= 1.70)).all()  # heavy profile
    validate_table(pool.episodes, "episodes")


def test_trial_stores_are_tagged_scratch_that_the_report_provenance_leaves_out(folder):
    directory, _ = folder
    assert is_cache_dir(directory / "work") and any((directory / "work" / "calibration.store").iterdir())
    listed = {f.relative_path for f in hash_data_files(directory)}
    assert {T.POOL_FILE, T.POOL_SNAPSHOTS_FILE, T.CALIBRATION_FILE} <= listed
    assert not any(path.startswith("work/") for path in listed)


def test_calibrate_command_gives_the_library_table_and_tags_its_work_dir(folder, tmp_path):
    directory, _ = folder
    for name in (T.POOL_FILE, T.POOL_SNAPSHOTS_FILE, T.POOL_EPISODES_FILE):
        shutil.copy(directory / name, tmp_path / name)
    from kintsugi_sim.commands.protocol_g import app

    result = CliRunner().invoke(app, ["calibrate", "--dir", str(tmp_path), "--trials", str(CAL_TRIALS),
                                      "--executor", "serial", "--envs", "4", "--waves", "2"])
    assert result.exit_code == 0, result.output
    assert is_cache_dir(tmp_path / "work")
    by_command = read_table(tmp_path / T.CALIBRATION_FILE, "branch_outcomes")
    by_library = read_table(directory / T.CALIBRATION_FILE, "branch_outcomes")
    pd.testing.assert_frame_equal(by_command, by_library)


def test_calibration_uses_its_own_seed_schedule_and_waves_partition_the_pool(folder):
    directory, pool = folder
    outcomes = read_table(directory / T.CALIBRATION_FILE, "branch_outcomes")
    assert outcomes.groupby("state_id").size().eq(CAL_TRIALS).all()
    assert set(outcomes["state_id"]) == set(pool.states["state_id"])
    for state_id, group in outcomes.groupby("state_id"):
        assert group["branch_seed"].tolist() == branch_seeds(CALIBRATION_SEED, state_id, range(CAL_TRIALS)).tolist()
    waves = wave_of(pool.states["state_id"].tolist(), 2)
    assert set(waves) <= {0, 1} and len(waves) == len(pool.states)
    assert outcomes["campaign_id"].nunique() == 1  # the waves form one campaign


def test_freeze_then_evaluate_and_reselection_is_refused(folder):
    directory, pool = folder
    frozen, path = T.freeze_from_tables(directory, per_bin=2, short_bins="take_all")
    counts = calibration_counts(read_table(directory / T.CALIBRATION_FILE, "branch_outcomes")).set_index("state_id")
    p_hat = counts.loc[frozen["state_id"], "successes"] / CAL_TRIALS
    assert frozen["bin"].tolist() == difficulty_bin(p_hat.to_numpy()).tolist()
    assert not (frozen["bin"] == "below").any() and frozen.groupby("bin").size().le(2).all()
    bins = pd.read_parquet(directory / T.POOL_BINS_FILE)
    assert len(bins) == len(pool.states) and bins["selected"].sum() == len(frozen)
    assert not bins.loc[bins["bin"] == "below", "selected"].any()
    # Written once: the library and the command both refuse a second selection.
    with pytest.raises(FileExistsError, match="written once"):
        T.freeze_from_tables(directory, per_bin=2, short_bins="take_all")
    from kintsugi_sim.commands.protocol_g import app

    result = CliRunner().invoke(app, ["freeze", "--dir", str(directory)])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "already exists" in result.output

    if frozen.empty:
        pytest.skip("no calibrated candidate reached p >= 0.2 in this tiny pool")
    summary, eval_path = T.evaluate_teacher_tables(directory, TEACHER, variant="teacher-s42", training_seed=42,
                                                   attempts=EVAL_ATTEMPTS, nominal_episodes=1, num_envs=4,
                                                   n_resamples=200)
    table = read_table(eval_path, "eval_outcomes")
    recovery = table[table["track"] == "recovery"]
    nominal = table[table["track"] == "nominal_start"]
    assert len(recovery) == EVAL_ATTEMPTS * len(frozen) and len(nominal) == 1
    assert (table["protocol"] == "G").all() and (table["variant"] == "teacher-s42").all()
    calibration_seeds = set(read_table(directory / T.CALIBRATION_FILE, "branch_outcomes")["branch_seed"])
    assert not calibration_seeds & set(recovery["eval_seed"])
    for state_id, group in recovery.groupby("start_id"):
        assert group["eval_seed"].tolist() == branch_seeds(EVALUATION_SEED, state_id, range(EVAL_ATTEMPTS)).tolist()
    warm = recovery[recovery["warmup_success"]]
    assert (warm["steps"] == 0).all() and (warm["recovery_time_s"] == 0).all()
    ok = recovery[recovery["success"]]
    np.testing.assert_allclose(ok["recovery_time_s"], ok["steps"] * 0.02)
    assert f"recovery {int(recovery['success'].sum())}/{len(recovery)}" in summary
    # A frozen set changed after freezing is refused before any attempt runs.
    os.chmod(path, 0o644)
    record = json.loads((directory / "frozen_set.parquet.sha256.json").read_text())
    record["sha256"] = "0" * 64
    (directory / "frozen_set.parquet.sha256.json").write_text(json.dumps(record))
    with pytest.raises(FrozenSetIntegrityError):
        T.evaluate_teacher_tables(directory, TEACHER, variant="x", training_seed=42, attempts=1, nominal_episodes=1)
