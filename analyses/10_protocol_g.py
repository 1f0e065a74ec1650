# %% [markdown]
# # Protocol G: shifted clutter–physics pool, frozen set and teacher recovery
#
# Does the PPO teacher (seed 42) recover from a frozen, difficulty-balanced set of states under shifted
# clutter and physics?
#
# Eight conditions (clutter seeds 20261706–20261709 × high friction / heavy object)
# each contribute teacher candidates (16 envs × 160 control steps, snapshots every 20 steps, two cube
# XY/yaw perturbations of each); 15 calibration continuations bin every candidate into hard [0.2, 0.5),
# medium [0.5, 0.8) and easy [0.8, 1]; a state-ID-hash order and a round-robin across conditions freeze
# 30 states per bin; the teacher then gets 5 fresh attempts per frozen state under a separate seed
# schedule, and 4 nominal-start episodes per condition. The paper's values (Isaac Lab) stand beside ours.
#
# MuJoCo has a single sliding-friction coefficient per contact: the target's **static** draw is written
# into it; the **dynamic** draw is recorded (Table I below) but does not act in the simulation.
#
# These tables were regenerated on 2026-12-22 with fixed physics: the env now recomputes MuJoCo's
# mass-derived constants whenever it writes an episode's cube mass (docs/method.md §4, "Scaled physics,
# divergence and batch independence"). The superseded v1 tables, whose heavy-object continuations
# diverged, are kept in `data/protocol_g/superseded_v1/`; the last section sets the two side by side.

# %%
REQUIRES = [
    "protocol_g/conditions.parquet",
    "protocol_g/pool_episodes.parquet",
    "protocol_g/pool_bins.parquet",
    "protocol_g/frozen_set.parquet",
    "protocol_g/frozen_set.parquet.sha256.json",
    "protocol_g/teacher_eval.parquet",
    "protocol_g/calibration_outcomes.parquet",
]

import os
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import Resampling, state_bootstrap_ci
from kintsugi_stats.condition_ids import protocol_g_condition_id
from kintsugi_stats.display import (
    count,
    figure,
    fit_xtick_labels,
    legend_right,
    note,
    percent,
    percent_interval,
    show,
    table,
)
from kintsugi_stats.display.cells import value_range
from kintsugi_stats.display.rates import count_cells, count_column
from kintsugi_stats.divergence import divergence_by_profile, divergence_counts
from kintsugi_stats.frozen_set import BELOW_BIN, BINS, read_frozen_set
from kintsugi_stats.intervals import wilson_interval
from kintsugi_stats.paper import (
    PHYSICS_PROFILES,
    PROTOCOL_G_BINS,
    PROTOCOL_G_CONDITIONS,
    PROTOCOL_G_POOL,
    PROTOCOL_G_TEACHER,
)
from kintsugi_stats.success_rates import mean_of_seed_rates
from kintsugi_stats.tables import read_table

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data")) / "protocol_g"
SEED = 20261708  # bootstrap seed (the evaluation campaign seed)
N_RESAMPLES = 10_000
BIN_NAMES = [name for name, _, _ in BINS]
SELECTABLE_FROM = BINS[0][1]  # p̂ of the hard bin's lower edge: candidates below it are never selected

conditions = pd.read_parquet(DATA_DIR / "conditions.parquet")
episodes = read_table(DATA_DIR / "pool_episodes.parquet", "episodes")
pool = pd.read_parquet(DATA_DIR / "pool_bins.parquet")
frozen, frozen_record = read_frozen_set(DATA_DIR / "frozen_set.parquet")  # checks the recorded SHA-256
evaluation = read_table(DATA_DIR / "teacher_eval.parquet", "eval_outcomes")
calibration = pd.read_parquet(DATA_DIR / "calibration_outcomes.parquet", columns=["state_id", "termination"])
recovery = evaluation[evaluation["track"] == "recovery"]
nominal = evaluation[evaluation["track"] == "nominal_start"]
order = conditions.sort_values("round_robin_order")["condition_id"].tolist()
display(note(f"{len(pool)} candidates, {len(frozen)} frozen states (sha256 `{frozen_record['sha256'][:12]}…`), "
             f"{len(recovery)} recovery attempts, {len(nominal)} nominal-start episodes."))

