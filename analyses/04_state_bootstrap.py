# %% [markdown]
# # State-bootstrap intervals of recoverability: which unit to resample, which rate to report
#
# How uncertain is the campaign's recovery rate once the dependence in the data is respected?
#
# **Campaign analysed here: the degraded-expert comparison campaign** (`branch_outcomes.parquet`, 42 failed
# episodes of the scripted expert with degraded actions), not the primary source corpus of failed V0 and
# teacher episodes (page 02). Three
# layers are nested: continuations of one checkpoint share its state, and the checkpoints of one source
# episode share that episode (its failure mode, its clock). Only source episodes are independent, so the
# campaign-level interval resamples **whole episodes** (`kintsugi_stats.state_bootstrap_ci` with
# `cluster="source_episode_id"`, 10 000 resamples). Beside it, for comparison: resampling states as if
# checkpoints were independent, and the Wilson interval that treats every continuation as independent.
#
# Under the adaptive ladder states got 5, 15 or 30 continuations, so *which rate* matters too:
#
# * **Rao–Blackwellised first stage** — each checkpoint's first-stage rate given where the ladder stopped it
#   and its total successes (`kintsugi_stats.rao_blackwell`): unbiased under the ladder and narrower than the
#   plain first stage because it uses every continuation; the package's default on a ladder table (its
#   `ladder_stage` recorded), and the primary rate here;
# * **first stage** — state mean of every checkpoint's first 5 continuations, unbiased under the ladder (a
#   state's later trials depend on its early outcomes) but blind to the later trials;
# * **state mean** — each checkpoint weighs the same, over all its continuations (biased upwards: states
#   that look good early stop early and keep a high estimate);
# * **pooled** — all successes / all continuations, which over-weights the unresolved states near τ.
#
# Their measured bias and coverage under a stated model are on page 08 (`data/coverage.parquet`).

