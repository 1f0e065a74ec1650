"""``kintsugi policy ...``: train a visuomotor policy on a demo dataset; evaluate it in closed loop."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from enum import Enum
from pathlib import Path

import typer

from kintsugi_sim.commands._cli_errors import (
    FORCE,
    check_output,
    fail,
    one_line_errors,
    parse_workers,
    require_dir,
    require_extra,
    require_file,
    require_writable,
)
from kintsugi_sim.commands._setting_options import checked_settings, setting_option
from kintsugi_sim.commands._source_options import (
    BATCHES,
    CHECKPOINT_EVERY,
    DISTURBANCE_SEED,
    ENVS,
    KEEP,
    SEED,
    KeepSnapshots,
    check_source_folder,
    checked_image_size,
    disturbance_schedule,
    rollout_settings,
)
from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
from kintsugi_sim.policy.training_settings import TrainingSettings
from kintsugi_stats.layout import DATA_DIR, DatasetLayout, PolicyFolder, SavedPolicy

app = typer.Typer(no_args_is_help=True)


class Protocol(str, Enum):
    """``protocol`` column of eval_outcomes (docs/method.md)."""

    A = "A"
    B = "B"
    G = "G"


class Track(str, Enum):
    """``track`` column: Protocol B's clean / disturbed nominal starts, frozen recovery states, Protocol G's
    nominal starts."""

    clean = "clean"
    disturbed = "disturbed"
    recovery = "recovery"
    nominal_start = "nominal_start"


class Matching(str, Enum):
    """``matching`` column: how the training data were matched (none for V0)."""

    none = "none"
    difficulty = "difficulty"
    frame_budget = "frame_budget"


def _overrides(text: str | None) -> dict:
    if not text:
        return {}
    try:
        values = json.loads(text)
    except json.JSONDecodeError as err:
        fail(f"--config must be a JSON object, got {text!r} ({err.msg})")
    if not isinstance(values, dict):
        fail(f"--config must be a JSON object, got {text!r}")
    return values


@app.command()
def train(
    dataset: list[Path] = typer.Option(..., help="LeRobot demonstration dataset folder (repeat to join several)."),
    out: Path = typer.Option(..., help=f"Output folder (checkpoint/, {PolicyFolder.LOSS_LOG_NAME}, "
                                       f"{PolicyFolder.MODEL_DIR}/, manifest); an existing one is resumed."),
    seed: int = setting_option(TrainingSettings, "seed"),
    steps: int = setting_option(TrainingSettings, "steps"),
    batch_size: int = setting_option(TrainingSettings, "batch_size"),
    policy: str = typer.Option("kintsugi_cnn", help="kintsugi_cnn (CPU-sized) | act (lerobot ACT) | smolvla "
                                                    "(lerobot SmolVLA from --pretrained)."),
    config: str | None = typer.Option(None, help='Model config overrides as JSON, e.g. \'{"scene_size": 96}\'.'),
    checkpoint_every: int = setting_option(TrainingSettings, "checkpoint_every"),
    threads: int = setting_option(TrainingSettings, "threads"),
    pretrained: Path | None = typer.Option(None, help="--policy smolvla: a local copy of lerobot/smolvla_base "
                                                         "or a Hugging Face cache holding it (never downloaded)."),
) -> None:
    """Behaviour cloning; rerun the same command to resume from the last checkpoint."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi policy train")
    for root in dataset:
        require_dir(root, "--dataset")
        require_file(DatasetLayout(root).info, "--dataset")
    if policy not in ("kintsugi_cnn", "act", "smolvla"):
        fail(f"--policy must be 'kintsugi_cnn', 'act' or 'smolvla', got {policy!r}")
    settings = checked_settings(TrainingSettings, steps=steps, batch_size=batch_size, seed=seed,
                                checkpoint_every=checkpoint_every, threads=threads)
    if out.exists() and not out.is_dir():
        fail(f"--out: {out} is a file, expected a training folder")
    require_writable(out, "--out")  # an existing training folder is resumed, so it is not refused
    overrides = _overrides(config)
    if policy == "smolvla":
        overrides = _smolvla_overrides(pretrained, overrides, dataset[0])
    elif pretrained is not None:
        fail(f"--pretrained is only used with --policy smolvla, got --policy {policy}")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.train import train_policy

    with one_line_errors("kintsugi policy train"):
        result = train_policy(dataset, out, settings, kind=policy, overrides=overrides, progress=True)
    m = result.manifest
    loss = "untrained" if m["final_loss"] is None else f"final loss {m['final_loss']:.4f}"
    typer.echo(f"trained {m['optimizer_steps']} steps on {m['episodes']} episodes / {m['frames']} frames in "
               f"{m['wall_time_s']:.0f} s ({loss}); wrote {out}")