# %% [markdown]
# ## Conditions
#
# The target is always the task's cube at scale 1.23; the four distractors share one object family, drawn
# from the clutter seed, at the same scale.

# %%
table(conditions[["condition_id", "clutter_seed", "profile", "target_family", "distractor_family", "target_scale",
                  "num_distractors"]].rename(columns=lambda c: c.replace("_", " ")), decimals=2)

# %% [markdown]
# ## Table I — physics profiles as drawn, beside the paper's ranges
#
# One draw per collection episode (uniform in the profile's range). Only the static coefficient acts in
# MuJoCo (its single sliding friction); the dynamic coefficient is drawn and recorded only.

# %%
profile_of = conditions.set_index("condition_id")["profile"]
drawn = episodes.assign(profile=episodes["condition_id"].map(profile_of))


table_one = []
for row in PHYSICS_PROFILES.itertuples():
    ours = drawn[drawn["profile"] == row.profile]
    table_one.append({
        "profile": row.profile, "episodes drawn": len(ours),
        "static friction (ours, drawn; acts as MuJoCo friction)": value_range(*ours["static_friction"].agg(["min", "max"])),
        "static friction (paper range)": f"{row.static_friction_low:.2f}–{row.static_friction_high:.2f}",
        "dynamic friction (ours, drawn; recorded only)": value_range(*ours["dynamic_friction"].agg(["min", "max"])),
        "dynamic friction (paper range)": f"{row.dynamic_friction_low:.2f}–{row.dynamic_friction_high:.2f}",
        "mass multiplier (ours, drawn)": value_range(*ours["mass_multiplier"].agg(["min", "max"])),
        "mass multiplier (paper range)": f"{row.mass_scale_low:.2f}–{row.mass_scale_high:.2f}",
    })
table(pd.DataFrame(table_one).set_index("profile").T.rename_axis(index="profile", columns=None))

# %% [markdown]
# ## Calibration pool: candidates per bin and condition
#
# Bin of each candidate from its 15 calibration continuations; "below" (p̂ < 0.2) stays in the pool
# records and is never selected. Paper: 3,016 candidates, 450 below 0.2.

# %%
bin_order = [BELOW_BIN, *BIN_NAMES]
per_cell = (pool.groupby(["condition_id", "bin"]).size().unstack(fill_value=0)
            .reindex(index=order, columns=bin_order, fill_value=0))
per_kind = pool.groupby(["candidate_kind", "bin"]).size().unstack(fill_value=0).reindex(columns=bin_order,
                                                                                        fill_value=0)
colors = {BELOW_BIN: "tab:gray", "hard": "tab:red", "medium": "tab:orange", "easy": "tab:green"}
fig, ax = figure(width_px=900, height_in=4.4)
bottom = np.zeros(len(per_cell))
for name in bin_order:
    ax.bar(range(len(per_cell)), per_cell[name], bottom=bottom, color=colors[name], label=name)
    bottom += per_cell[name].to_numpy()
ax.set_xticks(range(len(per_cell)), [c.replace("G-", "").replace("_", " ") for c in per_cell.index])
fit_xtick_labels(ax)
ax.set_ylabel("candidates")
ax.set_title(f"Calibration pool: {len(pool)} candidates (paper {PROTOCOL_G_POOL['states']}); "
             f"below {SELECTABLE_FROM}: {int(per_cell[BELOW_BIN].sum())} (paper {PROTOCOL_G_POOL['below_0_2']})")
