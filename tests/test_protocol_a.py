"""Protocol A frozen recovery states (kintsugi_sim.recovery.protocol_a, ``kintsugi recovery protocol-a``).

The hand-made campaign of test_recovery (three failed 250-step episodes, checkpoints every 10 steps), with
every episode held out and one stretch of ``e-end`` made medium (18/30), so all three bins have candidates.
"""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_sim.recovery.protocol_a import FROZEN_COLUMNS, protocol_a_candidates, select_protocol_a
from kintsugi_stats.frozen_set import FrozenSetIntegrityError, read_frozen_set

from test_recovery import _tables

POLICY = {"e-frontier": "v0_s42", "e-fallback": "teacher", "e-end": "v0_s1234", "e-success": "v0_s42"}


def _held_out_tables():
    episodes, traces, snapshots, outcomes = _tables()
    episodes = episodes.assign(historical=False, policy_id=episodes["episode_id"].map(POLICY))
    medium = (outcomes["source_episode_id"] == "e-end") & outcomes["checkpoint_step"].between(100, 150)
    outcomes.loc[medium, "success"] = outcomes.loc[medium, "trial_index"] < 18
    return episodes, traces, snapshots, outcomes


@pytest.fixture(scope="module")
def selected():
    episodes, traces, snapshots, outcomes = _held_out_tables()
    candidates, windows = protocol_a_candidates(outcomes, episodes, traces, snapshots)
    return candidates, windows, select_protocol_a(candidates, windows, per_bin=2)


def test_candidates_are_the_measured_checkpoints_inside_each_window(selected):
    candidates, windows, _ = selected
    for row in candidates.itertuples(index=False):
        window = windows.set_index("source_episode_id").loc[row.source_episode_id]
        assert window.t_dev <= row.checkpoint_step <= window.t_f
        assert 0.0 <= row.depth <= 1.0
    # e-frontier's window ends at its frontier (170), e-fallback's at its last drop (150), e-end's at the end
    last = candidates.groupby("source_episode_id")["checkpoint_step"].max().to_dict()
    assert last == {"e-frontier": 170, "e-fallback": 150, "e-end": 240}
    assert set(candidates["condition_id"]) == {"v0_s42", "teacher", "v0_s1234"}


def test_selection_is_balanced_round_robin_and_never_below_tau(selected):
    _, _, result = selected
    frozen = result.frozen
    assert list(frozen.columns) == list(FROZEN_COLUMNS)
    assert frozen.groupby("bin").size().to_dict() == {"easy": 2, "hard": 2, "medium": 2}
    assert (frozen["p_hat"] >= 0.2).all()
    # easy: round-robin over teacher, v0_s1234 (no easy state), v0_s42 -> one each from teacher and v0_s42
    easy = frozen[frozen["bin"] == "easy"]
    assert sorted(easy["source_policy"]) == ["teacher", "v0_s42"]
    # hard (12/30) and medium (18/30) exist only in e-end
    assert set(frozen.loc[frozen["bin"] != "easy", "source_episode_id"]) == {"e-end"}
    medium = frozen[frozen["bin"] == "medium"]
    assert medium["checkpoint_step"].between(100, 150).all() and (medium["p_hat"] == 0.6).all()


def test_selection_ignores_row_order(selected):
    episodes, traces, snapshots, outcomes = _held_out_tables()
    shuffled = outcomes.sample(frac=1.0, random_state=3).reset_index(drop=True)
    candidates, windows = protocol_a_candidates(shuffled, episodes, traces, snapshots)
    again = select_protocol_a(candidates, windows, per_bin=2).frozen
    pd.testing.assert_frame_equal(again, selected[2].frozen)


def test_historical_episodes_are_refused():
    episodes, traces, snapshots, outcomes = _held_out_tables()
    episodes.loc[episodes["episode_id"] == "e-end", "historical"] = True
    with pytest.raises(ValueError, match="held-out episodes.*e-end"):
        protocol_a_candidates(outcomes, episodes, traces, snapshots)


def test_short_bin_raises(selected):
    candidates, windows, _ = selected
    with pytest.raises(ValueError, match="bin 'hard' has 13 candidates"):
        select_protocol_a(candidates, windows, per_bin=30)


def test_cli_freezes_once_with_snapshots_in_frozen_order(tmp_path):
    from kintsugi_sim.cli import app

    episodes, traces, snapshots, outcomes = _held_out_tables()
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    episodes.to_parquet(corpus / "source_episodes.parquet", index=False)
    traces.to_parquet(corpus / "source_traces.parquet", index=False)
    snapshots.assign(bytes=[s.encode() for s in snapshots["state_id"]]).to_parquet(corpus / "snapshots.parquet",
                                                                                   index=False)
    campaign = tmp_path / "heldout.parquet"
    outcomes.to_parquet(campaign, index=False)
    out = tmp_path / "protocol_a_frozen.parquet"
    args = ["recovery", "protocol-a", "--campaign", str(campaign), "--corpus", str(corpus), "--out", str(out),
            "--per-bin", "2"]
    runner = CliRunner()
    first = runner.invoke(app, args)
    assert first.exit_code == 0, first.output
    frozen, record = read_frozen_set(out)
    assert len(frozen) == 6 and record["per_bin"] == 2 and record["held_out_episodes"] == 3
    states = pd.read_parquet(tmp_path / "protocol_a_frozen_snapshots.parquet")
    assert states["state_id"].tolist() == frozen["state_id"].tolist()
    assert [b.decode() for b in states["bytes"]] == frozen["state_id"].tolist()
    second = runner.invoke(app, args)
    assert second.exit_code != 0 and "already exists" in second.output
    out.chmod(0o644)
    frozen.iloc[:3].to_parquet(out, index=False)  # tampering is caught by the hash
    with pytest.raises(FrozenSetIntegrityError):
        read_frozen_set(out)
