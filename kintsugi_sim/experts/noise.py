"""Continuation noise ν shared by the experts: seeded per-slot Gaussian noise, i.i.d. or AR(1) in time.

One :class:`numpy.random.Generator` per slot, re-seeded by :meth:`AR1Noise.reset` with the trial's branch
seed, so a slot's noise sequence depends only on its seed — never on which slot, batch or worker runs the
trial.  Each generator fills blocks of 256 control steps of standard normals at a time (one call per block
instead of one per step); because a :class:`numpy.random.Generator` draws its normals one after another,
the block holds exactly the values that 256 successive per-step draws of six normals would give.

With correlation ρ = 0 the draws are i.i.d. per control step.  With ρ ∈ (0, 1) they form the stationary
AR(1) process

    e_0 = ξ_0,        e_t = ρ e_{t−1} + √(1 − ρ²) ξ_t,        ξ_t i.i.d. N(0, 1),

whose marginal is N(0, 1) at every step (Var e_t = ρ² + 1 − ρ² = 1 by induction) and whose autocorrelation
at lag k is ρ^k; an excursion lasts about 1 / (1 − ρ) control steps.  The expert multiplies the draw by
its stationary standard deviation σ (action units).
"""

from __future__ import annotations

import numpy as np

__all__ = ["AR1Noise", "NOISE_BLOCK"]

#: Control steps of standard normals each slot's generator draws at once.
NOISE_BLOCK = 256


class AR1Noise:
    """Per-slot seeded standard-normal noise, i.i.d. (ρ = 0) or a stationary AR(1) chain (ρ > 0).

    Parameters
    ----------
    num_envs : int
        Number of slots N.
    dim : int
        Channels per slot (6: the motion channels of the 7-D action).
    correlation : float
        AR(1) coefficient ρ ∈ [0, 1) per control step (0 = i.i.d.).
    seed : int
        Seed of the initial per-slot generators (:meth:`reset` replaces them with branch seeds).

    Attributes
    ----------
    seeds : numpy.ndarray, shape (N,), int64
        The current seed of every slot.
    rngs : list of numpy.random.Generator
        The per-slot generators (an expert may draw other per-slot randomness from them, e.g. the
        scripted expert's drop events; that changes the noise sequence, so it is part of that expert).
    """

    def __init__(self, num_envs: int, dim: int = 6, correlation: float = 0.0, seed: int = 0) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not (np.isfinite(correlation) and 0.0 <= correlation < 1.0):
            raise ValueError(f"noise_correlation must be in [0, 1), got {correlation}")
        self.num_envs, self.dim, self.correlation = int(num_envs), int(dim), float(correlation)
        self.seeds = np.random.SeedSequence(seed).generate_state(self.num_envs, np.uint32).astype(np.int64)
        self.rngs = [np.random.default_rng(int(s)) for s in self.seeds]
        self._block = np.zeros((self.num_envs, NOISE_BLOCK, self.dim))
        self._pos = np.full(self.num_envs, NOISE_BLOCK)  # block exhausted -> drawn on first use
        self._state = np.zeros((self.num_envs, self.dim))
        self._fresh = np.ones(self.num_envs, dtype=bool)  # next draw starts the AR(1) chain

    def reset(self, slots: np.ndarray, seeds: np.ndarray) -> None:
        """Re-seed ``slots`` with ``seeds`` (one non-negative int per slot) and restart their chains.

        Raises
        ------
        ValueError
            If ``slots`` and ``seeds`` differ in length.
        IndexError
            If a slot is outside ``[0, num_envs)``.
        """
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        seeds = np.asarray(seeds, dtype=np.int64).reshape(-1)
        if slots.shape != seeds.shape:
            raise ValueError(f"reset: {len(slots)} slots but {len(seeds)} seeds")
        if slots.size and (slots.min() < 0 or slots.max() >= self.num_envs):
            raise IndexError(f"reset: slots {slots.tolist()} out of range for num_envs={self.num_envs}")
        for slot, seed in zip(slots, seeds):
            self.seeds[slot] = seed
            self.rngs[slot] = np.random.default_rng(int(seed))
            self._pos[slot] = NOISE_BLOCK
            self._fresh[slot] = True

    def draw(self) -> np.ndarray:
        """The next noise value of every slot, shape (N, dim), standard-normal marginals."""
        for slot in np.flatnonzero(self._pos >= NOISE_BLOCK):
            self._block[slot] = self.rngs[slot].standard_normal((NOISE_BLOCK, self.dim))
            self._pos[slot] = 0
        white = self._block[np.arange(self.num_envs), self._pos]
        self._pos += 1
        if self.correlation == 0.0:
            return white
        rho = self.correlation
        chained = rho * self._state + np.sqrt(1.0 - rho * rho) * white
        self._state = np.where(self._fresh[:, None], white, chained)
        self._fresh[:] = False
        return self._state.copy()

    def tag(self) -> str:
        """``",rho=<ρ>"`` for correlated noise, empty for i.i.d. (the suffix experts put in ``expert_id``)."""
        return f",rho={self.correlation:g}" if self.correlation > 0 else ""
