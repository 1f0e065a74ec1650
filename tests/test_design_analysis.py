"""The registered analyses (kintsugi_stats.design.analysis) on synthetic eval rows, checked against scipy's
paired t (scipy.stats.ttest_rel, t.interval), a hand-written Holm step-down and the design's own rule."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from kintsugi_stats.design import (
    design_hash,
    label_differences,
    load_design,
    primary_analysis,
    recipe_stage,
    secondary_family,
    start_set_digest,
)

DESIGN_FILE = Path(__file__).resolve().parents[1] / "data" / "downstream" / "design.json"


@pytest.fixture(scope="module")
def design():
    return load_design(DESIGN_FILE)


def _rows(variant, label, successes, protocol="A", column="A_difficulty", prefix="s", design_hash_value="h"):
    n = len(successes)
    return pd.DataFrame({"protocol": protocol, "track": "recovery", "variant": variant, "matching": "difficulty",
                         "budget": 1.0, "training_seed": label, "start_id": [f"{prefix}{i:03d}" for i in range(n)],
                         "attempt_index": 0, "success": np.asarray(successes, dtype=bool), "column": column,
                         "design_hash": design_hash_value})


def _campaign(labels, rate_a, rate_b, n_states=90, seed=0, **kwargs):
    rng = np.random.default_rng(seed)
    parts = []
    for label in labels:
        shift = rng.normal(0, 0.08)  # a label effect shared by both arms (common random numbers)
        parts.append(_rows("V2", label, rng.random(n_states) < np.clip(rate_a + shift, 0, 1), **kwargs))
        parts.append(_rows("V3", label, rng.random(n_states) < np.clip(rate_b + shift, 0, 1), **kwargs))
    return pd.concat(parts, ignore_index=True)


def test_label_differences_keep_the_leading_complete_run_in_design_order():
    evals = pd.concat([_rows("V2", 1, [1, 0, 0, 1]), _rows("V3", 1, [1, 1, 0, 1]),
                       _rows("V2", 3, [0, 0, 0, 0]), _rows("V3", 3, [1, 1, 1, 1]),  # label 3 done before 2
                       _rows("V2", 2, [1, 1, 1, 1])], ignore_index=True)
    table = label_differences(evals, "V2", "V3", [1, 2, 3])
    assert table["label"].tolist() == [1]  # label 2 lacks V3, so label 3 waits
    assert table["difference"].tolist() == [0.25]
    swapped = pd.concat([evals, _rows("V3", 2, [0, 1, 1, 1])], ignore_index=True)
    assert label_differences(swapped, "V2", "V3", [1, 2, 3])["difference"].tolist() == [0.25, -0.25, 1.0]


def test_label_differences_refuse_arms_on_different_starts():
    evals = pd.concat([_rows("V2", 1, [1, 0]), _rows("V3", 1, [1, 0], prefix="t")], ignore_index=True)
    with pytest.raises(ValueError, match="label 1: V2 and V3 were evaluated on different starts"):
        label_differences(evals, "V2", "V3", [1])


def test_primary_analysis_matches_scipy_paired_t_and_the_looks_critical_value(design):
    labels = design["labels"]["campaign"][:12]
    evals = _campaign(labels, 0.55, 0.60)
    result = primary_analysis(evals, design, expected_hash="h")
    assert result.n_labels == 12 and len(result.sequential.looks) == 2
    wide = evals.groupby(["training_seed", "variant"])["success"].mean().unstack()
    reference = stats.ttest_rel(wide.loc[labels, "V3"], wide.loc[labels, "V2"])
    assert result.p_value == pytest.approx(reference.pvalue, rel=1e-9)
    d = (wide["V3"] - wide["V2"]).loc[labels].to_numpy()
    se = d.std(ddof=1) / np.sqrt(12)
    fixed = stats.t.interval(0.95, 11, loc=d.mean(), scale=se)
    assert result.fixed_ci == pytest.approx(fixed, rel=1e-9)
    critical = result.sequential.looks["t_critical"].iloc[-1]
    assert critical > stats.t.isf(0.025, 11)  # O'Brien–Fleming spends little alpha at look 2
    assert result.repeated_ci == pytest.approx((d.mean() - critical * se, d.mean() + critical * se), rel=1e-9)
    assert result.status.primary, result.status.reasons


def test_primary_analysis_before_a_complete_block_and_under_another_design(design):
    labels = design["labels"]["campaign"][:5]
    early = primary_analysis(_campaign(labels, 0.5, 0.5), design, expected_hash="h")
    assert early.sequential.decision == "too_few_labels" and early.n_labels == 0
    other = primary_analysis(_campaign(design["labels"]["campaign"][:6], 0.5, 0.5), design, expected_hash="not-h")
    assert not other.status.primary and "ran under another design" in " ".join(other.status.reasons)


def test_a_large_effect_stops_for_efficacy_at_the_first_look_it_crosses(design):
    labels = design["labels"]["campaign"][:12]
    evals = _campaign(labels, 0.30, 0.75, seed=3)
    result = primary_analysis(evals, design, expected_hash="h")
    assert result.sequential.decision == "stop_efficacy"
    assert result.repeated_ci[0] > 0


def test_secondary_family_holm_matches_a_hand_step_down(design):
    labels = design["labels"]["campaign"][:6]
    evals = pd.concat([_campaign(labels, 0.5, 0.6, protocol="B", column="B_disturbed", seed=1),
                       _campaign(labels, 0.2, 0.2, protocol="G", column="G", seed=2),
                       _campaign(labels, 0.8, 0.8, protocol="B", column="B_clean", seed=4)], ignore_index=True)
    reference = pd.concat([_rows("V0", s, np.random.default_rng(s).random(90) < 0.8, protocol="B", column="B_clean")
                           for s in (42, 1234, 2026)], ignore_index=True)
    table = secondary_family(evals, design, labels, reference_evals=reference)
    assert table["name"].tolist() == [t["name"] for t in design["secondary"]["family"]]
    # Holm (1979) step-down by hand: sort p, multiply the i-th smallest by (m - i), running maximum, cap at 1
    p = table["p_value"].to_numpy()
    order = np.argsort(p)
    stepped = np.minimum(np.maximum.accumulate(p[order] * (len(p) - np.arange(len(p)))), 1.0)
    expected = np.empty_like(p)
    expected[order] = stepped
    np.testing.assert_allclose(table["p_holm"].to_numpy(), expected, rtol=1e-12)
    disturbed = table.set_index("name").loc["B_disturbed"]
    wide = evals[evals["column"] == "B_disturbed"].groupby(["training_seed", "variant"])["success"].mean().unstack()
    assert disturbed["p_value"] == pytest.approx(stats.ttest_rel(wide["V3"], wide["V2"]).pvalue, rel=1e-9)
    with pytest.raises(ValueError, match="needs reference_evals"):
        secondary_family(evals, design, labels)


def test_recipe_stage_applies_the_registered_rule(design):
    labels = design["labels"]["recipe"]
    rng = np.random.default_rng(5)
    spread = dict(zip(labels, [-0.2, -0.1, 0.0, 0.05, 0.1, 0.15]))
    baseline = pd.concat([_rows("V3", s, rng.random(72) < 0.5 + spread[s]) for s in labels], ignore_index=True)
    candidate = pd.concat([_rows("V3", s, rng.random(72) < 0.5 + 0.2 * spread[s]) for s in labels], ignore_index=True)
    stage = recipe_stage(baseline, candidate, design)
    rates = baseline.groupby("training_seed")["success"].mean(), candidate.groupby("training_seed")["success"].mean()
    assert stage.decision.sd_ratio == pytest.approx(rates[1].std(ddof=1) / rates[0].std(ddof=1))
    assert stage.decision.adopt == (stage.decision.sd_ratio <= 0.8 and stage.decision.mean_difference >= -0.02)
    assert stage.rates["label"].tolist() == sorted(labels)
    with pytest.raises(ValueError, match="outside labels.recipe"):
        recipe_stage(pd.concat([baseline, _rows("V3", 42, [1] * 72)]), candidate, design)
    with pytest.raises(ValueError, match="different starts"):
        recipe_stage(baseline, candidate.assign(start_id=candidate["start_id"] + "x"), design)


def test_the_shipped_design_is_the_amended_one_with_its_validation_set():
    design = load_design(DESIGN_FILE)
    validation = pd.read_parquet(DESIGN_FILE.parents[1] / "recovery" / "protocol_a_validation.parquet")
    test = pd.read_parquet(DESIGN_FILE.parents[1] / "recovery" / "protocol_a_frozen.parquet")
    assert not set(validation["state_id"]) & set(test["state_id"])
    assert validation.groupby("bin").size().to_dict() == {"easy": 24, "hard": 24, "medium": 24}
    import hashlib
    digest = hashlib.sha256((DESIGN_FILE.parents[1] / "recovery" / "protocol_a_validation.parquet").read_bytes())
    assert design["start_sets"]["validation"]["A"]["sha256"] == digest.hexdigest()
    assert design["recipe"]["candidate"]["ema_decay"] == 0.999
    assert len(design_hash(DESIGN_FILE)) == 64 and start_set_digest(test["state_id"])


def _write_eval(folder, variant, label, successes, start_ids, sha):
    folder.mkdir(parents=True, exist_ok=True)
    n = len(successes)
    table = pd.DataFrame({"protocol": "A", "track": "recovery", "variant": variant, "matching": "difficulty",
                          "training_seed": label, "start_id": list(start_ids)[:n], "attempt_index": 0,
                          "eval_seed": 2027, "condition_id": "nominal", "success": np.asarray(successes, dtype=bool),
                          "steps": 100, "termination": "success", "budget": 1.0, "design_hash": sha})
    table.to_parquet(folder / f"{variant}_difficulty_b1_s{label}__A_recovery.parquet", index=False)


def test_design_progress_says_what_the_answer_waits_for_and_then_gives_it(tmp_path):
    import shutil

    from kintsugi_stats.design import design_progress

    data = tmp_path / "data"
    (data / "downstream").mkdir(parents=True)
    (data / "recovery").mkdir()
    shutil.copy(DESIGN_FILE, data / "downstream" / "design.json")
    for name in ("protocol_a_frozen.parquet", "protocol_a_frozen.parquet.sha256.json"):
        shutil.copy(DESIGN_FILE.parents[1] / "recovery" / name, data / "recovery" / name)
    design = load_design(DESIGN_FILE)
    sha = design_hash(DESIGN_FILE)
    empty = design_progress(data)
    assert "recipe stage has 0 of 12 validation evaluations" in empty.answer and empty.primary is None
    rng = np.random.default_rng(2)
    for name in ("baseline", "ema"):
        for label in design["labels"]["recipe"]:
            _write_eval(data / "downstream" / "recipe" / name / "eval", "V3", label, rng.random(72) < 0.5,
                        [f"v{i}" for i in range(72)], sha)
    staged = design_progress(data)
    assert staged.recipe is not None and "the recipe stage is complete" in staged.answer
    states = pd.read_parquet(data / "recovery" / "protocol_a_frozen.parquet")["state_id"].tolist()
    for label in design["labels"]["campaign"][:6]:
        for variant, rate in (("V2", 0.5), ("V3", 0.6)):
            _write_eval(data / "downstream" / "sequential" / "eval", variant, label, rng.random(90) < rate, states, sha)
    looked = design_progress(data)
    assert looked.primary.n_labels == 6 and looked.primary.status.primary, looked.primary.status.reasons
    assert looked.answer.startswith("V3 − V2") and "on 6 seed labels" in looked.answer
    assert f"{100 * looked.primary.difference:+.1f} pp" in looked.answer
