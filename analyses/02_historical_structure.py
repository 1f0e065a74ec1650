# %% [markdown]
# # Historical trajectory structure
#
# Do failed rollouts hold several recovery opportunities rather than one failure point? The paper's
# structure summary (frontier, non-monotonicity, islands, frontier position, crossings) of our failed
# source episodes at τ = 0.1 / 0.2 / 0.5, with the paper's values beside ours.
#
# The primary campaign is the paper-style source corpus: failed episodes of the visuomotor
# policy V0 (three training seeds) and of the PPO teacher s42 under Protocol B's disturbance schedule, in
# the paper's 167 : 33 mix, of which the `historical` subset is branched from every checkpoint (k = 10)
# with the 5 → 15 → 30 batch ladder (`data/branch_outcomes_corpus.parquet`). The branch expert is the
# scripted expert with AR(1) action noise (σ 0.3, ρ 0.8), the continuation clock the paper's remaining
# native budget. The earlier campaign on failures of the degraded scripted expert
# (`data/branch_outcomes.parquet`) is kept as a labelled comparison. Without the corpus table the page
# falls back to the degraded-expert campaign and says so.
#
# The paper's numbers come from Isaac Lab (127 failed teacher and VLA episodes, Sec. V "Historical
# trajectory structure"); ours from MuJoCo. They are shown for orientation, not as a target: the tasks,
# experts and restoration protocols differ. Failed episodes are the unit: every percentage carries a
# Wilson 95 % interval on its episode count, ours and (where its counts give one) the paper's.

# %%
REQUIRES = ["branch_outcomes.parquet", "source_episodes.parquet"]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats.curves import (
    checkpoint_spread,
    curve_table,
    structure_summary,
    summarize_curves,
)
from kintsugi_stats.display import figure, legend_below, note, show, table
from kintsugi_stats.display.cells import median_range, number, wilson_share
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.paper import HISTORICAL_FRONTIER_COUNTS, HISTORICAL_STRUCTURE
from kintsugi_stats.protocol import TAU, TAUS
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
CORPUS_TABLE = DATA_DIR / "branch_outcomes_corpus.parquet"
CORPUS_EPISODES = DATA_DIR / "source_corpus" / "source_episodes.parquet"

# the degraded-expert campaign: the comparison row, and the campaign the clock-sensitivity variant shares
branch = read_table(DATA_DIR / "branch_outcomes.parquet", "branch_outcomes")
episodes = read_table(DATA_DIR / "source_episodes.parquet", "episodes")
failed_ids = set(episodes.loc[~episodes["success"].astype(bool), "episode_id"])
degraded_curves = curve_table(branch)
degraded_curves = degraded_curves[degraded_curves["source_episode_id"].isin(failed_ids)]

HAS_CORPUS = CORPUS_TABLE.exists() and CORPUS_EPISODES.exists()
if HAS_CORPUS:
    corpus_episodes = read_table(CORPUS_EPISODES, "episodes")
    corpus_branch = read_table(CORPUS_TABLE, "branch_outcomes")
    failed = ~corpus_episodes["success"].astype(bool)
    if "historical" in corpus_episodes.columns:
        failed &= corpus_episodes["historical"].astype(bool)
    historical = corpus_episodes[failed]
    curves = curve_table(corpus_branch)
    curves = curves[curves["source_episode_id"].isin(set(historical["episode_id"]))]
    primary_episodes = corpus_episodes
    PRIMARY = "source corpus (V0 + teacher, Protocol B disturbed)"
    group_of = historical.set_index("episode_id")["source_group"]
    n_branched = curves["source_episode_id"].nunique()
    display(note(f"Primary campaign: {PRIMARY}. {n_branched} of {len(historical)} historical failed episodes "
                 f"({', '.join(f'{n} {g}' for g, n in historical['source_group'].value_counts().sort_index().items())}) "
                 f"have branch outcomes; {len(corpus_episodes)} failed episodes in the corpus."))
