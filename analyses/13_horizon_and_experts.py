# %% [markdown]
# # Recoverability over horizon and across experts
#
# How much of a recoverability curve is the clock, and how much is the physical state and the expert?
#
# Every continuation records when it succeeded, so one campaign run with a fixed long horizon (every trial 240
# policy steps, `--clock fixed`) gives p̂(s, h), the probability of success within h policy steps, for every
# h ≤ 240. The paper's remaining-budget p̂ is the case h = min(240, 250 − t_i). This page shows p̂(s, h) for a
# few source episodes, the structure summary at several clocks, and which checkpoints below τ at the
# paper's clock only need more time and which this expert cannot recover within 240 steps. Where a second
# expert has branched the same states, it also shows how closely the two experts agree.
#
# Definitions are in docs/method.md §2 ("Recoverability over the horizon", "Clock versus physics");
# `kintsugi_stats.horizon` implements them, with an Aalen–Johansen estimator in which a terminal failure is
# a competing event and only a trial's own horizon censors it. The branch expert is the scripted expert
# with AR(1) action noise (σ 0.3, ρ 0.8). Checkpoint statuses use the paper's Wilson 95 % interval at
# τ = 0.2. Episodes are the unit: episode counts carry Wilson 95 % intervals, and checkpoint counts are
# descriptive.

# %%
REQUIRES = [
    "branch_outcomes_corpus_clock_fixed.parquet",
    "branch_outcomes_corpus.parquet",
    "source_corpus/source_episodes.parquet",
    "source_corpus/source_traces.parquet",
]

import os
import warnings
from functools import partial
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats.agreement import DegenerateAgreementWarning, teacher_agreement
from kintsugi_stats.curves import curve_table, structure_summary
from kintsugi_stats.display import count, figure, legend_below, note, show, table, wilson_percent
from kintsugi_stats.display.horizon import episode_class_tables, starts_in_episodes
from kintsugi_stats.horizon import (
    curves_at_horizon,
    decomposition_by_group,
    frontier_agreement,
    frontier_agreement_summary,
    horizon_decomposition,
    recoverability_over_horizon,
    remaining_budget_consistency,
    remaining_budget_horizon,
    structure_over_horizon,
    trace_failure_types,
)
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.labels import PAPER_TEACHER_SEEDS, expert_label, teacher_seed
from kintsugi_stats.protocol import HORIZON as LONG_H
from kintsugi_stats.protocol import TAU
from kintsugi_stats.resampling import Resampling
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
HORIZONS = (30, 60, 120, 180, LONG_H)
SEED = 20260113
N_RESAMPLES = 2_000

fixed = read_table(DATA_DIR / "branch_outcomes_corpus_clock_fixed.parquet", "branch_outcomes")
remaining = read_table(DATA_DIR / "branch_outcomes_corpus.parquet", "branch_outcomes")
corpus_episodes = read_table(DATA_DIR / "source_corpus" / "source_episodes.parquet", "episodes")
traces = read_table(DATA_DIR / "source_corpus" / "source_traces.parquet", "traces")
historical = corpus_episodes[corpus_episodes["historical"].astype(bool)]
episodes = historical.merge(trace_failure_types(traces), on="episode_id", how="left")
PRIMARY_EXPERT = remaining["expert_id"].iloc[0]

covered = sorted(set(fixed["source_episode_id"]) & set(historical["episode_id"]))
n_historical = len(historical)
per_state = fixed.groupby("state_id").size()
display(note(
    f"Fixed-clock campaign: {len(fixed)} trials on {fixed['state_id'].nunique()} states of {len(covered)} of the "
    f"{n_historical} historical episodes "
    f"({', '.join(f'{n} {g}' for g, n in episodes.set_index('episode_id').loc[covered, 'source_group'].value_counts().sort_index().items())}); "
    f"trials per state: {', '.join(f'{n} × {k}' for k, n in per_state.value_counts().sort_index().items())}; "
    f"horizon {', '.join(str(int(h)) for h in sorted(fixed['horizon'].unique()))} policy steps. "
    f"Remaining-budget campaign: {len(remaining)} trials on {remaining['state_id'].nunique()} states of "
    f"{remaining['source_episode_id'].nunique()} episodes."))
