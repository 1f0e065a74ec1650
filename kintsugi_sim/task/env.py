"""Batched lift-and-transport environment: N independent MuJoCo slots of one condition.

Each slot owns an :class:`mujoco.MjData` and its own copy of the condition's :class:`mujoco.MjModel`
(the copy carries the slot's per-episode target mass, inertia and friction; they are part of the slot's
snapshot).  One control step = one differential-IK update + ``SUBSTEPS`` physics steps, done in C: by a
single ``mj_step(..., nstep)`` call per slot (physics ``"loop"``), or by one
:class:`mujoco.batch.Batch` call for all stepped slots on ``nthread`` threads (physics ``"batch"``,
:mod:`kintsugi_sim.task.batch_physics`; bit-identical outcomes).

Action (7-D, each in [-1, 1]; values outside are clipped to the box, NaN raises):

* ``a[0:3]`` tool-centre-point translation, scaled by ``TaskConfig.delta_pos_scale_m`` (world frame);
* ``a[3:6]`` TCP rotation vector, scaled by ``TaskConfig.delta_rot_scale_rad`` (world frame);
* ``a[6]`` gripper: ``< 0`` closes, ``>= 0`` opens (binary, as Isaac Lab's lift task).

The delta pose is turned into arm joint targets by damped least squares on ``mj_jacSite`` (relative mode:
target = measured joints + Δq), so the controller itself has no hidden state.

Reset draws (per-slot seed, independent streams): cube x ∈ 0.5 ± 0.1, y ∈ ±0.25, yaw ∈ ±π/4, rejected
if within 0.10 m of a distractor; goal x ∈ [0.4, 0.6], y ∈ ±0.25, z ∈ [0.25, 0.5]; the condition's
physics profile.  The goal command is resampled when its 250-step timer runs out (never inside one
250-step episode, as Isaac Lab's 5 s resampling time).
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from kintsugi_sim.task.batch_physics import DIVERGENCE_WARNINGS, BatchPhysics, MirrorDatas, resolve_physics
from kintsugi_sim.task.conditions import MIN_OBJECT_SEPARATION_M, NOMINAL, Condition, EpisodePhysics
from kintsugi_sim.task.config import DEFAULT_TASK, OBS, TaskConfig
from kintsugi_sim.task.failure_modes import finger_contacts
from kintsugi_sim.task.observations import PRIVILEGED_DIM, fill_privileged, vla_state_from_privileged
from kintsugi_sim.task.rewards import reward_terms_from_obs
from kintsugi_sim.task.scene import (
    CONTROL_PERIOD_S,
    FINGER_OPEN_M,
    HOME_ARM_QPOS,
    SCENE_CAMERA,
    SUBSTEPS,
    WRIST_CAMERA,
    SceneIndex,
    build_model,
)
from kintsugi_sim.task.snapshot import Snapshot, SnapshotMismatchError, compare_restored
from kintsugi_sim.task.terminations import TERMINATION_CODES, is_success, termination_terms
from kintsugi_stats.protocol import WARMUP_STEPS

__all__ = ["LiftEnv", "make_env", "StepResult", "TERMINATION_CODES", "TaskState"]

#: Seed streams under a reset seed (SeedSequence spawn keys).
_STREAM_CUBE, _STREAM_GOAL, _STREAM_PHYSICS = 0, 1, 2
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass
class StepResult:
    """What one control step returns for all N slots.

    Attributes
    ----------
    obs : ndarray, float64, shape (N, 45)
        Privileged observation after the step (layout in :mod:`kintsugi_sim.task.observations`).
    reward : ndarray, shape (N,)
        Sum of :func:`kintsugi_sim.task.rewards.reward_terms` (0 for slots not stepped).
    success : ndarray of bool, shape (N,)
        Instantaneous success predicate after the step.
    terminated, truncated : ndarray of bool, shape (N,)
        Terminal event this step (success, drop, instability) / 250-step timeout this step.
    termination : ndarray of object, shape (N,)
        Code from :data:`TERMINATION_CODES` (``"none"`` while running).
    info : dict
        ``"reward_terms"`` (dict of (N,) arrays), ``"stepped"`` (bool mask of slots advanced),
        ``"episode_step"`` (N,) int.
    """

    obs: np.ndarray
    reward: np.ndarray
    success: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    termination: np.ndarray
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class TaskState:
    """The traces-table quantities of one slot (docs/method.md §3).

    Attributes
    ----------
    cube_height : float
        Cube-centre height above the table top (m).
    cube_goal_dist, ee_cube_dist : float
        Distances (m).
    grasped : bool
        Both fingers touch the cube.
    progress : float
        Staged task progress in [0, 1]: ``(reach + lift + lift * transport) / 3`` with
        ``reach = 1 - min(ee_cube_dist / 0.3, 1)``, ``lift = clip((h - h_rest) / (0.06 - h_rest), 0, 1)``,
        ``transport = 1 - min(cube_goal_dist / 0.5, 1)``.
    """

    cube_height: float
    cube_goal_dist: float
    ee_cube_dist: float
    grasped: bool
    progress: float


def _seed_rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=tuple(stream)))


def _clear_warnings(data: mujoco.MjData) -> None:
    """Zero every MuJoCo warning counter of ``data`` (as ``mj_resetData`` does)."""
    for warning in range(int(mujoco.mjtWarning.mjNWARNING)):
        data.warning[warning].number = 0
        data.warning[warning].lastinfo = 0


def _divergence_warnings(data: mujoco.MjData) -> tuple[int, ...]:
    """Counts of MuJoCo's divergence warnings (bad qpos / qvel / qacc) recorded in ``data``."""
    return tuple(int(data.warning[w].number) for w in DIVERGENCE_WARNINGS)


