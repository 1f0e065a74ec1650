"""SmolVLA behind ``kintsugi policy train --policy smolvla --pretrained DIR``: the offline error paths through
the CLI (missing DIR, DIR without the expected files, missing ``transformers``: one line, exit 2, nothing
written), the Hugging Face cache layout, and — only where ``transformers`` is installed (the ``smolvla``
extra) — a tiny-config SmolVLA built from a tiny local "smolvla_base": weights loaded, loss, action chunks,
save/load round trip and the training loop."""

from __future__ import annotations

import importlib.util
import json
import os

import numpy as np
import pytest

pytest.importorskip("lerobot")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
import torch  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from kintsugi_sim.cli import app  # noqa: E402

VLM_NAME = "HuggingFaceTB/SmolVLM2-tiny"
HAS_TRANSFORMERS = importlib.util.find_spec("transformers") is not None and importlib.util.find_spec("num2words")


def _dataset(tmp_path, size: int = 32):
    root = tmp_path / "ds"
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(
        {"features": {"observation.images.scene": {"shape": [size, size, 3]}}}))
    return root


def _fake_pretrained(tmp_path, *, with_vlm: bool = True):
    """A folder shaped like lerobot/smolvla_base (file checks only: the weights file is not read)."""
    base = tmp_path / "smolvla_base"
    base.mkdir()
    (base / "config.json").write_text(json.dumps({"type": "smolvla", "vlm_model_name": VLM_NAME}))
    (base / "model.safetensors").write_bytes(b"")
    if with_vlm:
        vlm = tmp_path / "SmolVLM2-tiny"
        vlm.mkdir()
        for name in ("config.json", "tokenizer.json", "processor_config.json"):
            (vlm / name).write_text("{}")
    return base


def _train(tmp_path, *extra):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["policy", "train", "--dataset", str(_dataset(tmp_path)), "--out", str(out),
                                      "--policy", "smolvla", "--steps", "2", *extra])
    return result, out


def _one_line_exit_2(result, out, *needles):
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), result.output
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not out.exists()


@pytest.fixture
def isolated_hf_cache(tmp_path, monkeypatch):
    """No real Hugging Face cache can satisfy a lookup by accident."""
    monkeypatch.setenv("HF_HOME", str(tmp_path / "no_hf_home"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("HUGGINGFACE_HUB_CACHE", raising=False)


def test_missing_pretrained_dir_names_it(tmp_path, isolated_hf_cache):
    missing = tmp_path / "no_such_smolvla"
    result, out = _train(tmp_path, "--pretrained", str(missing))
    _one_line_exit_2(result, out, "--pretrained", str(missing))
    result, out = _train(tmp_path)  # --policy smolvla without --pretrained
    _one_line_exit_2(result, out, "--pretrained")


def test_pretrained_dir_without_expected_files(tmp_path, isolated_hf_cache):
    empty = tmp_path / "empty"
    empty.mkdir()
    result, out = _train(tmp_path, "--pretrained", str(empty))
    _one_line_exit_2(result, out, str(empty), "config.json", "lerobot/smolvla_base")

    base = _fake_pretrained(tmp_path)
    (base / "model.safetensors").unlink()
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, str(base / "model.safetensors"))

    (base / "model.safetensors").write_bytes(b"")
    (base / "config.json").write_text(json.dumps({"type": "act"}))
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, str(base / "config.json"), "field 'type' is 'act'")

    (base / "config.json").write_text("{not json")
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, str(base / "config.json"), "malformed JSON")


def test_missing_vlm_files_name_the_vlm_and_where_it_looked(tmp_path, isolated_hf_cache):
    base = _fake_pretrained(tmp_path, with_vlm=False)
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, VLM_NAME, str(tmp_path / "SmolVLM2-tiny"))
    vlm = tmp_path / "SmolVLM2-tiny"
    vlm.mkdir()
    (vlm / "config.json").write_text("{}")  # no tokenizer / processor files: still not a usable VLM folder
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, VLM_NAME)


def test_missing_transformers_names_the_extra(tmp_path, monkeypatch, isolated_hf_cache):
    from kintsugi_sim.commands import _cli_errors

    real = _cli_errors._find_spec
    monkeypatch.setattr(_cli_errors, "_find_spec", lambda m: None if m == "transformers" else real(m))
    base = _fake_pretrained(tmp_path)
    result, out = _train(tmp_path, "--pretrained", str(base))
    _one_line_exit_2(result, out, "transformers", "'smolvla' extra", 'pip install -e ".[smolvla]"')


