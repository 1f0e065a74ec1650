# %% [markdown]
# # Adaptive ladder: cost and coverage under adaptive stopping
#
# Do intervals keep their 95 % coverage when the ladder decides, from the data, when to stop measuring
# a state, and what does each stopping rule cost in continuations?
#
# A seeded simulation (`kintsugi_stats.sequences.adaptive_coverage_simulation`): Bernoulli(p)
# continuations, Wilson peeked at 5 / 15 / 30 trials (the paper's ladder) against the beta-binomial and
# betting confidence sequences looked at after every trial, all stopping once τ = 0.2 is excluded. It needs
# no data table; a last section reads the ladder cost off `branch_outcomes.parquet` when the data folder
# has it.

# %%
REQUIRES = []

import os
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
from IPython.display import display

from kintsugi_stats.ladder import DEFAULT_BATCH_KEY
from kintsugi_stats.sequences import adaptive_coverage_simulation
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
TAU = 0.2
SEED = 20260101  # recorded in the result's `seed` column
LABELS = {
    "wilson_ladder": "Wilson peeked at 5/15/30",
    "beta_binomial_cs": "beta-binomial CS, every trial",
    "betting_cs": "betting CS, every trial",
}

sim = adaptive_coverage_simulation(n_replicates=4000, budgets=(5, 15, 30), tau=TAU, seed=SEED)
sim["rule"] = sim["method"].map(LABELS)
print(f"{int(sim['n_replicates'].iloc[0])} simulated states per p, seed {int(sim['seed'].iloc[0])}")

# %% [markdown]
# ## Coverage under adaptive stopping
#
# Coverage at stop: the bound reported when a state stops contains the true p. Uniform coverage: every
# bound looked at, up to 30 trials, contains p. The nominal level is 95 %.

# %%
fig, (ax_cov, ax_uni) = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
for method, label in LABELS.items():
    rows = sim[sim["method"] == method]
    ax_cov.plot(rows["p"], 100 * rows["coverage_at_stop"], "o-", ms=4, label=label)
    ax_uni.plot(rows["p"], 100 * rows["uniform_coverage"], "o-", ms=4, label=label)
for ax, title in ((ax_cov, "coverage of the bound reported at stopping"),
                  (ax_uni, "coverage of every bound looked at")):
    ax.axhline(95, color="black", lw=1, ls="--", label="nominal 95 %")
    ax.axvline(TAU, color="tab:orange", lw=1, label=f"τ = {TAU}")
    ax.set_xlabel("true recoverability p")
    ax.set_title(title, fontsize=10)
ax_cov.set_ylabel("coverage (% of simulated states)")
ax_cov.legend(fontsize=8, loc="lower left")
fig.tight_layout()
plt.show()

(100 * sim.pivot(index="p", columns="rule", values="coverage_at_stop")).round(1).rename_axis(
    columns="coverage at stop (%)")

# %% [markdown]
# ## Trials used
#
# Mean continuations per state until the rule stops (at most 30).

# %%
fig, ax = plt.subplots(figsize=(7, 3.6))
for method, label in LABELS.items():
    rows = sim[sim["method"] == method]
    ax.plot(rows["p"], rows["mean_trials"], "o-", ms=4, label=label)
ax.axvline(TAU, color="tab:orange", lw=1)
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
    wall_time = f"{branch['wall_time_s'].sum():.1f}" if "wall_time_s" in branch else "not recorded"
    cost = pd.DataFrame({
        "ours": [
            str(len(per_state)), str(len(branch)), f"{len(branch) / (30 * len(per_state)):.3f}",
            str(len(batch_trials)), str(int((batch_trials >= 30).sum())), wall_time,
        ],
        "paper (Isaac Lab)": ["", "", "", "100", "93", "17779 (GPU, vectorized)"],
    }, index=[
        "states measured", "continuations run", "share of a fixed 30-trial budget",
        "saved batches", "batches reaching 30 trials", "branching wall time (s)",
    ])
    display(cost)
    display(per_state["trials"].value_counts().sort_index().rename_axis("continuations per state")
            .rename("states").to_frame().T)
else:
    print(f"Note: {branch_path.name} is absent from the data folder; the campaign's ladder cost is not shown.")
