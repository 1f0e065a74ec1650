"""Seed schedule: pure, order-free, collision-free, refinement uses unused seeds."""

import numpy as np
import pytest

from kintsugi_sim.seeds import branch_seed, branch_seeds, perturbation_seed, reset_seeds


def test_branch_seed_is_pure_function_of_identity():
    a = branch_seeds(7, "abc123", range(30))
    # The same trials asked for in another order / one at a time give the same seeds.
    b = np.array([branch_seed(7, "abc123", i) for i in reversed(range(30))])[::-1]
    assert np.array_equal(a, b)
    assert a.dtype == np.int64 and (a >= 0).all()


def test_schedule_matches_seedsequence_definition():
    # Independent recomputation from the documented definition:
    # SeedSequence(entropy=campaign_seed, spawn_key=(2, sha256 words of state_id, trial_index)).
    import hashlib

    digest = hashlib.sha256(b"state-x").digest()
    hi, lo = int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little")
    words = np.random.SeedSequence(entropy=11, spawn_key=(2, hi, lo, 17)).generate_state(2, np.uint32)
    expected = ((int(words[1]) << 32) | int(words[0])) & ((1 << 63) - 1)
    assert branch_seed(11, "state-x", 17) == expected


def test_refinement_seeds_are_unused_and_distinct_across_states():
    first = branch_seeds(0, "s", range(5))
    later = branch_seeds(0, "s", range(5, 30))
    assert not set(first) & set(later)
    many = np.concatenate([branch_seeds(0, f"state-{k}", range(30)) for k in range(300)])
    assert len(np.unique(many)) == many.size  # 9000 seeds, no reuse


def test_campaign_seed_and_domains_separate_streams():
    assert branch_seed(0, "s", 0) != branch_seed(1, "s", 0)
    resets = reset_seeds(0, 0, 32)
    assert len(set(resets)) == 32
    assert not set(resets) & set(branch_seeds(0, "s", range(100)))
    assert np.array_equal(resets, reset_seeds(0, 0, 32))
    assert not set(resets) & set(reset_seeds(0, 1, 32))
    assert perturbation_seed(0, int(resets[0])) != perturbation_seed(0, int(resets[1]))


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_bad_campaign_seed_is_refused(bad):
    with pytest.raises((TypeError, ValueError), match="campaign_seed"):
        branch_seed(bad, "s", 0)


def test_bad_trial_index_and_state_id_are_refused():
    with pytest.raises(ValueError, match="trial_index"):
        branch_seeds(0, "s", [0, -3])
    with pytest.raises(ValueError, match="state_id"):
        branch_seed(0, "", 0)
