"""Agreement between two experts that branched the same states: curves, frontiers and recovery starts.

Recoverability is expert-relative (docs/method.md §2): the same snapshot can be recoverable for one
expert π_A and not for another π_B. Given two campaigns on the same checkpoints (paired by
``source_episode_id, checkpoint_index`` and checked to be the same ``state_id``) this module measures

* **per-state agreement** (:func:`state_agreement`): Spearman's ρ of p̂, the agreement and Cohen's κ of
  the split p̂ < τ / p̂ ≥ τ (the teacher audit's split), the same for the paper's certified status
  "below" (Wilson U < τ) against "not below", and the mean absolute difference of p̂. The point
  estimates come from :mod:`kintsugi_stats.agreement` (the same formulas as the teacher audit); the
  intervals are percentile intervals of an **episode-cluster bootstrap** — the checkpoints of one source
  episode share its history, so the episode is the independent unit (``unit="state"`` gives the teacher
  audit's state bootstrap instead);
* **per-episode frontier agreement** (:func:`episode_frontier_agreement`): the terminal frontier of each
  expert's curve (:func:`kintsugi_stats.horizon.frontier_agreement`) plus the step where each terminal
  below-τ stretch starts and the difference of the two;
* **recovery starts that would change** (:func:`reselect_recovery_starts`, :func:`starts_change_summary`):
  the V1–V4 starts of a selection made on π_A's curves, re-derived on π_B's curves with the same rules,
  t_dev and random draws, and counted per variant, with Wilson intervals on episode counts.

Re-selection. The selection of a source episode's starts (``kintsugi_sim.recovery.select``,
docs/method.md §2) depends on the curve only through the window [t_dev, t_f] and, for V4, the curve's
islands: t_dev comes from the source trace (the same for every expert); t_f is the localized terminal
frontier if after t_dev, else the last downward crossing of p̂ through τ, else the episode end
(:func:`kintsugi_stats.selection.selection_window`); every start snaps to the nearest saved checkpoint
inside the window. V3 takes the depths 0.15 / 0.50 / 0.85; V2 (uniform) and V1 (random perturbation of a
drawn checkpoint) take depths drawn from a generator keyed by (seed, variant, episode) — independent of
the curve — and recorded in the starts table's ``target_depth``, so re-placing a recorded depth in the
new window reproduces the draw the selection would make on π_B's curves; V4 is V3 plus one start per
island overlapping the window. A reference start "would not be selected" under π_B when its checkpoint is
not among π_B's starts of the same variant in that episode (a V1 start keeps its perturbation seed only
if it also keeps its position, reported as ``same_start``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kintsugi_stats.agreement import _metrics
from kintsugi_stats.bootstrap import percentile_bounds
from kintsugi_stats.curves import _episode_length_lookup, analyze_curve
from kintsugi_stats.horizon import _paired, frontier_agreement
from kintsugi_stats.intervals import WILSON_Z, status_from_bounds, wilson_interval
from kintsugi_stats.protocol import TAU
from kintsugi_stats.resampling import Resampling, resolve_resampling
from kintsugi_stats.selection import island_aware_starts, selection_window, targeted_starts
from kintsugi_stats.validation import (
    check_choice,
    check_tau,
    require_columns,
)

__all__ = [
    "AGREEMENT_METRICS", "StateAgreement", "paired_curves", "state_agreement", "episode_frontier_agreement",
    "Reselection", "reselect_recovery_starts", "starts_change_summary",
]

#: Metrics of :func:`state_agreement`, in table order.
AGREEMENT_METRICS = ("spearman", "agreement", "kappa", "agreement_certified", "kappa_certified", "mad")
_STARTS_INPUT = ("variant", "start_id", "source_episode_id", "state_id", "checkpoint_index", "start_step",
                 "target_depth", "start_kind", "t_dev", "t_f", "source_tag")
_SNAPSHOT_INPUT = ("state_id", "episode_id", "checkpoint_index", "checkpoint_step")


# ------------------------------------------------------------------------------ per-state agreement


def paired_curves(curves_a: pd.DataFrame, curves_b: pd.DataFrame, names: tuple[str, str] = ("a", "b"),
                  tau: float = TAU, z: float = WILSON_Z) -> pd.DataFrame:
    """Checkpoints that both curves tables measured, side by side.

    Parameters
    ----------
    curves_a, curves_b : DataFrame
        Curves tables (:func:`kintsugi_stats.curves.curve_table`), one campaign and expert each.
    names : (str, str)
        Suffixes of the two sides.
    tau, z : float
        Threshold and Wilson critical value of the recomputed status.

    Returns
    -------
    DataFrame
        One row per shared checkpoint, sorted by episode and checkpoint: ``source_episode_id,
        checkpoint_index, checkpoint_step, state_id`` and per side ``successes_<n>, trials_<n>,
        p_hat_<n>, lower_<n>, upper_<n>, status_<n>`` (Wilson at ``z``; status below / unresolved / above).

    Raises
    ------
    ValueError
        A checkpoint that appears twice on one side, that the two sides give different ``state_id``, or
        no shared checkpoint (all named).
    """
    tau = check_tau(tau)
    if len(names) != 2 or names[0] == names[1]:
        raise ValueError(f"names must be two different suffixes, got {names!r}")
    pairs = _paired(curves_a, curves_b, names)
    for name in names:
        x, n = pairs[f"successes_{name}"].to_numpy(), pairs[f"trials_{name}"].to_numpy()
        lower, upper = wilson_interval(x, n, z=z)
        pairs[f"p_hat_{name}"] = x / n
        pairs[f"lower_{name}"] = np.asarray(lower, dtype=float)
        pairs[f"upper_{name}"] = np.asarray(upper, dtype=float)
        pairs[f"status_{name}"] = status_from_bounds(pairs[f"lower_{name}"], pairs[f"upper_{name}"], tau)
    first = ["source_episode_id", "checkpoint_index", "checkpoint_step", "state_id"]
    rest = [f"{c}_{n}" for n in names for c in ("successes", "trials", "p_hat", "lower", "upper", "status")]
    return pairs[first + rest].sort_values(first[:2]).reset_index(drop=True)


@dataclass(frozen=True)
class StateAgreement:
    """Per-state agreement of two experts (:func:`state_agreement`).

    Attributes
    ----------
    table : DataFrame
        One row per metric of :data:`AGREEMENT_METRICS`: ``metric, estimate, lower, upper, unit,
        resamples_used, note``. ``spearman`` — rank correlation of p̂; ``agreement`` / ``kappa`` — of the
        split p̂ ≥ τ; ``agreement_certified`` / ``kappa_certified`` — of the certified status "below"
        (Wilson U < τ) against "not below"; ``mad`` — mean |p̂_a − p̂_b|. ``resamples_used`` counts the
        resamples where the metric is defined (κ is undefined when a resample puts every state on one
        side for both experts).
    labels : DataFrame
        2 × 2 counts of the two splits: ``split, a, b, states`` with ``a``/``b`` the side ("below" /
        "not below" for certified, "below tau" / "at or above tau" for the p̂ split).
    pairs : DataFrame
        :func:`paired_curves` output the metrics were computed on.
    names : (str, str)
    tau : float
    n_states, n_episodes : int
    n_resamples : int
    confidence : float
    seed : int or None
        SeedSequence entropy of the bootstrap (``None`` if a Generator was passed).
    """

    table: pd.DataFrame
    labels: pd.DataFrame
    pairs: pd.DataFrame
    names: tuple[str, str]
    tau: float
    n_states: int
    n_episodes: int
    n_resamples: int
    confidence: float
    seed: int | None

    def estimate(self, metric: str) -> float:
        """Point estimate of one metric."""
        check_choice(metric, AGREEMENT_METRICS, "metric")
        return float(self.table.set_index("metric").at[metric, "estimate"])


def _all_metrics(p_a: np.ndarray, p_b: np.ndarray, cert_a: np.ndarray, cert_b: np.ndarray,
                 tau: float) -> dict[str, np.ndarray]:
    """Every metric for each row of (r, k) arrays; the certified split reuses the p̂-split formulas on 0/1."""
    out = _metrics(p_a, p_b, tau)
    certified = _metrics(cert_a, cert_b, 0.5)  # 1 = not below, 0 = below: the split at 0.5 is that label
    out["agreement_certified"] = certified["agreement"]
    out["kappa_certified"] = certified["kappa"]
    return out


def state_agreement(curves_a: pd.DataFrame, curves_b: pd.DataFrame, tau: float = TAU,
                    names: tuple[str, str] = ("a", "b"), unit: str = "episode",
                    resampling: Resampling | None = None, z: float = WILSON_Z) -> StateAgreement:
    """Agreement of two experts' per-checkpoint estimates on the states both measured.

    Parameters
    ----------
    curves_a, curves_b : DataFrame
        Curves tables (:func:`kintsugi_stats.curves.curve_table`) of the two experts' campaigns.
    tau : float
        Threshold of both splits, in (0, 1).
    names : (str, str)
        Labels of the two experts (column suffixes of ``pairs``).
    unit : {"episode", "state"}
        What the bootstrap resamples: whole source episodes (default; their checkpoints stay together)
        or single states (the teacher audit's convention).
    resampling : Resampling, optional
        Bootstrap resamples, two-sided level of the percentile intervals and randomness (recorded as
        ``seed``); default ``Resampling()``. Percentile intervals only (``method="bca"`` is refused).
    z : float
        Wilson critical value of the certified status.

    Returns
    -------
    StateAgreement

    Raises
    ------
    ValueError
        Fewer than two shared states, (``unit="episode"``) fewer than two shared episodes, or
        ``resampling.method="bca"``.
    """
    tau = check_tau(tau)
    unit = check_choice(unit, ("episode", "state"), "unit")
    resampling = resolve_resampling(resampling)
    resampling.require_method(("percentile",), "state_agreement")
    n_resamples, confidence = resampling.n_resamples, resampling.confidence
    generator, seed = resampling.generator_and_seed()
    pairs = paired_curves(curves_a, curves_b, names, tau=tau, z=z)
    a, b = names
    p_a, p_b = pairs[f"p_hat_{a}"].to_numpy(float), pairs[f"p_hat_{b}"].to_numpy(float)
    cert_a = (pairs[f"status_{a}"] != "below").to_numpy(float)
    cert_b = (pairs[f"status_{b}"] != "below").to_numpy(float)
    k = len(pairs)
    episodes = pairs["source_episode_id"].to_numpy()
    n_episodes = int(pd.unique(episodes).size)
    if k < 2:
        raise ValueError(f"need at least two shared states, got {k}")
    if unit == "episode" and n_episodes < 2:
        raise ValueError(f"unit='episode' needs at least two shared episodes, got {n_episodes}")
    with np.errstate(invalid="ignore", divide="ignore"):
        point = {m: float(v[0]) for m, v in _all_metrics(p_a[None], p_b[None], cert_a[None], cert_b[None],
                                                          tau).items()}
        draws = {m: [] for m in AGREEMENT_METRICS}
        for index in _resample_indices(episodes, unit, n_resamples, generator):
            for m, v in _all_metrics(p_a[index], p_b[index], cert_a[index], cert_b[index], tau).items():
                draws[m].append(v)
    notes = _notes(p_a, p_b, cert_a, cert_b, tau)
    rows = []
    for metric in AGREEMENT_METRICS:
        values = np.concatenate(draws[metric])
        lower, upper = percentile_bounds(values, confidence)
        rows.append({"metric": metric, "estimate": point[metric], "lower": lower, "upper": upper,
                     "unit": unit, "resamples_used": int(np.isfinite(values).sum()), "note": notes.get(metric, "")})
    labels = _label_counts(p_a, p_b, cert_a, cert_b, tau)
    return StateAgreement(table=pd.DataFrame(rows), labels=labels, pairs=pairs, names=(a, b), tau=tau,
                          n_states=int(k), n_episodes=n_episodes, n_resamples=n_resamples,
                          confidence=confidence, seed=seed)


def _resample_indices(episodes: np.ndarray, unit: str, n_resamples: int, generator: np.random.Generator):
    """Blocks of (r, k') index arrays: states, or the states of whole resampled episodes."""
    k = episodes.size
    if unit == "state":
        block = max(1, 2_000_000 // k)
        for start in range(0, n_resamples, block):
            yield generator.integers(0, k, size=(min(block, n_resamples - start), k))
        return
    codes, uniques = pd.factorize(episodes, sort=True)
    members = [np.flatnonzero(codes == e) for e in range(len(uniques))]
    sizes = np.array([m.size for m in members])
    if np.all(sizes == sizes[0]):  # equal episodes: one (r, episodes × size) gather
        table = np.stack(members)
        block = max(1, 2_000_000 // k)
        for start in range(0, n_resamples, block):
            drawn = generator.integers(0, len(members), size=(min(block, n_resamples - start), len(members)))
            yield table[drawn].reshape(drawn.shape[0], -1)
        return
    for _ in range(n_resamples):  # unequal episodes: resamples differ in length, one at a time
        drawn = generator.integers(0, len(members), size=len(members))
        yield np.concatenate([members[e] for e in drawn])[None, :]


def _notes(p_a, p_b, cert_a, cert_b, tau) -> dict[str, str]:
    notes = {}
    for metric, (x, y), what in (("kappa", (p_a >= tau, p_b >= tau), f"p̂ ≥ {tau}"),
                                 ("kappa_certified", (cert_a > 0, cert_b > 0), "certified below")):
        constant = [n for n, v in (("a", x), ("b", y)) if v.all() or not v.any()]
        if len(constant) == 2:
            notes[metric] = f"undefined: both experts put every state on one side of {what}"
        elif constant:
            notes[metric] = f"0 by construction: expert {constant[0]} puts every state on one side of {what}"
    constant = [n for n, v in (("a", p_a), ("b", p_b)) if np.ptp(v) == 0]
    if constant:
        notes["spearman"] = f"undefined: p̂ of {' and '.join(constant)} is constant across states"
    return notes


def _label_counts(p_a, p_b, cert_a, cert_b, tau) -> pd.DataFrame:
    rows = []
    for split, x, y, sides in (("p_hat", p_a < tau, p_b < tau, ("below tau", "at or above tau")),
                               ("certified", cert_a == 0, cert_b == 0, ("below", "not below"))):
        for in_a in (True, False):
            for in_b in (True, False):
                rows.append({"split": split, "a": sides[0] if in_a else sides[1],
                             "b": sides[0] if in_b else sides[1],
                             "states": int(np.sum((x == in_a) & (y == in_b)))})
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------ per-episode frontiers


def episode_frontier_agreement(curves_a: pd.DataFrame, curves_b: pd.DataFrame, tau: float = TAU,
                               names: tuple[str, str] = ("a", "b"), z: float = WILSON_Z) -> pd.DataFrame:
    """Per source episode, the terminal frontiers of two experts' curves and where their below-τ ends start.

    :func:`kintsugi_stats.horizon.frontier_agreement` (status, frontier step, crossings, islands, same
    frontier, frontier shift) plus, per side, ``below_start_step_<n>`` — the step where the terminal
    below-τ stretch starts: t_{j*} when the frontier is localized, the first checkpoint's step when every
    checkpoint is below, NaN when there is no such stretch — and ``below_start_shift_steps`` (b minus a,
    NaN unless both sides have one). Counts with Wilson intervals:
    :func:`kintsugi_stats.horizon.frontier_agreement_summary`.

    Returns
    -------
    DataFrame
        One row per shared episode, sorted by ``source_episode_id``.
    """
    out = frontier_agreement(curves_a, curves_b, tau=tau, names=names, z=z)
    pairs = _paired(curves_a, curves_b, names)
    for name in names:
        starts = {}
        for episode, group in pairs.sort_values("checkpoint_index").groupby("source_episode_id", sort=True):
            steps = group["checkpoint_step"].to_numpy()
            summary = analyze_curve(steps, group[f"successes_{name}"].to_numpy(), group[f"trials_{name}"].to_numpy(),
                                    tau=tau, z=z)
            starts[episode] = (float(steps[summary.suffix_start_index]) if summary.suffix_start_index is not None
                               else float("nan"))
        out[f"below_start_step_{name}"] = out["source_episode_id"].map(starts).astype(float)
    a, b = names
    out["below_start_shift_steps"] = out[f"below_start_step_{b}"] - out[f"below_start_step_{a}"]
    return out


# ------------------------------------------------------------------------------ recovery starts


@dataclass(frozen=True)
class Reselection:
    """Result of :func:`reselect_recovery_starts`.

    Attributes
    ----------
    comparison : DataFrame
        One row per reference start of a covered episode: its ``variant, start_id, source_episode_id,
        state_id, checkpoint_index, start_step, t_f, source_tag``; ``p_hat_b`` (the second expert's p̂ at
        that checkpoint); ``start_step_b, state_id_b`` (the start at the same position under the second
        expert, missing if it has fewer starts); ``same_start`` (same position, same checkpoint) and
        ``selected_b`` (the checkpoint is among the second expert's starts of that variant and episode).
    starts_b : DataFrame
        The second expert's starts of the covered episodes: ``variant, start_id, source_episode_id,
        state_id, checkpoint_index, start_step, depth, target_depth, start_kind, t_dev, t_f, source_tag``.
    episodes : DataFrame
        One row per covered episode: ``source_episode_id, t_dev, t_f_a, source_tag_a, t_f_b, source_tag_b,
        frontier_status_b, same_window, skip_reason_b`` (non-empty when the second expert's window holds no
        saved checkpoint, so it yields no start).
    tau : float
    """

    comparison: pd.DataFrame
    starts_b: pd.DataFrame
    episodes: pd.DataFrame
    tau: float


def reselect_recovery_starts(starts: pd.DataFrame, curves_b: pd.DataFrame, snapshots: pd.DataFrame,
                             episode_lengths: Mapping | pd.DataFrame, tau: float | None = None,
                             z: float = WILSON_Z) -> Reselection:
    """Re-derive the V1–V4 starts of a selection on a second expert's curves (module docstring).

    Parameters
    ----------
    starts : DataFrame
        The reference ``recovery_starts`` table (``kintsugi recovery select`` output; needs
        ``variant, start_id, source_episode_id, state_id, checkpoint_index, start_step, target_depth,
        start_kind, t_dev, t_f, source_tag``, and ``tau`` unless ``tau`` is given).
    curves_b : DataFrame
        The second expert's curves table (:func:`kintsugi_stats.curves.curve_table`), one campaign and
        expert; only its episodes that the reference selected are compared.
    snapshots : DataFrame
        The source corpus's snapshots metadata (``state_id, episode_id, checkpoint_index,
        checkpoint_step``): the saved checkpoints starts snap to.
    episode_lengths : mapping or DataFrame
        source_episode_id → length in control steps (or the episodes table with ``episode_id,
        length_steps``).
    tau : float, optional
        Threshold of the curves; default the starts table's ``tau`` column (one value).
    z : float
        Wilson critical value.

    Returns
    -------
    Reselection

    Raises
    ------
    KeyError
        A missing column (named).
    ValueError
        Several τ in the starts table, a start whose row disagrees with the snapshots table, no episode
        shared by the starts and ``curves_b``, or an episode without length.
    """
    require_columns(starts, list(_STARTS_INPUT), "recovery_starts")
    require_columns(curves_b, ["source_episode_id", "checkpoint_index", "checkpoint_step", "state_id",
                               "successes", "trials"], "curves_b")
    require_columns(snapshots, list(_SNAPSHOT_INPUT), "snapshots")
    if tau is None:
        require_columns(starts, ["tau"], "recovery_starts")
        taus = pd.unique(starts["tau"].astype(float))
        if taus.size != 1:
            raise ValueError(f"recovery_starts: column 'tau' holds {taus.size} values {sorted(taus)[:4]}; pass tau")
        tau = float(taus[0])
    tau = check_tau(tau)
    if curves_b.duplicated(["source_episode_id", "checkpoint_index"]).any():
        raise ValueError("curves_b holds a checkpoint more than once (give one campaign and expert)")
    lengths = _episode_length_lookup(episode_lengths)
    covered = sorted(set(starts["source_episode_id"]) & set(curves_b["source_episode_id"]))
    if not covered:
        raise ValueError("recovery_starts and curves_b share no source_episode_id")
    missing = [e for e in covered if e not in lengths]
    if missing:
        raise ValueError(f"episode_lengths has no entry for source_episode_id {missing[0]!r}")
    state_of = snapshots.set_index(["episode_id", "checkpoint_step"])["state_id"]
    index_of = dict(zip(snapshots["state_id"], snapshots["checkpoint_index"].astype(int)))
    _check_starts_against_snapshots(starts[starts["source_episode_id"].isin(covered)], snapshots)
    p_hat_b = dict(zip(curves_b["state_id"], curves_b["successes"] / curves_b["trials"]))
    curves_by_episode = dict(tuple(curves_b.groupby("source_episode_id", sort=False)))
    snaps_by_episode = dict(tuple(snapshots.groupby("episode_id", sort=False)))

    new_rows, episode_rows = [], []
    for episode in covered:
        mine = starts[starts["source_episode_id"] == episode]
        t_dev = int(mine["t_dev"].iloc[0])
        curve = curves_by_episode[episode].sort_values("checkpoint_index")
        summary = analyze_curve(curve["checkpoint_step"].to_numpy(), curve["successes"].to_numpy(),
                                curve["trials"].to_numpy(), tau=tau, z=z, episode_length=int(lengths[episode]))
        window = selection_window(summary, t_dev, int(lengths[episode]))
        saved = np.sort(snaps_by_episode[episode]["checkpoint_step"].to_numpy(dtype=np.int64))
        inside = saved[(saved >= window.t_dev) & (saved <= window.t_f)]
        row = {"source_episode_id": episode, "t_dev": t_dev, "t_f_a": int(mine["t_f"].iloc[0]),
               "source_tag_a": str(mine["source_tag"].iloc[0]), "t_f_b": int(window.t_f),
               "source_tag_b": window.source_tag, "frontier_status_b": summary.frontier_status,
               "skip_reason_b": "" if inside.size else "no saved checkpoint in [t_dev, t_f]"}
        row["same_window"] = row["t_f_a"] == row["t_f_b"]
        episode_rows.append(row)
        if not inside.size:
            continue
        for variant, rows in mine.groupby("variant", sort=True):
            rows = rows.sort_values("start_id")
            frame = _variant_starts(variant, rows, window, summary, inside)
            frame.insert(0, "variant", variant)
            frame.insert(1, "start_id", [f"{variant}-{episode}-k{k:02d}" for k in range(len(frame))])
            frame.insert(2, "source_episode_id", episode)
            frame["state_id"] = [state_of[(episode, int(s))] for s in frame["start_step"]]
            frame["checkpoint_index"] = [index_of[s] for s in frame["state_id"]]
            new_rows.append(frame)
    columns = ["variant", "start_id", "source_episode_id", "state_id", "checkpoint_index", "start_step", "depth",
               "target_depth", "start_kind", "t_dev", "t_f", "source_tag"]
    starts_b = (pd.concat(new_rows, ignore_index=True)[columns] if new_rows else pd.DataFrame(columns=columns))
    comparison = _compare(starts[starts["source_episode_id"].isin(covered)], starts_b, p_hat_b)
    return Reselection(comparison=comparison, starts_b=starts_b.reset_index(drop=True),
                       episodes=pd.DataFrame(episode_rows), tau=tau)


def _check_starts_against_snapshots(starts: pd.DataFrame, snapshots: pd.DataFrame) -> None:
    merged = starts[["start_id", "source_episode_id", "state_id", "start_step"]].merge(
        snapshots[list(_SNAPSHOT_INPUT)], on="state_id", how="left")
    bad = merged["episode_id"].isna() | (merged["episode_id"] != merged["source_episode_id"]) \
        | (merged["checkpoint_step"] != merged["start_step"])
    if bad.any():
        first = merged.loc[bad].iloc[0]
        raise ValueError(f"recovery_starts: start_id {first['start_id']!r} (state_id {str(first['state_id'])[:16]}…, "
                         f"start_step {first['start_step']}) is not that checkpoint in the snapshots table")


def _variant_starts(variant: str, rows: pd.DataFrame, window, summary, inside: np.ndarray) -> pd.DataFrame:
    """The starts of one variant in the new window, from the reference rows' depths (module docstring)."""
    t_dev, t_f, tag = window.t_dev, window.t_f, window.source_tag
    depths = rows["target_depth"].to_numpy(float)
    if variant == "V4":
        targeted = rows.loc[rows["start_kind"] == "targeted", "target_depth"].to_numpy(float)
        return island_aware_starts(t_dev, t_f, summary.islands, targeted, inside, tag)
    if np.isnan(depths).any():
        raise ValueError(f"recovery_starts: variant {variant} has a start without target_depth")
    # targeted_starts places t_dev + d (t_f − t_dev) and snaps it: the rule of every depth-based variant
    frame = targeted_starts(t_dev, t_f, depths, inside, tag)
    frame["start_kind"] = rows["start_kind"].to_numpy()
    return frame


def _compare(reference: pd.DataFrame, starts_b: pd.DataFrame, p_hat_b: Mapping) -> pd.DataFrame:
    ref = reference[["variant", "start_id", "source_episode_id", "state_id", "checkpoint_index", "start_step",
                     "t_f", "source_tag"]].copy()
    ref["p_hat_b"] = ref["state_id"].map(p_hat_b).astype(float)
    positional = starts_b[["start_id", "start_step", "state_id"]].rename(
        columns={"start_step": "start_step_b", "state_id": "state_id_b"})
    out = ref.merge(positional, on="start_id", how="left")
    out["same_start"] = (out["state_id_b"] == out["state_id"]).fillna(False).astype(bool)
    chosen = set(zip(starts_b["variant"], starts_b["source_episode_id"], starts_b["state_id"]))
    out["selected_b"] = [key in chosen for key in zip(out["variant"], out["source_episode_id"], out["state_id"])]
    return out.sort_values(["variant", "source_episode_id", "start_id"]).reset_index(drop=True)


def starts_change_summary(reselection: Reselection | pd.DataFrame, z: float = WILSON_Z,
                          variants: Sequence[str] | None = None, tau: float | None = None) -> pd.DataFrame:
    """Per variant, how many reference starts the second expert would not select, with episode intervals.

    Parameters
    ----------
    reselection : Reselection or DataFrame
        :func:`reselect_recovery_starts` output (or its ``comparison`` table).
    z : float
        Wilson critical value of the episode-count intervals.
    variants : sequence of str, optional
        Variants in output order (default: those present, sorted).
    tau : float, optional
        Threshold for ``starts_below_tau_b``; default the reselection's τ (required with a DataFrame).

    Returns
    -------
    DataFrame
        One row per variant: ``variant, starts, not_selected, moved`` (not at the same position,
        ``same_start`` false), ``share_not_selected`` (of starts; descriptive, starts of one episode are
        not independent), ``episodes, episodes_changed`` (with at least one start not selected),
        ``share_episodes_changed, lower, upper`` (Wilson interval at ``z`` on the episode count),
        ``starts_below_tau_b`` (reference starts where the second expert's p̂ < τ) and
        ``starts_never_recovered_b`` (where it is 0).
    """
    if isinstance(reselection, Reselection):
        comparison, tau = reselection.comparison, reselection.tau if tau is None else tau
    else:
        comparison = reselection
        if tau is None:
            raise ValueError("pass tau with a comparison table (a Reselection carries its own)")
    tau = check_tau(tau)
    require_columns(comparison, ["variant", "source_episode_id", "same_start", "selected_b", "p_hat_b"],
                    "starts comparison")
    if comparison.empty:
        raise ValueError("starts comparison has no rows")
    variants = list(variants) if variants is not None else sorted(comparison["variant"].unique())
    rows = []
    for variant in variants:
        sub = comparison[comparison["variant"] == variant]
        if sub.empty:
            raise ValueError(f"starts comparison has no rows of variant {variant!r}")
        per_episode = (~sub["selected_b"].astype(bool)).groupby(sub["source_episode_id"]).any()
        changed, n = int(per_episode.sum()), int(per_episode.size)
        lower, upper = wilson_interval(changed, n, z=z)
        rows.append({"variant": variant, "starts": int(len(sub)),
                     "not_selected": int((~sub["selected_b"].astype(bool)).sum()),
                     "moved": int((~sub["same_start"].astype(bool)).sum()),
                     "share_not_selected": float((~sub["selected_b"].astype(bool)).mean()),
                     "episodes": n, "episodes_changed": changed, "share_episodes_changed": changed / n,
                     "lower": float(lower), "upper": float(upper),
                     "starts_below_tau_b": int((sub["p_hat_b"] < tau).sum()),
                     "starts_never_recovered_b": int((sub["p_hat_b"] == 0).sum())})
    return pd.DataFrame(rows)
