"""Command line: every bad input is one ``error`` line naming the option / file / field, exit code 2.

Runs on the core install: no command here reaches the simulator (validation happens before it).
"""

from __future__ import annotations

import importlib.util

import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_sim.cli import app

runner = CliRunner()


def _one_line_error(args, *needles, env=None):
    result = runner.invoke(app, args, env=env)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 2, result.output
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output and "error" in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("args, needles", [
    (["sim", "branch", "--workers", "0"], ["--workers", "'auto'", "0"]),
    (["sim", "branch", "--workers", "many"], ["--workers", "'many'"]),
    (["sim", "branch", "--executor", "bogus"], ["--executor", "bogus", "serial", "ray"]),
    (["sim", "branch", "--rule", "greedy"], ["--rule", "greedy"]),
    (["sim", "branch", "--clock", "wall"], ["--clock", "wall"]),
    (["sim", "branch", "--budgets", "5,x"], ["--budgets", "'5,x'"]),
    (["sim", "branch", "--budgets", "15,5"], ["--budgets", "increasing"]),
    (["sim", "branch", "--budgets", "0,5"], ["--budgets", ">= 1"]),
    (["sim", "branch", "--tau", "1.5"], ["tau", "1.5"]),
    (["sim", "branch", "--noise-correlation", "1"], ["noise_correlation"]),
    (["sim", "branch", "--horizon", "0"], ["--horizon"]),
    (["sim", "branch", "--ray-address", "auto"], ["--ray-address", "--executor ray"]),
    (["sim", "rollouts", "--batches", "-1"], ["--batches"]),
    (["sim", "rollouts", "--keep", "some"], ["--keep", "some"]),
    (["sim", "nominal", "--envs", "0"], ["--envs"]),
    (["sim", "nominal", "--noise-std", "-0.1"], ["--noise-std", "-0.1"]),
    (["teacher", "train"], ["--seed"]),
    (["teacher", "train", "--seed", "1", "--config", "huge"], ["--config", "huge"]),
    (["teacher", "audit", "--tau", "0"], ["--tau"]),
    (["teacher", "audit", "--snapshots", "x.parquet"], ["--snapshots and --episodes"]),
    (["stats", "structure", "nope.parquet"], ["nope.parquet", "does not exist"]),
])
def test_bad_options_give_one_line_and_exit_2(args, needles):
    _one_line_error(args, *needles)


def test_missing_data_folder_and_tables_are_named(tmp_path):
    _one_line_error(["sim", "branch", "--data", str(tmp_path / "nope")], "--data", "nope", "does not exist")
    _one_line_error(["sim", "branch", "--data", str(tmp_path)], "snapshots.parquet", "does not exist")
    _one_line_error(["teacher", "eval", "--checkpoint", str(tmp_path / "nope.pt")], "nope.pt", "does not exist")


def _snapshots_and_episodes(folder):
    pd.DataFrame({"state_id": ["a", "b"], "episode_id": ["e0", "e0"], "checkpoint_index": [0, 1],
                  "checkpoint_step": [0, 10], "slot": [0, 0], "bytes": [b"x", b"y"]}
                 ).to_parquet(folder / "snapshots.parquet")
    pd.DataFrame({"episode_id": ["e0"], "policy_id": ["p"], "reset_id": [0], "slot": [0], "seed": [1],
                  "condition_id": ["nominal"], "success": [False], "length_steps": [250],
                  "termination": ["timeout"], "t_dev": [None]}).to_parquet(folder / "source_episodes.parquet")


def test_malformed_snapshots_table_names_the_file_and_column(tmp_path, monkeypatch):
    # The tables are read before the simulator is needed: pretend it is installed so this runs anywhere.
    monkeypatch.setattr("kintsugi_sim.commands.sim.require_extra", lambda *a, **k: None)
    _snapshots_and_episodes(tmp_path)
    pd.read_parquet(tmp_path / "snapshots.parquet").drop(columns="checkpoint_step").to_parquet(
        tmp_path / "snapshots.parquet")
    _one_line_error(["sim", "branch", "--data", str(tmp_path)], "snapshots.parquet", "checkpoint_step")
    (tmp_path / "snapshots.parquet").write_bytes(b"not parquet at all")
    _one_line_error(["sim", "branch", "--data", str(tmp_path)], "snapshots.parquet")
    _snapshots_and_episodes(tmp_path)
    frame = pd.read_parquet(tmp_path / "source_episodes.parquet")
    frame.assign(episode_id="other").to_parquet(tmp_path / "source_episodes.parquet")
    _one_line_error(["sim", "branch", "--data", str(tmp_path)], "episode_id", "e0")


def test_stats_table_errors_are_one_line(tmp_path):
    bad = tmp_path / "outcomes.parquet"
    pd.DataFrame({"state_id": ["a"]}).to_parquet(bad)
    _one_line_error(["stats", "structure", str(bad)], "branch_outcomes", "missing required column")
    _one_line_error(["stats", "structure", str(bad), "--tau", "1.2"], "--tau", "1.2")


@pytest.mark.parametrize("args, hint", [
    (["sim", "nominal"], 'pip install -e ".[sim]"'),
    (["sim", "rollouts"], 'pip install -e ".[sim]"'),
    (["teacher", "train", "--seed", "1"], 'pip install -e ".[sim,rl]"'),
    (["teacher", "eval", "--checkpoint", "__file__"], 'pip install -e ".[sim,rl]"'),
])
def test_core_install_names_the_extra_to_install(args, hint, monkeypatch):
    real = importlib.util.find_spec
    missing = {"mujoco", "torch", "rsl_rl", "gymnasium", "ray"}
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in missing else real(name, *a))
    args = [__file__ if a == "__file__" else a for a in args]
    line = _one_line_error(args, hint, "not installed")
    assert "mujoco" in line


def test_branch_without_ray_names_the_ray_extra(tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    try:
        has_sim = real("mujoco") is not None
    except ImportError:
        has_sim = False
    if not has_sim:
        pytest.skip("the sim extra is checked before the ray extra")
    _snapshots_and_episodes(tmp_path)
    _one_line_error(["sim", "branch", "--data", str(tmp_path), "--executor", "ray"], 'pip install -e ".[ray]"')


def test_choices_are_enums_listed_in_help():
    for args, listed in ((["sim", "branch"], ["serial|local|ray", "batch|per_slot|anytime", "remaining_budget|fixed"]),
                         (["sim", "rollouts"], ["failed|all|none"]),
                         (["teacher", "train"], ["default|smoke"])):
        result = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "250", "TERMINAL_WIDTH": "250"})
        assert result.exit_code == 0, result.output
        text = "".join(result.output.split())
        for choices in listed:
            assert choices in text, (args, choices)
    assert "'auto'" in " ".join(runner.invoke(app, ["sim", "branch", "--help"]).output.split())


def test_workers_auto_is_explicit():
    from kintsugi_sim.commands._cli_errors import parse_workers

    assert parse_workers("auto") is None and parse_workers("3") == 3
