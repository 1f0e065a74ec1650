"""Behaviour-cloning training of a visuomotor policy on a demonstration dataset; resumable.

Layout of an output folder ``DIR``:

* ``DIR/checkpoint/`` — the last checkpoint: ``pretrained_model/`` (lerobot ``save_pretrained``) and
  ``training_state.pt`` (optimizer, step, RNG states); replaced atomically (write + rename) every
  ``checkpoint_every`` steps, so a killed run continues from it when the same command is run again;
* ``DIR/loss_log.csv`` — step, loss, motion_loss, gripper_loss, elapsed_s (one row per ``log_every`` steps);
* ``DIR/pretrained_model/`` — the final policy (written once training is complete);
* ``DIR/training_manifest.json`` — episodes, frames, optimizer steps, seed, wall time, dataset hash, config.

Randomness: ``torch.manual_seed(seed)`` (weights, augmentation) and a ``numpy`` generator seeded with
``seed`` (batch indices); both states are checkpointed, so a resumed run draws the same batches.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from kintsugi_sim.policy.checkpoint import dataset_image_size, record_image_size
from kintsugi_sim.policy.data import TrainingData, dataset_hash, episode_selection, load_training_datasets
from kintsugi_sim.policy.smolvla import build_smolvla_policy
from kintsugi_sim.policy.training_settings import TrainingSettings
from kintsugi_stats.cache_dirs import mark_cache_dir
from kintsugi_stats.layout import DatasetLayout, PolicyFolder

__all__ = ["TrainingResult", "train_policy", "build_policy"]

_LOSS_COLUMNS = ["step", "loss", "motion_loss", "gripper_loss", "elapsed_s"]


@dataclass
class TrainingResult:
    """What :func:`train_policy` produced: the policy, the manifest dict and the loss log."""

    policy: object
    manifest: dict
    loss_log: pd.DataFrame
    out_dir: Path


def build_policy(kind: str, data: TrainingData | None, overrides: dict | None = None):
    """A fresh policy of ``kind`` ("kintsugi_cnn", "act" or "smolvla") for the Kintsugi feature layout.

    ``act`` builds lerobot's ACT with its own defaults (a ResNet-18 backbone without pretrained weights,
    offline); it is selectable for users with more compute and is not sized for a 2-core CPU.
    ``smolvla`` builds lerobot's SmolVLA from the local ``smolvla_base`` folder named by
    ``overrides["pretrained"]`` (:func:`kintsugi_sim.policy.smolvla.build_smolvla_policy`; the ``smolvla``
    extra, nothing downloaded).
    """
    overrides = dict(overrides or {})
    if kind == "kintsugi_cnn":
        from kintsugi_sim.policy.config import KintsugiCNNConfig
        from kintsugi_sim.policy.modeling import KintsugiCNNPolicy

        config = KintsugiCNNConfig(device="cpu", **overrides)
        return KintsugiCNNPolicy(config, dataset_stats=None if data is None else data.stats)
    if kind == "act":
        from kintsugi_sim.policy.act import build_act_policy

        return build_act_policy(data, overrides)
    if kind == "smolvla":
        return build_smolvla_policy(data, overrides)
    raise ValueError(f"policy kind must be 'kintsugi_cnn', 'act' or 'smolvla', got {kind!r}")


def _atomic_dir(target: Path, write) -> None:
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    write(tmp)
    old = target.with_name(target.name + ".old")
    if target.exists():
        os.replace(target, old)
    os.replace(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


def _weight_average(policy, decay: float | None):
    """The EMA of ``policy``'s weights and buffers, or ``None`` without a decay."""
    if decay is None:
        return None

    return AveragedModel(policy, multi_avg_fn=get_ema_multi_avg_fn(float(decay)), use_buffers=True)