else:
    curves, primary_episodes = degraded_curves, episodes
    PRIMARY = "degraded scripted expert (fallback)"
    display(note(f"`{CORPUS_TABLE.name}` or `source_corpus/source_episodes.parquet` is absent: the primary "
                 "campaign falls back to the degraded-expert campaign (data/README.md, 'Source corpus and "
                 "historical campaign', has the commands that make the corpus)."))
ours = structure_summary(curves, taus=TAUS, episode_lengths=primary_episodes).set_index("tau")
note(f"{curves['source_episode_id'].nunique()} failed source episodes with branch outcomes in the primary "
     f"campaign; {degraded_curves['source_episode_id'].nunique()} in the degraded-expert comparison campaign.")

# %% [markdown]
# ## Historical structure: ours beside paper (Isaac Lab)
#
# "Ours" is the primary campaign named above. Counts are episodes; percentages are of the episodes analysed, with a Wilson 95 % interval on the
# episode count in brackets. Paper cells marked † are computed from the paper's own counts (its frontier
# counts at every τ; its 75.6 % non-monotone share is 96 of 127 episodes, the only count that rounds to
# it).

# %%
N_PAPER = HISTORICAL_STRUCTURE["episodes"]
PAPER = {("n_episodes", tau): N_PAPER for tau in TAUS}
PAPER.update({("frontier_count", tau): count for tau, count in HISTORICAL_FRONTIER_COUNTS.items()})
PAPER.update({(metric, TAU): HISTORICAL_STRUCTURE[metric] for metric in (
    "island_count", "frontier_position_median", "frontier_position_p5", "frontier_position_p95", "mean_crossings")})
PAPER[("non_monotone_count", TAU)] = round(HISTORICAL_STRUCTURE["non_monotone_pct"] * N_PAPER / 100)
assert abs(100 * PAPER[("non_monotone_count", TAU)] / N_PAPER - HISTORICAL_STRUCTURE["non_monotone_pct"]) < 0.05
DERIVED = {("frontier_count", 0.1), ("frontier_count", 0.5), ("non_monotone_count", TAU)}  # † cells
SHARES = {"frontier_pct": "frontier_count", "non_monotone_pct": "non_monotone_count", "island_pct": "island_count"}
METRICS = {
    "n_episodes": "failed episodes analysed",
    "frontier_count": "stable frontier (count)",
    "frontier_pct": "stable frontier (%) [Wilson 95 %]",
    "all_below_count": "all checkpoints below τ (count)",
    "none_count": "no stable frontier (count)",
    "non_monotone_count": "non-monotone: separated rise (count)",
    "non_monotone_pct": "non-monotone: separated rise (%) [Wilson 95 %]",
    "island_count": "with recovery islands (count)",
    "island_pct": "with recovery islands (%) [Wilson 95 %]",
    "frontier_position_median": "frontier position, median (t_f / episode length)",
    "frontier_position_p5": "frontier position, p5",
    "frontier_position_p95": "frontier position, p95",
    "mean_crossings": "threshold crossings per curve (mean)",
}


NOT_IN_PAPER = "the paper gives no value at this τ"
NO_FRONTIER = "no stable frontier in these episodes, so no frontier position"


rows = []
for metric, label in METRICS.items():
    row = {"metric": label}
    for tau in TAUS:
        if metric in SHARES:
            row[f"ours τ={tau}"] = wilson_share(ours.loc[tau, SHARES[metric]], ours.loc[tau, "n_episodes"])
        else:
            row[f"ours τ={tau}"] = number(ours.loc[tau, metric])
    for tau in TAUS:
        if metric in SHARES:
            key = (SHARES[metric], tau)
            row[f"paper (Isaac Lab) τ={tau}"] = wilson_share(PAPER.get(key), N_PAPER, derived=key in DERIVED)
        else:
            row[f"paper (Isaac Lab) τ={tau}"] = number(PAPER.get((metric, tau)), derived=(metric, tau) in DERIVED)
    rows.append(row)
