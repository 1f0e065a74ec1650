"""One settings object for every bootstrap estimator: resamples, level, randomness and interval method.

Modelled on the bootstrap arguments of :func:`scipy.stats.bootstrap` (``n_resamples``,
``confidence_level``, ``method``, ``rng``), gathered into one frozen value so that the estimators of
:mod:`kintsugi_stats.bootstrap`, :mod:`kintsugi_stats.agreement`, :mod:`kintsugi_stats.comparisons`,
:mod:`kintsugi_stats.efficiency` and :mod:`kintsugi_stats.expert_agreement` take the same settings the
same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from kintsugi_stats.validation import (
    DEFAULT_RESAMPLES,
    RngLike,
    check_choice,
    check_confidence,
    check_resamples,
    resolve_rng,
)

__all__ = ["INTERVAL_METHODS", "Resampling", "resolve_resampling"]

#: Interval methods a :class:`Resampling` may name (``scipy.stats.bootstrap``'s ``"percentile"`` and ``"BCa"``).
INTERVAL_METHODS = ("percentile", "bca")


@dataclass(frozen=True)
class Resampling:
    """Settings of a bootstrap: how many resamples, at what level, from which random stream, which interval.

    The fields follow :func:`scipy.stats.bootstrap`: ``n_resamples`` is its ``n_resamples``,
    ``confidence`` its ``confidence_level``, ``method`` its ``method`` (lower case; ``"basic"`` is not
    offered) and ``rng`` its ``rng``.

    Parameters
    ----------
    n_resamples : int
        Number of bootstrap resamples, a positive integer (default
        :data:`kintsugi_stats.validation.DEFAULT_RESAMPLES`, 10 000). A percentile interval needs at least
        ``ceil(2 / (1 − confidence))`` (40 at 95 %); the estimators that build one check that.
    confidence : float
        Two-sided confidence level, strictly between 0 and 1 (0.95, not 95).
    rng : int, numpy.random.SeedSequence, numpy.random.Generator or None
        Source of the resampling draws. A non-negative int or a SeedSequence seeds a fresh Generator on
        every call of :meth:`generator` (the same draws each time) and is recorded as the result's
        ``seed``; ``None`` draws fresh OS entropy per call, also recorded. A Generator is used as is and
        advances: two estimates given one ``Resampling`` holding a Generator get different draws, and its
        state is the caller's to record.
    method : {"percentile", "bca"}
        Equal-tailed percentile interval, or bias-corrected and accelerated (BCa). Estimators that build
        only percentile intervals refuse ``"bca"``.

    Raises
    ------
    ValueError
        ``n_resamples`` not a positive integer, ``confidence`` outside (0, 1) or ``method`` not one of
        :data:`INTERVAL_METHODS`; the message names the field and value.
    TypeError
        ``rng`` not a non-negative int, SeedSequence, Generator or None
        (:func:`kintsugi_stats.validation.resolve_rng`).

    Examples
    --------
    >>> settings = Resampling(n_resamples=2_000, rng=7)
    >>> settings.generator().integers(0, 10, 3).tolist() == np.random.default_rng(7).integers(0, 10, 3).tolist()
    True
    """

    n_resamples: int = DEFAULT_RESAMPLES
    confidence: float = 0.95
    rng: RngLike = None
    method: Literal["percentile", "bca"] = "percentile"

    def __post_init__(self) -> None:
        # Normalise NumPy scalars to Python numbers so results and reprs do not depend on the caller's types.
        object.__setattr__(self, "n_resamples", check_resamples(self.n_resamples))
        object.__setattr__(self, "confidence", check_confidence(self.confidence))
        check_choice(self.method, INTERVAL_METHODS, "method")
        if self.rng is not None:  # None would draw OS entropy here; it is drawn when the generator is made
            resolve_rng(self.rng)  # the package's one rule for seeds; draws nothing from a Generator

    def generator_and_seed(self) -> tuple[np.random.Generator, int | None]:
        """The Generator to draw from and the seed to record (:func:`kintsugi_stats.validation.resolve_rng`).

        Returns
        -------
        generator : numpy.random.Generator
            For an int or SeedSequence ``rng`` the stream of ``np.random.default_rng(rng)``; ``rng`` itself
            when it is a Generator.
        seed : int or None
            SeedSequence entropy (the int seed itself for an int ``rng``); ``None`` for a Generator.
        """
        return resolve_rng(self.rng)

    def generator(self) -> np.random.Generator:
        """The Generator to draw from: ``np.random.default_rng(rng)`` (``rng`` itself when a Generator)."""
        return self.generator_and_seed()[0]

    def require_method(self, supported: tuple[str, ...], what: str) -> None:
        """Raise ``ValueError`` naming ``resampling.method`` when ``what`` builds no interval of that kind."""
        if self.method not in supported:
            raise ValueError(
                f"{what} builds {' or '.join(supported)} intervals only; got resampling.method={self.method!r}"
            )


def resolve_resampling(resampling: Resampling | None) -> Resampling:
    """``resampling``, or the defaults ``Resampling()`` for ``None``; anything else raises ``TypeError``."""
    if resampling is None:
        return Resampling()
    if not isinstance(resampling, Resampling):
        raise TypeError(f"resampling must be a kintsugi_stats.Resampling or None, got {type(resampling).__name__}")
    return resampling
