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

from kintsugi_sim.task.scene import SceneIndex

PRIVILEGED_LAYOUT: dict[str, slice] = {
    "arm_q": slice(0, 7),
    "finger_q": slice(7, 9),
    "arm_qd": slice(9, 16),
    "finger_qd": slice(16, 18),
    "cube_pos": slice(18, 21),
    "cube_quat": slice(21, 25),
    "cube_vel": slice(25, 28),
    "ee_pos": slice(28, 31),
    "ee_quat": slice(31, 35),
    "goal_pos": slice(35, 38),
    "prev_act": slice(38, 45),
}
PRIVILEGED_DIM = 45
VLA_STATE_DIM = 8


def fill_privileged(model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex, prev_action: np.ndarray,
                    out: np.ndarray) -> None:
    """Write one slot's privileged vector into ``out`` (shape (45,)).

    ``data`` must have up-to-date kinematics (``mj_kinematics``) for the end-effector terms.  Uses the
    contiguous robot block ``qpos[0:9]`` / ``qvel[0:9]`` (checked by :class:`SceneIndex`) because this runs
    once per slot per control step.
    """
    qpos, qvel = data.qpos, data.qvel
    out[0:9] = qpos[0:9]
    out[9:18] = qvel[0:9]
    c = index.cube_qpos
    out[18:25] = qpos[c:c + 7]
    v = index.cube_dof
    out[25:28] = qvel[v:v + 3]
    site = index.tcp_site
    out[28:31] = data.site_xpos[site]
    mujoco.mju_mat2Quat(out[31:35], data.site_xmat[site])
    out[35:38] = data.mocap_pos[index.goal_mocap]
    out[38:45] = prev_action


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
    return np.concatenate([obs[:, 28:35], obs[:, 44:45]], axis=1)
