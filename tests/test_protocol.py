"""The protocol constants are written once: every config default reads them from kintsugi_stats.protocol."""

import inspect

from kintsugi_stats import protocol
from kintsugi_stats.curves import curve_table
from kintsugi_stats.downstream.config import DownstreamConfig
from kintsugi_stats.ladder import plan_next_stage


def test_constants_are_consistent_with_the_paper_protocol():
    # Paper Sec. III-B / IV: ladder 5 -> 15 -> 30, H = 240 inside the 250-step native budget, 5 warm-up steps.
    assert list(protocol.LADDER_BUDGETS) == sorted(set(protocol.LADDER_BUDGETS))
    assert protocol.FIRST_STAGE_TRIALS == protocol.LADDER_BUDGETS[0]
    assert protocol.WARMUP_STEPS < protocol.HORIZON < protocol.EPISODE_STEPS
    assert protocol.TAU in protocol.TAUS and 0 < protocol.TAU < 1
    assert len(set(protocol.TRAINING_SEEDS)) == len(protocol.TRAINING_SEEDS)


def test_statistics_defaults_read_the_protocol():
    assert inspect.signature(plan_next_stage).parameters["budgets"].default is protocol.LADDER_BUDGETS
    assert inspect.signature(plan_next_stage).parameters["tau"].default is protocol.TAU
    assert inspect.signature(curve_table).parameters["tau"].default is protocol.TAU
    downstream = DownstreamConfig()
    assert downstream.training_seeds == protocol.TRAINING_SEEDS
    assert (downstream.eval.attempts_a, downstream.eval.attempts_g) == (protocol.PROTOCOL_A_ATTEMPTS,
                                                              protocol.PROTOCOL_G_ATTEMPTS)
    assert (downstream.record.attempts, downstream.record.horizon) == (protocol.RECORD_ATTEMPTS, protocol.HORIZON)


def test_simulator_configs_read_the_protocol():
    from kintsugi_sim.campaign_config import CampaignConfig
    from kintsugi_sim.recovery.record import RecordConfig
    from kintsugi_sim.task.config import TaskConfig

    assert TaskConfig().max_episode_steps is protocol.EPISODE_STEPS
    campaign = CampaignConfig()
    assert (campaign.budgets, campaign.tau, campaign.horizon, campaign.warmup_steps) == (
        protocol.LADDER_BUDGETS, protocol.TAU, protocol.HORIZON, protocol.WARMUP_STEPS)
    record = RecordConfig()
    assert (record.attempts, record.horizon) == (protocol.RECORD_ATTEMPTS, protocol.HORIZON)