@app.command("eval")
def evaluate(
    checkpoint: Path = typer.Option(..., help="Policy folder (pretrained_model/ or a training --out folder)."),
    out: Path = typer.Option(..., help="eval_outcomes parquet to write."),
    episodes: int = typer.Option(64, help="Nominal starts (Protocol B clean), ignored with --snapshots."),
    snapshots: Path | None = typer.Option(None, help="Frozen states instead of nominal starts: a snapshots parquet "
                                             "or a frozen set with snapshot_bytes (Protocol G); each state is "
                                             "restored in its own condition_id's scene."),
    attempts: int = setting_option(EvalSettings, "attempts"),
    repeat_attempts: bool = setting_option(EvalSettings, "repeat_attempts"),
    eval_seed: int = setting_option(EvalSettings, "eval_seed"),
    envs: int = setting_option(EvalSettings, "num_envs", "--envs"),
    image_size: int | None = typer.Option(
        None, help="Render size in pixels; default and only accepted value: the size the checkpoint was trained "
                   f"on (its {SavedPolicy.CONFIG_NAME} input_features)."),
    variant: str = typer.Option("V0", help="variant column."),
    training_seed: int | None = typer.Option(None, help="training_seed column (default: from the manifest)."),
    matching: Matching = typer.Option(Matching.none, help="matching column."),
    protocol: Protocol = typer.Option(Protocol.B, help="protocol column."),
    track: Track = typer.Option(Track.clean, help="track column; disturbed applies Protocol B's disturbance "
                                                  "schedule (kintsugi_sim.disturbances; nominal starts only); "
                                                  "recovery needs --snapshots."),
    disturbance_seed: int = DISTURBANCE_SEED,
    n_action_steps: int | None = typer.Option(None, help="Actions executed per query (default: the policy's)."),
    workers: str = typer.Option("1", help="Worker processes (or 'auto'); the table is the same for any count."),
    videos: int = typer.Option(0, min=0, help="Save the first K episodes as MP4 (both views; step and outcome "
                                              "overlay) in OUT_videos/ beside --out."),
    force: bool = FORCE,
) -> None:
    """Closed-loop evaluation; writes eval_outcomes, OUT_eval_info.json (lerobot-eval's shape) and prints k/n."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi policy eval")
    require_dir(checkpoint, "--checkpoint")
    if snapshots is not None:
        require_file(snapshots, "--snapshots")
    if track is Track.disturbed and snapshots is not None:
        fail("--track disturbed applies to nominal starts (Protocol B), not to --snapshots")
    if track is Track.recovery and snapshots is None:
        fail("--track recovery labels frozen recovery states: pass them with --snapshots")
    schedule = disturbance_schedule(disturbance_seed)
    n_workers = parse_workers(workers)
    size = checked_image_size(checkpoint, image_size)
    settings = checked_settings(EvalSettings, {"num_envs": "--envs"}, image_size=size, num_envs=envs, attempts=attempts, eval_seed=eval_seed, repeat_attempts=repeat_attempts)
    check_output(out, "--out", force)
    from kintsugi_sim.policy.eval_info import VIDEOS_SUFFIX, eval_info_path, side_path

    check_output(eval_info_path(out), "--out", force, what="eval_info")
    if videos:
        check_output(side_path(out, VIDEOS_SUFFIX), "--out", force, what="videos folder")
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi policy eval")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.load import policy_type

    if policy_type(checkpoint) == "smolvla":
        from kintsugi_sim.policy.smolvla import SMOLVLA_MODULES

        require_extra("smolvla", *SMOLVLA_MODULES, command="kintsugi policy eval (a SmolVLA checkpoint)")
    import pandas as pd
    import torch

    from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts
    from kintsugi_sim.policy.load import load_any_policy
    from kintsugi_stats.tables import write_table

    torch.set_num_threads(1)
    if n_workers is None:
        from kintsugi_sim.executors import default_num_workers

        n_workers = default_num_workers()
    with one_line_errors(f"kintsugi policy eval {checkpoint}"):
        policy = load_any_policy(checkpoint)
        if n_action_steps is not None:
            if not 1 <= n_action_steps <= policy.config.chunk_size:
                fail(f"--n-action-steps must be in [1, {policy.config.chunk_size}] (the chunk size), got {n_action_steps}")
            policy.config.n_action_steps = n_action_steps
        manifest = _training_manifest(checkpoint)
        seed = training_seed if training_seed is not None else int(manifest.get("seed", 0))
        labels = EvalLabels(protocol=protocol.value, track=track.value, variant=variant, matching=matching.value,
                            training_seed=seed)
        if track is Track.disturbed:
            settings = replace(settings, disturbances=schedule)

        recorded = []  # the first --videos episodes, rerun with a rendering env (kintsugi_sim.policy.video)
        started = time.perf_counter()
        recording_s = 0.0

        def evaluate_group(condition, starts):
            nonlocal recording_s
            group_settings = settings.for_condition(condition)
            result = _evaluate_group(starts, group_settings)
            if len(recorded) < videos:
                from kintsugi_sim.policy.video import record_episodes

                t0 = time.perf_counter()
                recorded.extend(record_episodes(policy, starts, group_settings, count=videos - len(recorded)))
                recording_s += time.perf_counter() - t0
            return result

        def _evaluate_group(starts, group_settings):
            if n_workers == 1:
                return evaluate_policy(policy, starts, group_settings, progress=True)
            from kintsugi_sim.policy.parallel_eval import evaluate_checkpoint_parallel

            return evaluate_checkpoint_parallel(checkpoint, starts, group_settings, workers=n_workers,
                                                n_action_steps=n_action_steps, threads=1, progress=True)

        if snapshots is None:
            result = evaluate_group(None, nominal_starts(episodes, eval_seed))
        else:
            from kintsugi_sim.policy.frozen_eval import evaluate_by_condition
            from kintsugi_stats.frozen_set import HASH_SUFFIX, read_frozen_set

            if snapshots.with_name(snapshots.name + HASH_SUFFIX).exists():  # a frozen set: hash-checked, own order
                table, record = read_frozen_set(snapshots)
                order = record.get("condition_order")
            else:
                table, order = pd.read_parquet(snapshots), None
            result = evaluate_by_condition(evaluate_group, table, order)
        result = result.labelled(labels)
        eval_s = time.perf_counter() - started - recording_s
        write_table(result.outcomes, out, "eval_outcomes")
        video_paths = _write_videos(recorded, result.outcomes, out)
        info_path = _write_eval_info(result.outcomes, out, checkpoint, eval_seed, eval_s, video_paths,
                                     disturbance_seed if track is Track.disturbed else None)
    o, s = result.outcomes, result.stats
    if s.repeated_starts:
        typer.echo(f"{s.mixed_outcome_starts} of {s.repeated_starts} repeated starts had attempts that ended differently")
    typer.echo(f"success {int(o['success'].sum())}/{len(o)}; terminations {o['termination'].value_counts().to_dict()}; "
               f"{s.policy_steps} policy steps in {s.total_s:.0f} s ({s.policy_steps / max(s.total_s, 1e-9):.0f}/s); "
               f"wrote {out}, {info_path}" + (f" and {len(video_paths)} videos" if video_paths else ""))


def _write_videos(recorded: list, outcomes, out: Path) -> dict:
    """MP4s of the recorded episodes in ``OUT_videos/``; their rows must be the table's (same batches rerun)."""
    if not recorded:
        return {}
    from kintsugi_sim.policy.eval_info import VIDEOS_SUFFIX, side_path
    from kintsugi_sim.policy.video import write_episode_videos

    for ix, episode in enumerate(recorded):
        row = outcomes.iloc[ix]
        if any(episode.row[c] != row[c] for c in ("start_id", "attempt_index", "success", "steps", "termination")):
            fail(f"--videos: the recorded rerun of episode {ix} ({row['start_id']}) ended differently "
                 f"({episode.row['termination']} after {episode.row['steps']} steps) from the evaluation "
                 f"({row['termination']} after {row['steps']} steps); {out} is written, the videos are not")
    folder = side_path(out, VIDEOS_SUFFIX)
    for stale in folder.glob("episode_*.mp4"):  # --force: a replaced folder keeps no episode of the old run
        stale.unlink()
    paths = write_episode_videos(recorded, folder)
    return {ix: str(path.relative_to(out.parent)) for ix, path in enumerate(paths)}


