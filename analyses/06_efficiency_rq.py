# %% [markdown]
# # Data efficiency R_q: uniform-window vs targeted recovery data
#
# How much less recovery data does targeted selection (V3) need than a uniform window (V2) to reach a
# given Protocol A success level? The downstream campaign trains V2 and V3 at three normalized
# demonstration budgets (0.5, 1.0, 1.5; difficulty matching, seeds 42 / 1234 / 2026) and evaluates each
# run on the frozen recovery states; S_v(B) is the mean over training seeds of the per-seed success rate.
# R_q = B_uniform(q) / B_targeted(q) on the linearly interpolated curves (`kintsugi_stats.efficiency_ratio`;
# a ratio above 1 means targeted needs less), on three budget axes: demonstrations (the normalized budget, the
# paper's axis), recovery frames, and the total cost in simulator steps (the recoverability measurement
# plus every acquisition attempt, failed continuations included). The primary 95 % interval treats the
# training seed as the unit: the mean curves are drawn with the crossed seed × start covariance of the curve
# points, where only the excess seed covariance carries a t on n_seeds − 1 degrees of freedom (the start and
# binomial parts are estimated on many more and keep the normal quantile), and R_q is recomputed on every
# draw (percentile interval). The shared-start bootstrap is shown as a secondary interval: with 3 seeds it
# under-covers once seeds vary (`data/coverage.parquet`, page 08). A curve that already reaches q at its
# smallest budget is *left-censored*, one that never reaches it *not reached*: R_q is then reported as
# censored, never as a number.
#
# Levels q: the paper's (34 % on the demonstrations axis, 37 % on the frames axis), and one our curves
# reach, fixed by a rule that does not look at R_q: the midpoint of the overlap of the two curves'
# ranges of success.

# %%
REQUIRES = ["downstream/training_manifest.parquet"]

import os
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import BudgetCensoredWarning, BudgetNotReachedWarning, Resampling, efficiency_ratio
from kintsugi_stats import downstream as ds
from kintsugi_stats.display import figure, fixed, integer, legend_below, note, show, table
from kintsugi_stats.efficiency import SeedIntervalFallbackWarning
from kintsugi_stats.paper import EFFICIENCY_RQ

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
DOWNSTREAM = DATA_DIR / "downstream"
SEED = 20260106
N_RESAMPLES = 10_000
UNIFORM, TARGETED = "V2", "V3"
AXES = {"demonstrations": "normalized demonstrations (budget)",
        "frames": "recovery frames (÷ mean frames of V2 and V3 at budget 1.0)",
        "cost_sim_steps": "total cost (simulator steps: measurement + acquisition)"}
_paper = EFFICIENCY_RQ.set_index("axis")  # Table V: q, B_uniform, B_targeted, R_q on normalized budgets
notes = []

with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    evals = ds.load_downstream_evals(DATA_DIR)
notes += [str(w.message) for w in caught]
manifest = pd.read_parquet(DOWNSTREAM / "training_manifest.parquet")
acquisitions = {path.name.removesuffix("_acquisition.parquet"): pd.read_parquet(path)
                for path in sorted((DOWNSTREAM / "recovery").glob("*_acquisition.parquet"))}
branch_path = DATA_DIR / "branch_outcomes_corpus.parquet"
branch = pd.read_parquet(branch_path, columns=["state_id", "policy_steps"]) if branch_path.exists() else None
cost = ds.acquisition_cost(acquisitions, branch) if acquisitions else None
measurement = ds.measurement_steps(branch)
curves = ds.budget_curves(evals, manifest, cost, measurement["sim_steps"] if branch is not None else None,
                          variants=(UNIFORM, TARGETED))
notes += list(curves.notes)
q_ours = ds.overlap_level(curves, (UNIFORM, TARGETED))
display(note(f"{len(curves.runs)} evaluated V2/V3 difficulty runs; frames reference "
             f"{curves.reference_frames:,.0f} frames; measurement {measurement['sim_steps']:,.0f} simulator steps. "
             "Our level q, the midpoint of the overlap of the curves' success ranges: "
             + (f"{100 * q_ours:.1f} %." if np.isfinite(q_ours) else "undefined (no overlap yet).")))
