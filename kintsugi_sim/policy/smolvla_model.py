"""The SmolVLA policy class of :mod:`kintsugi_sim.policy.smolvla` (importing this imports transformers).

:class:`KintsugiSmolVLAPolicy` is lerobot 0.4.4's ``SmolVLAPolicy`` with normalization and tokenization
inside the model, so it takes the same raw batches as ``kintsugi_cnn`` and ACT.  Build it with
:func:`kintsugi_sim.policy.smolvla.build_smolvla_policy` and load it with
:func:`kintsugi_sim.policy.smolvla.load_smolvla_policy`; both check the local files first.
"""

from __future__ import annotations

import hashlib

import torch
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

from kintsugi_sim.demos.features import STATE_KEY, TASK_INSTRUCTION
from kintsugi_sim.policy.normalization import normalized_batch, register_normalization, to_action_units

__all__ = ["KintsugiSmolVLAPolicy"]


class KintsugiSmolVLAPolicy(SmolVLAPolicy):
    """SmolVLA with in-model normalization and tokenization; inputs and outputs in raw units.

    Images uint8 or float in [0, 1]; ``task`` a list of strings (default: the Kintsugi instruction);
    ``predict_action_chunk`` returns actions clipped to [-1, 1] with the gripper at ±1.
    """

    name = "smolvla"

    def __init__(self, config, dataset_stats: dict | None = None, **kwargs) -> None:
        super().__init__(config)
        register_normalization(self, dataset_stats)

    def _prepared(self, batch: dict) -> dict:
        out = normalized_batch(self, batch)
        if "action_is_pad" in out:
            out["actions_id_pad"] = out["action_is_pad"]  # the key lerobot's SmolVLA reads
        tasks = out.get("task")
        n = out[STATE_KEY].shape[0]
        tasks = [tasks] * n if isinstance(tasks, str) else list(tasks or [TASK_INSTRUCTION] * n)
        tokenizer = self.model.vlm_with_expert.processor.tokenizer
        tokens = tokenizer([t if t.endswith("\n") else f"{t}\n" for t in tasks],
                           max_length=self.config.tokenizer_max_length, truncation=True,
                           padding=self.config.pad_language_to, padding_side="right", return_tensors="pt")
        out[OBS_LANGUAGE_TOKENS] = tokens["input_ids"]
        out[OBS_LANGUAGE_ATTENTION_MASK] = tokens["attention_mask"].to(dtype=torch.bool)
        return out

    def forward(self, batch: dict, noise=None, time=None, reduction: str = "mean"):
        return super().forward(self._prepared(batch), noise=noise, time=time, reduction=reduction)

    def _observation_noise(self, state: torch.Tensor) -> torch.Tensor:
        """Flow-matching start noise, per sample a function of that sample's raw state bytes."""
        shape = (self.config.chunk_size, self.config.max_action_dim)
        rows = []
        for row in state.detach().float().cpu().contiguous():
            seed = int.from_bytes(hashlib.sha256(row.numpy().tobytes()).digest()[:8], "little") >> 1
            generator = torch.Generator().manual_seed(seed)
            rows.append(torch.randn(shape, generator=generator))
        return torch.stack(rows).to(state.device)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, noise=None, **kwargs) -> torch.Tensor:
        """Chunk (B, K, 7) in action units: clipped to [-1, 1], gripper ±1."""
        if noise is None:
            noise = self._observation_noise(batch[STATE_KEY])
        return to_action_units(self, super().predict_action_chunk(self._prepared(batch), noise=noise, **kwargs))
