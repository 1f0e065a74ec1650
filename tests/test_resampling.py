"""Tests for kintsugi_stats.resampling (the one settings object of every bootstrap estimator).

Independent references: ``scipy.stats.bootstrap`` (percentile and BCa intervals of a mean, which draw their
resamples as ``rng.integers(0, n, (n_resamples, n))`` from the Generator they are given, so a state bootstrap
over one-attempt states given the same seed must return the same interval), and plain loops over index draws
of ``np.random.default_rng(seed)`` for the hierarchical bootstrap and the agreement metrics. Each estimator
drew from ``np.random.default_rng(seed)`` before it took a :class:`Resampling`, so these also pin that its
results did not change.
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import kintsugi_stats as ks
from kintsugi_stats import Resampling
from kintsugi_stats.expert_agreement import state_agreement
from kintsugi_stats.validation import DEFAULT_RESAMPLES


def test_defaults_follow_the_package_and_scipy():
    settings = Resampling()
    assert settings.n_resamples == DEFAULT_RESAMPLES == 10_000
    assert settings.confidence == 0.95 and settings.rng is None and settings.method == "percentile"
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.n_resamples = 5  # type: ignore[misc]
    numpy_scalars = Resampling(n_resamples=np.int64(50), confidence=np.float64(0.9))
    assert type(numpy_scalars.n_resamples) is int and type(numpy_scalars.confidence) is float


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"n_resamples": 0}, ValueError, "n_resamples must be an integer >= 1, got 0"),
        ({"n_resamples": 2.5}, ValueError, "n_resamples must be an integer >= 1, got 2.5"),
        ({"n_resamples": True}, ValueError, "n_resamples must be an integer >= 1, got True"),
        ({"confidence": 95}, ValueError, "confidence must lie strictly between 0 and 1, got 95"),
        ({"confidence": 1.0}, ValueError, "confidence must lie strictly between 0 and 1, got 1.0"),
        ({"confidence": 0}, ValueError, "confidence must lie strictly between 0 and 1, got 0"),
        ({"method": "BCa"}, ValueError, r"method must be one of \('percentile', 'bca'\), got 'BCa'"),
        ({"method": "basic"}, ValueError, "method must be one of .*got 'basic'"),
        ({"rng": -1}, TypeError, "rng must be a non-negative int.*got -1"),
        ({"rng": "7"}, TypeError, "rng must be .*got '7'"),
        ({"rng": 1.5}, TypeError, "rng must be .*got 1.5"),
    ],
)
def test_bad_settings_raise_naming_the_field_and_value(kwargs, error, message):
    with pytest.raises(error, match=message):
        Resampling(**kwargs)


def test_generator_is_numpy_default_rng_of_the_seed():
    settings = Resampling(rng=5)
    expected = np.random.default_rng(5).integers(0, 1_000, size=(3, 50))
    np.testing.assert_array_equal(settings.generator().integers(0, 1_000, size=(3, 50)), expected)
    # A seed gives a fresh stream per call: two estimates from one settings object draw the same.
    np.testing.assert_array_equal(settings.generator().integers(0, 1_000, size=(3, 50)), expected)
    assert settings.generator_and_seed()[1] == 5
    sequence = np.random.SeedSequence(11)
    np.testing.assert_array_equal(Resampling(rng=sequence).generator().random(20),
                                  np.random.default_rng(sequence).random(20))
    generator = np.random.default_rng(3)
    assert Resampling(rng=generator).generator() is generator  # used as is, and it advances
    assert Resampling(rng=generator).generator_and_seed()[1] is None
    fresh = [Resampling().generator_and_seed()[1] for _ in range(2)]
    assert None not in fresh and fresh[0] != fresh[1]  # OS entropy, recorded so the run can be repeated


def _one_attempt_table(n_states: int = 40, seed: int = 0) -> tuple[pd.DataFrame, np.ndarray]:
    y = np.random.default_rng(seed).random(n_states) < 0.4
    return pd.DataFrame({"state_id": np.arange(n_states), "success": y}), y.astype(float)


@pytest.mark.parametrize("method, scipy_method", [("percentile", "percentile"), ("bca", "BCa")])
def test_state_bootstrap_equals_scipy_bootstrap_given_the_same_seed(method, scipy_method):
    # One attempt per state: the state bootstrap of the state mean is scipy's bootstrap of a mean. 5 000
    # resamples span three of the estimator's 2 000-row blocks, so the blocks must continue one stream.
    table, y = _one_attempt_table()
    result = ks.state_bootstrap_ci(table, resampling=Resampling(n_resamples=5_000, confidence=0.9, rng=7,
                                                                method=method))
    reference = stats.bootstrap((y,), np.mean, n_resamples=5_000, confidence_level=0.9, method=scipy_method,
                                rng=np.random.default_rng(7))
    assert result.method == method and result.confidence == 0.9 and result.n_resamples == 5_000
    assert result.seed == 7
    # Same draws; only the quantile arithmetic (np.quantile of q against np.percentile of 100 q) may differ.
    assert result.lower == pytest.approx(reference.confidence_interval.low, rel=1e-12, abs=1e-15)
    assert result.upper == pytest.approx(reference.confidence_interval.high, rel=1e-12, abs=1e-15)
    assert result.standard_error == pytest.approx(reference.standard_error, rel=1e-12)


def test_hierarchical_bootstrap_equals_a_loop_over_the_seeds_draws():
    rng = np.random.default_rng(2)
    rows = [{"training_seed": s, "start_id": f"s{j}", "attempt_index": a, "success": bool(rng.random() < 0.2 + j / 20)}
            for s in range(3) for j in range(8) for a in range(2)]
    table = pd.DataFrame(rows)
    result = ks.hierarchical_bootstrap(table, resampling=Resampling(n_resamples=500, confidence=0.8, rng=13))
    cells = table.groupby(["training_seed", "start_id"])["success"]
    successes = cells.sum().unstack().to_numpy(float)  # (seed, state), states in sorted order
    attempts = cells.size().unstack().to_numpy(float)
    draws = np.random.default_rng(13)
    seed_draws = draws.integers(0, 3, size=(500, 3))  # the seeds of every resample, then the states
    state_draws = draws.integers(0, 8, size=(500, 8))
    resampled = [np.mean([successes[s, states].sum() / attempts[s, states].sum() for s in seeds])
                 for seeds, states in zip(seed_draws, state_draws)]
    lower, upper = np.quantile(resampled, [0.1, 0.9])
    assert result.lower == pytest.approx(lower, rel=1e-12) and result.upper == pytest.approx(upper, rel=1e-12)
    assert result.seed == 13 and result.n_resamples == 500


def test_teacher_agreement_equals_a_loop_over_the_seeds_draws():
    rng = np.random.default_rng(1)
    p_a, p_b = rng.uniform(size=25), rng.uniform(size=25)
    result = ks.teacher_agreement(p_a, p_b, 0.3, resampling=Resampling(n_resamples=700, confidence=0.8, rng=5))
    index = np.random.default_rng(5).integers(0, 25, size=(700, 25))
    mad = np.abs(p_a[index] - p_b[index]).mean(axis=1)
    row = result.table.set_index("metric").loc["mad"]
    np.testing.assert_allclose([row["lower"], row["upper"]], np.quantile(mad, [0.1, 0.9]), rtol=1e-12)
    assert result.seed == 5 and result.confidence == 0.8


def _agreement_inputs():
    rng = np.random.default_rng(3)
    outcomes = pd.DataFrame([{"expert_id": e, "state_id": s, "success": bool(rng.random() < s / 10)}
                             for e in ("x", "y") for s in range(10) for _ in range(5)])
    curves = []
    for expert, shift in (("a", 0), ("b", 1)):
        trials = np.full(12, 10)
        curves.append(pd.DataFrame({
            "campaign_id": "c", "expert_id": expert, "source_episode_id": np.repeat(["e0", "e1", "e2"], 4),
            "checkpoint_index": np.tile(np.arange(4), 3), "checkpoint_step": np.tile(np.arange(4) * 10, 3),
            "state_id": [f"e{e}-{i}" for e in range(3) for i in range(4)],
            "successes": (np.arange(12) + shift) % 11, "trials": trials,
        }))
    return outcomes, curves


@pytest.mark.parametrize("name", ["hierarchical_bootstrap", "teacher_agreement", "pairwise_teacher_agreement",
                                  "paired_difference", "efficiency_ratio", "state_agreement"])
def test_percentile_only_estimators_refuse_bca_naming_the_field(name):
    outcomes, (curves_a, curves_b) = _agreement_inputs()
    bca = Resampling(n_resamples=100, rng=0, method="bca")
    table = pd.DataFrame({"training_seed": np.repeat([0, 1], 4), "start_id": np.tile(["s0", "s1"], 4),
                          "variant": np.tile(np.repeat(["a", "b"], 2), 2), "success": [1, 0, 1, 1, 0, 0, 1, 0]})
    calls = {
        "hierarchical_bootstrap": lambda: ks.hierarchical_bootstrap(table, resampling=bca),
        "teacher_agreement": lambda: ks.teacher_agreement([0.1, 0.5, 0.9], [0.2, 0.4, 0.8], resampling=bca),
        "pairwise_teacher_agreement": lambda: ks.pairwise_teacher_agreement(outcomes, resampling=bca),
        "paired_difference": lambda: ks.paired_difference(table, "a", "b", resampling=bca, strata=()),
        "efficiency_ratio": lambda: ks.efficiency_ratio([1.0, 2.0], [0.2, 0.5], [1.0, 2.0], [0.3, 0.5], q=0.4,
                                                        resampling=bca),
        "state_agreement": lambda: state_agreement(curves_a, curves_b, resampling=bca),
    }
    with pytest.raises(ValueError, match=rf"{name} builds percentile intervals only; got resampling.method='bca'"):
        calls[name]()
    assert ks.state_bootstrap_ci(table, "start_id", resampling=bca).method == "bca"  # the one that offers BCa


def test_estimators_take_only_the_settings_object():
    for function in (ks.teacher_agreement, ks.pairwise_teacher_agreement, ks.state_bootstrap_ci,
                     ks.hierarchical_bootstrap, ks.paired_difference, ks.efficiency_ratio, state_agreement):
        parameters = inspect.signature(function).parameters
        assert parameters["resampling"].default is None, function.__name__
        assert not {"n_resamples", "confidence", "rng", "method"} & set(parameters), function.__name__
    with pytest.raises(TypeError, match="resampling must be a kintsugi_stats.Resampling or None, got dict"):
        ks.state_bootstrap_ci(_one_attempt_table()[0], resampling={"n_resamples": 100})


def test_non_inferiority_refuses_a_resampling_at_another_level():
    table = pd.DataFrame({"training_seed": np.repeat([0, 1, 2], 4), "start_id": np.tile(["s0", "s1"], 6),
                          "variant": np.tile(np.repeat(["a", "b"], 2), 3), "success": np.arange(12) % 3 > 0})
    with pytest.raises(ValueError, match=r"resampling.confidence=0.9 differs from confidence=0.95"):
        ks.non_inferiority(table, "a", "b", 0.05, resampling=Resampling(confidence=0.9), strata=())
    same = ks.non_inferiority(table, "a", "b", 0.05, method="bootstrap", strata=(),
                              resampling=Resampling(n_resamples=200, rng=4))
    again = ks.non_inferiority(table, "a", "b", 0.05, method="bootstrap", strata=(),
                               resampling=Resampling(n_resamples=200, rng=4))
    assert same.lower_bound == again.lower_bound and same.seed == 4