if len(covered) < n_historical:
    display(note(f"**Missing:** the fixed-clock campaign on all {n_historical} historical episodes has not been run; "
                 f"{n_historical - len(covered)} episodes have no long-horizon trials, and everything below covers "
                 f"the {len(covered)} episodes that do."))
table(episodes.groupby(["source_group", "failure_type"]).size().rename("historical episodes").to_frame()
      .rename_axis(index=["source group", "failure type"]))

# %% [markdown]
# ## The paper's p̂ is p̂(s, h) at h = remaining budget
#
# Both corpus campaigns derive their branch seeds from the campaign seed, the state and the trial index.
# Trial k of a state is therefore the same continuation in both, up to the remaining budget R. The table
# compares, trial by trial, "the fixed-clock trial succeeded within R steps" with "the remaining-budget
# trial succeeded", and then the per-checkpoint counts x(R)/n on the same trials. Trials can disagree only at
# the last step, where the remaining-budget clock reaches the native 250-step goal-command resample that
# the fixed clock's rewind postpones.

# %%
check = remaining_budget_consistency(fixed, remaining, tau=TAU)
full = curve_table(remaining)
table(pd.DataFrame({
    "value": [
        f"{check.shared_trials} of {check.fixed_trials}", "yes" if check.same_seed else "no",
        f"{check.same_outcome} of {check.shared_trials}",
        f"{check.differ_at_last_step} of {check.shared_trials - check.same_outcome}",
        f"{check.same_counts} of {check.checkpoints}",
        f"{check.intervals_overlap} of {check.checkpoints}",
    ]}, index=[
        "fixed-clock trials with the same (state, trial index) in the remaining-budget campaign",
        "same branch seed for every such trial",
        "trials with the same outcome at h = R",
        "disagreeing trials whose fixed-clock success fell on step R or R + 1",
        "checkpoints with the same x(R) on the same trials",
        "checkpoints whose Wilson intervals overlap (fixed at h = R vs the remaining campaign's full ladder)",
    ]).rename_axis("check"))

# %% [markdown]
# ## p̂(s, h) along a few episodes
#
# Four historical episodes: the first three V0 episodes and the first teacher episode, by id, among those
# the fixed-clock campaign covers. For each, the curves over checkpoints at h = 30 … 240 policy steps come
# from the fixed-clock trials; the band is the Wilson 95 % interval at h = 240 (the bands at shorter h are
# as wide: most states have 5 trials). The black dashed line is the remaining-budget
# campaign's own p̂, with up to 30 trials per state. At the long horizon the scripted expert recovers
# almost every state, while at the paper's clock late checkpoints have too little time left.

# %%
over = recoverability_over_horizon(fixed, HORIZONS, tau=TAU)
group_of = episodes.set_index("episode_id")["source_group"]
examples = ([e for e in covered if group_of[e] == "v0"][:3] + [e for e in covered if group_of[e] == "teacher"][:1])
fig, axes = figure(1, len(examples), height_in=3.8, sharey=True, squeeze=False)
colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(HORIZONS)))
for ax, episode in zip(axes[0], examples):
    for h, color in zip(HORIZONS, colors):
        rows = over[(over["source_episode_id"] == episode) & (over["h"] == h)]
        ax.plot(rows["checkpoint_step"], rows["p_hat"], color=color, label=f"h = {h}")
        if h == LONG_H:
            ax.fill_between(rows["checkpoint_step"], rows["lower"], rows["upper"], color=color, alpha=0.2)
    own = full[full["source_episode_id"] == episode]
    ax.plot(own["checkpoint_step"], own["p_hat"], "k--", label="remaining budget (own campaign)")
    ax.axhline(TAU, color="0.5", lw=0.8, ls=":")
    ax.set_title(f"{group_of[episode]}: …{episode[-22:]}", fontsize=8)
    ax.set_xlabel("checkpoint step t_i")
