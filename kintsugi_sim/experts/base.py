"""The expert interface shared by the scripted expert and the PPO teacher."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Expert(Protocol):
    """A batched continuation policy π_E.

    Attributes
    ----------
    expert_id : str
        Stable identifier written to branch-outcome rows (includes the settings that change behaviour).
    """

    expert_id: str

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Re-seed the continuation randomness ν of ``slots`` with per-slot ``seeds`` (branch seeds)."""
        ...

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Map privileged observations, shape (N, 45), to actions, shape (N, 7), in [-1, 1]."""
        ...
