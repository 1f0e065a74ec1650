"""Closed-loop evaluation of a visuomotor policy in batched slots → ``eval_outcomes`` rows.

The policy sees only what the dataset holds: both views (rendered at the dataset's image size), the 8-D
state and the instruction.  It is queried once per executed chunk — when a slot's action queue is empty —
and only the queried slots are rendered (on Mesa llvmpipe rendering dominates the cost).  Queues are per
slot and emptied at the start of every attempt.  Each queried slot's chunk is computed from its own
observation alone (:mod:`kintsugi_sim.policy.inference`), so an attempt's row does not depend on the batch
it ran in.

Start sets (:class:`StartSet`):

* **nominal** — Protocol B clean track: start ``i`` is a nominal reset from ``reset_seeds(eval_seed, 0, n)[i]``;
  the attempt runs until a terminal event or the 250-step timeout; with ``disturbances`` (the disturbed
  track) the schedule of :mod:`kintsugi_sim.disturbances` pushes the cube and forces the gripper open;
* **snapshots** — frozen states, under the restoration protocol of
  :class:`~kintsugi_sim.task.continuation.Continuations`: restore, 5 warm-up steps (clock-compensated; a
  success during warm-up is recorded with ``termination = "warmup_success"`` and 0 steps), then at most
  ``horizon`` (240) policy steps, never past the snapshot's remaining native 250-step budget (a state
  without any budget left is refused).

A batch of starts runs together in the env's slots until its last attempt ends; the policy is the actor of
:class:`~kintsugi_sim.task.continuation.Continuations` (a nominal batch starts with
:meth:`~kintsugi_sim.task.continuation.Continuations.reset`, a frozen-state batch with
:meth:`~kintsugi_sim.task.continuation.Continuations.restore`).

``eval_seed`` of an attempt is a pure function of (eval seed, start_id, attempt_index), so any two policies
evaluated on the same start set see identical starts and seeds; a stochastic policy may use it.

How to evaluate is one :class:`~kintsugi_sim.policy.eval_settings.EvalSettings` (image size, slots,
attempts, seed, condition, horizon, disturbances); what the rows are about is one
:class:`~kintsugi_sim.policy.eval_settings.EvalLabels` (protocol, track, variant, matching, training
seed), which the caller applies to the finished rows (:meth:`EvalResult.labelled`): labels never enter the
simulation loop.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from kintsugi_sim.demos.features import SCENE_KEY, STATE_KEY, TASK_INSTRUCTION, WRIST_KEY
from kintsugi_sim.disturbances import DisturbedEnv
from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
from kintsugi_sim.policy.inference import predict_chunks
from kintsugi_sim.seeds import reset_seeds
from kintsugi_sim.task.continuation import NO_BUDGET, ContinuationProtocol, Continuations
from kintsugi_sim.task.failure_modes import FailureTracker
from kintsugi_sim.task.snapshot import Snapshot

__all__ = ["StartSet", "EvalStats", "EvalResult", "nominal_starts", "snapshot_starts", "evaluate_policy",
           "repeated_outcomes"]


@dataclass(frozen=True)
class StartSet:
    """Starts of an evaluation: ``start_ids`` and either reset seeds or serialized snapshots."""

    kind: str
    start_ids: tuple[str, ...]
    reset_seeds: tuple[int, ...] = ()
    snapshots: tuple[bytes, ...] = ()

    def __len__(self) -> int:
        return len(self.start_ids)


def nominal_starts(count: int, eval_seed: int) -> StartSet:
    """``count`` nominal resets drawn from ``eval_seed`` (start_id ``nominal-<reset seed>``)."""
    if count < 1:
        raise ValueError(f"nominal start count must be >= 1, got {count}")
    seeds = reset_seeds(eval_seed, 0, count)
    return StartSet("nominal", tuple(f"nominal-{int(s)}" for s in seeds), reset_seeds=tuple(int(s) for s in seeds))


def snapshot_starts(snapshots: pd.DataFrame) -> StartSet:
    """Frozen-state starts from a ``snapshots`` table (start_id = state_id)."""
    for column in ("state_id", "bytes"):
        if column not in snapshots.columns:
            raise ValueError(f"snapshots table has no {column!r} column")
    return StartSet("snapshots", tuple(str(s) for s in snapshots["state_id"]),
                    snapshots=tuple(bytes(b) for b in snapshots["bytes"]))


@dataclass
class EvalStats:
    """Where evaluation time went (seconds) and how many policy steps / queries / renders it made."""

    render_s: float = 0.0
    physics_s: float = 0.0
    policy_s: float = 0.0
    total_s: float = 0.0
    policy_steps: int = 0
    queries: int = 0
    renders: int = 0
    #: Starts evaluated more than once, and those of them whose attempts did not all end alike.
    repeated_starts: int = 0
    mixed_outcome_starts: int = 0

    def add(self, other: EvalStats) -> None:
        for name in self.__dataclass_fields__:
            setattr(self, name, getattr(self, name) + getattr(other, name))


@dataclass
class EvalResult:
    """Rows of an evaluation (``eval_outcomes`` without the label columns until :meth:`labelled`) and timings."""

    outcomes: pd.DataFrame
    stats: EvalStats = field(default_factory=EvalStats)

    def labelled(self, labels: EvalLabels) -> EvalResult:
        """The same result with ``labels`` applied: the rows of an ``eval_outcomes`` table."""
        return EvalResult(outcomes=labels.apply(self.outcomes), stats=self.stats)


def _final_positions(env, slot: int) -> dict:
    """Cube and goal positions (m, world) at the end of an attempt: diagnostics, never policy inputs.

    Also the cube-to-goal error split along the scene camera's ray through the goal (``err_along_ray_m``,
    signed, + = towards the camera) and across it (``err_across_ray_m``): a policy that aligns the cube with
    the goal in the image but misjudges depth leaves a large along-ray and a small across-ray error.
    """
    import mujoco

    from kintsugi_sim.task.scene import SCENE_CAMERA

    obs = env.privileged_obs()[slot]
    cube, goal = obs[18:21], obs[35:38]
    model, data = env.models[slot], env.datas[slot]
    mujoco.mj_camlight(model, data)
    camera = data.cam_xpos[model.camera(SCENE_CAMERA).id]
    ray = (camera - goal) / np.linalg.norm(camera - goal)
    error = cube - goal
    along = float(error @ ray)
    out = {f"{name}_{axis}": float(value) for name, vec in (("final_cube", cube), ("goal", goal))
           for axis, value in zip("xyz", vec)}
    out.update(err_along_ray_m=along, err_across_ray_m=float(np.linalg.norm(error - along * ray)))
    return out


def _attempt_seed(eval_seed: int, start_id: str, attempt: int) -> int:
    key = hashlib.sha256(f"{start_id}".encode()).digest()
    words = [int.from_bytes(key[i:i + 4], "little") for i in range(0, 8, 4)]
    return int(np.random.SeedSequence(int(eval_seed), spawn_key=(*words, int(attempt))).generate_state(1)[0])


def _observation(env, slots: np.ndarray, torch) -> dict:
    images = env.render(slots)
    to_tensor = lambda a: torch.from_numpy(a).permute(0, 3, 1, 2).float().div_(255.0)  # noqa: E731
    return {SCENE_KEY: to_tensor(images["scene"]), WRIST_KEY: to_tensor(images["wrist"]),
            STATE_KEY: torch.as_tensor(env.vla_state()[slots], dtype=torch.float32),
            "task": [TASK_INSTRUCTION] * len(slots)}


class _PolicyActor:
    """A visuomotor policy as the actor: queried once per executed chunk, per-slot queues emptied per attempt.

    ``observe`` feeds the failure tracker of the running batch; the render / policy times and the query and
    render counts go to ``stats``.
    """

    def __init__(self, policy, env, stats: EvalStats, torch) -> None:
        self.policy, self.env, self.stats, self.torch = policy, env, stats, torch
        self.n_exec = int(policy.config.n_action_steps)
        self.queue: list[list] = [[] for _ in range(env.num_envs)]
        self.tracker: FailureTracker | None = None

    def begin(self, slots: np.ndarray, seeds) -> None:
        for s in slots:
            self.queue[int(s)] = []

    def act(self, obs: np.ndarray, live: np.ndarray) -> np.ndarray:
        torch, stats, queue = self.torch, self.stats, self.queue
        need = np.array([s for s in live if not queue[s]], dtype=np.int64)
        if need.size:
            t0 = time.perf_counter()
            observation = _observation(self.env, need, torch)
            t1 = time.perf_counter()
            with torch.inference_mode():
                chunk = predict_chunks(self.policy, observation)[:, :self.n_exec].cpu().numpy().astype(np.float64)
            stats.render_s += t1 - t0
            stats.policy_s += time.perf_counter() - t1
            stats.queries += 1
            stats.renders += len(need)
            for k, s in enumerate(need):
                queue[s] = list(chunk[k])
        actions = np.zeros((self.env.num_envs, 7))
        for s in live:
            actions[s] = queue[s].pop(0)
        return actions

    def observe(self, result, live: np.ndarray) -> None:
        self.tracker.observe(self.env, live)


def evaluate_policy(policy, starts: StartSet, settings: EvalSettings, *, env=None, batch_indices=None,
                    progress: bool = False) -> EvalResult:
    """Run ``settings.attempts`` attempts from every start; one unlabelled row per attempt.

    Parameters
    ----------
    policy : lerobot PreTrainedPolicy
        Needs ``predict_action_chunk(batch) -> (B, K, 7)`` and ``config.n_action_steps``.
    starts : StartSet
        Nominal resets or frozen states.
    settings : EvalSettings
        How to evaluate (image size, slots, attempts, seed, condition, horizon, disturbances).
    env : LiftEnv, optional
        An env to run in (``E`` slots, as :meth:`EvalSettings.make_env` builds it); kept open.  Default:
        built here and closed at the end.
    batch_indices : sequence of int, optional
        Run only these batches of the job list (job ``j`` = start ``j // attempts``, attempt
        ``j % attempts``; batch ``b`` = jobs ``b * E`` to ``(b + 1) * E - 1``), in the given order; default
        all.  A batch's rows do not depend on which other batches run (this is how
        :mod:`kintsugi_sim.policy.parallel_eval` splits an evaluation across processes).
    progress : bool
        tqdm bar over batches.

    Returns
    -------
    EvalResult
        Rows in job order: ``start_id, attempt_index, eval_seed, condition_id, success, steps`` (policy
        steps), ``termination, warmup_success``, the final distances (m) and positions, ``failure_mode``;
        :meth:`EvalResult.labelled` puts the :data:`~kintsugi_sim.policy.eval_settings.LABEL_COLUMNS` in
        front.
    """
    import torch

    jobs = [(start, attempt) for start in range(len(starts)) for attempt in range(settings.attempts)]
    own_env = env is None
    if own_env:
        env = settings.make_env(starts)
    elif env.num_envs != settings.slots(starts):
        raise ValueError(f"env has {env.num_envs} slots, expected min(num_envs, jobs) = {settings.slots(starts)}")
    if settings.disturbances is not None:
        if starts.kind != "nominal":
            raise ValueError(f"disturbances apply to nominal starts (Protocol B), not to {starts.kind!r} starts")
        env = DisturbedEnv(env, settings.disturbances)
    stats = EvalStats()
    actor = _PolicyActor(policy, env, stats, torch)
    continuations = Continuations(env, actor, ContinuationProtocol(horizon=settings.horizon))
    rows = []
    batches = range(0, len(jobs), env.num_envs)
    if batch_indices is not None:
        batches = [batches[int(b)] for b in batch_indices]
    if progress:
        from tqdm.auto import tqdm

        batches = tqdm(batches, desc="eval", unit="batch")
    started = time.perf_counter()
    policy.eval()
    try:
        for first in batches:
            batch = jobs[first:first + env.num_envs]
            slots = np.arange(len(batch))
            if starts.kind == "nominal":
                continuations.reset(slots, [starts.reset_seeds[s] for s, _ in batch])
                ended = [None] * len(batch)
            else:
                ended = continuations.restore(slots, [Snapshot.from_bytes(starts.snapshots[s]) for s, _ in batch])
                for slot, result in zip(slots, ended):
                    if result is not None and result.termination == NO_BUDGET:
                        raise ValueError(f"start {starts.start_ids[batch[slot][0]]} has no native budget left "
                                         f"(episode_step={int(env.episode_step[slot])}); it cannot be evaluated")
            actor.tracker = FailureTracker.empty(len(batch))
            actor.tracker.observe(env, slots)
            for result in continuations.run():
                ended[result.slot] = result
            tracker = actor.tracker
            for slot, (s, attempt) in zip(slots, batch):
                result = ended[slot]
                code = "warmup_success" if result.warmup_success else result.termination
                success = code in ("success", "warmup_success")
                rows.append(dict(start_id=starts.start_ids[s], attempt_index=int(attempt),
                                 eval_seed=_attempt_seed(settings.eval_seed, starts.start_ids[s], attempt),
                                 condition_id=env.condition.condition_id,
                                 success=success, steps=int(result.policy_steps),
                                 termination=code, warmup_success=bool(result.warmup_success),
                                 final_goal_dist=float(tracker.final_goal_dist_m[slot]),
                                 **_final_positions(env, int(slot)),
                                 min_goal_dist=float(tracker.min_goal_dist_m[slot]),
                                 failure_mode=tracker.classify(int(slot), success, code)))
    finally:
        if own_env:
            env.close()
    stats.policy_steps, stats.physics_s = continuations.stats.policy_steps, continuations.stats.step_s
    stats.total_s = time.perf_counter() - started
    outcomes = pd.DataFrame(rows)
    stats.repeated_starts, stats.mixed_outcome_starts = repeated_outcomes(outcomes)
    return EvalResult(outcomes=outcomes, stats=stats)


def repeated_outcomes(outcomes: pd.DataFrame) -> tuple[int, int]:
    """``(starts with more than one attempt, those whose attempts did not all succeed or all fail)``."""
    if outcomes.empty:
        return 0, 0
    per_start = outcomes.groupby("start_id")["success"].agg(["nunique", "size"])
    return int((per_start["size"] > 1).sum()), int((per_start["nunique"] > 1).sum())
