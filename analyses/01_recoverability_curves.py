# %% [markdown]
# # Recoverability curves of failed source episodes
#
# Where along a failed rollout can the expert still recover, and how sure are we at each checkpoint?
#
# **Campaign analysed here: the degraded-expert comparison campaign** (`branch_outcomes.parquet`, 42 failed
# episodes of the scripted expert with degraded actions), not the primary source corpus of failed V0 and
# teacher episodes (`branch_outcomes_corpus.parquet`), whose structure is on page 02 beside this campaign.
#
# Each checkpoint's p̂ = successes / continuations is shown with the paper's Wilson band (z = 1.95996)
# and, beside it, the two time-uniform confidence sequences of `kintsugi_stats.sequences`
# (beta-binomial mixture; hedged-capital betting), which stay valid under the adaptive 5 → 15 → 30
# ladder. The terminal frontier, recovery islands and separated rises are marked at τ = 0.2. The data
# folder comes from the environment variable `KINTSUGI_DATA_DIR` (set by `kintsugi report build`).

# %%
REQUIRES = ["branch_outcomes.parquet", "source_episodes.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd

from kintsugi_stats.curves import curve_table, summarize_curves
from kintsugi_stats.display import count, figure, legend_below, note, show, table
from kintsugi_stats.protocol import TAU
from kintsugi_stats.sequences import beta_binomial_cs, betting_cs
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
MAX_EXAMPLES = 4

branch = read_table(DATA_DIR / "branch_outcomes.parquet", "branch_outcomes")
episodes = read_table(DATA_DIR / "source_episodes.parquet", "episodes")
curves = curve_table(branch, tau=TAU)
summary = summarize_curves(curves, tau=TAU, episode_lengths=episodes)
note(f"Degraded-expert comparison campaign: {branch['source_episode_id'].nunique()} source episodes, "
     f"{len(curves)} checkpoints, {len(branch)} continuations; branch expert "
     f"`{'`, `'.join(sorted(branch['expert_id'].unique()))}`.")

# %%
# Confidence sequences beside Wilson: the beta-binomial sequence at each checkpoint's final counts; the
# betting sequence run over the checkpoint's continuations in trial order (its final bound).
bb = beta_binomial_cs(curves["successes"].to_numpy(), curves["trials"].to_numpy())
curves["bb_lower"], curves["bb_upper"] = bb.lower, bb.upper
betting_final = {}
for state_id, trials in branch.sort_values("trial_index").groupby("state_id", sort=True):
    cs = betting_cs(trials["success"].to_numpy(dtype=float))
    betting_final[state_id] = (cs.lower[-1], cs.upper[-1])
curves["betting_lower"] = curves["state_id"].map(lambda s: betting_final[s][0])
curves["betting_upper"] = curves["state_id"].map(lambda s: betting_final[s][1])

# One example of each structure the data holds: a localized frontier, an island, all below, no frontier.
examples: list[str] = []
for wanted in (
    summary["frontier_status"].eq("localized"),
    summary["has_island"],
    summary["frontier_status"].eq("all_below"),
    summary["frontier_status"].eq("none"),
):
    hits = summary.loc[wanted & ~summary["source_episode_id"].isin(examples), "source_episode_id"]
    if len(hits):
        examples.append(hits.iloc[0])
examples = examples[:MAX_EXAMPLES]

# %% [markdown]
# ## Recoverability curves
#
# A few example episodes, one per structure the data holds. Shaded grey: Wilson 95 % band; dashed:
# beta-binomial confidence sequence at the checkpoint's final counts; dotted: betting confidence
# sequence run over the checkpoint's continuations in trial order (final running-intersection bound).
# Red span: the terminal-frontier bracket $(t_{j^*-1}, t_{j^*}]$, between the last checkpoint still at or
# above τ and the first of the unrecoverable suffix; green spans: recovery islands, widened by half a
# checkpoint spacing on each side; ▲: separated rises, where a checkpoint's Wilson lower bound exceeds the
# previous checkpoint's upper bound ($L_{i+1} > U_i$).

# %%
ncols = 2
nrows = -(-len(examples) // ncols)
fig, axes = figure(nrows, ncols, height_in=3.6 * nrows + 0.8, sharey=True, squeeze=False)
for ax, episode_id in zip(axes.flat, examples):
    c = curves[curves["source_episode_id"] == episode_id].sort_values("checkpoint_index")
    s = summary[summary["source_episode_id"] == episode_id].iloc[0]
    t = c["checkpoint_step"].to_numpy()
    half_spacing = 0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 5.0
    ax.fill_between(t, c["lower"], c["upper"], color="0.8", label="Wilson 95 %")
    ax.plot(t, c["bb_lower"], "--", color="tab:blue", lw=1, label="beta-binomial CS")
    ax.plot(t, c["bb_upper"], "--", color="tab:blue", lw=1)
    ax.plot(t, c["betting_lower"], ":", color="tab:purple", lw=1.3, label="betting CS")
    ax.plot(t, c["betting_upper"], ":", color="tab:purple", lw=1.3)
    ax.plot(t, c["p_hat"], "o-", color="black", ms=3.5, lw=1, label="p̂")
    ax.axhline(TAU, color="tab:orange", lw=1, label=f"τ = {TAU}")
    if s["frontier_bracket"] is not None:
        ax.axvspan(*s["frontier_bracket"], color="tab:red", alpha=0.25, label="frontier bracket")
    for first, last in s["islands"]:
        ax.axvspan(first - half_spacing, last + half_spacing, color="tab:green", alpha=0.15,
                   label="recovery island")
    rises = list(s["rise_indices"])
    if rises:
        ax.plot(t[rises], c["p_hat"].to_numpy()[rises], "^", color="tab:red", ms=8, label="separated rise")
    ax.set_title(f"{episode_id}\nfrontier {s['frontier_status']}, {s['crossings']} crossings")
    ax.set_xlabel("checkpoint step (control steps of 0.02 s)")
    ax.set_ylim(-0.02, 1.02)
for ax in axes[:, 0]:
    ax.set_ylabel("recoverability p̂\n(fraction of continuations)")
for ax in list(axes.flat)[len(examples):]:
    ax.set_visible(False)
legend_below(fig)
show(fig)

# %% [markdown]
# ## Curve summary at τ = 0.2
#
# How many of the campaign's failed episodes show each structure, then one row per episode. The frontier
# position is $t_{j^*}$ divided by the episode length; brackets and islands (first–last checkpoint step of
# each run) are in control steps.

# %%
n_episodes = len(summary)
table(pd.DataFrame({
    f"structure at τ = {TAU:g}": ["stable (localized) frontier", "all checkpoints below τ", "no stable frontier",
                             "separated rise (non-monotone)", "with recovery islands"],
    "episodes": [count(summary["frontier_status"].eq(status).sum(), n_episodes)
                 for status in ("localized", "all_below", "none")]
                + [count(summary["separated_rise"].sum(), n_episodes), count(summary["has_island"].sum(), n_episodes)],
}))

# %%
per_episode = pd.DataFrame({
    "source episode": summary["source_episode_id"],
    "checkpoints": summary["n_checkpoints"],
    "frontier": summary["frontier_status"].str.replace("_", " "),
    "frontier bracket (steps)": summary["frontier_bracket"].map(lambda b: None if b is None else f"({b[0]}, {b[1]}]"),
    "frontier position": summary["frontier_position"].astype(float),
    "crossings of τ": summary["crossings"],
    "separated rise": summary["separated_rise"],
    "recovery islands (steps)": summary["islands"].map(
        lambda runs: ", ".join(str(a) if a == b else f"{a}–{b}" for a, b in runs) or "none"),
})
if summary["none_reason"].notna().any():  # only when some episode has no stable frontier
    per_episode["why no frontier"] = summary["none_reason"].fillna("").map(lambda r: r.replace("_", " ") or "has one")
table(per_episode, decimals={"frontier position": 3},
      missing={"frontier bracket (steps)": "no stable frontier, so no bracket",
               "frontier position": "no stable frontier, so no position"})
