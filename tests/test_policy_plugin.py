"""The lerobot plugin: lerobot's own discovery finds ``kintsugi_cnn`` in a fresh interpreter, its factory builds
the policy and processors, ``lerobot-train`` trains it on the shipped example dataset and the checkpoint loads
in ``kintsugi policy eval``, ``lerobot-eval`` runs a shipped policy on the ``kintsugi_lift`` env exactly as
Kintsugi's evaluation does, and ``eval_info.json`` has lerobot-eval's shape, a Wilson interval and provenance."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("lerobot")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "data" / "vla" / "example_demos"
V0 = REPO / "data" / "vla" / "v0_s42"
V0_TABLE = REPO / "data" / "vla" / "v0_s42_eval_clean_nominal.parquet"
V0_INFO = REPO / "data" / "vla" / "v0_s42_eval_clean_nominal_eval_info.json"
PLUGIN = "lerobot_policy_kintsugi_cnn"
INSTALL = 'pip install -e ".[all]" -e kintsugi_sim/plugins/lerobot_policy_kintsugi_cnn'


def _offline_env() -> dict:
    env = dict(os.environ, HF_HUB_OFFLINE="1", WANDB_MODE="disabled", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env.pop("PYTHONPATH", None)  # discovery must work from the installed distributions alone
    return env


def _lerobot_command(name: str) -> str:
    path = Path(sys.executable).with_name(name)
    if not path.is_file():
        pytest.fail(f"{name} is not installed beside {sys.executable} (lerobot's console scripts)")
    return str(path)


def _require_plugin() -> None:
    try:
        metadata.distribution(PLUGIN)
    except metadata.PackageNotFoundError:
        pytest.fail(f"the {PLUGIN} distribution is not installed; install it with README command 2: {INSTALL}")


DISCOVERY = r"""
import json
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import EnvConfig
out = {"known_before": "kintsugi_cnn" in PreTrainedConfig.get_known_choices()}
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
cls = PreTrainedConfig.get_choice_class("kintsugi_cnn")
out["config"] = f"{cls.__module__}.{cls.__name__}"
out["env"] = EnvConfig.get_choice_class("kintsugi_lift").__name__
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors
out["policy_class"] = f"{get_policy_class('kintsugi_cnn').__module__}.{get_policy_class('kintsugi_cnn').__name__}"
meta = LeRobotDatasetMetadata("local/example_demos", root=EXAMPLE)
cfg = cls(device="cpu")
policy = make_policy(cfg, ds_meta=meta)
out["policy"] = type(policy).__name__
out["input_shapes"] = {k: list(v.shape) for k, v in policy.config.input_features.items()}
out["state_mean"] = policy.state_mean.tolist()
out["stats_mean"] = [float(x) for x in meta.stats["observation.state"]["mean"]]
pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
out["pre"] = [type(s).__name__ for s in pre.steps]
out["post"] = [type(s).__name__ for s in post.steps]
print("RESULT" + json.dumps(out))
"""


def test_lerobot_discovery_finds_the_policy_in_a_fresh_interpreter():
    _require_plugin()
    code = DISCOVERY.replace("root=EXAMPLE", f"root={str(EXAMPLE)!r}")
    proc = subprocess.run([sys.executable, "-c", code], cwd="/", env=_offline_env(), capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.split("RESULT", 1)[1])
    assert out["known_before"] is False  # lerobot alone does not know it: the plugin import registers it
    assert out["config"] == "kintsugi_sim.policy.configuration_kintsugi_cnn.KintsugiCNNConfig"
    assert out["env"] == "KintsugiLiftEnvConfig"
    assert out["policy_class"] == "kintsugi_sim.policy.modeling.KintsugiCNNPolicy"
    assert out["policy"] == "KintsugiCNNPolicy"
    # make_policy gives the dataset's inputs (96-px views) and its statistics to the model's buffers
    assert out["input_shapes"] == {"observation.images.scene": [3, 96, 96], "observation.images.wrist": [3, 96, 96],
                                   "observation.state": [8]}
    np.testing.assert_allclose(out["state_mean"], out["stats_mean"], rtol=1e-6)
    assert out["pre"] == ["RenameObservationsProcessorStep", "AddBatchDimensionProcessorStep", "DeviceProcessorStep"]
    assert out["post"] == ["DeviceProcessorStep"]


def test_processors_hand_the_model_raw_inputs_and_return_its_actions():
    """No normalizer step: the model standardizes itself, so pre → model → post equals the model on the raw batch."""
    import torch

    from kintsugi_sim.policy.configuration_kintsugi_cnn import KintsugiCNNConfig
    from kintsugi_sim.policy.modeling import KintsugiCNNPolicy
    from kintsugi_sim.policy.processor_kintsugi_cnn import make_kintsugi_cnn_pre_post_processors

    torch.manual_seed(0)
    stats = {"observation.state": {"mean": np.linspace(0.1, 0.8, 8), "std": np.full(8, 0.5)},
             "action": {"mean": np.full(7, 0.2), "std": np.full(7, 0.3)}}
    policy = KintsugiCNNPolicy(KintsugiCNNConfig(device="cpu"), dataset_stats=stats).eval()
    pre, post = make_kintsugi_cnn_pre_post_processors(policy.config)
    raw = {"observation.images.scene": torch.rand(3, 128, 128), "observation.images.wrist": torch.rand(3, 128, 128),
           "observation.state": torch.rand(8), "task": "pick up the red cube and move it to the green goal"}
    batch = pre(dict(raw))
    assert batch["observation.state"].shape == (1, 8)  # batch dimension added
    torch.testing.assert_close(batch["observation.state"][0], raw["observation.state"], rtol=0, atol=0)
    direct = policy.predict_action_chunk({k: v.unsqueeze(0) if k != "task" else [v] for k, v in raw.items()})
    policy.reset()
    action = post(policy.select_action(batch))
    torch.testing.assert_close(action, direct[:, 0], rtol=0, atol=0)
    assert action.shape == (1, 7) and set(action[:, 6].tolist()) <= {-1.0, 1.0}


def test_write_processor_files_makes_a_kintsugi_checkpoint_loadable_by_lerobot(tmp_path):
    from lerobot.processor import PolicyProcessorPipeline

    from kintsugi_sim.policy.processor_kintsugi_cnn import write_processor_files

    folder = tmp_path / "policy"
    shutil.copytree(V0 / "pretrained_model", folder)
    written = write_processor_files(folder)
    assert [p.name for p in written] == ["policy_preprocessor.json", "policy_postprocessor.json"]
    loaded = PolicyProcessorPipeline.from_pretrained(folder, config_filename="policy_preprocessor.json")
    assert [type(s).__name__ for s in loaded.steps][0] == "RenameObservationsProcessorStep"
    with pytest.raises(FileExistsError, match="policy_preprocessor.json"):
        write_processor_files(folder)
    with pytest.raises(FileNotFoundError, match="no config.json"):
        write_processor_files(tmp_path)


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_lerobot_train_on_the_example_dataset_and_kintsugi_eval_of_its_checkpoint(tmp_path):
    """``lerobot-train --policy.type=kintsugi_cnn`` offline for 3 steps; ``kintsugi policy eval`` loads the
    checkpoint it writes, evaluates one start and writes the table, eval_info.json and one video."""
    pytest.importorskip("mujoco")
    _require_plugin()
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_sim.policy.eval_info import policy_hash
    from kintsugi_sim.policy.load import load_any_policy
    from kintsugi_sim.policy.video import probe_video
    from kintsugi_stats.tables import read_table

    out = tmp_path / "train"
    proc = subprocess.run(
        [_lerobot_command("lerobot-train"), "--policy.type=kintsugi_cnn", "--policy.device=cpu",
         "--policy.push_to_hub=false", "--dataset.repo_id=local/example_demos", f"--dataset.root={EXAMPLE}",
         "--steps=3", "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1", "--eval_freq=0",
         "--wandb.enable=false", "--seed=0", f"--output_dir={out}"],
        cwd=tmp_path, env=_offline_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    checkpoint = out / "checkpoints" / "last"
    model = checkpoint / "pretrained_model"
    for name in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (model / name).is_file(), name
    config = json.loads((model / "config.json").read_text())
    assert config["type"] == "kintsugi_cnn"
    assert config["input_features"]["observation.images.scene"]["shape"] == [3, 96, 96]
    policy = load_any_policy(checkpoint)
    stats = json.loads((EXAMPLE / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(policy.state_mean.numpy(), stats["observation.state"]["mean"], rtol=1e-6)

    table = tmp_path / "eval.parquet"
    result = CliRunner().invoke(app, ["policy", "eval", "--checkpoint", str(checkpoint), "--out", str(table),
                                      "--episodes", "1", "--envs", "1", "--eval-seed", "3", "--videos", "1"])
    assert result.exit_code == 0, result.output
    rows = read_table(table, "eval_outcomes")
    assert len(rows) == 1
    info = json.loads((tmp_path / "eval_eval_info.json").read_text())
    assert info["per_episode"][0]["steps"] == int(rows["steps"].iloc[0])
    assert info["per_episode"][0]["success"] == bool(rows["success"].iloc[0])
    assert info["provenance"]["policy"]["sha256"] == policy_hash(checkpoint)
    assert info["provenance"]["start_set"]["eval_seed"] == 3 and info["aggregated"]["eval_s"] > 0
    assert info["video_paths"] == ["eval_videos/episode_000.mp4"]
    video = probe_video(tmp_path / info["video_paths"][0])
    assert (video.frames, video.width, video.height) == (int(rows["steps"].iloc[0]) + 1, 192, 112)


@pytest.mark.slow
@pytest.mark.render
@pytest.mark.slow  # 40-100 s in CI (--durations)
def test_lerobot_eval_runs_a_shipped_policy_on_the_kintsugi_lift_env_as_kintsugi_does(tmp_path):
    """``lerobot-eval --env.type=kintsugi_lift --seed S`` on V0 s42 = Kintsugi's evaluation of reset seed S: the
    same success, and lerobot's video of the episode has one frame per step Kintsugi counted."""
    pytest.importorskip("mujoco")
    _require_plugin()
    import torch

    from kintsugi_sim.policy.eval_settings import EvalLabels, EvalSettings
    from kintsugi_sim.policy.evaluate import StartSet, evaluate_policy
    from kintsugi_sim.policy.load import load_any_policy
    from kintsugi_sim.policy.processor_kintsugi_cnn import write_processor_files
    from kintsugi_sim.policy.video import probe_video

    folder = tmp_path / "policy"
    shutil.copytree(V0 / "pretrained_model", folder)
    write_processor_files(folder)
    seed = 1000
    proc = subprocess.run(
        [_lerobot_command("lerobot-eval"), f"--policy.path={folder}", "--policy.device=cpu",
         "--env.type=kintsugi_lift", "--env.image_size=96", "--eval.n_episodes=1", "--eval.batch_size=1",
         f"--seed={seed}", f"--output_dir={tmp_path / 'out'}"],
        cwd=tmp_path, env=_offline_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    lerobot_info = json.loads((tmp_path / "out" / "eval_info.json").read_text())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ours = evaluate_policy(load_any_policy(V0), StartSet("nominal", (f"nominal-{seed}",), reset_seeds=(seed,)),
                               EvalSettings(image_size=96, num_envs=1)).labelled(EvalLabels()).outcomes.iloc[0]
    finally:
        torch.set_num_threads(threads)
    assert lerobot_info["overall"]["n_episodes"] == 1
    assert lerobot_info["per_task"][0]["metrics"]["successes"] == [bool(ours["success"])]
    # lerobot keeps frames[: done_index + 1]: the reset frame and one per step but the last, = steps frames
    video = probe_video(lerobot_info["overall"]["video_paths"][0])
    assert video.frames == int(ours["steps"])
    # our eval_info carries every key of lerobot-eval's file (per_task / per_group / overall)
    from kintsugi_sim.policy.eval_info import eval_info

    info = eval_info(pd.DataFrame([ours.to_dict()]))
    assert set(lerobot_info["overall"]) <= set(info["overall"])
    assert set(lerobot_info["per_group"]["kintsugi_lift"]) <= set(info["per_group"]["nominal"])
    assert set(lerobot_info["per_task"][0]) == set(info["per_task"][0])
    assert set(lerobot_info["per_task"][0]["metrics"]) == set(info["per_task"][0]["metrics"])


# ------------------------------------------------------------------ eval_info
# lerobot 0.4.4, lerobot/scripts/lerobot_eval.py, eval_policy(): the keys of "per_episode" and "aggregated".
LEROBOT_EPISODE_KEYS = {"episode_ix", "sum_reward", "max_reward", "success", "seed"}
LEROBOT_AGGREGATED_KEYS = {"avg_sum_reward", "avg_max_reward", "pc_success", "eval_s", "eval_ep_s"}


def _rows(n: int = 6, eval_seed: int = 11, successes=(1, 1, 0, 1, 0, 1)) -> pd.DataFrame:
    from kintsugi_sim.policy.evaluate import _attempt_seed, nominal_starts

    starts = nominal_starts(n, eval_seed)
    return pd.DataFrame({
        "protocol": "B", "track": "clean", "variant": "V0", "matching": "none", "training_seed": 42,
        "start_id": list(starts.start_ids), "attempt_index": 0,
        "eval_seed": [_attempt_seed(eval_seed, s, 0) for s in starts.start_ids], "condition_id": "nominal",
        "success": [bool(s) for s in successes], "steps": [120, 130, 250, 140, 250, 110],
        "termination": ["success" if s else "timeout" for s in successes],
        "failure_mode": ["success" if s else "dropped" for s in successes]})


def test_eval_info_has_lerobot_eval_keys_and_a_wilson_interval():
    from statsmodels.stats.proportion import proportion_confint

    from kintsugi_sim.policy.eval_info import eval_info

    rows = _rows()
    info = eval_info(rows, eval_seed=11, eval_s=12.0)
    assert [e["episode_ix"] for e in info["per_episode"]] == list(range(6))
    assert all(LEROBOT_EPISODE_KEYS <= set(e) for e in info["per_episode"])
    assert LEROBOT_AGGREGATED_KEYS <= set(info["aggregated"])
    assert [e["seed"] for e in info["per_episode"]] == [int(s.split("-")[1]) for s in rows["start_id"]]
    agg = info["aggregated"]
    assert agg["pc_success"] == pytest.approx(100 * 4 / 6) and agg["eval_ep_s"] == pytest.approx(2.0)
    # statsmodels' Wilson interval (z = 1.959964; the package uses the paper's 1.95996)
    low, high = proportion_confint(4, 6, alpha=0.05, method="wilson")
    assert agg["pc_success_ci"]["low"] == pytest.approx(100 * low, abs=1e-3)
    assert agg["pc_success_ci"]["high"] == pytest.approx(100 * high, abs=1e-3)
    assert info["overall"]["pc_success"] == agg["pc_success"] and info["overall"]["n_episodes"] == 6
    assert info["per_task"][0]["metrics"]["successes"] == rows["success"].tolist()
    assert info["provenance"]["start_set"]["definition"] == "kintsugi_sim.policy.evaluate.nominal_starts(6, eval_seed=11)"
    json.dumps(info, allow_nan=False)  # strict JSON: no NaN anywhere


def test_eval_info_refuses_a_wrong_seed_mixed_policies_and_missing_columns():
    from kintsugi_sim.policy.eval_info import eval_info

    rows = _rows()
    with pytest.raises(ValueError, match="not nominal start 0 of eval seed 12"):
        eval_info(rows, eval_seed=12)
    tampered = rows.assign(eval_seed=rows["eval_seed"].where(rows.index != 2, 7))
    with pytest.raises(ValueError, match="column 'eval_seed' of start .* attempt 0 is 7"):
        eval_info(tampered, eval_seed=11)
    with pytest.raises(ValueError, match="'training_seed' has several values"):
        eval_info(rows.assign(training_seed=[42, 42, 42, 7, 7, 7]))
    with pytest.raises(ValueError, match=r"no column\(s\) \['steps'\]"):
        eval_info(rows.drop(columns="steps"))
    snapshot = rows.assign(start_id=[f"ep{i}-t050" for i in range(6)])
    info = eval_info(snapshot)
    assert {e["seed"] for e in info["per_episode"]} == {None}
    assert info["provenance"]["start_set"]["kind"] == "snapshots"


def test_shipped_v0_eval_info_is_the_one_its_command_writes(tmp_path):
    """``kintsugi policy eval-info`` on the shipped V0 s42 table rewrites the shipped JSON (versions aside)."""
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    shipped = json.loads(V0_INFO.read_text())
    out = tmp_path / "info.json"
    cwd = os.getcwd()
    os.chdir(REPO)  # the shipped file records repository-relative paths
    try:
        result = CliRunner().invoke(app, ["policy", "eval-info", "--table", str(V0_TABLE.relative_to(REPO)),
                                          "--checkpoint", str(V0.relative_to(REPO)), "--eval-seed", "2026",
                                          "--out", str(out)])
    finally:
        os.chdir(cwd)
    assert result.exit_code == 0, result.output
    again = json.loads(out.read_text())
    for info in (shipped, again):
        info["provenance"].pop("simulator")
    assert again == shipped
    table = pd.read_parquet(V0_TABLE)
    assert shipped["aggregated"]["n_success"] == int(table["success"].sum()) == 49
    assert len(shipped["per_episode"]) == 64 and shipped["provenance"]["start_set"]["eval_seed"] == 2026
    refused = CliRunner().invoke(app, ["policy", "eval-info", "--table", str(V0_TABLE), "--out", str(out)])
    assert refused.exit_code == 2 and "already exists" in refused.output
