"""The visuomotor policy: lerobot registry, training reduces the loss, save/load round trip, resumption,
closed-loop evaluation table, policy rollouts whose snapshots restore exactly, bad-input errors (tiny data)."""

from __future__ import annotations

import functools
import json
import os

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("lerobot")
pytest.importorskip("mujoco")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
import torch  # noqa: E402

from kintsugi_sim.demos.record import record_demos  # noqa: E402
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.policy.config import POLICY_TYPE, KintsugiCNNConfig  # noqa: E402
from kintsugi_sim.policy.data import load_training_data  # noqa: E402
from kintsugi_sim.policy.train import train_policy  # noqa: E402
from kintsugi_sim.policy.training_settings import TrainingSettings  # noqa: E402
from kintsugi_stats.tables import validate_table, write_table  # noqa: E402

SIZE = 32
TINY = {"scene_size": 32, "wrist_size": 32, "channels": [8, 16], "keypoints": 8, "hidden_dim": 64,
        "chunk_size": 6, "n_action_steps": 3, "lr": 3e-3}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("policy") / "ds"
    result = record_demos(functools.partial(ScriptedExpert, noise_std=0.2),
                          functools.partial(ScriptedExpert, noise_std=0.0), 3, root,
                          DemoRecordingSettings(num_envs=3, seed=11, image_size=SIZE, hold_steps=0))
    write_table(result.manifest, root / "demo_manifest.parquet", "demo_manifest")
    return root


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "run"
    settings = TrainingSettings(steps=20, batch_size=32, seed=3, checkpoint_every=10, log_every=1, threads=1,
                                cosine_decay=False)
    return train_policy(dataset, out, settings, overrides=TINY)


def test_config_is_registered_in_lerobot():
    from lerobot.configs.policies import PreTrainedConfig

    assert PreTrainedConfig.get_choice_class(POLICY_TYPE) is KintsugiCNNConfig
    with pytest.raises(ValueError, match="n_action_steps"):
        KintsugiCNNConfig(device="cpu", chunk_size=4, n_action_steps=5)


def test_training_chunks_follow_lerobot_delta_timestamps(dataset):
    from kintsugi_sim.demos.export import load_dataset

    data = load_training_data(dataset, chunk_size=6, scene_size=SIZE, wrist_size=SIZE)
    ds = load_dataset(dataset, delta_timestamps={"action": [i / 50 for i in range(6)]})
    for index in (0, 17, len(data) - 1):
        item = ds[index]
        batch = data.batch(torch.tensor([index]))
        np.testing.assert_allclose(batch["action"][0].numpy(), item["action"].numpy(), atol=1e-6)
        assert torch.equal(batch["action_is_pad"][0], item["action_is_pad"])
        # uint8 images in memory == lerobot's float images * 255
        assert torch.equal(batch["observation.images.scene"][0], (item["observation.images.scene"] * 255).round().to(torch.uint8))


def test_twenty_steps_reduce_the_loss(trained, dataset):
    from kintsugi_sim.policy.train import build_policy

    assert len(trained.loss_log) == 20
    data = load_training_data(dataset, chunk_size=6, scene_size=SIZE, wrist_size=SIZE)
    torch.manual_seed(3)  # train_policy builds its initial weights under the training seed
    initial = build_policy("kintsugi_cnn", data, TINY).eval()
    batch = data.batch(torch.arange(0, len(data), 2))  # fixed frames, no augmentation in eval mode
    with torch.no_grad():
        before, _ = initial.forward(batch)
        after, _ = trained.policy.eval().forward(batch)
    assert float(after) < 0.9 * float(before), (float(before), float(after))
    manifest = json.loads((trained.out_dir / "training_manifest.json").read_text())
    assert manifest["optimizer_steps"] == 20 and manifest["episodes"] == 3 and manifest["seed"] == 3
    assert manifest["frames"] > 3 * 20  # three scripted demos of ~100 control steps each
    assert len(manifest["dataset_hash"]) == 64


