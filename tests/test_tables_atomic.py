"""Crash safety of the final-output writer and the trial store: an interrupted write keeps the old file."""

from __future__ import annotations

import os

import pandas as pd
import pytest

from kintsugi_stats import atomic_io
from kintsugi_stats.tables import read_table, write_table


def _episodes(n: int) -> pd.DataFrame:
    return pd.DataFrame({
        "episode_id": [f"e{i}" for i in range(n)], "policy_id": ["pi"] * n, "reset_id": [0] * n,
        "slot": list(range(n)), "seed": list(range(n)), "condition_id": ["nominal"] * n,
        "success": [True] * n, "length_steps": [100] * n, "termination": ["success"] * n,
        "t_dev": [None] * n,
    })


def test_write_that_fails_midway_leaves_the_old_table(tmp_path, monkeypatch):
    path = write_table(_episodes(2), tmp_path / "episodes.parquet", "episodes")
    before = path.read_bytes()

    def crash(self, target, *args, **kwargs):  # writes half a file, then dies like a killed process
        with open(target, "wb") as fh:
            fh.write(b"PAR1 half a parquet file")
        raise OSError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", crash)
    with pytest.raises(OSError, match="disk full"):
        write_table(_episodes(5), path, "episodes")
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert len(read_table(path, "episodes")) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["episodes.parquet"]  # no temp file left behind


def test_successful_write_replaces_and_fsyncs_file_and_folder(tmp_path, monkeypatch):
    write_table(_episodes(2), tmp_path / "episodes.parquet", "episodes")
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.path.realpath(f"/proc/self/fd/{fd}")),
                                                  real_fsync(fd))[1])
    write_table(_episodes(4), tmp_path / "episodes.parquet", "episodes")
    assert len(read_table(tmp_path / "episodes.parquet", "episodes")) == 4
    assert str(tmp_path) in synced  # the folder, after the rename
    assert any(".tmp-episodes.parquet" in s for s in synced)  # the data, before the rename


def test_atomic_write_bytes_and_the_store_sync_their_folder(tmp_path, monkeypatch):
    from kintsugi_sim.store import TrialStore

    folders = []
    monkeypatch.setattr(atomic_io, "fsync_dir", lambda d: folders.append(str(d)))
    atomic_io.atomic_write_bytes(tmp_path / "x.bin", b"abc")
    assert (tmp_path / "x.bin").read_bytes() == b"abc" and folders == [str(tmp_path)]
    store = TrialStore(tmp_path / "store", {"campaign": 1})
    rows = pd.DataFrame({"campaign_id": ["c"], "expert_id": ["e"], "state_id": ["s"], "trial_index": [0]})
    part = store.append(rows)
    assert part.parent == tmp_path / "store"
    assert folders.count(str(tmp_path / "store")) == 2  # manifest, then the part
