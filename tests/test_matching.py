"""Tests for kintsugi_stats.matching (difficulty and frame-budget matching)."""

from __future__ import annotations

import hashlib

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import match_difficulty, match_frame_budget

BINS = ["hard", "medium", "easy"]


def manifest(counts=None, seed=0, frames=(40, 160)):
    """Demo manifest; counts[variant][bin] demos, 2 demos per starting state where possible."""
    counts = counts or {"V1": {"hard": 12, "medium": 20, "easy": 30}, "V2": {"hard": 9, "medium": 25, "easy": 18},
                        "V3": {"hard": 15, "medium": 14, "easy": 22}}
    rng = np.random.default_rng(seed)
    rows = []
    for variant, per_bin in counts.items():
        for difficulty, n in per_bin.items():
            for i in range(n):
                n_frames = int(rng.integers(*frames))
                rows.append({
                    "demo_id": f"{variant}-{difficulty}-{i:03d}", "variant": variant,
                    "source_episode_id": f"ep{i % 7}", "start_state_id": f"{variant}-{difficulty}-st{i // 2:03d}",
                    "start_step": 10 * i, "depth": 0.5, "source_tag": "frontier", "difficulty_bin": difficulty,
                    "n_frames": n_frames, "sim_steps": n_frames + 5, "seed": i, "split": "train",
                })
    return pd.DataFrame(rows)


def blake_rank(frame: pd.DataFrame, salt: str = "") -> pd.Series:
    """Independent re-implementation of the documented order key."""
    keys = salt + "|" + frame["start_state_id"] + "|" + frame["demo_id"]
    return keys.map(lambda k: int.from_bytes(hashlib.blake2b(k.encode(), digest_size=8).digest(), "big"))


def test_difficulty_matching_equalizes_per_bin_counts():
    table = manifest()
    result = match_difficulty(table, BINS)
    # Per-bin minimum across variants, by hand from the counts above: hard 9, medium 14, easy 18.
    expected = pd.DataFrame({"hard": [9] * 3, "medium": [14] * 3, "easy": [18] * 3}, index=["V1", "V2", "V3"])
    np.testing.assert_array_equal(result.bin_counts.to_numpy(), expected.to_numpy())
    assert result.parameters["per_bin_quota"] == {"hard": 9, "medium": 14, "easy": 18}
    # Accounting recomputed from the selected rows.
    selected = result.manifest
    for row in result.accounting.itertuples():
        rows = selected[selected.variant == row.variant]
        assert row.demos == len(rows) == 41
        assert row.unique_start_states == rows.start_state_id.nunique()
        assert row.frames == rows.n_frames.sum() and row.sim_steps == rows.sim_steps.sum()
    # Selected rows are unchanged originals.
    pd.testing.assert_frame_equal(selected.reset_index(drop=True), table.loc[selected.index].reset_index(drop=True))


def test_difficulty_selection_is_hash_order_and_row_order_free():
    table = manifest()
    result = match_difficulty(table, BINS, salt="run-1")
    ranks = blake_rank(table, "run-1")
    for (variant, difficulty), group in table.groupby(["variant", "difficulty_bin"]):  # noqa: B007 - read by @variant
        quota = result.parameters["per_bin_quota"][difficulty]
        expected = set(group.loc[ranks[group.index].sort_values().index[:quota], "demo_id"])
        got = set(result.manifest.query("variant == @variant and difficulty_bin == @difficulty").demo_id)
        assert got == expected
    shuffled = match_difficulty(table.sample(frac=1.0, random_state=3), BINS, salt="run-1")
    assert shuffled.manifest["demo_id"].tolist() == result.manifest["demo_id"].tolist()
    other = match_difficulty(table, BINS, salt="run-2")
    assert set(other.manifest.demo_id) != set(result.manifest.demo_id)


