"""Rollout videos: synthetic frames round-trip through MP4 (frame count, size, both views side by side, the
outcome colour and the clock in the banner); a recorded evaluation rerun gives the evaluation's own rows."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("av")

from kintsugi_sim.policy.video import BANNER_PX, compose_frame, probe_video, write_mp4, write_rollout_video  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCENE_RGB, WRIST_RGB = (200, 40, 40), (40, 40, 200)


def _views(frames: int, size: int = 96):
    scene = np.empty((frames, size, size, 3), dtype=np.uint8)
    wrist = np.empty_like(scene)
    scene[:], wrist[:] = SCENE_RGB, WRIST_RGB
    return scene, wrist


def _decode(path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as container:
        return [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]


def _has_colour(pixels: np.ndarray, rgb, tol: int = 60) -> bool:
    return bool((np.abs(pixels.reshape(-1, 3).astype(int) - np.array(rgb)).max(axis=1) < tol).any())


@pytest.mark.parametrize("success, outcome, colour", [(True, "success", (60, 200, 90)), (False, "dropped", (235, 70, 60))])
def test_synthetic_episode_round_trips_through_mp4(tmp_path, success, outcome, colour):
    scene, wrist = _views(12)
    path = write_rollout_video(tmp_path / "ep.mp4", scene, wrist, np.arange(40, 52), success=success, outcome=outcome)
    info = probe_video(path)
    assert (info.frames, info.width, info.height, info.codec) == (12, 192, 96 + BANNER_PX, "h264")
    assert info.fps == pytest.approx(50.0)
    frames = _decode(path)
    assert len(frames) == 12 and frames[0].shape == (112, 192, 3)
    first = frames[0].astype(int)
    # scene on the left, wrist on the right (lossy H.264: within a few levels away from the seam)
    assert np.abs(first[8:88, 8:88] - SCENE_RGB).mean() < 6
    assert np.abs(first[8:88, 104:184] - WRIST_RGB).mean() < 6
    banner = frames[0][96:]
    assert _has_colour(banner[:, 96:], colour)  # outcome on the right, in its colour
    assert not _has_colour(banner[:, :96], colour)  # the clock on the left is grey text
    assert np.abs(frames[0][96:, :60].astype(int) - frames[-1][96:, :60]).max() > 40  # "step 40" vs "step 51"


def test_frame_layout_and_bad_input():
    scene, wrist = _views(1, size=47)
    frame = compose_frame(scene[0], wrist[0], clock=3, outcome="slipped", success=False)
    assert frame.shape == (47 + BANNER_PX + 1, 94, 3)  # padded to even height for yuv420p
    with pytest.raises(ValueError, match="same shape"):
        compose_frame(scene[0], wrist[0][:10], clock=0, outcome="x", success=True)
    with pytest.raises(ValueError, match="uint8"):
        compose_frame(scene[0].astype(float), wrist[0], clock=0, outcome="x", success=True)


def test_write_mp4_refuses_bad_frames(tmp_path):
    with pytest.raises(ValueError, match="no frames"):
        write_mp4(tmp_path / "a.mp4", [])
    with pytest.raises(ValueError, match="even H and W"):
        write_mp4(tmp_path / "b.mp4", [np.zeros((11, 20, 3), np.uint8)])
    with pytest.raises(ValueError, match="frame 1 has shape"):
        write_mp4(tmp_path / "c.mp4", [np.zeros((10, 20, 3), np.uint8), np.zeros((12, 20, 3), np.uint8)])
    scene, wrist = _views(3)
    with pytest.raises(ValueError, match="clock"):
        write_rollout_video(tmp_path / "d.mp4", scene, wrist, [0, 1], success=True, outcome="success")
    assert not (tmp_path / "a.mp4").exists() and not (tmp_path / "d.mp4").exists()


@pytest.mark.slow
@pytest.mark.render
def test_recorded_rerun_is_the_evaluation_and_has_a_frame_per_step():
    """Recording the first of two starts (one 2-slot batch) gives evaluate_policy's row, steps + 1 frames
    (reset and every step), the env clock 0..steps, and only that episode."""
    pytest.importorskip("mujoco")
    pytest.importorskip("lerobot")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    from kintsugi_sim.policy.eval_settings import EvalSettings
    from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts
    from kintsugi_sim.policy.load import load_any_policy
    from kintsugi_sim.policy.video import record_episodes

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        policy = load_any_policy(REPO / "data" / "vla" / "v0_s42")
        starts = nominal_starts(2, 2026)
        settings = EvalSettings(image_size=96, num_envs=2, eval_seed=2026)
        recorded = record_episodes(policy, starts, settings, count=1)
        reference = evaluate_policy(policy, starts, settings).outcomes
    finally:
        torch.set_num_threads(threads)
    assert len(recorded) == 1
    episode, row = recorded[0], reference.iloc[0]
    for column in ("start_id", "eval_seed", "success", "steps", "termination", "failure_mode"):
        assert episode.row[column] == row[column], column
    steps = int(row["steps"])
    assert episode.scene.shape == episode.wrist.shape == (steps + 1, 96, 96, 3)
    np.testing.assert_array_equal(episode.clock, np.arange(steps + 1))
    assert np.abs(episode.scene[0].astype(int) - episode.scene[-1]).mean() > 1  # the robot moved
