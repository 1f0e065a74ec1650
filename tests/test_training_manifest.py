"""Training manifests (kintsugi_stats.training_manifest): difficulty- and frame-budget-matched selections per
variant, frame counts, optimizer exposure and training seeds, against values computed by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats.protocol import TRAINING_SEEDS
from kintsugi_stats.tables import TableValidationError, validate_table
from kintsugi_stats.training_manifest import (
    TrainingSettings,
    build_training_manifests,
    combine_demo_manifests,
    run_summary,
)


def _demos(variant: str, bins: dict[str, list[int]]) -> pd.DataFrame:
    """One demo per entry of ``bins[bin]`` (its n_frames)."""
    rows = []
    for bin_label, frames in bins.items():
        for n in frames:
            i = len(rows)
            rows.append(dict(demo_id=f"{variant}-{i:04d}", variant=variant, source_episode_id=f"ep-{variant}-{i}",
                             start_state_id=f"state-{variant}-{i}", start_step=20, depth=0.5, source_tag="frontier",
                             difficulty_bin=bin_label, n_frames=n, sim_steps=n + 5, seed=100 + i, split="train"))
    return pd.DataFrame(rows)


# V2: hard 3 × 100 frames, easy 4 × 50 (500 frames); V3: hard 5 × 100, easy 2 × 50 (600 frames).
V2 = _demos("V2", {"hard": [100] * 3, "easy": [50] * 4})
V3 = _demos("V3", {"hard": [100] * 5, "easy": [50] * 2})
SETTINGS = TrainingSettings(steps=100, batch_size=8, nominal_frames=200)


def _runs(table: pd.DataFrame) -> pd.DataFrame:
    return run_summary(table).set_index(["matching", "variant", "training_seed"])


def test_difficulty_matching_hand_computed():
    result = build_training_manifests({"v2.parquet": V2, "v3.parquet": V3}, SETTINGS)
    table = validate_table(result.table, "training_manifest")
    diff = table[table["matching"] == "difficulty"]
    # per-bin quota = the smaller count: hard min(3, 5) = 3, easy min(4, 2) = 2
    counts = diff[diff["training_seed"] == 42].groupby(["variant", "difficulty_bin"]).size().unstack()
    assert counts.to_dict() == {"easy": {"V2": 2, "V3": 2}, "hard": {"V2": 3, "V3": 3}}
    # equal demo lengths per bin here, so frames per bin are equal across variants too: 3·100 and 2·50
    frames = diff[diff["training_seed"] == 42].groupby(["variant", "difficulty_bin"])["n_frames"].sum().unstack()
    assert frames.loc["V2"].to_dict() == frames.loc["V3"].to_dict() == {"easy": 100, "hard": 300}
    runs = _runs(table).loc["difficulty"]
    assert (runs["run_frames"] == 400).all() and (runs["training_frames"] == 600).all()
    # exposure = steps × batch / (recovery + nominal frames) = 100 · 8 / 600
    assert np.allclose(runs["optimizer_exposure"], 800 / 600)
    assert runs["frame_allowance"].isna().all()


def test_frame_budget_matching_hand_computed():
    result = build_training_manifests([V2, V3], SETTINGS)
    runs = _runs(result.table).loc["frame_budget"]
    # default allowance: the smaller variant total, min(500, 600) = 500
    assert (runs["frame_allowance"] == 500).all() and (runs["run_frames"] == 500).all()
    # V2 takes all 7 demos; V3 follows the pooled histogram (hard 8/14, easy 6/14) greedily:
    # hard, easy, hard, easy (easy exhausted), hard, hard → 4 hard + 2 easy = 6 demos, 500 frames
    assert runs.xs("V2", level="variant")["demos"].unique().tolist() == [7]
    assert runs.xs("V3", level="variant")["demos"].unique().tolist() == [6]
    v3 = result.table[(result.table["matching"] == "frame_budget") & (result.table["variant"] == "V3")
                      & (result.table["training_seed"] == 42)]
    assert v3["difficulty_bin"].value_counts().to_dict() == {"hard": 4, "easy": 2}
    assert np.allclose(runs["optimizer_exposure"], 800 / 700)


def test_training_seeds_each_get_the_same_selection():
    table = build_training_manifests([V2, V3], SETTINGS).table
    assert sorted(table["training_seed"].unique()) == sorted(TRAINING_SEEDS) == [42, 1234, 2026]
    frame_rows = table[table["matching"] == "frame_budget"]
    per_seed = {seed: tuple(g["demo_id"]) for seed, g in frame_rows.groupby("training_seed")}
    assert len(set(per_seed.values())) == 1
    assert len(table) == 3 * (2 * 5 + 7 + 6)


def test_frame_budget_within_one_demo_of_allowance_with_uneven_lengths():
    rng = np.random.default_rng(3)
    variants = [_demos(v, {b: list(rng.integers(40, 160, size=8)) for b in ("hard", "medium", "easy")})
                for v in ("V1", "V2", "V3")]
    result = build_training_manifests(variants, TrainingSettings(steps=10, batch_size=4), frame_allowance=1500)
    table = result.table[(result.table["matching"] == "frame_budget") & (result.table["training_seed"] == 42)]
    pooled = pd.concat(variants)
    for variant, group in table.groupby("variant"):
        used = int(group["n_frames"].sum())
        longest = int(pooled.loc[pooled["variant"] == variant, "n_frames"].max())
        assert 1500 - longest < used <= 1500, (variant, used)
        # every unselected demo of the variant would overflow what is left
        rest = pooled[(pooled["variant"] == variant) & ~pooled["demo_id"].isin(group["demo_id"])]
        assert (rest["n_frames"] > 1500 - used).all()


def test_deterministic_and_salt_changes_the_draw():
    first = build_training_manifests([V2, V3], SETTINGS).table
    shuffled = pd.concat([V3, V2]).sample(frac=1.0, random_state=0)
    again = build_training_manifests(shuffled, SETTINGS).table
    pd.testing.assert_frame_equal(first, again)
    salted = build_training_manifests([V2, V3], SETTINGS, salt="other").table
    v3_hard = lambda t: tuple(t[(t["matching"] == "difficulty") & (t["variant"] == "V3")  # noqa: E731
                                & (t["training_seed"] == 42) & (t["difficulty_bin"] == "hard")]["demo_id"])
    assert len(v3_hard(first)) == len(v3_hard(salted)) == 3
    assert set(v3_hard(first)) != set(v3_hard(salted))  # 3 of 5 hard demos; the salt picks another subset


def test_table_schema_rejects_inconsistent_rows():
    table = build_training_manifests([V2, V3], SETTINGS).table
    bad = table.copy()
    bad.loc[0, "optimizer_exposure"] = 99.0
    with pytest.raises(TableValidationError, match="optimizer_exposure"):
        validate_table(bad, "training_manifest")
    bad = table.copy()
    bad.loc[0, "training_frames"] = bad.loc[0, "run_frames"]
    with pytest.raises(TableValidationError, match="training_frames == run_frames \\+ nominal_frames"):
        validate_table(bad, "training_manifest")
    with pytest.raises(ValueError, match="disagree"):
        run_summary(table.drop(index=0))


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="exceeds.*V2"):
        build_training_manifests([V2, V3], SETTINGS, frame_allowance=550)
    with pytest.raises(ValueError, match="'difficulty_bin'.*missing"):
        build_training_manifests(pd.concat([V2.assign(difficulty_bin=None), V3]), SETTINGS)
    with pytest.raises(ValueError, match="appears in both"):
        combine_demo_manifests({"a": V2, "b": V2})
    with pytest.raises(ValueError, match="one variant"):
        combine_demo_manifests({"mixed": pd.concat([V2, V3])})
    with pytest.raises(ValueError, match="batch_size"):
        TrainingSettings(steps=10, batch_size=0)
    with pytest.raises(ValueError, match="duplicates"):
        TrainingSettings(steps=10, batch_size=2, seeds=(42, 42))


def test_budgets_are_nested_bin_proportional_prefixes_of_the_difficulty_quota():
    v1 = _demos("V1", {"hard": [100] * 6, "easy": [50] * 6})
    v2 = _demos("V2", {"hard": [100] * 6, "easy": [50] * 6})
    v3 = _demos("V3", {"hard": [100] * 9, "easy": [50] * 3})
    result = build_training_manifests([v1, v2, v3], SETTINGS, budgets=(0.5, 1.0, 1.5), main_budget=1.0,
                                      budget_variants=("V2", "V3"))
    table = validate_table(result.table, "training_manifest")
    diff = table[(table["matching"] == "difficulty") & (table["training_seed"] == 42)]
    counts = diff.groupby(["budget", "variant", "difficulty_bin"]).size().unstack()
    # quota hard min(6, 6, 9) = 6, easy min(6, 6, 3) = 3; budget b keeps floor(b / 1.5 × quota) per bin
    assert counts.loc[(1.5, "V3")].to_dict() == {"easy": 3, "hard": 6}
    assert counts.loc[(1.0, "V3")].to_dict() == {"easy": 2, "hard": 4}
    assert counts.loc[(0.5, "V2")].to_dict() == {"easy": 1, "hard": 2}
    # V1 only at the main budget; V2 / V3 at every budget
    assert sorted(diff.loc[diff["variant"] == "V1", "budget"].unique()) == [1.0]
    assert sorted(diff.loc[diff["variant"] == "V3", "budget"].unique()) == [0.5, 1.0, 1.5]
    for variant in ("V2", "V3"):
        sets = [set(diff.loc[(diff["variant"] == variant) & (diff["budget"] == b), "demo_id"]) for b in (0.5, 1.0, 1.5)]
        assert sets[0] < sets[1] < sets[2]
    # frame budget only at the main budget, allowance 1.0 / 1.5 of the smallest total (V1 = V2 = 900) = 600
    frames = table[table["matching"] == "frame_budget"]
    assert frames["budget"].unique().tolist() == [1.0]
    assert (frames["frame_allowance"] == 600).all() and (frames["run_frames"] <= 600).all()
    assert run_summary(table).groupby(["matching", "budget"]).size().to_dict() == {
        ("difficulty", 0.5): 6, ("difficulty", 1.0): 9, ("difficulty", 1.5): 6, ("frame_budget", 1.0): 9}


def test_bad_budgets_are_refused():
    with pytest.raises(ValueError, match="main_budget"):
        build_training_manifests([V2, V3], SETTINGS, budgets=(0.5, 1.5))
    with pytest.raises(ValueError, match="budgets must be"):
        build_training_manifests([V2, V3], SETTINGS, budgets=(0.0, 1.0))
    with pytest.raises(ValueError, match="budget_variants"):
        build_training_manifests([V2, V3], SETTINGS, budget_variants=("V9",))
