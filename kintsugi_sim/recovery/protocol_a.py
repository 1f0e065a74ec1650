"""Protocol A frozen recovery states (paper Sec. IV-E, V-F).

Protocol A evaluates every policy from the same *in-distribution recovery states*: states of the kind the
recovery data are drawn from, taken from failed rollouts that no training manifest uses.

1. **Held-out episodes.** The failed source-corpus episodes outside the historical subset (the corpus's
   ``historical`` flag is False): the recovery starts of every variant come from the historical episodes
   only, so these never reach a training manifest (``kintsugi audit leakage`` checks it).
2. **Measurement.** The held-out episodes are measured by the same branch campaign as the historical ones
   (``kintsugi sim branch --episodes ...``: scripted expert with AR(1) noise, 5 → 15 → 30 ladder, τ = 0.2),
   and each episode's selection window [t_dev, t_f] is found exactly as for the recovery starts
   (:func:`kintsugi_sim.recovery.select.select_recovery_starts`).
3. **Candidates.** Every saved checkpoint inside a window; its difficulty is the campaign's p̂ there.
4. **Selection.** :func:`kintsugi_stats.frozen_set.select_frozen_set`: bins hard [0.2, 0.5), medium
   [0.5, 0.8), easy [0.8, 1]; within a source policy and bin, candidates in SHA-256 order of the state ID;
   round-robin over the source policies (sorted) to ``per_bin`` states per bin (90 states at 30 per bin;
   the paper uses 300).  Candidates below 0.2 stay in the pool and are never selected.
5. **Frozen.** The set is written once (read-only parquet plus a SHA-256 record) with
   :func:`kintsugi_stats.frozen_set.write_frozen_set`; the evaluation reads it back only through
   :func:`kintsugi_stats.frozen_set.read_frozen_set`.  Beside it a ``snapshots`` table holds the frozen
   states' bytes (what ``kintsugi policy eval --snapshots`` restores).

Only the calibration counts (successes, trials) reach the selection; no policy outcome can.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_sim.recovery.select import SelectionConfig, select_recovery_starts
from kintsugi_stats.curves import curve_table
from kintsugi_stats.frozen_set import select_frozen_set
from kintsugi_stats.protocol import STATES_PER_BIN, TAU
from kintsugi_stats.tables import required_columns

__all__ = ["ProtocolASelection", "protocol_a_candidates", "select_protocol_a", "FROZEN_COLUMNS"]

#: Columns of the frozen Protocol A table, in order (its spec in :mod:`kintsugi_stats.table_specs`).
FROZEN_COLUMNS = required_columns("protocol_a_frozen")


@dataclass(frozen=True)
class ProtocolASelection:
    """Result of :func:`select_protocol_a`.

    Attributes
    ----------
    frozen : pandas.DataFrame
        The selected states (:data:`FROZEN_COLUMNS`), ordered by bin, then selection.
    pool : pandas.DataFrame
        Every candidate with its bin and whether it was selected.
    counts : pandas.DataFrame
        Selected states per source policy (rows) and bin (columns).
    episodes : pandas.DataFrame
        One row per held-out episode with its window (``kintsugi recovery select``'s episode table).
    """

    frozen: pd.DataFrame
    pool: pd.DataFrame
    counts: pd.DataFrame
    episodes: pd.DataFrame


def protocol_a_candidates(branch_outcomes: pd.DataFrame, episodes: pd.DataFrame, traces: pd.DataFrame,
                          snapshots: pd.DataFrame, *, tau: float = TAU) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Candidate frozen states: every measured checkpoint inside a held-out failed episode's window.

    Parameters
    ----------
    branch_outcomes : DataFrame
        Branch outcomes of the campaign that measured the held-out episodes.
    episodes, traces, snapshots : DataFrame
        The source corpus's tables (:func:`kintsugi_sim.recovery.select.load_source_corpus`); ``episodes``
        needs ``historical`` and ``policy_id``.
    tau : float
        Threshold τ of the windows (as the recovery starts).

    Returns
    -------
    candidates : DataFrame
        ``state_id, condition_id`` (= the source policy, the round-robin group), ``source_episode_id,
        source_policy, checkpoint_index, checkpoint_step, t_dev, t_f, depth`` (position in the window,
        0 at t_dev and 1 at t_f), ``source_tag, successes, trials``.
    windows : DataFrame
        The per-episode window table.

    Raises
    ------
    ValueError
        A measured episode is historical (it may be in a training manifest), or no candidate exists.
    """
    for column in ("historical", "policy_id"):
        if column not in episodes.columns:
            raise KeyError(f"source episodes table has no {column!r} column (needed for Protocol A)")
    measured = set(branch_outcomes["source_episode_id"].astype(str))
    historical = set(episodes.loc[episodes["historical"].astype(bool), "episode_id"].astype(str))
    leaked = sorted(measured & historical)
    if leaked:
        raise ValueError(f"Protocol A states must come from held-out episodes; the campaign measured "
                         f"{len(leaked)} historical episode(s), e.g. {leaked[:3]}")
    # The windows are the recovery starts' own: one targeted depth is enough to get the episode table.
    selection = select_recovery_starts(branch_outcomes, episodes, traces, snapshots,
                                       SelectionConfig(tau=tau, depths=(0.5,), variants=("V3",)))
    windows = selection.episodes
    curves = curve_table(branch_outcomes, tau=tau)[["state_id", "successes", "trials"]]
    policy_of = dict(zip(episodes["episode_id"].astype(str), episodes["policy_id"].astype(str)))
    rows = []
    for window in windows[windows["selected"]].itertuples(index=False):
        saved = snapshots[snapshots["episode_id"] == window.source_episode_id]
        inside = saved[(saved["checkpoint_step"] >= window.t_dev) & (saved["checkpoint_step"] <= window.t_f)]
        span = max(float(window.t_f - window.t_dev), 1.0)
        for snap in inside.itertuples(index=False):
            rows.append(dict(state_id=snap.state_id, source_episode_id=window.source_episode_id,
                             source_policy=policy_of[window.source_episode_id],
                             checkpoint_index=int(snap.checkpoint_index), checkpoint_step=int(snap.checkpoint_step),
                             t_dev=int(window.t_dev), t_f=int(window.t_f),
                             depth=float(snap.checkpoint_step - window.t_dev) / span,
                             source_tag=window.source_tag))
    if not rows:
        raise ValueError("no saved checkpoint lies inside a held-out episode's window")
    candidates = pd.DataFrame(rows).merge(curves, on="state_id", how="inner", validate="one_to_one")
    candidates.insert(1, "condition_id", candidates["source_policy"])
    return candidates, windows


def select_protocol_a(candidates: pd.DataFrame, windows: pd.DataFrame,
                      per_bin: int = STATES_PER_BIN) -> ProtocolASelection:
    """Balanced frozen set from :func:`protocol_a_candidates` (module docstring, step 4).

    Parameters
    ----------
    candidates : DataFrame
        Output of :func:`protocol_a_candidates`.
    windows : DataFrame
        Its window table (kept in the result).
    per_bin : int
        States per difficulty bin.

    Returns
    -------
    ProtocolASelection

    Raises
    ------
    ValueError
        A bin with fewer than ``per_bin`` candidates (``short_bins="error"``, the paper's rule).
    """
    order = sorted(pd.unique(candidates["condition_id"]).astype(str))
    selection = select_frozen_set(candidates, order, per_bin=per_bin)
    # the selection keeps only the calibration counts: the candidates' own columns come back by state_id
    extra = candidates.drop(columns=["condition_id", "successes", "trials"])
    frozen = selection.frozen.merge(extra, on="state_id", how="left", validate="one_to_one", sort=False)
    frozen["order_key"] = frozen["order_key"].astype(str)
    for column in ("checkpoint_index", "checkpoint_step", "t_dev", "t_f", "successes", "trials"):
        frozen[column] = frozen[column].astype(np.int64)
    return ProtocolASelection(frozen=frozen[list(FROZEN_COLUMNS)].reset_index(drop=True), pool=selection.pool,
                              counts=selection.counts, episodes=windows)
