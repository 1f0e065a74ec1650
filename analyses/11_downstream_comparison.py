# %% [markdown]
# # Downstream comparison: recovery-data variants V0–V4 on Protocols A, B and G (Table IV)
#
# Does targeted recovery data (V3) make a visuomotor policy recover more often than the other variants,
# without losing clean nominal success?
#
# Training on recovery demonstrations from targeted states (V3) is set against nominal-only training (V0),
# random perturbations (V1) and a uniform window (V2); island-aware selection (V4, ours) is checked for
# adding to it. Every variant is trained with three seeds (42, 1234, 2026) and evaluated on the same frozen starts:
# Protocol A (90 frozen recovery states × 5 attempts, difficulty and frame-budget matching), Protocol B
# (64 nominal starts, clean and disturbed tracks) and Protocol G (90 frozen states under shifted
# conditions × 1 attempt: re-run on 2026-12-22 on the fixed physics and a new frozen set, page 10). The training seed is the unit of replication: a cell's interval is the t
# interval on its seed-level rates (n_seeds − 1 degrees of freedom), a difference is Welch's t on the
# two arms' seed-level rates (`kintsugi_stats.downstream`, `kintsugi_stats.comparisons`). The paper's
# values (Isaac Lab, point values only) stand beside ours; V4 has none.
#
# The campaign (`kintsugi downstream run`) fills `data/downstream/` unit by unit; this page builds with
# whatever part is present and lists the units still missing at the end.
#
# **Everything on this page is exploratory.** With 3 seeds per arm and Welch's t the primary comparison
# V3 − V2 has about 6 % power at the paper's +5.8 pp (page 12), so an interval that covers 0 here says
# nothing either way. The decisive comparison is pre-registered in `data/downstream/design.json`
# (docs/design.md): new seed labels shared by V2 and V3, a paired t on label differences, a group-sequential
# stopping rule. Its answer opens the page, below; until its units have run it says what the answer waits for.

# %%
REQUIRES = ["downstream/units.parquet"]

import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from IPython.display import display

from kintsugi_stats import design as dz
from kintsugi_stats import downstream as ds
from kintsugi_stats.display import count, figure, integer, legend_below, note, percent, show, table
from kintsugi_stats.display.cells import percent_or_interval, pp_interval, quantity

DATA_DIR = Path(os.environ.get("KINTSUGI_DATA_DIR", "../data"))
DOWNSTREAM = DATA_DIR / "downstream"
MARGIN = ds.NON_INFERIORITY_MARGIN  # 0.05 = 5 percentage points, fixed before any result
notes = []


def collect(caught):
    """Warnings of a computation, shown as notes on the page (not as stderr)."""
    notes.extend(f"{w.category.__name__}: {w.message}" for w in caught)


units_log = ds.read_unit_log(DOWNSTREAM / "units.parquet")
campaign_path = DOWNSTREAM / "campaign.json"
campaign = ds.load_config(campaign_path) if campaign_path.exists() else None
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    evals = ds.load_downstream_evals(DATA_DIR)
    table_iv = ds.table_iv(evals)
    bins = ds.per_bin_rates(evals)
    differences = ds.paired_comparisons(evals)
    clean = ds.clean_non_inferiority(evals, margin=MARGIN)
collect(caught)
acquisitions = {path.name.removesuffix("_acquisition.parquet"): pd.read_parquet(path)
                for path in sorted((DOWNSTREAM / "recovery").glob("*_acquisition.parquet"))}
branch_path = DATA_DIR / "branch_outcomes_corpus.parquet"
branch = pd.read_parquet(branch_path, columns=["state_id", "policy_steps"]) if branch_path.exists() else None
planned = ds.planned_units(campaign)
present = [f"eval/{r}__{k}" for r, k in evals[["run_id", "kind"]].drop_duplicates().itertuples(index=False)]
progress = ds.unit_progress(planned, units_log, present)
display(note(f"{len(evals[['run_id', 'kind']].drop_duplicates())} eval tables "
             f"({evals['source_file'].nunique()} files), "
             f"{int(progress['done'].sum())} of {len(progress)} planned units done; campaign settings: "
             f"{'`downstream/campaign.json`' if campaign is not None else 'defaults (no campaign.json)'}."))
