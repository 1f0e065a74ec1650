"""What each unit of the downstream campaign does (the plan is :mod:`kintsugi_stats.downstream.plan`).

``nominal``
    ``kintsugi demos record`` (PPO teacher s42, 100 demos, the V0 data) into the nominal dataset's folder;
``record``
    :func:`kintsugi_sim.recovery.record.record_recovery_demos` from the variant's starts (resumable per
    start inside the unit); its acquisition table and demo manifest are copied to ``out_dir/recovery/``;
``match``
    :func:`kintsugi_stats.training_manifest.build_training_manifests` over the variants' demo manifests
    (or the parent campaign's manifest, relabelled) → ``out_dir/training_manifest.parquet``;
``train``
    :func:`kintsugi_sim.policy.train.train_policy` on the nominal datasets plus the run's recovery demos
    (an episode selection of the variant's dataset) → ``out_dir/policies/<run_id>/``; a killed run resumes
    from its last checkpoint;
``eval``
    Protocol A from the frozen recovery states, Protocol B clean / disturbed nominal starts, Protocol G
    from its frozen set (per condition) → ``out_dir/eval/<run_id>__<kind>.parquet``.

A unit is *done* when its outputs exist; outputs are written atomically, so a campaign killed at any point
continues where it stopped (``kintsugi downstream run`` again) with the same rows — every seed is in the
configuration.  Units never read another unit's partial output.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_sim.disturbances import DisturbanceSchedule
from kintsugi_sim.experts.recording import recording_experts
from kintsugi_sim.policy import training_settings
from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
from kintsugi_sim.policy.evaluate import evaluate_policy, nominal_starts
from kintsugi_sim.policy.frozen_eval import evaluate_frozen_states
from kintsugi_sim.policy.load import load_any_policy
from kintsugi_sim.recovery.record import RecordConfig, record_recovery_demos
from kintsugi_sim.recovery.select import validate_starts
from kintsugi_stats.atomic_io import atomic_replace
from kintsugi_stats.design import design_hash
from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.downstream.evals import EVAL_KINDS
from kintsugi_stats.downstream.plan import Unit, training_runs, unit_done, unit_outputs
from kintsugi_stats.frozen_set import read_frozen_set
from kintsugi_stats.layout import CampaignLayout, DatasetLayout, PolicyFolder
from kintsugi_stats.tables import validate_table
from kintsugi_stats.training_manifest import TrainingSettings, build_training_manifests

__all__ = ["check_design", "run_unit", "DownstreamWorker"]


def _atomic_parquet(table: pd.DataFrame, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_replace(path) as tmp:
        table.to_parquet(tmp, index=False)


def _nominal(unit: Unit, config: DownstreamConfig) -> dict:
    folder = config.layout.dataset(unit.params["name"]).root
    if folder.exists():  # a half-written dataset is never left behind by the exporter; an old one is replaced
        shutil.rmtree(folder)
    command = [sys.executable, "-m", "kintsugi_sim.cli", "demos", "record", "--out", str(folder),
               "--demos", str(config.nominal_demos), "--envs", str(config.nominal_envs), "--seed", str(unit.params["seed"]),
               "--image-size", str(config.image_size)]
    subprocess.run(command, check=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    return {"dataset": str(folder)}


def _record(unit: Unit, config: DownstreamConfig) -> dict:
    variant = unit.params["variant"]
    layout = config.layout
    dataset = layout.dataset(variant)
    if dataset.demo_manifest.exists():
        acquisition = pd.read_parquet(dataset.acquisition)
        manifest = pd.read_parquet(dataset.demo_manifest)
        record_file = dataset.units.recording
        recording = json.loads(record_file.read_text()) if record_file.exists() else {}
    else:
        executed, labels, expert_id = recording_experts(config.record.expert, config.record.noise_std)
        record_config = RecordConfig(attempts=config.record.attempts, seed=config.record.seed,
                                     image_size=config.image_size, hold_steps=config.record.hold_steps,
                                     horizon=config.record.horizon, expert=expert_id)
        starts = validate_starts(pd.read_parquet(config.starts))
        result = record_recovery_demos(starts, config.snapshots, dataset.root, executed, labels, variant=variant,
                                       config=record_config, work_dir=dataset.units.folder, progress=False)
        if result.dataset_root is None:
            raise RuntimeError(f"record {variant}: no start gave a demonstration")
        acquisition, manifest = result.acquisition, result.manifest
        recording = {}
    shipped = layout.demo_manifest(variant)
    if config.parent_manifest is not None:
        # the derived training manifest selects frames by the parent campaign's demo manifest
        parent_demos = _parent_layout(config).demo_manifest(variant)
        if parent_demos.exists():
            _check_reproduced(pd.read_parquet(parent_demos), manifest, variant, parent_demos)
    if shipped.exists():
        # a re-recording on a new machine: the shipped tables stay as they are (they keep the first
        # recording's wall times; this one's total is in the unit log's detail)
        _check_reproduced(pd.read_parquet(shipped), manifest, variant, shipped)
    else:
        _atomic_parquet(acquisition, layout.acquisition(variant))
        _atomic_parquet(manifest, shipped)
    return {"demos": int(len(manifest)), "attempts": int(len(acquisition)),
            "record_wall_time_s": float(acquisition["wall_time_s"].sum()), "recording": recording.get("expert", "")}


#: Demo-manifest columns a re-recording must reproduce exactly for the shipped training manifest to stay valid.
REPRODUCED_COLUMNS = ("demo_id", "start_id", "attempt", "seed", "dataset_episode_index", "n_frames", "sim_steps")


def _parent_layout(config: DownstreamConfig) -> CampaignLayout:
    """The layout of the campaign whose training manifest ``parent_manifest`` is (its folder is the parent's
    ``out_dir``)."""
    return CampaignLayout(Path(config.parent_manifest).parent, config.work)


def _check_reproduced(shipped: pd.DataFrame, recorded: pd.DataFrame, variant: str, shipped_path: Path) -> None:
    """Raise when a re-recorded demo manifest differs from the shipped one (the runs select frames by it)."""
    columns = list(REPRODUCED_COLUMNS)
    a = shipped[columns].sort_values("demo_id").reset_index(drop=True)
    b = recorded[columns].sort_values("demo_id").reset_index(drop=True)
    if a.shape != b.shape or not a.equals(b):
        merged = a.merge(b, on="demo_id", how="outer", suffixes=("_shipped", "_recorded"), indicator=True)
        differs = merged[merged["_merge"] != "both"]["demo_id"].tolist()
        for column in columns[1:]:
            both = merged[merged["_merge"] == "both"]
            differs += both.loc[both[f"{column}_shipped"] != both[f"{column}_recorded"], "demo_id"].tolist()
        raise RuntimeError(f"record {variant}: the re-recorded demo manifest differs from the shipped "
                           f"{shipped_path} ({len(shipped)} vs {len(recorded)} demos; first differing "
                           f"demo_id(s) {sorted(set(differs))[:5]}); the shipped training manifest selects frames by "
                           f"it, so the tables are kept and this dataset must not be used")


def _check_dataset_rows(rows: pd.DataFrame, dataset: Path, run: str) -> None:
    """Raise when the run's manifest rows name dataset episodes that hold other demos than the manifest says."""
    recorded = pd.read_parquet(DatasetLayout(dataset).demo_manifest)
    merged = rows[["demo_id", "dataset_episode_index", "n_frames"]].merge(
        recorded[["demo_id", "dataset_episode_index", "n_frames"]], on="demo_id", how="left",
        suffixes=("", "_dataset"))
    bad = merged[(merged["dataset_episode_index"] != merged["dataset_episode_index_dataset"])
                 | (merged["n_frames"] != merged["n_frames_dataset"])]
    if not bad.empty:
        raise ValueError(f"run {run}: the dataset {dataset} does not hold the manifest's demos at the manifest's "
                         f"episodes (first mismatched demo_id(s) {bad['demo_id'].tolist()[:5]})")


