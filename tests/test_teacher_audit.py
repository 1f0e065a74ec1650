"""Teacher audit on a tiny configuration: scripted expert + an untrained PPO checkpoint on a few states."""

import functools

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

pytest.importorskip("torch")
pytest.importorskip("rsl_rl")
pytest.importorskip("mujoco", reason="simulator tests need the 'sim' extra: pip install -e '.[sim]'")

from kintsugi_sim.campaign import STATE_COLUMNS  # noqa: E402
from kintsugi_sim.experts.ppo import ActorSpec, build_actor, save_checkpoint  # noqa: E402
from kintsugi_sim.task.snapshot import Snapshot  # noqa: E402
from kintsugi_sim.teachers.audit import (  # noqa: E402
    audit_experts,
    collect_off_nominal_states,
    run_teacher_audit,
    scripted_expert_factory,
)


@pytest.fixture(scope="module")
def states():
    return collect_off_nominal_states(n_states=6, seed=1, num_envs=4, max_per_episode=2)


@pytest.fixture(scope="module")
def untrained_checkpoint(tmp_path_factory):
    import torch

    torch.manual_seed(0)
    spec = ActorSpec(hidden_dims=(16,))
    return save_checkpoint(tmp_path_factory.mktemp("t") / "teacher_untrained.pt", build_actor(spec),
                           {"seed": 0}, spec)


@pytest.fixture(scope="module")
def audit(states, untrained_checkpoint):
    experts = audit_experts({"untrained": untrained_checkpoint}, noise_std=0.1)
    experts["scripted_quiet"] = functools.partial(scripted_expert_factory, noise_std=0.0)
    return run_teacher_audit(states, experts, attempts=2, campaign_seed=3, horizon=60, num_envs=4, n_resamples=200)


def test_off_nominal_states_come_from_failed_episodes_and_are_reproducible(states):
    assert list(states.columns) == [*STATE_COLUMNS, "eligible"] and len(states) == 6
    assert states["state_id"].is_unique and states["eligible"].all()
    assert (states["checkpoint_step"] % 20 == 0).all() and (states["checkpoint_step"] < 240).all()
    assert states.groupby("source_episode_id").size().max() <= 2
    for row in states.itertuples():
        snap = Snapshot.from_bytes(row.snapshot_bytes)  # recomputes and checks the content hash
        assert snap.state_id == row.state_id and snap.episode_step == row.checkpoint_step
    again = collect_off_nominal_states(n_states=6, seed=1, num_envs=4, max_per_episode=2)
    pd.testing.assert_frame_equal(states, again)


def test_every_expert_attempts_every_state_with_shared_branch_seeds(audit, states):
    out = audit.outcomes
    assert set(out["teacher"]) == {"untrained", "scripted", "scripted_quiet"}
    assert len(out) == 3 * len(states) * 2
    per = out.groupby(["teacher", "state_id"]).size()
    assert (per == 2).all() and set(per.index.get_level_values("state_id")) == set(states["state_id"])
    seeds = out.pivot_table(index=["state_id", "trial_index"], columns="teacher", values="branch_seed")
    assert (seeds.nunique(axis=1) == 1).all()  # common branch seeds across experts
    assert out.groupby("teacher")["expert_id"].nunique().eq(1).all()
    assert out.loc[out.teacher == "untrained", "expert_id"].iloc[0].startswith("ppo-v1(s0-")


