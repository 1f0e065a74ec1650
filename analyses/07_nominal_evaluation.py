# %% [markdown]
# # Nominal evaluation of the expert and the PPO teachers
#
# Do the scripted expert and the PPO teachers solve the task from nominal resets? Successes k out of the
# nominal episodes with a Wilson 95 % interval (z = 1.95996; episodes are independent resets, so they are
# the unit), beside the paper's teacher result (Isaac Lab, 223/224), plus how the episodes ended and how
# long they took.

# %%
REQUIRES = ["nominal_episodes.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats.display import count, figure, legend_right, note, percent_interval, show, table, wrap_ytick_labels
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.labels import expert_label, paper_order
from kintsugi_stats.paper import TEACHER_NOMINAL
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
PAPER_K, PAPER_N = TEACHER_NOMINAL["successes"], TEACHER_NOMINAL["episodes"]
TEACHERS_PATH = DATA_DIR / "teacher_nominal_episodes.parquet"

nominal = read_table(DATA_DIR / "nominal_episodes.parquet", "episodes")
teachers = read_table(TEACHERS_PATH, "episodes") if TEACHERS_PATH.is_file() else None
runs = pd.concat([nominal, teachers], ignore_index=True) if teachers is not None else nominal
order = paper_order(runs["policy_id"])
counts = runs.groupby("policy_id")["success"].agg(successes="sum", episodes="size").loc[order]
counts["successes"] = counts["successes"].astype(int)
counts["lower"], counts["upper"] = wilson_interval(counts["successes"].to_numpy(), counts["episodes"].to_numpy())
paper_lower, paper_upper = wilson_interval(PAPER_K, PAPER_N)
if teachers is None:
    display(note(f"Note: `{TEACHERS_PATH.name}` is absent from the data folder; the PPO teachers are not shown."))

# %% [markdown]
# ## Nominal evaluation: ours beside paper (Isaac Lab)
#
# The paper reports the count only; the interval in its row is the Wilson interval of its counts.

# %%
rows = [
    {"policy": f"ours: {expert_label(policy)}", "policy id": policy, "successes": count(c.successes, c.episodes),
     "success rate [Wilson 95 %]": percent_interval(c.successes / c.episodes, c.lower, c.upper, decimals=2)}
    for policy, c in zip(counts.index, counts.itertuples())
]
rows.append({
    "policy": f"paper (Isaac Lab): PPO s{TEACHER_NOMINAL['teacher']}", "policy id": "PPO teacher",
    "successes": count(PAPER_K, PAPER_N),
    "success rate [Wilson 95 %]": percent_interval(PAPER_K / PAPER_N, paper_lower, paper_upper, decimals=2) + " †",
})
table(pd.DataFrame(rows), notes=["† interval computed here from the paper's counts."])

# %% [markdown]
# ## How episodes ended

# %%
ended = runs.groupby(["policy_id", "condition_id", "termination"]).size().rename("episodes").reset_index()
ended["share (%)"] = 100 * ended["episodes"] / ended["policy_id"].map(counts["episodes"])
ended["policy"] = ended["policy_id"].map(expert_label)
ended["order"] = ended["policy_id"].map({p: i for i, p in enumerate(order)})
table(ended.sort_values(["order", "termination"])[["policy", "condition_id", "termination", "episodes", "share (%)"]]
      .rename(columns={"condition_id": "condition"}), key_columns=3, decimals={"share (%)": 1})

# %%
fig, (ax_rate, ax_len) = figure(1, 2, height_in=4.4, gridspec_kw={"width_ratios": [2, 3]})
labels = [f"ours: {expert_label(p)}  {c.successes}/{c.episodes}" for p, c in zip(counts.index, counts.itertuples())]
labels.append(f"paper (Isaac Lab)  {PAPER_K}/{PAPER_N}")
rates = np.r_[counts["successes"] / counts["episodes"], PAPER_K / PAPER_N]
low = np.r_[counts["lower"], paper_lower]
high = np.r_[counts["upper"], paper_upper]
y = np.arange(len(rates))[::-1]
colours = ["tab:blue"] * len(counts) + ["0.45"]
for yi, r, lo, hi, colour in zip(y, rates, low, high, colours):
    ax_rate.errorbar(100 * r, yi, xerr=[[100 * (r - lo)], [100 * (hi - r)]], fmt="o", capsize=4, color=colour)
ax_rate.set_yticks(y, labels)
wrap_ytick_labels(ax_rate, width=22)
ax_rate.set_ylim(-0.6, len(rates) - 0.4)
ax_rate.set_xlabel("nominal success (% of episodes, Wilson 95 %)")
ax_rate.set_xlim(max(0, 100 * low.min() - 5), 100.5)
bins = np.arange(10 * (runs["length_steps"].min() // 10), runs["length_steps"].max() + 11, 10)
for policy in order:
    lengths = runs.loc[(runs["policy_id"] == policy) & runs["success"].astype(bool), "length_steps"]
    ax_len.hist(lengths, bins=bins, histtype="step", lw=1.5, label=f"{expert_label(policy)} (successes)")
failures = runs.loc[~runs["success"].astype(bool), "length_steps"]
if len(failures):
    ax_len.hist(failures, bins=bins, color="0.3", alpha=0.4, label="failures, all policies")
ax_len.set_xlabel("episode length (control steps of 0.02 s)")
ax_len.set_ylabel("episodes")
legend_right(ax_len)
show(fig)