def _write_eval_info(outcomes, out: Path, checkpoint: Path, eval_seed: int, eval_s: float, video_paths: dict,
                     disturbance_seed: int | None) -> Path:
    """``OUT_eval_info.json`` beside the table (:mod:`kintsugi_sim.policy.eval_info`); replaced with it."""
    from kintsugi_sim.policy.eval_info import eval_info, eval_info_path, write_eval_info

    info = eval_info(outcomes, policy_dir=checkpoint, eval_seed=eval_seed, eval_s=eval_s, video_paths=video_paths,
                     disturbance_seed=disturbance_seed)
    return write_eval_info(info, eval_info_path(out), overwrite=True)


@app.command("eval-info")
def eval_info_command(
    table: Path = typer.Option(..., help="An eval_outcomes parquet of one policy (one variant and training seed)."),
    out: Path = typer.Option(..., help="eval_info.json to write (lerobot-eval's shape)."),
    checkpoint: Path | None = typer.Option(None, help="The evaluated policy folder (its hash goes into provenance)."),
    eval_seed: int | None = typer.Option(None, help="The evaluation's --eval-seed; checked against the table's "
                                                       "starts and attempt seeds."),
    force: bool = FORCE,
) -> None:
    """eval_info.json of an existing eval table (eval_s is null: the table does not record it)."""
    require_file(table, "--table")
    if checkpoint is not None:
        require_dir(checkpoint, "--checkpoint")
    check_output(out, "--out", force)
    from kintsugi_sim.policy.eval_info import eval_info, write_eval_info
    from kintsugi_stats.tables import read_table

    with one_line_errors(f"kintsugi policy eval-info {table}"):
        info = eval_info(read_table(table, "eval_outcomes"), policy_dir=checkpoint, eval_seed=eval_seed,
                         source_table=table)
        write_eval_info(info, out, overwrite=True)
    agg = info["aggregated"]
    typer.echo(f"{agg['n_success']}/{agg['n_episodes']} = {agg['pc_success']:.1f} % "
               f"[{agg['pc_success_ci']['low']:.1f}, {agg['pc_success_ci']['high']:.1f}]; wrote {out}")


