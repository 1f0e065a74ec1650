"""Downstream campaigns run under a design: the design hash check, derived training manifests, digests of
older campaigns unchanged, and the shipped stage configs (recipe stage) consistent with the design."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from kintsugi_sim.downstream.units import _derived_manifest, check_design
from kintsugi_stats.design import design_hash, load_design
from kintsugi_stats.downstream.config import DownstreamConfig, load_config
from kintsugi_stats.downstream.plan import plan_units

REPO = Path(__file__).resolve().parents[1]
DOWNSTREAM = REPO / "data" / "downstream"
#: Every shipped campaign with a unit log beside its config (the base campaign and the recipe stage's).
SHIPPED_CAMPAIGNS = sorted(path.parent.relative_to(DOWNSTREAM).as_posix()
                           for path in DOWNSTREAM.glob("**/campaign.json") if path.with_name("units.parquet").is_file())


@pytest.mark.parametrize("campaign", SHIPPED_CAMPAIGNS)
def test_the_shipped_campaigns_keep_the_digest_their_units_recorded(campaign):
    # a running campaign compares its config's digest with the one its units logged ("config" column, the
    # digest at run time): the latest unit ran under the shipped config, so its digest must be unchanged
    folder = DOWNSTREAM / campaign
    log = pd.read_parquet(folder / "units.parquet")
    assert load_config(folder / "campaign.json").digest() == log["config"].iloc[-1]


def test_the_digest_leaves_out_only_the_work_dir_and_unset_optional_settings():
    assert {".", "recipe/baseline", "recipe/ema"} <= set(SHIPPED_CAMPAIGNS)  # the digest test above saw them all
    base = DownstreamConfig()
    assert DownstreamConfig.from_dict(dict(work_dir="/elsewhere")).digest() == base.digest()
    assert DownstreamConfig.from_dict(dict(ema_decay=0.999)).digest() != base.digest()
    assert DownstreamConfig.from_dict(dict(steps=base.train.steps + 1)).digest() != base.digest()


def test_a_unit_refuses_to_run_when_the_design_changed(tmp_path):
    design = tmp_path / "design.json"
    shutil.copy(DOWNSTREAM / "design.json", design)
    config = DownstreamConfig.from_dict(dict(design=str(design), design_sha256=design_hash(design), out_dir=str(tmp_path / "out")))
    assert check_design(config) == design_hash(design)
    edited = json.loads(design.read_text())
    edited["primary"]["alpha"] = 0.1
    design.write_text(json.dumps(edited))
    with pytest.raises(ValueError, match="units run only under the design they were configured for"):
        check_design(config)
    with pytest.raises(ValueError, match="design and design_sha256 go together"):
        DownstreamConfig.from_dict(dict(design=str(design)))


def test_a_derived_manifest_relabels_the_parents_selection(tmp_path):
    parent = pd.read_parquet(DOWNSTREAM / "training_manifest.parquet")
    config = DownstreamConfig.from_dict(dict(variants=("V2", "V3"), matchings=("difficulty",), budgets=(1.0,), budget_variants=(),
                              training_seeds=(7001, 7002), out_dir=str(tmp_path / "out"),
                              parent_manifest=str(DOWNSTREAM / "training_manifest.parquet")))
    detail = _derived_manifest(config)
    table = pd.read_parquet(tmp_path / "out" / "training_manifest.parquet")
    assert detail["runs"] == 4
    for variant in ("V2", "V3"):
        shipped = parent[(parent["variant"] == variant) & (parent["matching"] == "difficulty")
                         & (parent["budget"] == 1.0) & (parent["training_seed"] == 42)]
        for label in (7001, 7002):
            derived = table[(table["variant"] == variant) & (table["training_seed"] == label)]
            assert derived["demo_id"].tolist() == shipped["demo_id"].tolist()
            assert derived["dataset_episode_index"].tolist() == shipped["dataset_episode_index"].tolist()
    sources = pd.read_parquet(tmp_path / "out" / "training_sources.parquet")
    assert set(sources["episode_id"]) == set(table["source_episode_id"])


def test_a_parent_whose_seeds_select_differently_is_refused(tmp_path):
    parent = pd.read_parquet(DOWNSTREAM / "training_manifest.parquet")
    rows = parent[(parent["variant"] == "V3") & (parent["matching"] == "difficulty") & (parent["budget"] == 1.0)]
    drop = rows[rows["training_seed"] == 1234].index[:1]
    broken = tmp_path / "parent" / "training_manifest.parquet"
    broken.parent.mkdir()
    parent.drop(index=drop).to_parquet(broken, index=False)
    config = DownstreamConfig.from_dict(dict(variants=("V3",), matchings=("difficulty",), budgets=(1.0,), budget_variants=(),
                              training_seeds=(7001,), out_dir=str(tmp_path / "out"), parent_manifest=str(broken)))
    with pytest.raises(ValueError, match="selects different demos for training seeds"):
        _derived_manifest(config)


@pytest.mark.parametrize("recipe, ema", [("baseline", None), ("ema", 0.999)])
def test_the_recipe_stage_configs_follow_the_design(recipe, ema):
    config = load_config(DOWNSTREAM / "recipe" / recipe / "campaign.json")
    design = load_design(DOWNSTREAM / "design.json")
    assert config.train.ema_decay == ema
    assert list(config.training_seeds) == design["labels"]["recipe"]
    assert config.variants == (design["recipe"]["variant"],)
    validation = design["start_sets"]["validation"]["A"]
    assert config.eval.protocol_a == validation["frozen_set"] and config.eval.seed_a == validation["eval_seed"]
    assert config.eval.attempts_a == design["evaluation"]["attempts"]["A"]
    units = plan_units(config)
    assert {u.stage for u in units} == {"nominal", "record", "match", "train", "eval"}
    assert [u.unit_id for u in units if u.stage == "eval"] == [
        f"eval/V3_difficulty_b1_s{s}__A_recovery" for s in design["labels"]["recipe"]]
    # the hash the stage ran under is the amendment that named the candidate and the validation set
    adopted = design["recipe"]["adopted"]
    expected = adopted["stage_design_hash"] if adopted else design_hash(DOWNSTREAM / "design.json")
    assert config.design_sha256 == expected


def test_stage_configs_are_derived_from_the_design(tmp_path, monkeypatch):
    import fnmatch

    from kintsugi_sim.downstream.design_stages import block_patterns, campaign_config, recipe_configs

    monkeypatch.chdir(REPO)  # configs name repository-relative paths, as the shipped ones do
    base = load_config("data/downstream/campaign.json")
    for name, config in recipe_configs("data/downstream/design.json", base).items():
        shipped = json.loads((DOWNSTREAM / "recipe" / name / "campaign.json").read_text())
        derived = config.to_dict()
        # a frozen design has a newer hash than the one the stage ran under; every other setting agrees
        assert {k: v for k, v in derived.items() if k != "design_sha256"} == \
            {k: v for k, v in shipped.items() if k != "design_sha256"}
    design = json.loads((DOWNSTREAM / "design.json").read_text())
    if design["recipe"]["adopted"] is None:
        with pytest.raises(ValueError, match="must be frozen before the campaign"):
            campaign_config(DOWNSTREAM / "design.json", base)
        design["recipe"]["adopted"] = {"recipe": "candidate", "settings": design["recipe"]["candidate"]}
        design["start_sets"]["test"]["G"]["sha256"] = "ab" * 32
    frozen = tmp_path / "design.json"
    frozen.write_text(json.dumps(design))
    config = campaign_config(frozen, base)
    assert config.variants == ("V2", "V3") and config.training_seeds == tuple(design["labels"]["campaign"])
    assert (config.eval.attempts_a, config.eval.attempts_g, config.eval.seed_b) == (1, 1, 7203)
    assert config.eval.v0 == ("B_clean",) and config.design_sha256 == design_hash(frozen)
    units = [u.unit_id for u in plan_units(config)]
    block = [u for u in units if any(fnmatch.fnmatchcase(u, p) for p in block_patterns(frozen, 2))]
    labels = design["labels"]["campaign"][6:12]
    trained = sorted(u for u in block if u.startswith("train/"))
    assert trained == sorted(f"train/{v}_difficulty_b1_s{s}" for v in ("V2", "V3") for s in labels)
    assert len([u for u in block if u.startswith("eval/")]) == 2 * 6 * 4  # no V0 unit after block 1
    with pytest.raises(ValueError, match="block must lie in"):
        block_patterns(frozen, 6)


@pytest.mark.parametrize("tamper", [False, True])
def test_a_derived_campaigns_recording_must_reproduce_the_parents_demos(tmp_path, tamper):
    from kintsugi_sim.downstream.units import _record

    manifest = pd.read_parquet(DOWNSTREAM / "recovery" / "V3_demo_manifest.parquet")
    acquisition = pd.read_parquet(DOWNSTREAM / "recovery" / "V3_acquisition.parquet")
    if tamper:  # one demo recorded with another frame count on this machine
        manifest.loc[0, "n_frames"] += 1
    config = DownstreamConfig.from_dict(dict(variants=("V3",), matchings=("difficulty",), budgets=(1.0,), budget_variants=(),
                              training_seeds=(7001,), out_dir=str(tmp_path / "out"), work_dir=str(tmp_path / "work"),
                              parent_manifest=str(DOWNSTREAM / "training_manifest.parquet")))
    dataset = config.dataset_dir("V3")  # a recorded dataset's two tables stand in for the recording
    dataset.mkdir(parents=True)
    manifest.to_parquet(dataset / "demo_manifest.parquet", index=False)
    acquisition.to_parquet(dataset / "acquisition.parquet", index=False)
    unit = next(u for u in plan_units(config) if u.unit_id == "record/V3")
    if tamper:
        with pytest.raises(RuntimeError, match="differs from the shipped"):
            _record(unit, config)
        assert not (tmp_path / "out" / "recovery").exists()
    else:
        assert _record(unit, config)["demos"] == len(manifest)
        assert pd.read_parquet(tmp_path / "out" / "recovery" / "V3_demo_manifest.parquet").equals(manifest)
