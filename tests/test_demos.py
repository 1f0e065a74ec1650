"""Demo recording, LeRobot export / reload and dataset QA with one planted defect per check (tiny data)."""

from __future__ import annotations

import functools
import os

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("lerobot")
pytest.importorskip("mujoco")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from kintsugi_sim.demos.export import DemoDatasetWriter, DemoEpisode, load_dataset  # noqa: E402
from kintsugi_sim.demos.features import (  # noqa: E402
    ACTION_KEY,
    FPS,
    SCENE_KEY,
    STATE_KEY,
    TASK_INSTRUCTION,
    WRIST_KEY,
    dataset_features,
)
from kintsugi_sim.demos.qa import CHECKS, run_qa  # noqa: E402
from kintsugi_sim.demos.record import record_demos  # noqa: E402
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_sim.demos.strip import strip_hold_frames  # noqa: E402
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_stats.tables import read_table, write_table  # noqa: E402

SIZE = 32


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Three scripted-expert demos at 32x32 (noise executed, noise-free labels)."""
    root = tmp_path_factory.mktemp("demos") / "ds"
    result = record_demos(functools.partial(ScriptedExpert, noise_std=0.2),
                          functools.partial(ScriptedExpert, noise_std=0.0), 3, root,
                          DemoRecordingSettings(num_envs=3, seed=5, image_size=SIZE, hold_steps=0))
    write_table(result.manifest, root / "demo_manifest.parquet", "demo_manifest")
    write_table(result.episodes, root / "episodes.parquet", "episodes")
    return result


def _episode_from(dataset, index: int) -> DemoEpisode:
    hf = dataset.hf_dataset.with_format("numpy")
    rows = np.flatnonzero(np.asarray(hf["episode_index"]) == index)
    chunk = hf[int(rows[0]):int(rows[-1]) + 1]
    return DemoEpisode(scene=chunk[SCENE_KEY], wrist=chunk[WRIST_KEY], state=chunk[STATE_KEY],
                       action=chunk[ACTION_KEY], success=np.asarray(chunk["next.success"]).reshape(-1))


def test_recording_keeps_successes_and_tables_agree(recorded):
    ep, manifest = recorded.episodes, recorded.manifest
    assert len(manifest) == 3 and ep["success"].sum() >= 3
    kept = ep[ep["dataset_episode_index"] >= 0]
    assert kept["success"].all()
    assert sorted(manifest["dataset_episode_index"]) == [0, 1, 2]
    merged = manifest.merge(kept, left_on="source_episode_id", right_on="episode_id")
    # A demo's frames are its control steps: one frame per executed action up to the success step.
    assert (merged["n_frames"] == merged["length_steps"]).all()
    read_table(recorded.dataset_root / "demo_manifest.parquet", "demo_manifest")


def test_export_reloads_through_lerobot_with_action_chunks(recorded):
    chunk = 10
    ds = load_dataset(recorded.dataset_root, delta_timestamps={ACTION_KEY: [i / FPS for i in range(chunk)]})
    assert ds.num_episodes == 3 and ds.fps == FPS
    assert ds.num_frames == int(recorded.manifest["n_frames"].sum())
    item = ds[0]
    assert tuple(item[SCENE_KEY].shape) == (3, SIZE, SIZE) and tuple(item[WRIST_KEY].shape) == (3, SIZE, SIZE)
    assert tuple(item[STATE_KEY].shape) == (8,) and tuple(item[ACTION_KEY].shape) == (chunk, 7)
    assert item["task"] == TASK_INSTRUCTION
    # The chunk at frame t is frames t..t+9 of the same episode (lerobot's delta_timestamps semantics).
    flat = load_dataset(recorded.dataset_root)
    np.testing.assert_allclose(item[ACTION_KEY].numpy(), np.stack([flat[i][ACTION_KEY].numpy() for i in range(chunk)]))
    last = int(recorded.manifest.sort_values("dataset_episode_index")["n_frames"].iloc[0]) - 1
    padded = ds[last]
    assert padded["action_is_pad"][1:].all() and not padded["action_is_pad"][0]
    # Labels are the noise-free expert action: actions in the box, gripper binary.
    actions = np.asarray(flat.hf_dataset.with_format("numpy")[ACTION_KEY])
    assert np.all(np.abs(actions) <= 1.0) and set(np.unique(actions[:, 6])) <= {-1.0, 1.0}


def test_qa_passes_on_recorded_dataset(recorded):
    report = run_qa(recorded.dataset_root)
    assert report.passed, report.failures()
    assert list(report.table["check"]) == list(CHECKS)


def _write(root, episodes, features=None, extra=None, timestamps=None):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = dict(features or dataset_features(SIZE))
    ds = LeRobotDataset.create("test/defect", fps=FPS, features=feats, root=root, use_videos=False)
    for ep in episodes:
        n = len(ep)
        for t in range(n):
            frame = {SCENE_KEY: ep.scene[t], WRIST_KEY: ep.wrist[t], STATE_KEY: ep.state[t].astype(np.float32),
                     ACTION_KEY: ep.action[t].astype(np.float32), "next.success": np.array([bool(ep.success[t])]),
                     "next.done": np.array([t == n - 1]), "task": TASK_INSTRUCTION}
            if extra:
                frame.update({k: v for k, v in extra.items()})
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    if timestamps is not None:  # lerobot's add_frame takes no timestamp: plant it in the data parquet
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = next((root / "data").rglob("*.parquet"))
        table = pq.read_table(path)
        stamps = table.column("timestamp").to_numpy().copy()
        first = np.flatnonzero(table.column("episode_index").to_numpy() == 0)
        stamps[first] = timestamps
        column = table.schema.get_field_index("timestamp")
        table = table.set_column(column, "timestamp", pa.array(stamps.astype(np.float32)))
        pq.write_table(table, path)
    return root


@pytest.fixture(scope="module")
def clean_episodes(recorded):
    ds = load_dataset(recorded.dataset_root)
    return [_episode_from(ds, i) for i in range(3)]


def _manifest_for(episodes) -> pd.DataFrame:
    return pd.DataFrame({"demo_id": [f"d{i}" for i in range(len(episodes))], "variant": "V0",
                         "source_episode_id": [f"e{i}" for i in range(len(episodes))],
                         "start_state_id": "s", "start_step": 0, "depth": np.nan, "source_tag": "nominal",
                         "difficulty_bin": None, "n_frames": [len(e) for e in episodes], "sim_steps": 1, "seed": 0,
                         "split": "train", "dataset_episode_index": range(len(episodes))})


def _qa(tmp_path, episodes, manifest=None, **kwargs):
    root = _write(tmp_path / "ds", episodes, **kwargs)
    path = tmp_path / "manifest.parquet"
    write_table(manifest if manifest is not None else _manifest_for(episodes), path, "demo_manifest")
    return run_qa(root, path)


def _only_failure(report):
    failed = [r for r in report.results if not r.passed]
    assert len(failed) == 1, report.failures()
    return failed[0]


def _copy(ep: DemoEpisode) -> DemoEpisode:
    return DemoEpisode(ep.scene.copy(), ep.wrist.copy(), ep.state.copy(), ep.action.copy(), ep.success.copy())


def test_planted_wrist_equals_scene(tmp_path, clean_episodes):
    bad = _copy(clean_episodes[1])
    bad.wrist[4] = bad.scene[4]
    failure = _only_failure(_qa(tmp_path, [clean_episodes[0], bad, clean_episodes[2]]))
    assert (failure.check, failure.episode, failure.frame) == ("views_distinct", 1, 4)


def test_planted_stale_wrist_frame(tmp_path, clean_episodes):
    bad = _copy(clean_episodes[2])
    bad.wrist[7] = bad.wrist[6]  # the wrist camera dropped a frame; the scene moved on
    failure = _only_failure(_qa(tmp_path, [clean_episodes[0], clean_episodes[1], bad]))
    assert (failure.check, failure.episode, failure.frame) == ("views_synchronized", 2, 7)


def test_planted_timestamp_gap(tmp_path, clean_episodes):
    n = len(clean_episodes[0])
    stamps = np.arange(n) / FPS
    stamps[5:] += 1.0 / FPS  # one frame missing in the timeline
    report = _qa(tmp_path, clean_episodes, timestamps=stamps)
    failure = _only_failure(report)
    assert (failure.check, failure.episode, failure.frame) == ("views_synchronized", 0, 5)


def test_planted_episode_not_ending_at_success(tmp_path, clean_episodes):
    bad = _copy(clean_episodes[0])
    bad.success[-1] = False
    failure = _only_failure(_qa(tmp_path, [bad] + clean_episodes[1:]))
    assert (failure.check, failure.episode, failure.frame) == ("ends_at_success", 0, len(bad) - 1)


def test_hold_frames_record_the_expert_settling_and_end_at_success(tmp_path):
    """hold_steps > 0: frames continue after the first success and are cut at the last success."""
    hold = 4
    result = record_demos(functools.partial(ScriptedExpert, noise_std=0.2),
                          functools.partial(ScriptedExpert, noise_std=0.0), 2, tmp_path / "ds",
                          DemoRecordingSettings(num_envs=2, seed=5, image_size=SIZE, hold_steps=hold))
    write_table(result.manifest, result.dataset_root / "demo_manifest.parquet", "demo_manifest")
    kept = result.episodes[result.episodes["dataset_episode_index"] >= 0].drop(columns="dataset_episode_index")
    merged = result.manifest.merge(kept, left_on="source_episode_id", right_on="episode_id")
    # The task (and its episodes-table row) still ends at the first success; the demo runs past it.
    assert (merged["termination"] == "success").all()
    assert merged["hold_frames"].between(0, hold).all() and merged["hold_frames"].sum() > 0
    assert (merged["n_frames"] == merged["length_steps"] + merged["hold_frames"]).all()
    ds = load_dataset(result.dataset_root)
    for _, row in merged.iterrows():
        success = _episode_from(ds, int(row["dataset_episode_index"])).success
        assert success[-1] and np.argmax(success) == len(success) - 1 - row["hold_frames"]
    assert run_qa(result.dataset_root).passed
    # The ablation copy: the same demos cut at their first success, otherwise identical frames.
    stripped = strip_hold_frames(result.dataset_root, tmp_path / "stripped")
    assert run_qa(stripped).passed
    short = read_table(stripped / "demo_manifest.parquet", "demo_manifest")
    assert (short["hold_frames"] == 0).all()
    assert (short["n_frames"].to_numpy() == result.manifest["n_frames"].to_numpy()
            - result.manifest["hold_frames"].to_numpy()).all()
    cut = load_dataset(stripped)
    for index, n in zip(short["dataset_episode_index"], short["n_frames"]):
        a, b = _episode_from(ds, int(index)), _episode_from(cut, int(index))
        assert len(b) == n and b.success[-1] and not b.success[:-1].any()
        np.testing.assert_array_equal(a.scene[:n], b.scene)
        np.testing.assert_array_equal(a.action[:n], b.action)


def test_planted_hold_frames_mismatch(tmp_path, clean_episodes):
    bad = _copy(clean_episodes[1])
    bad.success[-3:] = True  # success two frames before the end ...
    manifest = _manifest_for([clean_episodes[0], bad, clean_episodes[2]])
    manifest["hold_frames"] = [0, 1, 0]  # ... but the manifest says one hold frame
    failure = _only_failure(_qa(tmp_path, [clean_episodes[0], bad, clean_episodes[2]], manifest=manifest))
    assert (failure.check, failure.episode, failure.frame) == ("ends_at_success", 1, len(bad) - 3)
    manifest["hold_frames"] = [0, 2, 0]
    assert _qa(tmp_path / "ok", [clean_episodes[0], bad, clean_episodes[2]], manifest=manifest).passed


def test_planted_privileged_key(tmp_path, clean_episodes):
    features = dict(dataset_features(SIZE))
    features["observation.environment_state"] = {"dtype": "float32", "shape": (45,), "names": None}
    report = _qa(tmp_path, clean_episodes, features=features,
                 extra={"observation.environment_state": np.zeros(45, dtype=np.float32)})
    failure = _only_failure(report)
    assert failure.check == "no_privileged_keys" and "observation.environment_state" in failure.detail


def test_planted_action_out_of_range_and_nan(tmp_path, clean_episodes):
    bad = _copy(clean_episodes[1])
    bad.action[3, 2] = 1.5
    failure = _only_failure(_qa(tmp_path, [clean_episodes[0], bad, clean_episodes[2]]))
    assert (failure.check, failure.episode, failure.frame) == ("actions_valid", 1, 3)
    bad.action[3, 2] = np.nan
    failure = _only_failure(_qa(tmp_path / "nan", [clean_episodes[0], bad, clean_episodes[2]]))
    assert (failure.check, failure.episode, failure.frame) == ("actions_valid", 1, 3)


def test_planted_manifest_mismatch(tmp_path, clean_episodes):
    manifest = _manifest_for(clean_episodes)
    manifest.loc[2, "n_frames"] += 1
    failure = _only_failure(_qa(tmp_path, clean_episodes, manifest=manifest))
    assert (failure.check, failure.episode) == ("manifest_consistent", 2)
    failure = _only_failure(_qa(tmp_path / "short", clean_episodes, manifest=manifest.iloc[:2]))
    assert (failure.check, failure.episode) == ("manifest_consistent", 2)


def test_writer_is_atomic_and_refuses_existing(tmp_path, clean_episodes):
    root = tmp_path / "atomic"
    writer = DemoDatasetWriter(root, SIZE)
    writer.add_episode(clean_episodes[0])
    assert not root.exists() and writer.partial.exists()  # nothing at the final path until finalize
    writer.finalize()
    assert root.exists() and not writer.partial.exists()
    with pytest.raises(FileExistsError, match="already exists"):
        DemoDatasetWriter(root, SIZE)


def test_cli_qa_exit_codes(tmp_path, recorded, clean_episodes):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    ok = runner.invoke(app, ["demos", "qa", str(recorded.dataset_root)])
    assert ok.exit_code == 0, ok.output
    assert "all 6 checks passed" in ok.output
    bad = _copy(clean_episodes[0])
    bad.success[-1] = False
    root = _write(tmp_path / "bad", [bad])
    write_table(_manifest_for([bad]), root / "demo_manifest.parquet", "demo_manifest")
    failed = runner.invoke(app, ["demos", "qa", str(root)])
    assert failed.exit_code == 1
    assert "ends_at_success: episode 0, frame" in failed.output
    missing = runner.invoke(app, ["demos", "qa", str(tmp_path / "nope")])
    assert missing.exit_code == 2 and "DATASET" in missing.output and "nope" in missing.output


def test_cli_strip_hold(tmp_path, recorded):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    out = tmp_path / "cut"
    ok = runner.invoke(app, ["demos", "strip-hold", str(recorded.dataset_root), "--out", str(out)])
    assert ok.exit_code == 0, ok.output
    assert run_qa(out).passed
    again = runner.invoke(app, ["demos", "strip-hold", str(recorded.dataset_root), "--out", str(out)])
    assert again.exit_code == 2 and "already exists" in again.output
    missing = runner.invoke(app, ["demos", "strip-hold", str(tmp_path / "nope"), "--out", str(tmp_path / "x")])
    assert missing.exit_code == 2 and "nope" in missing.output and not (tmp_path / "x").exists()
