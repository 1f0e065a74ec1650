"""Cube XY / yaw perturbations of a saved state (the pool's extra candidates, paper Sec. IV-D).

A perturbation restores a snapshot into a slot, moves the target cube by a seeded offset in x and y and a
seeded yaw change, and puts it at rest *on the table* (upright, centre at its rest height, zero velocity);
everything else — robot, distractors, goal, clocks, episode physics — is kept.  A cube that was held or
lifted is therefore put back on the table at the shifted pose.  A draw is valid when

* the new centre lies inside the placement rectangle (:data:`PLACEMENT_X_RANGE_M`, :data:`PLACEMENT_Y_RANGE_M`);
* it keeps ``MIN_OBJECT_SEPARATION_M`` from every distractor's *current* centre (distractors may have been
  pushed);
* after ``mj_forward`` no contact of the cube with anything but the table penetrates deeper than
  :data:`MAX_PENETRATION_M` (no interpenetration with fingers, links or distractors).

Invalid draws are redrawn, at most :data:`MAX_DRAWS` times; a state without a valid draw gets no
perturbation (it is recorded as missing, not silently replaced).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import mujoco
import numpy as np

from kintsugi_sim.task.conditions import MIN_OBJECT_SEPARATION_M
from kintsugi_sim.task.observations import fill_privileged
from kintsugi_sim.task.scene import TABLE_GEOM
from kintsugi_sim.task.snapshot import Snapshot

#: Offset ranges of one perturbation: x and y in metres, yaw in radians (uniform, symmetric).
OFFSET_XY_M = 0.05
OFFSET_YAW_RAD = np.pi / 4
#: Where a perturbed cube may be put (world x, y in metres): the reachable part of the table.
PLACEMENT_X_RANGE_M = (0.30, 0.70)
PLACEMENT_Y_RANGE_M = (-0.35, 0.35)
MAX_PENETRATION_M = 1e-4
MAX_DRAWS = 20


@dataclass(frozen=True)
class Perturbation:
    """One valid perturbation.

    Attributes
    ----------
    snapshot : Snapshot
        The perturbed state (new ``state_id``).
    dx_m, dy_m : float
        Cube centre shift in world x and y (m), relative to the parent's cube centre.
    dyaw_rad : float
        Yaw change (rad) relative to the parent's cube yaw about world z.
    draws : int
        Draws used (1 = the first draw was valid).
    """

    snapshot: Snapshot
    dx_m: float
    dy_m: float
    dyaw_rad: float
    draws: int


def _yaw(quat_wxyz: np.ndarray) -> float:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat_wxyz)
    return float(np.arctan2(mat[3], mat[0]))


def perturb_cube(env, slot: int, snapshot: Snapshot, rng: np.random.Generator) -> Perturbation | None:
    """Draw a valid cube XY / yaw perturbation of ``snapshot`` using ``slot`` of ``env``.

    Parameters
    ----------
    env : LiftEnv
        Environment of the snapshot's condition; ``slot`` is overwritten (restore) and left holding the
        perturbed state.
    slot : int
        Slot to work in.
    snapshot : Snapshot
        Parent state.
    rng : numpy.random.Generator
        Source of the offsets (see :func:`kintsugi_sim.protocol_g.schedule.perturbation_rng`).

    Returns
    -------
    Perturbation or None
        None when :data:`MAX_DRAWS` draws were all invalid.
    """
    model, data, idx = env.models[slot], env.datas[slot], env.index
    rest_height = env.condition.target_half_size
    table = model.geom(TABLE_GEOM).id
    for draw in range(1, MAX_DRAWS + 1):
        dx, dy = rng.uniform(-OFFSET_XY_M, OFFSET_XY_M, size=2)
        dyaw = rng.uniform(-OFFSET_YAW_RAD, OFFSET_YAW_RAD)
        env.restore(slot, snapshot, verify=True)
        c = idx.cube_qpos
        xy = data.qpos[c:c + 2] + [dx, dy]
        if not (PLACEMENT_X_RANGE_M[0] <= xy[0] <= PLACEMENT_X_RANGE_M[1]
                and PLACEMENT_Y_RANGE_M[0] <= xy[1] <= PLACEMENT_Y_RANGE_M[1]):
            continue
        distractors = np.array([data.qpos[a:a + 2] for a in idx.distractor_qpos]).reshape(-1, 2)
        if distractors.size and np.min(np.linalg.norm(distractors - xy, axis=1)) < MIN_OBJECT_SEPARATION_M:
            continue
        yaw = _yaw(data.qpos[c + 3:c + 7]) + dyaw
        data.qpos[c:c + 3] = [xy[0], xy[1], rest_height]
        data.qpos[c + 3:c + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        data.qvel[idx.cube_dof:idx.cube_dof + 6] = 0.0
        mujoco.mj_forward(model, data)
        if _cube_penetrates(model, data, idx.cube_geom, table):
            continue
        state = np.empty(snapshot.physics_state.shape)
        mujoco.mj_getState(model, data, state, snapshot.state_spec)
        obs = np.empty_like(snapshot.check_obs)
        fill_privileged(model, data, idx, np.asarray(snapshot.prev_action), obs)
        perturbed = dataclasses.replace(snapshot, physics_state=state, check_obs=obs, slot=int(slot), state_id="")
        env.restore(slot, perturbed, verify=True)  # end-to-end check of the new snapshot
        return Perturbation(perturbed, float(dx), float(dy), float(dyaw), draw)
    return None


def _cube_penetrates(model: mujoco.MjModel, data: mujoco.MjData, cube_geom: int, table_geom: int) -> bool:
    for k in range(data.ncon):
        contact = data.contact[k]
        pair = (int(contact.geom[0]), int(contact.geom[1]))
        if cube_geom in pair and table_geom not in pair and contact.dist < -MAX_PENETRATION_M:
            return True
    return False
