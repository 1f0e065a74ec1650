"""Restore-and-branch continuations: one trial = restore → warm-up → expert until the first terminal event.

A continuation is a pure function of ``(snapshot, branch_seed, expert settings, horizon, warm-up)``; the
protocol itself (verified restore, warm-up with clock compensation, the ``"remaining_budget"`` or ``"fixed"``
clock, the horizon cut, the first terminal event) is :class:`kintsugi_sim.task.continuation.Continuations`
with the expert as the actor (:class:`~kintsugi_sim.task.continuation.ExpertActor`: its ``reset([slot],
[branch_seed])`` seeds the continuation randomness ν of that slot only).  A success during warm-up is
recorded as ``warmup_success`` with zero policy steps; running out of ``horizon`` before the native budget
(or, in fixed mode, at all) as ``"horizon"``; a state without native budget left is refused.  A trial counts
as a success when the task's success predicate holds at its terminal step.

:class:`ContinuationRunner` keeps all slots of a batched env busy: when a trial ends, the next pending
trial is restored into the freed slot.  If the env's ``step`` accepts ``slots=`` only the live trials are
advanced; otherwise slots without work are reset and stepped as padding, and their episodes are never
recorded.  Trial outcomes do not depend on slot, neighbours or order because every slot
is an independent ``MjData`` and the expert's noise generator is per slot.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from kintsugi_sim.task.continuation import (
    NO_BUDGET,
    ContinuationProtocol,
    ContinuationResult,
    Continuations,
    ExpertActor,
)
from kintsugi_sim.task.snapshot import Snapshot
from kintsugi_stats.protocol import HORIZON, WARMUP_STEPS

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
        protocol = ContinuationProtocol(horizon=int(horizon), warmup_steps=int(warmup_steps), clock=clock)
        self.continuations = Continuations(env, ExpertActor(expert), protocol)
        self.clock = clock
        self.env = env
        self.expert = expert
        self.horizon = protocol.horizon
        self.warmup_steps = protocol.warmup_steps
        if snapshot_loader is None:
            snapshot_loader = Snapshot.from_bytes
        self._load = snapshot_loader
        self._cache: dict[str, Any] = {}
        self.stats = RunnerStats()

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
        env, continuations = self.env, self.continuations
        started = time.perf_counter()
        counted = (continuations.stats.policy_steps, continuations.stats.slot_steps)
        pending = deque(enumerate(trials))
        results: list[TrialOutcome | None] = [None] * len(trials)
        active: dict[int, tuple[int, TrialSpec]] = {}  # slot -> (position, spec)

        def finish(pos: int, spec: TrialSpec, ended: ContinuationResult) -> None:
            success = ended.success  # a diverged simulation is never a success, wherever the cube is
            results[pos] = TrialOutcome(spec.state_id, spec.trial_index, spec.branch_seed, spec.ladder_stage,
                                        ended.limit, success, ended.warmup_success,
                                        float(ended.policy_steps) if success else float("nan"),
                                        ended.policy_steps, "success" if success else ended.termination)
            self.stats.trials += 1

        def fill(slot: int) -> None:
            while pending:
                pos, spec = pending.popleft()
                (ended,) = continuations.restore([slot], [self._snapshot(spec.state_id, payloads)],
                                                 [spec.branch_seed])
                if ended is None:
                    active[slot] = (pos, spec)
                    return
                if ended.termination == NO_BUDGET:
                    raise ValueError(
                        f"state {spec.state_id} has no native budget left "
                        f"(episode_step={int(env.episode_step[slot])}); it is not eligible for branching"
                    )
                finish(pos, spec, ended)

        for slot in range(int(env.num_envs)):
            fill(slot)
        while active:
            ended_now = continuations.step()
            for ended in ended_now:
                finish(*active.pop(ended.slot), ended)
            for ended in ended_now:
                fill(ended.slot)
        self.stats.policy_steps += continuations.stats.policy_steps - counted[0]
        self.stats.slot_steps += continuations.stats.slot_steps - counted[1]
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
