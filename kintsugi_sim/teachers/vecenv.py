"""The rsl-rl ``VecEnv`` the teachers train on: the generic front with a success bonus and a binary gripper.

:class:`kintsugi_sim.wrappers.RslRlVecEnv` configured for teacher training:

* **Success bonus.**  The core env *terminates* on success (the paper's instantaneous success), whereas
  Isaac Lab's lift task keeps running and pays goal-tracking reward while the cube is held at the goal.
  With termination, Isaac Lab's per-step reward alone makes success a loss: hovering just outside the
  5 cm goal ball keeps earning lifting and tracking reward, reaching it stops the stream.  A terminal bonus
  equal to the discounted value of the best per-step reward forever (:func:`default_success_bonus`) makes
  success at least as valuable as hovering.
* **Binary gripper.**  The gripper channel of the sampled action is set to ±1 before stepping
  (:func:`kintsugi_sim.experts.ppo.binarize_gripper`), the convention :class:`~kintsugi_sim.experts.ppo.PPOExpert`
  acts with.
* **Episode statistics** of finished episodes (return, length, success) are accumulated for progress
  logging (``pop_episode_stats()``).

Reset seeds come from the env seed and a reset counter (:meth:`LiftEnv.default_reset_seeds`), so a
training run is a pure function of its seed.
"""

from __future__ import annotations

from kintsugi_sim.task.rewards import RewardWeights
from kintsugi_sim.task.scene import CONTROL_PERIOD_S


def default_success_bonus(gamma: float, weights: RewardWeights = RewardWeights()) -> float:
    """Discounted value of the largest per-step lift reward received forever: ``r_max / (1 − γ)``.

    ``r_max = (reaching + lifting + goal_tracking + goal_tracking_fine) * dt`` (every kernel at 1);
    for Isaac Lab's weights and γ = 0.98 this is ``(1 + 15 + 16 + 5) * 0.02 / 0.02 = 37``.
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must lie in [0, 1), got {gamma}")
    r_max = (weights.reaching + weights.lifting + weights.goal_tracking + weights.goal_tracking_fine) * CONTROL_PERIOD_S
    return float(r_max / (1.0 - gamma))


def make_teacher_vec_env(num_envs: int, seed: int, success_bonus: float, condition=None):
    """The teachers' training env: :class:`~kintsugi_sim.wrappers.RslRlVecEnv` with ``success_bonus`` and a
    binary gripper (importing this module does not import torch; building the env does)."""
    from kintsugi_sim.wrappers import RslRlVecEnv

    return RslRlVecEnv(num_envs, seed, condition, success_bonus=success_bonus, binary_gripper=True)
