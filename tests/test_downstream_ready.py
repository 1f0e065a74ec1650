"""A unit is ready when the inputs it declares (kintsugi_stats.downstream.plan.unit_inputs) exist: the same
readiness as the rule the campaign spelled out path by path before, on every unit of the shipped configs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from kintsugi_sim.downstream.campaign import _ready
from kintsugi_stats.downstream.config import DownstreamConfig, load_config
from kintsugi_stats.downstream.plan import Unit, plan_units, unit_inputs

REPO = Path(__file__).resolve().parents[1]
SHIPPED_CONFIGS = sorted((REPO / "data" / "downstream").rglob("campaign.json"))


def _old_ready(unit: Unit, config: DownstreamConfig) -> bool:
    """The readiness rule as the campaign wrote it before the units declared their inputs (kept verbatim)."""
    out, work = Path(config.out_dir), Path(config.work_dir)
    if unit.stage == "match":
        return all((out / "recovery" / f"{v}_demo_manifest.parquet").exists() for v in config.variants)
    if unit.stage == "train":
        datasets = [work / name / "meta" / "info.json" for name in config.nominal_datasets]
        datasets.append(work / unit.params["variant"] / "demo_manifest.parquet")
        return (out / "training_manifest.parquet").exists() and all(p.exists() for p in datasets)
    if unit.stage == "eval" and unit.params["policy"] is None:
        return (out / "policies" / unit.params["run_id"] / "run.json").exists()
    return True


def _candidates(config: DownstreamConfig) -> list[Path]:
    """Every file the old rule looks at, for any unit of the plan."""
    out, work = Path(config.out_dir), Path(config.work_dir)
    paths = [out / "recovery" / f"{v}_demo_manifest.parquet" for v in config.variants]
    paths += [out / "training_manifest.parquet", *(work / v / "demo_manifest.parquet" for v in config.variants)]
    paths += [work / name / "meta" / "info.json" for name in config.nominal_datasets]
    paths += [out / "policies" / u.params["run_id"] / "run.json" for u in plan_units(config) if u.stage == "train"]
    return paths


def test_the_shipped_configs_are_found():
    assert len(SHIPPED_CONFIGS) == 4


@pytest.mark.parametrize("path", SHIPPED_CONFIGS, ids=lambda p: str(p.relative_to(REPO)))
def test_declared_inputs_give_the_old_readiness_on_every_unit(path, tmp_path):
    shipped = load_config(path)
    config = replace(shipped, out_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"))
    units = plan_units(config)
    assert [u.unit_id for u in units] == [u.unit_id for u in plan_units(shipped)]
    candidates = _candidates(config)
    rng = np.random.default_rng(20250101)  # seeded: the subsets are the same on every run
    # nothing, everything, everything but one file (each in turn), and random halves
    subsets = [[], candidates, *([p for p in candidates if p != left] for left in candidates)]
    subsets += [[p for p in candidates if rng.random() < 0.5] for _ in range(20)]
    blocked = ready = 0
    for subset in subsets:
        for p in candidates:
            p.unlink(missing_ok=True)
        for p in subset:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.touch()
        for unit in units:
            expected = _old_ready(unit, config)
            assert _ready(unit, config) == expected, (unit.unit_id, sorted(map(str, subset)))
            ready += expected
            blocked += not expected
    assert ready and blocked  # both outcomes were exercised


def test_only_outputs_of_earlier_stages_are_declared():
    """Each declared input is an output of a unit of an earlier stage of the same plan."""
    from kintsugi_stats.downstream.plan import STAGES, unit_outputs

    for path in SHIPPED_CONFIGS:
        config = load_config(path)
        units = plan_units(config)
        written = {p: u.stage for u in units for p in unit_outputs(u, config)}
        for unit in units:
            for p in unit_inputs(unit, config):
                assert p in written, (unit.unit_id, p)
                assert STAGES.index(written[p]) < STAGES.index(unit.stage), (unit.unit_id, p)
