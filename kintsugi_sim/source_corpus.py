"""Assemble the paper's source corpus from several source-rollout folders.

The paper branches from the failures of 200 source episodes — 167 from the learned policy, 33 from the
teacher — and measures a *historical subset* of 127 of them with the full ladder.  Each part here is a
folder written by ``kintsugi sim rollouts`` / ``kintsugi policy rollouts`` (``source_episodes``,
``source_traces``, ``snapshots``) labelled with its source group (e.g. ``v0`` for the three V0 seeds'
folders, ``teacher``).  :func:`assemble_source_corpus` draws the requested number of failed episodes per
group in a seeded order, flags a historical subset whose group shares follow the mix (largest remainder),
and returns the three tables restricted to the chosen episodes, with ``source_group`` and ``historical``
columns on the episodes table.  The same parts, mix and seed give the same corpus.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.layout import SourceTables
from kintsugi_stats.tables import read_table, write_table

__all__ = ["SourceCorpus", "assemble_source_corpus", "write_source_corpus"]


@dataclass
class SourceCorpus:
    """The chosen failed source episodes and their traces and snapshots.

    Attributes
    ----------
    episodes : pandas.DataFrame
        ``episodes`` table rows of the chosen episodes plus ``source_group`` (str) and ``historical`` (bool).
    traces, snapshots : pandas.DataFrame
        ``traces`` and ``snapshots`` rows of the chosen episodes.
    """

    episodes: pd.DataFrame
    traces: pd.DataFrame
    snapshots: pd.DataFrame

    def summary(self) -> pd.DataFrame:
        """Failed episodes and historical episodes per source group."""
        return (self.episodes.groupby("source_group")
                .agg(episodes=("episode_id", "size"), historical=("historical", "sum")).reset_index())


def _order_key(seed: int, episode_id: str) -> str:
    return hashlib.sha256(f"{seed}:{episode_id}".encode()).hexdigest()


def _largest_remainder(counts: Mapping[str, int], total: int) -> dict[str, int]:
    """Split ``total`` over groups in proportion to ``counts`` (Hamilton's largest-remainder method)."""
    n = sum(counts.values())
    quotas = {g: total * c / n for g, c in counts.items()}
    shares = {g: int(np.floor(q)) for g, q in quotas.items()}
    for g in sorted(quotas, key=lambda g: (-(quotas[g] - shares[g]), g))[: total - sum(shares.values())]:
        shares[g] += 1
    return shares


def assemble_source_corpus(parts: Sequence[tuple[str, str | Path]], failures: Mapping[str, int],
                           historical: int, seed: int = 0) -> SourceCorpus:
    """Choose ``failures[group]`` failed episodes per source group and flag a historical subset.

    Parameters
    ----------
    parts : sequence of (group, folder)
        Source-rollout folders and the group each belongs to (a group may have several folders).
    failures : mapping group -> int
        Failed episodes to keep per group (paper: ``{"v0": 167, "teacher": 33}``).
    historical : int
        Size of the historical subset (paper: 127), split over groups in proportion to ``failures``.
    seed : int
        Seed of the selection order (an episode's rank is the SHA-256 of ``"seed:episode_id"``).

    Raises
    ------
    ValueError
        If a group of ``failures`` has no part, a part's group is not in ``failures``, a group has fewer
        failed episodes than asked for, episode IDs repeat across parts, or ``historical`` exceeds the total.
    """
    groups = {g for g, _ in parts}
    if set(failures) - groups:
        raise ValueError(f"failures names groups without a part: {sorted(set(failures) - groups)}")
    if groups - set(failures):
        raise ValueError(f"parts of groups {sorted(groups - set(failures))} have no failures count")
    if any(int(n) < 1 for n in failures.values()):
        raise ValueError(f"failures counts must be >= 1, got {dict(failures)}")
    total = int(sum(failures.values()))
    if not 0 <= historical <= total:
        raise ValueError(f"historical must lie in [0, {total}] (the corpus size), got {historical}")
    episodes, traces, snapshots = [], [], []
    for group, folder in parts:
        tables = SourceTables(Path(folder))
        ep = read_table(tables.episodes, "episodes").assign(source_group=group)
        episodes.append(ep)
        traces.append(read_table(tables.traces, "traces"))
        snapshots.append(read_table(tables.snapshots, "snapshots"))
    episodes = pd.concat(episodes, ignore_index=True)
    repeated = episodes["episode_id"][episodes["episode_id"].duplicated()]
    if len(repeated):
        raise ValueError(f"episode_id values repeat across parts: {sorted(set(repeated))[:5]}")
    failed = episodes[~episodes["success"]].copy()
    failed["_rank"] = [_order_key(seed, e) for e in failed["episode_id"]]
    chosen = []
    for group, n in failures.items():
        pool = failed[failed["source_group"] == group].sort_values("_rank")
        if len(pool) < n:
            raise ValueError(f"group {group!r} has {len(pool)} failed episodes, {n} requested")
        chosen.append(pool.iloc[: int(n)])
    chosen = pd.concat(chosen, ignore_index=True)
    chosen["historical"] = False
    for group, n in _largest_remainder({g: int(n) for g, n in failures.items()}, int(historical)).items():
        rows = chosen.index[chosen["source_group"] == group][:n]  # already in rank order
        chosen.loc[rows, "historical"] = True
    chosen = chosen.drop(columns="_rank").sort_values(["source_group", "episode_id"]).reset_index(drop=True)
    keep = set(chosen["episode_id"])
    traces = pd.concat(traces, ignore_index=True)
    snapshots = pd.concat(snapshots, ignore_index=True)
    return SourceCorpus(episodes=chosen, traces=traces[traces["episode_id"].isin(keep)].reset_index(drop=True),
                        snapshots=snapshots[snapshots["episode_id"].isin(keep)].reset_index(drop=True))


def write_source_corpus(corpus: SourceCorpus, out_dir: str | Path) -> dict[str, Path]:
    """Write the corpus as ``source_episodes`` / ``source_traces`` / ``snapshots`` (what ``sim branch`` reads)."""
    tables = SourceTables(Path(out_dir))
    return {
        "episodes": write_table(corpus.episodes, tables.episodes, "episodes"),
        "traces": write_table(corpus.traces, tables.traces, "traces"),
        "snapshots": write_table(corpus.snapshots, tables.snapshots, "snapshots"),
    }