def _obs(seed: int, batch: int = 2):
    g = torch.Generator().manual_seed(seed)
    return {"observation.images.scene": torch.rand(batch, 3, SIZE, SIZE, generator=g),
            "observation.images.wrist": torch.rand(batch, 3, SIZE, SIZE, generator=g),
            "observation.state": torch.randn(batch, 8, generator=g)}


def test_save_load_round_trip_gives_identical_actions(trained, tmp_path):
    from kintsugi_sim.policy.checkpoint import load_policy

    policy = trained.policy
    policy.save_pretrained(tmp_path / "saved")
    loaded = load_policy(tmp_path / "saved")
    obs = _obs(0)
    assert torch.equal(policy.predict_action_chunk(obs), loaded.predict_action_chunk(obs))
    assert torch.equal(loaded.state_std, policy.state_std) and not torch.all(loaded.state_std == 1)
    # select_action pops a queue of n_action_steps, then queries again; reset() empties the queue.
    loaded.reset()
    chunk = loaded.predict_action_chunk(obs)
    for k in range(3):
        assert torch.equal(loaded.select_action(obs), chunk[:, k])
    assert len(loaded._queue) == 0
    other = _obs(1)
    assert torch.equal(loaded.select_action(other), loaded.predict_action_chunk(other)[:, 0])
    loaded.reset()
    assert len(loaded._queue) == 0


def test_resume_continues_identically(dataset, tmp_path):
    settings = TrainingSettings(steps=12, batch_size=8, seed=5, checkpoint_every=6, log_every=1, threads=1)
    full = train_policy(dataset, tmp_path / "full", settings, overrides=TINY)
    stopped = train_policy(dataset, tmp_path / "resumed", settings, overrides=TINY, stop_at_step=6)
    assert stopped.manifest == {"complete": False, "optimizer_steps": 6}
    assert not (tmp_path / "resumed" / "pretrained_model").exists()
    resumed = train_policy(dataset, tmp_path / "resumed", settings, overrides=TINY)
    np.testing.assert_allclose(resumed.loss_log["loss"].to_numpy(), full.loss_log["loss"].to_numpy(), rtol=1e-5)
    for (name, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)
    with pytest.raises(ValueError, match="different seed"):
        train_policy(dataset, tmp_path / "resumed", TrainingSettings(**{**settings.__dict__, "seed": 6}),
                     overrides=TINY)


@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_eval_harness_writes_valid_table(trained):
    from kintsugi_sim.policy.eval_settings import LABEL_COLUMNS, EvalLabels, EvalSettings
    from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts

    starts = nominal_starts(2, eval_seed=7)
    labels = EvalLabels(training_seed=3)
    result = evaluate_policy(trained.policy, starts, EvalSettings(image_size=SIZE, num_envs=2, eval_seed=7))
    assert not set(LABEL_COLUMNS) & set(result.outcomes.columns)  # the caller labels the rows
    table = result.labelled(labels).outcomes
    validate_table(table, "eval_outcomes")
    assert list(table.columns[:5]) == list(LABEL_COLUMNS) and (table["training_seed"] == 3).all()
    with pytest.raises(ValueError, match="already labelled"):
        labels.apply(table)
    assert len(table) == 2 and set(table["start_id"]) == set(starts.start_ids)
    assert (table["steps"] >= 1).all() and (table["steps"] <= 250).all()
    assert result.stats.policy_steps == int(table["steps"].sum())
    # Queried once per executed chunk of 3 actions: queries x slots >= steps / 3, renders only when queried.
    assert result.stats.renders == sum(int(np.ceil(s / 3)) for s in table["steps"])
    again = evaluate_policy(trained.policy, nominal_starts(2, eval_seed=7),
                            EvalSettings(image_size=SIZE, num_envs=1, eval_seed=7)).labelled(labels)
    pd.testing.assert_frame_equal(table, again.outcomes)  # slot count does not change outcomes


