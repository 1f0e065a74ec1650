# %% [markdown]
# # Teacher agreement on shared states
#
# Is recoverability a property of the state or of the expert? Independently trained teachers attempt the
# same saved states; we compare their recoveries and their per-state recovery estimates (Spearman ρ,
# binary agreement and Cohen's κ at τ = 0.2, mean absolute difference), each with a bootstrap interval
# that resamples states (`kintsugi_stats.state_bootstrap_ci`, `kintsugi_stats.pairwise_teacher_agreement`).
#
# Built only when `teacher_audit.parquet` is in the data folder. The paper (Isaac Lab) audited three PPO
# teachers (training seeds 42, 1234, 2026) on 256 states × 5 attempts; its values (`kintsugi_stats.paper`)
# are listed beside ours in the paper's teacher order. Our teachers s42 / s1234 / s2026 share a warm start
# (behaviour cloning + DAgger from the scripted expert, then PPO), so their seeds correspond to the
# paper's by name only. **PPO s7**, when present, is trained with rsl-rl PPO from random weights (no
# imitation, `kintsugi teacher train-scratch`): the only teacher here trained independently of the
# others, so its pairs are the closest to the paper's comparison of independently trained teachers.

# %%
REQUIRES = ["teacher_audit.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import Resampling, expert_recovery_totals, pairwise_teacher_agreement, state_bootstrap_ci
from kintsugi_stats.display import (
    count,
    figure,
    fit_xtick_labels,
    fixed,
    legend_below,
    note,
    percent,
    percent_interval,
    show,
    table,
)
from kintsugi_stats.labels import PAPER_TEACHER_SEEDS, expert_label, paper_order, teacher_seed
from kintsugi_stats.paper import TEACHER_AGREEMENT, TEACHER_AUDIT
from kintsugi_stats.protocol import TAU
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
SEED = 20260105
N_RESAMPLES = 2_000

audit = read_table(DATA_DIR / "teacher_audit.parquet", "branch_outcomes")
order = paper_order(audit["expert_id"])
label = {expert_id: expert_label(expert_id) for expert_id in order}
n_states = audit.groupby("expert_id")["state_id"].nunique()
display(note(f"{len(order)} experts, {audit['state_id'].nunique()} states, {len(audit)} attempts; "
             f"bootstrap: {N_RESAMPLES} resamples of states, root seed {SEED}."))
table(pd.DataFrame({"label": list(label.values()), "expert id": list(label.keys())}))

# %% [markdown]
# ## Recoveries per teacher: ours beside paper (Isaac Lab)
#
# The interval resamples **states** (all attempts of a drawn state stay together): the attempts at one
# state share its recoverability, so treating the 1 280 attempts as independent would make the interval
# too narrow. The paper reports counts only.

# %%
totals = expert_recovery_totals(audit).set_index("expert_id").loc[order]
seeds = np.random.SeedSequence(SEED).spawn(len(order))
recovery_ci = {
    expert_id: state_bootstrap_ci(audit[audit["expert_id"] == expert_id], cluster="state_id",
                                  resampling=Resampling(n_resamples=N_RESAMPLES, rng=np.random.default_rng(seed)))
    for expert_id, seed in zip(order, seeds)
}
ours = pd.DataFrame({
    "teacher": [f"ours: {label[e]}" for e in order],
    "recoveries": [count(totals.loc[e, "successes"], totals.loc[e, "trials"]) for e in order],
    "states × attempts": [f"{n_states[e]} × {totals.loc[e, 'trials'] / n_states[e]:g}" for e in order],
    "recovery rate [95 % CI, states resampled]": [
        percent_interval(totals.loc[e, "rate"], recovery_ci[e].lower, recovery_ci[e].upper) for e in order],
})
paper = pd.DataFrame({
    "teacher": "paper (Isaac Lab): PPO s" + TEACHER_AUDIT["teacher"],
    "recoveries": [count(k, n) for k, n in zip(TEACHER_AUDIT["recoveries"], TEACHER_AUDIT["attempts"])],
    "states × attempts": "256 × 5",
    "recovery rate [95 % CI, states resampled]": [
        f"{percent(k / n)} (no interval reported)" for k, n in zip(TEACHER_AUDIT["recoveries"], TEACHER_AUDIT["attempts"])],
})
table(pd.concat([ours, paper], ignore_index=True))

# %% [markdown]
# Nominal success does not make a teacher a recovery expert: compare the recoveries of a teacher trained
# without imitation (below) with its nominal success on page 07, and with the distilled teachers, whose
# imitation of the scripted expert covered off-nominal states. Recoverability labels depend on the expert
# (paper Sec. VI).

# %%
scratch = [e for e in order if teacher_seed(e) not in (None, *PAPER_TEACHER_SEEDS)]
rate = 100 * totals["successes"] / totals["trials"]
distilled = ", ".join(f"{label[e]} {rate[e]:.1f} %" for e in order if teacher_seed(e) in PAPER_TEACHER_SEEDS)
for expert_id in scratch:
    display(note(f"{label[expert_id]}: {rate[expert_id]:.1f} % recoveries; distilled teachers: {distilled}."))

# %% [markdown]
# ## Teacher agreement: ours beside paper (Isaac Lab)
#
# Estimates with 95 % percentile bootstrap intervals over states. The paper reports no κ and no intervals.

# %%
pairs = pairwise_teacher_agreement(audit, tau=TAU, resampling=Resampling(n_resamples=N_RESAMPLES, rng=SEED))
rank = {expert_id: i for i, expert_id in enumerate(order)}
swap = pairs["expert_a"].map(rank) > pairs["expert_b"].map(rank)  # list each pair in the paper's order
pairs.loc[swap, ["expert_a", "expert_b"]] = pairs.loc[swap, ["expert_b", "expert_a"]].to_numpy()
pairs["pair"] = pairs["expert_a"].map(label) + " / " + pairs["expert_b"].map(label)
pairs["order"] = pairs["expert_a"].map(rank) * len(order) + pairs["expert_b"].map(rank)
pair_order = list(pairs.sort_values("order")["pair"].drop_duplicates())
pairs["value"] = [f"{e:.3f} [{lo:.3f}, {hi:.3f}]" for e, lo, hi in zip(pairs["estimate"], pairs["lower"], pairs["upper"])]
ours_wide = pairs.pivot(index="pair", columns="metric", values="value").loc[pair_order]
ours_wide = ours_wide[["spearman", "agreement", "kappa", "mad"]]
ours_wide.insert(0, "states", pairs.groupby("pair")["n_states"].first().loc[pair_order])
ours_wide.index = "ours: " + ours_wide.index
paper_wide = TEACHER_AGREEMENT.assign(
    pair=lambda d: "paper (Isaac Lab): PPO s" + d["expert_a"] + " / PPO s" + d["expert_b"], states=256,
    kappa=None,
).set_index("pair")[["states", "spearman", "agreement", "kappa", "mad"]]
for metric in ("spearman", "agreement", "mad"):
    paper_wide[metric] = paper_wide[metric].map(lambda v: fixed(v, 3))
table(pd.concat([ours_wide, paper_wide]).rename_axis("pair").rename(columns={
    "spearman": "Spearman ρ", "agreement": f"agreement at τ={TAU}", "kappa": "Cohen's κ",
    "mad": "mean |Δp̂|",
}), missing="not reported by the paper", notes=["Ours: estimate [95 % bootstrap interval over states]."])

# %% [markdown]
# ## Figure: recoveries and agreement, paper order 42 / 1234 / 2026
#
# Blue: ours with 95 % intervals over states; grey: the paper's value for the same seed or seed pair.
# Pairs are labelled by training seed (42/1234 = PPO s42 with PPO s1234; scr. = the scripted expert).

# %%
fig, axes = figure(2, 2, height_in=8.0)
ax = axes[0, 0]
x = np.arange(len(order))
rates = np.array([100 * totals.loc[e, "rate"] for e in order])
low = np.array([100 * recovery_ci[e].lower for e in order])
high = np.array([100 * recovery_ci[e].upper for e in order])
ax.bar(x - 0.2, rates, 0.4, yerr=[rates - low, high - rates], capsize=3, color="tab:blue",
       label="ours (95 % CI, states resampled)")
paper_rate = dict(zip(TEACHER_AUDIT["teacher"].astype(int), 100 * TEACHER_AUDIT["recoveries"] / TEACHER_AUDIT["attempts"]))
ax.bar(x + 0.2, [paper_rate.get(teacher_seed(e), np.nan) for e in order], 0.4, color="0.65",
       label="paper (Isaac Lab)")
ax.set_xticks(x, [label[e] for e in order])
ax.set_ylabel("recoveries (% of attempts)")
ax.set_ylim(0, 100)
ax.set_title("recovery from the shared states")
fit_xtick_labels(ax)

paper_pairs = {(int(a), int(b)): row for a, b, row in zip(TEACHER_AGREEMENT["expert_a"], TEACHER_AGREEMENT["expert_b"],
                                                          TEACHER_AGREEMENT.to_dict("records"))}
short_pair = {p: p.replace("PPO s", "").replace("scripted", "scr.").replace(" / ", "/") for p in pair_order}
metrics = {"spearman": "Spearman ρ", "agreement": f"agreement at τ = {TAU}", "mad": "mean |Δp̂| (probability)"}
for ax, (metric, ylabel) in zip(axes.flat[1:], metrics.items()):
    m = pairs[pairs["metric"] == metric].set_index("pair").loc[pair_order]
    x = np.arange(len(pair_order))
    ax.bar(x - 0.2, m["estimate"], 0.4, color="tab:blue", label="ours (95 % CI, states resampled)",
           yerr=[m["estimate"] - m["lower"], m["upper"] - m["estimate"]], capsize=3)
    paper_values = [paper_pairs.get((teacher_seed(a), teacher_seed(b)), {}).get(metric, np.nan)
                    for a, b in zip(m["expert_a"], m["expert_b"])]
    ax.bar(x + 0.2, paper_values, 0.4, color="0.65", label="paper (Isaac Lab)")
    ax.set_xticks(x, [short_pair[p] for p in pair_order])
    ax.set_ylabel(ylabel)
    top = 1.05 if metric != "mad" else 1.2 * float(np.nanmax(np.r_[m["upper"], paper_values]))
    ax.set_ylim(min(0, float(m["lower"].min()) - 0.05), top)
    ax.set_title(f"{ylabel} per teacher pair")
    fit_xtick_labels(ax)
legend_below(fig, axes=[axes[0, 0]], ncol=2)
show(fig)
