"""Seed schedule of Protocol G: one recorded root seed per stage, everything else derived from it.

Calibration and evaluation continuations use the branch-seed schedule of :mod:`kintsugi_sim.seeds`
under *different* campaign seeds, so an evaluation attempt never reuses a calibration seed (the two
schedules are disjoint up to a 2**-63 hash collision, which :func:`check_disjoint_seeds` rules out for a
concrete frozen set).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from kintsugi_sim.seeds import branch_seeds

#: Root of the candidate collection (reset, teacher-noise and perturbation seeds of every condition).
POOL_SEED = 20261706
#: Campaign seed of the 15 calibration continuations per candidate.
CALIBRATION_SEED = 20261707
#: Campaign seed of the 5 evaluation attempts per frozen state and of the nominal-start episodes.
EVALUATION_SEED = 20261708

#: Spawn-key domains under the Protocol G roots (kept apart from :mod:`kintsugi_sim.seeds`' 1–3).
DOMAIN_CONDITION = 11
DOMAIN_PERTURBATION = 12
DOMAIN_NOMINAL = 13


def _seed(root: int, *key: int) -> int:
    words = np.random.SeedSequence(int(root), spawn_key=tuple(int(k) for k in key)).generate_state(2, np.uint32)
    return ((int(words[1]) << 32) | int(words[0])) & ((1 << 63) - 1)


def condition_seed(root: int, clutter_seed: int, profile_index: int) -> int:
    """Campaign seed of one condition's candidate collection (reset and teacher seeds derive from it)."""
    return _seed(root, DOMAIN_CONDITION, clutter_seed, profile_index)


def perturbation_rng(root: int, state_id: str, perturbation_index: int) -> np.random.Generator:
    """Generator of perturbation ``perturbation_index`` of the state ``state_id`` (a hex content hash)."""
    words = [int(state_id[i:i + 8], 16) for i in (0, 8)]
    return np.random.default_rng(_seed(root, DOMAIN_PERTURBATION, *words, perturbation_index))


def nominal_reset_seeds(root: int, clutter_seed: int, profile_index: int, episodes: int) -> np.ndarray:
    """Reset seeds of the nominal-start episodes of one condition, int64 shape (episodes,)."""
    return np.array([_seed(root, DOMAIN_NOMINAL, clutter_seed, profile_index, k) for k in range(episodes)],
                    dtype=np.int64)


def check_disjoint_seeds(state_ids: Iterable[str], calibration_trials: int, evaluation_trials: int,
                         calibration_seed: int = CALIBRATION_SEED, evaluation_seed: int = EVALUATION_SEED) -> None:
    """Raise ``ValueError`` if any evaluation branch seed of these states equals a calibration seed."""
    if calibration_seed == evaluation_seed:
        raise ValueError(f"calibration and evaluation campaign seeds must differ, both are {calibration_seed}")
    for state_id in state_ids:
        cal = set(branch_seeds(calibration_seed, state_id, range(calibration_trials)).tolist())
        ev = set(branch_seeds(evaluation_seed, state_id, range(evaluation_trials)).tolist())
        if cal & ev:
            raise ValueError(f"state {state_id}: evaluation seed(s) {sorted(cal & ev)} reuse calibration seeds")
