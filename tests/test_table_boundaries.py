"""The simulator package's table files are validated at the file boundary against their spec.

Each reader / writer of a table family that crosses a file (:mod:`kintsugi_stats.table_specs`) goes through
:func:`kintsugi_stats.tables.read_table` / :func:`~kintsugi_stats.tables.write_table` (or
:func:`~kintsugi_stats.tables.validate_table` before :func:`kintsugi_stats.frozen_set.write_frozen_set`): a bad
table is refused with the spec's message naming the table, the column and the rows, and the output is not
written.  Bad tables are made from a shipped file or from the real function's output with one value spoiled;
where the producing function validates its own output, it is wrapped so that its real result reaches the
writer spoiled.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
from typer.testing import CliRunner

from kintsugi_stats.tables import TableValidationError, read_table

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
runner = CliRunner()


def _app():
    from kintsugi_sim.cli import app

    return app


def _one_error_line(result) -> str:
    """The one ``error: …`` line of a refused command (exit code 2)."""
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    return lines[0]


def _shipped(relative: str) -> Path:
    path = DATA / relative
    if not path.is_file():
        pytest.skip(f"{relative} is not shipped")
    return path


# ------------------------------------------------------------------------------------ recovery starts

def test_recovery_record_refuses_a_starts_file_with_a_duplicated_start_id(tmp_path):
    pytest.importorskip("mujoco")
    pytest.importorskip("lerobot")
    starts = pd.read_parquet(_shipped("recovery/recovery_starts.parquet")).iloc[:3].copy()
    starts.loc[2, "start_id"] = starts.loc[0, "start_id"]
    path = tmp_path / "starts.parquet"
    starts.to_parquet(path, index=False)
    out = tmp_path / "ds"
    line = _one_error_line(runner.invoke(_app(), [
        "recovery", "record", "--starts", str(path), "--variant", "V1", "--out", str(out), "--expert", "scripted",
        "--snapshots", str(path)]))
    assert "table 'recovery_starts': duplicate key ['start_id'] at rows [0, 2]" in line
    assert str(path) in line and not out.exists()


def test_validate_starts_is_the_spec_and_refuses_an_empty_table():
    from kintsugi_sim.recovery.select import STARTS_COLUMNS, validate_starts

    starts = pd.read_parquet(_shipped("recovery/recovery_starts.parquet"))
    assert validate_starts(starts) is starts
    v2 = starts.index[starts["variant"] == "V2"][0]
    with pytest.raises(TableValidationError, match=r"start_kind belongs to the variant.* at rows \[" + str(v2)):
        validate_starts(starts.assign(start_kind=starts["start_kind"].where(starts.index != v2, "targeted")))
    with pytest.raises(TableValidationError, match=r"column 'depth' failed '<= 1'.*values 1\.5"):
        validate_starts(starts.assign(depth=1.5))
    with pytest.raises(ValueError, match="no rows"):
        validate_starts(pd.DataFrame(columns=list(STARTS_COLUMNS)))
    with pytest.raises(TypeError, match="DataFrame"):
        validate_starts(starts.to_dict())


def test_recovery_select_refuses_a_bad_episode_table_and_writes_neither_file(tmp_path, monkeypatch):
    from kintsugi_sim.recovery import select
    from kintsugi_stats.tables import write_table

    from test_recovery import _tables

    episodes, traces, snapshots, outcomes = _tables()
    corpus = tmp_path / "corpus"
    write_table(episodes, corpus / "source_episodes.parquet", "episodes")
    write_table(traces, corpus / "source_traces.parquet", "traces")
    snapshots.assign(bytes=b"x").to_parquet(corpus / "snapshots.parquet", index=False)
    write_table(outcomes, tmp_path / "bo.parquet", "branch_outcomes")
    real = select.select_recovery_starts
    spoiled_row = []

    def spoiled(*args, **kwargs):
        result = real(*args, **kwargs)
        selected = result.episodes.index[result.episodes["selected"]][0]
        result.episodes.loc[selected, "skip_reason"] = "spoiled"  # a selected episode with a skip reason
        spoiled_row.append(selected)
        return result

    monkeypatch.setattr(select, "select_recovery_starts", spoiled)
    out = tmp_path / "starts.parquet"
    line = _one_error_line(runner.invoke(_app(), ["recovery", "select", "--campaign", str(tmp_path / "bo.parquet"),
                                                  "--corpus", str(corpus), "--out", str(out)]))
    assert "table 'recovery_start_episodes'" in line and "selected == (skip_reason == '')" in line
    assert f"at rows [{spoiled_row[0]}]" in line
    assert not out.exists() and not (tmp_path / "starts_episodes.parquet").exists()


# ----------------------------------------------------------------------------------------- Protocol A

def test_recovery_protocol_a_refuses_a_bad_frozen_set_and_writes_nothing(tmp_path, monkeypatch):
    from kintsugi_sim.recovery import protocol_a

    from test_protocol_a import _held_out_tables

    episodes, traces, snapshots, outcomes = _held_out_tables()
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    episodes.to_parquet(corpus / "source_episodes.parquet", index=False)
    traces.to_parquet(corpus / "source_traces.parquet", index=False)
    snapshots.assign(bytes=[s.encode() for s in snapshots["state_id"]]).to_parquet(corpus / "snapshots.parquet",
                                                                                   index=False)
    campaign = tmp_path / "heldout.parquet"
    outcomes.to_parquet(campaign, index=False)
    real = protocol_a.select_protocol_a

    def spoiled(*args, **kwargs):
        result = real(*args, **kwargs)
        frozen = result.frozen.copy()
        frozen.loc[1, "p_hat"] = 0.5 * frozen.loc[1, "p_hat"]  # no longer successes / trials
        return dataclasses.replace(result, frozen=frozen)

    monkeypatch.setattr(protocol_a, "select_protocol_a", spoiled)
    out = tmp_path / "protocol_a_frozen.parquet"
    line = _one_error_line(runner.invoke(_app(), ["recovery", "protocol-a", "--campaign", str(campaign),
                                                  "--corpus", str(corpus), "--out", str(out), "--per-bin", "2"]))
    assert "table 'protocol_a_frozen'" in line and "p_hat == successes / trials" in line and "at rows [1]" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corpus", "heldout.parquet"]


# ----------------------------------------------------------------------------------------- Protocol G

def _g_folder(tmp_path: Path, *names: str) -> Path:
    folder = tmp_path / "protocol_g"
    folder.mkdir()
    for name in names:
        shutil.copy(_shipped(f"protocol_g/{name}"), folder / name)
    return folder


def test_protocol_g_pool_reader_refuses_a_duplicated_state_and_non_bytes_snapshots(tmp_path):
    pytest.importorskip("mujoco")
    from kintsugi_sim.protocol_g import tables as T

    folder = _g_folder(tmp_path, T.POOL_SNAPSHOTS_FILE)
    pool = pd.read_parquet(_shipped("protocol_g/pool.parquet"))
    pd.concat([pool, pool.iloc[[0]]], ignore_index=True).to_parquet(folder / T.POOL_FILE, index=False)
    with pytest.raises(TableValidationError, match=rf"table 'protocol_g_pool': duplicate key \['state_id'\] at rows "
                                                   rf"\[0, {len(pool)}\]") as err:
        T.read_pool_states(folder)
    assert str(folder / T.POOL_FILE) in str(err.value)
    shutil.copy(_shipped("protocol_g/pool.parquet"), folder / T.POOL_FILE)
    assert len(T.read_pool_states(folder)) == len(pool)
    blobs = pd.read_parquet(folder / T.POOL_SNAPSHOTS_FILE)
    blobs.assign(snapshot_bytes="not bytes").to_parquet(folder / T.POOL_SNAPSHOTS_FILE, index=False)
    with pytest.raises(TableValidationError, match="table 'protocol_g_pool_snapshots': column 'snapshot_bytes' "
                                                   "failed 'is_bytes'"):
        T.read_pool_states(folder)


def test_protocol_g_pool_writer_refuses_an_unknown_profile(tmp_path):
    pytest.importorskip("mujoco")
    from kintsugi_sim.protocol_g import tables as T
    from kintsugi_sim.protocol_g.pool import CandidatePool

    states = T.read_pool_states(_g_folder(tmp_path, T.POOL_FILE, T.POOL_SNAPSHOTS_FILE))
    states.loc[3, "profile"] = "icy"
    pool = CandidatePool(states=states, episodes=pd.read_parquet(_shipped("protocol_g/pool_episodes.parquet")),
                         missing_perturbations=0)
    target = tmp_path / "out"
    with pytest.raises(TableValidationError, match=r"table 'protocol_g_pool': column 'profile' failed \"isin\(.*"
                                                   r"at rows \[3\] \(values 'icy'\)"):
        T.write_pool(pool, target)
    assert not (target / T.POOL_FILE).exists() and not (target / T.POOL_SNAPSHOTS_FILE).exists()


def test_protocol_g_freeze_refuses_a_bad_frozen_set_before_writing_it(tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    from kintsugi_sim.protocol_g import tables as T

    folder = _g_folder(tmp_path, T.POOL_FILE, T.POOL_SNAPSHOTS_FILE, T.CALIBRATION_FILE)
    real = T.select_frozen_set

    def spoiled(*args, **kwargs):
        selection = real(*args, **kwargs)
        frozen = selection.frozen.copy()
        frozen.loc[0, "bin"] = "easy" if frozen.loc[0, "bin"] != "easy" else "hard"
        return dataclasses.replace(selection, frozen=frozen)

    monkeypatch.setattr(T, "select_frozen_set", spoiled)
    with pytest.raises(TableValidationError, match=r"table 'protocol_g_frozen': columns \['p_hat', 'bin'\] failed "
                                                   r"'bin is the difficulty bin of p_hat' at rows \[0\]"):
        T.freeze_from_tables(folder)
    assert not (folder / T.FROZEN_FILE).exists() and not (folder / f"{T.FROZEN_FILE}.sha256.json").exists()
    read_table(folder / T.POOL_BINS_FILE, "protocol_g_pool_bins")  # the (valid) bins were written


def test_protocol_g_conditions_command_refuses_a_bad_conditions_table(tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    from kintsugi_sim.protocol_g import tables as T

    real = T.conditions_table
    monkeypatch.setattr(T, "conditions_table", lambda: real().assign(num_distractors=-1))
    folder = tmp_path / "g"
    line = _one_error_line(runner.invoke(_app(), ["protocol-g", "conditions", "--dir", str(folder)]))
    assert "table 'protocol_g_conditions': column 'num_distractors' failed '>= 0'" in line and "(values -1)" in line
    assert not (folder / "conditions.parquet").exists()


# --------------------------------------------------------------------------------------- leakage audit

def test_leakage_audit_out_refuses_a_bad_summary(tmp_path, monkeypatch):
    from kintsugi_sim.audit import leakage

    real = leakage.audit_leakage

    def spoiled(*args, **kwargs):
        result = real(*args, **kwargs)
        summary = result.summary.copy()
        summary.loc[0, "overlapping_keys"] = summary.loc[0, "train_keys"] + 1
        return dataclasses.replace(result, summary=summary)

    monkeypatch.setattr(leakage, "audit_leakage", spoiled)
    out = tmp_path / "leakage_audit.parquet"
    line = _one_error_line(runner.invoke(_app(), [
        "audit", "leakage", "--train", str(_shipped("source_corpus/source_episodes.parquet")),
        "--eval", "nominal:2026:8", "--out", str(out)]))
    assert "table 'leakage_audit'" in line and "overlapping_keys <= train_keys" in line and "at rows [0]" in line
    assert not out.exists()


# ----------------------------------------------------------------------------------- teacher audit

def test_teacher_audit_refuses_a_bad_episodes_table(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("rsl_rl")
    pytest.importorskip("mujoco")
    episodes = pd.read_parquet(_shipped("source_corpus/source_episodes.parquet")).iloc[:4].copy()
    episodes.loc[3, "episode_id"] = episodes.loc[1, "episode_id"]
    bad = tmp_path / "episodes.parquet"
    episodes.to_parquet(bad, index=False)
    out, agreement = tmp_path / "audit.parquet", tmp_path / "agreement.parquet"
    line = _one_error_line(runner.invoke(_app(), [
        "teacher", "audit", "--checkpoint", str(_shipped("teachers/teacher_s42.pt")),
        "--snapshots", str(_shipped("recovery/protocol_a_frozen_snapshots.parquet")), "--episodes", str(bad),
        "--out", str(out), "--agreement-out", str(agreement)]))
    assert "table 'episodes': duplicate key ['episode_id'] at rows [1, 3]" in line and str(bad) in line
    assert not out.exists() and not agreement.exists()


def test_teacher_audit_refuses_a_bad_agreement_table(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    pytest.importorskip("rsl_rl")
    pytest.importorskip("mujoco")
    from kintsugi_sim.teachers import audit

    # The shipped audit's tables stand in for a fresh run (minutes of simulation); its agreement is spoiled.
    outcomes = read_table(_shipped("teacher_audit.parquet"), "branch_outcomes")
    shipped = read_table(_shipped("teacher_agreement.parquet"), "teacher_agreement")
    row = shipped.index[shipped["estimate"].notna()][0]
    spoiled = shipped.copy()
    spoiled.loc[row, "estimate"] = 1.5
    totals = pd.DataFrame({"teacher": ["a"], "successes": [1], "trials": [2], "rate": [0.5]})
    monkeypatch.setattr(audit, "run_teacher_audit",
                        lambda *a, **k: SimpleNamespace(outcomes=outcomes, agreement=spoiled, totals=totals))
    states = tmp_path / "states.parquet"
    pd.DataFrame({"state_id": ["s"]}).to_parquet(states, index=False)
    out, agreement = tmp_path / "audit.parquet", tmp_path / "agreement.parquet"
    line = _one_error_line(runner.invoke(_app(), [
        "teacher", "audit", "--checkpoint", str(_shipped("teachers/teacher_s42.pt")), "--states", str(states),
        "--out", str(out), "--agreement-out", str(agreement)]))
    assert "table 'teacher_agreement': column 'estimate' failed '<= 1'" in line and f"at rows [{row}]" in line
    assert not agreement.exists()