def _derived_manifest(config: DownstreamConfig) -> dict:
    """The match stage of a campaign with a ``parent_manifest``: the parent's rows of each run, relabelled.

    Matching selects demos per (matching, budget, variant) and repeats the selection for every training
    seed, so any one seed's rows are the run's selection; they are checked equal across the parent's seeds
    before they are cross-joined with this campaign's seeds.
    """
    parent = pd.read_parquet(config.parent_manifest)
    runs = list(dict.fromkeys((r["matching"], r["budget"], r["variant"]) for r in training_runs(config)))
    pieces = []
    for matching, budget, variant in runs:
        rows = parent[(parent["matching"] == matching) & np.isclose(parent["budget"], budget)
                      & (parent["variant"] == variant)]
        if rows.empty:
            raise ValueError(f"parent_manifest {config.parent_manifest} has no rows for {variant} {matching} "
                             f"budget {budget:g}")
        by_seed = {int(seed): group.drop(columns="training_seed").reset_index(drop=True)
                   for seed, group in rows.groupby("training_seed")}
        first_seed, first = next(iter(by_seed.items()))
        for seed, group in by_seed.items():
            if not group.equals(first):
                raise ValueError(f"parent_manifest {config.parent_manifest}: {variant} {matching} budget {budget:g} "
                                 f"selects different demos for training seeds {first_seed} and {seed}; a run's "
                                 f"selection must not depend on its seed to be relabelled")
        seeds = pd.DataFrame({"training_seed": [int(s) for s in config.training_seeds]})
        pieces.append(first.merge(seeds, how="cross")[list(rows.columns)])
    table = pd.concat(pieces, ignore_index=True)
    validate_table(table, "training_manifest")
    parent_sources = _parent_layout(config).training_sources
    sources = pd.read_parquet(parent_sources if parent_sources.is_file() else config.source_episodes)
    sources = sources[sources["episode_id"].isin(set(table["source_episode_id"]))].reset_index(drop=True)
    _atomic_parquet(sources, config.layout.training_sources)
    _atomic_parquet(table, config.layout.training_manifest)
    return {"rows": int(len(table)), "runs": int(table.groupby(["matching", "budget", "variant", "training_seed"]).ngroups),
            "parent_manifest": str(config.parent_manifest)}