def test_bins_missing_from_a_variant_are_dropped_and_balance_option():
    counts = {"V1": {"hard": 5, "medium": 8, "easy": 6}, "V2": {"medium": 10, "easy": 7}}
    result = match_difficulty(manifest(counts), BINS)
    assert result.parameters["bins"] == ["medium", "easy"] and result.parameters["dropped_bins"] == ["hard"]
    assert result.bin_counts.loc["V1"].tolist() == [8, 6]
    balanced = match_difficulty(manifest(counts), BINS, balance_bins=True)
    assert balanced.bin_counts.to_numpy().tolist() == [[6, 6], [6, 6]]


def test_difficulty_matching_errors():
    table = manifest()
    with pytest.raises(ValueError, match="'extreme'"):
        match_difficulty(table, ["hard", "extreme"])
    with pytest.raises(KeyError, match="n_frames"):
        match_difficulty(table.drop(columns="n_frames"), BINS)
    with pytest.raises(ValueError, match="demo_id"):
        match_difficulty(pd.concat([table, table.iloc[:1]]), BINS)
    with pytest.raises(ValueError, match="n_frames"):
        match_difficulty(table.assign(n_frames=table.n_frames.where(table.index != 4, -3)), BINS)
    with pytest.raises(ValueError, match="at least two variants"):
        match_difficulty(table[table.variant == "V1"], BINS)
    with pytest.raises(ValueError, match="difficulty_bin"):
        match_difficulty(table.assign(difficulty_bin=table.difficulty_bin.where(table.index != 0)), BINS)


def test_frame_budget_respects_allowance_and_is_maximal():
    table = manifest()
    allowance = 3_000
    result = match_frame_budget(table, allowance)
    for row in result.accounting.itertuples():
        assert row.frames <= allowance
        unused = result.parameters["unused_frames"][row.variant]
        assert unused == allowance - row.frames
        left = table[(table.variant == row.variant) & ~table.demo_id.isin(result.manifest.demo_id)]
        # Greedy fills until nothing left fits in any bin.
        assert (left.n_frames > unused).all()
    # Pooled histogram of the manifest (hand count over all variants): hard 36, medium 59, easy 70.
    target = result.parameters["target_histogram"]
    assert target == pytest.approx({"hard": 36 / 165, "medium": 59 / 165, "easy": 70 / 165})


def test_frame_budget_with_repeated_row_labels_selects_the_same_demos():
    """Stacked manifests repeat index labels; the selection must not depend on them."""
    table = manifest()
    stacked = pd.concat([table[table.variant == v].reset_index(drop=True) for v in ("V1", "V2", "V3")])
    assert stacked.index.has_duplicates
    unique = match_frame_budget(table, 3_000).manifest
    repeated = match_frame_budget(stacked, 3_000).manifest
    assert len(repeated) == len(unique) and not repeated["demo_id"].duplicated().any()
    assert list(repeated["demo_id"]) == list(unique["demo_id"])


def test_frame_budget_tracks_target_histogram_with_equal_lengths():
    # Equal-length demos and plenty of each bin: counts follow the target within one demo.
    counts = {v: {"hard": 40, "medium": 40, "easy": 40} for v in ("V2", "V3")}
    table = manifest(counts, frames=(100, 101))
    result = match_frame_budget(table, frame_allowance=5_000, target_histogram={"hard": 1, "medium": 2, "easy": 2})
    for variant in ("V2", "V3"):
        got = result.bin_counts.loc[variant]
        assert got.sum() == 50  # 5000 / 100 frames
        assert abs(got["hard"] - 10) <= 1 and abs(got["medium"] - 20) <= 1 and abs(got["easy"] - 20) <= 1


def test_frame_budget_errors():
    table = manifest()
    with pytest.raises(ValueError, match="frame_allowance"):
        match_frame_budget(table, 0)
    with pytest.raises(ValueError, match="frame_allowance"):
        match_frame_budget(table, 10.5)
    with pytest.raises(ValueError, match="'impossible'"):
        match_frame_budget(table, 1_000, target_histogram={"impossible": 1.0})
    with pytest.raises(ValueError, match="non-negative"):
        match_frame_budget(table, 1_000, target_histogram={"hard": -1.0, "easy": 2.0})
