"""Tests for kintsugi_stats.validation: one rule per kind of input, used by every statistics module."""

from __future__ import annotations

import inspect

import numpy as np
import pandas as pd
import pytest

import kintsugi_stats as ks
from kintsugi_stats import validation as v
from kintsugi_stats.expert_agreement import state_agreement


@pytest.mark.parametrize("check", [v.check_tau, v.check_alpha, v.check_confidence, v.check_margin])
def test_levels_are_open_unit_interval_and_accept_numpy_scalars(check):
    assert check(np.float64(0.2)) == 0.2 and isinstance(check(np.float32(0.5)), float)
    for bad in (0, 1, 0.0, 1.0, -0.1, 1.5, np.nan, True, "0.2", [0.2], np.array([0.2])):
        with pytest.raises(ValueError, match="strictly between 0 and 1"):
            check(bad)


def test_tau_has_one_rule_across_modules():
    # τ = 0 or 1 puts every state on one side: rejected the same way by intervals, agreement and curves.
    for call in (
        lambda: ks.threshold_status(1, 5, tau=1.0),
        lambda: ks.teacher_agreement([0.1, 0.5], [0.2, 0.6], tau=0.0, resampling=ks.Resampling(rng=0)),
        lambda: ks.analyze_curve([0, 10], [0, 1], [5, 5], tau=1.0),
    ):
        with pytest.raises(ValueError, match="tau must lie strictly between 0 and 1"):
            call()


def test_integer_settings_have_one_rule():
    assert v.check_int_at_least(np.int64(3), "steps", 1) == 3
    assert isinstance(v.check_int_at_least(np.int32(0), "seed", 0), int)
    for bad, minimum in ((0, 1), (-1, 0), (3.0, 1), (2.5, 1), (True, 0), (np.bool_(True), 0), ("3", 1), (None, 0)):
        with pytest.raises(ValueError, match=f"steps must be an integer >= {minimum}, got"):
            v.check_int_at_least(bad, "steps", minimum)


def test_settings_objects_reject_a_float_count_by_its_field_name():
    # Each settings object that used to hand-roll the check now names its field through the same rule.
    from kintsugi_sim.campaign_config import CampaignConfig
    from kintsugi_sim.task.continuation import ContinuationProtocol
    from kintsugi_stats.downstream.config import EvaluationSettings, RecordingSettings, TrainingRunSettings
    from kintsugi_stats.training_manifest import TrainingSettings

    for build, message in (
        (lambda: RecordingSettings(seed=1.0), "record.seed must be an integer >= 0"),
        (lambda: RecordingSettings(hold_steps=-1), "record.hold_steps must be an integer >= 0"),
        (lambda: RecordingSettings(attempts=2.0), "record.attempts must be an integer >= 1"),
        (lambda: TrainingRunSettings(threads=0), "train.threads must be an integer >= 1"),
        (lambda: EvaluationSettings(envs=True), "eval.envs must be an integer >= 1"),
        (lambda: TrainingSettings(steps=10.0, batch_size=2, nominal_frames=0, seeds=(1,)),
         "TrainingSettings.steps must be an integer >= 1"),
        (lambda: CampaignConfig(campaign_seed=-1), "CampaignConfig.campaign_seed must be an integer >= 0"),
        (lambda: ContinuationProtocol(horizon=0), r"horizon \(policy steps\) must be an integer >= 1"),
    ):
        with pytest.raises(ValueError, match=message):
            build()


def test_ladder_and_curve_budgets():
    assert v.check_ladder_budgets((5, np.int64(15), 30.0)) == (5, 15, 30)
    for bad in ((), (15, 5), (5, 5), (0, 5), (5, 7.5), None):
        with pytest.raises(ValueError, match="strictly increasing positive integers"):
            v.check_ladder_budgets(bad)
    np.testing.assert_array_equal(v.check_budget_axis([0.25, 1.0]), [0.25, 1.0])
    with pytest.raises(ValueError, match=r"budgets\[0\] = 0.0"):
        v.check_budget_axis([0.0, 1.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        v.check_budget_axis([1.0, 1.0])


def test_resolve_rng_records_the_seed_and_rejects_bad_input():
    generator, seed = v.resolve_rng(7)
    assert seed == 7 and generator.random() == np.random.default_rng(7).random()
    assert v.resolve_rng(np.random.default_rng(1))[1] is None
    assert v.resolve_rng(None)[1] is not None
    for bad in (-1, 1.5, "7", True):
        with pytest.raises(TypeError, match="rng must be"):
            v.resolve_rng(bad)


def test_state_column_rule():
    assert v.resolve_state_column(pd.DataFrame({"state_id": [1]}), None) == "state_id"
    assert v.resolve_state_column(pd.DataFrame({"start_id": [1]}), None) == "start_id"
    assert v.resolve_state_column(pd.DataFrame({"x": [1]}), "x") == "x"
    with pytest.raises(ValueError, match="has both"):
        v.resolve_state_column(pd.DataFrame({"state_id": [1], "start_id": [1]}), None)
    with pytest.raises(KeyError, match="missing column"):
        v.resolve_state_column(pd.DataFrame({"state_id": [1]}), "start_id")


def test_column_checks_name_the_column_and_rows():
    table = pd.DataFrame({"success": [1.0, np.nan, 0.0], "state_id": ["a", None, "b"]})
    with pytest.raises(ValueError, match=r"'state_id' has missing values at rows \[1\]"):
        v.require_no_missing(table, ["state_id"], "branch outcomes")
    with pytest.raises(ValueError, match=r"'success' has missing outcomes at rows \[1\]"):
        v.binary_outcome(table, "success")
    with pytest.raises(KeyError, match=r"missing column\(s\) \['trial'\]"):
        v.require_columns(table, ["trial"])


def test_every_bootstrap_defaults_to_the_same_number_of_resamples():
    # Each takes one Resampling whose default (None -> Resampling()) holds the package's number of resamples.
    for function in (ks.state_bootstrap_ci, ks.hierarchical_bootstrap, ks.teacher_agreement,
                     ks.pairwise_teacher_agreement, ks.efficiency_ratio, ks.paired_difference, state_agreement):
        assert inspect.signature(function).parameters["resampling"].default is None, function
    assert ks.Resampling().n_resamples == v.DEFAULT_RESAMPLES
    assert v.DEFAULT_RESAMPLES == 10_000  # the paper's state bootstrap (Sec. V-D)


def test_intervals_and_sequences_share_the_count_check():
    from kintsugi_stats.intervals import validate_counts as from_intervals

    assert from_intervals is v.validate_counts
    with pytest.raises(ValueError, match="successes must not exceed trials"):
        ks.beta_binomial_cs(6, 5)
    with pytest.raises(ValueError, match="successes must not exceed trials"):
        ks.wilson_interval(6, 5)