def _match(unit: Unit, config: DownstreamConfig) -> dict:
    if config.parent_manifest is not None:
        return _derived_manifest(config)
    demos = {v: pd.read_parquet(config.layout.demo_manifest(v)) for v in config.variants}
    nominal_frames = 0
    for name in config.nominal_datasets:
        info = json.loads(config.layout.dataset(name).info.read_text())
        nominal_frames += int(info["total_frames"])
    settings = TrainingSettings(steps=config.train.steps, batch_size=config.train.batch_size, seeds=config.training_seeds,
                                nominal_frames=nominal_frames)
    result = build_training_manifests(demos, settings, budgets=config.budgets, main_budget=config.main_budget,
                                      budget_variants=config.budget_variants)
    table = result.table
    # every demo row keeps the dataset episode it is in, which is how a run selects its frames
    index = pd.concat([d[["demo_id", "dataset_episode_index"]] for d in demos.values()], ignore_index=True)
    table = table.merge(index, on="demo_id", how="left", validate="many_to_one")
    table = table[table["matching"].isin(config.matchings)].reset_index(drop=True)
    validate_table(table, "training_manifest")
    # the source episodes the training demos start from, with their reset seeds, for the leakage audit
    episodes = pd.read_parquet(config.source_episodes)
    sources = episodes[episodes["episode_id"].isin(set(table["source_episode_id"]))].reset_index(drop=True)
    _atomic_parquet(sources, config.layout.training_sources)
    _atomic_parquet(table, config.layout.training_manifest)
    return {"rows": int(len(table)), "runs": int(table.groupby(["matching", "budget", "variant", "training_seed"]).ngroups),
            "nominal_frames": nominal_frames}


