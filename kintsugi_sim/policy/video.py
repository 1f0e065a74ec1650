"""Rollout videos: both camera views side by side with a banner (env clock, outcome), written as MP4.

Frames are the views the policy sees, at the rendered resolution (e.g. 96 × 96 each): a frame is the
scene view, the wrist view, and a 16-pixel banner below them with the episode clock (``step N``: control
steps on the task's 250-step clock) on the left and the outcome on the right — ``success`` in green or the failure
mode (:func:`kintsugi_sim.policy.evaluate.classify_failure`) in red.  Videos are H.264 in MP4 (``yuv420p``,
plays in browsers) through PyAV, at the control rate (50 frames per second: one frame per control step).

:func:`record_episodes` reruns the first evaluation batches of a start set with an env that renders the
recorded slots after every step (:class:`RecordingEnv`); the batches are those of
:func:`~kintsugi_sim.policy.evaluate.evaluate_policy` (same slots, same batch composition), so the recorded
rows are the evaluation's own rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kintsugi_sim.policy.evaluate import evaluate_policy
from kintsugi_stats.protocol import WARMUP_STEPS

__all__ = ["BANNER_PX", "RecordedEpisode", "RecordingEnv", "VideoInfo", "compose_frame", "probe_video",
           "record_episodes", "write_episode_videos", "write_mp4", "write_rollout_video"]

BANNER_PX = 16
VIDEO_FPS = 50
_SUCCESS_RGB = (60, 200, 90)
_FAILURE_RGB = (235, 70, 60)
_TEXT_RGB = (235, 235, 235)
_BANNER_RGB = (24, 24, 24)


def _font():
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=10)
    except TypeError:  # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def compose_frame(scene: np.ndarray, wrist: np.ndarray, *, clock: int, outcome: str, success: bool) -> np.ndarray:
    """One video frame: ``scene | wrist`` above a banner with ``step <clock>`` and ``outcome``.

    Parameters
    ----------
    scene, wrist : ndarray, uint8, shape (H, W, 3)
        The two views (same shape).
    clock : int
        Episode clock (control steps) shown on the left.
    outcome : str
        Text on the right (``"success"`` or a failure mode), green when ``success`` else red.

    Returns
    -------
    ndarray, uint8, shape (H + 16, 2 W, 3), with both sides padded up to even numbers (H.264 needs them).
    """
    from PIL import Image, ImageDraw

    scene, wrist = np.asarray(scene), np.asarray(wrist)
    if scene.ndim != 3 or scene.shape[2] != 3 or scene.shape != wrist.shape:
        raise ValueError(f"scene and wrist must be (H, W, 3) of the same shape, got {scene.shape} and {wrist.shape}")
    if scene.dtype != np.uint8 or wrist.dtype != np.uint8:
        raise ValueError(f"views must be uint8, got {scene.dtype} and {wrist.dtype}")
    h, w = scene.shape[:2]
    height, width = h + BANNER_PX + (h + BANNER_PX) % 2, 2 * w
    canvas = np.zeros((height, width, 3), dtype=np.uint8)
    canvas[:] = _BANNER_RGB
    canvas[:h, :w], canvas[:h, w:] = scene, wrist
    image = Image.fromarray(canvas)
    draw = ImageDraw.Draw(image)
    font = _font()
    top = h + 2
    draw.text((3, top), f"step {int(clock)}", fill=_TEXT_RGB, font=font)
    text_width = draw.textlength(outcome, font=font)
    draw.text((width - 3 - text_width, top), outcome, fill=_SUCCESS_RGB if success else _FAILURE_RGB, font=font)
    return np.asarray(image)


def write_mp4(path: str | Path, frames, fps: int = VIDEO_FPS, crf: int = 26) -> Path:
    """Encode ``frames`` (iterable of uint8 (H, W, 3), H and W even, all the same size) as H.264 MP4.

    ``crf`` is x264's constant rate factor (lower = larger, sharper).  Single-threaded x264, so the same
    frames give the same bytes.  Written to ``path.tmp`` and renamed.
    """
    import av

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    count = 0
    with av.open(str(tmp), mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
        stream = None
        for frame in frames:
            frame = np.ascontiguousarray(frame)
            if stream is None:
                if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8 or frame.shape[0] % 2 or frame.shape[1] % 2:
                    raise ValueError(f"frames must be uint8 (H, W, 3) with even H and W, got {frame.dtype} {frame.shape}")
                stream = container.add_stream("libx264", rate=int(fps))
                stream.height, stream.width = frame.shape[:2]
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(int(crf)), "preset": "medium", "threads": "1"}
                size = frame.shape
            elif frame.shape != size:
                raise ValueError(f"frame {count} has shape {frame.shape}, the first had {size}")
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
            count += 1
        if stream is None:
            raise ValueError("no frames to write")
        container.mux(stream.encode(None))
    tmp.replace(path)
    return path


@dataclass(frozen=True)
class VideoInfo:
    """What a decoder reads back from a video file: frame count, size (pixels), rate, codec name."""

    frames: int
    width: int
    height: int
    fps: float
    codec: str


def probe_video(path: str | Path, decode: bool = True) -> VideoInfo:
    """Open ``path`` with PyAV; ``decode=True`` counts the frames by decoding all of them."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = sum(1 for _ in container.decode(stream)) if decode else int(stream.frames)
        return VideoInfo(frames=frames, width=int(stream.codec_context.width), height=int(stream.codec_context.height),
                         fps=float(stream.average_rate), codec=str(stream.codec_context.name))


