"""Behaviour cloning + DAgger warm start of a teacher actor from the privileged scripted expert.

Round 0 is plain behaviour cloning: the (noisy) scripted expert drives and its noise-free action labels each
visited state.  In later rounds the student drives — with probability β per step the noisy expert's
action is executed instead (``ImitationConfig.expert_mix``) — and the noise-free expert labels the states
the student reaches (Ross et al., 2011, DAgger).  After each round the actor is trained on the aggregated
data set by weighted mean squared error on the 7 action channels (labels clipped to [-1, 1], the gripper
channel ±1 and weighted by ``gripper_weight``).  The actor's observation normalizer is set once from the
round-0 states.

All randomness derives from the training seed: reset seeds and noise seeds by
:class:`numpy.random.SeedSequence` spawn keys, minibatch order by a seeded :class:`torch.Generator`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_sim.experts.ppo import PPOExpert
from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.task.env import make_env
from kintsugi_sim.teachers.config import ImitationConfig

_STREAM_RESET, _STREAM_DRIVER, _STREAM_STUDENT, _STREAM_MIX, _STREAM_SHUFFLE = range(5)


@dataclass(frozen=True)
class ImitationResult:
    """Outcome of :func:`imitate`.

    Attributes
    ----------
    history : pandas.DataFrame
        One row per round: ``round, beta, episodes, driver_success_rate, samples_total, loss, wall_time_s``
        (loss = mean weighted squared error of the last epoch, action units²).
    samples : int
        Size of the final aggregated data set.
    """

    history: pd.DataFrame
    samples: int


def _seeds(seed: int, *key: int, count: int) -> np.ndarray:
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key)).generate_state(
        count, np.uint32).astype(np.int64)


def collect_round(actor, config: ImitationConfig, beta: float, seed: int, round_index: int,
                  condition=None) -> tuple[np.ndarray, np.ndarray, float, int]:
    """Run one DAgger round and return the visited states with expert labels.

    Parameters
    ----------
    actor : rsl_rl.models.MLPModel or None
        Student actor (None only allowed with ``beta == 1``).
    beta : float
        Probability that a step executes the noisy expert's action instead of the student's.

    Returns
    -------
    obs : ndarray, float32, shape (M, 45)
    labels : ndarray, float32, shape (M, 7)
        Noise-free scripted-expert actions for ``obs``.
    driver_success_rate : float
        Success fraction of the collected episodes (as driven, i.e. with the β mixture).
    episodes : int
    """
    if actor is None and beta < 1.0:
        raise ValueError(f"collect_round: a student actor is required when beta < 1 (got beta={beta})")
    n = config.num_envs
    env = make_env(n, seed=int(_seeds(seed, round_index, count=1)[0]), condition=condition)
    labeler = ScriptedExpert(n, noise_std=0.0)
    driver = ScriptedExpert(n, noise_std=config.expert_noise_std)
    student = PPOExpert(n, actor, noise_std=config.student_noise_std) if actor is not None else None
    mix_rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(round_index, _STREAM_MIX)))
    slots = np.arange(n)
    obs_rows, label_rows, successes, episodes = [], [], 0, 0
    batches = max(1, int(np.ceil(config.episodes_per_round / n)))
    for batch in range(batches):
        obs = env.reset(seeds=_seeds(seed, round_index, _STREAM_RESET, batch, count=n))
        driver.reset(slots, _seeds(seed, round_index, _STREAM_DRIVER, batch, count=n))
        if student is not None:
            student.reset(slots, _seeds(seed, round_index, _STREAM_STUDENT, batch, count=n))
        while (active := env.active_slots()).size:
            labels = labeler.act(obs)
            expert_action = driver.act(obs)
            if student is not None and beta < 1.0:
                use_expert = mix_rng.random(n) < beta
                action = np.where(use_expert[:, None], expert_action, student.act(obs))
            else:
                action = expert_action
            obs_rows.append(obs[active].astype(np.float32))
            label_rows.append(labels[active].astype(np.float32))
            obs = env.step(action, slots=active).obs
        successes += int(np.sum(env.termination == "success"))
        episodes += n
    return np.concatenate(obs_rows), np.concatenate(label_rows), successes / episodes, episodes


def set_normalizer(actor, obs: np.ndarray) -> None:
    """Set the actor's empirical normalizer (rsl-rl ``EmpiricalNormalization``) to the moments of ``obs`` (M, 45)."""
    import torch

    norm = actor.obs_normalizer
    if not hasattr(norm, "_mean"):
        return  # obs_normalization disabled
    x = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        norm._mean.copy_(x.mean(0, keepdim=True))
        norm._var.copy_(x.var(0, unbiased=False, keepdim=True))
        norm._std.copy_(norm._var.sqrt())
        norm.count.fill_(len(x))


