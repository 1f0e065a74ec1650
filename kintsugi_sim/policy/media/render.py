"""Rendering a clip's rollout again: one renderer per clip kind, each checking the rerun against its row.

* ``policy_eval`` — :func:`~kintsugi_sim.policy.evaluate.evaluate_policy` on the one start with the
  evaluation's seed, in a one-slot env that renders every step
  (:class:`~kintsugi_sim.policy.video.RecordingEnv`);
* ``source_checkpoints`` — the source episode's shipped checkpoints, each restored (verified) and rendered;
* ``continuation`` — the branch trial replayed (:func:`~kintsugi_sim.campaign.replay_trial`).

Needs MuJoCo and torch (imported where used).
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kintsugi_sim.campaign import replay_trial
from kintsugi_sim.disturbances import DisturbanceSchedule
from kintsugi_sim.experts.scripted import ScriptedExpert
from kintsugi_sim.policy.checkpoint import checkpoint_image_size
from kintsugi_sim.policy.eval_settings import EvalSettings
from kintsugi_sim.policy.evaluate import StartSet, evaluate_policy, snapshot_starts
from kintsugi_sim.policy.load import load_any_policy
from kintsugi_sim.policy.media.checks import MediaMismatchError, check_row, one_row
from kintsugi_sim.policy.media.spec import ClipSpec, Rendered
from kintsugi_sim.policy.video import RecordingEnv, compose_frame
from kintsugi_sim.task.conditions import condition_by_id
from kintsugi_sim.task.snapshot import Snapshot
from kintsugi_stats.curves import curve_table
from kintsugi_stats.protocol import HORIZON, TAU, WARMUP_STEPS
from kintsugi_stats.tables import read_table

__all__ = ["render_clip"]


def _snapshot_bytes(data: Path, table: str, state_id: str) -> bytes:
    frame = pd.read_parquet(data / table)
    column = "bytes" if "bytes" in frame.columns else "snapshot_bytes"
    return bytes(one_row(frame, f"{table}", state_id=state_id)[column])


def _policy(data: Path, folder: str):
    import torch

    torch.set_num_threads(1)
    return load_any_policy(data / folder), checkpoint_image_size(data / folder)


def _outcome_text(success: bool, code: str) -> str:
    return "success" if success else code


def _render_policy_eval(spec: ClipSpec, data: Path) -> Rendered:
    shipped = one_row(read_table(data / spec.table, "eval_outcomes"), spec.table, start_id=spec.start_id,
                      attempt_index=0)
    policy, size = _policy(data, spec.policy)
    if spec.states is None:
        if not spec.start_id.startswith("nominal-"):
            raise ValueError(f"clip {spec.clip_id}: start {spec.start_id!r} is not a nominal start and no states "
                             "table is named")
        starts = StartSet("nominal", (spec.start_id,), reset_seeds=(int(spec.start_id.removeprefix("nominal-")),))
    else:
        starts = snapshot_starts(pd.DataFrame({"state_id": [spec.start_id],
                                               "bytes": [_snapshot_bytes(data, spec.states, spec.start_id)]}))
    condition_id = str(shipped["condition_id"])
    condition = None if condition_id == "nominal" else condition_by_id(condition_id)
    disturbances = None
    if shipped["track"] == "disturbed":
        disturbances = DisturbanceSchedule(seed=int(spec.disturbance_seed or 0))
    settings = EvalSettings(image_size=size, num_envs=1, eval_seed=spec.eval_seed, condition=condition,
                            disturbances=disturbances)
    env = RecordingEnv(settings.make_env(starts), 1)
    try:
        result = evaluate_policy(policy, starts, settings, env=env)
    finally:
        env.close()
    row = result.outcomes.iloc[0].to_dict()
    columns = ("start_id", "eval_seed", "condition_id", "success", "steps", "termination", "warmup_success")
    checked = check_row(spec, row, shipped, columns + (("failure_mode",) if spec.compare_failure_mode else ()))
    track = env.tracks[0]
    scene, wrist, clock = np.stack(track.scene), np.stack(track.wrist), np.asarray(track.clock, dtype=np.int64)
    text = "success" if row["success"] else str(shipped["failure_mode"])  # the row's label
    frames = [compose_frame(s, w, clock=int(t), outcome=text, success=bool(row["success"]))
              for s, w, t in zip(scene, wrist, clock)]
    outcome = {"success": bool(row["success"]), "termination": str(row["termination"]),
               "failure_mode": str(shipped["failure_mode"]), "steps": int(row["steps"])}
    record = {"protocol": str(shipped["protocol"]), "track": str(shipped["track"]),
              "variant": str(shipped["variant"]), "matching": str(shipped["matching"]),
              "training_seed": int(shipped["training_seed"]), "condition_id": condition_id,
              "attempt_index": 0, "attempt_seed": int(row["eval_seed"]), "image_size": size,
              "failure_mode_rerun": str(row["failure_mode"]),
              # positions are not compared: an evaluation run before a physics or inference change gives the
              # same outcome but not every float today; both distances are recorded
              "final_goal_dist_m": {"rerun": round(float(row["final_goal_dist"]), 6),
                                    "shipped": round(float(shipped["final_goal_dist"]), 6)}}
    return Rendered(spec, frames, scene, wrist, clock, outcome, checked, record)


def _curve(data: Path, branch: str, episode_id: str) -> pd.DataFrame:
    curve = curve_table(read_table(data / branch, "branch_outcomes"))
    return curve[curve["source_episode_id"] == episode_id].sort_values("checkpoint_index").reset_index(drop=True)


def _render_source_checkpoints(spec: ClipSpec, data: Path) -> Rendered:
    from kintsugi_sim.task.env import make_env

    episode = one_row(read_table(data / spec.table, "episodes"), spec.table, episode_id=spec.start_id)
    snapshots = read_table(data / spec.states, "snapshots")
    snapshots = snapshots[snapshots["episode_id"] == spec.start_id].sort_values("checkpoint_step")
    if snapshots.empty:
        raise ValueError(f"clip {spec.clip_id}: {spec.states} has no checkpoints of {spec.start_id}")
    curve = _curve(data, spec.branch, spec.start_id) if spec.branch else pd.DataFrame()
    p_of = dict(zip(curve.get("state_id", []), curve.get("p_hat", [])))
    condition_id = str(episode["condition_id"])
    env = make_env(1, seed=0, condition=None if condition_id == "nominal" else condition_by_id(condition_id),
                   render_size=spec.image_size)
    scene, wrist, clock, frames = [], [], [], []
    try:
        for blob in snapshots["bytes"]:
            snapshot = Snapshot.from_bytes(bytes(blob))  # recomputes the content hash: the state is the shipped one
            env.restore(0, snapshot, verify=True)
            views = env.render([0])
            scene.append(views["scene"][0])
            wrist.append(views["wrist"][0])
            clock.append(int(env.episode_step[0]))
            if snapshot.state_id in p_of:
                p = float(p_of[snapshot.state_id])
                frames.append(compose_frame(scene[-1], wrist[-1], clock=clock[-1], outcome=f"p_rec {p:.2f}",
                                            success=p >= TAU))
            else:
                frames.append(compose_frame(scene[-1], wrist[-1], clock=clock[-1],
                                            outcome=str(episode["termination"]), success=False))
    finally:
        env.close()
    if clock != [int(s) for s in snapshots["checkpoint_step"]]:
        raise MediaMismatchError(f"clip {spec.clip_id}: restored clocks {clock[:4]}… differ from the checkpoint "
                                 "steps")
    checked = [f"state_id of {len(clock)} restored checkpoints (verified restore)"]
    outcome = {"success": bool(episode["success"]), "termination": str(episode["termination"]),
               "failure_mode": str(episode["termination"]), "steps": int(episode["length_steps"])}
    record = {"protocol": "B", "track": "disturbed", "policy_id": str(episode["policy_id"]),
              "reset_seed": int(episode["seed"]), "image_size": spec.image_size, "checkpoints": len(clock),
              "checkpoint_every": int(np.diff(clock).min()) if len(clock) > 1 else None}
    rendered = Rendered(spec, frames, np.stack(scene), np.stack(wrist), np.asarray(clock, dtype=np.int64), outcome,
                        checked, record)
    rendered.record["curve"] = curve
    return rendered


def _expert_factory(expert_id: str) -> Callable[[int], Any]:
    match = re.fullmatch(r"scripted-v1\(noise=([0-9.eE+-]+),drop=0,offset=0(?:,rho=([0-9.eE+-]+))?\)", expert_id)
    if match is None:
        raise ValueError(f"expert_id {expert_id!r}: only the scripted branch expert (no drop, no offset) is rendered")
    factory = functools.partial(ScriptedExpert, noise_std=float(match.group(1)),
                                noise_correlation=float(match.group(2) or 0.0))
    if factory(1).expert_id != expert_id:
        raise MediaMismatchError(f"expert {factory(1).expert_id} rebuilt from {expert_id!r} is another expert")
    return factory


def _render_continuation(spec: ClipSpec, data: Path) -> Rendered:
    from kintsugi_sim.task.env import make_env

    shipped = one_row(read_table(data / spec.table, "branch_outcomes"), spec.table, state_id=spec.start_id,
                      trial_index=spec.trial_index)
    campaigns = pd.read_parquet(data / spec.campaigns)
    clock_mode = str(campaigns.loc[campaigns["campaign_id"] == shipped["campaign_id"], "clock"].iloc[0])
    size = spec.image_size
    envs: list = []

    def env_factory(num_envs: int, condition_id):
        condition = None if condition_id in (None, "", "nominal") else condition_by_id(str(condition_id))
        envs.append(RecordingEnv(make_env(num_envs, seed=0, condition=condition, render_size=size), 1))
        return envs[-1]

    try:
        trial = replay_trial(_snapshot_bytes(data, spec.states, spec.start_id), int(shipped["branch_seed"]),
                             _expert_factory(str(shipped["expert_id"])), horizon=HORIZON, warmup_steps=WARMUP_STEPS,
                             condition_id=str(shipped["condition_id"]), env_factory=env_factory, clock=clock_mode)
    finally:
        for env in envs:
            env.close()
    new = {"success": bool(trial.success), "termination": str(trial.termination),
           "policy_steps": int(trial.policy_steps), "warmup_success": bool(trial.warmup_success)}
    checked = check_row(spec, new, shipped, ("success", "termination", "policy_steps", "warmup_success"))
    track = envs[0].tracks[0]
    scene, wrist, clock = np.stack(track.scene), np.stack(track.wrist), np.asarray(track.clock, dtype=np.int64)
    text = _outcome_text(new["success"], new["termination"])
    frames = [compose_frame(s, w, clock=int(t), outcome=text, success=new["success"])
              for s, w, t in zip(scene, wrist, clock)]
    outcome = {"success": new["success"], "termination": new["termination"], "failure_mode": text,
               "steps": new["policy_steps"]}
    record = {"expert_id": str(shipped["expert_id"]), "branch_seed": int(shipped["branch_seed"]),
              "trial_index": int(spec.trial_index), "checkpoint_step": int(shipped["checkpoint_step"]),
              "source_episode_id": str(shipped["source_episode_id"]), "clock": clock_mode,
              "condition_id": str(shipped["condition_id"]), "image_size": size}
    return Rendered(spec, frames, scene, wrist, clock, outcome, checked, record)


_RENDERERS = {"policy_eval": _render_policy_eval, "source_checkpoints": _render_source_checkpoints,
              "continuation": _render_continuation}


def render_clip(spec: ClipSpec, data_dir: str | Path) -> Rendered:
    """Rerun ``spec``'s rollout with rendering and check it against its shipped row (needs MuJoCo, torch)."""
    return _RENDERERS[spec.kind](spec, Path(data_dir))