def test_eval_of_a_smolvla_checkpoint_checks_the_extra_and_the_vlm(tmp_path, monkeypatch):
    from kintsugi_sim.commands import _cli_errors
    from kintsugi_sim.policy.load import load_any_policy

    folder = tmp_path / "saved"
    folder.mkdir()
    features = {"input_features": {"observation.images.scene": {"type": "VISUAL", "shape": [3, 32, 32]},
                                   "observation.images.wrist": {"type": "VISUAL", "shape": [3, 32, 32]},
                                   "observation.state": {"type": "STATE", "shape": [8]}},
                "output_features": {"action": {"type": "ACTION", "shape": [7]}}}
    (folder / "config.json").write_text(json.dumps({"type": "smolvla", "vlm_model_name": str(tmp_path / "gone"),
                                                    **features}))
    (folder / "model.safetensors").write_bytes(b"")
    # the VLM folder named in config.json is checked before transformers is imported
    with pytest.raises(FileNotFoundError, match="field 'vlm_model_name'"):
        load_any_policy(folder)
    real = _cli_errors._find_spec
    monkeypatch.setattr(_cli_errors, "_find_spec", lambda m: None if m == "transformers" else real(m))
    out = tmp_path / "e.parquet"
    result = CliRunner().invoke(app, ["policy", "eval", "--checkpoint", str(folder), "--out", str(out),
                                      "--image-size", "32"])
    _one_line_exit_2(result, out, "SmolVLA", "'smolvla' extra")


def test_pretrained_only_with_smolvla(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["policy", "train", "--dataset", str(_dataset(tmp_path)), "--out", str(out),
                                      "--pretrained", str(tmp_path)])
    _one_line_exit_2(result, out, "--pretrained is only used with --policy smolvla")


def test_hugging_face_cache_layout_resolves(tmp_path, monkeypatch):
    from kintsugi_sim.policy.smolvla import find_vlm, resolve_pretrained

    cache = tmp_path / "hf"
    repo = cache / "hub" / "models--lerobot--smolvla_base"
    old, new = repo / "snapshots" / "aaa", repo / "snapshots" / "bbb"
    for folder in (old, new):
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps({"type": "smolvla", "vlm_model_name": VLM_NAME,
                                                        "rev": folder.name}))
        (folder / "model.safetensors").write_bytes(b"")
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("aaa\n")  # refs/main wins over the newest snapshot
    folder, config = resolve_pretrained(cache)
    assert folder == old and config["rev"] == "aaa"
    vlm = cache / "hub" / "models--HuggingFaceTB--SmolVLM2-tiny" / "snapshots" / "ccc"
    vlm.mkdir(parents=True)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "elsewhere"))
    with pytest.raises(FileNotFoundError, match="SmolVLM2-tiny"):
        find_vlm(VLM_NAME, near=folder)  # the snapshot lacks config / tokenizer / processor files
    for name in ("config.json", "tokenizer_config.json", "preprocessor_config.json"):
        (vlm / name).write_text("{}")
    assert find_vlm(VLM_NAME, near=folder) == vlm.resolve()


# --------------------------------------------------------------------------- tiny SmolVLA (needs the extra)


