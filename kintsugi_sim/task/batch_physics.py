"""Slot physics on MuJoCo's batch executor (:class:`mujoco.batch.Batch`), bit-identical to a loop of ``mj_step``.

:class:`~kintsugi_sim.task.env.LiftEnv` has two physics engines:

* ``"loop"``: one :class:`mujoco.MjData` per slot, stepped by ``mj_step(model, data, nstep=10)`` slot after
  slot in Python;
* ``"batch"``: the same slots as rows of a persistent :class:`mujoco.batch.Batch` (one ``MjData`` per
  simulation, each on the slot's own :class:`mujoco.MjModel` through ``set_models``), stepped by one
  ``Batch.step(ids, nstep=10)`` call on ``nthread`` threads with the GIL released.

MuJoCo documents the batch as bit-identical to a loop over one ``MjData`` per simulation at any thread
count; ``tests/test_batch_engine.py`` checks it on this task (observations, state rows, outcomes of branch
campaigns, shipped snapshots, heavy-object models, divergence).

The batch's rows (``mjSTATE_INTEGRATION``, the representation of :class:`~kintsugi_sim.task.snapshot.Snapshot`)
hold the slots' state while stepping.  Each slot keeps an ``MjData`` *mirror* that the rest of the package
reads and writes as before (``env.datas[slot]``): resets, restores, pushes and external edits happen on the
mirror, whose integration state is copied into the row before each of the slot's steps
(:meth:`BatchPhysics.push`, ~3 µs); after a step the mirror receives the new state
(:meth:`BatchPhysics.pull_state`, for kinematics and observations), and the batch's whole ``MjData`` —
contacts, forces and warning counters of the last substep — only when someone asks for it
(:meth:`BatchPhysics.materialize`, through :class:`MirrorDatas`).  So a write to a mirror always reaches the
physics, but a reference to ``env.datas[slot]`` kept across a step shows the new state and kinematics
with the previous contacts; read ``env.datas[slot]`` again after each step.

Divergence (MuJoCo's bad qpos / qvel / qacc warnings) is read from the batch's per-simulation warning
counters, which follow an ``MjData``'s exactly (``mj_resetData`` zeroes them, ``mj_setState`` keeps them),
so a slot is flagged in the same steps as with the loop engine.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import batch as mj_batch

__all__ = ["PHYSICS_ENGINES", "DIVERGENCE_WARNINGS", "PhysicsSettings", "BatchPhysics", "MirrorDatas",
           "default_physics", "use_physics", "set_default_physics", "resolve_physics"]

#: Physics engines of :class:`~kintsugi_sim.task.env.LiftEnv`.
PHYSICS_ENGINES = ("loop", "batch")
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
#: MuJoCo's divergence warnings; the env flags a slot whose count of any of them changes during a step.
DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                       mujoco.mjtWarning.mjWARN_BADQACC)
_WARNING_COLUMNS = np.array([int(w) for w in DIVERGENCE_WARNINGS])


@dataclass(frozen=True)
class PhysicsSettings:
    """Which engine an env steps its slots with.

    Attributes
    ----------
    engine : {"loop", "batch"}
        See the module docstring.
    nthread : int
        Threads of the batch engine (>= 1; unused by the loop engine).
    """

    engine: str = "loop"
    nthread: int = 1

    def __post_init__(self) -> None:
        if self.engine not in PHYSICS_ENGINES:
            raise ValueError(f"physics: unknown engine {self.engine!r}; choose one of {PHYSICS_ENGINES}")
        if int(self.nthread) < 1:
            raise ValueError(f"nthread must be >= 1, got {self.nthread}")
        object.__setattr__(self, "nthread", int(self.nthread))


_default = PhysicsSettings()


def default_physics() -> PhysicsSettings:
    """The engine an env gets when its constructor is not told one (``"loop"`` unless :func:`use_physics`)."""
    return _default


@contextlib.contextmanager
def use_physics(engine: str, nthread: int = 1) -> Iterator[PhysicsSettings]:
    """Make ``engine`` with ``nthread`` threads the default of envs built inside the ``with`` block.

    Executors use it so that the envs their workers build (through factories that do not take the
    setting) step on the batch engine; outcomes do not depend on the engine, so campaign identities do
    not record it.
    """
    global _default
    previous, _default = _default, PhysicsSettings(engine, nthread)
    try:
        yield _default
    finally:
        _default = previous


def set_default_physics(engine: str, nthread: int = 1) -> None:
    """Set the process-wide default engine (for pool worker processes, which keep it for their lifetime)."""
    global _default
    _default = PhysicsSettings(engine, nthread)


def resolve_physics(engine: str | None, nthread: int | None) -> PhysicsSettings:
    """Settings from constructor arguments, each falling back to :func:`default_physics`."""
    base = default_physics()
    return PhysicsSettings(base.engine if engine is None else engine, base.nthread if nthread is None else nthread)


class BatchPhysics:
    """The batch engine of one env: a persistent :class:`mujoco.batch.Batch` over the slots' models and mirrors.

    Parameters
    ----------
    base_model : mujoco.MjModel
        The condition's compiled scene (the batch's layout).
    models : list of mujoco.MjModel
        One model per slot (edited in place by the env; :meth:`models_changed` after an edit).
    mirrors : list of mujoco.MjData
        One ``MjData`` per slot, read and written by the rest of the package.
    nthread : int
        Threads the batch steps its simulations on (>= 1).
    """

    def __init__(self, base_model: mujoco.MjModel, models: list[mujoco.MjModel], mirrors: list[mujoco.MjData],
                 nthread: int) -> None:
        self.models, self.mirrors = models, mirrors
        self.num_slots = len(models)
        self.batch = mj_batch.Batch(base_model, self.num_slots, nthread=int(nthread), persistent=True)
        self.batch.set_models(models)
        self.state = self.batch.state  # (N, nstate) live rows
        self.ctrl = self.batch.bind("ctrl")  # (N, nu) view of the rows
        #: The batch holds derived fields (contacts, warnings, ...) of a step the mirror has not received.
        self.pull_needed = np.zeros(self.num_slots, dtype=bool)
        self._models_dirty = False
        for slot in range(self.num_slots):
            self.batch.warning[slot] = 0

    @property
    def nthread(self) -> int:
        """Threads of the batch."""
        return int(self.batch.nthread)

    def models_changed(self) -> None:
        """Record that a slot's model was edited; the batch is given the models again before the next step."""
        self._models_dirty = True

    def mirror_reset(self, slot: int) -> None:
        """``mj_resetData`` ran on ``slot``'s mirror: its warning counters and derived fields start from zero."""
        self.batch.warning[slot] = 0
        self.pull_needed[slot] = False

    def clear_warnings(self, slot: int) -> None:
        """Zero ``slot``'s warning counters in the batch (a restore zeroes the mirror's the same way)."""
        self.batch.warning[slot] = 0

    def materialize(self, slot: int) -> mujoco.MjData:
        """Copy the batch's whole ``MjData`` of ``slot`` into the mirror if it is newer, then its kinematics.

        After a step the batch's ``MjData`` holds the state and the derived fields of the last substep, as
        the loop engine's after ``mj_step``; the loop engine then runs ``mj_kinematics`` and ``mj_comPos``
        at the new state, and so does this.
        """
        if self.pull_needed[slot]:
            model, data = self.models[slot], self.mirrors[slot]
            state = np.empty(self.state.shape[1])
            mujoco.mj_getState(model, data, state, _STATE_SPEC)
            self.batch.get_data(slot, data)
            # the mirror's state is the slot's state (it may have been written since the step)
            mujoco.mj_setState(model, data, state, _STATE_SPEC)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            self.pull_needed[slot] = False
        return self.mirrors[slot]

    def push(self, slots: np.ndarray) -> None:
        """Copy the mirrors' integration state of ``slots`` ((n,) int) into their rows (mirrors may be written)."""
        for slot in slots:
            mujoco.mj_getState(self.models[slot], self.mirrors[slot], self.state[slot], _STATE_SPEC)

    def step(self, slots: np.ndarray, nstep: int) -> np.ndarray:
        """Advance ``slots`` by ``nstep`` physics steps each on the batch's threads.

        Parameters
        ----------
        slots : ndarray of int, shape (n,)
            Distinct slots, any order; their rows must hold the state and the controls to apply
            (:meth:`push`, then ``self.ctrl``).
        nstep : int
            Physics steps (of the model's timestep) per slot.

        Returns
        -------
        ndarray of bool, shape (n,)
            Per slot of ``slots``: whether a divergence-warning count changed during the call.
        """
        if self._models_dirty:
            self.batch.set_models(self.models)
            self._models_dirty = False
        slots = np.asarray(slots, dtype=np.int64)
        before = self.batch.warning[slots][:, _WARNING_COLUMNS, 1].copy()
        self.batch.step(ids=np.sort(slots), nstep=int(nstep))  # the batch takes sorted ids; slots are independent
        self.pull_needed[slots] = True
        return np.any(self.batch.warning[slots][:, _WARNING_COLUMNS, 1] != before, axis=1)

    def pull_state(self, slot: int) -> mujoco.MjData:
        """Write ``slot``'s row into its mirror's integration state (derived fields stay for :meth:`materialize`)."""
        data = self.mirrors[slot]
        mujoco.mj_setState(self.models[slot], data, self.state[slot], _STATE_SPEC)
        return data


class MirrorDatas(Sequence):
    """``env.datas`` of a batch-engine env: slot ``i``'s mirror ``MjData``, brought up to date on access.

    Writes to the returned ``MjData`` (a push of the cube, an edited pose) reach the batch at the slot's
    next step.
    """

    def __init__(self, physics: BatchPhysics) -> None:
        self._physics = physics

    def __len__(self) -> int:
        return self._physics.num_slots

    def __getitem__(self, slot):
        if isinstance(slot, slice):
            return [self[i] for i in range(*slot.indices(len(self)))]
        slot = int(slot)
        if not -len(self) <= slot < len(self):
            raise IndexError(f"slot {slot} out of range for num_envs={len(self)}")
        return self._physics.materialize(slot % len(self))
