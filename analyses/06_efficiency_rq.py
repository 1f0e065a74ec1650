# %% [markdown]
# # Data efficiency R_q: uniform-window vs targeted recovery data
#
# How much less recovery data does targeted selection need to reach a given success level?
# R_q = B_uniform(q) / B_targeted(q) on the linearly interpolated success-vs-budget curves
# (`kintsugi_stats.efficiency_ratio`; > 1 means targeted needs less). The primary 95 % interval treats the
# training seed as the unit: with seeds labelled across budgets (seed s trained at every budget) the mean
# curves are drawn from a multivariate t on n_seeds − 1 degrees of freedom, with the crossed seed × start
# covariance of the curve points, and R_q is recomputed on every draw (percentile interval). The shared-start
# bootstrap (starts shared by every budget and both curves, seeds resampled within each budget) is shown as
# a secondary interval: with 3 seeds it under-covers once seeds vary (91 % / 86 % at a logit seed SD of
# 0.25 / 0.5, `data/coverage.parquet`). A curve that already reaches q at its smallest budget is
# *left-censored*: its B(q) is unknown and shown as such, never as that budget.
#
# Built only when `budget_curves.parquet` (eval outcomes with a `budget` column) is in the data folder.
# V2 is the uniform-window variant, V3 the targeted one; q is the paper's level for each matching.

# %%
REQUIRES = ["budget_curves.parquet"]

import os
import warnings
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats import BudgetCensoredWarning, BudgetNotReachedWarning, efficiency_ratio
from kintsugi_stats.efficiency import SeedIntervalFallbackWarning
from kintsugi_stats.paper import EFFICIENCY_RQ
from kintsugi_stats.tables import validate_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
SEED = 20260106
UNIFORM, TARGETED = "V2", "V3"
# Paper Table V (interpolated normalized budgets), from kintsugi_stats.paper: q, B_uniform, B_targeted, R_q.
AXIS = {"difficulty": "demonstrations", "frames": "frames"}  # matching -> the paper's budget axis
_paper = EFFICIENCY_RQ.set_index("axis")
PAPER = {
    matching: {"axis": axis, "q": _paper.loc[axis, "q_pct"] / 100, "uniform": _paper.loc[axis, "uniform"],
               "targeted": _paper.loc[axis, "targeted"], "R_q": _paper.loc[axis, "r_q"]}
    for matching, axis in AXIS.items()
}

evals = pd.read_parquet(DATA_DIR / "budget_curves.parquet")
if "budget" not in evals.columns:
    raise ValueError("budget_curves.parquet: column 'budget' is missing (the data budget of each evaluation)")
for budget, rows in evals.groupby("budget"):  # each budget's rows form one eval-outcomes table
    validate_table(rows, "eval_outcomes")
matchings = [m for m in sorted(evals["matching"].unique()) if m in PAPER]
skipped = sorted(set(evals["matching"].unique()) - set(PAPER))
if skipped:
    print(f"Note: no paper level q for matching(s) {skipped}; not analysed here.")
streams = dict(zip(matchings, np.random.SeedSequence(SEED).spawn(len(matchings))))

results, curves, notes = {}, {}, []
for matching in matchings:
    rows = evals[evals["matching"] == matching]
    per_budget = {v: [g for _, g in rows[rows["variant"] == v].groupby("budget", sort=True)] for v in (UNIFORM, TARGETED)}
    budgets = {v: np.array(sorted(rows.loc[rows["variant"] == v, "budget"].unique()), dtype=float) for v in (UNIFORM, TARGETED)}
    with warnings.catch_warnings(record=True) as caught:  # shown below as notes, not as stderr
        warnings.simplefilter("always", BudgetNotReachedWarning)
        warnings.simplefilter("always", BudgetCensoredWarning)
        warnings.simplefilter("always", SeedIntervalFallbackWarning)
        results[matching] = efficiency_ratio(
            budgets[UNIFORM], None, budgets[TARGETED], None, PAPER[matching]["q"],
            outcomes_uniform=per_budget[UNIFORM], outcomes_targeted=per_budget[TARGETED],
            cluster="start_id", n_resamples=10_000, rng=streams[matching],
            seed_col="training_seed" if "training_seed" in rows.columns else None,
        )
    notes += [f"{matching}: {w.message}" for w in caught
              if issubclass(w.category, (BudgetNotReachedWarning, BudgetCensoredWarning, SeedIntervalFallbackWarning))]
    curves[matching] = rows.groupby(["variant", "budget"])["success"].mean().rename("success").reset_index()
