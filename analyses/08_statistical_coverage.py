# %% [markdown]
# # Do the intervals and tests hold their level?
#
# Does every interval and test the other pages report keep its nominal error rate when the truth is known?
#
# Every interval and test the other pages use, run many times on data simulated from a stated model whose
# truth is known: the measured coverage (share of intervals containing the truth), false-rejection rate
# (share of tests rejecting a true null) or power, each with its Monte-Carlo standard error
# `sqrt(r (1 − r) / n)`. A method *holds* its level when its error rate is at most nominal + 2 MC SE (or
# its coverage at least nominal − 2 MC SE). The table is `data/coverage.parquet`, written by
# `python benchmarks/bench_coverage.py --out data/coverage.parquet` (seeded;
# `kintsugi_stats.coverage.coverage_table`).
#
# *Primary* rows are what the package reports by default; *secondary* rows are alternatives kept for
# comparison (e.g. the hierarchical bootstrap and the GEE for policy comparisons with 3 training seeds).
#
# The checks: policy comparisons with 3 training seeds per arm (Welch t for independently trained arms,
# paired t when seeds are paired by label) and non-inferiority; the state bootstrap under the adaptive
# ladder for each estimand (the Rao–Blackwellised first stage — the default on a ladder table —, the first
# stage, the state mean, the pooled rate); the unit of resampling on clustered data; the checkpoint interval
# under the 5/15/30 ladder; the R_q intervals of page 06 — the seed-aware interval (primary: the excess seed
# variance on a t with n_seeds − 1 df, the start and binomial parts normal) and the shared-start bootstrap
# (secondary) — whose `censored_share` row is the share of replications in which the point R_q was censored
# (a curve crossing q before its first budget or never), `unbounded_share` the share of seed-aware intervals
# reaching 0 or ∞, and `coverage_bounded` the coverage among the bounded ones; and the precision floors of a
# seed-level comparison (the empirical SE floored at the binomial and seed × state variation, and the
# variant × state term for claims about states in general).

