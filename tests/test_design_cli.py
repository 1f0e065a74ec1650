"""``kintsugi design recipe`` and ``kintsugi design look`` on small synthetic campaign folders: the recipe
decision and its freeze (an amendment the design accepts), the look's refusal to call rows of another
design primary."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_sim.cli import app
from kintsugi_stats.design import check_amendment, design_hash, load_design

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _eval_table(variant, label, successes, design_sha, kind="A_recovery", prefix="s"):
    protocol, track = {"A_recovery": ("A", "recovery"), "B_clean": ("B", "clean")}[kind]
    n = len(successes)
    return pd.DataFrame({"protocol": protocol, "track": track, "variant": variant, "matching": "difficulty",
                         "training_seed": label, "start_id": [f"{prefix}{i:03d}" for i in range(n)],
                         "attempt_index": 0, "eval_seed": 7201, "condition_id": "nominal",
                         "success": np.asarray(successes, dtype=bool), "steps": 100, "termination": "success",
                         "budget": 1.0, "design_hash": design_sha})


def _campaign_folder(root: Path, design_file: Path, tables: dict) -> Path:
    (root / "eval").mkdir(parents=True)
    (root / "campaign.json").write_text(json.dumps({"design": str(design_file),
                                                    "design_sha256": design_hash(design_file)}))
    for name, table in tables.items():
        table.to_parquet(root / "eval" / f"{name}.parquet", index=False)
    return root


@pytest.fixture
def design_copy(tmp_path):
    target = tmp_path / "design.json"
    shutil.copy(REPO / "data" / "downstream" / "design.json", target)
    return target


@pytest.fixture
def design_before_freeze(tmp_path):
    """The shipped design as it stood before the recipe stage's freeze: its two freeze fields open again."""
    design = json.loads((REPO / "data" / "downstream" / "design.json").read_text(encoding="utf-8"))
    design["recipe"]["adopted"] = None
    design["start_sets"]["test"]["G"]["sha256"] = None
    target = tmp_path / "design.json"
    target.write_text(json.dumps(design, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return target


def test_recipe_decides_and_freezes_an_accepted_amendment(tmp_path, design_before_freeze, monkeypatch):
    design_copy = design_before_freeze
    monkeypatch.chdir(REPO)  # the design names the Protocol G set by its repository path
    registered = load_design(design_copy)
    labels = registered["labels"]["recipe"]
    sha = design_hash(design_copy)
    rng = np.random.default_rng(0)
    spread = dict(zip(labels, np.linspace(-0.25, 0.25, len(labels))))
    base = {f"V3_difficulty_b1_s{s}__A_recovery": _eval_table("V3", s, rng.random(72) < 0.5 + spread[s], sha)
            for s in labels}
    cand = {f"V3_difficulty_b1_s{s}__A_recovery": _eval_table("V3", s, rng.random(72) < 0.55 + 0.1 * spread[s], sha)
            for s in labels}
    baseline = _campaign_folder(tmp_path / "baseline", design_copy, base)
    candidate = _campaign_folder(tmp_path / "ema", design_copy, cand)
    args = ["design", "recipe", "--design", str(design_copy), "--baseline", str(baseline), "--candidate", str(candidate)]
    shown = runner.invoke(app, args)
    assert shown.exit_code == 0, shown.output
    assert "adopt the candidate" in shown.output
    assert design_hash(design_copy) == sha  # without --freeze nothing is written
    frozen = runner.invoke(app, [*args, "--freeze"])
    assert frozen.exit_code == 0, frozen.output
    amended = json.loads(design_copy.read_text())
    assert amended["recipe"]["adopted"]["recipe"] == "candidate"
    assert amended["recipe"]["adopted"]["settings"]["ema_decay"] == 0.999
    assert amended["start_sets"]["test"]["G"]["sha256"] is not None
    assert sorted(check_amendment(registered, amended)) == ["recipe.adopted", "start_sets.test.G.sha256"]
    again = runner.invoke(app, [*args, "--freeze"])  # the stage ran under the old hash: refused
    assert again.exit_code != 0 and "recipe.adopted" in again.output


def test_recipe_refuses_rows_of_another_design(tmp_path, design_copy):
    labels = load_design(design_copy)["labels"]["recipe"]
    tables = {f"V3_difficulty_b1_s{s}__A_recovery": _eval_table("V3", s, [1, 0, 1], "0" * 64) for s in labels}
    baseline = _campaign_folder(tmp_path / "baseline", design_copy, tables)
    candidate = _campaign_folder(tmp_path / "ema", design_copy, tables)
    result = runner.invoke(app, ["design", "recipe", "--design", str(design_copy), "--baseline", str(baseline),
                                 "--candidate", str(candidate)])
    assert result.exit_code != 0
    assert "carry design hash(es)" in result.output


def test_look_reports_the_first_block_and_why_it_is_not_primary(tmp_path, design_copy, monkeypatch):
    monkeypatch.chdir(REPO)
    labels = load_design(design_copy)["labels"]["campaign"][:6]
    rng = np.random.default_rng(1)
    # 20 starts, not the registered 90-state test set: the look runs, but the rows cannot be primary
    tables = {}
    for s in labels:
        for variant, rate in (("V2", 0.5), ("V3", 0.6)):
            tables[f"{variant}_difficulty_b1_s{s}__A_recovery"] = _eval_table(variant, s, rng.random(20) < rate,
                                                                            design_hash(design_copy))
    campaign = _campaign_folder(tmp_path / "sequential", design_copy, tables)
    out = tmp_path / "look.json"
    result = runner.invoke(app, ["design", "look", "--design", str(design_copy), "--campaign", str(campaign),
                                 "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "look 1: 6 labels" in result.output
    record = json.loads(out.read_text())
    assert record["n_labels"] == 6 and record["primary"] is False
    assert any("registered test start set" in r for r in record["reasons"])
    again = runner.invoke(app, ["design", "look", "--design", str(design_copy), "--campaign", str(campaign),
                                "--out", str(out)])
    assert again.exit_code != 0 and "already exists" in again.output


def test_configure_writes_the_stage_configs_once(tmp_path, design_copy, monkeypatch):
    base = json.loads((REPO / "data" / "downstream" / "campaign.json").read_text())
    base["out_dir"] = "out"
    (tmp_path / "base.json").write_text(json.dumps(base))
    monkeypatch.chdir(tmp_path)
    args = ["design", "configure", "recipe", "--design", str(design_copy), "--base", "base.json"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for name, ema in (("baseline", None), ("ema", 0.999)):
        written = json.loads((tmp_path / "out" / "recipe" / name / "campaign.json").read_text())
        assert written["ema_decay"] == ema and written["design_sha256"] == design_hash(design_copy)
        assert written["out_dir"] == f"out/recipe/{name}" and written["parent_manifest"] == "out/training_manifest.parquet"
    again = runner.invoke(app, args)
    assert again.exit_code != 0 and "already exists" in again.output
    design = json.loads(design_copy.read_text())
    if design["recipe"]["adopted"] is None:
        early = runner.invoke(app, ["design", "configure", "campaign", "--design", str(design_copy), "--base", "base.json"])
        assert early.exit_code != 0 and "must be frozen before the campaign" in early.output


def test_the_shipped_recipe_decision_is_the_one_its_eval_tables_give(monkeypatch):
    """Amendment 2 of the shipped design records what `kintsugi design recipe` computes from the shipped
    recipe-stage tables (data/downstream/recipe/{baseline,ema}/eval)."""
    monkeypatch.chdir(REPO)
    adopted = load_design(REPO / "data" / "downstream" / "design.json")["recipe"]["adopted"]
    shown = runner.invoke(app, ["design", "recipe"])
    assert shown.exit_code == 0, shown.output
    verdict = "adopt the candidate" if adopted["recipe"] == "candidate" else "keep the baseline"
    assert verdict in shown.output
    assert (f"seed SD {100 * adopted['sd_baseline']:.1f} pp (baseline) vs {100 * adopted['sd_candidate']:.1f} pp "
            f"(candidate), ratio {adopted['sd_ratio']:.2f}; mean difference {100 * adopted['mean_difference']:+.1f} pp "
            f"over {adopted['n_labels']} labels") in shown.output
