"""Restore-and-branch continuations: one trial = restore → warm-up → expert until the first terminal event.

A continuation is a pure function of ``(snapshot, branch_seed, expert settings, horizon, warm-up)``:

1. ``env.restore(slot, snapshot)`` (verified) puts the saved state into a free slot — any slot, since a
   slot's physics parameters are part of its snapshot;
2. ``env.warm_up([slot], warmup_steps)`` holds the previous action and compensates the episode clock and
   command timer; a success during warm-up is recorded as ``warmup_success`` with zero policy steps;
3. ``expert.reset([slot], [branch_seed])`` seeds the continuation randomness ν of that slot only;
4. the expert acts for at most ``min(horizon, max_episode_steps - episode_step)`` policy steps (clock mode
   ``"remaining_budget"``, the paper's) or exactly ``horizon`` policy steps whatever the episode clock
   (clock mode ``"fixed"``: the slot's clock is rewound with ``env.rewind_clock``); only the first terminal
   event of the slot counts (``success``, ``timeout``, ``cube_dropped`` ...). Running out of ``horizon``
   before the native budget (or, in fixed mode, at all) is recorded as ``"horizon"``.

:class:`ContinuationRunner` keeps all slots of a batched env busy: when a trial ends, the next pending
trial is restored into the freed slot.  If the env's ``step`` accepts ``slots=`` only the live trials are
advanced; otherwise slots without work are reset and stepped as padding, and their episodes are never
recorded.  Trial outcomes do not depend on slot, neighbours or order because every slot
is an independent ``MjData`` and the expert's noise generator is per slot.
"""

from __future__ import annotations

import inspect
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.task.snapshot import Snapshot
from kintsugi_stats.protocol import HORIZON, WARMUP_STEPS

#: Termination code of a continuation that used up ``horizon`` before its native episode budget.
HORIZON_CODE = "horizon"
#: How the episode clock bounds a continuation (see :mod:`kintsugi_sim.campaign_config`).
CLOCK_MODES = ("remaining_budget", "fixed")

#: Columns produced by the runner for each trial (the campaign adds the identity columns).
OUTCOME_COLUMNS = (
    "state_id", "trial_index", "branch_seed", "ladder_stage", "horizon", "success", "warmup_success",
    "steps_to_success", "policy_steps", "termination",
)


@dataclass(frozen=True)
class TrialSpec:
    """One continuation to run.

    Attributes
    ----------
    state_id : str
        Content hash of the snapshot to restore.
    trial_index : int
        Zero-based continuation index from this state (key column).
    branch_seed : int
        Seed of the expert's continuation randomness for this trial.
    ladder_stage : int
        Ladder stage (1-based) that planned this trial.
    """

    state_id: str
    trial_index: int
    branch_seed: int
    ladder_stage: int = 1


@dataclass
class TrialOutcome:
    """Outcome of one continuation (one row of the runner's output)."""

    state_id: str
    trial_index: int
    branch_seed: int
    ladder_stage: int
    horizon: int          # policy-step limit actually applied: min(H, remaining native budget)
    success: bool
    warmup_success: bool
    steps_to_success: float  # policy steps until success (0 for warm-up success), NaN on failure
    policy_steps: int     # policy steps executed (elapsed continuation time in control steps)
    termination: str


@dataclass
class RunnerStats:
    """Work counters of a runner (for benchmarks and progress), not part of any table."""

    trials: int = 0
    policy_steps: int = 0       # expert actions applied to live trials
    slot_steps: int = 0         # slot-steps simulated, including warm-up and padding
    wall_time_s: float = 0.0


