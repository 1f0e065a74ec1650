"""The restoration protocol, written once: restore → warm-up → horizon-clipped run → first terminal event.

:class:`Continuations` runs one continuation per slot of a batched env, with the actor that chooses the
actions plugged in (an expert in the branch engine, a visuomotor policy in evaluation, an expert that also
records frames in recovery recording).  A continuation started by :meth:`Continuations.restore`:

1. ``env.restore(slot, snapshot, verify=True)`` for every started slot, then one ``env.warm_up(slots,
   warmup_steps)`` (skipped when ``warmup_steps`` is 0): the previous action is held, the episode clock and
   command timer are compensated; a slot solved during warm-up ends at once (``warmup_success``, zero
   policy steps, termination ``"success"``);
2. clock: with ``clock="remaining_budget"`` the slot gets ``limit = min(horizon, max_episode_steps -
   episode_step)`` policy steps; with ``clock="fixed"`` ``env.rewind_clock(slot, horizon)`` gives it
   exactly ``horizon`` whatever the snapshot's clock.  A slot with ``limit < 1`` ends at once with
   termination :data:`NO_BUDGET` (the caller decides whether that is an error);
3. ``actor.begin(slots, seeds)`` for the slots that will act (seeds the actor's per-slot randomness);
4. every :meth:`Continuations.step` asks ``actor.act(obs, live)`` for the actions of the live slots, steps
   them, calls ``actor.observe(result, live)`` when the actor has it, and ends each live slot at its first
   terminal event: the env's termination code (``success``, ``timeout``, ``cube_dropped``, ``unstable``;
   ``timeout`` reads :data:`HORIZON_CODE` under the fixed clock, whose rewound clock runs out exactly at
   the horizon), else :data:`HORIZON_CODE` once ``limit`` policy steps are used up.  A terminal event
   takes precedence over the horizon at the same step;
5. with ``hold_steps > 0`` a success does not end the slot yet: it keeps acting for up to ``hold_steps``
   more control steps (a demonstration's hold frames; :meth:`env.continue_after_success` reopens it after
   every success, a non-success terminal event ends the hold early).  Hold steps are not policy steps.

:meth:`Continuations.reset` starts fresh episodes instead (``env.reset``): no warm-up, no clock change and
no horizon; they run on their native budget to their first terminal event.

Slots are independent: a continuation's result depends on its snapshot, its seed and the actor, never on
the slot, its neighbours or when it was started.  Envs whose ``step`` takes ``slots=`` advance only the
live slots; for others every slot is stepped and the idle ones are kept running as padding (reset before
the step, again after each of their terminal events), their episodes never reported.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from kintsugi_stats.protocol import HORIZON, WARMUP_STEPS
from kintsugi_stats.validation import check_int_at_least

__all__ = ["CLOCK_MODES", "HORIZON_CODE", "NO_BUDGET", "Actor", "ContinuationProtocol", "ContinuationResult",
           "ContinuationStats", "Continuations", "ExpertActor"]

#: How the episode clock bounds a continuation: the snapshot's remaining native budget, or a fixed horizon.
CLOCK_MODES = ("remaining_budget", "fixed")
#: Termination code of a continuation that used up its policy-step limit without a terminal event.
HORIZON_CODE = "horizon"
#: Termination code of a restored continuation whose snapshot leaves no native budget (no step was run).
NO_BUDGET = "no_budget"


class Actor(Protocol):
    """What :class:`Continuations` needs of the actor (``observe(result, live)`` is optional)."""

    def begin(self, slots: np.ndarray, seeds: np.ndarray | None) -> None:
        """Start the continuations of ``slots`` (int64, (k,)) with ``seeds`` (int64, (k,), or None)."""

    def act(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        """Actions (N, 7) for all N slots given the privileged observation (N, 45); rows outside ``live`` are ignored."""


@dataclass(frozen=True)
class ContinuationProtocol:
    """Settings of the restoration protocol.

    Attributes
    ----------
    horizon : int
        Most policy steps of a restored continuation (control steps; the paper's H = 240).
    warmup_steps : int
        Hold steps right after a restore, not counted on the episode clock (control steps; 5 in the paper,
        0 for recovery recording, whose frames start at the restored state).
    clock : {"remaining_budget", "fixed"}
        ``"remaining_budget"``: at most ``min(horizon, remaining native budget)`` policy steps; ``"fixed"``:
        exactly ``horizon``, the slot's clock rewound after warm-up (needs ``env.rewind_clock``).
    hold_steps : int
        Control steps the actor keeps acting after the first success (demonstration hold frames; 0 ends
        the continuation at its success).
    """

    horizon: int = HORIZON
    warmup_steps: int = WARMUP_STEPS
    clock: str = "remaining_budget"
    hold_steps: int = 0

    def __post_init__(self) -> None:
        for name, low, label in (("horizon", 1, "horizon (policy steps)"), ("warmup_steps", 0, "warmup_steps"),
                                 ("hold_steps", 0, "hold_steps")):
            object.__setattr__(self, name, check_int_at_least(getattr(self, name), label, low))
        if self.clock not in CLOCK_MODES:
            raise ValueError(f"clock must be one of {CLOCK_MODES}, got {self.clock!r}")


@dataclass(frozen=True)
class ContinuationResult:
    """How one continuation ended.

    Attributes
    ----------
    slot : int
        Env slot it ran in.
    termination : str
        The first terminal event: the env's code (``"success"``, ``"timeout"``, ``"cube_dropped"``,
        ``"unstable"``), :data:`HORIZON_CODE` or :data:`NO_BUDGET`; ``"success"`` for a warm-up success.
    solved : bool
        The task's success predicate held at the end (at the terminal step, or during warm-up).  It can be
        true with another code, e.g. ``"unstable"``, which takes precedence over ``"success"``.
    warmup_success : bool
        Solved during warm-up (no policy step was taken).
    policy_steps : int
        Policy steps taken until the terminal event (control steps).
    hold_steps : int
        Control steps taken after the first success (see :attr:`ContinuationProtocol.hold_steps`).
    limit : int
        Policy-step limit that applied (control steps): ``min(horizon, remaining native budget)`` (at
        least 0), ``horizon`` under the fixed clock, the native budget for a :meth:`Continuations.reset`
        start.
    """

    slot: int
    termination: str
    solved: bool
    warmup_success: bool
    policy_steps: int
    hold_steps: int
    limit: int

    @property
    def success(self) -> bool:
        """The first terminal event is a success (or the warm-up solved the task)."""
        return self.termination == "success"


@dataclass
class ContinuationStats:
    """Work counters (for benchmarks and progress), not part of any table.

    Attributes
    ----------
    policy_steps : int
        Actions applied to live slots (control steps, hold steps included).
    slot_steps : int
        Slot-steps simulated: warm-up, live and padding steps (control steps).
    step_s : float
        Time spent in ``env.step`` (seconds).
    """

    policy_steps: int = 0
    slot_steps: int = 0
    step_s: float = 0.0


class ExpertActor:
    """An expert as the actor: ``begin`` re-seeds its per-slot noise, ``act`` is the expert's ``act(obs)``.

    Parameters
    ----------
    expert : Expert-like
        ``reset(slots, seeds)`` and ``act(obs (N, 45)) -> (N, 7)``.
    """

    def __init__(self, expert: Any) -> None:
        self.expert = expert

    def begin(self, slots: np.ndarray, seeds: np.ndarray | None) -> None:
        if seeds is None:
            raise ValueError("an expert continuation needs one seed per slot, got seeds=None")
        self.expert.reset(slots, seeds)

    def act(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        return self.expert.act(obs)


@dataclass
class _Running:
    limit: int
    policy_steps: int = 0
    hold_steps: int = 0
    hold_left: int = -1     # >= 0 while holding after the first success
    solved: bool = False


class Continuations:
    """Continuations in the slots of one batched env with one actor (see the module docstring).

    Parameters
    ----------
    env : LiftEnv-like
        ``restore``, ``warm_up``, ``step``, ``reset``, ``privileged_obs``, ``episode_step``,
        ``max_episode_steps``, ``num_envs``; ``rewind_clock`` for the fixed clock and
        ``continue_after_success`` for hold steps.
    actor : Actor
        ``begin(slots, seeds)``, ``act(obs, live) -> (N, 7)`` and optionally ``observe(result, live)``,
        called after every step with the env's ``StepResult`` and the slots it advanced.
    protocol : ContinuationProtocol, optional
        Horizon, warm-up, clock mode and hold steps (default: the paper's).

    Attributes
    ----------
    stats : ContinuationStats
        Counters over the object's lifetime.
    """

    def __init__(self, env: Any, actor: Any, protocol: ContinuationProtocol | None = None) -> None:
        protocol = protocol or ContinuationProtocol()
        if protocol.clock == "fixed":
            if not callable(getattr(env, "rewind_clock", None)):
                raise ValueError(f"clock='fixed' needs env.rewind_clock(slot, steps_left); "
                                 f"{type(env).__name__} has none")
            if protocol.horizon > int(env.max_episode_steps):
                raise ValueError(f"clock='fixed': horizon {protocol.horizon} exceeds the env's native budget "
                                 f"{int(env.max_episode_steps)}")
        if protocol.hold_steps > 0 and not callable(getattr(env, "continue_after_success", None)):
            raise ValueError(f"hold_steps={protocol.hold_steps} needs env.continue_after_success(slots); "
                             f"{type(env).__name__} has none")
        self.env = env
        self.actor = actor
        self.protocol = protocol
        self.stats = ContinuationStats()
        self._observe = getattr(actor, "observe", None)
        try:
            self._slot_step = "slots" in inspect.signature(env.step).parameters
        except (TypeError, ValueError):  # pragma: no cover - builtins without signatures
            self._slot_step = False
        self._running: dict[int, _Running] = {}   # in start order: results come back in that order
        self._padding: set[int] = set()            # idle slots kept running for an env that steps all slots
        self._obs: np.ndarray | None = None        # the last step's observation while no slot changed since

    @property
    def live(self) -> np.ndarray:
        """Slots with a running continuation, ascending (int64, (k,))."""
        return np.fromiter(sorted(self._running), dtype=np.int64, count=len(self._running))

    def _claim(self, slots: np.ndarray) -> None:
        busy = [int(s) for s in slots if int(s) in self._running]
        if busy:
            raise RuntimeError(f"slots {busy} still run a continuation")
        self._padding.difference_update(int(s) for s in slots)
        self._obs = None

    def restore(self, slots: Sequence[int], snapshots: Sequence[Any], seeds: Sequence[int] | None = None
                ) -> list[ContinuationResult | None]:
        """Start continuations from ``snapshots`` in ``slots``: restore, warm up, set the clock, begin the actor.

        Parameters
        ----------
        slots : sequence of int, shape (k,)
            Idle slots, one per snapshot.
        snapshots : sequence of Snapshot-like, shape (k,)
            States to restore (``env.restore(slot, snapshot, verify=True)``).
        seeds : sequence of int, shape (k,), optional
            Seeds of the actor's per-slot randomness (``actor.begin``).

        Returns
        -------
        list of ContinuationResult or None, shape (k,)
            The result of a continuation that ended before its first policy step (a warm-up success, or
            :data:`NO_BUDGET`), None for one that is now running.
        """
        env, protocol = self.env, self.protocol
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        if len(snapshots) != len(slots) or (seeds is not None and len(seeds) != len(slots)):
            raise ValueError(f"restore: {len(slots)} slots, {len(snapshots)} snapshots and "
                             f"{'no' if seeds is None else len(seeds)} seeds")
        self._claim(slots)
        for slot, snapshot in zip(slots, snapshots):
            env.restore(int(slot), snapshot, verify=True)
        solved = np.zeros(len(slots), dtype=bool)
        if protocol.warmup_steps > 0:
            solved = np.asarray(env.warm_up(slots, protocol.warmup_steps), dtype=bool).reshape(-1)
            self.stats.slot_steps += protocol.warmup_steps * len(slots)
        out: list[ContinuationResult | None] = []
        begin = []
        for k, slot in enumerate(slots):
            slot = int(slot)
            if protocol.clock == "fixed":
                if not solved[k]:  # a solved slot has finished; its clock no longer matters
                    env.rewind_clock(slot, protocol.horizon)
                limit = protocol.horizon
            else:
                limit = min(protocol.horizon, int(env.max_episode_steps) - int(env.episode_step[slot]))
            if solved[k] or limit < 1:
                code = "success" if solved[k] else NO_BUDGET
                out.append(ContinuationResult(slot, code, bool(solved[k]), bool(solved[k]), 0, 0, max(limit, 0)))
                continue
            self._running[slot] = _Running(limit)
            begin.append(k)
            out.append(None)
        if begin:
            self.actor.begin(slots[begin], None if seeds is None else
                             np.asarray([seeds[k] for k in begin], dtype=np.int64))
        return out

    def reset(self, slots: Sequence[int], reset_seeds: Sequence[int], seeds: Sequence[int] | None = None) -> None:
        """Start fresh episodes in ``slots`` (``env.reset(seeds=reset_seeds, slots=slots)``), native budget only.

        Parameters
        ----------
        slots : sequence of int, shape (k,)
            Idle slots.
        reset_seeds : sequence of int, shape (k,)
            The env's reset seeds (initial scene and goal).
        seeds : sequence of int, shape (k,), optional
            Seeds of the actor's per-slot randomness (``actor.begin``).
        """
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        self._claim(slots)
        self.env.reset(seeds=list(reset_seeds), slots=slots)
        for slot in slots:
            slot = int(slot)
            self._running[slot] = _Running(int(self.env.max_episode_steps) - int(self.env.episode_step[slot]))
        self.actor.begin(slots, None if seeds is None else np.asarray(seeds, dtype=np.int64))

    def step(self) -> list[ContinuationResult]:
        """One control step of every live slot.

        Returns
        -------
        list of ContinuationResult
            The continuations that ended at this step, in the order they were started.
        """
        env, protocol = self.env, self.protocol
        if not self._running:
            return []
        live = self.live
        if not self._slot_step:
            idle = [s for s in range(int(env.num_envs)) if s not in self._running and s not in self._padding]
            for slot in idle:
                env.reset(slots=[slot])
                self._padding.add(slot)
            if idle:
                self._obs = None
        obs = env.privileged_obs() if self._obs is None else self._obs
        actions = np.asarray(self.actor.act(obs, live), dtype=np.float64)
        started = time.perf_counter()
        if self._slot_step:
            result = env.step(actions, slots=live)
            self.stats.slot_steps += len(live)
        else:
            result = env.step(actions)
            self.stats.slot_steps += int(env.num_envs)
        self.stats.step_s += time.perf_counter() - started
        self.stats.policy_steps += len(live)
        if self._observe is not None:
            self._observe(result, live)
        ended = np.asarray(result.terminated) | np.asarray(result.truncated)
        finished: list[ContinuationResult] = []
        changed = False
        for slot in list(self._running):
            run = self._running[slot]
            code = str(result.termination[slot]) if ended[slot] else "none"
            if run.hold_left >= 0:
                run.hold_steps += 1
                run.hold_left -= 1
                if code == "success" and run.hold_left > 0:
                    env.continue_after_success([slot])
                    continue
                if not (ended[slot] or run.hold_left == 0):
                    continue
                code, solved = "success", True
            else:
                run.policy_steps += 1
                if ended[slot]:
                    solved = bool(result.success[slot]) or code == "success"
                    if protocol.clock == "fixed" and code == "timeout":
                        code = HORIZON_CODE
                    if code == "success" and protocol.hold_steps > 0:
                        run.hold_left = int(protocol.hold_steps)
                        env.continue_after_success([slot])
                        continue
                elif run.policy_steps >= run.limit:
                    code, solved = HORIZON_CODE, False
                else:
                    continue
            del self._running[slot]
            changed = True
            finished.append(ContinuationResult(slot, code, solved, False, run.policy_steps, run.hold_steps, run.limit))
        for slot in list(self._padding):
            if ended[slot]:
                self._padding.discard(slot)
                changed = True
        self._obs = None if changed else result.obs
        return finished

    def run(self) -> list[ContinuationResult]:
        """Step until no slot is live; the results in the order the continuations ended (then started)."""
        finished: list[ContinuationResult] = []
        while self._running:
            finished += self.step()
        return finished
