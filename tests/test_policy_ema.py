"""The weight-average training recipe (``TrainingSettings.ema_decay``): the saved policy is the EMA of the
iterates the plain run visits, a killed EMA run resumes identically, and a checkpoint's recipe is part of its
identity (tiny data)."""

from __future__ import annotations

import functools
import os

import pytest

from kintsugi_stats.cache_dirs import is_cache_dir

pytest.importorskip("lerobot")
pytest.importorskip("mujoco")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
import torch  # noqa: E402
from safetensors.torch import load_file  # noqa: E402

from kintsugi_sim.demos.record import record_demos  # noqa: E402
from kintsugi_sim.demos.settings import DemoRecordingSettings
from kintsugi_sim.experts.scripted import ScriptedExpert  # noqa: E402
from kintsugi_sim.policy.train import train_policy  # noqa: E402
from kintsugi_sim.policy.training_settings import TrainingSettings  # noqa: E402
from kintsugi_stats.tables import write_table  # noqa: E402

TINY = {"scene_size": 32, "wrist_size": 32, "channels": [8, 16], "keypoints": 8, "hidden_dim": 64,
        "chunk_size": 6, "n_action_steps": 3, "lr": 3e-3}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ema") / "ds"
    result = record_demos(functools.partial(ScriptedExpert, noise_std=0.2),
                          functools.partial(ScriptedExpert, noise_std=0.0), 2, root,
                          DemoRecordingSettings(num_envs=2, seed=21, image_size=32, hold_steps=0))
    write_table(result.manifest, root / "demo_manifest.parquet", "demo_manifest")
    return root


def _settings(**changes) -> TrainingSettings:
    values = dict(steps=4, batch_size=8, seed=9, checkpoint_every=1, log_every=1, threads=1, cosine_decay=False)
    return TrainingSettings(**{**values, **changes})


def _weights(folder) -> dict:
    return load_file(folder / "model.safetensors")


def test_saved_policy_is_the_ema_of_the_plain_runs_iterates(dataset, tmp_path):
    # The plain run's iterates theta_1..theta_4, read from its checkpoint after each step (a stopped run
    # resumes identically, so these are the iterates an uninterrupted run visits).
    iterates = []
    for stop in (1, 2, 3):
        train_policy(dataset, tmp_path / "plain", _settings(), overrides=TINY, stop_at_step=stop)
        iterates.append(_weights(tmp_path / "plain" / "checkpoint" / "pretrained_model"))
        # a resumable checkpoint is scratch: tagged, so that report provenance and backups skip it
        assert is_cache_dir(tmp_path / "plain" / "checkpoint")
    train_policy(dataset, tmp_path / "plain", _settings(), overrides=TINY)
    iterates.append(_weights(tmp_path / "plain" / "pretrained_model"))
    train_policy(dataset, tmp_path / "ema", _settings(ema_decay=0.5), overrides=TINY)
    averaged = _weights(tmp_path / "ema" / "pretrained_model")
    last = _weights(tmp_path / "ema" / "checkpoint" / "pretrained_model")
    # closed form of the EMA with decay d = 0.5 started at theta_1: e_4 = d^3 θ1 + d^2 (1-d) θ2 + d (1-d) θ3 + (1-d) θ4
    coefficients = [0.125, 0.125, 0.25, 0.5]
    changed = 0
    for name, value in averaged.items():
        if not value.is_floating_point():
            continue
        expected = sum(c * it[name] for c, it in zip(coefficients, iterates))
        torch.testing.assert_close(value, expected, rtol=1e-4, atol=1e-6, msg=name)
        # the checkpoint keeps the last iterate, which the EMA run shares with the plain one
        torch.testing.assert_close(last[name], iterates[-1][name], rtol=1e-4, atol=1e-6, msg=name)
        changed += int(not torch.allclose(value, iterates[-1][name]))
    assert changed > 0, "the averaged weights equal the last iterate: no averaging happened"


def test_a_stopped_ema_run_resumes_to_the_same_average(dataset, tmp_path):
    settings = _settings(ema_decay=0.8, steps=6, checkpoint_every=3)
    full = train_policy(dataset, tmp_path / "full", settings, overrides=TINY)
    train_policy(dataset, tmp_path / "resumed", settings, overrides=TINY, stop_at_step=3)
    resumed = train_policy(dataset, tmp_path / "resumed", settings, overrides=TINY)
    assert resumed.manifest["settings"]["ema_decay"] == 0.8
    for (name, a), b in zip(full.policy.state_dict().items(), resumed.policy.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=name)


def test_the_recipe_is_part_of_a_checkpoints_identity(dataset, tmp_path):
    train_policy(dataset, tmp_path / "run", _settings(ema_decay=0.9), overrides=TINY, stop_at_step=2)
    with pytest.raises(ValueError, match="different ema_decay"):
        train_policy(dataset, tmp_path / "run", _settings(), overrides=TINY)
    plain = train_policy(dataset, tmp_path / "plain", _settings(steps=1), overrides=TINY)
    assert "ema_decay" not in plain.manifest["settings"]  # older manifests keep their shape


@pytest.mark.parametrize("decay", [0.0, 1.0, -0.1, 1.5])
def test_ema_decay_outside_the_open_unit_interval_is_refused(decay):
    with pytest.raises(ValueError, match="ema_decay"):
        TrainingSettings(ema_decay=decay)