axes[0, 0].set_ylabel("p̂(s, h)")
legend_below(fig, ncol=len(HORIZONS) + 1)
show(fig)

# %% [markdown]
# ## Every clock from the same table
#
# Below: the share of checkpoints with p̂(s, h) ≥ τ, and the mean p̂, as a function of h, per source group;
# dashed lines give the same quantities at the paper's clock (the remaining-budget campaign, same episodes).
# The table after it gives the structure summary at each clock, using the same code as the paper's
# (`kintsugi_stats.curves.structure_summary`) on the counts at h. Interpret the short-h rows with care.
# The fixed-clock campaign's ladder followed its own 240-step statuses, so most of its states have only 5
# trials, and 0/5 cannot be certified below τ = 0.2 (U = 0.43). Frontiers at short h therefore need more
# trials than this campaign has. The last row is the remaining-budget campaign itself, with up to 30
# trials per state, on the same episodes. At a short fixed h the checkpoints before the grasp need more than
# h steps and later ones do not, so p̂(s, h) rises along the episode; islands at short h count that rise.

# %%
grid = recoverability_over_horizon(fixed, np.arange(0, LONG_H + 1, 10), tau=TAU)
grid["source_group"] = grid["source_episode_id"].map(group_of)
fig, axes = figure(1, 2, height_in=3.8)
own_covered = full[full["source_episode_id"].isin(covered)].assign(
    source_group=lambda d: d["source_episode_id"].map(group_of))
for (group, rows), color in zip(grid.groupby("source_group"), ("tab:blue", "tab:orange")):
    by_h = rows.groupby("h")
    axes[0].plot(by_h["p_hat"].apply(lambda p: float(np.mean(p >= TAU))), color=color, label=group)
    axes[1].plot(by_h["p_hat"].mean(), color=color, label=group)
    own_group = own_covered[own_covered["source_group"] == group]["p_hat"]
    axes[0].axhline(float(np.mean(own_group >= TAU)), color=color, ls="--", lw=1, label=f"{group}, paper's clock")
    axes[1].axhline(float(own_group.mean()), color=color, ls="--", lw=1, label=f"{group}, paper's clock")
axes[0].set_ylabel(f"share of checkpoints with p̂ ≥ {TAU}")
axes[1].set_ylabel("mean p̂(s, h) over checkpoints")
for ax in axes:
    ax.set_xlabel("continuation horizon h (policy steps)")
    ax.set_ylim(0, 1.02)
legend_below(fig, ncol=4)
show(fig)

structure = structure_over_horizon(fixed, ["remaining_budget", *HORIZONS], taus=(TAU,),
                                   episode_lengths=corpus_episodes)
own_structure = structure_summary(full[full["source_episode_id"].isin(covered)], taus=(TAU,),
                                  episode_lengths=corpus_episodes)
own_structure.insert(0, "h", "remaining budget, own campaign")
structure = pd.concat([structure, own_structure], ignore_index=True)
table(pd.DataFrame({
    "clock": [h if str(h).startswith("remaining budget,") else
              "fixed-clock trials at h = R (remaining budget)" if h == "remaining_budget" else
              f"fixed-clock trials at h = {h}" for h in structure["h"]],
    "stable frontier": [count(c, n) for c, n in zip(structure["frontier_count"], structure["n_episodes"])],
    "stable frontier [Wilson 95 %]": [wilson_percent(c, n) for c, n in
                                      zip(structure["frontier_count"], structure["n_episodes"])],
    "all below": structure["all_below_count"],
    "no frontier": structure["none_count"],
    "separated rise": structure["non_monotone_count"],
    "with islands": [count(c, n) for c, n in zip(structure["island_count"], structure["n_episodes"])],
    "with islands [Wilson 95 %]": [wilson_percent(c, n) for c, n in
                                   zip(structure["island_count"], structure["n_episodes"])],
    "crossings per curve": structure["mean_crossings"],
    "frontier position, median": structure["frontier_position_median"],
}), missing={"frontier position, median": "no episode has a stable frontier at this clock"},
      notes=["Counts are episodes out of the covered episodes."])