for message in notes:
    display(note(f"Note: {message}"))

# %% [markdown]
# ## Success against budget, per run
#
# One row per curve point: training seeds present, the seed-level mean and SD, and the point's value on
# each budget axis (the runs of a point share their demonstrations, so every seed has the same axes).

# %%
points = curves.points.copy()
points_view = points.assign(**{"mean (%)": 100 * points["mean_rate"], "SD (pp)": 100 * points["sd_between_seeds"],
                               "frames (normalized)": points["frames"],
                               "cost (sim steps)": points["cost_sim_steps"].round(0)})
table(points_view[["variant", "budget", "n_seeds", "seeds", "mean (%)", "SD (pp)", "demonstrations",
                   "frames (normalized)", "cost (sim steps)"]].rename(columns={"n_seeds": "seeds run"}),
      key_columns=2, decimals={"budget": 1, "mean (%)": 2, "SD (pp)": 2, "demonstrations": 1, "frames (normalized)": 3},
      formats={"cost (sim steps)": integer},
      missing={"cost (sim steps)": "no acquisition cost recorded for this point"})

# %% [markdown]
# ## R_q: ours beside paper (Isaac Lab)
#
# Budgets in the axis' units (normalized demonstrations; frames ÷ the shared budget-1.0 reference, so R_q
# is the ratio of raw frames; simulator steps). Primary: the seed-aware 95 % interval (a bound of 0 or ∞
# means draws of a curve did not cross q inside the budgets: unbounded). Secondary: the shared-start
# bootstrap, conditional on both curves crossing q inside the budgets. On the cost axis the measurement
# is charged in full to both curves (both select from it), so where it dominates the acquisition steps
# R_q on that axis is close to 1 whatever the demonstrations axis shows. A ratio is reported as a finding
# only when its point is finite and its primary interval is bounded on both sides; otherwise the table says
# *not estimable* and why.

# %%
targets = [("demonstrations", _paper.loc["demonstrations", "q_pct"] / 100, "paper (demonstrations)"),
           ("frames", _paper.loc["frames", "q_pct"] / 100, "paper (frames)")]
if np.isfinite(q_ours):
    targets += [(axis, q_ours, "ours: overlap midpoint") for axis in AXES]
streams = np.random.SeedSequence(SEED).spawn(len(targets))


WARNING_TEXT = {  # the warnings efficiency_ratio raised, as the footnotes of the table
    "BudgetNotReachedWarning": "not reached: a curve never reaches q within the measured budgets",
    "BudgetCensoredWarning": "left-censored: a curve is already at q at its smallest budget",
    "SeedIntervalFallbackWarning": "fallback: seeds not labelled across budgets, shared-start bootstrap used",
}


rows, results, methods = [], {}, set()
for (axis, q, source), stream in zip(targets, streams):
    row = {"axis": axis, "q": f"{100 * q:.1f} % ({source})"}
    try:
        b_u, t_u = curves.curve(UNIFORM, axis)
        b_t, t_t = curves.curve(TARGETED, axis)
    except ValueError as error:
        rows.append({**row, "R_q": f"not computed: {error}"})
        continue
    if len(b_u) < 2 or len(b_t) < 2:
        rows.append({**row, "R_q": f"not computed: V2 has {len(b_u)}, V3 {len(b_t)} budget point(s); need 2 each"})
        continue
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = efficiency_ratio(b_u, None, b_t, None, q, outcomes_uniform=t_u, outcomes_targeted=t_t,
                             resampling=Resampling(n_resamples=N_RESAMPLES, rng=stream), seed_col="training_seed")
    notes_here = sorted({w.category.__name__ for w in caught
                         if issubclass(w.category, (BudgetNotReachedWarning, BudgetCensoredWarning,
                                                    SeedIntervalFallbackWarning))})
    results[(axis, source)] = r
    censored = not np.isfinite(r.ratio)
    def shown(value):
        return integer(round(value)) if axis == "cost_sim_steps" else fixed(value, 3)  # noqa: B023 - called below

    row.update({
        "B_uniform": shown(r.budget_uniform) if np.isfinite(r.budget_uniform) else r.status_uniform.replace("_", "-"),
        "B_targeted": shown(r.budget_targeted) if np.isfinite(r.budget_targeted) else r.status_targeted.replace("_", "-"),
        "R_q": (f"censored ({r.status_uniform} / {r.status_targeted})".replace("_", "-") if censored
                else f"{r.ratio:.3f}"),
        "95 % CI (primary)": f"[{fixed(r.lower, 2)}, {fixed(r.upper, 2)}]", "df": r.df,
        "censored draws (%)": 100 * r.censored_draws if np.isfinite(r.censored_draws) else None,
        "bootstrap 95 % CI (secondary)": f"[{fixed(r.bootstrap_lower, 2)}, {fixed(r.bootstrap_upper, 2)}]",
        "warnings": ", ".join(WARNING_TEXT[n].split(":")[0] for n in notes_here) or "none",
        "verdict": r.verdict})
    methods.add(r.method)
    rows.append(row)
