"""The rsl-rl ``VecEnv`` the teachers train on: the batched lift env with autoreset and a success bonus.

Differences from :class:`kintsugi_sim.wrappers.RslRlVecEnv` (the generic front, left unchanged):

* **Success bonus.**  The core env *terminates* on success (the paper's instantaneous success), whereas
  Isaac Lab's lift task keeps running and pays goal-tracking reward while the cube is held at the goal.
  With termination, Isaac Lab's per-step reward alone makes success a loss: hovering just outside the
  5 cm goal ball keeps earning lifting and tracking reward, reaching it stops the stream.  A terminal bonus
  equal to the discounted value of the best per-step reward forever (:func:`default_success_bonus`) makes
  success at least as valuable as hovering.
* **Binary gripper.**  The gripper channel of the sampled action is set to ±1 before stepping
  (:func:`kintsugi_sim.experts.ppo.binarize_gripper`), the convention :class:`~kintsugi_sim.experts.ppo.PPOExpert`
  acts with.
* **Episode statistics** of finished episodes (return, length, success, termination) are accumulated for
  progress logging (:meth:`TeacherVecEnv.pop_episode_stats`).

Reset seeds come from the env seed and a reset counter (:meth:`LiftEnv.default_reset_seeds`), so a
training run is a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


@dataclass(frozen=True)
class EpisodeStats:
    """Summary of the episodes that finished since the last :meth:`TeacherVecEnv.pop_episode_stats`.

    Attributes
    ----------
    episodes : int
    mean_return : float
        Mean undiscounted episode return including the success bonus (NaN if no episode finished).
    mean_length : float
        Mean episode length (control steps).
    success_rate : float
        Fraction of finished episodes that ended in success.
    """

    episodes: int
    mean_return: float
    mean_length: float
    success_rate: float


def make_teacher_vec_env(num_envs: int, seed: int, success_bonus: float, condition=None):
    """Build a :class:`TeacherVecEnv` (defined on first call, so importing this module does not import torch)."""
    return _teacher_vec_env_class()(num_envs, seed, success_bonus, condition)


def _teacher_vec_env_class():
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    import torch
    from rsl_rl.env import VecEnv
    from tensordict import TensorDict

    from kintsugi_sim.experts.ppo import binarize_gripper
    from kintsugi_sim.task.env import ACTION_DIM, make_env

    class TeacherVecEnv(VecEnv):
        """Batched lift env as an rsl-rl ``VecEnv`` (CPU, float32, autoreset); see the module docstring.

        Observation groups ``"policy"`` and ``"critic"``: the privileged vector, shape (N, 45).
        """

        def __init__(self, num_envs: int, seed: int, success_bonus: float, condition=None) -> None:
            if success_bonus < 0 or not np.isfinite(success_bonus):
                raise ValueError(f"success_bonus must be a finite number >= 0, got {success_bonus}")
            self.env = make_env(num_envs, seed, condition)
            self.num_envs = int(num_envs)
            self.num_actions = ACTION_DIM
            self.max_episode_length = self.env.max_episode_steps
            self.device = "cpu"
            self.success_bonus = float(success_bonus)
            self.cfg = {"seed": int(seed), "condition_id": self.env.condition.condition_id,
                        "success_bonus": self.success_bonus}
            self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
            self._returns = np.zeros(self.num_envs)
            self._finished: list[tuple[float, int, bool]] = []

        def _observations(self, obs: np.ndarray):
            tensor = torch.as_tensor(obs, dtype=torch.float32)
            return TensorDict({"policy": tensor, "critic": tensor.clone()}, batch_size=[self.num_envs])

        def get_observations(self):
            return self._observations(self.env.privileged_obs())

        def step(self, actions):
            acts = binarize_gripper(actions.detach().to(torch.float64).numpy().copy())
            result = self.env.step(acts)
            reward = result.reward + self.success_bonus * result.success
            self._returns += reward
            done = result.terminated | result.truncated
            finished = np.flatnonzero(done)
            for slot in finished:
                self._finished.append((float(self._returns[slot]), int(self.env.episode_step[slot]),
                                       bool(result.success[slot])))
            self._returns[finished] = 0.0
            obs = self.env.reset(slots=finished) if finished.size else result.obs
            self.episode_length_buf = torch.as_tensor(self.env.episode_step, dtype=torch.long)
            extras = {"time_outs": torch.as_tensor(result.truncated),
                      "log": {f"/reward/{k}": float(np.mean(v)) for k, v in result.info["reward_terms"].items()}}
            return (self._observations(obs), torch.as_tensor(reward, dtype=torch.float32),
                    torch.as_tensor(done, dtype=torch.long), extras)

        def pop_episode_stats(self) -> EpisodeStats:
            """Statistics of the episodes finished since the last call (then forgets them)."""
            done, self._finished = self._finished, []
            if not done:
                return EpisodeStats(0, float("nan"), float("nan"), float("nan"))
            returns, lengths, successes = (np.array(col, dtype=float) for col in zip(*done))
            return EpisodeStats(len(done), float(returns.mean()), float(lengths.mean()), float(successes.mean()))

    _CLASS = TeacherVecEnv
    return _CLASS


_CLASS = None
