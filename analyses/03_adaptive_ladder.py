# %% [markdown]
# # Adaptive ladder: cost and coverage under adaptive stopping
#
# Do intervals keep their 95 % coverage when the ladder decides, from the data, when to stop measuring
# a state, and what does each stopping rule cost in continuations?
#
# A seeded simulation (`kintsugi_stats.adaptive_coverage_simulation`): Bernoulli(p) continuations, Wilson
# peeked at 5 / 15 / 30 trials (the paper's ladder) against the beta-binomial and betting confidence
# sequences looked at after every trial, all stopping once τ = 0.2 is excluded. It needs no data table.
#
# The last two sections read measured campaigns when the data folder has them: the **source corpus
# campaign** (`branch_outcomes_corpus.parquet`, `branch_campaigns_corpus.parquet`: 127 failed V0 and teacher
# episodes, the same number as the paper's historical study and so the like-for-like comparison with it)
# and the **degraded-expert comparison campaign** (`branch_outcomes.parquet`, `branch_campaigns.parquet`: 42
# failed episodes of the degraded scripted expert, pages 01 and 04), each labelled as such.

# %%
REQUIRES = []

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import adaptive_coverage_simulation
from kintsugi_stats.display import figure, legend_below, note, percent_interval, show, table
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.ladder import DEFAULT_BATCH_KEY
from kintsugi_stats.paper import HISTORICAL_CAMPAIGN
from kintsugi_stats.protocol import LADDER_BUDGETS, TAU
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
SEED = 20260101
N_REPLICATES = 4000  # simulated states per true p and rule
RULES = {  # label and colour of each stopping rule; the τ line gets a colour none of them uses
    "wilson_ladder": ("Wilson peeked at 5/15/30", "tab:blue"),
    "beta_binomial_cs": ("beta-binomial CS, every trial", "tab:green"),
    "betting_cs": ("betting CS, every trial", "tab:purple"),
}
TAU_STYLE = {"color": "tab:red", "lw": 1.2, "ls": "-."}

sim = adaptive_coverage_simulation(n_replicates=N_REPLICATES, budgets=LADDER_BUDGETS, tau=TAU, seed=SEED)
sim["rule"] = sim["method"].map(lambda m: RULES[m][0])
for metric in ("coverage_at_stop", "uniform_coverage"):
    # Monte-Carlo error of a simulated coverage: Wilson 95 % on (covered states, simulated states)
    covered = np.rint(sim[metric] * N_REPLICATES).astype(int)
    sim[f"{metric}_low"], sim[f"{metric}_high"] = wilson_interval(covered.to_numpy(), N_REPLICATES)
note(f"{N_REPLICATES} simulated states per p and rule, seed {SEED}.")

# %% [markdown]
# ## Coverage under adaptive stopping
#
# Coverage at stop: the bound reported when a state stops contains the true p. Uniform coverage: every
# bound looked at, up to 30 trials, contains p. The nominal level is 95 %. Error bars: Monte-Carlo 95 %
# intervals of each simulated coverage (Wilson on the number of covered states out of 4 000).

# %%
fig, (ax_cov, ax_uni) = figure(1, 2, height_in=4.4, sharey=True)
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
    ax.set_title(title)
ax_cov.set_ylabel("coverage (% of simulated states)")
legend_below(fig, ncol=3)
show(fig)

coverage = sim.assign(cell=[percent_interval(c, lo, hi) for c, lo, hi in
                            zip(sim["coverage_at_stop"], sim["coverage_at_stop_low"], sim["coverage_at_stop_high"])])
table(coverage.pivot(index="p", columns="rule", values="cell").rename_axis(index="true p"), decimals=2,
      notes=["Cells: coverage at stop [Monte-Carlo 95 % interval]."])

# %% [markdown]
# ## Trials used
#
# Mean continuations per state until the rule stops (at most 30).

# %%
fig, ax = figure(width_px=800, height_in=4.0)
for method, (label, colour) in RULES.items():
    rows = sim[sim["method"] == method]
    ax.plot(rows["p"], rows["mean_trials"], "o-", ms=4, color=colour, label=label)
ax.axvline(TAU, **TAU_STYLE, label=f"τ = {TAU}")
ax.set_xlabel("true recoverability p")
ax.set_ylabel("continuations per state (mean)")
legend_below(fig, ncol=2)
show(fig)

table(sim.pivot(index="p", columns="rule", values="mean_trials").rename_axis(index="true p"), decimals=2,
      notes=["Cells: mean continuations per state until the rule stops."])

# %% [markdown]
# ## Ladder cost in the measured campaigns
#
# Continuations per state and the ladder stage each saved batch reached (a batch is one saved snapshot
# across slots, keyed by reset and checkpoint), in each measured campaign. The paper (Isaac Lab) reports 93
# of 100 saved batched snapshots reaching the 30-trial stage in its historical study.