for message in notes:
    display(note(f"Note: {message}"))

# %% [markdown]
# ## The pre-registered answer
#
# The primary contrast of `data/downstream/design.json` — V3 − V2 on Protocol A under difficulty matching at
# budget 1.0, a paired t on seed-label differences with O'Brien–Fleming-type group-sequential boundaries —
# from the units run under the final design only (`kintsugi_stats.design.design_progress`; stages and their
# state on page 12). The repeated confidence interval keeps its level across the looks; everything after this
# section is exploratory.

# %%
design_state = dz.design_progress(DATA_DIR) if (DOWNSTREAM / "design.json").exists() else None
display(note(design_state.answer if design_state else "No design file (downstream/design.json) in this data folder."))
if design_state is not None and design_state.primary is not None and not design_state.primary.sequential.looks.empty:
    display(table(design_state.primary.sequential.looks[["look", "n_labels", "difference", "t", "t_critical", "p_value",
                                                      "nominal_p", "crossed", "conditional_power"]],
                  decimals={"difference": 3, "t": 2, "t_critical": 2, "p_value": 4, "nominal_p": 4,
                            "conditional_power": 2}))

# %% [markdown]
# ## Table IV: ours (MuJoCo) beside the paper (Isaac Lab)
#
# Each cell: mean over training seeds of the per-seed success rate (%), with the 95 % t interval on the
# seed-level rates (n_seeds − 1 df, clipped to [0, 100]; none with fewer than 2 seeds), the between-seed
# SD (pp), the seeds present and the pooled successes / attempts. A_difficulty and A_frames: Protocol A
# under difficulty and frame-budget matching at the main budget (1.0); V0 (trained on nominal data only)
# is the same policy in both. B and G columns: the difficulty-matched main runs and V0. An empty cell is
# a unit not run yet (listed at the end).


# %%
table_iv_view = pd.DataFrame([{
    "column": row.column, "variant": row.variant, "ours [95 % t CI]": "not run yet" if row.n_seeds == 0 else percent_or_interval(
        row.mean_rate, row.lower, row.upper),
    "SD between seeds (pp)": 100 * row.sd_between_seeds,
    "seeds": row.seeds or None, "k/n (pooled)": count(row.successes, row.attempts) if row.attempts else None,
    "paper (Isaac Lab)": None if np.isnan(row.paper_pct) else percent(row.paper_pct / 100),
} for row in table_iv.itertuples()])
table(table_iv_view, key_columns=2, decimals=1, missing={
    "SD between seeds (pp)": "fewer than 2 training seeds evaluated (or not run yet): no between-seed SD",
    "seeds": "not run yet", "k/n (pooled)": "not run yet",
    "paper (Isaac Lab)": "the paper reports no value (V4 is ours)"})

# %%
fig, axes = figure(1, len(ds.TABLE_IV_COLUMNS), height_in=3.8, sharey=True)
x = np.arange(len(ds.VARIANTS))
for ax, column in zip(axes, ds.TABLE_IV_COLUMNS):
    part = table_iv[table_iv["column"] == column].set_index("variant").reindex(list(ds.VARIANTS))
    have = part["n_seeds"] > 0
    mean = 100 * part["mean_rate"]
    ax.bar(x[have.to_numpy()], mean[have], color="tab:blue", alpha=0.7, label="ours (seed mean)")
    bounded = have & part["lower"].notna()
    ax.errorbar(x[bounded.to_numpy()], mean[bounded],
                yerr=[mean[bounded] - 100 * part.loc[bounded, "lower"],
                      100 * part.loc[bounded, "upper"] - mean[bounded]],
                fmt="none", color="black", capsize=3, label="95 % t (seeds)")
    ax.scatter(x, part["paper_pct"], marker="D", color="tab:red", zorder=3, label="paper (Isaac Lab)")
    ax.set_xticks(x, list(ds.VARIANTS))
    ax.set_title(column, fontsize=10)
    ax.set_ylim(0, 100)
    if not have.any():
        ax.text(0.5, 0.5, "not run yet", ha="center", va="center", transform=ax.transAxes)
