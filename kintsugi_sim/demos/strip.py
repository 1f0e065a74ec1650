"""Copy a demonstration dataset without its hold frames (the ablation of ``record_demos(hold_steps=...)``).

A dataset recorded with hold frames keeps the expert acting for a few steps after its first success.  This
module writes the same demonstrations cut at their first success, so the effect of the hold frames on a
trained policy can be measured on otherwise identical data (same episodes, images, states and labels).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kintsugi_sim.demos.export import DemoDatasetWriter, DemoEpisode, load_dataset
from kintsugi_sim.demos.features import ACTION_KEY, SCENE_KEY, STATE_KEY, SUCCESS_KEY, WRIST_KEY
from kintsugi_stats.layout import DatasetLayout
from kintsugi_stats.tables import read_table, write_table

__all__ = ["strip_hold_frames"]


def strip_hold_frames(src_root: str | Path, dst_root: str | Path, overwrite: bool = False) -> Path:
    """Write ``src_root``'s demonstrations, each cut at its first success, to ``dst_root``.

    Parameters
    ----------
    src_root : path
        LeRobot dataset folder with ``demo_manifest.parquet`` beside ``meta/`` (as ``kintsugi demos record``
        writes it).
    dst_root : path
        Dataset folder to create (atomically, as :class:`~kintsugi_sim.demos.export.DemoDatasetWriter`).
    overwrite : bool
        Replace an existing ``dst_root``.

    Returns
    -------
    pathlib.Path
        ``dst_root``; its ``demo_manifest.parquet`` has ``hold_frames`` = 0 and the new ``n_frames``.

    Raises
    ------
    ValueError
        If an episode of ``src_root`` has no success frame.
    """
    src_root, dst_root = Path(src_root), Path(dst_root)
    manifest = read_table(DatasetLayout(src_root).demo_manifest, "demo_manifest")
    dataset = load_dataset(src_root)
    table = dataset.hf_dataset.with_format("numpy")
    episode_index = np.asarray(table["episode_index"])
    image_size = int(dataset.meta.features[SCENE_KEY]["shape"][0])
    writer = DemoDatasetWriter(dst_root, image_size, overwrite=overwrite)
    lengths = {}
    for ep in np.unique(episode_index):
        rows = np.flatnonzero(episode_index == ep)
        chunk = table[int(rows[0]):int(rows[-1]) + 1]
        success = np.asarray(chunk[SUCCESS_KEY]).reshape(-1).astype(bool)
        if not success.any():
            raise ValueError(f"{src_root}: episode {int(ep)} has no success frame (next.success never true)")
        keep = int(np.argmax(success)) + 1
        writer.add_episode(DemoEpisode(scene=_uint8(chunk[SCENE_KEY][:keep]), wrist=_uint8(chunk[WRIST_KEY][:keep]),
                                       state=chunk[STATE_KEY][:keep], action=chunk[ACTION_KEY][:keep],
                                       success=success[:keep]))
        lengths[int(ep)] = keep
    root = writer.finalize()
    manifest = manifest.copy()
    manifest["n_frames"] = manifest["dataset_episode_index"].map(lengths).astype(manifest["n_frames"].dtype)
    manifest["sim_steps"] = manifest["n_frames"]
    manifest["hold_frames"] = 0
    write_table(manifest, DatasetLayout(root).demo_manifest, "demo_manifest")
    return root


def _uint8(images) -> np.ndarray:
    """(T, H, W, 3) uint8 from lerobot's numpy image format (channel-first floats in [0, 1] or uint8)."""
    images = np.asarray(images)
    if images.ndim == 4 and images.shape[1] == 3 and images.shape[-1] != 3:
        images = images.transpose(0, 2, 3, 1)
    if images.dtype != np.uint8:
        images = np.clip(np.rint(images * 255.0), 0, 255).astype(np.uint8)
    return images
