"""A command's option checks are its settings dataclass's checks: one rule, the flag named in the error.

Runs on the core install: every refusal here happens before the simulator or torch would be imported
(``require_extra`` is bypassed so the settings are reached without the extras).
"""

from __future__ import annotations

import json
from dataclasses import fields

import pytest
import typer.main
from typer.testing import CliRunner

from kintsugi_sim.cli import app
from kintsugi_sim.commands import demos as demos_commands
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_stats.downstream.config import DownstreamConfig, RecordingSettings
from kintsugi_stats.protocol import IMAGE_SIZE

runner = CliRunner()


@pytest.fixture(autouse=True)
def _extras_present(monkeypatch):
    for module in ("demos", "policy", "recovery"):
        monkeypatch.setattr(f"kintsugi_sim.commands.{module}.require_extra", lambda *a, **k: None)


def _error_line(args) -> str:
    result = runner.invoke(app, args)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


@pytest.fixture
def dataset(tmp_path):
    folder = tmp_path / "demos"
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text("{}")
    return folder


@pytest.fixture
def checkpoint(tmp_path):
    folder = tmp_path / "policy"
    folder.mkdir()
    views = {key: {"type": "VISUAL", "shape": [3, 32, 32]}
             for key in ("observation.images.scene", "observation.images.wrist")}
    (folder / "config.json").write_text(json.dumps({"type": "kintsugi_cnn", "input_features": views}))
    return folder


