"""S_v(B): Protocol A success of the data-efficiency variants against three budget axes.

Tables read
-----------
``downstream/training_manifest.parquet``
    One row per demo per run (``kintsugi_stats.training_manifest``): ``run_demos``, ``run_frames``.

The eval rows come from :func:`kintsugi_stats.downstream.load_downstream_evals` (all budgets), the cost per
demonstration from :func:`kintsugi_stats.downstream.acquisition_cost` and the measurement from
:func:`kintsugi_stats.downstream.measurement_steps`; the curves feed :func:`kintsugi_stats.efficiency_ratio`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from kintsugi_stats.validation import require_columns

__all__ = ["BudgetCurves", "budget_curves", "overlap_level"]


@dataclass(frozen=True)
class BudgetCurves:
    """Protocol A success against three budget axes for the data-efficiency variants.

    Attributes
    ----------
    outcomes : pandas.DataFrame
        The protocol A eval rows of the curves' runs, with the run's axis values ``demonstrations``,
        ``frames`` and ``cost_sim_steps`` (see :func:`budget_curves`).
    runs : pandas.DataFrame
        One row per trained run evaluated: ``variant, budget, training_seed, run_demos, run_frames,
        successes, attempts, rate, demonstrations, frames, cost_sim_steps``.
    points : pandas.DataFrame
        One row per variant × budget: ``n_seeds, seeds, mean_rate`` (mean of the per-seed rates, as
        :func:`kintsugi_stats.efficiency_ratio` computes the curve), ``sd_between_seeds`` and the axis values
        (means over the point's runs).
    reference_frames : float
        Frames that count as 1.0 on the frames axis.
    measurement_sim_steps : float
        Measurement cost charged to every run (NaN when not given: the cost axis is then NaN).
    notes : tuple of str
        What is left out and why.
    """

    outcomes: pd.DataFrame
    runs: pd.DataFrame
    points: pd.DataFrame
    reference_frames: float
    measurement_sim_steps: float
    notes: tuple = field(default_factory=tuple)

    AXES = ("demonstrations", "frames", "cost_sim_steps")

    def curve(self, variant: str, axis: str) -> tuple[np.ndarray, list[pd.DataFrame]]:
        """Budgets on ``axis`` and one eval table per budget, for :func:`kintsugi_stats.efficiency_ratio`.

        Raises
        ------
        ValueError
            Unknown axis or variant, or an axis value missing (e.g. no cost without the measurement).
        """
        if axis not in self.AXES:
            raise ValueError(f"axis must be one of {list(self.AXES)}, got {axis!r}")
        points = self.points[self.points["variant"] == variant]
        if points.empty:
            raise ValueError(f"variant {variant!r} has no budget points; present: "
                             f"{sorted(self.points['variant'].unique())}")
        if points[axis].isna().any():
            raise ValueError(f"variant {variant!r}: axis {axis!r} is undefined at budget(s) "
                             f"{points.loc[points[axis].isna(), 'budget'].tolist()}")
        points = points.sort_values(axis)
        rows = self.outcomes[self.outcomes["variant"] == variant]
        tables = [rows[np.isclose(rows["budget"], b)].reset_index(drop=True) for b in points["budget"]]
        return points[axis].to_numpy(float), tables


def budget_curves(
    evals: pd.DataFrame,
    training_manifest: pd.DataFrame,
    acquisition: pd.DataFrame | None = None,
    measurement_sim_steps: float | None = None,
    variants: Sequence[str] = ("V2", "V3"),
    matching: str = "difficulty",
    reference_budget: float = 1.0,
    frames_reference: str = "shared",
) -> BudgetCurves:
    """S_v(B): the protocol A rows of the budget runs, with three budget axes per run.

    Axes of a run (variant v, budget b, training seed s):

    * ``demonstrations`` — the normalized demonstration budget ``b`` itself (the paper's axis);
    * ``frames`` — the run's recovery frames (``run_frames`` of the training manifest) divided by a
      reference: with ``frames_reference="shared"`` (default) the average over the curves' variants of
      their mean ``run_frames`` at ``reference_budget`` (one denominator for both curves, so R_q on this
      axis is the ratio of raw frames); with ``"own"`` each variant's own mean at ``reference_budget`` (every
      curve is 1.0 there; R_q then compares relative growth, not frames);
    * ``cost_sim_steps`` — simulator steps: ``measurement_sim_steps`` (the whole branch campaign, charged
      to every run of a measured variant) + the variant's acquisition steps per kept demo (all attempts,
      failed continuations included, :func:`~kintsugi_stats.downstream.acquisition_cost`) × ``run_demos``.

    A point's axis value is the mean over its runs (they normally agree: the selection does not depend on
    the training seed).

    Parameters
    ----------
    evals : pandas.DataFrame
        :func:`~kintsugi_stats.downstream.load_downstream_evals` output (all budgets).
    training_manifest : pandas.DataFrame
        ``matching, budget, variant, training_seed, run_demos, run_frames``.
    acquisition : pandas.DataFrame, optional
        :func:`~kintsugi_stats.downstream.acquisition_cost` output (``variant, sim_steps_per_demo``); without it
        the cost axis is NaN.
    measurement_sim_steps : float, optional
        Measurement charged to every run (:func:`~kintsugi_stats.downstream.measurement_steps`); without it the
        cost axis is NaN.
    variants : sequence of str
        The curves (V2 uniform window, V3 targeted).
    matching : str
        Matching of the budget runs.
    reference_budget : float
        Budget whose frames count as 1.0.
    frames_reference : {"shared", "own"}

    Returns
    -------
    BudgetCurves

    Raises
    ------
    ValueError
        A run with eval rows but no training-manifest rows (named), a run whose manifest rows disagree on
        ``run_demos`` / ``run_frames``, no run at ``reference_budget`` to normalize frames, an unknown
        ``frames_reference``.
    """
    if frames_reference not in ("shared", "own"):
        raise ValueError(f"frames_reference must be 'shared' or 'own', got {frames_reference!r}")
    require_columns(evals, ["protocol", "variant", "matching", "budget", "training_seed", "start_id", "success",
                            "run_id"], "downstream evals")
    require_columns(training_manifest, ["matching", "budget", "variant", "training_seed", "run_demos", "run_frames"],
                    "training manifest")
    rows = evals[(evals["protocol"] == "A") & evals["variant"].isin(list(variants)) & (evals["matching"] == matching)]
    rows = rows.drop_duplicates(["run_id", "start_id", "attempt_index"] if "attempt_index" in rows else None)
    rows = rows.drop(columns=["column"], errors="ignore").reset_index(drop=True)
    rows = rows.astype({"budget": float, "training_seed": "int64"})
    manifest = training_manifest[(training_manifest["matching"] == matching)
                                 & training_manifest["variant"].isin(list(variants))]
    key = ["variant", "budget", "training_seed"]
    per_run = manifest.groupby(key)[["run_demos", "run_frames"]].agg(["min", "max"])
    disagree = per_run[(per_run[("run_demos", "min")] != per_run[("run_demos", "max")])
                       | (per_run[("run_frames", "min")] != per_run[("run_frames", "max")])]
    if len(disagree):
        raise ValueError(f"training manifest: runs {list(disagree.index)[:5]} have rows that disagree on "
                         "'run_demos' / 'run_frames'")
    per_run = pd.DataFrame({"run_demos": per_run[("run_demos", "min")],
                            "run_frames": per_run[("run_frames", "min")]}).reset_index()
    per_run["budget"] = per_run["budget"].astype(float)
    counts = rows.assign(_y=rows["success"].astype(bool)).groupby(key)["_y"].agg(successes="sum", attempts="size")
    counts = counts.reset_index()
    counts["budget"] = counts["budget"].astype(float)
    runs = counts.merge(per_run, on=key, how="left")
    lacking = runs[runs["run_demos"].isna()]
    if len(lacking):
        named = [f"{r.variant} budget {r.budget:g} seed {r.training_seed}" for r in lacking.itertuples()]
        raise ValueError(f"training manifest (matching {matching!r}) has no rows for evaluated run(s) {named}")
    runs["rate"] = runs["successes"] / runs["attempts"]
    at_reference = per_run[np.isclose(per_run["budget"], reference_budget)]
    if at_reference.empty:
        raise ValueError(f"training manifest: no {list(variants)} run at reference_budget {reference_budget:g} "
                         f"(matching {matching!r}) to normalize the frames axis")
    notes = []
    if frames_reference == "shared":
        reference = float(at_reference.groupby("variant")["run_frames"].mean().mean())
        runs["frames"] = runs["run_frames"] / reference
        reference_frames = reference
    else:
        own = at_reference.groupby("variant")["run_frames"].mean()
        missing = sorted(set(runs["variant"]) - set(own.index))
        if missing:
            raise ValueError(f"training manifest: variant(s) {missing} have no run at reference_budget "
                             f"{reference_budget:g} to normalize their frames")
        runs["frames"] = runs["run_frames"] / runs["variant"].map(own)
        reference_frames = float("nan")
    runs["demonstrations"] = runs["budget"]
    if acquisition is not None:
        require_columns(acquisition, ["variant", "sim_steps_per_demo"], "acquisition cost")
        per_demo = acquisition.set_index("variant")["sim_steps_per_demo"]
    else:
        per_demo = pd.Series(dtype=float)
        notes.append("no acquisition tables: the total-cost axis is undefined")
    if measurement_sim_steps is None or not np.isfinite(measurement_sim_steps):
        notes.append("no recoverability measurement (branch campaign): the total-cost axis is undefined")
        measured = float("nan")
    else:
        measured = float(measurement_sim_steps)
    runs["cost_sim_steps"] = measured + runs["variant"].map(per_demo).astype(float) * runs["run_demos"]
    runs = runs.sort_values(key).reset_index(drop=True)
    axes = ["demonstrations", "frames", "cost_sim_steps"]
    points = (runs.groupby(["variant", "budget"])
              .agg(n_seeds=("rate", "size"), mean_rate=("rate", "mean"),
                   sd_between_seeds=("rate", lambda r: r.std(ddof=1) if len(r) > 1 else np.nan),
                   seeds=("training_seed", lambda s: ", ".join(str(v) for v in sorted(s))),
                   **{axis: (axis, "mean") for axis in axes})
              .reset_index())
    outcomes = rows.merge(runs[key + axes], on=key, how="left")
    for variant in variants:
        have = points.loc[points["variant"] == variant, "budget"].tolist()
        if len(have) < 2:
            notes.append(f"{variant}: evaluated at budget(s) {have}; a curve needs at least 2")
    return BudgetCurves(outcomes=outcomes, runs=runs, points=points, reference_frames=reference_frames,
                        measurement_sim_steps=measured, notes=tuple(notes))


def overlap_level(curves: BudgetCurves, variants: Sequence[str] = ("V2", "V3")) -> float:
    """A success level both curves reach: the midpoint of the overlap of their ranges of point rates.

    Chosen from the curves' ranges only (never from where R_q falls). NaN when the ranges do not overlap
    or a curve has fewer than 2 points.
    """
    lows, highs = [], []
    for variant in variants:
        rates = curves.points.loc[curves.points["variant"] == variant, "mean_rate"]
        if len(rates) < 2:
            return float("nan")
        lows.append(rates.min())
        highs.append(rates.max())
    low, high = max(lows), min(highs)
    return float((low + high) / 2.0) if low < high else float("nan")
