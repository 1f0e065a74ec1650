"""A tiny deterministic stand-in for LiftEnv / ScriptedExpert that obeys the kintsugi_sim API contract.

It lets the engine tests (ladder, seeds, store, resume, executors) run in milliseconds and independently
of MuJoCo.  The dynamics are a 1-D noisy walk: progress ``x`` starts from the snapshot, the expert pushes
it up with per-slot seeded noise; ``x >= 1`` is success, ``x <= -1`` is ``cube_dropped``, step 250 is
``timeout``.  Its semantic quirks mirror the contract: stepping a finished slot raises, and warm-up
advances the slot but compensates the episode clock.  The tests at the bottom check the fake itself.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass

import numpy as np
import pytest

MAX_STEPS = 250


@dataclass(frozen=True)
class FakeSnapshot:
    x: float
    drift: float
    episode_step: int
    slot: int = 0
    condition_id: str = "nominal"
    reset_seed: int = 0

    @property
    def state_id(self) -> str:
        return hashlib.sha256(self.to_bytes()).hexdigest()[:32]

    def to_bytes(self) -> bytes:
        return json.dumps([float(self.x).hex(), float(self.drift).hex(), self.episode_step, self.slot,
                           self.condition_id, self.reset_seed]).encode()

    @classmethod
    def from_bytes(cls, payload: bytes) -> FakeSnapshot:
        x, drift, step, slot, cond, seed = json.loads(payload)
        return cls(float.fromhex(x), float.fromhex(drift), int(step), int(slot), cond, int(seed))


@dataclass
class FakeStep:
    obs: np.ndarray
    reward: np.ndarray
    success: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    termination: np.ndarray
    info: dict


class FakeLiftEnv:
    max_episode_steps = MAX_STEPS

    def __init__(self, num_envs: int, seed: int = 0):
        self.num_envs = num_envs
        self.x = np.zeros(num_envs)
        self.drift = np.zeros(num_envs)
        self.episode_step = np.zeros(num_envs, dtype=np.int64)
        self.finished = np.zeros(num_envs, dtype=bool)
        self._rng = np.random.default_rng(seed)
        self.restores = 0

    def reset(self, seeds=None, slots=None):
        slots = range(self.num_envs) if slots is None else slots
        for s in slots:
            self.x[s], self.drift[s] = 0.0, 0.0
            self.episode_step[s] = 0
            self.finished[s] = False
        return self.privileged_obs()

    def privileged_obs(self):
        return np.stack([self.x, self.drift, self.episode_step.astype(float)], axis=1)

    def snapshot(self, slot):
        return FakeSnapshot(float(self.x[slot]), float(self.drift[slot]), int(self.episode_step[slot]), slot)

    def restore(self, slot, snapshot, verify=True):
        self.x[slot], self.drift[slot] = snapshot.x, snapshot.drift
        self.episode_step[slot] = snapshot.episode_step
        self.finished[slot] = False
        self.restores += 1

    def rewind_clock(self, slot, steps_left):
        self.episode_step[slot] = MAX_STEPS - int(steps_left)

    def _advance(self, slot, action):
        self.x[slot] += 0.02 * action + self.drift[slot]

    def warm_up(self, slots, n_steps=5):
        solved = []
        for s in slots:
            hit = False
            for _ in range(n_steps):
                self._advance(s, 0.0)
                hit |= self.x[s] >= 1.0
            solved.append(hit)
            if hit:
                self.finished[s] = True
        return np.array(solved)

    def step(self, actions):
        actions = np.asarray(actions)
        if os.environ.get("FAKE_ENV_STEP_SLEEP_S"):  # lets a test kill a campaign mid-run
            time.sleep(float(os.environ["FAKE_ENV_STEP_SLEEP_S"]))
        if self.finished.any():
            raise RuntimeError(f"stepping finished slot(s) {np.flatnonzero(self.finished).tolist()}")
        term = np.full(self.num_envs, "none", dtype=object)
        for s in range(self.num_envs):
            self._advance(s, actions[s, 0])
            self.episode_step[s] += 1
            if self.x[s] >= 1.0:
                term[s] = "success"
            elif self.x[s] <= -1.0:
                term[s] = "cube_dropped"
            elif self.episode_step[s] >= MAX_STEPS:
                term[s] = "timeout"
        success = term == "success"
        terminated = (term == "success") | (term == "cube_dropped")
        truncated = term == "timeout"
        self.finished |= terminated | truncated
        return FakeStep(self.privileged_obs(), success.astype(float), success, terminated, truncated, term, {})


class FakeExpert:
    """Pushes progress up with N(0, 1.5) noise from a per-slot generator seeded by the branch seed."""

    expert_id = "fake-expert"

    def __init__(self, num_envs: int, noise_std: float = 1.5):
        self.noise_std = noise_std
        self._rngs = [np.random.default_rng(0) for _ in range(num_envs)]

    def reset(self, slots, seeds):
        for s, seed in zip(slots, seeds):
            self._rngs[int(s)] = np.random.default_rng(int(seed))

    def act(self, obs):
        actions = np.zeros((obs.shape[0], 7))
        for s in range(obs.shape[0]):
            actions[s, 0] = 0.3 + self.noise_std * self._rngs[s].standard_normal()
        return actions


def fake_env_factory(num_envs, condition_id):
    return FakeLiftEnv(num_envs)


def fake_expert_factory(num_envs):
    return FakeExpert(num_envs)


def fake_states(n_episodes: int = 4, n_checkpoints: int = 6, k: int = 30, batch_size: int = 2):
    """A states table over synthetic failed episodes: progress falls off along each episode.

    The defaults give states that resolve at 5, at 15 and at 30 trials under every ladder rule.
    """
    import pandas as pd

    rows = []
    for e in range(n_episodes):
        for i in range(n_checkpoints):
            step = i * k
            snap = FakeSnapshot(x=0.6 - 0.1 * i + 0.1 * (e % 3), drift=-0.001 * i, episode_step=step,
                                slot=e % batch_size, reset_seed=1000 + e)
            rows.append(dict(state_id=snap.state_id, source_episode_id=f"ep{e}", source_policy="fake-degraded",
                             reset_id=e // batch_size, slot=e % batch_size, checkpoint_index=i,
                             checkpoint_step=step, condition_id="nominal", snapshot_bytes=snap.to_bytes(),
                             eligible=True))
    return pd.DataFrame(rows)


# -- tests of the fake itself ------------------------------------------------------------------------


def test_fake_snapshot_roundtrip_and_hash():
    snap = FakeSnapshot(0.1, -0.002, 40, 1)
    again = FakeSnapshot.from_bytes(snap.to_bytes())
    assert again == snap and again.state_id == snap.state_id
    assert FakeSnapshot(0.1000001, -0.002, 40, 1).state_id != snap.state_id


def test_fake_env_refuses_to_step_finished_slot():
    env = FakeLiftEnv(2)
    env.restore(0, FakeSnapshot(0.999, 0.0, 10))
    result = env.step(np.full((2, 7), 1.0))
    assert result.termination[0] == "success" and result.termination[1] == "none"
    with pytest.raises(RuntimeError, match="finished slot"):
        env.step(np.zeros((2, 7)))


class StopAfter:
    """Executor wrapper that raises after ``units`` results (a campaign stopped midway)."""

    def __init__(self, inner, units):
        self.inner, self.units, self.num_workers = inner, units, inner.num_workers

    def imap_unordered(self, factory, units):
        for done, item in enumerate(self.inner.imap_unordered(factory, units), start=1):
            yield item
            if done >= self.units:
                raise KeyboardInterrupt("stopped by the test")