def _train(unit: Unit, config: DownstreamConfig) -> dict:
    from kintsugi_sim.policy.train import train_policy

    p = unit.params
    layout = config.layout
    manifest = pd.read_parquet(layout.training_manifest)
    rows = manifest[(manifest["matching"] == p["matching"]) & (manifest["budget"] == p["budget"])
                    & (manifest["variant"] == p["variant"]) & (manifest["training_seed"] == p["training_seed"])]
    if rows.empty:
        raise ValueError(f"training_manifest has no rows for run {p['run_id']}")
    dataset = layout.dataset(p["variant"]).root
    if not layout.dataset(p["variant"]).info.exists():
        raise FileNotFoundError(f"run {p['run_id']}: the {p['variant']} recovery dataset {dataset} is missing; "
                                f"run the record stage first (kintsugi downstream run --stage record)")
    roots = [*config.nominal_dirs(), dataset]
    for root in roots[:-1]:
        if not DatasetLayout(root).info.exists():
            raise FileNotFoundError(f"run {p['run_id']}: the nominal dataset {root} is missing; run the nominal "
                                    f"stage first (kintsugi downstream run --stage nominal)")
    _check_dataset_rows(rows, dataset, p["run_id"])
    settings = training_settings.TrainingSettings(steps=config.train.steps, batch_size=config.train.batch_size,
                                                  seed=int(p["training_seed"]), threads=config.train.threads,
                                                  ema_decay=config.train.ema_decay)
    out_dir = layout.policy(p["run_id"])
    result = train_policy(roots, out_dir, settings, overrides=dict(config.train.model),
                          episodes={str(dataset): rows["dataset_episode_index"].astype(int).tolist()})
    record = {"run_id": p["run_id"], "variant": p["variant"], "matching": p["matching"], "budget": p["budget"],
              "training_seed": int(p["training_seed"]), "demos": int(len(rows)),
              "recovery_frames": int(rows["n_frames"].sum()), "training_frames": int(result.manifest["frames"]),
              "optimizer_steps": int(result.manifest["optimizer_steps"]),
              "train_wall_time_s": float(result.manifest["wall_time_s"]), "campaign_config": config.digest()}
    if config.design_sha256 is not None:
        record["design_hash"] = config.design_sha256

    with atomic_replace(layout.run_record(p["run_id"])) as tmp:
        tmp.write_text(json.dumps(record, indent=2) + "\n")
    # the optimizer state is only needed to resume; the shipped run keeps the final policy and its logs
    shutil.rmtree(PolicyFolder(out_dir).checkpoint, ignore_errors=True)
    return {"train_wall_time_s": float(result.manifest["wall_time_s"]), "frames": int(result.manifest["frames"])}