def fit_actor(actor, obs: np.ndarray, labels: np.ndarray, epochs: int, batch_size: int, learning_rate: float,
              gripper_weight: float, generator, optimizer=None) -> tuple[float, object]:
    """Minimize the weighted MSE between ``actor(obs)`` (M, 45) and ``labels`` (M, 7).

    Returns
    -------
    loss : float
        Mean weighted squared error of the last epoch (action units²).
    optimizer : torch.optim.Adam
        Reused across rounds so Adam's moment estimates carry over.
    """
    import torch
    from tensordict import TensorDict

    if obs.shape[0] != labels.shape[0] or obs.shape[0] == 0:
        raise ValueError(f"fit_actor: obs has {obs.shape[0]} rows and labels {labels.shape[0]}; need equal, > 0")
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(np.clip(labels, -1.0, 1.0), dtype=torch.float32)
    weights = torch.ones(y.shape[1])
    weights[6] = float(gripper_weight)
    params = list(actor.mlp.parameters())
    optimizer = optimizer or torch.optim.Adam(params, lr=learning_rate)
    actor.train()
    loss_value = float("nan")
    for _ in range(int(epochs)):
        order = torch.randperm(len(x), generator=generator)
        total, count = 0.0, 0
        for start in range(0, len(x), batch_size):
            idx = order[start:start + batch_size]
            pred = actor(TensorDict({"policy": x[idx]}, batch_size=[len(idx)]))
            loss = (((pred - y[idx]) ** 2) * weights).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
            count += len(idx)
        loss_value = total / count
    actor.eval()
    return loss_value, optimizer


def imitate(actor, config: ImitationConfig, seed: int, log: Callable[[str], None] = print,
            condition=None) -> ImitationResult:
    """DAgger warm start of ``actor`` in place (see module docstring)."""
    import torch

    generator = torch.Generator().manual_seed(int(_seeds(seed, _STREAM_SHUFFLE, count=1)[0]))
    all_obs, all_labels, rows, optimizer = [], [], [], None
    for round_index in range(config.rounds):
        started = time.perf_counter()
        beta = config.expert_mix[min(round_index, len(config.expert_mix) - 1)]
        obs, labels, success_rate, episodes = collect_round(actor if beta < 1.0 else None, config, beta, seed,
                                                            round_index, condition)
        all_obs.append(obs)
        all_labels.append(labels)
        if round_index == 0:
            set_normalizer(actor, obs)
        data_obs, data_labels = np.concatenate(all_obs), np.concatenate(all_labels)
        loss, optimizer = fit_actor(actor, data_obs, data_labels, config.epochs_per_round, config.batch_size,
                                    config.learning_rate, config.gripper_weight, generator, optimizer)
        elapsed = time.perf_counter() - started
        rows.append({"round": round_index, "beta": beta, "episodes": episodes,
                     "driver_success_rate": success_rate, "samples_total": len(data_obs), "loss": loss,
                     "wall_time_s": elapsed})
        log(f"[imitation] round {round_index + 1}/{config.rounds} beta={beta:.2f} "
            f"driver success {success_rate:.3f} samples {len(data_obs)} loss {loss:.4f} ({elapsed:.1f} s)")
    return ImitationResult(pd.DataFrame(rows), int(sum(len(o) for o in all_obs)))