@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_eval_on_two_workers_gives_the_one_worker_table(trained, tmp_path):
    """``policy eval --workers 2`` (spawned processes, whole batches each) writes the 1-worker table exactly."""
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import nominal_starts
    from kintsugi_sim.policy.parallel_eval import evaluate_checkpoint_parallel
    from kintsugi_stats.tables import read_table

    runner = CliRunner()
    tables = {}
    # 2 starts x 2 attempts in 1-slot batches: 4 batches, so a worker reuses its env across batches
    for workers in ("1", "2"):
        out = tmp_path / f"workers{workers}.parquet"
        result = runner.invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out", str(out),
                                     "--episodes", "2", "--attempts", "2", "--repeat-attempts", "--envs", "1",
                                     "--eval-seed", "5", "--image-size", str(SIZE), "--workers", workers])
        assert result.exit_code == 0, result.output
        # the two attempts of a start ran in different batches (and workers): counted on the whole table
        assert "of 2 repeated starts had attempts that ended differently" in result.output
        tables[workers] = read_table(out, "eval_outcomes")
    refused = runner.invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out",
                                  str(tmp_path / "dup.parquet"), "--episodes", "2", "--attempts", "2",
                                  "--image-size", str(SIZE)])
    assert refused.exit_code != 0 and "--repeat-attempts" in refused.output
    assert not (tmp_path / "dup.parquet").exists()
    one, two = (tables[w].sort_values(["start_id", "attempt_index"]).reset_index(drop=True) for w in ("1", "2"))
    pd.testing.assert_frame_equal(one, two, check_exact=True)
    pd.testing.assert_frame_equal(tables["1"], tables["2"], check_exact=True)  # same row order too
    assert len(one) == 4 and one["eval_seed"].nunique() == 4
    # the API directly: one batch of 2 slots + one of 1 on 2 workers, equal to evaluate_policy in-process
    starts = nominal_starts(3, eval_seed=8)
    settings = EvalSettings(image_size=SIZE, num_envs=2, eval_seed=8)
    assert settings.batch_count(starts) == 2 and settings.slots(starts) == 2
    parallel = evaluate_checkpoint_parallel(trained.out_dir, starts, settings, workers=2)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the workers (and the 1-worker CLI path) run
    try:
        from kintsugi_sim.policy.checkpoint import load_policy
        from kintsugi_sim.policy.evaluate import evaluate_policy

        serial = evaluate_policy(load_policy(trained.out_dir), starts, settings)
    finally:
        torch.set_num_threads(threads)
    pd.testing.assert_frame_equal(parallel.outcomes, serial.outcomes, check_exact=True)
    assert parallel.stats.policy_steps == int(parallel.outcomes["steps"].sum())
    bad = runner.invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out",
                              str(tmp_path / "bad.parquet"), "--workers", "0"])
    assert bad.exit_code == 2 and "--workers" in bad.output and not (tmp_path / "bad.parquet").exists()