# %%
REQUIRES = ["coverage.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats.display import figure, legend_below, note, show, table
from kintsugi_stats.display.coverage import panel_labels
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
coverage = read_table(DATA_DIR / "coverage.parquet", "coverage")
NO_NOMINAL = "no nominal level: power, a share or an average (not an error rate)"
display(note(f"{len(coverage)} measured rates from {coverage['check'].nunique()} checks; replicates per rate "
             f"{coverage['n_replicates'].min()}–{coverage['n_replicates'].max()}; seeds "
             + ", ".join(str(s) for s in sorted(coverage["seed"].unique().tolist())) + "."))

# %% [markdown]
# ## The generative models

# %%
table(coverage.drop_duplicates("check")[["check", "model"]])

# %% [markdown]
# ## Measured rates
#
# Rates in percent; `± 2 MC SE` is twice the Monte-Carlo standard error. Power and `censored_share` have
# no nominal level; a `mean_estimate` row gives the average estimate against the true value (in percent),
# i.e. the bias of that estimand, and a `mean_width` row the average interval width (in percentage points).
# Every row of the table is shown; the check's function is the name before its colon.

# %%
check_order = {check: k for k, check in enumerate(coverage["check"].unique())}  # rows of one check together
by_check = coverage.sort_values("check", key=lambda c: c.map(check_order), kind="stable")
table(by_check.assign(**{
    "method (role)": by_check["method"] + " (" + by_check["role"] + ")",
    "nominal (%)": 100 * by_check["nominal"], "rate (%)": 100 * by_check["rate"],
    "± 2 MC SE (pp)": 200 * by_check["mc_se"],
})[["check", "method (role)", "setting", "metric", "nominal (%)", "rate (%)", "± 2 MC SE (pp)",
    "n_replicates", "verdict"]].rename(columns={"n_replicates": "n"}),
      key_columns=2, decimals=1, missing={"nominal (%)": NO_NOMINAL, "verdict": NO_NOMINAL},
      notes=["n: replications of the rate (simulated data sets)."])

# %% [markdown]
# ## Error rates against the nominal level
#
# One panel per check; a panel's title carries what its rows share (the method or parts of the setting).

# %%
is_error = coverage["metric"].isin(["false_rejection_rate", "false_claim_rate", "coverage_at_stop"])
# a comparison's coverage of 0 is 1 − its false-rejection rate: plotted once, as the false-rejection rate
is_error |= (coverage["metric"] == "coverage") & (coverage["function"] != "paired_difference")
errors = coverage[is_error].reset_index(drop=True)
as_miss = errors["metric"].str.startswith("coverage")
errors["miss"] = 100 * np.where(as_miss, 1 - errors["rate"], errors["rate"])
errors["nominal_miss"] = 100 * np.where(as_miss, 1 - errors["nominal"], errors["nominal"])
errors["spread"] = 200 * errors["mc_se"]
panels = [(check, rows) for check, rows in errors.groupby("check", sort=False)]
layout = [panel_labels(rows) for _, rows in panels]
# each panel's height in inches: 0.18 a label line and 0.12 between rows, plus its title and x tick labels
heights = [sum(0.18 * (label.count("\n") + 1) + 0.12 for label in labels) + 0.45 + 0.18 * (title.count("\n") + 1)
           for title, labels in layout]
fig, axes = figure(len(panels), 1, width_px=1050, height_in=sum(heights) + 0.7, sharex=True,
                   gridspec_kw={"height_ratios": heights})
for ax, (_check, rows), (title, labels) in zip(axes, panels, layout):
    y = np.arange(len(rows))[::-1]
    primary = (rows["role"] == "primary").to_numpy()
    for mask, color, name in ((primary, "tab:blue", "primary"), (~primary, "tab:gray", "secondary")):
        if mask.any():
            ax.barh(y[mask], rows["miss"].to_numpy()[mask], color=color, alpha=0.8, label=name)
    miss, spread = rows["miss"].to_numpy(), rows["spread"].to_numpy()
    ax.errorbar(miss, y, xerr=[np.minimum(spread, miss), np.minimum(spread, 100 - miss)], fmt="none",
                ecolor="black", capsize=2, lw=1)
    ax.scatter(rows["nominal_miss"], y, marker="|", s=150, color="tab:red", zorder=3, label="nominal error (α)")
    ax.set_yticks(y, labels)
    ax.set_ylim(-0.6, len(rows) - 0.4)
    ax.set_title(title, loc="left", fontsize=10)
    ax.grid(axis="x", color="0.9")
    ax.set_axisbelow(True)
    ax.tick_params(labelbottom=True)
axes[-1].set_xlim(0, 100)
axes[-1].set_xlabel("error rate (%): false rejections / false claims, or 100 − coverage; whiskers ± 2 MC SE")
legend_below(fig, ncol=3)
show(fig)

# %% [markdown]
# ## Power of the comparisons at a true difference of 0.15
#
# Same tables as the false-rejection rows above, with arm b 0.15 above arm a.

# %%
power = coverage[coverage["metric"] == "power"]
table(power.assign(**{"power (%)": 100 * power["rate"], "± 2 MC SE (pp)": 200 * power["mc_se"]})[
    ["function", "method", "role", "setting", "power (%)", "± 2 MC SE (pp)", "n_replicates"]
].rename(columns={"n_replicates": "replicates"}), key_columns=2, decimals=1)

# %% [markdown]
# ## Which rate under the adaptive ladder: the Rao–Blackwellised first stage
#
# Under the 5 → 15 → 30 ladder a state's later trials depend on its early outcomes. The first-stage rate
# (first 5 trials of every state) is unbiased but ignores the later trials; its Rao–Blackwellisation —
# E[first-5 rate | where the ladder stopped, total successes], by exact enumeration of the outcome paths
# that stop where the state stopped (`kintsugi_stats.rao_blackwell`) — is as unbiased and uses them.
# It is `state_bootstrap_ci`'s default on a ladder table. Coverage and bias in percent, width in
# percentage points, each with its Monte-Carlo SE.

# %%
ladder_rows = coverage[coverage["check"] == "state_bootstrap_ci under the adaptive ladder"]
if ladder_rows.empty:
    display(note("No ladder-estimand rows in this coverage table."))
else:
    wide = ladder_rows.pivot_table(index=["method", "role"], columns="metric", values=["rate", "mc_se", "nominal"],
                                   aggfunc="first")
    summary = pd.DataFrame(index=wide.index)
    if ("rate", "coverage") in wide.columns:
        summary["coverage (%)"] = 100 * wide[("rate", "coverage")]
        summary["± 2 MC SE (pp)"] = 200 * wide[("mc_se", "coverage")]
    if ("rate", "mean_estimate") in wide.columns:
        summary["bias (pp)"] = 100 * (wide[("rate", "mean_estimate")] - wide[("nominal", "mean_estimate")])
        summary["bias ± 2 MC SE (pp)"] = 200 * wide[("mc_se", "mean_estimate")]
    if ("rate", "mean_width") in wide.columns:
        summary["mean width (pp)"] = 100 * wide[("rate", "mean_width")]
    display(table(summary.sort_values("role"), decimals={"coverage (%)": 1, "± 2 MC SE (pp)": 1},
                  missing="not measured for this estimand in this coverage table"))

# %% [markdown]
# What the estimator does with each stop (the 5 → 15 → 30 ladder, Wilson at τ = 0.2, states going on only
# while unresolved): a state that stopped at 15 or 30 trials was unresolved at every earlier look, which
# caps its first-stage count, so its estimate sits between the capped first-stage values rather than at
# its stopped rate.

# %%
from kintsugi_stats.rao_blackwell import LadderDesign, first_stage_lookup

_, MIDDLE, LAST = LADDER_BUDGETS
lookup = first_stage_lookup(LadderDesign(LADDER_BUDGETS, TAU))
later = lookup[lookup["stage"] > 1].assign(estimate_pct=lambda f: 100 * f["estimate"])
stops = later.pivot(index="successes", columns="trials", values="estimate_pct")
stops.columns = [f"estimate (%) after stopping at {n} trials" for n in stops.columns]
stops.insert(0, f"stopped rate at {LAST} trials (%)", 100 * stops.index / LAST)
stops.insert(0, f"stopped rate at {MIDDLE} trials (%)", np.where(stops.iloc[:, 1].notna(), 100 * stops.index / MIDDLE,
                                                                 np.nan))
table(stops, decimals=1, missing="no ladder path stops there with this many successes")

# %% [markdown]
# ## Precision floors of a seed-level comparison
#
# With 3 training seeds the sample SD of the seed-level rates (2 df) can fall below what the binomial noise
# and the seed × state variation alone put into every seed's rate, which are estimated on many df from the
# (seed, start) cells. `kintsugi_stats.comparisons.precision_floor` floors each seed-level variance there
# (Welch–Satterthwaite df for the floored SE), and for a claim about states in general adds the variant ×
# state term. Rejection rates of a true null (the difference over states in general is 0) and power, in
# percent.

# %%
floor_rows = coverage[coverage["function"] == "precision_floor"]
if floor_rows.empty:
    display(note("No precision-floor rows in this coverage table."))
else:
    display(table(floor_rows.assign(**{"rate (%)": 100 * floor_rows["rate"],
                                       "± 2 MC SE (pp)": 200 * floor_rows["mc_se"]})[
        ["setting", "method", "role", "metric", "rate (%)", "± 2 MC SE (pp)", "n_replicates", "verdict"]]
        .rename(columns={"n_replicates": "replicates"}), key_columns=2, decimals=1,
        missing={"verdict": NO_NOMINAL}))