# %% [markdown]
# ## The clock versus the physics
#
# Each checkpoint below τ at the paper's clock (remaining-budget campaign, U_R < τ) is classified by its
# status at H = 240 in the fixed-clock campaign. It *needs more time* when L_H ≥ τ, is *not recoverable by
# this expert up to H* when U_H < τ, and is *unresolved* otherwise. An episode is *clock-only* when all of
# its below-τ checkpoints need more time, and *not recoverable* when any of them is not recoverable. The
# rows give episode counts per source group and per failure type, where the type is taken from the source
# episode's trace (docs/method.md §2). The share is of the episodes with a below-τ checkpoint, with a Wilson
# 95 % interval.

# %%
remaining_curves = full[full["source_episode_id"].isin(covered)]
long_curves = curves_at_horizon(fixed, LONG_H, tau=TAU)
decomposition = horizon_decomposition(remaining_curves, long_curves, tau=TAU)
by_group = decomposition_by_group(decomposition, episodes, by=("source_group", "failure_type"))
below = decomposition["below_remaining"]
display(note(
    f"{len(covered)} episodes, {len(decomposition)} paired checkpoints: {int(below.sum())} below τ at the "
    f"remaining-budget clock (U < τ); {int(decomposition['point_below_remaining'].sum())} with p̂ < τ, of which "
    f"{int((decomposition['point_below_remaining'] & decomposition['point_reaches_tau']).sum())} reach p̂ ≥ τ at "
    f"h = {LONG_H}. Below-τ checkpoints by class: " + ", ".join(
        f"{name.replace('_', ' ')} {int((decomposition['class'] == name).sum())}"
        for name in ("needs_more_time", "not_recoverable", "unresolved")) + "."))
for shown in episode_class_tables(by_group):
    display(shown)

# %% [markdown]
# The same decomposition for the degraded-scripted-expert comparison campaign, on the failed episodes its
# fixed-clock subset branches. Its episodes record the perturbation the source expert drew (`failure_mode`),
# which gives the failure type directly.

# %%
DEGRADED_FIXED = DATA_DIR / "branch_outcomes_clock_fixed.parquet"
DEGRADED = DATA_DIR / "branch_outcomes.parquet"
DEGRADED_EPISODES = DATA_DIR / "source_episodes.parquet"
if DEGRADED_FIXED.exists() and DEGRADED.exists() and DEGRADED_EPISODES.exists():
    degraded_fixed = read_table(DEGRADED_FIXED, "branch_outcomes")
    degraded_episodes = read_table(DEGRADED_EPISODES, "episodes")
    degraded_ids = set(degraded_fixed["source_episode_id"])
    degraded_remaining = curve_table(read_table(DEGRADED, "branch_outcomes"))
    degraded_decomposition = horizon_decomposition(
        degraded_remaining[degraded_remaining["source_episode_id"].isin(degraded_ids)],
        curves_at_horizon(degraded_fixed, LONG_H, tau=TAU), tau=TAU)
    degraded_episodes = degraded_episodes.assign(source_group="degraded scripted expert")
    by = ("failure_mode",) if "failure_mode" in degraded_episodes.columns else ("source_group",)
    degraded_groups = decomposition_by_group(degraded_decomposition, degraded_episodes, by=by)
    n_failed = int((~degraded_episodes["success"].astype(bool)).sum())
    display(note(f"Degraded-expert campaign: the fixed-clock subset branches {len(degraded_ids)} of its {n_failed} "
                 "failed episodes."))
    for shown in episode_class_tables(degraded_groups):
        display(shown)
else:
    display(note("The degraded-expert comparison tables (`branch_outcomes.parquet`, "
                 "`branch_outcomes_clock_fixed.parquet`, `source_episodes.parquet`) are not all in the data folder."))

