"""Protocol G frozen set: bins, hash order, round-robin counts, write-once file (kintsugi_stats.frozen_set)."""

import hashlib
import os

import numpy as np
import pandas as pd
import pytest

from kintsugi_stats import frozen_set as fs
from kintsugi_stats.condition_ids import protocol_g_condition_id
from kintsugi_stats.paper import PROTOCOL_G_CONDITIONS

CONDITIONS = [protocol_g_condition_id(seed, p) for seed in range(20261706, 20261710) for p in ("high_friction", "heavy_object")]
#: Calibration successes out of 15 that land in each bin (3/15 = 0.2 is the lowest hard value, 12/15 = 0.8
#: the lowest easy value; 2/15 = 0.133 is below 0.2).
BIN_SUCCESSES = {"below": 2, "hard": 3, "medium": 8, "easy": 12}


def synthetic_pool(available: dict[str, list[int]]) -> pd.DataFrame:
    """Candidates per condition: ``available[bin][c]`` states of condition c in that bin, 15 trials each."""
    rows = []
    for name, per_condition in available.items():
        for c, n in enumerate(per_condition):
            for k in range(n):
                rows.append({"state_id": f"{CONDITIONS[c]}:{name}:{k}", "condition_id": CONDITIONS[c],
                             "successes": BIN_SUCCESSES[name], "trials": 15})
    return pd.DataFrame(rows).astype({"successes": "int64", "trials": "int64"})


def test_bins_follow_the_paper_boundaries():
    p = np.array([0.0, 0.19999, 0.2, 7 / 15, 0.5, 0.79999, 0.8, 1.0])
    assert fs.difficulty_bin(p).tolist() == ["below", "below", "hard", "hard", "medium", "medium", "easy", "easy"]
    with pytest.raises(ValueError, match="p_hat"):
        fs.difficulty_bin([1.2])


def test_paper_rule_gives_12_states_to_six_conditions_and_9_to_two():
    pool = synthetic_pool({b: [6] * 8 for b in ("below", "hard", "medium", "easy")})
    sel = fs.select_frozen_set(pool, CONDITIONS, per_bin=30)
    assert len(sel.frozen) == 90 and sel.frozen["state_id"].is_unique
    # Independent derivation: 30 slots dealt round-robin over 8 conditions -> divmod(30, 8) = (3, 6), so the
    # first 6 conditions get 4 per bin and the last 2 get 3 — the paper's Table III states column (12 / 9).
    q, r = divmod(30, 8)
    expected = [q + 1] * r + [q] * (8 - r)
    for name in ("hard", "medium", "easy"):
        assert sel.counts[name].tolist() == expected
    assert sel.counts.sum(axis=1).tolist() == PROTOCOL_G_CONDITIONS["states"].tolist()
    assert not (sel.frozen["bin"] == "below").any()
    assert (sel.pool["bin"] == "below").sum() == 48  # below-0.2 candidates stay in the pool records


@pytest.mark.parametrize("hard, expected", [
    # Worked by hand: condition 0 runs out after 2; the other 7 share the remaining 28 evenly.
    ([2, 10, 10, 10, 10, 10, 10, 10], [2, 4, 4, 4, 4, 4, 4, 4]),
    # Rounds 0..3 give 8 + 6 + 6 + 6 = 26; round 4 gives one more to conditions 2..5.
    ([1, 1, 10, 10, 10, 10, 10, 10], [1, 1, 5, 5, 5, 5, 4, 4]),
    ([0, 30, 0, 0, 0, 0, 0, 0], [0, 30, 0, 0, 0, 0, 0, 0]),
])
def test_round_robin_skips_exhausted_conditions(hard, expected):
    pool = synthetic_pool({"hard": hard, "medium": [5] * 8, "easy": [5] * 8})
    sel = fs.select_frozen_set(pool, CONDITIONS, per_bin=30)
    assert sel.counts["hard"].tolist() == expected
    assert fs.round_robin_quotas(hard, 30).tolist() == expected


def test_within_a_cell_the_lowest_state_id_hashes_are_taken():
    pool = synthetic_pool({"hard": [9] * 8, "medium": [9] * 8, "easy": [9] * 8})
    sel = fs.select_frozen_set(pool, CONDITIONS, per_bin=30)
    for (condition, name), cell in pool.assign(bin=fs.difficulty_bin(pool["successes"] / 15)).groupby(
            ["condition_id", "bin"]):
        by_hash = sorted(cell["state_id"], key=lambda s: hashlib.sha256(s.encode()).hexdigest())
        chosen = sel.frozen.loc[(sel.frozen["condition_id"] == condition) & (sel.frozen["bin"] == name), "state_id"]
        assert set(chosen) == set(by_hash[:len(chosen)])


def test_selection_depends_only_on_calibration_counts_and_refuses_evaluation_columns():
    pool = synthetic_pool({b: [6] * 8 for b in ("hard", "medium", "easy")})
    base = fs.select_frozen_set(pool, CONDITIONS).frozen["state_id"].tolist()
    rng = np.random.default_rng(3)
    noisy = pool.sample(frac=1.0, random_state=4).assign(note=rng.random(len(pool)))  # other order, extra column
    assert fs.select_frozen_set(noisy, CONDITIONS).frozen["state_id"].tolist() == base
    with pytest.raises(ValueError, match="evaluation column"):
        fs.select_frozen_set(pool.assign(eval_seed=1), CONDITIONS)
    with pytest.raises(ValueError, match="not in condition_order"):
        fs.select_frozen_set(pool, CONDITIONS[:-1])
    with pytest.raises(ValueError, match="bin 'hard' has 16"):
        fs.select_frozen_set(synthetic_pool({"hard": [2] * 8, "medium": [6] * 8, "easy": [6] * 8}), CONDITIONS)
    with pytest.raises(ValueError, match="successes/trials"):
        fs.select_frozen_set(pool.assign(successes=16), CONDITIONS)


def test_frozen_file_is_written_once_and_checked_by_hash(tmp_path):
    pool = synthetic_pool({b: [6] * 8 for b in ("hard", "medium", "easy")})
    frozen = fs.select_frozen_set(pool, CONDITIONS).frozen
    path = fs.write_frozen_set(frozen, tmp_path / "frozen_set.parquet", {"calibration_digest": fs.calibration_digest(pool)})
    assert not os.access(path, os.W_OK) or os.geteuid() == 0  # read-only (root may still write)
    back, record = fs.read_frozen_set(path)
    pd.testing.assert_frame_equal(back, frozen)
    assert record["n_states"] == 90 and record["calibration_digest"] == fs.calibration_digest(pool.iloc[::-1])
    with pytest.raises(FileExistsError, match="written once"):
        fs.write_frozen_set(frozen.iloc[:10], path, {})
    os.chmod(path, 0o644)
    blob = bytearray(path.read_bytes())
    blob[-20] ^= 0xFF
    path.write_bytes(bytes(blob))
    with pytest.raises(fs.FrozenSetIntegrityError, match="does not match"):
        fs.read_frozen_set(path)
    (tmp_path / "frozen_set.parquet.sha256.json").unlink()
    with pytest.raises(fs.FrozenSetIntegrityError, match="no hash record"):
        fs.read_frozen_set(path)