# %%
CAMPAIGNS = {  # label -> (outcome table, campaign record)
    "source corpus (127 episodes)": ("branch_outcomes_corpus.parquet", "branch_campaigns_corpus.parquet"),
    "degraded expert (comparison)": ("branch_outcomes.parquet", "branch_campaigns.parquet"),
}
cost_columns, trials_columns = {}, {}
for label, (outcomes_name, _) in CAMPAIGNS.items():
    if not (DATA_DIR / outcomes_name).is_file():
        display(note(f"`{outcomes_name}` is absent from the data folder; the {label} campaign's ladder cost is not shown."))
        continue
    branch = read_table(DATA_DIR / outcomes_name, "branch_outcomes")
    per_state = branch.groupby("state_id").agg(trials=("trial_index", "size"), stage=("ladder_stage", "max"))
    batch_trials = (branch.groupby([*DEFAULT_BATCH_KEY, "state_id"]).size()
                    .groupby(level=list(range(len(DEFAULT_BATCH_KEY)))).max())
    cost_columns[f"ours: {label}"] = [
        str(len(per_state)), str(len(branch)), f"{len(branch) / (30 * len(per_state)):.3f}",
        str(len(batch_trials)), str(int((batch_trials >= 30).sum())),
    ]
    trials_columns[f"ours: {label}"] = per_state["trials"].value_counts().sort_index()
if cost_columns:
    cost_columns["paper (Isaac Lab)"] = [None, None, None, str(HISTORICAL_CAMPAIGN["snapshots"]),
                                         str(HISTORICAL_CAMPAIGN["reached_30"])]
    display(table(pd.DataFrame(cost_columns, index=pd.Index([
        "states measured", "continuations run", "share of a fixed 30-trial budget",
        "saved batches", "batches reaching 30 trials"], name="ladder cost")),
        missing="the paper reports only its saved batches"))
    display(table(pd.DataFrame(trials_columns).fillna(0).astype(int).rename_axis("continuations per state"),
                  notes=["Cells: states that stopped after that many continuations."]))

# %% [markdown]
# ## Campaign record: wall time and launches
#
# What the branch command recorded about its own run, one row per ladder stage (`branch_campaigns*.parquet`):
# states and trials of the stage, batch launches (one launch = one batched restore-and-run of the expert),
# wall time in seconds, workers and executor. The paper's historical campaign ran 2 825 vectorized launches
# in 17 779 s on a GPU over 127 failed episodes: the source corpus campaign, also 127 failed episodes, is
# the like-for-like comparison; the degraded-expert campaign (42 episodes) is shown beside it, not compared
# with the paper.

# %%
STAGE_COLUMNS = {"ladder_stage": "stage", "budget": "budget", "states": "states", "trials": "trials",
                 "batch_launches": "batch launches", "policy_steps": "policy steps", "wall_time_s": "wall time (s)",
                 "workers": "workers", "executor": "executor"}
totals = {}
for label, (_, record_name) in CAMPAIGNS.items():
    if not (DATA_DIR / record_name).is_file():
        display(note(f"`{record_name}` is absent from the data folder, so the {label} campaign's wall time and "
                     "launches are not shown (`kintsugi sim branch` records them)."))
        continue
    record = read_table(DATA_DIR / record_name, "branch_campaigns")
    stages = record.sort_values(["campaign_id", "expert_id", "ladder_stage"])
    display(note(f"**{label}** (`{record_name}`, campaign `{'`, `'.join(stages['campaign_id'].unique())}`):"))
    display(table(stages[list(STAGE_COLUMNS)].rename(columns=STAGE_COLUMNS), decimals={"wall time (s)": 1}))
    totals[f"ours: {label}"] = [
        f"{int(record['trials'].sum())}", f"{int(record['batch_launches'].sum())}",
        f"{record['wall_time_s'].sum():.1f}", f"{record['trials'].sum() / record['wall_time_s'].sum():.1f}",
        ", ".join(f"{w} × {e}" for w, e in record[["workers", "executor"]].drop_duplicates().to_numpy())]
if totals:
    totals["paper (Isaac Lab)"] = [None, str(HISTORICAL_CAMPAIGN["launches"]),
                                   str(HISTORICAL_CAMPAIGN['branching_seconds']), None, "GPU, vectorized"]
    display(table(pd.DataFrame(totals, index=pd.Index(
        ["continuations", "batch launches", "branching wall time (s)", "continuations per second",
         "workers × executor"], name="campaign totals")),
        missing="the paper reports launches and wall time only",
        notes=["Wall time is the sum of the recorded stages' wall_time_s."]))