# %% [markdown]
# ## Across experts: a second expert on the same states
#
# Every corpus branch table in the data folder (`branch_outcomes_corpus*.parquet`) is scanned for experts
# other than the scripted primary. Each one is compared with the primary on the states both measured, at
# the same clock. For p̂ per state the page gives Spearman ρ, agreement and Cohen's κ at τ, and the mean
# absolute difference, with percentile bootstrap intervals that resample states (`kintsugi_stats.agreement`;
# states of one episode are not independent, so these intervals are optimistic). For terminal frontiers it
# gives agreement per episode, with Wilson intervals on the episode counts, and it lists the V1–V4 recovery
# starts that lie in episodes whose frontier would move. The decisive comparison is with an *independently
# trained* expert: the from-scratch PPO teacher, whose training did not imitate the scripted expert.

# %%
primary_fixed_curves = long_curves
others = []
for path in sorted(DATA_DIR.glob("branch_outcomes_corpus*.parquet")):
    branch_table = read_table(path, "branch_outcomes")
    for (campaign, expert), rows in branch_table.groupby(["campaign_id", "expert_id"]):
        if expert != PRIMARY_EXPERT and rows["state_id"].isin(remaining["state_id"]).any():
            others.append((path.name, campaign, expert, rows))
independent = [o for o in others if teacher_seed(o[2]) not in (None, *PAPER_TEACHER_SEEDS)]
if not independent:
    display(note("**Not run:** the second-expert campaign (the from-scratch PPO teacher branching the historical "
                 "corpus) has not been run. No corpus branch table in the data folder holds an independently trained "
                 "expert, so the agreement between independently trained experts cannot be shown yet."))
if not others:
    display(note("No corpus branch table holds any expert other than the scripted primary."))

STARTS = DATA_DIR / "recovery" / "recovery_starts.parquet"
starts = pd.read_parquet(STARTS) if STARTS.exists() else None
starts_in = partial(starts_in_episodes, starts, absent=f"{STARTS.name} absent")

comparisons = []
for name, campaign, expert, rows in others:
    clock_remaining = bool((rows["horizon"] == remaining_budget_horizon(rows["checkpoint_step"])).all())
    reference = full if clock_remaining else primary_fixed_curves
    other_curves = curve_table(rows) if clock_remaining else curves_at_horizon(rows, LONG_H)
    both = reference.merge(other_curves, on=["source_episode_id", "checkpoint_index", "state_id"],
                           suffixes=("_primary", "_other"))
    kind = "independently trained" if (name, campaign, expert, rows) in independent else "labelled comparison"
    display(note(f"**{expert_label(expert)}** [{kind}] — `{name}`, campaign `{campaign}`: "
                 f"{rows['state_id'].nunique()} states of {rows['source_episode_id'].nunique()} episodes, "
                 f"{len(rows)} trials, {'remaining-budget' if clock_remaining else 'fixed'} clock; {len(both)} "
                 "states shared with the primary."))
    if len(both) < 2:
        continue
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateAgreementWarning)
        result = teacher_agreement(both["p_hat_primary"], both["p_hat_other"], tau=TAU,
                                   resampling=Resampling(n_resamples=N_RESAMPLES, rng=SEED))
    agreement = result.table.assign(expert=expert_label(expert))[
        ["expert", "metric", "estimate", "lower", "upper", "note"]]
    if agreement["note"].fillna("").eq("").all():
        agreement = agreement.drop(columns="note")
    reasons = {"estimate": "undefined (see the note)", "lower": "undefined (see the note)",
               "upper": "undefined (see the note)", "note": "no note"}
    display(table(agreement, key_columns=2, decimals=3,
                  missing={c: reason for c, reason in reasons.items() if c in agreement.columns}))
    frontiers = frontier_agreement(reference, other_curves, tau=TAU, names=("primary", "other"))
    most_trials = int(rows.groupby("state_id").size().max())
    if wilson_interval(0, most_trials).upper >= TAU:
        display(note(f"At most {most_trials} trials per state: 0/{most_trials} has U = "
                     f"{wilson_interval(0, most_trials).upper:.2f} ≥ τ, so this expert's curves cannot certify any "
                     "checkpoint below τ and have no localized frontier. Their frontier agreement with the primary is "
                     "not informative."))
    display(table(frontier_agreement_summary(frontiers), decimals=3,
                  missing={"median_shift_steps": "no episode has a localized frontier under both experts"}))
    moved = frontiers.loc[~frontiers["same_frontier"], "source_episode_id"]
    display(note(f"Recovery starts in episodes whose frontier differs under {expert_label(expert)}: "
                 f"{starts_in(moved)}."))
    comparisons.append({"label": expert_label(expert), "independent": kind == "independently trained",
                        "spearman": result.spearman, "kappa": result.kappa,
                        "same_frontier": int(frontiers["same_frontier"].sum()), "episodes": len(frontiers),
                        "starts": starts_in(moved)})

