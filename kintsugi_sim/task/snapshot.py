"""Snapshots of one environment slot: capture, content hash, serialization, verification.

A :class:`Snapshot` holds everything that determines a slot's future given the same actions:

* the MuJoCo integration state (``mjSTATE_INTEGRATION``: time, qpos, qvel, act, ctrl, applied forces,
  mocap — the goal command lives in the goal marker's ``mocap_pos`` — and the solver warm start
  ``qacc_warmstart``; without the warm start a replay drifts by ~1e-13);
* the task state outside MuJoCo: episode clock, command timer and resample count, previous action;
* the slot's per-episode physics (drawn friction pair and mass multiplier) and the model values written
  from them (target mass, inertia, friction);
* identity: condition, reset seed, and the slot it was captured in.

``state_id`` is the SHA-256 of all restored content — every field above except the capture ``slot``, so the
same state captured in two slots has one id.  It is recomputed on :meth:`Snapshot.from_bytes` and on every
verified restore, so a corrupted snapshot is rejected instead of silently branching from a wrong state.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field

import numpy as np

from kintsugi_sim.task.config import OBS

#: Restored floating-point values must match the snapshot within this tolerance (paper Sec. IV).
RESTORE_TOLERANCE = 2e-5

_ARRAY_FIELDS = ("physics_state", "prev_action", "episode_physics", "model_params", "check_obs")
_SCALAR_FIELDS = ("state_spec", "episode_step", "command_steps_left", "command_resamples", "reset_seed", "slot")
_STRING_FIELDS = ("condition_id", "model_signature", "state_id")


class SnapshotMismatchError(RuntimeError):
    """A snapshot does not match what was restored (or its own content hash); the message names the field."""


@dataclass(frozen=True, eq=False)
class Snapshot:
    """Complete restorable state of one slot.

    Attributes
    ----------
    physics_state : ndarray, float64, shape (mj_stateSize(mjSTATE_INTEGRATION),)
    state_spec : int
        The ``mujoco.mjtState`` bit mask ``physics_state`` was taken with.
    episode_step : int
        Control steps elapsed in the episode (0..250).
    command_steps_left : int
        Control steps until the goal command is resampled (Isaac Lab's command timer).
    command_resamples : int
        Goal resamples so far this episode (selects the resample's seed stream).
    prev_action : ndarray, shape (7,)
    episode_physics : ndarray, shape (3,)
        Drawn static friction, dynamic friction, mass multiplier.
    model_params : ndarray, shape (7,)
        Target mass (kg), diagonal inertia (kg m², 3), sliding/torsional/rolling friction (3) as written
        into the slot's model.
    check_obs : ndarray, shape (45,)
        Privileged observation at capture; recomputed after restore as an end-to-end check.
    condition_id, reset_seed, slot
        Identity; ``slot`` is where the state was captured (restoring elsewhere is allowed and recorded).
    model_signature : str
        Hash of the compiled scene structure (sizes and names), so a snapshot cannot enter another scene.
    state_id : str
        SHA-256 hex digest of the content (see module docstring).
    """

    physics_state: np.ndarray
    state_spec: int
    episode_step: int
    command_steps_left: int
    command_resamples: int
    prev_action: np.ndarray
    episode_physics: np.ndarray
    model_params: np.ndarray
    check_obs: np.ndarray
    condition_id: str
    reset_seed: int
    slot: int
    model_signature: str
    state_id: str = field(default="")

    def __post_init__(self) -> None:
        for name in _ARRAY_FIELDS:
            arr = np.array(getattr(self, name), dtype=np.float64, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not self.state_id:
            object.__setattr__(self, "state_id", self.content_hash())

    def content_hash(self) -> str:
        """SHA-256 hex digest of all restored content (everything except ``slot`` and ``state_id``)."""
        h = hashlib.sha256()
        for name in _ARRAY_FIELDS:
            h.update(name.encode())
            h.update(np.ascontiguousarray(getattr(self, name), dtype="<f8").tobytes())
        for name in ("state_spec", "episode_step", "command_steps_left", "command_resamples", "reset_seed"):
            h.update(f"{name}={int(getattr(self, name))};".encode())
        h.update(f"condition_id={self.condition_id};model={self.model_signature}".encode())
        return h.hexdigest()

    def verify_integrity(self) -> None:
        """Raise :class:`SnapshotMismatchError` if the content no longer hashes to ``state_id``."""
        actual = self.content_hash()
        if actual != self.state_id:
            raise SnapshotMismatchError(f"snapshot content does not match its state_id: stored "
                                        f"{self.state_id[:16]}…, recomputed {actual[:16]}… (corrupted?)")

    @property
    def goal_pos(self) -> np.ndarray:
        """Goal command (m), shape (3,), from the captured observation."""
        return self.check_obs[OBS.goal_pos]

    def to_bytes(self) -> bytes:
        """Serialize to a self-describing ``.npz`` byte string (no pickle)."""
        buf = io.BytesIO()
        payload = {name: getattr(self, name) for name in _ARRAY_FIELDS}
        payload.update({name: np.int64(getattr(self, name)) for name in _SCALAR_FIELDS})
        payload.update({name: np.str_(getattr(self, name)) for name in _STRING_FIELDS})
        np.savez(buf, **payload)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, blob: bytes) -> Snapshot:
        """Inverse of :meth:`to_bytes`; verifies the content hash."""
        with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
            missing = set(_ARRAY_FIELDS + _SCALAR_FIELDS + _STRING_FIELDS) - set(npz.files)
            if missing:
                raise SnapshotMismatchError(f"snapshot bytes lack fields {sorted(missing)}")
            kwargs = {name: npz[name] for name in _ARRAY_FIELDS}
            kwargs.update({name: int(npz[name]) for name in _SCALAR_FIELDS})
            kwargs.update({name: str(npz[name]) for name in _STRING_FIELDS})
        snap = cls(**kwargs)
        snap.verify_integrity()
        return snap


def compare_restored(snapshot: Snapshot, *, physics_state: np.ndarray, model_params: np.ndarray,
                     obs: np.ndarray, goal_pos: np.ndarray, tolerance: float = RESTORE_TOLERANCE) -> None:
    """Check what a restore produced against the snapshot; raise naming every field that differs.

    Floats must agree within ``tolerance``; the goal command must be bit-exact.
    """
    from kintsugi_sim.task.observations import PRIVILEGED_LAYOUT

    problems: list[str] = []
    for name, got, want in (("physics_state", physics_state, snapshot.physics_state),
                            ("model_params", model_params, snapshot.model_params)):
        if got.shape != want.shape:
            problems.append(f"{name}: shape {got.shape} != {want.shape}")
        elif not np.all(np.abs(got - want) <= tolerance):
            problems.append(f"{name}: max abs diff {np.max(np.abs(got - want)):.3g} > {tolerance}")
    if obs.shape != snapshot.check_obs.shape:
        problems.append(f"observation: shape {obs.shape} != {snapshot.check_obs.shape}")
    else:
        for name, sl in PRIVILEGED_LAYOUT.items():
            diff = np.max(np.abs(obs[sl] - snapshot.check_obs[sl]))
            if not diff <= tolerance:
                problems.append(f"observation.{name}: max abs diff {diff:.3g} > {tolerance}")
    if not np.array_equal(goal_pos, snapshot.goal_pos):
        problems.append(f"goal_pos: {goal_pos.tolist()} is not bit-exact {snapshot.goal_pos.tolist()}")
    if problems:
        raise SnapshotMismatchError(f"restore of state {snapshot.state_id[:16]}… failed verification: "
                                    + "; ".join(problems))
