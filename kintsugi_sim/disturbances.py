"""Protocol B's disturbed track: a fixed, seeded disturbance schedule applied inside ``env.step``.

Every episode from a nominal reset gets the same two events at fixed control steps (a "schedule"), so a
policy's disturbed success is comparable across policies and seeds.  The default was sized by measuring V0
s42 under each event alone against the paper's loss of 21 points for its V0 (76.8 % → 55.7 %): V0 regrasps
a cube the opening drops, so the push speed sets most of the loss.

* **cube push** at ``push_step``: the cube's horizontal velocity is set to ``push_speed_mps`` in a direction
  drawn from the episode's disturbance seed (before the grasp of a nominal episode: at the default 0.6 m/s
  the cube slides ~2 cm and must be re-approached);
* **forced gripper opening** from ``open_step`` for ``open_steps`` control steps: the gripper command is
  overridden to *open* whatever the policy asks (during a nominal carry: the cube is dropped and must be
  grasped again).

The direction of the push depends only on ``(schedule seed, reset seed)`` (:func:`kintsugi_sim.seeds.
disturbance_seed`), never on the policy, slot or worker, so any two policies evaluated on the same starts see
identical disturbances.  Snapshots taken inside a disturbed episode restore without the wrapper: the branch
engine measures recoverability from the disturbed state with no further disturbances.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kintsugi_sim.seeds import disturbance_seed
from kintsugi_stats.setting_fields import setting
from kintsugi_stats.validation import check_int_at_least

__all__ = ["DisturbanceSchedule", "DisturbedEnv", "DEFAULT_SCHEDULE"]


@dataclass(frozen=True)
class DisturbanceSchedule:
    """When and how hard the disturbed track pushes the cube and opens the gripper.

    Attributes
    ----------
    push_step : int
        Control step (episode clock) at which the cube is pushed; ``-1`` disables the push.
    push_speed_mps : float
        Horizontal cube speed set by the push (m/s).
    open_step : int
        First control step of the forced gripper opening; ``-1`` disables it.
    open_steps : int
        Number of control steps the gripper is held open.
    seed : int
        Schedule seed (push directions derive from it and the episode's reset seed).
    """

    push_step: int = 30
    push_speed_mps: float = 0.6
    open_step: int = 90
    open_steps: int = 10
    seed: int = setting(0, "Seed of the disturbed track's push directions.")
    schedule_id: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        for name in ("push_step", "open_step"):
            if getattr(self, name) < -1:
                raise ValueError(f"DisturbanceSchedule.{name} must be >= 0 (or -1 to disable), "
                                 f"got {getattr(self, name)}")
        if self.open_steps < 1:
            raise ValueError(f"DisturbanceSchedule.open_steps must be >= 1, got {self.open_steps}")
        if not np.isfinite(self.push_speed_mps) or self.push_speed_mps < 0:
            raise ValueError(f"DisturbanceSchedule.push_speed_mps must be finite and >= 0, got {self.push_speed_mps}")
        check_int_at_least(self.seed, "DisturbanceSchedule.seed", 0)
        if not self.schedule_id:
            object.__setattr__(self, "schedule_id", (
                f"push{self.push_step}@{self.push_speed_mps:g}mps-open{self.open_step}x{self.open_steps}"
                f"-seed{self.seed}"))

    def push_velocity(self, episode_seed: int) -> np.ndarray:
        """Horizontal push velocity (m/s, shape (2,)) of the episode that reset from ``episode_seed``."""
        rng = np.random.default_rng(disturbance_seed(self.seed, int(episode_seed)))
        angle = rng.uniform(0.0, 2.0 * np.pi)
        return self.push_speed_mps * np.array([np.cos(angle), np.sin(angle)])

    def gripper_forced_open(self, step: np.ndarray) -> np.ndarray:
        """Whether the gripper is forced open at episode clock ``step`` (bool array, shape of ``step``)."""
        step = np.asarray(step)
        if self.open_step < 0:
            return np.zeros(step.shape, dtype=bool)
        return (step >= self.open_step) & (step < self.open_step + self.open_steps)


DEFAULT_SCHEDULE = DisturbanceSchedule()


class DisturbedEnv:
    """A :class:`~kintsugi_sim.task.env.LiftEnv` whose ``step`` applies a :class:`DisturbanceSchedule`.

    Everything else (reset, render, snapshot, observations, ...) is the wrapped env's.  Events fire on the
    episode clock of each stepped slot: the push right before the step whose clock equals ``push_step``, the
    gripper override on every step whose clock lies in the opening window.  ``events`` lists what fired as
    ``(slot, reset seed, step, kind)`` tuples, so a run can record its disturbances.
    """

    def __init__(self, env: Any, schedule: DisturbanceSchedule = DEFAULT_SCHEDULE) -> None:
        self._env = env
        self.schedule = schedule
        self.events: list[tuple[int, int, int, str]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)

    def step(self, actions: np.ndarray, slots=None):
        """Apply this step's disturbances to ``slots`` (all running slots by default), then step them."""
        env, schedule = self._env, self.schedule
        actions = np.array(actions, dtype=np.float64, copy=True)
        stepped = np.arange(env.num_envs) if slots is None else np.asarray(slots, dtype=np.int64).reshape(-1)
        clock = env.episode_step[stepped]
        if schedule.push_step >= 0:
            for slot in stepped[clock == schedule.push_step]:
                self._push_cube(int(slot), schedule.push_velocity(int(env.reset_seeds[slot])))
        forced = stepped[schedule.gripper_forced_open(clock)]
        if forced.size:
            actions[forced, -1] = 1.0  # >= 0 opens the fingers (LiftEnv._advance)
            self.events += [(int(s), int(env.reset_seeds[s]), int(env.episode_step[s]), "gripper_open")
                            for s in forced]
        return env.step(actions, slots=slots)

    def _push_cube(self, slot: int, velocity_xy: np.ndarray) -> None:
        env = self._env
        env.set_cube_velocity(slot, velocity_xy)
        self.events.append((slot, int(env.reset_seeds[slot]), int(env.episode_step[slot]), "cube_push"))