legend_right(ax, title="bin")
show(fig)
pool_counts = pd.concat({"condition": per_cell, "candidate kind": per_kind}).assign(total=lambda d: d.sum(axis=1))
pool_counts.loc[("all", "all candidates"), :] = per_cell.sum().tolist() + [int(per_cell.to_numpy().sum())]
table(pool_counts.astype(int).rename_axis(index=["rows by", "rows"], columns=None))

# %% [markdown]
# ## Table III — per condition: frozen states, nominal starts, recovery, beside the paper

# %%
paper_rows = PROTOCOL_G_CONDITIONS.assign(
    condition_id=lambda d: [protocol_g_condition_id(s, p) for s, p in zip(d["clutter_seed"], d["profile"])]).set_index("condition_id")
rows = []
for cid in order:
    rec = recovery[recovery["condition_id"] == cid]
    nom = nominal[nominal["condition_id"] == cid]
    ref = paper_rows.loc[cid]
    rows.append({
        "condition": cid, "distractors": conditions.set_index("condition_id").loc[cid, "distractor_family"],
        "states (ours)": int((frozen["condition_id"] == cid).sum()), "states (paper)": int(ref["states"]),
        "nominal (ours)": count(nom["success"].sum(), len(nom)),
        "nominal (paper)": count(ref["nominal_successes"], ref["nominal_episodes"]),
        "recovery (ours)": count(rec["success"].sum(), len(rec)),
        "recovery (paper)": count(ref["recovery_successes"], ref["recovery_attempts"]),
    })
rows.append({
    "condition": "total", "distractors": None,
    "states (ours)": len(frozen), "states (paper)": int(PROTOCOL_G_CONDITIONS["states"].sum()),
    "nominal (ours)": f"{int(nominal['success'].sum())}/{len(nominal)}",
    "nominal (paper)": f"{PROTOCOL_G_POOL['nominal_successes']}/{PROTOCOL_G_POOL['nominal_episodes']}",
    "recovery (ours)": f"{int(recovery['success'].sum())}/{len(recovery)}",
    "recovery (paper)": f"{PROTOCOL_G_TEACHER['successes']}/{PROTOCOL_G_TEACHER['attempts']}",
})
table(pd.DataFrame(rows), missing={"distractors": "every condition's distractors"},
      notes=["Nominal and recovery cells: successes/attempts."])

# %% [markdown]
# ## Recovery by difficulty bin
#
# Bars: successes / attempts per bin (30 states × 5 attempts when every bin is full), with the state
# bootstrap 95 % interval (attempts of a state resampled together); diamonds: the paper.

# %%
streams = np.random.SeedSequence(SEED).spawn(1 + len(BIN_NAMES))
paper_bins = PROTOCOL_G_BINS.set_index("bin")
bin_rows = []
for name, stream in zip(BIN_NAMES, streams[1:]):
    part = recovery[recovery["bin"] == name]
    boot = state_bootstrap_ci(part, cluster="start_id", outcome="success",
                              resampling=Resampling(n_resamples=N_RESAMPLES, rng=stream))
    bin_rows.append({"bin": name, "states": part["start_id"].nunique(), "successes": int(part["success"].sum()),
                     "attempts": len(part), "rate (%)": 100 * boot.estimate, "lower (%)": 100 * boot.lower,
                     "upper (%)": 100 * boot.upper,
                     "paper": f"{paper_bins.loc[name, 'successes']}/{paper_bins.loc[name, 'attempts']}",
                     "paper (%)": 100 * paper_bins.loc[name, "successes"] / paper_bins.loc[name, "attempts"]})
by_bin = pd.DataFrame(bin_rows).set_index("bin")
fig, ax = figure(width_px=760, height_in=4.0)
x = np.arange(len(by_bin))
ax.bar(x, by_bin["rate (%)"], color=[colors[b] for b in by_bin.index], alpha=0.8, label="ours (MuJoCo)")
ax.errorbar(x, by_bin["rate (%)"], yerr=[by_bin["rate (%)"] - by_bin["lower (%)"], by_bin["upper (%)"] - by_bin["rate (%)"]],
            fmt="none", color="black", capsize=4)