for axis in ("demonstrations", "frames"):
    p = _paper.loc[axis]
    rows.append({"axis": axis, "q": f"{p['q_pct']:.1f} % (paper (Isaac Lab))", "B_uniform": f"{p['uniform']:.3f}",
                 "B_targeted": f"{p['targeted']:.3f}", "R_q": f"{p['r_q']:.2f}"})
rq_view = pd.DataFrame(rows).astype(object)
estimated = [key for key, r in results.items() if r.estimable]
display(note(
    ("Verdict: R_q is estimated at " + "; ".join(f"{axis} ({source})" for axis, source in estimated)
     if estimated else
     "Verdict: R_q is not estimable on this budget grid, at any q above: each point is censored or its primary "
     "95 % interval is unbounded (EfficiencyRatio.verdict). The point values are shown for the record, not as "
     "findings; the registered campaign (page 11) runs budget 1.0 only and does not extend the grid.")
    + " A ratio counts as estimated only with a finite point and a primary interval bounded on both sides."))
display(note(f"Root seed {SEED} (bootstrap resamples, then the seed-aware interval's draws), {N_RESAMPLES} resamples."))
table(rq_view, key_columns=2, decimals={"df": 0, "censored draws (%)": 1},
      missing="not reported by the paper (its R_q comes without an interval), or R_q not computed",
      notes=[f"Primary interval: {m}." for m in sorted(methods)] + [
          "An interval bound of 0 or ∞: draws of a curve did not cross q inside the budgets (unbounded)."]
      + [f"Warnings, {text}." for text in WARNING_TEXT.values()])

# %% [markdown]
# ## S_v(B) on the three axes
#
# Lines: seed-level mean per budget; dots: each training seed's own rate; dashed: the levels q.

# %%
fig, axes = figure(1, len(AXES), height_in=4.2, squeeze=False)
for ax, (axis, label) in zip(axes[0], AXES.items()):
    for variant, name, color in ((UNIFORM, "V2 uniform window", "tab:gray"), (TARGETED, "V3 targeted", "tab:blue")):
        pts = curves.points[curves.points["variant"] == variant].sort_values(axis)
        runs = curves.runs[curves.runs["variant"] == variant]
        if pts[axis].isna().all():
            continue
        ax.plot(pts[axis], 100 * pts["mean_rate"], "o-", color=color, label=name)
        ax.scatter(runs[axis], 100 * runs["rate"], s=10, color=color, alpha=0.5)
    levels = {}
    if axis in _paper.index:
        levels[f"paper q {_paper.loc[axis, 'q_pct']:.0f} %"] = _paper.loc[axis, "q_pct"] / 100
    if np.isfinite(q_ours):
        levels[f"our q {100 * q_ours:.1f} %"] = q_ours
    for (text, level), style in zip(levels.items(), ("--", ":")):
        ax.axhline(100 * level, color="tab:orange", lw=1, ls=style, label=text)
    ax.set_xlabel("\n".join(textwrap.wrap(label, 34)))
    ax.set_ylabel("Protocol A success (%)")
    if not ax.get_legend_handles_labels()[0]:
        ax.text(0.5, 0.5, "no budget runs evaluated yet", ha="center", va="center", transform=ax.transAxes)
legend_below(fig, ncol=4)
show(fig)
