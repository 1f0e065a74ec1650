"""``kintsugi policy ...``: train a visuomotor policy on a demo dataset; evaluate it in closed loop."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from kintsugi_sim.commands._cli_errors import (fail, one_line_errors, parse_workers, require_dir, require_extra,
                                               require_file)

app = typer.Typer(no_args_is_help=True)


def _overrides(text: Optional[str]) -> dict:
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
    dataset: List[Path] = typer.Option(..., help="LeRobot demonstration dataset folder (repeat to join several)."),
    out: Path = typer.Option(..., help="Output folder (checkpoint/, loss_log.csv, pretrained_model/, manifest)."),
    seed: int = typer.Option(42, help="Training seed."),
    steps: int = typer.Option(4000, help="Optimizer steps."),
    batch_size: int = typer.Option(64, help="Batch size."),
    policy: str = typer.Option("kintsugi_cnn", help="kintsugi_cnn (CPU-sized) | act (lerobot ACT) | smolvla "
                                                    "(lerobot SmolVLA from --pretrained)."),
    config: Optional[str] = typer.Option(None, help='Model config overrides as JSON, e.g. \'{"scene_size": 96}\'.'),
    checkpoint_every: int = typer.Option(250, help="Steps between resumable checkpoints."),
    threads: int = typer.Option(2, help="torch threads."),
    pretrained: Optional[Path] = typer.Option(None, help="--policy smolvla: a local copy of lerobot/smolvla_base "
                                                         "or a Hugging Face cache holding it (never downloaded)."),
) -> None:
    """Behaviour cloning; rerun the same command to resume from the last checkpoint."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi policy train")
    for root in dataset:
        require_dir(root, "--dataset")
        require_file(root / "meta" / "info.json", "--dataset")
    if policy not in ("kintsugi_cnn", "act", "smolvla"):
        fail(f"--policy must be 'kintsugi_cnn', 'act' or 'smolvla', got {policy!r}")
    if steps < 1 or batch_size < 1:
        fail(f"--steps and --batch-size must be >= 1, got {steps}, {batch_size}")
    overrides = _overrides(config)
    if policy == "smolvla":
        overrides = _smolvla_overrides(pretrained, overrides, dataset[0])
    elif pretrained is not None:
        fail(f"--pretrained is only used with --policy smolvla, got --policy {policy}")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.train import TrainingSettings, train_policy

    settings = TrainingSettings(steps=steps, batch_size=batch_size, seed=seed, checkpoint_every=checkpoint_every,
                                threads=threads)
    with one_line_errors("kintsugi policy train"):
        result = train_policy(dataset, out, settings, kind=policy, overrides=overrides, progress=True)
    m = result.manifest
    typer.echo(f"trained {m['optimizer_steps']} steps on {m['episodes']} episodes / {m['frames']} frames in "
               f"{m['wall_time_s']:.0f} s (final loss {m['final_loss']:.4f}); wrote {out}")


