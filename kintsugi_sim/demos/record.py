"""Record expert demonstrations from nominal resets with synchronized scene + wrist views.

An expert (the PPO teacher by default, the scripted expert by flag) runs in batches of ``num_envs`` slots
from nominal resets.  At every control step each running slot is rendered (scene + wrist, one
:meth:`~kintsugi_sim.task.env.LiftEnv.render` call), its 8-D VLA state is read, and the expert acts.

*Clean labels*: the executed action carries the expert's continuation noise (state diversity, as DART),
while the recorded label is the same expert's noise-free action on the same observation
(``label_policy``), so the policy imitates the expert, not its noise.

*Hold frames*: the task ends at the first success, but the expert may keep acting for ``hold_steps`` more
steps (it settles inside the success ball); the demonstration is cut at the last success among them.  They
add frames inside the goal's 5 cm ball, which the first success alone barely reaches; measured on V0 s42
(docs/visuomotor_policy.md) they made no difference (53/64 without, 49/64 with 20 hold frames) — drawing
the goal as the success ball was what mattered.

Only successful episodes become demonstrations; every attempted episode is a row of the episodes table.
Seeds: slot ``s`` of batch ``b`` resets from ``reset_seeds(seed, b, num_envs)[s]`` and its expert noise is
seeded by ``perturbation_seed(seed, reset_seed)``, so the same arguments give the same dataset.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.demos.export import DemoDatasetWriter, DemoEpisode
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_sim.seeds import perturbation_seed, reset_seeds
from kintsugi_stats.validation import check_int_at_least

__all__ = ["DemoRecording", "record_demos", "demo_episode_id"]


@dataclass
class DemoRecording:
    """Result of :func:`record_demos`.

    Attributes
    ----------
    episodes : pandas.DataFrame
        Episodes table (docs/method.md §3) of every attempted episode, plus ``policy_seed`` and
        ``dataset_episode_index`` (−1 when not kept).
    manifest : pandas.DataFrame
        ``demo_manifest`` table, one row per kept demonstration, plus ``dataset_episode_index`` and
        ``hold_frames`` (frames after the first success).
    dataset_root : pathlib.Path
        The finished LeRobot dataset folder.
    """

    episodes: pd.DataFrame
    manifest: pd.DataFrame
    dataset_root: Path
    stats: dict = field(default_factory=dict)


def demo_episode_id(seed: int, reset_id: int, slot: int) -> str:
    """Stable episode ID of a demonstration attempt."""
    return f"demo{seed}-nominal-r{reset_id:03d}-s{slot:02d}"


def record_demos(
    expert_factory: Callable[[int], Any],
    label_factory: Callable[[int], Any],
    num_demos: int,
    out_root: str | Path,
    settings: DemoRecordingSettings | None = None,
    *,
    max_batches: int | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> DemoRecording:
    """Run the expert until ``num_demos`` successful episodes are recorded; write the LeRobot dataset.

    Parameters
    ----------
    expert_factory, label_factory : callable
        ``num_envs -> expert`` with ``act(obs (N, 45)) -> (N, 7)`` and ``reset(slots, seeds)``; the first is
        executed, the second (noise-free) gives the recorded action labels.
    num_demos : int
        Demonstrations to keep (the first ones in (batch, slot) order).
    out_root : path
        Dataset folder to create.
    settings : DemoRecordingSettings, optional
        Slots per batch, recording seed, view size, hold steps and the manifest's variant (default: its
        defaults, those of ``kintsugi demos record``).
    max_batches : int, optional
        Give up after this many batches (default: enough for a 50 % success rate, + 2).
    overwrite : bool
        Replace an existing dataset folder (refused otherwise).
    progress : bool
        Show a tqdm bar of the kept demonstrations.
    """
    from kintsugi_sim.task.env import make_env

    check_int_at_least(num_demos, "num_demos", 1)
    settings = settings or DemoRecordingSettings()
    num_envs, seed, hold_steps, variant = settings.num_envs, settings.seed, settings.hold_steps, settings.variant
    max_batches = max_batches or (2 * num_demos // num_envs + 2)
    env = make_env(num_envs, seed=seed, render_size=settings.image_size)
    expert, labeller = expert_factory(num_envs), label_factory(num_envs)
    writer = DemoDatasetWriter(out_root, settings.image_size, overwrite=overwrite)
    policy_id = str(getattr(expert, "expert_id", type(expert).__name__))
    episodes, manifest = [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_demos, desc="demos", unit="demo")
    try:
        for reset_id in range(max_batches):
            if len(manifest) >= num_demos:
                break
            batch = _record_batch(env, expert, labeller, seed, reset_id, hold_steps)
            for ep, row in batch:
                row.update(policy_id=policy_id, dataset_episode_index=-1)
                if row["success"] and len(manifest) < num_demos:
                    index = writer.add_episode(ep)
                    row["dataset_episode_index"] = index
                    manifest.append(dict(
                        demo_id=f"{variant}-{index:04d}", variant=variant, source_episode_id=row["episode_id"],
                        start_state_id=f"nominal-reset-{row['seed']}", start_step=0, depth=None,
                        source_tag="nominal", difficulty_bin=None, n_frames=len(ep), sim_steps=len(ep),
                        seed=int(row["seed"]), split="train", dataset_episode_index=index,
                        hold_frames=int(row["hold_frames"])))
                    if bar is not None:
                        bar.update(1)
                episodes.append(row)
        if len(manifest) < num_demos:
            raise RuntimeError(f"only {len(manifest)} of {num_demos} demonstrations succeeded in {max_batches} "
                               f"batches of {num_envs}")
        root = writer.finalize()
    finally:
        if bar is not None:
            bar.close()
        env.close()
    episodes = pd.DataFrame(episodes)
    episodes["t_dev"] = np.nan
    cols = ["episode_id", "policy_id", "reset_id", "slot", "seed", "condition_id", "success", "length_steps",
            "termination", "t_dev", "policy_seed", "dataset_episode_index"]
    manifest = pd.DataFrame(manifest)
    manifest["depth"] = manifest["depth"].astype(float)
    manifest["difficulty_bin"] = manifest["difficulty_bin"].astype(object)
    return DemoRecording(episodes=episodes[cols], manifest=manifest, dataset_root=root,
                         stats={"attempted": len(episodes), "kept": len(manifest)})


def _record_batch(env, expert, labeller, seed: int, reset_id: int,
                  hold_steps: int = 0) -> list[tuple[DemoEpisode, dict]]:
    n = env.num_envs
    seeds = reset_seeds(seed, reset_id, n)
    policy_seeds = np.array([perturbation_seed(seed, int(s)) for s in seeds], dtype=np.int64)
    obs = env.reset(seeds=seeds)
    slots = np.arange(n)
    expert.reset(slots, policy_seeds)
    labeller.reset(slots, policy_seeds)
    frames: dict[str, list[list]] = {k: [[] for _ in range(n)] for k in ("scene", "wrist", "state", "action",
                                                                       "success")}
    running = np.ones(n, dtype=bool)
    termination = np.full(n, "none", dtype=object)
    length = np.zeros(n, dtype=np.int64)
    hold_left = np.full(n, -1, dtype=np.int64)  # -1: not yet successful; else hold steps still to record
    while running.any():
        live = np.flatnonzero(running)
        images = env.render(live)
        state = env.vla_state()
        executed = np.asarray(expert.act(obs), dtype=np.float64)
        label = np.clip(np.asarray(labeller.act(obs), dtype=np.float64), -1.0, 1.0)
        result = env.step(executed, slots=live)
        obs = result.obs
        for k, s in enumerate(live):
            frames["scene"][s].append(images["scene"][k])
            frames["wrist"][s].append(images["wrist"][k])
            frames["state"][s].append(state[s])
            frames["action"][s].append(label[s])
            frames["success"][s].append(bool(result.success[s]))
        holding = live[hold_left[live] >= 0]
        hold_left[holding] -= 1
        ended = live[(result.terminated | result.truncated)[live]]
        first = ended[hold_left[ended] < 0]  # the episode's own end: its row records this one
        termination[first] = result.termination[first]
        length[first] = env.episode_step[first]
        solved = first[result.termination[first] == "success"]
        hold_left[solved] = hold_steps
        # Keep holding while steps are left and the slot only ended by succeeding again.
        again = ended[(hold_left[ended] > 0) & (result.termination[ended] == "success")]
        stop = np.setdiff1d(ended, again)
        stop = np.union1d(stop, holding[hold_left[holding] == 0])
        running[stop] = False
        if again.size:
            env.continue_after_success(again)
        # A holding slot still running (it left the success ball) needs no call: it was never finished.
    out = []
    for s in range(n):
        success = np.asarray(frames["success"][s], dtype=bool)
        # Hold frames end at the last success, so every demonstration still ends in a success state.
        keep = int(np.flatnonzero(success)[-1]) + 1 if success.any() else len(success)
        ep = DemoEpisode(scene=np.stack(frames["scene"][s][:keep]), wrist=np.stack(frames["wrist"][s][:keep]),
                         state=np.asarray(frames["state"][s][:keep], dtype=np.float32),
                         action=np.asarray(frames["action"][s][:keep], dtype=np.float32),
                         success=success[:keep])
        hold_frames = keep - 1 - int(np.argmax(success)) if success.any() else 0
        row = dict(episode_id=demo_episode_id(seed, reset_id, s), reset_id=int(reset_id), slot=int(s),
                   seed=int(seeds[s]), condition_id=env.condition.condition_id,
                   success=bool(termination[s] == "success"), length_steps=int(length[s]),
                   termination=str(termination[s]), policy_seed=int(policy_seeds[s]), hold_frames=hold_frames)
        out.append((ep, row))
    return out