axes[0].set_ylabel("success (% of attempts)")
legend_below(fig, ncol=3)
show(fig)

# %% [markdown]
# ## Attempts within a state
#
# A policy is deterministic and the simulator restores a frozen state bit-exactly, so the repeated
# attempts of one policy (training seed) from one frozen state mostly repeat the same outcome: the
# attempts are not independent replications. The unit of replication is the training seed, and within
# a seed the state. The table counts, per cell, the policy × state pairs whose attempts disagree (mixed:
# some succeed, some fail). No interval on this page treats attempts as independent: every one is a t
# interval on seed-level rates (a state's attempts enter only through their seed's rate), and the
# state bootstrap behind page 06's secondary interval resamples a state with all its attempts. The
# pooled k/n above are counts, not samples of independent trials.

# %%
agreement = ds.attempt_agreement(evals)
if agreement.empty:
    display(note("No Table IV evaluation present yet."))
else:
    display(table(agreement.assign(**{
        "mixed pairs (%)": 100 * agreement["mixed_share"],
        "pooled attempt rate (%)": 100 * agreement["pooled_attempt_rate"],
        "mean over pairs (%)": 100 * agreement["state_rate"],
    })[["column", "variant", "policies", "states", "pairs", "attempts_per_pair", "mixed_pairs", "mixed pairs (%)",
        "pooled attempt rate (%)", "mean over pairs (%)"]].rename(columns={
            "attempts_per_pair": "attempts per pair", "mixed_pairs": "mixed pairs"}),
        key_columns=2, decimals={"attempts per pair": 2, "mixed pairs (%)": 1, "pooled attempt rate (%)": 1,
                                 "mean over pairs (%)": 1},
        notes=["Pairs: (policy, state); mixed: its attempts disagree."]))

# %% [markdown]
# ## Paired differences and the clean-track non-inferiority of V3
#
# b − a in percentage points on the starts and attempt indices both arms were evaluated on (the state
# effects cancel); primary interval: Welch's t on the seed-level rates (the arms are trained
# independently; Welch–Satterthwaite df), 95 % two-sided. With 3 seeds per arm this holds its level
# (page 08); a bootstrap over 3 seeds or a GEE clustered by state does not, so neither is shown here.
# Non-inferiority of V3 against V0 on the clean track: H1 is V3 − V0 > −5 pp (margin 0.05, fixed
# before the campaign); claimed when the one-sided 95 % lower bound of the Welch t lies above −5 pp.

# %%
def not_computed(frame: pd.DataFrame) -> None:
    """The comparisons a table leaves out, each with the reason (its ``status``)."""
    for row in frame.itertuples():
        display(note(f"Not computed, {row.column} {row.comparison}: {row.status}."))


computed = differences[differences["status"] == "ok"]
shown = computed.assign(**{f"{c} (pp)": 100 * computed[c] for c in ("difference", "lower", "upper", "se")})
display(table(shown[["column", "comparison", "difference (pp)", "lower (pp)", "upper (pp)", "se (pp)", "df", "p_value",
                     "method", "n_states", "n_seeds_a", "n_seeds_b"]].rename(columns={
    "p_value": "p", "n_states": "states", "n_seeds_a": "seeds a", "n_seeds_b": "seeds b"}),
    key_columns=2, decimals={"difference (pp)": 2, "lower (pp)": 2, "upper (pp)": 2, "se (pp)": 2, "df": 2, "p": 4},
    formats={"states": integer, "seeds a": integer, "seeds b": integer}))
not_computed(differences[differences["status"] != "ok"])

# %% [markdown]
# ## Precision floors: when three seeds look more precise than the data allow
#
# With 3 seeds the seed-level SE can come out smaller than the binomial and seed × state variation alone
# imply. Per comparison: the Welch difference, its floored SE (never below the SE those terms imply) and
# the interval on it, whether the floor binds, and the population SE that adds the variant × state term
# for a claim about states in general rather than this frozen set
# (`kintsugi_stats.downstream.floored_comparisons`).

