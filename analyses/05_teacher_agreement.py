# %% [markdown]
# # Teacher agreement on shared states
#
# Is recoverability a property of the state or of the expert? Independently trained teachers attempt the
# same saved states; we compare their per-state recovery estimates (Spearman ρ, binary agreement and
# Cohen's κ at τ = 0.2, mean absolute difference), each with a bootstrap CI over states
# (`kintsugi_stats.pairwise_teacher_agreement`).
#
# Built only when `teacher_audit.parquet` is in the data folder. The paper (Isaac Lab) audited three PPO
# teachers (training seeds 42, 1234, 2026) on 256 states × 5 attempts; its values are listed beside ours
# by the paper's own seed pairs, which need not correspond to our expert ids.

# %%
REQUIRES = ["teacher_audit.parquet"]

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from kintsugi_stats import PAPER_TEACHER_AGREEMENT, expert_recovery_totals, pairwise_teacher_agreement
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
TAU = 0.2
SEED = 20260105

audit = read_table(DATA_DIR / "teacher_audit.parquet", "branch_outcomes")
totals = expert_recovery_totals(audit)
pairs = pairwise_teacher_agreement(audit, tau=TAU, n_resamples=2_000, rng=SEED)
print(f"{audit['expert_id'].nunique()} experts, {audit['state_id'].nunique()} states, "
      f"{len(audit)} attempts; bootstrap root seed {SEED}")

# %% [markdown]
# ## Recoveries per teacher: ours beside paper (Isaac Lab)

# %%
lower, upper = wilson_interval(totals["successes"].to_numpy(), totals["trials"].to_numpy())
ours = pd.DataFrame({
    "teacher": totals["expert_id"],
    "recoveries": [f"{k}/{n}" for k, n in zip(totals["successes"], totals["trials"])],
    "rate (%)": (100 * totals["rate"]).round(1),
    "Wilson 95 % CI (%)": [f"{100 * lo:.1f}–{100 * hi:.1f}" for lo, hi in zip(lower, upper)],
})
# Paper Table "teacher acceptance" (DESIGN.md §5): probe recoveries per training seed.
paper = pd.DataFrame({
    "teacher": ["paper (Isaac Lab) seed 42", "paper (Isaac Lab) seed 1234", "paper (Isaac Lab) seed 2026"],
    "recoveries": ["630/1280", "701/1280", "689/1280"],
    "rate (%)": [49.2, 54.8, 53.8],
    "Wilson 95 % CI (%)": ["", "", ""],
})
pd.concat([ours, paper], ignore_index=True).set_index("teacher")

# %% [markdown]
# ## Teacher agreement: ours beside paper (Isaac Lab)
#
# Estimates with 95 % percentile bootstrap CIs over states. The paper reports no κ and no CIs.

# %%
pairs["pair"] = pairs["expert_a"] + " / " + pairs["expert_b"]
pairs["value"] = [f"{e:.3f} [{lo:.3f}, {hi:.3f}]" for e, lo, hi in zip(pairs["estimate"], pairs["lower"], pairs["upper"])]
ours_wide = pairs.pivot(index="pair", columns="metric", values="value")[["spearman", "agreement", "kappa", "mad"]]
ours_wide.insert(0, "states", pairs.groupby("pair")["n_states"].first())
paper_wide = PAPER_TEACHER_AGREEMENT.assign(
    pair=lambda d: "paper (Isaac Lab) " + d["expert_a"] + " / " + d["expert_b"], states=256, kappa="",
).set_index("pair")[["states", "spearman", "agreement", "kappa", "mad"]].astype(str)
pd.concat([ours_wide, paper_wide]).rename(columns={
    "spearman": "Spearman ρ", "agreement": f"agreement at τ={TAU}", "kappa": "Cohen's κ",
    "mad": "mean |Δp̂|",
})

# %%
metrics = {"spearman": "Spearman ρ", "agreement": f"agreement at τ = {TAU}", "mad": "mean |Δp̂| (probability)"}
fig, axes = plt.subplots(1, len(metrics), figsize=(13, 3.8), sharey=False)
our_pairs = sorted(pairs["pair"].unique())
paper_pairs = list("paper " + PAPER_TEACHER_AGREEMENT["expert_a"] + "/" + PAPER_TEACHER_AGREEMENT["expert_b"])
for ax, (metric, label) in zip(axes, metrics.items()):
    m = pairs[pairs["metric"] == metric].set_index("pair").loc[our_pairs]
    x = np.arange(len(our_pairs))
    ax.bar(x, m["estimate"], color="tab:blue", label="ours (95 % bootstrap CI)",
           yerr=[m["estimate"] - m["lower"], m["upper"] - m["estimate"]], capsize=3)
    xp = len(our_pairs) + 0.5 + np.arange(len(paper_pairs))
    ax.bar(xp, PAPER_TEACHER_AGREEMENT[metric], color="0.6", label="paper (Isaac Lab)")
    ax.set_xticks(np.r_[x, xp], our_pairs + paper_pairs, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel(label)
    ax.set_ylim(min(0, float(m["lower"].min()) - 0.05), 1.05)
axes[0].legend(fontsize=8, loc="upper right")
fig.tight_layout()
plt.show()
