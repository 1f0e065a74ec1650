"""The campaign config: nested groups, the flat campaign-file form, digests unchanged, defaults written once."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pandas as pd
import pytest
import typer.main

from kintsugi_sim.commands import recovery as recovery_commands
from kintsugi_sim.recovery.record import RecordConfig
from kintsugi_stats.downstream.config import (
    _FILE_ORDER,
    FILE_KEYS,
    GROUPS,
    DownstreamConfig,
    EvaluationSettings,
    RecordingSettings,
    TrainingRunSettings,
    load_config,
)

REPO = Path(__file__).resolve().parents[1]
CAMPAIGNS = sorted((REPO / "data" / "downstream").glob("**/campaign.json"))


def test_every_setting_has_one_place_in_the_file_order():
    own = {f.name for f in fields(DownstreamConfig)} - set(GROUPS)
    assert len(_FILE_ORDER) == len(set(_FILE_ORDER))
    assert set(_FILE_ORDER) == own | set(FILE_KEYS)
    grouped = {(group, f.name) for group, cls in GROUPS.items() for f in fields(cls)}
    assert set(FILE_KEYS.values()) == grouped


@pytest.mark.parametrize("path", CAMPAIGNS, ids=lambda p: str(p.relative_to(REPO)))
def test_shipped_campaign_files_keep_the_digests_their_units_recorded(path):
    # the unit log was written by the flat config of earlier code: its digests are the independent reference
    assert CAMPAIGNS, "no shipped campaign files"
    log = pd.read_parquet(path.with_name("units.parquet"))
    assert load_config(path).digest() == log["config"].iloc[-1]


def test_the_default_digest_is_the_one_the_first_campaign_recorded():
    # data/downstream/units.parquet holds rows run with the defaults before any setting was grouped
    assert DownstreamConfig().digest() in set(pd.read_parquet(REPO / "data/downstream/units.parquet")["config"])


def test_flat_and_nested_forms_give_the_same_config():
    flat = {"steps": 5, "record_attempts": 2, "eval_seed_a": 11, "variants": ["V2"], "budget_variants": []}
    nested = {"train": {"steps": 5}, "record": {"attempts": 2}, "eval": {"seed_a": 11}, "variants": ["V2"],
              "budget_variants": []}
    config = DownstreamConfig.from_dict(flat)
    assert config == DownstreamConfig.from_dict(nested)
    assert (config.train.steps, config.record.attempts, config.eval.seed_a) == (5, 2, 11)
    assert DownstreamConfig.from_dict(config.to_dict()) == config
    assert list(config.to_dict()) == list(_FILE_ORDER)


def test_with_settings_changes_one_setting_and_the_digest():
    base = DownstreamConfig()
    changed = base.with_settings(steps=base.train.steps + 1)
    assert changed.train.steps == base.train.steps + 1
    assert changed.digest() != base.digest()
    assert changed.with_settings(steps=base.train.steps) == base
    assert base.with_settings(work_dir="/elsewhere").digest() == base.digest()


@pytest.mark.parametrize("values, named", [({"stepz": 3}, "stepz"), ({"train": {"stepz": 3}}, "train.stepz")])
def test_unknown_settings_are_named(values, named):
    with pytest.raises(ValueError, match=f"unknown campaign setting.*{named}"):
        DownstreamConfig.from_dict(values)


def test_load_config_names_the_file_with_an_unknown_setting(tmp_path):
    path = tmp_path / "campaign.json"
    path.write_text('{"stepz": 3}')
    with pytest.raises(ValueError, match=r"campaign.json: unknown campaign setting\(s\) \['stepz'\]"):
        load_config(path)


@pytest.mark.parametrize("make, named", [
    (lambda: RecordingSettings(expert="teacher"), "record.expert"),
    (lambda: RecordingSettings(noise_std=-0.1), "record.noise_std"),
    (lambda: RecordingSettings(attempts=0), "record.attempts"),
    (lambda: TrainingRunSettings(ema_decay=1.0), "train.ema_decay"),
    (lambda: TrainingRunSettings(batch_size=0), "train.batch_size"),
    (lambda: EvaluationSettings(main=("A_recovery", "Z")), "eval.main"),
    (lambda: EvaluationSettings(envs=0), "eval.envs"),
])
def test_group_settings_name_a_bad_value(make, named):
    with pytest.raises(ValueError, match=named.replace(".", r"\.")):
        make()


def test_a_group_must_be_its_settings_class():
    with pytest.raises(TypeError, match="record must be a RecordingSettings"):
        DownstreamConfig(record={"attempts": 2})


def test_the_record_command_and_record_config_take_the_campaign_defaults():
    command = typer.main.get_command(recovery_commands.app).commands["record"]
    defaults = {p.name: p.default for p in command.params}
    recording = RecordingSettings()
    for name in ("expert", "noise_std", "attempts", "seed", "hold_steps", "horizon"):
        assert defaults[name] == getattr(recording, name), name
    assert defaults["image_size"] == DownstreamConfig().image_size
    helps = {p.name: p.help for p in command.params}
    assert helps["attempts"] == RecordingSettings.__dataclass_fields__["attempts"].metadata["help"]
    record = RecordConfig()
    assert (record.attempts, record.seed, record.hold_steps, record.horizon, record.image_size) == (
        recording.attempts, recording.seed, recording.hold_steps, recording.horizon, DownstreamConfig().image_size)