# %%
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    floors = ds.floored_comparisons(evals)
for w in caught:
    display(note(f"Note: {w.category.__name__}: {w.message}"))


floored = floors[floors["difference"].notna()]
display(table(pd.DataFrame({
    "column": floored["column"], "comparison": floored["comparison"],
    "difference (pp)": 100 * floored["difference"],
    "SE, seeds (pp)": 100 * floored["se"],
    "SE floor (pp)": 100 * floored["se_floor"],
    "floor binds": floored["floor_binds"].astype(bool),
    "95 % interval, floored SE (pp)": [pp_interval(lo, hi) for lo, hi in
                                       zip(floored["lower_floored"], floored["upper_floored"])],
    "95 % interval, states in general (pp)": [pp_interval(lo, hi) for lo, hi in
                                              zip(floored["lower_population"], floored["upper_population"])],
}), key_columns=2, decimals=1, missing="the interval is unbounded (too few df)"))
not_computed(floors[floors["difference"].isna()])

# %%
if clean["status"] == "ok":
    verdict = "non-inferior" if clean["non_inferior"] else "non-inferiority not shown"
    display(table(pd.DataFrame([{
        "test": f"{clean['tested']} vs {clean['reference']}, {clean['column']}",
        "difference (pp)": 100 * clean["difference"],
        "one-sided 95 % lower bound (pp)": 100 * clean["lower_bound"],
        "margin (pp)": -100 * clean["margin"], "p": clean["p_value"], "df": clean["df"],
        "method": clean["method"], "result": verdict}]),
        decimals={"difference (pp)": 2, "one-sided 95 % lower bound (pp)": 2, "margin (pp)": 1, "p": 4, "df": 2}))
else:
    display(note(f"Non-inferiority, {clean['tested']} vs {clean['reference']}, {clean['column']}: not computed: "
                 f"{clean['status']}."))

# %% [markdown]
# ## Protocol A by difficulty bin
#
# The frozen recovery states are balanced over three difficulty bins (hard, medium, easy; 30 states
# each when complete); the seed-level mean per bin and the pooled successes / attempts.

# %%
if bins.empty:
    display(note("No Protocol A evaluation present yet."))
else:
    bins_view = bins.assign(**{"mean (%)": 100 * bins["mean_rate"],
                               "k/n": [count(k, n) for k, n in zip(bins["successes"], bins["attempts"])]})
    bins_view = bins_view.pivot_table(index=["column", "variant"], columns="bin", values=["mean (%)", "k/n"],
                                      aggfunc="first", sort=False)
    display(table(bins_view, decimals=1, missing="no frozen state of this bin evaluated"))

# %% [markdown]
# ## What the recovery data cost to acquire
#
# Per variant, from its acquisition table: starts tried, recording attempts, kept demonstrations,
# failed continuations, simulator steps (control steps, each an `env.step`) of all attempts and of the
# failed ones, frames kept and recording wall time — in total and per kept demonstration. V2, V3 and V4
# select their starts from the recoverability measurement (the branch campaign on the source corpus,
# `branch_outcomes_corpus.parquet`); its simulator steps are charged in full to each of them (each would
# need the whole campaign on its own) and not to V1, whose random perturbations need no measurement.

# %%
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    cost = ds.acquisition_cost(acquisitions, branch)
measurement = ds.measurement_steps(branch)
display(note(f"Recoverability measurement: {measurement['trials']} continuations from {measurement['states']} states, "
             f"{measurement['sim_steps']:,.0f} simulator steps." if branch is not None else
             "Recoverability measurement: `branch_outcomes_corpus.parquet` absent (measurement cost not charged)."))