# %%
REQUIRES = ["branch_outcomes.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats import Resampling, state_bootstrap_ci
from kintsugi_stats.display import figure, legend_below, note, percent_interval, show, table
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.protocol import FIRST_STAGE_TRIALS  # every checkpoint got these, whatever its outcomes
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
SEED = 20260104
N_RESAMPLES = 10_000

branch = read_table(DATA_DIR / "branch_outcomes.parquet", "branch_outcomes")
episode_ids = sorted(branch["source_episode_id"].unique())
streams = iter(np.random.SeedSequence(SEED).spawn(6 + len(episode_ids)))  # one child per interval, in order
trials_per_state = branch.groupby("state_id").size()
note(
    f"Degraded-expert comparison campaign: {branch['source_episode_id'].nunique()} source episodes, "
    f"{branch['state_id'].nunique()} checkpoints, {len(branch)} continuations; continuations per checkpoint: "
    + ", ".join(f"{n}: {c}" for n, c in trials_per_state.value_counts().sort_index().items())
    + f". Root seed {SEED}, {N_RESAMPLES} resamples per interval."
)


def boot_row(label: str, **kwargs) -> dict:
    result = state_bootstrap_ci(branch, resampling=Resampling(n_resamples=N_RESAMPLES, rng=next(streams)),
                                state="state_id", **kwargs)
    return {"interval": label, "unit resampled": result.unit, "units": result.n_clusters,
            "estimand": result.estimand_label, "rate (%)": 100 * result.estimate,
            "lower (%)": 100 * result.lower, "upper (%)": 100 * result.upper}


k, n = int(branch["success"].sum()), len(branch)
wilson = wilson_interval(k, n)
rows = [  # rao_blackwell is the default estimand on this ladder table; named for clarity
    boot_row("episode bootstrap (primary)", cluster="source_episode_id", estimand="rao_blackwell"),
    boot_row("episode bootstrap", cluster="source_episode_id", estimand="first_stage",
             first_trials=FIRST_STAGE_TRIALS),
    boot_row("episode bootstrap", cluster="source_episode_id", estimand="state_mean"),
    boot_row("episode bootstrap", cluster="source_episode_id", estimand="pooled"),
    boot_row("state bootstrap, checkpoints as if independent", cluster="state_id", estimand="first_stage",
             first_trials=FIRST_STAGE_TRIALS),
    boot_row("state bootstrap, checkpoints as if independent", cluster="state_id", estimand="pooled"),
    {"interval": "Wilson, continuations as if independent", "unit resampled": "continuation (none)", "units": n,
     "estimand": "pooled", "rate (%)": 100 * k / n, "lower (%)": 100 * wilson.lower, "upper (%)": 100 * wilson.upper},
]
campaign = pd.DataFrame(rows)
campaign["width (pp)"] = campaign["upper (%)"] - campaign["lower (%)"]
campaign["rate [95 % CI]"] = [percent_interval(r / 100, low / 100, high / 100, decimals=2) for r, low, high in
                              zip(campaign["rate (%)"], campaign["lower (%)"], campaign["upper (%)"])]

# %% [markdown]
# ## State-bootstrap CIs of the campaign's recovery rate: ours beside paper (Isaac Lab)
#
# The paper's only state-bootstrap interval is for a different quantity — its Protocol G teacher
# evaluation (90 frozen states × 5 attempts, 310/450 = 68.89 %, 62.22–75.33 %, states resampled) — shown
# for scale only.

# %%
from kintsugi_stats.paper import PROTOCOL_G_TEACHER

shown = campaign.drop(columns=["rate (%)", "lower (%)", "upper (%)"])
paper = pd.DataFrame([{
    "interval": "paper (Isaac Lab): Protocol G teacher", "unit resampled": "state", "units": 90,
    "estimand": "pooled (= state mean, 5 attempts each)",
    "width (pp)": PROTOCOL_G_TEACHER["ci_high_pct"] - PROTOCOL_G_TEACHER["ci_low_pct"],
    "rate [95 % CI]": percent_interval(PROTOCOL_G_TEACHER["pct"] / 100, PROTOCOL_G_TEACHER["ci_low_pct"] / 100,
                                       PROTOCOL_G_TEACHER["ci_high_pct"] / 100, decimals=2),
}])
table(pd.concat([shown, paper], ignore_index=True)[["interval", "unit resampled", "units", "estimand",
                                                    "rate [95 % CI]", "width (pp)"]],
      decimals={"width (pp)": 2}, notes=["Rates in % of continuations; width in percentage points."])

# %% [markdown]
# ## Per source episode
#
# Within one episode the checkpoints are the only units, so these intervals resample checkpoints; they
# are descriptive (neighbouring checkpoints of one curve are correlated, so the intervals are too narrow),
# which is why the campaign-level interval above resamples episodes instead.

# %%
per_episode = []
for episode in episode_ids:
    rows_e = branch[branch["source_episode_id"] == episode]
    result = state_bootstrap_ci(rows_e, cluster="state_id", estimand="rao_blackwell",
                                resampling=Resampling(n_resamples=N_RESAMPLES, rng=next(streams)))
    per_episode.append({"episode": episode, "checkpoints": result.n_clusters, "rate": 100 * result.estimate,
                        "lower": 100 * result.lower, "upper": 100 * result.upper})
per_episode = pd.DataFrame(per_episode)

fig, ax = figure(width_px=900, height_in=0.3 * len(per_episode) + 2.2)
y = np.arange(len(per_episode))[::-1]
ax.errorbar(per_episode["rate"], y, xerr=[per_episode["rate"] - per_episode["lower"],
                                          per_episode["upper"] - per_episode["rate"]],
            fmt="o", color="tab:blue", capsize=2, ms=4, label="checkpoint bootstrap within the episode, Rao–Blackwellised first stage")
primary = campaign.iloc[0]
ax.axvspan(primary["lower (%)"], primary["upper (%)"], color="tab:orange", alpha=0.2,
           label="campaign, episode bootstrap 95 %")
ax.axvline(primary["rate (%)"], color="tab:orange", lw=1)
ax.set_yticks(y, [f"{i + 1}" for i in range(len(per_episode))])
ax.set_ylabel("source episode (sorted id)")
ax.set_xlabel("recovery rate, mean over checkpoints of the Rao–Blackwellised first-stage rate (%)")
ax.set_xlim(0, 100)
legend_below(fig, ncol=1)
show(fig)
