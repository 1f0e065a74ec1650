# %% [markdown]
# # Do the intervals and tests hold their level?
#
# Every interval and test the other pages use, run many times on data simulated from a stated model whose
# truth is known: the measured coverage (share of intervals containing the truth), false-rejection rate
# (share of tests rejecting a true null) or power, each with its Monte-Carlo standard error
# `sqrt(r (1 − r) / n)`. A method *holds* its level when its error rate is at most nominal + 2 MC SE (or
# its coverage at least nominal − 2 MC SE). The table is `data/coverage.parquet`, written by
# `python benchmarks/bench_coverage.py` (seeded; `kintsugi_stats.coverage.coverage_table`).
#
# *Primary* rows are what the package reports by default; *secondary* rows are alternatives kept for
# comparison (e.g. the hierarchical bootstrap and the GEE for policy comparisons with 3 training seeds).
#
# The checks: policy comparisons with 3 training seeds per arm (Welch t for independently trained arms,
# paired t when seeds are paired by label) and non-inferiority; the state bootstrap under the adaptive
# ladder for each estimand (first stage — the default when states got different numbers of trials —,
# state mean, pooled); the unit of resampling on clustered data; the checkpoint interval under the 5/15/30
# ladder; and the R_q intervals of page 06 — the seed-aware interval (primary: t on n_seeds − 1 df over
# training seeds × shared starts) and the shared-start bootstrap (secondary) — whose `censored_share` row is
# the share of replications in which the point R_q was censored (a curve crossing q before its first budget
# or never).

# %%
REQUIRES = ["coverage.parquet"]

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
coverage = read_table(DATA_DIR / "coverage.parquet", "coverage")
print(f"{len(coverage)} measured rates from {coverage['check'].nunique()} checks; "
      f"replicates per rate {coverage['n_replicates'].min()}–{coverage['n_replicates'].max()}; "
      f"seeds {sorted(coverage['seed'].unique().tolist())}")

# %% [markdown]
# ## The generative models

# %%
models = coverage.drop_duplicates("check")[["check", "model"]].set_index("check")
with pd.option_context("display.max_colwidth", None):
    display(models)  # noqa: F821  (IPython display inside the report kernel)

# %% [markdown]
# ## Measured rates
#
# Rates in percent; `± 2 MC SE` is twice the Monte-Carlo standard error. Power and `censored_share` have
# no nominal level; a `mean_estimate` row gives the average estimate against the true value (in percent),
# i.e. the bias of that estimand.

# %%
shown = coverage.assign(
    rate_pct=(100 * coverage["rate"]).round(1),
    two_mc_se_pp=(200 * coverage["mc_se"]).round(1),
    nominal_pct=(100 * coverage["nominal"]).round(1),
)[["check", "function", "method", "role", "setting", "metric", "nominal_pct", "rate_pct", "two_mc_se_pp",
   "n_replicates", "verdict"]]
shown.set_index(["check", "function", "method"])

# %% [markdown]
# ## Error rates against the nominal level

# %%
is_error = coverage["metric"].isin(["false_rejection_rate", "false_claim_rate", "coverage_at_stop"])
# a comparison's coverage of 0 is 1 − its false-rejection rate: plotted once, as the false-rejection rate
is_error |= (coverage["metric"] == "coverage") & (coverage["function"] != "paired_difference")
errors = coverage[is_error].reset_index(drop=True)
as_miss = errors["metric"].str.startswith("coverage")
miss = 100 * np.where(as_miss, 1 - errors["rate"], errors["rate"])
nominal_miss = 100 * np.where(as_miss, 1 - errors["nominal"], errors["nominal"])
spread = 200 * errors["mc_se"].to_numpy()
labels = [f"{c.split(':')[0]} — {m} | {s}" for c, m, s in zip(errors["check"], errors["method"], errors["setting"])]
fig, ax = plt.subplots(figsize=(10, 0.3 * len(errors) + 1.5))
y = np.arange(len(errors))[::-1]
colors = np.where(errors["role"] == "primary", "tab:blue", "tab:gray")
ax.barh(y, miss, color=colors, alpha=0.8)
ax.errorbar(miss, y, xerr=[np.minimum(spread, miss), np.minimum(spread, 100 - miss)], fmt="none", ecolor="black",
            capsize=2, lw=1)
ax.scatter(nominal_miss, y, marker="|", s=200, color="tab:red", zorder=3)
ax.set_xlim(0, 100)
ax.set_yticks(y, labels, fontsize=7)
ax.set_xlabel("error rate (%): false rejections / false claims, or 100 − coverage; whiskers ± 2 MC SE")
ax.legend(handles=[plt.Rectangle((0, 0), 1, 1, color="tab:blue"), plt.Rectangle((0, 0), 1, 1, color="tab:gray"),
                   ax.collections[-1]], labels=["primary", "secondary", "nominal error (α)"], fontsize=8,
          loc="lower right")
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Power of the comparisons at a true difference of 0.15
#
# Same tables as the false-rejection rows above, with arm b 0.15 above arm a.

# %%
power = coverage[coverage["metric"] == "power"]
power.assign(power_pct=(100 * power["rate"]).round(1), two_mc_se_pp=(200 * power["mc_se"]).round(1))[
    ["function", "method", "role", "setting", "power_pct", "two_mc_se_pp", "n_replicates"]
].set_index(["function", "method"])