COST_LABELS = {
    "starts": "starts tried", "attempts": "recording attempts", "kept_demos": "kept demonstrations",
    "failed_attempts": "failed continuations", "sim_steps_attempts": "simulator steps, all attempts",
    "sim_steps_failed": "simulator steps, failed attempts", "frames_kept": "frames kept",
    "wall_time_s": "recording wall time (s)", "sim_steps_per_demo": "simulator steps per kept demonstration",
    "wall_time_per_demo_s": "wall time per kept demonstration (s)",
    "attempts_per_demo": "attempts per kept demonstration",
    "measurement_sim_steps": "measurement simulator steps (charged)", "total_sim_steps": "total simulator steps",
    "total_sim_steps_per_demo": "total simulator steps per kept demonstration"}
if cost.empty:
    display(note("No acquisition table yet (record stage not run)."))
else:
    cost_view = cost.set_index("variant").T.map(quantity)
    cost_view.index = [COST_LABELS.get(name, name.replace("_", " ")) for name in cost_view.index]
    display(table(cost_view.rename_axis(index="per variant", columns=None),
                  missing="no kept demonstration: a per-demonstration cost is undefined"))

# %% [markdown]
# ## Leakage audit of the training data against the evaluation sets
#
# The shipped record of CI's audit (`downstream/leakage_audit.parquet`, `kintsugi audit leakage --out`; a
# test re-runs it on the shipped files and requires the same table): every training input (the V1–V4
# recovery starts, the matched training manifest, its source episodes with reset seeds) against every
# evaluation set (Protocol B's 64 nominal resets, Protocol A's frozen states and their snapshots,
# Protocol G's frozen set), over the four key kinds. Per pair: distinct keys on each side, summed over
# the key kinds both sides carry, and the overlapping ones.

# %%
audit_path = DOWNSTREAM / "leakage_audit.parquet"
if audit_path.exists():
    audit = pd.read_parquet(audit_path)
    compared = audit[(audit["train_keys"] > 0) & (audit["eval_keys"] > 0)]
    audit_view = compared.groupby(["manifest", "eval_set"], sort=False).agg(
        key_kinds=("key_kind", ", ".join), train_keys=("train_keys", "sum"), eval_keys=("eval_keys", "sum"),
        overlapping_keys=("overlapping_keys", "sum")).reset_index()
    for name in ("manifest", "eval_set"):  # paths relative to the data folder, as the audit names them under data/
        audit_view[name] = audit_view[name].str.removeprefix("data/")
    display(note(f"{audit['manifest'].nunique()} training inputs × {audit['eval_set'].nunique()} evaluation sets; "
                 f"overlapping keys in all: **{int(audit['overlapping_keys'].sum())}**."))
    display(table(audit_view.rename(columns={
        "manifest": "training input", "eval_set": "evaluation set", "overlapping_keys": "overlapping keys",
        "key_kinds": "key kinds", "train_keys": "train keys", "eval_keys": "eval keys"}), key_columns=2,
        notes=["Paths are relative to the data folder; keys are distinct keys on each side."]))
else:
    display(note("No shipped leakage audit (`downstream/leakage_audit.parquet`)."))

# %% [markdown]
# ## Campaign time per stage
#
# Wall time of the units logged as done (`downstream/units.parquet`; the last `done` row of a unit
# counts), on the machines named in the log. Every unit runs on one core, so a stage's summed unit wall
# time is its **core time** (core-hours), not the time the campaign took: two units run at once on 2 cores.

# %%
times = ds.campaign_times(units_log)
hosts = ", ".join(sorted(map(str, units_log["host"].dropna().unique()))) if "host" in units_log else "?"
display(note(f"Hosts: {hosts}."))
table(times.assign(**{"core time (core-h)": times["total_wall_time_s"] / 3600,
                      "mean unit wall time (min)": times["mean_wall_time_s"] / 60})
      .rename(columns={"units_done": "units done", "total_wall_time_s": "summed unit wall time (s)",
                       "mean_wall_time_s": "mean unit wall time (s)"}),
      decimals={"summed unit wall time (s)": 1, "mean unit wall time (s)": 1, "core time (core-h)": 1,
                "mean unit wall time (min)": 1})

# %% [markdown]
# ## Projected campaign time (target: ≤ 8 h of wall time on 2 cores)
#
# Every unit runs on one core, so a group's mean logged wall time × its planned units is its core time
# (`ds.campaign_projection`; evaluations split by kind). The **wall time** below divides that core time by
# 2 cores, the packing the campaign's as-soon-as-ready scheduling approaches. A group with no timed unit yet
# is named and left out, so the total is then a lower bound.

