# %% [markdown]
# # Adaptive ladder: cost and coverage under adaptive stopping
#
# Do intervals keep their 95 % coverage when the ladder decides, from the data, when to stop measuring
# a state, and what does each stopping rule cost in continuations?
#
# A seeded simulation (`kintsugi_stats.adaptive_coverage_simulation`): Bernoulli(p) continuations, Wilson
# peeked at 5 / 15 / 30 trials (the paper's ladder) against the beta-binomial and betting confidence
# sequences looked at after every trial, all stopping once τ = 0.2 is excluded. It needs no data table;
# the last sections read the measured campaign's cost off `branch_outcomes.parquet` and its own record
# `branch_campaigns.parquet` when the data folder has them.

# %%
REQUIRES = []

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import adaptive_coverage_simulation
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.ladder import DEFAULT_BATCH_KEY
from kintsugi_stats.paper import HISTORICAL_CAMPAIGN
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
TAU = 0.2
SEED = 20260101
N_REPLICATES = 4000  # simulated states per true p and rule
RULES = {  # label and colour of each stopping rule; the τ line gets a colour none of them uses
    "wilson_ladder": ("Wilson peeked at 5/15/30", "tab:blue"),
    "beta_binomial_cs": ("beta-binomial CS, every trial", "tab:green"),
    "betting_cs": ("betting CS, every trial", "tab:purple"),
}
TAU_STYLE = {"color": "tab:red", "lw": 1.2, "ls": "-."}

sim = adaptive_coverage_simulation(n_replicates=N_REPLICATES, budgets=(5, 15, 30), tau=TAU, seed=SEED)
sim["rule"] = sim["method"].map(lambda m: RULES[m][0])
for metric in ("coverage_at_stop", "uniform_coverage"):
    # Monte-Carlo error of a simulated coverage: Wilson 95 % on (covered states, simulated states)
    covered = np.rint(sim[metric] * N_REPLICATES).astype(int)
    sim[f"{metric}_low"], sim[f"{metric}_high"] = wilson_interval(covered.to_numpy(), N_REPLICATES)
print(f"{N_REPLICATES} simulated states per p and rule, seed {SEED}")

# %% [markdown]
# ## Coverage under adaptive stopping
#
# Coverage at stop: the bound reported when a state stops contains the true p. Uniform coverage: every
# bound looked at, up to 30 trials, contains p. The nominal level is 95 %. Error bars: Monte-Carlo 95 %
# intervals of each simulated coverage (Wilson on the number of covered states out of 4 000).

# %%
fig, (ax_cov, ax_uni) = plt.subplots(1, 2, figsize=(12, 4.2), sharey=True)
for method, (label, colour) in RULES.items():
    rows = sim[sim["method"] == method]
    for ax, metric in ((ax_cov, "coverage_at_stop"), (ax_uni, "uniform_coverage")):
        y = 100 * rows[metric]
        err = [y - 100 * rows[f"{metric}_low"], 100 * rows[f"{metric}_high"] - y]
        ax.errorbar(rows["p"], y, yerr=err, fmt="o-", ms=4, capsize=2, color=colour, label=label)
for ax, title in ((ax_cov, "coverage of the bound reported at stopping"),
                  (ax_uni, "coverage of every bound looked at")):
    ax.axhline(95, color="black", lw=1, ls="--", label="nominal 95 %")
    ax.axvline(TAU, **TAU_STYLE, label=f"τ = {TAU}")
    ax.set_xlabel("true recoverability p")
    ax.set_title(title, fontsize=10)
ax_cov.set_ylabel("coverage (% of simulated states)")
ax_cov.legend(fontsize=8, loc="lower left")
fig.tight_layout()
plt.show()

coverage = sim.assign(cell=[f"{100 * c:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]" for c, lo, hi in
                            zip(sim["coverage_at_stop"], sim["coverage_at_stop_low"], sim["coverage_at_stop_high"])])
coverage.pivot(index="p", columns="rule", values="cell").rename_axis(
    columns="coverage at stop (%) [Monte-Carlo 95 %]")

# %% [markdown]
# ## Trials used
#
# Mean continuations per state until the rule stops (at most 30).

