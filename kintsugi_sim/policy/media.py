"""Rollout media for the report pages: chosen rollouts rendered again and checked against the rows they show.

Every clip is one rollout the shipped tables already record, rendered again from what those tables name:

* ``policy_eval`` — one evaluation attempt of a shipped policy (Protocol B nominal start, Protocol A or G
  frozen state): :func:`~kintsugi_sim.policy.evaluate.evaluate_policy` on that one start with the
  evaluation's seed, in a one-slot env that renders every step
  (:class:`~kintsugi_sim.policy.video.RecordingEnv`; an attempt's row does not depend on its batch).  The
  new row's outcome must equal the shipped table's (start, attempt seed, condition, success, steps,
  termination, warm-up success, failure mode).  Positions are recorded, not compared: a table evaluated
  before a later physics or inference fix gives the same outcome today but not every float (the manifest
  keeps the rerun's and the shipped final cube-to-goal distance);
* ``source_checkpoints`` — a failed source episode of the corpus as its shipped checkpoints (every 10
  control steps), each restored (a verified restore: the state is the snapshot's, by content hash) and
  rendered, shown at 5 frames per second, i.e. at the episode's own speed.  The episode is not driven
  again: its source policy ran before a physics and inference fix, and a rerun today leaves the shipped
  states within ten steps; the checkpoints are what the campaign branched from, so they are what is shown;
* ``continuation`` — one branch trial of the recoverability campaign: the campaign's expert from the
  restored checkpoint with the trial's branch seed (:func:`~kintsugi_sim.campaign.replay_trial`); outcome,
  termination and policy steps must equal the branch-outcome row.

A rollout that does not reproduce its row raises :class:`MediaMismatchError` and nothing is written for it.
Frames are the recorded views (96² for the shipped policies) composed by
:func:`~kintsugi_sim.policy.video.compose_frame` (scene | wrist, banner with the episode clock and the
outcome), written as H.264 MP4 at the 50 Hz control rate (source checkpoints: 5 Hz).  A rollout may also give images
(:class:`ImageSpec`): a frame sheet (eight moments of the rollout) or the frontier strip of a source episode
(its checkpoints around the terminal frontier, each with p̂).

Which rollouts: :func:`select_clips` applies fixed rules to the shipped tables (no choice by hand; the
rules are in each ``_page*`` function); ``data/media/manifest.json`` (:func:`write_manifest`) records each
item's spec, outcome, hashes and the command that renders it again (:func:`specs_from_manifest`).  The
report pages embed the files with :mod:`kintsugi_stats.display.media`, which needs none of this.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from kintsugi_stats.display.media import MANIFEST_NAME, MANIFEST_SCHEMA, MEDIA_DIR
from kintsugi_stats.protocol import HORIZON, TAU, WARMUP_STEPS

__all__ = ["ClipSpec", "ImageSpec", "MediaMismatchError", "Rendered", "media_outputs", "render_clip",
           "render_media", "select_clips", "specs_from_manifest", "write_manifest"]

KINDS = ("policy_eval", "source_checkpoints", "continuation")
SHEET_FRAMES = 8
"""Moments of a rollout on a frame sheet (first and last included, evenly spaced in between)."""
SHEET_COLUMNS = 4
STRIP_BEFORE, STRIP_AFTER = 3, 1
"""Checkpoints of a frontier strip before and after the frontier checkpoint."""
_LABEL_PX = 14
_TITLE_PX = 18
_TEXT_RGB = (235, 235, 235)
_BACKGROUND_RGB = (24, 24, 24)
_GOOD_RGB, _BAD_RGB = (60, 200, 90), (235, 70, 60)


class MediaMismatchError(RuntimeError):
    """A rerun rollout did not reproduce the shipped row (or checkpoint state) it was meant to show."""


@dataclass(frozen=True)
class ImageSpec:
    """An image drawn from a rollout's frames: ``layout`` ``"sheet"`` (frame sheet) or ``"frontier_strip"``."""

    image_id: str
    file: str
    layout: str
    title: str