def _tiny_smolvla_base(root):
    """A tiny VLM (config + word-level tokenizer + processor) and a tiny "smolvla_base" trained on nothing."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import (
        PreTrainedTokenizerFast,
        SmolVLMConfig,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    from kintsugi_sim.demos.features import TASK_INSTRUCTION

    special = ["<unk>", "<pad>", "<image>", "<fake_token_around_image>", "<global-img>", "<end_of_utterance>",
               "<video>"]
    words = special + sorted(set(TASK_INSTRUCTION.split()))
    backend = Tokenizer(models.WordLevel({w: i for i, w in enumerate(words)}, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.Whitespace()
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend, unk_token="<unk>", pad_token="<pad>", additional_special_tokens=special[2:],
        extra_special_tokens={"image_token": "<image>", "fake_image_token": "<fake_token_around_image>",
                              "global_image_token": "<global-img>", "end_of_utterance_token": "<end_of_utterance>",
                              "video_token": "<video>"})
    vlm = root / "SmolVLM2-tiny"
    SmolVLMProcessor(image_processor=SmolVLMImageProcessor(), tokenizer=tokenizer,
                     video_processor=SmolVLMVideoProcessor(), image_seq_len=1).save_pretrained(vlm)
    SmolVLMConfig(text_config={"model_type": "llama", "hidden_size": 64, "intermediate_size": 128,
                               "num_hidden_layers": 2, "num_attention_heads": 4, "num_key_value_heads": 2,
                               "head_dim": 16, "vocab_size": len(words)},
                  vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                                 "num_attention_heads": 2, "image_size": 32, "patch_size": 8},
                  scale_factor=2, image_token_id=2).save_pretrained(vlm)
    # SO-100-like features, as the real smolvla_base has: the Kintsugi layout replaces them
    config = SmolVLAConfig(input_features={"observation.state": PolicyFeature(FeatureType.STATE, (6,)),
                                           "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 64))},
                           output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))},
                           vlm_model_name=str(vlm), load_vlm_weights=False, num_vlm_layers=2,
                           expert_width_multiplier=0.5, resize_imgs_with_padding=(32, 32), chunk_size=4,
                           n_action_steps=2, num_steps=2, tokenizer_max_length=16, device="cpu", push_to_hub=False)
    torch.manual_seed(0)
    base = SmolVLAPolicy(config)
    base.save_pretrained(root / "smolvla_base")
    saved = json.loads((root / "smolvla_base" / "config.json").read_text())
    saved["vlm_model_name"] = VLM_NAME  # as the real one: a hub name, found locally beside the folder
    (root / "smolvla_base" / "config.json").write_text(json.dumps(saved))
    return root / "smolvla_base", base


def _fake_data(n: int = 12, size: int = 32, chunk: int = 4):
    from kintsugi_sim.policy.data import TrainingData

    g = torch.Generator().manual_seed(0)
    return TrainingData(scene=torch.randint(0, 255, (n, 3, size, size), dtype=torch.uint8, generator=g),
                        wrist=torch.randint(0, 255, (n, 3, size, size), dtype=torch.uint8, generator=g),
                        state=torch.randn(n, 8, generator=g), action=torch.rand(n, 7, generator=g) * 2 - 1,
                        chunk_index=torch.clamp(torch.arange(n)[:, None] + torch.arange(chunk)[None], max=n - 1),
                        chunk_is_pad=(torch.arange(n)[:, None] + torch.arange(chunk)[None]) > n - 1,
                        stats={"observation.state": {"mean": np.zeros(8), "std": np.full(8, 2.0)},
                               "action": {"mean": np.zeros(7), "std": np.ones(7)}}, episodes=1)


@pytest.mark.skipif(not HAS_TRANSFORMERS, reason="needs the 'smolvla' extra (transformers, num2words): "
                                                  'pip install -e ".[smolvla]"')
def test_tiny_smolvla_builds_trains_and_round_trips(tmp_path, isolated_hf_cache):
    from kintsugi_sim.policy.load import load_any_policy
    from kintsugi_sim.policy.train import build_policy, train_policy
    from kintsugi_sim.policy.training_settings import TrainingSettings

    folder, base = _tiny_smolvla_base(tmp_path)
    data = _fake_data()
    policy = build_policy("smolvla", data, {"pretrained": str(folder), "image_size": 32})
    assert policy.config.type == "smolvla" and policy.config.n_action_steps == 2
    assert set(policy.config.input_features) == {"observation.images.scene", "observation.images.wrist",
                                                 "observation.state"}
    assert tuple(policy.config.output_features["action"].shape) == (7,)
    assert policy.config.vlm_model_name == str((tmp_path / "SmolVLM2-tiny").resolve())
    for name, tensor in base.state_dict().items():  # started from the "smolvla_base" weights
        assert torch.equal(policy.state_dict()[name], tensor), name
    assert torch.equal(policy.state_std, torch.full((8,), 2.0))
    loss, _ = policy.forward(data.batch(torch.arange(4)))
    assert torch.isfinite(loss)
    loss.backward()

    obs = {"observation.images.scene": torch.rand(2, 3, 32, 32), "observation.images.wrist": torch.rand(2, 3, 32, 32),
           "observation.state": torch.randn(2, 8), "task": ["pick up the red cube and move it to the green goal"] * 2}
    chunk = policy.predict_action_chunk(dict(obs))
    assert chunk.shape == (2, 4, 7) and chunk.abs().max() <= 1.0
    assert set(chunk[..., 6].unique().tolist()) <= {-1.0, 1.0}
    assert torch.equal(chunk, policy.predict_action_chunk(dict(obs)))  # noise is a function of the observation
    policy.save_pretrained(tmp_path / "saved")
    loaded = load_any_policy(tmp_path / "saved")
    assert torch.equal(loaded.predict_action_chunk(dict(obs)), chunk)

    # the same training loop as kintsugi_cnn (data in memory); the dataset folder only feeds its hash
    dataset = _dataset(tmp_path)
    (dataset / "data").mkdir()
    settings = TrainingSettings(steps=2, batch_size=4, seed=1, checkpoint_every=1, log_every=1, threads=1)
    result = train_policy(dataset, tmp_path / "run", settings, kind="smolvla", data=data,
                          overrides={"pretrained": str(folder), "image_size": 32})
    assert result.manifest["policy_type"] == "smolvla" and result.manifest["optimizer_steps"] == 2
    assert np.isfinite(result.loss_log["loss"]).all()
    assert load_any_policy(tmp_path / "run").config.type == "smolvla"
