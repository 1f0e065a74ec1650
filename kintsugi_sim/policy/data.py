"""Training data of a demonstration dataset, decoded once into memory.

The dataset is read through lerobot (``LeRobotDataset(repo_id, root=...).hf_dataset``); the images are
decoded once and resized to the policy's input sizes, so a training step is pure tensor indexing — decoding
PNGs per sample would cost more than the optimizer step on a CPU.  Action chunks use the same convention as
lerobot's ``delta_timestamps`` for ``action``: frames t … t+K−1 of the same episode, padded past its end by
repeating the last action, with ``action_is_pad`` marking the padding.

A run may train on a subset of a dataset's episodes (``episodes``: the ``episode_index`` values to keep),
which is how a matched training manifest (:mod:`kintsugi_stats.training_manifest`) selects recovery
demonstrations without copying them into a dataset of their own.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from kintsugi_sim.demos.export import load_dataset
from kintsugi_sim.demos.features import ACTION_KEY, SCENE_KEY, STATE_KEY, WRIST_KEY
from kintsugi_stats.layout import DatasetLayout

__all__ = ["TrainingData", "load_training_data", "load_training_datasets", "dataset_hash", "episode_selection"]

_DECODE_CHUNK = 1024


@dataclass
class TrainingData:
    """All frames of a dataset in memory.

    Attributes
    ----------
    scene, wrist : Tensor, uint8, shape (N, 3, S, S)
        Views resized to the policy's sizes.
    state : Tensor, float32, shape (N, 8)
    chunk_index : Tensor, int64, shape (N, K)
        Frame indices of the action chunk starting at each frame (clamped to the episode's last frame).
    chunk_is_pad : Tensor, bool, shape (N, K)
    action : Tensor, float32, shape (N, 7)
    stats : dict
        ``{"observation.state": {"mean", "std"}, "action": {"mean", "std"}}`` over all frames (the same
        quantities as lerobot's ``meta.stats``, recomputed so that several datasets can be joined).
    episodes : int
    """

    scene: torch.Tensor
    wrist: torch.Tensor
    state: torch.Tensor
    action: torch.Tensor
    chunk_index: torch.Tensor
    chunk_is_pad: torch.Tensor
    stats: dict
    episodes: int

    def __len__(self) -> int:
        return int(self.state.shape[0])

    def batch(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """A lerobot-style batch of the frames ``index`` (B,)."""
        chunk = self.chunk_index[index]
        return {SCENE_KEY: self.scene[index], WRIST_KEY: self.wrist[index], STATE_KEY: self.state[index],
                ACTION_KEY: self.action[chunk], "action_is_pad": self.chunk_is_pad[index]}


def dataset_hash(root: str | Path) -> str:
    """SHA-256 over the dataset's ``meta/info.json`` and data parquet files (path-sorted), hex."""
    root = Path(root)
    digest = hashlib.sha256()
    dataset = DatasetLayout(root)
    files = [dataset.info, *dataset.data_files]
    for path in files:
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _resize(images: np.ndarray, size: int | None) -> torch.Tensor:
    tensor = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2)
    if size is None or (tensor.shape[-1] == size and tensor.shape[-2] == size):
        return tensor.contiguous()
    # The same resize the policy applies to larger inputs at inference (float [0, 1], bilinear, antialias).
    out = F.interpolate(tensor.float() / 255.0, size=(size, size), mode="bilinear", antialias=True,
                        align_corners=False)
    return (out * 255.0).round().clamp(0, 255).to(torch.uint8)


def episode_selection(episodes) -> np.ndarray | None:
    """Sorted unique ``episode_index`` values of a selection (``None`` keeps ``None``: every episode).

    Raises
    ------
    ValueError
        An empty selection or a negative / non-integer index.
    """
    if episodes is None:
        return None
    values = np.asarray(list(episodes))
    if values.size == 0:
        raise ValueError("episode selection is empty (pass None to train on every episode)")
    if not np.issubdtype(values.dtype, np.integer) or (values < 0).any():
        raise ValueError(f"episode selection must hold non-negative integer episode_index values, got "
                         f"{values[:5].tolist()}")
    return np.unique(values.astype(np.int64))


def load_training_data(root: str | Path, chunk_size: int, scene_size: int | None, wrist_size: int | None,
                       progress: bool = False, episodes=None) -> TrainingData:
    """Decode the dataset at ``root`` into a :class:`TrainingData` (see module docstring).

    ``scene_size`` / ``wrist_size`` of ``None`` keep that view at the dataset's resolution.  ``episodes``
    (sequence of ``episode_index``, optional) keeps only those episodes; an index the dataset does not hold
    raises ``ValueError`` naming it.
    """
    dataset = load_dataset(root)
    missing = [k for k in (SCENE_KEY, WRIST_KEY, STATE_KEY, ACTION_KEY) if k not in dataset.meta.features]
    if missing:
        raise ValueError(f"{root}: dataset has no feature(s) {missing}")
    hf = dataset.hf_dataset
    wanted = episode_selection(episodes)
    if wanted is not None:
        all_episodes = np.asarray(hf.with_format("numpy", columns=["episode_index"])[:]["episode_index"])
        absent = np.setdiff1d(wanted, all_episodes)
        if absent.size:
            raise ValueError(f"{root}: episode_index {absent[:5].tolist()} not in the dataset (it holds "
                             f"{np.unique(all_episodes).size} episodes)")
        hf = hf.select(np.flatnonzero(np.isin(all_episodes, wanted)).tolist())
    n = len(hf)
    table = hf.with_format("numpy", columns=[STATE_KEY, ACTION_KEY, "episode_index", "frame_index"])[:]
    images = hf.with_format("numpy", columns=[SCENE_KEY, WRIST_KEY])
    scene, wrist = [], []
    starts = range(0, n, _DECODE_CHUNK)
    if progress:
        from tqdm.auto import tqdm

        starts = tqdm(starts, desc="decode frames", unit="chunk")
    for start in starts:
        chunk = images[start:start + _DECODE_CHUNK]
        scene.append(_resize(chunk[SCENE_KEY], scene_size))
        wrist.append(_resize(chunk[WRIST_KEY], wrist_size))
    episode = table["episode_index"].astype(np.int64)
    # Last frame of each frame's episode (frames of an episode are contiguous in a LeRobot dataset).
    last = np.zeros(n, dtype=np.int64)
    for ep in np.unique(episode):
        rows = np.flatnonzero(episode == ep)
        last[rows] = rows[-1]
    offsets = np.arange(n)[:, None] + np.arange(chunk_size)[None, :]
    is_pad = offsets > last[:, None]
    chunk_index = np.minimum(offsets, last[:, None])
    state = torch.as_tensor(table[STATE_KEY], dtype=torch.float32)
    action = torch.as_tensor(table[ACTION_KEY], dtype=torch.float32)
    return TrainingData(scene=torch.cat(scene), wrist=torch.cat(wrist), state=state, action=action,
                        chunk_index=torch.as_tensor(chunk_index), chunk_is_pad=torch.as_tensor(is_pad),
                        stats=_stats(state, action), episodes=int(len(np.unique(episode))))


def _stats(state: torch.Tensor, action: torch.Tensor) -> dict:
    return {STATE_KEY: {"mean": state.mean(0).numpy(), "std": state.std(0, unbiased=False).numpy()},
            ACTION_KEY: {"mean": action.mean(0).numpy(), "std": action.std(0, unbiased=False).numpy()}}


def load_training_datasets(roots, chunk_size: int, scene_size: int | None, wrist_size: int | None,
                           progress: bool = False, episodes: dict | None = None) -> TrainingData:
    """:func:`load_training_data` of several datasets joined (chunks never cross a dataset boundary).

    ``episodes`` maps a root (as given, or its ``str``) to the ``episode_index`` values to keep of it;
    roots it does not name are used whole.
    """
    episodes = {str(k): v for k, v in (episodes or {}).items()}
    unknown = sorted(set(episodes) - {str(r) for r in roots})
    if unknown:
        raise ValueError(f"episode selection names dataset(s) {unknown} that are not among the roots "
                         f"{[str(r) for r in roots]}")
    parts = [load_training_data(r, chunk_size, scene_size, wrist_size, progress, episodes.get(str(r)))
             for r in roots]
    if len(parts) == 1:
        return parts[0]
    offsets = np.cumsum([0] + [len(p) for p in parts[:-1]])
    state, action = torch.cat([p.state for p in parts]), torch.cat([p.action for p in parts])
    return TrainingData(scene=torch.cat([p.scene for p in parts]), wrist=torch.cat([p.wrist for p in parts]),
                        state=state, action=action,
                        chunk_index=torch.cat([p.chunk_index + int(o) for p, o in zip(parts, offsets)]),
                        chunk_is_pad=torch.cat([p.chunk_is_pad for p in parts]), stats=_stats(state, action),
                        episodes=sum(p.episodes for p in parts))
