"""In-model normalization shared by the wrapped lerobot policies (ACT, SmolVLA).

lerobot 0.4 normalizes in processor pipelines outside the policy; the Kintsugi wrappers keep the state and
action mean / std as buffers instead (saved with the weights), so the training loop, the evaluation harness
and ``save_pretrained`` / ``from_pretrained`` take raw batches for every policy type.
"""

from __future__ import annotations

import torch

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, IMAGE_KEYS, STATE_DIM, STATE_KEY

__all__ = ["register_normalization", "normalized_batch", "to_action_units"]

STD_FLOOR = 1e-2  # a near-constant channel (e.g. a fixed quaternion entry) is not blown up


def register_normalization(module: torch.nn.Module, dataset_stats: dict | None) -> None:
    """Register ``state_mean/std`` (8,) and ``action_mean/std`` (7,) buffers; fill them from ``dataset_stats``.

    ``dataset_stats`` is lerobot's per-feature ``{"mean": ..., "std": ...}`` mapping (``None``: identity,
    as when loading weights that carry their own buffers).  Standard deviations are floored at 1e-2.
    """
    module.register_buffer("state_mean", torch.zeros(STATE_DIM))
    module.register_buffer("state_std", torch.ones(STATE_DIM))
    module.register_buffer("action_mean", torch.zeros(ACTION_DIM))
    module.register_buffer("action_std", torch.ones(ACTION_DIM))
    if dataset_stats is None:
        return

    def as_tensor(values) -> torch.Tensor:
        return torch.as_tensor(values, dtype=torch.float32).reshape(-1)

    module.state_mean.copy_(as_tensor(dataset_stats[STATE_KEY]["mean"]))
    module.state_std.copy_(as_tensor(dataset_stats[STATE_KEY]["std"]).clamp_min(STD_FLOOR))
    module.action_mean.copy_(as_tensor(dataset_stats[ACTION_KEY]["mean"]))
    module.action_std.copy_(as_tensor(dataset_stats[ACTION_KEY]["std"]).clamp_min(STD_FLOOR))


def normalized_batch(module: torch.nn.Module, batch: dict) -> dict:
    """A copy of ``batch`` with uint8 images in [0, 1] and standardized state (and action, if present)."""
    out = dict(batch)
    for key in IMAGE_KEYS:
        if out[key].dtype == torch.uint8:
            out[key] = out[key].float() / 255.0
    out[STATE_KEY] = (out[STATE_KEY].float() - module.state_mean) / module.state_std
    if ACTION_KEY in out:
        out[ACTION_KEY] = (out[ACTION_KEY].float() - module.action_mean) / module.action_std
    return out


def to_action_units(module: torch.nn.Module, chunk: torch.Tensor) -> torch.Tensor:
    """Standardized chunk (B, K, ≥7) → action units (B, K, 7): de-standardized, clipped to [-1, 1], gripper ±1."""
    chunk = chunk[..., :ACTION_DIM] * module.action_std + module.action_mean
    chunk = chunk.clamp(-1.0, 1.0)
    chunk[..., ACTION_DIM - 1] = torch.where(chunk[..., ACTION_DIM - 1] >= 0, 1.0, -1.0)
    return chunk
