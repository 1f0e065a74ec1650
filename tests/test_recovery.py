"""Recovery data (issue 13 items 1-2): start selection from a hand-made campaign, recording, resume, CLI.

Selection runs on hand-made tables (three 250-step episodes with a progress plateau, checkpoints every 10
steps, and a branch-outcomes table whose curves are built to give a frontier, a fallback boundary and an
episode end). Recording runs the scripted expert at 32x32 from a one-episode scripted source rollout.
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pandas as pd
import pytest

from kintsugi_sim.recovery.select import (
    EPISODE_COLUMNS,
    STARTS_COLUMNS,
    SelectionConfig,
    select_recovery_starts,
    validate_starts,
)
from kintsugi_stats.selection import deviation_time
from kintsugi_stats.tables import TableValidationError

LENGTH = 250
STEPS = np.arange(0, 250, 10)  # checkpoints 0..240
PLATEAU_STEP = 60


def _state_id(episode: str, step: int) -> str:
    return f"{episode}-state-{step:03d}"


def _tables(drop_measured: tuple[str, int] | None = None):
    """episodes, traces, snapshots (metadata only) and branch_outcomes of three failed episodes.

    Curves (30 trials per checkpoint): ``e-frontier`` succeeds until step 100, fails 100-120, recovers
    in an island 130-160 and fails from 170 on (frontier 170); ``e-fallback`` fails 150-190 and succeeds
    again from 200 (terminal above: no frontier, last drop at 150); ``e-end`` is 12/30 everywhere (no
    frontier, no drop: the episode end).
    """
    names = ("e-frontier", "e-fallback", "e-end")
    episodes = pd.DataFrame({
        "episode_id": list(names) + ["e-success"], "policy_id": "v0", "reset_id": 0, "slot": [0, 1, 2, 3],
        "seed": [11, 12, 13, 14], "condition_id": "nominal", "success": [False, False, False, True],
        "length_steps": [LENGTH] * 3 + [120], "termination": ["timeout"] * 3 + ["success"], "t_dev": np.nan})
    steps = np.arange(LENGTH + 1)
    progress = np.where(steps < PLATEAU_STEP, steps / 100.0, PLATEAU_STEP / 100.0)
    traces = pd.concat([pd.DataFrame({"episode_id": e, "step": steps, "cube_height": 0.02, "cube_goal_dist": 0.2,
                                      "ee_cube_dist": 0.1, "grasped": False, "progress": progress})
                        for e in names], ignore_index=True)
    snapshots = pd.DataFrame([dict(state_id=_state_id(e, int(s)), episode_id=e, checkpoint_index=i,
                                   checkpoint_step=int(s), slot=0) for e in names for i, s in enumerate(STEPS)])

    def successes(episode: str, step: int) -> int:
        if episode == "e-frontier":
            return 30 if step < 100 or 130 <= step <= 160 else 0
        if episode == "e-fallback":
            return 0 if 150 <= step <= 190 else 30
        return 12

    rows = []
    for e in names:
        for i, s in enumerate(STEPS):
            if drop_measured == (e, int(s)):
                continue
            x = successes(e, int(s))
            for t in range(30):
                rows.append(dict(campaign_id="c1", expert_id="ppo", state_id=_state_id(e, int(s)),
                                 source_episode_id=e, source_policy="v0", reset_id=0, slot=0, checkpoint_index=i,
                                 checkpoint_step=int(s), trial_index=t, branch_seed=0,
                                 ladder_stage=1, horizon=240, success=t < x, steps_to_success=np.nan,
                                 termination="success" if t < x else "timeout", condition_id="nominal"))
    outcomes = pd.DataFrame(rows)
    outcomes["branch_seed"] = np.arange(len(outcomes), dtype=np.int64)
    return episodes, traces, snapshots, outcomes


@pytest.fixture(scope="module")
def tables():
    return _tables(drop_measured=("e-end", 220))


@pytest.fixture(scope="module")
def selection(tables):
    episodes, traces, snapshots, outcomes = tables
    return select_recovery_starts(outcomes, episodes, traces, snapshots, SelectionConfig(seed=7))


def _t_dev(tables) -> int:
    traces = tables[1]
    return deviation_time(traces[traces["episode_id"] == "e-frontier"]).t_dev


def test_selection_columns_counts_and_snapping(tables, selection):
    starts = selection.starts
    assert tuple(starts.columns) == STARTS_COLUMNS
    assert tuple(selection.episodes.columns) == EPISODE_COLUMNS
    t_dev = _t_dev(tables)
    assert 0 < t_dev < 100  # the plateau at step 60 is the deviation (corridor or plateau detector)
    assert (starts["t_dev"] == t_dev).all()
    counts = starts.groupby(["variant", "source_episode_id"]).size()
    for variant in ("V1", "V2", "V3"):
        assert (counts[variant] == 3).all()
    assert (counts["V4"] >= 3).all()
    assert starts["start_id"].is_unique
    # Every start is a saved checkpoint of its episode inside [t_dev, t_f] and restores that snapshot.
    assert starts["start_step"].isin(STEPS).all()
    expected_ids = [_state_id(e, s) for e, s in zip(starts["source_episode_id"], starts["start_step"])]
    assert (starts["state_id"] == expected_ids).all()
    assert (starts["checkpoint_index"] == starts["start_step"] // 10).all()
    assert ((starts["start_step"] >= starts["t_dev"]) & (starts["start_step"] <= starts["t_f"])).all()
    depth = (starts["start_step"] - starts["t_dev"]) / (starts["t_f"] - starts["t_dev"])
    np.testing.assert_allclose(starts["depth"], depth)
    assert (starts.loc[starts["variant"] == "V1", "perturbation_seed"] >= 0).all()
    assert (starts.loc[starts["variant"] != "V1", "perturbation_seed"] == -1).all()
    assert "e-success" not in set(starts["source_episode_id"])  # only failed episodes


def test_targeted_depths_snap_to_nearest_checkpoint(selection):
    v3 = selection.starts[selection.starts["variant"] == "V3"]
    for _, group in v3.groupby("source_episode_id"):
        assert group["target_depth"].tolist() == [0.15, 0.5, 0.85]
        t_dev, t_f = int(group["t_dev"].iloc[0]), int(group["t_f"].iloc[0])
        inside = STEPS[(STEPS >= t_dev) & (STEPS <= t_f)]
        for target, step in zip(group["target_depth"], group["start_step"]):
            wanted = t_dev + target * (t_f - t_dev)
            assert abs(step - wanted) == np.min(np.abs(inside - wanted))


def test_window_fallback_tags(selection):
    per_episode = selection.episodes.set_index("source_episode_id")
    assert per_episode.loc["e-frontier", ["source_tag", "t_f", "frontier_status"]].tolist() == [
        "frontier", 170, "localized"]
    assert per_episode.loc["e-fallback", ["source_tag", "t_f", "frontier_status"]].tolist() == [
        "fallback_boundary", 150, "none"]
    assert per_episode.loc["e-end", ["source_tag", "t_f"]].tolist() == ["episode_end", LENGTH]
    assert per_episode["selected"].all() and (per_episode["skip_reason"] == "").all()
    starts = selection.starts.set_index("source_episode_id")
    assert (starts.loc["e-fallback", "source_tag"] == "fallback_boundary").all()
    assert (starts.loc["e-end", "t_f"] == LENGTH).all()


def test_island_aware_adds_a_start_inside_the_island(selection):
    starts = selection.starts
    v4 = starts[(starts["variant"] == "V4") & (starts["source_episode_id"] == "e-frontier")]
    island = v4[v4["start_kind"] == "island"]
    assert len(island) == 1 and 130 <= int(island["start_step"].iloc[0]) <= 160
    assert np.isnan(island["target_depth"].iloc[0])
    # The fallback episode's island (200-240) lies after its window [t_dev, 150]: no island start.
    v4_fallback = selection.starts[(selection.starts["variant"] == "V4")
                                   & (selection.starts["source_episode_id"] == "e-fallback")]
    assert (v4_fallback["start_kind"] == "targeted").all()


def test_difficulty_is_the_campaign_p_hat_with_bins(selection):
    starts = selection.starts
    expected = {"e-frontier": lambda s: 1.0 if s < 100 or 130 <= s <= 160 else 0.0,
                "e-fallback": lambda s: 0.0 if 150 <= s <= 190 else 1.0, "e-end": lambda s: 0.4}
    for row in starts.itertuples():
        if row.source_episode_id == "e-end" and row.start_step == 220:
            assert np.isnan(row.difficulty) and row.difficulty_bin == "unmeasured"
            continue
        p = expected[row.source_episode_id](row.start_step)
        assert row.difficulty == pytest.approx(p)
        assert row.difficulty_bin == {1.0: "easy", 0.0: "below", 0.4: "hard"}[p]
    assert (starts["difficulty_bin"] == "unmeasured").any()  # V3's depth 0.85 of e-end lands on step 220


def test_selection_is_seeded_and_order_free(tables, selection):
    episodes, traces, snapshots, outcomes = tables
    again = select_recovery_starts(outcomes.sample(frac=1.0, random_state=3), episodes.iloc[::-1], traces,
                                   snapshots.sample(frac=1.0, random_state=4), SelectionConfig(seed=7))
    pd.testing.assert_frame_equal(selection.starts, again.starts)
    other = select_recovery_starts(outcomes, episodes, traces, snapshots, SelectionConfig(seed=8))
    key = ["variant", "start_id"]
    a = selection.starts.set_index(key)
    b = other.starts.set_index(key)
    assert not np.allclose(a.loc["V2", "target_depth"], b.loc["V2", "target_depth"])
    assert (a.loc["V1", "perturbation_seed"] != b.loc["V1", "perturbation_seed"]).all()
    pd.testing.assert_frame_equal(a.loc["V3"], b.loc["V3"])  # targeted starts do not depend on the seed


def test_selection_errors_name_the_column(tables):
    episodes, traces, snapshots, outcomes = tables
    with pytest.raises(TableValidationError, match="state_id"):
        select_recovery_starts(outcomes, episodes, traces, snapshots[snapshots["checkpoint_step"] != 50])
    with pytest.raises(TableValidationError, match="source_episode_id"):
        select_recovery_starts(outcomes, episodes[episodes["episode_id"] != "e-end"], traces, snapshots)
    two = pd.concat([outcomes, outcomes.assign(campaign_id="c2")], ignore_index=True)
    with pytest.raises(TableValidationError, match="campaign_id"):
        select_recovery_starts(two, episodes, traces, snapshots)
    assert len(select_recovery_starts(two, episodes, traces, snapshots, campaign_id="c2").starts) > 0
    with pytest.raises(ValueError, match="depth"):
        validate_starts(select_recovery_starts(outcomes, episodes, traces, snapshots).starts.assign(depth=1.5))
    with pytest.raises(ValueError, match="tau"):
        SelectionConfig(tau=1.0)


def test_cli_select_writes_the_table_and_fails_in_one_line(tables, tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_stats.tables import write_table

    episodes, traces, snapshots, outcomes = tables
    corpus = tmp_path / "corpus"
    write_table(episodes, corpus / "source_episodes.parquet", "episodes")
    write_table(traces, corpus / "source_traces.parquet", "traces")
    snapshots.assign(bytes=b"x").to_parquet(corpus / "snapshots.parquet", index=False)
    write_table(outcomes, tmp_path / "bo.parquet", "branch_outcomes")
    out = tmp_path / "starts.parquet"
    runner = CliRunner()
    result = runner.invoke(app, ["recovery", "select", "--campaign", str(tmp_path / "bo.parquet"),
                                 "--corpus", str(corpus), "--out", str(out), "--seed", "7"])
    assert result.exit_code == 0, result.output
    written = pd.read_parquet(out)
    assert len(written) == len(select_recovery_starts(outcomes, episodes, traces, snapshots,
                                                      SelectionConfig(seed=7)).starts)
    assert (tmp_path / "starts_episodes.parquet").exists()
    bad = runner.invoke(app, ["recovery", "select", "--campaign", str(corpus / "source_traces.parquet"),
                              "--corpus", str(corpus), "--out", str(tmp_path / "x.parquet")])
    assert bad.exit_code == 2
    assert "branch_outcomes" in bad.output and len(bad.output.strip().splitlines()) == 1
    missing = runner.invoke(app, ["recovery", "select", "--campaign", str(tmp_path / "nope.parquet"),
                                  "--corpus", str(corpus), "--out", str(tmp_path / "x.parquet")])
    assert missing.exit_code == 2 and "nope.parquet" in missing.output


# ------------------------------------------------------------------------------------------- recording

SIZE = 32


@pytest.fixture(scope="module")
def source():
    """One scripted source episode (122 steps, success) with snapshots every 10 steps, kept."""
    pytest.importorskip("mujoco")
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts

    rollouts = run_source_rollouts(functools.partial(ScriptedExpert, noise_std=0.0),
                                   RolloutSettings(1, 1, campaign_seed=3, keep="all"))
    return rollouts


def _record_starts(rollouts, variant="V3") -> pd.DataFrame:
    """Two hand-made starts: the episode's first checkpoint (step 0) and its last (a few steps from success)."""
    snaps = rollouts.snapshots.sort_values("checkpoint_step")
    rows = []
    for k, snap in enumerate((snaps.iloc[0], snaps.iloc[-1])):
        step = int(snap["checkpoint_step"])
        rows.append(dict(variant=variant, start_id=f"{variant}-{snap['episode_id']}-k{k:02d}",
                         source_episode_id=snap["episode_id"], state_id=snap["state_id"],
                         checkpoint_index=int(snap["checkpoint_index"]), start_step=step, depth=step / 130.0,
                         target_depth=step / 130.0,
                         start_kind="random_perturbation" if variant == "V1" else "targeted", t_dev=0, t_f=130,
                         source_tag="frontier", difficulty=0.5, difficulty_bin="medium",
                         perturbation_seed=11 if variant == "V1" else -1, condition_id="nominal", tau=0.2))
    return pd.DataFrame(rows, columns=list(STARTS_COLUMNS))


