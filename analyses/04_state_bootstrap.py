# %% [markdown]
# # State-bootstrap intervals of recoverability
#
# How uncertain is the pooled recovery rate once continuations of the same state are treated as
# correlated? The state bootstrap (`kintsugi_stats.state_bootstrap_ci`, 10 000 resamples of whole
# states, all continuations of a state kept together) beside the Wilson interval that treats every
# continuation as independent, over the whole campaign and per source episode.
#
# Pooled rate = all successes / all continuations. Under the adaptive ladder, states that stayed
# unresolved received more continuations and so weigh more in the pooled rate.

# %%
REQUIRES = ["branch_outcomes.parquet"]

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats import state_bootstrap_ci
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
SEED = 20260104
N_RESAMPLES = 10_000

branch = read_table(DATA_DIR / "branch_outcomes.parquet", "branch_outcomes")
episode_ids = sorted(branch["source_episode_id"].unique())
streams = np.random.SeedSequence(SEED).spawn(1 + len(episode_ids))  # one child per scope, in this order


def interval_row(scope: str, table: pd.DataFrame, stream) -> dict:
    boot = state_bootstrap_ci(table, cluster="state_id", outcome="success", n_resamples=N_RESAMPLES, rng=stream)
    k, n = int(table["success"].sum()), len(table)
    lower, upper = wilson_interval(k, n)
    return {
        "scope": scope, "states": table["state_id"].nunique(), "successes": k, "continuations": n,
        "pooled rate (%)": 100 * boot.estimate,
        "state bootstrap 95 % CI (%)": f"{100 * boot.lower:.2f}–{100 * boot.upper:.2f}",
        "Wilson 95 % CI (%), trials independent": f"{100 * lower:.2f}–{100 * upper:.2f}",
        "_boot": (boot.lower, boot.upper), "_wilson": (lower, upper),
    }


rows = [interval_row("all states", branch, streams[0])]
rows += [interval_row(e, branch[branch["source_episode_id"] == e], s) for e, s in zip(episode_ids, streams[1:])]
intervals = pd.DataFrame(rows)
print(f"root seed {SEED}, {N_RESAMPLES} resamples per scope")

# %% [markdown]
# ## State-bootstrap CIs: ours beside paper (Isaac Lab)
#
# The paper's only state-bootstrap interval is for a different quantity — its Protocol G teacher
# evaluation (90 frozen states × 5 attempts, 310/450 = 68.89 %, 62.22–75.33 %) — shown for scale only.

# %%
shown = intervals.drop(columns=["_boot", "_wilson"]).copy()
shown["pooled rate (%)"] = shown["pooled rate (%)"].round(2)
paper = pd.DataFrame([{
    "scope": "paper (Isaac Lab): Protocol G teacher, 90 states × 5", "states": 90, "successes": 310,
    "continuations": 450, "pooled rate (%)": 68.89, "state bootstrap 95 % CI (%)": "62.22–75.33",
    "Wilson 95 % CI (%), trials independent": "",
}])
pd.concat([shown, paper], ignore_index=True).set_index("scope")

# %% [markdown]
# ## Intervals per source episode

# %%
fig, ax = plt.subplots(figsize=(9, 0.45 * len(intervals) + 1.5))
y = np.arange(len(intervals))[::-1]
rate = intervals["pooled rate (%)"].to_numpy()
boot = 100 * np.array(intervals["_boot"].tolist())
wil = 100 * np.array(intervals["_wilson"].tolist())
ax.errorbar(rate, y + 0.12, xerr=[rate - boot[:, 0], boot[:, 1] - rate], fmt="o", color="tab:blue",
            capsize=3, label="state bootstrap 95 %")
ax.errorbar(rate, y - 0.12, xerr=[rate - wil[:, 0], wil[:, 1] - rate], fmt="s", color="tab:gray",
            capsize=3, ms=4, label="Wilson 95 %, continuations independent")
ax.set_yticks(y, intervals["scope"])
ax.set_xlabel("pooled recovery rate (% of continuations)")
ax.set_xlim(0, 100)
ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
plt.show()