def _smolvla_overrides(pretrained: Path | None, overrides: dict, dataset: Path) -> dict:
    """Check ``--pretrained`` (files, then the ``smolvla`` extra) before anything large is imported."""
    if pretrained is None:
        fail("--policy smolvla needs --pretrained DIR (a local copy of lerobot/smolvla_base, or a Hugging Face "
             "cache holding it)")
    from kintsugi_sim.policy.smolvla import SMOLVLA_MODULES, find_vlm, resolve_pretrained

    with one_line_errors("kintsugi policy train"):
        folder, base = resolve_pretrained(pretrained)
        find_vlm(str(base.get("vlm_model_name", "")), near=folder)
    require_extra("smolvla", *SMOLVLA_MODULES, command="kintsugi policy train --policy smolvla")
    with one_line_errors(f"kintsugi policy train: {DatasetLayout(dataset).info}"):
        info = json.loads(DatasetLayout(dataset).info.read_text())
        size = int(info["features"]["observation.images.scene"]["shape"][0])
    return {"image_size": size, **overrides, "pretrained": str(folder.resolve())}


def _training_manifest(checkpoint: Path) -> dict:
    for folder in (checkpoint, checkpoint.parent):
        path = PolicyFolder(folder).training_manifest
        if path.is_file():
            return json.loads(path.read_text())
    return {}


@app.command()
def rollouts(
    checkpoint: Path = typer.Option(..., help="Policy folder (pretrained_model/ or a training --out folder)."),
    batches: int = BATCHES,
    envs: int = ENVS,
    seed: int = SEED,
    checkpoint_every: int = CHECKPOINT_EVERY,
    keep: KeepSnapshots = KEEP,
    out_dir: Path = typer.Option(Path("policy_rollouts"),
                                 help="Folder for source_episodes / source_traces / snapshots (a new folder "
                                      f"under the current one by default, never {DATA_DIR}/)."),
    disturbed: bool = typer.Option(False, help="Run under Protocol B's disturbance schedule (kintsugi_sim.disturbances)."),
    disturbance_seed: int = DISTURBANCE_SEED,
    tag: str | None = typer.Option(None, help="Head of the episode IDs (default: from the policy ID)."),
    force: bool = FORCE,
) -> None:
    """Source rollouts of a visuomotor policy: episodes, traces and snapshots exactly as sim rollouts."""
    import os

    settings = rollout_settings(batches, envs, seed, checkpoint_every, keep)
    schedule = disturbance_schedule(disturbance_seed)
    require_extra("vla", "lerobot", "torch", command="kintsugi policy rollouts")
    require_dir(checkpoint, "--checkpoint")
    size = checked_image_size(checkpoint, None)
    check_source_folder(out_dir, force)
    from kintsugi_sim.commands._gl_backend import ensure_gl_backend

    ensure_gl_backend("kintsugi policy rollouts")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.rollout import policy_source_rollouts
    from kintsugi_sim.rollouts import write_source_rollouts

    with one_line_errors(f"kintsugi policy rollouts {checkpoint}"):
        result = policy_source_rollouts(checkpoint, settings, image_size=size, progress=True,
                                        disturbances=schedule if disturbed else None, source_tag=tag)
        paths = write_source_rollouts(result, out_dir)
    ep = result.episodes
    typer.echo(f"{len(ep)} episodes, {int((~ep['success']).sum())} failed; {len(result.snapshots)} snapshots; "
               f"wrote {', '.join(str(p) for p in paths.values())}")
