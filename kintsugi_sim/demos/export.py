"""Write demonstrations into a LeRobotDataset v3 with lerobot's own API, atomically.

:class:`DemoDatasetWriter` wraps ``LeRobotDataset.create / add_frame / save_episode / finalize``.  It writes
into ``<root>.partial`` and renames that folder to ``root`` in :meth:`DemoDatasetWriter.finalize`, so a
dataset folder either is complete or does not exist (an interrupted recording leaves only the
``.partial`` folder, which the next run replaces).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kintsugi_sim.demos.features import (
    ACTION_KEY,
    DONE_KEY,
    FPS,
    SCENE_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    TASK_INSTRUCTION,
    WRIST_KEY,
    dataset_features,
)
from kintsugi_stats.layout import DatasetLayout

__all__ = ["DemoEpisode", "DemoDatasetWriter", "load_dataset", "DEFAULT_REPO_ID"]

DEFAULT_REPO_ID = "kintsugi/franka_lift_demos"


@dataclass
class DemoEpisode:
    """One demonstration in memory.

    Attributes
    ----------
    scene, wrist : ndarray, uint8, shape (T, H, W, 3)
        The two views at every frame (rendered before the frame's action).
    state : ndarray, float32, shape (T, 8)
        VLA state at every frame.
    action : ndarray, float32, shape (T, 7)
        Action label of every frame, in [-1, 1].
    success : ndarray of bool, shape (T,)
        Success right after the frame's action (True on the last frame of a kept demonstration).
    """

    scene: np.ndarray
    wrist: np.ndarray
    state: np.ndarray
    action: np.ndarray
    success: np.ndarray

    def __len__(self) -> int:
        return int(self.state.shape[0])


class DemoDatasetWriter:
    """Incremental, atomic writer of a Kintsugi demonstration dataset.

    Parameters
    ----------
    root : path
        Final dataset folder (must not exist yet unless ``overwrite``).
    image_size : int
        Height = width of both views (pixels).
    repo_id : str
        LeRobot ``repo_id`` recorded in the metadata (no hub access is made).
    overwrite : bool
        Replace an existing dataset at ``root``.
    """

    def __init__(self, root: str | Path, image_size: int, repo_id: str = DEFAULT_REPO_ID,
                 overwrite: bool = False) -> None:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.root = Path(root)
        if self.root.exists() and not overwrite:
            raise FileExistsError(f"dataset folder {self.root} already exists (pass overwrite to replace it)")
        self.partial = self.root.with_name(self.root.name + ".partial")
        shutil.rmtree(self.partial, ignore_errors=True)
        self.partial.parent.mkdir(parents=True, exist_ok=True)
        self.image_size = int(image_size)
        self.dataset = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=dataset_features(image_size),
                                             root=self.partial, robot_type="franka_panda", use_videos=False)
        self.episodes_written = 0

    def add_episode(self, episode: DemoEpisode, task: str = TASK_INSTRUCTION) -> int:
        """Append one demonstration; returns its ``episode_index`` in the dataset."""
        n = len(episode)
        if n < 1:
            raise ValueError("demo episode has no frames")
        expected = (n, self.image_size, self.image_size, 3)
        for name in ("scene", "wrist"):
            if getattr(episode, name).shape != expected:
                raise ValueError(f"demo episode {name} images have shape {getattr(episode, name).shape}, "
                                 f"expected {expected}")
        for t in range(n):
            self.dataset.add_frame({
                SCENE_KEY: episode.scene[t], WRIST_KEY: episode.wrist[t],
                STATE_KEY: episode.state[t].astype(np.float32), ACTION_KEY: episode.action[t].astype(np.float32),
                SUCCESS_KEY: np.array([bool(episode.success[t])]), DONE_KEY: np.array([t == n - 1]),
                "task": task,
            })
        self.dataset.save_episode()
        self.episodes_written += 1
        return self.episodes_written - 1

    def finalize(self) -> Path:
        """Close lerobot's writers and move the finished dataset to ``root``; returns ``root``."""
        if self.episodes_written == 0:
            raise ValueError(f"no demonstration was written to {self.root}")
        self.dataset.finalize()
        images = self.partial / "images"  # lerobot's temporary PNG folders, empty once embedded in parquet
        if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
            shutil.rmtree(images)
        if self.root.exists():
            shutil.rmtree(self.root)
        os.replace(self.partial, self.root)
        return self.root


def load_dataset(root: str | Path, delta_timestamps: dict | None = None, repo_id: str | None = None):
    """Open a dataset folder through ``LeRobotDataset(repo_id, root=...)`` (offline; never downloads).

    Raises
    ------
    FileNotFoundError
        If ``root`` or its ``meta/info.json`` is missing.
    """
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    info = DatasetLayout(root).info
    if not info.is_file():
        raise FileNotFoundError(f"{root}: not a LeRobot dataset (no {info.relative_to(root)})")
    try:
        json.loads(info.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{info}: malformed JSON ({err.msg} at line {err.lineno})") from None
    return LeRobotDataset(repo_id or DEFAULT_REPO_ID, root=root, delta_timestamps=delta_timestamps)