table(pd.DataFrame(rows), missing={**{f"paper (Isaac Lab) τ={tau}": NOT_IN_PAPER for tau in TAUS},
                                   **{f"ours τ={tau}": NO_FRONTIER for tau in TAUS}},
      notes=["† computed from the paper's own counts."])

# %% [markdown]
# ## By source group, and the degraded-expert campaign
#
# The primary campaign split by where each failure came from (`source_group` of the corpus episodes: the
# visuomotor V0 and the PPO teacher s42), beside the degraded-expert campaign (comparison, not the
# paper's kind of failure) and the paper. Percentages of episodes carry a Wilson 95 % interval on the
# episode count. The checkpoint rows pool the checkpoints of a column's episodes without an interval
# (checkpoints of one episode are not independent): the share of states whose continuations differ in
# outcome (0 < p̂ < 1), and the share of the variance of p̂ that the checkpoint step alone explains
# (η² of p̂ on the step as a factor, `kintsugi_stats.curves.variance_explained_by_step`): near 1 when
# every curve falls on the same schedule in time, lower when the state sets p̂.

# %%
GROUP_LABELS = {"v0": "V0 (visuomotor)", "teacher": "PPO teacher s42"}
columns = {}
if HAS_CORPUS:
    columns["corpus: all"] = (curves, primary_episodes)
    present = set(historical["source_group"])
    for group in [g for g in GROUP_LABELS if g in present] + sorted(present - set(GROUP_LABELS)):
        ids = set(group_of.index[group_of == group])
        columns[f"corpus: {GROUP_LABELS.get(group, group)}"] = (
            curves[curves["source_episode_id"].isin(ids)], primary_episodes)
columns["degraded expert (comparison)"] = (degraded_curves, episodes)


group_rows = {}
for name, (c, episode_table) in columns.items():
    summary = structure_summary(c, taus=TAUS, episode_lengths=episode_table).set_index("tau")
    spread = checkpoint_spread(c, tau=TAU)
    column = {}
    for tau in TAUS:
        s_tau = summary.loc[tau]
        n = int(s_tau["n_episodes"])
        column[(f"τ = {tau}", "failed episodes")] = str(n)
        column[(f"τ = {tau}", "stable frontier (%) [Wilson 95 %]")] = wilson_share(s_tau["frontier_count"], n)
        column[(f"τ = {tau}", "non-monotone: separated rise (%) [Wilson 95 %]")] = wilson_share(
            s_tau["non_monotone_count"], n)
        column[(f"τ = {tau}", "with recovery islands (%) [Wilson 95 %]")] = wilson_share(s_tau["island_count"], n)
        column[(f"τ = {tau}", "threshold crossings per curve (mean)")] = f"{s_tau['mean_crossings']:.2f}"
        column[(f"τ = {tau}", "frontier position, median (p5, p95) over frontiers")] = median_range(
            s_tau["frontier_position_median"], s_tau["frontier_position_p5"], s_tau["frontier_position_p95"],
            s_tau["frontier_count"])
    column[("checkpoints", "checkpoints (states)")] = str(spread["checkpoints"])
    column[("checkpoints", "continuations (trials)")] = str(spread["trials"])
    column[("checkpoints", "checkpoints with 0 < p̂ < 1 (%)")] = (
        f"{spread['interior_pct']:.1f} ({spread['interior_count']})")
    column[("checkpoints", f"checkpoints with p̂ ≥ {TAU:g} (%)")] = (
        f"{spread['at_or_above_pct']:.1f} ({spread['at_or_above_count']})")
    column[("checkpoints", "checkpoint p̂, mean")] = f"{spread['mean_p_hat']:.3f}"
    column[("checkpoints", "variance of p̂ explained by checkpoint step (η², %)")] = (
        f"{100 * spread['step_variance_explained']:.1f}")
    group_rows[name] = column