def test_totals_and_agreement_match_independent_computations(audit):
    out = audit.outcomes
    totals = audit.totals.set_index("teacher")
    for teacher, group in out.groupby("teacher"):
        assert totals.loc[teacher, "successes"] == int(group["success"].sum())
        assert totals.loc[teacher, "trials"] == len(group)
    rates = out.pivot_table(index="state_id", columns="teacher", values="success", aggfunc="mean")
    agreement = audit.agreement
    assert len(agreement.groupby(["expert_a", "expert_b"])) == 3
    assert set(agreement["metric"]) == {"spearman", "agreement", "kappa", "mad"}
    row = agreement[(agreement.expert_a == "scripted") & (agreement.expert_b == "untrained")].set_index("metric")
    a, b = rates["scripted"].to_numpy(), rates["untrained"].to_numpy()
    # MAD and binary agreement at tau = 0.2 by hand; Spearman from scipy (NaN if one side is constant).
    assert row.loc["mad", "estimate"] == pytest.approx(np.mean(np.abs(a - b)))
    assert row.loc["agreement", "estimate"] == pytest.approx(np.mean((a >= 0.2) == (b >= 0.2)))
    if np.ptp(a) > 0 and np.ptp(b) > 0:
        assert row.loc["spearman", "estimate"] == pytest.approx(spearmanr(a, b).statistic)
    # The scripted expert recovers more than an untrained network from the same states.
    assert totals.loc["scripted", "successes"] > totals.loc["untrained", "successes"]


def test_audit_rejects_bad_input(states, untrained_checkpoint, tmp_path):
    with pytest.raises(ValueError, match="at least two experts"):
        run_teacher_audit(states, {"scripted": scripted_expert_factory})
    with pytest.raises(FileNotFoundError, match="teacher 'ghost'"):
        audit_experts({"ghost": tmp_path / "ghost.pt"})
    with pytest.raises(ValueError, match="attempts"):
        run_teacher_audit(states, audit_experts({"u": untrained_checkpoint}), attempts=0)


def test_states_from_source_tables_draws_only_failed_off_nominal_states(states):
    from kintsugi_sim.teachers.audit import states_from_source_tables

    snapshots = states.rename(columns={"source_episode_id": "episode_id", "snapshot_bytes": "bytes"})[
        ["state_id", "episode_id", "checkpoint_index", "checkpoint_step", "slot", "bytes"]].copy()
    failed = sorted(snapshots["episode_id"].unique())
    # Relabel the first two states as coming from a successful episode: they must never be drawn.
    snapshots.loc[snapshots.index[:2], "episode_id"] = "ok-episode"
    episodes = pd.DataFrame({"episode_id": [*failed, "ok-episode"], "policy_id": "p", "reset_id": 0,
                             "condition_id": "nominal", "success": [False] * len(failed) + [True]})
    drawn = states_from_source_tables(snapshots, episodes, n_states=3, seed=5)
    assert len(drawn) == 3 and drawn["eligible"].all()
    assert not set(drawn["state_id"]) & set(snapshots["state_id"].iloc[:2])
    shuffled = states_from_source_tables(snapshots.sample(frac=1.0, random_state=1), episodes, n_states=3, seed=5)
    assert list(shuffled["state_id"]) == list(drawn["state_id"])  # independent of row order
    with pytest.raises(ValueError, match="only 4 eligible states"):
        states_from_source_tables(snapshots, episodes, n_states=5)


def test_cli_audit_writes_the_branch_outcome_and_agreement_tables(states, untrained_checkpoint, tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app
    from kintsugi_stats.tables import read_table

    states_path = tmp_path / "states.parquet"
    states.iloc[:3].to_parquet(states_path, index=False)
    out, agreement = tmp_path / "audit.parquet", tmp_path / "agreement.parquet"
    result = CliRunner().invoke(app, ["teacher", "audit", "--checkpoint", str(untrained_checkpoint), "--states",
                                      str(states_path), "--attempts", "1", "--out", str(out),
                                      "--agreement-out", str(agreement)])
    assert result.exit_code == 0, result.output
    outcomes = read_table(out, "branch_outcomes")
    assert len(outcomes) == 2 * 3 and set(outcomes["teacher"]) == {"teacher_untrained", "scripted"}
    assert set(pd.read_parquet(agreement)["metric"]) == {"spearman", "agreement", "kappa", "mad"}
    assert "recoveries" in result.output
