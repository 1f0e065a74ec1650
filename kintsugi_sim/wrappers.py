"""Ecosystem fronts of :class:`~kintsugi_sim.task.env.LiftEnv`: a one-slot Gymnasium ``Env`` and an rsl-rl
``VecEnv`` for PPO teachers.

Both autoreset (the usual RL convention), unlike the core env, which leaves finished slots alone so that
only the first terminal event per slot counts.

``RslRlVecEnv`` is built on first access (module ``__getattr__``) so that importing this module for the
Gymnasium wrapper does not import torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np

from kintsugi_sim.experts.ppo import binarize_gripper
from kintsugi_sim.task.conditions import Condition
from kintsugi_sim.task.config import DEFAULT_TASK
from kintsugi_sim.task.env import make_env
from kintsugi_sim.task.observations import PRIVILEGED_DIM

__all__ = ["EpisodeStats", "LiftGymEnv", "RslRlVecEnv"]  # noqa: F822 - RslRlVecEnv comes from __getattr__ below


class LiftGymEnv(gym.Env):
    """One slot of the lift task as a Gymnasium environment.

    Observation: the 45-D privileged vector (float64, unbounded Box).  Action: Box([-1, 1]^7, float32).
    ``reset(seed=s)`` uses ``s`` as the slot's reset seed (same seed, same episode); without a seed the
    reset seed is drawn from ``self.np_random``.  ``render()`` returns the scene camera image
    (``render_mode="rgb_array"``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, condition: Condition | None = None, render_mode: str | None = None,
                 render_size: int = 224) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._env = make_env(1, seed=0, condition=condition, render_size=render_size)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(PRIVILEGED_DIM,), dtype=np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(DEFAULT_TASK.action_dim,), dtype=np.float32)

    @property
    def lift_env(self):
        """The underlying one-slot :class:`~kintsugi_sim.task.env.LiftEnv`."""
        return self._env

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        reset_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        obs = self._env.reset(seeds=[reset_seed])[0]
        return obs, {"reset_seed": reset_seed}

    def step(self, action):
        result = self._env.step(np.asarray(action, dtype=np.float64).reshape(1, DEFAULT_TASK.action_dim))
        info = {"success": bool(result.success[0]), "termination": str(result.termination[0]),
                "reward_terms": {k: float(v[0]) for k, v in result.info["reward_terms"].items()}}
        return result.obs[0], float(result.reward[0]), bool(result.terminated[0]), bool(result.truncated[0]), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._env.render([0])["scene"][0]

    def close(self) -> None:
        self._env.close()


@dataclass(frozen=True)
class EpisodeStats:
    """Summary of the episodes that finished since the last ``RslRlVecEnv.pop_episode_stats()``.

    Attributes
    ----------
    episodes : int
    mean_return : float
        Mean undiscounted episode return including any success bonus (NaN if no episode finished).
    mean_length : float
        Mean episode length (control steps).
    success_rate : float
        Fraction of finished episodes that ended in success.
    """

    episodes: int
    mean_return: float
    mean_length: float
    success_rate: float


@lru_cache(maxsize=1)
def _rsl_rl_vec_env_class():
    import torch
    from rsl_rl.env import VecEnv
    from tensordict import TensorDict

    class RslRlVecEnv(VecEnv):
        """The batched lift env as an rsl-rl-lib ``VecEnv`` (CPU tensors, float32, autoreset).

        Observation groups: ``"policy"`` and ``"critic"``, both the privileged vector (N, 45).  Rewards are
        the Isaac Lab lift terms (:mod:`kintsugi_sim.task.rewards`) plus ``success_bonus`` on the step that
        succeeds; ``extras["time_outs"]`` flags timeouts and ``extras["log"]`` holds each term's batch mean
        under ``"/reward/<term>"``.

        Parameters
        ----------
        num_envs, seed, condition
            As :func:`kintsugi_sim.task.env.make_env`.
        device : str
            Torch device of the returned tensors.
        success_bonus : float
            Terminal reward added on success (≥ 0).  The core env *terminates* on success, so without a
            bonus PPO learns that succeeding ends its stream of lift / tracking reward
            (see :func:`kintsugi_sim.teachers.vecenv.default_success_bonus`).
        binary_gripper : bool
            Set the sampled gripper channel to ±1 before stepping (the convention of
            :class:`~kintsugi_sim.experts.ppo.PPOExpert`).
        """

        def __init__(self, num_envs: int, seed: int, condition: Condition | None = None, device: str = "cpu",
                     success_bonus: float = 0.0, binary_gripper: bool = False):
            if success_bonus < 0 or not np.isfinite(success_bonus):
                raise ValueError(f"success_bonus must be a finite number >= 0, got {success_bonus}")
            self.env = make_env(num_envs, seed, condition)
            self.num_envs = int(num_envs)
            self.num_actions = DEFAULT_TASK.action_dim
            self.max_episode_length = self.env.max_episode_steps
            self.device = device
            self.success_bonus = float(success_bonus)
            self.binary_gripper = bool(binary_gripper)
            self.cfg = {"seed": int(seed), "condition_id": self.env.condition.condition_id,
                        "success_bonus": self.success_bonus}
            self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=device)
            self._returns = np.zeros(self.num_envs)
            self._finished: list[tuple[float, int, bool]] = []

        def _observations(self, obs: np.ndarray) -> TensorDict:
            tensor = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            return TensorDict({"policy": tensor, "critic": tensor.clone()}, batch_size=[self.num_envs],
                              device=self.device)

        def get_observations(self) -> TensorDict:
            return self._observations(self.env.privileged_obs())

        def step(self, actions):
            acts = actions.detach().to("cpu", torch.float64).numpy().copy()
            if self.binary_gripper:
                binarize_gripper(acts)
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
            self.episode_length_buf = torch.as_tensor(self.env.episode_step, dtype=torch.long, device=self.device)
            extras = {
                "time_outs": torch.as_tensor(result.truncated, device=self.device),
                "log": {f"/reward/{k}": float(np.mean(v)) for k, v in result.info["reward_terms"].items()},
            }
            extras["log"]["/episode/success_rate_of_finished"] = (
                float(np.mean(result.success[finished])) if finished.size else float("nan"))
            return (self._observations(obs), torch.as_tensor(reward, dtype=torch.float32, device=self.device),
                    torch.as_tensor(done, dtype=torch.long, device=self.device), extras)

        def pop_episode_stats(self) -> EpisodeStats:
            """Statistics of the episodes finished since the last call (then forgets them)."""
            done, self._finished = self._finished, []
            if not done:
                return EpisodeStats(0, float("nan"), float("nan"), float("nan"))
            returns, lengths, successes = (np.array(col, dtype=float) for col in zip(*done))
            return EpisodeStats(len(done), float(returns.mean()), float(lengths.mean()), float(successes.mean()))

    return RslRlVecEnv


def __getattr__(name: str):
    if name == "RslRlVecEnv":
        return _rsl_rl_vec_env_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
