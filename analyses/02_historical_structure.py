# %% [markdown]
# # Historical trajectory structure
#
# Do failed rollouts hold several recovery opportunities rather than one failure point? The paper's
# structure summary (frontier, non-monotonicity, islands, frontier position, crossings) of our failed
# source episodes at τ = 0.1 / 0.2 / 0.5, with the paper's values beside ours.
#
# The paper's numbers come from Isaac Lab (127 failed teacher and VLA episodes, Sec. V "Historical
# trajectory structure"); ours from MuJoCo with the scripted expert. They are shown for orientation, not
# as a target: the tasks, experts and restoration protocols differ.

# %%
REQUIRES = ["branch_outcomes.parquet", "source_episodes.parquet"]

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats.curves import curve_table, structure_summary, summarize_curves
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
TAUS = (0.1, 0.2, 0.5)

branch = read_table(DATA_DIR / "branch_outcomes.parquet", "branch_outcomes")
episodes = read_table(DATA_DIR / "source_episodes.parquet", "episodes")
failed_ids = set(episodes.loc[~episodes["success"].astype(bool), "episode_id"])
curves = curve_table(branch)
curves = curves[curves["source_episode_id"].isin(failed_ids)]
ours = structure_summary(curves, taus=TAUS, episode_lengths=episodes).set_index("tau")
print(f"{curves['source_episode_id'].nunique()} failed source episodes with branch outcomes")

# %% [markdown]
# ## Historical structure: ours beside paper (Isaac Lab)
#
# Counts are episodes; percentages are of the episodes analysed. Blank paper cells: the paper reports
# no value at that τ.

# %%
# Paper values: DESIGN.md §5 / paper Sec. V (127 failed episodes; frontier counts 0 / 77 / 126 at
# τ = 0.1 / 0.2 / 0.5; other aggregates at τ = 0.2 only).
PAPER = {
    ("n_episodes", 0.1): 127, ("n_episodes", 0.2): 127, ("n_episodes", 0.5): 127,
    ("frontier_count", 0.1): 0, ("frontier_count", 0.2): 77, ("frontier_count", 0.5): 126,
    ("frontier_pct", 0.2): 60.6, ("non_monotone_pct", 0.2): 75.6,
    ("island_count", 0.2): 90, ("island_pct", 0.2): 70.9,
    ("frontier_position_median", 0.2): 0.856, ("frontier_position_p5", 0.2): 0.752,
    ("frontier_position_p95", 0.2): 0.960, ("mean_crossings", 0.2): 3.37,
}
METRICS = {
    "n_episodes": "failed episodes analysed",
    "frontier_count": "stable frontier (count)",
    "frontier_pct": "stable frontier (%)",
    "all_below_count": "all checkpoints below τ (count)",
    "none_count": "no stable frontier (count)",
    "non_monotone_pct": "non-monotone: separated rise (%)",
    "island_count": "with recovery islands (count)",
    "island_pct": "with recovery islands (%)",
    "frontier_position_median": "frontier position, median (t_f / episode length)",
    "frontier_position_p5": "frontier position, p5",
    "frontier_position_p95": "frontier position, p95",
    "mean_crossings": "threshold crossings per curve (mean)",
}


def cell(value) -> str:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    return f"{value:.3f}".rstrip("0").rstrip(".") if isinstance(value, float) else str(value)


rows = []
for metric, label in METRICS.items():
    row = {"metric": label}
    for tau in TAUS:
        row[f"ours τ={tau}"] = cell(ours.loc[tau, metric])
    for tau in TAUS:
        row[f"paper (Isaac Lab) τ={tau}"] = cell(PAPER.get((metric, tau)))
    rows.append(row)
pd.DataFrame(rows).set_index("metric")

# %% [markdown]
# ## Structure rates by threshold
#
# Bars: our percentages of failed episodes; ◆: the paper's (Isaac Lab) value where it reports one.

# %%
series = {
    "stable frontier": ("frontier_pct", {tau: 100 * PAPER[("frontier_count", tau)] / 127 for tau in TAUS}),
    "non-monotone": ("non_monotone_pct", {0.2: PAPER[("non_monotone_pct", 0.2)]}),
    "recovery islands": ("island_pct", {0.2: PAPER[("island_pct", 0.2)]}),
}
fig, (ax, ax_pos) = plt.subplots(1, 2, figsize=(12, 4.2), gridspec_kw={"width_ratios": [3, 2]})
width = 0.25
x = np.arange(len(TAUS))
for k, (label, (metric, paper)) in enumerate(series.items()):
    offset = (k - 1) * width
    ax.bar(x + offset, ours[metric].to_numpy(), width, label=f"ours: {label}")
    px = [x[i] + offset for i, tau in enumerate(TAUS) if tau in paper]
    ax.plot(px, [paper[tau] for tau in TAUS if tau in paper], "D", color="black", ms=6,
            label="paper (Isaac Lab)" if k == 0 else None)
ax.set_xticks(x, [f"τ = {tau}" for tau in TAUS])
ax.set_ylabel("failed episodes (%)")
ax.set_ylim(0, 105)
ax.legend(fontsize=8, loc="upper left")
ax.set_title("Structure of failed-episode curves", fontsize=10)

per_curve = summarize_curves(curves, tau=0.2, episode_lengths=episodes)
positions = per_curve.loc[per_curve["frontier_status"] == "localized", "frontier_position"].astype(float)
ax_pos.hist(positions, bins=np.linspace(0, 1, 21), color="tab:blue", alpha=0.7, label="ours")
for q, style in (("frontier_position_p5", ":"), ("frontier_position_median", "-"), ("frontier_position_p95", ":")):
    ax_pos.axvline(PAPER[(q, 0.2)], color="black", ls=style, lw=1)
ax_pos.plot([], [], color="black", lw=1, label="paper (Isaac Lab) median, p5/p95")
ax_pos.set_xlabel("normalized frontier position t_f / episode length")
ax_pos.set_ylabel("episodes with a localized frontier")
ax_pos.set_title("Frontier position at τ = 0.2", fontsize=10)
ax_pos.legend(fontsize=8, loc="upper left")
fig.tight_layout()
plt.show()