def _record(rollouts, out, **kwargs):
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.recovery.record import RecordConfig, record_recovery_demos

    config = RecordConfig(attempts=2, seed=5, image_size=SIZE, hold_steps=4, horizon=30, expert="scripted")
    return record_recovery_demos(kwargs.pop("starts", _record_starts(rollouts)), rollouts.snapshots, out,
                                 functools.partial(ScriptedExpert, noise_std=0.05),
                                 functools.partial(ScriptedExpert, noise_std=0.0), config=config, **kwargs)


@pytest.fixture(scope="module")
def recorded(source, tmp_path_factory):
    pytest.importorskip("lerobot")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    return _record(source, tmp_path_factory.mktemp("rec") / "ds")


def test_acquisition_has_every_attempt(recorded, source):
    acq = recorded.acquisition
    from kintsugi_sim.recovery.record import ACQUISITION_COLUMNS, attempt_seed

    assert tuple(acq.columns) == ACQUISITION_COLUMNS
    first, last = _record_starts(source)["start_id"]
    # Step 0 needs ~120 steps, more than the 30-step horizon: both attempts fail and are both logged.
    early = acq[acq["start_id"] == first]
    assert early["attempt"].tolist() == [0, 1] and not early["success"].any() and not early["kept"].any()
    assert (early["termination"] == "horizon").all() and (early["policy_steps"] == 30).all()
    # The last checkpoint is a few steps from success: the first attempt succeeds and is the only one.
    late = acq[acq["start_id"] == last]
    assert late["attempt"].tolist() == [0] and late["success"].all() and late["kept"].all()
    assert (acq["seed"] == [attempt_seed(5, s, a) for s, a in zip(acq["start_id"], acq["attempt"])]).all()
    assert (acq["wall_time_s"] > 0).all() and (acq["sim_steps"] >= acq["policy_steps"]).all()
    assert (acq["state_id"] == acq["parent_state_id"]).all()


