"""The expert pair of a recording: the executed (noisy) expert and its noise-free labeller.

*Clean labels*: a demonstration's executed action carries the expert's continuation noise, its recorded
label is the noise-free expert's action on the same observation.  ``kintsugi demos record`` (nominal
demonstrations) and ``kintsugi recovery record`` / the campaign's record stage (recovery demonstrations)
build their experts here.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_stats.layout import DataLayout

__all__ = ["EXPERTS", "SHIPPED_TEACHER", "recording_experts"]

#: The experts a recording can run.
EXPERTS = ("ppo", "scripted")

#: The teacher the shipped recordings used (PPO s42).
SHIPPED_TEACHER = str(DataLayout().teacher(42))


def recording_experts(expert: str, noise_std: float, teacher: str | Path = SHIPPED_TEACHER
                      ) -> tuple[Callable[[int], Any], Callable[[int], Any], str]:
    """The executed expert, the noise-free labeller and the expert id of a recording.

    Parameters
    ----------
    expert : {"ppo", "scripted"}
        The PPO teacher checkpoint ``teacher`` or the scripted expert.
    noise_std : float
        Executed continuation noise (action units); the labeller has none.
    teacher : path
        PPO checkpoint (``expert="ppo"`` only); loaded once here, so a bad checkpoint fails before any
        recording starts.

    Returns
    -------
    executed, labeller : callable
        ``num_envs -> expert`` factories (``act(obs (N, 45)) -> (N, 7)``, ``reset(slots, seeds)``).
    expert_id : str
        What the recording records as its expert (a resumed recording must match it).
    """
    if expert == "scripted":
        return (functools.partial(ScriptedExpert, noise_std=noise_std),
                functools.partial(ScriptedExpert, noise_std=0.0), f"scripted(noise={noise_std:g})")
    if expert != "ppo":
        raise ValueError(f"expert must be one of {EXPERTS}, got {expert!r}")
    from kintsugi_sim.experts.ppo import PPOExpert

    probe = PPOExpert.from_checkpoint(teacher, 1, noise_std=noise_std)
    make = functools.partial(PPOExpert.from_checkpoint, teacher)
    return (lambda n: make(n, noise_std=noise_std), lambda n: make(n, noise_std=0.0), probe.expert_id)
