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

from kintsugi_sim.demos.features import ACTION_DIM, ACTION_KEY, IMAGE_KEYS, STATE_DIM, STATE_KEY, TASK_INSTRUCTION

__all__ = ["KintsugiSmolVLAPolicy"]

_STD_FLOOR = 1e-2


class KintsugiSmolVLAPolicy(SmolVLAPolicy):
    """SmolVLA with in-model normalization and tokenization; inputs and outputs in raw units.

    Images uint8 or float in [0, 1]; ``task`` a list of strings (default: the Kintsugi instruction);
    ``predict_action_chunk`` returns actions clipped to [-1, 1] with the gripper at ±1.
    """

    name = "smolvla"

    def __init__(self, config, dataset_stats: dict | None = None, **kwargs) -> None:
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

    def _prepared(self, batch: dict) -> dict:
        out = dict(batch)
        for key in IMAGE_KEYS:
            if out[key].dtype == torch.uint8:
                out[key] = out[key].float() / 255.0
        out[STATE_KEY] = (out[STATE_KEY].float() - self.state_mean) / self.state_std
        if ACTION_KEY in out:
            out[ACTION_KEY] = (out[ACTION_KEY].float() - self.action_mean) / self.action_std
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
        chunk = super().predict_action_chunk(self._prepared(batch), noise=noise, **kwargs)
        chunk = chunk[..., :ACTION_DIM] * self.action_std + self.action_mean
        chunk = chunk.clamp(-1.0, 1.0)
        chunk[..., ACTION_DIM - 1] = torch.where(chunk[..., ACTION_DIM - 1] >= 0, 1.0, -1.0)
        return chunk
