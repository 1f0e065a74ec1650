"""Success predicate and termination codes (paper Sec. IV: instantaneous, no release or hold)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kintsugi_sim.task.config import DEFAULT_TASK, OBS, TaskConfig
from kintsugi_sim.task.scene import TABLE_CENTER_XY, TABLE_HALF_EXTENT_XY

#: Codes recorded in the ``termination`` column of episodes / branch-outcome tables.
TERMINATION_CODES = ("none", "success", "timeout", "cube_dropped", "unstable")


def is_success(cube_pos: np.ndarray, goal_pos: np.ndarray, task: TaskConfig = DEFAULT_TASK) -> np.ndarray:
    """Instantaneous task success.

    Parameters
    ----------
    cube_pos, goal_pos : ndarray, shape (N, 3)
        Cube centre and goal command in the table frame (z = 0 is the table top), metres.

    Returns
    -------
    ndarray of bool, shape (N,)
        ``cube_z > 0.06`` and ``|cube - goal| < 0.05`` (both strict).
    """
    cube_pos, goal_pos = np.atleast_2d(cube_pos), np.atleast_2d(goal_pos)
    return (cube_pos[:, 2] > task.success_min_height_m) & (
        np.linalg.norm(cube_pos - goal_pos, axis=1) < task.success_max_goal_dist_m)


def is_dropped(cube_pos: np.ndarray, task: TaskConfig = DEFAULT_TASK) -> np.ndarray:
    """True where the cube fell off the table (below ``task.drop_height_m``, or outside the table footprint)."""
    cube_pos = np.atleast_2d(cube_pos)
    outside = (np.abs(cube_pos[:, 0] - TABLE_CENTER_XY[0]) > TABLE_HALF_EXTENT_XY[0]) | (
        np.abs(cube_pos[:, 1] - TABLE_CENTER_XY[1]) > TABLE_HALF_EXTENT_XY[1])
    return (cube_pos[:, 2] < task.drop_height_m) | (outside & (cube_pos[:, 2] < 0.0))


def classify(success: np.ndarray, dropped: np.ndarray, unstable: np.ndarray, timed_out: np.ndarray) -> np.ndarray:
    """Termination code per slot, first match wins: unstable, success, cube_dropped, timeout, none."""
    codes = np.full(len(success), "none", dtype=object)
    codes[timed_out] = "timeout"
    codes[dropped] = "cube_dropped"
    codes[success] = "success"
    codes[unstable] = "unstable"
    return codes


def is_unstable(obs: np.ndarray, task: TaskConfig = DEFAULT_TASK) -> np.ndarray:
    """True where the simulation diverged: a non-finite entry, or a speed above ``task.unstable_speed``.

    Parameters
    ----------
    obs : ndarray, shape (N, 45)
        Privileged observation rows; the speeds checked are the joint velocities (rad/s, m/s) and the
        cube's linear velocity (m/s), :attr:`~kintsugi_sim.task.config.ObservationLayout.speeds`.
    """
    obs = np.atleast_2d(obs)
    return ~np.all(np.isfinite(obs), axis=1) | (np.max(np.abs(obs[:, OBS.speeds]), axis=1) > task.unstable_speed)


@dataclass(frozen=True)
class TerminationTerms:
    """The termination predicates of one control step, each of shape (N,) bool, and their codes."""

    success: np.ndarray
    dropped: np.ndarray
    unstable: np.ndarray
    timed_out: np.ndarray
    codes: np.ndarray


def termination_terms(obs: np.ndarray, episode_step: np.ndarray, check_timeout: bool = True,
                      task: TaskConfig = DEFAULT_TASK, diverged: np.ndarray | None = None) -> TerminationTerms:
    """Evaluate success, drop, instability and timeout on privileged observation rows.

    Parameters
    ----------
    obs : ndarray, shape (N, 45)
        Privileged observation after the step.
    episode_step : ndarray of int, shape (N,)
        Episode clock of each slot (control steps).
    check_timeout : bool
        False during warm-up (its steps are not on the episode clock), so nothing times out.
    diverged : ndarray of bool, shape (N,), optional
        Slots whose physics MuJoCo flagged as diverged (its bad-qpos/qvel/qacc warnings); they are
        ``unstable`` whatever their (reset) observation shows.
    """
    cube, goal = obs[:, OBS.cube_pos], obs[:, OBS.goal_pos]
    success = is_success(cube, goal, task)
    dropped = is_dropped(cube, task)
    unstable = is_unstable(obs, task)
    if diverged is not None:
        unstable = unstable | np.asarray(diverged, dtype=bool)
    timed_out = (np.asarray(episode_step) >= task.max_episode_steps) & check_timeout
    return TerminationTerms(success=success, dropped=dropped, unstable=unstable, timed_out=timed_out,
                            codes=classify(success, dropped, unstable, timed_out))