paper_column = {}
for tau in TAUS:
    paper_column[(f"τ = {tau}", "failed episodes")] = str(N_PAPER)
    for label, metric in (("stable frontier (%) [Wilson 95 %]", "frontier_count"),
                          ("non-monotone: separated rise (%) [Wilson 95 %]", "non_monotone_count"),
                          ("with recovery islands (%) [Wilson 95 %]", "island_count")):
        paper_column[(f"τ = {tau}", label)] = wilson_share(PAPER.get((metric, tau)), N_PAPER,
                                                        derived=(metric, tau) in DERIVED)
    paper_column[(f"τ = {tau}", "threshold crossings per curve (mean)")] = number(PAPER.get(("mean_crossings", tau)))
    paper_column[(f"τ = {tau}", "frontier position, median (p5, p95) over frontiers")] = median_range(
        PAPER.get(("frontier_position_median", tau)), PAPER.get(("frontier_position_p5", tau)),
        PAPER.get(("frontier_position_p95", tau)), PAPER.get(("frontier_count", tau)), decimals=3)
group_rows["paper (Isaac Lab)"] = paper_column
group_table = pd.DataFrame(group_rows)
group_table.index.names = ["", "metric"]
table(group_table, missing={**{name: NO_FRONTIER for name in columns},
                            "paper (Isaac Lab)": "not given by the paper (no value at this τ, or no checkpoint counts)"},
      notes=["† computed from the paper's own counts."])

# %% [markdown]
# The curves themselves, one line per failed episode (p̂ at each checkpoint against its step), for each
# column of the table above; dotted: τ = 0.2.

# %%
fig, axes = figure(1, len(columns), height_in=3.4, sharey=True, squeeze=False)
for ax, (name, (c, _)) in zip(axes[0], columns.items()):
    for _, curve in c.groupby("source_episode_id"):
        ax.plot(curve["checkpoint_step"], curve["p_hat"], color="tab:blue", lw=0.7, alpha=0.35)
    ax.axhline(TAU, color="black", ls=":", lw=1)
    ax.set_title(f"{name}\n({c['source_episode_id'].nunique()} episodes)", fontsize=10)
    ax.set_xlabel("checkpoint step (control steps)")
axes[0][0].set_ylabel("p̂")
show(fig)

# %% [markdown]
# ## Structure rates by threshold
#
# Bars: our percentages of failed episodes with Wilson 95 % intervals on the episode counts; ◆: the
# paper's (Isaac Lab) value where it reports one or its counts give one. Right: where the stable
# frontier sits, ours (histogram, our median and p5 / p95 in blue) against the paper's (black).

# %%
fig, (ax, ax_pos) = figure(1, 2, height_in=4.6, gridspec_kw={"width_ratios": [3, 2]})
width = 0.25
x = np.arange(len(TAUS))
for k, (label, share) in enumerate({"stable frontier": "frontier_pct", "non-monotone": "non_monotone_pct",
                                    "recovery islands": "island_pct"}.items()):
    offset = (k - 1) * width
    count = ours[SHARES[share]].to_numpy()
    n = ours["n_episodes"].to_numpy()
    lower, upper = wilson_interval(count, n)
    pct = 100 * count / n
    ax.bar(x + offset, pct, width, yerr=[pct - 100 * lower, 100 * upper - pct], capsize=3, label=f"ours: {label}")
    paper = {tau: 100 * PAPER[(SHARES[share], tau)] / N_PAPER for tau in TAUS if (SHARES[share], tau) in PAPER}
    px = [x[i] + offset for i, tau in enumerate(TAUS) if tau in paper]
    ax.plot(px, [paper[tau] for tau in TAUS if tau in paper], "D", color="black", ms=6,
            label="paper (Isaac Lab)" if k == 0 else None)
