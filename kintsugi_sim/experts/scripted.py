"""Privileged scripted expert: approach, grasp, lift, transport — reactive, so it can start anywhere.

The phase is inferred from the privileged observation each step (never from a step counter), so the
expert continues correctly from any restored mid-episode state:

* **holding** — gripper commanded closed, fingers settled on something (gap > 8 mm) and the cube within
  3 cm of the TCP: lift straight up to 6 cm clearance, then carry the cube so that its centre reaches the goal;
* **closing** — gripper commanded closed near the cube but fingers still moving: hold still;
* **missed / lost** — gripper commanded closed with an empty hand (gap ≤ 8 mm) or the cube away from the
  TCP: open (and the approach below resumes next step);
* **approach** — gripper open: go above the cube (8 cm), align yaw with a cube face, descend until the TCP
  is at the cube centre, then close.

Continuation noise ν: Gaussian noise of stationary standard deviation ``noise_std`` on the six motion
channels (in action units), drawn from one :class:`numpy.random.Generator` per slot seeded by
:meth:`reset`, so repeated branches from one state differ and the same branch seed repeats exactly
(:class:`~kintsugi_sim.experts.noise.AR1Noise`, shared with the PPO teacher).
With ``noise_correlation`` ρ = 0 the noise is i.i.d. per control step; with ρ > 0 it is a stationary AR(1)
process e_t = ρ e_{t−1} + √(1 − ρ²) ξ_t (first draw e_0 = ξ_0), i.e. excursions that last about
1 / (1 − ρ) control steps.  White noise is averaged out by the closed loop within a few steps; correlated
noise makes branches genuinely diverge (a slightly different grasp, a slower transport), which is what
the continuation randomness of a stochastic teacher does.
"""

from __future__ import annotations

import numpy as np

from kintsugi_sim.experts.noise import AR1Noise
from kintsugi_sim.task.config import DEFAULT_TASK, OBS

_PREGRASP_HEIGHT_M = 0.08
_ALIGN_XY_M = 0.012
_GRASP_TOL_M = 0.008
_HOLD_RADIUS_M = 0.03
_EMPTY_GAP_M = 0.008
_SETTLED_SPEED = 0.02
_LIFT_CLEARANCE_M = 0.06
_OFF_TABLE_HEIGHT_M = 0.04
_MIN_GRASP_HEIGHT_M = 0.022  # TCP height that keeps the fingertips just above the table


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) from quaternions (N, 4) in wxyz order."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)


