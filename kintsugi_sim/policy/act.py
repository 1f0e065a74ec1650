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

from kintsugi_sim.policy.config import default_features
from kintsugi_sim.policy.normalization import normalized_batch, register_normalization, to_action_units

__all__ = ["KintsugiACTPolicy", "build_act_policy"]



class KintsugiACTPolicy(ACTPolicy):
    """ACT with in-model normalization; inputs and outputs in raw units (images uint8 or float in [0, 1])."""

    name = "act"

    def __init__(self, config: ACTConfig, dataset_stats: dict | None = None, **kwargs) -> None:
        super().__init__(config)
        register_normalization(self, dataset_stats)

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        return super().forward(normalized_batch(self, batch))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        """Chunk (B, K, 7) in action units: clipped to [-1, 1], gripper ±1."""
        return to_action_units(self, super().predict_action_chunk(normalized_batch(self, batch)))


def build_act_policy(data, overrides: dict | None = None) -> KintsugiACTPolicy:
    """A fresh :class:`KintsugiACTPolicy`; ``overrides`` are ACTConfig fields (e.g. ``chunk_size``)."""
    overrides = dict(overrides or {})
    size = int(overrides.pop("image_size", 96))
    inputs, outputs = default_features(size)
    values = {"chunk_size": 10, "n_action_steps": 5, "pretrained_backbone_weights": None, "device": "cpu"}
    values.update(overrides)
    config = ACTConfig(input_features=inputs, output_features=outputs, **values)
    return KintsugiACTPolicy(config, dataset_stats=None if data is None else data.stats)