def test_snapshot_eval_and_policy_rollout_snapshots_restore_exactly(trained):
    from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
    from kintsugi_sim.policy.evaluate import evaluate_policy, snapshot_starts
    from kintsugi_sim.policy.rollout import VisuomotorSourcePolicy
    from kintsugi_sim.rollout_settings import RolloutSettings
    from kintsugi_sim.rollouts import run_source_rollouts
    from kintsugi_sim.task.env import make_env
    from kintsugi_sim.task.snapshot import Snapshot

    src = VisuomotorSourcePolicy(trained.policy, image_size=SIZE)
    rollouts = run_source_rollouts(src.factory, RolloutSettings(1, 2, campaign_seed=4, checkpoint_every=10, keep="all"),
                                   env_factory=src.env_factory)
    snaps = rollouts.snapshots
    assert len(snaps) >= 2 and rollouts.episodes["policy_id"].str.startswith("kintsugi_cnn").all()
    # Replay the policy from a mid-episode snapshot in a fresh env: the trace continues exactly.
    row = snaps[snaps["checkpoint_step"] == 10].iloc[0]
    env = make_env(1, seed=0, render_size=SIZE)
    snap = Snapshot.from_bytes(row["bytes"])
    env.restore(0, snap)
    assert env.episode_step[0] == 10
    np.testing.assert_array_equal(env.privileged_obs()[0], snap.check_obs)
    result = evaluate_policy(trained.policy, snapshot_starts(snaps.iloc[:2]),
                             EvalSettings(image_size=SIZE, num_envs=2)).labelled(EvalLabels(protocol="A", track="recovery"))
    validate_table(result.outcomes, "eval_outcomes")
    assert (result.outcomes["steps"] <= 240).all()