class ScriptedExpert:
    """Batched scripted expert (see module docstring).

    Parameters
    ----------
    num_envs : int
        Number of slots N.
    noise_std : float
        Standard deviation of the continuation noise ν on the motion channels (action units, ≥ 0).
    drop_probability : float
        Degradation: per-step probability of opening the gripper while carrying (0 = none).
    grasp_offset_m : float
        Degradation: constant x offset (m) of the grasp point from the cube centre.
    noise_correlation : float
        AR(1) coefficient ρ ∈ [0, 1) of the continuation noise per control step (0 = i.i.d.).
    seed : int
        Seed of the initial per-slot generators (``reset`` replaces them).
    """

    #: Head of source episode IDs when this expert is a source policy.
    source_tag = "scripted"

    def __init__(self, num_envs: int, noise_std: float = 0.0, drop_probability: float = 0.0,
                 grasp_offset_m: float = 0.0, noise_correlation: float = 0.0, seed: int = 0) -> None:
        if noise_std < 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        if not 0.0 <= noise_correlation < 1.0:
            raise ValueError(f"noise_correlation must be in [0, 1), got {noise_correlation}")
        if not 0.0 <= drop_probability <= 1.0:
            raise ValueError(f"drop_probability must be in [0, 1], got {drop_probability}")
        self.num_envs = int(num_envs)
        self.noise_std = float(noise_std)
        self.drop_probability = float(drop_probability)
        self.grasp_offset_m = float(grasp_offset_m)
        self.noise_correlation = float(noise_correlation)
        self._noise = AR1Noise(self.num_envs, dim=6, correlation=self.noise_correlation, seed=seed)
        self.expert_id = (f"scripted-v1(noise={self.noise_std:g},drop={self.drop_probability:g},"
                          f"offset={self.grasp_offset_m:g}{self._noise.tag()})")
        self.seeds = self._noise.seeds

    @property
    def _rngs(self) -> list:
        """The per-slot generators of the noise; the drop events draw from them too."""
        return self._noise.rngs

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Re-seed the noise generators of ``slots`` with ``seeds`` (one non-negative int per slot)."""
        self._noise.reset(slots, seeds)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, 7) in [-1, 1] for privileged observations (N, 45)."""
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (self.num_envs, OBS.dim):
            raise ValueError(f"act: obs has shape {obs.shape}, expected ({self.num_envs}, {OBS.dim})")
        gap = obs[:, OBS.finger_q].sum(axis=1)
        finger_speed = np.abs(obs[:, OBS.finger_qd]).sum(axis=1)
        cube, cube_quat = obs[:, OBS.cube_pos], obs[:, OBS.cube_quat]
        ee, ee_quat, goal = obs[:, OBS.ee_pos], obs[:, OBS.ee_quat], obs[:, OBS.goal_pos]
        closed_cmd = obs[:, OBS.gripper_action] < 0.0
        grasp_point = cube + np.array([self.grasp_offset_m, 0.0, 0.0])
        grasp_point[:, 2] = np.maximum(grasp_point[:, 2], _MIN_GRASP_HEIGHT_M)
        ee_to_cube = np.linalg.norm(ee - cube, axis=1)

        near = ee_to_cube < _HOLD_RADIUS_M
        # Once the cube is off the table the fingers jiggle with the arm's motion: count that as settled.
        settled = (finger_speed < _SETTLED_SPEED) | (cube[:, 2] > _OFF_TABLE_HEIGHT_M)
        holding = closed_cmd & near & settled & (gap > _EMPTY_GAP_M)
        closing = closed_cmd & near & ~settled
        missed = closed_cmd & ~holding & ~closing
        approach = ~closed_cmd

        target = ee.copy()
        close = closed_cmd.copy()
        # Holding: lift first, then carry the cube centre to the goal.
        offset = ee - cube
        carry = goal + offset
        low = cube[:, 2] < _LIFT_CLEARANCE_M
        lift_target = np.column_stack([ee[:, 0], ee[:, 1], ee[:, 2] + 0.05])
        target[holding] = np.where(low[holding, None], lift_target[holding], carry[holding])
        # Missed / lost: open and back off upwards.
        target[missed] = ee[missed] + np.array([0.0, 0.0, 0.03])
        close[missed] = False
        # Approach with the gripper open.
        xy_err = np.linalg.norm(grasp_point[:, :2] - ee[:, :2], axis=1)
        aligned = xy_err < _ALIGN_XY_M
        above = grasp_point + np.array([0.0, 0.0, _PREGRASP_HEIGHT_M])
        descend = approach & aligned
        go_above = approach & ~aligned
        target[go_above] = above[go_above]
        target[descend] = grasp_point[descend]
        at_grasp = descend & (np.abs(ee[:, 2] - grasp_point[:, 2]) < _GRASP_TOL_M)
        close[at_grasp] = True
        if self.drop_probability > 0:
            drops = np.array([rng.random() < self.drop_probability for rng in self._rngs])
            close[holding & drops] = False

        action = np.zeros((self.num_envs, 7))
        action[:, 0:3] = (target - ee) / DEFAULT_TASK.delta_pos_scale_m
        action[:, 3:6] = self._orientation_error(ee_quat, cube_quat) / DEFAULT_TASK.delta_rot_scale_rad
        action[:, 3:6] *= np.where(holding | closing, 0.0, 1.0)[:, None]  # keep the grasp's yaw once closed
        if self.noise_std > 0:
            action[:, 0:6] += self.noise_std * self._next_noise()
        action[:, 6] = np.where(close, -1.0, 1.0)
        return np.clip(action, -1.0, 1.0)

    def _next_noise(self) -> np.ndarray:
        """One standard-normal (N, 6) draw of the continuation noise (:meth:`AR1Noise.draw`)."""
        return self._noise.draw()

    @staticmethod
    def _orientation_error(ee_quat: np.ndarray, cube_quat: np.ndarray) -> np.ndarray:
        """World-frame rotation vector (rad, (N, 3)) taking the TCP to "down, yaw aligned with a cube face"."""
        cur = _quat_to_mat(ee_quat)
        cube_x = _quat_to_mat(cube_quat)[:, :, 0]
        cube_yaw = np.arctan2(cube_x[:, 1], cube_x[:, 0])
        ee_yaw = np.arctan2(cur[:, 1, 0], cur[:, 0, 0])
        # Cube faces repeat every 90°: pick the face yaw closest to the current TCP yaw.
        yaw = cube_yaw + np.round((ee_yaw - cube_yaw) / (np.pi / 2)) * (np.pi / 2)
        c, s = np.cos(yaw), np.sin(yaw)
        zeros, ones = np.zeros_like(c), np.ones_like(c)
        des = np.stack([np.stack([c, s, zeros], -1), np.stack([s, -c, zeros], -1),
                        np.stack([zeros, zeros, -ones], -1)], axis=1)  # columns: x=(c,s,0), y=(s,-c,0), z=-e_z
        err = np.zeros((len(c), 3))
        for k in range(3):
            err += np.cross(cur[:, :, k], des[:, :, k])
        return 0.5 * err
