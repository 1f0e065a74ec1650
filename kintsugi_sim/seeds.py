"""Seed schedules: every random draw of a campaign is a pure function of recorded integers.

A schedule derives each seed from ``numpy.random.SeedSequence(entropy=campaign_seed,
spawn_key=(domain, *identity))``, so

* a seed depends only on the campaign seed and the identity of the thing it seeds (a reset slot, or a
  ``(state_id, trial_index)`` continuation), never on execution order, worker or slot;
* refinement from 5 to 15 trials uses trial indices 5..14, hence seeds that were never used before;
* any single continuation can be replayed alone from its recorded ``(state_id, branch_seed)``.

Domains keep the streams apart: a reset seed can never coincide with a branch seed by construction of
the key (up to the 2**-63 chance of a hash collision, which :func:`branch_seeds` callers may check).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable

import numpy as np

#: Spawn-key domains, one per kind of randomness.  Never renumber: recorded seeds depend on them.
DOMAIN_RESET = 1
DOMAIN_BRANCH = 2
DOMAIN_PERTURBATION = 3
DOMAIN_DISTURBANCE = 4

_SEED_MASK = (1 << 63) - 1  # non-negative int64, storable in parquet and accepted by numpy Generators


def _check_campaign_seed(campaign_seed: int) -> int:
    if isinstance(campaign_seed, bool) or not isinstance(campaign_seed, (int, np.integer)):
        raise TypeError(f"campaign_seed must be an integer, got {campaign_seed!r}")
    if int(campaign_seed) < 0:
        raise ValueError(f"campaign_seed must be >= 0, got {campaign_seed}")
    return int(campaign_seed)


def _state_key(state_id: str) -> tuple[int, int]:
    """Two 32-bit words identifying a state ID (SHA-256 of its text, so any string is accepted)."""
    if not isinstance(state_id, str) or not state_id:
        raise ValueError(f"state_id must be a non-empty string, got {state_id!r}")
    digest = hashlib.sha256(state_id.encode("utf-8")).digest()
    return int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little")


def _seed_from(campaign_seed: int, spawn_key: tuple[int, ...]) -> int:
    words = np.random.SeedSequence(entropy=campaign_seed, spawn_key=spawn_key).generate_state(2, np.uint32)
    return ((int(words[1]) << 32) | int(words[0])) & _SEED_MASK


def branch_seed(campaign_seed: int, state_id: str, trial_index: int) -> int:
    """Seed of continuation ``trial_index`` from state ``state_id``.

    Parameters
    ----------
    campaign_seed : int
        Non-negative campaign seed (recorded in the campaign manifest).
    state_id : str
        Content hash of the snapshot.
    trial_index : int
        Zero-based index of the continuation from this state.

    Returns
    -------
    int
        A non-negative 63-bit integer, the ``branch_seed`` column.
    """
    return int(branch_seeds(campaign_seed, state_id, [trial_index])[0])


def branch_seeds(campaign_seed: int, state_id: str, trial_indices: Iterable[int]) -> np.ndarray:
    """Vectorised :func:`branch_seed` for one state; returns an int64 array shaped like ``trial_indices``."""
    campaign_seed = _check_campaign_seed(campaign_seed)
    hi, lo = _state_key(state_id)
    indices = [int(i) for i in trial_indices]
    if any(i < 0 for i in indices):
        raise ValueError(f"trial_index must be >= 0, got {min(indices)} for state {state_id}")
    return np.array(
        [_seed_from(campaign_seed, (DOMAIN_BRANCH, hi, lo, i)) for i in indices], dtype=np.int64
    )


def reset_seeds(campaign_seed: int, reset_id: int, num_slots: int) -> np.ndarray:
    """Per-slot reset seeds of source-rollout batch ``reset_id``; int64 array of shape (num_slots,)."""
    campaign_seed = _check_campaign_seed(campaign_seed)
    if reset_id < 0 or num_slots < 1:
        raise ValueError(f"need reset_id >= 0 and num_slots >= 1, got {reset_id}, {num_slots}")
    return np.array(
        [_seed_from(campaign_seed, (DOMAIN_RESET, int(reset_id), s)) for s in range(num_slots)],
        dtype=np.int64,
    )


def perturbation_seed(campaign_seed: int, episode_seed: int) -> int:
    """Seed of the failure-inducing perturbation schedule of one source episode."""
    campaign_seed = _check_campaign_seed(campaign_seed)
    return _seed_from(campaign_seed, (DOMAIN_PERTURBATION, int(episode_seed) & 0xFFFFFFFF,
                                      int(episode_seed) >> 32))


def disturbance_seed(schedule_seed: int, episode_seed: int) -> int:
    """Seed of the Protocol B disturbances of one episode (the same for every policy from that reset)."""
    schedule_seed = _check_campaign_seed(schedule_seed)
    return _seed_from(schedule_seed, (DOMAIN_DISTURBANCE, int(episode_seed) & 0xFFFFFFFF, int(episode_seed) >> 32))
