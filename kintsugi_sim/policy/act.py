"""lerobot's ACT on the Kintsugi dataset layout, selectable with ``kintsugi policy train --policy act``.

lerobot 0.4 normalizes inputs in processor pipelines outside the policy; :class:`KintsugiACTPolicy` keeps
the state / action mean and std as buffers instead (as ``kintsugi_cnn`` does), so the same training loop,
evaluation harness and ``save_pretrained`` / ``from_pretrained`` round trip work for both.  The ResNet-18
backbone starts from random weights (``pretrained_backbone_weights=None``): nothing is downloaded.  ACT is
for users with more compute — it is not sized for a 2-core CPU.
"""

from __future__ import annotations

import torch
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, IMAGE_KEYS, STATE_DIM, STATE_KEY
from kintsugi_sim.policy.config import default_features

__all__ = ["KintsugiACTPolicy", "build_act_policy"]

_STD_FLOOR = 1e-2


class KintsugiACTPolicy(ACTPolicy):
    """ACT with in-model normalization; inputs and outputs in raw units (images uint8 or float in [0, 1])."""

    name = "act"

    def __init__(self, config: ACTConfig, dataset_stats: dict | None = None, **kwargs) -> None:
        super().__init__(config)
        self.register_buffer("state_mean", torch.zeros(STATE_DIM))
        self.register_buffer("state_std", torch.ones(STATE_DIM))
        self.register_buffer("action_mean", torch.zeros(ACTION_DIM))
        self.register_buffer("action_std", torch.ones(ACTION_DIM))
        if dataset_stats is not None:
            as_tensor = lambda v: torch.as_tensor(v, dtype=torch.float32).reshape(-1)  # noqa: E731
            self.state_mean.copy_(as_tensor(dataset_stats[STATE_KEY]["mean"]))
            self.state_std.copy_(as_tensor(dataset_stats[STATE_KEY]["std"]).clamp_min(_STD_FLOOR))
            self.action_mean.copy_(as_tensor(dataset_stats[ACTION_KEY]["mean"]))
            self.action_std.copy_(as_tensor(dataset_stats[ACTION_KEY]["std"]).clamp_min(_STD_FLOOR))

    def _normalized(self, batch: dict) -> dict:
        out = dict(batch)
        for key in IMAGE_KEYS:
            if out[key].dtype == torch.uint8:
                out[key] = out[key].float() / 255.0
        out[STATE_KEY] = (out[STATE_KEY].float() - self.state_mean) / self.state_std
        if ACTION_KEY in out:
            out[ACTION_KEY] = (out[ACTION_KEY].float() - self.action_mean) / self.action_std
        return out

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        return super().forward(self._normalized(batch))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """Chunk (B, K, 7) in action units: clipped to [-1, 1], gripper ±1."""
        chunk = super().predict_action_chunk(self._normalized(batch)) * self.action_std + self.action_mean
        chunk = chunk.clamp(-1.0, 1.0)
        chunk[..., ACTION_DIM - 1] = torch.where(chunk[..., ACTION_DIM - 1] >= 0, 1.0, -1.0)
        return chunk


def build_act_policy(data, overrides: dict | None = None) -> KintsugiACTPolicy:
    """A fresh :class:`KintsugiACTPolicy`; ``overrides`` are ACTConfig fields (e.g. ``chunk_size``)."""
    overrides = dict(overrides or {})
    size = int(overrides.pop("image_size", 96))
    inputs, outputs = default_features(size)
    values = {"chunk_size": 10, "n_action_steps": 5, "pretrained_backbone_weights": None, "device": "cpu"}
    values.update(overrides)
    config = ACTConfig(input_features=inputs, output_features=outputs, **values)
    return KintsugiACTPolicy(config, dataset_stats=None if data is None else data.stats)
