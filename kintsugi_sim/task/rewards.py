"""Reward terms of Isaac Lab's ``Isaac-Lift-Cube-Franka-v0`` (docs/method.md §4), for the PPO teacher.

As in Isaac Lab's reward manager, each term is ``weight * value * control_period`` (0.02 s), so the sums
are per-step rewards comparable to Isaac Lab's logs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kintsugi_sim.task.config import OBS
from kintsugi_sim.task.scene import CONTROL_PERIOD_S

LIFT_HEIGHT_M = 0.04


@dataclass(frozen=True)
class RewardWeights:
    """Weights and kernel widths (m) of the lift task's reward terms."""

    reaching: float = 1.0
    reaching_std: float = 0.1
    lifting: float = 15.0
    goal_tracking: float = 16.0
    goal_tracking_std: float = 0.3
    goal_tracking_fine: float = 5.0
    goal_tracking_fine_std: float = 0.05
    action_rate: float = -1e-4
    joint_vel: float = -1e-4


def reward_terms(ee_pos: np.ndarray, cube_pos: np.ndarray, goal_pos: np.ndarray, action: np.ndarray,
                 prev_action: np.ndarray, joint_vel: np.ndarray,
                 weights: RewardWeights = RewardWeights()) -> dict[str, np.ndarray]:
    """Per-term rewards, each of shape (N,).

    Parameters
    ----------
    ee_pos, cube_pos, goal_pos : ndarray, shape (N, 3)
        Metres, table frame.
    action, prev_action : ndarray, shape (N, 7)
    joint_vel : ndarray, shape (N, 9)
        Arm and finger joint velocities.
    """
    lifted = (cube_pos[:, 2] > LIFT_HEIGHT_M).astype(np.float64)
    d_reach = np.linalg.norm(ee_pos - cube_pos, axis=1)
    d_goal = np.linalg.norm(goal_pos - cube_pos, axis=1)
    w, dt = weights, CONTROL_PERIOD_S
    return {
        "reaching": w.reaching * (1.0 - np.tanh(d_reach / w.reaching_std)) * dt,
        "lifting": w.lifting * lifted * dt,
        "goal_tracking": w.goal_tracking * lifted * (1.0 - np.tanh(d_goal / w.goal_tracking_std)) * dt,
        "goal_tracking_fine": w.goal_tracking_fine * lifted * (1.0 - np.tanh(d_goal / w.goal_tracking_fine_std)) * dt,
        "action_rate": w.action_rate * np.sum((action - prev_action) ** 2, axis=1) * dt,
        "joint_vel": w.joint_vel * np.sum(joint_vel ** 2, axis=1) * dt,
    }


def reward_terms_from_obs(obs: np.ndarray, action: np.ndarray, prev_action: np.ndarray,
                          weights: RewardWeights = RewardWeights()) -> dict[str, np.ndarray]:
    """:func:`reward_terms` of privileged observation rows (layout :data:`~kintsugi_sim.task.config.OBS`).

    Parameters
    ----------
    obs : ndarray, shape (N, 45)
        Privileged observation after the step.
    action, prev_action : ndarray, shape (N, 7)
        The action applied this step and the one before it.
    """
    return reward_terms(obs[:, OBS.ee_pos], obs[:, OBS.cube_pos], obs[:, OBS.goal_pos], action, prev_action,
                        # Column-major, as the fancy-indexed copy the teachers were trained with: numpy's
                        # row sums then round identically (bit-identical rewards).
                        np.asfortranarray(obs[:, OBS.joint_qd]), weights)
