"""How a policy is evaluated (:class:`EvalSettings`) and what its rows are about (:class:`EvalLabels`).

Both are light (no simulator, no torch), so ``kintsugi policy eval`` takes its option defaults and help from
:class:`EvalSettings` before any heavy import, and :func:`kintsugi_sim.policy.evaluate.evaluate_policy` runs
from the same object.  Labels never enter the simulation loop: the caller applies them to the finished rows
(:meth:`kintsugi_sim.policy.evaluate.EvalResult.labelled`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import pandas as pd

from kintsugi_sim.disturbances import DisturbanceSchedule
from kintsugi_sim.task.conditions import Condition
from kintsugi_stats.protocol import HORIZON
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["EvalSettings", "EvalLabels", "LABEL_COLUMNS"]


@dataclass(frozen=True)
class EvalSettings:
    """How a policy is evaluated: everything but the policy, the starts and the labels of the rows.

    Attributes
    ----------
    image_size : int
        Render size (pixels, square) of both views: the dataset's image size.
    num_envs : int
        Slots evaluated together; a start set of ``jobs = starts × attempts`` runs in batches of
        ``E = min(num_envs, jobs)`` slots.
    attempts : int
        Attempts per start.
    eval_seed : int
        Root of the nominal starts' env seed and of every attempt's ``eval_seed`` column.
    condition : Condition, optional
        Task condition of the env (:mod:`kintsugi_sim.task.conditions`); default nominal.
    horizon : int
        Policy-step limit of a frozen-state attempt (control steps; the native 250-step budget applies too).
    disturbances : DisturbanceSchedule, optional
        Protocol B's disturbed track (:mod:`kintsugi_sim.disturbances`): the schedule's cube push and forced
        gripper opening are applied in every attempt (nominal starts only).
    repeat_attempts : bool
        Required for ``attempts > 1``: a deterministic policy from an exactly restored or reseeded start
        repeats its attempt, so extra attempts only duplicate it unless the caller wants to measure that
        (``EvalStats.mixed_outcome_starts`` counts the starts whose attempts differ).
    """

    image_size: int
    num_envs: int = setting(16, "Slots evaluated together.")
    attempts: int = setting(1, "Attempts per start (> 1 needs --repeat-attempts).")
    eval_seed: int = setting(0, "Evaluation seed (starts and attempt seeds derive from it).")
    condition: Condition | None = None
    horizon: int = setting(HORIZON, "Policy-step limit of a frozen-state attempt (the native 250-step budget "
                                     "applies too).")
    disturbances: DisturbanceSchedule | None = None
    repeat_attempts: bool = setting(False, "Allow --attempts > 1: a deterministic policy repeats its attempt "
                                            "from the same start, so extra attempts only measure how often they "
                                            "differ (printed).")

    def __post_init__(self) -> None:
        for name in ("image_size", "num_envs", "attempts", "horizon"):
            object.__setattr__(self, name, check_int_at_least(getattr(self, name), f"EvalSettings.{name}", 1))
        object.__setattr__(self, "eval_seed", check_int_at_least(self.eval_seed, "EvalSettings.eval_seed", 0))
        if self.attempts > 1 and not self.repeat_attempts:
            raise ValueError(f"EvalSettings.attempts is {self.attempts}: a deterministic policy from the same start "
                             "repeats its attempt, so the extra attempts would only duplicate it; set "
                             "EvalSettings.repeat_attempts to measure the mixed-outcome fraction anyway")

    def slots(self, starts) -> int:
        """Slots of the env that evaluates ``starts``: ``min(num_envs, len(starts) * attempts)``."""
        return min(self.num_envs, len(starts) * self.attempts)

    def batch_count(self, starts) -> int:
        """Batches of the job list of ``starts``: ``ceil(jobs / E)``."""
        jobs = len(starts) * self.attempts
        return -(-jobs // self.slots(starts)) if jobs else 0

    def make_env(self, starts):
        """The env that evaluates ``starts`` (``E`` slots of :attr:`condition`, views of :attr:`image_size`)."""
        from kintsugi_sim.task.env import make_env

        return make_env(self.slots(starts), seed=self.eval_seed, condition=self.condition,
                        render_size=self.image_size)

    def for_condition(self, condition) -> EvalSettings:
        """The same settings in an env of ``condition`` (one group of a frozen set)."""
        return replace(self, condition=condition)


#: The columns that say what an evaluation's rows are about, first in every ``eval_outcomes`` table.
LABEL_COLUMNS = ("protocol", "track", "variant", "matching", "training_seed")


@dataclass(frozen=True)
class EvalLabels:
    """What an evaluation's rows are about; they change no row, :meth:`apply` adds them to the finished rows.

    Attributes
    ----------
    protocol : str
        ``A``, ``B`` or ``G``.
    track : str
        ``clean`` or ``disturbed`` (Protocol B's nominal starts), ``recovery`` (frozen states).
    variant, matching : str
        The policy's training variant (``V0`` … ``V4``) and its data matching (``none``, ``difficulty``,
        ``frame_budget``).
    training_seed : int
        The policy's training seed label.
    """

    protocol: str = "B"
    track: str = "clean"
    variant: str = "V0"
    matching: str = "none"
    training_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("protocol", "track", "variant", "matching"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ValueError(f"EvalLabels.{name} must be a non-empty string, got {getattr(self, name)!r}")
        object.__setattr__(self, "training_seed",
                           check_int_at_least(self.training_seed, "EvalLabels.training_seed", 0))

    def apply(self, outcomes: pd.DataFrame) -> pd.DataFrame:
        """``outcomes`` with the :data:`LABEL_COLUMNS` in front (a new frame; one row per attempt as before)."""
        present = [c for c in LABEL_COLUMNS if c in outcomes.columns]
        if present:
            raise ValueError(f"rows are already labelled: columns {present}")
        labels = pd.DataFrame({name: [getattr(self, name)] * len(outcomes) for name in LABEL_COLUMNS},
                              index=outcomes.index)
        labels["training_seed"] = labels["training_seed"].astype("int64")
        return pd.concat([labels, outcomes], axis=1)