ax.set_xticks(x, [f"τ = {tau}" for tau in TAUS])
ax.set_ylabel("failed episodes (%)")
ax.set_ylim(0, 105)
ax.set_title("Structure of failed-episode curves")

per_curve = summarize_curves(curves, tau=TAU, episode_lengths=primary_episodes)
positions = per_curve.loc[per_curve["frontier_status"] == "localized", "frontier_position"].astype(float)
ax_pos.hist(positions, bins=np.linspace(0, 1, 21), color="tab:blue", alpha=0.5, label="ours")
for q, style in (("frontier_position_p5", ":"), ("frontier_position_median", "-"), ("frontier_position_p95", ":")):
    ax_pos.axvline(PAPER[(q, TAU)], color="black", ls=style, lw=1.2)
    if np.isfinite(ours.loc[TAU, q]):
        ax_pos.axvline(ours.loc[TAU, q], color="tab:blue", ls=style, lw=1.8)
ax_pos.plot([], [], color="tab:blue", lw=1.8, label=f"ours median {ours.loc[TAU, 'frontier_position_median']:.2f}, p5/p95 dotted")
ax_pos.plot([], [], color="black", lw=1.2,
            label=f"paper (Isaac Lab) median {HISTORICAL_STRUCTURE['frontier_position_median']:.3f}, p5/p95 dotted")
ax_pos.set_xlabel("frontier position (frontier step / episode length)")
ax_pos.set_ylabel("episodes with a localized frontier")
ax_pos.set_title(f"Frontier position at τ = {TAU:g}")
legend_below(fig, ncol=3)
show(fig)

# %% [markdown]
# ## Clock sensitivity: remaining budget vs a fixed 240-step horizon
#
# The paper's accounting gives a continuation at most 240 policy steps *within the snapshot's remaining
# native budget of 250*, so late checkpoints get little time whatever the physical state. The labelled
# variant (`--clock fixed`) branches the same snapshots with the same expert, seeds and ladder but gives
# every continuation 240 steps. It is run on the 127 historical episodes of the source corpus
# (`branch_outcomes_corpus_clock_fixed.parquet`; the primary campaign's own
# episodes) and 14 of the 42 episodes of the degraded-expert campaign (`branch_outcomes_clock_fixed.parquet`). In each table both
# columns are the same failed episodes; percentages are of those episodes with a Wilson 95 % interval on
# the episode count; the p̂ rows weight checkpoints equally and the success row pools trials (no interval:
# trials of one state are not independent).

# %%
from kintsugi_stats.curves import clock_study, paired_threshold_shift

CLOCK_STUDIES = {  # name -> (fixed-clock table, the remaining-budget table it pairs with, its failed ids, episodes)
    "source corpus (127 historical episodes)": (DATA_DIR / "branch_outcomes_corpus_clock_fixed.parquet",
                             corpus_branch if HAS_CORPUS else None,
                             set(historical["episode_id"]) if HAS_CORPUS else set(),
                             corpus_episodes if HAS_CORPUS else None),
    "degraded-expert campaign": (DATA_DIR / "branch_outcomes_clock_fixed.parquet", branch, failed_ids, episodes),
}
CLOCK_NAMES = ("remaining budget (paper)", "fixed 240 steps")