@pytest.mark.parametrize("extra, needles", [
    (["--envs", "0"], ["--envs must be an integer >= 1, got 0"]),
    (["--hold-steps", "-1"], ["--hold-steps must be an integer >= 0, got -1"]),
    (["--seed", "-3"], ["--seed must be an integer >= 0"]),
    (["--noise-std", "-0.5"], ["--noise-std must be >= 0", "-0.5"]),
    (["--expert", "human"], ["--expert must be 'scripted' or 'ppo'", "human"]),
])
def test_demos_record_refuses_by_flag(tmp_path, extra, needles):
    line = _error_line(["demos", "record", "--out", str(tmp_path / "new"), *extra])
    for needle in needles:
        assert needle in line, line
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("extra, needle", [
    (["--steps", "-1"], "--steps must be an integer >= 0, got -1"),
    (["--batch-size", "0"], "--batch-size must be an integer >= 1, got 0"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be an integer >= 1"),
    (["--threads", "0"], "--threads must be an integer >= 1"),
])
def test_policy_train_refuses_by_flag(tmp_path, dataset, extra, needle):
    line = _error_line(["policy", "train", "--dataset", str(dataset), "--out", str(tmp_path / "run"), *extra])
    assert needle in line, line
    assert "TrainingSettings" not in line


@pytest.mark.parametrize("extra, needles", [
    (["--envs", "0"], ["--envs must be an integer >= 1, got 0"]),
    (["--eval-seed", "-1"], ["--eval-seed must be an integer >= 0"]),
    # the one rule of repeated attempts (EvalSettings), with both flags named
    (["--attempts", "2"], ["--attempts is 2", "--repeat-attempts"]),
])
def test_policy_eval_refuses_by_flag(tmp_path, checkpoint, extra, needles):
    out = tmp_path / "eval.parquet"
    line = _error_line(["policy", "eval", "--checkpoint", str(checkpoint), "--out", str(out), *extra])
    for needle in needles:
        assert needle in line, line
    assert "EvalSettings" not in line and not out.exists()


@pytest.mark.parametrize("extra, needle", [
    (["--attempts", "0"], "--attempts must be an integer >= 1, got 0"),
    (["--horizon", "0"], "--horizon must be an integer >= 1"),
    (["--hold-steps", "-2"], "--hold-steps must be an integer >= 0"),
    (["--noise-std", "-1"], "--noise-std must be >= 0"),
])
def test_recovery_record_refuses_by_flag(tmp_path, extra, needle):
    starts, snapshots = tmp_path / "starts.parquet", tmp_path / "snapshots.parquet"
    starts.write_bytes(b"")
    snapshots.write_bytes(b"")
    line = _error_line(["recovery", "record", "--starts", str(starts), "--variant", "V3", "--out",
                        str(tmp_path / "ds"), "--snapshots", str(snapshots), "--expert", "scripted", *extra])
    assert needle in line, line
    assert "record." not in line


def test_demos_record_takes_its_defaults_and_help_from_the_settings():
    command = typer.main.get_command(demos_commands.app).commands["record"]
    options = {p.name: p for p in command.params}
    settings = {f.name: f for f in fields(DemoRecordingSettings)}
    for option, name in (("envs", "num_envs"), ("seed", "seed"), ("image_size", "image_size"),
                         ("hold_steps", "hold_steps"), ("variant", "variant")):
        assert options[option].default == settings[name].default, option
        assert options[option].help == settings[name].metadata["help"], option
    noise = {f.name: f for f in fields(RecordingSettings)}["noise_std"]
    assert (options["noise_std"].default, options["noise_std"].help) == (noise.default, noise.metadata["help"])
    # nominal demonstrations are rendered at the campaign's size, the one the recovery data use
    assert DemoRecordingSettings().image_size == DownstreamConfig().image_size == IMAGE_SIZE


def test_demo_settings_refuse_bad_values_by_name():
    for bad, message in ((dict(num_envs=0), "DemoRecordingSettings.num_envs must be an integer >= 1"),
                         (dict(image_size=64.0), "DemoRecordingSettings.image_size must be an integer >= 1"),
                         (dict(hold_steps=-1), "DemoRecordingSettings.hold_steps must be an integer >= 0"),
                         (dict(variant=""), "DemoRecordingSettings.variant must be a non-empty string")):
        with pytest.raises(ValueError, match=message):
            DemoRecordingSettings(**bad)


@pytest.mark.parametrize("command", [["sim", "rollouts"], ["policy", "rollouts", "--checkpoint", "nowhere"]])
@pytest.mark.parametrize("extra, needle", [
    (["--batches", "0"], "--batches must be an integer >= 1, got 0"),
    (["--envs", "0"], "--envs must be an integer >= 1, got 0"),
    (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be an integer >= 1"),
])
def test_rollout_commands_refuse_by_flag(tmp_path, command, extra, needle):
    line = _error_line([*command, "--out-dir", str(tmp_path / "r"), *extra])
    assert needle in line and "RolloutSettings" not in line, line
    assert not (tmp_path / "r").exists()


def test_both_rollout_commands_take_their_options_from_the_rollout_settings():
    from kintsugi_sim.commands import policy as policy_commands
    from kintsugi_sim.commands import sim as sim_commands
    from kintsugi_sim.commands._source_options import KeepSnapshots
    from kintsugi_sim.rollout_settings import KEEP_CHOICES, RolloutSettings
    from kintsugi_stats.protocol import CHECKPOINT_EVERY

    settings = {f.name: f for f in fields(RolloutSettings)}
    for group in (sim_commands.app, policy_commands.app):
        options = {p.name: p for p in typer.main.get_command(group).commands["rollouts"].params}
        for option, name in (("batches", "num_batches"), ("envs", "num_envs"), ("seed", "campaign_seed"),
                             ("checkpoint_every", "checkpoint_every"), ("keep", "keep")):
            default = options[option].default
            assert getattr(default, "value", default) == settings[name].default, option
            assert options[option].help == settings[name].metadata["help"], option
    assert tuple(k.value for k in KeepSnapshots) == KEEP_CHOICES
    assert RolloutSettings().checkpoint_every == CHECKPOINT_EVERY
    assert RolloutSettings(num_batches=3, num_envs=5).episodes == 15
    for bad, message in ((dict(num_batches=1.0), "RolloutSettings.num_batches must be an integer >= 1"),
                         (dict(keep="some"), "RolloutSettings.keep must be one of")):
        with pytest.raises(ValueError, match=message):
            RolloutSettings(**bad)


def test_the_disturbance_seed_is_one_option_with_one_check(tmp_path, checkpoint):
    from kintsugi_sim.commands import policy as policy_commands
    from kintsugi_sim.commands import sim as sim_commands
    from kintsugi_sim.disturbances import DisturbanceSchedule

    seed_field = {f.name: f for f in fields(DisturbanceSchedule)}["seed"]
    for group, command in ((sim_commands.app, "rollouts"), (policy_commands.app, "rollouts"),
                           (policy_commands.app, "eval")):
        option = {p.name: p for p in typer.main.get_command(group).commands[command].params}["disturbance_seed"]
        assert (option.default, option.help) == (seed_field.default, seed_field.metadata["help"]), command
    for args in (["sim", "rollouts", "--out-dir", str(tmp_path / "r")],
                 ["policy", "rollouts", "--checkpoint", str(checkpoint), "--out-dir", str(tmp_path / "r")],
                 ["policy", "eval", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "e.parquet")]):
        line = _error_line([*args, "--disturbance-seed", "-1"])
        assert "--disturbance-seed must be an integer >= 0, got -1" in line, line