@dataclass(frozen=True)
class ClipSpec:
    """What to render for one clip; every path is relative to the data folder.

    Attributes
    ----------
    clip_id, page, kind, title : str
        ID (file stem), report page (``"09"``), one of :data:`KINDS`, what the clip shows.
    table : str
        The shipped table whose row the rollout must reproduce (eval outcomes, source episodes or branch
        outcomes).
    start_id : str
        ``start_id`` of the eval row, ``episode_id`` of the source episode, or ``state_id`` of the branched
        checkpoint.
    policy : str or None
        Policy folder (``policy_eval``); None otherwise (a continuation runs the campaign's expert; a source
        episode's policy is named by its row).
    states : str or None
        Table with the snapshot bytes (frozen states, corpus checkpoints); None for nominal starts.
    eval_seed : int
        The evaluation's ``--eval-seed`` (``policy_eval``; attempt seeds derive from it).
    disturbance_seed : int or None
        Protocol B's disturbance schedule seed for a disturbed track / source rollout, else None.
    trial_index : int
        Branch trial (``continuation``).
    campaigns : str or None
        Campaign record with the continuation clock (``continuation``).
    branch : str or None
        Branch outcomes of the source episode's checkpoints, for the p̂ in its banner and frontier strip
        (``source_checkpoints``).
    compare_failure_mode : bool
        Whether a ``policy_eval`` rerun's failure mode must equal the row's.  False for tables labelled by an
        earlier failure-mode rule (the Protocol A evaluations: a distance rule, since replaced by finger–cube
        contacts); the clip then shows the row's label and the manifest keeps the rerun's beside it.
    image_size : int
        Render size of both views (pixels) where no policy sets it (source checkpoints, continuations).
    fps : int
        Frames per second of the clip (50: one frame per control step; 5 for checkpoints 10 steps apart).
    images : tuple of ImageSpec
        Images drawn from this rollout's frames.
    """

    clip_id: str
    page: str
    kind: str
    title: str
    table: str
    start_id: str
    policy: str | None = None
    states: str | None = None
    eval_seed: int = 0
    disturbance_seed: int | None = None
    trial_index: int = 0
    campaigns: str | None = None
    branch: str | None = None
    compare_failure_mode: bool = True
    image_size: int = 96
    fps: int = 50
    images: tuple[ImageSpec, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"clip {self.clip_id!r}: kind {self.kind!r} is not one of {KINDS}")
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", self.clip_id):
            raise ValueError(f"clip id {self.clip_id!r}: use letters, digits, '.', '_' and '-' only")
        if self.kind == "policy_eval" and not self.policy:
            raise ValueError(f"clip {self.clip_id!r}: a policy_eval clip needs a policy folder")
        object.__setattr__(self, "images", tuple(i if isinstance(i, ImageSpec) else ImageSpec(**i)
                                                 for i in self.images))

    @property
    def file(self) -> str:
        return f"{self.clip_id}.mp4"

    def to_dict(self) -> dict:
        out = asdict(self)
        out["images"] = [asdict(i) for i in self.images]
        return out


@dataclass
class Rendered:
    """A rendered rollout: composed frames, raw views and clocks, the reproduced outcome and what was checked."""

    spec: ClipSpec
    frames: list
    scene: np.ndarray
    wrist: np.ndarray
    clock: np.ndarray
    outcome: dict
    checked: list[str]
    record: dict = field(default_factory=dict)


# -- helpers ----------------------------------------------------------------------------------------------

def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _one_row(table: pd.DataFrame, where: str, **keys) -> pd.Series:
    mask = np.ones(len(table), dtype=bool)
    for column, value in keys.items():
        if column not in table.columns:
            raise ValueError(f"{where}: no column {column!r}")
        mask &= (table[column] == value).to_numpy()
    rows = table[mask]
    if len(rows) != 1:
        raise ValueError(f"{where}: {len(rows)} rows with {keys}, expected exactly one")
    return rows.iloc[0]


def _check(spec: ClipSpec, new: dict, shipped: pd.Series, columns) -> list[str]:
    wrong = [f"{c}: rerun {new[c]!r}, shipped {shipped[c]!r}" for c in columns if not bool(new[c] == shipped[c])]
    if wrong:
        raise MediaMismatchError(f"clip {spec.clip_id}: the rerun of {spec.start_id} in {spec.table} does not "
                                 f"reproduce the shipped row ({'; '.join(wrong)}); nothing written for it")
    return list(columns)