class ContinuationRunner:
    """Runs continuations on one batched environment with one expert.

    Parameters
    ----------
    env : LiftEnv-like
        Batched environment obeying the kintsugi_sim API contract (``restore``, ``warm_up``, ``step``,
        ``reset``, ``privileged_obs``, ``episode_step``, ``max_episode_steps``, ``num_envs``).
    expert : Expert-like
        ``reset(slots, seeds)`` and ``act(obs) -> (N, 7)``, with ``expert_id``.
    horizon : int
        Maximum policy steps per continuation (the paper's H = 240).
    warmup_steps : int
        Hold steps after a restore (5 in the paper).
    snapshot_loader : callable
        ``bytes -> Snapshot``; defaults to ``kintsugi_sim.task.snapshot.Snapshot.from_bytes``.
    clock : {"remaining_budget", "fixed"}
        ``"remaining_budget"``: at most ``min(horizon, remaining native budget)`` policy steps;
        ``"fixed"``: exactly ``horizon`` policy steps available, the env's clock rewound after warm-up
        (needs ``env.rewind_clock(slot, steps_left)``).
    """

    def __init__(self, env: Any, expert: Any, horizon: int = HORIZON, warmup_steps: int = WARMUP_STEPS,
                 snapshot_loader: Callable[[bytes], Any] | None = None, clock: str = "remaining_budget"):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1 policy step, got {horizon}")
        if warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {warmup_steps}")
        if clock not in CLOCK_MODES:
            raise ValueError(f"clock must be one of {CLOCK_MODES}, got {clock!r}")
        if clock == "fixed":
            if not callable(getattr(env, "rewind_clock", None)):
                raise ValueError(f"clock='fixed' needs env.rewind_clock(slot, steps_left); "
                                 f"{type(env).__name__} has none")
            if horizon > int(env.max_episode_steps):
                raise ValueError(f"clock='fixed': horizon {horizon} exceeds the env's native budget "
                                 f"{int(env.max_episode_steps)}")
        self.clock = clock
        self.env = env
        self.expert = expert
        self.horizon = int(horizon)
        self.warmup_steps = int(warmup_steps)
        if snapshot_loader is None:
            snapshot_loader = Snapshot.from_bytes
        self._load = snapshot_loader
        self._cache: dict[str, Any] = {}
        self.stats = RunnerStats()
        try:
            self._slot_step = "slots" in inspect.signature(env.step).parameters
        except (TypeError, ValueError):  # pragma: no cover - builtins without signatures
            self._slot_step = False

    def _snapshot(self, state_id: str, payloads: dict[str, bytes]) -> Any:
        snap = self._cache.get(state_id)
        if snap is None:
            if state_id not in payloads:
                raise KeyError(f"no snapshot bytes for state_id {state_id}")
            snap = self._load(payloads[state_id])
            stored_id = getattr(snap, "state_id", state_id)
            if stored_id != state_id:
                raise ValueError(f"snapshot bytes hash to state_id {stored_id}, expected {state_id}")
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[state_id] = snap
        return snap

    def run(self, trials: Sequence[TrialSpec], payloads: dict[str, bytes]) -> list[TrialOutcome]:
        """Run ``trials``; ``payloads`` maps each state_id to its serialized snapshot.

        Returns
        -------
        list of TrialOutcome
            In the order of ``trials``.
        """
        env, expert = self.env, self.expert
        n_slots = int(env.num_envs)
        started = time.perf_counter()
        pending = deque(enumerate(trials))
        results: list[TrialOutcome | None] = [None] * len(trials)
        # slot -> [position, spec, limit, steps_done]
        active: dict[int, list] = {}
        padding: set[int] = set()
        need_reset: set[int] = set(range(n_slots))  # slot state unknown until restored or reset

        def fill(slot: int) -> None:
            while pending:
                pos, spec = pending.popleft()
                env.restore(slot, self._snapshot(spec.state_id, payloads), verify=True)
                warm = bool(np.asarray(env.warm_up([slot], self.warmup_steps))[0])
                self.stats.slot_steps += self.warmup_steps
                if self.clock == "fixed":
                    env.rewind_clock(slot, self.horizon)
                limit = min(self.horizon, int(env.max_episode_steps) - int(env.episode_step[slot]))
                if limit < 1 and not warm:
                    raise ValueError(
                        f"state {spec.state_id} has no native budget left "
                        f"(episode_step={int(env.episode_step[slot])}); it is not eligible for branching"
                    )
                if warm:
                    results[pos] = TrialOutcome(spec.state_id, spec.trial_index, spec.branch_seed,
                                                spec.ladder_stage, max(limit, 0), True, True, 0.0, 0,
                                                "success")
                    self.stats.trials += 1
                    continue
                expert.reset(np.array([slot]), np.array([spec.branch_seed], dtype=np.int64))
                active[slot] = [pos, spec, limit, 0]
                need_reset.discard(slot)
                padding.discard(slot)
                return
            # Nothing left to run here: keep the slot alive as padding (unless steps can skip it).
            if self._slot_step:
                return
            if slot in need_reset or slot not in padding:
                env.reset(slots=[slot])
                need_reset.discard(slot)
                padding.add(slot)

        for slot in range(n_slots):
            fill(slot)
        obs = env.privileged_obs()
        while active:
            actions = np.asarray(expert.act(obs), dtype=np.float64)
            if self._slot_step:
                live = np.fromiter(sorted(active), dtype=np.int64)
                step = env.step(actions, slots=live)
                self.stats.slot_steps += len(live)
            else:
                step = env.step(actions)
                self.stats.slot_steps += n_slots
            self.stats.policy_steps += len(active)
            done_or_trunc = np.asarray(step.terminated) | np.asarray(step.truncated)
            refill: list[int] = []
            for slot in list(active):
                record = active[slot]
                record[3] += 1
                pos, spec, limit, steps = record
                if done_or_trunc[slot]:
                    code = str(step.termination[slot])
                    success = bool(step.success[slot]) or code == "success"
                    if self.clock == "fixed" and code == "timeout":
                        code = HORIZON_CODE  # the rewound clock ran out exactly at the fixed horizon
                elif steps >= limit:
                    code, success = HORIZON_CODE, False
                else:
                    continue
                results[pos] = TrialOutcome(spec.state_id, spec.trial_index, spec.branch_seed,
                                            spec.ladder_stage, limit, success, False,
                                            float(steps) if success else float("nan"), steps,
                                            "success" if success else code)
                self.stats.trials += 1
                del active[slot]
                refill.append(slot)
            for slot in padding:
                if done_or_trunc[slot]:
                    refill.append(slot)
                    need_reset.add(slot)
            for slot in refill:
                padding.discard(slot)
                fill(slot)
            obs = env.privileged_obs() if refill else step.obs
        self.stats.wall_time_s += time.perf_counter() - started
        missing = [i for i, r in enumerate(results) if r is None]
        if missing:  # pragma: no cover - would be a bug in the loop above
            raise RuntimeError(f"runner lost {len(missing)} trial(s)")
        return results  # type: ignore[return-value]