def write_rollout_video(path: str | Path, scene: np.ndarray, wrist: np.ndarray, clock, *, success: bool,
                        outcome: str, fps: int = VIDEO_FPS) -> Path:
    """MP4 of one episode: ``scene`` / ``wrist`` (T, H, W, 3) uint8 views and their (T,) episode clocks."""
    scene, wrist, clock = np.asarray(scene), np.asarray(wrist), np.asarray(clock).reshape(-1)
    if scene.ndim != 4 or scene.shape != wrist.shape or len(clock) != len(scene):
        raise ValueError(f"scene {scene.shape}, wrist {wrist.shape} and clock ({len(clock)},) must be (T, H, W, 3), "
                         f"(T, H, W, 3) and (T,)")
    frames = (compose_frame(s, w, clock=int(t), outcome=outcome, success=success)
              for s, w, t in zip(scene, wrist, clock))
    return write_mp4(path, frames, fps=fps)


@dataclass
class _Track:
    scene: list = field(default_factory=list)
    wrist: list = field(default_factory=list)
    clock: list = field(default_factory=list)


class RecordingEnv:
    """A :class:`~kintsugi_sim.task.env.LiftEnv` that renders the first ``count`` episodes after every change.

    Episodes are numbered in the order their slots are reset or restored (the job order of
    :func:`~kintsugi_sim.policy.evaluate.evaluate_policy`); a recorded slot is rendered after its reset /
    restore, after warm-up and after every step.  Everything else is the wrapped env's.
    """

    def __init__(self, env, count: int) -> None:
        if count < 0:
            raise ValueError(f"count must be >= 0, got {count}")
        self._env = env
        self.count = int(count)
        self.tracks: list[_Track] = []
        self._started = 0
        self._recording: dict[int, _Track] = {}

    def __getattr__(self, name: str):
        return getattr(self._env, name)

    def _slots(self, slots) -> list[int]:
        return list(range(self._env.num_envs)) if slots is None else [int(s) for s in np.asarray(slots).reshape(-1)]

    def _begin(self, slots: list[int]) -> None:
        for slot in slots:
            self._recording.pop(slot, None)
            if self._started < self.count:
                self._recording[slot] = _Track()
                self.tracks.append(self._recording[slot])
            self._started += 1
        self._capture(slots)

    def _capture(self, slots: list[int]) -> None:
        recorded = [s for s in slots if s in self._recording]
        if not recorded:
            return
        images = self._env.render(recorded)
        for k, slot in enumerate(recorded):
            track = self._recording[slot]
            track.scene.append(images["scene"][k])
            track.wrist.append(images["wrist"][k])
            track.clock.append(int(self._env.episode_step[slot]))

    def reset(self, seeds=None, slots=None):
        out = self._env.reset(seeds=seeds, slots=slots)
        self._begin(self._slots(slots))
        return out

    def restore(self, slot: int, snapshot, verify: bool = True) -> None:
        self._env.restore(slot, snapshot, verify=verify)
        self._begin([int(slot)])

    def warm_up(self, slots, n_steps: int = WARMUP_STEPS):
        out = self._env.warm_up(slots, n_steps)
        self._capture(self._slots(slots))
        return out

    def step(self, actions, slots=None):
        result = self._env.step(actions, slots=slots)
        self._capture(self._slots(slots))
        return result


@dataclass(frozen=True)
class RecordedEpisode:
    """One recorded attempt: its ``eval_outcomes`` row and views (T, H, W, 3) uint8 with clocks (T,)."""

    row: dict
    scene: np.ndarray
    wrist: np.ndarray
    clock: np.ndarray

    @property
    def outcome(self) -> str:
        """``success`` or the failure mode (the termination code when the row has none)."""
        if bool(self.row["success"]):
            return "success"
        return str(self.row.get("failure_mode") or self.row["termination"])


def record_episodes(policy, starts, settings, *, count: int) -> list[RecordedEpisode]:
    """Evaluate the first ``count`` attempts of ``starts`` again, rendering them after every step.

    ``starts`` and ``settings`` (an :class:`~kintsugi_sim.policy.eval_settings.EvalSettings`) are those of the
    evaluation; the batches holding the first ``count`` jobs are rerun whole, so rows (unlabelled) and
    trajectories are the evaluation's.

    Returns
    -------
    list of RecordedEpisode
        ``min(count, len(starts) * attempts)`` episodes in job order.
    """
    jobs = len(starts) * settings.attempts
    count = min(int(count), jobs)
    if count < 1:
        return []
    env = RecordingEnv(settings.make_env(starts), count)
    try:
        result = evaluate_policy(policy, starts, settings, batch_indices=range(math.ceil(count / env.num_envs)),
                                 env=env)
    finally:
        env.close()
    rows = result.outcomes.iloc[:count].to_dict("records")
    return [RecordedEpisode(row=row, scene=np.stack(track.scene), wrist=np.stack(track.wrist),
                            clock=np.asarray(track.clock, dtype=np.int64))
            for row, track in zip(rows, env.tracks)]


def write_episode_videos(episodes: list[RecordedEpisode], folder: str | Path, *, first_index: int = 0,
                         fps: int = VIDEO_FPS) -> list[Path]:
    """``folder/episode_<ix>.mp4`` per recorded episode (``ix`` from ``first_index``, three digits)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return [write_rollout_video(folder / f"episode_{first_index + k:03d}.mp4", e.scene, e.wrist, e.clock,
                                success=bool(e.row["success"]), outcome=e.outcome, fps=fps)
            for k, e in enumerate(episodes)]
