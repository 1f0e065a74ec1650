"""Difficulty and frame-budget matching of demonstration manifests (paper Sec. III-F).

A demo manifest (docs/method.md §3) has one row per recovery demonstration: ``demo_id, variant,
source_episode_id, start_state_id, start_step, depth, source_tag, difficulty_bin, n_frames,
sim_steps, seed, split``. Matching picks, per variant, the demonstrations a training run may use.

Selection order is deterministic and independent of row order: within a (variant, bin) group demos
are taken in the order of a BLAKE2b hash of ``salt|start_state_id|demo_id``, so a different
``salt`` gives a different but equally reproducible draw.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from kintsugi_stats.validation import check_int_at_least

__all__ = ["MatchResult", "match_difficulty", "match_frame_budget", "selection_order"]

MANIFEST_COLUMNS = ("demo_id", "variant", "start_state_id", "difficulty_bin", "n_frames", "sim_steps")


@dataclass(frozen=True)
class MatchResult:
    """A matched manifest and its accounting.

    Attributes
    ----------
    manifest : pandas.DataFrame
        Selected rows (all original columns), ordered by variant, bin, selection order.
    accounting : pandas.DataFrame
        One row per variant: ``variant, demos, unique_start_states, frames, sim_steps``
        (frames = sum of ``n_frames``, synchronized frame records; sim_steps = sum of ``sim_steps``).
    bin_counts : pandas.DataFrame
        Selected demos per variant (rows) and difficulty bin (columns).
    method : str
        ``"difficulty"`` or ``"frame_budget"``.
    parameters : dict
        Settings used (bins kept and dropped, salt, frame allowance, target histogram).
    """

    manifest: pd.DataFrame
    accounting: pd.DataFrame
    bin_counts: pd.DataFrame
    method: str
    parameters: dict = field(default_factory=dict)


def _validate_manifest(manifest: pd.DataFrame) -> None:
    if not isinstance(manifest, pd.DataFrame):
        raise TypeError(f"manifest must be a pandas DataFrame, got {type(manifest).__name__}")
    missing = [c for c in MANIFEST_COLUMNS if c not in manifest.columns]
    if missing:
        raise KeyError(f"demo manifest is missing column(s) {missing}; it has {list(manifest.columns)}")
    if len(manifest) == 0:
        raise ValueError("demo manifest is empty")
    for column in MANIFEST_COLUMNS:
        if manifest[column].isna().any():
            rows = list(manifest.index[manifest[column].isna()][:5])
            raise ValueError(f"demo manifest column {column!r} has missing values at rows {rows}")
    duplicated = manifest["demo_id"].duplicated(keep=False)
    if duplicated.any():
        raise ValueError(
            f"demo manifest column 'demo_id' has duplicates: {sorted(map(str, manifest['demo_id'][duplicated].unique()))[:5]}"
        )
    for column in ("n_frames", "sim_steps"):
        values = pd.to_numeric(manifest[column], errors="coerce")
        bad = values.isna() | (values < 0) | (values % 1 != 0)
        if bad.any():
            raise ValueError(
                f"demo manifest column {column!r} must hold non-negative integers; rows "
                f"{list(manifest.index[bad][:5])} hold {list(manifest[column][bad][:5])}"
            )


def selection_order(manifest: pd.DataFrame, salt: str = "") -> np.ndarray:
    """Deterministic pseudo-random rank key per row (uint64), from a hash of the demo identity."""
    keys = (
        salt + "|" + manifest["start_state_id"].astype(str) + "|" + manifest["demo_id"].astype(str)
    )
    return np.array(
        [int.from_bytes(hashlib.blake2b(k.encode(), digest_size=8).digest(), "big") for k in keys],
        dtype=np.uint64,
    )


def _accounting(selected: pd.DataFrame, variants: Sequence, bins: Sequence) -> tuple[pd.DataFrame, pd.DataFrame]:
    grouped = selected.groupby("variant", sort=False)
    accounting = pd.DataFrame(
        {
            "demos": grouped.size(),
            "unique_start_states": grouped["start_state_id"].nunique(),
            "frames": grouped["n_frames"].sum(),
            "sim_steps": grouped["sim_steps"].sum(),
        }
    ).reindex(variants, fill_value=0)
    accounting.index.name = "variant"
    accounting = accounting.astype(int).reset_index()
    bin_counts = (
        pd.crosstab(selected["variant"], selected["difficulty_bin"])
        .reindex(index=variants, columns=bins, fill_value=0)
        .astype(int)
    )
    bin_counts.index.name, bin_counts.columns.name = "variant", "difficulty_bin"
    return accounting, bin_counts


def _ordered(manifest: pd.DataFrame, salt: str) -> pd.DataFrame:
    ordered = manifest.assign(_order=selection_order(manifest, salt))
    return ordered.sort_values(["variant", "difficulty_bin", "_order"], kind="stable")


def match_difficulty(
    manifest: pd.DataFrame,
    bins: Sequence | None = None,
    balance_bins: bool = False,
    salt: str = "",
) -> MatchResult:
    """Equal demonstration counts per difficulty bin across variants.

    For every bin present in all variants ("shared"), each variant keeps the same number of demos:
    the smallest count any variant has in that bin. Bins some variant lacks are dropped (listed in
    ``parameters["dropped_bins"]``).

    Parameters
    ----------
    manifest : pandas.DataFrame
        Demo manifest with at least two variants.
    bins : sequence, optional
        Difficulty-bin labels to consider, in report order (e.g. ``["hard", "medium", "easy"]``);
        ``None`` uses every label in ``difficulty_bin``. A label that occurs nowhere raises.
    balance_bins : bool
        Also equalize counts across bins (every shared bin gets the overall minimum), giving a
        flat difficulty histogram.
    salt : str
        Changes the deterministic selection order.

    Returns
    -------
    MatchResult
    """
    _validate_manifest(manifest)
    present = list(pd.unique(manifest["difficulty_bin"]))
    if bins is None:
        bins = sorted(present, key=str)
    unknown = [b for b in bins if b not in present]
    if unknown:
        raise ValueError(f"difficulty_bin values {unknown} requested in bins do not occur in the manifest (present: {present})")
    variants = sorted(pd.unique(manifest["variant"]), key=str)
    if len(variants) < 2:
        raise ValueError(f"column 'variant' needs at least two variants to match, found {variants}")
    counts = pd.crosstab(manifest["variant"], manifest["difficulty_bin"]).reindex(index=variants, columns=list(bins), fill_value=0)
    shared = [b for b in bins if (counts[b] > 0).all()]
    dropped = [b for b in bins if b not in shared]
    if not shared:
        raise ValueError(f"no difficulty bin among {list(bins)} is present in every variant {variants}")
    quota = counts[shared].min(axis=0)
    if balance_bins:
        quota[:] = quota.min()
    ordered = _ordered(manifest[manifest["difficulty_bin"].isin(shared)], salt)
    rank = ordered.groupby(["variant", "difficulty_bin"], sort=False).cumcount()
    selected = ordered[rank.to_numpy() < ordered["difficulty_bin"].map(quota).to_numpy()]
    selected = _sort_output(selected, variants, shared)
    accounting, bin_counts = _accounting(selected, variants, shared)
    return MatchResult(
        manifest=selected,
        accounting=accounting,
        bin_counts=bin_counts,
        method="difficulty",
        parameters={
            "bins": shared,
            "dropped_bins": dropped,
            "per_bin_quota": {b: int(quota[b]) for b in shared},
            "balance_bins": balance_bins,
            "salt": salt,
        },
    )


def _sort_output(selected: pd.DataFrame, variants: Sequence, bins: Sequence) -> pd.DataFrame:
    variant_rank = selected["variant"].map({v: i for i, v in enumerate(variants)})
    bin_rank = selected["difficulty_bin"].map({b: i for i, b in enumerate(bins)})
    out = selected.assign(_v=variant_rank, _b=bin_rank).sort_values(["_v", "_b", "_order"], kind="stable")
    return out.drop(columns=["_v", "_b", "_order"])


def _target_weights(manifest: pd.DataFrame, target_histogram: Mapping | None) -> pd.Series:
    present = list(pd.unique(manifest["difficulty_bin"]))
    if target_histogram is None:
        weights = manifest["difficulty_bin"].value_counts().astype(float)
    else:
        weights = pd.Series(dict(target_histogram), dtype=float)
        unknown = [b for b in weights.index if b not in present]
        if unknown:
            raise ValueError(f"target_histogram bins {unknown} do not occur in column 'difficulty_bin' (present: {present})")
        bad = weights[~np.isfinite(weights) | (weights < 0)]
        if len(bad):
            raise ValueError(f"target_histogram weights must be finite and non-negative; got {bad.to_dict()}")
    if weights.sum() <= 0:
        raise ValueError("target_histogram weights sum to zero")
    weights = weights[weights > 0]
    weights = weights.reindex(sorted(weights.index, key=str))  # fixed tie-break order
    return weights / weights.sum()


def match_frame_budget(
    manifest: pd.DataFrame,
    frame_allowance: int,
    target_histogram: Mapping | None = None,
    salt: str = "",
) -> MatchResult:
    """Whole episodes per variant, toward a difficulty histogram, under one frame allowance.

    Greedy rule, per variant: repeatedly pick the bin whose demo count lies furthest below its
    target share of the demos selected so far (largest ``w_b (n + 1) − c_b``; ties → the first
    bin label in sorted order), and add that bin's next demo in selection order that still fits in the
    remaining allowance (demos are never cut). A bin with nothing left that fits is closed; the
    variant stops when every target bin is closed. Frames used never exceed ``frame_allowance``.

    Parameters
    ----------
    manifest : pandas.DataFrame
        Demo manifest.
    frame_allowance : int
        Maximum total ``n_frames`` per variant (synchronized frame records).
    target_histogram : mapping bin → weight, optional
        Target share of demos per bin (normalized here). ``None`` uses the pooled histogram of
        all variants' demos in the manifest.
    salt : str
        Changes the deterministic selection order.

    Returns
    -------
    MatchResult
        ``parameters`` holds the allowance, the normalized target and the frames left unused.
    """
    _validate_manifest(manifest)
    check_int_at_least(frame_allowance, "frame_allowance (frames)", 1)
    target = _target_weights(manifest, target_histogram)
    bins = list(target.index)
    variants = sorted(pd.unique(manifest["variant"]), key=str)
    ordered = _ordered(manifest[manifest["difficulty_bin"].isin(bins)], salt)
    chosen_positions = []  # row positions in ``ordered``: index labels may repeat (e.g. stacked manifests)
    unused = {}
    variant_col, bin_col = ordered["variant"].to_numpy(), ordered["difficulty_bin"].to_numpy()
    frames_col = ordered["n_frames"].to_numpy()
    for variant in variants:
        queues = {}
        for b in bins:
            where = np.flatnonzero((variant_col == variant) & (bin_col == b))
            queues[b] = list(zip(where, frames_col[where]))
        counts = dict.fromkeys(bins, 0)
        remaining = int(frame_allowance)
        open_bins = [b for b in bins if queues[b]]
        total = 0
        while open_bins:
            deficit = [target[b] * (total + 1) - counts[b] for b in open_bins]
            bin_label = open_bins[int(np.argmax(deficit))]
            queue = queues[bin_label]
            position = next((i for i, (_, frames) in enumerate(queue) if frames <= remaining), None)
            if position is None:
                open_bins.remove(bin_label)
                continue
            row, frames = queue.pop(position)
            chosen_positions.append(row)
            counts[bin_label] += 1
            total += 1
            remaining -= int(frames)
            if not queue:
                open_bins.remove(bin_label)
        unused[variant] = remaining
    selected = _sort_output(ordered.iloc[chosen_positions], variants, bins)
    accounting, bin_counts = _accounting(selected, variants, bins)
    return MatchResult(
        manifest=selected,
        accounting=accounting,
        bin_counts=bin_counts,
        method="frame_budget",
        parameters={
            "frame_allowance": int(frame_allowance),
            "target_histogram": {b: float(w) for b, w in target.items()},
            "unused_frames": unused,
            "salt": salt,
        },
    )
