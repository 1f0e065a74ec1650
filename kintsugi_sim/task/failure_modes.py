"""Failure modes of an attempt from finger–cube contacts and cube height (scale-aware).

An evaluator keeps one :class:`FailureTracker` per batch of slots, calls :meth:`FailureTracker.observe`
after every control step (and once after the restore or reset), and labels each finished attempt with
:func:`classify_failure`.  Contacts come from MuJoCo's contact list of the last physics substep; heights are
measured from the cube's resting height (its half edge, which grows with the Protocol G target scale), so
the same thresholds fit the 0.048 m and the 1.23 × cube.

Modes, first match wins:

=======================  ===================================================================================
``success``              the task succeeded (warm-up successes included)
``unstable``             the simulation diverged (termination ``"unstable"``); never a policy failure
``never_reached_cube``   no finger touched the cube at any step
``missed_grasp``         a finger touched the cube, but never both at once
``slipped``              both fingers held the cube, but it was never lifted :data:`LIFT_M` off its rest
``dropped``              lifted, then at the end neither held nor lifted
``timeout_near_goal``    held or lifted at the end, within :data:`NEAR_GOAL_M` of the goal
``timeout_carrying``     held or lifted at the end, farther from the goal
=======================  ===================================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FAILURE_MODES", "LIFT_M", "NEAR_GOAL_M", "FailureTracker", "classify_failure", "finger_contacts"]

FAILURE_MODES = ("success", "unstable", "never_reached_cube", "missed_grasp", "slipped", "dropped",
                 "timeout_near_goal", "timeout_carrying")
#: A lift is a rise of the cube centre of at least this much (m) above its resting height.
LIFT_M = 0.03
#: "Near the goal": cube centre within this distance (m) of the goal at the end of the attempt.
NEAR_GOAL_M = 0.10


def finger_contacts(env, slot: int) -> tuple[bool, bool]:
    """Whether the left and the right finger touch the cube in ``slot`` (last substep's contacts).

    Parameters
    ----------
    env : LiftEnv
    slot : int

    Returns
    -------
    (bool, bool)
        Contact of each of ``env.index.finger_bodies`` with the cube body.
    """
    model, data, idx = env.models[slot], env.datas[slot], env.index
    if data.ncon == 0:
        return False, False
    bodies = model.geom_bodyid[data.contact.geom[: data.ncon]]
    partners = np.concatenate([bodies[bodies[:, 0] == idx.cube_body, 1], bodies[bodies[:, 1] == idx.cube_body, 0]])
    return bool(np.any(partners == idx.finger_bodies[0])), bool(np.any(partners == idx.finger_bodies[1]))


@dataclass
class FailureTracker:
    """Per-slot contact and height summary of the running attempts of one batch.

    Attributes (arrays of shape (num_slots,))
    -----------------------------------------
    ever_touched, ever_grasped : bool
        Some finger touched the cube / both fingers touched it at once, at some observed step.
    max_lift_m : float
        Largest rise of the cube centre above its rest height (m).
    final_lift_m, final_goal_dist_m : float
        Rise and cube-to-goal distance (m) at the last observed step.
    min_goal_dist_m : float
        Smallest cube-to-goal distance (m) at any observed step.
    final_grasped : bool
        Both fingers on the cube at the last observed step.
    """

    ever_touched: np.ndarray
    ever_grasped: np.ndarray
    max_lift_m: np.ndarray
    final_lift_m: np.ndarray
    final_goal_dist_m: np.ndarray
    final_grasped: np.ndarray
    min_goal_dist_m: np.ndarray

    @classmethod
    def empty(cls, num_slots: int) -> FailureTracker:
        """A tracker with nothing observed yet for ``num_slots`` slots."""
        n = int(num_slots)
        return cls(np.zeros(n, bool), np.zeros(n, bool), np.full(n, -np.inf), np.full(n, np.nan),
                   np.full(n, np.nan), np.zeros(n, bool), np.full(n, np.inf))

    def observe(self, env, slots) -> None:
        """Fold the current state of ``slots`` of ``env`` into the summary."""
        rest = env.condition.target_half_size
        for slot in np.asarray(slots, dtype=np.int64).reshape(-1):
            s = int(slot)
            left, right = finger_contacts(env, s)
            state = env.task_state(s)
            lift = state.cube_height - rest
            self.ever_touched[s] |= left or right
            self.ever_grasped[s] |= left and right
            self.max_lift_m[s] = max(self.max_lift_m[s], lift)
            self.final_lift_m[s] = lift
            self.final_goal_dist_m[s] = state.cube_goal_dist
            self.final_grasped[s] = left and right
            self.min_goal_dist_m[s] = min(self.min_goal_dist_m[s], state.cube_goal_dist)

    def classify(self, slot: int, success: bool, termination: str) -> str:
        """The failure mode of ``slot``'s finished attempt (see :func:`classify_failure`)."""
        s = int(slot)
        return classify_failure(success, termination, bool(self.ever_touched[s]), bool(self.ever_grasped[s]),
                                float(self.max_lift_m[s]), float(self.final_lift_m[s]),
                                bool(self.final_grasped[s]), float(self.final_goal_dist_m[s]))


def classify_failure(success: bool, termination: str, ever_touched: bool, ever_grasped: bool, max_lift_m: float,
                     final_lift_m: float, final_grasped: bool, final_goal_dist_m: float) -> str:
    """Failure mode of one attempt (module table); lifts in m above the cube's resting height.

    Raises
    ------
    ValueError
        A lift or distance that is NaN while the attempt is not a success (nothing was observed).
    """
    if success:
        return "success"
    if termination == "unstable":
        return "unstable"
    if not np.isfinite(max_lift_m) or np.isnan(final_lift_m) or np.isnan(final_goal_dist_m):
        raise ValueError(f"classify_failure: no observation recorded (max_lift_m={max_lift_m}, "
                         f"final_lift_m={final_lift_m}, final_goal_dist_m={final_goal_dist_m})")
    if not ever_touched:
        return "never_reached_cube"
    if not ever_grasped:
        return "missed_grasp"
    if max_lift_m < LIFT_M:
        return "slipped"
    if final_lift_m < LIFT_M and not final_grasped:
        return "dropped"
    return "timeout_near_goal" if final_goal_dist_m < NEAR_GOAL_M else "timeout_carrying"