clock_results = {}
for study, (path, reference, ids, episode_table) in CLOCK_STUDIES.items():
    if not path.exists() or reference is None:
        display(note(f"{study}: `{path.name}` (or its remaining-budget campaign) is absent, skipped "
                     "(data/README.md, 'Clock sensitivity', has the command that makes it)."))
        continue
    clock_results[study] = clock_study(reference, read_table(path, "branch_outcomes"), ids,
                                       episode_lengths=episode_table, tau=TAU, names=CLOCK_NAMES)
    display(note(f"**{study}**: {len(clock_results[study].episode_ids)} failed episodes branched under both clocks, τ = {TAU:g}."))
    clock_columns = {}
    for name, row in clock_results[study].summary.iterrows():
        n_row = int(row["n_episodes"])
        clock_columns[name] = {
            "failed episodes": str(n_row),
            "stable frontier (%) [Wilson 95 %]": wilson_share(row["frontier_count"], n_row),
            "no stable frontier (count)": str(int(row["none_count"])),
            "non-monotone: separated rise (%) [Wilson 95 %]": wilson_share(row["non_monotone_count"], n_row),
            "with recovery islands (%) [Wilson 95 %]": wilson_share(row["island_count"], n_row),
            "threshold crossings per curve (mean)": number(float(row["mean_crossings"])),
            "frontier position, median (p5, p95)": median_range(
                row["frontier_position_median"], row["frontier_position_p5"], row["frontier_position_p95"],
                row["frontier_count"], unit="frontiers"),
            "checkpoints": str(int(row["checkpoints"])),
            "checkpoint p̂, mean": f"{row['mean_p_hat']:.3f}",
            "checkpoints with p̂ ≥ τ (%)": f"{row['at_or_above_pct']:.1f}",
            "checkpoints with 0 < p̂ < 1 (%)": f"{row['interior_pct']:.1f}",
            "continuation success, trials pooled (%)": f"{row['trial_success_pct']:.1f} of {int(row['trials'])}",
        }
    display(table(pd.DataFrame(clock_columns).rename_axis(f"at τ = {TAU:g}"), missing=NO_FRONTIER))

# %% [markdown]
# What share of a curve is the clock: of the checkpoints whose p̂ is below τ = 0.2 under the paper's
# remaining-budget clock, the share that reaches τ when the same snapshot gets a fixed 240 steps
# (`kintsugi_stats.curves.paired_threshold_shift`, checkpoints paired by state). Episodes whose whole
# below-τ stretch is lifted carry a Wilson 95 % interval on their count.

# %%
for study, result in clock_results.items():
    shift = paired_threshold_shift(*result.curves.values(), tau=TAU)
    lifted, below = int(shift["lifted"].sum()), int(shift["below_reference"].sum())
    with_below = shift["below_reference"] > 0
    all_clock = int((with_below & (shift["lifted"] == shift["below_reference"])).sum())
    kept = shift.loc[with_below & (shift["lifted"] < shift["below_reference"]), "source_episode_id"].tolist()
    study_episodes = CLOCK_STUDIES[study][3]
    if "failure_mode" in study_episodes.columns:  # the degraded source expert's drawn perturbation, when recorded
        modes = study_episodes.set_index("episode_id")["failure_mode"]
        kept = [f"{episode_id} ({modes[episode_id]})" for episode_id in kept]
    display(note(f"**{study}**: of the {below} checkpoints below τ = {TAU:g} under the remaining-budget clock, {lifted} "
          f"({100 * lifted / max(below, 1):.0f} %) reach τ with a fixed 240-step horizon; the reverse happens at "
          f"{int(shift['lowered'].sum())} checkpoints. In {all_clock} of {int(with_below.sum())} episodes "
          f"({wilson_share(all_clock, int(with_below.sum()))}, Wilson 95 %) every below-τ checkpoint is lifted: there the "
          f"unrecoverable stretch of the curve is the clock alone. Curves whose below-τ stretch survives the "
          f"fixed clock: {len(kept)} ({', '.join(kept[:8]) or 'none'}{' …' if len(kept) > 8 else ''})."))
    display(table(shift.rename(columns=lambda c: c.replace("_", " ")), decimals=3))

