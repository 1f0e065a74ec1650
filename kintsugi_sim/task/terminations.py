"""Success predicate and termination codes (paper Sec. IV: instantaneous, no release or hold)."""

from __future__ import annotations

import numpy as np

from kintsugi_sim.task.scene import TABLE_CENTER_XY, TABLE_HALF_EXTENT_XY

#: Codes recorded in the ``termination`` column of episodes / branch-outcome tables.
TERMINATION_CODES = ("none", "success", "timeout", "cube_dropped", "unstable")

SUCCESS_MIN_HEIGHT_M = 0.06
SUCCESS_MAX_GOAL_DIST_M = 0.05
#: The cube counts as dropped once its centre is this far below the table top (it left the table).
DROP_HEIGHT_M = -0.05
#: Simulation counts as unstable (diverged) past these speeds (m/s for the cube, rad/s for joints).
UNSTABLE_SPEED = 50.0


def is_success(cube_pos: np.ndarray, goal_pos: np.ndarray) -> np.ndarray:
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
    return (cube_pos[:, 2] > SUCCESS_MIN_HEIGHT_M) & (
        np.linalg.norm(cube_pos - goal_pos, axis=1) < SUCCESS_MAX_GOAL_DIST_M)


def is_dropped(cube_pos: np.ndarray) -> np.ndarray:
    """True where the cube fell off the table (below ``DROP_HEIGHT_M``, or outside the table footprint)."""
    cube_pos = np.atleast_2d(cube_pos)
    outside = (np.abs(cube_pos[:, 0] - TABLE_CENTER_XY[0]) > TABLE_HALF_EXTENT_XY[0]) | (
        np.abs(cube_pos[:, 1] - TABLE_CENTER_XY[1]) > TABLE_HALF_EXTENT_XY[1])
    return (cube_pos[:, 2] < DROP_HEIGHT_M) | (outside & (cube_pos[:, 2] < 0.0))


def classify(success: np.ndarray, dropped: np.ndarray, unstable: np.ndarray, timed_out: np.ndarray) -> np.ndarray:
    """Termination code per slot, first match wins: unstable, success, cube_dropped, timeout, none."""
    codes = np.full(len(success), "none", dtype=object)
    codes[timed_out] = "timeout"
    codes[dropped] = "cube_dropped"
    codes[success] = "success"
    codes[unstable] = "unstable"
    return codes
