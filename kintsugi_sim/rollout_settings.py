"""Settings of one source-rollout run (:func:`kintsugi_sim.rollouts.run_source_rollouts`).

Light (no MuJoCo), so ``kintsugi sim rollouts`` and ``kintsugi policy rollouts`` take their option defaults
and help from :class:`RolloutSettings` — and refuse a bad value with its one check — before any heavy import.
"""

from __future__ import annotations

from dataclasses import dataclass

from kintsugi_stats.protocol import CHECKPOINT_EVERY
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["KEEP_CHOICES", "RolloutSettings"]

#: Which episodes' snapshots a run keeps: only the failed ones (the branchable states), all, or none.
KEEP_CHOICES = ("failed", "all", "none")


@dataclass(frozen=True)
class RolloutSettings:
    """How many source episodes run, how they are seeded and which of their states are saved.

    Attributes
    ----------
    num_batches : int
        Reset batches (``reset_id`` 0 .. num_batches − 1).
    num_envs : int
        Slots per batch: ``num_batches * num_envs`` episodes in all.
    campaign_seed : int
        Root of the reset and policy seed schedules (:mod:`kintsugi_sim.seeds`).
    checkpoint_every : int
        Snapshot period k (control steps).
    keep : {"failed", "all", "none"}
        Which episodes' snapshots to keep.
    """

    num_batches: int = setting(4, "Reset batches (reset_id 0..batches-1).")
    num_envs: int = setting(16, "Slots per reset batch.")
    campaign_seed: int = setting(0, "Campaign seed: reset and policy seeds derive from it.")
    checkpoint_every: int = setting(CHECKPOINT_EVERY, "Snapshot period k in control steps.")
    keep: str = setting("failed", "Snapshots to keep: of failed episodes, all or none.")

    def __post_init__(self) -> None:
        for name, minimum in (("num_batches", 1), ("num_envs", 1), ("campaign_seed", 0), ("checkpoint_every", 1)):
            object.__setattr__(self, name, check_int_at_least(getattr(self, name), f"RolloutSettings.{name}",
                                                              minimum))
        if self.keep not in KEEP_CHOICES:
            raise ValueError(f"RolloutSettings.keep must be one of {KEEP_CHOICES}, got {self.keep!r}")

    @property
    def episodes(self) -> int:
        """Episodes the run starts: ``num_batches * num_envs``."""
        return self.num_batches * self.num_envs