# %% [markdown]
# ## What this means for recovery-data selection
#
# The targeted selectors (V3, V4) place their starts at depths between the deviation time and the terminal
# frontier, and the difficulty bins come from p̂. Both are therefore only as meaningful as the frontier is a
# property of the state. The lines below are computed from the tables above.

# %%
n_below_episodes = int(decomposition.groupby("source_episode_id")["below_remaining"].any().sum())
clock_only = by_group[(by_group["grouping"] == "all") & (by_group["category"] == "clock_only")].iloc[0]
not_recoverable = by_group[(by_group["grouping"] == "all") & (by_group["category"] == "not_recoverable")].iloc[0]
clock_frontiers = frontier_agreement(remaining_curves, long_curves, tau=TAU, names=("remaining", "fixed"))
lost = clock_frontiers[(clock_frontiers["frontier_status_remaining"] == "localized")
                       & (clock_frontiers["frontier_status_fixed"] != "localized")]
display(note(f"Clock: of {n_below_episodes} covered episodes with a below-τ stretch at the paper's clock, "
             f"{int(clock_only['count'])} are clock-only "
             f"({wilson_percent(clock_only['count'], clock_only['with_below'])}, Wilson 95 %) and "
             f"{int(not_recoverable['count'])} hold a checkpoint this expert cannot recover within {LONG_H} steps."))
display(note(f"{len(lost)} of {len(clock_frontiers)} covered episodes have a stable frontier at the paper's clock but "
             f"none at h = {LONG_H}; recovery starts in those episodes: {starts_in(lost['source_episode_id'])}."))
if int(clock_only["count"]) == n_below_episodes and n_below_episodes:
    display(note("On the covered episodes the terminal frontier is the remaining episode time, not a state the "
                 "expert cannot recover from. A 'late' start at depth 0.85 is hard because little time is left, so "
                 "V3 and V4 select for time pressure rather than for physically hard states. A selector that should "
                 "target the physics needs p̂ at a fixed horizon, or a frontier defined on it."))
if len(covered) < n_historical:
    display(note(f"This holds for {len(covered)} of {n_historical} historical episodes. The fixed-clock campaign on "
                 f"the other {n_historical - len(covered)} has not been run."))
for comparison in (c for c in comparisons if c["independent"]):
    display(note(f"Expert: {comparison['label']} against the scripted expert — Spearman {comparison['spearman']:.2f}, "
                 f"κ {comparison['kappa']:.2f}; the same terminal frontier in {comparison['same_frontier']} of "
                 f"{comparison['episodes']} episodes "
                 f"({wilson_percent(comparison['same_frontier'], comparison['episodes'])}, Wilson 95 %); recovery "
                 f"starts in episodes whose frontier moves: {comparison['starts']}. Starts chosen by one expert's "
                 "frontiers are only as transferable as this agreement."))
if not independent:
    display(note("Expert: not measured on the corpus. The shipped teacher audit (page 05) shows that the from-scratch "
                 "teacher recovers far fewer audit states than the distilled teachers and ranks them differently. If "
                 "corpus frontiers under that teacher differ as much, recovery starts chosen by the scripted expert's "
                 "frontiers would not transfer to it. A training comparison on its selection would need its own "
                 "recovery demonstrations (recorded by that teacher) and the same seeds-based design as the main "
                 "comparison."))