def _save_checkpoint(out_dir: Path, policy, optimizer, step: int, rng: np.random.Generator, log: list,
                     elapsed: float, identity: dict, average=None) -> None:
    def write(folder: Path) -> None:
        # scratch until the run finishes (then removed): tagged so that report provenance and backups skip it
        mark_cache_dir(folder, "a training run's resumable checkpoint, removed when the run finishes")
        policy.save_pretrained(folder / PolicyFolder.MODEL_DIR)
        state = {"optimizer": optimizer.state_dict(), "step": step, "numpy_rng": rng.bit_generator.state,
                 "torch_rng": torch.get_rng_state(), "loss_log": log, "elapsed_s": elapsed, "identity": identity}
        if average is not None:
            state["weight_average"] = average.state_dict()
        torch.save(state, folder / PolicyFolder(out_dir).training_state.name)

    _atomic_dir(PolicyFolder(out_dir).checkpoint, write)


def _settings_record(settings: TrainingSettings) -> dict:
    """``settings`` as written to the manifest; an unset ``ema_decay`` is left out (older manifests lack it)."""
    record = asdict(settings)
    if record["ema_decay"] is None:
        del record["ema_decay"]
    return record


def train_policy(dataset_root: str | Path | list, out_dir: str | Path, settings: TrainingSettings, kind: str = "kintsugi_cnn",
                 overrides: dict | None = None, progress: bool = False, data: TrainingData | None = None,
                 stop_at_step: int | None = None, time_limit_s: float | None = None,
                 episodes: dict | None = None) -> TrainingResult:
    """Train (or resume training of) a policy; see the module docstring for the output folder.

    ``episodes`` maps a dataset root to the ``episode_index`` values to train on of it (roots it does not
    name are used whole); the selection is part of the run's identity and is written to the manifest.

    ``stop_at_step`` / ``time_limit_s`` end this run early (as if it were killed) after writing a
    checkpoint; running again continues to ``settings.steps``.  The returned manifest then has
    ``"complete": False`` and no final ``pretrained_model/`` is written.

    Raises
    ------
    ValueError
        If ``out_dir`` holds a checkpoint of a different dataset, seed, policy kind or model settings.
    """
    out_dir = Path(out_dir)
    roots = [Path(r) for r in dataset_root] if isinstance(dataset_root, (list, tuple)) else [Path(dataset_root)]
    torch.set_num_threads(int(settings.threads))
    data_digest = dataset_hash(roots[0]) if len(roots) == 1 else ",".join(dataset_hash(r) for r in roots)
    selection = {str(k): episode_selection(v).tolist() for k, v in (episodes or {}).items()}
    torch.manual_seed(settings.seed)
    cfg = build_policy(kind, None, overrides).config  # the probe itself is dropped (SmolVLA is large)
    identity = {"dataset_hash": data_digest, "seed": settings.seed, "kind": kind, "batch_size": settings.batch_size,
                "overrides": json.loads(json.dumps(overrides or {}, default=list))}
    if selection:  # absent when every episode is used, so older checkpoints keep their identity
        identity["episode_selection"] = selection
    if settings.ema_decay is not None:  # likewise absent without weight averaging
        identity["ema_decay"] = float(settings.ema_decay)
    if data is None:
        # A cropped scene (and every ACT / SmolVLA input) is kept at the dataset's resolution; the policy
        # crops and resizes it, as at inference.
        scene_size = None if getattr(cfg, "scene_crop", ()) or kind in ("act", "smolvla") else cfg.scene_size
        wrist_size = None if kind in ("act", "smolvla") else cfg.wrist_size
        data = load_training_datasets(roots, cfg.chunk_size, scene_size, wrist_size, progress=progress,
                                      episodes=selection or None)
    torch.manual_seed(settings.seed)
    policy = build_policy(kind, data, overrides)
    if all(DatasetLayout(root).info.is_file() for root in roots):  # the saved config.json names it

        record_image_size(policy.config, dataset_image_size(roots))
    policy.train()
    base_lr = float(cfg.optimizer_lr if hasattr(cfg, "optimizer_lr") else cfg.lr)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=base_lr, weight_decay=getattr(cfg, "weight_decay", 1e-4))
    rng = np.random.default_rng(settings.seed)
    average = _weight_average(policy, settings.ema_decay)
    step, log, elapsed_before = 0, [], 0.0
    run_folder = PolicyFolder(out_dir)
    state_path = run_folder.training_state
    if state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        if state["identity"] != identity:
            diff = sorted(k for k in set(identity) | set(state["identity"])
                          if state["identity"].get(k) != identity.get(k))
            raise ValueError(f"{state_path}: checkpoint was made with different {', '.join(diff)}; "
                             f"use another --out or delete the folder")
        from safetensors.torch import load_file

        policy.load_state_dict(load_file(run_folder.checkpoint_model.weights))
        optimizer.load_state_dict(state["optimizer"])
        rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        if average is not None:
            average.load_state_dict(state["weight_average"])
        step, log, elapsed_before = int(state["step"]), list(state["loss_log"]), float(state["elapsed_s"])
    started = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=settings.steps, initial=step, desc="train", unit="step")
    n = len(data)
    while step < settings.steps:
        if settings.cosine_decay:
            scale = 0.5 * (1.0 + np.cos(np.pi * step / settings.steps))
            for group in optimizer.param_groups:  # from the configured rate: a resumed run continues the schedule
                group["lr"] = base_lr * scale
        index = torch.from_numpy(rng.integers(0, n, settings.batch_size))
        loss, parts = policy.forward(data.batch(index))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if average is not None:
            average.update_parameters(policy)
        step += 1
        if step % settings.log_every == 0 or step == settings.steps:
            elapsed = elapsed_before + time.perf_counter() - started
            log.append([step, float(loss.detach()), parts.get("motion_loss", np.nan), parts.get("gripper_loss", np.nan),
                        elapsed])
            if bar is not None:
                bar.set_postfix(loss=f"{float(loss):.4f}")
        if bar is not None:
            bar.update(1)
        if step % settings.checkpoint_every == 0 and step < settings.steps:
            _save_checkpoint(out_dir, policy, optimizer, step, rng, log, elapsed_before + time.perf_counter() - started,
                             identity, average)
        out_of_time = time_limit_s is not None and time.perf_counter() - started > time_limit_s
        if step < settings.steps and ((stop_at_step is not None and step >= stop_at_step) or out_of_time):
            break
    if bar is not None:
        bar.close()
    wall = elapsed_before + time.perf_counter() - started
    _save_checkpoint(out_dir, policy, optimizer, step, rng, log, wall, identity, average)
    if step < settings.steps:
        return TrainingResult(policy=policy, manifest={"complete": False, "optimizer_steps": step},
                              loss_log=pd.DataFrame(log, columns=_LOSS_COLUMNS), out_dir=out_dir)
    loss_log = pd.DataFrame(log, columns=_LOSS_COLUMNS)
    loss_log.to_csv(run_folder.loss_log, index=False)
    if average is not None:  # the saved policy is the weight average; the checkpoint keeps the last iterate
        policy.load_state_dict(average.module.state_dict())
    policy.eval()
    _atomic_dir(run_folder.final.folder, lambda final: policy.save_pretrained(final))
    manifest = {"policy_type": kind, "dataset": ",".join(str(r) for r in roots), "dataset_hash": data_digest,
                "episodes": data.episodes, "frames": len(data), "optimizer_steps": step, "seed": settings.seed,
                "batch_size": settings.batch_size, "wall_time_s": round(wall, 2),
                "final_loss": float(loss_log["loss"].iloc[-1]) if len(loss_log) else None,
                "settings": _settings_record(settings), "overrides": identity["overrides"],
                "torch_threads": int(settings.threads), "complete": True}
    if selection:
        manifest["episode_selection"] = selection
    run_folder.training_manifest.write_text(json.dumps(manifest, indent=2))
    return TrainingResult(policy=policy, manifest=manifest, loss_log=loss_log, out_dir=out_dir)