ax.scatter(x, by_bin["paper (%)"], marker="D", color="black", zorder=3, label="paper (Isaac Lab)")
ax.set_xticks(x, [f"{b}\n[{lo}, {hi}{']' if hi == 1.0 else ')'}" for b, lo, hi in BINS])
ax.set_ylabel("teacher recovery (%)")
ax.set_ylim(0, 105)
legend_right(ax)
show(fig)
table(pd.DataFrame({
    "bin": by_bin.index, "states": by_bin["states"],
    "successes": [count(k, n) for k, n in zip(by_bin["successes"], by_bin["attempts"])],
    "recovery [state bootstrap 95 %]": [percent_interval(r / 100, lo / 100, hi / 100, decimals=2) for r, lo, hi in
                                        zip(by_bin["rate (%)"], by_bin["lower (%)"], by_bin["upper (%)"])],
    "paper": by_bin["paper"], "paper recovery": [percent(v / 100, decimals=2) for v in by_bin["paper (%)"]],
}).reset_index(drop=True))

# %% [markdown]
# ## Aggregate recovery, interval and recovery time
#
# The aggregate is over a difficulty-balanced set that excludes candidates below 0.2, so it is not a
# population-average recovery rate (as the paper notes). Recovery time counts policy actions only
# (0.02 s each); warm-up successes are listed separately with zero recovery time.

# %%
boot = state_bootstrap_ci(recovery, cluster="start_id", outcome="success",
                          resampling=Resampling(n_resamples=N_RESAMPLES, rng=streams[0]))
k, n = int(recovery["success"].sum()), len(recovery)
wl, wu = wilson_interval(k, n)
successes = recovery[recovery["success"]]
diverged_attempts = divergence_counts(evaluation).iloc[0]
diverged_continuations = divergence_counts(calibration).iloc[0]
paper_rate = PROTOCOL_G_TEACHER["pct"] / 100
summary = pd.DataFrame([
    {"quantity": "recovery successes / attempts", "ours": count(k, n),
     "paper": count(PROTOCOL_G_TEACHER["successes"], PROTOCOL_G_TEACHER["attempts"])},
    {"quantity": f"recovery, state bootstrap 95 % CI ({N_RESAMPLES} resamples, seed {SEED})",
     "ours": percent_interval(k / n, boot.lower, boot.upper, decimals=2),
     "paper": percent_interval(paper_rate, PROTOCOL_G_TEACHER["ci_low_pct"] / 100,
                               PROTOCOL_G_TEACHER["ci_high_pct"] / 100, decimals=2)},
    {"quantity": "recovery, Wilson 95 % CI, attempts treated as independent",
     "ours": percent_interval(k / n, wl, wu, decimals=2), "paper": None},
    {"quantity": "mean recovery time over successful attempts (s)",
     "ours": f"{successes['recovery_time_s'].mean():.3f} (n = {len(successes)})",
     "paper": f"{PROTOCOL_G_POOL['mean_recovery_time_s']:.3f}"},
    {"quantity": "warm-up successes (zero recovery time)", "ours": str(int(recovery["warmup_success"].sum())),
     "paper": None},
    {"quantity": "nominal-start episodes", "ours": count(nominal["success"].sum(), len(nominal)),
     "paper": count(PROTOCOL_G_POOL["nominal_successes"], PROTOCOL_G_POOL["nominal_episodes"])},
    {"quantity": "terminations of failed attempts",
     "ours": ", ".join(f"{t} {c}" for t, c in recovery.loc[~recovery["success"], "termination"].value_counts().items()),
     "paper": None},
    {"quantity": "diverged simulations (termination 'unstable'), all attempts and calibration continuations",
     "ours": f"{diverged_attempts['diverged']} of {diverged_attempts['rows']} attempts; "
             f"{diverged_continuations['diverged']} of {diverged_continuations['rows']} continuations",
     "paper": None},
])
table(summary, missing={"paper": "the paper reports none"})

