"""Where to start recovery demonstrations along a failed source episode (paper Sec. III-D).

The window runs from the deviation time t_dev to a boundary t_f: the terminal frontier when the curve
has one, otherwise a fallback (the last downward threshold crossing, then the episode end), and every
start row carries the boundary's ``source_tag``. Inside the window a start at step t has recovery depth
d(t) = (t − t_dev) / (t_f − t_dev).

* :func:`targeted_starts` — fixed depths (paper: 0.15, 0.50, 0.85);
* :func:`uniform_starts` — t uniform in the same window;
* :func:`island_aware_starts` — the targeted starts plus one start inside each recovery island that
  overlaps the window (an extension beyond the paper, whose selector ignores islands).

All steps are integer control steps; all outputs are tidy DataFrames with the columns of
:data:`START_COLUMNS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from kintsugi_stats.curves import CurveSummary
from kintsugi_stats.validation import check_int_at_least, check_unit_interval, resolve_rng

SOURCE_TAGS = ("frontier", "fallback_boundary", "episode_end")
START_COLUMNS = ("start_kind", "target_depth", "start_step", "depth", "t_dev", "t_f", "source_tag")
TRACE_COLUMNS = ("step", "progress")


# ------------------------------------------------------------------------------------- deviation time


@dataclass(frozen=True)
class ProgressCorridor:
    """Lower edge of the nominal progress corridor: progress below ``lower`` at ``step`` departs from it.

    Attributes
    ----------
    steps : ndarray of int, shape (k,)
        Control steps, increasing.
    lower : ndarray of float, shape (k,)
        Minimum nominal progress at each step (progress units, typically in [0, 1]); held constant
        before the first and after the last step.
    source : str
        How the corridor was built.
    """

    steps: np.ndarray
    lower: np.ndarray
    source: str = "custom"

    def __post_init__(self):
        steps = np.asarray(self.steps, dtype=float)
        lower = np.asarray(self.lower, dtype=float)
        if steps.ndim != 1 or steps.shape != lower.shape or steps.size == 0:
            raise ValueError("corridor steps and lower must be 1-D arrays of the same non-zero length")
        if np.any(np.diff(steps) <= 0):
            raise ValueError("corridor steps must be strictly increasing")
        if not np.all(np.isfinite(lower)):
            raise ValueError("corridor lower edge must be finite")

    def lower_at(self, step: ArrayLike) -> np.ndarray:
        """Corridor lower edge at the given step(s)."""
        return np.interp(np.asarray(step, dtype=float), np.asarray(self.steps, float), np.asarray(self.lower, float))


def default_corridor(
    grace_steps: int = 40, ramp_end_step: int = 200, final_progress: float = 0.8
) -> ProgressCorridor:
    """A task-agnostic corridor for when no successful episodes are available.

    The lower edge is 0 for the first ``grace_steps`` control steps (0.8 s at 50 Hz), then rises
    linearly to ``final_progress`` at ``ramp_end_step`` and stays there: a nominal episode must make
    steady progress and be nearly done by step 200 of the 250-step budget. Prefer
    :func:`nominal_corridor` built from the expert's or policy's successful episodes.
    """
    if not 0 <= grace_steps < ramp_end_step:
        raise ValueError(f"need 0 <= grace_steps < ramp_end_step, got {grace_steps}, {ramp_end_step}")
    return ProgressCorridor(
        steps=np.array([grace_steps, ramp_end_step]), lower=np.array([0.0, final_progress]), source="default"
    )


def nominal_corridor(
    traces: pd.DataFrame,
    successful_episode_ids: ArrayLike,
    quantile: float = 0.05,
    margin: float = 0.05,
) -> ProgressCorridor:
    """Corridor from successful episodes: per step, the ``quantile`` of their progress minus ``margin``.

    Parameters
    ----------
    traces : DataFrame
        Traces table (``episode_id``, ``step``, ``progress``).
    successful_episode_ids : array_like
        Episodes that define nominal behaviour. After an episode ends (success terminates it), its last
        progress is carried forward, so later steps are not judged by the slowest survivors only.
    quantile : float
        Lower quantile in (0, 1) of nominal progress at each step.
    margin : float
        Slack subtracted from that quantile (progress units).

    Returns
    -------
    ProgressCorridor
    """
    quantile = check_unit_interval(quantile, "quantile")
    ids = pd.unique(np.asarray(successful_episode_ids))
    nominal = traces[traces["episode_id"].isin(ids)]
    if nominal.empty:
        raise ValueError("no traces of the successful episodes: cannot build a nominal corridor")
    wide = nominal.pivot_table(index="step", columns="episode_id", values="progress", aggfunc="first")
    wide = wide.sort_index().ffill()
    lower = np.nanquantile(wide.to_numpy(dtype=float), quantile, axis=1) - margin
    return ProgressCorridor(steps=wide.index.to_numpy(), lower=lower, source=f"nominal_q{quantile:g}")


@dataclass(frozen=True)
class DeviationResult:
    """Deviation time of one episode.

    Attributes
    ----------
    t_dev : int
        Control step of the deviation: the earlier of the two detectors, 0 when neither fires.
    detector : {"corridor", "plateau", "both", "none"}
        Which detector set ``t_dev`` ("both" when they fire at the same step).
    corridor_step, plateau_step : int or None
        Where each detector fired.
    """

    t_dev: int
    detector: str
    corridor_step: int | None
    plateau_step: int | None


def _check_trace(trace: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    missing = [c for c in TRACE_COLUMNS if c not in trace.columns]
    if missing:
        raise ValueError(f"trace is missing column(s) {missing}")
    if trace.empty:
        raise ValueError("trace is empty")
    if "episode_id" in trace.columns and trace["episode_id"].nunique() > 1:
        raise ValueError(
            f"trace holds {trace['episode_id'].nunique()} episodes; pass one episode (or use deviation_times)"
        )
    ordered = trace.sort_values("step")
    steps = ordered["step"].to_numpy()
    progress = ordered["progress"].to_numpy(dtype=float)
    if np.any(np.diff(steps) == 0):
        raise ValueError(f"trace has duplicate steps, e.g. step {steps[np.flatnonzero(np.diff(steps) == 0)[0]]}")
    if not np.all(np.isfinite(progress)):
        bad = ordered.index[~np.isfinite(progress)].tolist()[:10]
        raise ValueError(f"column 'progress' has non-finite values at rows {bad}")
    return steps.astype(np.int64), progress


def deviation_time(
    trace: pd.DataFrame,
    corridor: ProgressCorridor | None = None,
    *,
    corridor_patience: int = 3,
    plateau_window: int = 25,
    plateau_epsilon: float = 0.02,
    done_progress: float = 0.95,
) -> DeviationResult:
    """Deviation time t_dev of one episode from its progress trace.

    Parameters
    ----------
    trace : DataFrame
        One episode's rows of the traces table (needs ``step`` and ``progress``).
    corridor : ProgressCorridor, optional
        Nominal corridor; :func:`default_corridor` when omitted.
    corridor_patience : int
        Consecutive trace rows below the corridor needed to fire; the departure step is the first
        of them.
    plateau_window : int
        Window length in control steps (25 = 0.5 s at 50 Hz).
    plateau_epsilon : float
        The plateau fires at the first trace step s whose window [s, s + w] never gains ε over the
        progress at s (max progress in the window − progress(s) < ε) while progress(s) is below
        ``done_progress``; the plateau step is s, where the stall begins. A drop is not a gain, so a
        stall that ends in a drop fires at its start; a drop followed by fast re-progress does not.
    done_progress : float
        Progress at which the task counts as essentially done (a finished episode does not plateau).

    Returns
    -------
    DeviationResult
    """
    if corridor_patience < 1 or plateau_window < 1:
        raise ValueError("corridor_patience and plateau_window must be >= 1")
    steps, progress = _check_trace(trace)
    corridor = corridor if corridor is not None else default_corridor()

    below = progress < corridor.lower_at(steps)
    corridor_step = None
    if below.any():
        run = np.convolve(below.astype(int), np.ones(corridor_patience, int), mode="valid")
        hits = np.flatnonzero(run == corridor_patience)
        if hits.size:
            corridor_step = int(steps[hits[0]])

    plateau_step = None
    # Windows start at trace rows whose full window [s, s + w] lies inside the trace.
    n_windows = int(np.searchsorted(steps, steps[-1] - plateau_window, side="right"))
    window_ends = np.searchsorted(steps, steps[:n_windows] + plateau_window, side="right")
    for i in range(n_windows):
        gain = progress[i:window_ends[i]].max() - progress[i]
        if gain < plateau_epsilon and progress[i] < done_progress:
            plateau_step = int(steps[i])
            break

    candidates = [s for s in (corridor_step, plateau_step) if s is not None]
    if not candidates:
        return DeviationResult(0, "none", None, None)
    t_dev = min(candidates)
    if corridor_step == plateau_step:
        detector = "both"
    else:
        detector = "corridor" if corridor_step == t_dev else "plateau"
    return DeviationResult(int(t_dev), detector, corridor_step, plateau_step)


def deviation_times(traces: pd.DataFrame, corridor: ProgressCorridor | None = None, **kwargs) -> pd.DataFrame:
    """:func:`deviation_time` for every episode of a traces table.

    Returns
    -------
    DataFrame
        ``episode_id, t_dev, detector, corridor_step, plateau_step``, one row per episode.
    """
    if "episode_id" not in traces.columns:
        raise ValueError("traces is missing column 'episode_id'")
    rows = []
    for episode_id, trace in traces.groupby("episode_id", sort=True):
        result = deviation_time(trace, corridor, **kwargs)
        rows.append({"episode_id": episode_id, **result.__dict__})
    return pd.DataFrame(rows, columns=["episode_id", "t_dev", "detector", "corridor_step", "plateau_step"])


# ---------------------------------------------------------------------------------- window and starts


def recovery_depth(t: ArrayLike, t_dev: float, t_f: float) -> np.ndarray | float:
    """Normalized recovery depth d(t) = (t − t_dev) / (t_f − t_dev) (paper eq. 4).

    Parameters
    ----------
    t : array_like
        Control step(s).
    t_dev, t_f : float
        Deviation time and boundary, t_f > t_dev.

    Returns
    -------
    float or ndarray
        0 at t_dev, 1 at t_f; values outside [0, 1] are steps outside the window.

    Raises
    ------
    ValueError
        ``t_f ≤ t_dev``, a non-finite ``t_dev`` / ``t_f``, or a non-finite step in ``t`` (e.g. NaN for a
        missing start step: its depth is undefined, not NaN).
    """
    if not (np.isfinite(t_dev) and np.isfinite(t_f)) or not t_f > t_dev:
        raise ValueError(f"recovery depth needs t_f > t_dev, both finite; got t_dev={t_dev!r}, t_f={t_f!r}")
    steps = np.asarray(t, dtype=float)
    bad = ~np.isfinite(steps)
    if bad.any():
        where = np.flatnonzero(bad.ravel())[:5].tolist()
        raise ValueError(f"recovery depth needs finite steps t; got {steps.ravel()[where].tolist()} at positions {where}")
    depth = (steps - t_dev) / (t_f - t_dev)
    return float(depth) if np.ndim(t) == 0 else depth


@dataclass(frozen=True)
class SelectionWindow:
    """The window [t_dev, t_f] where starts are placed, and where t_f came from (``source_tag``)."""

    t_dev: int
    t_f: int
    source_tag: str


def selection_window(summary: CurveSummary, t_dev: int, episode_length: int) -> SelectionWindow:
    """Choose the boundary t_f for one episode, with the fallback order of the paper.

    1. ``"frontier"``: the localized terminal frontier t_{j*}, if it lies after t_dev;
    2. ``"fallback_boundary"``: otherwise the last downward crossing of p̂ through τ
       (:attr:`CurveSummary.last_drop_step`), if after t_dev;
    3. ``"episode_end"``: otherwise the episode's last step ``episode_length``.

    Raises
    ------
    ValueError
        If t_dev is not before the episode end.
    """
    if summary.frontier_status == "localized" and summary.frontier_step > t_dev:
        return SelectionWindow(int(t_dev), int(summary.frontier_step), "frontier")
    if summary.last_drop_step is not None and summary.last_drop_step > t_dev:
        return SelectionWindow(int(t_dev), int(summary.last_drop_step), "fallback_boundary")
    if episode_length > t_dev:
        return SelectionWindow(int(t_dev), int(episode_length), "episode_end")
    raise ValueError(f"t_dev={t_dev} is not before the episode end {episode_length}: no selection window")


def _check_window(t_dev: float, t_f: float, source_tag: str) -> None:
    if not t_f > t_dev >= 0:
        raise ValueError(f"need 0 <= t_dev < t_f, got t_dev={t_dev!r}, t_f={t_f!r}")
    if source_tag not in SOURCE_TAGS:
        raise ValueError(f"source_tag must be one of {SOURCE_TAGS}, got {source_tag!r}")


def _snap(steps: np.ndarray, t_dev: float, t_f: float, checkpoint_steps: ArrayLike | None) -> np.ndarray:
    """Round to whole steps, or to the nearest checkpoint inside [t_dev, t_f] (ties to the earlier)."""
    if checkpoint_steps is None:
        return np.floor(steps + 0.5).astype(np.int64)
    checkpoints = np.unique(np.asarray(checkpoint_steps))
    if checkpoints.size == 0:
        raise ValueError("checkpoint_steps is empty")
    inside = checkpoints[(checkpoints >= t_dev) & (checkpoints <= t_f)]
    candidates = inside if inside.size else checkpoints
    distance = np.abs(steps[:, None] - candidates[None, :])
    return candidates[np.argmin(distance, axis=1)].astype(np.int64)


def _starts_frame(kind, target_depth, start_step, t_dev, t_f, source_tag) -> pd.DataFrame:
    start_step = np.asarray(start_step, dtype=np.int64)
    return pd.DataFrame({
        "start_kind": kind,
        "target_depth": np.asarray(target_depth, dtype=float),
        "start_step": start_step,
        "depth": recovery_depth(start_step, t_dev, t_f) if start_step.size else np.array([], float),
        "t_dev": int(t_dev),
        "t_f": int(t_f),
        "source_tag": source_tag,
    }, columns=list(START_COLUMNS))


def targeted_starts(
    t_dev: int,
    t_f: int,
    depths: ArrayLike = (0.15, 0.5, 0.85),
    checkpoint_steps: ArrayLike | None = None,
    source_tag: str = "frontier",
) -> pd.DataFrame:
    """Starts at fixed recovery depths, t = t_dev + d (t_f − t_dev).

    Parameters
    ----------
    t_dev, t_f : int
        Window [t_dev, t_f] in control steps (see :func:`selection_window`).
    depths : array_like of float
        Target depths in [0, 1].
    checkpoint_steps : array_like of int, optional
        Saved checkpoint steps: each start snaps to the nearest one inside the window (or overall if
        none is inside), so it can be restored. Coarse checkpoints may map two depths to one step.
    source_tag : str
        Where t_f came from, copied to every row.

    Returns
    -------
    DataFrame
        Columns :data:`START_COLUMNS`; ``start_kind`` = "targeted", ``depth`` is the achieved depth
        of ``start_step``.
    """
    _check_window(t_dev, t_f, source_tag)
    depths = np.atleast_1d(np.asarray(depths, dtype=float))
    if np.any((depths < 0) | (depths > 1)):
        raise ValueError(f"depths must lie in [0, 1], got {depths.tolist()}")
    steps = _snap(t_dev + depths * (t_f - t_dev), t_dev, t_f, checkpoint_steps)
    return _starts_frame("targeted", depths, steps, t_dev, t_f, source_tag)


def uniform_starts(
    t_dev: int,
    t_f: int,
    n: int,
    rng: np.random.Generator | int,
    checkpoint_steps: ArrayLike | None = None,
    source_tag: str = "frontier",
) -> pd.DataFrame:
    """``n`` starts with t drawn uniformly from [t_dev, t_f].

    Parameters
    ----------
    rng : numpy.random.Generator or int
        Generator, or a seed for :func:`numpy.random.default_rng`.

    Other parameters are as in :func:`targeted_starts`; ``target_depth`` holds the drawn depth and
    ``start_kind`` = "uniform".
    """
    _check_window(t_dev, t_f, source_tag)
    check_int_at_least(n, "n", 0)
    rng, _ = resolve_rng(rng)
    drawn = rng.uniform(0.0, 1.0, size=int(n))
    steps = _snap(t_dev + drawn * (t_f - t_dev), t_dev, t_f, checkpoint_steps)
    return _starts_frame("uniform", drawn, steps, t_dev, t_f, source_tag)


def island_aware_starts(
    t_dev: int,
    t_f: int,
    islands: list[tuple[int, int]],
    depths: ArrayLike = (0.15, 0.5, 0.85),
    checkpoint_steps: ArrayLike | None = None,
    source_tag: str = "frontier",
) -> pd.DataFrame:
    """Targeted starts plus one start inside each recovery island that overlaps the window.

    Rule: for each island (first_step, last_step) (from :attr:`CurveSummary.islands`), clip it to
    [t_dev, t_f]; if the clipped island is non-empty, add a start at its midpoint — with
    ``checkpoint_steps``, the checkpoint inside the clipped island nearest that midpoint (island ends
    are checkpoint steps, so one exists). Islands wholly before t_dev or after t_f are skipped; an island
    start that coincides with a targeted start is dropped. Islands are where the expert recovers again
    after an earlier drop, so starting there adds demonstrations of the states the fixed depths can miss.

    Returns
    -------
    DataFrame
        Columns :data:`START_COLUMNS`: the targeted rows, then ``start_kind`` = "island" rows (with
        ``target_depth`` NaN), in window order.
    """
    targeted = targeted_starts(t_dev, t_f, depths, checkpoint_steps, source_tag)
    island_steps = []
    for first, last in islands:
        if last < first:
            raise ValueError(f"island ({first}, {last}) ends before it starts")
        lo, hi = max(first, t_dev), min(last, t_f)
        if lo > hi:
            continue
        midpoint = 0.5 * (lo + hi)
        if checkpoint_steps is None:
            island_steps.append(int(np.floor(midpoint + 0.5)))
            continue
        checkpoints = np.unique(np.asarray(checkpoint_steps))
        inside = checkpoints[(checkpoints >= lo) & (checkpoints <= hi)]
        if inside.size:
            island_steps.append(int(inside[np.argmin(np.abs(inside - midpoint))]))
    island_steps = [s for s in dict.fromkeys(island_steps) if s not in set(targeted["start_step"])]
    island_rows = _starts_frame("island", np.full(len(island_steps), np.nan), island_steps, t_dev, t_f, source_tag)
    if island_rows.empty:
        return targeted
    return pd.concat([targeted, island_rows], ignore_index=True)