def _model_signature(model: mujoco.MjModel) -> str:
    sizes = (model.nq, model.nv, model.nu, model.nbody, model.ngeom, model.nmocap, model.nsite)
    names = bytes(model.names)
    return hashlib.sha256(repr(sizes).encode() + names).hexdigest()[:16]


class LiftEnv:
    """N independent slots of the cube lift-and-transport task (see module docstring).

    Use :func:`make_env` to construct.  No autoreset: finished slots stay finished until
    :meth:`reset` is called for them, and stepping a finished slot raises ``RuntimeError``.
    The task's constants come from the class attribute :attr:`task` (a frozen
    :class:`~kintsugi_sim.task.config.TaskConfig`; a subclass may set another).

    Parameters
    ----------
    num_envs : int
        Number of slots N.
    seed : int
        Env seed (source of default reset seeds).
    condition : Condition, optional
        Clutter and physics profile (default: nominal).
    render_size : int or (height, width), optional
        Image size of :meth:`render` (default 224).
    physics : {"loop", "batch"}, optional
        Physics engine (see the module docstring); default
        :func:`kintsugi_sim.task.batch_physics.default_physics` (``"loop"`` unless an executor set another).
    nthread : int, optional
        Threads of the ``"batch"`` engine (>= 1); default from the same place (1).
    """

    task: TaskConfig = DEFAULT_TASK
    max_episode_steps: int = DEFAULT_TASK.max_episode_steps
    control_period_s: float = CONTROL_PERIOD_S
    substeps: int = SUBSTEPS
    action_dim: int = DEFAULT_TASK.action_dim
    obs_dim: int = PRIVILEGED_DIM

    def __init__(self, num_envs: int, seed: int, condition: Condition | None = None,
                 render_size: tuple[int, int] | int | None = None, physics: str | None = None,
                 nthread: int | None = None) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.seed = int(seed)
        self.condition = condition or NOMINAL
        self.base_model = build_model(self.condition)
        self.index = SceneIndex.from_model(self.base_model)
        self.model_signature = _model_signature(self.base_model)
        self.models = [copy.deepcopy(self.base_model) for _ in range(self.num_envs)]
        self._mirrors = [mujoco.MjData(m) for m in self.models]
        #: Physics engine settings (:class:`~kintsugi_sim.task.batch_physics.PhysicsSettings`).
        self.physics = resolve_physics(physics, nthread)
        self._batch: BatchPhysics | None = None
        if self.physics.engine == "batch":
            self._batch = BatchPhysics(self.base_model, self.models, self._mirrors, self.physics.nthread)
            #: Per-slot ``MjData`` (with the batch engine, brought up to date on access).
            self.datas = MirrorDatas(self._batch)
        else:
            self.datas = self._mirrors
        self._const_scratch = mujoco.MjData(self.base_model)  # work space of mj_setConst (same sizes for all slots)
        self._nominal_mass = float(self.base_model.body_mass[self.index.cube_body])
        self._nominal_inertia = self.base_model.body_inertia[self.index.cube_body].copy()
        self._nominal_friction = self.base_model.geom_friction[self.index.cube_geom].copy()
        self._distractor_layout = self.condition.distractor_layout()
        self._cube_rest_height = self.condition.target_half_size
        if render_size is None:
            render_size = 224
        self.render_size = (render_size, render_size) if isinstance(render_size, int) else tuple(render_size)
        self._renderer = None

        n = self.num_envs
        self.episode_step = np.zeros(n, dtype=np.int64)
        self.command_steps_left = np.full(n, self.task.command_resample_steps, dtype=np.int64)
        self.command_resamples = np.zeros(n, dtype=np.int64)
        self.prev_action = np.zeros((n, self.action_dim))
        self.episode_physics = np.zeros((n, 3))
        self.reset_seeds = np.zeros(n, dtype=np.int64)
        self.done = np.zeros(n, dtype=bool)
        self.termination = np.full(n, "none", dtype=object)
        #: Slots whose physics MuJoCo flagged as diverged (bad qpos/qvel/qacc) since their last reset/restore.
        self.diverged = np.zeros(n, dtype=bool)
        #: For each slot: (state_id, source slot) of the last restore into it, or None.
        self.restored_from: list[tuple[str, int] | None] = [None] * n
        self._obs = np.zeros((n, PRIVILEGED_DIM))
        self._reset_counter = 0
        self._jacp = np.zeros((3, self.base_model.nv))
        self._jacr = np.zeros((3, self.base_model.nv))
        self._jac = np.zeros((n, 6, 7))  # TCP Jacobian (position; rotation) w.r.t. the arm joints, per slot
        self._ik_reg = self.task.ik_damping ** 2 * np.eye(6)
        self.reset()

    # ------------------------------------------------------------------ reset
    def default_reset_seeds(self, count: int) -> np.ndarray:
        """Fresh reset seeds drawn from the env seed and an internal counter (recorded per slot)."""
        seeds = np.random.SeedSequence(self.seed, spawn_key=(self._reset_counter,)).generate_state(count, np.uint32)
        self._reset_counter += 1
        return seeds.astype(np.int64)

    def reset(self, seeds: Sequence[int] | None = None, slots: Sequence[int] | None = None) -> np.ndarray:
        """Start new episodes in ``slots`` (default all) from per-slot ``seeds``.

        The same seed gives the same cube pose, goal and physics draw in any slot.

        Returns
        -------
        ndarray, shape (N, 45)
            Privileged observation of all slots.
        """
        slots = self._check_slots(slots)
        seeds = self.default_reset_seeds(len(slots)) if seeds is None else np.asarray(seeds, dtype=np.int64)
        if seeds.shape != (len(slots),):
            raise ValueError(f"reset: seeds has shape {seeds.shape}, expected ({len(slots)},) (one per slot)")
        if np.any(seeds < 0):
            raise ValueError(f"reset: seeds must be non-negative, got {seeds[seeds < 0][:3].tolist()}")
        for slot, seed in zip(slots, seeds):
            self._reset_slot(int(slot), int(seed))
        return self._obs.copy()

    def _reset_slot(self, slot: int, seed: int) -> None:
        model, data, idx = self.models[slot], self._mirrors[slot], self.index
        physics = self.condition.sample_physics(_seed_rng(seed, _STREAM_PHYSICS))
        self._write_physics(slot, physics)
        mujoco.mj_resetData(model, data)
        if self._batch is not None:
            self._batch.mirror_reset(slot)
        data.qpos[idx.arm_qpos] = HOME_ARM_QPOS
        data.qpos[idx.finger_qpos] = FINGER_OPEN_M
        data.ctrl[idx.arm_ctrl] = HOME_ARM_QPOS
        data.ctrl[idx.finger_ctrl] = FINGER_OPEN_M
        for k, (x, y, yaw) in enumerate(self._distractor_layout):
            adr = idx.distractor_qpos[k]
            data.qpos[adr:adr + 3] = [x, y, self.condition.distractor_half_size]
            data.qpos[adr + 3:adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        rng = _seed_rng(seed, _STREAM_CUBE)
        for _ in range(1000):
            xy = np.array([rng.uniform(*self.task.cube_x_range), rng.uniform(*self.task.cube_y_range)])
            if all(np.linalg.norm(xy - d[:2]) >= MIN_OBJECT_SEPARATION_M for d in self._distractor_layout):
                break
        else:  # pragma: no cover - the layouts leave plenty of room
            raise RuntimeError(f"reset seed {seed}: no collision-free cube pose in condition "
                               f"{self.condition.condition_id!r}")
        yaw = rng.uniform(*self.task.cube_yaw_range)
        data.qpos[idx.cube_qpos:idx.cube_qpos + 3] = [xy[0], xy[1], self._cube_rest_height]
        data.qpos[idx.cube_qpos + 3:idx.cube_qpos + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        data.mocap_pos[idx.goal_mocap] = self._sample_goal(seed, 0)
        self.episode_physics[slot] = physics.as_array()
        self.reset_seeds[slot] = seed
        self.episode_step[slot] = 0
        self.command_steps_left[slot] = self.task.command_resample_steps
        self.command_resamples[slot] = 0
        self.prev_action[slot] = 0.0
        self.prev_action[slot, -1] = 1.0  # gripper starts open
        self.done[slot] = False
        self.termination[slot] = "none"
        self.diverged[slot] = False
        self.restored_from[slot] = None
        self._refresh(slot)

    def _sample_goal(self, seed: int, resample_index: int) -> np.ndarray:
        rng = _seed_rng(seed, _STREAM_GOAL, resample_index)
        task = self.task
        return np.array([rng.uniform(*task.goal_x_range), rng.uniform(*task.goal_y_range),
                         rng.uniform(*task.goal_z_range)])

    def _write_physics(self, slot: int, physics: EpisodePhysics) -> None:
        friction = self._nominal_friction.copy()
        friction[0] = physics.static_friction
        self._write_cube_params(slot, self._nominal_mass * physics.mass_multiplier,
                                self._nominal_inertia * physics.mass_multiplier, friction)

    def _write_cube_params(self, slot: int, mass: float, inertia: np.ndarray, friction: np.ndarray) -> None:
        """Give the cube of ``slot``'s model its mass (kg), principal inertia (kg·m², (3,)) and friction (3,).

        MuJoCo derives constants from the masses at compile time (``body_subtreemass``, ``body_invweight0``,
        ``dof_invweight0``, ``dof_M0``, ...).  A new mass without :func:`mujoco.mj_setConst` leaves them
        stale, and a stale ``body_subtreemass`` puts the cube's subtree centre of mass (the origin of its
        com-based dynamics) at ``xipos * new_mass / old_mass``, tens of centimetres off the cube; under
        the heavy profile that made contacts diverge.  The constants are recomputed whenever the mass or
        inertia changes, from the model's ``qpos0`` on a freshly reset scratch ``MjData`` (so they do not
        depend on the slot's history); with unchanged parameters they are bit-identical to the compiled ones.
        """
        model, idx = self.models[slot], self.index
        inertial_changed = (model.body_mass[idx.cube_body] != mass
                            or not np.array_equal(model.body_inertia[idx.cube_body], inertia))
        if self._batch is not None and (inertial_changed
                                        or not np.array_equal(model.geom_friction[idx.cube_geom], friction)):
            self._batch.models_changed()
        model.body_mass[idx.cube_body] = mass
        model.body_inertia[idx.cube_body] = inertia
        model.geom_friction[idx.cube_geom] = friction
        if inertial_changed:
            mujoco.mj_resetData(model, self._const_scratch)
            mujoco.mj_setConst(model, self._const_scratch)

    def _model_params(self, slot: int) -> np.ndarray:
        model, idx = self.models[slot], self.index
        return np.concatenate([[model.body_mass[idx.cube_body]], model.body_inertia[idx.cube_body],
                               model.geom_friction[idx.cube_geom]])

    def _refresh(self, slot: int) -> None:
        """Recompute kinematics (for IK and observations) and the slot's observation row."""
        model, data = self.models[slot], self._mirrors[slot]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        fill_privileged(model, data, self.index, self.prev_action[slot], self._obs[slot])
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.index.tcp_site)
        self._jac[slot, 0:3] = self._jacp[:, self.index.arm_dof]
        self._jac[slot, 3:6] = self._jacr[:, self.index.arm_dof]

    # ------------------------------------------------------------------- step
    def step(self, actions: np.ndarray, slots: Sequence[int] | None = None) -> StepResult:
        """Advance ``slots`` (default: all) by one control step.

        Parameters
        ----------
        actions : ndarray, shape (N, 7)
            One action row per slot; rows of slots not in ``slots`` are ignored.
        slots : sequence of int, optional
            Slots to advance (an extension of the contract for batches whose slots finish at different
            times).  Each must be running; stepping a finished slot raises ``RuntimeError``.
        """
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, self.action_dim):
            raise ValueError(f"step: actions has shape {actions.shape}, expected ({self.num_envs}, {self.action_dim})")
        slots = self._check_slots(slots)
        if not np.all(np.isfinite(actions[slots])):
            bad = slots[~np.all(np.isfinite(actions[slots]), axis=1)]
            raise ValueError(f"step: actions of slots {bad.tolist()} contain NaN/inf")
        finished = slots[self.done[slots]]
        if finished.size:
            raise RuntimeError(f"step: slots {finished.tolist()} already finished "
                               f"({self.termination[finished].tolist()}); reset them first")
        return self._step_slots(np.clip(actions, -1.0, 1.0), slots, advance_clocks=True)

    def _step_slots(self, actions: np.ndarray, slots: np.ndarray, advance_clocks: bool) -> StepResult:
        prev = self.prev_action.copy()
        targets = self._ik_targets(slots, actions[slots])
        if self._batch is None:
            for k, slot in enumerate(slots):
                self._advance(int(slot), actions[slot], targets[k], advance_clocks)
        else:
            self._advance_batch(slots, actions, targets, advance_clocks)
        stepped = np.zeros(self.num_envs, dtype=bool)
        stepped[slots] = True
        return self._evaluate(stepped, actions, prev, check_timeout=advance_clocks)

    def _advance(self, slot: int, action: np.ndarray, arm_targets: np.ndarray, advance_clocks: bool) -> None:
        model, data, idx = self.models[slot], self._mirrors[slot], self.index
        data.ctrl[idx.arm_ctrl] = arm_targets
        data.ctrl[idx.finger_ctrl] = FINGER_OPEN_M if action[6] >= 0.0 else 0.0
        warnings_before = _divergence_warnings(data)
        mujoco.mj_step(model, data, nstep=SUBSTEPS)
        if _divergence_warnings(data) != warnings_before:
            # MuJoCo resets a diverged MjData to qpos0 and carries on, so the observation alone can look sane.
            self.diverged[slot] = True
        self._after_physics(slot, action, advance_clocks)

    def _advance_batch(self, slots: np.ndarray, actions: np.ndarray, arm_targets: np.ndarray,
                       advance_clocks: bool) -> None:
        """:meth:`_advance` for all ``slots`` at once on the batch engine (same writes, same order of effects)."""
        physics, idx = self._batch, self.index
        physics.push(slots)
        physics.ctrl[slots[:, None], idx.arm_ctrl] = arm_targets
        physics.ctrl[slots[:, None], idx.finger_ctrl] = np.where(actions[slots, 6] >= 0.0, FINGER_OPEN_M, 0.0)[:, None]
        self.diverged[slots] |= physics.step(slots, SUBSTEPS)
        for slot in slots:
            slot = int(slot)
            physics.pull_state(slot)
            self._after_physics(slot, actions[slot], advance_clocks)

    def _after_physics(self, slot: int, action: np.ndarray, advance_clocks: bool) -> None:
        """Clocks, goal resampling and the observation of ``slot`` after its physics steps."""
        self.prev_action[slot] = action
        if advance_clocks:
            self.episode_step[slot] += 1
            self.command_steps_left[slot] -= 1
        if self.command_steps_left[slot] <= 0:
            self.command_resamples[slot] += 1
            goal = self._sample_goal(int(self.reset_seeds[slot]), int(self.command_resamples[slot]))
            self._mirrors[slot].mocap_pos[self.index.goal_mocap] = goal
            self.command_steps_left[slot] = self.task.command_resample_steps
        self._refresh(slot)

    def _ik_targets(self, slots: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Arm joint targets (rad, (n, 7)) for TCP delta poses: damped least squares on the site Jacobians.

        Batched over slots (one ``numpy.linalg.solve`` on (n, 6, 6)); the Jacobians were taken by
        :meth:`_refresh` right after the kinematics of the current state.
        """
        jac = self._jac[slots]
        delta = np.concatenate([actions[:, 0:3] * self.task.delta_pos_scale_m,
                                actions[:, 3:6] * self.task.delta_rot_scale_rad], axis=1)
        gram = jac @ jac.transpose(0, 2, 1) + self._ik_reg
        dq = (jac.transpose(0, 2, 1) @ np.linalg.solve(gram, delta[:, :, None]))[:, :, 0]
        targets = self._obs[slots, OBS.arm_q] + dq
        return np.clip(targets, self.index.arm_ctrl_range[:, 0], self.index.arm_ctrl_range[:, 1])

    def _evaluate(self, stepped: np.ndarray, actions: np.ndarray, prev: np.ndarray,
                  check_timeout: bool = True) -> StepResult:
        obs = self._obs
        ends = termination_terms(obs, self.episode_step, check_timeout, self.task, diverged=self.diverged)
        codes = ends.codes
        codes[~stepped] = "none"
        # During warm-up only success ends a slot; a drop or divergence is reported by the first policy step.
        terminated = stepped & ((ends.success | ends.dropped | ends.unstable) if check_timeout else ends.success)
        truncated = stepped & ~terminated & ends.timed_out
        finished = terminated | truncated
        self.done |= finished
        self.termination[finished] = codes[finished]
        terms = reward_terms_from_obs(obs, actions, prev)
        reward = np.where(stepped, sum(terms.values()), 0.0)
        return StepResult(obs=obs.copy(), reward=reward, success=ends.success & stepped, terminated=terminated,
                          truncated=truncated, termination=codes,
                          info={"reward_terms": terms, "stepped": stepped, "episode_step": self.episode_step.copy()})

    # ------------------------------------------------------------ observation
    def privileged_obs(self) -> np.ndarray:
        """Privileged observation of all slots, shape (N, 45) (layout: :mod:`~kintsugi_sim.task.observations`)."""
        return self._obs.copy()

    def controls(self) -> np.ndarray:
        """Actuator controls applied in every slot's last step (or set by its reset), shape (N, nu)."""
        return np.stack([data.ctrl for data in self._mirrors])

    def vla_state(self) -> np.ndarray:
        """VLA state of all slots, shape (N, 8): EE position (3), EE quaternion wxyz (4), previous gripper action."""
        return vla_state_from_privileged(self._obs)

    def success(self) -> np.ndarray:
        """Instantaneous success predicate of every slot's current state, shape (N,) bool."""
        return is_success(self._obs[:, OBS.cube_pos], self._obs[:, OBS.goal_pos], self.task)

    def grasped(self, slot: int) -> bool:
        """Whether both fingers are in contact with the cube (from the last physics substep's contacts)."""
        return all(finger_contacts(self, slot))

    def task_state(self, slot: int) -> TaskState:
        """The traces-table quantities of ``slot`` (see :class:`TaskState`)."""
        obs = self._obs[slot]
        cube, goal, ee = obs[OBS.cube_pos], obs[OBS.goal_pos], obs[OBS.ee_pos]
        ee_cube = float(np.linalg.norm(ee - cube))
        cube_goal = float(np.linalg.norm(cube - goal))
        rest, task = self._cube_rest_height, self.task
        reach = 1.0 - min(ee_cube / task.progress_reach_m, 1.0)
        lift = float(np.clip((cube[2] - rest) / (task.success_min_height_m - rest), 0.0, 1.0))
        transport = 1.0 - min(cube_goal / task.progress_transport_m, 1.0)
        return TaskState(cube_height=float(cube[2]), cube_goal_dist=cube_goal, ee_cube_dist=ee_cube,
                         grasped=self.grasped(slot), progress=(reach + lift + lift * transport) / 3.0)

    def trace_rows(self, slots: Sequence[int] | None = None) -> dict[str, np.ndarray]:
        """Traces-table columns for ``slots`` as a dict of arrays (plus ``slot`` and ``step``)."""
        slots = self._check_slots(slots)
        states = [self.task_state(int(s)) for s in slots]
        out = {"slot": slots.copy(), "step": self.episode_step[slots].copy()}
        for name in ("cube_height", "cube_goal_dist", "ee_cube_dist", "grasped", "progress"):
            out[name] = np.array([getattr(s, name) for s in states])
        return out

    # ---------------------------------------------------------------- render
    def render(self, slots: Sequence[int] | None = None) -> dict[str, np.ndarray]:
        """Scene and wrist RGB images of ``slots``: ``{"scene": (n, H, W, 3), "wrist": (n, H, W, 3)}`` uint8.

        Offscreen (set ``MUJOCO_GL=egl`` or ``osmesa``).  The scene model is built with MSAA and shadows
        off (``offsamples=0``, ``shadowsize=0``), far cheaper on Mesa llvmpipe; meshes kept for realism.
        """
        slots = self._check_slots(slots)
        if self._renderer is None:
            height, width = self.render_size
            self._renderer = mujoco.Renderer(self.base_model, height=height, width=width)
        images: dict[str, list[np.ndarray]] = {"scene": [], "wrist": []}
        for slot in slots:
            data = self._mirrors[int(slot)] if self._batch is None else self._batch.materialize(int(slot))
            # Cameras and lights are placed by mj_camlight, which the control loop does not otherwise run;
            # it writes only derived camera/light poses, so it cannot change the physics.
            mujoco.mj_camlight(self.models[int(slot)], data)
            for key, cam in (("scene", SCENE_CAMERA), ("wrist", WRIST_CAMERA)):
                self._renderer.update_scene(data, camera=cam)
                images[key].append(self._renderer.render().copy())
        return {k: np.stack(v) for k, v in images.items()}

    def close(self) -> None:
        """Release the offscreen renderer (if one was created)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --------------------------------------------------------------- snapshot
    def snapshot(self, slot: int) -> Snapshot:
        """Capture the complete restorable state of ``slot`` (see :class:`~kintsugi_sim.task.snapshot.Snapshot`)."""
        slot = self._check_slot(slot)
        model, data = self.models[slot], self._mirrors[slot]  # the mirror's state is current with either engine
        state = np.empty(mujoco.mj_stateSize(model, _STATE_SPEC))
        mujoco.mj_getState(model, data, state, _STATE_SPEC)
        return Snapshot(physics_state=state, state_spec=int(_STATE_SPEC), episode_step=int(self.episode_step[slot]),
                        command_steps_left=int(self.command_steps_left[slot]),
                        command_resamples=int(self.command_resamples[slot]), prev_action=self.prev_action[slot],
                        episode_physics=self.episode_physics[slot], model_params=self._model_params(slot),
                        check_obs=self._obs[slot], condition_id=self.condition.condition_id,
                        reset_seed=int(self.reset_seeds[slot]), slot=slot, model_signature=self.model_signature)

    def restore(self, slot: int, snapshot: Snapshot, verify: bool = True) -> None:
        """Put ``snapshot`` into ``slot`` (any slot of an env of the same condition); the slot is running after.

        With ``verify`` (default) the content hash is rechecked and the restored physics state, model
        parameters and recomputed observation are compared with the snapshot (tolerance 2e-5, goal
        bit-exact); any difference raises :class:`~kintsugi_sim.task.snapshot.SnapshotMismatchError`.
        """
        slot = self._check_slot(slot)
        if snapshot.condition_id != self.condition.condition_id:
            raise SnapshotMismatchError(f"condition_id: snapshot is from {snapshot.condition_id!r}, this env runs "
                                        f"{self.condition.condition_id!r}")
        if snapshot.model_signature != self.model_signature:
            raise SnapshotMismatchError(f"model_signature: snapshot scene {snapshot.model_signature} != env scene "
                                        f"{self.model_signature}")
        if snapshot.state_spec != int(_STATE_SPEC):
            raise SnapshotMismatchError(f"state_spec: snapshot has {snapshot.state_spec}, expected {int(_STATE_SPEC)}")
        if verify:
            snapshot.verify_integrity()
        model, data = self.models[slot], self._mirrors[slot]
        if self._batch is not None:
            self._batch.materialize(slot)  # derived fields of the last step first, as the loop engine keeps them
        expected = mujoco.mj_stateSize(model, _STATE_SPEC)
        if snapshot.physics_state.shape != (expected,):
            raise SnapshotMismatchError(f"physics_state: length {snapshot.physics_state.shape} != {expected}")
        params = snapshot.model_params
        self._write_cube_params(slot, float(params[0]), params[1:4], params[4:7])
        mujoco.mj_setState(model, data, snapshot.physics_state, _STATE_SPEC)
        # mj_setState keeps MuJoCo's warning counters, and a counter already at 1 does not move on a repeated
        # warning: without zeroing them a restored slot's next divergence would go unflagged.
        _clear_warnings(data)
        if self._batch is not None:
            self._batch.clear_warnings(slot)
        self.episode_step[slot] = snapshot.episode_step
        self.command_steps_left[slot] = snapshot.command_steps_left
        self.command_resamples[slot] = snapshot.command_resamples
        self.prev_action[slot] = snapshot.prev_action
        self.episode_physics[slot] = snapshot.episode_physics
        self.reset_seeds[slot] = snapshot.reset_seed
        self.done[slot] = False
        self.termination[slot] = "none"
        self.diverged[slot] = False
        self.restored_from[slot] = (snapshot.state_id, snapshot.slot)
        self._refresh(slot)
        if verify:
            state = np.empty(expected)
            mujoco.mj_getState(model, data, state, _STATE_SPEC)
            compare_restored(snapshot, physics_state=state, model_params=self._model_params(slot),
                             obs=self._obs[slot], goal_pos=data.mocap_pos[self.index.goal_mocap].copy())

    def warm_up(self, slots: Sequence[int], n_steps: int = WARMUP_STEPS) -> np.ndarray:
        """Hold still for ``n_steps`` control steps, then give the steps back to the clocks.

        The hold action is zero TCP motion with the previous gripper command.  The episode clock and the
        command timer are compensated (net zero advance: warm-up steps are not counted on them), so warm-up
        does not consume the native 250-step budget and cannot time out.  A slot that succeeds during
        warm-up is marked finished (termination ``"success"``); a drop or divergence during warm-up is left
        to the first policy step to report, so the caller can always step a slot whose warm-up returned False.

        Returns
        -------
        ndarray of bool, shape (len(slots),)
            Whether the task was solved during warm-up.
        """
        slots = self._check_slots(slots)
        finished = slots[self.done[slots]]
        if finished.size:
            raise RuntimeError(f"warm_up: slots {finished.tolist()} already finished; restore or reset them first")
        solved = np.zeros(len(slots), dtype=bool)
        for _ in range(int(n_steps)):
            running = ~self.done[slots]
            if not running.any():
                break
            hold = np.zeros((self.num_envs, self.action_dim))
            hold[:, -1] = np.where(self.prev_action[:, -1] >= 0.0, 1.0, -1.0)
            result = self._step_slots(hold, slots[running], advance_clocks=False)
            solved |= result.success[slots]
        return solved

    def rewind_clock(self, slot: int, steps_left: int) -> None:
        """Give running ``slot`` exactly ``steps_left`` control steps before its native timeout.

        Sets the episode clock to ``max_episode_steps - steps_left`` and extends the goal-command timer to
        at least ``steps_left + 1`` steps, so neither a timeout nor a goal resample happens inside the next
        ``steps_left`` steps.  Physics and the goal are untouched.  Used by the ``"fixed"`` clock mode of
        the branch engine (a fixed policy-step horizon regardless of the snapshot's clock).
        """
        slot = self._check_slot(slot)
        steps_left = int(steps_left)
        if not 1 <= steps_left <= self.max_episode_steps:
            raise ValueError(f"rewind_clock: steps_left must lie in [1, {self.max_episode_steps}], got {steps_left}")
        if self.done[slot]:
            raise RuntimeError(f"rewind_clock: slot {slot} already finished; restore or reset it first")
        self.episode_step[slot] = self.max_episode_steps - steps_left
        self.command_steps_left[slot] = max(int(self.command_steps_left[slot]), steps_left + 1)

    def set_cube_velocity(self, slot: int, velocity_xy: np.ndarray) -> None:
        """Set the cube's horizontal linear velocity (m/s, shape (2,)) of running ``slot`` (a push).

        Used by Protocol B's disturbed track (:mod:`kintsugi_sim.disturbances`).  Position, vertical and
        angular velocity are untouched; the next step integrates the push.
        """
        slot = self._check_slot(slot)
        velocity_xy = np.asarray(velocity_xy, dtype=np.float64).reshape(-1)
        if velocity_xy.shape != (2,) or not np.all(np.isfinite(velocity_xy)):
            raise ValueError(f"set_cube_velocity: velocity_xy must be 2 finite numbers (m/s), got {velocity_xy}")
        if self.done[slot]:
            raise RuntimeError(f"set_cube_velocity: slot {slot} already finished; restore or reset it first")
        dof = self.index.cube_dof
        if self._batch is not None:
            self._batch.materialize(slot)
        self._mirrors[slot].qvel[dof:dof + 2] = velocity_xy
        self._refresh(slot)

    def continue_after_success(self, slots: Sequence[int]) -> None:
        """Let slots that just finished with ``"success"`` keep stepping (demonstration hold frames).

        The task ends at the first success; a demonstration recorder may still want the expert's next
        steps at the goal (how it settles there).  Only slots whose termination is ``"success"`` can be
        continued; their clocks keep running, so the native timeout still applies.
        """
        slots = self._check_slots(slots)
        not_success = slots[self.termination[slots] != "success"]
        if not_success.size:
            raise RuntimeError(f"continue_after_success: slots {not_success.tolist()} did not end in success "
                               f"({self.termination[not_success].tolist()})")
        self.done[slots] = False
        self.termination[slots] = "none"

    # ------------------------------------------------------------------ utils
    def active_slots(self) -> np.ndarray:
        """Indices of slots that are still running."""
        return np.flatnonzero(~self.done)

    def _check_slot(self, slot: int) -> int:
        if not (0 <= int(slot) < self.num_envs):
            raise IndexError(f"slot {slot} out of range for num_envs={self.num_envs}")
        return int(slot)

    def _check_slots(self, slots: Sequence[int] | None) -> np.ndarray:
        if slots is None:
            return np.arange(self.num_envs)
        arr = np.asarray(slots, dtype=np.int64).reshape(-1)
        if arr.size and (arr.min() < 0 or arr.max() >= self.num_envs):
            raise IndexError(f"slots {arr.tolist()} out of range for num_envs={self.num_envs}")
        if len(np.unique(arr)) != len(arr):
            raise ValueError(f"slots {arr.tolist()} contain duplicates")
        return arr


def make_env(num_envs: int, seed: int, condition: Condition | None = None,
             render_size: tuple[int, int] | int | None = None, physics: str | None = None,
             nthread: int | None = None) -> LiftEnv:
    """Build a :class:`LiftEnv` with ``num_envs`` slots of ``condition`` (default: nominal).

    Parameters
    ----------
    num_envs : int
        Number of independent slots N.
    seed : int
        Env seed; the source of default reset seeds (reset seeds passed explicitly take precedence).
    condition : Condition, optional
        Clutter and physics profile (:mod:`kintsugi_sim.task.conditions`).
    render_size : int or (height, width), optional
        Image size of :meth:`LiftEnv.render` (default 224×224).
    physics : {"loop", "batch"}, optional
        Physics engine; default :func:`kintsugi_sim.task.batch_physics.default_physics`.
    nthread : int, optional
        Threads of the ``"batch"`` engine (>= 1).
    """
    return LiftEnv(num_envs, seed, condition, render_size, physics=physics, nthread=nthread)