@app.command("eval")
def evaluate(
    checkpoint: Path = typer.Option(..., help="Policy folder (pretrained_model/ or a training --out folder)."),
    out: Path = typer.Option(..., help="eval_outcomes parquet to write."),
    episodes: int = typer.Option(64, help="Nominal starts (Protocol B clean), ignored with --snapshots."),
    snapshots: Optional[Path] = typer.Option(None, help="Frozen states instead of nominal starts: a snapshots parquet "
                                             "or a frozen set with snapshot_bytes (Protocol G); each state is "
                                             "restored in its own condition_id's scene."),
    attempts: int = typer.Option(1, help="Attempts per start."),
    eval_seed: int = typer.Option(0, help="Evaluation seed (starts and attempt seeds derive from it)."),
    envs: int = typer.Option(16, help="Slots evaluated together."),
    image_size: Optional[int] = typer.Option(None, help="Render size (default: the training dataset's)."),
    variant: str = typer.Option("V0", help="variant column."),
    training_seed: Optional[int] = typer.Option(None, help="training_seed column (default: from the manifest)."),
    matching: str = typer.Option("none", help="matching column (difficulty | frame_budget | none)."),
    protocol: str = typer.Option("B", help="protocol column (A | B | G)."),
    track: str = typer.Option("clean", help="track column; 'disturbed' applies Protocol B's disturbance "
                                             "schedule (kintsugi_sim.disturbances; nominal starts only)."),
    disturbance_seed: int = typer.Option(0, help="Seed of the disturbed track's push directions."),
    n_action_steps: Optional[int] = typer.Option(None, help="Actions executed per query (default: the policy's)."),
    workers: str = typer.Option("1", help="Worker processes (or 'auto'); the table is the same for any count."),
) -> None:
    """Closed-loop evaluation; writes eval_outcomes and prints k/n."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi policy eval")
    require_dir(checkpoint, "--checkpoint")
    if snapshots is not None:
        require_file(snapshots, "--snapshots")
    if track == "disturbed" and snapshots is not None:
        fail("--track disturbed applies to nominal starts (Protocol B), not to --snapshots")
    if disturbance_seed < 0:
        fail(f"--disturbance-seed must be >= 0, got {disturbance_seed}")
    n_workers = parse_workers(workers)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.load import policy_type

    if policy_type(checkpoint) == "smolvla":
        from kintsugi_sim.policy.smolvla import SMOLVLA_MODULES

        require_extra("smolvla", *SMOLVLA_MODULES, command="kintsugi policy eval (a SmolVLA checkpoint)")
    import torch

    import pandas as pd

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
        size = image_size or _dataset_image_size(manifest)
        seed = training_seed if training_seed is not None else int(manifest.get("seed", 0))
        labels = dict(protocol=protocol, track=track, variant=variant, matching=matching, training_seed=seed)
        disturbances = None
        if track == "disturbed":
            from kintsugi_sim.disturbances import DisturbanceSchedule

            disturbances = DisturbanceSchedule(seed=disturbance_seed)

        def evaluate_group(condition, starts):
            if n_workers == 1:
                return evaluate_policy(policy, starts, image_size=size, num_envs=envs, attempts=attempts,
                                       eval_seed=eval_seed, progress=True, disturbances=disturbances,
                                       condition=condition, **labels)
            from kintsugi_sim.policy.parallel_eval import evaluate_checkpoint_parallel

            return evaluate_checkpoint_parallel(checkpoint, starts, workers=n_workers, image_size=size,
                                                num_envs=envs, attempts=attempts, eval_seed=eval_seed,
                                                n_action_steps=n_action_steps, threads=1, progress=True,
                                                disturbances=disturbances, condition=condition, **labels)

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
        write_table(result.outcomes, out, "eval_outcomes")
    o, s = result.outcomes, result.stats
    typer.echo(f"success {int(o['success'].sum())}/{len(o)}; terminations {o['termination'].value_counts().to_dict()}; "
               f"{s.policy_steps} policy steps in {s.total_s:.0f} s ({s.policy_steps / max(s.total_s, 1e-9):.0f}/s); "
               f"wrote {out}")


def _smolvla_overrides(pretrained: Optional[Path], overrides: dict, dataset: Path) -> dict:
    """Check ``--pretrained`` (files, then the ``smolvla`` extra) before anything large is imported."""
    if pretrained is None:
        fail("--policy smolvla needs --pretrained DIR (a local copy of lerobot/smolvla_base, or a Hugging Face "
             "cache holding it)")
    from kintsugi_sim.policy.smolvla import SMOLVLA_MODULES, find_vlm, resolve_pretrained

    with one_line_errors("kintsugi policy train"):
        folder, base = resolve_pretrained(pretrained)
        find_vlm(str(base.get("vlm_model_name", "")), near=folder)
    require_extra("smolvla", *SMOLVLA_MODULES, command="kintsugi policy train --policy smolvla")
    with one_line_errors(f"kintsugi policy train: {dataset / 'meta' / 'info.json'}"):
        info = json.loads((dataset / "meta" / "info.json").read_text())
        size = int(info["features"]["observation.images.scene"]["shape"][0])
    return {"image_size": size, **overrides, "pretrained": str(folder.resolve())}


def _training_manifest(checkpoint: Path) -> dict:
    from kintsugi_sim.policy.train import MANIFEST_NAME

    for folder in (checkpoint, checkpoint.parent):
        path = folder / MANIFEST_NAME
        if path.is_file():
            return json.loads(path.read_text())
    return {}


def _dataset_image_size(manifest: dict) -> int:
    dataset = (manifest.get("dataset") or "").split(",")[0]
    if dataset and (Path(dataset) / "meta" / "info.json").is_file():
        info = json.loads((Path(dataset) / "meta" / "info.json").read_text())
        return int(info["features"]["observation.images.scene"]["shape"][0])
    fail("--image-size is needed: the training manifest names no readable dataset")


@app.command()
def rollouts(
    checkpoint: Path = typer.Option(..., help="Policy folder (pretrained_model/ or a training --out folder)."),
    batches: int = typer.Option(4, min=1, help="Reset batches (reset_id 0..batches-1)."),
    envs: int = typer.Option(16, min=1, help="Slots per reset batch."),
    seed: int = typer.Option(0, min=0, help="Campaign seed: reset seeds derive from it."),
    checkpoint_every: int = typer.Option(10, min=1, help="Snapshot period k in control steps."),
    keep: str = typer.Option("failed", help="Snapshots to keep: failed | all | none."),
    out_dir: Path = typer.Option(Path("data/vla"), help="Folder for source_episodes / source_traces / snapshots."),
    disturbed: bool = typer.Option(False, help="Run under Protocol B's disturbance schedule (kintsugi_sim.disturbances)."),
    disturbance_seed: int = typer.Option(0, min=0, help="Seed of the disturbed track's push directions."),
    tag: Optional[str] = typer.Option(None, help="Head of the episode IDs (default: from the policy ID)."),
) -> None:
    """Source rollouts of a visuomotor policy: episodes, traces and snapshots exactly as ``sim rollouts``."""
    import os

    require_extra("vla", "lerobot", "torch", command="kintsugi policy rollouts")
    require_dir(checkpoint, "--checkpoint")
    if keep not in ("failed", "all", "none"):
        fail(f"--keep must be failed, all or none, got {keep!r}")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from kintsugi_sim.policy.rollout import policy_source_rollouts
    from kintsugi_sim.rollouts import write_source_rollouts

    with one_line_errors(f"kintsugi policy rollouts {checkpoint}"):
        disturbances = None
        if disturbed:
            from kintsugi_sim.disturbances import DisturbanceSchedule

            disturbances = DisturbanceSchedule(seed=disturbance_seed)
        result = policy_source_rollouts(checkpoint, batches, envs, seed=seed, checkpoint_every=checkpoint_every,
                                        keep=keep, progress=True, disturbances=disturbances, source_tag=tag)
        paths = write_source_rollouts(result, out_dir)
    ep = result.episodes
    typer.echo(f"{len(ep)} episodes, {int((~ep['success']).sum())} failed; {len(result.snapshots)} snapshots; "
               f"wrote {', '.join(str(p) for p in paths.values())}")
