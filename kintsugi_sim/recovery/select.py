"""Recovery start states from a measured source campaign (paper Sec. III-D; docs/method.md §2).

For every failed source episode that the campaign measured:

1. its recoverability curve at τ (:func:`kintsugi_stats.curves.curve_table` /
   :func:`~kintsugi_stats.curves.analyze_curve`, Wilson bounds);
2. its deviation time t_dev (:func:`kintsugi_stats.selection.deviation_time` on the traces' ``progress``,
   with the default corridor, as the source rollouts compute it);
3. its window [t_dev, t_f] (:func:`kintsugi_stats.selection.selection_window`): the localized terminal
   frontier, else the last downward crossing of p̂ through τ, else the episode end — every start row
   carries that ``source_tag`` (``frontier`` / ``fallback_boundary`` / ``episode_end``);
4. the starts of each variant, each snapped to a saved checkpoint inside the window:

   * **V1** random valid-state perturbations: ``random_per_episode`` checkpoints drawn uniformly in the
     window, each with a ``perturbation_seed``; recording restores the checkpoint and moves the cube by a
     seeded XY / yaw offset with :func:`kintsugi_sim.protocol_g.perturb.perturb_cube` (validity — placement,
     separation, no penetration — is checked there, in the simulator);
   * **V2** uniform: ``uniform_per_episode`` steps drawn uniformly in the window
     (:func:`~kintsugi_stats.selection.uniform_starts`);
   * **V3** targeted depths 0.15 / 0.50 / 0.85 (:func:`~kintsugi_stats.selection.targeted_starts`);
   * **V4** island-aware: the targeted starts plus one start inside each recovery island that overlaps the
     window (:func:`~kintsugi_stats.selection.island_aware_starts`).

``difficulty`` is the campaign's p̂ at the start's checkpoint (for V1: at the unperturbed parent, the
perturbed state itself is not measured) and ``difficulty_bin`` its bin: hard [0.2, 0.5), medium [0.5, 0.8),
easy [0.8, 1] (:func:`kintsugi_stats.frozen_set.difficulty_bin`), ``"below"`` under 0.2 (= below τ at the
default τ = 0.2), ``"unmeasured"`` when the campaign has no trials at that checkpoint.

Episodes without a window (t_dev at the episode end) or whose window holds no saved checkpoint are
skipped and listed, with the reason, in :attr:`RecoverySelection.episodes`. Randomness (V1, V2) is drawn
from a generator keyed by (seed, variant, source_episode_id), so the same inputs and seed give the same
table whatever the episode order.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.curves import analyze_curve, curve_table
from kintsugi_stats.frozen_set import difficulty_bin
from kintsugi_stats.layout import SourceTables
from kintsugi_stats.protocol import TAU
from kintsugi_stats.selection import (
    deviation_time,
    island_aware_starts,
    selection_window,
    targeted_starts,
    uniform_starts,
)
from kintsugi_stats.tables import TableValidationError, read_table, required_columns, validate_table
from kintsugi_stats.validation import check_int_at_least

__all__ = ["VARIANTS", "STARTS_COLUMNS", "EPISODE_COLUMNS", "SelectionConfig", "RecoverySelection",
           "select_recovery_starts", "load_source_corpus", "validate_starts", "start_id_for"]

#: Variants of recovery-state selection, in report order.
VARIANTS = ("V1", "V2", "V3", "V4")
#: ``start_kind`` of each variant's rows (V4 mixes "targeted" and "island").
_KIND = {"V1": "random_perturbation", "V2": "uniform", "V3": "targeted"}
#: Columns of the ``recovery_starts`` table, in order (its spec in :mod:`kintsugi_stats.table_specs`).
STARTS_COLUMNS = required_columns("recovery_starts")
#: Columns of the per-episode table of a selection, in order (spec ``recovery_start_episodes``).
EPISODE_COLUMNS = required_columns("recovery_start_episodes")
UNMEASURED_BIN = "unmeasured"
#: Spawn-key domain of the selection's generators (kept apart from kintsugi_sim.seeds' 1–4 and Protocol G's
#: 11–13).
DOMAIN_SELECTION = 21
_SNAPSHOT_META = ("state_id", "episode_id", "checkpoint_index", "checkpoint_step", "slot")


@dataclass(frozen=True)
class SelectionConfig:
    """Settings of :func:`select_recovery_starts`.

    Attributes
    ----------
    tau : float
        Threshold τ of the curves (frontier, crossings, islands), in (0, 1).
    depths : tuple of float
        Targeted recovery depths of V3 / V4 (paper: 0.15, 0.50, 0.85).
    uniform_per_episode : int
        V2 starts per episode (default 3, the count of V3's depths).
    random_per_episode : int
        V1 starts (perturbed checkpoints) per episode.
    seed : int
        Root seed of the V1 / V2 draws and of the V1 perturbation seeds (≥ 0).
    variants : tuple of str
        Variants to select, a subset of :data:`VARIANTS`.
    """

    tau: float = TAU
    depths: tuple[float, ...] = (0.15, 0.5, 0.85)
    uniform_per_episode: int = 3
    random_per_episode: int = 3
    seed: int = 0
    variants: tuple[str, ...] = VARIANTS

    def __post_init__(self) -> None:
        if not 0.0 < float(self.tau) < 1.0:
            raise ValueError(f"tau must be in (0, 1), got {self.tau!r}")
        depths = tuple(float(d) for d in self.depths)
        if not depths or any(not 0.0 <= d <= 1.0 for d in depths):
            raise ValueError(f"depths must be a non-empty list of values in [0, 1], got {list(self.depths)}")
        object.__setattr__(self, "depths", depths)
        for name in ("uniform_per_episode", "random_per_episode"):
            check_int_at_least(getattr(self, name), name, 1)
        check_int_at_least(self.seed, "seed", 0)
        unknown = [v for v in self.variants if v not in VARIANTS]
        if unknown or not self.variants:
            raise ValueError(f"variants must be a non-empty subset of {list(VARIANTS)}, got {list(self.variants)}")
        object.__setattr__(self, "variants", tuple(v for v in VARIANTS if v in self.variants))


@dataclass
class RecoverySelection:
    """Result of :func:`select_recovery_starts`.

    Attributes
    ----------
    starts : pandas.DataFrame
        The ``recovery_starts`` table, columns :data:`STARTS_COLUMNS`, one row per start, ordered by
        variant, source episode and start index. Steps are control steps; ``depth`` is the achieved depth
        (t − t_dev) / (t_f − t_dev) of ``start_step`` in [0, 1]; ``target_depth`` the asked depth (V3, V4
        targeted rows), the drawn depth (V1, V2) or NaN (V4 island rows); ``perturbation_seed`` is −1
        except for V1.
    episodes : pandas.DataFrame
        One row per failed source episode of the campaign, columns :data:`EPISODE_COLUMNS`: its window,
        whether it yielded starts and, when not, why (``skip_reason``).
    config : SelectionConfig
        The settings used.
    campaign : dict
        ``campaign_id`` and ``expert_id`` of the measured campaign.
    """

    starts: pd.DataFrame
    episodes: pd.DataFrame
    config: SelectionConfig
    campaign: dict = field(default_factory=dict)


def start_id_for(variant: str, source_episode_id: str, index: int) -> str:
    """Stable ID of start ``index`` of ``variant`` in one source episode, e.g. ``V3-<episode>-k01``."""
    return f"{variant}-{source_episode_id}-k{int(index):02d}"


def _words(text: str) -> tuple[int, int]:
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return int.from_bytes(digest[:4], "little"), int.from_bytes(digest[4:8], "little")


def _episode_rng(seed: int, variant: str, episode_id: str) -> np.random.Generator:
    """Generator of one (variant, episode): independent of episode order and of the other variants."""
    key = (DOMAIN_SELECTION, VARIANTS.index(variant), *_words(episode_id))
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=key))


def _perturbation_seed(seed: int, start_id: str) -> int:
    words = np.random.SeedSequence(int(seed), spawn_key=(DOMAIN_SELECTION, 99, *_words(start_id)))
    state = words.generate_state(2, np.uint32)
    return ((int(state[1]) << 32) | int(state[0])) & ((1 << 63) - 1)


def load_source_corpus(corpus_dir: str | Path) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Read a source corpus folder: ``source_episodes``, ``source_traces`` and the snapshots' metadata.

    Parameters
    ----------
    corpus_dir : path
        Folder with ``source_episodes.parquet`` (episodes table), ``source_traces.parquet`` (traces) and
        ``snapshots.parquet`` (snapshots; only ``state_id, episode_id, checkpoint_index, checkpoint_step,
        slot`` are read — the snapshot bytes stay on disk).

    Returns
    -------
    episodes, traces, snapshots : DataFrame
        Validated tables.

    Raises
    ------
    FileNotFoundError
        A missing file (named).
    TableValidationError
        A malformed table (file and column named).
    """
    root = Path(corpus_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"source corpus folder {root} does not exist")
    tables = SourceTables(root)
    episodes = read_table(tables.episodes, "episodes")
    traces = read_table(tables.traces, "traces")
    path = tables.snapshots
    if not path.exists():
        raise FileNotFoundError(f"table 'snapshots': no file at {path}")
    try:
        snapshots = pd.read_parquet(path, columns=list(_SNAPSHOT_META))
    except (KeyError, ValueError) as err:  # pyarrow names the missing field
        raise TableValidationError(f"table 'snapshots': {err} (while reading {path})") from None
    try:
        validate_table(snapshots, "snapshots", columns=_SNAPSHOT_META)
    except TableValidationError as err:
        raise TableValidationError(f"{err}\n(while reading {path})") from None
    return episodes, traces, snapshots


def _check_inputs(branch_outcomes: pd.DataFrame, episodes: pd.DataFrame, traces: pd.DataFrame,
                  snapshots: pd.DataFrame) -> None:
    validate_table(episodes, "episodes", columns=("episode_id", "success", "length_steps", "condition_id"))
    validate_table(traces, "traces", columns=("episode_id", "step", "progress"))
    validate_table(snapshots, "snapshots", columns=("state_id", "episode_id", "checkpoint_index",
                                                    "checkpoint_step"))
    known = set(episodes["episode_id"])
    unknown = sorted(set(branch_outcomes["source_episode_id"]) - known)
    if unknown:
        raise TableValidationError(f"branch_outcomes: column 'source_episode_id' has {len(unknown)} episode(s) "
                                   f"not in the corpus's episodes table, e.g. {unknown[0]!r}")
    snap_ids = set(snapshots["state_id"])
    missing = sorted(set(branch_outcomes["state_id"]) - snap_ids)
    if missing:
        raise TableValidationError(f"branch_outcomes: column 'state_id' has {len(missing)} state(s) not in the "
                                   f"corpus's snapshots table, e.g. {missing[0]!r}")
    pairs = branch_outcomes[["state_id", "source_episode_id", "checkpoint_index"]].drop_duplicates()
    merged = pairs.merge(snapshots[["state_id", "episode_id", "checkpoint_index"]], on="state_id",
                         suffixes=("", "_snapshot"))
    bad = merged[(merged["source_episode_id"] != merged["episode_id"])
                 | (merged["checkpoint_index"] != merged["checkpoint_index_snapshot"])]
    if len(bad):
        row = bad.iloc[0]
        raise TableValidationError(
            f"branch_outcomes: state_id {row['state_id'][:16]}… is (episode {row['source_episode_id']!r}, "
            f"checkpoint_index {int(row['checkpoint_index'])}) in the campaign but (episode {row['episode_id']!r}, "
            f"checkpoint_index {int(row['checkpoint_index_snapshot'])}) in the snapshots table")


def _campaign_slice(branch_outcomes: pd.DataFrame, campaign_id: str | None, expert_id: str | None) -> pd.DataFrame:
    out = branch_outcomes
    for column, value in (("campaign_id", campaign_id), ("expert_id", expert_id)):
        if value is not None:
            out = out[out[column] == value]
            if out.empty:
                raise TableValidationError(f"branch_outcomes: no rows with {column} == {value!r} "
                                           f"(present: {sorted(branch_outcomes[column].unique())[:5]})")
    keys = out[["campaign_id", "expert_id"]].drop_duplicates()
    if len(keys) != 1:
        raise TableValidationError(
            f"branch_outcomes: holds {len(keys)} (campaign_id, expert_id) pairs "
            f"{[tuple(k) for k in keys.itertuples(index=False)][:4]}; choose one with campaign_id / expert_id")
    return out


def select_recovery_starts(
    branch_outcomes: pd.DataFrame,
    episodes: pd.DataFrame,
    traces: pd.DataFrame,
    snapshots: pd.DataFrame,
    config: SelectionConfig | None = None,
    *,
    campaign_id: str | None = None,
    expert_id: str | None = None,
) -> RecoverySelection:
    """Select the recovery starts of every variant from one measured campaign (see module docstring).

    Parameters
    ----------
    branch_outcomes : DataFrame
        Branch outcomes table of the source campaign (one row per continuation; docs/method.md §3).
    episodes : DataFrame
        The source corpus's episodes table (``episode_id, success, length_steps, condition_id``). Only
        failed episodes (``success`` False) measured by the campaign are used.
    traces : DataFrame
        The corpus's traces table (``episode_id, step, progress``), for t_dev.
    snapshots : DataFrame
        The corpus's snapshots table (at least ``state_id, episode_id, checkpoint_index,
        checkpoint_step``): the saved checkpoints every start snaps to.
    config : SelectionConfig, optional
        Settings (default :class:`SelectionConfig`).
    campaign_id, expert_id : str, optional
        Which campaign of ``branch_outcomes`` to use; needed when it holds more than one.

    Returns
    -------
    RecoverySelection

    Raises
    ------
    TableValidationError
        Malformed tables, campaign episodes or states missing from the corpus, or a state that the
        campaign and the snapshots table place at different checkpoints (all named).
    ValueError
        No failed episode of the campaign yields a start.
    """
    config = config or SelectionConfig()
    validate_table(branch_outcomes, "branch_outcomes")
    outcomes = _campaign_slice(branch_outcomes, campaign_id, expert_id)
    _check_inputs(outcomes, episodes, traces, snapshots)
    campaign = dict(zip(("campaign_id", "expert_id"), outcomes[["campaign_id", "expert_id"]].iloc[0]))
    curves = curve_table(outcomes, tau=config.tau)
    p_hat_of = dict(zip(curves["state_id"], curves["p_hat"]))
    episode_rows = episodes.set_index("episode_id")
    failed = sorted(eid for eid in curves["source_episode_id"].unique() if not bool(episode_rows.at[eid, "success"]))
    traces_by_episode = dict(tuple(traces.groupby("episode_id", sort=False)))
    snaps_by_episode = dict(tuple(snapshots.groupby("episode_id", sort=False)))

    starts, summary = [], []
    for episode_id in failed:
        length = int(episode_rows.at[episode_id, "length_steps"])
        condition_id = str(episode_rows.at[episode_id, "condition_id"])
        curve = curves[curves["source_episode_id"] == episode_id].sort_values("checkpoint_index")
        saved = snaps_by_episode.get(episode_id, pd.DataFrame(columns=list(_SNAPSHOT_META))).sort_values(
            "checkpoint_step")
        row = dict(source_episode_id=episode_id, length_steps=length, n_checkpoints=len(saved),
                   measured_checkpoints=len(curve), t_dev=np.nan, detector="", frontier_status="",
                   t_f=np.nan, source_tag="", selected=False, skip_reason="")
        if episode_id not in traces_by_episode:
            summary.append({**row, "skip_reason": "no traces"})
            continue
        dev = deviation_time(traces_by_episode[episode_id])
        curve_summary = analyze_curve(curve["checkpoint_step"].to_numpy(), curve["successes"].to_numpy(),
                                      curve["trials"].to_numpy(), tau=config.tau, episode_length=length)
        row.update(t_dev=dev.t_dev, detector=dev.detector, frontier_status=curve_summary.frontier_status)
        try:
            window = selection_window(curve_summary, dev.t_dev, length)
        except ValueError:
            summary.append({**row, "skip_reason": "t_dev at the episode end"})
            continue
        row.update(t_f=window.t_f, source_tag=window.source_tag)
        steps = saved["checkpoint_step"].to_numpy(dtype=np.int64)
        inside = steps[(steps >= window.t_dev) & (steps <= window.t_f)]
        if inside.size == 0:
            summary.append({**row, "skip_reason": "no saved checkpoint in [t_dev, t_f]"})
            continue
        state_at = dict(zip(saved["checkpoint_step"].astype(int), saved["state_id"]))
        index_at = dict(zip(saved["checkpoint_step"].astype(int), saved["checkpoint_index"].astype(int)))
        for variant in config.variants:
            frame = _variant_starts(variant, window, curve_summary, inside, config, episode_id)
            frame.insert(0, "variant", variant)
            frame.insert(1, "start_id", [start_id_for(variant, episode_id, k) for k in range(len(frame))])
            frame.insert(2, "source_episode_id", episode_id)
            frame["state_id"] = [state_at[int(s)] for s in frame["start_step"]]
            frame["checkpoint_index"] = [index_at[int(s)] for s in frame["start_step"]]
            frame["condition_id"] = condition_id
            frame["perturbation_seed"] = ([_perturbation_seed(config.seed, s) for s in frame["start_id"]]
                                          if variant == "V1" else -1)
            starts.append(frame)
        summary.append({**row, "selected": True})

    episodes_out = pd.DataFrame(summary, columns=list(EPISODE_COLUMNS))
    if not starts:
        reasons = episodes_out["skip_reason"].value_counts().to_dict()
        raise ValueError(f"no failed episode of campaign {campaign['campaign_id']!r} yields a recovery start "
                         f"({len(failed)} failed episodes measured; skipped: {reasons})")
    table = pd.concat(starts, ignore_index=True)
    table["difficulty"] = table["state_id"].map(p_hat_of).astype(float)
    measured = table["difficulty"].notna().to_numpy()
    bins = np.full(len(table), UNMEASURED_BIN, dtype=object)
    if measured.any():
        bins[measured] = difficulty_bin(table.loc[measured, "difficulty"].to_numpy())
    table["difficulty_bin"] = bins
    table["tau"] = float(config.tau)
    table = table[list(STARTS_COLUMNS)]
    for column in ("checkpoint_index", "start_step", "t_dev", "t_f", "perturbation_seed"):
        table[column] = table[column].astype(np.int64)
    validate_starts(table)
    return RecoverySelection(starts=table, episodes=episodes_out, config=config, campaign=campaign)


def _variant_starts(variant: str, window, summary, checkpoints: np.ndarray, config: SelectionConfig,
                    episode_id: str) -> pd.DataFrame:
    t_dev, t_f, tag = window.t_dev, window.t_f, window.source_tag
    if variant == "V3":
        return targeted_starts(t_dev, t_f, config.depths, checkpoints, tag)
    if variant == "V4":
        return island_aware_starts(t_dev, t_f, summary.islands, config.depths, checkpoints, tag)
    n = config.uniform_per_episode if variant == "V2" else config.random_per_episode
    frame = uniform_starts(t_dev, t_f, n, _episode_rng(config.seed, variant, episode_id), checkpoints, tag)
    frame["start_kind"] = _KIND[variant]
    return frame


def validate_starts(starts: pd.DataFrame) -> pd.DataFrame:
    """Check a ``recovery_starts`` table against its spec and that it has rows; returns it unchanged.

    Raises
    ------
    TypeError
        ``starts`` is not a DataFrame.
    kintsugi_stats.tables.TableValidationError
        Any failure of the ``recovery_starts`` spec (:mod:`kintsugi_stats.table_specs`): a missing column,
        a duplicate ``start_id``, an unknown variant, start kind or source tag, a depth outside [0, 1], a
        start outside its window, a V1 row without a perturbation seed, an empty ``state_id``, … — each
        naming the column(s) and rows.
    ValueError
        The table has no rows.
    """
    if not isinstance(starts, pd.DataFrame):
        raise TypeError(f"recovery_starts must be a pandas DataFrame, got {type(starts).__name__}")
    validate_table(starts, "recovery_starts")
    if starts.empty:
        raise ValueError("recovery_starts: the table has no rows")
    return starts