# %% [markdown]
# ## V0–V4 on the same frozen set (Table IV's G column)
#
# The downstream campaign (`kintsugi downstream run`, eval kind `G_recovery`) runs every trained policy
# from the same 90 frozen states, each restored in its own condition, one attempt each (the policies are
# deterministic and a restore is exact, so further attempts would repeat it; the v1 evaluation's 5 attempts
# had mixed outcomes in 0 of 1 350 (policy, state) groups) under one seed schedule (campaign `eval_seed_g`)
# shared by every policy. The training seed is the unit of replication: per variant the
# mean of the per-seed recovery rates, the between-seed SD and the t interval on the seed-level rates
# (`kintsugi_stats.downstream.table_iv`); per bin and per condition the pooled successes / attempts over the
# seeds present. The teacher's rates from above stand beside them; the paper reports only the aggregate.

# %%
from kintsugi_stats import downstream as ds

evals = ds.load_downstream_evals(DATA_DIR.parent)
g_rows = evals[evals["column"] == "G"]
if g_rows.empty:
    display(note("No Protocol G policy evaluation under `data/downstream/eval` yet "
                 "(`kintsugi downstream run --only 'eval/*G_recovery'`)."))
else:
    g_table = ds.table_iv(g_rows)
    g_table = g_table[(g_table["column"] == "G") & (g_table["n_seeds"] > 0)]
    shown = pd.DataFrame({
        "variant": g_table["variant"],
        "seeds": g_table["seeds"],
        "mean of seed rates [95 % t CI]": [
            percent(m) if not np.isfinite(lo) else percent_interval(m, lo, hi)
            for m, lo, hi in zip(g_table["mean_rate"], g_table["lower"], g_table["upper"])],
        "SD between seeds (pp)": 100 * g_table["sd_between_seeds"],
        "pooled k/n": [count(k, n) for k, n in zip(g_table["successes"], g_table["attempts"])],
        "paper": [None if np.isnan(v) else percent(v / 100) for v in g_table["paper_pct"]],
    }).reset_index(drop=True)
    shown.loc[len(shown)] = ["teacher s42", None, percent(recovery["success"].mean()), np.nan,
                             count(recovery["success"].sum(), len(recovery)), percent(PROTOCOL_G_TEACHER["pct"] / 100)]
    display(table(shown, decimals=1, missing={
        "seeds": "one teacher policy: no training seeds", "SD between seeds (pp)": "fewer than 2 training seeds",
        "paper": "the paper reports no value (V4 is ours)"},
        notes=["A mean without an interval: fewer than 2 training seeds (the teacher is one policy)."]))

    g_bins = ds.per_bin_rates(g_rows, columns=("G",))
    by_policy_bin = g_bins.pivot(index="variant", columns="bin", values="pooled_rate").reindex(columns=BIN_NAMES)
    by_policy_bin.loc["teacher s42"] = recovery.groupby("bin")["success"].mean().reindex(BIN_NAMES)
    fig, ax = figure(width_px=800, height_in=4.0)
    width = 0.8 / len(by_policy_bin)
    for i, (name, values) in enumerate(by_policy_bin.iterrows()):
        ax.bar(np.arange(len(BIN_NAMES)) + (i - (len(by_policy_bin) - 1) / 2) * width, 100 * values, width,
               label=name)
    ax.set_xticks(np.arange(len(BIN_NAMES)), BIN_NAMES)
    ax.set_ylabel("recovery (%), pooled over seeds")
    ax.set_ylim(0, 105)
    legend_right(ax)
    show(fig)

    per_condition = count_cells(g_rows, ["variant", "condition_id"]).unstack("condition_id").reindex(columns=order)
    per_condition.loc["teacher s42"] = count_cells(recovery, "condition_id").reindex(order)
    display(table(per_condition.T.rename_axis(index="condition", columns=None),
                  missing="no attempt of this policy in this condition",
                  notes=["Cells: successes/attempts pooled over the training seeds."]))