def outcomes_frame(outcomes: Sequence[TrialOutcome]) -> pd.DataFrame:
    """Tidy frame of runner outcomes with stable dtypes (columns :data:`OUTCOME_COLUMNS`)."""
    frame = pd.DataFrame([o.__dict__ for o in outcomes], columns=list(OUTCOME_COLUMNS))
    return frame.astype({
        "state_id": str, "trial_index": "int64", "branch_seed": "int64", "ladder_stage": "int64",
        "horizon": "int64", "success": bool, "warmup_success": bool, "steps_to_success": "float64",
        "policy_steps": "int64", "termination": str,
    })


# -- work units for executors ---------------------------------------------------------------------


@dataclass(frozen=True)
class BranchUnit:
    """A batch of trials on states of one condition, with the snapshot bytes they need."""

    condition_id: str | None
    trials: tuple[TrialSpec, ...]
    payloads: dict[str, bytes] = field(repr=False)


@dataclass(frozen=True)
class BranchWorkerFactory:
    """Picklable recipe of a branch worker: builds env(s) and expert inside the worker process.

    Attributes
    ----------
    env_factory : callable
        ``(num_envs, condition_id) -> env``; module-level (picklable) function.
    expert_factory : callable
        ``(num_envs) -> expert``; module-level function or ``functools.partial`` of a class.
    num_envs : int
        Slots per worker environment.
    horizon, warmup_steps : int
        Continuation protocol, see :class:`ContinuationRunner`.
    snapshot_loader : callable or None
        ``bytes -> Snapshot``; None uses :class:`kintsugi_sim.task.snapshot.Snapshot`.
    clock : str
        Clock mode, see :class:`ContinuationRunner`.
    """

    env_factory: Callable[[int, str | None], Any]
    expert_factory: Callable[[int], Any]
    num_envs: int = 8
    horizon: int = HORIZON
    warmup_steps: int = WARMUP_STEPS
    snapshot_loader: Callable[[bytes], Any] | None = None
    clock: str = "remaining_budget"

    def __call__(self) -> BranchWorker:
        return BranchWorker(self)


class BranchWorker:
    """Executor-side worker: one runner per condition, built on first use."""

    def __init__(self, factory: BranchWorkerFactory):
        self.factory = factory
        self._runners: dict[str | None, ContinuationRunner] = {}

    def runner(self, condition_id: str | None) -> ContinuationRunner:
        runner = self._runners.get(condition_id)
        if runner is None:
            f = self.factory
            env = f.env_factory(f.num_envs, condition_id)
            runner = ContinuationRunner(env, f.expert_factory(f.num_envs), horizon=f.horizon,
                                        warmup_steps=f.warmup_steps, snapshot_loader=f.snapshot_loader,
                                        clock=f.clock)
            self._runners[condition_id] = runner
        return runner

    def __call__(self, unit: BranchUnit) -> tuple[pd.DataFrame, RunnerStats]:
        runner = self.runner(unit.condition_id)
        before = RunnerStats(**runner.stats.__dict__)
        frame = outcomes_frame(runner.run(unit.trials, unit.payloads))
        after = runner.stats
        delta = RunnerStats(
            trials=after.trials - before.trials,
            policy_steps=after.policy_steps - before.policy_steps,
            slot_steps=after.slot_steps - before.slot_steps,
            wall_time_s=after.wall_time_s - before.wall_time_s,
        )
        return frame, delta