def _snapshot_bytes(data: Path, table: str, state_id: str) -> bytes:
    frame = pd.read_parquet(data / table)
    column = "bytes" if "bytes" in frame.columns else "snapshot_bytes"
    return bytes(_one_row(frame, f"{table}", state_id=state_id)[column])


def _policy(data: Path, folder: str):
    import torch

    from kintsugi_sim.policy.checkpoint import checkpoint_image_size
    from kintsugi_sim.policy.load import load_any_policy

    torch.set_num_threads(1)
    return load_any_policy(data / folder), checkpoint_image_size(data / folder)


def _outcome_text(success: bool, code: str) -> str:
    return "success" if success else code


# -- renderers --------------------------------------------------------------------------------------------

def _render_policy_eval(spec: ClipSpec, data: Path) -> Rendered:
    from kintsugi_sim.policy.evaluate import StartSet, evaluate_policy, snapshot_starts
    from kintsugi_sim.policy.video import RecordingEnv, compose_frame
    from kintsugi_sim.task.conditions import condition_by_id
    from kintsugi_sim.task.env import make_env
    from kintsugi_stats.tables import read_table

    shipped = _one_row(read_table(data / spec.table, "eval_outcomes"), spec.table, start_id=spec.start_id,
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
        from kintsugi_sim.disturbances import DisturbanceSchedule

        disturbances = DisturbanceSchedule(seed=int(spec.disturbance_seed or 0))
    env = RecordingEnv(make_env(1, seed=spec.eval_seed, condition=condition, render_size=size), 1)
    try:
        result = evaluate_policy(policy, starts, image_size=size, num_envs=1, eval_seed=spec.eval_seed, env=env,
                                 condition=condition, disturbances=disturbances, protocol=str(shipped["protocol"]),
                                 track=str(shipped["track"]), variant=str(shipped["variant"]),
                                 matching=str(shipped["matching"]), training_seed=int(shipped["training_seed"]))
    finally:
        env.close()
    row = result.outcomes.iloc[0].to_dict()
    columns = ("start_id", "eval_seed", "condition_id", "success", "steps", "termination", "warmup_success")
    checked = _check(spec, row, shipped, columns + (("failure_mode",) if spec.compare_failure_mode else ()))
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
    from kintsugi_stats.curves import curve_table
    from kintsugi_stats.tables import read_table

    curve = curve_table(read_table(data / branch, "branch_outcomes"))
    return curve[curve["source_episode_id"] == episode_id].sort_values("checkpoint_index").reset_index(drop=True)


def _render_source_checkpoints(spec: ClipSpec, data: Path) -> Rendered:
    from kintsugi_sim.policy.video import compose_frame
    from kintsugi_sim.snapshot import Snapshot
    from kintsugi_sim.task.conditions import condition_by_id
    from kintsugi_sim.task.env import make_env
    from kintsugi_stats.tables import read_table

    episode = _one_row(read_table(data / spec.table, "episodes"), spec.table, episode_id=spec.start_id)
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
        for step, blob in zip(snapshots["checkpoint_step"], snapshots["bytes"]):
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
    import functools

    from kintsugi_sim.experts.scripted import ScriptedExpert

    match = re.fullmatch(r"scripted-v1\(noise=([0-9.eE+-]+),drop=0,offset=0(?:,rho=([0-9.eE+-]+))?\)", expert_id)
    if match is None:
        raise ValueError(f"expert_id {expert_id!r}: only the scripted branch expert (no drop, no offset) is rendered")
    factory = functools.partial(ScriptedExpert, noise_std=float(match.group(1)),
                                noise_correlation=float(match.group(2) or 0.0))
    if factory(1).expert_id != expert_id:
        raise MediaMismatchError(f"expert {factory(1).expert_id} rebuilt from {expert_id!r} is another expert")
    return factory


def _render_continuation(spec: ClipSpec, data: Path) -> Rendered:
    from kintsugi_sim.campaign import replay_trial
    from kintsugi_sim.policy.video import RecordingEnv, compose_frame
    from kintsugi_sim.task.conditions import condition_by_id
    from kintsugi_sim.task.env import make_env
    from kintsugi_stats.tables import read_table

    shipped = _one_row(read_table(data / spec.table, "branch_outcomes"), spec.table, state_id=spec.start_id,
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
    checked = _check(spec, new, shipped, ("success", "termination", "policy_steps", "warmup_success"))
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


# -- images -----------------------------------------------------------------------------------------------

def _font(size: int = 11):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _tile(scene: np.ndarray, wrist: np.ndarray, label: str, colour=_TEXT_RGB):
    """``scene | wrist`` above a label band; (H + 14, 2 W, 3) uint8."""
    from PIL import Image, ImageDraw

    h, w = scene.shape[:2]
    canvas = Image.new("RGB", (2 * w, h + _LABEL_PX), _BACKGROUND_RGB)
    canvas.paste(Image.fromarray(scene), (0, 0))
    canvas.paste(Image.fromarray(wrist), (w, 0))
    ImageDraw.Draw(canvas).text((3, h + 1), label, fill=colour, font=_font(10))
    return canvas


def _sheet(tiles: list, columns: int, title: str):
    from PIL import Image, ImageDraw

    tw, th = tiles[0].size
    rows = -(-len(tiles) // columns)
    gap = 4
    width = columns * tw + (columns - 1) * gap
    canvas = Image.new("RGB", (width, _TITLE_PX + rows * th + (rows - 1) * gap), _BACKGROUND_RGB)
    ImageDraw.Draw(canvas).text((3, 3), title, fill=_TEXT_RGB, font=_font(11))
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        canvas.paste(tile, (c * (tw + gap), _TITLE_PX + r * (th + gap)))
    return canvas


def frame_sheet(rendered: Rendered, title: str, frames: int = SHEET_FRAMES, columns: int = SHEET_COLUMNS):
    """PIL image: ``frames`` moments of the rollout (first and last included), ``columns`` per row."""
    picks = np.unique(np.linspace(0, len(rendered.clock) - 1, frames).round().astype(int))
    last = len(rendered.clock) - 1
    tiles = []
    for k in picks:
        label = f"step {int(rendered.clock[k])}"
        colour = _TEXT_RGB
        if k == last:
            label += f": {rendered.outcome['failure_mode'] if not rendered.outcome['success'] else 'success'}"
            colour = _GOOD_RGB if rendered.outcome["success"] else _BAD_RGB
        tiles.append(_tile(rendered.scene[k], rendered.wrist[k], label, colour))
    return _sheet(tiles, columns, title)


def frontier_strip(rendered: Rendered, title: str, tau: float = TAU):
    """(PIL image, tiles): the source episode's checkpoints around its terminal frontier, each with its p̂."""
    from kintsugi_stats.curves import summarize_curves

    curve = rendered.record.get("curve")
    if curve is None or curve.empty:
        raise ValueError(f"clip {rendered.spec.clip_id}: a frontier strip needs the episode's branch outcomes")
    summary = summarize_curves(curve, tau=tau).iloc[0]
    if summary["frontier_status"] != "localized":
        raise ValueError(f"clip {rendered.spec.clip_id}: {rendered.spec.start_id} has no localized frontier at "
                         f"τ = {tau}")
    f = int(summary["frontier_index"])
    lo, hi = max(0, f - STRIP_BEFORE), min(len(curve) - 1, f + STRIP_AFTER)
    tiles = []
    for k in range(lo, hi + 1):
        step, p = int(curve.loc[k, "checkpoint_step"]), float(curve.loc[k, "p_hat"])
        at = np.flatnonzero(rendered.clock == step)
        if at.size == 0:
            raise ValueError(f"clip {rendered.spec.clip_id}: no recorded frame at checkpoint step {step}")
        counts = f"{int(curve.loc[k, 'successes'])}/{int(curve.loc[k, 'trials'])}"
        mark = " (frontier)" if k == f else ""
        tiles.append(_tile(rendered.scene[at[0]], rendered.wrist[at[0]], f"step {step}: p_rec {p:.2f} ({counts}){mark}",
                           _GOOD_RGB if p >= tau else _BAD_RGB))
    return _sheet(tiles, len(tiles), title), len(tiles)


# -- writing ----------------------------------------------------------------------------------------------

def media_outputs(specs, only=None) -> list[str]:
    """File names (inside the output folder) that rendering ``specs`` (those named by ``only``) writes."""
    names = []
    for spec in _chosen(specs, only):
        names.append(spec.file)
        names += [image.file for image in spec.images]
    return names + [MANIFEST_NAME]


def _chosen(specs, only) -> list[ClipSpec]:
    specs = list(specs)
    if not only:
        return specs
    by_item = {spec.clip_id: spec for spec in specs}
    by_item.update({image.image_id: spec for spec in specs for image in spec.images})
    unknown = [name for name in only if name not in by_item]
    if unknown:
        raise ValueError(f"--only: no clip or image {unknown}; known: {sorted(by_item)}")
    wanted = {by_item[name].clip_id for name in only}
    return [spec for spec in specs if spec.clip_id in wanted]


def _command(spec: ClipSpec) -> str:
    return f"MUJOCO_GL=egl kintsugi report media --data data --out data/{MEDIA_DIR} --only {spec.clip_id} --force"


def _entry(spec: ClipSpec, rendered: Rendered, data: Path, path: Path, media: str, item_id: str, title: str,
           frames: int, fps: int | None, width: int, height: int) -> dict:
    entry = {"id": item_id, "page": spec.page, "media": media, "file": path.name, "title": title,
             "kind": spec.kind if media == "video" else f"{spec.kind} image", "start_id": spec.start_id,
             "policy": spec.policy, "policy_sha256": None, "table": spec.table,
             "table_sha256": _sha256(data / spec.table),
             "eval_seed": spec.eval_seed if spec.kind == "policy_eval" else None,
             "outcome": rendered.outcome, "checked_against_table": rendered.checked,
             "frames": int(frames), "fps": fps, "width": int(width), "height": int(height),
             "bytes": path.stat().st_size, "sha256": _sha256(path), "command": _command(spec),
             **{k: v for k, v in rendered.record.items() if k != "curve"}}
    if spec.policy:
        from kintsugi_sim.policy.eval_info import policy_hash

        entry["policy_sha256"] = policy_hash(data / spec.policy)
    if media == "image":
        entry["derived_from"] = spec.clip_id
    entry["spec"] = spec.to_dict()
    return entry


def _write_clip(rendered: Rendered, data: Path, out: Path) -> list[dict]:
    from kintsugi_sim.policy.video import probe_video, write_mp4

    spec = rendered.spec
    path = write_mp4(out / spec.file, rendered.frames, fps=spec.fps)
    info = probe_video(path)
    if info.frames != len(rendered.frames):
        raise RuntimeError(f"{path}: decoded {info.frames} frames, wrote {len(rendered.frames)}")
    entries = [_entry(spec, rendered, data, path, "video", spec.clip_id, spec.title, info.frames, spec.fps,
                      info.width, info.height)]
    for image in spec.images:
        if image.layout == "sheet":
            picture, tiles = frame_sheet(rendered, image.title), SHEET_FRAMES
        elif image.layout == "frontier_strip":
            picture, tiles = frontier_strip(rendered, image.title)
        else:
            raise ValueError(f"image {image.image_id!r}: layout {image.layout!r} is not 'sheet' or 'frontier_strip'")
        target = out / image.file
        tmp = target.with_name(target.name + ".tmp")
        picture.save(tmp, format="PNG", optimize=True)
        tmp.replace(target)
        entries.append(_entry(spec, rendered, data, target, "image", image.image_id, image.title,
                              tiles, None, picture.size[0], picture.size[1]))
    return entries


def write_manifest(entries: list[dict], path: str | Path, extra: dict | None = None) -> Path:
    """``manifest.json``: ``schema``, the software that rendered, and one entry per item (written atomically)."""
    from importlib.metadata import PackageNotFoundError, version

    def _version(dist: str):
        try:
            return version(dist)
        except PackageNotFoundError:
            return None

    import os

    manifest = {"schema": MANIFEST_SCHEMA, "writer": "kintsugi_sim.policy.media",
                "rendered_with": {"mujoco": _version("mujoco"), "av": _version("av"), "torch": _version("torch"),
                                  "kintsugi": _version("kintsugi"), "mujoco_gl": os.environ.get("MUJOCO_GL")},
                **(extra or {}), "items": entries}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def specs_from_manifest(path: str | Path) -> list[ClipSpec]:
    """The clip specs a manifest records (one per clip, in manifest order)."""
    manifest = json.loads(Path(path).read_text(encoding="utf-8"))
    if manifest.get("schema") != MANIFEST_SCHEMA:
        raise ValueError(f"{path}: field 'schema' is {manifest.get('schema')!r}, expected {MANIFEST_SCHEMA!r}")
    return [ClipSpec(**entry["spec"]) for entry in manifest.get("items", []) if entry.get("media") == "video"]


def render_media(specs, data_dir: str | Path, out_dir: str | Path, *, only=None,
                 log: Callable[[str], None] = print) -> Path:
    """Render ``specs`` (those named by ``only``: clip or image IDs), check each, write files and manifest.

    Entries of an existing ``out_dir/manifest.json`` whose clips were not rendered this time are kept, so
    ``--only`` replaces single items.  Every rollout is checked before any of its files is written, and
    the manifest is rewritten after every clip.

    Returns
    -------
    Path
        The manifest written.
    """
    import time

    data, out = Path(data_dir), Path(out_dir)
    chosen = _chosen(specs, only)
    out.mkdir(parents=True, exist_ok=True)
    manifest = out / MANIFEST_NAME
    kept = json.loads(manifest.read_text())["items"] if manifest.is_file() else []
    done: dict[str, list[dict]] = {}
    for spec in chosen:
        started = time.perf_counter()
        rendered = render_clip(spec, data)
        done[spec.clip_id] = _write_clip(rendered, data, out)
        write_manifest(_merged(specs, done, kept), manifest)  # after every clip: a stopped run keeps what it made
        sizes = ", ".join(f"{e['file']} {e['bytes'] / 1000:.0f} kB" for e in done[spec.clip_id])
        log(f"{spec.clip_id}: {rendered.outcome['failure_mode'] if not rendered.outcome['success'] else 'success'} "
            f"after {rendered.outcome['steps']} steps, {len(rendered.frames)} frames, checked "
            f"{len(rendered.checked)} fields; {sizes} ({time.perf_counter() - started:.0f} s)")
    return manifest


def _merged(specs, done: dict[str, list[dict]], kept: list[dict]) -> list[dict]:
    entries: list[dict] = []
    for spec in specs:
        if spec.clip_id in done:
            entries += done[spec.clip_id]
        else:
            entries += [e for e in kept if (e.get("derived_from") or e["id"]) == spec.clip_id]
    return entries


# -- which rollouts (fixed rules on the shipped tables) ---------------------------------------------------

def _page02(data: Path) -> list[ClipSpec]:
    """A failed V0 s42 source episode of the historical corpus and three continuations around its frontier.

    Episode: the first (in the corpus's order) historical failed episode of V0 s42 with a localized terminal
    frontier at τ whose frontier step equals the median frontier step of all localized corpus curves, and
    whose last checkpoint before the frontier has 0 < p̂ < 1.  Continuations: from that checkpoint its
    first successful and its first failed trial (by trial index); from the frontier checkpoint its first trial.
    """
    from kintsugi_stats.curves import curve_table, summarize_curves
    from kintsugi_stats.tables import read_table

    table, branch, states = "source_corpus/source_episodes.parquet", "branch_outcomes_corpus.parquet", \
        "source_corpus/snapshots.parquet"
    episodes = read_table(data / table, "episodes")
    outcomes = read_table(data / branch, "branch_outcomes")
    curves = curve_table(outcomes)
    summary = summarize_curves(curves, tau=TAU, episode_lengths=episodes)
    localized = summary[summary["frontier_status"] == "localized"].set_index("source_episode_id")
    median_step = float(np.median(localized["frontier_step"]))
    candidates = episodes[~episodes["success"].astype(bool) & episodes["historical"].astype(bool)
                          & episodes["episode_id"].str.startswith("v0-s42-")]
    for episode_id in candidates["episode_id"]:
        if episode_id not in localized.index or localized.loc[episode_id, "frontier_step"] != median_step:
            continue
        curve = curves[curves["source_episode_id"] == episode_id].set_index("checkpoint_index")
        f = int(localized.loc[episode_id, "frontier_index"])
        if 0 < curve.loc[f - 1, "p_hat"] < 1:
            break
    else:
        raise ValueError(f"{table}: no historical V0 s42 failure with a frontier at the median step {median_step}")
    before, at = curve.loc[f - 1], curve.loc[f]
    trials = outcomes[outcomes["state_id"] == before["state_id"]].sort_values("trial_index")
    first_success = int(trials.loc[trials["success"].astype(bool), "trial_index"].iloc[0])
    first_failure = int(trials.loc[~trials["success"].astype(bool), "trial_index"].iloc[0])
    first_at = int(outcomes.loc[outcomes["state_id"] == at["state_id"], "trial_index"].min())
    common = dict(page="02", table=branch, states=states, campaigns="branch_campaigns_corpus.parquet",
                  kind="continuation")
    p_before = f"p̂ = {before['p_hat']:.2f}, {int(before['successes'])}/{int(before['trials'])}"
    return [
        ClipSpec(clip_id="p02-source-episode", page="02", kind="source_checkpoints", table=table,
                 start_id=episode_id, states=states, branch=branch, fps=5,
                 title=f"Failed source episode {episode_id} (V0 s42 under Protocol B's disturbance schedule, "
                       f"timeout at 250 steps): its {len(curve)} checkpoints, restored and shown at the episode's "
                       "speed, the banner giving each checkpoint's p̂",
                 images=(ImageSpec("p02-frontier-strip", "p02-frontier-strip.png", "frontier_strip",
                                   f"{episode_id}: checkpoints around the terminal frontier (tau = {TAU})"),)),
        ClipSpec(clip_id="p02-continuation-before-success", start_id=str(before["state_id"]), trial_index=first_success,
                 title=f"Continuation {first_success} from step {int(before['checkpoint_step'])}, the last "
                       f"checkpoint above τ ({p_before}): the scripted expert with AR(1) noise", **common),
        ClipSpec(clip_id="p02-continuation-before-failure", start_id=str(before["state_id"]), trial_index=first_failure,
                 title=f"Continuation {first_failure} from the same checkpoint (step {int(before['checkpoint_step'])}, "
                       f"{p_before}): another noise seed", **common),
        ClipSpec(clip_id="p02-continuation-frontier", start_id=str(at["state_id"]), trial_index=first_at,
                 title=f"Continuation {first_at} from the frontier checkpoint, step {int(at['checkpoint_step'])} "
                       f"(p̂ = {at['p_hat']:.2f}, {int(at['successes'])}/{int(at['trials'])})", **common),
    ]


def _page09(data: Path) -> list[ClipSpec]:
    """V0 s42 on the Protocol B clean nominal starts: the first success and the first attempt of each
    failure mode, in the evaluation's row order (modes by falling count)."""
    from kintsugi_stats.tables import read_table

    table = "vla/v0_s42_eval_clean_nominal.parquet"
    rows = read_table(data / table, "eval_outcomes")
    failed = rows[~rows["success"].astype(bool)]
    counts = failed["failure_mode"].value_counts()
    modes = sorted(counts.index, key=lambda m: (-counts[m], m))
    picks = [("success", rows[rows["success"].astype(bool)].iloc[0])]
    picks += [(mode, failed[failed["failure_mode"] == mode].iloc[0]) for mode in modes]
    return [ClipSpec(clip_id=f"p09-v0-s42-clean-{mode.replace('_', '-')}", page="09", kind="policy_eval", table=table,
                     start_id=str(row["start_id"]), policy="vla/v0_s42", eval_seed=2026,
                     title=f"V0 s42, Protocol B clean, start {row['start_id']}"
                           + ("" if mode == "success" else f" ({counts[mode]} of {len(rows)} attempts end {mode})"))
            for mode, row in picks]


def _campaign(data: Path) -> dict:
    return json.loads((data / "downstream" / "campaign.json").read_text())


def _page10(data: Path) -> list[ClipSpec]:
    """V0 s42 on Protocol G: one frozen state per condition, whatever its outcome: condition ``k`` of the
    frozen set's condition order shows its first state (the evaluation's row order) of difficulty bin
    ``k mod 3`` (hard, medium, easy, hard, …), so every bin appears."""
    from kintsugi_stats.frozen_set import BINS, read_frozen_set
    from kintsugi_stats.tables import read_table

    table = "downstream/eval/V0_none_b0_s42__G_recovery.parquet"
    rows = read_table(data / table, "eval_outcomes")
    frozen, record = read_frozen_set(data / "protocol_g" / "frozen_set.parquet")
    bin_of = frozen.set_index("state_id")["bin"]
    specs = []
    for k, condition_id in enumerate(record["condition_order"]):
        wanted = BINS[k % len(BINS)][0]
        row = rows[(rows["condition_id"] == condition_id) & (rows["start_id"].map(bin_of) == wanted)].iloc[0]
        state = frozen.set_index("state_id").loc[row["start_id"]]
        profile = condition_id.rsplit("-", 1)[-1].replace("_", " ")
        specs.append(ClipSpec(
            clip_id=f"p10-v0-s42-{condition_id}", page="10", kind="policy_eval", table=table,
            start_id=str(row["start_id"]), policy="vla/v0_s42", states="protocol_g/frozen_set.parquet",
            eval_seed=int(_campaign(data)["eval_seed_g"]),
            title=f"{condition_id} ({profile}, {state['distractor_family']} distractors), {state['bin']} state"))
    return specs


A_RUNS = {"V0": ("V0_none_b0_s42", "vla/v0_s42"), "V1": ("V1_difficulty_b1_s42", None),
          "V2": ("V2_difficulty_b1_s42", None), "V3": ("V3_difficulty_b1_s42", None),
          "V4": ("V4_difficulty_b1_s42", None)}
"""Variant → (downstream run ID, policy folder; None: ``downstream/policies/<run>``) shown on page 11."""


def _page11(data: Path) -> list[ClipSpec]:
    """V0–V4 (seed 42, difficulty matching, budget 1) from one Protocol A state: the first frozen state (in
    the frozen set's order) whose first attempt ends differently under V2 and under V3."""
    from kintsugi_stats.frozen_set import read_frozen_set
    from kintsugi_stats.tables import read_table

    frozen, _ = read_frozen_set(data / "recovery" / "protocol_a_frozen.parquet")
    tables = {v: f"downstream/eval/{run}__A_recovery.parquet" for v, (run, _) in A_RUNS.items()}
    first = {v: read_table(data / t, "eval_outcomes").query("attempt_index == 0").set_index("start_id")["success"]
             for v, t in tables.items()}
    differ = [s for s in frozen.sort_values("selection_index")["state_id"] if first["V2"][s] != first["V3"][s]]
    if not differ:
        raise ValueError("no Protocol A state where V2 s42 and V3 s42 end differently")
    state = frozen.set_index("state_id").loc[differ[0]]
    specs = []
    for variant, (run, folder) in A_RUNS.items():
        label = "V0 (nominal demos only)" if variant == "V0" else f"{variant} (difficulty matching, budget 1)"
        specs.append(ClipSpec(
            clip_id=f"p11-{variant}-s42-A", page="11", kind="policy_eval", table=tables[variant],
            start_id=str(differ[0]), policy=folder or f"downstream/policies/{run}",
            states="recovery/protocol_a_frozen_snapshots.parquet", eval_seed=int(_campaign(data)["eval_seed_a"]),
            compare_failure_mode=False,  # the A tables carry the earlier distance rule's labels
            title=f"{label} s42 from Protocol A state {differ[0][:12]}… ({state['bin']} bin, "
                  f"step {int(state['checkpoint_step'])} of {state['source_episode_id']})",
            images=(ImageSpec(f"frame-sheet-{variant}", f"frame_sheet_{variant}.png", "sheet",
                              f"{variant} s42 from Protocol A state {differ[0][:12]} ({state['bin']} bin): "
                              "scene | wrist at 8 moments"),)))
    return specs


def select_clips(data_dir: str | Path) -> list[ClipSpec]:
    """The clips of pages 02, 09, 10 and 11, chosen by the fixed rules of ``_page02`` … ``_page11``."""
    data = Path(data_dir)
    return [*_page02(data), *_page09(data), *_page10(data), *_page11(data)]