for study, result in clock_results.items():
    fig, (ax_curve, ax_hist) = figure(1, 2, height_in=4.2, gridspec_kw={"width_ratios": [3, 2]})
    for (name, c), color in zip(result.curves.items(), ("tab:blue", "tab:orange")):
        for k, (_, curve) in enumerate(c.groupby("source_episode_id")):
            ax_curve.plot(curve["checkpoint_step"], curve["p_hat"], color=color, lw=0.8, alpha=0.6,
                          label=name if k == 0 else None)
        ax_hist.hist(c["p_hat"], bins=np.linspace(0, 1, 11), color=color, alpha=0.5, label=name)
    ax_curve.axhline(TAU, color="black", ls=":", lw=1, label=f"τ = {TAU:g}")
    ax_curve.set_xlabel("checkpoint step (control steps)")
    ax_curve.set_ylabel("p̂")
    ax_curve.set_title(f"{study}: per-episode curves under both clocks")
    ax_hist.set_xlabel("checkpoint p̂")
    ax_hist.set_ylabel("checkpoints")
    ax_hist.set_title("p̂ distribution")
    legend_below(fig, axes=[ax_curve], ncol=3)
    show(fig)

# %% [markdown]
# ## Watch the rollouts
#
# One failed source episode of the corpus and three continuations branched from it, as clips a reader can
# play (scene view | wrist view at the recorded 96 × 96 pixels; the banner gives the episode clock and the
# outcome). The episode is picked by a fixed rule (`kintsugi_sim.policy.media`): the first historical V0 s42
# failure whose terminal frontier at τ = 0.2 sits at the corpus's median frontier step and whose last
# checkpoint before the frontier has 0 < p̂ < 1. The episode itself is shown as its 25 shipped checkpoints,
# each restored exactly and shown at the episode's own speed (one checkpoint per 10 control steps), the
# banner giving each checkpoint's p̂ (green at or above τ, red below); the continuations are the campaign's
# own trials (scripted expert with AR(1) noise, the trial's branch seed), re-run from the restored
# checkpoint, each with the outcome its row in `branch_outcomes_corpus.parquet` records. Files:
# `data/media/` (`manifest.json` names each clip's state, seed, outcome and the command that renders it
# again). Size budget of this page: page ≤ 2.5 MB, of which media ≤ 0.6 MB.

# %%
from kintsugi_stats.display.media import MediaPage

media = MediaPage(DATA_DIR, "02", media_budget_mb=0.6, page_budget_mb=2.5)
display(media.budget_note())
if media.items:
    film = media.item("p02-source-episode")
    continuations = [media.item(i) for i in media.ids("p02-continuation")]
    shown_curve = curves[curves["source_episode_id"] == film.record["start_id"]] if HAS_CORPUS else curves.iloc[:0]
    if not shown_curve.empty:
        fig, ax = figure(width_px=800, height_in=3.2)
        ax.plot(shown_curve["checkpoint_step"], shown_curve["p_hat"], "o-", color="tab:blue", ms=4,
                label="p̂ at each checkpoint (30 continuations)")
        ax.fill_between(shown_curve["checkpoint_step"], shown_curve["lower"], shown_curve["upper"], color="tab:blue",
                        alpha=0.15, label="Wilson 95 %")
        ax.axhline(TAU, color="black", ls=":", lw=1, label=f"τ = {TAU:g}")
        for item, marker in zip(continuations, ("^", "v", "x")):
            step = item.record["checkpoint_step"]
            p = float(shown_curve.loc[shown_curve["checkpoint_step"] == step, "p_hat"].iloc[0])
            ax.plot([step], [p], marker, color="tab:green" if item.outcome["success"] else "tab:red", ms=9,
                    label=f"clip: trial {item.record['trial_index']} from step {step}, "
                          f"{'success' if item.outcome['success'] else item.outcome['termination']}")
        ax.set_xlabel("checkpoint step (control steps)")
        ax.set_ylabel("p̂")
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(f"Recoverability curve of {film.record['start_id']}")
        legend_below(fig, ncol=2)
        show(fig)
    display(media.gallery([film.item_id]))
    display(media.image("p02-frontier-strip", caption="The checkpoints around the terminal frontier, restored from "
                        "the shipped snapshots: p̂ with its successes / trials under each (green ≥ τ, red < τ)."))
    display(media.gallery([item.item_id for item in continuations]))
