"""The cube lift task as a lerobot environment (``lerobot-eval --env.type=kintsugi_lift``).

:class:`KintsugiLiftEnvConfig` is registered in lerobot's ``EnvConfig`` registry (the plugin package
``lerobot_policy_kintsugi_cnn`` imports this module, so lerobot's commands can parse ``--env.type``);
lerobot's ``make_env`` builds ``gymnasium.make("kintsugi/KintsugiLift-v0")`` slots in a vector env.
:class:`LiftPixelsEnv` is one slot of :class:`~kintsugi_sim.task.env.LiftEnv` with the observations a
lerobot policy sees — ``{"pixels": {"scene", "wrist"}, "agent_pos"}``, which lerobot's
``preprocess_observation`` turns into ``observation.images.scene`` / ``observation.images.wrist`` (float in
[0, 1], channels first) and ``observation.state`` — and ``info["is_success"]`` on the terminal step.

``reset(seed=s)`` uses ``s`` as the reset seed, so ``lerobot-eval --seed S`` evaluates the nominal starts
with reset seeds ``S, S + 1, ...`` — the same episodes as Kintsugi's evaluation of a start set with those
reset seeds.  What lerobot-eval cannot express (restoring frozen states, Protocol B's disturbance schedule,
Protocol G's conditions in one run) stays with ``kintsugi policy eval``, which writes an ``eval_info.json``
of the same shape (:mod:`kintsugi_sim.policy.eval_info`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig

from kintsugi_sim.demos.features import (
    ACTION_DIM,
    ACTION_KEY,
    FPS,
    SCENE_KEY,
    STATE_DIM,
    STATE_KEY,
    TASK_INSTRUCTION,
    WRIST_KEY,
)
from kintsugi_stats.protocol import EPISODE_STEPS

__all__ = ["ENV_TYPE", "GYM_ID", "KintsugiLiftEnvConfig", "LiftPixelsEnv"]

ENV_TYPE = "kintsugi_lift"
GYM_ID = "kintsugi/KintsugiLift-v0"


class LiftPixelsEnv(gym.Env):
    """One nominal slot of the lift task with both camera views and the 8-D state as observations.

    Parameters
    ----------
    image_size : int
        Side (pixels) both views are rendered at: the size the policy was trained on.
    render_mode : {"rgb_array", None}
        ``render()`` returns the scene and wrist views side by side, (image_size, 2 * image_size, 3) uint8.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(self, image_size: int = 96, render_mode: str | None = "rgb_array") -> None:
        from kintsugi_sim.task.env import make_env

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if int(image_size) < 16:
            raise ValueError(f"image_size must be >= 16 pixels, got {image_size}")
        self.render_mode = render_mode
        self.image_size = int(image_size)
        self.task = TASK_INSTRUCTION
        self.task_description = TASK_INSTRUCTION
        self._env = make_env(1, seed=0, render_size=self.image_size)
        view = gym.spaces.Box(0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8)
        self.observation_space = gym.spaces.Dict({
            "pixels": gym.spaces.Dict({"scene": view, "wrist": view}),
            "agent_pos": gym.spaces.Box(-np.inf, np.inf, shape=(STATE_DIM,), dtype=np.float32)})
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self._frame: dict[str, np.ndarray] | None = None

    def _observation(self) -> dict:
        images = self._env.render([0])
        self._frame = {"scene": images["scene"][0], "wrist": images["wrist"][0]}
        return {"pixels": dict(self._frame), "agent_pos": self._env.vla_state()[0].astype(np.float32)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        reset_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._env.reset(seeds=[reset_seed])
        return self._observation(), {"reset_seed": reset_seed, "is_success": False}

    def step(self, action):
        result = self._env.step(np.asarray(action, dtype=np.float64).reshape(1, ACTION_DIM))
        code = str(result.termination[0])
        info = {"is_success": code == "success", "termination": code}
        return (self._observation(), float(result.reward[0]), bool(result.terminated[0]),
                bool(result.truncated[0]), info)

    def render(self):
        if self.render_mode != "rgb_array" or self._frame is None:
            return None
        return np.concatenate([self._frame["scene"], self._frame["wrist"]], axis=1)

    def close(self) -> None:
        self._env.close()


if GYM_ID not in gym.registry:
    gym.register(id=GYM_ID, entry_point=f"{__name__}:LiftPixelsEnv", max_episode_steps=EPISODE_STEPS)


def _default_features(image_size: int) -> dict[str, PolicyFeature]:
    view = PolicyFeature(type=FeatureType.VISUAL, shape=(image_size, image_size, 3))
    return {ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            "pixels/scene": view, "pixels/wrist": view}


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class KintsugiLiftEnvConfig(EnvConfig):
    """lerobot ``EnvConfig`` of the nominal cube lift task (``--env.type=kintsugi_lift``).

    Attributes
    ----------
    image_size : int
        Render size of both views (pixels); must be the checkpoint's training size (96 for the shipped data).
    episode_length : int
        Step limit (the task's 250-step timeout).
    """

    task: str | None = "KintsugiLift-v0"
    fps: int = FPS
    image_size: int = 96
    episode_length: int = EPISODE_STEPS
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=lambda: {
        ACTION_KEY: ACTION_KEY, "agent_pos": STATE_KEY, "pixels/scene": SCENE_KEY, "pixels/wrist": WRIST_KEY})

    def __post_init__(self) -> None:
        if self.episode_length != EPISODE_STEPS:
            raise ValueError(f"episode_length is the task's timeout, {EPISODE_STEPS}; got {self.episode_length}")
        if not self.features:
            self.features = _default_features(int(self.image_size))

    @property
    def package_name(self) -> str:
        return __name__

    @property
    def gym_id(self) -> str:
        return GYM_ID

    @property
    def gym_kwargs(self) -> dict:
        return {"image_size": int(self.image_size), "render_mode": "rgb_array"}
