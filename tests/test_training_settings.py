"""One declaration of a training run's settings: the dataclass, ``kintsugi policy train`` and its help."""

from __future__ import annotations

from dataclasses import fields

import pytest
import typer.main

from kintsugi_sim.commands import policy as policy_commands
from kintsugi_sim.policy.training_settings import TrainingSettings
from kintsugi_stats.protocol import TRAINING_SEEDS
from kintsugi_stats.setting_fields import setting


def test_the_train_command_takes_its_defaults_and_help_from_the_settings():
    command = typer.main.get_command(policy_commands.app).commands["train"]
    options = {p.name: p for p in command.params}
    settings = {f.name: f for f in fields(TrainingSettings)}
    for name in ("seed", "steps", "batch_size", "checkpoint_every", "threads"):
        assert options[name].default == settings[name].default, name
        assert options[name].help == settings[name].metadata["help"], name
    # the default seed is the protocol's first training seed (V0's s42), not a second literal
    assert TrainingSettings().seed == TRAINING_SEEDS[0]


@pytest.mark.parametrize("changes, message", [
    (dict(steps=-1), "TrainingSettings.steps must be an integer >= 0"),
    (dict(batch_size=8.0), "TrainingSettings.batch_size must be an integer >= 1"),
    (dict(seed=-1), "TrainingSettings.seed must be an integer >= 0"),
    (dict(threads=True), "TrainingSettings.threads must be an integer >= 1"),
    (dict(ema_decay=1.0), "TrainingSettings.ema_decay must lie in"),
])
def test_bad_settings_are_named(changes, message):
    with pytest.raises(ValueError, match=message):
        TrainingSettings(**changes)


def test_a_setting_needs_its_meaning():
    with pytest.raises(ValueError, match="meaning"):
        setting(1, "")
    assert setting(list, "Items.", factory=True).default_factory() == []