print(f"root seed {SEED} (bootstrap resamples, then the seed-aware interval's draws)")
for note in notes:
    print("Note:", note)

# %% [markdown]
# ## R_q: ours beside paper (Isaac Lab)
#
# Budgets are in the table's `budget` units (normalized in the paper). Primary: the seed-aware 95 % interval
# (`method`, unit and degrees of freedom in the columns; a bound of 0 or inf means draws of a curve did not
# cross q inside the budgets, i.e. unbounded). Measured coverage with 3 seeds per budget, 90 shared starts:
# see page 08 (`efficiency_ratio: seed-aware CI of R_q`). Secondary: the shared-start bootstrap, conditional
# on both curves crossing q inside the budgets; with 2–3 seeds it under-states seed variance.

# %%
rows = []
for matching, r in results.items():
    p = PAPER[matching]
    rows.append({"matching": matching, "source": "ours", "q (%)": 100 * r.q,
                 "B_uniform": round(r.budget_uniform, 3), "B_targeted": round(r.budget_targeted, 3),
                 "R_q": round(r.ratio, 3), "95 % CI (primary)": f"{r.lower:.2f}–{r.upper:.2f}",
                 "primary method": r.method, "unit": r.unit, "df": r.df,
                 "bootstrap 95 % CI (secondary)": f"{r.bootstrap_lower:.2f}–{r.bootstrap_upper:.2f}",
                 "B(q) status uniform / targeted": f"{r.status_uniform} / {r.status_targeted}",
                 "unreached resamples (%)": round(100 * r.unreached_fraction, 1),
                 "left-censored resamples (%)": round(100 * r.censored_fraction, 1),
                 "bootstrap resampled": r.bootstrap_unit})
    rows.append({"matching": matching, "source": "paper (Isaac Lab)", "q (%)": 100 * p["q"],
                 "B_uniform": p["uniform"], "B_targeted": p["targeted"], "R_q": p["R_q"], "95 % CI (primary)": "",
                 "primary method": "", "unit": "", "df": np.nan, "bootstrap 95 % CI (secondary)": "",
                 "B(q) status uniform / targeted": "", "unreached resamples (%)": "",
                 "left-censored resamples (%)": "", "bootstrap resampled": ""})
pd.DataFrame(rows).set_index(["matching", "source"])

# %% [markdown]
# ## Success against budget

# %%
fig, axes = plt.subplots(1, len(matchings), figsize=(6 * len(matchings), 4), squeeze=False)
for ax, matching in zip(axes[0], matchings):
    c, r, q = curves[matching], results[matching], PAPER[matching]["q"]
    for variant, label, color in ((UNIFORM, "V2 uniform window", "tab:gray"), (TARGETED, "V3 targeted", "tab:blue")):
        v = c[c["variant"] == variant]
        ax.plot(v["budget"], 100 * v["success"], "o-", color=color, label=label)
    ax.axhline(100 * q, color="tab:orange", lw=1, ls="--", label=f"q = {100 * q:.0f} %")
    for b, color in ((r.budget_uniform, "tab:gray"), (r.budget_targeted, "tab:blue")):
        if np.isfinite(b):
            ax.axvline(b, color=color, lw=1, ls=":")
    ax.set_title(f"{matching} matching: R_q = {r.ratio:.2f}", fontsize=10)
    ax.set_xlabel(f"recovery-data budget ({PAPER[matching]['axis']}, table units)")
    ax.set_ylabel("recovery success (% of attempts)")
    ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
plt.show()