def test_kept_demos_pass_qa_and_match_the_manifest(recorded, source):
    from kintsugi_sim.demos.export import load_dataset
    from kintsugi_sim.demos.features import STATE_KEY
    from kintsugi_sim.demos.qa import run_qa
    from kintsugi_stats.tables import read_table

    root = recorded.dataset_root
    report = run_qa(root)
    assert report.passed, report.failures()
    manifest = read_table(root / "demo_manifest.parquet", "demo_manifest")
    assert len(manifest) == 1
    row = manifest.iloc[0]
    kept = recorded.acquisition[recorded.acquisition["kept"]].iloc[0]
    assert row["start_state_id"] == kept["state_id"] and row["n_frames"] == kept["n_frames"]
    assert row["seed"] == kept["seed"] and row["sim_steps"] == kept["sim_steps"] and row["variant"] == "V3"
    assert row["hold_frames"] == kept["hold_frames"] and row["start_step"] == kept["start_step"]
    dataset = load_dataset(root)
    assert dataset.num_frames == int(manifest["n_frames"].sum())
    # The demo starts at the restored state (no warm-up): its first 8-D state is the snapshot's.
    from kintsugi_sim.recovery.record import load_start_snapshots
    from kintsugi_sim.task.env import make_env

    snap = load_start_snapshots(source.snapshots, [kept["state_id"]])[kept["state_id"]]
    env = make_env(1, seed=0, render_size=SIZE)
    env.restore(0, snap)
    first = np.asarray(dataset.hf_dataset.with_format("numpy")[0][STATE_KEY])
    np.testing.assert_allclose(first, env.vla_state()[0], atol=1e-6)
    env.close()
    assert (root / "acquisition.parquet").exists()