# %%
projection = ds.campaign_projection(progress, workers=2)
total_row = projection[projection["group"] == "total"].iloc[0]
unmeasured = total_row["unmeasured"]
logged_core_h = times.loc[times["stage"] == "total", "total_wall_time_s"].iloc[0] / 3600
display(note("Not yet timed (left out of the total): " + (unmeasured or "none") + ". "
             f"The core time of the table above ({logged_core_h:.1f} core-h of logged units) and the wall time "
             f"here ({total_row['projected_wall_s'] / 3600:.2f} h on 2 cores "
             "for the whole planned campaign) measure different things: summed unit time, and time on the clock."))
table(projection.assign(**{"mean unit wall time (min)": projection["mean_wall_time_s"] / 60,
                           "wall time, whole campaign on 2 cores (h)": projection["projected_wall_s"] / 3600,
                           "wall time still to run on 2 cores (h)": projection["remaining_wall_s"] / 3600}
                        )[["group", "planned", "done", "timed", "mean unit wall time (min)",
                           "wall time, whole campaign on 2 cores (h)", "wall time still to run on 2 cores (h)"]],
      decimals={"mean unit wall time (min)": 1, "wall time, whole campaign on 2 cores (h)": 2,
                "wall time still to run on 2 cores (h)": 2},
      missing={"mean unit wall time (min)": "the total mixes unit kinds: no mean unit time"})

# %% [markdown]
# ## Units not yet run
#
# Planned: 4 variants × 2 matchings × 3 seeds main runs (24) plus V2 and V3 × 2 further budgets
# (0.5, 1.5) × 3 seeds (12) = 36 training runs, each with its evaluations (main difficulty runs: A, B
# clean, B disturbed, G; main frame-budget runs and the budget runs: A), plus V0's A and G evaluations.
# A unit counts as done when the log records it or its output table is present.

# %%
per_stage = progress.groupby("stage", sort=False)["done"].agg(planned="size", done="sum")
per_stage["missing"] = per_stage["planned"] - per_stage["done"]
display(table(per_stage))
missing = progress.loc[~progress["done"], ["unit_id", "stage", "variant", "matching", "budget", "training_seed",
                                            "kind"]]
display(note(f"{len(missing)} of {len(progress)} planned units not yet run"
             + ("." if len(missing) else ": every planned unit is done.")))
if not missing.empty:
    display(table(missing.rename(columns={"unit_id": "unit", "training_seed": "training seed"}),
                  missing="not a property of this unit's stage"))

# %% [markdown]
# ## Watch the rollouts
#
# The same Protocol A frozen state under V0–V4 (seed 42; V1–V4 difficulty matching, budget 1): the first
# state in the frozen set's order whose first attempt ends differently under V2 and V3 (a fixed rule of
# `kintsugi_sim.policy.media`; one state, not a sample: the rates are in the tables above). Each clip
# restores the state and re-runs the policy with the evaluation's seed (5 warm-up steps, then at most the
# state's remaining budget); its outcome is the row of the variant's
# `data/downstream/eval/<run>__A_recovery.parquet`, checked when the clip was rendered. Below the clips, a
# frame sheet per variant: scene | wrist at eight moments of the same rollout. Files: `data/media/`
# (`manifest.json`). Size budget of this page: page ≤ 1.5 MB, of which media ≤ 0.8 MB.

# %%
from kintsugi_stats.display.media import MediaPage

media = MediaPage(DATA_DIR, "11", media_budget_mb=0.8, page_budget_mb=1.5)
display(media.budget_note())
if media.items:
    clips = media.ids("p11-", media="video")
    pair = [i for i in clips if i.startswith(("p11-V2-", "p11-V3-"))]
    display(media.gallery(pair))
    display(media.gallery([i for i in clips if i not in pair], scale=1.5))
    for item_id in media.ids("frame-sheet-"):
        display(media.image(item_id))