# %%
fig, ax = plt.subplots(figsize=(7, 3.6))
for method, (label, colour) in RULES.items():
    rows = sim[sim["method"] == method]
    ax.plot(rows["p"], rows["mean_trials"], "o-", ms=4, color=colour, label=label)
ax.axvline(TAU, **TAU_STYLE, label=f"τ = {TAU}")
ax.set_xlabel("true recoverability p")
ax.set_ylabel("continuations per state (mean)")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

sim.pivot(index="p", columns="rule", values="mean_trials").round(2).rename_axis(columns="mean trials")

# %% [markdown]
# ## Ladder cost in the measured campaign
#
# Continuations per state and the ladder stage each saved batch reached in `branch_outcomes.parquet`
# (a batch is one saved snapshot across slots, keyed by reset and checkpoint). The paper (Isaac Lab)
# reports 93 of 100 saved batched snapshots reaching the 30-trial stage in its historical study.

# %%
branch_path = DATA_DIR / "branch_outcomes.parquet"
if branch_path.is_file():
    branch = read_table(branch_path, "branch_outcomes")
    per_state = branch.groupby("state_id").agg(trials=("trial_index", "size"), stage=("ladder_stage", "max"))
    batch_trials = (branch.groupby([*DEFAULT_BATCH_KEY, "state_id"]).size()
                    .groupby(level=list(range(len(DEFAULT_BATCH_KEY)))).max())
    cost = pd.DataFrame({
        "ours": [
            str(len(per_state)), str(len(branch)), f"{len(branch) / (30 * len(per_state)):.3f}",
            str(len(batch_trials)), str(int((batch_trials >= 30).sum())),
        ],
        "paper (Isaac Lab)": ["", "", "", str(HISTORICAL_CAMPAIGN["snapshots"]), str(HISTORICAL_CAMPAIGN["reached_30"])],
    }, index=[
        "states measured", "continuations run", "share of a fixed 30-trial budget",
        "saved batches", "batches reaching 30 trials",
    ])
    display(cost)
    display(per_state["trials"].value_counts().sort_index().rename_axis("continuations per state")
            .rename("states").to_frame().T)
else:
    print(f"Note: {branch_path.name} is absent from the data folder; the campaign's ladder cost is not shown.")

# %% [markdown]
# ## Campaign record: wall time and launches
#
# What the branch command recorded about its own run, one row per ladder stage
# (`branch_campaigns.parquet`): states and trials of the stage, batch launches (one launch = one batched
# restore-and-run of the expert), wall time in seconds, workers and executor. The paper's historical
# campaign ran 2 825 vectorized launches in 17 779 s on a GPU.

# %%
campaign_path = DATA_DIR / "branch_campaigns.parquet"
if campaign_path.is_file():
    record = read_table(campaign_path, "branch_campaigns")
    stages = record.sort_values(["campaign_id", "expert_id", "ladder_stage"])[[
        "campaign_id", "ladder_stage", "budget", "states", "trials", "batch_launches", "policy_steps",
        "wall_time_s", "workers", "executor", "rule", "tau",
    ]]
    display(stages.set_index(["campaign_id", "ladder_stage"]).round({"wall_time_s": 1}))
    totals = pd.DataFrame({
        "ours": [f"{int(record['trials'].sum())}", f"{int(record['batch_launches'].sum())}",
                 f"{record['wall_time_s'].sum():.0f}",
                 f"{record['trials'].sum() / record['wall_time_s'].sum():.1f}",
                 ", ".join(f"{w} × {e}" for w, e in record[["workers", "executor"]].drop_duplicates().to_numpy())],
        "paper (Isaac Lab)": ["", str(HISTORICAL_CAMPAIGN["launches"]), str(HISTORICAL_CAMPAIGN["branching_seconds"]),
                              "", "GPU, vectorized"],
    }, index=["continuations", "batch launches", "branching wall time (s)", "continuations per second",
              "workers × executor"])
    display(totals)
else:
    print(f"Note: {campaign_path.name} is absent from the data folder, so the campaign's wall time and "
          "launches are not shown (`kintsugi sim branch` records them).")
