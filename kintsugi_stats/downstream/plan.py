"""The downstream campaign's plan: its units, their run IDs and the files each one writes.

A :class:`~kintsugi_stats.downstream.config.DownstreamConfig` decides every unit; nothing here runs one
(the simulator executes them, ``kintsugi_sim.downstream.units``).  Stages, in order; a unit of one stage
needs the finished units of the stages before it:

``nominal``
    one unit per nominal dataset → ``work_dir/<name>/`` (a LeRobot dataset);
``record``
    one unit per variant → the variant's dataset under ``work_dir`` and its acquisition table and demo
    manifest under ``out_dir/recovery/``;
``match``
    one unit → ``out_dir/training_manifest.parquet``;
``train``
    one unit per run (matching, budget, variant, training seed) → ``out_dir/policies/<run_id>/``, whose
    ``run.json`` is written last;
``eval``
    one unit per (policy, eval kind) → ``out_dir/eval/<run_id>__<kind>.parquet``; V0's three policies
    (:data:`~kintsugi_stats.downstream.config.V0_POLICIES`) get their evaluations here too.

A unit is *done* when its outputs exist (:func:`unit_done`) and *ready* when its inputs, the outputs of
earlier units it reads (:func:`unit_inputs`), exist.  Every path is named by the campaign's
:class:`~kintsugi_stats.layout.CampaignLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from kintsugi_stats.downstream.config import V0_POLICIES, DownstreamConfig
from kintsugi_stats.layout import run_id
from kintsugi_stats.table_specs import CAMPAIGN_STAGES

__all__ = ["STAGES", "Unit", "training_runs", "plan_units", "unit_inputs", "unit_outputs", "unit_done",
           "shipped_done"]

#: Stages of the campaign, in order (the unit log's ``stage`` values, :mod:`kintsugi_stats.table_specs`).
STAGES = CAMPAIGN_STAGES


@dataclass(frozen=True)
class Unit:
    """One unit of work: its stage, a unique ID, and the parameters its stage needs."""

    stage: str
    unit_id: str
    params: dict = field(default_factory=dict)


def training_runs(config: DownstreamConfig) -> list[dict]:
    """Every training run of the campaign, in plan order.

    Every variant and matching at the main budget; the other budgets for ``budget_variants`` under
    difficulty matching only.

    Returns
    -------
    list of dict
        ``variant, matching, budget, training_seed, main`` (whether ``budget`` is the main budget) and
        ``run_id`` of each run.
    """
    runs = []
    for matching in config.matchings:
        for budget in sorted(float(b) for b in config.budgets):
            main = budget == float(config.main_budget)
            if not main and matching != "difficulty":
                continue
            for variant in (config.variants if main else config.budget_variants):
                for seed in config.training_seeds:
                    runs.append(dict(variant=variant, matching=matching, budget=budget, training_seed=int(seed),
                                     main=main, run_id=run_id(variant, matching, budget, seed)))
    return runs


def plan_units(config: DownstreamConfig) -> list[Unit]:
    """Every unit of the campaign, in stage order (see the module docstring)."""
    units = [Unit("nominal", f"nominal/{name}", {"name": name, "seed": int(seed)})
             for name, seed in config.nominal_datasets.items()]
    units += [Unit("record", f"record/{v}", {"variant": v}) for v in config.variants]
    units.append(Unit("match", "match", {}))
    runs = training_runs(config)
    units += [Unit("train", f"train/{r['run_id']}", r) for r in runs]
    for r in runs:
        kinds = config.eval.main if r["main"] else config.eval.budget
        for kind in kinds:
            allowed = config.eval.main_matchings.get(kind) if r["main"] else None
            if allowed is not None and r["matching"] not in allowed:
                continue
            units.append(Unit("eval", f"eval/{r['run_id']}__{kind}", {**r, "kind": kind, "policy": None}))
    for seed, folder in sorted(V0_POLICIES.items()):
        rid = run_id("V0", "none", 0.0, seed)
        for kind in config.eval.v0:
            units.append(Unit("eval", f"eval/{rid}__{kind}", dict(variant="V0", matching="none", budget=0.0,
                                                                  training_seed=seed, main=True, run_id=rid,
                                                                  kind=kind, policy=folder)))
    return units


def unit_outputs(unit: Unit, config: DownstreamConfig) -> list[Path]:
    """The files ``unit`` writes; a record unit's first two are the shipped ones, the third is in ``work_dir``."""
    layout = config.layout
    if unit.stage == "nominal":
        return [layout.dataset(unit.params["name"]).info]
    if unit.stage == "record":
        v = unit.params["variant"]
        return [layout.acquisition(v), layout.demo_manifest(v), layout.dataset(v).demo_manifest]
    if unit.stage == "match":
        return [layout.training_manifest]
    if unit.stage == "train":
        return [layout.run_record(unit.params["run_id"])]
    return [layout.eval_table(unit.params["run_id"], unit.params["kind"])]


def unit_inputs(unit: Unit, config: DownstreamConfig) -> list[Path]:
    """The outputs of earlier units that ``unit`` reads: it is ready to run once they all exist.

    Inputs from outside the campaign (the recovery starts, the frozen sets, a V0 policy) are not listed:
    they are checked when the unit runs, and a missing one fails it with its path named.

    Returns
    -------
    list of pathlib.Path
        ``match``: every variant's shipped demo manifest; ``train``: the training manifest, every nominal
        dataset's ``meta/info.json`` and the run's recovery dataset's demo manifest; ``eval`` of a trained
        run: its ``run.json``; nothing for the other units.
    """
    layout = config.layout
    if unit.stage == "match":
        return [layout.demo_manifest(v) for v in config.variants]
    if unit.stage == "train":
        return [layout.training_manifest, *(layout.dataset(name).info for name in config.nominal_datasets),
                layout.dataset(unit.params["variant"]).demo_manifest]
    if unit.stage == "eval" and unit.params["policy"] is None:
        return [layout.run_record(unit.params["run_id"])]
    return []


def unit_done(unit: Unit, config: DownstreamConfig) -> bool:
    """Whether every output of ``unit`` exists."""
    return all(p.exists() for p in unit_outputs(unit, config))


def shipped_done(unit: Unit, config: DownstreamConfig) -> bool:
    """Whether the unit's *shipped* outputs exist (a record unit whose dataset is gone on a new machine
    still counts as shipped: only the training runs that still need its frames must re-record it)."""
    paths = unit_outputs(unit, config)
    if unit.stage == "record":
        paths = paths[:2]
    return all(p.exists() for p in paths)