def test_resume_after_a_stop_gives_identical_tables(recorded, source, tmp_path, monkeypatch):
    import kintsugi_sim.recovery.record as record

    out = tmp_path / "ds"
    real = record._write_unit
    calls = []

    def stop_after_one(*args, **kwargs):
        if calls:
            raise KeyboardInterrupt("simulated kill")
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(record, "_write_unit", stop_after_one)
    with pytest.raises(KeyboardInterrupt):
        _record(source, out)
    monkeypatch.setattr(record, "_write_unit", real)
    assert len(list((tmp_path / "ds.units" / "units").glob("*.npz"))) == 1 and not out.exists()
    resumed = _record(source, out)
    drop = ["wall_time_s"]
    pd.testing.assert_frame_equal(resumed.acquisition.drop(columns=drop), recorded.acquisition.drop(columns=drop))
    pd.testing.assert_frame_equal(resumed.manifest, recorded.manifest)
    from kintsugi_sim.demos.export import load_dataset

    a = load_dataset(resumed.dataset_root).hf_dataset.with_format("numpy")[:]
    b = load_dataset(recorded.dataset_root).hf_dataset.with_format("numpy")[:]
    for key in ("action", "observation.state", "observation.images.scene"):
        np.testing.assert_array_equal(a[key], b[key])
    # Other settings on the same units are refused.
    from kintsugi_sim.experts.scripted import ScriptedExpert
    from kintsugi_sim.recovery.record import RecordConfig, record_recovery_demos

    with pytest.raises(ValueError, match="other settings"):
        record_recovery_demos(_record_starts(source), source.snapshots, tmp_path / "ds2", ScriptedExpert,
                              ScriptedExpert, config=RecordConfig(attempts=3, image_size=SIZE),
                              work_dir=tmp_path / "ds.units")


