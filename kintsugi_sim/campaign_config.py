"""The settings of one restore-and-branch campaign as one frozen, validated, recorded value.

:class:`CampaignConfig` is what ``kintsugi sim branch`` builds from its options, what
:func:`kintsugi_sim.campaign.measure_recoverability` runs and what the trial store's manifest records.
Its fields split in two:

* **measurement settings** (budgets, τ, horizon, clock mode, warm-up, rule, interval, expert and noise,
  campaign seed) — they determine every outcome; a store refuses to resume under different ones;
* **execution settings** (``num_envs``, ``unit_trials``) — they change how work is batched, never an
  outcome (the engine's contract, tested by comparing 1 worker, 2 workers and Ray); they are recorded but
  a resumed run may change them.

Clock modes:

``"remaining_budget"`` (primary, the paper's accounting)
    a continuation runs at most ``min(horizon, 250 - episode_step)`` policy steps: the snapshot's
    remaining native budget bounds it, so late checkpoints get short continuations;
``"fixed"`` (labelled sensitivity variant)
    every continuation gets exactly ``horizon`` policy steps whatever the snapshot's episode clock: the
    restored slot's episode clock is rewound (and the goal-resampling timer extended) so neither the
    native timeout nor a goal resample can end or change it.

Imports no simulator: configs are built and validated before MuJoCo is loaded.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.task.continuation import CLOCK_MODES
from kintsugi_stats.protocol import HORIZON, LADDER_BUDGETS, TAU, WARMUP_STEPS
from kintsugi_stats.validation import check_int_at_least, check_positive_int

__all__ = ["CampaignConfig", "EXPERT_KINDS", "RULES", "INTERVAL_METHODS", "PAPER_CAMPAIGN"]

RULES = ("batch", "per_slot", "anytime", "frontier")
#: ``"scripted"``: the config builds the scripted expert with its noise settings; ``"external"``: the
#: caller passes an expert factory to the engine (PPO teachers, …) and the noise fields are ignored.
EXPERT_KINDS = ("scripted", "external")
INTERVAL_METHODS = ("wilson", "beta_binomial")
#: Fields that only batch the work; everything else decides outcomes.
EXECUTION_FIELDS = ("num_envs", "unit_trials")


@dataclass(frozen=True)
class CampaignConfig:
    """Settings of a restore-and-branch campaign (see the module docstring for the two clock modes).

    Attributes
    ----------
    budgets : tuple of int
        Ladder of total trials per state, strictly increasing (paper: 5, 15, 30).
    tau : float
        Recoverability threshold τ in (0, 1) (paper: 0.2).
    horizon : int
        Policy-step limit H per continuation (paper: 240).
    clock : {"remaining_budget", "fixed"}
        How the episode clock bounds a continuation.
    warmup_steps : int
        Hold steps after each restore, clocks compensated (paper: 5); 0 disables warm-up.
    rule : {"batch", "per_slot", "anytime", "frontier"}
        Ladder refinement rule of ``kintsugi_stats.plan_next_stage``.  ``"frontier"`` measures only what
        each curve's terminal frontier needs (``kintsugi_stats.ladder.frontier_decisions``, lookahead 2), in
        rounds rather than ladder stages, and leaves other checkpoints unmeasured: not for structure
        statistics, which need every checkpoint.
    method : {"wilson", "beta_binomial"} or None
        Interval behind the status; None = ``"beta_binomial"`` for ``anytime``, else ``"wilson"``.
    expert : {"scripted", "external"}
        ``"scripted"``: the config builds the expert (:meth:`expert_factory`); ``"external"``: the caller
        passes a factory to the engine, whose description the manifest records.
    noise_std : float
        Continuation noise ν of the scripted expert (stationary std, action units), ≥ 0; ignored for
        ``expert="external"``.
    noise_correlation : float
        AR(1) coefficient ρ in [0, 1) of that noise per control step (0 = i.i.d.).
    campaign_seed : int
        Root of the branch-seed schedule, ≥ 0.
    num_envs : int
        Slots of each worker's environment (execution only).
    unit_trials : int or None
        Trials per work unit, the store's append granularity (execution only); None = ``4 * num_envs``.
    """

    budgets: tuple[int, ...] = LADDER_BUDGETS
    tau: float = TAU
    horizon: int = HORIZON
    clock: str = "remaining_budget"
    warmup_steps: int = WARMUP_STEPS
    rule: str = "batch"
    method: str | None = None
    expert: str = "scripted"
    noise_std: float = 0.3
    noise_correlation: float = 0.8
    campaign_seed: int = 0
    num_envs: int = 8
    unit_trials: int | None = None

    def __post_init__(self) -> None:
        try:
            budgets = tuple(int(b) for b in self.budgets)
        except (TypeError, ValueError):
            raise ValueError(f"CampaignConfig.budgets must be integers, got {self.budgets!r}") from None
        if not budgets or any(b < 1 for b in budgets) or list(budgets) != sorted(set(budgets)):
            raise ValueError(f"CampaignConfig.budgets must be strictly increasing positive integers, "
                             f"got {self.budgets!r}")
        object.__setattr__(self, "budgets", budgets)
        if not (isinstance(self.tau, (int, float)) and 0.0 < float(self.tau) < 1.0):
            raise ValueError(f"CampaignConfig.tau must lie in (0, 1), got {self.tau!r}")
        object.__setattr__(self, "tau", float(self.tau))
        object.__setattr__(self, "horizon", check_positive_int(self.horizon, "CampaignConfig.horizon"))
        object.__setattr__(self, "num_envs", check_positive_int(self.num_envs, "CampaignConfig.num_envs"))
        if self.unit_trials is not None:
            object.__setattr__(self, "unit_trials", check_positive_int(self.unit_trials, "CampaignConfig.unit_trials"))
        object.__setattr__(self, "warmup_steps",
                           check_int_at_least(self.warmup_steps, "CampaignConfig.warmup_steps", 0))
        for name, choices in (("clock", CLOCK_MODES), ("rule", RULES), ("expert", EXPERT_KINDS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"CampaignConfig.{name} must be one of {choices}, got {getattr(self, name)!r}")
        if self.method is not None and self.method not in INTERVAL_METHODS:
            raise ValueError(f"CampaignConfig.method must be one of {INTERVAL_METHODS} or None, "
                             f"got {self.method!r}")
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"CampaignConfig.noise_std must be a finite number >= 0, got {self.noise_std!r}")
        if not (math.isfinite(self.noise_correlation) and 0.0 <= self.noise_correlation < 1.0):
            raise ValueError(f"CampaignConfig.noise_correlation must lie in [0, 1), got {self.noise_correlation!r}")
        object.__setattr__(self, "campaign_seed",
                           check_int_at_least(self.campaign_seed, "CampaignConfig.campaign_seed", 0))

    # ------------------------------------------------------------------ derived settings
    @property
    def interval_method(self) -> str:
        """The interval behind the ladder status (``method``, or the rule's default)."""
        return self.method or ("beta_binomial" if self.rule == "anytime" else "wilson")

    @property
    def trials_per_unit(self) -> int:
        """Trials per work unit (``unit_trials``, default ``4 * num_envs``)."""
        return self.unit_trials or 4 * self.num_envs

    def replace(self, **changes: Any) -> CampaignConfig:
        """A copy with ``changes`` applied (validated again)."""
        return dataclasses.replace(self, **changes)

    def expert_factory(self) -> Callable[[int], Any]:
        """Picklable ``num_envs -> Expert`` factory of the configured expert and its noise settings."""
        if self.expert != "scripted":
            raise ValueError(f"CampaignConfig.expert={self.expert!r}: the expert factory is passed by the caller")
        return functools.partial(ScriptedExpert, noise_std=self.noise_std, noise_correlation=self.noise_correlation)

    # ------------------------------------------------------------------ recording
    def as_dict(self) -> dict[str, Any]:
        """All fields as JSON-ready values (budgets as a list)."""
        out = dataclasses.asdict(self)
        out["budgets"] = list(self.budgets)
        return out

    def measurement_dict(self) -> dict[str, Any]:
        """The outcome-determining fields (everything but :data:`EXECUTION_FIELDS`), JSON-ready."""
        return {k: v for k, v in self.as_dict().items() if k not in EXECUTION_FIELDS}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> CampaignConfig:
        """Rebuild a config from :meth:`as_dict` output; unknown keys are an error naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"CampaignConfig: unknown field(s) {unknown}")
        values = dict(values)
        if "budgets" in values:
            values["budgets"] = tuple(values["budgets"])
        return cls(**values)


#: The shipped campaign's settings (paper ladder 5 → 15 → 30, τ = 0.2, H = 240, batch rule, AR(1) noise).
PAPER_CAMPAIGN = CampaignConfig()
