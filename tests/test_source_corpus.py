"""Source corpus assembly: the paper's mix of failures per source group, a proportional historical subset."""

import hashlib

import numpy as np
import pandas as pd
import pytest

from kintsugi_sim.source_corpus import _largest_remainder, assemble_source_corpus, write_source_corpus
from kintsugi_stats.tables import read_table, write_table


def _part(folder, tag: str, n: int, failed_every: int) -> None:
    ids = [f"{tag}-seed0-nominal-r000-s{i:02d}" for i in range(n)]
    success = [i % failed_every != 0 for i in range(n)]
    episodes = pd.DataFrame({"episode_id": ids, "policy_id": tag, "reset_id": 0, "slot": range(n),
                             "seed": range(n), "condition_id": "nominal", "success": success,
                             "length_steps": 250, "termination": ["success" if s else "timeout" for s in success],
                             "t_dev": np.nan})
    traces = pd.DataFrame({"episode_id": np.repeat(ids, 2), "step": np.tile([0, 1], n), "cube_height": 0.02,
                           "cube_goal_dist": 0.3, "ee_cube_dist": 0.2, "grasped": False, "progress": 0.1})
    snapshots = pd.DataFrame({"state_id": [hashlib.sha256(e.encode()).hexdigest()[:40] for e in ids], "episode_id": ids,
                              "checkpoint_index": 0, "checkpoint_step": 0, "slot": range(n),
                              "bytes": [b"x"] * n})
    folder.mkdir(parents=True)
    write_table(episodes, folder / "source_episodes.parquet", "episodes")
    write_table(traces, folder / "source_traces.parquet", "traces")
    write_table(snapshots, folder / "snapshots.parquet", "snapshots")


@pytest.fixture()
def parts(tmp_path):
    _part(tmp_path / "a", "v0-s42-disturbed", 20, 2)  # 10 failed
    _part(tmp_path / "b", "v0-s1234-disturbed", 20, 4)  # 5 failed
    _part(tmp_path / "t", "teacher-s42-disturbed", 30, 5)  # 6 failed
    return [("v0", tmp_path / "a"), ("v0", tmp_path / "b"), ("teacher", tmp_path / "t")]


def test_mix_and_historical_subset(parts, tmp_path):
    corpus = assemble_source_corpus(parts, {"v0": 12, "teacher": 3}, historical=10, seed=1)
    ep = corpus.episodes
    assert (~ep["success"]).all() and len(ep) == 15
    assert ep.groupby("source_group").size().to_dict() == {"teacher": 3, "v0": 12}
    # 10 historical split like 12:3 -> quotas 8.0 and 2.0
    assert ep[ep["historical"]].groupby("source_group").size().to_dict() == {"teacher": 2, "v0": 8}
    assert set(corpus.snapshots["episode_id"]) == set(ep["episode_id"])
    assert set(corpus.traces["episode_id"]) == set(ep["episode_id"])
    again = assemble_source_corpus(parts, {"v0": 12, "teacher": 3}, historical=10, seed=1)
    pd.testing.assert_frame_equal(ep, again.episodes)  # the same seed gives the same corpus
    other = assemble_source_corpus(parts, {"v0": 12, "teacher": 3}, historical=10, seed=2)
    assert set(other.episodes["episode_id"]) != set(ep["episode_id"])
    paths = write_source_corpus(corpus, tmp_path / "corpus")
    back = read_table(paths["episodes"], "episodes")
    assert back["historical"].sum() == 10


def test_largest_remainder_against_hand_values():
    # Hamilton apportionment of 127 seats over 167:33 -> quotas 106.045 and 20.955 -> 106 and 21.
    assert _largest_remainder({"v0": 167, "teacher": 33}, 127) == {"v0": 106, "teacher": 21}
    assert _largest_remainder({"a": 1, "b": 1, "c": 1}, 2) == {"a": 1, "b": 1, "c": 0}


def test_bad_requests_name_the_group(parts):
    with pytest.raises(ValueError, match="group 'teacher' has 6 failed episodes, 7 requested"):
        assemble_source_corpus(parts, {"v0": 3, "teacher": 7}, historical=2)
    with pytest.raises(ValueError, match="without a part: \\['scripted'\\]"):
        assemble_source_corpus(parts, {"v0": 3, "teacher": 1, "scripted": 1}, historical=2)
    with pytest.raises(ValueError, match="have no failures count"):
        assemble_source_corpus(parts, {"v0": 3}, historical=2)
    with pytest.raises(ValueError, match="historical must lie in \\[0, 4\\]"):
        assemble_source_corpus(parts, {"v0": 3, "teacher": 1}, historical=5)
    with pytest.raises(ValueError, match="repeat across parts"):
        assemble_source_corpus([parts[0], ("v0", parts[0][1]), parts[2]], {"v0": 3, "teacher": 1}, historical=2)


def test_cli_corpus_and_historical_only(parts, tmp_path):
    from typer.testing import CliRunner

    from kintsugi_sim.cli import app

    runner = CliRunner()
    args = ["sim", "corpus", "--failures", "v0=12", "--failures", "teacher=3", "--historical", "10",
            "--out-dir", str(tmp_path / "c")]
    for group, folder in parts:
        args += ["--part", f"{group}={folder}"]
    ok = runner.invoke(app, args)
    assert ok.exit_code == 0, ok.output
    assert "15 failed episodes, 10 historical" in ok.output
    bad = runner.invoke(app, ["sim", "corpus", "--part", "v0", "--failures", "v0=1"])
    assert bad.exit_code == 2 and "expected GROUP=VALUE" in bad.output
    no_flag = runner.invoke(app, ["sim", "branch", "--data", str(parts[0][1]), "--historical-only",
                                  "--out", str(tmp_path / "b.parquet")])
    assert no_flag.exit_code == 2