def _eval(unit: Unit, config: DownstreamConfig) -> dict:
    import torch

    from kintsugi_sim.task.scene import CONTROL_PERIOD_S

    p = unit.params
    folder = Path(p["policy"]) if p["policy"] else config.layout.policy(p["run_id"])
    torch.set_num_threads(1)
    policy = load_any_policy(folder)
    protocol, track = EVAL_KINDS[p["kind"]]
    labels = EvalLabels(protocol=protocol, track=track, variant=p["variant"], matching=p["matching"],
                        training_seed=int(p["training_seed"]))
    started = time.perf_counter()
    if protocol == "B":
        disturbances = None
        if track == "disturbed":
            disturbances = DisturbanceSchedule(seed=config.eval.disturbance_seed)
        settings = EvalSettings(image_size=config.image_size, num_envs=config.eval.envs,
                                eval_seed=config.eval.seed_b, disturbances=disturbances)
        table = evaluate_policy(policy, nominal_starts(config.eval.nominal_episodes, config.eval.seed_b),
                                settings).labelled(labels).outcomes
    else:
        if protocol == "A":  # nominal-scene states; their bytes are in the snapshots table beside the set
            frozen, record = read_frozen_set(config.eval.protocol_a)
            states = (pd.read_parquet(config.eval.protocol_a_snapshots).set_index("state_id")
                      .loc[frozen["state_id"]].reset_index())
            attempts, eval_seed, order = config.eval.attempts_a, config.eval.seed_a, None
        else:  # Protocol G: each state restored in its own clutter–physics condition
            frozen, record = read_frozen_set(config.eval.protocol_g)
            states, order = frozen, record["condition_order"]
            attempts, eval_seed = config.eval.attempts_g, config.eval.seed_g
        settings = EvalSettings(image_size=config.image_size, num_envs=config.eval.envs, attempts=attempts,
                                eval_seed=eval_seed, repeat_attempts=attempts > 1)
        table = evaluate_frozen_states(policy, states, settings, condition_order=order).labelled(labels).outcomes
        table["bin"] = table["start_id"].map(dict(zip(frozen["state_id"], frozen["bin"])))
    table["budget"] = float(p["budget"])
    table["recovery_time_s"] = np.where(table["success"], table["steps"] * CONTROL_PERIOD_S, np.nan)
    if config.design_sha256 is not None:
        table["design_hash"] = config.design_sha256
    validate_table(table, "eval_outcomes")
    _atomic_parquet(table, unit_outputs(unit, config)[0])
    return {"successes": int(table["success"].sum()), "attempts": int(len(table)),
            "eval_wall_time_s": time.perf_counter() - started}


def check_design(config: DownstreamConfig) -> str | None:
    """The design hash every unit records, after checking the design file still has it.

    Returns
    -------
    str or None
        ``config.design_sha256`` (``None`` for a campaign without a design).

    Raises
    ------
    ValueError
        The design file's :func:`~kintsugi_stats.design.design_hash` differs from ``design_sha256``
        (the design was edited after this campaign was configured), or the file is missing.
    """
    if config.design is None:
        return None
    if not Path(config.design).is_file():
        raise FileNotFoundError(f"campaign setting design: no file at {config.design}")
    actual = design_hash(config.design)
    if actual != config.design_sha256:
        raise ValueError(f"campaign setting design_sha256 is {config.design_sha256[:12]}… but {config.design} now "
                         f"hashes to {actual[:12]}…; units run only under the design they were configured for")
    return actual


_STAGE_FUNCTIONS = {"nominal": _nominal, "record": _record, "match": _match, "train": _train, "eval": _eval}


def run_unit(unit: Unit, config: DownstreamConfig) -> dict:
    """Run one unit (skipped when done); returns its log row (``unit_id, stage, status, wall_time_s, …``)."""
    started = time.perf_counter()
    if unit_done(unit, config):
        return {"unit_id": unit.unit_id, "stage": unit.stage, "status": "skipped", "wall_time_s": 0.0, "detail": "{}"}
    design = check_design(config)
    detail = _STAGE_FUNCTIONS[unit.stage](unit, config)
    if design is not None:
        detail["design_hash"] = design
    return {"unit_id": unit.unit_id, "stage": unit.stage, "status": "done",
            "wall_time_s": time.perf_counter() - started, "detail": json.dumps(detail, sort_keys=True)}


@dataclass
class DownstreamWorker:
    """Picklable worker factory for :mod:`kintsugi_sim.executors` (one config per campaign)."""

    config: dict

    def __call__(self):
        config = DownstreamConfig.from_dict(self.config)
        return lambda unit: run_unit(unit, config)