def test_v1_start_records_the_perturbed_state(source, tmp_path):
    pytest.importorskip("lerobot")
    starts = _record_starts(source, variant="V1").iloc[[1]]
    result = _record(source, tmp_path / "v1", starts=starts)
    row = result.acquisition.iloc[0]
    if row["termination"] == "no_valid_perturbation":
        assert row["sim_steps"] == 0 and not row["kept"]
    else:
        assert row["state_id"] != row["parent_state_id"] and row["sim_steps"] > 0
        if result.dataset_root is not None:
            assert result.manifest["start_state_id"].iloc[0] == row["state_id"]
            assert result.manifest["parent_state_id"].iloc[0] == row["parent_state_id"]


def test_cli_record_then_qa(source, tmp_path):
    pytest.importorskip("lerobot")
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    starts = tmp_path / "starts.parquet"
    _record_starts(source).to_parquet(starts, index=False)
    snaps = tmp_path / "snapshots.parquet"
    source.snapshots.to_parquet(snaps, index=False)
    out = tmp_path / "ds"
    common = ["recovery", "record", "--starts", str(starts), "--snapshots", str(snaps), "--expert", "scripted",
              "--image-size", str(SIZE), "--attempts", "1", "--horizon", "30", "--hold-steps", "4"]
    runner = CliRunner()
    bad = runner.invoke(app, [*common, "--variant", "V2", "--out", str(out)])
    assert bad.exit_code == 2 and "variant 'V2'" in bad.output and len(bad.output.strip().splitlines()) == 1
    result = runner.invoke(app, [*common, "--variant", "V3", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "1 demos kept from 2 starts (2 attempts" in result.output
    qa = runner.invoke(app, ["demos", "qa", str(out)])
    assert qa.exit_code == 0, qa.output
    again = runner.invoke(app, [*common, "--variant", "V3", "--out", str(out)])
    assert again.exit_code == 2 and "already exists" in again.output
