"""Task configuration: the lift task's constants in frozen dataclasses, and the named observation layout.

:data:`OBS` (an :class:`ObservationLayout`) names every block of the 45-entry privileged observation, so
code reads ``obs[:, OBS.cube_pos]`` instead of ``obs[:, 18:21]``.  :data:`DEFAULT_TASK` (a
:class:`TaskConfig`) holds the episode clock, action scaling, IK damping, reset ranges, success /
drop / instability thresholds and the ``progress`` normalizers that :mod:`kintsugi_sim.task.env`,
:mod:`~kintsugi_sim.task.terminations` and the experts share.

This module imports neither MuJoCo nor the scene, so configs can be built and validated on the core
install.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from kintsugi_stats.protocol import EPISODE_STEPS
from kintsugi_stats.validation import check_int_at_least

__all__ = ["ObservationLayout", "OBS", "TaskConfig", "DEFAULT_TASK"]


def _block(start: int, stop: int) -> slice:
    # slice is unhashable before Python 3.12, so dataclasses treat it as a mutable default.
    return field(default_factory=lambda: slice(start, stop))


@dataclass(frozen=True, eq=False)
class ObservationLayout:
    """Named slices of the privileged observation (float64, world frame = robot base frame).

    Attributes
    ----------
    arm_q : slice
        Arm joint angles (rad), 7 entries.
    finger_q : slice
        Finger slide positions (m), each 0 (closed) .. 0.04 (open), 2 entries.
    arm_qd, finger_qd : slice
        Arm joint velocities (rad/s, 7) and finger velocities (m/s, 2).
    cube_pos, cube_quat, cube_vel : slice
        Cube centre position (m, 3), orientation quaternion (w, x, y, z), linear velocity (m/s, 3).
    ee_pos, ee_quat : slice
        Tool-centre-point position (m, 3) and orientation quaternion (w, x, y, z).
    goal_pos : slice
        Goal command position (m, 3).
    prev_act : slice
        Previous 7-D action in [-1, 1].
    """

    arm_q: slice = _block(0, 7)
    finger_q: slice = _block(7, 9)
    arm_qd: slice = _block(9, 16)
    finger_qd: slice = _block(16, 18)
    cube_pos: slice = _block(18, 21)
    cube_quat: slice = _block(21, 25)
    cube_vel: slice = _block(25, 28)
    ee_pos: slice = _block(28, 31)
    ee_quat: slice = _block(31, 35)
    goal_pos: slice = _block(35, 38)
    prev_act: slice = _block(38, 45)

    def __post_init__(self) -> None:
        blocks = sorted(((getattr(self, f.name), f.name) for f in fields(self)), key=lambda b: b[0].start)
        position = 0
        for block, name in blocks:
            if block.start != position or block.stop <= block.start or block.step not in (None, 1):
                raise ValueError(f"ObservationLayout.{name}: {block} does not continue the layout at index "
                                 f"{position} (blocks must tile 0..dim contiguously)")
            position = block.stop

    @property
    def dim(self) -> int:
        """Length of the privileged vector (45)."""
        return max(getattr(self, f.name).stop for f in fields(self))

    @property
    def joint_q(self) -> slice:
        """Arm and finger joint positions (9 entries; the robot's contiguous ``qpos`` block)."""
        return slice(self.arm_q.start, self.finger_q.stop)

    @property
    def joint_qd(self) -> slice:
        """Arm and finger joint velocities (9 entries; the robot's contiguous ``qvel`` block)."""
        return slice(self.arm_qd.start, self.finger_qd.stop)

    @property
    def cube_pose(self) -> slice:
        """Cube position and quaternion (7 entries; the cube's free-joint ``qpos`` block)."""
        return slice(self.cube_pos.start, self.cube_quat.stop)

    @property
    def ee_pose(self) -> slice:
        """TCP position and quaternion (7 entries)."""
        return slice(self.ee_pos.start, self.ee_quat.stop)

    @property
    def gripper_action(self) -> int:
        """Index of the previous gripper command (last entry of ``prev_act``; < 0 means closed)."""
        return self.prev_act.stop - 1

    @property
    def speeds(self) -> np.ndarray:
        """Indices of every velocity entry (joint rad/s and m/s, cube m/s) checked for divergence."""
        return np.r_[self.joint_qd, self.cube_vel]

    def as_dict(self) -> dict[str, slice]:
        """``{block name: slice}`` in layout order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: The privileged observation layout used by every env, expert and teacher.
OBS = ObservationLayout()


def _check_range(name: str, bounds: tuple[float, float]) -> None:
    low, high = bounds
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"TaskConfig.{name} must be a finite (low, high) with low <= high, got {bounds}")


@dataclass(frozen=True)
class TaskConfig:
    """Constants of the lift-and-transport task (Isaac Lab ``Isaac-Lift-Cube-Franka-v0`` analogue).

    Attributes
    ----------
    max_episode_steps : int
        Native episode budget in control steps (:data:`kintsugi_stats.protocol.EPISODE_STEPS`).
    command_resample_steps : int
        Goal-command resampling period in control steps (250, as Isaac Lab's 5 s).
    action_dim : int
        Action size (7: TCP translation 3, rotation vector 3, gripper 1).
    delta_pos_scale_m, delta_rot_scale_rad : float
        Metres / radians per unit of the translation / rotation action.
    ik_damping : float
        Damping λ of the damped-least-squares IK (``J Jᵀ + λ² I``).
    cube_x_range, cube_y_range, cube_yaw_range : (float, float)
        Reset draw of the cube (m, m, rad).
    goal_x_range, goal_y_range, goal_z_range : (float, float)
        Goal command draw (m).
    success_min_height_m, success_max_goal_dist_m : float
        Success: cube z strictly above the first and cube-goal distance strictly below the second.
    drop_height_m : float
        The cube counts as dropped once its centre is this far below the table top (m; negative).
    unstable_speed : float
        Divergence threshold on every speed entry (rad/s, m/s).
    progress_reach_m, progress_transport_m : float
        ``progress`` normalizers of the EE-to-cube reach and cube-to-goal transport distances (m).
    """

    max_episode_steps: int = EPISODE_STEPS
    command_resample_steps: int = 250
    action_dim: int = 7
    delta_pos_scale_m: float = 0.03
    delta_rot_scale_rad: float = 0.15
    ik_damping: float = 0.05
    cube_x_range: tuple[float, float] = (0.4, 0.6)
    cube_y_range: tuple[float, float] = (-0.25, 0.25)
    cube_yaw_range: tuple[float, float] = (-np.pi / 4, np.pi / 4)
    goal_x_range: tuple[float, float] = (0.4, 0.6)
    goal_y_range: tuple[float, float] = (-0.25, 0.25)
    goal_z_range: tuple[float, float] = (0.25, 0.5)
    success_min_height_m: float = 0.06
    success_max_goal_dist_m: float = 0.05
    drop_height_m: float = -0.05
    unstable_speed: float = 50.0
    progress_reach_m: float = 0.3
    progress_transport_m: float = 0.5

    def __post_init__(self) -> None:
        for name in ("max_episode_steps", "command_resample_steps", "action_dim"):
            check_int_at_least(getattr(self, name), f"TaskConfig.{name}", 1)
        for name in ("delta_pos_scale_m", "delta_rot_scale_rad", "ik_damping", "success_min_height_m",
                     "success_max_goal_dist_m", "unstable_speed", "progress_reach_m", "progress_transport_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"TaskConfig.{name} must be a positive finite number, got {value!r}")
        if not (np.isfinite(self.drop_height_m) and self.drop_height_m < 0):
            raise ValueError(f"TaskConfig.drop_height_m must be negative (below the table top), "
                             f"got {self.drop_height_m!r}")
        for name in ("cube_x_range", "cube_y_range", "cube_yaw_range", "goal_x_range", "goal_y_range",
                     "goal_z_range"):
            _check_range(name, getattr(self, name))


#: The task every :class:`~kintsugi_sim.task.env.LiftEnv` runs (the paper's lift task).
DEFAULT_TASK = TaskConfig()