def test_cli_bad_inputs(tmp_path, trained, dataset):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    missing = runner.invoke(app, ["policy", "train", "--dataset", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert missing.exit_code == 2 and "--dataset" in missing.output and "nope" in missing.output
    folder = tmp_path / "other"
    trained.policy.save_pretrained(folder)
    config = json.loads((folder / "config.json").read_text())
    config["type"] = "diffusion"
    (folder / "config.json").write_text(json.dumps(config))
    wrong = runner.invoke(app, ["policy", "eval", "--checkpoint", str(folder), "--out", str(tmp_path / "e.parquet"),
                                "--image-size", "32"])
    assert wrong.exit_code == 2 and "field 'type' is 'diffusion'" in wrong.output
    config["type"] = "act"  # a known type whose fields do not fit this checkpoint
    (folder / "config.json").write_text(json.dumps(config))
    other = runner.invoke(app, ["policy", "eval", "--checkpoint", str(folder), "--out", str(tmp_path / "e.parquet"),
                                "--image-size", "32"])
    assert other.exit_code == 2 and "config.json: fields do not fit type 'act'" in other.output
    assert len(other.output.strip().splitlines()) == 1
    config["type"] = POLICY_TYPE
    config["input_features"]["observation.state"]["shape"] = [45]
    (folder / "config.json").write_text(json.dumps(config))
    layout = runner.invoke(app, ["policy", "eval", "--checkpoint", str(folder), "--out", str(tmp_path / "e.parquet"),
                                 "--image-size", "32"])
    assert layout.exit_code == 2 and "input_features.observation.state.shape" in layout.output
    assert not (tmp_path / "e.parquet").exists()


def test_act_is_selectable_and_round_trips(tmp_path):
    """lerobot's ACT behind the same training loop and loader (tiny, 2 steps; not sized for CPU training)."""
    from kintsugi_sim.policy.checkpoint import load_policy
    from kintsugi_sim.policy.data import TrainingData

    n = 12
    g = torch.Generator().manual_seed(0)
    data = TrainingData(scene=torch.randint(0, 255, (n, 3, SIZE, SIZE), dtype=torch.uint8, generator=g),
                        wrist=torch.randint(0, 255, (n, 3, SIZE, SIZE), dtype=torch.uint8, generator=g),
                        state=torch.randn(n, 8, generator=g), action=torch.rand(n, 7, generator=g) * 2 - 1,
                        chunk_index=torch.clamp(torch.arange(n)[:, None] + torch.arange(4)[None], max=n - 1),
                        chunk_is_pad=(torch.arange(n)[:, None] + torch.arange(4)[None]) > n - 1,
                        stats={"observation.state": {"mean": np.zeros(8), "std": np.full(8, 2.0)},
                               "action": {"mean": np.zeros(7), "std": np.ones(7)}}, episodes=1)
    overrides = {"image_size": SIZE, "dim_model": 32, "n_heads": 2, "dim_feedforward": 64, "n_encoder_layers": 1,
                 "n_decoder_layers": 1, "chunk_size": 4, "n_action_steps": 2, "use_vae": False}
    from kintsugi_sim.policy.train import build_policy

    policy = build_policy("act", data, overrides)
    assert policy.config.type == "act" and torch.equal(policy.state_std, torch.full((8,), 2.0))
    loss, _ = policy.forward(data.batch(torch.arange(4)))
    loss.backward()
    policy.save_pretrained(tmp_path / "act")
    loaded = load_policy(tmp_path / "act")
    obs = _obs(2)
    chunk = loaded.predict_action_chunk(obs)
    assert chunk.shape == (2, 4, 7) and torch.equal(chunk, policy.eval().predict_action_chunk(obs))
    assert set(chunk[..., 6].unique().tolist()) <= {-1.0, 1.0}


def test_sim_rollouts_accepts_a_policy_checkpoint(trained, tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_stats.tables import read_table

    result = CliRunner().invoke(app, ["sim", "rollouts", "--policy-checkpoint", str(trained.out_dir), "--batches", "1",
                                      "--envs", "2", "--keep", "all", "--out-dir", str(tmp_path)])
    assert result.exit_code == 0, result.output
    episodes = read_table(tmp_path / "source_episodes.parquet", "episodes")
    snapshots = read_table(tmp_path / "snapshots.parquet", "snapshots")
    assert len(episodes) == 2 and episodes["policy_id"].str.startswith("kintsugi_cnn(").all()
    # keep=all: one snapshot every 10 control steps while the episode runs (steps 0, 10, ...)
    expected = sum(int(np.ceil(n / 10)) for n in episodes["length_steps"])
    assert len(snapshots) == expected and (snapshots["checkpoint_step"] % 10 == 0).all()


@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_disturbed_track_changes_outcomes_and_is_policy_independent(trained, tmp_path):
    """Protocol B disturbed: the schedule applies in eval and in rollouts, only to nominal starts."""
    from dataclasses import replace

    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_sim.disturbances import DisturbanceSchedule
    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts
    from kintsugi_stats.tables import read_table

    starts = nominal_starts(2, eval_seed=7)
    schedule = DisturbanceSchedule(push_step=3, open_step=6, open_steps=4)
    settings = EvalSettings(image_size=SIZE, num_envs=2, eval_seed=7)
    clean = evaluate_policy(trained.policy, starts, settings)
    disturbed = evaluate_policy(trained.policy, starts, replace(settings, disturbances=schedule))
    assert not np.allclose(clean.outcomes["final_cube_x"], disturbed.outcomes["final_cube_x"])
    again = evaluate_policy(trained.policy, starts, replace(settings, num_envs=1, disturbances=schedule))
    pd.testing.assert_frame_equal(disturbed.outcomes, again.outcomes)  # any slot count: the same disturbances
    runner = CliRunner()
    snapshots = tmp_path / "snaps.parquet"
    snapshots.write_bytes(b"")
    bad = runner.invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out", str(tmp_path / "e.parquet"),
                              "--snapshots", str(snapshots), "--track", "disturbed"])
    assert bad.exit_code == 2 and "--track disturbed" in bad.output and not (tmp_path / "e.parquet").exists()
    # the command end to end: the schedule of --disturbance-seed applied, the rows labelled B / disturbed
    out = tmp_path / "disturbed.parquet"
    run = runner.invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out", str(out),
                              "--episodes", "2", "--envs", "2", "--eval-seed", "7", "--protocol", "B",
                              "--track", "disturbed", "--disturbance-seed", "3"])
    assert run.exit_code == 0, run.output
    table = read_table(out, "eval_outcomes")
    assert set(table["track"]) == {"disturbed"} and set(table["protocol"]) == {"B"}
    expected = evaluate_policy(trained.policy, starts, replace(settings, disturbances=DisturbanceSchedule(seed=3)))
    pd.testing.assert_frame_equal(table[list(expected.outcomes.columns)], expected.outcomes, check_exact=True)
    info = json.loads(out.with_name("disturbed_eval_info.json").read_text())
    assert info["provenance"]["seeds"]["disturbance_seed"] == 3
    ok = runner.invoke(app, ["sim", "rollouts", "--policy-checkpoint", str(trained.out_dir), "--batches", "1",
                             "--envs", "2", "--keep", "none", "--disturbed", "--tag", "v0-disturbed",
                             "--out-dir", str(tmp_path / "r")])
    assert ok.exit_code == 0, ok.output
    episodes = read_table(tmp_path / "r" / "source_episodes.parquet", "episodes")
    assert episodes["episode_id"].str.startswith("v0-disturbed-seed0-").all()
    both = runner.invoke(app, ["sim", "rollouts", "--policy-checkpoint", str(trained.out_dir), "--teacher",
                               str(tmp_path / "t.pt"), "--out-dir", str(tmp_path / "x")])
    assert both.exit_code == 2 and "alternatives" in both.output