# %% [markdown]
# ## What the physics fix changed: v1 (superseded) beside the current tables
#
# The v1 tables ran on stale mass-derived constants, under which robot–cube contact of the heavy cube
# diverged. Per profile: the share of calibration continuations and teacher attempts that diverged, and the
# teacher's recovery rate; and the V0–V4 G column before and after (v1: 5 attempts per state, diverged
# attempts counted as failures; now: one attempt per state). The frozen sets differ (a new pool and a new
# calibration), so the rates compare protocols, not states.

# %%
OLD_DIR = DATA_DIR / "superseded_v1"
old_eval = pd.read_parquet(OLD_DIR / "teacher_eval.parquet")
old_calibration = pd.read_parquet(OLD_DIR / "calibration_outcomes.parquet", columns=["condition_id", "termination"])
calibration_now = pd.read_parquet(DATA_DIR / "calibration_outcomes.parquet", columns=["condition_id", "termination"])
profiles = pd.concat([divergence_by_profile(old_calibration, old_eval).assign(tables="v1 (superseded)"),
                      divergence_by_profile(calibration_now, evaluation).assign(tables="current")], ignore_index=True)
before_after = pd.DataFrame({
    "tables": profiles["tables"], "profile": profiles["profile"],
    "calibration diverged": count_column(profiles, "calibration_diverged", "calibration_continuations"),
    "teacher attempts diverged": count_column(profiles, "attempts_diverged", "attempts"),
    "teacher recovery": count_column(profiles, "successes", "attempts"),
    "teacher recovery (%)": profiles["recovery_rate"].map(percent)})
display(table(before_after, key_columns=2))

old_policy_dir = DATA_DIR.parent / "downstream" / "superseded_g_v1"
old_policy = pd.concat([pd.read_parquet(p) for p in sorted(old_policy_dir.glob("*__G_recovery.parquet"))],
                       ignore_index=True) if old_policy_dir.is_dir() else pd.DataFrame()
if not old_policy.empty:
    compare = pd.DataFrame({
        "v1: mean of seed rates (%)": 100 * mean_of_seed_rates(old_policy),
        "v1: diverged attempts": count_column(divergence_counts(old_policy, "variant"), "diverged", "rows"),
    })
    if not g_rows.empty:
        compare["current: mean of seed rates (%)"] = 100 * mean_of_seed_rates(g_rows)
        compare["current: diverged attempts"] = count_column(divergence_counts(g_rows, "variant"), "diverged", "rows")
    display(table(compare.rename_axis(index="variant"), decimals=1,
                  missing="no current G evaluation of this variant"))

# %% [markdown]
# ## Watch the rollouts
#
# V0 s42 from one frozen state of each of the eight shifted clutter–physics conditions: condition k (in the
# frozen set's round-robin order) shows its first state of difficulty bin k mod 3 (hard, medium, easy, …),
# whatever its outcome (a fixed rule of `kintsugi_sim.policy.media`). Each clip restores the state in its
# own condition's scene, with its distractors and physics, and re-runs V0 with the evaluation's seed; the
# outcome is the row of `data/downstream/eval/V0_none_b0_s42__G_recovery.parquet`, checked when the clip
# was rendered. Scene | wrist at 96 × 96, one frame per control step from the restore (5 warm-up steps,
# then the policy). Files: `data/media/` (`manifest.json`). Size budget of this page: page ≤ 1.25 MB, of
# which media ≤ 0.6 MB.

# %%
from kintsugi_stats.display.media import MediaPage

media = MediaPage(DATA_DIR.parent, "10", media_budget_mb=0.6, page_budget_mb=1.25)
display(media.budget_note())
if media.items:
    display(media.gallery(media.ids("p10-"), scale=1.5))
