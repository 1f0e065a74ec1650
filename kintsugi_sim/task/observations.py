"""Observation terms: the privileged vector (expert / RL teacher) and the 8-D VLA state.

Privileged layout (float64, 45 entries; world frame = robot base frame, metres, radians, seconds):

====  =========  ====================================================================
idx   name       content
====  =========  ====================================================================
0:7   arm_q      arm joint angles (rad)
7:9   finger_q   finger slide positions (m), each 0 (closed) .. 0.04 (open)
9:16  arm_qd     arm joint velocities (rad/s)
16:18 finger_qd  finger velocities (m/s)
18:21 cube_pos   cube centre position (m)
21:25 cube_quat  cube orientation quaternion (w, x, y, z)
25:28 cube_vel   cube linear velocity (m/s)
28:31 ee_pos     tool-centre-point position (m)
31:35 ee_quat    tool-centre-point orientation quaternion (w, x, y, z)
35:38 goal_pos   goal command position (m)
38:45 prev_act   previous 7-D action, in [-1, 1]
====  =========  ====================================================================

The VLA state (8 entries) is ``ee_pos`` (3), ``ee_quat`` (4, wxyz) and the previous gripper action (1),
all environment-local — exactly what the paper's SmolVLA sees besides the two images.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kintsugi_sim.task.config import OBS
from kintsugi_sim.task.scene import SceneIndex

#: ``{block name: slice}`` of the privileged vector (the named slices of :data:`~kintsugi_sim.task.config.OBS`).
PRIVILEGED_LAYOUT: dict[str, slice] = OBS.as_dict()
PRIVILEGED_DIM = OBS.dim
VLA_STATE_DIM = 8


def fill_privileged(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, prev_action: np.ndarray,
                    out: np.ndarray) -> None:
    """Write one slot's privileged vector into ``out`` (shape (45,), layout :data:`~kintsugi_sim.task.config.OBS`).

    ``data`` must have up-to-date kinematics (``mj_kinematics``) for the end-effector terms.  Uses the
    contiguous robot block ``qpos[0:9]`` / ``qvel[0:9]`` (checked by :class:`SceneIndex`) because this runs
    once per slot per control step.
    """
    qpos, qvel = data.qpos, data.qvel
    out[OBS.joint_q] = qpos[0:9]
    out[OBS.joint_qd] = qvel[0:9]
    c = index.cube_qpos
    out[OBS.cube_pose] = qpos[c:c + 7]
    v = index.cube_dof
    out[OBS.cube_vel] = qvel[v:v + 3]
    site = index.tcp_site
    out[OBS.ee_pos] = data.site_xpos[site]
    mujoco.mju_mat2Quat(out[OBS.ee_quat], data.site_xmat[site])
    out[OBS.goal_pos] = data.mocap_pos[index.goal_mocap]
    out[OBS.prev_act] = prev_action


def vla_state_from_privileged(obs: np.ndarray) -> np.ndarray:
    """The 8-D VLA state (EE position, EE quaternion wxyz, previous gripper action) from privileged rows.

    Parameters
    ----------
    obs : ndarray, shape (N, 45)

    Returns
    -------
    ndarray, shape (N, 8)
    """
    obs = np.atleast_2d(obs)
    return np.concatenate([obs[:, OBS.ee_pose], obs[:, OBS.gripper_action:OBS.gripper_action + 1]], axis=1)