def test_snapshot_eval_restores_each_state_in_its_own_condition(trained, tmp_path):
    """Protocol G states (shipped frozen set) live in clutter–physics scenes: ``policy eval --snapshots`` on a
    frozen set runs each state in an env of its ``condition_id``, in the set's condition order."""
    from pathlib import Path

    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_sim.policy.frozen_eval import frozen_state_groups
    from kintsugi_stats.frozen_set import read_frozen_set, write_frozen_set
    from kintsugi_stats.tables import read_table

    frozen, record = read_frozen_set(Path(__file__).resolve().parents[1] / "data/protocol_g/frozen_set.parquet")
    order = record["condition_order"]
    picked = pd.concat([frozen[frozen["condition_id"] == order[-1]].head(1),
                        frozen[frozen["condition_id"] == order[0]].head(1)], ignore_index=True)
    path = tmp_path / "frozen.parquet"
    write_frozen_set(picked, path, {"condition_order": order})
    out = tmp_path / "g.parquet"
    result = CliRunner().invoke(app, ["policy", "eval", "--checkpoint", str(trained.out_dir), "--out", str(out),
                                      "--snapshots", str(path), "--envs", "2", "--image-size", str(SIZE),
                                      "--protocol", "G", "--track", "recovery", "--matching", "difficulty"])
    assert result.exit_code == 0, result.output
    table = read_table(out, "eval_outcomes")
    # rows in the set's condition order (order[0] first), each in its own condition
    assert table["condition_id"].tolist() == [order[0], order[-1]]
    assert dict(zip(table["start_id"], table["condition_id"])) == dict(zip(picked["state_id"], picked["condition_id"]))
    assert (table["matching"] == "difficulty").all() and (table["protocol"] == "G").all()
    # the campaign's G units call evaluate_frozen_states directly: the same loop, so the same rows
    from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
    from kintsugi_sim.policy.frozen_eval import evaluate_frozen_states
    from kintsugi_sim.policy.load import load_any_policy

    labels = EvalLabels(protocol="G", track="recovery", variant="V0", matching="difficulty",
                        training_seed=int(table["training_seed"].iloc[0]))
    direct = evaluate_frozen_states(load_any_policy(trained.out_dir), picked,
                                    EvalSettings(image_size=SIZE, num_envs=2),
                                    condition_order=order).labelled(labels).outcomes
    timing = [c for c in table.columns if c.endswith("_s")]
    pd.testing.assert_frame_equal(direct.drop(columns=timing), table.drop(columns=timing), check_dtype=False)
    with pytest.raises(ValueError, match="not in the condition order"):
        frozen_state_groups(picked, condition_order=[order[0]])
    with pytest.raises(ValueError, match="snapshot bytes"):
        frozen_state_groups(picked.drop(columns=["snapshot_bytes"]))
